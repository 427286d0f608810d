"""Tracking a recorded depth sequence (`track_sequence`): the forward pass of the per-frame
tracker (`core.track.frame_tracker.Tracker`), then a backward pass from the last frame to the first
(`Tracker.revisit`), then a temporal smoothing of the poses (`smooth_frames`).

The names the callers use live here: `Tracker`, `TrackerSettings`, `TrackWarning`, `SMOOTH_SIGMA`,
`local_schedule`, `hypothesis_poses` and the ICP schedules."""
from __future__ import annotations

import time
import warnings

import numpy as np

from ..body.model import BodyModel
from ..errors import InputError
from ..io.camera import transform
from . import kernels_numba
from .frame_tracker import FrameData, Tracker
from .posedb import PoseDB
from .search import LIMBS, hypothesis_poses
from .settings import INIT_SCHEDULE, RESET_SCHEDULE, TRACK_SCHEDULE, TrackerSettings, local_schedule
from .trackfile import TrackFrame

__all__ = ["FrameData", "FrameProgress", "INIT_SCHEDULE", "LIMBS", "RESET_SCHEDULE", "SMOOTH_SIGMA", "TRACK_SCHEDULE",
           "TrackWarning", "Tracker", "TrackerSettings", "hypothesis_poses", "local_schedule", "smooth_frames", "track_sequence"]

# The temporal smoothing after the backward pass: a Gaussian of 0.7 frames (weights 0.57 on the
# frame, 0.21 on each neighbour); docs/experiments.md ("Tracker") has the measurements
SMOOTH_SIGMA = 0.7


class TrackWarning(UserWarning):
    """A frame of a sequence was skipped (unreadable, empty, or nobody found in it)."""


def track_sequence(model: BodyModel, shape, sequence, posedb: PoseDB | None = None, pixel=None,
                   progress=None, far: float = 6.0, backward: bool = True, smooth: float = SMOOTH_SIGMA,
                   checkpoint=None, **options) -> tuple[list[TrackFrame], Tracker]:
    """Track every frame of a `core.io.sequence.Sequence`. The person is chosen in the first frame
    (the image centre, or `pixel`) and then followed inside the previous frame's person box
    (`core.fit.segment.follow_person`, the floor of the first frame reused: the camera is static);
    when that fails, the frame is segmented from scratch at the previous person's centre pixel.
    Frames that cannot be read, have no readings, or where nobody can be found are skipped:
    listed in `tracker.skipped` and reported as a `TrackWarning`; the run goes on.

    backward: the sequence is recorded, so after the forward pass every frame is visited again
    from the last to the first (`Tracker.revisit`): the local fit from the later frame's pose
    and, refined further, the forward pass's own, the better kept where it explains the depth
    better than the forward pass's pose ("backward" / "refined" in the frame's hypothesis).
    The start, which the forward pass reaches from a pose found from scratch, and stretches the
    forward pass reached late are then tracked from the frames after them. Not for the
    database-only baseline (its frames are independent by design). `tracker.backward_seconds`
    is its time, `tracker.revised` the frames it changed.

    smooth: after the backward pass, the poses are smoothed over time (`smooth_frames`, a
    Gaussian of this many frames; 0: not). Like the backward pass it needs the later frames, so
    it is not done without it (nor when the run is stopped). `tracker.smoothed` is the sigma
    applied (0.0: none).

    progress(fraction, message) may return True to stop: the frames done so far are returned
    (a stop in the backward pass keeps the forward poses of the frames it had not reached).
    message is a `FrameProgress` (a str that also carries the pass and its frames done / total).

    checkpoint: a `core.track.checkpoint.Checkpoint` (None: none): every few frames of either
    pass the run's state is written to its file, and a run started with the checkpoint of the
    same run goes on from it, to the same frames as a run never stopped.
    options: `TrackerSettings` fields (e.g. n_vertices, n_points, candidates, backend)."""
    if options.get("backend", "auto") != "numpy":
        # the first run after an install compiles the kernels, later ones load them from numba's
        # cache; should that fail, "auto" falls back on the numpy kernels (a warning says so)
        kernels_numba.warm_up()
    tracker = Tracker(model, np.asarray(shape, float), sequence.camera, posedb, **options)
    backward = backward and not tracker.settings.database_only
    share = 0.75 if backward else 1.0          # of the progress bar, the forward pass's
    people = _People(sequence, far, pixel, tracker.settings.reject_mixed, tracker.settings.follow_join_depth,
                     tracker.settings.follow_attach_px)
    resume = checkpoint.start(tracker, people) if checkpoint is not None else None
    if resume is None or resume.phase == "forward":
        frames, stopped = _forward_pass(tracker, sequence, people, progress, share, checkpoint, resume)
    else:
        frames, stopped = resume.frames, False
    if backward and not stopped and len(frames) >= 2:
        frames = _backward_pass(tracker, sequence, people, frames, progress, share, smooth, checkpoint,
                                resume if resume is not None and resume.phase == "backward" else None)
    return frames, tracker


