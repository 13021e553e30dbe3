"""The ball tracker: HSV thresholds (red wraps), sub-pixel centres, distractor, occlusion, lost handling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from dmpd.vision import BallTracker, HsvThresholds, TrackerParams, VisionError
from dmpd.vision.render import Renderer, Scene, demo_path, demo_rig
from hypothesis import given, settings
from hypothesis import strategies as st

RED = (40, 35, 205)  # BGR, hue ~178 in OpenCV units
SS = 8


def _canvas(w: int = 320, h: int = 240) -> np.ndarray:
    """A textured grey-green background (no red)."""
    img = np.full((h, w, 3), (120, 140, 110), np.uint8)
    rng = np.random.default_rng(3)
    for _ in range(25):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        colour = tuple(int(c) for c in rng.integers(60, 200, 3))
        colour = (colour[0], colour[1], min(colour[2], colour[1]))  # keep red the weakest: no red patches
        cv2.rectangle(img, (x, y), (x + int(rng.integers(5, 60)), y + int(rng.integers(5, 60))), colour, -1)
    return img


def _disc(img: np.ndarray, centre: tuple[float, float], radius: float, bgr=RED) -> np.ndarray:
    """Draw an anti-aliased disc (exact area coverage by 8x8 supersampling) and return the image."""
    h, w = img.shape[:2]
    big = np.zeros((h * SS, w * SS), np.uint8)
    # pixel (i, j) covers [j - 0.5, j + 0.5): supersample centre of sub-pixel k is j - 0.5 + (k + 0.5) / SS
    cx, cy = (centre[0] + 0.5) * SS - 0.5, (centre[1] + 0.5) * SS - 0.5
    cv2.circle(big, (round(cx * 16), round(cy * 16)), round(radius * SS * 16), 255, -1, cv2.LINE_8, shift=4)
    cover = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)[..., None] / 255.0
    return np.rint(img * (1 - cover) + np.asarray(bgr, np.float64) * cover).astype(np.uint8)


def _shoe(img: np.ndarray, centre: tuple[int, int], axes: tuple[int, int], bgr=RED) -> np.ndarray:
    out = img.copy()
    cv2.ellipse(out, centre, axes, 0, 0, 360, bgr, -1, cv2.LINE_AA)
    return out


def test_thresholds_from_a_red_sample_wrap_around_hue_zero() -> None:
    img = np.zeros((20, 40, 3), np.uint8)
    hsv = np.zeros_like(img)
    hsv[:, :20] = (177, 200, 180)
    hsv[:, 20:] = (2, 210, 170)
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    th = HsvThresholds.from_sample(img, (0, 0, 40, 20))
    assert th.wraps
    probe = np.array(
        [[[179, 200, 180], [0, 200, 180], [4, 200, 180], [90, 200, 180], [20, 200, 180]]], np.uint8
    )
    assert th.mask(probe)[0].tolist() == [255, 255, 255, 0, 0]


def test_thresholds_for_a_colour_away_from_zero_do_not_wrap() -> None:
    hsv = np.full((10, 10, 3), (60, 200, 150), np.uint8)
    th = HsvThresholds.from_sample(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR), (2, 2, 6, 6))
    assert not th.wraps and th.lower[0] <= 60 <= th.upper[0]
    assert th.mask(np.array([[[0, 200, 150]]], np.uint8))[0, 0] == 0
    assert HsvThresholds.from_dict(th.to_dict()) == th


def test_darker_ball_after_dimming_stays_inside_the_value_range() -> None:
    img = _disc(_canvas(), (100.0, 100.0), 12)
    th = HsvThresholds.from_sample(img, (96, 96, 8, 8))
    dim = (img.astype(np.float64) * 0.6).astype(np.uint8)
    det = BallTracker(th).track(dim)
    assert det.found and abs(det.centre[0] - 100.0) < 0.2 and abs(det.centre[1] - 100.0) < 0.2


@settings(max_examples=60, deadline=None)
@given(
    lower=st.tuples(st.integers(0, 179), st.integers(0, 255), st.integers(0, 255)),
    upper=st.tuples(st.integers(0, 179), st.integers(0, 255), st.integers(0, 255)),
    seed=st.integers(0, 2**16),
)
def test_mask_matches_the_definition_including_the_wrap(lower, upper, seed) -> None:
    lower = (lower[0], min(lower[1], upper[1]), min(lower[2], upper[2]))
    upper = (upper[0], max(lower[1], upper[1]), max(lower[2], upper[2]))
    th = HsvThresholds(lower, upper)
    rng = np.random.default_rng(seed)
    hsv = np.stack(
        [rng.integers(0, 180, (20, 30)), rng.integers(0, 256, (20, 30)), rng.integers(0, 256, (20, 30))], -1
    )
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    above, below = h >= lower[0], h <= upper[0]
    hue_ok = (above & below) if lower[0] <= upper[0] else (above | below)
    expected = hue_ok & (s >= lower[1]) & (s <= upper[1]) & (v >= lower[2]) & (v <= upper[2])
    assert np.array_equal(th.mask(hsv.astype(np.uint8)) > 0, expected)


@settings(max_examples=25, deadline=None)
@given(
    cx=st.floats(40.0, 280.0),
    cy=st.floats(40.0, 200.0),
    radius=st.floats(6.0, 20.0),
)
def test_centre_is_sub_pixel_accurate(cx: float, cy: float, radius: float) -> None:
    img = _disc(np.full((240, 320, 3), (120, 140, 110), np.uint8), (cx, cy), radius)
    th = HsvThresholds((170, 100, 60), (8, 255, 255))
    det = BallTracker(th).track(img)
    assert det.found
    assert np.hypot(det.centre[0] - cx, det.centre[1] - cy) < 0.06
    assert det.quality > 0.9
    assert det.area == pytest.approx(np.pi * radius**2, rel=0.15)


def test_a_larger_red_shoe_does_not_capture_the_track_through_an_occlusion() -> None:
    bg = _shoe(_canvas(), (215, 200), (45, 16))  # larger than the ball, same colour, near its path
    th = HsvThresholds((170, 100, 60), (8, 255, 255))
    path = [(60.0 + 9.0 * k, 80.0 + 5.0 * k) for k in range(16)]
    occluded = {8, 9, 10}
    frames = [bg if k in occluded else _disc(bg, c, 10) for k, c in enumerate(path)]
    tracker = BallTracker(th, initial_centre=path[0])
    dets = [tracker.track(f) for f in frames]
    for k, (d, c) in enumerate(zip(dets, path, strict=True)):
        if k in occluded:
            assert not d.found, f"frame {k}: the shoe was taken for the ball"
        else:
            assert d.found and np.hypot(d.centre[0] - c[0], d.centre[1] - c[1]) < 0.1, k
    assert tracker.lost_frames == 0


def test_a_round_red_object_elsewhere_does_not_capture_the_track_while_the_ball_is_hidden() -> None:
    bg = _disc(_canvas(), (270.0, 200.0), 14)  # a second red ball, larger, far from the path
    th = HsvThresholds((170, 100, 60), (8, 255, 255))
    path = [(50.0 + 6.0 * k, 60.0 + 3.0 * k) for k in range(10)]
    hidden = {4, 5, 6}
    tracker = BallTracker(th, initial_centre=path[0])
    for k, c in enumerate(path):
        det = tracker.track(bg if k in hidden else _disc(bg, c, 10))
        if k in hidden:
            assert not det.found, f"frame {k}: the other red ball was taken"
        else:
            assert det.found and np.hypot(det.centre[0] - c[0], det.centre[1] - c[1]) < 0.1, k


def test_without_a_prior_the_round_ball_wins_over_a_larger_shoe() -> None:
    img = _disc(_shoe(_canvas(), (80, 60), (50, 18)), (230.0, 170.0), 9)
    det = BallTracker(HsvThresholds((170, 100, 60), (8, 255, 255))).track(img)
    assert det.found and abs(det.centre[0] - 230.0) < 0.1 and abs(det.centre[1] - 170.0) < 0.1


def test_size_memory_expires_after_max_lost_frames() -> None:
    bg = _canvas()
    th = HsvThresholds((170, 100, 60), (8, 255, 255))
    tracker = BallTracker(th, TrackerParams(max_lost=3), initial_centre=(100.0, 100.0))
    assert tracker.track(_disc(bg, (100.0, 100.0), 6)).found
    close = _disc(bg, (150.0, 120.0), 18)  # came back 9x larger (much nearer): not the same blob, at first
    results = [tracker.track(bg).found for _ in range(2)] + [tracker.track(close).found for _ in range(3)]
    assert results == [False, False, False, False, True]
    assert tracker.track(close).found


def test_tracking_rendered_frames_with_distortion_through_the_lighting_change() -> None:
    rig = demo_rig(320, 240)
    times = np.linspace(0.0, 4.5, 12)
    renderer = Renderer(rig, Scene(gain=lambda t: 1.0 if t < 2.0 else 0.7, occluded=frozenset()))
    points = demo_path(times)
    pl, _ = rig.project(points)
    first, _ = renderer.render(points[0], points[0], 0.0, occluded=False)
    x, y = (int(v) for v in pl[0])
    tracker = BallTracker.from_sample(first, (x - 2, y - 2, 4, 4))
    for k, t in enumerate(times):
        left, _ = renderer.render(points[k], points[k], float(t), occluded=False)
        det = tracker.track(left)
        assert det.found and np.hypot(*(np.asarray(det.centre) - pl[k])) < 0.35, k


def test_bad_parameters_and_regions_are_rejected() -> None:
    with pytest.raises(VisionError, match="min_quality"):
        TrackerParams(min_quality=1.5)
    with pytest.raises(VisionError, match="window"):
        TrackerParams(window_scale=0)
    with pytest.raises(VisionError, match="outside"):
        HsvThresholds((200, 0, 0), (10, 255, 255))
    with pytest.raises(VisionError, match="saturation or value"):
        HsvThresholds((0, 200, 0), (10, 100, 255))
    with pytest.raises(VisionError, match="lower"):
        HsvThresholds.from_dict({"upper": [1, 2, 3]})
    with pytest.raises(VisionError, match="3 integers"):
        HsvThresholds.from_dict({"lower": ["a", 0, 0], "upper": [1, 2, 3]})
    with pytest.raises(VisionError, match="need 3 values"):
        HsvThresholds.from_dict({"lower": [1, 2], "upper": [1, 2, 3]})
    with pytest.raises(VisionError, match="outside the 320x240 frame"):
        HsvThresholds.from_sample(_canvas(), (310, 10, 20, 20))
