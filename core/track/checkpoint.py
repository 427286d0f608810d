"""Checkpoints of a tracking run (`Checkpoint`), so that a run killed part way continues where it
stopped and gives the same track as a run that was never interrupted.

Every `every` frames the forward and the backward pass of `core.track.tracker.track_sequence`
write the whole state needed to go on into one file in the output folder, `track-checkpoint.npz`
(replaced atomically, `core.io.files.atomic_path`): the phase and the next frame, the frames
tracked so far (index, time, pose, joints, score, hypothesis, seconds), the tracker's per-run
state (`core.track.state.TrackerState`, its random generator's state included), the person's
last segmentation (which the next frame follows) and, in the backward pass, the poses it moves
back from. A run that completes removes the file.

The file is an .npz without pickled objects: the arrays under their names, everything else as
one JSON document (`meta`), which also holds the run's identity: a SHA-256 over the request
(sequence, person's shape, camera, pixel, pose database, model, passes, smoothing), the input's
identity (`input_identity`: its path, frame count, timestamps, camera, file sizes and times) and
the tracker's settings and kernels. It also records the program that wrote it
(`program_version`: the release and a digest of the core's sources) and the parts of the
identity one by one, so a checkpoint that is not resumed says why. A checkpoint of another
program version, of another run (naming what differs: e.g. `smooth`, the tracker settings),
another format version, or one that cannot be read is ignored with a warning
(`CheckpointWarning`): the run starts over from the first frame and replaces it as it goes on.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import re
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..io.files import atomic_path
from .trackfile import TrackFrame

CHECKPOINT_NAME = "track-checkpoint.npz"
CHECKPOINT_FORMAT = "scan_to_rig.track_checkpoint"
CHECKPOINT_VERSION = 1
# Frames between checkpoints. A checkpoint holds the poses and joints of every frame so far and
# is rewritten whole; writing one every 100 frames costs little against tracking them, and a kill
# loses at most 100 frames of work
EVERY = 100


class CheckpointWarning(UserWarning):
    """A tracking run resumed from a checkpoint, or ignored one (another run's, or unreadable)."""


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def array_digest(a) -> str:
    """SHA-256 of an array's dtype, shape and bytes."""
    a = np.ascontiguousarray(a)
    return _digest(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())


CORE = Path(__file__).resolve().parent.parent


@lru_cache(maxsize=1)
def program_version() -> str:
    """'RELEASE+DIGEST': the release in blender_manifest.toml beside the core package (the add-on's
    version, also the package's) and the first 12 hex digits of a SHA-256 over the core's Python
    sources (path and bytes of every core/**/*.py). An update, or an edited file, is another
    version: its tracker state may not mean what this one's does."""
    manifest = CORE.parent / "blender_manifest.toml"
    release = "unknown"
    with contextlib.suppress(OSError):
        found = re.search(r'^version\s*=\s*"([^"]+)"', manifest.read_text(encoding="utf-8"), re.M)
        release = found.group(1) if found else release
    h = hashlib.sha256()
    for f in sorted(CORE.rglob("*.py")):
        h.update(f.relative_to(CORE).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return f"{release}+{h.hexdigest()[:12]}"


def _differences(a, b, prefix: str = "") -> list[str]:
    """The keys (dotted paths) where two JSON-able identities differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            out += _differences(a.get(k), b.get(k), f"{prefix}{k}.") if k in a and k in b else [f"{prefix}{k}"]
        return out
    return [] if a == b else [prefix.rstrip(".") or "the run"]


def file_identity(path: Path) -> list:
    """[name, size in bytes, modification time in ns] of a file (None for a missing one)."""
    try:
        st = Path(path).stat()
    except OSError:
        return [str(path), None, None]
    return [str(path), st.st_size, st.st_mtime_ns]


def input_identity(sequence) -> dict:
    """What identifies a frame source's frames cheaply, without decoding them: its resolved path,
    frame count, timestamps (digest), camera, and the size and time of every file it reads (the
    frame PNGs, the .npz or the recording, the files of a bag folder)."""
    path = Path(sequence.path).resolve() if getattr(sequence, "path", None) is not None else None
    frames = getattr(sequence, "frames", None)
    if frames is not None:
        files = [file_identity(p) for p in frames]
    elif path is not None and path.is_dir():
        files = [file_identity(p) for p in sorted(path.iterdir()) if p.is_file()]
    elif path is not None:
        files = [file_identity(path)]
    else:
        files = []
    cam = sequence.camera
    camera = [cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.depth_scale]
    ident = {"path": str(path), "frames": len(sequence), "timestamps": array_digest(np.asarray(sequence.timestamps)),
             "camera": [float(x) for x in camera], "files": _digest(json.dumps(files).encode())}
    lens = getattr(sequence, "lens", None)
    if lens is not None:                         # the frames are resampled through it
        ident["lens"] = lens.record()
    return ident


# --- values to and from the file ------------------------------------------------------------

class _Writer:
    """Collects one checkpoint: arrays by name, and everything else as JSON-able values (tuples
    and sets marked, so they come back as they were)."""

    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def value(self, name: str, x):
        if isinstance(x, np.ndarray):
            self.arrays[name] = x
            return {"__array__": name}
        if isinstance(x, np.random.Generator):
            return {"__generator__": type(x.bit_generator).__name__, "state": x.bit_generator.state}
        if isinstance(x, tuple):
            return {"__tuple__": [self.value(f"{name}.{k}", v) for k, v in enumerate(x)]}
        if isinstance(x, (set, frozenset)):
            return {"__set__": sorted(x)}
        if isinstance(x, list):
            if len(x) > 16 and all(type(v) in (float, np.float64) for v in x):
                # a long list of numbers (the fit scores: one per frame) as one array
                self.arrays[name] = np.array(x, dtype=np.float64)
                return {"__floats__": name, "numpy": [type(v) is np.float64 for v in x[:1]] == [True]}
            return [self.value(f"{name}.{k}", v) for k, v in enumerate(x)]
        if isinstance(x, dict):
            if not all(isinstance(k, str) for k in x):
                raise TypeError(f"checkpoint: {name} has keys that are not strings")
            return {"__dict__": {k: self.value(f"{name}.{k}", v) for k, v in x.items()}}
        if isinstance(x, np.generic):
            return {"__scalar__": x.dtype.str, "value": x.item()}
        if x is None or isinstance(x, (bool, int, float, str)):
            return x
        # a state field of a new type must be taught here, or a resumed run would differ
        raise TypeError(f"checkpoint: cannot store {name} of type {type(x).__name__}")


def _read_value(x, arrays):
    if isinstance(x, list):
        return [_read_value(v, arrays) for v in x]
    if not isinstance(x, dict):
        return x
    if "__array__" in x:
        return np.array(arrays[x["__array__"]])
    if "__floats__" in x:
        a = arrays[x["__floats__"]]
        return list(a) if x["numpy"] else a.tolist()
    if "__generator__" in x:
        bits = getattr(np.random, x["__generator__"])()
        bits.state = x["state"]
        return np.random.Generator(bits)
    if "__tuple__" in x:
        return tuple(_read_value(v, arrays) for v in x["__tuple__"])
    if "__set__" in x:
        return set(x["__set__"])
    if "__dict__" in x:
        return {k: _read_value(v, arrays) for k, v in x["__dict__"].items()}
    if "__scalar__" in x:
        return np.dtype(x["__scalar__"]).type(x["value"])
    raise ValueError(f"unknown value {sorted(x)}")


def _dataclass_value(w: _Writer, name: str, obj):
    return None if obj is None else {f.name: w.value(f"{name}.{f.name}", getattr(obj, f.name))
                                     for f in dataclasses.fields(obj)}


def _frames_value(w: _Writer, frames: list[TrackFrame]) -> dict:
    """The frames as a few stacked arrays (a 10-minute run has 18 000 of them)."""
    n = len(frames)
    w.arrays["frames.index"] = np.array([f.index for f in frames], dtype=np.int64)
    w.arrays["frames.time"] = np.array([f.time for f in frames], dtype=np.float64)
    w.arrays["frames.score"] = np.array([f.score for f in frames], dtype=np.float64)
    w.arrays["frames.seconds"] = np.array([f.seconds for f in frames], dtype=np.float64)
    if n:
        w.arrays["frames.pose"] = np.array([f.pose for f in frames], dtype=np.float64)
        w.arrays["frames.joints"] = np.array([f.joints for f in frames], dtype=np.float64)
    return {"n": n, "hypothesis": [f.hypothesis for f in frames]}


def _read_frames(meta: dict, arrays) -> list[TrackFrame]:
    if not meta["n"]:
        return []
    idx, t, score, sec = (arrays[f"frames.{k}"] for k in ("index", "time", "score", "seconds"))
    pose, joints = arrays["frames.pose"], arrays["frames.joints"]
    return [TrackFrame(int(idx[k]), float(t[k]), pose[k].copy(), joints[k].copy(), float(score[k]), str(h),
                       float(sec[k])) for k, h in enumerate(meta["hypothesis"])]


@dataclasses.dataclass
class Resume:
    """Where a checkpoint lets a run go on. phase: "forward" or "backward"; at: the next frame
    index of the forward pass, or the next position k (frames[k]) of the backward pass; frames:
    the frames so far (the backward pass's partly revised); later (3 + D,) / before (3 + D,) or
    None: the backward pass's poses to move back from; backward_seconds: that pass's time so far."""

    phase: str
    at: int
    frames: list[TrackFrame]
    later: np.ndarray | None = None
    before: np.ndarray | None = None
    backward_seconds: float = 0.0


class Checkpoint:
    """The checkpoints of one tracking run in `path` (normally OUT/track-checkpoint.npz).
    identity: a JSON-able description of the run (the request and `input_identity` of its
    sequence); `start` adds the tracker's settings and kernels. every: frames between
    checkpoints (>= 1)."""

    def __init__(self, path, identity: dict, every: int = EVERY):
        if int(every) < 1:
            raise ValueError(f"checkpoints every {every} frames: must be at least 1")
        self.path, self.identity, self.every = Path(path), identity, int(every)
        self.key: str | None = None
        self.resumed: Resume | None = None      # what `start` resumed from (None: a fresh run)
        self.saves = 0                          # checkpoints written by this run
        self.made_with: dict = {}               # program version and run identity, set by `start`

    # --- the tracker's hooks ------------------------------------------------------------------
    def start(self, tracker, people) -> Resume | None:
        """Called once the tracker is made: fixes the run's key and, when the file holds a
        checkpoint of this same run, puts its state into `tracker` and `people` and returns where
        to go on (None: from the first frame)."""
        kernels = getattr(tracker.kernels, "name", None) or type(tracker.kernels).__name__
        ident = {"run": self.identity, "settings": repr(tracker.settings), "kernels": str(kernels)}
        self.key = _digest(json.dumps(ident, sort_keys=True, default=str).encode())
        self.made_with = {"program": program_version(), **json.loads(json.dumps(ident, sort_keys=True, default=str))}
        # a run killed while writing a checkpoint leaves its temporary file (atomic_path's
        # ".track-checkpoint.npz.*" beside it): no other run writes those, so they go
        for stale in self.path.parent.glob(f".{self.path.name}.*"):
            with contextlib.suppress(OSError):
                stale.unlink()
        if not self.path.exists():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(str(arrays.pop("meta")))
        except Exception as e:                  # a damaged file: the run starts afresh
            self._warn(f"ignoring the checkpoint {self.path}: it cannot be read ({e}); tracking from the first frame")
            return None
        if meta.get("format") != CHECKPOINT_FORMAT or meta.get("version") != CHECKPOINT_VERSION:
            self._warn(f"ignoring the checkpoint {self.path}: not a checkpoint of this version "
                       f"({meta.get('format')} {meta.get('version')}); tracking from the first frame")
            return None
        made = meta.get("made_with") if isinstance(meta.get("made_with"), dict) else {}
        program = made.get("program")
        if program != self.made_with["program"]:
            self._warn(f"ignoring the checkpoint {self.path}: it was made by "
                       f"{'version ' + str(program) if program else 'an earlier version'} of the program, this is "
                       f"version {self.made_with['program']}; a run is not continued across versions (the "
                       f"tracker's state may differ), so it starts over from the first frame")
            return None
        if meta.get("key") != self.key:
            theirs = {k: v for k, v in made.items() if k != "program"}
            ours = {k: v for k, v in self.made_with.items() if k != "program"}
            what = _differences(theirs, ours) if theirs else []
            names = [{"settings": "tracker settings", "kernels": "kernels"}.get(w, w.removeprefix("run."))
                     for w in what]
            self._warn(f"ignoring the checkpoint {self.path}: it is of another run ("
                       + ("other " + ", ".join(names[:6]) + (", ..." if len(names) > 6 else "") if names
                          else "a different sequence, person or settings")
                       + "); tracking from the first frame (it will be replaced)")
            return None
        try:
            resume = self._restore(meta, arrays, tracker, people)
        except (KeyError, ValueError, TypeError, AttributeError) as e:
            self._warn(f"ignoring the checkpoint {self.path}: it is incomplete ({e}); tracking from the first frame")
            return None
        n = len(resume.frames)
        where = (f"frame {resume.at} of the forward pass" if resume.phase == "forward"
                 else f"the backward pass, {n - 2 - resume.at} of {n - 1} frames done")
        self._warn(f"resuming from the checkpoint {self.path} at {where}: an earlier run of the same command "
                   f"was stopped there")
        self.resumed = resume
        return resume

    def forward(self, tracker, people, i: int, frames: list[TrackFrame]) -> None:
        """Before forward frame i: a checkpoint every `every` frames (not at the frame resumed at)."""
        if i and i % self.every == 0 and not self._resumed_at("forward", i):
            self._save("forward", i, frames, tracker, people)

    def backward(self, tracker, people, k: int, frames: list[TrackFrame], later, before, seconds: float) -> None:
        """Before the backward pass's frames[k] (k counts down from len(frames) - 2)."""
        done = len(frames) - 2 - k
        if done and done % self.every == 0 and not self._resumed_at("backward", k):
            self._save("backward", k, frames, tracker, people, later=later, before=before, seconds=seconds)

    def remove(self) -> None:
        """Remove the checkpoint file (a run that completed)."""
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass

    # --- inside -------------------------------------------------------------------------------
    def _resumed_at(self, phase: str, at: int) -> bool:
        r = self.resumed
        return r is not None and r.phase == phase and r.at == at

    @staticmethod
    def _warn(message: str) -> None:
        warnings.warn(message, CheckpointWarning, stacklevel=3)

    def _save(self, phase: str, at: int, frames, tracker, people, later=None, before=None, seconds=0.0) -> None:
        w = _Writer()
        meta = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "key": self.key,
                "made_with": self.made_with, "phase": phase,
                "at": int(at), "frames": _frames_value(w, frames),
                "state": _dataclass_value(w, "state", tracker.state),
                "seg": _dataclass_value(w, "seg", people.seg), "pixel": w.value("pixel", people.pixel),
                # decided on the first person found when the settings leave it to the data (None)
                "reject_mixed": people.reject_mixed,
                "later": w.value("later", later), "before": w.value("before", before),
                "backward_seconds": float(seconds)}
        w.arrays["meta"] = np.array(json.dumps(meta))
        with atomic_path(self.path) as tmp:
            np.savez(tmp, **w.arrays)
        self.saves += 1

    def _restore(self, meta: dict, arrays, tracker, people) -> Resume:
        from ..fit.segment import Segmentation

        state = {k: _read_value(v, arrays) for k, v in meta["state"].items()}
        names = {f.name for f in dataclasses.fields(tracker.state)}
        if set(state) != names:
            raise ValueError(f"its tracker state has fields {sorted(set(state) ^ names)} that this one has not")
        seg = meta["seg"]
        # every field is read before anything is changed: a bad file leaves the tracker as it was
        seg = None if seg is None else Segmentation(**{k: _read_value(v, arrays) for k, v in seg.items()})
        pixel = _read_value(meta["pixel"], arrays)
        frames = _read_frames(meta["frames"], arrays)
        later, before = _read_value(meta["later"], arrays), _read_value(meta["before"], arrays)
        for k, v in state.items():
            setattr(tracker.state, k, v)
        people.seg, people.pixel = seg, pixel
        people.reject_mixed = meta.get("reject_mixed", people.reject_mixed)
        return Resume(meta["phase"], int(meta["at"]), frames, later, before, float(meta["backward_seconds"]))
