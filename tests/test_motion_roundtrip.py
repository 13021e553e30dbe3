"""Motion JSON and YAML round trips are exact (every float bit for bit), with a schema version."""

import json

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.dmp import Basis, alpha_for_final_phase, make_basis
from dmpd.learn import learn
from dmpd.motion import (
    ALPHA_MAX,
    ALPHA_MIN,
    K_MAX,
    K_MIN,
    MAX_EXTENT,
    MAX_WIDTH,
    SCHEMA_VERSION,
    TAU_MAX,
    TAU_MIN,
    ZETA_MAX,
    ZETA_MIN,
    Motion,
)
from dmpd.testing.synthetic import synthetic_demonstration

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
extent = st.floats(min_value=-MAX_EXTENT, max_value=MAX_EXTENT)
"""Any double the validation accepts (it bounds weights, x0, g, gains, alpha and tau; see dmpd.motion)."""


@st.composite
def motions(draw):
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 6))
    vec = st.lists(extent, min_size=n, max_size=n)
    centres = draw(st.lists(st.floats(min_value=1e-12, max_value=1.0), min_size=m, max_size=m))
    widths = draw(st.lists(st.floats(min_value=1e-300, max_value=MAX_WIDTH), min_size=m, max_size=m))
    K = draw(st.lists(st.floats(min_value=K_MIN, max_value=K_MAX), min_size=n, max_size=n))
    zeta = draw(st.floats(min_value=1.001 * ZETA_MIN, max_value=0.999 * ZETA_MAX))  # D rounds
    return Motion(
        name=draw(st.text(min_size=1, max_size=20)),
        weights=draw(st.lists(st.lists(extent, min_size=m, max_size=m), min_size=n, max_size=n)),
        K=K,
        D=[2 * zeta * np.sqrt(k) for k in K],
        alpha=draw(st.floats(min_value=ALPHA_MIN, max_value=ALPHA_MAX)),
        basis=Basis(np.array(centres), np.array(widths), draw(st.sampled_from(["time", "phase"]))),
        x0=draw(vec),
        g=draw(vec),
        tau=draw(st.floats(min_value=TAU_MIN, max_value=TAU_MAX)),
        fit={"rmse": draw(finite), "n_bases": m, "tolerance_met": draw(st.booleans())},
        source=draw(st.text(max_size=30)),
    )


@settings(max_examples=60, deadline=None)
@given(motions())
def test_json_round_trip_is_exact(m):
    back = Motion.from_json(m.to_json())
    assert back == m
    assert back.weights.tobytes() == m.weights.tobytes()
    assert back.basis.widths.tobytes() == m.basis.widths.tobytes()


@settings(max_examples=60, deadline=None)
@given(motions())
def test_yaml_round_trip_is_exact(m):
    back = Motion.from_yaml(m.to_yaml())
    assert back == m
    assert back.weights.tobytes() == m.weights.tobytes()
    assert back.tau == m.tau and back.alpha == m.alpha


def test_learned_motion_round_trips_through_both():
    demo, _ = synthetic_demonstration("loop", seed=90)
    m = learn(demo, "loop", source="synthetic")
    assert Motion.from_yaml(Motion.from_json(m.to_json()).to_yaml()) == m
    data = json.loads(m.to_json())
    assert data["schema_version"] == SCHEMA_VERSION
    assert set(data) >= {
        "name",
        "weights",
        "K",
        "D",
        "alpha",
        "basis",
        "x0",
        "g",
        "tau",
        "fit",
        "created",
        "source",
        "schema_version",
    }
    assert yaml.safe_load(m.to_yaml())["fit"]["n_bases"] == m.n_bases


def _valid() -> dict:
    alpha = alpha_for_final_phase(0.01)
    return Motion(
        "m", np.zeros((3, 4)), [150.0] * 3, [24.5] * 3, alpha, make_basis(4, alpha), [0.0] * 3, [0.1] * 3, 2.0
    ).to_dict()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"schema_version": 99}, "schema_version"),
        ({"tau": 0.0}, "tau"),
        ({"tau": -1.0}, "tau"),
        ({"alpha": "fast"}, "alpha"),
        ({"K": [150.0, 150.0]}, "K"),
        ({"K": [0.0, 1.0, 1.0]}, "K"),
        ({"D": [-1.0, 1.0, 1.0]}, "D"),
        ({"x0": [0.0, None, 0.0]}, "x0"),
        ({"weights": [[0.0] * 4] * 2}, "K"),
        ({"weights": [[float("nan")] * 4] * 3}, "weights"),
        ({"basis": {"centres": [1.0], "widths": [1.0], "spacing": "time"}}, "basis"),
        ({"name": ""}, "name"),
        ({"fit": 5}, "fit"),
        ({"fit": [1, 2]}, "fit"),
    ],
)
def test_bad_records_raise_value_error_naming_the_field(change, match):
    data = _valid()
    data.update(change)
    with pytest.raises(ValueError, match=match):
        Motion.from_dict(data)


def test_missing_field_and_malformed_text():
    data = _valid()
    del data["weights"]
    with pytest.raises(ValueError, match=r"missing field.*weights"):
        Motion.from_dict(data)
    with pytest.raises(ValueError, match="JSON"):
        Motion.from_json("{not json")
    with pytest.raises(ValueError, match="YAML"):
        Motion.from_yaml("a: [unclosed")
    with pytest.raises(ValueError, match="mapping"):
        Motion.from_json("[1, 2]")
    with pytest.raises(ValueError, match=r"NaN is not a finite"):
        Motion.from_json('{"schema_version": 1, "tau": NaN}')
