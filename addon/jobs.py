"""Running a fit away from Blender's main thread, and the personalization job itself. No bpy here:
the thread never touches Blender data (bpy is not thread-safe); the operator's modal timer reads
the job's progress and builds the rig on the main thread once the job is done.
"""
from __future__ import annotations

import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import InputError, ScanToRigError
from ..core.body.model import DEFAULT_MODEL, load_model

_MODELS: dict = {}


def cached_model(path=None):
    """`load_model(path)` (default: the shipped model), loaded once per file version: keyed by the
    resolved path, size and modification time, so an edited model file is read again."""
    path = Path(path) if path else DEFAULT_MODEL
    try:
        st = path.stat()
    except OSError:
        return load_model(path)                   # raises the InputError naming the file
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _MODELS:
        _MODELS.clear()                           # one model at a time: they are ~100 MB in memory
        _MODELS[key] = load_model(path)
    return _MODELS[key]


class Cancelled(ScanToRigError):
    """The user cancelled a running job."""


class BackgroundJob:
    """Runs fn(*args, progress=callback, **kw) in a daemon thread.

    The callback records (fraction, message) and returns True once `cancel()` was called, which
    is how the core's long loops are told to stop (they raise KeyboardInterrupt). Read `done`,
    `result`, `error`, `cancelled`, `fraction` and `message` from any thread."""

    def __init__(self, fn, *args, **kw):
        self._fn, self._args, self._kw = fn, args, kw
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scan_to_rig job", daemon=True)
        self.fraction = 0.0
        self.message = "starting"
        self.result = None
        self.error: BaseException | None = None

    def _progress(self, fraction: float, message: str) -> bool:
        self.fraction, self.message = float(fraction), str(message)
        return self._cancel.is_set()

    def _run(self):
        try:
            self.result = self._fn(*self._args, progress=self._progress, **self._kw)
        except KeyboardInterrupt:               # the core's answer to a cancel request
            self.error = Cancelled("cancelled")
        except BaseException as e:              # handed to the main thread, reported there
            self.error = e

    def start(self) -> "BackgroundJob":
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return self.done

    @property
    def done(self) -> bool:
        return self._thread.ident is not None and not self._thread.is_alive()

    @property
    def cancel_requested(self) -> bool:
        return self._cancel.is_set()

    @property
    def cancelled(self) -> bool:
        return isinstance(self.error, Cancelled) or (self._cancel.is_set() and self.done)


@dataclass
class PersonalizeInputs:
    """What the Personalize operator fits from. source: 'DEPTH' (front [+ back] depth images),
    'SCAN' (a scan file) or 'POINTS' (scan_points (N, 3) metres, e.g. a Blender mesh object's
    vertices in world coordinates, with optional scan_faces (F, 3)); camera: a preset name when
    intrinsics is empty; model: model file ('' = shipped); output_dir: where person.json and
    rest.obj go ('' = not written)."""

    source: str = "DEPTH"
    front: str = ""
    back: str = ""
    scan: str = ""
    scan_points: np.ndarray | None = None
    scan_faces: np.ndarray | None = None
    scan_label: str = ""
    intrinsics: str = ""
    camera: str = "kinect1"
    model: str = ""
    output_dir: str = ""
    pixels: tuple = (None, None)

    def check(self) -> None:
        """Cheap checks done before the fit starts, so the common mistakes are reported at once."""
        if self.source == "DEPTH":
            if not self.front:
                raise InputError(None, "no front depth image given")
            for p in (self.front, self.back, self.intrinsics):
                if p and not Path(p).is_file():
                    raise InputError(p, "file not found")
        elif self.source == "SCAN":
            if not self.scan:
                raise InputError(None, "no scan file given")
            if not Path(self.scan).is_file():
                raise InputError(self.scan, "file not found")
        elif self.source == "POINTS":
            if self.scan_points is None or len(self.scan_points) < 100:
                raise InputError(self.scan_label or None, "the scan object has fewer than 100 vertices")
        else:
            raise InputError(None, f"unknown input source {self.source!r}")
        if self.model and not Path(self.model).is_file():
            raise InputError(self.model, "model file not found")


@dataclass
class PersonalizeOutcome:
    """A finished fit. fit: core.fit.personalize.PersonFit; view: the name of the view whose pose the
    rig takes (the front image, or the scan); pose (3 + D,); points (N, 3) that view's points in
    the model frame (m); doc: the `inputs` of person.json; written: (person.json, rest.obj) or ()."""

    model: object
    model_path: Path
    fit: object
    view: str
    pose: np.ndarray
    points: np.ndarray
    inputs: dict
    written: tuple = field(default_factory=tuple)
    world_from_model: np.ndarray = field(default_factory=lambda: np.eye(4))


