"""Zenoh key expressions of the dmpd interface (docs/design.md, "Zenoh key space"), under a prefix."""

from __future__ import annotations

from dataclasses import dataclass

from dmpd.config import check_key_prefix


@dataclass(frozen=True)
class Keys:
    """Every key of the interface for one prefix (default ``dmp``).

    ========== ============== =====================================================================
    key        how            effect
    ========== ============== =====================================================================
    goal       put            new goal ``[x, y, z]`` (m) for the running motion and the next play
    tau        put            new duration (s) of the running motion
    stop       put or get     smooth stop within the limits, then hold
    obstacles  put            point obstacles ``[[x, y, z], ...]``; ``[]`` clears
    play       get            approach (if a start is given) and play a stored motion
    teach      get            record, track, reconstruct, learn and store a motion
    motions/*  get/put/delete read, import, remove stored motions; ``motions/*`` lists
    runs       get            the run records kept (one MCAP file per play)
    runs/ID    get/delete     one run record's summary (``runs/ID/file``: the file itself); delete removes
    status     get            mode, motion, phase, robot link, limits, version
    state      pub            telemetry at about 50 Hz
    events     pub            state changes, rejected inputs, faults
    alive      liveliness     present while the daemon runs
    alive/ZID  liveliness     the same, naming the daemon's Zenoh id: a client takes replies from it
    ========== ============== =====================================================================
    """

    prefix: str = "dmp"

    def __post_init__(self) -> None:
        problem = check_key_prefix(self.prefix)
        if problem:
            raise ValueError(f"zenoh.prefix: {problem}")

    def _k(self, name: str) -> str:
        return f"{self.prefix}/{name}"

    @property
    def goal(self) -> str:
        return self._k("goal")

    @property
    def tau(self) -> str:
        return self._k("tau")

    @property
    def stop(self) -> str:
        return self._k("stop")

    @property
    def obstacles(self) -> str:
        return self._k("obstacles")

    @property
    def play(self) -> str:
        return self._k("play")

    @property
    def teach(self) -> str:
        return self._k("teach")

    @property
    def ack(self) -> str:
        """get: acknowledge a fault so that playing is allowed again (beyond docs/design.md's key table)."""
        return self._k("ack")

    @property
    def recognize(self) -> str:
        """get: rank the stored motions by similarity to a new demonstration (an addition, like ``ack``)."""
        return self._k("recognize")

    @property
    def arm_identify(self) -> str:
        """get: a small move near the arm's pose, and its model identified from the replies (an addition)."""
        return self._k("arm/identify")

    @property
    def motions(self) -> str:
        """The wildcard over every stored motion."""
        return self._k("motions/*")

    def motion(self, name: str) -> str:
        return self._k(f"motions/{name}")

    def motion_name(self, key: str) -> str:
        """The motion name of a ``<prefix>/motions/<name>`` key (the part after ``motions/``)."""
        head = self._k("motions/")
        if not key.startswith(head):
            raise ValueError(f"{key}: not a motion key")
        return key[len(head) :]

    @property
    def runs(self) -> str:
        """get: the run records kept, oldest first (an addition, like ``ack``)."""
        return self._k("runs")

    def run(self, run_id: str) -> str:
        """get: one run record's summary; delete: remove it."""
        return self._k(f"runs/{run_id}")

    def run_file(self, run_id: str) -> str:
        """get: one run record's MCAP file (bytes)."""
        return self._k(f"runs/{run_id}/file")

    @property
    def status(self) -> str:
        return self._k("status")

    @property
    def cameras(self) -> str:
        """get: the camera devices on the daemon's machine and the configured ones."""
        return self._k("cameras")

    @property
    def state(self) -> str:
        return self._k("state")

    @property
    def events(self) -> str:
        return self._k("events")

    @property
    def alive(self) -> str:
        return self._k("alive")

    def alive_token(self, zid: str) -> str:
        """The liveliness token that names the daemon: ``<prefix>/alive/<its Zenoh id>``."""
        return self._k(f"alive/{zid}")

    @property
    def alive_named(self) -> str:
        """Every token naming a daemon on this prefix (two of them: two processes claim one arm)."""
        return self._k("alive/*")
