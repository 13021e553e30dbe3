"""Supervision of the generator process: start with back-off, restart when it dies, health for the watchdog.

The generator (``dmpd.generator.GeneratorProcess``) owns the robot and the hard-timed loop. The supervisor
starts it at boot and again (holding, nothing playing) when it dies, waiting ``RESTART_BACKOFF`` between
attempts; a controller that does not answer keeps it trying, it is not a reason for dmpd to exit. The
generator's messages arrive on a pipe watched with ``loop.add_reader``; its newest status is kept here (the
daemon reports it, never a bus sample). It also owns the run records' writer (:class:`dmpd.runs.RunWriter`):
every ``RUN_DRAIN`` s, in a worker thread, what the generator's cycles put in its ring goes to the run's MCAP
file, with the daemon's own events (the daemon notes each one it publishes: ``RunWriter.note``).
docs/service.md describes the behaviour seen from the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Any

from dmpd.config import Config
from dmpd.errors import RequestError, in_thread
from dmpd.generator import GeneratorProcess
from dmpd.generator import messages as msg
from dmpd.robot import model_file
from dmpd.robot.identify import ArmModel
from dmpd.runs import RunWriter, recover

log = logging.getLogger("dmpd")

GENERATOR_SHUTDOWN = 1.2
"""Seconds the generator gets to stop the arm smoothly and send END (of the 2 s from SIGTERM to exit)."""
GENERATOR_SILENCE = 2.0
"""A generator that sent nothing for this long is not healthy (it reports status a few times a second)."""
RESTART_BACKOFF = (0.2, 0.5, 1.0, 2.0, 5.0)
"""Delays before successive restarts of a generator that keeps dying or cannot start (a controller that is
off: dmpd stays up and tries again every 5 s until it answers)."""
FIRST_START_WAIT = 20.0
"""Seconds READY=1 waits for the generator's first start (spawn, imports, robot session)."""
PLAY_ACCEPT_WAIT = 1.0
"""Seconds a play waits for the generator to confirm the run (status) or refuse it before replying."""
CONFIRM_GRACE = 0.1
"""Seconds after a play's deadline that its confirmation may still arrive (the generator sends it in the
cycle the run starts; this covers the pipe and the daemon's loop)."""
ACK_MARGIN = 2.0
"""Seconds an ack waits for the generator's answer beyond the robot's ``open_timeout``."""
GENERATOR_STABLE = 30.0
"""A generator that ran this long resets the restart backoff."""
RUN_CLOSE_WAIT = 0.4
"""Seconds the daemon's stop waits for the open run record to be finished (after the generator's stop)."""
RUN_DRAIN = 0.25
"""Seconds between two writes of the run record (each ends an MCAP chunk: what a kill of dmpd can lose)."""

EventFn = Callable[..., None]
"""``event(level, source, message, **extra)``: publish an event on the bus (and log it)."""


