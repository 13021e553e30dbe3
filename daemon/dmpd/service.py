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
  are ``dmpd.jobs`` (requests) and ``dmpd.teaching`` (the worker's pipeline), the other answers are
  ``dmpd.queries``, reload and watchdog health ``dmpd.lifecycle``; this module is the bus wiring: it declares
  the keys and routes each request.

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
import json
import logging
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from typing import Any

import zenoh

import dmpd
from dmpd import library, lifecycle, logs, queries, runs
from dmpd.bus import Keys, PayloadError
from dmpd.bus.payloads import event
from dmpd.bus.session import daemon_config, preflight
from dmpd.config import Config, ConfigError, load_config, parse_config
from dmpd.errors import RequestError, in_thread
from dmpd.jobs import Jobs
from dmpd.notify import Notifier
from dmpd.queries import permission_denied
from dmpd.store import MotionStore, StoreError
from dmpd.supervisor import GeneratorSupervisor

log = logging.getLogger("dmpd")


def _reply_key(query: zenoh.Query, own: str) -> str:
    """The key a reply goes under: the queried one, or the answering queryable's own for a wildcard get
    (the cameras document under ``dmp/cameras``, not under ``dmp/status``)."""
    key = str(query.key_expr)
    return own if any(c in key for c in "*$") else key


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
        self.jobs = Jobs(self.store, self._event, lambda: self._set_status(self._idle_status()))
        self.plans = queries.Plans()  # the newest dry runs, played by their plan_id without planning again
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
        self._reloading: asyncio.Task[Any] | None = None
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
                exposed = preflight(self.config.zenoh)
            except ValueError as e:  # a users file or certificate that is not there or does not parse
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
            watchdog = self._spawn(lifecycle.watchdog(self.notifier, self._unhealthy))
            await self._stop.wait()
            self.notifier.notify(STOPPING=1, STATUS="stopping: bringing the arm to rest")
            log.info("stopping")
            self.jobs.cancel()
            supervisor.cancel()
            watchdog.cancel()
            await self.generator.shutdown()
            self._event("info", "daemon", "dmpd stopped")
            return 0
        finally:
            self.jobs.cancel()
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
        runs_one = f"{k.prefix}/runs/*"  # (not runs/**: that matches runs itself too)
        out: list[Any] = [s.declare_publisher(k.events)]
        reads: dict[str, Callable[[zenoh.Query], Awaitable[Any]]] = {
            k.status: self._on_status,
            k.cameras: self._on_cameras,
            motions_any: self._on_motions_get,
            k.runs: self._on_runs_list,
            runs_one: self._on_runs_get,
            f"{runs_one}/file": self._on_runs_get,
        }
        actions: dict[str, Callable[[zenoh.Query], Awaitable[Any]]] = {
            k.play: self._on_play,
            k.teach: self._on_teach,
            k.stop: self._on_stop,
            k.ack: self._on_ack,
            k.recognize: self._on_recognize,
            k.arm_identify: self._on_arm_identify,
        }
        for key, handler in reads.items():
            out.append(s.declare_queryable(key, self._query_callback(handler, key)))
        for key, handler in actions.items():
            out.append(s.declare_queryable(key, self._query_callback(self._by_name_only(key, handler), key)))
        out.append(s.declare_subscriber(motions_any, self._threadsafe(self._on_motions_sample)))
        out.append(s.declare_subscriber(runs_one, self._threadsafe(self._on_runs_sample)))
        get_only = [k.play, k.teach, k.status, k.ack, k.recognize, k.cameras, k.arm_identify, k.runs]
        for key in get_only:
            out.append(s.declare_subscriber(key, self._threadsafe(self._on_put_to_get_key)))
        for key in (k.goal, k.tau, k.stop, k.obstacles):
            out.append(s.declare_subscriber(key, self._threadsafe(self._on_control_put)))
        # no subscriber on k.state: what the daemon reports comes from its generator over the pipe, so a
        # sample forged on the bus cannot change it
        out.append(s.liveliness().declare_token(k.alive))
        # the same, naming this session: a client takes a status, play or stop reply only from this id
        out.append(s.liveliness().declare_token(k.alive_token(str(s.info.zid()))))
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
        self, handler: Callable[[zenoh.Query], Awaitable[Any]], key: str
    ) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            self._call_in_loop(lambda: self._spawn(self._answer(query, handler, key)))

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

    async def _answer(
        self, query: zenoh.Query, handler: Callable[[zenoh.Query], Awaitable[Any]], key: str
    ) -> None:
        """Run ``handler`` and reply: on the queried key, or, for a wildcard get (``dmp/**``), on the key of
        the queryable that answers (``key``), so that each document comes under its own name."""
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
                    query.reply(_reply_key(query, key), json.dumps(result, allow_nan=False))
        finally:
            with contextlib.suppress(Exception):
                query.drop()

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
        said = time.monotonic_ns()  # (read with the event's "time": the run record's log time is both)
        payload = event(level, source, message, **extra)
        self.generator.runs.note(runs.DaemonEvent(said, json.loads(payload)))  # into the run record
        pub = self._events_pub
        if pub is not None:
            with contextlib.suppress(zenoh.ZError):
                pub.put(payload)

    def _set_status(self, text: str) -> None:
        if text != self._status_text:
            self._status_text = text
            self.notifier.notify(STATUS=text)

    # -- reload (SIGHUP) ------------------------------------------------------------------------------------
    def reload(self) -> None:
        """SIGHUP (``systemctl reload dmpd``): start :meth:`reload_config`, unless one is under way."""
        if self._reloading is not None and not self._reloading.done():
            self._event("warning", "daemon", "reload: one is already under way; this SIGHUP changes nothing")
            return
        self._reloading = self._spawn(self.reload_config())

    async def reload_config(self) -> dict[str, list[str]] | None:
        """Read the config file again. What can change while running does (``camera.*``, ``teach.*``: the
        next teach uses them); what cannot (the bus, the library, the robot, limits, workspace and
        generator: the running generator and its arm use them) is kept and reported as needing a restart.
        The file is read in a thread, a regular file only, within ``lifecycle.RELOAD_TIMEOUT`` (a FIFO, a
        device or a hung mount never holds the loop); a config that does not load or is not read in time
        changes nothing. Returns what was applied and what was not, or None when the file was refused."""
        self.notifier.notify(RELOADING=1, MONOTONIC_USEC=time.monotonic_ns() // 1000)
        path = self.config_path
        try:
            if path is None:
                new = Config()
            else:
                read = in_thread(lambda: lifecycle.read_config_file(path))
                try:
                    text = await asyncio.wait_for(read, lifecycle.RELOAD_TIMEOUT)
                except asyncio.TimeoutError:
                    raise ConfigError(
                        f"{path}: not read within {lifecycle.RELOAD_TIMEOUT:g} s (a hung mount?)"
                    ) from None
                new = parse_config(text, path)
        except ConfigError as e:
            self._event("error", "daemon", f"reload refused, the running configuration is kept: {e}")
            self.notifier.notify(READY=1, STATUS=self._status_text)
            return None
        self.config, applied, restart = lifecycle.compare(self.config, new)
        message = lifecycle.reload_message(applied, restart)
        if not restart:
            log.info("%s", message)  # (a warning is logged by _event)
        self._event(
            "warning" if restart else "info", "daemon", message, applied=applied, restart_needed=restart
        )
        self.notifier.notify(READY=1, STATUS=self._status_text)
        return {"applied": applied, "restart_needed": restart}

    # -- gets and actions: each answered by dmpd.queries or dmpd.jobs ------------------------------------
    async def _on_status(self, query: zenoh.Query) -> dict[str, Any]:
        uptime = time.monotonic() - self._started
        return queries.status(
            self.config, self.store, self.generator, uptime, self.jobs.current, self._status_text
        )

    async def _on_cameras(self, query: zenoh.Query) -> dict[str, Any]:
        return await queries.cameras(self.config.camera)

    async def _on_play(self, query: zenoh.Query) -> dict[str, Any]:
        return await queries.play(
            self.keys.play, _payload(query), self.config, self.store, self.generator, self._event, self.plans
        )

    async def _on_arm_identify(self, query: zenoh.Query) -> dict[str, Any]:
        return await queries.identify_arm(
            self.keys.arm_identify, _payload(query), self.config, self.generator, self._event
        )

    async def _on_stop(self, query: zenoh.Query) -> dict[str, Any]:
        return queries.stop(self.keys.stop, self.generator, self._event)

    async def _on_ack(self, query: zenoh.Query) -> dict[str, Any]:
        return await queries.acknowledge(self.keys.ack, self.generator, self._event)

    async def _on_motions_get(self, query: zenoh.Query) -> None:
        await library.answer_get(self.store, self.keys, query)  # replies itself

    async def _on_runs_list(self, query: zenoh.Query) -> dict[str, Any]:
        root = self.config.runs_path()
        listed = await in_thread(lambda: runs.list_runs(root))
        return {
            "runs": listed,
            "path": str(root),
            "keep": self.config.runs.keep,
            "recording": self.config.runs.record,
            "writing": self.generator.runs.writing,
        }

    async def _on_runs_get(self, query: zenoh.Query) -> dict[str, Any] | None:
        key = str(query.key_expr)
        root = self.config.runs_path()
        run_id, want_file = runs.parse_run_key(self.keys, key)
        try:
            run = await in_thread(lambda: runs.find_run(root, run_id))
            if not want_file:
                return await in_thread(lambda: runs.summary(run))
            data = await in_thread(lambda: runs.file_bytes(run))
        except runs.RunNotFound as e:
            raise RequestError(f"{key}: {e}") from None
        with contextlib.suppress(zenoh.ZError):
            query.reply(key, data, encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM)
        return None

    def _on_runs_sample(self, sample: zenoh.Sample) -> None:
        """A delete of ``runs/<id>`` removes that record (confirmed by an info event naming the key)."""
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.DELETE:
            self._event(
                "error", "runs", f"{key}: run records are written by dmpd; delete removes one", key=key
            )
            return
        self._spawn(self._remove_run(key))

    async def _remove_run(self, key: str) -> None:
        root = self.config.runs_path()
        try:
            run_id, _ = runs.parse_run_key(self.keys, key)
            writing = self.generator.runs.writing
            run = await in_thread(lambda: runs.remove_run(root, run_id, writing))
        except (runs.RunNotFound, RequestError, OSError) as e:
            self._event("error", "runs", f"{key}: not removed: {e}", key=key)
            return
        self._event(
            "info",
            "runs",
            f"{key}: removed run {run['run_id']} ({run['file']})",
            key=key,
            run_id=run["run_id"],
        )

    async def _on_teach(self, query: zenoh.Query) -> dict[str, Any]:
        return await self.jobs.teach(self.keys.teach, _payload(query), self.config)

    async def _on_recognize(self, query: zenoh.Query) -> dict[str, Any]:
        return await self.jobs.recognize(self.keys.recognize, _payload(query), self.config)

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

    # -- status and health ---------------------------------------------------------------------------------
    @property
    def _gp_status(self) -> dict[str, Any]:
        """The generator's newest status (kept by the supervisor)."""
        return self.generator.status

    @_gp_status.setter
    def _gp_status(self, value: dict[str, Any]) -> None:
        self.generator.status = value

    def _idle_status(self) -> str:
        return queries.idle_status(self.jobs.current, self.generator.status)

    def _unhealthy(self) -> str | None:
        return lifecycle.unhealthy(self._session, self._supervisor, self.generator)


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


def _check(config: Config, path: str | None) -> int:
    """``dmpd --check``: every check a start makes before it binds anything (the bus's files, keys and
    certificates, the prefix, the exposure) without binding or creating anything; 0 valid, 2 not."""
    try:
        exposed = preflight(config.zenoh)
    except ValueError as e:
        print(f"dmpd: bad config: {e}", file=sys.stderr)
        return 2
    if exposed and not config.zenoh.insecure:
        print(f"dmpd: refusing to start: {exposed}", file=sys.stderr)
        return 2
    if exposed:
        print(f"dmpd: INSECURE (zenoh.insecure: true): {exposed.split(';')[0]}", file=sys.stderr)
    print(f"dmpd: {path or 'defaults'}: valid")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logs.configure(args.log_level)
    try:
        config = load_config(args.config)
    except ConfigError as e:
        print(f"dmpd: bad config: {e}", file=sys.stderr)
        return 2
    if args.check:
        return _check(config, args.config)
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
