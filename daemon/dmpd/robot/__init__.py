"""Robot backends: the MXT packet codec, the MELFA UDP driver and the simulated controller.

The generator uses a :class:`Backend` without knowing which it has: :func:`make_backend` builds one from a
kind and options. The Backend API is SI (metres, radians); the codec and the controller speak mm as MXT does.
"""

from __future__ import annotations

from .controller import SimConfig, SimController
from .driver import MelfaDriver
from .sim import InProcessSim
from .state import Alarm, Backend, RobotError, RobotState

KINDS = ("sim", "melfa")


def make_backend(kind: str, **options: object) -> Backend:
    """A backend of ``kind``: "sim" (:class:`InProcessSim`, options are SimConfig fields and ``lost_after``)
    or "melfa" (:class:`MelfaDriver`: ``host``, ``port``, ``cycle``, ``lost_after``, ...)."""
    if kind == "sim":
        return InProcessSim(**options)  # type: ignore[arg-type]
    if kind == "melfa":
        return MelfaDriver(**options)  # type: ignore[arg-type]
    raise ValueError(f"kind: {kind!r} is not a robot backend kind ({', '.join(KINDS)})")


__all__ = [
    "KINDS",
    "Alarm",
    "Backend",
    "InProcessSim",
    "MelfaDriver",
    "RobotError",
    "RobotState",
    "SimConfig",
    "SimController",
    "make_backend",
]
