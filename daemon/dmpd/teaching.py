"""Teaching and recognition: recording -> tracker -> stereo -> learner -> store, as plain functions.

They run in a worker thread of the daemon (started by ``dmpd.jobs``), blocking, and take what they need as
arguments: the config, the store, and a :class:`Job` that carries the progress callback (which raises
:class:`~dmpd.errors.Cancelled` when the daemon stops) and the cancellation event. Requests name their
recording as a source; :func:`resolve_source` checks it lies inside a recording root before the file
system is looked at (docs/service.md, "Teaching").
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dmpd import learn, runs, vision
from dmpd.align import PartialDemonstration, aligned_movements
from dmpd.bus import PayloadError
from dmpd.bus.payloads import TeachRequest
from dmpd.config import Config
from dmpd.errors import Cancelled, RequestError
from dmpd.motion import Demonstration, Motion
from dmpd.store import MotionStore, StoreError

log = logging.getLogger("dmpd")

Source = Path | str | tuple[Path, Path]
"""A resolved recording: a directory, a video pair (left, right) or ``"live"`` (the cameras)."""


@dataclass
class Job:
    """One teach or recognize in the worker thread.

    ``progress(name, stage, fraction, message, **extra)`` reports a step (and raises Cancelled when the
    daemon stops); ``cancelled`` is set when it stops; ``live_seconds`` is the length of a live recording."""

    config: Config
    progress: Callable[..., None]
    cancelled: threading.Event
    live_seconds: float
    warnings: list[str] = field(default_factory=list)
    """Named warnings met on the way (``name: message``), e.g. a calibration without a robot transform."""


def shipped_recording() -> Path:
    """The demonstration recording shipped with the package (``camera.source: demo``)."""
    return vision.demo_recording()


def source_text(source: Any) -> str:
    """A source as the operator wrote it: a directory, ``LEFT,RIGHT`` video files, or live."""
    if isinstance(source, tuple):
        return ",".join(str(p) for p in source)
    return str(source)


def not_visible_hint(path: Path) -> str:
    """Why a path that exists for the operator may not exist for the service: its own /tmp."""
    if str(path).startswith(("/tmp/", "/var/tmp/")):
        return (
            " (run as the systemd service, dmpd has a /tmp of its own (PrivateTmp): keep recordings in a "
            "directory of teach.recording_roots instead)"
        )
    return ""


def video_pair(key: str, source: str) -> tuple[Path, Path]:
    """``LEFT.mp4,RIGHT.mp4`` as two existing video files on the daemon's machine."""
    parts = [Path(p.strip()).expanduser() for p in source.split(",")]
    if len(parts) != 2 or not all(str(p) for p in parts):
        raise PayloadError(key, "source", f"{source!r}: a video pair is LEFT.mp4,RIGHT.mp4 (two files)")
    for p in parts:
        if not p.is_file():
            raise RequestError(
                f"{key}: source {str(p)!r} is not a video file on the daemon's machine" + not_visible_hint(p)
            )
    return parts[0], parts[1]


def fit_summary(motion: Motion, demo: Demonstration) -> dict[str, Any]:
    """What a teach reports: samples, duration, bases and the fit statistics of the learner."""
    return {"samples": len(demo.t), "duration": motion.tau, "n_bases": motion.n_bases, "fit": motion.fit}


# -- sources -------------------------------------------------------------------------------------------------
def recording_roots(config: Config) -> list[Path]:
    """Where teach and recognize may read recordings: ``teach.recording_roots``, the shipped demo
    recording, a directory ``camera.source`` and the live recordings (``teach.recordings``)."""
    roots = [Path(r).expanduser() for r in config.teach.recording_roots]
    roots += [shipped_recording(), config.recordings_path()]
    if config.camera.source not in ("demo", "live"):
        roots.append(Path(config.camera.source).expanduser())
    return [Path(os.path.realpath(r)) for r in roots]


def inside_roots(key: str, source: str, config: Config) -> Path:
    """``source`` as a real path inside a recording root. Checked before the file system is looked at,
    so the answer tells nothing about directories elsewhere."""
    path = Path(source).expanduser()
    real = Path(os.path.realpath(path)) if path.is_absolute() else None
    if real is None or not any(real == r or r in real.parents for r in recording_roots(config)):
        shown = source if len(source) <= 80 else source[:77] + "..."
        raise RequestError(
            f"{key}: source {shown!r} is not inside a recording root; recordings are read only from the "
            "directories in teach.recording_roots (and below them), the live recordings (teach.recordings) "
            "and the shipped demo recording: give an absolute path there, or add its directory to "
            "teach.recording_roots in the daemon's config and `systemctl reload dmpd` (a reload is enough)"
        )
    return real


