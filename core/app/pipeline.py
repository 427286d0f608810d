"""The two jobs every front end runs: personalize a person, track them through a depth sequence.

One recipe per job, called by the command line (core/app/cli.py), batch runs (core/app/batch.py),
the main job (core/app/mainjob.py) and the Blender add-on (addon/jobs.py):

    PersonalizeRequest -> personalize_job(request, progress, cancel) -> PersonalizeResult
    TrackRequest       -> track_job(request, progress, cancel)       -> TrackResult

A request holds every option a user can set (the CLI's options are its fields: tests/test_pipeline.py
checks that they agree). A job validates its request, loads the model (and pose database) through
one cache, runs, writes its files atomically into `request.out` (nothing half-written; a job that
fails leaves no empty output folder it created) and returns its result: the paths and the headline
numbers.

The person: `core.body.person.Person` is the one in-memory type of a personalized person, and
person.json (with rest.obj) the file it is written to; `PersonalizeResult.person` is that Person,
and a TrackRequest takes a person.json (or, from the add-on, a rig's shape coefficients).
`core.fit.personalize.PersonFit` is only the solver's raw output, turned into a Person here.

Progress and cancellation: `progress(fraction, message)` is called as the work goes on (a tqdm bar,
a log line, the add-on's status text); it, or `cancel()`, returning True asks the job to stop. A
stopped job raises `Cancelled` and writes nothing, except a tracking job run with
keep_partial=True (the add-on's Esc), which returns (and writes) the frames tracked so far.
A KeyboardInterrupt that no stop request caused (Ctrl-C) passes through unchanged.
"""
from __future__ import annotations

import contextlib
import tempfile
import threading
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..errors import InputError, ScanToRigError
from ..io.files import check_writable_folder


class Cancelled(ScanToRigError):
    """A job stopped because its progress callback (or `cancel`) asked it to."""


# --- one cache for the model and the pose database -------------------------------------------

_CACHE: dict = {}                 # what -> (key, object): one model and one pose database at a time
_CACHE_LOCK = threading.Lock()    # the add-on's worker thread, Dask's threads


def _file_key(path: Path, what: str) -> tuple:
    try:
        st = path.stat()
    except OSError as e:
        raise InputError(path, f"{what} not readable ({e.strerror or e})") from e
    return str(path.resolve()), st.st_mtime_ns, st.st_size


def load_model_cached(path=None):
    """`core.body.model.load_model(path)` (None: the shipped model), loaded once per file version:
    keyed by the resolved path, modification time and size, so an edited file is read again. One
    model is kept at a time (they are ~100 MB in memory). A missing file raises load_model's
    InputError."""
    from ..body.model import DEFAULT_MODEL, load_model

    path = Path(path) if path else DEFAULT_MODEL
    if not path.exists():
        return load_model(path)                    # raises the InputError naming the file
    key = _file_key(path, "model file")
    with _CACHE_LOCK:
        hit = _CACHE.get("model")
        if hit is None or hit[0] != key:
            _CACHE.pop("posedb", None)             # it was checked against the old model
            _CACHE["model"] = (key, load_model(path))
        return _CACHE["model"][1]


def load_posedb_cached(path, model):
    """`core.track.posedb.load_posedb(path, model)` (None: the shipped database), loaded once per
    file version and model."""
    from ..track.posedb import DEFAULT_POSEDB, load_posedb

    path = Path(path) if path else DEFAULT_POSEDB
    if not path.exists():
        return load_posedb(path, model)            # raises the InputError naming the file
    key = (*_file_key(path, "pose database"), id(model))
    with _CACHE_LOCK:
        hit = _CACHE.get("posedb")
        if hit is None or hit[0] != key:
            _CACHE["posedb"] = (key, load_posedb(path, model))
        return _CACHE["posedb"][1]


def clear_cache() -> None:
    """Forget the cached model and pose database (e.g. before handing work to other processes)."""
    with _CACHE_LOCK:
        _CACHE.clear()


# --- shared plumbing ------------------------------------------------------------------------

