"""The Motion record: everything needed to replay a learned DMP, and its exact (de)serialisation.

Fields (SI units, robot base frame): ``name``; ``weights`` (n_dims, n_bases), metres; ``K``, ``D``
(n_dims,), dimensionless; ``alpha`` of the canonical system; ``basis`` (phase centres, widths, spacing);
``x0``, ``g`` (n_dims,), metres, start and goal of the reference demonstration; ``tau`` its duration in
seconds; ``fit`` statistics of the learning (RMSE, max error, bases used, ...); ``created`` (ISO 8601,
UTC); ``source`` (free text: where the demonstration came from); ``schema_version``.

JSON and YAML keep every float exactly (both write ``repr(float)``, the shortest string that reads back to
the same double), so ``Motion.from_json(m.to_json()) == m`` bit for bit.

Validation. A Motion is checked once, when it is made (``__post_init__``): every place a motion enters (an
import over the bus, the library at load, a teach, the generator's play message and its ``--play`` file)
builds one, so one check guards them all. Types are exact (numbers are JSON numbers, never strings or
booleans), and the values lie in the ranges the online integrator is proven to handle for any sequence of
goal and tau changes and late wake-ups (tests/test_generator_robust.py):

* ``tau`` in [TAU_MIN, TAU_MAX] = [0.05, 3600] s, the range a play may ask for as well;
* ``alpha`` in [ALPHA_MIN, ALPHA_MAX] = [0.5, 50]: the phase at tau, ``exp(-alpha)``, stays between 0.61
  and 2e-22, far above the phase floor of the integrator (which keeps the phase positive however long a
  late wake-up makes one step), and the last basis centre of a time-spaced basis stays a normal float;
* ``K`` in [K_MIN, K_MAX] = [1, 1e4] and the damping ratio ``D / (2 sqrt K)`` in [ZETA_MIN, ZETA_MAX] =
  [0.25, 10]. The discretisation is exact (a matrix exponential), so it is stable for any K, D > 0; the bounds
  keep ``h K / tau^2`` (at most 4e6 h) well inside the floats for any cycle length h a late wake-up gives,
  and the damping makes every run settle, at the rate ``zeta sqrt(K) / tau`` (an undamped one never would);
* ``|x0|``, ``|g|`` at most MAX_EXTENT = 10 m; each weight ``|w_i| <= min(MAX_EXTENT / c_i,
  MAX_WEIGHT)`` with MAX_WEIGHT = 1e4 m: near its centre, where s is about c_i, basis i adds about
  ``c_i w_i`` to the forcing term, so that stays within 10 m (learned weights grow like 1 / c_i towards the
  end of the motion, where s is small); the forcing is s times a convex mixture of the weights, so
  ``|f| <= 1e4 m`` at any phase. The limiter clips the command to the box whatever the DMP does, and the
  tracking error that slows the phase stays finite;
* at most MAX_BASES = 500 basis functions with widths in (0, MAX_WIDTH = 1e100], so the exponent of the
  activations ``-h (s - c)^2`` is finite for every phase;
* ``fit`` a JSON object of finite numbers, strings, booleans and nulls (so it always serialises);
  ``source`` and ``created`` strings of at most MAX_TEXT characters.

`check_playable` adds what a play needs besides: three dimensions (x, y, z).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from dmpd.dmp.basis import Basis

SCHEMA_VERSION = 1
TAU_MIN = 0.05
TAU_MAX = 3600.0
ALPHA_MIN = 0.5
ALPHA_MAX = 50.0
K_MIN = 1.0
K_MAX = 1.0e4
ZETA_MIN = 0.25
ZETA_MAX = 10.0
MAX_EXTENT = 10.0
"""metres: bound of |x0|, |g| and of the forcing a basis function adds at its centre, |w_i| c_i."""
MAX_WEIGHT = 1.0e4
"""metres: bound of every |w_i|, hence of the forcing term at any phase."""
MAX_BASES = 500
MAX_WIDTH = 1.0e100
MAX_TEXT = 1000
"""characters of ``source`` and ``created``."""
MAX_NAME = 64
MAX_FIT_BYTES = 16384
PLAYABLE_DIMS = 3
_FIELDS = ("name", "weights", "K", "D", "alpha", "basis", "x0", "g", "tau", "fit", "created", "source")


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _fmt(v: Any) -> str:
    """A value for an error message, never longer than a few dozen characters (1e308 has 309 digits)."""
    if isinstance(v, float | np.floating):
        return f"{float(v):.6g}"
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _is_number(v: Any) -> bool:
    return not isinstance(v, bool | np.bool_) and isinstance(v, int | float | np.integer | np.floating)


def _check_numbers(value: Any, name: str, depth: int) -> None:
    """``value`` is nested lists of plain numbers (no strings, no booleans) of nesting ``depth``."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise ValueError(f"{name}: must be numbers, got an array of {value.dtype}")
        return
    if depth == 0:
        if not _is_number(value):
            raise ValueError(f"{name}: must be numbers, got {_fmt(value)}")
        return
    if not isinstance(value, list | tuple):
        raise ValueError(f"{name}: must be a list of numbers, got {_fmt(value)}")
    for item in value:
        _check_numbers(item, name, depth - 1)


