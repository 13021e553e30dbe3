"""The motion library on disk: one directory, one human-readable file per motion plus its demonstrations.

Layout of ``path``::

    <name>.json       the Motion (``Motion.to_dict``) as indented JSON; its presence is what makes a motion
    <name>.demo.csv   the demonstrations it was learned from: header ``demo,t,x,y,z`` (s, m), one row a sample

Names pass :func:`dmpd.bus.payloads.check_motion_name` (no separators, no dots, 1-64 safe characters), so a
name can never reach outside the directory and ``<name>.demo.csv`` never collides with another motion.

Every write is atomic: a temporary dot-file in the same directory is written, flushed and fsync'd, renamed
over the target (rename(2) is atomic within a file system) and the directory is fsync'd so the rename itself
survives a power cut. The demonstrations are written before the motion file, which commits the pair; a crash
in between leaves the previous motion (or none) plus an unused demonstration file, never a half file.
Temporary files left by a crash are removed when the store is opened. A lock serialises writers and keeps a
reader from seeing a new demonstration file with the old motion.

Export documents (``export``/``import_document``, and the payload of a put on ``dmp/motions/<name>``)::

    {"format": "dmpd-motion", "version": 1, "motion": {...Motion.to_dict()...},
     "demonstrations": [{"t": [...], "x": [[x, y, z], ...]}, ...]}

A bare ``Motion.to_dict()`` is accepted on import as well (no demonstrations).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import tempfile
import threading
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dmpd.bus.payloads import PayloadError, check_motion_name
from dmpd.learn import Demonstration
from dmpd.motion import Motion

FORMAT = "dmpd-motion"
VERSION = 1
MOTION_SUFFIX = ".json"
DEMO_SUFFIX = ".demo.csv"
_TMP_PREFIX = ".tmp-"


class StoreError(ValueError):
    """A library operation failed; the message says which motion and why."""


class UnknownMotion(StoreError, KeyError):
    """No motion of that name is stored."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class MotionExists(StoreError):
    """A motion of that name is stored and overwriting was not asked for."""


class BrokenMotion(StoreError):
    """A motion file exists but cannot be read back (edited by hand, wrong version, ...)."""


def _check_name(name: Any) -> str:
    try:
        return check_motion_name("store", name, "name")
    except PayloadError as e:
        raise StoreError(f"motion name: {e.reason}") from None