class _Stop:
    """progress(fraction, message) -> bool for the core: calls the caller's progress, asks
    `cancel`, and remembers whether a stop was asked for."""

    def __init__(self, progress=None, cancel=None):
        self.progress, self.cancel, self.requested = progress, cancel, False

    def __call__(self, fraction: float, message: str) -> bool:
        stop = bool(self.progress(fraction, message)) if self.progress is not None else False
        if self.cancel is not None and self.cancel():
            stop = True
        self.requested = self.requested or stop
        return stop

    def check(self, message: str) -> None:
        """Raise Cancelled(message) when a stop was asked for (also via `cancel` now)."""
        if self.requested or (self.cancel is not None and self.cancel()):
            self.requested = True
            raise Cancelled(message)


@contextlib.contextmanager
def _output_folder(out):
    """Check that `out` can be written (creating it) before the work; if the work fails, remove
    the folders this created that are still empty. Yields the folder (None: nothing written)."""
    if out is None:
        yield None
        return
    out = Path(out)
    created = [p for p in (out, *out.parents) if not p.exists()]
    check_writable_folder(out)
    try:
        yield out
    except BaseException:
        for p in created:                          # deepest first
            with contextlib.suppress(OSError):
                p.rmdir()                          # only if still empty
        raise


def _path(p) -> Path | None:
    return Path(p) if p not in (None, "") else None


def _exists(p, what: str) -> None:
    if p not in (None, "") and not Path(p).exists():
        raise InputError(p, f"{what} not found")


# --- personalize ----------------------------------------------------------------------------

@dataclass
class PersonalizeRequest:
    """What to personalize from and where to write it (paths may be str or Path; '' counts as
    not given).

    front / back: depth images (16-bit PNG in mm, .npy, .npz) or point clouds (.ply, .pcd, .xyz:
    see core.io.views); or scan: a mesh or point cloud file of a whole body; or scan_points (N, 3)
    with optional scan_faces (F, 3): a scan given as arrays in its own units (the add-on's mesh
    object), recorded in person.json as `scan_label`. intrinsics: JSON
    of the depth camera, else the `camera` preset (core.io.camera.PRESETS), used for depth images
    and unorganized clouds alike; with neither, depth images use kinect1 and an unorganized cloud a
    camera chosen from it (core.io.views.view_cameras); front_pixel /
    back_pixel: (u, v) on the person when several are in view; front_point / back_point: (x, y, z)
    (camera frame, m) instead; model: body model file (None: the shipped one); out: folder for
    person.json, rest.obj and measurements.json / .csv (None: not written)."""

    front: str | Path | None = None
    back: str | Path | None = None
    scan: str | Path | None = None
    intrinsics: str | Path | None = None
    camera: str | None = None
    front_pixel: tuple | None = None
    back_pixel: tuple | None = None
    front_point: tuple | None = None
    back_point: tuple | None = None
    model: str | Path | None = None
    out: str | Path | None = None
    scan_points: np.ndarray | None = field(default=None, repr=False)
    scan_faces: np.ndarray | None = field(default=None, repr=False)
    scan_label: str = ""

    @property
    def source(self) -> str:
        """'points', 'scan' or 'depth': what the fit reads."""
        if self.scan_points is not None:
            return "points"
        return "scan" if self.scan else "depth"

    def check(self) -> None:
        """Cheap checks before the fit, so that common mistakes are reported at once."""
        if self.source == "points":
            if len(self.scan_points) < 100:
                raise InputError(self.scan_label or None, "the scan object has fewer than 100 vertices")
        elif self.source == "scan":
            _exists(self.scan, "file")
        elif not self.front:
            raise InputError(None, "give a front depth image (and a back one), or a scan file")
        else:
            _exists(self.front, "depth file")
            _exists(self.back, "depth file")
            _exists(self.intrinsics, "intrinsics file")


@dataclass
class PersonalizeResult:
    """A finished personalization. person: the Person (shape, views, fit statistics, inputs);
    person_json / rest_obj / measurements_json / measurements_csv: the files written (None when
    request.out was None); height_m;
    residual_median_mm; seconds (the fit's); truncated: the views whose person the image border
    cuts; view / pose (3 + D,) / points (N, 3, model frame, m): the first view, its pose and its
    points; model / model_path: the body model used."""

    person: object
    model: object
    model_path: Path
    person_json: Path | None
    rest_obj: Path | None
    height_m: float
    residual_median_mm: float
    seconds: float
    truncated: list
    view: str
    pose: np.ndarray
    points: np.ndarray
    measurements_json: Path | None = None
    measurements_csv: Path | None = None

    @property
    def stats(self) -> dict:
        return self.person.stats

    @property
    def inputs(self) -> dict:
        return self.person.inputs

    @property
    def written(self) -> tuple:
        return (self.person_json, self.rest_obj, self.measurements_json, self.measurements_csv) \
            if self.person_json is not None else ()


