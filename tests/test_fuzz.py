"""Malformed payloads on every key (over 500 generated cases) while a motion plays: each is answered with an
error (reply_err for a get, an error event naming the key for a put), the daemon keeps running and the
motion is unharmed (same run, same goal, still playing)."""

from __future__ import annotations

import json
import math
import queue
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from daemon_helpers import DaemonProcess, daemon_with_wave
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmpd.config import Config
from dmpd.store import MotionStore

WS = Config().workspace
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)

# -- payload strategies (every one invalid by construction) --------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
non_number = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
non_null = non_number.filter(lambda v: v is not None)  # null is "not given" in a play request
bad_number = st.one_of(st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.just(10**400))
not_json = st.one_of(
    st.binary(max_size=40).filter(lambda b: not _decodes(b)),
    st.sampled_from(
        [b"", b"   ", b"[1,2", b"{'a': 1}", b"NaN", b"[Infinity, 0, 0]", b"\xff\xfe", b"[" * 5000]
    ),
)


def _decodes(b: bytes) -> bool:
    try:
        json.loads(b.decode())
    except (ValueError, UnicodeDecodeError):
        return False
    return True


def _outside_point() -> st.SearchStrategy[list[float]]:
    """Three finite numbers with at least one axis outside the workspace box."""

    def build(axis: int, low: bool, far: float, others: list[float]) -> list[float]:
        p = [(lo + hi) / 2 + o * (hi - lo) / 2 for lo, hi, o in zip(WS.min, WS.max, others, strict=True)]
        p[axis] = WS.min[axis] - far if low else WS.max[axis] + far
        return p

    return st.builds(
        build,
        st.integers(0, 2),
        st.booleans(),
        st.floats(1e-4, 1e6),
        st.lists(st.floats(-0.99, 0.99), min_size=3, max_size=3),
    )


def _bad_point(allow_null: bool = True) -> st.SearchStrategy[Any]:
    return st.one_of(
        non_number if allow_null else non_null,
        st.lists(finite, max_size=6).filter(lambda v: len(v) != 3),
        st.tuples(st.one_of(non_number, bad_number), finite, finite).map(list),
        st.tuples(finite, finite, bad_number).map(list),
    )


def encoded(values: st.SearchStrategy[Any]) -> st.SearchStrategy[bytes]:
    """JSON text of the values (NaN and Infinity written as JavaScript literals, as a sloppy client does),
    or bytes that are not JSON at all."""
    return st.one_of(values.map(lambda v: json.dumps(v, allow_nan=True).encode()), not_json)