def run_personalize(inputs: PersonalizeInputs, progress=None) -> PersonalizeOutcome:
    """Fit a person as `python -m core personalize` does (and write person.json / rest.obj when
    inputs.output_dir is set). Safe to run in a worker thread: it does not touch bpy."""
    from ..core.io.camera import Camera, load_intrinsics
    from ..core.body.person import write_fit
    from ..core.fit.personalize import personalize_depth, personalize_scan

    inputs.check()
    model_path = Path(inputs.model) if inputs.model else DEFAULT_MODEL
    model = cached_model(model_path)
    if inputs.source == "DEPTH":
        camera = load_intrinsics(inputs.intrinsics) if inputs.intrinsics else Camera.preset(inputs.camera)
        fit = personalize_depth(model, inputs.front, inputs.back or None, camera, inputs.pixels,
                                progress=progress)
        doc = {"front": inputs.front, "back": inputs.back or None,
               "intrinsics": inputs.intrinsics or f"preset:{inputs.camera}"}
    elif inputs.source == "SCAN":
        fit = personalize_scan(model, inputs.scan, progress=progress)
        doc = {"scan": inputs.scan}
    else:
        from ..core.io.mesh import write_obj

        with tempfile.TemporaryDirectory(prefix="scan_to_rig_") as tmp:
            # the core reads scans from files (units, up axis, heading are found there)
            path = Path(tmp) / "scan.obj"
            faces = inputs.scan_faces if inputs.scan_faces is not None else np.zeros((0, 3), int)
            write_obj(path, np.asarray(inputs.scan_points, float), faces)
            fit = personalize_scan(model, path, progress=progress)
        doc = {"scan": f"blender object {inputs.scan_label}"}
    view = fit.views[0]
    world_from_model = np.eye(4)
    if inputs.source == "POINTS":
        # the fit's frame is the scan's frame in metres: back to the object's world units
        units = fit.stats.get("scan", {}).get("units_m", 1.0)
        world_from_model = np.diag([1 / units, 1 / units, 1 / units, 1.0]) @ view.cam_from_model
    written = ()
    if inputs.output_dir:
        written = write_fit(inputs.output_dir, model, model_path, fit, doc)
    return PersonalizeOutcome(model=model, model_path=model_path, fit=fit, view=view.name,
                              pose=np.asarray(fit.poses[0], float), points=np.asarray(view.points),
                              inputs=doc, written=tuple(written), world_from_model=world_from_model)


# --- tracking ------------------------------------------------------------------------------------

@dataclass
class TrackInputs:
    """What the Track Sequence operator tracks: sequence, a folder of depth PNGs (with
    intrinsics.json, optional timestamps.txt) or an .npz stack; posedb: pose database file
    ('' = the shipped one), not used when use_posedb is False; intrinsics: a file overriding the
    sequence's own ('' = the sequence's); pixel (u, v) on the person in the first frame or None;
    output_dir: where track.json and track.bvh go ('' = not written); backward: after the
    forward pass, track the recorded frames again from the last to the first, keep the better
    fit of each and smooth the motion (False: the forward pass alone, as in real time);
    backward_iterations: ICP iterations per frame of that pass (None: `TrackerSettings.revisit_iterations`)."""

    sequence: str = ""
    posedb: str = ""
    use_posedb: bool = True
    intrinsics: str = ""
    pixel: tuple | None = None
    output_dir: str = ""
    backward: bool = True
    backward_iterations: int | None = None

    def check(self) -> None:
        if not self.sequence:
            raise InputError(None, "no depth sequence given (a folder of depth PNGs or an .npz stack)")
        if not Path(self.sequence).exists():
            raise InputError(self.sequence, "depth sequence not found (expected a folder of depth PNGs "
                                            "or an .npz stack)")
        for p in (self.intrinsics, self.posedb if self.use_posedb else ""):
            if p and not Path(p).is_file():
                raise InputError(p, "file not found")
        if self.backward and self.backward_iterations is not None and self.backward_iterations < 1:
            raise InputError(None, f"the backward pass needs at least 1 iteration per frame, got {self.backward_iterations}")


@dataclass
class PreparedTrack:
    """Everything a tracking run reads before it starts (cheap, on the main thread, so that bad
    inputs are reported at once): sequence (core.io.sequence.Sequence: metadata only), posedb
    (core.track.posedb.PoseDB or None)."""

    inputs: TrackInputs
    model: object
    shape: np.ndarray
    sequence: object
    posedb: object


@dataclass
class TrackOutcome:
    """A finished (or cancelled) tracking run. frames: core.track.tracker.TrackFrame list, the frames done
    (all of them unless cancelled); camera_from_model (4, 4): the tracker's model frame in the
    sequence's camera (OpenCV, m); fps: the sequence's frame rate; points (N, 3): the first
    tracked frame's person points in the model frame (m; empty when its segmentation failed);
    skipped: frames without a person ({"index", "reason"}); written: (track.json, track.bvh) or ()."""

    frames: list
    camera_from_model: np.ndarray
    fps: float
    n_frames: int
    cancelled: bool
    points: np.ndarray
    skipped: list
    inputs: dict
    written: tuple = field(default_factory=tuple)

    @property
    def times(self) -> np.ndarray:
        return np.array([f.time for f in self.frames], dtype=np.float64)

    @property
    def poses(self) -> np.ndarray:
        return np.array([f.pose for f in self.frames], dtype=np.float64)


