"""Run records: every play as one MCAP file, read back with the mcap reader.

The end-to-end test plays on ``dmpd-melfa-sim`` as a separate process (it writes every MOVE that arrived)
through a daemon, retargets the play while it moves, and reads the run's file back: the commands are what
the simulator received (count and positions, to the wire's 0.001 mm), every reply is there (CCount goes up
by one from reply to reply), the events are in order and the mode changes after the retarget name the new
goal; ``dmpctl runs --json`` lists it with its file, ``dmpctl plot --run`` draws it. The ring and the writer
are also tested in-process: a reader that falls a whole ring behind loses the oldest records and says how
many, never returns a torn one; a file whose writer was killed mid-run reads up to its last chunk and says so.
"""

from __future__ import annotations

import json
import queue
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_port
from daemon_helpers import ctl, motion, running_daemon
from mcap.reader import make_reader

from dmpd.generator import record
from dmpd.generator.record import CycleRing, ring_size
from dmpd.runs import TOPICS, RunWriter, find_run, list_runs, prune, read_run, recover
from dmpd.store import MotionStore
from dmpd.testing.simulator import start_simulator, stop_simulator

WIRE = 0.6e-6
"""m: a position to the MXT wire's 0.001 mm rounding (half a step, and a hair)."""
NEW_GOAL = [0.44, 0.12, 0.36]


