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
every change; WATCHDOG=1 every half WATCHDOG_USEC while dmpd itself is healthy (bus session open, loop
running, supervision running, a running generator reporting; a controller that is off is retried, not a
reason to be restarted); RELOADING=1 then READY=1 around a SIGHUP reload; STOPPING=1 on SIGTERM or SIGINT,
after which the arm is stopped smoothly, the generator joined and the session closed, all within 2 s.

Exit codes: 0 after a stop by signal, 1 on a runtime failure (cannot listen, ...), 2 for a bad config (a
listen endpoint beyond loopback without authentication is one, docs/cell.md).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import os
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
from dmpd import logs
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
from dmpd.bus.session import daemon_config, exposure_problem
from dmpd.config import Config, ConfigError, load_config
from dmpd.notify import Notifier
from dmpd.store import MotionExists, MotionStore, StoreError, UnknownMotion

log = logging.getLogger("dmpd")

T = TypeVar("T")

STOP_BUDGET = 2.0
"""Seconds from SIGTERM to exit (the issue's requirement)."""
GENERATOR_SHUTDOWN = 1.2
"""Of STOP_BUDGET, what the generator gets to stop the arm smoothly and send END."""
GENERATOR_SILENCE = 2.0
"""A generator that sent nothing for this long is not healthy (it reports status a few times a second)."""
RESTART_BACKOFF = (0.2, 0.5, 1.0, 2.0, 5.0)
"""Delays before successive restarts of a generator that keeps dying or cannot start (a controller that is
off: dmpd stays up and tries again every 5 s until it answers)."""
FIRST_START_WAIT = 20.0
"""Seconds READY=1 waits for the generator's first start (spawn, imports, robot session)."""
PLAY_ACCEPT_WAIT = 1.0
ACK_MARGIN = 2.0
"""Seconds an ack waits for the generator's answer beyond the robot's ``open_timeout``."""
"""Seconds a play waits for the generator to confirm the run (status) or refuse it before replying."""
GENERATOR_STABLE = 30.0
"""A generator that ran this long resets the restart backoff."""


