"""The add-on's side of the pipeline (core/app/pipeline.py): its jobs run away from Blender's main
thread. No bpy here: the thread never touches Blender data (bpy is not thread-safe); the operator's
modal timer reads the job's progress and builds the rig (or writes the keyframes) on the main
thread once the job is done.

The operators build the pipeline's requests (PersonalizeRequest, TrackRequest: the same options as
the command line) and run them through `run_personalize` / `run_track`; a rig's model comes from
the pipeline's one model cache.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
import numpy as np

from ..core.app.pipeline import (Cancelled, PersonalizeRequest, PersonalizeResult, PreparedTrack, TrackRequest,
                                 TrackResult, load_model_cached, personalize_job, read_track_result, track_job)
from ..core.app.pipeline import prepare_track as _prepare
from ..core.errors import InputError

# The operators' names for the pipeline's requests (scripts and tests build them by these names).
PersonalizeInputs = PersonalizeRequest
TrackInputs = TrackRequest

__all__ = ["BackgroundJob", "Cancelled", "PersonalizeInputs", "PersonalizeOutcome", "TrackInputs", "TrackOutcome",
           "cached_model", "prepare_track", "read_track_json", "run_personalize", "run_track"]


def cached_model(path=None):
    """The body model of `path` (default: the shipped one) from the pipeline's cache."""
    return load_model_cached(path)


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
class PersonalizeOutcome:
    """A finished fit for the rig: result (core.app.pipeline.PersonalizeResult: the person, its
    files, the first view's pose and points); world_from_model (4, 4): where the model frame goes
    in the scene (the identity, except for a Blender mesh object as the scan: its own frame)."""

    result: PersonalizeResult
    world_from_model: np.ndarray = field(default_factory=lambda: np.eye(4))


def run_personalize(request: PersonalizeRequest, progress=None) -> PersonalizeOutcome:
    """The pipeline's personalize_job (person.json / rest.obj written when request.out is set).
    Safe to run in a worker thread: it does not touch bpy."""
    result = personalize_job(request, progress=progress)
    world_from_model = np.eye(4)
    if request.source == "points":
        # the fit's frame is the scan's frame in metres: back to the object's world units
        units = result.stats.get("scan", {}).get("units_m", 1.0)
        cam_from_model = result.person.views[result.view]["camera_from_model"]
        world_from_model = np.diag([1 / units, 1 / units, 1 / units, 1.0]) @ cam_from_model
    return PersonalizeOutcome(result, world_from_model)


# --- tracking ------------------------------------------------------------------------------------

TrackOutcome = TrackResult


def prepare_track(request: TrackRequest, model, shape) -> PreparedTrack:
    """Read the sequence's metadata and the pose database for a rig of `model` and `shape` (R,),
    on the main thread, so that bad inputs are reported at once; every problem is an InputError."""
    request.shape = np.asarray(shape, dtype=np.float64)
    return _prepare(request, model)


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


def run_track(prepared: PreparedTrack, progress=None) -> TrackResult:
    """The pipeline's track_job (track.json / track.bvh written when request.out is set), with
    the first tracked frame's points. progress(fraction, message) returning True stops the tracker
    after the frame it is on: the result then holds the frames done so far (cancelled=True). No
    frame tracked: an InputError, or Cancelled when the run was cancelled first. No bpy: runs in a
    worker thread."""
    result = track_job(prepared, progress=progress, keep_partial=True)
    pixel = tuple(prepared.request.pixel) if prepared.request.pixel else None
    result.points = _first_points(prepared, result.frames[0], result.camera_from_model, pixel)
    return result


def read_track_json(path, model) -> TrackResult:
    """A track.json written by `python -m core track` (or the Track operator) as a TrackResult
    for `model`: the frames' poses and times, the camera frame, the skipped frames. Its bones and
    pose layout must be the model's; every problem is an InputError naming the file."""
    return read_track_result(path, model)