def resolve_source(key: str, source: Any, config: Config) -> Source:
    """The recording of a request: a directory, a video pair ``LEFT.mp4,RIGHT.mp4`` or ``"live"``. A
    path outside the recording roots is refused before the file system is looked at."""
    if not isinstance(source, str) or not source or "\x00" in source:
        raise PayloadError(key, "source", 'expected "camera" or a recording directory')
    if "," in source and source != "camera":  # LEFT.mp4,RIGHT.mp4: a video pair, taught directly
        for part in source.split(","):
            inside_roots(key, part.strip(), config)
        return video_pair(key, source)
    if source == "camera":
        cam = config.camera.source
        if cam == "live":
            return "live"
        source = str(shipped_recording()) if cam == "demo" else cam
    path = Path(source).expanduser()
    real = inside_roots(key, source, config)
    if not real.is_dir():
        raise RequestError(
            f"{key}: source {source!r} is not a recording directory on the daemon's machine"
            + not_visible_hint(real)
        )
    if not (real / "frames.csv").is_file():
        raise RequestError(f"{key}: source {source!r} has no frames.csv; not a recording directory")
    return path


# -- tracking ------------------------------------------------------------------------------------------------
def tracker_for(
    config: Config,
    source: Any,
    rig: vision.StereoRig | None,
    req: TeachRequest | None = None,
    thresholds: vision.HsvThresholds | None = None,
) -> vision.BallTracker | vision.Region:
    """The tracker (or the sample region it is built from) for a source: the request's sample region
    (this teach only; ``thresholds`` from it for the demonstrations after the first), else the ball of the
    request's colour found automatically, else the configured thresholds (``camera.hsv_*``), else a
    configured sample region, else the ball found automatically in the first frames (round, saturated,
    moving itself, in both images; ``dmpd.vision.detect``). When the detection is not sure, RequestError
    listing what it saw and why each was rejected: nothing is guessed."""
    if req is not None and req.sample is not None:
        return req.sample if thresholds is None else vision.BallTracker(thresholds)
    colour = req.colour if req is not None else None
    cam = config.camera
    if colour is None:
        if cam.hsv_lower is not None and cam.hsv_upper is not None:
            lo, hi = (tuple(int(v) for v in b) for b in (cam.hsv_lower, cam.hsv_upper))
            return vision.BallTracker(vision.HsvThresholds(lo, hi))
        if cam.sample_region is not None:
            return cam.sample_region
        if isinstance(source, Path) and source.resolve() == vision.demo_recording().resolve():
            return vision.DEMO_SAMPLE_REGION
    try:
        with vision.open_source(source) as src:
            found = vision.find_ball(src, rig=rig, colour=colour)
    except vision.BallNotFoundError as e:
        raise RequestError(f"{source_text(source)}: {e}") from None
    log.info("ball found automatically at (%.0f, %.0f) px in %s", *found.start, source_text(source))
    return found.tracker()


def calibration_for(config: Config, source: Any) -> str | Path | None:
    """``camera.calibration``, else a recording's own; a video pair's: ``calibration.yaml`` beside it."""
    if config.camera.calibration is not None:
        return config.camera.calibration
    if isinstance(source, tuple):
        beside = source[0].parent / "calibration.yaml"
        if not beside.is_file():
            raise RequestError(f"{source_text(source)}: no calibration (camera.calibration, or {beside})")
        return beside
    return None


def rig_for(config: Config, source: Any) -> vision.StereoRig:
    """The calibration of a source, loaded (see :func:`calibration_for`)."""
    path = calibration_for(config, source)
    if path is None:
        with vision.open_source(source) as src:
            path = src.calibration_path
        if path is None:
            raise RequestError(f"{source_text(source)}: no calibration.yaml in the recording and none given")
    return vision.StereoRig.load(path)


def sample_thresholds(source: Any, region: vision.Region) -> vision.HsvThresholds:
    """HSV thresholds from ``region`` of the first left frame of ``source``."""
    with vision.open_source(source) as src:
        for frame in src:
            return vision.HsvThresholds.from_sample(frame.left, region)
    raise RequestError(f"{source_text(source)}: gave no frames")


