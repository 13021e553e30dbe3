"""The daemon's YAML configuration: schema, defaults and validation.

Every section is a frozen dataclass whose fields carry their documentation and check. ``load_config`` reads
a YAML file, refuses unknown keys and bad values with a :class:`ConfigError` naming the key path and what is
expected (``robot.port: expected an integer in 1..65535, got 'abc'``), and fills the rest with defaults.
Units are SI (metres, seconds) except where a name says otherwise (``filter_ms``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

Vec3 = tuple[float, float, float]


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid; the message names the key path."""


def _opt(default: Any, doc: str, check: Callable[[Any], str | None] | None = None) -> Any:
    """A dataclass field with its documentation and an optional check returning an error or None."""
    if isinstance(default, list | dict):
        raise TypeError("use tuples for defaults")
    return field(default=default, metadata={"doc": doc, "check": check})


def _positive(v: Any) -> str | None:
    if isinstance(v, tuple):
        return None if all(x > 0 for x in v) else "every component must be > 0"
    return None if v > 0 else "must be > 0"


def _cycle(v: float) -> str | None:
    return None if 0.0 < v < 1.0 else "must be a positive number of seconds below 1"


def check_key_prefix(prefix: str) -> str | None:
    """Why ``prefix`` cannot prefix the bus keys (wildcards, an edge '/', an empty chunk, empty), or None if
    it can."""
    if (
        not prefix
        or prefix.startswith("/")
        or prefix.endswith("/")
        or "//" in prefix
        or any(c in prefix for c in "*$?#")
    ):
        return f"{prefix!r} is not a plain key prefix (no wildcards, no edge '/', no empty chunk '//')"
    return None


def _plain_name(v: str) -> str | None:
    if not v or any(c in v for c in ":\n\r\t ") or not v.isprintable():
        return "expected a user name without ':' or white space"
    return None


def _range(lo: float, hi: float) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        return None if lo <= v <= hi else f"must be in {lo}..{hi}"

    return check


@dataclass(frozen=True)
class ZenohConfig:
    prefix: str = _opt(
        "dmp",
        "prefix of every key (dmp/goal, dmp/play, ...); one per arm in a cell: cell1/arm1/dmp",
        check_key_prefix,
    )
    mode: Literal["peer", "client"] = _opt("peer", "zenoh session mode of the daemon")
    listen: tuple[str, ...] = _opt(("tcp/127.0.0.1:7447",), "endpoints the daemon listens on")
    connect: tuple[str, ...] = _opt((), "endpoints (routers, peers) the daemon connects to")
    multicast_scouting: bool = _opt(False, "multicast scouting; off so the robot PC does not chatter")
    config_file: str | None = _opt(
        None, "a zenoh JSON5 config merged underneath these settings (TLS, user/password, ACL)"
    )
    user: str | None = _opt(
        None,
        "user/password authentication: the daemon's (and its generator's) user name; its password is "
        "its line in users_file (docs/cell.md)",
        _plain_name,
    )
    users_file: str | None = _opt(
        None,
        "user/password authentication: file of user:password lines; who may connect to the daemon "
        "(its own user included: the generator connects as it)",
    )
    tls_root_ca: str | None = _opt(
        None, "mutual TLS on tls/ endpoints: the cell's CA certificate (PEM) that signs every certificate"
    )
    tls_certificate: str | None = _opt(None, "mutual TLS: this daemon's certificate (PEM, signed by the CA)")
    tls_private_key: str | None = _opt(None, "mutual TLS: this daemon's private key (PEM; keep it 0600)")
    insecure: bool = _opt(
        False,
        "allow a listen endpoint beyond loopback without authentication (anyone on the network may "
        "then move the arm); warned at every start",
    )


@dataclass(frozen=True)
class StoreConfig:
    path: str = _opt(
        "",
        "motion library directory; empty: $STATE_DIRECTORY/motions under systemd, "
        "else ~/.local/state/dmpd/motions",
    )


