"""A lost link, and an error in the loop: the generator keeps sending a jerk-limited stop to rest, blind,
then END; judged from what the simulated controller received over UDP."""

from __future__ import annotations

import numpy as np
import pytest
from arm_helpers import DT, UdpRig, arc_motion, assert_within_limits, eventually, peaks

from dmpd.generator import Mode
from dmpd.robot import make_backend


@pytest.fixture(scope="module")
def motion():
    return arc_motion()


def _speed(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(p, axis=0), axis=1) / DT


def test_a_lost_link_is_a_blind_stop_to_rest_within_the_limits_then_end(motion) -> None:
    with UdpRig() as rig:
        rig.play(motion)
        rig.playing_past(0.4)
        injected_at = len(rig.received)
        rig.server.inject(drop_every=1)  # the commands arrive, no reply comes back
        cycles = rig.run_until(lambda: rig.loop.mode == Mode.FAULT, limit=100)
        assert "link lost" in rig.loop.fault and "stopping blind" in rig.loop.fault
        assert cycles * DT >= rig.config.robot.lost_after - DT  # time, not a count of cycles
        rig.run_until(lambda: not rig.backend.is_open, limit=2000)
        assert eventually(lambda: not rig.controller.active)  # END arrived: the Mxt program ended
        p = rig.received
    assert _speed(p[injected_at - 3 : injected_at]).min() > 0.05  # it was moving fast when the link went
    tail = p[injected_at:]
    assert _speed(p[-2:]).max() < 1e-3  # at rest (the ramp's last step is micrometres) before END
    assert_within_limits(p)  # the whole stream, the stop ramp included
    v, a, j = peaks(tail, stride=4)
    print(
        f"lost link: FAULT after {cycles} cycles; "
        f"stop ramp peak v {v:.3f} m/s, a {a:.3f} m/s^2, j {j:.2f} m/s^3"
    )


def test_an_error_in_the_loop_stops_blind_ends_and_the_next_generator_opens_without_reset(motion) -> None:
    with UdpRig(loop_after_end=True) as rig:  # the program loops back to Mxt after END
        rig.play(motion)
        rig.playing_past(0.4)
        n = len(rig.received)

        def broken(*args: object, **kwargs: object) -> None:
            raise RuntimeError("a bug in the DMP step")

        rig.loop.integ.step = broken  # type: ignore[method-assign]
        with pytest.raises(RuntimeError, match="a bug"):
            rig.loop.run()
        assert rig.loop.mode == Mode.FAULT and "a bug" in rig.loop.fault
        assert rig.ops("fault")[-1]["reason"] == rig.loop.fault
        assert eventually(lambda: rig.controller.client is None)  # END
        p = rig.received
        assert len(p) > n + 10 and _speed(p[-2:]).max() < 1e-3  # stopped, not cut off at speed
        assert_within_limits(p)
        nxt = make_backend(rig.config.robot)  # the next generator's session: no operator reset needed
        state = nxt.open()
        nxt.close()
    assert state.alarm is None
    np.testing.assert_allclose(state.feedback_pose[:3], p[-1], atol=1e-4)
