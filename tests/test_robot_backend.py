"""The Backend contract on the in-process simulator: SI units, pose follows commands, alarms, lost link."""

import numpy as np
import pytest
from dmpd.robot import Backend, InProcessSim, MelfaDriver, RobotError, RobotState, make_backend


def test_make_backend_kinds() -> None:
    sim = make_backend("sim", filter_ms=5.0)
    assert isinstance(sim, InProcessSim) and isinstance(sim, Backend)
    driver = make_backend("melfa", host="127.0.0.1", port=10000)
    assert isinstance(driver, MelfaDriver) and isinstance(driver, Backend)
    with pytest.raises(ValueError, match="kind"):
        make_backend("kuka")


def test_open_reports_home_pose_in_metres() -> None:
    with make_backend("sim") as sim:
        state = sim.open()
        assert isinstance(state, RobotState)
        np.testing.assert_allclose(state.position, [0.365, 0.0, 0.645], atol=1e-6)
        np.testing.assert_allclose(state.joints, [0, 0, np.pi / 2, 0, np.pi / 2, 0], atol=1e-6)
        assert state.alarm is None and state.tcount == 0


def test_pose_follows_commands_and_controller_records_them() -> None:
    sim = InProcessSim(filter_ms=10.0, servo_lag=0.01)
    start = sim.open().position.copy()
    targets = [start + np.array([0.0004 * k, -0.0002 * k, -0.0003 * k]) for k in range(1, 201)]
    for target in targets:
        sim.send(target)
        state = sim.receive()
        assert state is not None and state.alarm is None
        np.testing.assert_allclose(state.position, target, atol=2e-6)  # the command pose, f32 mm
    for _ in range(60):  # hold the last target: the filter and the servo settle onto it
        sim.send(targets[-1])
        state = sim.receive()
    np.testing.assert_allclose(state.filtered_pose[:3], targets[-1], atol=1e-5)
    np.testing.assert_allclose(state.feedback_pose[:3], targets[-1], atol=1e-5)
    np.testing.assert_allclose(state.pose[3:], sim.controller.command[3:], atol=1e-6)
    received = sim.controller.received
    assert received.shape == (260, 3)
    np.testing.assert_allclose(received[:200], np.round(np.array(targets) * 1000, 3) / 1000, atol=1e-7)
    sim.close()


def test_commands_rounded_to_micrometre() -> None:
    sim = InProcessSim()
    start = sim.open().position
    sim.send(start + np.array([1.23456789e-4, 0.0, 0.0]))
    sim.receive()
    x_mm = sim.controller.received_mm[-1][0]
    assert x_mm == pytest.approx(round(start[0] * 1000 + 0.123456789, 3), abs=1e-4)


def test_jump_raises_speed_exceed_and_arm_holds_until_reset() -> None:
    sim = InProcessSim()
    start = sim.open().position.copy()
    sim.send(start + np.array([0.1, 0.0, 0.0]))
    state = sim.receive()
    assert state.alarm is not None and state.alarm.code == "speed_exceed"
    held = state.feedback_pose.copy()
    sim.send(start + np.array([0.0005, 0.0, 0.0]))  # a harmless command is refused while the alarm latches
    state = sim.receive()
    assert state.alarm.code == "speed_exceed"
    np.testing.assert_allclose(state.feedback_pose, held, atol=1e-9)
    sim.controller.reset()
    state = sim.open()
    assert state.alarm is None
    sim.send(state.position + np.array([0.0005, 0.0, 0.0]))
    assert sim.receive().alarm is None


def test_bad_position_is_rejected_and_nothing_is_sent() -> None:
    sim = InProcessSim()
    sim.open()
    with pytest.raises(ValueError, match="position"):
        sim.send([0.1, 0.2])
    with pytest.raises(ValueError, match="position"):
        sim.send([0.1, float("nan"), 0.2])
    assert len(sim.controller.received) == 0
    with pytest.raises(RobotError):
        InProcessSim().send([0.3, 0.0, 0.5])


def test_skipped_cycles_count_in_tcount_and_timeout_ends_mxt() -> None:
    sim = InProcessSim(timeout_cycles=5, lost_after=2)
    start = sim.open().position
    sim.send(start)
    assert sim.receive().tcount == 0
    sim.skip(2)
    sim.send(start)
    assert sim.receive().tcount == 2
    sim.skip(6)
    assert sim.controller.alarm.code == "comm_timeout"
    for _ in range(2):
        sim.send(start)
        assert sim.receive() is None
    assert sim.link_lost
    with pytest.raises(RobotError, match="did not answer"):
        sim.open()