@dataclass(frozen=True)
class RobotConfig:
    backend: Literal["sim", "melfa"] = _opt(
        "sim", "sim: the simulated controller in-process; melfa: MXT over UDP (a real one or dmpd-melfa-sim)"
    )
    host: str = _opt("127.0.0.1", "controller address (melfa backend)")
    port: int = _opt(10000, "controller UDP port (melfa backend)", _range(1, 65535))
    cycle: float = _opt(
        0.00711,
        "the controller's control cycle in s: 0.00711 (CR750/CR751, CR800-Q, CRn-500 with H7 software), "
        "0.0035 (CR800-R/D); the generator locks onto the controller's own clock from its replies",
        _cycle,
    )
    lost_after: float = _opt(
        0.1,
        "seconds without a reply that make a lost link (a blind stop follows); 14 cycles: a reply may come 2 "
        "cycles late, and a PC without real-time guarantees stalls for tens of milliseconds",
        _range(0.001, 1.0),
    )
    open_timeout: float = _opt(
        1.0,
        "seconds a session start (and the reconnect of an ack) waits for the controller",
        _range(0.01, 60.0),
    )
    filter_ms: int = _opt(
        10,
        "Mxt filter time constant, ms: the one of the robot program's Mxt line (melfa), the simulator's; "
        "the arm model until one is identified (dmpctl arm identify, every motion)",
        _range(0, 1000),
    )
    servo_lag: float = _opt(
        0.02,
        "time constant of the encoders behind the filtered command, s (the simulator's too): a guess "
        "until the arm is identified (dmpctl arm identify, every motion); 30 % off it is warned",
        _range(0, 1),
    )
    feedback_tolerance: float = _opt(
        0.01,
        "how far the controller's reported positions may be from what the commands make of a healthy arm, m",
        _positive,
    )
    feedback_time: float = _opt(
        0.1, "for how long beyond feedback_tolerance before it is a FAULT, s", _range(0.0, 10.0)
    )
    alarm_bit_top: int | None = _opt(
        None,
        "first of 16 output bits carrying the controller's error number (docs/melfa.md); null: not read "
        "(melfa), the simulator's bits 900.. (sim; on a real MELFA 900-907 are the hand outputs)",
        _range(0, 32767),
    )
    sim_reply: Literal["boundary", "immediate"] = _opt(
        "boundary",
        "sim backend: boundary: the simulated controller runs its own cycle and answers at its end, as a "
        "real one; immediate: one cycle per packet, answered at once (unit tests)",
    )
    sim_reply_delay: int = _opt(
        0, "sim backend, boundary: whole cycles the simulated controller answers later", _range(0, 2)
    )
    sim_drift: float = _opt(
        0.0,
        "sim backend, boundary: the simulated controller's cycle is cycle * (1 + sim_drift)",
        _range(-0.01, 0.01),
    )
    sim_reset_on_ack: bool = _opt(
        True,
        "sim backend: dmpctl ack is the in-process controller's reset (it has no operation panel): a latched "
        "alarm is cleared and its program started again, as an operator's RESET and start would",
    )
    singularity_margin_deg: float = _opt(
        5.0,
        "a plan keeps |J5| at least this far from the wrist singularity (J5 = 0), deg; 0: not checked",
        _range(0.0, 45.0),
    )


@dataclass(frozen=True)
class LimitsConfig:
    velocity: Vec3 = _opt((0.25, 0.25, 0.25), "max Cartesian velocity per axis, m/s", _positive)
    acceleration: Vec3 = _opt((2.0, 2.0, 2.0), "max acceleration per axis, m/s^2", _positive)
    jerk: Vec3 = _opt((20.0, 20.0, 20.0), "max jerk per axis, m/s^3", _positive)


@dataclass(frozen=True)
class WorkspaceConfig:
    min: Vec3 = _opt((0.28, -0.28, 0.12), "lower corner of the workspace box, m (robot base frame)")
    max: Vec3 = _opt((0.50, 0.28, 0.52), "upper corner of the workspace box, m (robot base frame)")

    def contains(self, p: typing.Sequence[float]) -> bool:
        """True when the point lies inside the box (boundary included)."""
        return all(lo <= x <= hi for lo, x, hi in zip(self.min, p, self.max, strict=True))


@dataclass(frozen=True)
class GeneratorConfig:
    priority: int = _opt(50, "SCHED_FIFO priority of the generator process; 0: do not ask", _range(0, 99))
    cpu: int | None = _opt(None, "CPU the generator is pinned to; null: no pinning", _range(0, 4095))
    state_rate: float = _opt(50.0, "dmp/state publication rate, Hz", _range(1.0, 500.0))
    goal_filter: float = _opt(0.1, "time constant of the goal filter, s", _positive)
    phase_stop_gain: float = _opt(
        1.0e4,
        "a_e of phase stopping, 1/m^2: the phase halves its speed at 1 cm tracking error",
        _range(0, 1e9),
    )
    settle_tolerance: float = _opt(
        0.0005, "distance to the goal from which a direct jerk-limited move lands on it, m", _positive
    )
    temporal_coupling: bool = _opt(
        True,
        "slow the DMP's own time (phase and transformation together) so that its path stays within the "
        "velocity/acceleration/jerk limits; false: phase stopping alone",
    )
    settle_timeout: float = _opt(
        3.0,
        "SETTLING lasting longer than this many taus (and at least this many seconds) ends the run with an "
        "error event and a smooth stop",
        _positive,
    )