def _array(value: Any, name: str, ndim: int) -> NDArray[np.float64]:
    _check_numbers(value, name, ndim)
    try:
        with np.errstate(over="ignore"):
            arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: must be numbers of one shape, got {_fmt(value)}") from None
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimension(s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    arr.setflags(write=False)
    return arr


def _scalar(value: Any, name: str, lo: float, hi: float, unit: str = "") -> float:
    if not _is_number(value):
        raise ValueError(f"{name}: must be a number, got {_fmt(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise ValueError(f"{name}: must be finite (the number is beyond the float range)") from None
    if not (math.isfinite(out) and lo <= out <= hi):
        raise ValueError(f"{name}: {_fmt(out)}{unit} is outside {lo:g}..{hi:g}{unit}")
    return out


def _check_within(arr: NDArray[np.float64], name: str, lo: float, hi: float, what: str = "") -> None:
    bad = np.flatnonzero(~((arr >= lo) & (arr <= hi)))
    if bad.size:
        v = float(arr.reshape(-1)[bad[0]])
        raise ValueError(f"{name}: {what}{_fmt(v)} is outside {lo:g}..{hi:g}")


def _check_fit(fit: Any) -> dict[str, Any]:
    """Statistics of the learning: a JSON object of finite numbers, strings, booleans, nulls (and lists or
    objects of them), so that a listing can always serialise it."""
    if not isinstance(fit, dict):
        raise ValueError("fit: must be a mapping of statistics")
    plain = _plain(fit)

    def walk(v: Any, where: str, depth: int) -> None:
        if depth > 4:
            raise ValueError(f"{where}: nested too deeply")
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{where}: must be finite (no NaN or inf)")
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{where}.{k}", depth + 1)
        elif isinstance(v, list):
            for i, x in enumerate(v):
                walk(x, f"{where}[{i}]", depth + 1)
        elif not (v is None or isinstance(v, str | bool | int | float)):
            raise ValueError(f"{where}: not a JSON value ({type(v).__name__})")

    walk(plain, "fit", 0)
    if len(json.dumps(plain, allow_nan=False)) > MAX_FIT_BYTES:
        raise ValueError(f"fit: more than {MAX_FIT_BYTES} bytes of statistics")
    return plain


def _plain(value: Any) -> Any:
    """numpy scalars and arrays to plain Python numbers and lists (exact)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _reject_constant(name: str) -> float:
    raise ValueError(f"motion JSON: {name} is not a finite number")


MOTION_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
"""Motion names: 1-64 characters, letters, digits, '_' and '-', starting with a letter or digit. No
separators, no dots (so no '..' and no hidden files), safe as a file name on every file system."""


def motion_name_problem(name: Any) -> str | None:
    """Why ``name`` is not a motion name (see :data:`MOTION_NAME`), or None when it is one."""
    if not isinstance(name, str):
        return f"expected a motion name (string), got {show(name)}"
    if not MOTION_NAME.fullmatch(name):
        return (
            f"{show(name)} is not a valid motion name: 1-64 letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )
    return None


def show(v: Any) -> str:
    """A value as an error message quotes it: JSON when it is JSON, else its repr; at most 40 characters."""
    try:
        s = json.dumps(v, allow_nan=False)
    except (TypeError, ValueError):
        s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


MIN_SAMPLES = 8
"""Samples a demonstration needs at least."""


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstration: sample times ``t`` (N,) in seconds, strictly increasing, and points ``x`` (N, d)."""

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    source: str = ""

    def __post_init__(self) -> None:
        try:
            t = np.array(self.t, dtype=float)
            x = np.array(self.x, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("demonstration: t and x must be numeric arrays") from None
        if t.ndim != 1:
            raise ValueError(f"demonstration.t: expected shape (N,), got {t.shape}")
        if x.ndim != 2 or x.shape[0] != t.shape[0] or x.shape[1] < 1:
            raise ValueError(f"demonstration.x: expected shape ({t.shape[0]}, n_dims), got {x.shape}")
        if t.shape[0] < MIN_SAMPLES:
            raise ValueError(f"demonstration: {t.shape[0]} samples, at least {MIN_SAMPLES} are needed")
        if not np.all(np.isfinite(t)):
            raise ValueError("demonstration.t: contains NaN or inf")
        if not np.all(np.isfinite(x)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(x), axis=1))[0])
            raise ValueError(f"demonstration.x: contains NaN or inf (first at sample {bad})")
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            bad = int(np.flatnonzero(steps <= 0.0)[0])
            raise ValueError(
                f"demonstration.t: timestamps must be strictly increasing (t[{bad + 1}] = {t[bad + 1]!r} "
                f"after t[{bad}] = {t[bad]!r})"
            )
        t.setflags(write=False)
        x.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "x", x)

    @property
    def n_dims(self) -> int:
        """Number of dimensions of the points."""
        return int(self.x.shape[1])


