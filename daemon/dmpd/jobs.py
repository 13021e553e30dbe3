"""Teach and recognize requests: one job at a time, checked, run in a worker thread, reported as events.

``dmpd.service.Daemon`` routes gets on ``teach`` and ``recognize`` here. :class:`Jobs` checks the request
(the name, the library, the sources), holds the job running (``current``: what ``status`` shows under
``teaching``), runs ``dmpd.teaching.teach`` or ``recognize`` in a worker thread with a progress callback
that publishes events, and turns a failure into the error the requester sees (nothing stored). The teaching
stack (the learner, scipy's splines, OpenCV: half of the daemon's import time, ~0.5 s) is imported in a worker
thread on the first teach or recognize, not when dmpd starts: a daemon that only plays never loads it.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING, Any

from dmpd.bus import PayloadError
from dmpd.bus.payloads import TeachRequest, decode_json, parse_teach
from dmpd.config import Config
from dmpd.errors import Cancelled, RequestError, in_thread
from dmpd.queries import permission_denied
from dmpd.store import MotionStore, StoreError
from dmpd.supervisor import EventFn

if TYPE_CHECKING:
    from dmpd.teaching import Job

log = logging.getLogger("dmpd")


class Jobs:
    """The daemon's teach and recognize jobs, one at a time, for ``store``.

    ``event`` publishes an event; ``status_changed`` is called when a job starts or ends (the daemon updates
    its STATUS line); ``cancel()`` makes a running job stop at its next progress step."""

    def __init__(self, store: MotionStore, event: EventFn, status_changed: Callable[[], None]) -> None:
        self.store = store
        self._event = event
        self._status_changed = status_changed
        self.current: dict[str, Any] | None = None
        """The job running: name, source, stage, progress; None when there is none."""
        self.cancelled = threading.Event()

    def cancel(self) -> None:
        self.cancelled.set()

    async def teach(self, key: str, payload: bytes, config: Config) -> dict[str, Any]:
        req: TeachRequest = parse_teach(key, decode_json(key, payload))
        teaching = await asyncio.to_thread(_teaching)
        if self.current is not None:
            raise RequestError(f"{key}: already teaching {self.current['name']!r}; wait for it to finish")
        if self.store.read_only is not None:
            raise RequestError(
                f"{key}: the motion library {self.store.path} is read-only ({self.store.read_only}); "
                "nothing can be taught until it is writable"
            )
        if not req.overwrite and req.name in self.store:
            raise RequestError(
                f"{key}: a motion named {req.name!r} exists; pass overwrite (dmpctl teach --overwrite)"
            )
        sources = [teaching.resolve_source(key, one, config) for one in (req.sources or (req.source,))]
        if req.seconds is not None and "live" not in sources:
            raise PayloadError(
                key,
                "seconds",
                f"only a live recording has a length; {teaching.source_text(sources[0])} is a recording "
                "(drop --seconds)",
            )
        if sources.count("live") > 1:
            raise PayloadError(key, "source", "one live demonstration per teach; record the others first")
        what = ", ".join(teaching.source_text(one) for one in sources)
        self.current = {"name": req.name, "source": what, "stage": "starting", "progress": 0.0}
        self._status_changed()
        try:
            seconds = req.seconds if req.seconds is not None else config.teach.seconds
            job = self._job(config, seconds)
            result = await in_thread(lambda: teaching.teach(job, self.store, req, sources))
        except Cancelled:
            raise RequestError(f"{key}: dmpd is stopping; {req.name!r} was not stored") from None
        except (RequestError, StoreError) as e:
            self._event("error", "teach", f"teach {req.name} failed: {e}", name=req.name, stage="failed")
            raise
        except PermissionError as e:
            message = f"{key}: teaching {req.name!r} failed, nothing stored: {permission_denied(e)}"
            self._event("error", "teach", message, name=req.name, stage="failed")
            raise RequestError(message) from None
        except Exception as e:
            message = f"{key}: teaching {req.name!r} failed, nothing stored: {type(e).__name__}: {e}"
            self._event("error", "teach", message, name=req.name, stage="failed")
            log.exception("teach failed")
            raise RequestError(message) from None
        finally:
            self.current = None
            self._status_changed()
        self._event(
            "info", "teach", f"stored motion {req.name}", name=req.name, stage="done", progress=1.0, **result
        )
        return {"name": req.name, **result}

    async def recognize(self, key: str, payload: bytes, config: Config) -> dict[str, Any]:
        data = decode_json(key, payload) if payload.strip() else {}
        if not isinstance(data, dict) or set(data) - {"source"}:
            raise PayloadError(key, "payload", 'expected {"source"?: "camera" or a recording directory}')
        teaching = await asyncio.to_thread(_teaching)
        source = teaching.resolve_source(key, data.get("source", "camera"), config)
        if self.current is not None:
            raise RequestError(
                f"{key}: the camera is busy teaching {self.current['name']!r}; try again after"
            )
        self.current = {
            "name": "(recognize)",
            "source": teaching.source_text(source),
            "stage": "starting",
            "progress": 0.0,
        }
        try:
            job = self._job(config, config.teach.seconds)
            ranking = await in_thread(lambda: teaching.recognize(job, self.store, key, source))
        finally:
            self.current = None
        return {"source": teaching.source_text(source), "ranking": ranking}

    def _job(self, config: Config, live_seconds: float) -> Job:
        return _teaching().Job(config, self._progress, self.cancelled, live_seconds)

    def _progress(self, name: str, stage: str, fraction: float, message: str, **extra: Any) -> None:
        """Called from the worker: publish a progress event; raise Cancelled when the daemon stops."""
        if self.cancelled.is_set():
            raise Cancelled
        frac = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
        current = self.current
        if current is not None:
            current.update(stage=stage, progress=round(frac, 4))
        self._event("info", "teach", message, name=name, stage=stage, progress=round(frac, 4), **extra)


def _teaching() -> ModuleType:
    """``dmpd.teaching``, imported on first use (the module docstring): call it in a worker thread the first
    time (its import takes ~0.5 s), after that it is the module already loaded."""
    from dmpd import teaching

    return teaching
