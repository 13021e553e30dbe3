"""The dry run: the plan a play would be, computed by the generator's own play code, and nothing moves.

A :class:`dmpd.generator.loop.GeneratorLoop` (the very code of the generator process: approach, temporal
coupling, phase stopping, the landing, the limiter, the workspace box) cycles on a
:class:`dmpd.generator.timing.VirtualClock`, as fast as it computes, against an in-process simulated
controller (:class:`dmpd.robot.InProcessSim`: the Mxt filter, the arm's inverse kinematics every cycle with
its joint ranges, speeds and reach, the servo lag) that starts at the arm's joints. No robot I/O, no bus:
it runs wherever it is called (the daemon runs it in a worker thread; never in the generator's loop thread).

Along the plan (cycle k, t_k = (k + 1) dt after the play was handed over) it records the command's position,
velocity and acceleration (the limiter's state), the time scale r_k of temporal coupling and the simulated
arm's joints q_k, and judges:

- the simulated controller's own alarms (``out_of_reach``, ``joint_range``, ``speed_exceed``): the plan
  would end in that FAULT;
- the wrist singularity margin: ``|q5| >= robot.singularity_margin_deg`` on every cycle (near J5 = 0 a
  flange orientation held about the forearm turns J4 and J6 without bound, and the controller's inverse
  kinematics stops converging);
- the workspace box while the DMP plays (an approach may come into the box from outside it).

The slowed stretches are every stretch of PLAYING with r below 1; the time scale's lowest value is the lowest
after its first rise: a play from rest starts at r = 0 and speeds up within the limits (``ramp_s``).

The first failure is the plan's ``reason`` (what, the pose, t, the joint and its value against the margin or
limit). ``duration_s`` is from the hand-over to the run's ``finished`` (the landing at rest and the arm's
encoders on the goal): what the play takes on an arm that follows as its model says.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from dmpd.config import Config
from dmpd.generator import messages
from dmpd.generator.loop import GeneratorLoop
from dmpd.generator.modes import Mode
from dmpd.generator.timing import VirtualClock
from dmpd.robot import InProcessSim, SimConfig, SimController
from dmpd.robot.kinematics import HOME_JOINTS, RV3SB

DRY_RUN_ID = "dry-run"
SLOWED = 0.999
"""A time scale below this is a slowed stretch (temporal coupling keeps the path within the limits)."""
MAX_TRAJECTORY_POINTS = 1500
"""Samples of the trajectory a dry run returns when asked (every k-th cycle, the last one always)."""
BOX_TOLERANCE = 1e-9
HOLD_NEAR = 1e-4
"""m: a hold this close to the joints' pose is the plan's start (else the joints' pose is)."""


class _PlanController(SimController):
    """The simulated controller of a plan: its replies' JOINT monitor carries the filtered command's joints
    (the plan reads the model's joints directly; a second inverse kinematics per cycle would cost a quarter
    of the dry run)."""

    def _command_joints(self) -> np.ndarray:
        return self.q


class _QuietInThisThread(logging.Filter):
    """The plan's simulated alarms and faults are the plan's reason, not the daemon's trouble: their log
    records are dropped in the thread computing a plan (and only there)."""

    threads: ClassVar[set[int]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        return threading.get_ident() not in self.threads


_QUIET = _QuietInThisThread()
for _name in ("dmpd.robot.sim", "dmpd.generator"):
    logging.getLogger(_name).addFilter(_QUIET)


def plan_bound(config: Config, tau: float) -> float:
    """Seconds of plan a dry run computes at most: the approach, the play slowed to its limits, settling."""
    gen = config.generator
    return 30.0 + (4.0 + max(gen.settle_timeout, 1.0)) * tau


def dry_run(
    config: Config,
    plan: dict[str, Any],
    joints: Sequence[float] | None,
    *,
    position: Sequence[float] | None = None,
    trajectory: bool = False,
) -> dict[str, Any]:
    """The plan of ``plan`` (a play message's plan: motion, goal, tau, start) from the arm at ``joints``
    (rad; None: the simulator's home pose), its command at ``position`` (m, where the generator holds it;
    None: the joints' pose); see the module docstring. Returns the report (JSON-ready)."""
    t_wall = time.perf_counter()
    rc = config.robot
    dt = rc.cycle
    start_q = tuple(float(v) for v in (joints if joints is not None else HOME_JOINTS))
    try:
        sim_config = SimConfig(
            cycle=dt, filter_ms=float(rc.filter_ms), servo_lag=rc.servo_lag, initial_joints=start_q
        )
    except ValueError as e:  # joints outside the arm's ranges
        return _infeasible(f"the arm's joints: {e}", dt, t_wall)
    sim = InProcessSim(_PlanController(sim_config), lost_after=rc.lost_after)
    sim.controller.record = False
    _QUIET.threads.add(threading.get_ident())
    try:
        return _plan(config, plan, sim, position, trajectory, t_wall)
    finally:
        _QUIET.threads.discard(threading.get_ident())


def _plan(
    config: Config,
    plan: dict[str, Any],
    sim: InProcessSim,
    position: Sequence[float] | None,
    trajectory: bool,
    t_wall: float,
) -> dict[str, Any]:
    rc = config.robot
    dt = rc.cycle
    arm = RV3SB
    out: list[dict[str, Any]] = []
    loop = GeneratorLoop(config, sim, None, VirtualClock(), on_message=out.append)
    loop.open()
    here = loop.limiter.position
    if (
        position is not None
        and max(abs(float(a) - b) for a, b in zip(position, here, strict=True)) < HOLD_NEAR
    ):
        # the generator's hold, exactly (the joints' pose carries their rounding); a hold elsewhere (a FAULT:
        # the acknowledgement holds the arm where its encoders are) is not where a play would start
        loop.limiter.reset([float(v) for v in position])
    origin = [float(v) for v in loop.limiter.position]
    plan = {**plan, "run_id": DRY_RUN_ID, "queue": False, "replace": False}
    if not loop.play(messages.Play(plan)):
        reason = next((m["reason"] for m in out if m["op"] == "rejected"), "refused")
        return _infeasible(reason, dt, t_wall)
    tau = loop.plan.tau if loop.plan is not None and loop.plan.tau is not None else None
    if tau is None:
        tau = float(loop.plan.motion.tau) if loop.plan is not None else 1.0
    goal = loop.plan.goal.tolist() if loop.plan is not None and loop.plan.goal is not None else None
    margin = math.radians(rc.singularity_margin_deg)
    ws = config.workspace
    lo, hi = np.asarray(ws.min) - BOX_TOLERANCE, np.asarray(ws.max) + BOX_TOLERANCE
    limit = round(plan_bound(config, tau) / dt)
    pos, vel, acc, scale, q, modes = [], [], [], [], [], []
    failure: dict[str, Any] | None = None
    finished: dict[str, Any] | None = None
    seen = len(out)
    lim = loop.limiter
    for k in range(limit):
        loop.cycle()
        mode = loop.mode
        coupling = loop.coupling
        p = list(lim.position)
        pos.append(p)
        vel.append(list(lim.velocity))
        acc.append(list(lim.acceleration))
        scale.append(coupling.time_scale if coupling is not None and mode == Mode.PLAYING else 1.0)
        qk = sim.controller.q.copy()
        q.append(qk)
        modes.append(mode.value)
        t = (k + 1) * dt
        if failure is None and margin > 0 and abs(qk[4]) < margin:
            failure = _failure(
                "singularity",
                t,
                p,
                f"J5 at {math.degrees(qk[4]):.1f} deg, within the {rc.singularity_margin_deg:g} deg "
                "margin of the wrist singularity (robot.singularity_margin_deg)",
                joint=5,
                value=math.degrees(qk[4]),
                limit=rc.singularity_margin_deg,
            )
        if (
            failure is None
            and mode in (Mode.PLAYING, Mode.SETTLING)
            and not (np.all(np.asarray(p) >= lo) and np.all(np.asarray(p) <= hi))
        ):
            failure = _failure("workspace", t, p, "the command leaves the workspace box")
        if mode == Mode.FAULT:
            failure = failure or _failure("alarm", t, p, f"the simulated arm: {loop.fault}")
            break
        while seen < len(out):  # the messages of this cycle: the run's end?
            m, seen = out[seen], seen + 1
            if m["op"] == "finished" and m["run_id"] == DRY_RUN_ID:
                finished = m
        if finished is not None:
            if finished.get("stopped") and failure is None:  # e.g. it did not land within its bound
                failure = _failure("stopped", t, p, "the run would end stopped, not on its goal")
            break
    else:
        failure = failure or _failure(
            "timeout", limit * dt, pos[-1], f"not finished within {limit * dt:.0f} s"
        )
    loop.close()
    n = len(pos)
    t = (np.arange(n) + 1) * dt
    P, V, A, Q = np.asarray(pos), np.asarray(vel), np.asarray(acc), np.asarray(q)
    jerk = np.abs(np.diff(A, axis=0)).max(axis=0) / dt if n > 1 else np.zeros(3)
    qd = np.abs(np.diff(Q, axis=0)).max(axis=0) / dt if n > 1 else np.zeros(6)
    r = np.asarray(scale)
    ramp = _ramp(modes, r)
    i_min = ramp.stop + int(np.argmin(r[ramp.stop :])) if ramp.stop < n else max(ramp.stop - 1, 0)
    lims = config.limits
    report: dict[str, Any] = {
        "feasible": failure is None,
        "duration_s": round(n * dt, 4),
        "reason": None if failure is None else failure["text"],
        "failure": failure,
        "from": origin,
        "goal": goal,
        "tau": tau,
        "start": plan.get("start"),
        "cycles": n,
        "dt": dt,
        "time_scale": {
            "min": float(r[i_min]),
            "t": float(t[i_min]),
            "at": P[i_min].tolist(),
            "ramp_s": round((ramp.stop - ramp.start) * dt, 4),
        },
        "slowed": _stretches(t, r, ramp),
        "cartesian": {
            "velocity": {"peak": np.abs(V).max(axis=0).tolist(), "limit": list(lims.velocity)},
            "acceleration": {"peak": np.abs(A).max(axis=0).tolist(), "limit": list(lims.acceleration)},
            "jerk": {"peak": jerk.tolist(), "limit": list(lims.jerk)},
        },
        "joints": {
            "min_deg": np.degrees(Q.min(axis=0)).tolist(),
            "max_deg": np.degrees(Q.max(axis=0)).tolist(),
            "range_deg": [
                [math.degrees(a), math.degrees(b)] for a, b in zip(arm.q_min, arm.q_max, strict=True)
            ],
            "peak_speed_deg_s": np.degrees(qd).tolist(),
            "speed_limit_deg_s": np.degrees(arm.qd_max).tolist(),
            "min_abs_j5_deg": float(np.degrees(np.abs(Q[:, 4]).min())),
            "singularity_margin_deg": rc.singularity_margin_deg,
        },
        "computed_in_s": round(time.perf_counter() - t_wall, 3),
    }
    if trajectory:
        step = max(1, math.ceil(n / MAX_TRAJECTORY_POINTS))
        idx = list(range(0, n, step))
        if idx[-1] != n - 1:
            idx.append(n - 1)
        report["trajectory"] = {
            "t": [round(float(t[i]), 5) for i in idx],
            "x": P[idx].tolist(),
            "time_scale": [float(r[i]) if modes[i] == Mode.PLAYING.value else None for i in idx],
            "joints_deg": np.degrees(Q[idx]).tolist(),
            "mode": [modes[i] for i in idx],
        }
    return report


def _failure(
    what: str,
    t: float,
    p: Sequence[float],
    why: str,
    joint: int | None = None,
    value: float | None = None,
    limit: float | None = None,
) -> dict[str, Any]:
    mm = ", ".join(f"{1000 * v:.1f}" for v in p)
    return {
        "what": what,
        "t": round(t, 4),
        "pose": [float(v) for v in p],
        "joint": joint,
        "value_deg": value,
        "limit_deg": limit,
        "text": f"at ({mm}) mm, {t:.2f} s into the plan: {why}",
    }


def _infeasible(reason: str, dt: float, t_wall: float) -> dict[str, Any]:
    return {
        "feasible": False,
        "duration_s": None,
        "reason": reason,
        "failure": {"what": "refused", "text": reason},
        "dt": dt,
        "computed_in_s": round(time.perf_counter() - t_wall, 3),
    }


def _ramp(modes: list[str], r: np.ndarray) -> range:
    """The cycles in which the time scale first rises from rest (a play from rest starts at r = 0 and
    speeds up within the limits: not a slowed stretch of the path), from the first PLAYING cycle while r
    does not fall."""
    n = len(r)
    first = next((k for k, m in enumerate(modes) if m == Mode.PLAYING.value), n)
    k = first
    while k + 1 < n and modes[k + 1] == Mode.PLAYING.value and r[k + 1] >= r[k]:
        k += 1
    return range(first, min(k + 1, n))


def _stretches(t: np.ndarray, r: np.ndarray, ramp: range) -> list[list[float]]:
    """[t_from, t_to, r_min] of every stretch where the time scale is below SLOWED; r_min leaves out the
    first rise from rest (``ramp``: it starts at 0), unless the stretch is nothing else."""
    out: list[list[float]] = []
    slow = r < SLOWED
    after = r.copy()
    after[ramp.start : ramp.stop] = np.inf
    k, n = 0, len(r)
    while k < n:
        if not slow[k]:
            k += 1
            continue
        j = k
        while j < n and slow[j]:
            j += 1
        low = float(after[k:j].min())
        low = low if math.isfinite(low) else float(r[k:j].max())
        out.append([round(float(t[k]), 4), round(float(t[j - 1]), 4), round(low, 4)])
        k = j
    return out
