"""The whole chain, frames -> robot-frame points, on rendered recordings with ground truth; its bad inputs."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from dmpd.vision import (
    DEMO_SAMPLE_REGION,
    BallNotFoundError,
    BallTracker,
    CalibrationError,
    HsvThresholds,
    StereoRig,
    VisionError,
    demo_recording,
    open_source,
    track_recording,
)
from dmpd.vision.render import demo_rig, render_demo


def _truth(directory: Path) -> np.ndarray:
    return np.loadtxt(directory / "ground_truth.csv", delimiter=",", skiprows=1)


def _rmse(points: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((points - truth) ** 2, axis=1))))


def test_shipped_demo_reconstructs_its_ground_truth_within_a_millimetre() -> None:
    progress: list[float] = []
    src = open_source(demo_recording())
    t, x, info = track_recording(src, None, DEMO_SAMPLE_REGION, progress.append)
    truth = _truth(demo_recording())
    occluded = np.flatnonzero(truth[:, 5])
    assert len(occluded) == 3
    assert sorted(set(range(info.frames)) - set(info.kept.tolist())) == occluded.tolist()
    assert info.lost_left == info.lost_right == 3 and info.outliers == 0
    np.testing.assert_allclose(t, truth[info.kept, 1], atol=1e-6)
    assert np.all(np.diff(t) > 0) and x.shape == (info.frames - 3, 3)
    assert _rmse(x, truth[info.kept, 2:5]) < 1e-3
    assert progress == sorted(progress) and progress[-1] == 1.0 and len(progress) == info.frames
    assert info.summary()["points"] == len(t)


def test_another_render_with_sensor_noise_and_lower_resolution(tmp_path: Path) -> None:
    truth = render_demo(tmp_path / "rec", size=(320, 240), seed=5, noise_sigma=2.0, png_compression=1)
    rig = StereoRig.load(tmp_path / "rec" / "calibration.yaml")
    u, v = rig.project(truth[:1, 2:5])[0][0]
    tracker = BallTracker.from_sample(
        cv2.imread(str(tmp_path / "rec" / "left" / "000000.png")), (int(u) - 2, int(v) - 2, 4, 4)
    )
    _, x, info = track_recording(open_source(tmp_path / "rec"), rig, tracker)
    assert len(info.kept) == len(truth) - 3
    assert _rmse(x, truth[info.kept, 2:5]) < 2e-3


def test_ball_never_found_names_the_recording() -> None:
    yellow = BallTracker(HsvThresholds((25, 200, 50), (35, 255, 255)))  # nothing that saturated in the scene
    with pytest.raises(BallNotFoundError, match="ball never found in the 63 left frames") as err:
        track_recording(open_source(demo_recording()), None, yellow)
    assert str(demo_recording()) in str(err.value)
    assert isinstance(err.value, ValueError)


def test_a_calibration_of_another_camera_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="frames are 640x480 but the calibration is for 320x240"):
        track_recording(open_source(demo_recording()), demo_rig(320, 240), DEMO_SAMPLE_REGION)


def test_a_wrong_calibration_gives_outliers_and_a_clear_error() -> None:
    rig = StereoRig.load(demo_recording() / "calibration.yaml")
    tilt, _ = cv2.Rodrigues(np.array([np.radians(2.0), 0.0, 0.0]))
    wrong = StereoRig(rig.M1, rig.D1, rig.M2, rig.D2, tilt @ rig.R, rig.T, rig.image_size, rig.T_robot_camera)
    with pytest.raises(BallNotFoundError, match="is the calibration the one of this recording"):
        track_recording(open_source(demo_recording()), wrong, DEMO_SAMPLE_REGION)


def test_recording_without_calibration_needs_one(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    shutil.copytree(demo_recording(), rec)
    (rec / "calibration.yaml").unlink()
    with pytest.raises(CalibrationError, match=r"no calibration\.yaml"):
        track_recording(open_source(rec), None, DEMO_SAMPLE_REGION)
    t, _, _ = track_recording(open_source(rec), demo_recording() / "calibration.yaml", DEMO_SAMPLE_REGION)
    assert len(t) == 60


def test_bad_ray_gap_threshold() -> None:
    with pytest.raises(VisionError, match="max_ray_gap"):
        track_recording(open_source(demo_recording()), None, DEMO_SAMPLE_REGION, max_ray_gap=0.0)
