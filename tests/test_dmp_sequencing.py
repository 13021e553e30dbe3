"""Sequencing (thesis 2.7): the next motion takes over x and v before the previous one ends."""

import numpy as np
from dmpd.dmp import Integrator, alpha_for_final_phase, make_basis
from dmpd.motion import Motion
from hypothesis import given, settings
from hypothesis import strategies as st

ALPHA = alpha_for_final_phase(0.01)


def _motion(seed: int, x0, g) -> Motion:
    rng = np.random.default_rng(seed)
    return Motion(
        f"m{seed}",
        rng.normal(0, 0.04, (3, 15)),
        [150.0] * 3,
        [24.5] * 3,
        ALPHA,
        make_basis(15, ALPHA),
        x0,
        g,
        2.5,
    )


@settings(max_examples=12, deadline=None)
@given(handover=st.floats(0.4, 0.95))
def test_handover_keeps_position_and_velocity_continuous(handover):
    first = Integrator(_motion(1, [0.3, 0.0, 0.2], [0.5, 0.1, 0.3]))
    second = Integrator(_motion(2, [0.5, 0.1, 0.3], [0.3, 0.2, 0.4]))
    xs, vs, accs = [], [], []
    for _ in range(int(handover * 2.5 / first.dt)):
        first.step()
        xs.append(first.x.copy())
        vs.append(first.xd.copy())
        accs.append(first.xdd.copy())
    assert np.linalg.norm(first.xd) > 1e-3  # the first motion is still moving
    second.start(x0=first.x, v0=first.xd, goal=[0.3, 0.2, 0.4])
    assert np.array_equal(second.x, first.x) and np.array_equal(second.xd, first.xd)
    for _ in range(int(3 * 2.5 / second.dt)):
        second.step()
        xs.append(second.x.copy())
        vs.append(second.xd.copy())
        accs.append(second.xdd.copy())
    xs, vs = np.array(xs), np.array(vs)
    dx = np.linalg.norm(np.diff(xs, axis=0), axis=1)
    dv = np.linalg.norm(np.diff(vs, axis=0), axis=1)
    k = int(handover * 2.5 / first.dt) - 1  # index of the first step of the second motion in the diffs
    # across the handover: position steps like its neighbours; the velocity changes by one cycle of the
    # (finite) accelerations on either side, not by a jump (the acceleration itself may switch)
    assert dx[k] < 2 * dx[k - 3 : k].max() + 1e-4
    acc = max(np.linalg.norm(accs[k]), np.linalg.norm(accs[k + 1]))
    assert dv[k] <= 1.05 * acc * first.dt
    assert np.linalg.norm(xs[-1] - [0.3, 0.2, 0.4]) < 1e-4
