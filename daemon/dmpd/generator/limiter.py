"""The ruckig limiter: the last stage before the robot, which never lets a command break a limit.

Notation (per axis i of the Cartesian position, robot base frame, SI units):
    p, v, a          the commanded state (position m, velocity m/s, acceleration m/s^2) after each cycle
    V, A, J          the configured limits ``limits.velocity``, ``limits.acceleration``, ``limits.jerk``
    [lo, hi]         the workspace box ``workspace.min``, ``workspace.max``
    x*, v*, a*       the target: the DMP state predicted to the horizon (below), made reachable
    dt               the control cycle

Every cycle is one ruckig update (Berscheid and Kroeger 2021, "Jerk-limited real-time trajectory generation
with arbitrary target states"): a jerk-limited trajectory from (p, v, a) to the target, evaluated at dt.

A time-optimal planner aimed at where the DMP is now lags a moving target (it plans to arrive there, with
that velocity, as soon as possible, by when the target has moved on: 0.1-0.3 mm at 0.1 m/s, converging over
seconds). So the target is the DMP state predicted to the end of a horizon H from the start of the cycle,
with constant acceleration, and ruckig is asked to arrive exactly then (time synchronisation,
``minimum_duration = H``):

    x^ = x + xd h + xdd h^2 / 2,   v^ = xd + xdd h,   a^ = xdd,     h = H - dt

(x, xd, xdd: the DMP at the end of this cycle). With H = 2 dt a smooth DMP is followed to about 1 um. After
a step in the DMP's acceleration (a tau change), or with any lag, that snapshot is unreachable within H and a
time-optimal plan to it loops (overshoot and come back: measured 0.45 s long, 30 mm off). So when ruckig
needs more than 1.5 H the cycle is planned again with a longer horizon, ``HORIZONS`` = 2, 4, 8 cycles, and
last 8 cycles with a* = 0 (always reachable); the first plan within 1.5 of its H is taken. The next cycle
starts one horizon shorter than the last one taken (a lagging cycle costs two plans, not four). Measured:
an acceleration step of 0.2 m/s^2 is followed to 0.1 mm and back to 1 um within 100 cycles. A DMP faster
than the limits is not reachable at all: the command lags at the limits and the phase stopping term waits.

A target within the limits is sent as it is (:meth:`Limiter._exact`): when the command stream with it stays
within the limits (its first difference with the last command within 0.999 V, the velocity's own margin,
and its second and third differences within 0.9 of A and J), its velocity stays within V after its
acceleration is braked at J, and the state is the one a cycle of constant jerk from the last one reaches
(0.3 um, 50 um/s: so that a plan may start from it). Then no plan is made, and the command is the DMP's
own, bit for bit (a 2-cycle plan would leave ~1 um of its own). After a limited stretch, a plan that ends
close to the target hands the rest of its offset to a quintic that decays to 0 over 10-70 cycles (its own
jerk within 0.1 J), each cycle checked like a target sent as it is (:mod:`dmpd.generator.blend`); a plan
alone keeps 1-100 um of offset on a moving target for seconds.

The state is continuous in position, velocity and acceleration across cycles and the jerk between is
piecewise constant with |j| <= J, so the commanded positions satisfy the limits also by finite
differences (a k-th difference over k cycles divided by dt^k is a weighted mean of the k-th derivative).

Making the target reachable (ruckig refuses a target it cannot hold):
    x* = clip(x^, lo, hi), with v* = a* = 0 on an axis where x^ was clipped
    v* = clip(v^, -0.999 V, 0.999 V),  a* = clip(a^, -A, A)
    |v*| + a*^2 / (2J) <= 0.999 V  (the velocities the target is reached from and leads to), by shrinking a*

The box is kept with an invariant rather than a final clamp (which would break the jerk limit): the state
after each cycle can always be braked to rest inside the walls (the box, or wider where the robot rested
outside it; :mod:`dmpd.generator.walls`). A candidate state that could not is replaced, on the offending
axes, by one cycle of that stop from the previous state, which by the invariant stays inside.

Modes: FOLLOW (track the DMP, :meth:`Limiter.follow`), APPROACH (a straight, phase-synchronised trajectory to
a point, at rest there), LAND (from the moving command to rest on the goal within the bounds the caller
gives, :meth:`Limiter.land`), STOP (the jerk-limited stop; also the fallback when ruckig reports an error),
HOLD (at rest, the position repeated).

The ruckig parameter objects, the trajectory used for the wall check and the state lists are allocated once;
a cycle creates only the short lists the ruckig binding returns and Python floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import Enum

from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    Synchronization,
    Trajectory,
)

from dmpd.config import LimitsConfig, WorkspaceConfig
from dmpd.generator.blend import OffsetBlend
from dmpd.generator.ruckig_calls import DOF, FINISHED, PLANNED, WORKING, make_input, ruckig_call
from dmpd.generator.walls import BoxWalls

HORIZONS = ((2, True), (4, True), (8, True), (8, False))
"""(H / dt, with the target acceleration) of the plans tried in turn. Measured: 2 cycles follow a smooth
target to 1 um, 1 cycle lags (ruckig cannot arrive within one cycle once there is any error); the longer
ones bring a lagging command back to where 2 cycles work again; 8 cycles with a* = 0 is reachable from
anywhere."""
HORIZON_SLACK = 1.5
"""A plan is taken when ruckig's duration is within this factor of its horizon."""
FEASIBILITY_MARGIN = 0.999
"""Target velocities stay within this fraction of V: at exactly V ruckig's profile search can fail."""
EXACT_MARGIN = 0.9
"""The DMP state is taken as it is while the stream's second and third differences stay within this fraction
of A and J (its first within ``FEASIBILITY_MARGIN`` of V), ...
"""
EXACT_POSITION = 3e-7
"""... its position is where one cycle of constant jerk from the last state arrives within this (m) ..."""
EXACT_VELOCITY = 5e-5
"""... and its velocity within this (m/s): then a plan starting from it next cycle continues the stream
within the limits (the mismatch adds at most ~1.9 m/s^3 to the third difference, within the margin)."""
TINY = 1e-9
"""Target accelerations below this (m/s^2) are taken as 0."""