def track(
    job: Job,
    name: str,
    source: Any,
    part: tuple[float, float] = (0.0, 0.85),
    req: TeachRequest | None = None,
    thresholds: vision.HsvThresholds | None = None,
    tracked: list[runs.TrackedDemonstration] | None = None,
) -> Demonstration:
    """Source -> tracker -> stereo: one Demonstration in the robot frame. ``part``: the share of the
    teach's progress this demonstration covers; ``req`` and ``thresholds`` as for :func:`tracker_for`;
    ``tracked``: gets what the tracker saw (for the teach record)."""
    lo, hi = part
    if source == "live":
        source = record_live(job, name, job.live_seconds)
        lo = lo + 0.3 * (hi - lo)
    try:
        rig = rig_for(job.config, source)
        for w in rig.warnings():
            if str(w) not in job.warnings:
                job.warnings.append(str(w))
                log.warning("%s: calibration warning %s", source_text(source), w)
                job.progress(name, "track", lo, f"warning {w}", warning=w.name)
        tracker = tracker_for(job.config, source, rig, req, thresholds)
        with vision.open_source(source) as src:
            t, x, info = vision.track_recording(
                src,
                rig,
                tracker,
                lambda f: job.progress(name, "track", lo + (hi - lo) * f, f"tracking {100 * f:.0f}%"),
            )
    except vision.VisionError as e:
        raise RequestError(f"{source_text(source)}: {e}") from None
    job.progress(name, "track", hi, f"tracked {info.summary()['points']} points of {info.frames} pairs")
    if tracked is not None:
        tracked.append(runs.TrackedDemonstration(t, x, info, source_text(source)))
    try:
        return Demonstration(t, x, source=source_text(source))
    except ValueError as e:
        raise RequestError(
            f"{source_text(source)}: the tracked path is not a usable demonstration ({e})"
        ) from None


def record_live(job: Job, name: str, seconds: float) -> Path:
    """Count down (``teach.countdown`` seconds, in events), then record ``seconds`` of the live cameras
    into ``teach.recordings``/<name>-<time> (kept, so a motion can be taught again from the same
    demonstration; the oldest beyond ``teach.keep_recordings`` are deleted after the teach)."""
    cam = job.config.camera
    devices: list[int | str] = [int(d) if d.isdigit() else d for d in (cam.left, cam.right) if d]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = job.config.recordings_path() / f"{name}-{stamp}"
    try:
        with vision.CameraSource(
            devices[:1] if cam.side_by_side else devices,
            side_by_side=cam.side_by_side,
            size=(cam.width, cam.height),
        ) as src:
            countdown(job, name, seconds)
            job.progress(name, "record", 0.0, f"recording {seconds:g} s from cameras {devices} into {out}")
            pairs = vision.write_recording(src, out, calibration=cam.calibration, seconds=seconds)
    except vision.VisionError as e:
        raise RequestError(f"live cameras: {e}") from None
    job.progress(name, "record", 0.3, f"recorded {pairs} pairs")
    return out


def countdown(job: Job, name: str, seconds: float) -> None:
    """``starts in 3 s``, 2, 1, then ``move now``: the demonstrator knows when the recording runs."""
    n = int(job.config.teach.countdown)
    for left in range(n, 0, -1):
        job.progress(name, "countdown", 0.0, f"get ready: recording starts in {left} s", countdown=left)
        if job.cancelled.wait(1.0):
            raise Cancelled
    job.progress(name, "countdown", 0.0, f"move now: recording {seconds:g} s", countdown=0)


def prune_recordings(config: Config) -> list[Path]:
    """Keep the newest ``teach.keep_recordings`` live recordings (the directories dmpd wrote: a
    frames.csv inside, named <motion>-<YYYYmmdd-HHMMSS>); delete the older ones. Returns the deleted."""
    root = config.recordings_path()
    if not root.is_dir():
        return []
    ours = [
        p
        for p in root.iterdir()
        if p.is_dir() and re.fullmatch(r".+-\d{8}-\d{6}", p.name) and (p / "frames.csv").is_file()
    ]
    ours.sort(key=lambda p: (p.stat().st_mtime, p.name))
    keep = config.teach.keep_recordings
    old = ours[: max(0, len(ours) - keep)]
    for p in old:
        shutil.rmtree(p, ignore_errors=True)
    if old:
        log.info("removed %d old recording(s) from %s (teach.keep_recordings: %d)", len(old), root, keep)
    return old


