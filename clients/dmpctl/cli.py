"""dmpctl: teach, play and inspect motions of a running dmpd over Zenoh.

Exit codes: 0 done, 1 the request failed (the daemon's reason is printed) or no daemon answers, 2 usage.
``--json`` makes every command that prints data print one JSON document (``watch``, ``events``: one per
line); a failure is then ``{"error": {"key": ..., "reason": ...}}`` on standard output, same exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import dmpd
from dmpctl.client import Client, DmpdError, NoDaemon, alive_tokens, claimed_twice, open_session
from dmpd.bus.payloads import TEACH_COLOURS, parse_start_words
from dmpd.bus.session import DEFAULT_ENDPOINT, Credentials, read_password_file
from dmpd.config import WorkspaceConfig

EPILOG = """\
examples:
  dmpctl status                               is the daemon up, what is the arm doing
  dmpctl teach wave                           record with the configured camera, learn, store "wave"
  dmpctl teach wave --source ~/rec/wave1 --overwrite
                                              learn from a recording directory (left/, right/, frames.csv)
  dmpctl teach wave --source left.mp4,right.mp4 --overwrite
                                              learn from a pair of videos (their own timestamps)
  dmpctl teach wave --source ~/rec/w1 --source ~/rec/w2 --overwrite
                                              one motion from several demonstrations
  dmpctl teach wave --source ~/rec/w1 --sample 254 264 8 8
                                              the ball is there in the first left frame (this teach)
  dmpctl cameras                              which cameras the daemon sees
  dmpctl list                                 the motion library
  dmpctl play wave --goal 0.4 0.1 0.3 --wait  play towards a goal, progress bar to the end
  dmpctl goal 0.42 0.05 0.3                   retarget the running motion
  dmpctl tau 5                                make it last 5 s
  dmpctl stop                                 smooth stop, then hold
  dmpctl ack                                  acknowledge a fault (after fixing its cause)
  dmpctl arm identify                         a 3 mm move on each axis and back: the arm's filter, servo
                                              lag and dead time measured, used and kept
  dmpctl obstacles 0.35,0.0,0.3               one point obstacle; `dmpctl obstacles` clears
  dmpctl watch --seconds 5                    live state
  dmpctl watch --json --count 100 > state.jsonl
  dmpctl events                               follow the daemon's events (Ctrl-C ends)
  dmpctl plot wave --goal 0.4 0.1 0.3 --tau 4 -o preview.png
                                              preview a play: from where the arm is, in the box
  dmpctl plot wave -o wave.png                demonstration vs reproduction, 3-D and per axis
  dmpctl runs                                 the plays recorded (run id, motion, start, outcome, file)
  dmpctl runs show 3f2a                       one run record: its outcome, counts, whether it is whole
  dmpctl runs get 3f2a -o run.mcap            copy a run record here (opens in Foxglove)
  dmpctl runs rm 3f2a                         remove a run record
  dmpctl plot --run 3f2a -o run.png           what the arm did: executed vs planned vs taught, per axis
                                              and 3-D, slowed, limited and faulted stretches marked
  dmpctl export wave -o wave.json             the motion and its demonstrations as JSON
  dmpctl import wave.json --name wave2        ... and back, under another name
  dmpctl recognize --source ~/rec/unknown     which stored motion is this?
  dmpctl rm wave2
  dmpctl play wave --start 0.3 -0.1 0.3 --tau 4
                                              approach a start point first, then play in 4 s
  dmpctl play place --queue                   blend into "place" before the running motion ends
  dmpctl play wave --goal 0.4 0.1 0.3 --tau 1 --dry-run
                                              the plan only: feasible?, duration, slowed where, peaks
  dmpctl play place --replace                 stop the running motion smoothly, then play "place"
                                              (a play while another runs is refused without either)
  dmpctl --connect tcp/192.168.0.10:7447 --json status
  dmpctl --connect tcp/192.168.10.1:7447 --user operator --password-file ~/.dmpd-pw status
                                              a cell: through its router, as the operator (docs/cell.md)
  dmpctl --prefix cell1/arm1/dmp --prefix cell1/arm2/dmp stop
                                              both arms of the cell, in turn, over one session
  dmpctl --prefix 'cell1/*/dmp' arms          the arms that are up, with their mode
  dmpctl --prefix 'cell1/*/dmp' watch         every arm of cell 1 at once, each line headed by its arm
  dmpctl --prefix 'cell1/*/dmp' events        (watch, events and status take wildcards and several
                                              --prefix, followed at once over one session)

exit codes: 0 ok, 1 error (or no daemon answering), 2 usage.
without dmpctl (PyPI zenoh-cli):
  zenoh --mode client --connect tcp/127.0.0.1:7447 put -k dmp/goal -v '[0.4,0.1,0.3]'