class LimiterMode(str, Enum):
    FOLLOW = "follow"
    APPROACH = "approach"
    STOP = "stop"
    HOLD = "hold"
    LAND = "land"


_RESTING = (LimiterMode.APPROACH, LimiterMode.STOP, LimiterMode.LAND)
"""The modes that end at rest (then HOLD) when their trajectory is finished."""


def _floats(values: Sequence[float]) -> list[float]:
    """The three components as Python floats (one ``tolist`` for a numpy array: indexing one element at a
    time would make a numpy scalar per read)."""
    tolist = getattr(values, "tolist", None)
    return tolist() if tolist is not None else [float(c) for c in values]


class Limiter:
    """A ruckig tracking filter with the workspace box kept, plus stop, hold and approach.

    ``position``, ``velocity`` and ``acceleration`` are lists of three floats updated in place each cycle
    (copy them to keep a value). ``limited`` is True when this cycle's target had to be changed to be
    reachable or a wall forced a stop on some axis. ``error`` holds the last ruckig error (then the limiter
    has fallen back to STOP) until :meth:`reset`.
    """

    def __init__(self, limits: LimitsConfig, workspace: WorkspaceConfig, dt: float) -> None:
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt!r}")
        self.dt = dt
        self._workspace = workspace
        self._V = tuple(limits.velocity)
        self._A = tuple(limits.acceleration)
        self._J = tuple(limits.jerk)
        self._lo = tuple(workspace.min)
        self._hi = tuple(workspace.max)
        self._walls = BoxWalls(limits, workspace)
        self._vmax = tuple(FEASIBILITY_MARGIN * V for V in self._V)
        self._otg_follow = Ruckig(DOF, dt)
        # One Ruckig, input and output per use: ruckig keeps the last input in the Ruckig and the trajectory
        # in the OutputParameter, and continues that trajectory when it sees the same input again.
        self._otg_approach = Ruckig(DOF, dt)
        self._otg_stop = Ruckig(DOF, dt)
        self._otg_brake = Ruckig(DOF, dt)
        self._otg_land = Ruckig(DOF, dt)
        self._in_follow = make_input(limits, ControlInterface.Position, Synchronization.Time)
        self._in_approach = make_input(limits, ControlInterface.Position, Synchronization.Phase)
        self._in_stop = make_input(limits, ControlInterface.Velocity, Synchronization.No)
        self._in_brake = make_input(limits, ControlInterface.Velocity, Synchronization.No)
        self._in_land = make_input(limits, ControlInterface.Position, Synchronization.Time)
        self._out_land = OutputParameter(DOF)
        self._out_approach = OutputParameter(DOF)
        self._out_stop = OutputParameter(DOF)
        self._out_brake = OutputParameter(DOF)
        self._traj_follow = Trajectory(DOF)
        self._x_target = [0.0] * DOF
        self._v_target = [0.0] * DOF
        self._a_target = [0.0] * DOF
        self._last_xdd = [0.0] * DOF  # the previous cycle's target acceleration (for its jerk)
        self._jerk = [0.0] * DOF
        self._level = 0  # index into HORIZONS of the last plan taken
        self._sent = ([0.0] * DOF, [0.0] * DOF, [0.0] * DOF)  # the last three commands, newest first
        self._blend = OffsetBlend(dt, self._J, EXACT_POSITION, EXACT_VELOCITY)  # back onto the target
        self.position = [0.0] * DOF
        self.velocity = [0.0] * DOF
        self.acceleration = [0.0] * DOF
        self.mode = LimiterMode.HOLD
        self.limited = False
        self.error: str | None = None

    # -- set-up ------------------------------------------------------------------------------------------
    def reset(self, position: Sequence[float]) -> None:
        """Rest at ``position`` (the robot's pose): HOLD, errors cleared."""
        p = [float(c) for c in position]
        if len(p) != DOF or not all(math.isfinite(c) for c in p):
            raise ValueError(f"position: expected 3 finite numbers, got {position!r}")
        self.position[:] = p
        self.velocity[:] = (0.0, 0.0, 0.0)
        self.acceleration[:] = (0.0, 0.0, 0.0)
        for sent in self._sent:
            sent[:] = p
        self._blend.n = 0
        self._walls.reset(p)
        self.mode = LimiterMode.HOLD
        self.limited = False
        self.error = None

    def inside(self, position: Sequence[float]) -> bool:
        """True when the point lies inside the workspace box (the configuration's box test)."""
        return self._workspace.contains(position)

    @property
    def at_rest(self) -> bool:
        return self.mode == LimiterMode.HOLD

    # -- mode changes ------------------------------------------------------------------------------------
    def stop(self) -> None:
        """Begin the jerk-limited stop (velocity to 0, then HOLD). Nothing to do when already resting."""
        if self.mode != LimiterMode.HOLD:
            self.mode = LimiterMode.STOP

    def approach(self, target: Sequence[float]) -> None:
        """Begin a straight trajectory to ``target`` (inside the box), at rest there, then HOLD."""
        t = [float(c) for c in target]
        if len(t) != DOF or not all(math.isfinite(c) for c in t):
            raise ValueError(f"start: expected 3 finite numbers, got {target!r}")
        if not self.inside(t):
            raise ValueError(f"start: {t} is outside the workspace box {self._lo}..{self._hi}")
        inp = self._in_approach
        inp.target_position = t
        inp.target_velocity = [0.0] * DOF
        inp.target_acceleration = [0.0] * DOF
        self.mode = LimiterMode.APPROACH

    def land(self, target: Sequence[float], velocity: Sequence[float], acceleration: Sequence[float]) -> None:
        """Begin the landing: from the current (moving) state to rest at ``target`` (inside the box), with
        the per-axis velocity and acceleration bounds given (each at most the configured limit), the
        configured jerk, time-synchronised; then HOLD. Unlike :meth:`approach` the bounds are the caller's:
        a landing is no faster and no harsher than the motion it ends."""
        t = [float(c) for c in target]
        if len(t) != DOF or not all(math.isfinite(c) for c in t):
            raise ValueError(f"goal: expected 3 finite numbers, got {target!r}")
        if not self.inside(t):
            raise ValueError(f"goal: {t} is outside the workspace box {self._lo}..{self._hi}")
        inp = self._in_land
        inp.max_velocity = [min(V, max(float(v), 1e-6)) for V, v in zip(self._V, velocity, strict=True)]
        inp.max_acceleration = [
            min(A, max(float(a), 1e-3)) for A, a in zip(self._A, acceleration, strict=True)
        ]
        inp.target_position = t
        inp.target_velocity = [0.0] * DOF
        inp.target_acceleration = [0.0] * DOF
        self.mode = LimiterMode.LAND

    # -- one cycle ---------------------------------------------------------------------------------------
    def follow(self, x: Sequence[float], xd: Sequence[float], xdd: Sequence[float]) -> list[float]:
        """One cycle tracking the DMP state (x, xd, xdd); returns the commanded position.

        After a ruckig error the limiter is stopping and ignores the target until :meth:`reset`.
        """
        if self.error is not None:
            return self.step()
        following = self.mode == LimiterMode.FOLLOW
        self.mode = LimiterMode.FOLLOW
        inp, traj, dt = self._in_follow, self._traj_follow, self.dt
        xs, vs, accs = _floats(x), _floats(xd), _floats(xdd)
        last, jerk, Js, isfinite = self._last_xdd, self._jerk, self._J, math.isfinite
        for i in range(DOF):  # the target's jerk over the last cycle (0 when it was not followed then)
            ai = accs[i]
            ji = (ai - last[i]) / dt if following else 0.0
            if not isfinite(ji):
                ji = 0.0
            J = Js[i]
            jerk[i] = J if ji > J else (-J if ji < -J else ji)
            last[i] = ai if isfinite(ai) else 0.0
        blend = self._blend
        if not following:
            blend.n = 0  # a blend belongs to the stretch of following it started in
        elif blend.n:
            if self._exact(*blend.candidate(xs, vs, accs)):
                blend.advance()
                self._level = 0
                # the target is reachable: what is left is the last plan's offset (um), as a 2-cycle plan
                # would leave its own
                self.limited = False
                return self._record()
            blend.n = 0
        elif self._level == 0 and self._exact(xs, vs, accs):
            self.limited = False
            return self._record()
        self._load(inp)
        limited = False
        first = max(0, self._level - 1)  # step back down one horizon per cycle, not all at once
        otg = self._otg_follow
        for n in range(first, len(HORIZONS)):
            cycles, with_acceleration = HORIZONS[n]
            limited = self._make_target(inp, xs, vs, accs, cycles, with_acceleration) or n > 0
            result, why = self._calculate(otg, inp, traj)
            if result != WORKING or traj.duration <= HORIZON_SLACK * cycles * dt:
                break
        self._level = n
        if result in PLANNED:
            p, v, a = traj.at_time(dt)
        else:
            p = v = a = ()
        self.limited = self._commit(result, why, p, v, a) or limited
        if self._level >= 1 and self.mode == LimiterMode.FOLLOW and result in PLANNED:
            blend.begin(self.position, self.velocity, self.acceleration, xs, vs, accs)
        return self._record()

    def _exact(self, x: list[float], xd: list[float], xdd: list[float]) -> bool:
        """Take the DMP state itself when the command stream stays within the limits with it: its first,
        second and third differences with the last three commands within V, A and J (the stream the
        controller sees), the state within V and A and its acceleration within J dt of this one (so that a
        plan from it is as continuous), and braked to rest inside the box from there. Then the target needs
        no change and ruckig no call. True if taken."""
        dt = self.dt
        p1, p2, p3 = self._sent
        p, v, a = self.position, self.velocity, self.acceleration
        V, A, J = self._V, self._A, self._J
        for i in range(DOF):
            xi, vi, ai = x[i], xd[i], xdd[i]
            ji = (ai - a[i]) / dt
            # within V now and after the acceleration is braked to 0 at J (else V is already lost)
            reach = abs(vi) + (0.5 * ai * ai / J[i] if vi * ai > 0.0 else 0.0)
            if not (
                reach <= FEASIBILITY_MARGIN * V[i] and abs(ai) <= A[i] and abs(ji) <= EXACT_MARGIN * J[i]
            ):
                return False
            # the state must be the one a cycle of constant jerk reaches (a plan may start from it next)
            v_reached = v[i] + (a[i] + 0.5 * ji * dt) * dt
            x_reached = p[i] + (v[i] + (0.5 * a[i] + ji * dt / 6.0) * dt) * dt
            if abs(x_reached - xi) > EXACT_POSITION or abs(v_reached - vi) > EXACT_VELOCITY:
                return False
            d1 = xi - p1[i]
            d2 = d1 - (p1[i] - p2[i])
            d3 = d2 - (p1[i] - 2.0 * p2[i] + p3[i])
            if not (
                abs(d1) <= FEASIBILITY_MARGIN * V[i] * dt  # as close to V as the state's own velocity
                and abs(d2) <= EXACT_MARGIN * A[i] * dt * dt
                and abs(d3) <= EXACT_MARGIN * J[i] * dt * dt * dt
            ):
                return False
        if self._walls.check(x, xd, xdd):
            return False
        self.position[:] = x
        self.velocity[:] = xd
        self.acceleration[:] = xdd
        self._tighten_walls()
        return True

    def _record(self) -> list[float]:
        """Remember the command sent this cycle (the stream's last three); returns it."""
        p1, p2, p3 = self._sent
        p3[:] = p2
        p2[:] = p1
        p1[:] = self.position
        return self.position

    def step(self) -> list[float]:
        """One cycle in the current mode without a new target: APPROACH, STOP, HOLD (FOLLOW stops)."""
        if self.mode == LimiterMode.HOLD:
            self.limited = False
            return self._record()
        if self.mode == LimiterMode.APPROACH:
            otg, inp, out = self._otg_approach, self._in_approach, self._out_approach
        elif self.mode == LimiterMode.LAND:
            otg, inp, out = self._otg_land, self._in_land, self._out_land
        else:
            self.mode = LimiterMode.STOP
            otg, inp, out = self._otg_stop, self._in_stop, self._out_stop
        self.limited = self._advance(otg, inp, out)
        return self._record()

    @staticmethod
    def _calculate(otg: Ruckig, inp: InputParameter, traj: Trajectory) -> tuple[Result, str]:
        """Plan with time synchronisation (``inp`` is set to it); where ruckig finds no synchronised profile
        (it reports a calculation error for some states), plan the axes independently instead."""
        result, why = ruckig_call(otg.calculate, inp, traj)
        if result not in PLANNED:
            inp.synchronization = Synchronization.No
            result, why = ruckig_call(otg.calculate, inp, traj)
            inp.synchronization = Synchronization.Time
        return result, why

    def _make_target(
        self,
        inp: InputParameter,
        x: list[float],
        xd: list[float],
        xdd: list[float],
        horizon_cycles: int,
        with_acceleration: bool,
    ) -> bool:
        """Set ``inp``'s target and minimum duration from the DMP state (Python floats) as the module
        docstring says; True if the limits or the box changed the prediction."""
        changed = False
        dt = self.dt
        h = (horizon_cycles - 1) * dt
        inp.minimum_duration = horizon_cycles * dt
        jerk, pos, xt, vt, at = self._jerk, self.position, self._x_target, self._v_target, self._a_target
        los, his, vmaxs, As, Js = self._lo, self._hi, self._vmax, self._A, self._J
        for i in range(DOF):
            ji = jerk[i]
            ai = xdd[i]
            vi = xd[i] + (ai + 0.5 * ji * h) * h
            xi = x[i] + (xd[i] + (0.5 * ai + ji * h / 6.0) * h) * h
            ai += ji * h
            if not with_acceleration:
                ai = 0.0
            if xi * 0.0 + vi * 0.0 + ai * 0.0 != 0.0:  # exactly "not all finite": inf * 0 and NaN * 0 are NaN
                xi, vi, ai = pos[i], 0.0, 0.0  # never hand ruckig a NaN; rest where we are
                changed = True
            lo, hi = los[i], his[i]
            if xi < lo or xi > hi:
                xi = lo if xi < lo else hi
                vi = ai = 0.0
                changed = True
            vmax = vmaxs[i]
            if vi > vmax or vi < -vmax:
                vi = vmax if vi > 0 else -vmax
                changed = True
            if -TINY < ai < TINY:
                ai = 0.0  # denormal accelerations make ruckig's root finding fail
            A = As[i]
            if ai > A or ai < -A:
                ai = A if ai > 0 else -A
                changed = True
            # Arriving with acceleration a* means coming from v* - a*|a*|/(2J) at best (else ruckig refuses
            # the target) and going on to v* + a*|a*|/(2J) at least (else every state near the target
            # overshoots V, and so would the next cycle's plan): both within V.
            room = vmax - abs(vi)
            if ai * ai > 2.0 * Js[i] * room:
                ai = math.copysign(math.sqrt(2.0 * Js[i] * room), ai)
                changed = True
            xt[i] = xi
            vt[i] = vi
            at[i] = ai
        inp.target_position = xt
        inp.target_velocity = vt
        inp.target_acceleration = at
        return changed

    def _load(self, inp: InputParameter) -> None:
        inp.current_position = self.position
        inp.current_velocity = self.velocity
        inp.current_acceleration = self.acceleration

    def _advance(self, otg: Ruckig, inp: InputParameter, out: OutputParameter) -> bool:
        """One ruckig cycle from the current state; keeps the box invariant. True when a wall acted."""
        self._load(inp)
        result, why = ruckig_call(otg.update, inp, out)
        if result not in PLANNED:
            return self._commit(result, why, (), (), ())
        return self._commit(result, why, out.new_position, out.new_velocity, out.new_acceleration)

    def _commit(
        self, result: Result, why: str, p: Sequence[float], v: Sequence[float], a: Sequence[float]
    ) -> bool:
        """Take the candidate state (p, v, a) of a plan, keeping the box invariant; on a ruckig error fall
        back to the stop. True when a wall (or the error) acted."""
        if result not in PLANNED:
            self.error = f"ruckig in {self.mode.value}: {why}"
            self.mode = LimiterMode.STOP
            return self._brake_cycle(all_axes=True)
        walled = self._walls.check(p, v, a)
        if walled:
            self._brake_cycle(all_axes=False, p=p, v=v, a=a)
        else:
            self.position[:] = p
            self.velocity[:] = v
            self.acceleration[:] = a
        if result == FINISHED and self.mode in _RESTING and not walled:
            self._rest()
        self._tighten_walls()
        return walled

    def _tighten_walls(self) -> None:
        """Narrow the walls towards the box where the state can no longer move outwards."""
        walls = self._walls
        if walls.widened:  # else the walls are the box (the usual case): nothing to narrow
            walls.tighten(self.position, self.velocity, self.acceleration)

    def _rest(self) -> None:
        self.velocity[:] = (0.0, 0.0, 0.0)
        self.acceleration[:] = (0.0, 0.0, 0.0)
        self.mode = LimiterMode.HOLD

    def _brake_cycle(
        self,
        all_axes: bool,
        p: Sequence[float] = (),
        v: Sequence[float] = (),
        a: Sequence[float] = (),
    ) -> bool:
        """One cycle of the jerk-limited stop from the current state, on every axis or on the bad ones.

        The other axes take the candidate (p, v, a). Either way an axis moves over this cycle along a
        jerk-limited trajectory from its own current state, so a mixed state is still continuous and within
        the limits per axis (the axes' limits are independent).
        """
        inp, out = self._in_brake, self._out_brake
        self._load(inp)
        result, _ = ruckig_call(self._otg_brake.update, inp, out)
        if result not in PLANNED:  # cannot happen within limits; hold as is
            self.error = self.error or f"ruckig {result.name} while stopping"
            self._rest()
            return True
        bp, bv, ba = out.new_position, out.new_velocity, out.new_acceleration
        bad_axes = self._walls.bad_axes
        for i in range(DOF):
            if all_axes or bad_axes[i]:
                self.position[i], self.velocity[i], self.acceleration[i] = bp[i], bv[i], ba[i]
            else:
                self.position[i], self.velocity[i], self.acceleration[i] = p[i], v[i], a[i]
        if all_axes and result == FINISHED:
            self._rest()
        return True
