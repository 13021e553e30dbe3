"""dmpd, the asyncio daemon: Zenoh interface, motion library, teaching, generator supervision, systemd.

Threads and processes (DESIGN.md, "Processes"):

- the event loop owns the Zenoh session's queryables and subscribers (their callbacks run on Zenoh's threads
  and hand each request to the loop with ``call_soon_threadsafe``), the motion library and the supervision of
  the generator process;
- a teach (or a recognize) runs in a worker thread: camera or recording -> tracker -> stereo -> learner ->
  store, with progress events on ``<prefix>/events``; the loop stays responsive (the generator, a separate
  process, is not delayed by that thread's hold on the GIL);
- the generator process (``dmpd.generator.GeneratorProcess``) owns the robot and the hard-timed loop. It is
  started at boot and restarted (holding, nothing playing) when it dies; its messages arrive on a pipe watched
  with ``loop.add_reader``.

Every get is answered: a reply with a JSON object, or ``reply_err`` with ``{"error": message}`` a person can
act on. A put has no reply, so a rejected put publishes an error event naming the key and the reason. The
generator validates goal, tau, stop and obstacles puts itself (it subscribes to them); this process handles
puts and deletes on ``motions/<name>`` and puts on keys that are answered only on get.

systemd (sd_notify(3)): READY=1 once the bus is up and the generator's first start was tried; STATUS= on
every change; WATCHDOG=1 every half WATCHDOG_USEC, only while the bus session is open and the generator is
alive and reporting; STOPPING=1 on SIGTERM or SIGINT, after which the arm is stopped smoothly, the generator
joined and the session closed, all within 2 s.

Exit codes: 0 after a stop by signal, 1 on a runtime failure (cannot listen, ...), 2 for a bad config.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import signal
import sys
import threading
import time
import uuid
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import zenoh

import dmpd
from dmpd.bus import Keys, PayloadError
from dmpd.bus.payloads import (
    PlayRequest,
    TeachRequest,
    check_motion_name,
    decode_json,
    event,
    parse_play,
    parse_teach,
)
from dmpd.bus.session import daemon_config
from dmpd.config import Config, ConfigError, load_config
from dmpd.notify import Notifier
from dmpd.store import MotionStore, StoreError, UnknownMotion

log = logging.getLogger("dmpd")

T = TypeVar("T")

STOP_BUDGET = 2.0
"""Seconds from SIGTERM to exit (the issue's requirement)."""
GENERATOR_SHUTDOWN = 1.2
"""Of STOP_BUDGET, what the generator gets to stop the arm smoothly and send END."""
GENERATOR_SILENCE = 2.0
"""A generator that sent nothing for this long is not healthy (it reports status a few times a second)."""
RESTART_BACKOFF = (0.2, 0.5, 1.0, 2.0, 5.0)
"""Delays before successive restarts of a generator that keeps dying."""
FIRST_START_WAIT = 20.0
"""Seconds READY=1 waits for the generator's first start (spawn, imports, robot session)."""
PLAY_ACCEPT_WAIT = 1.0
"""Seconds a play waits for the generator to confirm the run (status) or refuse it before replying."""
GENERATOR_STABLE = 30.0
"""A generator that ran this long resets the restart backoff."""


class RequestError(ValueError):
    """A request that cannot be served as asked; the message says what to do instead."""


class Cancelled(Exception):
    """A worker job noticed the daemon is stopping."""


DEFAULT_RED = ((170, 100, 60), (10, 255, 255))
"""HSV bounds (OpenCV units, hue wrapping through 0) for a red ball when the config gives neither thresholds
nor a sample region (``camera.hsv_lower: null``)."""


def shipped_recording() -> Path:
    """The demonstration recording shipped with the package (``camera.source: demo``)."""
    from dmpd.vision import demo_recording

    return demo_recording()


def _in_thread(fn: Callable[[], T]) -> asyncio.Future[T]:
    """Run ``fn`` in a daemon thread; unlike the default executor, a stuck job never delays the exit."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[T] = loop.create_future()

    def settle(ok: bool, value: Any) -> None:
        if fut.done():
            return
        if ok:
            fut.set_result(value)
        else:
            fut.set_exception(value)

    def work() -> None:
        try:
            result = fn()
        except BaseException as e:  # handed to the awaiting coroutine
            with contextlib.suppress(RuntimeError):  # loop closed: nobody waits any more
                loop.call_soon_threadsafe(settle, False, e)
        else:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(settle, True, result)

    threading.Thread(target=work, daemon=True, name="dmpd-worker").start()
    return fut


def _payload(query: zenoh.Query) -> bytes:
    p = query.payload
    return b"" if p is None else p.to_bytes()


class Daemon:
    """One dmpd instance for a validated :class:`Config`. ``await run()`` until ``request_stop()``."""

    def __init__(self, config: Config, notifier: Notifier | None = None) -> None:
        self.config = config
        self.keys = Keys(config.zenoh.prefix)
        self.store = MotionStore(config.store_path())
        self.notifier = notifier if notifier is not None else Notifier()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = asyncio.Event()
        self._session: zenoh.Session | None = None
        self._events_pub: zenoh.Publisher | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._cancel_jobs = threading.Event()
        self._teaching: dict[str, Any] | None = None
        self._started = time.monotonic()
        self._status_text = ""
        # generator supervision
        self._gp: Any = None
        self._gp_error: str | None = None
        self._gp_started_at = 0.0
        self._gp_last_message = 0.0
        self._gp_status: dict[str, Any] = {}
        self._gp_restarts = 0
        self._gp_dead = asyncio.Event()
        self._gp_first_try = asyncio.Event()
        self._gp_fd: int | None = None
        self._state_sub: Any = None
        self._state: dict[str, Any] = {}
        self._live_seconds = config.teach.seconds  # of the teach running (one at a time)
        self._pending_plays: dict[str, asyncio.Future[dict[str, Any]]] = {}

    # -- lifecycle -----------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        self._stop.set()

    async def run(self) -> int:
        self._loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
                self._loop.add_signal_handler(sig, self.request_stop)
        declared: list[Any] = []
        try:
            try:
                self._session = zenoh.open(daemon_config(self.config.zenoh))
            except zenoh.ZError as e:
                endpoints = ", ".join(self.config.zenoh.listen)
                log.error("cannot open the Zenoh session on %s: %s (is another dmpd running?)", endpoints, e)
                return 1
            declared = self._declare(self._session)
            self._events_pub = declared[0]
            self._set_status("starting the generator")
            supervisor = self._spawn(self._supervise())
            await self._first_generator_attempt()
            self.notifier.notify(READY=1, STATUS=self._status_text)
            log.info(
                "dmpd %s ready on %s, library %s",
                dmpd.__version__,
                ", ".join(self.config.zenoh.listen),
                self.store.path,
            )
            self._event("info", "daemon", "dmpd ready", version=dmpd.__version__)
            watchdog = self._spawn(self._watchdog())
            await self._stop.wait()
            self.notifier.notify(STOPPING=1, STATUS="stopping: bringing the arm to rest")
            log.info("stopping")
            self._cancel_jobs.set()
            supervisor.cancel()
            watchdog.cancel()
            await self._shutdown_generator()
            self._event("info", "daemon", "dmpd stopped")
            return 0
        finally:
            self._cancel_jobs.set()
            for t in list(self._tasks):
                t.cancel()
            if self._gp is not None:  # an exception skipped the orderly path
                with contextlib.suppress(Exception):
                    self._gp.shutdown(timeout=GENERATOR_SHUTDOWN)
            for d in reversed(declared):
                with contextlib.suppress(Exception):
                    d.undeclare()
            if self._session is not None:
                with contextlib.suppress(Exception):
                    self._session.close()
            self.notifier.close()

    def _declare(self, s: zenoh.Session) -> list[Any]:
        k = self.keys
        motions_any = f"{k.prefix}/motions/**"  # deeper keys too, so that path tricks get an answer
        out: list[Any] = [s.declare_publisher(k.events)]
        reads: dict[str, Callable[[zenoh.Query], Awaitable[Any]]] = {
            k.status: self._on_status,
            motions_any: self._on_motions_get,
        }
        actions: dict[str, Callable[[zenoh.Query], Awaitable[Any]]] = {
            k.play: self._on_play,
            k.teach: self._on_teach,
            k.stop: self._on_stop,
            k.ack: self._on_ack,
            k.recognize: self._on_recognize,
        }
        for key, handler in reads.items():
            out.append(s.declare_queryable(key, self._query_callback(handler)))
        for key, handler in actions.items():
            out.append(s.declare_queryable(key, self._query_callback(self._by_name_only(key, handler))))
        out.append(s.declare_subscriber(motions_any, self._threadsafe(self._on_motions_sample)))
        get_only = [k.play, k.teach, k.status, k.ack, k.recognize]
        for key in get_only:
            out.append(s.declare_subscriber(key, self._threadsafe(self._on_put_to_get_key)))
        for key in (k.goal, k.tau, k.stop, k.obstacles):
            out.append(s.declare_subscriber(key, self._threadsafe(self._on_control_put)))
        # the newest telemetry sample, kept as bytes (parsed only when a status is asked for)
        out.append(s.declare_subscriber(k.state, zenoh.handlers.RingChannel(1)))
        self._state_sub = out[-1]
        out.append(s.liveliness().declare_token(k.alive))
        return out

    # -- bridging Zenoh threads to the loop ----------------------------------------------------------------
    def _call_in_loop(self, fn: Callable[..., Any], *args: Any) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed between the check and the call
            loop.call_soon_threadsafe(fn, *args)

    def _spawn(self, coro: Awaitable[Any]) -> asyncio.Task[Any]:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    def _threadsafe(self, fn: Callable[[zenoh.Sample], Any]) -> Callable[[zenoh.Sample], None]:
        def callback(sample: zenoh.Sample) -> None:
            self._call_in_loop(fn, sample)

        return callback

    def _query_callback(
        self, handler: Callable[[zenoh.Query], Awaitable[Any]]
    ) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            self._call_in_loop(lambda: self._spawn(self._answer(query, handler)))

        return callback

    @staticmethod
    def _by_name_only(
        key: str, handler: Callable[[zenoh.Query], Awaitable[Any]]
    ) -> Callable[[zenoh.Query], Awaitable[Any]]:
        """Actions (play, stop, ...) are not triggered by a wildcard get such as ``dmp/**``."""

        async def guarded(query: zenoh.Query) -> Any:
            if str(query.key_expr) != key:
                raise RequestError(f"{key}: a wildcard get does not act; get {key} by its full name")
            return await handler(query)

        return guarded

    async def _answer(self, query: zenoh.Query, handler: Callable[[zenoh.Query], Awaitable[Any]]) -> None:
        try:
            result = await handler(query)
        except (PayloadError, StoreError, RequestError) as e:
            self._reply_err(query, str(e))
        except asyncio.CancelledError:
            self._reply_err(query, "dmpd is stopping; the request was not carried out")
            raise
        except Exception as e:
            log.exception("internal error answering %s", query.selector)
            self._reply_err(query, f"internal error in dmpd ({type(e).__name__}: {e}); see its journal")
        else:
            if result is not None:  # None: the handler replied itself
                with contextlib.suppress(zenoh.ZError):
                    query.reply(self._reply_key(query), json.dumps(result, allow_nan=False))
        finally:
            with contextlib.suppress(Exception):
                query.drop()

    def _reply_key(self, query: zenoh.Query) -> str:
        key = str(query.key_expr)
        # a wildcard get (dmp/**) reaching the status queryable is answered on the concrete key
        return self.keys.status if any(c in key for c in "*$") else key

    @staticmethod
    def _reply_err(query: zenoh.Query, message: str) -> None:
        with contextlib.suppress(zenoh.ZError):
            query.reply_err(json.dumps({"error": message}))

    def _event(self, level: str, source: str, message: str, **extra: Any) -> None:
        if level in ("error", "warning"):
            log.warning("%s: %s", source, message)
        pub = self._events_pub
        if pub is not None:
            with contextlib.suppress(zenoh.ZError):
                pub.put(event(level, source, message, **extra))

    def _set_status(self, text: str) -> None:
        if text != self._status_text:
            self._status_text = text
            self.notifier.notify(STATUS=text)

    # -- gets ----------------------------------------------------------------------------------------------
    def _latest_state(self) -> dict[str, Any]:
        sub = self._state_sub
        sample = None
        while sub is not None and (newer := sub.try_recv()) is not None:
            sample = newer
        if sample is not None:
            with contextlib.suppress(ValueError):
                self._state = json.loads(sample.payload.to_bytes())
        return self._state

    async def _on_status(self, query: zenoh.Query) -> dict[str, Any]:
        st = self._gp_status
        telemetry = self._latest_state() if self._generator_alive() else {}
        cfg = self.config
        return {
            "version": dmpd.__version__,
            "uptime": round(time.monotonic() - self._started, 3),
            "mode": st.get("mode", "UNAVAILABLE" if self._gp is None else "STARTING"),
            "motion": st.get("motion"),
            "run_id": st.get("run_id"),
            "progress": st.get("progress"),
            "phase": telemetry.get("s"),
            "limited": telemetry.get("limited"),
            "pose": telemetry.get("pose"),
            "x": st.get("x"),
            "goal": st.get("goal"),
            "tau": st.get("tau"),
            "time_scale": st.get("time_scale"),
            "tau_eff": st.get("tau_eff"),
            "link": st.get("link"),
            "fault": st.get("fault"),
            "generator": {
                "healthy": self._generator_healthy(),
                "pid": self._gp.pid if self._generator_alive() else None,
                "restarts": self._gp_restarts,
                "error": self._gp_error,
                "stats": st.get("stats"),
            },
            "robot": {
                "backend": cfg.robot.backend,
                "host": cfg.robot.host,
                "port": cfg.robot.port,
                "cycle": cfg.robot.cycle,
            },
            "limits": dataclasses.asdict(cfg.limits),
            "workspace": dataclasses.asdict(cfg.workspace),
            "store": {"path": str(self.store.path), "motions": len(self.store.names())},
            "teaching": self._teaching,
            "status": self._status_text,
        }

    async def _on_play(self, query: zenoh.Query) -> dict[str, Any]:
        key = self.keys.play
        req: PlayRequest = parse_play(key, decode_json(key, _payload(query)), self.config.workspace)
        gp = self._require_generator(key)
        # a FAULT is refused by the generator itself (the status here may be a quarter second old)
        try:
            motion = await asyncio.to_thread(self.store.load, req.motion)
        except UnknownMotion:
            raise RequestError(
                f"{key}: no motion named {req.motion!r}; `dmpctl list` shows the library"
            ) from None
        run_id = uuid.uuid4().hex[:12]
        start: Any = req.start.tolist() if hasattr(req.start, "tolist") else req.start
        plan = {
            "run_id": run_id,
            "motion": motion.to_dict(),
            "goal": None if req.goal is None else req.goal.tolist(),
            "tau": req.tau,
            "start": start,
            "queue": req.queue,
        }
        accepted: asyncio.Future[dict[str, Any]] = self._loop.create_future()
        self._pending_plays[run_id] = accepted
        try:
            gp.play(plan)
            # the generator answers a refusal at once and reports the new run in its next status
            await asyncio.wait_for(asyncio.shield(accepted), PLAY_ACCEPT_WAIT)
        except RequestError:
            raise
        except asyncio.TimeoutError:
            pass  # no word yet: it is playing (a refusal would have come first)
        except (ValueError, RuntimeError, OSError) as e:
            raise RequestError(f"{key}: the generator refused the plan ({e})") from None
        finally:
            del self._pending_plays[run_id]
        tau = req.tau if req.tau is not None else motion.tau
        self._event("info", "play", f"playing {req.motion}", run_id=run_id, motion=req.motion, tau=tau)
        return {
            "run_id": run_id,
            "motion": req.motion,
            "tau": tau,
            "expected_duration": tau,
            "goal": plan["goal"],
            "start": start,
        }

    async def _on_stop(self, query: zenoh.Query) -> dict[str, Any]:
        gp = self._require_generator(self.keys.stop)
        gp.stop()
        return {"stopping": True, "mode": self._gp_status.get("mode")}

    async def _on_ack(self, query: zenoh.Query) -> dict[str, Any]:
        gp = self._require_generator(self.keys.ack)
        had = self._gp_status.get("fault")
        gp.acknowledge()
        self._event("info", "daemon", "fault acknowledged" if had else "acknowledge: there was no fault")
        return {"acknowledged": True, "fault": had}

    async def _on_motions_get(self, query: zenoh.Query) -> None:
        selector = str(query.key_expr)
        try:
            name = self.keys.motion_name(selector)
        except ValueError:
            name = "*"  # a wider wildcard (dmp/**): list
        if any(c in name for c in "*$"):
            for entry in await asyncio.to_thread(self.store.entries):
                if zenoh.KeyExpr(self.keys.motion(entry["name"])).intersects(query.key_expr):
                    with contextlib.suppress(zenoh.ZError):
                        query.reply(self.keys.motion(entry["name"]), json.dumps(entry, allow_nan=False))
            return None
        check_motion_name(selector, name)
        try:
            doc = await asyncio.to_thread(self.store.export, name)
        except UnknownMotion:
            raise RequestError(
                f"{selector}: no motion named {name!r}; `dmpctl list` shows the library"
            ) from None
        with contextlib.suppress(zenoh.ZError):
            query.reply(selector, json.dumps(doc, allow_nan=False))
        return None

    async def _on_teach(self, query: zenoh.Query) -> dict[str, Any]:
        key = self.keys.teach
        req: TeachRequest = parse_teach(key, decode_json(key, _payload(query)))
        if self._teaching is not None:
            raise RequestError(f"{key}: already teaching {self._teaching['name']!r}; wait for it to finish")
        if not req.overwrite and req.name in self.store:
            raise RequestError(
                f"{key}: a motion named {req.name!r} exists; pass overwrite (dmpctl teach --overwrite)"
            )
        source = self._resolve_source(key, req.source)
        self._teaching = {"name": req.name, "source": str(source), "stage": "starting", "progress": 0.0}
        self._set_status(f"teaching {req.name}")
        try:
            result = await _in_thread(lambda: self._teach_blocking(req, source))
        except Cancelled:
            raise RequestError(f"{key}: dmpd is stopping; {req.name!r} was not stored") from None
        except (RequestError, StoreError) as e:
            self._event("error", "teach", f"teach {req.name} failed: {e}", name=req.name, stage="failed")
            raise
        except Exception as e:
            message = f"{key}: teaching {req.name!r} failed, nothing stored: {type(e).__name__}: {e}"
            self._event("error", "teach", message, name=req.name, stage="failed")
            log.exception("teach failed")
            raise RequestError(message) from None
        finally:
            self._teaching = None
            self._set_status(self._idle_status())
        self._event(
            "info", "teach", f"stored motion {req.name}", name=req.name, stage="done", progress=1.0, **result
        )
        return {"name": req.name, **result}

    async def _on_recognize(self, query: zenoh.Query) -> dict[str, Any]:
        key = self.keys.recognize
        raw = _payload(query)
        data = decode_json(key, raw) if raw.strip() else {}
        if not isinstance(data, dict) or set(data) - {"source"}:
            raise PayloadError(key, "payload", 'expected {"source"?: "camera" or a recording directory}')
        source = self._resolve_source(key, data.get("source", "camera"))
        if self._teaching is not None:
            raise RequestError(
                f"{key}: the camera is busy teaching {self._teaching['name']!r}; try again after"
            )
        self._teaching = {"name": "(recognize)", "source": str(source), "stage": "starting", "progress": 0.0}
        try:
            ranking = await _in_thread(lambda: self._recognize_blocking(key, source))
        finally:
            self._teaching = None
        return {"source": str(source), "ranking": ranking}

    def _resolve_source(self, key: str, source: Any) -> Path | str:
        if not isinstance(source, str) or not source or "\x00" in source:
            raise PayloadError(key, "source", 'expected "camera" or a recording directory')
        if source == "camera":
            cam = self.config.camera.source
            if cam == "live":
                return "live"
            source = str(shipped_recording()) if cam == "demo" else cam
        path = Path(source).expanduser()
        if not path.is_dir():
            raise RequestError(
                f"{key}: source {source!r} is not a recording directory on the daemon's machine"
            )
        if not (path / "frames.csv").is_file():
            raise RequestError(f"{key}: source {source!r} has no frames.csv; not a recording directory")
        return path

    # -- puts ----------------------------------------------------------------------------------------------
    def _on_put_to_get_key(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        self._event(
            "error",
            "bus",
            f"{key}: this key is answered on get, a put does nothing (try `dmpctl` or `zenoh get -s {key}`)",
            key=key,
        )

    def _on_control_put(self, sample: zenoh.Sample) -> None:
        """The generator validates and applies these itself; while it is down, say the put went nowhere."""
        if not self._generator_alive():
            key = str(sample.key_expr)
            why = self._gp_error or "it is starting"
            self._event("error", "bus", f"{key}: not applied, the generator is not running ({why})", key=key)

    def _on_motions_sample(self, sample: zenoh.Sample) -> None:
        self._spawn(self._motions_sample(sample))

    async def _motions_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            name = check_motion_name(key, self.keys.motion_name(key))
            if sample.kind == zenoh.SampleKind.DELETE:
                await asyncio.to_thread(self.store.delete, name)
                self._event("info", "store", f"removed motion {name}", key=key, name=name)
            else:
                doc = decode_json(key, sample.payload.to_bytes())
                await asyncio.to_thread(self.store.import_document, doc, name, True)
                self._event("info", "store", f"imported motion {name}", key=key, name=name)
        except (PayloadError, StoreError, ValueError) as e:
            self._event("error", "store", f"{key}: rejected: {e}", key=key)

    # -- teaching (worker thread) --------------------------------------------------------------------------
    def _progress(self, name: str, stage: str, fraction: float, message: str) -> None:
        """Called from the worker: publish a progress event; raise Cancelled when the daemon stops."""
        if self._cancel_jobs.is_set():
            raise Cancelled
        frac = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
        teaching = self._teaching
        if teaching is not None:
            teaching.update(stage=stage, progress=round(frac, 4))
        self._event("info", "teach", message, name=name, stage=stage, progress=round(frac, 4))

    def _tracker(self, source: Path) -> Any:
        """The tracker (or the sample region it is built from) for a recording, from ``camera.*``."""
        from dmpd import vision

        cam = self.config.camera
        if cam.hsv_lower is not None and cam.hsv_upper is not None:
            lo, hi = (tuple(int(v) for v in b) for b in (cam.hsv_lower, cam.hsv_upper))
            return vision.BallTracker(vision.HsvThresholds(lo, hi))
        if cam.sample_region is not None:
            return cam.sample_region
        if source.resolve() == vision.demo_recording().resolve():
            return vision.DEMO_SAMPLE_REGION
        return vision.BallTracker(vision.HsvThresholds(*DEFAULT_RED))

    def _track(self, name: str, source: Path | str) -> Any:
        """Source -> tracker -> stereo: one Demonstration in the robot frame."""
        from dmpd import learn, vision

        base = 0.0
        if source == "live":
            source, base = self._record_live(name, self._live_seconds), 0.3
        calibration = self.config.camera.calibration
        try:
            with vision.open_source(source) as src:
                t, x, info = vision.track_recording(
                    src,
                    calibration,
                    self._tracker(source),
                    lambda f: self._progress(
                        name, "track", base + (0.85 - base) * f, f"tracking {100 * f:.0f}%"
                    ),
                )
        except vision.VisionError as e:
            raise RequestError(f"{source}: {e}") from None
        self._progress(
            name, "track", 0.85, f"tracked {info.summary()['points']} points of {info.frames} pairs"
        )
        try:
            return learn.Demonstration(t, x, source=str(source))
        except ValueError as e:
            raise RequestError(f"{source}: the tracked path is not a usable demonstration ({e})") from None

    def _record_live(self, name: str, seconds: float) -> Path:
        """Record ``seconds`` of the live cameras into ``<library>/../recordings/<name>-<time>`` (kept, so a
        motion can be taught again from the same demonstration)."""
        from dmpd import vision

        cam = self.config.camera
        devices: list[int | str] = [int(d) if d.isdigit() else d for d in (cam.left, cam.right) if d]
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = self.store.path.parent / "recordings" / f"{name}-{stamp}"
        self._progress(name, "record", 0.0, f"recording {seconds:g} s from cameras {devices} into {out}")
        try:
            with vision.CameraSource(
                devices[:1] if cam.side_by_side else devices,
                side_by_side=cam.side_by_side,
                size=(cam.width, cam.height),
            ) as src:
                pairs = vision.write_recording(src, out, calibration=cam.calibration, seconds=seconds)
        except vision.VisionError as e:
            raise RequestError(f"live cameras: {e}") from None
        self._progress(name, "record", 0.3, f"recorded {pairs} pairs")
        return out

    def _teach_blocking(self, req: TeachRequest, source: Path | str) -> dict[str, Any]:
        from dmpd import learn

        self._live_seconds = req.seconds if req.seconds is not None else self.config.teach.seconds
        self._progress(req.name, "record", 0.0, f"teaching {req.name} from {source}")
        demo = self._track(req.name, source)
        self._progress(req.name, "learn", 0.9, f"learning {req.name} from {len(demo.t)} samples")
        t = self.config.teach
        try:
            motion = learn.learn(
                [demo], req.name, n_bases=t.n_bases, K=t.K, D=t.D, spacing=t.spacing, source=str(source)
            )
        except ValueError as e:
            raise RequestError(f"{source}: learning failed, nothing stored ({e})") from None
        self._progress(req.name, "store", 0.97, f"storing {req.name}")
        self.store.save(motion, [demo], overwrite=req.overwrite)
        return _fit_summary(motion, demo)

    def _recognize_blocking(self, key: str, source: Path | str) -> list[dict[str, Any]]:
        from dmpd import learn

        self._live_seconds = self.config.teach.seconds
        demo = self._track("(recognize)", source)
        motions = [self.store.load(n) for n in self.store.names() if _loads(self.store, n)]
        if not motions:
            raise RequestError(f"{key}: the library is empty; teach a motion first")
        return [{"name": m.name, "distance": m.distance} for m in learn.recognize(demo, motions)]

    # -- generator supervision -----------------------------------------------------------------------------
    def _require_generator(self, key: str) -> Any:
        if self._gp is None or not self._generator_alive():
            why = self._gp_error or "it is starting"
            raise RequestError(f"{key}: the generator is not running ({why}); see `dmpctl status`")
        return self._gp

    def _generator_alive(self) -> bool:
        gp = self._gp
        return gp is not None and gp.is_alive() and not self._gp_dead.is_set()

    def _generator_healthy(self) -> bool:
        return self._generator_alive() and time.monotonic() - self._gp_last_message < GENERATOR_SILENCE

    async def _first_generator_attempt(self) -> None:
        """Wait (a bounded time) until the supervisor's first start succeeded or failed."""
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self._gp_first_try.wait(), FIRST_START_WAIT)

    async def _supervise(self) -> None:
        try:
            from dmpd.generator import GeneratorProcess
        except ImportError as e:
            self._gp_error = f"the generator is not part of this build ({e})"
            self._event("error", "generator", self._gp_error)
            self._set_status("no generator: teaching and the library work, playing does not")
            self._gp_first_try.set()
            return
        failures = 0
        while not self._stop.is_set():
            gp = GeneratorProcess(self.config)
            try:
                await asyncio.to_thread(gp.start)
            except Exception as e:
                with contextlib.suppress(Exception):
                    gp.shutdown(timeout=0.5)
                self._gp_error = f"start failed: {e}"
                self._event(
                    "error", "generator", f"the generator did not start: {e}", restarts=self._gp_restarts
                )
                self._set_status(f"generator down: {e}")
                self._gp_first_try.set()
            else:
                self._gp_error = None
                self._gp_dead.clear()
                self._gp = gp
                self._gp_started_at = self._gp_last_message = time.monotonic()
                self._gp_fd = gp.connection.fileno()
                self._loop.add_reader(self._gp_fd, self._on_generator_readable)
                self._set_status(self._idle_status())
                self._event("info", "generator", "generator running", restarts=self._gp_restarts)
                self._gp_first_try.set()
                await self._watch_generator(gp)
                self._drop_reader()
                if self._stop.is_set():
                    return
                with contextlib.suppress(Exception):
                    gp.shutdown(timeout=0.5)
                code = gp.exitcode
                running = self._gp_status.get("run_id")
                self._gp = None
                self._gp_status = {}
                lost = f" during run {running}" if running else ""
                self._gp_error = f"died (exit code {code}){lost}"
                self._event(
                    "error",
                    "generator",
                    f"the generator died (exit code {code}){lost}; restarting it, "
                    "the arm holds and nothing plays until a new play",
                    restarts=self._gp_restarts,
                )
                self._set_status("generator died; restarting")
                for fut in self._pending_plays.values():
                    if not fut.done():
                        fut.set_exception(RequestError(f"the generator died (exit code {code})"))
                if time.monotonic() - self._gp_started_at > GENERATOR_STABLE:
                    failures = 0
            delay = RESTART_BACKOFF[min(failures, len(RESTART_BACKOFF) - 1)]
            failures += 1
            self._gp_restarts += 1
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), delay)

    async def _watch_generator(self, gp: Any) -> None:
        """Return when the generator died (pipe closed or process gone) or the daemon stops."""
        while not self._stop.is_set() and not self._gp_dead.is_set():
            if not gp.is_alive():
                self._gp_dead.set()
                break
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._gp_dead.wait(), 0.25)

    def _drop_reader(self) -> None:
        if self._gp_fd is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._gp_fd)
            self._gp_fd = None

    def _on_generator_readable(self) -> None:
        gp = self._gp
        if gp is None:
            self._drop_reader()
            return
        messages = gp.poll()
        if gp.connection is None:  # the pipe closed: the generator is gone (poll closed our end)
            self._drop_reader()
            self._gp_dead.set()
        if messages:
            self._gp_last_message = time.monotonic()
        for m in messages:
            self._on_generator_message(m)

    def _on_generator_message(self, m: dict[str, Any]) -> None:
        """Track the generator's status; report ends of runs. (The generator publishes its own events for
        mode changes, faults and refused plans.)"""
        op = m.get("op")
        run_id = m.get("run_id")
        if op == "status":
            self._gp_status = m
            fut = self._pending_plays.get(run_id) if run_id else None
            if fut is not None and not fut.done():
                fut.set_result(m)
            self._set_status(self._idle_status())
        elif op == "finished":
            self._event(
                "info",
                "generator",
                f"run {run_id} {'stopped' if m.get('stopped') else 'finished'}",
                run_id=run_id,
                final_error=m.get("final_error"),
                stopped=bool(m.get("stopped")),
                finished=True,
            )
        elif op == "rejected":
            fut = self._pending_plays.get(run_id) if run_id else None
            if fut is not None and not fut.done():
                reason = str(m.get("reason"))
                hint = (
                    f" (after fixing the cause: `dmpctl ack`, a get on {self.keys.ack})"
                    if "FAULT" in reason
                    else ""
                )
                fut.set_exception(RequestError(f"{self.keys.play}: the generator refused: {reason}{hint}"))
        elif op == "fault":
            self._gp_status = {**self._gp_status, "mode": "FAULT", "fault": m.get("reason")}
            self._set_status(self._idle_status())
        elif op == "ready":
            self._gp_status.setdefault("mode", "IDLE")

    def _idle_status(self) -> str:
        if self._teaching is not None:
            return f"teaching {self._teaching['name']}"
        st = self._gp_status
        mode = st.get("mode", "STARTING")
        if mode in ("PLAYING", "APPROACH", "SETTLING") and st.get("motion"):
            p = st.get("progress")
            pct = f" {100 * p:.0f}%" if isinstance(p, int | float) else ""
            return f"{mode.lower()} {st['motion']}{pct}"
        if mode == "FAULT":
            return f"FAULT: {st.get('fault')}"
        return f"{mode.lower()}; link {'up' if st.get('link', True) else 'lost'}"

    async def _shutdown_generator(self) -> None:
        gp, self._gp = self._gp, None
        self._drop_reader()
        if gp is None:
            return
        try:
            await asyncio.wait_for(
                asyncio.shield(_in_thread(lambda: gp.shutdown(timeout=GENERATOR_SHUTDOWN))),
                GENERATOR_SHUTDOWN + 0.3,
            )
        except Exception as e:
            log.warning("generator shutdown: %s", e)

    async def _watchdog(self) -> None:
        interval = self.notifier.watchdog_interval
        if interval is None:
            return
        withheld = False
        while True:
            await asyncio.sleep(interval)
            bus_ok = self._session is not None and not self._session.is_closed()
            if bus_ok and self._generator_healthy():
                self.notifier.notify(WATCHDOG=1)
                if withheld:
                    log.info("watchdog pings again")
                withheld = False
            elif not withheld:  # said once per outage; systemd restarts dmpd if it lasts WatchdogSec
                why = "bus closed" if not bus_ok else f"generator unhealthy ({self._gp_error or 'silent'})"
                log.warning("watchdog withheld: %s", why)
                withheld = True


def _loads(store: MotionStore, name: str) -> bool:
    try:
        store.load(name)
    except StoreError:
        return False
    return True


def _fit_summary(motion: Any, demo: Any) -> dict[str, Any]:
    """What a teach reports: samples, duration, bases and the fit statistics of the learner."""
    return {"samples": len(demo.t), "duration": motion.tau, "n_bases": motion.n_bases, "fit": motion.fit}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dmpd",
        description="The dmpd daemon: teach a robot arm by demonstration, play motions over Zenoh.",
        epilog="examples:\n  dmpd --config /etc/dmpd/dmpd.yaml\n  dmpd --config config/dmpd.yaml --check",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config", metavar="FILE", help="YAML config (default: built-in defaults, see config/dmpd.yaml)"
    )
    p.add_argument("--check", action="store_true", help="validate the config and exit (0 valid, 2 invalid)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.add_argument("--version", action="version", version=f"dmpd {dmpd.__version__}")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        config = load_config(args.config)
    except ConfigError as e:
        print(f"dmpd: bad config: {e}", file=sys.stderr)
        return 2
    if args.check:
        print(f"dmpd: {args.config or 'defaults'}: valid")
        return 0
    try:
        daemon = Daemon(config)
    except StoreError as e:
        print(f"dmpd: store.path: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # zenoh.prefix and the like
        print(f"dmpd: bad config: {e}", file=sys.stderr)
        return 2
    return asyncio.run(daemon.run())


if __name__ == "__main__":
    raise SystemExit(main())