"""


BAR_FORMAT = "{desc} {bar} {n:3.0f}%{postfix}"
"""The progress bars of teach and play (tqdm puts ", " before a postfix itself)."""


class _Parser(argparse.ArgumentParser):
    """With ``--json`` anywhere on the command line a usage error is a JSON document on standard output too
    (``{"error": {"key": "usage", "reason"}}``, exit 2), so a program reading JSON never gets text."""

    json_errors = False

    def error(self, message: str) -> NoReturn:
        if _Parser.json_errors:
            print(json.dumps({"error": {"key": "usage", "reason": f"{self.prog}: {message}"}}), flush=True)
            raise SystemExit(2)
        super().error(message)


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


def _pixel(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number of pixels") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return v


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="print JSON instead of text"
    )
    p = _Parser(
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
    p.add_argument(
        "--prefix",
        action="append",
        metavar="PREFIX",
        help="key prefix of the daemon (its zenoh.prefix; default dmp, or $DMPCTL_PREFIX); "
        "repeat it to address several arms (in turn; watch, events and status follow them at once); "
        "watch, events, status and arms take a wildcard ('cell1/*/dmp': every arm of cell 1)",
    )
    env = os.environ.get
    p.add_argument("--user", default=env("DMPCTL_USER"), help="user name at the router (or $DMPCTL_USER)")
    p.add_argument(
        "--password-file",
        default=env("DMPCTL_PASSWORD_FILE"),
        metavar="FILE",
        help="file whose first line is the password (or $DMPCTL_PASSWORD_FILE)",
    )
    p.add_argument("--tls-ca", default=env("DMPCTL_TLS_CA"), metavar="PEM", help="the cell's CA certificate")
    p.add_argument("--tls-cert", default=env("DMPCTL_TLS_CERT"), metavar="PEM", help="your certificate")
    p.add_argument("--tls-key", default=env("DMPCTL_TLS_KEY"), metavar="PEM", help="your private key")
    p.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config underneath these options")
    p.add_argument(
        "--timeout",
        type=_positive,
        default=5.0,
        help="seconds to wait for a reply (default 5); a play not started by then is refused, never later",
    )
    p.add_argument("--json", action="store_true", default=False, help="print JSON instead of text")
    p.add_argument("--version", action="version", version=f"dmpctl {dmpd.__version__}")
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

    cmd("status", "mode, motion, progress, goal, robot link, limits and workspace")
    cmd(
        "arms",
        "the arms that are up (their alive tokens), with their mode",
        "The arms that are up under --prefix (a wildcard: 'cell1/*/dmp'; default '**': every prefix the "
        "bus lets you see), from their alive tokens, each with its mode, motion and Zenoh id.",
    )
    cmd("list", "the motion library")
    c = cmd("show", "one motion: its parameters and fit")
    c.add_argument("name")
    c = cmd(
        "teach",
        "record a demonstration, learn a motion and store it",
        "Record (camera, or a recording directory), track the ball, reconstruct in 3-D, learn, store.",
    )
    c.add_argument("name", help="motion name: letters, digits, '_' or '-', up to 64")
    c.add_argument(
        "--source",
        action="append",
        help='"camera" (default: the configured one), a recording directory or LEFT.mp4,RIGHT.mp4 on the '
        "daemon's machine, as an absolute path inside a directory of the daemon's teach.recording_roots "
        "(add one to its config, then `systemctl reload dmpd`; the live recordings and the shipped demo are "
        "always allowed); repeat it to learn one motion from several demonstrations",
    )
    c.add_argument("--seconds", type=_positive, help="live recording length (only with the live cameras)")
    c.add_argument("--overwrite", action="store_true", help="replace a stored motion of that name")
    g = c.add_mutually_exclusive_group()
    g.add_argument(
        "--sample",
        nargs=4,
        type=_pixel,
        metavar=("X", "Y", "W", "H"),
        help="a region inside the ball in the first left frame (pixels; `python -m dmpd.vision first-frame` "
        "draws a grid), for this teach only; by default the ball is found automatically",
    )
    g.add_argument(
        "--colour",
        "--color",
        choices=TEACH_COLOURS,
        metavar="NAME",
        help="the ball's colour, one of " + ", ".join(TEACH_COLOURS) + ": the automatic detection looks "
        "only for it (another ball in view, a coloured object that moves)",
    )
    c.add_argument(
        "--accept",
        action="store_true",
        help="store the motion even if its fit misses the tolerance (refused otherwise, exit 1 with the "
        "figures)",
    )
    c = cmd(
        "calibrate",
        "capture arm poses and stereo pairs for the camera-to-robot calibration",
        "The arm holds the ball in its gripper. For each pose: move the arm (teach pendant), the ball in "
        "view of both cameras, press Enter; the flange's pose the controller reports and one stereo pair "
        "are saved to DIR (poses.csv, left/, right/). Vary the tool's orientation by 20 degrees or more "
        "about two axes, so that the ball's offset from the flange can be estimated. Then: python -m "
        "dmpd.vision.calibrate robot --calibration CAL --points DIR/poses.csv --sample X,Y,W,H. The "
        "cameras are opened here, on this machine: not while the daemon records a live teach.",
    )
    c.add_argument("--cameras", required=True, help="camera:L,R (two devices), camera:N (side by side)")
    c.add_argument("--out", type=Path, required=True, help="new or empty directory")
    c.add_argument("--poses", type=int, default=12, help="how many poses (12; 6 at least, 24 better)")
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
    g = c.add_mutually_exclusive_group()
    g.add_argument(
        "--queue",
        action="store_true",
        help="blend in before the running motion ends, taking over its position and velocity",
    )
    g.add_argument(
        "--replace",
        action="store_true",
        help="stop the running motion smoothly, then play this one (without --replace or --queue a play "
        "while another runs is refused, naming that run)",
    )
    c.add_argument("--wait", action="store_true", help="show progress until the motion ends")
    c.add_argument(
        "--dry-run",
        action="store_true",
        help="nothing moves: the plan the generator would run (its own play code on a virtual clock, "
        "against the arm's kinematics): feasible or the first failure, the duration, where temporal "
        "coupling slows it, the peaks against the limits; exit 1 if it is not feasible",
    )
    c = cmd("goal", "retarget the running motion (and the next play)")
    for axis in "xyz":
        c.add_argument(axis, type=float, help=f"{axis} in metres (robot base frame)")
    c = cmd("tau", "change the duration of the running motion")
    c.add_argument("seconds", type=_positive)
    cmd("cameras", "the camera devices on the daemon's machine, and whether the configured ones open")
    cmd("stop", "smooth stop within the limits, then hold")
    cmd("ack", "acknowledge a fault so that playing is allowed again")
    c = cmd(
        "arm",
        "measure the arm: its Mxt filter, servo lag and dead time",
        "identify: from rest, a small move near where the arm is (each axis STEP towards the side of the "
        "workspace box it has room on, and back; within the limits), then the model its replies fit: "
        "the Mxt filter (POSE -> FPOSE), the servo lag and dead time (FPOSE -> FB_POSE). Once the data "
        "supports it, the feedback check and phase stopping use it and the daemon keeps it in its state "
        "directory (arm_model.json). Every motion played is identified the same way; this is the one to "
        "run first, when the configured robot.filter_ms / robot.servo_lag may be far off.",
    )
    c.add_argument("action", choices=["identify"], help="identify: move a little and measure")
    c.add_argument("--step", type=_positive, default=3.0, help="mm each axis moves (3..20, default 3)")
    c = cmd("obstacles", "set point obstacles (none given: clear them)")
    c.add_argument("points", nargs="*", type=_point, metavar="X,Y,Z")
    c = cmd("watch", "print the live state")
    c.add_argument("--seconds", type=_positive, help="stop after this long (default: until Ctrl-C)")
    c.add_argument("--count", type=int, help="stop after this many samples")
    c.add_argument("--rate", type=_positive, default=5.0, help="lines per second at most (default 5)")
    c = cmd("events", "follow the daemon's events: state changes, teach progress, refusals, faults")
    c.add_argument("--seconds", type=_positive, help="stop after this long (default: until Ctrl-C)")
    c.add_argument("--count", type=int, help="stop after this many events")
    c = cmd(
        "plot",
        "PNG of demonstration and reproduction, 3-D and per axis",
        "PNG of demonstration and reproduction, 3-D and per axis. With --goal, --tau or --from, the plan of "
        "that play instead (the dry run of `dmpctl play --dry-run`): from where the arm is now, in its real "
        "timing, where temporal coupling slows it, the joints against their ranges and the wrist "
        "singularity's margin; a goal a play would refuse is refused.",
    )
    c.add_argument("name", nargs="?", help="the motion (or --run)")
    c.add_argument("-o", "--output", help="PNG file (default NAME.png, or run-ID.png)")
    c.add_argument(
        "--run",
        metavar="ID",
        help="a recorded play instead: executed (encoders) vs commanded vs planned vs taught, per axis and "
        "3-D, with the slowed, limited and faulted stretches marked",
    )
    c.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "Z"), help="preview a play to this goal")
    c.add_argument("--tau", type=_positive, help="preview a play with this duration")
    c.add_argument(
        "--from",
        dest="start",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="plan from this point: approached first, as play --start does (default: where the arm is)",
    )
    c = cmd(
        "runs",
        "the run records: every play as an MCAP file (list, show, get, rm)",
        "The run records the daemon keeps: one MCAP file per play (every command sent, every reply of the "
        "controller, the DMP's state, the limiter, phase stopping, the events), under runs.path, the newest "
        "runs.keep. Foxglove and the mcap CLI open them; `dmpctl plot --run ID` draws one. ID may be the "
        "start of a run id when that names one run.",
    )
    c.add_argument("action", nargs="?", default="list", choices=("list", "show", "get", "rm"))
    c.add_argument("run_id", nargs="?", metavar="ID", help="a run id (show, get, rm)")
    c.add_argument("-o", "--output", help="get: the file to write (default: the record's own name)")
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
    """A recording directory (or ``LEFT,RIGHT`` videos) given relative to here, made absolute for the
    daemon."""
    if source is None or source == "camera":
        return source
    if "," in source:
        return ",".join(_source(part) or part for part in source.split(","))
    p = Path(source).expanduser()
    return str(p.resolve()) if p.exists() else source


def _sources(sources: list[str] | None) -> str | list[str] | None:
    if not sources:
        return None
    resolved = [_source(s) or s for s in sources]
    return resolved[0] if len(resolved) == 1 else resolved


def _safe(value: Any) -> str:
    """Text from the library or the daemon, safe on a terminal: control and format characters (escape
    sequences, carriage returns, bidirectional overrides) are shown escaped, never sent raw."""
    return "".join(
        c if c.isprintable() or c == " " else c.encode("unicode_escape").decode("ascii") for c in str(value)
    )


def _fmt_vec(v: Any) -> str:
    return "-" if v is None else "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _status_text(st: dict[str, Any]) -> str:
    gen = st.get("generator", {})
    lines = [
        f"dmpd {st['version']}  up {st['uptime']:.0f} s  {st.get('status', '')}",
        f"mode      {st['mode']}" + (f"  motion {st['motion']}" if st.get("motion") else ""),
    ]
    if st.get("progress") is not None:
        lines.append(f"progress  {100 * st['progress'] + 0.0:.0f}%")
    goal = _fmt_vec(st.get("goal"))
    if st.get("pending_goal") is not None and st.get("run_id") is None:
        goal += "  (pending: the next play without --goal goes there)"
    lim, ws = st.get("limits") or {}, st.get("workspace") or {}
    lines += [f"position  {_fmt_vec(st.get('x'))}  goal {goal}"]
    if lim:
        lines.append(
            f"limits    v {_fmt_gains(lim['velocity'])} m/s  a {_fmt_gains(lim['acceleration'])} m/s2"
            f"  j {_fmt_gains(lim['jerk'])} m/s3"
        )
    if ws:
        lines.append(f"workspace {_fmt_vec(ws['min'])} .. {_fmt_vec(ws['max'])}")
    if st.get("time_scale") is not None:
        lines.append(
            f"timing    tau {st['tau']:.2f} s  played at {st['time_scale']:.2f} "
            f"(tau_eff {st['tau_eff']:.2f} s)"
        )
    lines += [
        f"robot     {st['robot']['backend']} {st['robot']['host']}:{st['robot']['port']}"
        f"  link {st.get('link')}  cycle {1000 * st['robot']['cycle']:.1f} ms",
        _arm_text(st["robot"]),
        f"generator {'healthy' if gen.get('healthy') else 'NOT healthy'}  restarts {gen.get('restarts')}"
        + (f"  ({gen['error']})" if gen.get("error") else "")
        + (
            f"  failed starts {gen['failed_starts']}, next in {gen['next_start_in']:g} s"
            if gen.get("failed_starts") and gen.get("next_start_in") is not None
            else ""
        ),
        f"library   {_plural(st['store']['motions'], 'motion')} in {st['store']['path']}",
    ]
    if st.get("fault"):
        lines.append(f"FAULT     {st['fault']}  (fix it, then `dmpctl ack`)")
    return "\n".join(lines)


def _arm_text(robot: dict[str, Any]) -> str:
    """What the controller last reported: encoders, joints, TCount; how far it is from a healthy arm."""
    if robot.get("feedback_pose") is None:
        return "arm       no reply from the controller yet"
    joints = robot.get("joints") or []
    deg = "[" + ", ".join(f"{math.degrees(q):.1f}" for q in joints) + "]"
    text = (
        f"arm       encoders {_fmt_vec(robot['feedback_pose'][:3])} m  joints {deg} deg  "
        f"TCount {robot.get('tcount')}\n"
        f"          divergence {1000 * (robot.get('divergence') or 0.0):.2f} mm  "
        f"lag {1000 * (robot.get('lag') or 0.0):.2f} mm  replies missed {robot.get('replies_missed')}"
    )
    if robot.get("alarm"):
        text += f"\n          ALARM {robot['alarm']}"
    model = robot.get("model")
    if model:

        def ms(m: dict[str, Any]) -> str:
            return f"{m['filter_ms']:.1f} / {1000 * m['servo_lag']:.1f} / {1000 * m['dead_time']:.1f} ms"

        ident = model.get("identified")
        used = f"{ms(ident)} (confidence {ident['confidence']:.2f}); configured " if ident else ""
        configured = ms(model["configured"])
        text += f"\nmodel     {model['in_use']}: Mxt filter / servo lag / dead time {used}{configured}"
        for warning in model.get("configured_off") or []:
            text += f"\n          warning: {warning}"
    return text


def _identified_text(r: dict[str, Any]) -> str:
    """The model ``arm identify`` measured, against the configured one."""
    m, conf = r["model"], r["configured"]
    lines = [
        f"{'':<12} {'identified':>11} {'configured':>11}",
        f"{'Mxt filter':<12} {m['filter_ms']:>8.1f} ms {conf['filter_ms']:>8.1f} ms",
        f"{'servo lag':<12} {1000 * m['servo_lag']:>8.1f} ms {1000 * conf['servo_lag']:>8.1f} ms",
        f"{'dead time':<12} {1000 * m['dead_time']:>8.1f} ms {1000 * conf['dead_time']:>8.1f} ms",
        f"residual {100 * m['residual']:.1f} %, {m['samples']} cycles, travel {1000 * m['travel']:.1f} mm, "
        f"confidence {m['confidence']:.2f}",
        f"in use; kept in {r['kept']}",
    ]
    lines += [f"warning: {w}" for w in r.get("configured_off") or []]
    return "\n".join(lines)


def _cameras_text(r: dict[str, Any]) -> str:
    lines = [f"{'device':<14} {'open':<5} name"]
    for cam in r["cameras"]:
        lines.append(f"{cam['path']:<14} {'yes' if cam['accessible'] else 'NO':<5} {cam['name'] or '-'}")
    if not r["cameras"]:
        lines.append("(no /dev/video* devices on the daemon's machine)")
    lines.append(
        f"configured: camera.source {r['source']}" + (" (side by side)" if r["side_by_side"] else "")
    )
    for k in r["configured"]:
        lines.append(f"  {k['role']:<6} {k['device']} -> {k['path']}: {'ok' if k['ok'] else k['hint']}")
    return "\n".join(lines)


def _list_text(entries: list[dict[str, Any]]) -> str:
    if not entries:
        return "no motions; teach one: dmpctl teach NAME"
    rows = [f"{'name':<20} {'tau s':>6} {'bases':>5} {'rmse mm':>8} {'demos':>5}  created"]
    for e in entries:
        name = _safe(e.get("name"))
        if not e.get("ok"):
            rows.append(f"{name:<20} BROKEN: {_safe(e.get('error'))}")
            continue
        rmse = f"{1000 * e['rmse']:.2f}" if isinstance(e.get("rmse"), int | float) else "-"
        rows.append(
            f"{name:<20} {e['tau']:>6.2f} {e['n_bases']:>5} {rmse:>8} "
            f"{e.get('demonstrations', 0):>5}  {_safe(e.get('created', ''))}"
        )
    return "\n".join(rows)


def _show_text(doc: dict[str, Any]) -> str:
    m = doc["motion"]
    fit = m.get("fit", {})
    lines = [
        f"{_safe(m['name'])}  (schema {m['schema_version']}, created {_safe(m.get('created') or '-')})",
        f"source    {_safe(m.get('source') or '-')}",
        f"tau       {m['tau']:.3f} s   alpha {m['alpha']:.3f}",
        f"x0        {_fmt_vec(m['x0'])}",
        f"g         {_fmt_vec(m['g'])}",
        f"K         {_fmt_gains(m['K'])}   D {_fmt_gains(m['D'])}",
        f"bases     {len(m['basis']['centres'])} ({_safe(m['basis']['spacing'])} spacing)",
        f"demos     {len(doc.get('demonstrations', []))}",
    ]
    if fit:
        mm = {"rmse", "max_error", "tolerance"}  # stored in metres, read in millimetres
        lines.append(
            "fit       "
            + ", ".join(
                f"{_safe(k)} {1000 * v:.3f} mm"
                if k in mm and isinstance(v, float)
                else (f"{_safe(k)} {v:.4g}" if isinstance(v, float) else f"{_safe(k)} {_safe(v)}")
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
        bar_format=BAR_FORMAT,
        file=sys.stderr,
        disable=None,
    )


CELL_COMMANDS = ("watch", "events", "status", "arms")
"""Commands that take a wildcard --prefix and follow several arms at once over one session."""


def _is_pattern(prefix: str) -> bool:
    return any(c in prefix for c in "*$")


def _check_prefix(prefix: str) -> None:
    import zenoh

    try:
        zenoh.KeyExpr(f"{prefix}/status")
    except (zenoh.ZError, ValueError):
        raise UsageError(f"--prefix {prefix!r}: not a key expression (no empty chunk, no edge '/')") from None


def run(args: argparse.Namespace) -> int:
    doc: Any = None
    if args.command == "import":  # read the file before talking to anyone
        try:
            doc = json.loads(Path(args.file).read_text())
        except (OSError, ValueError) as e:
            raise DmpdError(f"{args.file}: cannot read a motion document ({e})") from None
    default = "**" if args.command == "arms" else os.environ.get("DMPCTL_PREFIX", "dmp")
    prefixes = args.prefix or [default]
    for prefix in prefixes:
        _check_prefix(prefix)
        if _is_pattern(prefix) and args.command not in CELL_COMMANDS:
            raise UsageError(
                f"--prefix {prefix}: a wildcard is for {', '.join(CELL_COMMANDS)}; {args.command} acts on "
                "one arm: name it (dmpctl arms lists them)"
            )
    credentials = _credentials(args)
    if args.command == "arms" or (
        args.command in CELL_COMMANDS and (len(prefixes) > 1 or any(map(_is_pattern, prefixes)))
    ):
        session = open_session(args.connect, credentials, args.zenoh_config)
        try:
            return _cell(session, prefixes, args)
        finally:
            session.close()
    with Client(
        args.connect,
        prefix=prefixes[0],
        timeout=args.timeout,
        credentials=credentials,
        config_file=args.zenoh_config,
    ) as first:
        status = 0
        for prefix in prefixes:
            c = first if prefix == prefixes[0] else first.arm(prefix)
            if len(prefixes) > 1 and not args.json:
                print(f"[{prefix}]")
            status = max(status, _run_one(c, args, doc))
        return status


def _cell(session: Any, patterns: list[str], args: argparse.Namespace) -> int:
    """watch, events, status or arms for every arm under ``patterns``, over one session: each line (each
    JSON document: its ``prefix``) says which arm it is about."""
    arms: dict[str, set[str]] = {}
    for pattern in patterns:
        arms |= alive_tokens(session, pattern, min(args.timeout, 2.0))
    if not arms:
        raise NoDaemon(
            f"no arm is up under {', '.join(patterns)} (nothing declares {patterns[0]}/alive/*); is "
            "--connect right, and does the router's policy let you see it?",
            "connect",
        )
    if args.command in ("watch", "events"):
        for arm, zids in arms.items():
            if len(zids) > 1:  # its lines may be anyone's: say so, and follow the rest
                print(f"dmpctl: {_safe(claimed_twice(arm, zids))}", file=sys.stderr)
        key = "state" if args.command == "watch" else "events"
        return _follow_arms(session, [f"{p}/{key}" for p in patterns], args)
    failed = 0
    out: dict[str, Any] = {}
    for arm in arms:
        try:
            c = Client(args.connect, arm, args.timeout, session=session)  # a second claimant: DmpdError
            st = c.status()
        except DmpdError as e:
            failed = 1
            out[arm] = {"error": {"key": e.key, "reason": e.reason}}
            if not args.json:
                print(f"{_safe(arm)}  {_safe(e)}", file=sys.stderr)
            continue
        if args.command == "arms":
            out[arm] = {"zid": c.daemon_zid, "mode": st["mode"], "motion": st.get("motion")}
            line = (
                f"{_safe(arm):<24} {_safe(st['mode']):<9} {_safe(st.get('motion') or '-'):<16} {c.daemon_zid}"
            )
        else:
            out[arm] = st
            line = "\n".join(f"{_safe(arm)}  {text}" for text in _status_text(st).splitlines())
        if not args.json:
            print(line)
    if args.json:
        print(json.dumps(out, indent=2))
    return failed


def _arm_of(key: str) -> str:
    """The arm's prefix of a ``<prefix>/state`` or ``<prefix>/events`` key."""
    return key.rsplit("/", 1)[0]