class FrameProgress(str):
    """A progress message (a str, shown as it is) that also says where a pass is: stage
    ("forward" or "backward"), done and total frames of that pass, so that a front end can show
    frames per second and the time left per pass (the command line's tqdm bar)."""

    def __new__(cls, text: str, stage: str, done: int, total: int):
        self = super().__new__(cls, text)
        self.stage, self.done, self.total = stage, int(done), int(total)
        return self

    def __getnewargs__(self):                  # pickles (a message sent to another process)
        return str(self), self.stage, self.done, self.total


# Mixed pixels (`core.fit.segment.mixed_pixels`) within 2 px of the first person found, per
# pixel of that person, above which a sequence's flying pixels are dropped when `reject_mixed` is
# None: between a time-of-flight sensor's share and structured light's, which lies far below it
# (docs/experiments.md, "Held-out tracking (session 14)")
MIXED_SHARE = 0.05


class _People:
    """The person in each frame of `sequence`: followed from the previous segmentation, else
    segmented from scratch (at the previous person's centre pixel, then anywhere)."""

    def __init__(self, sequence, far: float, pixel, reject_mixed: bool | None = False, join_depth: bool = False,
                 attach_px: int = 0):
        self.sequence, self.far, self.pixel = sequence, far, pixel
        # drop flying pixels (`core.fit.segment.mixed_pixels`); None: decided on the first person
        # found (`MIXED_SHARE`)
        self.reject_mixed = reject_mixed
        self.join_depth = join_depth           # follow depth-joined regions only
        self.attach_px = attach_px             # keep pieces this near the person (follow_person)
        self.seg = None                        # the last segmentation (None: start afresh)

    def find(self, i: int, depth: np.ndarray):
        """The person in frame i (InputError when nobody is found); remembered for the next."""
        from scipy.ndimage import binary_dilation

        from ..fit.segment import follow_person, mixed_pixels, segment_person

        cam = self.sequence.camera
        # after the first frame the person is followed cheaply inside its previous box (the
        # camera is static); from scratch only when that fails
        seg = follow_person(depth, cam, self.seg, normals=False, reject_mixed=self.reject_mixed,
                            join_depth=self.join_depth, attach_px=self.attach_px) \
            if self.seg is not None else None
        if seg is None:
            if self.reject_mixed:
                depth = np.where(mixed_pixels(depth), 0.0, depth)
            points, valid, source = cam.unproject(depth), depth > 0, f"{self.sequence.path} (frame {i})"
            try:
                seg = segment_person(points, valid, cam, pixel=self.pixel, far=self.far, source=source)
            except InputError as first_error:
                # The followed pixel can land beside the person (or on a piece the segmentation
                # split off): look for the person again as in a first frame; a frame without one
                # is skipped, the tracker keeps its last pose and says so
                try:
                    seg = segment_person(points, valid, cam, pixel=None, far=self.far, source=source)
                except InputError as error:
                    self.seg = None
                    raise error if self.pixel is not None else first_error
            if self.reject_mixed is None and seg.mask is not None:
                # the sensor decides: a time-of-flight camera's flying pixels round a person far
                # outnumber structured light's silhouette noise (`MIXED_SHARE` lies between them;
                # counted round the person: the segmentation leaves most of them out already)
                ring = binary_dilation(seg.mask, iterations=2)
                self.reject_mixed = bool(mixed_pixels(depth)[ring].sum() > MIXED_SHARE * seg.mask.sum())
                if self.reject_mixed:
                    return self.find(i, depth)
        seg.depth = depth                      # the whole frame: the free-space term's view past the person
        self.seg = seg
        # the person's median pixel: where the next frame looks for it when following fails
        self.pixel = int(np.median(seg.pixels[:, 0])), int(np.median(seg.pixels[:, 1]))
        return seg


def _forward_pass(tracker: Tracker, sequence, people: _People, progress, share: float, checkpoint=None,
                  resume=None):
    """Every frame in order (`Tracker.step`), from the checkpoint's frame when resumed: (the
    frames tracked, whether `progress` asked to stop)."""
    frames: list[TrackFrame] = [] if resume is None else resume.frames
    start = 0 if resume is None else resume.at
    t0 = time.perf_counter()
    n = len(sequence)

    def skip(i, reason):
        # the run goes on: a frame that cannot be used is listed (track.json "skipped_frames")
        # and reported as a warning, the tracker keeps its last pose
        tracker.state.skipped.append({"index": i, "reason": reason})
        warnings.warn(f"frame {i} skipped: {reason}", TrackWarning, stacklevel=4)

    for i in range(start, n):
        if checkpoint is not None:
            checkpoint.forward(tracker, people, i, frames)
        try:
            depth = sequence.frame(i)
        except InputError as e:                       # unreadable, vanished, wrong size
            skip(i, str(e))
            people.seg = None
            continue
        if not (depth > 0).any():
            skip(i, "the frame has no depth readings")
            continue                                  # a frame without readings: nothing to fit
        try:
            seg = people.find(i, depth)
        except InputError as error:
            skip(i, str(error))
            continue
        frames.append(tracker.step(i, float(sequence.timestamps[i]), seg))
        fps = (i + 1 - start) / (time.perf_counter() - t0)
        if progress is not None and progress(share * (i + 1) / n, FrameProgress(
                f"frame {i + 1}/{n}, {fps:.1f} frames/s", "forward", i + 1, n)):
            return frames, True
    return frames, False


