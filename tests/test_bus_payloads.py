"""Bus payloads: every malformed input is refused with the key, field and reason; valid ones parse."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.bus.payloads import (
    PayloadError,
    check_motion_name,
    decode_json,
    event,
    parse_goal,
    parse_obstacles,
    parse_play,
    parse_tau,
    parse_teach,
)
from dmpd.config import WorkspaceConfig

WS = WorkspaceConfig()
K = "dmp/goal"

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def test_decode_accepts_json_whatever_the_encoding() -> None:
    assert decode_json(K, b"[0.4, 0.1, 0.3]") == [0.4, 0.1, 0.3]
    assert decode_json(K, "1.5") == 1.5


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "empty"),
        (b"[0.4, 0.1", "not valid JSON"),
        (b"[NaN, 0, 0]", "not valid JSON"),
        (b"Infinity", "not valid JSON"),
        (b"\xff\xfe", "not UTF-8"),
        (b"[" * 100000, "not valid JSON"),
    ],
)
def test_decode_rejects(payload: bytes, reason: str) -> None:
    with pytest.raises(PayloadError, match=reason) as e:
        decode_json(K, payload)
    assert e.value.key == K


def test_goal_inside_workspace_parses() -> None:
    g = parse_goal(K, [0.4, 0.1, 0.3], WS)
    assert g.dtype == float
    np.testing.assert_array_equal(g, [0.4, 0.1, 0.3])


@pytest.mark.parametrize(
    ("value", "field", "reason"),
    [
        ([0.4, 0.1], "goal", "expected [x, y, z]"),
        ({"x": 1}, "goal", "expected [x, y, z]"),
        ("0.4,0.1,0.3", "goal", "expected [x, y, z]"),
        ([0.4, True, 0.3], "goal[1]", "expected a number"),
        ([0.4, "0.1", 0.3], "goal[1]", "expected a number"),
        ([0.4, 0.1, 1e308 * 10], "goal[2]", "must be finite"),
        ([0.4, 10**400, 0.3], "goal[1]", "must be finite"),  # a JSON integer too large for a float
        ([0.4, 0.1, 0.9], "goal", "z = 0.9000 m is outside the workspace"),
        ([-5, 0.1, 0.3], "goal", "x = -5.0000 m is outside"),
        ([0.4, 1e300, 0.3], "goal", "y = "),
    ],
)
def test_goal_rejects(value: object, field: str, reason: str) -> None:
    with pytest.raises(PayloadError) as e:
        parse_goal(K, value, WS)
    assert e.value.field == field
    assert reason in e.value.reason


@given(json_values)
@settings(max_examples=300, deadline=None)
def test_any_json_goal_is_parsed_inside_the_box_or_refused(value: object) -> None:
    try:
        g = parse_goal(K, value, WS)
    except PayloadError as e:
        assert e.key == K and e.field.startswith("goal") and e.reason
    else:
        assert all(math.isfinite(c) for c in g) and WS.contains(g)


@given(json_values)
@settings(max_examples=200, deadline=None)
def test_any_json_tau_is_positive_finite_or_refused(value: object) -> None:
    try:
        tau = parse_tau("dmp/tau", value)
    except PayloadError as e:
        assert e.field == "tau"
    else:
        assert 0 < tau < math.inf


@pytest.mark.parametrize(
    "value", [0, -1, 0.0, 1e9, pytest.param(10**400, id="huge-int"), "2", None, [2.0], True]
)
def test_tau_rejects(value: object) -> None:
    with pytest.raises(PayloadError, match="dmp/tau: tau"):
        parse_tau("dmp/tau", value)


def test_obstacles() -> None:
    assert parse_obstacles("dmp/obstacles", []).shape == (0, 3)
    pts = parse_obstacles("dmp/obstacles", [[0.3, 0, 0.2], [1, 2, 3]])
    assert pts.shape == (2, 3)
    with pytest.raises(PayloadError, match=r"obstacles\[1\]\[2\]: expected a number"):
        parse_obstacles("dmp/obstacles", [[0.3, 0, 0.2], [1, 2, None]])
    with pytest.raises(PayloadError, match="expected a list"):
        parse_obstacles("dmp/obstacles", {"a": 1})
    with pytest.raises(PayloadError, match="at most"):
        parse_obstacles("dmp/obstacles", [[0, 0, 0]] * 65)


@pytest.mark.parametrize(
    "name",
    ["../etc/passwd", "a/b", "..", ".hidden", "", "a" * 65, "a b", "a\x00b", "ü", "-x", "a.json", 3, None],
)
def test_motion_names_with_path_tricks_are_refused(name: object) -> None:
    with pytest.raises(PayloadError, match="motion"):
        check_motion_name("dmp/play", name)


@pytest.mark.parametrize("name", ["wave", "pick_1", "Place-Left", "a" * 64, "7"])
def test_motion_names_accepted(name: str) -> None:
    assert check_motion_name("dmp/play", name) == name


def test_play_request() -> None:
    req = parse_play("dmp/play", {"motion": "wave", "goal": [0.4, 0.1, 0.3], "duration": 4}, WS)
    assert req.motion == "wave" and req.tau == 4.0 and req.start is None
    assert parse_play("dmp/play", "wave", WS).motion == "wave"
    assert parse_play("dmp/play", {"motion": "w", "queue": True}, WS).queue
    assert not parse_play("dmp/play", "w", WS).queue
    assert parse_play("dmp/play", {"motion": "w", "start": "current"}, WS).start == "current"
    start = parse_play("dmp/play", {"motion": "w", "start": [0.3, 0, 0.3]}, WS).start
    assert isinstance(start, np.ndarray)


@pytest.mark.parametrize(
    ("value", "field"),
    [
        ({}, "motion"),
        ({"motion": "w", "speed": 2}, "speed"),
        ({"motion": "w", "tau": 2, "duration": 2}, "duration"),
        ({"motion": "w", "start": "home"}, "start"),
        ({"motion": "w", "start": [0, 0, 0]}, "start"),
        ({"motion": "w", "goal": [0.3, 0.1]}, "goal"),
        ({"motion": "w", "queue": 1}, "queue"),
        ({"motion": "w", "queue": True, "start": "current"}, "start"),
        ([1, 2], "payload"),
    ],
)
def test_play_rejects(value: object, field: str) -> None:
    with pytest.raises(PayloadError) as e:
        parse_play("dmp/play", value, WS)
    assert e.value.field == field


def test_teach_request() -> None:
    req = parse_teach("dmp/teach", {"name": "wave", "source": "/data/rec1", "overwrite": True})
    assert (req.name, req.source, req.overwrite, req.seconds) == ("wave", "/data/rec1", True, None)
    for bad, field in [
        ({"name": "../x"}, "name"),
        ({"name": "x", "seconds": 0}, "seconds"),
        ({"name": "x", "overwrite": "yes"}, "overwrite"),
        ({"name": "x", "source": ""}, "source"),
    ]:
        with pytest.raises(PayloadError) as e:
            parse_teach("dmp/teach", bad)
        assert e.value.field == field


def test_error_message_is_readable() -> None:
    with pytest.raises(PayloadError) as e:
        parse_goal(K, json.loads("[0.4, 0.1, 0.9]"), WS)
    assert str(e.value) == "dmp/goal: goal: z = 0.9000 m is outside the workspace [0.12, 0.52]"


def test_events_are_valid_json_even_with_non_finite_extras() -> None:
    raw = event("info", "teach", "tracked", summary={"median_ray_gap_mm": float("nan")}, gaps=[1.0, math.inf])
    doc = json.loads(raw, parse_constant=lambda c: pytest.fail(f"{c} in an event"))
    assert doc["summary"]["median_ray_gap_mm"] is None and doc["gaps"] == [1.0, None]
