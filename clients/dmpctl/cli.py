"""dmpctl: teach, play and inspect motions of a running dmpd over Zenoh.

Exit codes: 0 done, 1 the request failed (the daemon's reason is printed) or no daemon answers, 2 usage.
``--json`` makes every command that prints data print one JSON document (``watch``: one per line).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dmpctl.client import Client, DmpdError
from dmpd.bus.session import DEFAULT_ENDPOINT

EPILOG = """\
examples:
  dmpctl status                               is the daemon up, what is the arm doing
  dmpctl teach wave                           record with the configured camera, learn, store "wave"
  dmpctl teach wave --source ~/rec/wave1 --overwrite
                                              learn from a recording directory (left/, right/, frames.csv)
  dmpctl list                                 the motion library
  dmpctl play wave --goal 0.4 0.1 0.3 --wait  play towards a goal, progress bar to the end
  dmpctl goal 0.42 0.05 0.3                   retarget the running motion
  dmpctl tau 5                                make it last 5 s
  dmpctl stop                                 smooth stop, then hold
  dmpctl ack                                  acknowledge a fault (after fixing its cause)
  dmpctl obstacles 0.35,0.0,0.3               one point obstacle; `dmpctl obstacles` clears
  dmpctl watch --seconds 5                    live state
  dmpctl watch --json --count 100 > state.jsonl
  dmpctl plot wave -o wave.png                demonstration vs reproduction, 3-D and per axis
  dmpctl export wave -o wave.json             the motion and its demonstrations as JSON
  dmpctl import wave.json --name wave2        ... and back, under another name
  dmpctl recognize --source ~/rec/unknown     which stored motion is this?
  dmpctl rm wave2
  dmpctl play wave --start 0.3 -0.1 0.3 --tau 4
                                              approach a start point first, then play in 4 s
  dmpctl play place --queue                   blend into "place" before the running motion ends
  dmpctl --connect tcp/192.168.0.10:7447 --json status

exit codes: 0 ok, 1 error (or no daemon answering), 2 usage.
without dmpctl (PyPI zenoh-cli):
  zenoh --mode client --connect tcp/127.0.0.1:7447 put -k dmp/goal -v '[0.4,0.1,0.3]'