def personalize_job(request: PersonalizeRequest, progress=None, cancel=None) -> PersonalizeResult:
    """Fit the person of `request` and write person.json / rest.obj and measurements.json / .csv
    (core.fit.measure_files) into request.out."""
    from ..body.model import DEFAULT_MODEL
    from ..body.person import fit_document, person_from_document, write_document
    from ..fit import personalize as fitting
    from ..io.views import camera_record, view_cameras

    model_path = _path(request.model) or DEFAULT_MODEL
    model = load_model_cached(model_path)
    request.check()
    stop = _Stop(progress, cancel)
    with _output_folder(request.out) as out:
        try:
            if request.source == "depth":
                cams = view_cameras(request.intrinsics, request.camera)
                pixels = tuple(tuple(p) if p is not None else None for p in (request.front_pixel, request.back_pixel))
                points = tuple(tuple(p) if p is not None else None for p in (request.front_point, request.back_point))
                fit = fitting.personalize_depth(model, request.front, _path(request.back), cams.depth, pixels,
                                                progress=stop, points=points, cloud_camera=cams.cloud)
                # the camera each view was read with (a cloud's may have been chosen from it)
                used = {v.name: camera_record(v.camera, cams.source(v.camera)) for v in fit.views}
                depth_cams = [c["source"] for c in used.values() if c["source"] != "cloud"]
                inputs = {"front": str(request.front), "back": str(request.back) if request.back else None,
                          "intrinsics": cams.given or (depth_cams[0] if depth_cams else None), "cameras": used}
            elif request.source == "scan":
                fit = fitting.personalize_scan(model, request.scan, progress=stop)
                inputs = {"scan": str(request.scan)}
            else:
                from ..io.mesh import write_obj

                with tempfile.TemporaryDirectory(prefix="scan_to_rig_") as tmp:
                    # the scan reader finds units, up axis and heading; it reads files
                    path = Path(tmp) / "scan.obj"
                    faces = request.scan_faces if request.scan_faces is not None else np.zeros((0, 3), int)
                    write_obj(path, np.asarray(request.scan_points, float), faces)
                    fit = fitting.personalize_scan(model, path, progress=stop)
                inputs = {"scan": request.scan_label or "points"}
        except KeyboardInterrupt as e:             # the core's answer to a stop request
            if stop.requested:
                raise Cancelled("stopped while fitting") from e
            raise
        stop.check("stopped before writing the outputs")
        truncated = [name for name, seg in fit.stats.get("segmentation", {}).items()
                     if isinstance(seg, dict) and seg.get("truncated")]
        doc = fit_document(model, model_path, fit, inputs)
        person_json = rest_obj = measurements_json = measurements_csv = None
        if out is not None:
            measurements_json, measurements_csv = _write_measurements(out, model, fit.shape)
            try:
                person_json, rest_obj = write_document(out, model, doc)
            except BaseException:
                # person.json is written last and marks a complete output: none, no measurements
                for p in (measurements_json, measurements_csv):
                    with contextlib.suppress(OSError):
                        p.unlink()
                raise
    person = person_from_document(doc)
    view = fit.views[0]
    return PersonalizeResult(person=person, model=model, model_path=model_path, person_json=person_json,
                             rest_obj=rest_obj, height_m=round(model.height(fit.shape), 4),
                             residual_median_mm=fit.stats["residual_median_mm"], seconds=fit.stats["seconds"],
                             truncated=truncated, view=view.name, pose=np.asarray(fit.poses[0], float),
                             points=np.asarray(view.points), measurements_json=measurements_json,
                             measurements_csv=measurements_csv)