@dataclass(frozen=True)
class CameraConfig:
    source: str = _opt("demo", "demo (the shipped recording), a recording directory, or live")
    left: str = _opt("0", "live: left camera device index or path")
    right: str = _opt("1", "live: right camera device index or path; empty with side_by_side")
    side_by_side: bool = _opt(False, "live: one device delivering left|right in one frame")
    width: int = _opt(640, "live: frame width per camera, px", _range(16, 8192))
    height: int = _opt(480, "live: frame height, px", _range(16, 8192))
    calibration: str | None = _opt(None, "stereo calibration YAML; null: the recording's calibration.yaml")
    hsv_lower: Vec3 | None = _opt(None, "HSV lower threshold (OpenCV ranges); null: from the sample region")
    hsv_upper: Vec3 | None = _opt(None, "HSV upper threshold; hue below lower means it wraps around 0")
    sample_region: tuple[int, int, int, int] | None = _opt(
        None, "x, y, w, h of the ball in the first left frame; null: the ball is found automatically"
    )


@dataclass(frozen=True)
class TeachConfig:
    seconds: float = _opt(6.0, "live recording length for a teach, s", _range(0.5, 600.0))
    countdown: int = _opt(3, "live teach: seconds counted down (in events) before recording", _range(0, 30))
    recordings: str = _opt(
        "",
        "where live teaches keep their recordings; empty: recordings/ beside the motion library",
    )
    keep_recordings: int = _opt(
        20, "live recordings kept (the newest); older ones are deleted after a teach", _range(0, 10000)
    )
    n_bases: int | None = _opt(None, "basis functions; null: chosen from the demonstration", _range(2, 500))
    K: float = _opt(
        150.0, "spring constant of the transformation system (a motion's K is 1..1e4)", _range(1.0, 1e4)
    )
    D: float | None = _opt(None, "damping; null: 2 sqrt(K) (critically damped)", _positive)
    spacing: Literal["time", "phase"] = _opt("time", "basis centres equally spaced in time or in phase")
    recording_roots: tuple[str, ...] = _opt(
        (),
        "directories a teach or recognize may read recordings from (and below them); the shipped demo "
        "recording, camera.source and the live recordings next to the library are always allowed",
    )


@dataclass(frozen=True)
class RunsConfig:
    record: bool = _opt(True, "record every play (commands, replies, DMP state, events) as an MCAP file")
    path: str = _opt("", "where the run records are kept; empty: runs/ beside the motion library")
    keep: int = _opt(
        100, "run records kept (the newest); older ones are deleted when a run ends", _range(0, 100000)
    )