class GeneratorSupervisor:
    """Keeps one generator process running for ``config``; ``await run()`` until ``stop`` is set.

    ``event`` publishes an event, ``status_changed`` is called whenever what the generator reports changed
    (the daemon updates its systemd STATUS line), ``play_key``/``ack_key`` name the keys in refusals."""

    def __init__(
        self,
        config: Config,
        stop: asyncio.Event,
        event: EventFn,
        status_changed: Callable[[], None],
        set_status: Callable[[str], None],
        play_key: str,
        ack_key: str,
    ) -> None:
        self.config = config
        self._stop = stop
        self._event = event
        self._status_changed = status_changed
        self._set_status = set_status
        self._play_key = play_key
        self._ack_key = ack_key
        self.process: GeneratorProcess | None = None
        self.error: str | None = None
        self.status: dict[str, Any] = {}
        """The generator's newest status (the fields of its Status message, plus a fault it reported)."""
        self.restarts = 0
        self.failed_starts = 0  # consecutive starts that failed (a controller that does not answer)
        self.next_try: float | None = None  # monotonic time of the next start, while waiting
        self.first_try = asyncio.Event()
        self._started_at = 0.0
        self._last_message = 0.0
        self._dead = asyncio.Event()
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending_plays: dict[str, asyncio.Future[msg.Status | msg.Accepted]] = {}
        self._pending_acks: dict[str, asyncio.Future[msg.Acked]] = {}
        robot = config.robot
        self._arm = model_file.arm_identity(robot.backend, robot.host, robot.port)
        self._arm_waiters: list[asyncio.Future[tuple[msg.ArmIdentified, str | None]]] = []
        self._joints_waiters: list[asyncio.Future[None]] = []
        self.runs = RunWriter(config.runs_path(), config.runs.keep, self._run_recorded, daemon_events=True)
        """The run records' writer (``runs.record``); its ring is the running generator's."""

    # -- health --------------------------------------------------------------------------------------------
    def alive(self) -> bool:
        gp = self.process
        return gp is not None and gp.is_alive() and not self._dead.is_set()

    def healthy(self) -> bool:
        return self.alive() and time.monotonic() - self._last_message < GENERATOR_SILENCE

    def require(self, key: str) -> GeneratorProcess:
        """The running generator, or a RequestError for ``key`` saying why there is none."""
        if self.process is None or not self.alive():
            why = self.error or "it is starting"
            raise RequestError(f"{key}: the generator is not running ({why}); see `dmpctl status`")
        return self.process

    def next_start_in(self) -> float | None:
        if self.next_try is None:
            return None
        return round(max(0.0, self.next_try - time.monotonic()), 1)

    async def first_attempt(self) -> None:
        """Wait (a bounded time) until the first start succeeded or failed."""
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self.first_try.wait(), FIRST_START_WAIT)

    # -- requests ------------------------------------------------------------------------------------------
    async def play(
        self, key: str, plan: dict[str, Any], deadline_ns: int | None = None
    ) -> msg.Status | msg.Accepted | None:
        """Hand ``plan`` to the generator, to start by ``deadline_ns`` (CLOCK_MONOTONIC, or None); the status
        confirming the run, or the generator's word that it starts later (queued, or after the smooth stop of
        the run it replaces), None when neither came in time (it is playing: a refusal comes first), or a
        RequestError with the generator's refusal."""
        gp = self.require(key)
        run_id = plan["run_id"]
        accepted: asyncio.Future[msg.Status | msg.Accepted] = asyncio.get_running_loop().create_future()
        self._pending_plays[run_id] = accepted
        wait = PLAY_ACCEPT_WAIT
        if deadline_ns is not None:  # the generator starts it by then or refuses it; the answer follows
            wait = max(0.0, min(wait, (deadline_ns - time.monotonic_ns()) / 1e9 + CONFIRM_GRACE))
        try:
            self.runs.expect(plan)
            gp.play(plan, deadline_ns)
            return await asyncio.wait_for(asyncio.shield(accepted), wait)
        except RequestError:
            raise
        except asyncio.TimeoutError:
            return None
        except (ValueError, RuntimeError, OSError) as e:
            raise RequestError(f"{key}: the generator refused the plan ({e})") from None
        finally:
            del self._pending_plays[run_id]

    async def acknowledge(self, key: str, ack_id: str) -> msg.Acked:
        gp = self.require(key)
        answer: asyncio.Future[msg.Acked] = asyncio.get_running_loop().create_future()
        self._pending_acks[ack_id] = answer
        try:
            gp.acknowledge(ack_id)
            return await asyncio.wait_for(asyncio.shield(answer), self.config.robot.open_timeout + ACK_MARGIN)
        except asyncio.TimeoutError:
            raise RequestError(f"{key}: the generator did not answer the acknowledgement") from None
        finally:
            del self._pending_acks[ack_id]

    # -- the supervision loop ------------------------------------------------------------------------------
    async def run(self) -> None:
        self._loop = asyncio.get_running_loop()
        if self.config.runs.record:
            with contextlib.suppress(OSError):
                for run_id in await asyncio.to_thread(recover, self.runs.root):
                    log.warning("run %s was being recorded when dmpd stopped: marked interrupted", run_id)
        drain = asyncio.ensure_future(self._drain_runs())
        try:
            await self._supervise()
        finally:
            drain.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await drain

    def _run_recorded(self, meta: dict[str, Any]) -> None:
        """A run's file is complete (the writer's thread): say so on the bus, from the loop."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        text = f"run {meta['run_id']} recorded ({meta['outcome']}, {meta['duration']:.2f} s): {meta['path']}"
        info = {k: meta.get(k) for k in ("run_id", "motion", "outcome", "duration", "file", "path")}
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(lambda: self._event("info", "runs", text, recorded=True, **info))

    async def _drain_runs(self) -> None:
        """Write the run record every RUN_DRAIN s (off the loop: a slow disk must not stall the bus)."""
        while True:
            await asyncio.sleep(RUN_DRAIN)
            try:
                await asyncio.to_thread(self.runs.drain)
            except Exception:
                log.exception("run record: the writer failed")

    async def _supervise(self) -> None:
        assert self._loop is not None
        failures = 0
        while not self._stop.is_set():
            gp = GeneratorProcess(self.config)
            self.next_try = None
            try:
                await asyncio.to_thread(gp.start)
            except Exception as e:
                with contextlib.suppress(Exception):
                    gp.shutdown(timeout=0.5)
                self.failed_starts += 1
                self.error = f"start failed: {e}"
                self._start_failed(e, RESTART_BACKOFF[min(failures, len(RESTART_BACKOFF) - 1)])
                self.first_try.set()
            else:
                if self.failed_starts:
                    log.info("the generator started after %d failed starts", self.failed_starts)
                self.failed_starts = 0
                self.error = None
                self._dead.clear()
                self.process = gp
                self.runs.attach(gp.ring)
                self._started_at = self._last_message = time.monotonic()
                assert gp.connection is not None
                self._fd = gp.connection.fileno()
                self._loop.add_reader(self._fd, self._on_readable)
                self._status_changed()
                self._event("info", "generator", "generator running", restarts=self.restarts)
                await self._give_arm_model(gp)
                self.first_try.set()
                await self._watch(gp)
                self._drop_reader()
                if self._stop.is_set():
                    return
                with contextlib.suppress(Exception):
                    gp.shutdown(timeout=0.5)
                await asyncio.to_thread(self.runs.detach, f"the generator died (exit code {gp.exitcode})")
                self._died(gp.exitcode)
                if time.monotonic() - self._started_at > GENERATOR_STABLE:
                    failures = 0
            delay = RESTART_BACKOFF[min(failures, len(RESTART_BACKOFF) - 1)]
            failures += 1
            self.restarts += 1
            self.next_try = time.monotonic() + delay
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), delay)

    async def _give_arm_model(self, gp: GeneratorProcess) -> None:
        """The arm model kept in the state directory, to the generator just started (read off the loop);
        a file that cannot be used is said, and the configured model stays until a motion identifies one."""
        path = self.config.arm_model_path()
        try:
            model = await asyncio.to_thread(model_file.load, path, self._arm)
        except model_file.ArmModelFileError as e:
            self._event("error", "generator", f"arm model refused: {e}; the configured model is used")
            return
        if model is not None:
            with contextlib.suppress(Exception):
                gp.use_arm_model(model.to_dict())
            log.info("arm model from %s handed to the generator: %s", path, model.summary())

    def next_arm_model(self) -> asyncio.Future[tuple[msg.ArmIdentified, str | None]]:
        """Resolved by the next model the generator fits (after a motion ended): with None once a model in
        use was kept in the state directory, else why it was not kept."""
        fut: asyncio.Future[tuple[msg.ArmIdentified, str | None]] = asyncio.get_running_loop().create_future()
        self._arm_waiters.append(fut)
        return fut

    async def arm_joints(self, timeout: float) -> list[float] | None:
        """The arm's joints as the generator last reported them; while none is known yet (the generator has
        just started and the controller has not answered), wait for the first status that has them, at most
        ``timeout`` s. None if none came."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while (joints := (self.status.get("arm") or {}).get("joints")) is None:
            left = deadline - loop.time()
            if left <= 0:
                return None
            fut: asyncio.Future[None] = loop.create_future()
            self._joints_waiters.append(fut)
            try:
                await asyncio.wait_for(fut, left)
            except TimeoutError:
                return None
        return joints

    def _arm_model_done(self, m: msg.ArmIdentified, not_kept: str | None) -> None:
        waiters, self._arm_waiters = self._arm_waiters, []
        for fut in waiters:
            if not fut.done():
                fut.set_result((m, not_kept))

    def _keep_arm_model(self, m: msg.ArmIdentified) -> None:
        """A model from the generator: the one it took is written to the state directory (in a thread)."""
        try:
            model = ArmModel.from_dict(m.model)
        except ValueError as e:
            log.error("generator: arm model refused: %s", e)
            self._arm_model_done(m, f"refused: {e}")
            return
        if not (m.in_use and model.identified) or self._loop is None:
            self._arm_model_done(m, "not in use" if not m.in_use else "not identified")
            return
        path = self.config.arm_model_path()

        def saved(fut: asyncio.Future[None]) -> None:
            error = fut.exception()
            if error is not None:
                self._event("error", "generator", f"the arm model could not be kept in {path}: {error}")
            self._arm_model_done(m, None if error is None else f"cannot be written: {error}")

        self._loop.run_in_executor(None, model_file.save, path, model, self._arm).add_done_callback(saved)

    def _died(self, code: int | None) -> None:
        running = self.status.get("run_id")
        self.process = None
        self.status = {}
        lost = f" during run {running}" if running else ""
        self.error = f"died (exit code {code}){lost}"
        self._event(
            "error",
            "generator",
            f"the generator died (exit code {code}){lost}; restarting it, "
            "the arm holds and nothing plays until a new play",
            restarts=self.restarts,
        )
        self._set_status("generator died; restarting")
        for fut in [*self._pending_plays.values(), *self._pending_acks.values()]:
            if not fut.done():
                fut.set_exception(RequestError(f"the generator died (exit code {code})"))

    def _start_failed(self, error: Exception, retry_in: float) -> None:
        """Say that the generator did not start (status, event) and that dmpd tries again: a controller
        switched on after dmpd is the normal order of a cell's morning, not a reason for dmpd to exit."""
        robot = self.config.robot
        where = "the simulator" if robot.backend == "sim" else f"the controller at {robot.host}:{robot.port}"
        n = self.failed_starts
        text = f"waiting for {where}: {error}; trying again in {retry_in:g} s (attempt {n})"
        self._set_status(f"generator down, {text}")
        # an error the first time; then a warning per attempt (the operator watching events sees it retry)
        self._event(
            "error" if n == 1 else "warning",
            "generator",
            f"the generator did not start, {text}",
            restarts=self.restarts,
            failed_starts=n,
            retry_in=retry_in,
        )

    async def _watch(self, gp: GeneratorProcess) -> None:
        """Return when the generator died (pipe closed or process gone) or the daemon stops."""
        while not self._stop.is_set() and not self._dead.is_set():
            if not gp.is_alive():
                self._dead.set()
                break
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._dead.wait(), 0.25)

    def _drop_reader(self) -> None:
        if self._fd is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._fd)
        self._fd = None

    def _on_readable(self) -> None:
        gp = self.process
        if gp is None:
            self._drop_reader()
            return
        messages = gp.poll()
        if gp.connection is None:  # the pipe closed: the generator is gone (poll closed our end)
            self._drop_reader()
            self._dead.set()
        if messages:
            self._last_message = time.monotonic()
        for raw in messages:
            try:
                m = msg.from_wire(raw)
            except msg.UnknownMessage as e:  # a generator of another version: say it, do not guess
                log.error("generator: message refused: %s", e)
                continue
            self.on_message(m)  # type: ignore[arg-type]

    def on_message(self, m: msg.FromGenerator) -> None:
        """Track the generator's status; report ends of runs. (The generator publishes its own events for
        mode changes, faults and refused plans.)"""
        if isinstance(m, msg.Status):
            self.status = m.fields
            waiters, self._joints_waiters = self._joints_waiters, []
            for w in waiters:
                if not w.done():
                    w.set_result(None)
            fut = self._pending_plays.get(m.run_id) if m.run_id else None
            if fut is not None and not fut.done():
                fut.set_result(m)
            self._status_changed()
        elif isinstance(m, msg.Accepted):
            fut = self._pending_plays.get(m.run_id)
            if fut is not None and not fut.done():
                fut.set_result(m)
        elif isinstance(m, msg.Finished):
            how = f"ended by FAULT: {m.fault}" if m.fault else ("stopped" if m.stopped else "finished")
            extra: dict[str, Any] = {"fault": m.fault} if m.fault else {}
            if m.replaced_by:
                how += f": replaced by run {m.replaced_by}" + (f", asked by {m.by}" if m.by else "")
                extra.update(replaced_by=m.replaced_by, by=m.by)
            self._event(
                "error" if m.fault else "info",
                "generator",
                f"run {m.run_id} {how}",
                run_id=m.run_id,
                final_error=m.final_error,
                stopped=bool(m.stopped),
                finished=True,
                **extra,
            )
        elif isinstance(m, msg.Acked):
            ack = self._pending_acks.get(str(m.id))
            if ack is not None and not ack.done():
                ack.set_result(m)
        elif isinstance(m, msg.Rejected):
            fut = self._pending_plays.get(m.run_id) if m.run_id else None
            if fut is not None and not fut.done():
                reason = str(m.reason)
                hint = (
                    f" (after fixing the cause: `dmpctl ack`, a get on {self._ack_key})"
                    if "FAULT" in reason
                    else ""
                )
                fut.set_exception(RequestError(f"{self._play_key}: the generator refused: {reason}{hint}"))
        elif isinstance(m, msg.Fault):
            self.status = {**self.status, "mode": "FAULT", "fault": m.reason, "link": False}
            self._status_changed()
        elif isinstance(m, msg.Ready):
            self.status.setdefault("mode", "IDLE")
        elif isinstance(m, msg.ArmIdentified):
            self._keep_arm_model(m)

    # -- shutdown ------------------------------------------------------------------------------------------
    async def shutdown(self) -> None:
        """Stop the arm smoothly and join the generator, within GENERATOR_SHUTDOWN (+ a margin)."""
        gp, self.process = self.process, None
        self._drop_reader()
        if gp is None:
            return
        try:
            await asyncio.wait_for(
                asyncio.shield(in_thread(lambda: gp.shutdown(timeout=GENERATOR_SHUTDOWN))),
                GENERATOR_SHUTDOWN + 0.3,
            )
        except Exception as e:
            log.warning("generator shutdown: %s", e)
        try:
            # the open run's end (milliseconds); bounded so that the stop stays within its 2 s
            await asyncio.wait_for(asyncio.to_thread(self.runs.close, "dmpd stopped"), RUN_CLOSE_WAIT)
        except Exception as e:
            log.warning("run record: %s", e)

    def kill_now(self) -> None:
        """The last resort when an exception skipped the orderly path."""
        if self.process is not None:
            with contextlib.suppress(Exception):
                self.process.shutdown(timeout=GENERATOR_SHUTDOWN)
