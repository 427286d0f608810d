"""The track file: `track.json` (format scan_to_rig.track, version 1) and `track.bvh`, written by
`write_track` and read back by `read_track`.

track.json holds the frame rate, the model's bone names and pose layout, camera_from_model (4, 4),
the inputs, the skipped frames, the backward pass's summary and per frame: index, time (s), pose
(3 + D,) in the model frame, joints {bone: [x, y, z]} in camera coordinates (m), fit score (m),
the winning hypothesis and the frame's tracking time (s). track.bvh is the same motion on the
person's skeleton."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..body.model import BodyModel
from ..body.retarget import pose_to_bvh_motion
from ..errors import InputError
from ..io.bvh import write_motion
from ..io.files import read_document, write_atomic

TRACK_FORMAT = "scan_to_rig.track"
TRACK_VERSION = 1


@dataclass
class TrackFrame:
    """One tracked frame: pose (3 + D,) in the model frame; joints (B, 3) in camera coordinates
    (m); score (m, lower is better); hypothesis that won ("previous", "rest", a named pose, or
    "db:<entry>" / "db:<entry>:<limb>" for a database pose or a per-limb reset from one)."""

    index: int
    time: float
    pose: np.ndarray
    joints: np.ndarray
    score: float
    hypothesis: str
    seconds: float


@dataclass
class TrackFile:
    """A track.json read back: its frames, camera_from_model (4, 4), frame rate (1/s), the indices
    of the skipped frames, the recorded inputs, the backward pass's summary and the whole document."""

    path: Path
    frames: list[TrackFrame]
    camera_from_model: np.ndarray
    fps: float
    skipped: list
    inputs: dict
    backward_pass: dict
    document: dict = field(repr=False)

    @property
    def bone_names(self) -> list[str]:
        """The bones of `joints`, in order (the model's when read with one)."""
        return list(self.document["bone_names"])

    @property
    def index(self) -> np.ndarray:
        """(F,) int64: each frame's index in the sequence."""
        return np.array([f.index for f in self.frames], dtype=np.int64)

    @property
    def time(self) -> np.ndarray:
        """(F,) seconds."""
        return np.array([f.time for f in self.frames], dtype=np.float64)

    @property
    def joints(self) -> np.ndarray:
        """(F, B, 3) joint positions in camera coordinates (m)."""
        return np.stack([f.joints for f in self.frames])

    @property
    def poses(self) -> np.ndarray:
        """(F, 3 + D) poses in the model frame."""
        return np.stack([f.pose for f in self.frames])

    @property
    def score(self) -> np.ndarray:
        """(F,) fit scores (m)."""
        return np.array([f.score for f in self.frames], dtype=np.float64)

    @property
    def seconds(self) -> np.ndarray:
        """(F,) tracking time of each frame (s)."""
        return np.array([f.seconds for f in self.frames], dtype=np.float64)


def track_document(model: BodyModel, frames: list[TrackFrame], tracker, fps: float, inputs: dict) -> dict:
    """The track.json document of `frames` tracked by `tracker` (its camera frame, skipped frames and
    backward-pass counters are recorded)."""
    return {**_document_head(model, tracker, fps, inputs), "frames": [_frame_record(model, f) for f in frames]}


def _document_head(model: BodyModel, tracker, fps: float, inputs: dict) -> dict:
    """Everything of track.json but its frames, in the document's key order ("frames" comes last)."""
    return {
        "format": TRACK_FORMAT, "format_version": TRACK_VERSION, "fps": fps,
        "bone_names": list(model.bone_names), "dof_layout": model.summary()["dof_layout"],
        "camera_from_model": np.asarray(tracker.cam_from_model).tolist(),
        "inputs": inputs,
        "skipped_frames": tracker.skipped,
        "backward_pass": {"frames_revised": int(tracker.revised),
                          "seconds": round(float(tracker.backward_seconds), 3),
                          "iterations": int(tracker.backward_iterations),
                          "smoothing_sigma_frames": float(tracker.smoothed)},
    }


