"""The renderer and the shipped demo recording: path, timestamps, scene effects, reproducibility, size."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpd.vision import DEMO_SAMPLE_REGION, BallTracker, StereoRig, demo_recording, open_source
from dmpd.vision.render import DEMO_GOAL, DEMO_START, demo_path, irregular_times, main

DEMO = demo_recording()


def _frames_csv(directory: Path) -> np.ndarray:
    return np.loadtxt(directory / "frames.csv", delimiter=",", skiprows=1)


def test_demo_path_is_a_rest_to_rest_arc_inside_the_workspace() -> None:
    t = np.linspace(0.0, 4.5, 901)
    p = demo_path(t)
    np.testing.assert_allclose(p[0], DEMO_START, atol=1e-12)
    np.testing.assert_allclose(p[-1], DEMO_GOAL, atol=1e-12)
    lo, hi = np.array([0.15, -0.35, 0.05]), np.array([0.55, 0.35, 0.60])
    assert np.all(p >= lo) and np.all(p <= hi)
    v = np.gradient(p, t, axis=0)
    speed = np.linalg.norm(v, axis=1)
    assert np.all(speed[(t < 0.5) | (t > 4.0)] < 1e-9)  # half a second at rest at both ends
    assert 0.1 < speed.max() < 0.3  # a hand's pace (m/s)
    lift = p[450, 2] - 0.5 * (DEMO_START[2] + DEMO_GOAL[2])  # mid-motion, above the straight line
    assert 0.03 < lift < 0.05


def test_irregular_timestamps_around_15_hz_with_gaps() -> None:
    t = irregular_times(4.5, np.random.default_rng(0))
    dt = np.diff(t)
    assert np.all(dt > 0)
    assert abs(np.median(dt) - 1 / 15) < 0.006
    assert dt.std() > 0.003
    assert np.sum(dt > 1.8 / 15) == 2  # two gaps of dropped frames


def test_shipped_demo_recording_files_and_timing() -> None:
    frames = _frames_csv(DEMO)
    assert frames.shape == (63, 3)
    skew = frames[:, 2] - frames[:, 1]
    assert np.all(skew > 0) and np.all(skew < 0.001)
    assert sum(f.stat().st_size for f in DEMO.rglob("*") if f.is_file()) < 1.5e6
    rig = StereoRig.load(DEMO / "calibration.yaml")
    assert rig.image_size == (640, 480) and np.any(np.abs(rig.D1) > 0.05)  # real lens distortion
    truth = np.loadtxt(DEMO / "ground_truth.csv", delimiter=",", skiprows=1)
    distance = np.linalg.norm(rig.to_camera(truth[:, 2:5]), axis=1)
    assert np.all((distance > 0.7) & (distance < 1.0))


def test_scene_effects_occlusion_dimming_and_distractor() -> None:
    truth = np.loadtxt(DEMO / "ground_truth.csv", delimiter=",", skiprows=1)
    frames = list(open_source(DEMO))
    tracker = BallTracker.from_sample(frames[0].left, DEMO_SAMPLE_REGION)
    mask = tracker.thresholds.mask(cv2.cvtColor(frames[0].left, cv2.COLOR_BGR2HSV))
    ball_area = np.pi * 14.0**2
    assert mask.sum() / 255 > 2.5 * ball_area  # the red shoe is there too, larger than the ball
    rig = StereoRig.load(DEMO / "calibration.yaml")
    for k in np.flatnonzero(truth[:, 5]):
        pl, _ = rig.project(truth[k : k + 1, 2:5])
        u, v = (int(c) for c in pl[0])
        patch = cv2.cvtColor(frames[k].left[v - 10 : v + 10, u - 10 : u + 10], cv2.COLOR_BGR2HSV)
        assert tracker.thresholds.mask(patch).sum() == 0  # hidden
    assert frames[-1].left.mean() < 0.8 * frames[0].left.mean()  # the light dimmed to 70 %


@pytest.mark.slow
def test_regeneration_command_reproduces_the_shipped_demo(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    assert main(["--out", str(out)]) == 0
    for name in ("frames.csv", "ground_truth.csv", "calibration.yaml"):
        assert (out / name).read_text() == (DEMO / name).read_text(), name
    for a, b in zip(open_source(out), open_source(DEMO), strict=True):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