class MotionStore:
    """The motion library in directory ``path`` (created if missing). Thread-safe."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StoreError(f"motion library {self.path}: cannot create it ({e.strerror})") from None
        if not os.access(self.path, os.W_OK | os.X_OK):
            raise StoreError(f"motion library {self.path}: not writable by this user")
        self._lock = threading.RLock()
        for stale in self.path.glob(f"{_TMP_PREFIX}*"):
            with contextlib.suppress(OSError):
                stale.unlink()

    # -- reading -------------------------------------------------------------------------------------------
    def names(self) -> list[str]:
        """Names of every motion file, sorted (broken ones included)."""
        out = []
        for p in self.path.glob(f"*{MOTION_SUFFIX}"):
            name = p.name[: -len(MOTION_SUFFIX)]
            if not p.name.startswith(".") and _valid(name):
                out.append(name)
        return sorted(out)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and _valid(name) and self._motion_file(name).is_file()

    def load(self, name: str) -> Motion:
        """The stored motion; UnknownMotion or BrokenMotion otherwise."""
        with self._lock:
            return self._load(_check_name(name))

    def demonstrations(self, name: str) -> list[Demonstration]:
        """The demonstrations stored with a motion (possibly none)."""
        with self._lock:
            _check_name(name)
            if not self._motion_file(name).is_file():
                raise UnknownMotion(f"no motion named {name!r} in {self.path}")
            return self._load_demos(name)

    def entries(self) -> list[dict[str, Any]]:
        """A summary of every motion. A broken file gives ``{"name", "ok": False, "error"}`` and the listing
        goes on: one bad file must not hide the others."""
        out: list[dict[str, Any]] = []
        for name in self.names():
            try:
                with self._lock:
                    motion = self._load(name)
                    demos = self._load_demos(name)
            except UnknownMotion:
                continue  # removed since names() looked
            except StoreError as e:
                out.append({"name": name, "ok": False, "error": str(e)})
                continue
            out.append({"name": name, "ok": True, **summary(motion), "demonstrations": len(demos)})
        return out

    def export(self, name: str) -> dict[str, Any]:
        """The export document of one motion (JSON-ready)."""
        with self._lock:
            motion = self.load(name)
            demos = self._load_demos(name)
        return {
            "format": FORMAT,
            "version": VERSION,
            "motion": motion.to_dict(),
            "demonstrations": [{"t": d.t.tolist(), "x": d.x.tolist()} for d in demos],
        }

    # -- writing -------------------------------------------------------------------------------------------
    def save(
        self, motion: Motion, demonstrations: Sequence[Demonstration] = (), overwrite: bool = False
    ) -> None:
        """Store a motion under ``motion.name`` with its demonstrations, atomically."""
        name = _check_name(motion.name)
        text = json.dumps(motion.to_dict(), indent=2, allow_nan=False) + "\n"
        demos = _demo_csv(demonstrations)
        with self._lock:
            if not overwrite and self._motion_file(name).exists():
                raise MotionExists(f"a motion named {name!r} exists; pass overwrite to replace it")
            if demos is None:
                with contextlib.suppress(FileNotFoundError):
                    self._demo_file(name).unlink()
            else:
                _atomic_write(self._demo_file(name), demos)
            _atomic_write(self._motion_file(name), text)

    def delete(self, name: str) -> None:
        """Remove a motion and its demonstrations; UnknownMotion if there is none."""
        with self._lock:
            _check_name(name)
            try:
                self._motion_file(name).unlink()
            except FileNotFoundError:
                raise UnknownMotion(f"no motion named {name!r} in {self.path}") from None
            with contextlib.suppress(FileNotFoundError):
                self._demo_file(name).unlink()
            _fsync_dir(self.path)

    def import_document(self, doc: Any, name: str | None = None, overwrite: bool = False) -> Motion:
        """Store an export document (or a bare motion dict). ``name`` renames the motion (the bus key wins
        over the name inside the document). Nothing is written when anything in it is invalid."""
        if not isinstance(doc, dict):
            raise StoreError("motion document: expected a JSON object")
        if "motion" in doc and isinstance(doc.get("motion"), dict):
            if doc.get("format", FORMAT) != FORMAT:
                raise StoreError(f"motion document: format {doc.get('format')!r}, expected {FORMAT!r}")
            if doc.get("version", VERSION) != VERSION:
                raise StoreError(
                    f"motion document: version {doc.get('version')!r}, this dmpd reads {VERSION}"
                )
            unknown = sorted(set(doc) - {"format", "version", "motion", "demonstrations"})
            if unknown:
                raise StoreError(f"motion document: unknown field {unknown[0]!r}")
            motion_data, demo_data = doc["motion"], doc.get("demonstrations", [])
        else:
            motion_data, demo_data = doc, []
        try:
            motion = Motion.from_dict(motion_data)
        except (ValueError, TypeError, KeyError) as e:
            raise StoreError(f"motion document: not a valid motion ({_reason(e)})") from None
        if name is not None and name != motion.name:
            motion = dataclasses.replace(motion, name=_check_name(name))
        demos = _parse_demos(demo_data)
        self.save(motion, demos, overwrite=overwrite)
        return motion

    # -- internals -----------------------------------------------------------------------------------------
    def _motion_file(self, name: str) -> Path:
        return self.path / f"{name}{MOTION_SUFFIX}"

    def _demo_file(self, name: str) -> Path:
        return self.path / f"{name}{DEMO_SUFFIX}"

    def _load(self, name: str) -> Motion:
        path = self._motion_file(name)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise UnknownMotion(f"no motion named {name!r} in {self.path}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise BrokenMotion(f"{path.name}: cannot be read ({_reason(e)})") from None
        try:
            motion = Motion.from_dict(json.loads(text))
        except (ValueError, TypeError, KeyError, RecursionError) as e:
            raise BrokenMotion(
                f"{path.name}: not a valid motion ({_reason(e)}); fix or remove the file"
            ) from None
        if motion.name != name:
            raise BrokenMotion(f"{path.name}: holds motion {motion.name!r}; the file name must match")
        return motion

    def _load_demos(self, name: str) -> list[Demonstration]:
        path = self._demo_file(name)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return []
        except (OSError, UnicodeDecodeError) as e:
            raise BrokenMotion(f"{path.name}: cannot be read ({_reason(e)})") from None
        try:
            rows = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
            if rows.size == 0:
                return []
            if rows.shape[1] != 5 or not np.all(np.isfinite(rows)):
                raise ValueError("expected finite columns demo,t,x,y,z")
            ids = rows[:, 0].astype(int)
            return [Demonstration(rows[ids == i, 1], rows[ids == i, 2:]) for i in np.unique(ids)]
        except ValueError as e:
            raise BrokenMotion(f"{path.name}: not a demonstration table ({_reason(e)})") from None


def summary(motion: Motion) -> dict[str, Any]:
    """The fields of a motion a listing shows (JSON-ready)."""
    fit = motion.fit
    return {
        "tau": motion.tau,
        "n_bases": motion.n_bases,
        "x0": motion.x0.tolist(),
        "g": motion.g.tolist(),
        "created": motion.created,
        "source": motion.source,
        "rmse": fit.get("rmse"),
    }


def _valid(name: str) -> bool:
    try:
        check_motion_name("store", name)
    except PayloadError:
        return False
    return True


def _reason(e: BaseException) -> str:
    text = str(e.args[0]) if isinstance(e, KeyError) and e.args else str(e)
    return text if len(text) <= 200 else text[:197] + "..."


def _demo_csv(demonstrations: Iterable[Demonstration]) -> str | None:
    lines = ["demo,t,x,y,z"]
    for i, d in enumerate(demonstrations):
        t = np.asarray(d.t, dtype=float)
        x = np.asarray(d.x, dtype=float)
        lines.extend(
            f"{i},{ti!r},{xi[0]!r},{xi[1]!r},{xi[2]!r}" for ti, xi in zip(t.tolist(), x.tolist(), strict=True)
        )
    return "\n".join(lines) + "\n" if len(lines) > 1 else None


def _parse_demos(data: Any) -> list[Demonstration]:
    if not isinstance(data, list):
        raise StoreError("motion document: demonstrations: expected a list")
    out = []
    for i, d in enumerate(data):
        where = f"motion document: demonstrations[{i}]"
        if not isinstance(d, dict) or set(d) != {"t", "x"}:
            raise StoreError(f"{where}: expected {{'t': [...], 'x': [[x, y, z], ...]}}")
        try:
            t = np.asarray(d["t"], dtype=float)
            x = np.asarray(d["x"], dtype=float)
        except (TypeError, ValueError):
            raise StoreError(f"{where}: t and x must be numbers") from None
        if t.ndim != 1 or x.shape != (t.size, 3):
            raise StoreError(f"{where}: expected t of shape (n,) and x of shape (n, 3)")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
            raise StoreError(f"{where}: values must be finite")
        try:
            out.append(Demonstration(t, x))
        except ValueError as e:
            raise StoreError(f"{where}: {_reason(e)}") from None
    return out


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f"{_TMP_PREFIX}{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