# -- the jobs ------------------------------------------------------------------------------------------------
def teach(job: Job, store: MotionStore, req: TeachRequest, sources: list[Source]) -> dict[str, Any]:
    """Track every source, align them, learn the motion and store it with its demonstrations; the summary
    a teach reports. RequestError (nothing stored) when a step fails in a way the operator can fix."""
    what = ", ".join(source_text(s) for s in sources)
    job.progress(req.name, "record", 0.0, f"teaching {req.name} from {what}")
    share = 0.85 / len(sources)
    tracked: list[runs.TrackedDemonstration] = []
    try:
        demos = [track(job, req.name, sources[0], (0.0, share), req, tracked=tracked)]
        thresholds = None
        if req.sample is not None and len(sources) > 1:  # the ball's colour from the first demonstration
            first = Path(demos[0].source) if sources[0] == "live" else sources[0]
            try:
                thresholds = sample_thresholds(first, req.sample)
            except vision.VisionError as e:
                raise RequestError(f"{source_text(first)}: {e}") from None
        for i, src in enumerate(sources[1:], start=1):
            demos.append(track(job, req.name, src, (i * share, (i + 1) * share), req, thresholds, tracked))
    finally:
        if "live" in sources:
            prune_recordings(job.config)
    samples = sum(len(d.t) for d in demos)
    job.progress(
        req.name, "learn", 0.9, f"learning {req.name} from {len(demos)} demonstration(s), {samples} samples"
    )
    t = job.config.teach
    try:
        # several demonstrations: each cleaned movement warped in time onto the first (dmpd.align),
        # learned on the first's clock; the raw demonstrations are what is stored
        movements = aligned_movements(demos)
        motion = learn.learn(
            demos,
            req.name,
            n_bases=t.n_bases,
            K=t.K,
            D=t.D,
            spacing=t.spacing,
            source=what,
            cleaned=movements,
        )
    except PartialDemonstration as e:
        raise RequestError(f"{e}; nothing stored") from None
    except ValueError as e:
        raise RequestError(f"{what}: learning failed, nothing stored ({e})") from None
    fit = motion.fit
    if not fit["tolerance_met"] and not req.accept:
        raise RequestError(f"{req.name}: {missed_tolerance(fit, demos)}")
    job.progress(req.name, "store", 0.97, f"storing {req.name}")
    store.save(motion, demos, overwrite=req.overwrite)
    record = teach_record(job, req.name, tracked, movements, motion)
    return {
        **fit_summary(motion, demos[0]),
        "samples": samples,
        "demonstrations": len(demos),
        "accepted": not fit["tolerance_met"],
        "warnings": list(job.warnings),
        "record": record,
    }


def teach_record(
    job: Job, name: str, tracked: list[runs.TrackedDemonstration], movements: list[Any], motion: Any
) -> str | None:
    """The teach's record beside the run records (``runs.record``): its path, or None. A record that
    cannot be written is a warning: the motion is stored all the same."""
    config = job.config
    if not config.runs.record:
        return None
    rollout = learn.reproduce(motion)
    try:
        path = runs.write_teach_record(
            config.runs_path(), name, tracked, movements, motion, (rollout.t, rollout.x), config.runs.keep
        )
    except (OSError, ValueError) as e:
        warning = f"the teach record was not written ({e}); the motion is stored"
        job.warnings.append(warning)
        log.warning("%s: %s", name, warning)
        return None
    return str(path)


def missed_tolerance(fit: dict[str, Any], demos: list[Demonstration]) -> str:
    """Why a fit is not stored: its figures, each demonstration's, and what to do."""
    each = fit.get("rmse_per_demo") or []
    per = ", ".join(
        f"{i + 1} ({d.source}) {1000 * e:.2f} mm" for i, (d, e) in enumerate(zip(demos, each, strict=False))
    )
    text = (
        f"the fit misses its tolerance, nothing stored: RMSE {1000 * fit['rmse']:.2f} mm (max "
        f"{1000 * fit['max_error']:.2f} mm) against {1000 * fit['tolerance']:.2f} mm with "
        f"{fit['n_bases']} bases"
    )
    if len(each) > 1:
        worst = max(range(len(each)), key=lambda i: each[i])
        text += (
            f"; per demonstration: {per}. The demonstrations differ more than one motion can follow: leave "
            f"out the farthest (demonstration {worst + 1}, {demos[worst].source}) or record it again"
        )
    else:
        text += "; set teach.n_bases to null (the count is chosen to meet the tolerance) or more bases"
    return text + ", or store it as it is with --accept (dmpctl teach --accept)"


def recognize(job: Job, store: MotionStore, key: str, source: Source) -> list[dict[str, Any]]:
    """Track one demonstration and rank the library's motions by their distance to it (nearest first)."""
    try:
        demo = track(job, "(recognize)", source)
    finally:
        if source == "live":
            prune_recordings(job.config)
    motions = []
    for name in store.names():
        try:
            motions.append(store.load(name))
        except StoreError:  # a damaged file: listed as such by `dmpctl list`, not a candidate
            continue
    if not motions:
        raise RequestError(f"{key}: the library is empty; teach a motion first")
    return [{"name": m.name, "distance": m.distance} for m in learn.recognize(demo, motions)]