def _follow_arms(session: Any, keys: list[str], args: argparse.Namespace) -> int:
    """watch or events for several arms at once: one subscriber per key (wildcards allowed), each line
    headed by its arm, ``--rate`` per arm."""
    last: dict[str, float] = {}

    def line_of(arm: str, s: dict[str, Any]) -> str | None:
        if args.command == "watch":
            now = time.monotonic()
            if now - last.get(arm, 0.0) < 1.0 / args.rate:
                return None
            last[arm] = now
        if args.json:
            return json.dumps({"prefix": arm, **s})
        text = _state_line(s) if args.command == "watch" else _event_text(s)
        return f"{_safe(arm)}  {text}"

    count = _follow(session, keys, line_of, args)
    if args.command == "watch" and args.count is not None and count < args.count:
        print(f"dmpctl: only {count} state samples arrived", file=sys.stderr)
        return 1
    return 0


def _credentials(args: argparse.Namespace) -> Credentials | None:
    if args.password_file and not args.user:
        raise UsageError("--password-file: give --user too")
    if (args.tls_cert is None) != (args.tls_key is None):
        raise UsageError("--tls-cert and --tls-key go together")
    if not (args.user or args.tls_ca or args.tls_cert):
        return None
    try:
        password = read_password_file(args.password_file) if args.password_file else None
    except ValueError as e:
        raise DmpdError(str(e)) from None
    if args.user and password is None:
        raise UsageError("--user: give --password-file too (a password is never taken on the command line)")
    return Credentials(args.user, password, args.tls_ca, args.tls_cert, args.tls_key)


