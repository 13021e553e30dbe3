"""Figures of a motion as the thesis draws them: the demonstration and the DMP's reproduction, in 3-D and per
axis against time; optionally a reproduction towards another goal and a trajectory played on the robot.

Offline, with the same online integrator the generator runs (``dmpd.learn.reproduce``); PNG through
matplotlib's Agg backend, so no display is needed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from dmpd.align import align
from dmpd.learn import Demonstration, clean, reproduce
from dmpd.motion import Motion

AXES = ("x", "y", "z")
DEMO_COLOURS = ("0.45", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:red", "k")
"""One colour per demonstration (the reproductions are blue, orange and green)."""


def demonstration_curves(
    motion: Motion, demonstrations: Sequence[Demonstration]
) -> list[tuple[str, np.ndarray, np.ndarray, str]]:
    """``(label, t, x, colour)`` per demonstration, on the motion's clock: warped in time onto the first as
    the learner saw them (``dmpd.align``), the rest before the movement trimmed and each movement's duration
    scaled to ``motion.tau``, so that the same phase is at the same time in every one."""
    aligned = align(demonstrations) if len(demonstrations) > 1 else list(demonstrations)
    out = []
    for i, d in enumerate(aligned):
        c = clean(d)
        t = (np.asarray(d.t) - c.t_start) * (motion.tau / c.duration)
        what = f" ({d.source})" if d.source else ""
        label = f"demonstration {i + 1}{what}" if len(aligned) > 1 else "demonstration"
        out.append((label, t, np.asarray(d.x), DEMO_COLOURS[i % len(DEMO_COLOURS)]))
    return out


def plot_motion(
    motion: Motion,
    demonstrations: Sequence[Demonstration],
    path: str | Path,
    *,
    goal: Sequence[float] | None = None,
    tau: float | None = None,
    played: tuple[np.ndarray, np.ndarray] | None = None,
    title: str | None = None,
    x0: Sequence[float] | None = None,
    workspace: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Path:
    """Write the figure to ``path`` (PNG) and return it. Each demonstration is drawn in its own colour,
    aligned in time as the learner saw them (:func:`demonstration_curves`).

    ``goal``/``tau``/``x0``: also draw the reproduction towards that goal, with that duration, from that
    start (a preview of a play from where the arm is). ``workspace``: ``(min, max)`` of the box the arm is
    kept in, drawn as a box (3-D) and as bounds (per axis). ``played``: ``(t, x)`` of a trajectory the robot
    followed (t in s from its start, x (n, 3) in m)."""
    fig = plt.figure(figsize=(12, 7), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.3, 1))
    ax3d = fig.add_subplot(grid[:, 0], projection="3d")
    axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    curves: list[tuple[str, np.ndarray, np.ndarray, dict[str, Any]]] = []
    for label, t, x, colour in demonstration_curves(motion, demonstrations):
        curves.append((label, t, x, {"ls": "none", "marker": ".", "ms": 3, "color": colour}))
    rollout = reproduce(motion)
    curves.append(("reproduction", rollout.t, rollout.x, {"lw": 2, "color": "tab:blue"}))
    if goal is not None or tau is not None or x0 is not None:
        other = reproduce(motion, x0=x0, goal=goal, tau=tau)
        what = ", ".join(
            s
            for s in (
                x0 is not None and "from the arm",
                goal is not None and "new goal",
                tau is not None and f"tau {tau:g} s",
            )
            if s
        )
        curves.append(
            (f"reproduction ({what})", other.t, other.x, {"lw": 2, "ls": "--", "color": "tab:orange"})
        )
    if played is not None:
        curves.append(("played on the robot", played[0], played[1], {"lw": 1.2, "color": "tab:green"}))
    for label, t, x, style in curves:
        ax3d.plot(x[:, 0], x[:, 1], x[:, 2], label=label or None, **style)
        for i, ax in enumerate(axes):
            ax.plot(t, x[:, i], label=label or None, **style)
    if workspace is not None:
        _draw_box(ax3d, axes, np.asarray(workspace[0], float), np.asarray(workspace[1], float))
    if x0 is not None:
        ax3d.scatter(*x0, color="tab:orange", marker="o", s=30, label="arm now")
    ax3d.scatter(*motion.x0, color="k", marker="o", s=30, label="start x0")
    ax3d.scatter(*motion.g, color="tab:red", marker="*", s=90, label="goal g")
    if goal is not None:
        ax3d.scatter(*goal, color="tab:orange", marker="*", s=90, label="new goal")
    ax3d.set_xlabel("x [m]")
    ax3d.set_ylabel("y [m]")
    ax3d.set_zlabel("z [m]")
    ax3d.legend(loc="upper left", fontsize=8)
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fit = motion.fit
    rmse = f", fit RMSE {1000 * fit['rmse']:.2f} mm" if isinstance(fit.get("rmse"), float) else ""
    fig.suptitle(title or f"{motion.name}: {motion.n_bases} bases, tau {motion.tau:.2f} s{rmse}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _draw_box(ax3d: Any, axes: Sequence[Any], lo: np.ndarray, hi: np.ndarray) -> None:
    """The workspace box: its 12 edges in 3-D, its bounds as dotted lines per axis."""
    corners = np.array([[(lo, hi)[(k >> i) & 1][i] for i in range(3)] for k in range(8)])
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") == 1:  # corners differing in one coordinate share an edge
                ax3d.plot(*corners[[a, b]].T, color="tab:red", lw=0.6, alpha=0.5)
    ax3d.plot([], [], color="tab:red", lw=0.6, alpha=0.5, label="workspace box")
    for i, ax in enumerate(axes):
        for v in (lo[i], hi[i]):
            ax.axhline(v, color="tab:red", lw=0.6, ls=":", alpha=0.7)


def _spans(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """The stretches of ``t`` where ``on`` holds, as (start, end) times."""
    out: list[tuple[float, float]] = []
    start = None
    for ti, flag in zip(t, on, strict=True):
        if flag and start is None:
            start = ti
        elif not flag and start is not None:
            out.append((start, ti))
            start = None
    if start is not None and len(t):
        out.append((start, t[-1]))
    return out


def _positions(messages: list[dict[str, Any]], field: str) -> np.ndarray:
    return np.array([[m[field][a] if m[field][a] is not None else np.nan for a in AXES] for m in messages])


MARKS = (("limited", "tab:red", 0.15), ("slowed", "tab:orange", 0.15), ("faulted", "k", 0.25))
"""The stretches ``plot_run`` shades: the limiter changed the DMP's state, the DMP's time ran slow (temporal
coupling or phase stopping), the run was in FAULT."""


def plot_run(
    run: Any,
    path: str | Path,
    *,
    motion: Motion | None = None,
    demonstrations: Sequence[Demonstration] | None = None,
) -> tuple[Path, dict[str, Any]]:
    """A recorded play (a :class:`dmpd.runs.Run`) to ``path`` (PNG): executed (the encoders) against the
    commands sent, the DMP as played, the plan (the motion reproduced towards the play's goal with its tau,
    no limits) and the taught demonstrations, per axis against time and in 3-D; the limited, slowed and
    faulted stretches shaded. Returns the path and the seconds of each mark."""
    msgs, times = run.messages, run.log_time
    t0 = min((v[0] for v in times.values() if v), default=0)

    def tt(topic: str) -> np.ndarray:
        return (np.asarray(times[topic], dtype=float) - t0) / 1e9

    fig = plt.figure(figsize=(13, 8), constrained_layout=True)
    grid = fig.add_gridspec(4, 2, width_ratios=(1.2, 1))
    ax3d = fig.add_subplot(grid[:, 0], projection="3d")
    axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    ax_r = fig.add_subplot(grid[3, 1], sharex=axes[0])
    curves: list[tuple[str, np.ndarray, np.ndarray, dict[str, Any]]] = []
    dmp = msgs["/dmp"]
    if motion is not None and dmp:
        first = dmp[0]
        x0 = [first["position"][a] for a in AXES]
        goal = [first["goal_target"][a] for a in AXES]
        plan = reproduce(motion, x0=x0, goal=goal, tau=first["tau"])
        curves.append(
            (
                "planned (reproduction to the goal)",
                plan.t + tt("/dmp")[0],
                plan.x,
                {"lw": 1.5, "ls": "--", "color": "tab:blue"},
            )
        )
        for label, t, x, colour in demonstration_curves(motion, demonstrations or []):
            scale = first["tau"] / motion.tau
            curves.append(
                (
                    f"taught: {label}",
                    t * scale + tt("/dmp")[0],
                    x,
                    {"ls": "none", "marker": ".", "ms": 2, "color": colour},
                )
            )
    if dmp:
        curves.append(
            ("DMP as played", tt("/dmp"), _positions(dmp, "position"), {"lw": 1, "color": "tab:purple"})
        )
    if msgs["/command"]:
        curves.append(
            (
                "commanded",
                tt("/command"),
                _positions(msgs["/command"], "position"),
                {"lw": 1, "color": "tab:orange"},
            )
        )
    if msgs["/reply"]:
        curves.append(
            (
                "executed (encoders)",
                tt("/reply"),
                _positions(msgs["/reply"], "encoders"),
                {"lw": 1.5, "color": "tab:green"},
            )
        )
    for label, t, x, style in curves:
        ax3d.plot(x[:, 0], x[:, 1], x[:, 2], label=label, **style)
        for i, ax in enumerate(axes):
            ax.plot(t, x[:, i], label=label, **style)
    marks: dict[str, list[tuple[float, float]]] = {"limited": [], "slowed": [], "faulted": []}
    if msgs["/limiter"]:
        marks["limited"] = _spans(tt("/limiter"), np.array([m["limited"] for m in msgs["/limiter"]]))
    if dmp:
        ps = msgs["/phase_stopping"]
        slow = np.array([(m["time_scale"] or 1.0) < 0.999 for m in dmp])
        if len(ps) == len(dmp):
            slow |= np.array([(m["factor"] if m["factor"] is not None else 1.0) < 0.999 for m in ps])
        marks["slowed"] = _spans(tt("/dmp"), slow)
        ax_r.plot(tt("/dmp"), [m["time_scale"] for m in dmp], color="tab:orange", label="time scale r")
    if len(msgs["/phase_stopping"]):
        ax_r.plot(
            tt("/phase_stopping"),
            [m["factor"] for m in msgs["/phase_stopping"]],
            color="tab:brown",
            lw=0.8,
            label="phase stopping factor",
        )
    if msgs["/cycle"]:
        marks["faulted"] = _spans(tt("/cycle"), np.array([m["mode"] == "FAULT" for m in msgs["/cycle"]]))
    for name, colour, alpha in MARKS:
        for k, (a, b) in enumerate(marks[name]):
            for ax in (*axes, ax_r):
                ax.axvspan(
                    a, b, color=colour, alpha=alpha, lw=0, label=name if k == 0 and ax is axes[0] else None
                )
    for e, te in zip(msgs["/events"], tt("/events"), strict=True):
        if str(e.get("message", "")).startswith("mode "):
            for ax in axes:
                ax.axvline(te, color="0.6", lw=0.6, ls=":")
    ax3d.set_xlabel("x [m]")
    ax3d.set_ylabel("y [m]")
    ax3d.set_zlabel("z [m]")
    ax3d.legend(loc="upper left", fontsize=7)
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=6)
    ax_r.set_ylabel("rate")
    ax_r.set_ylim(-0.05, 1.1)
    ax_r.grid(alpha=0.3)
    ax_r.legend(loc="lower left", fontsize=6)
    ax_r.set_xlabel("t [s] from the record's start")
    meta = run.metadata
    whole = "" if run.complete else " (record cut short)"
    fig.suptitle(
        f"run {meta.get('run_id', '?')}: {meta.get('motion') or '?'}, {meta.get('outcome', '?')}{whole}"
    )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    seconds = {f"{k}_s": round(float(sum(b - a for a, b in v)), 3) for k, v in marks.items()}
    return out, seconds


JOINT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def plot_plan(
    motion: Motion,
    plan: dict[str, Any],
    path: str | Path,
    *,
    workspace: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Path:
    """Write the figure of a dry run (``plan``: the daemon's report with its ``trajectory``) to ``path``: the
    planned path in 3-D beside the motion's own reproduction, per axis against the plan's real time, the
    time scale with the slowed stretches shaded, and the joints against their ranges with the wrist
    singularity's margin about J5 = 0; the first failure marked."""
    tr = plan["trajectory"]
    t, x = np.asarray(tr["t"]), np.asarray(tr["x"])
    r = np.array([np.nan if v is None else v for v in tr["time_scale"]], dtype=float)  # None: no DMP runs
    q = np.asarray(tr["joints_deg"])
    fig = plt.figure(figsize=(14, 9), constrained_layout=True)
    grid = fig.add_gridspec(5, 2, width_ratios=(1.1, 1))
    ax3d = fig.add_subplot(grid[:3, 0], projection="3d")
    axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    ax_r = fig.add_subplot(grid[3, 1], sharex=axes[0])
    ax_q = fig.add_subplot(grid[3:, 0])
    ax_j5 = fig.add_subplot(grid[4, 1], sharex=axes[0])
    rollout = reproduce(motion)
    ax3d.plot(*rollout.x.T, color="0.6", lw=1, label="reproduction (as taught)")
    ax3d.plot(*x.T, color="tab:orange", lw=2, label="plan")
    ax3d.scatter(*x[0], color="k", marker="o", s=30, label="arm now")
    if plan.get("goal") is not None:
        ax3d.scatter(*plan["goal"], color="tab:red", marker="*", s=90, label="goal")
    failure = plan.get("failure") or {}
    if failure.get("pose") is not None:
        ax3d.scatter(*failure["pose"], color="red", marker="x", s=80, label=f"fails: {failure['what']}")
    for i, ax in enumerate(axes):
        ax.plot(t, x[:, i], color="tab:orange", lw=1.5)
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(alpha=0.3)
    if workspace is not None:
        _draw_box(ax3d, axes, np.asarray(workspace[0], float), np.asarray(workspace[1], float))
    ax_r.plot(t, r, color="tab:green")
    ax_r.set_ylim(0, 1.05)
    ax_r.set_ylabel("time scale r")
    for ax in (*axes, ax_r, ax_j5):
        for a, b, _ in plan.get("slowed", []):
            ax.axvspan(a, b, color="tab:green", alpha=0.12, lw=0)
        if failure.get("t") is not None:
            ax.axvline(failure["t"], color="red", lw=1, ls="--")
    ax_r.grid(alpha=0.3)
    joints = plan["joints"]
    for i in range(6):
        lo, hi = joints["range_deg"][i]
        colour = JOINT_COLOURS[i]
        ax_q.plot(t, q[:, i], color=colour, label=f"J{i + 1}")
        if i < 5:  # J6's +-360 deg would flatten every other curve
            ax_q.axhline(lo, color=colour, lw=0.6, ls=":")
            ax_q.axhline(hi, color=colour, lw=0.6, ls=":")
    ax_q.set_xlabel("t [s]")
    ax_q.set_ylabel("joints [deg] (dotted: ranges)")
    ax_q.legend(loc="upper right", fontsize=8, ncol=6)
    ax_q.grid(alpha=0.3)
    margin = joints["singularity_margin_deg"]
    ax_j5.plot(t, q[:, 4], color=JOINT_COLOURS[4])
    ax_j5.axhspan(-margin, margin, color="red", alpha=0.15, lw=0)
    ax_j5.axhline(0.0, color="red", lw=0.6)
    ax_j5.set_ylabel("J5 [deg]")
    ax_j5.set_xlabel("t [s] (shaded green: slowed)")
    ax_j5.grid(alpha=0.3)
    ax3d.set_xlabel("x [m]")
    ax3d.set_ylabel("y [m]")
    ax3d.set_zlabel("z [m]")
    ax3d.legend(loc="upper left", fontsize=8)
    verdict = "feasible" if plan["feasible"] else f"NOT feasible: {plan['reason']}"
    ts = plan["time_scale"]
    fig.suptitle(
        f"{motion.name}: plan of {plan['duration_s']:.2f} s, tau {plan['tau']:g} s, time scale down to "
        f"{ts['min']:.2f} at {ts['t']:.2f} s; |J5| >= {joints['min_abs_j5_deg']:.1f} deg (margin {margin:g})"
        f"\n{verdict}",
        fontsize=10,
    )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
