"""Another program driving dmpd through the Python client API: play a motion, stream goals to it at 100 Hz
while it runs (as a tracking camera would), wait for the end of the run and print the result.

    dmpd --config config/dmpd.yaml &              # the daemon, with a motion "wave" taught
    python examples/stream_goals.py wave          # or: --connect tcp/HOST:7447 --rate 200 --seconds 3

Exit code 0 when the run finished, 1 when dmpd refused something (its reason is printed).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from dmpctl.client import Client, DmpdError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("motion", help="a stored motion (dmpctl list)")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the daemon's Zenoh endpoint")
    ap.add_argument("--prefix", default="dmp", help="the daemon's key prefix (zenoh.prefix)")
    ap.add_argument("--rate", type=float, default=100.0, help="goals per second")
    ap.add_argument("--seconds", type=float, default=2.0, help="how long to stream goals")
    args = ap.parse_args(argv)
    try:
        with Client(args.connect, prefix=args.prefix) as c:
            names = [m["name"] for m in c.motions()]
            if args.motion not in names:
                print(f"no motion {args.motion!r}; the library has {names}", file=sys.stderr)
                return 1
            ws = c.status()["workspace"]  # stream inside the box the daemon keeps the arm in
            centre = [(lo + hi) / 2 for lo, hi in zip(ws["min"], ws["max"], strict=True)]
            radius = 0.25 * min(hi - lo for lo, hi in zip(ws["min"], ws["max"], strict=True))
            run = c.play(args.motion, goal=centre, tau=args.seconds + 1.0)
            print(f"playing {run['motion']} (run {run['run_id']})")
            with c.goal_stream() as goals:
                n = int(args.rate * args.seconds)
                t0 = time.monotonic()
                for k in range(n):  # a goal moving on a circle around the centre of the box
                    a = 2 * math.pi * k / n
                    goals.put([centre[0], centre[1] + radius * math.sin(a), centre[2] + radius * math.cos(a)])
                    time.sleep(max(0.0, t0 + (k + 1) / args.rate - time.monotonic()))
                sent = goals.sent
                refused = goals.errors.qsize()
            state = c.state()
            print(f"sent {sent} goals ({refused} refused); now {state['mode']} at {state['x']}")
            end = c.wait_run(run["run_id"])
            err = end.get("final_error")
            print(
                f"run {run['run_id']} ended, final error {1000 * err:.2f} mm" if err is not None else "ended"
            )
    except DmpdError as e:
        print(f"dmpd: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