def _run_one(c: Client, args: argparse.Namespace, doc: Any) -> int:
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
    elif cmd == "cameras":
        r = c.cameras()
        _print(args, r, _cameras_text(r))
        if any(not k["ok"] for k in r["configured"]) and r["source"] == "live":
            return 1
    elif cmd == "stop":
        r = c.stop()
        _print(args, r, "stopping; the arm holds when at rest")
    elif cmd == "ack":
        r = c.ack()  # an error reply (still FAULT, with the reason) raises: exit 1
        cleared = f": {r['fault']}" if r.get("fault") else " (there was no fault)"
        _print(args, r, f"acknowledged{cleared}; mode {r.get('mode')}")
    elif cmd == "obstacles":
        c.obstacles(args.points)
        _print(
            args,
            {"obstacles": args.points},
            f"{len(args.points)} obstacle(s)" if args.points else "obstacles cleared",
        )
    elif cmd == "watch":
        return _watch(c, args)
    elif cmd == "events":
        return _events(c, args)
    elif cmd == "plot":
        return _plot_run(c, args) if args.run is not None else _plot(c, args)
    elif cmd == "runs":
        return _runs(c, args)
    elif cmd == "calibrate":
        return _calibrate(c, args)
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
    elif cmd == "arm":
        r = c.identify_arm(args.step / 1000.0, timeout=max(args.timeout, 120.0))
        _print(args, r, _identified_text(r))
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
        if e.get("source") != "teach" or e.get("name") != args.name:
            return
        if e.get("stage") == "countdown" and not args.json:  # the demonstrator reads this, bar or not
            print(f"\r{e.get('message')}", file=sys.stderr, flush=True)
        if bar is not None:
            p = e.get("progress")
            if isinstance(p, int | float):
                bar.n = 100 * p
                bar.set_postfix_str(str(e.get("message", ""))[:40], refresh=True)

    sub = c.subscribe(c.keys.events, on_event)
    try:
        r = c.teach(
            args.name,
            _sources(args.source),
            args.seconds,
            args.overwrite,
            sample=args.sample,
            colour=args.colour,
            accept=args.accept,
        )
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
        f"{r['n_bases']} bases, fit RMSE {rmse}"
        + (" (misses the tolerance; stored with --accept)" if r.get("accepted") else ""),
    )
    if not args.json:
        for w in r.get("warnings") or []:
            print(f"warning {w}", file=sys.stderr)
    return 0


