"""dmpd, the asyncio daemon: Zenoh interface, motion library, teaching, generator supervision, systemd.

Threads and processes (docs/ARCHITECTURE.md):

- the event loop owns the Zenoh session's queryables and subscribers (their callbacks run on Zenoh's threads
  and hand each request to the loop with ``call_soon_threadsafe``), the motion library and the supervision of
  the generator process;
- a teach (or a recognize) runs in a worker thread: camera or recording -> tracker -> stereo -> learner ->
  store, with progress events on ``<prefix>/events``; the loop stays responsive (the generator, a separate
  process, is not delayed by that thread's hold on the GIL);
- the generator process (``dmpd.generator.GeneratorProcess``) owns the robot and the hard-timed loop; its
  supervision (start with back-off, restarts, health) is ``dmpd.supervisor``, the teach and recognize jobs
  are ``dmpd.teaching``; this module is the bus wiring.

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
from typing import Any

import zenoh

import dmpd
from dmpd import library, logs, teaching
from dmpd.bus import Keys, PayloadError
from dmpd.bus.payloads import (
    PlayRequest,
    TeachRequest,
    decode_json,
    event,
    parse_play,
    parse_teach,
)
from dmpd.bus.session import daemon_config, exposure_problem
from dmpd.config import Config, ConfigError, load_config
from dmpd.errors import Cancelled, RequestError, in_thread
from dmpd.notify import Notifier
from dmpd.store import MotionStore, StoreError, UnknownMotion
from dmpd.supervisor import GeneratorSupervisor

log = logging.getLogger("dmpd")


RELOADABLE = ("camera", "teach")
"""Config sections a SIGHUP applies while running; the others need a restart (see ``Daemon.reload``)."""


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
        self.generator = GeneratorSupervisor(
            config,
            self._stop,
            self._event,
            status_changed=lambda: self._set_status(self._idle_status()),
            set_status=self._set_status,
            play_key=self.keys.play,
            ack_key=self.keys.ack,
        )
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
            self._spawn(library.apply_samples(self.store, self.keys, self._library_ops, self._event))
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
            supervisor = self._supervisor = self._spawn(self.generator.run())
            await self.generator.first_attempt()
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
            await self.generator.shutdown()
            self._event("info", "daemon", "dmpd stopped")
            return 0
        finally:
            self._cancel_jobs.set()
            for t in list(self._tasks):
                t.cancel()
            self.generator.kill_now()  # when an exception skipped the orderly path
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
        gen = self.generator
        st = gen.status  # the generator's newest status message (the pipe), never a bus sample
        cfg = self.config
        return {
            "version": dmpd.__version__,
            "uptime": round(time.monotonic() - self._started, 3),
            "mode": st.get("mode", "UNAVAILABLE" if gen.process is None else "STARTING"),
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
                "healthy": gen.healthy(),
                "pid": gen.process.pid if gen.process is not None and gen.alive() else None,
                "restarts": gen.restarts,
                "error": gen.error,
                "failed_starts": gen.failed_starts,
                "next_start_in": gen.next_start_in(),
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
        self.generator.require(key)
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
        goal = plan["goal"] if plan["goal"] is not None else self.generator.status.get("pending_goal")
        # the generator answers a refusal at once and reports the new run in its next status
        confirmed = await self.generator.play(key, plan)
        if confirmed is not None and confirmed.fields.get("goal") is not None:
            goal = confirmed.fields["goal"]  # the goal it really plays to (a goal put while idle)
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
        self.generator.require(self.keys.stop).stop()
        return {"stopping": True, "mode": self.generator.status.get("mode")}

    async def _on_ack(self, query: zenoh.Query) -> dict[str, Any]:
        """Acknowledge a fault; the reply is the outcome: the mode after it, or an error with the reason the
        fault remains (the generator asks the robot first, see docs/generator.md)."""
        key = self.keys.ack
        outcome = await self.generator.acknowledge(key, uuid.uuid4().hex[:12])
        if not outcome.ok:
            reason = outcome.reason
            self._event("error", "daemon", f"acknowledge: still FAULT ({reason})", fault=reason)
            raise RequestError(f"{key}: still FAULT: {reason}")
        cleared = outcome.cleared
        mode = outcome.mode
        self._event(
            "info",
            "daemon",
            f"fault acknowledged, now {mode}" if cleared else f"acknowledge: there was no fault ({mode})",
        )
        return {"acknowledged": True, "fault": cleared, "mode": mode}

    async def _on_motions_get(self, query: zenoh.Query) -> None:
        await library.answer_get(self.store, self.keys, query)  # replies itself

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
        sources = [teaching.resolve_source(key, one, self.config) for one in (req.sources or (req.source,))]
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
        self._teaching = {"name": req.name, "source": what, "stage": "starting", "progress": 0.0}
        self._set_status(f"teaching {req.name}")
        try:
            seconds = req.seconds if req.seconds is not None else self.config.teach.seconds
            job = self._job(seconds)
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
        source = teaching.resolve_source(key, data.get("source", "camera"), self.config)
        if self._teaching is not None:
            raise RequestError(
                f"{key}: the camera is busy teaching {self._teaching['name']!r}; try again after"
            )
        self._teaching = {
            "name": "(recognize)",
            "source": teaching.source_text(source),
            "stage": "starting",
            "progress": 0.0,
        }
        try:
            job = self._job(self.config.teach.seconds)
            ranking = await in_thread(lambda: teaching.recognize(job, self.store, key, source))
        finally:
            self._teaching = None
        return {"source": teaching.source_text(source), "ranking": ranking}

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
        if not self.generator.alive():
            key = str(sample.key_expr)
            why = self.generator.error or "it is starting"
            self._event("error", "bus", f"{key}: not applied, the generator is not running ({why})", key=key)

    def _on_motions_sample(self, sample: zenoh.Sample) -> None:
        """Queue a put or delete on ``motions/<name>``: one worker applies them in the order received, so
        that a put followed by a delete of the same motion never ends with the motion stored."""
        if self._library_ops is not None:
            self._library_ops.put_nowait(sample)

    # -- teaching (worker thread) --------------------------------------------------------------------------
    def _job(self, live_seconds: float) -> teaching.Job:
        return teaching.Job(self.config, self._progress, self._cancel_jobs, live_seconds)

    def _progress(self, name: str, stage: str, fraction: float, message: str, **extra: Any) -> None:
        """Called from the worker: publish a progress event; raise Cancelled when the daemon stops."""
        if self._cancel_jobs.is_set():
            raise Cancelled
        frac = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
        current = self._teaching
        if current is not None:
            current.update(stage=stage, progress=round(frac, 4))
        self._event("info", "teach", message, name=name, stage=stage, progress=round(frac, 4), **extra)

    # -- status and health ---------------------------------------------------------------------------------
    @property
    def _gp_status(self) -> dict[str, Any]:
        """The generator's newest status (kept by the supervisor)."""
        return self.generator.status

    @_gp_status.setter
    def _gp_status(self, value: dict[str, Any]) -> None:
        self.generator.status = value

    def _idle_status(self) -> str:
        if self._teaching is not None:
            return f"teaching {self._teaching['name']}"
        st = self.generator.status
        mode = st.get("mode", "STARTING")
        if mode in ("PLAYING", "APPROACH", "SETTLING") and st.get("motion"):
            p = st.get("progress")
            pct = f" {100 * p + 0.0:.0f}%" if isinstance(p, int | float) else ""  # + 0.0: never "-0%"
            return f"{mode.lower()} {st['motion']}{pct}"
        if mode == "FAULT":
            return f"FAULT: {st.get('fault')}"
        return f"{mode.lower()}; link {'up' if st.get('link', True) else 'lost'}"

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
        if self.generator.alive() and not self.generator.healthy():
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