bad_goal = encoded(st.one_of(_bad_point(), _outside_point()))
bad_tau = encoded(st.one_of(non_number, bad_number, st.floats(-1e6, 0.049), st.floats(3600.01, 1e300)))
bad_obstacles = encoded(
    st.one_of(
        non_number.filter(lambda v: not isinstance(v, list) or v),
        st.lists(_bad_point(), min_size=1, max_size=3),
        st.lists(st.just([0.3, 0.0, 0.3]), min_size=65, max_size=70),
        st.tuples(st.floats(100.01, 1e9)).map(lambda t: [[t[0], 0.0, 0.0]]),
    )
)
path_tricks = st.sampled_from(
    [
        "../wave",
        "..",
        ".hidden",
        "a.b",
        "a b",
        "x" * 65,
        "",
        "é",
        "wave/..",
        "-x",
        "/etc/passwd",
        "a\\b",
        "wave\x00",
    ]
)
bad_name = st.one_of(path_tricks, non_number.filter(lambda v: not isinstance(v, str)))
unknown_motion = st.from_regex(r"[a-z][a-z0-9_-]{0,20}", fullmatch=True).filter(lambda n: n != "wave")
bad_play = encoded(
    st.one_of(
        non_number.filter(lambda v: not isinstance(v, str)),
        st.builds(lambda n: {"motion": n}, bad_name),
        st.builds(lambda n: {"motion": n}, unknown_motion),
        st.builds(lambda g: {"motion": "wave", "goal": g}, st.one_of(_bad_point(False), _outside_point())),
        st.builds(
            lambda t: {"motion": "wave", "tau": t}, st.one_of(non_null, bad_number, st.floats(-9, 0.04))
        ),
        st.builds(lambda s: {"motion": "wave", "start": s}, st.one_of(st.text(max_size=4), _outside_point())),
        st.builds(
            lambda k: {"motion": "wave", k: 1},
            st.text(min_size=1, max_size=6).filter(
                lambda k: k not in ("motion", "goal", "tau", "duration", "start")
            ),
        ),
        st.just({"motion": "wave", "tau": 2, "duration": 2}),
        st.just({}),
    )
)
bad_teach = encoded(
    st.one_of(
        non_number,
        st.builds(lambda n: {"name": n}, bad_name),
        st.builds(
            lambda s: {"name": "t1", "source": s},
            st.one_of(st.sampled_from(["/nonexistent", "../../etc", "/etc", "", "/tmp"]), non_number),
        ),
        st.builds(
            lambda s: {"name": "t1", "seconds": s},
            st.one_of(st.floats(-9, 0.49), st.floats(600.1, 1e9), non_null, bad_number),
        ),
        st.builds(lambda o: {"name": "t1", "overwrite": o}, st.one_of(st.integers(), st.text(max_size=3))),
        st.just({"name": "wave"}),  # exists, overwrite not asked
    )
)
bad_motion_doc = encoded(
    st.one_of(
        non_number,
        st.dictionaries(
            st.sampled_from(["name", "weights", "tau", "motion", "format"]), non_number, max_size=4
        ),
        st.builds(lambda t: {"motion": {"schema_version": 1, "name": "x", "tau": t}}, bad_number),
    )
)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("fuzz")
    with daemon_with_wave(tmp) as d:
        yield d


BATTERY = {
    "test_goal",
    "test_tau",
    "test_obstacles",
    "test_motion_import",
    "test_put_on_get_keys",
    "test_play",
    "test_teach",
    "test_motion_get",
    "test_recognize",
}
"""The tests that send malformed requests (over 500 together)."""


@dataclass
class Fuzz:
    """The state the fuzz tests share, held by their fixture (not module globals): any order, any subset."""

    queue: queue.Queue[dict[str, Any]]
    run_id: str = ""
    goal: list[float] = field(default_factory=list)
    cases: int = 0


@pytest.fixture(scope="module")
def events(daemon: DaemonProcess, request: pytest.FixtureRequest) -> Iterator[Fuzz]:
    q: queue.Queue[dict[str, Any]] = queue.Queue()
    states: queue.Queue[dict[str, Any]] = queue.Queue()
    subs = [
        daemon.session.declare_subscriber("dmp/events", lambda s: q.put(json.loads(s.payload.to_bytes()))),
        daemon.session.declare_subscriber(
            "dmp/state", lambda s: states.put(json.loads(s.payload.to_bytes()))
        ),
    ]
    # a play long enough to outlast the battery (~80 s; the battery takes 5-10 s), planned first (a dry run
    # of a long motion takes seconds: longer than a play's get waits), then played by its plan
    play = {"motion": "wave", "tau": 40.0, "goal": [0.45, 0.1, 0.3]}
    ok, plan = daemon.get("dmp/play", {**play, "dry_run": True}, timeout=150.0)
    assert ok and plan["feasible"] and plan["plan_id"], plan
    ok, r = daemon.get("dmp/play", {**play, "plan_id": plan["plan_id"]})
    assert ok, r
    while (s := states.get(timeout=20))["run_id"] != r["run_id"] or s["mode"] != "PLAYING":
        pass
    fuzz = Fuzz(q, run_id=r["run_id"], goal=s["goal"])
    subs[1].undeclare()
    yield fuzz
    subs[0].undeclare()
    ran = {i.name for i in request.session.items if i.module is request.module} & BATTERY
    if ran == BATTERY:  # the whole battery ran (in whatever order): it was the size it claims
        print(f"\n{fuzz.cases} malformed requests answered with an error")
        assert fuzz.cases >= 500, fuzz.cases
    assert_unharmed(daemon, fuzz)
    daemon.get("dmp/stop")