def _write_measurements(out: Path, model, shape) -> tuple[Path, Path]:
    """out/measurements.json and .csv (core.fit.measure_files) of the fitted rest body."""
    from ..fit.measure import measure_body
    from ..fit.measure_files import write_measurements

    return write_measurements(out, measure_body(model, model.rest_vertices(shape)))


# --- track ------------------------------------------------------------------------------------

@dataclass
class TrackRequest:
    """What to track and where to write it (paths may be str or Path; '' counts as not given).

    sequence: any depth sequence `core.io.sequence.read_sequence` reads (a folder of 16-bit depth
    PNGs, an .npz stack, a TUM folder, an .mkv or .bag recording, a ROS 2 bag folder); person: the person.json to track (or shape (R,): the coefficients themselves, as
    the add-on's rig holds them); intrinsics: a JSON overriding the sequence's own; camera: a
    preset (core.io.camera.PRESETS) for a sequence without intrinsics of its own
    (`core.io.sequence.has_own_intrinsics`; None: it must have them); pixel (u, v) on the person in the first frame; posedb: pose database file (None:
    the shipped one), not read when use_posedb is False; backward: the backward pass over the
    recorded frames after the forward pass (False: the forward pass alone, as in real time);
    backward_iterations: ICP iterations per frame of that pass (None: the tracker's default);
    smooth: sigma in frames of the temporal smoothing after it (None: the tracker's default; 0:
    none); model: body model file (None: the shipped one); out: folder for track.json and
    track.bvh (None: not written); settings: tracker settings of
    `core.track.settings.TrackerSettings`, {name: value} or ((name, value), ...) (e.g.
    {"parts": True, "arm_backward": 0})."""

    sequence: str | Path | None = None
    person: str | Path | None = None
    intrinsics: str | Path | None = None
    camera: str | None = None
    pixel: tuple | None = None
    posedb: str | Path | None = None
    use_posedb: bool = True
    backward: bool = True
    backward_iterations: int | None = None
    smooth: float | None = None
    model: str | Path | None = None
    out: str | Path | None = None
    shape: np.ndarray | None = field(default=None, repr=False)
    settings: dict | tuple | None = None

    def check(self) -> None:
        """Cheap checks before anything is read."""
        if self.settings:
            from dataclasses import replace

            from ..track.settings import TrackerSettings

            settings = dict(self.settings)
            unknown = sorted(set(settings) - set(TrackerSettings.names()))
            if unknown:
                raise ScanToRigError(f"no tracker setting {', '.join(map(repr, unknown))} "
                                     f"(the settings are the fields of core/track/settings.py TrackerSettings)")
            try:
                replace(TrackerSettings(), **settings)
            except (TypeError, ValueError) as e:
                raise ScanToRigError(f"tracker settings {settings}: {e}") from e
        if not self.sequence:
            raise InputError(None, "no depth sequence given (a folder of depth PNGs, an .npz stack or a recording)")
        if self.person in (None, "") and self.shape is None:
            raise InputError(None, "no person given (a person.json)")
        if self.backward_iterations is not None and self.backward_iterations < 1:
            raise InputError(None, f"the backward pass needs at least 1 iteration per frame, "
                                   f"got {self.backward_iterations}")
        if self.smooth is not None and not (np.isfinite(self.smooth) and self.smooth >= 0):
            raise InputError(None, f"the smoothing must be a finite number >= 0 frames, got {self.smooth}")


# Flags of the command line that switch a request's field off (`--no-posedb` -> use_posedb=False).
NEGATED_FLAGS = {"no_posedb": "use_posedb", "no_backward": "backward"}


@dataclass
class PreparedTrack:
    """Everything a tracking run reads before it starts (cheap: the sequence's metadata, no
    frame decoded), so that bad inputs are reported at once: model, shape (R,), sequence
    (core.synth.sequence.Sequence), posedb (core.track.posedb.PoseDB or None); intrinsics: where
    the camera came from when not from the sequence itself (a file, "preset:NAME"; None)."""

    request: TrackRequest
    model: object
    shape: np.ndarray
    sequence: object
    posedb: object
    intrinsics: str | None = None