def _play(c: Client, args: argparse.Namespace) -> int:
    start: Any = None
    if args.start:
        try:
            start = parse_start_words(args.start)
        except ValueError as e:
            raise UsageError(f"--start: {e}") from None
    if args.queue and start is not None:
        raise UsageError("--queue: a queued motion starts where the running one is; drop --start")
    if args.dry_run:
        if args.wait or args.queue or args.replace:
            raise UsageError("--dry-run: nothing plays, so no --wait, --queue or --replace")
        report = c.dry_run(args.name, goal=args.goal, tau=args.tau, start=start)
        _print(args, report, _plan_text(report))
        return 0 if report["feasible"] else 1
    play_args = {
        "goal": args.goal,
        "tau": args.tau,
        "start": start,
        "queue": args.queue,
        "replace": args.replace,
    }
    if not args.wait:
        r = c.play(args.name, **play_args)
        _print(
            args,
            r,
            f"playing {r['motion']} (run {r['run_id']}, {r['expected_duration']:.2f} s"
            + (f", goal {_fmt_vec(r['goal'])}" if r.get("goal") is not None else "")
            + (f", replacing run {r['replaced']} after a smooth stop" if r.get("replaced") else "")
            + (f", queued after run {r['queued_after']}" if r.get("queued_after") else "")
            + ")",
        )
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