@dataclass(frozen=True, eq=False)
class Motion:
    """A learned movement primitive (see the module docstring for the fields)."""

    name: str
    weights: NDArray[np.float64]
    K: NDArray[np.float64]
    D: NDArray[np.float64]
    alpha: float
    basis: Basis
    x0: NDArray[np.float64]
    g: NDArray[np.float64]
    tau: float
    fit: dict[str, Any] = field(default_factory=dict)
    created: str = field(default_factory=_utc_now)
    source: str = ""
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        """The one validation of a motion (see the module docstring); ValueError naming the field."""
        if not isinstance(self.name, str) or not self.name or len(self.name) > MAX_NAME:
            raise ValueError(f"name: must be a string of 1-{MAX_NAME} characters, got {_fmt(self.name)}")
        if isinstance(self.schema_version, bool) or self.schema_version != SCHEMA_VERSION:
            raise ValueError(
                f"schema_version: this dmpd reads {SCHEMA_VERSION}, got {_fmt(self.schema_version)}"
            )
        w = _array(self.weights, "weights", 2)
        n, m = w.shape
        if n < 1 or m < 1:
            raise ValueError(f"weights: expected (n_dims, n_bases) with both >= 1, got {w.shape}")
        if m > MAX_BASES:
            raise ValueError(f"weights: {m} basis functions, at most {MAX_BASES}")
        values: dict[str, Any] = {"weights": w}
        for key in ("K", "D", "x0", "g"):
            arr = _array(getattr(self, key), key, 1)
            if arr.shape != (n,):
                raise ValueError(f"{key}: expected shape ({n},) to match weights, got {arr.shape}")
            values[key] = arr
        _check_within(values["K"], "K", K_MIN, K_MAX)
        zeta = values["D"] / (2.0 * np.sqrt(values["K"]))
        _check_within(zeta, "D", ZETA_MIN, ZETA_MAX, "a damping ratio D / (2 sqrt K) of ")
        for key in ("x0", "g"):
            _check_within(values[key], key, -MAX_EXTENT, MAX_EXTENT)
        values["alpha"] = _scalar(self.alpha, "alpha", ALPHA_MIN, ALPHA_MAX)
        values["tau"] = _scalar(self.tau, "tau", TAU_MIN, TAU_MAX, " s")
        if not isinstance(self.basis, Basis):
            raise ValueError(f"basis: expected a Basis, got {type(self.basis).__name__}")
        if self.basis.size != m:
            raise ValueError(f"basis: {self.basis.size} basis functions for {m} weights per dimension")
        _check_within(self.basis.widths, "basis.widths", 0.0, MAX_WIDTH)
        bound = weight_bounds(self.basis)
        bad = np.argwhere(np.abs(w) > bound)
        if bad.size:
            d, i = (int(v) for v in bad[0])
            raise ValueError(
                f"weights: weight {i} of dimension {d}, {_fmt(float(w[d, i]))} m, exceeds "
                f"{_fmt(float(bound[i]))} m (at most {MAX_EXTENT:g} m of forcing at its centre "
                f"{_fmt(float(self.basis.centres[i]))}, at most {MAX_WEIGHT:g} m)"
            )
        values["fit"] = _check_fit(self.fit)
        for key in ("created", "source"):
            text = getattr(self, key)
            if not isinstance(text, str) or len(text) > MAX_TEXT:
                raise ValueError(f"{key}: must be a string of at most {MAX_TEXT} characters")
        for key, val in values.items():
            object.__setattr__(self, key, val)

    @property
    def n_dims(self) -> int:
        """Number of dimensions (3 for a Cartesian motion)."""
        return int(self.weights.shape[0])

    @property
    def n_bases(self) -> int:
        """Number of basis functions per dimension."""
        return int(self.weights.shape[1])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Motion):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    # -- serialisation -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON/YAML-ready mapping (floats unchanged)."""
        return {
            "schema_version": self.schema_version,
            "name": self.name,
            "created": self.created,
            "source": self.source,
            "tau": self.tau,
            "alpha": self.alpha,
            "x0": self.x0.tolist(),
            "g": self.g.tolist(),
            "K": self.K.tolist(),
            "D": self.D.tolist(),
            "basis": {
                "spacing": self.basis.spacing,
                "centres": self.basis.centres.tolist(),
                "widths": self.basis.widths.tolist(),
            },
            "weights": self.weights.tolist(),
            "fit": _plain(self.fit),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Motion:
        """Inverse of `to_dict`; raises ValueError naming the missing or bad field."""
        if not isinstance(data, dict):
            raise ValueError(f"motion: expected a mapping, got {type(data).__name__}")
        version = data.get("schema_version")
        if isinstance(version, bool) or version != SCHEMA_VERSION:
            raise ValueError(f"schema_version: this dmpd reads {SCHEMA_VERSION}, got {_fmt(version)}")
        missing = [k for k in _FIELDS if k not in data and k not in ("fit", "created", "source")]
        if missing:
            raise ValueError(f"motion: missing field(s) {', '.join(missing)}")
        basis = data["basis"]
        if not isinstance(basis, dict) or not {"centres", "widths", "spacing"} <= basis.keys():
            raise ValueError("basis: expected a mapping with centres, widths and spacing")
        try:
            b = Basis(
                _array(basis["centres"], "basis.centres", 1),
                _array(basis["widths"], "basis.widths", 1),
                basis["spacing"],
            )
        except (TypeError, ValueError) as exc:
            text = str(exc)
            raise ValueError(text if text.startswith("basis") else f"basis: {text}") from None
        return cls(
            name=data["name"],
            weights=data["weights"],
            K=data["K"],
            D=data["D"],
            alpha=data["alpha"],
            basis=b,
            x0=data["x0"],
            g=data["g"],
            tau=data["tau"],
            fit={} if data.get("fit") is None else data["fit"],
            created=data.get("created", ""),
            source=data.get("source", ""),
            schema_version=version,
        )

    def to_json(self) -> str:
        """JSON text (floats exact; NaN and inf are refused)."""
        return json.dumps(self.to_dict(), allow_nan=False, indent=1)

    @classmethod
    def from_json(cls, text: str | bytes) -> Motion:
        """Parse `to_json` output; malformed JSON raises ValueError."""
        try:
            data = json.loads(text, parse_constant=_reject_constant)
        except json.JSONDecodeError as exc:
            raise ValueError(f"motion JSON: {exc}") from None
        return cls.from_dict(data)

    def to_yaml(self) -> str:
        """YAML text (PyYAML writes repr(float), so floats read back exactly)."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=1_000_000)

    @classmethod
    def from_yaml(cls, text: str | bytes) -> Motion:
        """Parse `to_yaml` output; malformed YAML raises ValueError."""
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"motion YAML: {exc}") from None
        return cls.from_dict(data)


def weight_bounds(basis: Basis) -> NDArray[np.float64]:
    """The largest |w_i| a motion may have for each basis function: ``min(MAX_EXTENT / c_i, MAX_WEIGHT)``."""
    return np.minimum(MAX_EXTENT / basis.centres, MAX_WEIGHT)


def check_playable(motion: Motion) -> Motion:
    """``motion`` if the generator can play it (three dimensions, x, y, z); ValueError otherwise.

    Everything else a play needs is guaranteed by the Motion itself (see the module docstring)."""
    if motion.n_dims != PLAYABLE_DIMS:
        raise ValueError(
            f"weights: a playable motion has {PLAYABLE_DIMS} dimensions (x, y, z), "
            f"this one has {motion.n_dims}"
        )
    return motion