@dataclass
class TrackResult:
    """A finished (or, with keep_partial, stopped) tracking run. frames: core.track.trackfile.TrackFrame
    list; camera_from_model (4, 4): the tracker's model frame in the sequence's camera (OpenCV,
    m); fps: the sequence's frame rate; n_frames: the sequence's frame count; skipped: frames
    without a person ({"index", "reason"}); cancelled: stopped before the end; inputs: what
    track.json records; track_json / track_bvh: the files written (None: not written);
    frames_per_second: the forward pass's speed; frames_revised / backward_seconds: the backward
    pass's; sequence: the Sequence read (None for a track read from its file); points (N, 3): the
    person's points of the first tracked frame, model frame (filled by the add-on)."""

    frames: list
    camera_from_model: np.ndarray
    fps: float
    n_frames: int
    skipped: list
    cancelled: bool
    inputs: dict
    track_json: Path | None = None
    track_bvh: Path | None = None
    frames_per_second: float | None = None
    frames_revised: int = 0
    backward_seconds: float = 0.0
    sequence: object = field(default=None, repr=False)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    @property
    def written(self) -> tuple:
        return tuple(p for p in (self.track_json, self.track_bvh) if p is not None)

    @property
    def times(self) -> np.ndarray:
        return np.array([f.time for f in self.frames], dtype=np.float64)

    @property
    def poses(self) -> np.ndarray:
        return np.array([f.pose for f in self.frames], dtype=np.float64)


def _frames_per_second(frames) -> float | None:
    secs = sum(f.seconds for f in frames)
    return round(len(frames) / secs, 2) if secs > 0 else None


def prepare_track(request: TrackRequest, model=None) -> PreparedTrack:
    """Load the model (cached), the person's shape, the sequence's metadata and the pose database;
    every problem is an InputError naming the file."""
    from ..body.model import DEFAULT_MODEL
    from ..body.person import load_person
    from ..io.camera import Camera, load_intrinsics
    from ..io.sequence import has_own_intrinsics, read_sequence

    request.check()
    model_path = _path(request.model) or DEFAULT_MODEL
    if model is None:
        model = load_model_cached(model_path)
    if request.shape is not None:
        shape = np.asarray(request.shape, dtype=np.float64)
    else:
        shape = load_person(request.person, model, model_path).shape
    camera = where = None
    if request.intrinsics:
        camera, where = load_intrinsics(request.intrinsics), str(request.intrinsics)
    elif request.camera and not has_own_intrinsics(request.sequence):
        camera, where = Camera.preset(request.camera), f"preset:{request.camera}"
    sequence = read_sequence(request.sequence, camera)
    if not len(sequence):
        raise InputError(request.sequence, "the depth sequence has no frames")
    posedb = load_posedb_cached(_path(request.posedb), model) if request.use_posedb else None
    return PreparedTrack(request, model, shape, sequence, posedb, where)