def _wait_event(q: queue.Queue[dict[str, Any]], match: Any, timeout: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        e = q.get(timeout=left)
        if match(e):
            return e
    raise AssertionError("no such event")


def test_a_play_on_the_simulator_is_recorded_as_what_the_controller_received(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    arrived_csv = tmp_path / "arrived.csv"
    sim, port = start_simulator("--loop", "--log-level", "WARNING", "--record-arrived", str(arrived_csv))
    try:
        m, demo = motion("wave", duration=2.0)
        MotionStore(tmp_path / "motions").save(m, [demo])
        runs_dir = tmp_path / "runs"
        with running_daemon(
            tmp_path,
            free_port(),
            robot={"backend": "melfa", "port": port, "lost_after": 0.3},
            runs={"path": str(runs_dir)},
        ) as d:
            d.wait_generator()
            events: queue.Queue[dict[str, Any]] = queue.Queue()
            assert d.session is not None
            sub = d.session.declare_subscriber(
                "dmp/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
            )
            try:
                ok, played = d.get("dmp/play", {"motion": "wave", "goal": [0.42, 0.05, 0.35], "tau": 2.0})
                assert ok, played
                run_id = played["run_id"]
                _wait_event(events, lambda e: "-> PLAYING" in str(e.get("message")))
                d.session.put("dmp/goal", json.dumps(NEW_GOAL))
                recorded = _wait_event(events, lambda e: e.get("recorded") and e.get("run_id") == run_id)
            finally:
                sub.undeclare()
            assert recorded["outcome"] == "finished"
            code, out, _ = ctl(d, capsys, "--json", "runs")
            assert code == 0, out
            listing = json.loads(out)
            [listed] = [r for r in listing["runs"] if r["run_id"] == run_id]
            assert listed["motion"] == "wave" and listed["outcome"] == "finished"
            assert Path(listed["path"]).is_file() and listed["file"] == Path(listed["path"]).name
            code, out, _ = ctl(
                d, capsys, "--json", "plot", "--run", run_id[:6], "-o", str(tmp_path / "r.png")
            )
            assert code == 0, out
            assert (tmp_path / "r.png").stat().st_size > 10_000
            shutil.copy(listed["path"], tmp_path / "kept.mcap")
            code, out, _ = ctl(d, capsys, "--json", "runs", "get", run_id, "-o", str(tmp_path / "got.mcap"))
            assert code == 0 and (tmp_path / "got.mcap").read_bytes() == (tmp_path / "kept.mcap").read_bytes()
            code, out, _ = ctl(d, capsys, "--json", "runs", "show", "nosuch")
            assert code == 1
            assert json.loads(out)["error"]["reason"].endswith(
                "no run 'nosuch' is kept (`dmpctl runs` lists them)"
            )
            code, out, _ = ctl(d, capsys, "--json", "runs", "rm", run_id)
            assert code == 0 and json.loads(out)["removed"] == run_id
            assert not Path(listed["path"]).exists()
            code, out, _ = ctl(d, capsys, "--json", "runs")
            assert run_id not in [r["run_id"] for r in json.loads(out)["runs"]]
    finally:
        stream = stop_simulator(sim)["stream"]
    arrived = np.loadtxt(arrived_csv, delimiter=",", skiprows=1, ndmin=2)

    # the mcap reader of the format's authors reads it, summary and all, every channel with a JSON schema
    with open(tmp_path / "kept.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert set(topics) == set(TOPICS)
        assert all(s.encoding == "jsonschema" for s in topics.values())
        commands = [json.loads(msg.data) for _, _, msg in reader.iter_messages(topics=["/command"])]
    run = read_run(tmp_path / "kept.mcap")
    assert run.complete and run.metadata["outcome"] == "finished"

    # the commands: one per cycle of the run, each what the controller received from that cycle's packet
    # (the generator's k-th cycle sends its k-th MOVE: it sends one every cycle outside FAULT)
    cycles = [c["cycle"] for c in commands]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))
    assert len(arrived) >= cycles[-1]
    sent = np.array([[c["position"][a] for a in "xyz"] for c in commands])
    received = arrived[np.array(cycles) - 1]
    assert np.abs(sent - received).max() <= WIRE
    # ... and the run is the moving part: the controller held still before (if the play was not the
    # generator's first cycle) and after it
    # (arrived[k - 1] is cycle k's packet: the run's first command, which may already move, is not before it)
    assert np.all(np.abs(arrived[: cycles[0] - 1] - arrived[0]) <= WIRE)
    assert np.all(np.abs(arrived[cycles[-1] :] - arrived[-1]) <= WIRE)
    assert np.ptp(sent, axis=0).max() > 0.05

    # every reply: the controller counts its replies (CCount); none is missing from the first to the last,
    # also those that came with a newer one in the same cycle (not used by the loop, kept in the record);
    # a packet a later one of the same controller cycle overwrote got none (the controller's "doubles")
    replies = run.messages["/reply"]
    ccount = np.sort([r["ccount"] for r in replies])
    assert len(commands) - stream["doubles"] - 2 <= len(replies) <= len(commands) + 2
    assert np.all(np.diff(ccount) == 1)
    assert all(r["encoders"]["x"] is not None and len(r["joints"]) == 6 for r in replies)

    # the events in order, each stamped, the run and the goal in force named
    evs = run.messages["/events"]
    modes = [e["message"].split(":")[0].split(" (")[0] for e in evs if e["message"].startswith("mode ")]
    assert modes == [  # the simulated arm starts above the box: the play approaches it first
        "mode IDLE -> APPROACH",
        "mode APPROACH -> PLAYING",
        "mode PLAYING -> SETTLING",
        "mode SETTLING -> IDLE",
    ]
    assert all(isinstance(e["time"], float) and e["run_id"] == run.metadata["run_id"] for e in evs)
    assert [e["cycle"] for e in evs] == sorted(e["cycle"] for e in evs)
    put = next(e for e in evs if e["level"] == "debug" and "goal put accepted" in e["message"])
    settling = next(e for e in evs if "-> SETTLING" in e["message"])
    assert put["cycle"] < settling["cycle"]
    assert settling["context"]["goal"] == pytest.approx(NEW_GOAL, abs=1e-4)
    assert next(e for e in evs if e.get("message_op") == "finished")["stopped"] is False
    # the DMP's state follows the retarget, and the record has the limiter's and phase stopping's words
    dmp = run.messages["/dmp"]
    assert dmp[0]["goal_target"]["x"] == pytest.approx(0.42) and dmp[-1]["goal_target"]["x"] == pytest.approx(
        0.44
    )
    assert dmp[-1]["goal"]["x"] == pytest.approx(0.44, abs=1e-3)  # the goal filter's state, on the new goal
    assert len(run.messages["/phase_stopping"]) == len(dmp)
    assert len(run.messages["/limiter"]) == len(run.messages["/cycle"]) >= len(commands)


def _loop(ring: CycleRing) -> Any:
    import dataclasses

    from dmpd.config import Config
    from dmpd.generator import GeneratorLoop, VirtualClock, make_backend_for

    cfg = dataclasses.replace(Config())
    loop = GeneratorLoop(cfg, make_backend_for(cfg), None, VirtualClock(), None, ring=ring)
    loop.open()
    return loop


def test_a_reader_a_whole_ring_behind_loses_the_oldest_records_and_counts_them() -> None:
    ring = CycleRing(bytearray(ring_size(16, 4)), init=True, cycle_slots=16, event_slots=4)
    loop = _loop(ring)
    for _ in range(40):
        loop.cycle()
    for i in range(6):
        loop.publish_event("info", f"e{i}")
    cycles, events = ring.take()
    assert [record.decode_cycle(c)["cycle"] for c in cycles] == list(range(26, 41))  # 15 of the 16 slots
    assert ring.lost == 25
    assert [json.loads(e)["message"] for _, e in events] == ["e3", "e4", "e5"]
    for _ in range(3):
        loop.cycle()
    cycles, _ = ring.take()
    assert [record.decode_cycle(c)["cycle"] for c in cycles] == [41, 42, 43]
    assert ring.lost == 25


def test_each_cycle_record_holds_its_reply_as_the_backend_decoded_it_and_the_dmp_state() -> None:
    ring = CycleRing(bytearray(ring_size(512, 4)), init=True, cycle_slots=512, event_slots=4)
    loop = _loop(ring)
    m, _ = motion("wave")
    loop.play({"run_id": "r", "motion": m.to_dict(), "tau": 2.0})
    seen: list[tuple[Any, Any]] = []
    for _ in range(200):
        before = loop.robot
        loop.cycle()
        if loop.robot is not before:  # this cycle's reply, and the DMP's state after it (temporal coupling's)
            integ, played = loop.integ, loop.coupling or loop.integ
            seen.append((loop.robot, None if integ is None else (played.x.copy(), integ.s, integ.progress)))
    records = [record.decode_cycle(c) for c in ring.take()[0]]
    replies = [r for r in records if r["flags"] & record.FLAG_REPLY]
    assert len(replies) == len(seen) > 100
    dmp_seen = 0
    for r, (state, dmp) in zip(replies, seen, strict=True):
        assert [r[f"pose_{a}"] for a in ("x", "y", "z", "a", "b", "c")] == state.pose.tolist()
        assert [r[f"filt_{a}"] for a in ("x", "y", "z", "a", "b", "c")] == state.filtered_pose.tolist()
        assert [r[f"enc_{a}"] for a in ("x", "y", "z", "a", "b", "c")] == state.feedback_pose.tolist()
        assert [r[f"j{i}"] for i in range(1, 7)] == state.joints.tolist()
        assert (r["tcount"], r["ccount"], r["io_word"], r["arrival_ns"]) == (
            state.tcount,
            state.ccount,
            state.io_word,
            state.arrival_ns,
        )
        if dmp is not None and r["mode"] in ("PLAYING", "SETTLING"):
            dmp_seen += 1
            assert [r[f"dmp_{a}"] for a in "xyz"] == dmp[0].tolist()
            assert (r["s"], r["progress"]) == (dmp[1], dmp[2])
    assert dmp_seen > 50


def test_an_event_longer_than_its_slot_is_cut_and_marked(tmp_path: Path) -> None:
    ring = CycleRing(bytearray(ring_size(16, 4)), init=True, cycle_slots=16, event_slots=4)
    ring.put_event(3, json.dumps({"message": "x" * 5000}).encode())
    [(cycle, payload)] = ring.take()[1]
    assert cycle == 3 and payload.endswith(record.CUT) and len(payload) < record.EVENT_SIZE


def _play_recorded(
    root: Path, run_id: str, kill_after: int | None = None, freeze_at: int | None = None
) -> RunWriter:
    ring = CycleRing(bytearray(ring_size()), init=True)
    writer = RunWriter(root, keep=3)
    writer.attach(ring)
    loop = _loop(ring)
    m, _ = motion("wave")
    plan = {"run_id": run_id, "motion": m.to_dict(), "tau": 2.0}
    writer.expect(plan)
    loop.play(plan)
    n = 0
    while loop.mode.value != "IDLE" or n < 3:
        loop.cycle()
        n += 1
        if n % 30 == 0:
            writer.drain()
        if kill_after is not None and n == kill_after:
            return writer  # the daemon dies here: nothing more is drained, nothing finished
        if n == freeze_at:  # the arm stops following: FAULT, a blind stop ramp, then NULL
            loop.backend.controller.inject(freeze=True)
        if loop.mode.value == "FAULT" and not loop._blind_stop:
            break
        assert n < 5000
    for _ in range(5):
        loop.cycle()
    writer.drain()
    return writer


def test_a_record_whose_writer_was_killed_reads_to_its_last_chunk_and_is_marked(tmp_path: Path) -> None:
    writer = _play_recorded(tmp_path, "killed", kill_after=200)
    assert writer.writing == "killed"
    [meta] = list_runs(tmp_path)
    assert meta["outcome"] == "recording"
    run = read_run(meta["path"])  # the file as the kill left it (no summary, no footer)
    assert not run.complete and run.error
    n = len(run.messages["/command"])
    assert 150 <= n < 200  # every drained cycle is there, at most one drain lost
    assert [c["cycle"] for c in run.messages["/command"]] == list(range(1, n + 1))
    assert recover(tmp_path) == ["killed"]
    assert find_run(tmp_path, "kil")["outcome"] == "interrupted"
    _play_recorded(tmp_path, "next")  # another run afterwards is whole, the killed one untouched
    assert read_run(find_run(tmp_path, "next")["path"]).complete
    assert len(read_run(find_run(tmp_path, "killed")["path"]).messages["/command"]) == n


def test_a_run_that_faults_is_recorded_with_its_blind_stop_to_rest(tmp_path: Path) -> None:
    _play_recorded(tmp_path, "frozen", freeze_at=250)
    meta = find_run(tmp_path, "frozen")
    run = read_run(meta["path"])
    assert run.complete and meta["outcome"] == "fault" and "does not follow" in meta["fault"]
    modes = [c["mode"] for c in run.messages["/cycle"]]
    first_fault = modes.index("FAULT")
    assert set(modes[first_fault:]) == {"FAULT"}
    faulted = [c for c in run.messages["/cycle"] if c["mode"] == "FAULT"]
    blind = [c for c in faulted if c["sent"]]  # the blind stop's commands went out, and are in the record
    assert len(blind) >= 5 and not faulted[-1]["sent"]
    by_cycle = {c["cycle"]: c for c in run.messages["/command"]}
    ramp = np.array([[by_cycle[c["cycle"]]["position"][a] for a in "xyz"] for c in blind])
    step = np.linalg.norm(np.diff(ramp, axis=0), axis=1)
    assert step[-1] < step[0]  # braking to rest, not cut
    assert any(e["level"] == "error" and "FAULT" in e["message"] for e in run.messages["/events"])


def _recorded_play_past(tmp_path: Path, run_id: str, progress: float) -> tuple[Any, RunWriter]:
    """An in-process loop recording into a writer under ``tmp_path``, playing ``wave`` as ``run_id`` until
    its phase is past ``progress`` (PLAYING)."""
    ring = CycleRing(bytearray(ring_size()), init=True)
    writer = RunWriter(tmp_path, keep=3)
    writer.attach(ring)
    loop = _loop(ring)
    m, _ = motion("wave")
    plan = {"run_id": run_id, "motion": m.to_dict(), "tau": 2.0}
    writer.expect(plan)
    loop.play(plan)
    for _ in range(3000):
        if loop.mode.value == "PLAYING" and loop.integ.progress >= progress:
            return loop, writer
        loop.cycle()
    raise AssertionError(f"{run_id}: not past {progress} of its phase in 3000 cycles")


def test_a_stopped_run_is_recorded_with_its_stop_ramp_to_rest(tmp_path: Path) -> None:
    loop, writer = _recorded_play_past(tmp_path, "stopped", 0.3)
    n = 0
    loop.stop("stop")  # what dmp/stop (dmpctl stop) does in the generator
    while not (loop.mode.value == "HOLD" and loop.limiter.at_rest):
        loop.cycle()
        n += 1
        assert n < 5000
    for _ in range(3):
        loop.cycle()
    writer.drain()
    meta = find_run(tmp_path, "stopped")
    run = read_run(meta["path"])
    assert run.complete and meta["outcome"] == "stopped"
    modes = [c["mode"] for c in run.messages["/cycle"]]
    assert modes.count("STOPPING") >= 5 and modes[-1] == "HOLD"
    assert run.messages["/limiter"][-1]["at_rest"]


def test_a_run_the_loop_aborts_is_recorded_with_its_stop_ramp_to_rest(tmp_path: Path) -> None:
    loop, writer = _recorded_play_past(tmp_path, "aborted", 0.3)  # well into the motion: moving
    writer.drain()

    def broken() -> None:
        raise RuntimeError("injected")

    loop._poll_pipe = broken  # an error in the loop: abort's blind stop ramp, then END
    with pytest.raises(RuntimeError, match="injected"):
        loop.run()
    writer.drain()
    meta = find_run(tmp_path, "aborted")
    run = read_run(meta["path"])
    assert run.complete and meta["outcome"] == "fault" and "injected" in meta["fault"]
    faulted = [c for c in run.messages["/cycle"] if c["mode"] == "FAULT"]
    ramp = [c for c in faulted if c["sent"]]
    assert len(ramp) >= 5 and not faulted[-1]["sent"]
    cycles = [c["cycle"] for c in run.messages["/cycle"]]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # the ramp's cycles follow the play's
    by_cycle = {c["cycle"]: c for c in run.messages["/command"]}
    steps = np.array([[by_cycle[c["cycle"]]["position"][a] for a in "xyz"] for c in ramp])
    step = np.linalg.norm(np.diff(steps, axis=0), axis=1)
    assert step[-1] < step[0]  # braking to rest, not cut
    assert run.messages["/limiter"][-1]["at_rest"] and run.messages["/limiter"][-2]["blind_stop"]


def test_only_the_newest_runs_are_kept(tmp_path: Path) -> None:
    for i in range(4):
        _play_recorded(tmp_path, f"run{i}")
    assert [r["run_id"] for r in list_runs(tmp_path)] == ["run1", "run2", "run3"]
    assert len(list(tmp_path.glob("*.mcap"))) == 3
    assert prune(tmp_path, 1) == ["run1", "run2"]
    with pytest.raises(LookupError, match="no run 'run1'"):
        find_run(tmp_path, "run1")


def test_the_foxglove_layout_shows_only_topics_a_record_has() -> None:
    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove_layout.json").read_text())
    used = set()
    for panel in layout["configById"].values():
        used |= set(panel.get("topics", {}))
        used |= {p["value"].split(".")[0] for p in panel.get("paths", [])}
        if "topicPath" in panel:
            used.add(panel["topicPath"])
    assert used and used <= set(TOPICS)


def test_a_teach_is_recorded_with_what_the_tracker_saw_and_the_fit(tmp_path: Path) -> None:
    import dataclasses
    import threading

    from dmpd import teaching
    from dmpd.bus.payloads import TeachRequest
    from dmpd.config import Config, RunsConfig, StoreConfig

    config = dataclasses.replace(
        Config(),
        store=StoreConfig(path=str(tmp_path / "motions")),
        runs=RunsConfig(path=str(tmp_path / "runs")),
    )
    job = teaching.Job(config, lambda *a, **k: None, threading.Event(), 1.0)
    store = MotionStore(tmp_path / "motions")
    source = teaching.shipped_recording()
    reply = teaching.teach(job, store, TeachRequest(name="demo", source=str(source)), [source])
    run = read_run(reply["record"])
    assert run.complete and run.metadata["outcome"] == "taught" and run.metadata["motion"] == "demo"
    m = run.messages
    frames = len(m["/teach/left"])
    assert frames == len(m["/teach/right"]) > 50
    assert [p["frame"] for p in m["/teach/left"]] == list(range(frames))
    assert 0 < len(m["/teach/points"]) <= frames
    assert len(m["/teach/demonstration"]) > 0 and len(m["/teach/reproduction"]) > 0
    assert "motion.json" in run.attachments
    assert find_run(tmp_path / "runs", "teach-demo")["outcome"] == "taught"
