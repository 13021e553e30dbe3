"""Finding the ball in the first frames of a demonstration, so that nobody has to mark it.

What the ball is, to a camera watching a demonstration: a **saturated** blob (a coloured object against a
greyish cell), **round** (the tracker's quality, roundness times fill, see ``dmpd.vision.tracker``), that
**moves** (the person moves it; the shoe on the table does not).

Per left frame, for the first ``max_frames`` frames:

1. the saturated pixels, ``S >= min_saturation`` and ``V >= min_value`` (HSV, OpenCV units), closed with a
   small disc (specular highlights);
2. their blobs (``cv2.connectedComponentsWithStats``) of at least ``min_area`` pixels whose quality is at
   least ``min_quality``: the round candidates; with radius ``r = sqrt(area / pi)``;
3. each candidate is linked to the track whose last position is nearest, if within ``3 r + 10`` px and seen
   in the last two frames; otherwise it starts a track;
4. a track that has travelled ``max(min_travel, r)`` pixels from where it started, over at least three
   frames, is the ball; when several do in the same frame, the one that travelled farthest.

A red distractor that does not move, however round, never travels; one that moves but is not round (a
hand, a sleeve, a shoe) is never a candidate. The result is a :class:`BallTracker` whose thresholds come
from the ball's own pixels (``HsvThresholds.from_sample`` on a square inside it, in the frame it was found)
and whose first search window is where the ball was in the first frame, when it was in view then.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import BallNotFoundError
from .sources import StereoSource
from .tracker import BallTracker, HsvThresholds, Region, TrackerParams, _quality


@dataclass(frozen=True)
class DetectParams:
    """Tuning of :func:`find_ball` (pixels unless stated)."""

    max_frames: int = 90
    min_saturation: int = 90
    min_value: int = 50
    min_area: int = 30
    min_quality: float = 0.75
    min_travel: float = 8.0


@dataclass(frozen=True)
class BallFound:
    """Where the ball was found: ``frame`` (index of the left frame), ``centre`` (x, y) and ``radius`` there
    (px), ``start`` its centre in the first frame of its track, ``start_frame`` that frame, ``region`` a
    square inside the ball in ``frame`` (x, y, w, h), ``travel`` in px."""

    frame: int
    centre: tuple[float, float]
    radius: float
    start: tuple[float, float]
    start_frame: int
    region: Region
    travel: float
    thresholds: HsvThresholds

    def tracker(self, params: TrackerParams | None = None) -> BallTracker:
        """A tracker for the whole recording: these thresholds, first window at the start (frame 0 only)."""
        initial = self.start if self.start_frame == 0 else None
        return BallTracker(self.thresholds, params or TrackerParams(), initial_centre=initial)


@dataclass
class _Track:
    start: tuple[float, float]
    start_frame: int
    last: tuple[float, float]
    last_frame: int
    frames: int = 1


def round_candidates(
    frame_bgr: NDArray[np.uint8], params: DetectParams = DetectParams()
) -> list[tuple[float, float, float, float]]:
    """The round saturated blobs of one frame: ``(x, y, radius, quality)`` each (full-resolution pixels),
    largest first.

    Searched at half resolution, one hue band at a time (bands of 20 of OpenCV's 180 hue units, every 10, so
    that no colour is cut in two): a ball touching a saturated object of another colour stays a blob of its
    own. The same blob found in two overlapping bands counts once."""
    small = cv2.resize(frame_bgr, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    hue = hsv[..., 0]
    saturated = (hsv[..., 1] >= params.min_saturation) & (hsv[..., 2] >= params.min_value)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    min_area = max(4, params.min_area // 4)
    found: list[tuple[float, float, float, float]] = []
    for centre in range(0, 180, 10):
        offset = (hue.astype(np.int16) - centre + 90) % 180 - 90  # signed hue distance, wrapping
        mask = (saturated & (np.abs(offset) <= 10)).astype(np.uint8)
        if not mask.any():
            continue
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for i in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[i])
            if area < min_area:
                continue
            blob = (labels[y : y + h, x : x + w] == i).astype(np.uint8)
            m = cv2.moments(blob, binaryImage=True)
            q = _quality(m)
            if q < params.min_quality:
                continue
            cx, cy = 2.0 * (x + m["m10"] / m["m00"]) + 0.5, 2.0 * (y + m["m01"] / m["m00"]) + 0.5
            r = 2.0 * math.sqrt(area / math.pi)
            same = [k for k, c in enumerate(found) if math.hypot(c[0] - cx, c[1] - cy) < max(r, c[2])]
            if same:
                k = same[0]
                if q > found[k][3]:
                    found[k] = (cx, cy, r, q)
            else:
                found.append((cx, cy, r, q))
    return sorted(found, key=lambda c: -c[2])


def find_ball(source: StereoSource, params: DetectParams = DetectParams()) -> BallFound:
    """The ball in the first left frames of ``source`` (see the module docstring); BallNotFoundError
    (saying what was seen) when no round saturated blob moves within ``params.max_frames`` frames."""
    tracks: list[_Track] = []
    seen_round = 0
    frames = 0
    for k, frame in enumerate(source):
        if k >= params.max_frames:
            break
        frames += 1
        candidates = round_candidates(frame.left, params)
        seen_round = max(seen_round, len(candidates))
        moved: list[tuple[float, _Track, tuple[float, float, float, float]]] = []
        for c in candidates:
            cx, cy, r, _ = c
            reach = 3.0 * r + 10.0
            best, best_d = None, reach
            for t in tracks:
                if k - t.last_frame <= 2:
                    d = math.hypot(cx - t.last[0], cy - t.last[1])
                    if d <= best_d:
                        best, best_d = t, d
            if best is None:
                tracks.append(_Track((cx, cy), k, (cx, cy), k))
                continue
            best.last, best.last_frame, best.frames = (cx, cy), k, best.frames + 1
            travel = math.hypot(cx - best.start[0], cy - best.start[1])
            if best.frames >= 3 and travel >= max(params.min_travel, r):
                moved.append((travel, best, c))
        if moved:
            travel, track, (cx, cy, r, _) = max(moved, key=lambda m: m[0])
            region = _inside(cx, cy, r, frame.left.shape)
            return BallFound(
                frame=k,
                centre=(cx, cy),
                radius=r,
                start=track.start,
                start_frame=track.start_frame,
                region=region,
                travel=travel,
                thresholds=HsvThresholds.from_sample(frame.left, region),
            )
    if frames == 0:
        raise BallNotFoundError(f"{source.name}: gave no frames")
    what = (
        f"{seen_round} round saturated object(s), none of which moved"
        if seen_round
        else "no round saturated object"
    )
    raise BallNotFoundError(
        f"{source.name}: no ball found automatically in the first {frames} frames ({what}); move the ball "
        "at the start of the demonstration, or give a sample region (--sample X,Y,W,H) or HSV thresholds"
    )


def _inside(cx: float, cy: float, r: float, shape: tuple[int, ...]) -> Region:
    """A square centred on the ball, half its radius on each side (well inside it), within the frame."""
    half = max(1, int(r * 0.5))
    x0, y0 = max(0, round(cx) - half), max(0, round(cy) - half)
    x1, y1 = min(shape[1], round(cx) + half + 1), min(shape[0], round(cy) + half + 1)
    return (x0, y0, x1 - x0, y1 - y0)


def draw_detection(
    frame_bgr: NDArray[np.uint8], found: BallFound | None, grid: int = 50
) -> NDArray[np.uint8]:
    """The frame with a pixel grid (lines and labels every ``grid`` px) and the detected ball (circle at its
    start, the sample square), to read a region off or to check the detection."""
    img = frame_bgr.copy()
    h, w = img.shape[:2]
    for x in range(0, w, grid):
        cv2.line(img, (x, 0), (x, h - 1), (200, 200, 200), 1)
        cv2.putText(img, str(x), (x + 2, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (255, 255, 255), 1, cv2.LINE_AA)
    for y in range(grid, h, grid):
        cv2.line(img, (0, y), (w - 1, y), (200, 200, 200), 1)
        cv2.putText(img, str(y), (2, y - 2), cv2.FONT_HERSHEY_PLAIN, 0.8, (255, 255, 255), 1, cv2.LINE_AA)
    if found is not None:
        cx, cy = found.start
        r = round(found.radius) + 3
        cv2.circle(img, (round(cx), round(cy)), r, (0, 255, 0), 2, cv2.LINE_AA)
        label = f"ball ({cx:.0f}, {cy:.0f})"
        cv2.putText(
            img, label, (int(cx) + r + 4, int(cy)), cv2.FONT_HERSHEY_PLAIN, 1.0, (0, 255, 0), 1, cv2.LINE_AA
        )
    return img