def _backward_pass(tracker: Tracker, sequence, people: _People, frames: list[TrackFrame], progress, share: float,
                   smooth: float, checkpoint=None, resume=None) -> list[TrackFrame]:
    """Each frame from the later one (its segmentation followed backwards; the frames are read
    again from the sequence, none is kept), then the smoothing unless stopped; a frame that
    cannot be read or segmented again keeps its forward pose. resume: a checkpoint's place in
    this pass (its frames, position and poses)."""
    st = tracker.state
    t1 = time.perf_counter()
    st.backward_iterations = len(tracker.revisit_schedule)
    later, before = frames[-1].pose, None
    first, earlier = len(frames) - 2, 0.0              # earlier: seconds of this pass before a resume
    if resume is not None:
        frames, first, later, before, earlier = resume.frames, resume.at, resume.later, resume.before, \
            resume.backward_seconds
    stopped = False
    for k in range(first, -1, -1):
        if checkpoint is not None:
            checkpoint.backward(tracker, people, k, frames, later, before, earlier + time.perf_counter() - t1)
        f = frames[k]
        try:
            seg = people.find(f.index, sequence.frame(f.index))
        except InputError:
            people.seg, later, before = None, f.pose, None
            continue
        better = tracker.revisit(f, seg, later, before)
        if better is not None:
            frames[k] = better
            st.revised += 1
            before, later = later, better.pose
        else:                                  # the forward pose stays, the motion restarts from it
            later, before = f.pose, None
        done = len(frames) - 1 - k
        if progress is not None and progress(share + (1 - share) * done / (len(frames) - 1), FrameProgress(
                f"backward pass: frame {done}/{len(frames) - 1}", "backward", done, len(frames) - 1)):
            stopped = True
            break
    if smooth > 0 and not stopped:
        frames = smooth_frames(tracker, frames, smooth)
        st.smoothed = float(smooth)
    st.backward_seconds = earlier + time.perf_counter() - t1
    return frames


def smooth_frames(tracker: "Tracker", frames: list[TrackFrame], sigma: float) -> list[TrackFrame]:
    """The frames with their poses smoothed over time by a Gaussian of `sigma` frames (and the
    joints posed again from them), within each run of consecutive frames: a skipped frame, or a
    time step over 1.5 times the median one (frames dropped by the camera), splits a run. The
    root's angles, whose range spans more than a turn, are unwrapped first (a heading of 179
    and one of -181 degrees are the same) and brought back within their limits after; the
    others stay within theirs (a weighted mean of poses inside them). Scores and hypotheses stay
    those of the fit."""
    from scipy.ndimage import gaussian_filter1d

    k = tracker.kernel
    lower, upper = k.lower, k.upper
    turn = np.flatnonzero(upper - lower >= 2 * np.pi - 1e-9)          # angles that wrap (root)
    idx = np.array([f.index for f in frames])
    dt = np.diff([f.time for f in frames])
    gap = dt > 1.5 * np.median(dt) if len(dt) else np.zeros(0, bool)
    cuts = np.flatnonzero((np.diff(idx) != 1) | gap) + 1
    out = list(frames)
    for run in np.split(np.arange(len(frames)), cuts):
        if len(run) < 2:
            continue
        P = np.array([frames[i].pose for i in run], dtype=np.float64)
        P[:, 3 + turn] = np.unwrap(P[:, 3 + turn], axis=0)
        Q = gaussian_filter1d(P, sigma, axis=0, mode="nearest")
        ang = Q[:, 3:]
        ang[:, turn] = np.where(ang[:, turn] > upper[turn], ang[:, turn] - 2 * np.pi, ang[:, turn])
        ang[:, turn] = np.where(ang[:, turn] < lower[turn], ang[:, turn] + 2 * np.pi, ang[:, turn])
        Q[:, 3:] = np.clip(ang, lower, upper)
        for i, q in zip(run, Q):
            f = frames[i]
            out[i] = TrackFrame(f.index, f.time, q, transform(tracker.cam_from_model, k.joints(q)), f.score,
                                f.hypothesis, f.seconds)
    return out