RELOADABLE = ("camera", "teach")
"""Config sections a SIGHUP applies while running; the others need a restart (see ``Daemon.reload``)."""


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

    def __init__(
        self, config: Config, notifier: Notifier | None = None, config_path: str | None = None
    ) -> None:
        self.config = config
        self.config_path = config_path  # read again on SIGHUP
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
        self._gp_failed_starts = 0  # consecutive starts that failed (a controller that does not answer)
        self._gp_next_try: float | None = None  # monotonic time of the next start, while waiting
        self._gp_dead = asyncio.Event()
        self._gp_first_try = asyncio.Event()
        self._gp_fd: int | None = None
        self._live_seconds = config.teach.seconds  # of the teach running (one at a time)
        self._pending_plays: dict[str, asyncio.Future[dict[str, Any]]] = {}
        self._pending_acks: dict[str, asyncio.Future[dict[str, Any]]] = {}
        self._supervisor: asyncio.Task[Any] | None = None
        # puts and deletes on motions/<name>, applied one at a time in the order they arrived
        self._library_ops: asyncio.Queue[zenoh.Sample] | None = None

    # -- lifecycle -----------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        self._stop.set()

    async def run(self) -> int:
        self._loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
                self._loop.add_signal_handler(sig, self.request_stop)
        with contextlib.suppress(NotImplementedError, RuntimeError):
            self._loop.add_signal_handler(signal.SIGHUP, self.reload)
        declared: list[Any] = []
        try:
            try:
                exposed = exposure_problem(self.config.zenoh)
            except ValueError as e:  # a users file or certificate that is not there
                log.error("bad config: %s", e)
                return 2
            if exposed and not self.config.zenoh.insecure:
                log.error("refusing to start: %s", exposed)
                return 2
            if exposed:
                log.warning("INSECURE (zenoh.insecure: true): %s", exposed.split(";")[0])
            try:
                self._session = zenoh.open(daemon_config(self.config.zenoh))
            except zenoh.ZError as e:
                endpoints = ", ".join(self.config.zenoh.listen)
                log.error("cannot open the Zenoh session on %s: %s (is another dmpd running?)", endpoints, e)
                return 1
            self._library_ops = asyncio.Queue()
            self._spawn(self._apply_library_ops())
            declared = self._declare(self._session)
            self._events_pub = declared[0]
            if self.store.read_only is not None:
                self._event(
                    "warning",
                    "store",
                    f"the motion library {self.store.path} is read-only ({self.store.read_only}): "
                    "listing and playing work, teach, import and delete are refused",
                )
            self._set_status("starting the generator")
            supervisor = self._supervisor = self._spawn(self._supervise())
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
            k.cameras: self._on_cameras,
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
        get_only = [k.play, k.teach, k.status, k.ack, k.recognize, k.cameras]
        for key in get_only:
            out.append(s.declare_subscriber(key, self._threadsafe(self._on_put_to_get_key)))
        for key in (k.goal, k.tau, k.stop, k.obstacles):
            out.append(s.declare_subscriber(key, self._threadsafe(self._on_control_put)))
        # no subscriber on k.state: what the daemon reports comes from its generator over the pipe, so a
        # sample forged on the bus cannot change it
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
        except PermissionError as e:  # a path the service may not read or write: say which
            self._reply_err(query, f"{query.key_expr}: {permission_denied(e)}")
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
        if level == "error" and source in ("generator", "daemon"):  # dmpd's own trouble: priority err
            log.error("%s: %s", source, message)
        elif level in ("error", "warning"):  # a refused request is the requester's, not an error of dmpd
            log.warning("%s: %s", source, message)
        elif source != "daemon" and extra.get("stage") in (None, "done"):  # the daemon logs its own; and
            # not every teach progress step: the journal is no progress bar
            context = " ".join(f"{k}={extra[k]}" for k in ("run_id", "motion", "goal", "name") if k in extra)
            log.info("%s: %s%s", source, message, f" ({context})" if context else "")
        pub = self._events_pub
        if pub is not None:
            with contextlib.suppress(zenoh.ZError):
                pub.put(event(level, source, message, **extra))

    def _set_status(self, text: str) -> None:
        if text != self._status_text:
            self._status_text = text
            self.notifier.notify(STATUS=text)

    # -- reload (SIGHUP) ------------------------------------------------------------------------------------
    def reload(self) -> dict[str, list[str]] | None:
        """Read the config file again (SIGHUP, ``systemctl reload dmpd``). What can change while running
        does (``camera.*``, ``teach.*``: the next teach uses them); what cannot (the bus, the library, the
        robot, limits, workspace and generator: the running generator and its arm use them) is kept and
        reported as needing a restart. A config that does not load changes nothing. Returns what was
        applied and what was not, or None when the file was refused."""
        self.notifier.notify(RELOADING=1, MONOTONIC_USEC=time.monotonic_ns() // 1000)
        try:
            new = load_config(self.config_path)
        except ConfigError as e:
            self._event("error", "daemon", f"reload refused, the running configuration is kept: {e}")
            self.notifier.notify(READY=1, STATUS=self._status_text)
            return None
        applied: list[str] = []
        restart: list[str] = []
        for section in dataclasses.fields(Config):
            old_s, new_s = getattr(self.config, section.name), getattr(new, section.name)
            for f in dataclasses.fields(old_s):
                if getattr(old_s, f.name) != getattr(new_s, f.name):
                    key = f"{section.name}.{f.name}"
                    (applied if section.name in RELOADABLE else restart).append(key)
        self.config = dataclasses.replace(self.config, **{k: getattr(new, k) for k in RELOADABLE})
        message = "configuration reloaded: " + (f"applied {', '.join(applied)}" if applied else "no change")
        if restart:
            message += f"; not applied (restart dmpd for these): {', '.join(restart)}"
        if not restart:
            log.info("%s", message)  # (a warning is logged by _event)
        self._event(
            "warning" if restart else "info", "daemon", message, applied=applied, restart_needed=restart
        )
        self.notifier.notify(READY=1, STATUS=self._status_text)
        return {"applied": applied, "restart_needed": restart}

    # -- gets ----------------------------------------------------------------------------------------------
    async def _on_status(self, query: zenoh.Query) -> dict[str, Any]:
        st = self._gp_status  # the generator's newest status message (the pipe), never a bus sample
        cfg = self.config
        return {
            "version": dmpd.__version__,
            "uptime": round(time.monotonic() - self._started, 3),
            "mode": st.get("mode", "UNAVAILABLE" if self._gp is None else "STARTING"),
            "motion": st.get("motion"),
            "run_id": st.get("run_id"),
            "progress": st.get("progress"),
            "phase": st.get("s"),
            "limited": st.get("limited"),
            "pose": st.get("pose"),
            "x": st.get("x"),
            "goal": st.get("goal"),
            "pending_goal": st.get("pending_goal"),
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
                "failed_starts": self._gp_failed_starts,
                "next_start_in": None
                if self._gp_next_try is None
                else round(max(0.0, self._gp_next_try - time.monotonic()), 1),
                "stats": st.get("stats"),
            },
            "robot": {
                "backend": cfg.robot.backend,
                "host": cfg.robot.host,
                "port": cfg.robot.port,
                "cycle": cfg.robot.cycle,
                **(st.get("arm") or {}),
            },
            "limits": dataclasses.asdict(cfg.limits),
            "workspace": dataclasses.asdict(cfg.workspace),
            "store": {
                "path": str(self.store.path),
                "motions": len(self.store.names()),
                "read_only": self.store.read_only,
            },
            "teaching": self._teaching,
            "status": self._status_text,
        }

    async def _on_cameras(self, query: zenoh.Query) -> dict[str, Any]:
        """The V4L2 devices on this machine (path, name, accessible) and the configured cameras, each with
        what would stop it from opening."""
        from dmpd.vision.sources import camera_device_path, camera_hint, list_cameras

        cam = self.config.camera
        configured = []
        for role, dev in (("left", cam.left), ("right", cam.right)):
            if not dev or (role == "right" and cam.side_by_side):
                continue
            path = camera_device_path(dev)
            ok = path.exists() and os.access(path, os.R_OK | os.W_OK)
            configured.append(
                {"role": role, "device": dev, "path": str(path), "ok": ok, "hint": camera_hint(dev)}
            )
        return {
            "cameras": await asyncio.to_thread(list_cameras),
            "configured": configured,
            "source": cam.source,
            "side_by_side": cam.side_by_side,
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
        goal = plan["goal"] if plan["goal"] is not None else self._gp_status.get("pending_goal")
        try:
            gp.play(plan)
            # the generator answers a refusal at once and reports the new run in its next status
            confirmed = await asyncio.wait_for(asyncio.shield(accepted), PLAY_ACCEPT_WAIT)
            if confirmed.get("goal") is not None:  # the goal it really plays to (a goal put while idle)
                goal = confirmed["goal"]
        except RequestError:
            raise
        except asyncio.TimeoutError:
            pass  # no word yet: it is playing (a refusal would have come first)
        except (ValueError, RuntimeError, OSError) as e:
            raise RequestError(f"{key}: the generator refused the plan ({e})") from None
        finally:
            del self._pending_plays[run_id]
        tau = req.tau if req.tau is not None else motion.tau
        self._event(
            "info", "play", f"playing {req.motion}", run_id=run_id, motion=req.motion, tau=tau, goal=goal
        )
        return {
            "run_id": run_id,
            "motion": req.motion,
            "tau": tau,
            "expected_duration": tau,
            "goal": goal,
            "start": start,
        }

    async def _on_stop(self, query: zenoh.Query) -> dict[str, Any]:
        gp = self._require_generator(self.keys.stop)
        gp.stop()
        return {"stopping": True, "mode": self._gp_status.get("mode")}

    async def _on_ack(self, query: zenoh.Query) -> dict[str, Any]:
        """Acknowledge a fault; the reply is the outcome: the mode after it, or an error with the reason the
        fault remains (the generator asks the robot first, see docs/generator.md)."""
        key = self.keys.ack
        gp = self._require_generator(key)
        ack_id = uuid.uuid4().hex[:12]
        answer: asyncio.Future[dict[str, Any]] = self._loop.create_future()
        self._pending_acks[ack_id] = answer
        try:
            gp.acknowledge(ack_id)
            outcome = await asyncio.wait_for(
                asyncio.shield(answer), self.config.robot.open_timeout + ACK_MARGIN
            )
        except asyncio.TimeoutError:
            raise RequestError(f"{key}: the generator did not answer the acknowledgement") from None
        finally:
            del self._pending_acks[ack_id]
        if not outcome.get("ok"):
            reason = outcome.get("reason")
            self._event("error", "daemon", f"acknowledge: still FAULT ({reason})", fault=reason)
            raise RequestError(f"{key}: still FAULT: {reason}")
        cleared = outcome.get("cleared")
        mode = outcome.get("mode")
        self._event(
            "info",
            "daemon",
            f"fault acknowledged, now {mode}" if cleared else f"acknowledge: there was no fault ({mode})",
        )
        return {"acknowledged": True, "fault": cleared, "mode": mode}

    async def _on_motions_get(self, query: zenoh.Query) -> None:
        selector = str(query.key_expr)
        try:
            name = self.keys.motion_name(selector)
        except ValueError:
            name = "*"  # a wider wildcard (dmp/**): list
        if any(c in name for c in "*$"):
            for entry in await asyncio.to_thread(self.store.entries):
                if zenoh.KeyExpr(self.keys.motion(entry["name"])).intersects(query.key_expr):
                    try:
                        text = json.dumps(entry, allow_nan=False)
                    except (TypeError, ValueError) as e:  # never hide the rest of the library
                        text = json.dumps(
                            {"name": entry["name"], "ok": False, "error": f"cannot list it ({e})"}
                        )
                    with contextlib.suppress(zenoh.ZError):
                        query.reply(self.keys.motion(entry["name"]), text)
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
        if self.store.read_only is not None:
            raise RequestError(
                f"{key}: the motion library {self.store.path} is read-only ({self.store.read_only}); "
                "nothing can be taught until it is writable"
            )
        if not req.overwrite and req.name in self.store:
            raise RequestError(
                f"{key}: a motion named {req.name!r} exists; pass overwrite (dmpctl teach --overwrite)"
            )
        sources = [self._resolve_source(key, one) for one in (req.sources or (req.source,))]
        if req.seconds is not None and "live" not in sources:
            raise PayloadError(
                key,
                "seconds",
                f"only a live recording has a length; {_source_text(sources[0])} is a recording "
                "(drop --seconds)",
            )
        if sources.count("live") > 1:
            raise PayloadError(key, "source", "one live demonstration per teach; record the others first")
        what = ", ".join(_source_text(one) for one in sources)
        self._teaching = {"name": req.name, "source": what, "stage": "starting", "progress": 0.0}
        self._set_status(f"teaching {req.name}")
        try:
            result = await _in_thread(lambda: self._teach_blocking(req, sources))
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
        self._teaching = {
            "name": "(recognize)",
            "source": _source_text(source),
            "stage": "starting",
            "progress": 0.0,
        }
        try:
            ranking = await _in_thread(lambda: self._recognize_blocking(key, source))
        finally:
            self._teaching = None
        return {"source": _source_text(source), "ranking": ranking}

    def recording_roots(self) -> list[Path]:
        """Where teach and recognize may read recordings: ``teach.recording_roots``, the shipped demo
        recording, a directory ``camera.source`` and the live recordings (``teach.recordings``)."""
        roots = [Path(r).expanduser() for r in self.config.teach.recording_roots]
        roots += [shipped_recording(), self.config.recordings_path()]
        if self.config.camera.source not in ("demo", "live"):
            roots.append(Path(self.config.camera.source).expanduser())
        return [Path(os.path.realpath(r)) for r in roots]

    def _inside_roots(self, key: str, source: str) -> Path:
        """``source`` as a real path inside a recording root. Checked before the file system is looked at,
        so the answer tells nothing about directories elsewhere."""
        path = Path(source).expanduser()
        real = Path(os.path.realpath(path)) if path.is_absolute() else None
        if real is None or not any(real == r or r in real.parents for r in self.recording_roots()):
            shown = source if len(source) <= 80 else source[:77] + "..."
            raise RequestError(
                f"{key}: source {shown!r} is not inside a recording root; recordings are read only from "
                "teach.recording_roots (and the shipped demo recording); give an absolute path there"
            )
        return real

    def _resolve_source(self, key: str, source: Any) -> Path | str | tuple[Path, Path]:
        """The recording of a request: a directory, a video pair ``LEFT.mp4,RIGHT.mp4`` or ``"live"``. A
        path outside the recording roots is refused before the file system is looked at."""
        if not isinstance(source, str) or not source or "\x00" in source:
            raise PayloadError(key, "source", 'expected "camera" or a recording directory')
        if "," in source and source != "camera":  # LEFT.mp4,RIGHT.mp4: a video pair, taught directly
            for part in source.split(","):
                self._inside_roots(key, part.strip())
            return _video_pair(key, source)
        if source == "camera":
            cam = self.config.camera.source
            if cam == "live":
                return "live"
            source = str(shipped_recording()) if cam == "demo" else cam
        path = Path(source).expanduser()
        real = self._inside_roots(key, source)
        if not real.is_dir():
            raise RequestError(
                f"{key}: source {source!r} is not a recording directory on the daemon's machine"
            )
        if not (real / "frames.csv").is_file():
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
        """Queue a put or delete on ``motions/<name>``: one worker applies them in the order received, so
        that a put followed by a delete of the same motion never ends with the motion stored."""
        if self._library_ops is not None:
            self._library_ops.put_nowait(sample)

    async def _apply_library_ops(self) -> None:
        assert self._library_ops is not None
        while True:
            sample = await self._library_ops.get()
            await self._motions_sample(sample)

    async def _motions_sample(self, sample: zenoh.Sample) -> None:
        """Apply one put (import) or delete; the client gets an info event naming the key, or an error event
        naming the key and the reason (invalid document, exists without overwrite, disk full, read-only)."""
        key = str(sample.key_expr)
        try:
            name = check_motion_name(key, self.keys.motion_name(key))
            if sample.kind == zenoh.SampleKind.DELETE:
                await asyncio.to_thread(self.store.delete, name)
                self._event("info", "store", f"removed motion {name}", key=key, name=name)
            else:
                doc = decode_json(key, sample.payload.to_bytes())
                await asyncio.to_thread(self.store.import_document, doc, name)
                self._event("info", "store", f"imported motion {name}", key=key, name=name)
        except MotionExists as e:
            self._event("error", "store", f"{key}: rejected: {e} (dmpctl import --overwrite)", key=key)
        except (PayloadError, StoreError, ValueError) as e:
            self._event("error", "store", f"{key}: rejected: {e}", key=key)
        except Exception as e:  # never a silent failure: the client waits for a word on its key
            log.exception("library operation on %s failed", key)
            self._event("error", "store", f"{key}: failed: internal error ({type(e).__name__}: {e})", key=key)

    # -- teaching (worker thread) --------------------------------------------------------------------------
    def _progress(self, name: str, stage: str, fraction: float, message: str, **extra: Any) -> None:
        """Called from the worker: publish a progress event; raise Cancelled when the daemon stops."""
        if self._cancel_jobs.is_set():
            raise Cancelled
        frac = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
        teaching = self._teaching
        if teaching is not None:
            teaching.update(stage=stage, progress=round(frac, 4))
        self._event("info", "teach", message, name=name, stage=stage, progress=round(frac, 4), **extra)

    def _tracker(self, source: Any) -> Any:
        """The tracker (or the sample region it is built from) for a source, from ``camera.*``: configured
        thresholds, else a configured sample region, else the ball found automatically in the first frames
        (round, saturated, moving; ``dmpd.vision.detect``), else the default red thresholds."""
        from dmpd import vision

        cam = self.config.camera
        if cam.hsv_lower is not None and cam.hsv_upper is not None:
            lo, hi = (tuple(int(v) for v in b) for b in (cam.hsv_lower, cam.hsv_upper))
            return vision.BallTracker(vision.HsvThresholds(lo, hi))
        if cam.sample_region is not None:
            return cam.sample_region
        if isinstance(source, Path) and source.resolve() == vision.demo_recording().resolve():
            return vision.DEMO_SAMPLE_REGION
        try:
            with vision.open_source(source) as src:
                found = vision.find_ball(src)
        except vision.BallNotFoundError as e:
            log.info("%s; tracking with the default red thresholds", e)
            return vision.BallTracker(vision.HsvThresholds(*DEFAULT_RED))
        log.info("ball found automatically at (%.0f, %.0f) px in %s", *found.start, _source_text(source))
        return found.tracker()

    def _calibration(self, source: Any) -> str | Path | None:
        """``camera.calibration``, else a recording's own; a video pair's: ``calibration.yaml`` beside it."""
        if self.config.camera.calibration is not None:
            return self.config.camera.calibration
        if isinstance(source, tuple):
            beside = source[0].parent / "calibration.yaml"
            if not beside.is_file():
                raise RequestError(
                    f"{_source_text(source)}: no calibration (camera.calibration, or {beside})"
                )
            return beside
        return None

    def _track(self, name: str, source: Any, part: tuple[float, float] = (0.0, 0.85)) -> Any:
        """Source -> tracker -> stereo: one Demonstration in the robot frame. ``part``: the share of the
        teach's progress this demonstration covers."""
        from dmpd import learn, vision

        lo, hi = part
        if source == "live":
            source = self._record_live(name, self._live_seconds)
            lo = lo + 0.3 * (hi - lo)
        try:
            calibration = self._calibration(source)
            with vision.open_source(source) as src:
                t, x, info = vision.track_recording(
                    src,
                    calibration,
                    self._tracker(source),
                    lambda f: self._progress(name, "track", lo + (hi - lo) * f, f"tracking {100 * f:.0f}%"),
                )
        except vision.VisionError as e:
            raise RequestError(f"{_source_text(source)}: {e}") from None
        self._progress(name, "track", hi, f"tracked {info.summary()['points']} points of {info.frames} pairs")
        try:
            return learn.Demonstration(t, x, source=_source_text(source))
        except ValueError as e:
            raise RequestError(
                f"{_source_text(source)}: the tracked path is not a usable demonstration ({e})"
            ) from None

    def _record_live(self, name: str, seconds: float) -> Path:
        """Count down (``teach.countdown`` seconds, in events), then record ``seconds`` of the live cameras
        into ``teach.recordings``/<name>-<time> (kept, so a motion can be taught again from the same
        demonstration; the oldest beyond ``teach.keep_recordings`` are deleted after the teach)."""
        from dmpd import vision

        cam = self.config.camera
        devices: list[int | str] = [int(d) if d.isdigit() else d for d in (cam.left, cam.right) if d]
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = self.config.recordings_path() / f"{name}-{stamp}"
        try:
            with vision.CameraSource(
                devices[:1] if cam.side_by_side else devices,
                side_by_side=cam.side_by_side,
                size=(cam.width, cam.height),
            ) as src:
                self._countdown(name, seconds)
                self._progress(
                    name, "record", 0.0, f"recording {seconds:g} s from cameras {devices} into {out}"
                )
                pairs = vision.write_recording(src, out, calibration=cam.calibration, seconds=seconds)
        except vision.VisionError as e:
            raise RequestError(f"live cameras: {e}") from None
        self._progress(name, "record", 0.3, f"recorded {pairs} pairs")
        return out

    def _countdown(self, name: str, seconds: float) -> None:
        """``starts in 3 s``, 2, 1, then ``move now``: the demonstrator knows when the recording runs."""
        n = int(self.config.teach.countdown)
        for left in range(n, 0, -1):
            self._progress(name, "countdown", 0.0, f"get ready: recording starts in {left} s", countdown=left)
            if self._cancel_jobs.wait(1.0):
                raise Cancelled
        self._progress(name, "countdown", 0.0, f"move now: recording {seconds:g} s", countdown=0)

    def _prune_recordings(self) -> list[Path]:
        """Keep the newest ``teach.keep_recordings`` live recordings (the directories dmpd wrote: a
        frames.csv inside, named <motion>-<YYYYmmdd-HHMMSS>); delete the older ones. Returns the deleted."""
        import re
        import shutil

        root = self.config.recordings_path()
        if not root.is_dir():
            return []
        ours = [
            p
            for p in root.iterdir()
            if p.is_dir() and re.fullmatch(r".+-\d{8}-\d{6}", p.name) and (p / "frames.csv").is_file()
        ]
        ours.sort(key=lambda p: (p.stat().st_mtime, p.name))
        keep = self.config.teach.keep_recordings
        old = ours[: max(0, len(ours) - keep)]
        for p in old:
            shutil.rmtree(p, ignore_errors=True)
        if old:
            log.info("removed %d old recording(s) from %s (teach.keep_recordings: %d)", len(old), root, keep)
        return old

    def _teach_blocking(self, req: TeachRequest, sources: list[Any]) -> dict[str, Any]:
        from dmpd import learn
        from dmpd.align import align

        self._live_seconds = req.seconds if req.seconds is not None else self.config.teach.seconds
        what = ", ".join(_source_text(s) for s in sources)
        self._progress(req.name, "record", 0.0, f"teaching {req.name} from {what}")
        share = 0.85 / len(sources)
        try:
            demos = [
                self._track(req.name, src, (i * share, (i + 1) * share)) for i, src in enumerate(sources)
            ]
        finally:
            if "live" in sources:
                self._prune_recordings()
        samples = sum(len(d.t) for d in demos)
        self._progress(
            req.name,
            "learn",
            0.9,
            f"learning {req.name} from {len(demos)} demonstration(s), {samples} samples",
        )
        t = self.config.teach
        try:
            # several demonstrations: each warped in time onto the first (dmpd.align), then the learner
            # maps each onto the phase by its own duration; the raw demonstrations are what is stored
            aligned = align(demos) if len(demos) > 1 else demos
            motion = learn.learn(
                aligned, req.name, n_bases=t.n_bases, K=t.K, D=t.D, spacing=t.spacing, source=what
            )
        except ValueError as e:
            raise RequestError(f"{what}: learning failed, nothing stored ({e})") from None
        self._progress(req.name, "store", 0.97, f"storing {req.name}")
        self.store.save(motion, demos, overwrite=req.overwrite)
        return {**_fit_summary(motion, demos[0]), "samples": samples, "demonstrations": len(demos)}

    def _recognize_blocking(self, key: str, source: Path | str) -> list[dict[str, Any]]:
        from dmpd import learn

        self._live_seconds = self.config.teach.seconds
        try:
            demo = self._track("(recognize)", source)
        finally:
            if source == "live":
                self._prune_recordings()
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
            self._gp_next_try = None
            try:
                await asyncio.to_thread(gp.start)
            except Exception as e:
                with contextlib.suppress(Exception):
                    gp.shutdown(timeout=0.5)
                self._gp_failed_starts += 1
                self._gp_error = f"start failed: {e}"
                self._start_failed(e, RESTART_BACKOFF[min(failures, len(RESTART_BACKOFF) - 1)])
                self._gp_first_try.set()
            else:
                if self._gp_failed_starts:
                    log.info("the generator started after %d failed starts", self._gp_failed_starts)
                self._gp_failed_starts = 0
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
                for fut in [*self._pending_plays.values(), *self._pending_acks.values()]:
                    if not fut.done():
                        fut.set_exception(RequestError(f"the generator died (exit code {code})"))
                if time.monotonic() - self._gp_started_at > GENERATOR_STABLE:
                    failures = 0
            delay = RESTART_BACKOFF[min(failures, len(RESTART_BACKOFF) - 1)]
            failures += 1
            self._gp_restarts += 1
            self._gp_next_try = time.monotonic() + delay
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), delay)

    def _start_failed(self, error: Exception, retry_in: float) -> None:
        """Say that the generator did not start (status, event) and that dmpd tries again: a controller
        switched on after dmpd is the normal order of a cell's morning, not a reason for dmpd to exit."""
        robot = self.config.robot
        where = "the simulator" if robot.backend == "sim" else f"the controller at {robot.host}:{robot.port}"
        n = self._gp_failed_starts
        text = f"waiting for {where}: {error}; trying again in {retry_in:g} s (attempt {n})"
        self._set_status(f"generator down, {text}")
        # an error the first time; then a warning per attempt (the operator watching events sees it retry)
        self._event(
            "error" if n == 1 else "warning",
            "generator",
            f"the generator did not start, {text}",
            restarts=self._gp_restarts,
            failed_starts=n,
            retry_in=retry_in,
        )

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
            fault = m.get("fault")
            how = f"ended by FAULT: {fault}" if fault else ("stopped" if m.get("stopped") else "finished")
            extra = {"fault": fault} if fault else {}
            self._event(
                "error" if fault else "info",
                "generator",
                f"run {run_id} {how}",
                run_id=run_id,
                final_error=m.get("final_error"),
                stopped=bool(m.get("stopped")),
                finished=True,
                **extra,
            )
        elif op == "acked":
            fut = self._pending_acks.get(str(m.get("id")))
            if fut is not None and not fut.done():
                fut.set_result(m)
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
            self._gp_status = {**self._gp_status, "mode": "FAULT", "fault": m.get("reason"), "link": False}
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
            pct = f" {100 * p + 0.0:.0f}%" if isinstance(p, int | float) else ""  # + 0.0: never "-0%"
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

    def _unhealthy(self) -> str | None:
        """Why dmpd itself is not healthy, or None. dmpd's own health: the bus session is open, the loop runs
        (this is called from it), the supervisor runs, and a running generator reports. A generator that
        cannot start because the controller does not answer is *not* dmpd failing: it keeps trying and
        says so; a restart by systemd would not switch the controller on."""
        if self._session is None or self._session.is_closed():
            return "bus closed"
        sup = self._supervisor
        if sup is not None and sup.done() and not sup.cancelled() and sup.exception() is not None:
            return f"generator supervision failed ({sup.exception()!r})"
        if self._generator_alive() and not self._generator_healthy():
            return "generator silent (hung)"
        return None

    async def _watchdog(self) -> None:
        interval = self.notifier.watchdog_interval
        if interval is None:
            return
        withheld = False
        while True:
            await asyncio.sleep(interval)
            why = self._unhealthy()
            if why is None:
                self.notifier.notify(WATCHDOG=1)
                if withheld:
                    log.info("watchdog pings again")
                withheld = False
            elif not withheld:  # said once per outage; systemd restarts dmpd if it lasts WatchdogSec
                log.warning("watchdog withheld: %s", why)
                withheld = True