def track_job(request: TrackRequest | PreparedTrack, progress=None, cancel=None,
              keep_partial: bool = False, checkpoint_every: int | None = None) -> TrackResult:
    """Track the sequence of `request` (core.track.tracker.track_sequence) and write track.json /
    track.bvh into request.out. A stop request ends the tracker after the frame it is on: with
    keep_partial the frames done so far are the result (cancelled=True; written as well),
    otherwise Cancelled is raised and nothing is written. No frame tracked: InputError (Cancelled
    when stopped first).

    Checkpoints (with request.out): every checkpoint_every frames (None: core.track.checkpoint.EVERY;
    0: none) the run's state goes to out/track-checkpoint.npz; a run of the same request on the
    same input finding it goes on from it (same result as an unbroken run), one of another run
    ignores it with a warning. A run that writes its complete track removes the checkpoint; a
    stopped or killed one leaves it for the next."""
    from ..track.checkpoint import CHECKPOINT_NAME, EVERY, Checkpoint
    from ..track.tracker import track_sequence
    from ..track.trackfile import write_track

    prepared = request if isinstance(request, PreparedTrack) else prepare_track(request)
    req, seq = prepared.request, prepared.sequence
    stop = _Stop(progress, cancel)
    options = dict(req.settings or ())
    if req.backward_iterations is not None:
        options["revisit_iterations"] = req.backward_iterations
    if req.smooth is not None:
        options["smooth"] = req.smooth
    every = EVERY if checkpoint_every is None else int(checkpoint_every)
    with _output_folder(req.out) as out:
        checkpoint = Checkpoint(out / CHECKPOINT_NAME, _track_identity(prepared), every) \
            if out is not None and every > 0 else None
        frames, tracker = track_sequence(prepared.model, prepared.shape, seq, prepared.posedb,
                                         tuple(req.pixel) if req.pixel else None, stop,
                                         backward=req.backward, checkpoint=checkpoint, **options)
        stop.requested = stop.requested or bool(cancel is not None and cancel())
        if stop.requested and not keep_partial:
            raise Cancelled(f"stopped after {len(frames)} of {len(seq)} frames")
        if not frames:
            if stop.requested:
                raise Cancelled("cancelled before the first frame was tracked")
            if checkpoint is not None:
                checkpoint.remove()                # nobody in any frame: nothing worth resuming
            raise InputError(req.sequence, "no frame could be tracked")
        inputs = {"sequence": str(req.sequence), "person": str(req.person) if req.person else None,
                  "posedb": (str(req.posedb) if req.posedb else "shipped") if req.use_posedb else None,
                  "intrinsics": prepared.intrinsics,
                  "pixel": [int(x) for x in req.pixel] if req.pixel else None}
        if req.settings:
            inputs["settings"] = {k: v if isinstance(v, (bool, int, float, str, type(None))) else repr(v)
                                  for k, v in sorted(dict(req.settings).items())}
        track_json = track_bvh = None
        if out is not None:
            track_json, track_bvh = write_track(out, prepared.model, prepared.shape, frames, tracker, seq.fps,
                                                inputs)
            if checkpoint is not None and not stop.requested:
                checkpoint.remove()                # complete: nothing left to resume
    return TrackResult(frames=frames, camera_from_model=np.asarray(tracker.cam_from_model, dtype=np.float64),
                       fps=float(seq.fps), n_frames=len(seq), skipped=list(tracker.skipped),
                       cancelled=stop.requested and len(frames) < len(seq), inputs=inputs,
                       track_json=track_json, track_bvh=track_bvh, frames_per_second=_frames_per_second(frames),
                       frames_revised=int(tracker.revised), backward_seconds=float(tracker.backward_seconds),
                       sequence=seq)


def _track_identity(prepared: PreparedTrack) -> dict:
    """What makes two tracking runs the same (a checkpoint of one continues the other): the
    request's options, the person's shape, the model and pose database files, and the
    sequence's identity (core.track.checkpoint.input_identity)."""
    from ..body.model import DEFAULT_MODEL
    from ..track.checkpoint import array_digest, file_identity, input_identity
    from ..track.posedb import DEFAULT_POSEDB

    req = prepared.request
    return {"sequence": input_identity(prepared.sequence), "shape": array_digest(prepared.shape),
            "model": file_identity(Path(_path(req.model) or DEFAULT_MODEL).resolve()),
            "posedb": file_identity(Path(_path(req.posedb) or DEFAULT_POSEDB).resolve()) if req.use_posedb else None,
            "intrinsics": prepared.intrinsics, "pixel": [int(x) for x in req.pixel] if req.pixel else None,
            "backward": bool(req.backward), "backward_iterations": req.backward_iterations, "smooth": req.smooth,
            "settings": {k: repr(v) for k, v in sorted(dict(req.settings or ()).items())}}


def read_track_result(path, model) -> TrackResult:
    """A track.json (core.track.trackfile.read_track) as a TrackResult for `model`, e.g. to put a
    motion tracked earlier onto a rig."""
    from ..track.trackfile import read_track

    track = read_track(path, model)
    bvh = track.path.with_suffix(".bvh")
    backward = track.backward_pass or {}
    return TrackResult(frames=track.frames, camera_from_model=track.camera_from_model, fps=track.fps,
                       n_frames=len(track.frames) + len(track.skipped), skipped=track.skipped, cancelled=False,
                       inputs={**track.inputs, "track_json": str(track.path)}, track_json=track.path,
                       track_bvh=bvh if bvh.exists() else None, frames_per_second=_frames_per_second(track.frames),
                       frames_revised=int(backward.get("frames_revised", 0)),
                       backward_seconds=float(backward.get("seconds", 0.0)))


def request_fields(cls) -> list[str]:
    """The field names of a request dataclass."""
    return [f.name for f in fields(cls)]