def _plan_text(r: dict[str, Any]) -> str:
    """A dry run's report for a person: the verdict, the duration, the slowing, the peaks."""
    if r.get("cycles") is None:  # refused before it was planned (a goal outside the box, ...)
        return f"{r['motion']}: not feasible: {r['reason']}"
    verdict = "feasible" if r["feasible"] else f"NOT feasible: {r['reason']}"
    lines = [f"{r['motion']}: {verdict}", f"  duration {r['duration_s']:.2f} s from {_fmt_vec(r['from'])}"]
    if r.get("goal") is not None:
        lines[-1] += f" to {_fmt_vec(r['goal'])} (tau {r['tau']:g} s)"
    ts = r["time_scale"]
    slowed = ", ".join(f"{a:.2f}-{b:.2f} s (r {m:.2f})" for a, b, m in r["slowed"]) or "nowhere"
    lines.append(
        f"  time scale lowest {ts['min']:.2f} at {ts['t']:.2f} s {_fmt_vec(ts['at'])}; slowed {slowed}"
    )
    for name, unit in (("velocity", "m/s"), ("acceleration", "m/s^2"), ("jerk", "m/s^3")):
        c = r["cartesian"][name]
        peaks = " ".join(f"{p:.3g}/{lim:.3g}" for p, lim in zip(c["peak"], c["limit"], strict=True))
        lines.append(f"  {name:<12} peak/limit x y z: {peaks} {unit}")
    j = r["joints"]
    speeds = " ".join(
        f"{p:.0f}/{lim:.0f}" for p, lim in zip(j["peak_speed_deg_s"], j["speed_limit_deg_s"], strict=True)
    )
    lines.append(f"  joint speed peak/limit J1-J6: {speeds} deg/s")
    lines.append(
        f"  |J5| at least {j['min_abs_j5_deg']:.1f} deg (margin {j['singularity_margin_deg']:g} deg)"
    )
    if r.get("from_moving"):
        lines.append("  (planned from the arm's pose now, as if at rest: it is moving)")
    return "\n".join(lines)


