"""Robot backends: the MXT packet codec, the MELFA UDP driver and the simulated controller.

The generator uses a :class:`Backend` without knowing which it has: :func:`make_backend` (the one factory,
used by the generator, the tests and the tools) builds one from the ``robot`` section of the config, or from a
kind and options. The Backend API is SI (metres, radians); the codec and the controller speak mm as MXT does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .controller import Faults, SimConfig, SimController
from .driver import MelfaDriver
from .sim import InProcessSim
from .state import Alarm, Backend, RobotError, RobotState

if TYPE_CHECKING:
    from dmpd.config import RobotConfig

KINDS = ("sim", "melfa")


def backend_options(robot: RobotConfig) -> dict[str, object]:
    """The options of the backend ``robot`` (the config's ``robot`` section) describes: every key that
    concerns the backend, under the name the backend takes it. (``feedback_tolerance``, ``feedback_time`` and
    ``singularity_margin_deg`` are the generator's and the plan's, which read them from the config.)"""
    options: dict[str, object] = {
        "cycle": robot.cycle,
        "lost_after": robot.lost_after,
        "filter_ms": float(robot.filter_ms),
        "servo_lag": robot.servo_lag,
    }
    if robot.backend == "melfa":
        options.update(
            host=robot.host,
            port=robot.port,
            open_timeout=robot.open_timeout,
            alarm_bit_top=robot.alarm_bit_top,
        )
    else:
        options.update(
            reply=robot.sim_reply,
            reply_delay=robot.sim_reply_delay,
            drift=robot.sim_drift,
            reset_on_ack=robot.sim_reset_on_ack,
        )
        if robot.alarm_bit_top is not None:  # the simulator reports on, and the session reads, these bits
            options["alarm_bit_top"] = robot.alarm_bit_top
    return options


def make_backend(kind: str | RobotConfig, **options: object) -> Backend:
    """A backend (not yet open): from a ``robot`` config section (``options`` override its values), or of
    ``kind`` "sim" (:class:`InProcessSim`, options are SimConfig fields and ``lost_after``) or "melfa"
    (:class:`MelfaDriver`: ``host``, ``port``, ``cycle``, ``lost_after``, ...)."""
    if not isinstance(kind, str):
        options = {**backend_options(kind), **options}
        kind = kind.backend
    if kind == "sim":
        return InProcessSim(**options)  # type: ignore[arg-type]
    if kind == "melfa":
        return MelfaDriver(**options)  # type: ignore[arg-type]
    raise ValueError(f"kind: {kind!r} is not a robot backend kind ({', '.join(KINDS)})")


__all__ = [
    "KINDS",
    "Alarm",
    "Backend",
    "Faults",
    "InProcessSim",
    "MelfaDriver",
    "RobotError",
    "RobotState",
    "SimConfig",
    "SimController",
    "backend_options",
    "make_backend",
]
