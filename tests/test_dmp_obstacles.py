"""Point obstacles steer the motion around them (steering angle, thesis eq. 10-11)."""

import numpy as np
import pytest
from motion_helpers import make_motion

from dmpd.dmp import Integrator, alpha_for_final_phase, obstacle_term
from dmpd.motion import Motion

ALPHA = alpha_for_final_phase(0.01)


def _line() -> Motion:
    # zero weights: a straight, bell-shaped approach from x0 to g
    return make_motion(np.zeros((3, 10)), [0.0, 0.0, 0.0], [0.5, 0.0, 0.0], 3.0, name="line")


def _min_distance(obstacles: np.ndarray, points: np.ndarray) -> float:
    return float(np.min(np.linalg.norm(points[:, None, :] - obstacles[None], axis=2)))


def _run(obstacles: np.ndarray, **options) -> tuple[np.ndarray, Integrator]:
    integ = Integrator(_line(), **options)
    integ.set_obstacles(obstacles)
    xs = []
    for _ in range(int(2.5 * 3.0 / integ.dt)):
        integ.step()
        xs.append(integ.x.copy())
    return np.array(xs), integ


@pytest.mark.parametrize("offset", [0.002, 0.01, -0.01, 0.03])
def test_obstacle_increases_the_minimum_distance(offset):
    obs = np.array([[0.25, offset, 0.0]])
    free, _ = _run(np.zeros((0, 3)))
    avoided, integ = _run(obs)
    assert _min_distance(obs, avoided) > _min_distance(obs, free) + 0.005
    assert np.linalg.norm(integ.x - [0.5, 0.0, 0.0]) < 1e-3  # still reaches the goal


def test_two_obstacles_both_kept_at_a_distance():
    obs = np.array([[0.15, 0.005, 0.0], [0.35, -0.005, 0.0]])
    free, _ = _run(np.zeros((0, 3)))
    avoided, _ = _run(obs)
    for o in obs:
        assert _min_distance(o[None], avoided) > _min_distance(o[None], free) + 0.003


def test_clearing_obstacles_restores_the_free_motion():
    free, _ = _run(np.zeros((0, 3)))
    integ = Integrator(_line())
    integ.set_obstacles([[0.25, 0.01, 0.0]])
    integ.set_obstacles([])
    xs = []
    for _ in range(free.shape[0]):
        integ.step()
        xs.append(integ.x.copy())
    assert np.allclose(np.array(xs), free)


def test_obstacle_behind_the_motion_has_no_effect():
    free, _ = _run(np.zeros((0, 3)))
    behind, _ = _run(np.array([[-0.3, 0.01, 0.0]]))
    assert np.max(np.linalg.norm(behind - free, axis=1)) < 1e-4


def test_term_turns_velocity_away_from_the_obstacle():
    p = obstacle_term([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [[1.0, -0.1, 0.0]])
    assert p[1] > 0.0 and abs(p[0]) < 1e-9 * abs(p[1]) + 1e-9


def test_range_option_limits_the_effect_to_near_obstacles():
    obs = np.array([[0.25, 0.01, 0.0]])
    free, _ = _run(np.zeros((0, 3)))
    short, _ = _run(obs, obstacle_range=0.001)
    assert np.max(np.linalg.norm(short - free, axis=1)) < 5e-3


def _reference(x, v, obstacles, gamma=1000.0, beta=20.0 / np.pi):
    """Eq. 11 written out with np.cross, one obstacle at a time."""
    p = np.zeros(3)
    for o in obstacles:
        d = o - x
        r = np.cross(d, v)
        phi = np.arccos(np.clip(d @ v / (np.linalg.norm(d) * np.linalg.norm(v)), -1.0, 1.0))
        p += gamma * phi * np.exp(-beta * phi) * np.cross(r / np.linalg.norm(r), v)
    return p


def test_in_place_term_matches_eq_11():
    rng = np.random.default_rng(9)
    for _ in range(20):
        x, v, obs = rng.normal(size=3), rng.normal(size=3), rng.normal(size=(3, 3))
        assert np.allclose(obstacle_term(x, v, obs), _reference(x, v, obs), rtol=1e-10, atol=1e-12)