def _follow(
    session: Any,
    keys: list[str],
    line_of: Callable[[str, dict[str, Any]], str | None],
    args: argparse.Namespace,
) -> int:
    """Print ``line_of(arm, sample)`` for each JSON sample on ``keys`` (None: skip it) until ``--seconds``,
    ``--count`` lines or Ctrl-C; the number of lines printed. ``arm`` is the sample's key without its last
    chunk. A reader gone (``| head``) ends the command quietly (BrokenPipeError, handled in main)."""
    done = threading.Event()
    lock = threading.Lock()  # the subscribers' threads print; one line at a time
    count = 0
    broken = False

    def on_sample(sample: Any) -> None:
        nonlocal count, broken
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if not isinstance(data, dict):
            return
        with lock:
            if done.is_set() or (text := line_of(_arm_of(str(sample.key_expr)), data)) is None:
                return
            try:
                print(text, flush=True)
            except BrokenPipeError:
                broken = True
                done.set()
                return
            count += 1
            if args.count is not None and count >= args.count:
                done.set()

    subs = [session.declare_subscriber(key, on_sample) for key in keys]
    try:
        done.wait(args.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        done.set()
        for sub in subs:
            sub.undeclare()
    if broken:
        raise BrokenPipeError
    return count


def _state_line(s: dict[str, Any]) -> str:
    p = s.get("progress")
    pct = f"{100 * p + 0.0:5.1f}%" if isinstance(p, int | float) else "     -"
    return (
        f"{_safe(s.get('mode', '?')):<9} {_safe(s.get('motion') or '-'):<16} {pct}  x {_fmt_vec(s.get('x'))}"
        f"  goal {_fmt_vec(s.get('goal'))}"
    )


def _watch(c: Client, args: argparse.Namespace) -> int:
    last = [0.0]

    def line_of(arm: str, s: dict[str, Any]) -> str | None:
        now = time.monotonic()
        if now - last[0] < 1.0 / args.rate:
            return None
        last[0] = now
        return json.dumps(s) if args.json else _state_line(s)

    count = _follow(c.session, [c.keys.state], line_of, args)
    if args.count is not None and count < args.count:
        print(f"dmpctl: only {count} state samples arrived", file=sys.stderr)
        return 1
    return 0


def _event_text(e: dict[str, Any]) -> str:
    """One event as a line: time, level, source, message, then the extras that say more."""
    said = e.get("time")  # when the sender said it (an older daemon's events carry none: when it arrived)
    when = float(said) if isinstance(said, int | float) and not isinstance(said, bool) else time.time()
    stamp = time.strftime("%H:%M:%S", time.localtime(when)) + f".{int(when * 1000) % 1000:03d}"
    skip = {"level", "source", "message", "version", "context", "time"}  # context: already in the message
    extra = "  ".join(f"{k}={v}" for k, v in e.items() if k not in skip and v is not None)
    head = f"{stamp} {e.get('level', '?')!s:<7} {e.get('source', '?')!s:<9} {e.get('message', '')}"
    return head + (f"  [{extra}]" if extra else "")


def _events(c: Client, args: argparse.Namespace) -> int:
    _follow(c.session, [c.keys.events], lambda _, e: json.dumps(e) if args.json else _event_text(e), args)
    return 0


def _runs_text(listing: dict[str, Any]) -> str:
    runs = listing.get("runs") or []
    if not runs:
        return f"no run records in {listing.get('path')}" + (
            "" if listing.get("recording") else " (runs.record: off)"
        )
    lines = [f"{'run':14} {'motion':16} {'start':19} {'s':>7} {'outcome':11} file"]
    for r in runs:
        start = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r.get("start") or 0))
        outcome = str(r.get("outcome"))
        if r.get("run_id") == listing.get("writing"):
            outcome = "recording"
        lines.append(
            f"{_safe(r.get('run_id')):14} {_safe(r.get('motion')):16} {start:19} "
            f"{r.get('duration') or 0:7.2f} {outcome:11} {_safe(r.get('file'))}"
        )
    lines.append(f"({len(runs)} kept in {listing.get('path')}, the newest {listing.get('keep')})")
    return "\n".join(lines)