def _frame_record(model: BodyModel, f: TrackFrame) -> dict:
    return {"index": f.index, "time": round(f.time, 6), "pose": [float(x) for x in f.pose],
            "joints": {n: [round(float(c), 5) for c in f.joints[b]] for b, n in enumerate(model.bone_names)},
            "fit_score_m": round(f.score, 6), "hypothesis": f.hypothesis, "seconds": round(f.seconds, 4)}


def _write_document(path: Path, model: BodyModel, frames: list[TrackFrame], tracker, fps: float,
                    inputs: dict) -> None:
    """track.json written one frame at a time: the same bytes as json.dumps(track_document(...))
    (default separators: ", " between items, ": " after keys), without the whole text in memory
    (it grows with the frame count)."""
    head = json.dumps({**_document_head(model, tracker, fps, inputs), "frames": []})     # ends '"frames": []}'
    with open(path, "w", encoding="utf-8") as f:
        f.write(head[:-len("[]}")] + "[")
        for k, frame in enumerate(frames):
            f.write((", " if k else "") + json.dumps(_frame_record(model, frame)))
        f.write("]}")


def write_track(out_dir, model: BodyModel, shape, frames: list[TrackFrame], tracker, fps: float,
                inputs: dict):
    """out_dir/track.json and out_dir/track.bvh (the motion on the person's skeleton), atomically
    (each written into a temporary file that is then renamed). Returns (track.json path, track.bvh
    path)."""
    out_dir = Path(out_dir)
    poses = np.array([f.pose for f in frames])
    bvh = write_motion(out_dir / "track.bvh", pose_to_bvh_motion(model, shape, poses, fps))
    js = write_atomic(out_dir / "track.json", lambda tmp: _write_document(tmp, model, frames, tracker, fps, inputs))
    return js, bvh


def read_track(path, model: BodyModel | None = None) -> TrackFile:
    """Read and check a track.json. With `model`, its bones and pose layout must be the model's and
    each frame's joints come back as (B, 3) in the model's bone order; without, in the file's order.
    Every problem is an InputError naming the file."""
    path = Path(path)
    doc = read_document(path, "track file", TRACK_FORMAT, TRACK_VERSION)
    try:
        names = list(doc["bone_names"])
        if model is not None:
            if names != list(model.bone_names):
                raise InputError(path, "its bones are not the body model's")
            if list(doc["dof_layout"]) != list(model.summary()["dof_layout"]):
                raise InputError(path, "its pose layout does not match the body model's (another model file?)")
        fps = float(doc["fps"])
        cam = np.asarray(doc["camera_from_model"], dtype=np.float64).reshape(4, 4)
        frames = []
        for f in doc["frames"]:
            pose = np.asarray(f["pose"], dtype=np.float64)
            joints = np.array([f["joints"][n] for n in names], dtype=np.float64).reshape(len(names), 3)
            frames.append(TrackFrame(int(f["index"]), float(f["time"]), pose, joints,
                                     float(f.get("fit_score_m", np.nan)), str(f.get("hypothesis", "")),
                                     float(f.get("seconds", 0.0))))
        skipped = list(doc.get("skipped_frames", []))
        inputs = dict(doc.get("inputs", {}))
        backward = dict(doc.get("backward_pass", {}))
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise InputError(path, f"incomplete track file ({type(e).__name__}: {e})") from e
    if not frames:
        raise InputError(path, "the track has no frames")
    size = model.dofs.size if model is not None else len(frames[0].pose)
    if any(f.pose.shape != (size,) or not np.all(np.isfinite(f.pose)) for f in frames):
        raise InputError(path, f"every frame's pose must be {size} finite numbers")
    times = np.array([f.time for f in frames])
    if not (np.isfinite(fps) and fps > 0) or np.any(np.diff(times) <= 0):
        raise InputError(path, "the frame rate must be positive and the frame times increasing")
    return TrackFile(path, frames, cam, fps, skipped, inputs, backward, doc)
