"""A Zenoh router from a JSON5 config file, run by the ``zenoh`` Python package itself (``mode: "router"``).

``python -m dmpd.bus.router --config config/cell/router.json5`` routes a cell: daemons connect to it as peers,
clients on other machines as clients, and its ``access_control`` decides who may do what (docs/cell.md).
Eclipse's ``zenohd`` reads the same file; this entry point exists so that a cell (and the tests) need nothing
beyond the Python package. ``--listen`` and ``--set KEY=JSON5`` override the file (ports, file paths).
Prints ``router ready <zid> on <endpoints>`` once listening; SIGTERM or SIGINT closes it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh


def router_config(config_file: str, listen: list[str], overrides: list[str]) -> zenoh.Config:
    zc = zenoh.Config.from_file(config_file)
    zc.insert_json5("mode", '"router"')
    if listen:
        zc.insert_json5("listen/endpoints", json.dumps(listen))
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(
                f'--set {item!r}: expected KEY=JSON5 (e.g. transport/auth/usrpwd/dictionary_file="f")'
            )
        zc.insert_json5(key, value)
    return zc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dmpd.bus.router", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--config", required=True, metavar="FILE", help="zenoh JSON5 config (config/cell/router.json5)"
    )
    p.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT", help="replaces listen/endpoints"
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON5", help="override one config key")
    args = p.parse_args(argv)
    try:
        zc = router_config(args.config, args.listen, args.set)
        session = zenoh.open(zc)
    except (ValueError, zenoh.ZError) as e:
        print(f"router: {e}", file=sys.stderr)
        return 1
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    endpoints = json.loads(zc.get_json("listen/endpoints"))
    print(f"router ready {session.info.zid()} on {', '.join(map(str, endpoints))}", flush=True)
    while not done.wait(0.5):  # a timed wait, so the signal handler runs promptly
        pass
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
