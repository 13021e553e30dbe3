"""K and D per dimension (thesis 7.3.2): each axis uses its own spring and damping."""

import numpy as np

from dmpd.dmp import Integrator, alpha_for_final_phase, make_basis
from dmpd.learn import learn, reproduce
from dmpd.motion import Motion
from dmpd.testing.synthetic import synthetic_demonstration

ALPHA = alpha_for_final_phase(0.01)


def test_each_axis_follows_its_own_gains():
    m = Motion(
        "m",
        np.zeros((3, 5)),
        [50.0, 150.0, 400.0],
        [2 * np.sqrt(50.0), 2 * np.sqrt(150.0), 40.0],
        ALPHA,
        make_basis(5, ALPHA),
        [0.0, 0.0, 0.0],
        [0.1, 0.1, 0.1],
        1.0,
    )
    roll = reproduce(m, duration=0.5)
    # with zero weights the stiffer axis is further along at any time
    mid = roll.x[len(roll.t) // 2]
    assert mid[0] < mid[1] < mid[2]


def test_single_axis_of_a_motion_matches_a_one_dimensional_motion():
    m3 = Motion(
        "m",
        np.array([[0.01, -0.02, 0.03]] * 3),
        [50.0, 150.0, 300.0],
        [10.0, 24.0, 35.0],
        ALPHA,
        make_basis(3, ALPHA),
        [0.0, 0.0, 0.0],
        [0.2, 0.2, 0.2],
        1.5,
    )
    m1 = Motion(
        "m", np.array([[0.01, -0.02, 0.03]]), [300.0], [35.0], ALPHA, make_basis(3, ALPHA), [0.0], [0.2], 1.5
    )
    a, b = Integrator(m3), Integrator(m1)
    for _ in range(300):
        a.step()
        b.step()
    assert abs(a.x[2] - b.x[0]) < 1e-12


def test_learning_with_per_axis_gains_reproduces_a_line():
    demo, _ = synthetic_demonstration("line", seed=70)
    m = learn(demo, "line", K=[150.0, 150.0, 60.0], D=[24.5, 24.5, 15.5])
    assert np.allclose(m.K, [150.0, 150.0, 60.0]) and np.allclose(m.D, [24.5, 24.5, 15.5])
    assert m.fit["rmse"] < 3e-4