def assert_unharmed(daemon: DaemonProcess, fuzz: Fuzz) -> None:
    assert daemon.proc.poll() is None
    ok, st_ = daemon.get("dmp/status")
    assert ok and st_["mode"] == "PLAYING" and st_["run_id"] == fuzz.run_id
    assert st_["goal"] == fuzz.goal
    assert st_["generator"]["restarts"] == 0
    assert MotionStore(daemon.config.parent / "motions").names() == ["wave"]


def put_rejected(daemon: DaemonProcess, fuzz: Fuzz, key: str, payload: bytes) -> None:
    q = fuzz.queue
    daemon.session.put(key, payload)
    while True:
        e = q.get(timeout=10)
        if e.get("key") == key and e.get("level") == "error":
            break
    fuzz.cases += 1


def get_rejected(daemon: DaemonProcess, fuzz: Fuzz, key: str, payload: bytes) -> None:
    replies = list(daemon.session.get(key, payload=payload, timeout=10))
    assert len(replies) == 1, f"{key} {payload[:60]!r}: {len(replies)} replies"
    assert replies[0].err is not None, f"{key} {payload[:60]!r} was accepted"
    assert json.loads(replies[0].err.payload.to_bytes())["error"]
    fuzz.cases += 1


@SETTINGS
@given(payload=bad_goal)
def test_goal(daemon, events, payload: bytes) -> None:
    put_rejected(daemon, events, "dmp/goal", payload)


@SETTINGS
@given(payload=bad_tau)
def test_tau(daemon, events, payload: bytes) -> None:
    put_rejected(daemon, events, "dmp/tau", payload)


@SETTINGS
@given(payload=bad_obstacles)
def test_obstacles(daemon, events, payload: bytes) -> None:
    put_rejected(daemon, events, "dmp/obstacles", payload)


@settings(SETTINGS, max_examples=40)
@given(payload=bad_motion_doc, name=st.sampled_from(["imp1", "imp2", "wave"]))
def test_motion_import(daemon, events, payload: bytes, name: str) -> None:
    put_rejected(daemon, events, f"dmp/motions/{name}", payload)


@settings(SETTINGS, max_examples=20)
@given(
    payload=st.binary(max_size=20), key=st.sampled_from(["dmp/play", "dmp/teach", "dmp/status", "dmp/ack"])
)
def test_put_on_get_keys(daemon, events, payload: bytes, key: str) -> None:
    put_rejected(daemon, events, key, payload)


@SETTINGS
@given(payload=bad_play)
def test_play(daemon, events, payload: bytes) -> None:
    get_rejected(daemon, events, "dmp/play", payload)


@settings(SETTINGS, max_examples=60)
@given(payload=bad_teach)
def test_teach(daemon, events, payload: bytes) -> None:
    get_rejected(daemon, events, "dmp/teach", payload)


@settings(SETTINGS, max_examples=25)
@given(
    name=st.one_of(unknown_motion, st.sampled_from(["..", "a/../b", "x" * 70, "a.b", "-x", "wave/x", "_"]))
)
def test_motion_get(daemon, events, name: str) -> None:
    get_rejected(daemon, events, f"dmp/motions/{name}", b"")


@settings(SETTINGS, max_examples=25)
@given(
    payload=encoded(
        st.one_of(
            non_number.filter(lambda v: v != {}),
            st.just({"source": "/nonexistent"}),
            st.just({"source": 5}),
            st.just({"what": 1}),
        )
    ).filter(lambda b: b.strip())  # an empty request asks for the configured camera: valid
)
def test_recognize(daemon, events, payload: bytes) -> None:
    get_rejected(daemon, events, "dmp/recognize", payload)


def test_the_motion_is_unharmed_and_the_daemon_runs(daemon: DaemonProcess, events: Fuzz) -> None:
    assert_unharmed(daemon, events)  # whenever it runs; again after the last of the battery (the fixture)
