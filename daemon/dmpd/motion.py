"""The Motion record: everything needed to replay a learned DMP, and its exact (de)serialisation.

Fields (SI units, robot base frame): ``name``; ``weights`` (n_dims, n_bases), metres; ``K``, ``D``
(n_dims,), dimensionless; ``alpha`` of the canonical system; ``basis`` (phase centres, widths, spacing);
``x0``, ``g`` (n_dims,), metres, start and goal of the reference demonstration; ``tau`` its duration in
seconds; ``fit`` statistics of the learning (RMSE, max error, bases used, ...); ``created`` (ISO 8601,
UTC); ``source`` (free text: where the demonstration came from); ``schema_version``.

JSON and YAML keep every float exactly (both write ``repr(float)``, the shortest string that reads back to
the same double), so ``Motion.from_json(m.to_json()) == m`` bit for bit.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from dmpd.dmp.basis import Basis

SCHEMA_VERSION = 1
_FIELDS = ("name", "weights", "K", "D", "alpha", "basis", "x0", "g", "tau", "fit", "created", "source")


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _array(value: Any, name: str, ndim: int) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be numbers, got {value!r}") from None
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimension(s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    arr.setflags(write=False)
    return arr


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
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: must be a non-empty string, got {self.name!r}")
        w = _array(self.weights, "weights", 2)
        n, m = w.shape
        if n < 1 or m < 1:
            raise ValueError(f"weights: expected (n_dims, n_bases) with both >= 1, got {w.shape}")
        values: dict[str, Any] = {"weights": w}
        for key in ("K", "D", "x0", "g"):
            arr = _array(getattr(self, key), key, 1)
            if arr.shape != (n,):
                raise ValueError(f"{key}: expected shape ({n},) to match weights, got {arr.shape}")
            values[key] = arr
        if np.any(values["K"] <= 0.0):
            raise ValueError("K: spring constants must be > 0")
        if np.any(values["D"] < 0.0):
            raise ValueError("D: damping must be >= 0")
        for key in ("alpha", "tau"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)):
                raise ValueError(f"{key}: must be a number, got {val!r}")
            if not (math.isfinite(float(val)) and float(val) > 0.0):
                raise ValueError(f"{key}: must be finite and > 0, got {val!r}")
            values[key] = float(val)
        if not isinstance(self.basis, Basis):
            raise ValueError(f"basis: expected a Basis, got {type(self.basis).__name__}")
        if self.basis.size != m:
            raise ValueError(f"basis: {self.basis.size} basis functions for {m} weights per dimension")
        if not isinstance(self.fit, dict):
            raise ValueError("fit: must be a mapping of statistics")
        if not isinstance(self.created, str) or not isinstance(self.source, str):
            raise ValueError("created, source: must be strings")
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(f"schema_version: this dmpd reads {SCHEMA_VERSION}, got {self.schema_version!r}")
        values["fit"] = _plain(self.fit)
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
        if version != SCHEMA_VERSION:
            raise ValueError(f"schema_version: this dmpd reads {SCHEMA_VERSION}, got {version!r}")
        missing = [k for k in _FIELDS if k not in data and k not in ("fit", "created", "source")]
        if missing:
            raise ValueError(f"motion: missing field(s) {', '.join(missing)}")
        basis = data["basis"]
        if not isinstance(basis, dict) or not {"centres", "widths", "spacing"} <= basis.keys():
            raise ValueError("basis: expected a mapping with centres, widths and spacing")
        try:
            b = Basis(
                np.array(basis["centres"], dtype=float),
                np.array(basis["widths"], dtype=float),
                basis["spacing"],
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"basis: {exc}") from None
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
            fit=data.get("fit") or {},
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
