"""The ball found automatically in the first frames: round, saturated and moving. A red distractor that does
not move, or moves but is not round, is not taken; the shipped recording's red shoe is not taken."""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from dmpd.vision import (
    DEMO_SAMPLE_REGION,
    BallNotFoundError,
    StereoFrame,
    StereoSource,
    demo_recording,
    find_ball,
    open_source,
    track_recording,
)

RED = (30, 30, 210)  # BGR


class Drawn(StereoSource):
    """Frames drawn here: grey background, objects as (kind, colour, position at frame k)."""

    def __init__(self, objects, n: int = 30) -> None:
        self.objects, self.frame_count, self.name = objects, n, "drawn"

    def __iter__(self) -> Iterator[StereoFrame]:
        for k in range(self.frame_count):
            img = np.full((240, 320, 3), 128, np.uint8)
            for kind, colour, where in self.objects:
                x, y = where(k)
                if kind == "ball":
                    cv2.circle(img, (x, y), 12, colour, -1, cv2.LINE_AA)
                else:  # an elongated blob: a shoe, a sleeve
                    cv2.ellipse(img, (x, y), (30, 8), 0, 0, 360, colour, -1, cv2.LINE_AA)
            yield StereoFrame(img, img, k / 30, k / 30)


def still(x: int, y: int):
    return lambda k: (x, y)


def moving(x: int, y: int, vx: int = 3):
    return lambda k: (x + vx * max(0, k - 5), y)  # at rest for five frames, then moves


def test_the_moving_round_ball_is_found_not_the_still_ball_nor_the_moving_shoe() -> None:
    src = Drawn(
        [
            ("ball", RED, still(60, 60)),  # round and red, but it does not move
            ("shoe", RED, moving(80, 180)),  # red and moving, but not round
            ("ball", RED, moving(150, 120)),  # the ball
        ]
    )
    found = find_ball(src)
    assert found.start == pytest.approx((150, 120), abs=0.5) and found.start_frame == 0
    assert found.radius == pytest.approx(12, abs=1.5)
    assert found.thresholds.wraps  # red: the hue range crosses 0
    tracker = found.tracker()
    assert tracker.initial_centre == found.start


@pytest.mark.parametrize(
    "objects, what",
    [
        ([("ball", RED, still(60, 60)), ("shoe", RED, moving(80, 180))], "none of which moved"),
        ([("shoe", RED, moving(80, 180))], "no round saturated object"),
    ],
)
def test_without_a_moving_round_object_nothing_is_guessed(objects, what: str) -> None:
    with pytest.raises(BallNotFoundError, match=what) as e:
        find_ball(Drawn(objects))
    assert "--sample" in str(e.value)


def test_the_shipped_recording_is_tracked_as_well_as_with_a_marked_region() -> None:
    src = open_source(demo_recording())
    found = find_ball(src)
    x, y, w, h = DEMO_SAMPLE_REGION
    assert found.start == pytest.approx((x + w / 2, y + h / 2), abs=2.0)  # the ball, not the red shoe
    _, auto, _ = track_recording(src, None, found.tracker())
    _, marked, _ = track_recording(src, None, DEMO_SAMPLE_REGION)
    np.testing.assert_allclose(auto, marked, atol=1e-4)