def _run_text(r: dict[str, Any]) -> str:
    lines = [f"run {_safe(r.get('run_id'))}: {_safe(r.get('motion'))}, {r.get('outcome')}"]
    start = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r.get("start") or 0))
    lines.append(f"  started {start}, {r.get('duration') or 0:.2f} s")
    if r.get("final_error") is not None:
        lines.append(f"  final error {1000 * r['final_error']:.3f} mm")
    for k in ("reason", "fault", "why"):
        if r.get(k):
            lines.append(f"  {k}: {_safe(r[k])}")
    whole = "whole" if r.get("complete") else f"cut short ({_safe(r.get('read_error'))})"
    lines.append(f"  file {_safe(r.get('path'))} ({(r.get('bytes') or 0) / 1024:.0f} KiB, {whole})")
    counts = r.get("messages") or {}
    if counts:
        lines.append("  " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return "\n".join(lines)


def _runs(c: Client, args: argparse.Namespace) -> int:
    if args.action != "list" and not args.run_id:
        raise UsageError(f"runs {args.action}: name the run (dmpctl runs lists them)")
    if args.action == "list":
        listing = c.runs()
        _print(args, listing, _runs_text(listing))
    elif args.action == "show":
        r = c.run(args.run_id)
        _print(args, r, _run_text(r))
    elif args.action == "get":
        r = c.run(args.run_id)
        out = Path(args.output or r["file"])
        out.write_bytes(c.run_file(r["run_id"]))
        _print(args, {"run_id": r["run_id"], "file": str(out)}, f"wrote {out}")
    else:
        r = c.remove_run(args.run_id)
        _print(args, {"removed": r.get("run_id", args.run_id), "event": r}, f"removed run {args.run_id}")
    return 0


def _plot_run(c: Client, args: argparse.Namespace) -> int:
    import io

    from dmpctl.plot import plot_run
    from dmpd.learn import Demonstration
    from dmpd.motion import Motion
    from dmpd.runs import read_run

    if args.name is not None or args.goal is not None or args.tau is not None or args.start is not None:
        raise UsageError(
            "plot --run ID draws a recorded play: no motion name, --goal, --tau or --from with it"
        )
    summary = c.run(args.run)
    if summary.get("outcome") == "refused":
        run_id, name = summary["run_id"], summary.get("motion")
        raise DmpdError(
            f"run {run_id} was refused before anything moved ({summary.get('reason')}): nothing to draw; "
            f"`dmpctl runs show {run_id}` shows it, `dmpctl plot {name}` the motion"
        )
    run = read_run(io.BytesIO(c.run_file(summary["run_id"])))
    motion = demos = None
    if "motion.json" in run.attachments:
        try:
            motion = Motion.from_dict(json.loads(run.attachments["motion.json"]))
        except (ValueError, TypeError, KeyError):
            motion = None
    if motion is not None:  # the demonstrations, if the library still has that motion
        with contextlib.suppress(DmpdError):
            doc = c.export(motion.name)
            demos = [Demonstration(d["t"], d["x"]) for d in doc.get("demonstrations", [])]
    out = plot_run(run, args.output or f"run-{summary['run_id']}.png", motion=motion, demonstrations=demos)
    marks = out[1]
    _print(
        args,
        {"plot": str(out[0]), "run_id": summary["run_id"], "complete": run.complete, **marks},
        f"wrote {out[0]}" + ("" if run.complete else " (the record is cut short: drawn up to its end)"),
    )
    return 0


def _plot(c: Client, args: argparse.Namespace) -> int:
    if args.name is None:
        raise UsageError("plot: name a motion, or --run ID for a recorded play")
    from dmpctl.plot import plot_motion, plot_plan
    from dmpd.learn import Demonstration
    from dmpd.motion import Motion, check_playable

    doc = c.export(args.name)
    try:
        motion = check_playable(Motion.from_dict(doc.get("motion")))
        demos = [
            Demonstration(d["t"], d["x"], source=str(d.get("source") or ""))
            for d in doc.get("demonstrations", [])
        ]
    except (ValueError, TypeError, KeyError) as e:
        raise DmpdError(f"{args.name}: cannot plot this motion: {e}") from None
    st = c.status()
    ws = st["workspace"]
    lo, hi = ws["min"], ws["max"]
    output = args.output or f"{args.name}.png"
    if args.goal is None and args.tau is None and args.start is None:
        out = plot_motion(motion, demos, output, workspace=(lo, hi))
        _print(args, {"plot": str(out), "motion": args.name, "from": None}, f"wrote {out}")
        return 0
    if args.goal is not None and not WorkspaceConfig(tuple(lo), tuple(hi)).contains(args.goal):
        # the same check as the play's: what would be refused is not drawn as if it would happen
        raise DmpdError(
            f"goal {args.goal} is outside the workspace box {lo} .. {hi}; a play would refuse it", "goal"
        )
    # the plan a play would run, from where the arm is (--from: approached first), as the generator plays it
    plan = c.dry_run(args.name, goal=args.goal, tau=args.tau, start=args.start, trajectory=True)
    if plan.get("trajectory") is None:  # refused before it was planned
        raise DmpdError(f"{args.name}: no plan: {plan['reason']}", "plan")
    out = plot_plan(motion, plan, output, workspace=(lo, hi))
    verdict = "feasible" if plan["feasible"] else f"NOT feasible: {plan['reason']}"
    _print(
        args,
        {
            "plot": str(out),
            "motion": args.name,
            "from": plan["from"],
            "feasible": plan["feasible"],
            "duration_s": plan["duration_s"],
            "reason": plan["reason"],
        },
        f"wrote {out}: the plan from {_fmt_vec(plan['from'])}, {plan['duration_s']:.2f} s, {verdict}",
    )
    return 0


def _calibrate(c: Client, args: argparse.Namespace) -> int:
    from dmpctl.calibrate import capture_poses

    if args.poses < 4:
        raise UsageError("--poses: at least 4 (12 or more for the ball's offset)")

    def ready(k: int) -> None:
        print(
            f"pose {k + 1}/{args.poses}: move the arm, ball in view of both cameras, then Enter",
            file=sys.stderr,
        )
        if sys.stdin.readline() == "":
            raise DmpdError(f"standard input ended after {k} poses", "stdin")

    n = capture_poses(c, args.cameras, args.out, args.poses, ready, lambda m: print(m, file=sys.stderr))
    _print(
        args,
        {"poses": n, "points": str(args.out / "poses.csv")},
        f"wrote {n} poses to {args.out / 'poses.csv'}; next: python -m dmpd.vision.calibrate robot "
        f"--calibration CALIBRATION --points {args.out / 'poses.csv'} --sample X,Y,W,H",
    )
    return 0


def _import(c: Client, args: argparse.Namespace, doc: Any) -> int:
    if not isinstance(doc, dict):
        raise DmpdError(f"{args.file}: not a motion document (expected a JSON object)")
    inner = doc.get("motion", doc)
    name = args.name or (inner.get("name") if isinstance(inner, dict) else None)
    if not isinstance(name, str) or not name:
        raise DmpdError(f"{args.file}: the document names no motion; pass --name")
    c.import_(doc, name, overwrite=args.overwrite)  # the daemon refuses to replace a motion without it
    _print(args, {"imported": name}, f"imported {name}")
    return 0


def _fail(args: argparse.Namespace, key: str | None, reason: str) -> None:
    """A failure: with --json a JSON document on standard output, else a line on standard error."""
    if getattr(args, "json", False):
        print(json.dumps({"error": {"key": key, "reason": reason}}), flush=True)
    else:
        print(f"dmpctl: {_safe(key) + ': ' if key else ''}{_safe(reason)}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    _Parser.json_errors = "--json" in (sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UsageError as e:
        if args.json:
            _fail(args, "usage", str(e))
            return 2
        parser.error(str(e))  # exits 2
    except BrokenPipeError:
        # the reader went away (`dmpctl export wave | head`): not an error worth a word
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except DmpdError as e:
        _fail(args, e.key, e.reason)
    except (KeyError, TypeError, AttributeError, ValueError) as e:  # a reply unlike the daemon's
        _fail(args, None, f"malformed reply from the daemon ({type(e).__name__}: {_safe(e)})")
    except OSError as e:
        _fail(args, getattr(e, "filename", None) and str(e.filename), e.strerror or str(e))
    except KeyboardInterrupt:
        print("dmpctl: interrupted", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
