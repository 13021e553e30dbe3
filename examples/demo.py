"""``make demo``: the whole story on the simulated controller, in well under a minute.

A program that uses both packages (it drives the daemon through the ``dmpctl`` client API, as any other
program would), so it lives beside them, not in the daemon's package: ``python examples/demo.py``.

1. start ``dmpd-melfa-sim`` (the simulated MELFA controller over real MXT UDP on loopback) and ``dmpd`` with
   the melfa backend pointing at it, a temporary motion library and config, as subprocesses;
2. teach a motion from the recording shipped with the package (tracker -> stereo -> learner -> store);
3. play it from the demonstration's start (approached first), retargeted halfway by a put on ``dmp/goal``;
   then once more FAST_FACTOR times faster than taught, its peak speed beyond the velocity limit: temporal
   coupling slows the DMP's own time, so the arm plays the reproduction's path within the limits;
4. print a summary from the state stream: fit error, duration, final error to the new goal, limits kept,
   the fast play's distance from its reproduction and its time scaling;
5. write the plots (demonstration, reproduction, what the arm was commanded) to ``out/demo.png`` and
   ``out/demo_fast.png`` (the fast play's reproduction and played path on top of each other);
6. shut everything down cleanly, on success, on failure and on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml

START_TIMEOUT = 30.0
NEW_GOAL = (0.40, 0.05, 0.36)
RETARGET_AT = 0.4
"""Progress of the motion at which the goal is changed."""
FAST_FACTOR = 3.0
"""The second play runs at tau / FAST_FACTOR: about 2x the velocity limit at the taught peak."""
ACC_WINDOW = 5
"""State samples (about 20 ms apart) over which the acceleration check differentiates the velocity."""


class DemoError(RuntimeError):
    """A step of the demo failed; the message says which and why."""


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def _process(name: str, argv: list[str], log: Path | None) -> Iterator[subprocess.Popen[str]]:
    """A child process, stopped by SIGTERM (SIGKILL after 5 s) however the block ends."""
    out: TextIO | int = open(log, "w") if log is not None else subprocess.PIPE  # noqa: SIM115 (closed below)
    # its own session: Ctrl-C reaches the demo only, which then stops the daemon (smoothly) before the
    # controller it talks to, instead of every process at once
    proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                print(f"demo: {name} ignores SIGTERM, killing it", file=sys.stderr)
                proc.kill()
                proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        if not isinstance(out, int):
            out.close()


def _start_sim(stack: ExitStack) -> int:
    sim = stack.enter_context(
        _process(
            "dmpd-melfa-sim", [sys.executable, "-m", "dmpd.robot.simserver", "--port", "0", "--loop"], None
        )
    )
    assert sim.stdout is not None
    line = sim.stdout.readline()
    if "listening on" not in line:
        raise DemoError(f"dmpd-melfa-sim did not start: {line.strip() or 'no output'}")
    port = int(line.rsplit(":", 1)[1])
    threading.Thread(target=lambda: sim.stdout.read(), daemon=True).start()  # keep its pipe drained
    return port


def _connect(endpoint: str, daemon: subprocess.Popen[str], log: Path) -> Any:
    from dmpctl.client import Client, NoDaemon

    deadline = time.monotonic() + START_TIMEOUT
    while True:
        if daemon.poll() is not None:
            raise DemoError(f"dmpd exited with {daemon.returncode}:\n{log.read_text()}")
        try:
            return Client(endpoint, timeout=10.0)
        except NoDaemon:
            if time.monotonic() > deadline:
                raise DemoError(
                    f"dmpd did not come up within {START_TIMEOUT:g} s:\n{log.read_text()}"
                ) from None
            time.sleep(0.1)  # the daemon is starting: nothing to wait on but its port


def _wait_generator(client: Any) -> None:
    with client.events() as q:
        if client.status()["generator"]["healthy"]:
            return
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            try:
                e = q.get(timeout=1.0)
            except queue.Empty:
                continue
            if e.get("message") == "generator running":
                return
            if e.get("source") == "generator" and e.get("level") == "error":
                print(f"  generator: {e['message']}")
        raise DemoError("the generator did not start (see the messages above)")


def run(out_dir: Path, keep: Path | None = None) -> dict[str, Any]:
    """The demo; returns the summary. Everything started is stopped before it returns or raises."""
    from dmpctl.plot import plot_motion
    from dmpd.config import Config
    from dmpd.learn import Demonstration
    from dmpd.motion import Motion
    from dmpd.vision import demo_recording

    limits = Config().limits
    workspace = Config().workspace
    with ExitStack() as stack:
        tmp = (
            Path(keep)
            if keep
            else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dmpd-demo-")))
        )
        tmp.mkdir(parents=True, exist_ok=True)
        print("1. starting dmpd-melfa-sim (simulated MELFA controller, MXT over UDP) ...")
        sim_port = _start_sim(stack)
        zport = _free_port()
        endpoint = f"tcp/127.0.0.1:{zport}"
        config = tmp / "dmpd.yaml"
        config.write_text(
            yaml.safe_dump(
                {
                    "zenoh": {"listen": [endpoint]},
                    "store": {"path": str(tmp / "motions")},
                    # the simulator is an ordinary process on a possibly busy PC, which can stall it for
                    # tens of ms; a real controller answers within a millisecond (default 0.05 s)
                    "robot": {"backend": "melfa", "host": "127.0.0.1", "port": sim_port, "lost_after": 0.25},
                }
            )
        )
        log = tmp / "dmpd.log"
        print(f"   controller on udp/127.0.0.1:{sim_port}; starting dmpd on {endpoint} (log {log}) ...")
        daemon = stack.enter_context(
            _process("dmpd", [sys.executable, "-m", "dmpd.service", "--config", str(config)], log)
        )
        client = _connect(endpoint, daemon, log)
        stack.callback(client.close)
        _wait_generator(client)

        print(f"2. teaching 'demo' from the shipped recording {demo_recording()} ...")
        shown = {"stage": ""}

        def on_teach(e: dict[str, Any]) -> None:
            if e.get("source") == "teach" and e.get("stage") != shown["stage"]:
                shown["stage"] = e.get("stage", "")
                print(f"   {e.get('stage', ''):>6}: {e.get('message')}")

        sub = client.subscribe(client.keys.events, on_teach)
        try:
            taught = client.teach("demo", str(demo_recording()), overwrite=True, timeout=120)
        finally:
            sub.undeclare()
        fit = taught["fit"]
        print(
            f"   learned: {taught['samples']} samples, {taught['n_bases']} bases, fit RMSE "
            f"{1000 * fit['rmse']:.2f} mm, duration {taught['duration']:.2f} s"
        )

        print(
            f"3. playing 'demo'; at {100 * RETARGET_AT:.0f}% a Zenoh put on dmp/goal retargets it "
            f"to {NEW_GOAL}"
        )
        states: list[dict[str, Any]] = []
        retarget = {"sent": None}

        def on_state(s: dict[str, Any]) -> None:
            states.append(s)
            p = s.get("progress")
            if (
                retarget["sent"] is None
                and s.get("mode") == "PLAYING"
                and isinstance(p, float)
                and p >= RETARGET_AT
            ):
                client.session.put(client.keys.goal, json.dumps(list(NEW_GOAL)))  # what `zenoh put` does
                retarget["sent"] = s.get("t")

        doc = client.export("demo")
        motion = Motion.from_dict(doc["motion"])
        # start where the demonstration started (approached first), so the played path is comparable
        reply, end = client.play_and_follow("demo", on_state=on_state, start=motion.x0.tolist())
        run_id = reply["run_id"]
        if retarget["sent"] is None:
            raise DemoError("the motion ended before the retarget point")

        fast_tau = float(motion.tau) / FAST_FACTOR
        fast_states: list[dict[str, Any]] = []
        # to the taught goal (the goal put above would otherwise be this play's default goal too)
        fast_reply, _ = client.play_and_follow(
            "demo",
            on_state=fast_states.append,
            start=motion.x0.tolist(),
            goal=motion.g.tolist(),
            tau=fast_tau,
        )
        fast = _fast_summary(motion, fast_tau, fast_states, fast_reply["run_id"], limits)
        print(
            f"   then at tau {fast_tau:.2f} s (taught peak {fast['taught_peak_over_limit']:.1f}x the "
            f"velocity limit): time scale down to {fast['min_time_scale']:.2f}, path within "
            f"{fast['path_vs_reproduction_mm']:.2f} mm of its reproduction"
        )

        run = [s for s in states if s.get("run_id") == run_id]
        playing = [s for s in run if s["mode"] in ("PLAYING", "SETTLING")]
        t = np.array([s["t"] for s in run])
        v = np.array([s["v"] for s in run])
        cmd = np.array([s["cmd"] for s in playing])
        # mean acceleration over ACC_WINDOW samples: never above the limit if every cycle is within it, and
        # the samples' timestamps (taken when published) jitter too little to matter over that span
        k = ACC_WINDOW
        acc = np.abs((v[k:] - v[:-k]) / (t[k:] - t[:-k])[:, None]) if len(t) > k else np.zeros((0, 3))
        max_v = np.abs(v).max(axis=0)
        max_a = acc.max(axis=0) if len(acc) else np.zeros(3)
        final = np.array(states[-1]["cmd"])
        inside = bool(
            np.all(cmd >= np.array(workspace.min) - 1e-9) and np.all(cmd <= np.array(workspace.max) + 1e-9)
        )
        summary = {
            "fit_rmse_mm": 1000 * fit["rmse"],
            "motion_duration_s": taught["duration"],
            "run_duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "final_error_to_new_goal_mm": 1000 * float(np.linalg.norm(final - np.array(NEW_GOAL))),
            "generator_final_error_mm": 1000 * float(end.get("final_error") or 0.0),
            "max_velocity": max_v.tolist(),
            "max_mean_acceleration_100ms": max_a.tolist(),
            "velocity_within_limits": bool(np.all(max_v <= np.array(limits.velocity) * (1 + 1e-9))),
            "acceleration_within_limits": bool(np.all(max_a <= np.array(limits.acceleration) * (1 + 1e-6))),
            "inside_workspace": inside,
            "state_samples": len(run),
            "fast": {k: v for k, v in fast.items() if not k.startswith("_")},
        }

        print("4. summary (from the dmp/state stream)")
        print(f"   fit error (RMSE)          {summary['fit_rmse_mm']:.2f} mm")
        print(
            f"   duration                  motion {summary['motion_duration_s']:.2f} s, run "
            f"{summary['run_duration_s']:.2f} s (approach, play, settle)"
        )
        print(f"   final error to new goal   {summary['final_error_to_new_goal_mm']:.2f} mm")
        print(
            f"   max |v| per axis          {_fmt(max_v)} m/s   (limit {_fmt(limits.velocity)}) "
            f"{'ok' if summary['velocity_within_limits'] else 'EXCEEDED'}"
        )
        print(
            f"   max |dv/dt| (100 ms)      {_fmt(max_a)} m/s^2 (limit {_fmt(limits.acceleration)}) "
            f"{'ok' if summary['acceleration_within_limits'] else 'EXCEEDED'}"
        )
        print(f"   workspace box             {'respected' if inside else 'LEFT'}")

        demos = [Demonstration(d["t"], d["x"]) for d in doc["demonstrations"]]
        t_play = np.array([s["t"] for s in playing])
        png = plot_motion(
            motion,
            demos,
            out_dir / "demo.png",
            goal=NEW_GOAL,
            played=(t_play - t_play[0], cmd) if len(t_play) else None,
            title=f"dmpd demo: '{motion.name}' taught from the shipped recording, retargeted at "
            f"{100 * RETARGET_AT:.0f}% to {list(NEW_GOAL)}",
        )
        fast_png = _plot_fast(out_dir / "demo_fast.png", fast, limits)
        (out_dir / "demo_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(f"5. wrote {png}, {fast_png} and {out_dir / 'demo_summary.json'}")
        print("6. shutting down (dmpd stops the arm smoothly and ends the MXT session) ...")
    return summary


def _fast_summary(motion: Any, tau: float, states: list[dict[str, Any]], run_id: str, limits: Any) -> dict:
    """The fast play against its own unconstrained reproduction (from the dmp/state stream)."""
    from dmpd.learn import reproduce
    from dmpd.testing.synthetic import distance_to_path

    run = [s for s in states if s.get("run_id") == run_id and s["mode"] in ("PLAYING", "SETTLING")]
    if not run:
        raise DemoError("the fast play sent no state")
    cmd = np.array([s["cmd"] for s in run])
    roll = reproduce(motion, tau=tau, dt=0.0005, duration=3 * tau)
    speed = np.linalg.norm([s["v"] for s in run], axis=1)
    # while moving (the time scale starts from 0 at rest and rises within the jerk budget)
    scales = [
        s["time_scale"]
        for s, v in zip(run, speed, strict=True)
        if s.get("time_scale") and v > 0.2 * speed.max()
    ]
    return {
        "tau": tau,
        "taught_peak_over_limit": float(np.abs(roll.xd).max() / max(limits.velocity)),
        "played_duration_s": float(run[-1]["t"] - run[0]["t"]),
        "min_time_scale": float(min(scales)) if scales else 1.0,
        "path_vs_reproduction_mm": float(1000 * distance_to_path(cmd, roll.x).max()),
        "_cmd": cmd,
        "_t": np.array([s["t"] for s in run]) - run[0]["t"],
        "_roll": roll,
    }


def _plot_fast(path: Path, fast: dict[str, Any], limits: Any) -> Path:
    """The fast play: its reproduction and the played path on top of each other (3-D and per axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    roll, cmd, t = fast["_roll"], fast["_cmd"], fast["_t"]
    fig = plt.figure(figsize=(12, 6), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.2, 1))
    ax3d = fig.add_subplot(grid[:, 0], projection="3d")
    ax3d.plot(*roll.x.T, lw=3, color="tab:blue", alpha=0.5, label="reproduction (unconstrained, tau)")
    ax3d.plot(*cmd.T, ls="none", marker=".", ms=3, color="tab:red", label="played (commanded, 50 Hz)")
    ax3d.set_xlabel("x (m)")
    ax3d.set_ylabel("y (m)")
    ax3d.set_zlabel("z (m)")
    ax3d.legend(loc="upper left")
    for i, name in enumerate("xyz"):
        ax = fig.add_subplot(grid[i, 1])
        ax.plot(roll.t, roll.x[:, i], color="tab:blue", alpha=0.6, label="reproduction at tau")
        ax.plot(t, cmd[:, i], ls="none", marker=".", ms=3, color="tab:red", label="played (slowed)")
        ax.set_ylabel(f"{name} (m)")
        if i == 0:
            ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("t (s)")
    fig.suptitle(
        f"faster than the limits: tau {fast['tau']:.2f} s, taught peak {fast['taught_peak_over_limit']:.1f}x "
        f"the velocity limit {max(limits.velocity):g} m/s; played in {fast['played_duration_s']:.2f} s "
        f"(time scale down to {fast['min_time_scale']:.2f}), path within "
        f"{fast['path_vs_reproduction_mm']:.2f} mm of the reproduction",
        fontsize=10,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(v: Any) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python examples/demo.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="out", help="directory for the plot and the summary (default out/)")
    p.add_argument("--keep", metavar="DIR", help="keep the config, library and daemon log in DIR")
    args = p.parse_args(argv)
    started = time.monotonic()
    try:
        summary = run(Path(args.out), Path(args.keep) if args.keep else None)
    except KeyboardInterrupt:
        print("\ndemo: interrupted; everything it started is stopped", file=sys.stderr)
        return 130
    except Exception as e:  # the demo's promise: a message, never a traceback, everything stopped
        print(f"demo: failed: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    ok = (
        summary["velocity_within_limits"]
        and summary["acceleration_within_limits"]
        and summary["inside_workspace"]
        and summary["fast"]["path_vs_reproduction_mm"] <= 1.0
    )
    print(f"done in {time.monotonic() - started:.1f} s" + ("" if ok else " (a limit was not respected)"))
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