"""


class UsageError(Exception):
    """Arguments that parse but make no sense together (exit code 2)."""


def _point(text: str) -> list[float]:
    """``x,y,z`` in metres."""
    parts = text.replace(" ", "").split(",")
    try:
        p = [float(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected x,y,z in metres") from None
    if len(p) != 3 or not all(math.isfinite(v) for v in p):
        raise argparse.ArgumentTypeError(f"{text!r}: expected three finite numbers x,y,z")
    return p


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of seconds") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return v


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="print JSON instead of text"
    )
    p = argparse.ArgumentParser(
        prog="dmpctl",
        description="Teach a robot arm by demonstration and play the motions: the client of dmpd.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--connect",
        default=os.environ.get("DMPCTL_CONNECT", DEFAULT_ENDPOINT),
        metavar="ENDPOINT",
        help=f"the daemon's Zenoh endpoint (default {DEFAULT_ENDPOINT}, or $DMPCTL_CONNECT)",
    )
    p.add_argument("--prefix", default="dmp", help="key prefix the daemon uses (zenoh.prefix; default dmp)")
    p.add_argument("--timeout", type=_positive, default=5.0, help="seconds to wait for a reply (default 5)")
    p.add_argument("--json", action="store_true", default=False, help="print JSON instead of text")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def cmd(name: str, help: str, description: str | None = None) -> argparse.ArgumentParser:
        examples: list[str] = []
        for line in EPILOG.splitlines():  # an example, and the explanation wrapped below it
            if line.startswith(f"  dmpctl {name} ") or (
                examples and examples[-1] and line.startswith(" " * 20)
            ):
                examples.append(line)
            elif examples and examples[-1]:
                examples.append("")
        examples = [e for e in examples if e]
        return sub.add_parser(
            name,
            help=help,
            description=description or help,
            parents=[common],
            epilog="examples:\n" + "\n".join(examples) if examples else None,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    cmd("status", "mode, motion, progress, robot link, limits")
    cmd("list", "the motion library")
    c = cmd("show", "one motion: its parameters and fit")
    c.add_argument("name")
    c = cmd(
        "teach",
        "record a demonstration, learn a motion and store it",
        "Record (camera, or a recording directory), track the ball, reconstruct in 3-D, learn, store.",
    )
    c.add_argument("name", help="motion name: letters, digits, '_' or '-', up to 64")
    c.add_argument("--source", help='"camera" (default: the configured one) or a recording directory')
    c.add_argument("--seconds", type=_positive, help="live recording length")
    c.add_argument("--overwrite", action="store_true", help="replace a stored motion of that name")
    c = cmd("play", "play a stored motion")
    c.add_argument("name")
    c.add_argument(
        "--goal", nargs=3, type=float, metavar=("X", "Y", "Z"), help="goal in metres (robot frame)"
    )
    g = c.add_mutually_exclusive_group()
    g.add_argument("--tau", type=_positive, help="duration in seconds (default: as demonstrated)")
    g.add_argument("--duration", type=_positive, dest="tau", help="the same as --tau")
    c.add_argument(
        "--start",
        nargs="+",
        metavar="current|X Y Z",
        help="approach this point first (default: play from where the arm is)",
    )
    c.add_argument(
        "--queue",
        action="store_true",
        help="blend in before the running motion ends, taking over its position and velocity",
    )
    c.add_argument("--wait", action="store_true", help="show progress until the motion ends")
    c = cmd("goal", "retarget the running motion (and the next play)")
    for axis in "xyz":
        c.add_argument(axis, type=float, help=f"{axis} in metres (robot base frame)")
    c = cmd("tau", "change the duration of the running motion")
    c.add_argument("seconds", type=_positive)
    cmd("stop", "smooth stop within the limits, then hold")
    cmd("ack", "acknowledge a fault so that playing is allowed again")
    c = cmd("obstacles", "set point obstacles (none given: clear them)")
    c.add_argument("points", nargs="*", type=_point, metavar="X,Y,Z")
    c = cmd("watch", "print the live state")
    c.add_argument("--seconds", type=_positive, help="stop after this long (default: until Ctrl-C)")
    c.add_argument("--count", type=int, help="stop after this many samples")
    c.add_argument("--rate", type=_positive, default=5.0, help="lines per second at most (default 5)")
    c = cmd("plot", "PNG of demonstration and reproduction, 3-D and per axis")
    c.add_argument("name")
    c.add_argument("-o", "--output", help="PNG file (default NAME.png)")
    c.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "Z"), help="also reproduce to this goal")
    c.add_argument("--tau", type=_positive, help="also reproduce with this duration")
    c = cmd("rm", "remove a motion from the library")
    c.add_argument("name")
    c = cmd("export", "write a motion (with its demonstrations) as JSON")
    c.add_argument("name")
    c.add_argument("-o", "--output", help="file (default: standard output)")
    c = cmd("import", "add a motion from an exported JSON file")
    c.add_argument("file")
    c.add_argument("--name", help="store under this name (default: the name in the file)")
    c.add_argument("--overwrite", action="store_true", help="replace a stored motion of that name")
    c = cmd("recognize", "which stored motion is this demonstration?")
    c.add_argument("--source", help='"camera" (default) or a recording directory')
    return p


def _print(args: argparse.Namespace, data: Any, text: str) -> None:
    print(json.dumps(data, indent=2) if args.json else text)


def _source(source: str | None) -> str | None:
    """A recording directory given relative to here, made absolute for the daemon."""
    if source is None or source == "camera":
        return source
    p = Path(source).expanduser()
    return str(p.resolve()) if p.exists() else source


def _fmt_vec(v: Any) -> str:
    return "-" if v is None else "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


def _status_text(st: dict[str, Any]) -> str:
    gen = st.get("generator", {})
    lines = [
        f"dmpd {st['version']}  up {st['uptime']:.0f} s  {st.get('status', '')}",
        f"mode      {st['mode']}" + (f"  motion {st['motion']}" if st.get("motion") else ""),
    ]
    if st.get("progress") is not None:
        lines.append(f"progress  {100 * st['progress']:.0f}%")
    if st.get("time_scale") is not None:
        lines.append(
            f"timing    tau {st['tau']:.2f} s  played at {st['time_scale']:.2f} "
            f"(tau_eff {st['tau_eff']:.2f} s)"
        )
    lines += [
        f"position  {_fmt_vec(st.get('x'))}  goal {_fmt_vec(st.get('goal'))}",
        f"robot     {st['robot']['backend']} {st['robot']['host']}:{st['robot']['port']}"
        f"  link {st.get('link')}  cycle {1000 * st['robot']['cycle']:.1f} ms",
        f"generator {'healthy' if gen.get('healthy') else 'NOT healthy'}  restarts {gen.get('restarts')}"
        + (f"  ({gen['error']})" if gen.get("error") else ""),
        f"library   {st['store']['motions']} motions in {st['store']['path']}",
    ]
    if st.get("fault"):
        lines.append(f"FAULT     {st['fault']}  (fix it, then `dmpctl ack`)")
    return "\n".join(lines)


def _list_text(entries: list[dict[str, Any]]) -> str:
    if not entries:
        return "no motions; teach one: dmpctl teach NAME"
    rows = [f"{'name':<20} {'tau s':>6} {'bases':>5} {'rmse mm':>8} {'demos':>5}  created"]
    for e in entries:
        if not e.get("ok"):
            rows.append(f"{e['name']:<20} BROKEN: {e.get('error')}")
            continue
        rmse = f"{1000 * e['rmse']:.2f}" if isinstance(e.get("rmse"), int | float) else "-"
        rows.append(
            f"{e['name']:<20} {e['tau']:>6.2f} {e['n_bases']:>5} {rmse:>8} "
            f"{e.get('demonstrations', 0):>5}  {e.get('created', '')}"
        )
    return "\n".join(rows)


def _show_text(doc: dict[str, Any]) -> str:
    m = doc["motion"]
    fit = m.get("fit", {})
    lines = [
        f"{m['name']}  (schema {m['schema_version']}, created {m.get('created', '-')})",
        f"source    {m.get('source') or '-'}",
        f"tau       {m['tau']:.3f} s   alpha {m['alpha']:.3f}",
        f"x0        {_fmt_vec(m['x0'])}",
        f"g         {_fmt_vec(m['g'])}",
        f"K         {_fmt_gains(m['K'])}   D {_fmt_gains(m['D'])}",
        f"bases     {len(m['basis']['centres'])} ({m['basis']['spacing']} spacing)",
        f"demos     {len(doc.get('demonstrations', []))}",
    ]
    if fit:
        mm = {"rmse", "max_error", "tolerance"}  # stored in metres, read in millimetres
        lines.append(
            "fit       "
            + ", ".join(
                f"{k} {1000 * v:.3f} mm"
                if k in mm and isinstance(v, float)
                else (f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}")
                for k, v in fit.items()
            )
        )
    return "\n".join(lines)


def _fmt_gains(v: list[float]) -> str:
    """One number when every axis has the same gain (the usual case), else one per axis."""
    return f"{v[0]:g}" if len(set(v)) == 1 else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def _progress_bar(total: float, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit="%",
        bar_format="{desc} {bar} {n:.0f}% {postfix}",
        file=sys.stderr,
        disable=None,
    )


def run(args: argparse.Namespace) -> int:
    if args.command == "import":  # read the file before talking to anyone
        try:
            doc = json.loads(Path(args.file).read_text())
        except (OSError, ValueError) as e:
            raise DmpdError(f"{args.file}: cannot read a motion document ({e})") from None
    with Client(args.connect, prefix=args.prefix, timeout=args.timeout) as c:
        cmd = args.command
        if cmd == "status":
            st = c.status()
            _print(args, st, _status_text(st))
        elif cmd == "list":
            entries = c.motions()
            _print(args, entries, _list_text(entries))
            if any(not e.get("ok") for e in entries):
                return 1
        elif cmd == "show":
            doc = c.export(args.name)
            _print(args, doc, _show_text(doc))
        elif cmd == "teach":
            return _teach(c, args)
        elif cmd == "play":
            return _play(c, args)
        elif cmd == "goal":
            xyz = [args.x, args.y, args.z]
            c.goal(xyz)
            _print(args, {"goal": xyz}, f"goal {_fmt_vec(xyz)}")
        elif cmd == "tau":
            c.tau(args.seconds)
            _print(args, {"tau": args.seconds}, f"tau {args.seconds:g} s")
        elif cmd == "stop":
            r = c.stop()
            _print(args, r, "stopping; the arm holds when at rest")
        elif cmd == "ack":
            r = c.ack()
            _print(
                args,
                r,
                f"acknowledged{': ' + str(r['fault']) if r.get('fault') else ' (there was no fault)'}",
            )
        elif cmd == "obstacles":
            c.obstacles(args.points)
            _print(
                args,
                {"obstacles": args.points},
                f"{len(args.points)} obstacle(s)" if args.points else "obstacles cleared",
            )
        elif cmd == "watch":
            return _watch(c, args)
        elif cmd == "plot":
            return _plot(c, args)
        elif cmd == "rm":
            r = c.remove(args.name)
            _print(args, {"removed": args.name, "event": r}, f"removed {args.name}")
        elif cmd == "export":
            doc = c.export(args.name)
            text = json.dumps(doc, indent=2) + "\n"
            if args.output:
                Path(args.output).write_text(text)
                _print(args, {"exported": args.name, "file": args.output}, f"wrote {args.output}")
            else:
                sys.stdout.write(text)
        elif cmd == "import":
            return _import(c, args, doc)
        elif cmd == "recognize":
            r = c.recognize(_source(args.source))
            text = "\n".join(
                f"{i + 1}. {m['name']:<20} distance {m['distance']:.3f}" for i, m in enumerate(r["ranking"])
            )
            _print(args, r, text)
    return 0


def _teach(c: Client, args: argparse.Namespace) -> int:
    bar = None if args.json else _progress_bar(100, f"teach {args.name}")

    def on_event(e: dict[str, Any]) -> None:
        if bar is not None and e.get("source") == "teach" and e.get("name") == args.name:
            p = e.get("progress")
            if isinstance(p, int | float):
                bar.n = 100 * p
                bar.set_postfix_str(str(e.get("message", ""))[:40], refresh=True)

    sub = c.subscribe(c.keys.events, on_event)
    try:
        r = c.teach(args.name, _source(args.source), args.seconds, args.overwrite)
    finally:
        sub.undeclare()
        if bar is not None:
            bar.close()
    fit = r.get("fit", {})
    rmse = f"{1000 * fit['rmse']:.2f} mm" if isinstance(fit.get("rmse"), int | float) else "-"
    _print(
        args,
        r,
        f"stored {r['name']}: {r['samples']} samples, {r['duration']:.2f} s, "
        f"{r['n_bases']} bases, fit RMSE {rmse}",
    )
    return 0


def _play(c: Client, args: argparse.Namespace) -> int:
    start: Any = None
    if args.start:
        if args.start == ["current"]:
            start = "current"
        elif len(args.start) == 3:
            try:
                start = [float(v) for v in args.start]
            except ValueError:
                raise UsageError("--start: expected current or X Y Z") from None
        else:
            raise UsageError("--start: expected current or X Y Z")
    if args.queue and start is not None:
        raise UsageError("--queue: a queued motion starts where the running one is; drop --start")
    play_args = {"goal": args.goal, "tau": args.tau, "start": start, "queue": args.queue}
    if not args.wait:
        r = c.play(args.name, **play_args)
        _print(args, r, f"playing {r['motion']} (run {r['run_id']}, {r['expected_duration']:.2f} s)")
        return 0
    bar = None if args.json else _progress_bar(100, f"play {args.name}")
    lock = threading.Lock()

    def on_state(s: dict[str, Any]) -> None:
        p = s.get("progress")
        if bar is not None and isinstance(p, int | float):
            with lock:
                bar.n = 100 * min(max(p, 0.0), 1.0)
                bar.set_postfix_str(str(s.get("mode", "")), refresh=True)

    try:
        reply, end = c.play_and_follow(args.name, on_state=on_state, **play_args)
    except KeyboardInterrupt:
        # a foreground play is the operator's: Ctrl-C stops the arm (smoothly) rather than leaving it moving
        c.stop()
        print(f"\ndmpctl: interrupted; {args.name} stopped, the arm holds", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            with lock:
                bar.close()
    err = end.get("final_error")
    tail = f", final error {1000 * err:.2f} mm" if isinstance(err, int | float) else ""
    _print(args, {"play": reply, "end": end}, f"{args.name}: run {reply['run_id']} done{tail}")
    return 0


def _watch(c: Client, args: argparse.Namespace) -> int:
    done = threading.Event()
    count = [0]
    last = [0.0]

    def on_state(s: dict[str, Any]) -> None:
        now = time.monotonic()
        if done.is_set() or now - last[0] < 1.0 / args.rate:
            return
        last[0] = now
        if args.json:
            print(json.dumps(s), flush=True)
        else:
            p = s.get("progress")
            pct = f"{100 * p:5.1f}%" if isinstance(p, int | float) else "     -"
            print(
                f"{s.get('mode', '?'):<9} {s.get('motion') or '-':<16} {pct}  x {_fmt_vec(s.get('x'))}"
                f"  goal {_fmt_vec(s.get('goal'))}",
                flush=True,
            )
        count[0] += 1
        if args.count is not None and count[0] >= args.count:
            done.set()

    sub = c.subscribe(c.keys.state, on_state)
    try:
        done.wait(args.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        done.set()
        sub.undeclare()
    if args.count is not None and count[0] < args.count:
        print(f"dmpctl: only {count[0]} state samples arrived", file=sys.stderr)
        return 1
    return 0


def _plot(c: Client, args: argparse.Namespace) -> int:
    from dmpctl.plot import plot_motion
    from dmpd.learn import Demonstration
    from dmpd.motion import Motion

    doc = c.export(args.name)
    motion = Motion.from_dict(doc["motion"])
    demos = [Demonstration(d["t"], d["x"]) for d in doc.get("demonstrations", [])]
    out = plot_motion(motion, demos, args.output or f"{args.name}.png", goal=args.goal, tau=args.tau)
    _print(args, {"plot": str(out), "motion": args.name}, f"wrote {out}")
    return 0


def _import(c: Client, args: argparse.Namespace, doc: Any) -> int:
    if not isinstance(doc, dict):
        raise DmpdError(f"{args.file}: not a motion document (expected a JSON object)")
    inner = doc.get("motion", doc)
    name = args.name or (inner.get("name") if isinstance(inner, dict) else None)
    if not isinstance(name, str) or not name:
        raise DmpdError(f"{args.file}: the document names no motion; pass --name")
    if not args.overwrite and any(e["name"] == name for e in c.motions()):
        raise DmpdError(f"a motion named {name!r} exists; pass --overwrite to replace it")
    c.import_(doc, name)
    _print(args, {"imported": name}, f"imported {name}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UsageError as e:
        parser.error(str(e))  # exits 2
    except DmpdError as e:
        print(f"dmpctl: {e}", file=sys.stderr)
    except OSError as e:
        print(f"dmpctl: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        print("dmpctl: interrupted", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