def _source_text(source: Any) -> str:
    """A source as the operator wrote it: a directory, ``LEFT,RIGHT`` video files, or live."""
    if isinstance(source, tuple):
        return ",".join(str(p) for p in source)
    return str(source)


def _video_pair(key: str, source: str) -> tuple[Path, Path]:
    """``LEFT.mp4,RIGHT.mp4`` as two existing video files on the daemon's machine."""
    parts = [Path(p.strip()).expanduser() for p in source.split(",")]
    if len(parts) != 2 or not all(str(p) for p in parts):
        raise PayloadError(key, "source", f"{source!r}: a video pair is LEFT.mp4,RIGHT.mp4 (two files)")
    for p in parts:
        if not p.is_file():
            raise RequestError(f"{key}: source {str(p)!r} is not a video file on the daemon's machine")
    return parts[0], parts[1]


def permission_denied(e: PermissionError) -> str:
    """A PermissionError as the operator can act on it: the path, and what the service's sandbox allows."""
    path = e.filename or "(unknown path)"
    return (
        f"permission denied: {path} (dmpd runs as uid {_uid()}; under systemd its sandbox lets it read "
        "the config and its state directory and write only there: put recordings under teach.recordings "
        "or the state directory, readable by the service)"
    )


def _uid() -> int:
    return os.getuid()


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
    logs.configure(args.log_level)
    try:
        config = load_config(args.config)
    except ConfigError as e:
        print(f"dmpd: bad config: {e}", file=sys.stderr)
        return 2
    if args.check:
        print(f"dmpd: {args.config or 'defaults'}: valid")
        return 0
    try:
        daemon = Daemon(config, config_path=args.config)
    except StoreError as e:
        print(f"dmpd: store.path: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # zenoh.prefix and the like
        print(f"dmpd: bad config: {e}", file=sys.stderr)
        return 2
    return asyncio.run(daemon.run())


if __name__ == "__main__":
    raise SystemExit(main())