def prepare_track(inputs: TrackInputs, model, shape) -> PreparedTrack:
    """Read the sequence's metadata and the pose database; every problem is an InputError."""
    from ..core.io.camera import load_intrinsics
    from ..core.track.posedb import load_posedb
    from ..core.io.sequence import read_sequence

    inputs.check()
    camera = load_intrinsics(inputs.intrinsics) if inputs.intrinsics else None
    sequence = read_sequence(inputs.sequence, camera)
    if not len(sequence):
        raise InputError(inputs.sequence, "the depth sequence has no frames")
    posedb = load_posedb(inputs.posedb or None, model) if inputs.use_posedb else None
    return PreparedTrack(inputs, model, np.asarray(shape, dtype=np.float64), sequence, posedb)


def _first_points(prepared: PreparedTrack, frame, cam_from_model, pixel) -> np.ndarray:
    """The person's depth points of tracked `frame` in the tracker's model frame (N, 3)."""
    from ..core.io.camera import invert, transform
    from ..core.fit.segment import segment_person

    seq = prepared.sequence
    depth = seq.frame(frame.index)
    try:
        seg = segment_person(seq.camera.unproject(depth), depth > 0, seq.camera, pixel=pixel,
                             source=f"{seq.path} (frame {frame.index})")
    except InputError:
        return np.zeros((0, 3))            # the tracker found the person; the points are optional
    return transform(invert(cam_from_model), seg.points)


def run_track(prepared: PreparedTrack, progress=None) -> TrackOutcome:
    """Track the sequence (core.track.tracker.track_sequence) and write track.json / track.bvh when
    inputs.output_dir is set. progress(fraction, message) returning True stops the tracker after
    the frame it is on: the outcome then holds the frames done so far (cancelled=True). No frame
    tracked: an InputError, or Cancelled when the run was cancelled first. No bpy: runs in a
    worker thread."""
    from ..core.track.tracker import track_sequence
    from ..core.track.trackfile import write_track

    inputs, seq = prepared.inputs, prepared.sequence
    stopped = []

    def report(fraction, message):
        stop = bool(progress(fraction, message)) if progress is not None else False
        if stop:
            stopped.append(True)
        return stop

    frames, tracker = track_sequence(prepared.model, prepared.shape, seq, prepared.posedb, inputs.pixel,
                                     progress=report, backward=inputs.backward,
                                     **({} if inputs.backward_iterations is None
                                        else {"revisit_iterations": inputs.backward_iterations}))
    if not frames:
        if stopped:
            raise Cancelled("cancelled before the first frame was tracked")
        raise InputError(inputs.sequence, "no frame could be tracked (nobody found in any frame)")
    cam_from_model = np.asarray(tracker.cam_from_model, dtype=np.float64)
    doc = {"sequence": inputs.sequence, "posedb": (inputs.posedb or "shipped") if inputs.use_posedb else None,
           "intrinsics": inputs.intrinsics or None, "pixel": list(inputs.pixel) if inputs.pixel else None}
    written = ()
    if inputs.output_dir:
        written = tuple(write_track(inputs.output_dir, prepared.model, prepared.shape, frames, tracker, seq.fps,
                                    doc))
    points = _first_points(prepared, frames[0], cam_from_model, inputs.pixel)
    return TrackOutcome(frames=frames, camera_from_model=cam_from_model, fps=float(seq.fps), n_frames=len(seq),
                        cancelled=bool(stopped) and len(frames) < len(seq), points=points,
                        skipped=list(tracker.skipped), inputs=doc, written=written)


def read_track_json(path, model) -> TrackOutcome:
    """A track.json written by `python -m core track` (or the Track operator) as a TrackOutcome
    for `model`: the frames' poses and times, the camera frame, the skipped frames. Its bones and
    pose layout must be the model's; every problem is an InputError naming the file."""
    from ..core.track.trackfile import read_track

    track = read_track(path, model)
    path, frames, cam, fps, skipped, inputs = (track.path, track.frames, track.camera_from_model, track.fps,
                                               track.skipped, track.inputs)
    bvh = path.with_suffix(".bvh")
    return TrackOutcome(frames=frames, camera_from_model=cam, fps=fps, n_frames=len(frames) + len(skipped),
                        cancelled=False, points=np.zeros((0, 3)), skipped=skipped,
                        inputs={**inputs, "track_json": str(path)},
                        written=(path, bvh) if bvh.exists() else (path,))