@dataclass(frozen=True)
class Config:
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    store: StoreConfig = field(default_factory=StoreConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    generator: GeneratorConfig = field(default_factory=GeneratorConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    teach: TeachConfig = field(default_factory=TeachConfig)
    runs: RunsConfig = field(default_factory=RunsConfig)

    def runs_path(self) -> Path:
        """Where the run records are kept (see ``runs.path``)."""
        if self.runs.path:
            return Path(self.runs.path).expanduser()
        return self.store_path().parent / "runs"

    def recordings_path(self) -> Path:
        """Where live teaches keep their recordings (see ``teach.recordings``)."""
        if self.teach.recordings:
            return Path(self.teach.recordings).expanduser()
        return self.store_path().parent / "recordings"

    def arm_model_path(self) -> Path:
        """Where the arm model identified from the replies is kept: ``arm_model.json`` beside the motion
        library (``$STATE_DIRECTORY`` under systemd)."""
        return self.store_path().parent / "arm_model.json"

    def store_path(self) -> Path:
        """The motion library directory this config resolves to (see ``store.path``)."""
        if self.store.path:
            return Path(self.store.path).expanduser()
        state = os.environ.get("STATE_DIRECTORY")
        if state:
            return Path(state.split(":")[0]) / "motions"
        return Path("~/.local/state/dmpd/motions").expanduser()

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for tuples), as YAML would hold it."""

        def plain(v: Any) -> Any:
            if isinstance(v, tuple):
                return [plain(x) for x in v]
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            return v

        return plain(dataclasses.asdict(self))


def _describe(v: Any) -> str:
    return repr(v) if not isinstance(v, str) or len(v) < 60 else repr(v[:57] + "...")


def _convert(path: str, tp: Any, v: Any) -> Any:
    """Convert the YAML value ``v`` to the annotated type ``tp`` or raise ConfigError naming ``path``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(path, inner, v)
    if origin is Literal:
        if v not in args:
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(f"{path}: expected one of {choices}, got {_describe(v)}")
        return v
    if origin is tuple:
        if not isinstance(v, list | tuple):
            raise ConfigError(f"{path}: expected a list, got {_describe(v)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(f"{path}[{i}]", args[0], x) for i, x in enumerate(v))
        if len(v) != len(args):
            raise ConfigError(f"{path}: expected a list of {len(args)} values, got {len(v)}")
        return tuple(_convert(f"{path}[{i}]", a, x) for i, (a, x) in enumerate(zip(args, v, strict=True)))
    if tp is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{path}: expected true or false, got {_describe(v)}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{path}: expected an integer, got {_describe(v)}")
        return v
    if tp is float:
        try:
            finite = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
        except OverflowError:  # an integer beyond the float range
            finite = False
        if not finite:
            raise ConfigError(f"{path}: expected a finite number, got {_describe(v)}")
        return float(v)
    if tp is str:
        if isinstance(v, int | float) and not isinstance(v, bool):
            return str(v)  # camera indices may be written as numbers
        if not isinstance(v, str):
            raise ConfigError(f"{path}: expected a string, got {_describe(v)}")
        return v
    raise TypeError(f"unsupported config type {tp!r} at {path}")


def _build(cls: type, path: str, data: Any) -> Any:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'config'}: expected a mapping of keys, got {_describe(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields), key=str)  # YAML keys may be numbers too
    if unknown:
        where = f"{path}." if path else ""
        known = ", ".join(fields)
        raise ConfigError(f"{where}{unknown[0]}: unknown key (known here: {known})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{path}.{name}" if path else name
        if name not in data:
            continue
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            values[name] = _build(tp, key, data[name])
            continue
        value = _convert(key, tp, data[name])
        check = f.metadata.get("check")
        if check is not None and value is not None:
            problem = check(value)
            if problem:
                raise ConfigError(f"{key}: {problem}, got {_describe(data[name])}")
        values[name] = value
    return cls(**values)


def config_from_dict(data: Mapping[str, Any] | None) -> Config:
    """Validate plain data (as parsed from YAML) into a :class:`Config`."""
    cfg = _build(Config, "", data)
    z = cfg.zenoh
    if (z.user is None) != (z.users_file is None):
        missing = "zenoh.users_file" if z.users_file is None else "zenoh.user"
        raise ConfigError(
            f"{missing}: required with {'zenoh.user' if z.users_file is None else 'zenoh.users_file'} "
            "(the users file holds the daemon's own password, which its generator presents too)"
        )
    tls = {
        "tls_root_ca": z.tls_root_ca,
        "tls_certificate": z.tls_certificate,
        "tls_private_key": z.tls_private_key,
    }
    if any(v is not None for v in tls.values()) and None in tls.values():
        missing = next(k for k, v in tls.items() if v is None)
        raise ConfigError(
            f"zenoh.{missing}: mutual TLS needs all of tls_root_ca, tls_certificate, tls_private_key"
        )
    ws = cfg.workspace
    for i, axis in enumerate("xyz"):
        if not ws.min[i] < ws.max[i]:
            raise ConfigError(f"workspace.min[{i}]: must be below workspace.max[{i}] ({axis} axis)")
    return cfg


def load_config(path: str | os.PathLike[str] | None) -> Config:
    """Read and validate a YAML config file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the config file ({e.strerror})") from None
    return parse_config(text, p)


def parse_config(text: str, source: str | os.PathLike[str]) -> Config:
    """Validate the YAML ``text`` of a config file; errors start with ``source`` (the file's path)."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: not valid YAML ({e})") from None
    try:
        return config_from_dict(data)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def describe_schema() -> str:
    """A commented YAML rendering of every key with its default and documentation."""
    lines: list[str] = []

    def walk(cls: type, indent: str) -> None:
        for f in dataclasses.fields(cls):
            if f.default_factory is not dataclasses.MISSING:  # a nested section
                lines.append(f"{indent}{f.name}:")
                walk(f.default_factory, indent + "  ")
                continue
            default = yaml.safe_dump(
                list(f.default) if isinstance(f.default, tuple) else f.default,
                default_flow_style=True,
            ).strip()
            default = default.removesuffix("...").strip()
            lines.append(f"{indent}# {f.metadata['doc']}")
            lines.append(f"{indent}{f.name}: {default}")

    walk(Config, "")
    return "\n".join(lines) + "\n"
