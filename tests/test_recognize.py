"""Recognition ranks stored motions by shape, whatever the position, amplitude and duration of the demo."""

import numpy as np
import pytest

from dmpd.learn import Demonstration, learn, recognize
from dmpd.motion import Motion
from dmpd.testing.synthetic import SHAPES, synthetic_demonstration

LIBRARY = [
    learn(synthetic_demonstration(shape, seed=100 + i)[0], shape, n_bases=20)
    for i, shape in enumerate(SHAPES)
]


@pytest.mark.parametrize("shape", SHAPES)
def test_picks_the_right_motion_for_a_moved_scaled_slower_demo(shape):
    demo, _ = synthetic_demonstration(
        shape, start=(0.1, 0.3, 0.5), scale=0.6, duration=5.0, noise=0.001, seed=200 + SHAPES.index(shape)
    )
    ranking = recognize(demo, LIBRARY)
    assert ranking[0].name == shape
    assert ranking[0].distance < 0.5 * ranking[1].distance
    assert [r.distance for r in ranking] == sorted(r.distance for r in ranking)
    assert len(ranking) == len(LIBRARY)


def test_a_larger_faster_demo_is_recognised_too():
    demo, _ = synthetic_demonstration("zigzag", scale=1.5, duration=2.0, seed=300)
    assert recognize(demo, LIBRARY)[0].name == "zigzag"


def test_bad_inputs():
    demo, _ = synthetic_demonstration("line", seed=301)
    with pytest.raises(ValueError, match="demo"):
        recognize("not a demo", LIBRARY)
    flat = Demonstration(demo.t, demo.x[:, :2])
    with pytest.raises(ValueError, match="dimensions"):
        recognize(flat, LIBRARY)
    assert recognize(demo, []) == []
    for samples in (0, 1, 2.5):
        with pytest.raises(ValueError, match="samples"):
            recognize(demo, LIBRARY, samples=samples)
    assert np.isfinite(recognize(demo, LIBRARY)[0].distance)


def test_a_motion_that_does_not_move_ranks_last() -> None:
    demo, _ = synthetic_demonstration("line", seed=302)
    still = Motion.from_dict({**LIBRARY[0].to_dict(), "name": "still", "weights": [[0.0] * 20] * 3})
    still = Motion.from_dict({**still.to_dict(), "g": still.x0.tolist()})
    ranking = recognize(demo, [still, *LIBRARY])
    assert ranking[0].name == "line"
    assert ranking[-1].name == "still" and ranking[-1].distance == np.inf
