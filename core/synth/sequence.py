"""Depth sequences: reading recorded ones (a folder of depth PNGs or an .npz stack), rendering
synthetic ones with ground truth, and the `synth-sequence` command (a BVH motion on a known body).

A recorded sequence on disk is either

- a folder of 16-bit single-channel PNG depth frames (depth units of `depth_scale` m, 0 = no
  reading) with `intrinsics.json` (required unless a camera is given) and optionally
  `timestamps.txt` (one time in seconds per frame, in frame order; blank lines and lines starting
  with '#' are ignored). Without timestamps, 30 fps is assumed (and said so in `Sequence.notes`).
- an `.npz` with `depth` (F, H, W) (integers: depth units; floats: metres), optionally
  `timestamps` (F,) seconds and the intrinsics as scalars `fx, fy, cx, cy` (+ `depth_scale`,
  default 0.001), else an `intrinsics.json` beside the file. An uncompressed .npz (`np.savez`) is
  memory-mapped, so frames are read lazily; a compressed one is held in memory (a note says so).

Frame numbering (folders). A frame's number is the last run of digits in its file name
(`frame_0012.png` -> 12), so frames sort naturally (frame_2 before frame_10) whatever the zero
padding. All PNGs must share one name pattern (the name with its number taken out); hidden files
(starting with '.') are ignored. The numbers must be unique and evenly spaced: the step is the
smallest difference between consecutive numbers (normally 1, any start), and any larger gap is a
missing frame. Names that are decimal numbers with a fraction (`1305031102.175304.png`, the TUM
RGB-D convention) are read as timestamps instead: sorted by value, used as the times when there is
no timestamps.txt, and not checked for gaps.

Reading a sequence decodes nothing: sizes, bit depths and completeness (the IEND chunk at the end)
come from the PNG headers, and `Sequence.frame(i)` decodes one frame when asked. A frame with no
reading at all (every pixel 0 or NaN) reads as all zeros rather than an error: sensors deliver
those (start-up, nothing in range) and a tracker should skip them.
"""
from __future__ import annotations

import json
import math
import re
import struct
import sys
import time
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..io.camera import Camera, camera_from_model, load_intrinsics, transform
from ..errors import InputError
from ..io.files import NUMPY_FILE_ERRORS, write_text_atomic

DEFAULT_FPS = 30.0
MIN_FPS, MAX_FPS = 0.5, 2000.0       # plausible frame rates: outside them the time units are wrong
TRUTH_FORMAT = "scan_to_rig.sequence_truth"
TRUTH_VERSION = 1
DEFAULT_DISTANCE = 2.5               # m, camera in front of the first frame's root
DEFAULT_CAMERA_HEIGHT = 1.0          # m above the floor
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
IEND = b"IEND\xaeB`\x82"             # the IEND chunk type and its (fixed) CRC
_NUMBER = re.compile(r"(\d+)(?!.*\d)")
_DECIMAL_NAME = re.compile(r"^\d+\.\d+$")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# reading


@dataclass
class Sequence:
    """A depth sequence. frames: the PNG files in order (None for an .npz stack); camera: the
    intrinsics; timestamps (F,) seconds; fps: 1 / the median frame interval; notes: what was
    assumed or noticed while reading. `frame(i)` decodes frame i as (H, W) float64 metres
    (0 = no reading); nothing else is decoded."""

    frames: list[Path] | None
    camera: Camera
    timestamps: np.ndarray
    fps: float
    notes: list[str] = field(default_factory=list)
    path: Path | None = None                     # the folder or the .npz
    numbers: np.ndarray | None = None            # frame numbers from the file names (folders)
    _stack: np.ndarray | None = field(default=None, repr=False)   # (F, H, W), memmap or array

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def n_frames(self) -> int:
        return len(self.timestamps)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames."""
        return self.camera.width, self.camera.height

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return float(self.timestamps[-1] - self.timestamps[0]) if len(self) else 0.0

    def frame(self, i: int) -> np.ndarray:
        """Depth (H, W) float64 metres of frame i (negative i counts from the end). A corrupt
        frame raises InputError naming its file."""
        n = len(self)
        if not -n <= int(i) < n:
            raise IndexError(f"frame {i} of a {n}-frame sequence")
        i = int(i) % n
        if self.frames is not None:
            from ..io.depth import _read_png16

            path = self.frames[i]
            if not path.is_file():
                raise InputError(path, "depth frame has disappeared since the sequence was read")
            return _frame_depth(_read_png16(path), path, self.camera)
        try:
            raw = np.asarray(self._stack[i])
        except (OSError, ValueError) as e:                    # a memmap of a file cut short
            raise InputError(self.path, f"frame {i} is unreadable ({e})") from e
        return _frame_depth(raw, f"{self.path} (frame {i})", self.camera)

    def iter_frames(self, start: int = 0, stop: int | None = None):
        """Yield (i, time, depth) for frames start..stop-1, decoding one at a time."""
        for i in range(start, len(self) if stop is None else min(stop, len(self))):
            yield i, float(self.timestamps[i]), self.frame(i)


def _frame_depth(raw: np.ndarray, where, camera: Camera) -> np.ndarray:
    from ..io.depth import _check_depth

    if raw.dtype.kind == "f":
        raw = np.where(np.isfinite(raw), raw, 0.0)
    if raw.ndim == 2 and raw.dtype.kind in "uif" and raw.size and not np.any(raw > 0):
        # no reading at all (sensor start-up, nothing in range): a valid, empty frame
        if (raw.shape[1], raw.shape[0]) != (camera.width, camera.height):
            raise InputError(where, f"depth image is {raw.shape[1]}x{raw.shape[0]} but the intrinsics "
                                    f"are {camera.width}x{camera.height} (width x height)")
        if np.any(raw < 0):
            raise InputError(where, "negative depth values; depth must be >= 0 (0 = no reading)")
        return np.zeros(raw.shape)
    return _check_depth(raw, where, camera, camera.depth_scale)


def read_sequence(path: str | Path, camera: Camera | None = None) -> Sequence:
    """Read a depth sequence's metadata (see the module docstring): a folder of 16-bit PNG
    frames or an .npz stack. `camera` overrides the intrinsics on disk. Every problem (no frames,
    a missing or duplicated frame number, bad timestamps, frames of different sizes or of another
    size than the intrinsics, a corrupt or truncated PNG) is an InputError naming the file."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "depth sequence not found (expected a folder of depth PNGs or an .npz stack)")
    if path.is_dir():
        return _read_folder(path, camera)
    if path.suffix.lower() == ".npz":
        return _read_stack(path, camera)
    raise InputError(path, f"not a depth sequence: expected a folder of 16-bit depth PNGs or an .npz "
                           f"stack, got a {path.suffix or 'suffix-less'} file")


def png_header(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk, without decoding; a file
    that is not a PNG, or is cut short (no IEND chunk at its end), raises InputError."""
    from ..io.depth import _file_kind

    try:
        with open(path, "rb") as f:
            head = f.read(33)
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 256))
            tail = f.read()
    except OSError as e:
        raise InputError(path, f"cannot read it: {e.strerror or e}") from e
    if not head.startswith(PNG_SIGNATURE):
        raise InputError(path, f"not a PNG file (it is {_file_kind(path)}); expected a 16-bit depth PNG")
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise InputError(path, "truncated or corrupt PNG (no IHDR header chunk)")
    width, height = struct.unpack(">II", head[16:24])
    if width == 0 or height == 0:
        raise InputError(path, f"corrupt PNG header (size {width}x{height})")
    if IEND not in tail[-64:]:
        raise InputError(path, "truncated PNG: the file ends before its IEND chunk (cut short while "
                               "copying or recording?)")
    return width, height, head[24], head[25]


_COLOUR = {0: "grey", 2: "RGB colour", 3: "palette", 4: "grey+alpha", 6: "RGBA colour"}


def _check_depth_png(path: Path) -> tuple[int, int]:
    w, h, bits, colour = png_header(path)
    if bits != 16 or colour != 0:
        raise InputError(path, f"is a {bits}-bit {_COLOUR.get(colour, f'type-{colour}')} PNG, not a depth "
                               f"frame: depth PNGs are 16-bit single-channel, in depth units (mm)")
    return w, h


def frame_numbers(names: list[str], folder: Path) -> tuple[np.ndarray, str]:
    """Frame numbers (F,) of file names, and the name pattern ('frame_#.png'). Raises InputError
    (naming the folder or file) for names without a number or mixed patterns."""
    patterns: dict[str, list[str]] = {}
    numbers = []
    for name in names:
        stem, suffix = name[: -len(Path(name).suffix)], Path(name).suffix.lower()
        m = _NUMBER.search(stem)
        if m is None:
            raise InputError(folder / name, "has no frame number in its name (frames are named like "
                                            "frame_0001.png)")
        patterns.setdefault(stem[: m.start()] + "#" + stem[m.end():] + suffix, []).append(name)
        numbers.append(int(m.group(1)))
    if len(patterns) > 1:
        listing = ", ".join(f"{p} ({len(v)} files, e.g. {v[0]})" for p, v in
                            sorted(patterns.items(), key=lambda kv: -len(kv[1]))[:4])
        raise InputError(folder, f"PNG files of more than one name pattern: {listing}; keep only the "
                                 f"depth frames in the folder")
    return np.array(numbers, dtype=np.int64), next(iter(patterns))


def _check_numbering(numbers: np.ndarray, names: list[str], folder: Path, notes: list[str]) -> None:
    """Duplicates and gaps in sorted frame numbers."""
    d = np.diff(numbers)
    dup = np.flatnonzero(d == 0)
    if dup.size:
        k = int(dup[0])
        raise InputError(folder / names[k + 1], f"duplicated frame: {names[k]} and {names[k + 1]} both have "
                                                f"number {numbers[k]}")
    if len(numbers) < 2:
        return
    step = int(d.min())
    if step > 1:
        notes.append(f"frames are numbered in steps of {step}")
    gaps = np.flatnonzero(d != step)
    if gaps.size:
        parts = []
        for k in gaps[:5]:
            lo, hi = int(numbers[k]) + step, int(numbers[k + 1]) - step
            missing = str(lo) if lo == hi else f"{lo}-{hi}" if step == 1 else f"{lo}..{hi} (step {step})"
            parts.append(f"{missing} (between {names[k]} and {names[k + 1]})")
        n_missing = int(sum(d[k] // step - 1 for k in gaps))
        raise InputError(folder / names[int(gaps[0]) + 1],
                         f"{max(n_missing, 1)} missing frame{'s' if n_missing != 1 else ''} in the sequence: "
                         f"number " + "; ".join(parts) + ("; ..." if len(gaps) > 5 else ""))


def read_timestamps(path: Path, n_frames: int) -> np.ndarray:
    """Times (F,) in seconds from a text file with one number per frame (see the module docstring)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read the timestamps: {e}") from e
    times, lines = [], []
    for k, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            t = float(s)
        except ValueError:
            raise InputError(path, f"line {k}: {s[:40]!r} is not a time in seconds (one number per line)") from None
        if not math.isfinite(t):
            raise InputError(path, f"line {k}: time {s!r} is not finite")
        times.append(t)
        lines.append(k)
    if len(times) != n_frames:
        raise InputError(path, f"has {len(times)} times but the sequence has {n_frames} frames "
                               f"(one time per frame, in frame order)")
    t = np.array(times)
    _check_times(t, path, lambda k: f"line {lines[k]}")
    return t


def _check_times(t: np.ndarray, path, label) -> None:
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        k = int(bad[0])
        if d[k] == 0:
            raise InputError(path, f"{label(k)} and {label(k + 1)} have the same time {t[k]:.6g} s "
                                   f"(a duplicated frame?); times must increase")
        raise InputError(path, f"times must increase, but {label(k + 1)} ({t[k + 1]:.6g} s) comes before "
                               f"{label(k)} ({t[k]:.6g} s)")
    if len(t) > 1:
        fps = 1.0 / float(np.median(d))
        if not MIN_FPS <= fps <= MAX_FPS:
            raise InputError(path, f"the median frame interval is {1 / fps:.6g}, i.e. {fps:.4g} frames per "
                                   f"second: times must be in seconds (milliseconds or microseconds?)")


def _fps_of(t: np.ndarray, notes: list[str]) -> float:
    if len(t) < 2:
        notes.append(f"a single frame: frame rate taken as {DEFAULT_FPS:g} fps")
        return DEFAULT_FPS
    return 1.0 / float(np.median(np.diff(t)))


def _read_folder(folder: Path, camera: Camera | None) -> Sequence:
    notes: list[str] = []
    pngs = [p for p in folder.iterdir() if p.suffix.lower() == ".png" and not p.name.startswith(".")
            and p.is_file()]
    if not pngs:
        others = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
        raise InputError(folder, "no PNG depth frames in the folder" +
                         (f" (it holds {', '.join(others[:5])}{', ...' if len(others) > 5 else ''})" if others
                          else " (it is empty)"))
    names = [p.name for p in pngs]
    stems = [n[:-4] for n in names]
    name_times = None
    if all(_DECIMAL_NAME.match(s) for s in stems):
        values = np.array([float(s) for s in stems])
        order = np.argsort(values, kind="stable")
        names = [names[k] for k in order]
        name_times = values[order]
        numbers = None
        same = np.flatnonzero(np.diff(name_times) == 0)
        if same.size:
            k = int(same[0])
            raise InputError(folder / names[k + 1], f"duplicated frame: {names[k]} and {names[k + 1]} name the "
                                                    f"same time")
        notes.append("frame names are timestamps (decimal numbers): sorted by time, not checked for gaps")
    else:
        numbers, _pattern = frame_numbers(names, folder)
        order = np.lexsort((np.array(names), numbers))           # by number, then name (stable report)
        names = [names[k] for k in order]
        numbers = numbers[order]
        _check_numbering(numbers, names, folder, notes)
    frames = [folder / n for n in names]

    sizes = np.array([_check_depth_png(p) for p in frames])      # headers only, no decoding
    values, counts = np.unique(sizes, axis=0, return_counts=True)
    if len(values) > 1:
        ref = values[np.argmax(counts)]
        k = int(np.flatnonzero(np.any(sizes != ref, axis=1))[0])
        first_ref = int(np.flatnonzero(np.all(sizes == ref, axis=1))[0])
        raise InputError(frames[k], f"frame is {sizes[k][0]}x{sizes[k][1]} but the other frames (e.g. "
                                    f"{frames[first_ref].name}) are {ref[0]}x{ref[1]}: all frames must "
                                    f"have one size")
    W, H = (int(x) for x in sizes[0])

    intr = folder / "intrinsics.json"
    if camera is None:
        if not intr.is_file():
            raise InputError(intr, "intrinsics file not found: a depth sequence folder needs intrinsics.json "
                                   "(width, height, fx, fy, cx, cy, depth_scale), or pass a camera")
        camera = load_intrinsics(intr)
        source = str(intr)
    else:
        source = "the given camera"
        if intr.is_file():
            notes.append(f"{intr.name} ignored: the given camera is used")
    if (W, H) != (camera.width, camera.height):
        raise InputError(frames[0], f"frames are {W}x{H} but the intrinsics ({source}) are "
                                    f"{camera.width}x{camera.height} (width x height)")

    ts_path = folder / "timestamps.txt"
    if ts_path.is_file():
        times = read_timestamps(ts_path, len(frames))
    elif name_times is not None:
        times = name_times
        _check_times(times, folder, lambda k: frames[k].name)
    else:
        times = np.arange(len(frames)) / DEFAULT_FPS
        notes.append(f"no timestamps.txt: {DEFAULT_FPS:g} fps assumed")
    fps = _fps_of(times, notes)
    return Sequence(frames=frames, camera=camera, timestamps=times, fps=fps, notes=notes, path=folder,
                    numbers=numbers)


def _stack_member(path: Path, zf: zipfile.ZipFile, name: str):
    """A memmap of an uncompressed .npz member holding a plain array, else None."""
    try:
        info = zf.getinfo(name)
    except KeyError:
        return None
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        local = f.read(30)
        if len(local) < 30 or local[:4] != b"PK\x03\x04":
            return None
        n_name, n_extra = struct.unpack("<HH", local[26:30])
        f.seek(info.header_offset + 30 + n_name + n_extra)
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                return None
        except NUMPY_FILE_ERRORS as e:
            raise InputError(path, f"corrupt .npz: the header of {name[:-4]!r} is unreadable ({e})") from e
        offset = f.tell()
    if any(int(n) < 0 for n in shape):
        raise InputError(path, f"corrupt .npz: array {name[:-4]!r} has shape {shape}")
    if dtype.hasobject:
        raise InputError(path, f"array {name[:-4]!r} holds Python objects (pickled data); refusing to unpickle")
    need = offset + int(np.prod(shape)) * dtype.itemsize
    if path.stat().st_size < need:
        raise InputError(path, f"truncated .npz: array {name[:-4]!r} needs {need} bytes, the file has "
                               f"{path.stat().st_size}")
    if int(np.prod(shape)) == 0:
        return np.zeros(shape, dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=tuple(shape),
                     order="F" if fortran else "C")


def _read_stack(path: Path, camera: Camera | None) -> Sequence:
    notes: list[str] = []
    with open(path, "rb") as f:
        if not f.read(4).startswith(b"PK"):
            from ..io.depth import _file_kind

            raise InputError(path, f"not an .npz file (it is {_file_kind(path)})")
    try:
        npz = np.load(path, allow_pickle=False)
    except NUMPY_FILE_ERRORS as e:
        raise InputError(path, f"not a readable .npz ({type(e).__name__}: {e})") from e
    with npz:
        keys = list(npz.files)
        if "depth" not in keys:
            raise InputError(path, f"has arrays {keys}; a depth stack needs 'depth' (frames, height, width)")

        def small(key):
            try:
                return np.asarray(npz[key])
            except ValueError as e:
                raise InputError(path, f"array {key!r} holds Python objects (pickled data); refusing to "
                                       f"unpickle") from e
            except NUMPY_FILE_ERRORS as e:
                raise InputError(path, f"array {key!r} is unreadable ({e})") from e

        stack = None
        try:
            with zipfile.ZipFile(path) as zf:
                stack = _stack_member(path, zf, "depth.npy")
        except NUMPY_FILE_ERRORS as e:
            raise InputError(path, f"not a readable .npz ({type(e).__name__}: {e})") from e
        if stack is None:
            stack = small("depth")
            notes.append(f"compressed .npz: the whole stack ({stack.nbytes / 1e6:.0f} MB) is held in memory "
                         f"(save with np.savez, uncompressed, to read frames lazily)")
        times = small("timestamps") if "timestamps" in keys else None
        fields = {k: small(k) for k in ("fx", "fy", "cx", "cy", "depth_scale", "width", "height") if k in keys}

    if stack.dtype.kind not in "uif" or stack.ndim != 3:
        raise InputError(path, f"'depth' must be a number array (frames, height, width), got {stack.dtype} "
                               f"with shape {stack.shape}")
    F, H, W = stack.shape
    if F == 0 or H == 0 or W == 0:
        raise InputError(path, f"'depth' has no frames (shape {stack.shape})")

    if camera is not None:
        source = "the given camera"
        if fields:
            notes.append("intrinsics in the stack ignored: the given camera is used")
    elif any(k in fields for k in ("fx", "fy", "cx", "cy")):
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in fields]
        if missing:
            raise InputError(path, f"has intrinsics {sorted(fields)} but not {missing}: give all of fx, fy, "
                                   f"cx, cy (and optionally depth_scale), or none and an intrinsics.json beside it")
        vals = {}
        for k, v in fields.items():
            if v.shape != () or v.dtype.kind not in "uif" or not np.isfinite(v):
                raise InputError(path, f"intrinsics field {k!r} must be one finite number, got {v!r}")
            vals[k] = float(v)
        w, h = int(vals.pop("width", W)), int(vals.pop("height", H))
        try:
            camera = Camera(w, h, vals["fx"], vals["fy"], vals["cx"], vals["cy"], vals.get("depth_scale", 0.001))
        except ValueError as e:
            raise InputError(path, f"bad intrinsics in the stack: {e}") from e
        source = f"the fields in {path.name}"
    else:
        intr = path.parent / "intrinsics.json"
        if not intr.is_file():
            raise InputError(path, f"no intrinsics: the stack has no fx, fy, cx, cy arrays and there is no "
                                   f"{intr} beside it (or pass a camera)")
        camera = load_intrinsics(intr)
        source = str(intr)
    if (W, H) != (camera.width, camera.height):
        raise InputError(path, f"frames are {W}x{H} but the intrinsics ({source}) are "
                               f"{camera.width}x{camera.height} (width x height)")

    if times is None:
        times = np.arange(F) / DEFAULT_FPS
        notes.append(f"no 'timestamps' array: {DEFAULT_FPS:g} fps assumed")
    else:
        if times.shape != (F,) or times.dtype.kind not in "uif":
            raise InputError(path, f"'timestamps' must be {F} numbers (one per frame), got shape {times.shape}")
        times = times.astype(np.float64)
        if not np.all(np.isfinite(times)):
            raise InputError(path, f"'timestamps' has NaN or infinite values (index "
                                   f"{int(np.flatnonzero(~np.isfinite(times))[0])})")
        _check_times(times, path, lambda k: f"timestamps[{k}]")
    fps = _fps_of(times, notes)
    return Sequence(frames=None, camera=camera, timestamps=times, fps=fps, notes=notes, path=path,
                    _stack=stack)


# --------------------------------------------------------------------------------------------
# rendering a synthetic sequence


def frame_name(i: int, n_frames: int) -> str:
    return f"frame_{i:0{max(5, len(str(max(n_frames - 1, 0))))}d}.png"


def render_sequence(model, rest_vertices: np.ndarray, poses: np.ndarray, camera: Camera, out_dir,
                    fps: float = DEFAULT_FPS, distance: float = DEFAULT_DISTANCE,
                    camera_height: float = DEFAULT_CAMERA_HEIGHT, noise: str = "kinect1", seed=0,
                    floor: bool = True, progress=None, provenance: dict | None = None,
                    wall: float | None = None) -> dict:
    """Render a true body (rest mesh (P, 3), model topology and frame) moving through `poses`
    (F, 3 + D) (model frame) into out_dir: frame_00000.png ... (16-bit, depth units of
    camera.depth_scale), intrinsics.json, timestamps.txt (i / fps) and truth.json.

    The camera is fixed, level, `camera_height` m above the floor and `distance` m in front of the
    model origin (`camera_from_model`), as in `synth.synthesize`; the floor is the plane through
    the lowest rest point. The motion keeps its own vertical root trajectory (jumps stay jumps):
    the whole sequence is shifted once, so that the first frame's lowest point is on the floor.
    `noise` is a `synth.NOISE_MODELS` name, drawn from one generator seeded by `seed`.

    truth.json (format scan_to_rig.sequence_truth, version 1) is written last and atomically;
    `progress(fraction, message)` is called after every frame and may return True to cancel, which
    raises KeyboardInterrupt and leaves no truth.json (nor timestamps.txt): a folder with a
    truth.json is complete. Old truth.json / timestamps.txt are removed first, and frame_*.png of an
    earlier, longer run beyond the new last frame at the end. Returns a JSON-able summary with
    timings (render_fps: frames per second of the whole per-frame loop).
    """
    from ..io.depth import write_depth_png
    from .render import (
        LABELS,
        NOISE_MODELS,
        _check_distance,
        _noise_params,
        add_kinect_noise,
        face_normals,
        incidence_angles,
        posed_heads,
        render_depth,
        scene_meshes,
    )

    rest = np.asarray(rest_vertices, dtype=np.float64)
    if rest.shape != (model.n_vertices, 3):
        raise InputError(None, f"true body has shape {rest.shape}, expected ({model.n_vertices}, 3)")
    poses = np.array(poses, dtype=np.float64)
    if poses.ndim == 1:
        poses = poses[None]
    if poses.ndim != 2 or poses.shape[1] != model.dofs.size or len(poses) == 0:
        raise InputError(None, f"poses have shape {poses.shape}, expected (frames, {model.dofs.size})")
    if not np.all(np.isfinite(poses)):
        raise InputError(None, "poses hold NaN or infinite values")
    fps = float(fps)
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise InputError(None, f"frame rate {fps} is outside {MIN_FPS:g} - {MAX_FPS:g} fps")
    distance = _check_distance(distance)
    if not 0.2 <= float(camera_height) <= 3.0:
        raise InputError(None, f"camera height {camera_height} m is outside 0.2 - 3 m")
    _noise_params(noise)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out_dir, f"cannot create the output folder: {e.strerror or e}") from e
    for stale in ("truth.json", "timestamps.txt"):
        (out_dir / stale).unlink(missing_ok=True)

    t_start = time.perf_counter()
    F = len(poses)
    floor_z = float(rest[:, 2].min())
    first = model.pose_mesh(rest, poses[0])
    lift = floor_z - float(first.vertices[:, 2].min())
    poses[:, 2] += lift
    T = camera_from_model(distance, floor_z + float(camera_height))
    extra = scene_meshes(floor_z, distance, wall) if floor else []
    n_body_tris = len(model.triangles)
    tris = [np.asarray(model.triangles, dtype=np.int64)]
    offset = model.n_vertices
    extra_cam = []
    for _, v, t in extra:
        tris.append(np.asarray(t, dtype=np.int64) + offset)
        extra_cam.append(transform(T, v))
        offset += len(v)
    tris = np.concatenate(tris)
    extra_cam = np.concatenate(extra_cam) if extra_cam else np.zeros((0, 3))
    rng = np.random.default_rng(seed)

    timing = dict(pose=0.0, render=0.0, noise=0.0, write=0.0)
    records, cut, missing = [], [], []
    names = [frame_name(i, F) for i in range(F)]
    if progress is not None and progress(0.0, f"rendering {F} frames"):
        raise KeyboardInterrupt("cancelled")
    t_loop = time.perf_counter()
    for i in range(F):
        t0 = time.perf_counter()
        posed = first if (i == 0 and abs(lift) == 0.0) else model.pose_mesh(rest, poses[i])
        scene = np.concatenate([transform(T, posed.vertices), extra_cam])
        joints = transform(T, posed_heads(model, posed))
        t1 = time.perf_counter()
        depth, face = render_depth(scene, tris, camera)
        theta = incidence_angles(face, face_normals(scene, tris), camera)
        t2 = time.perf_counter()
        noisy = add_kinect_noise(depth, theta, camera, noise, rng)
        t3 = time.perf_counter()
        write_depth_png(out_dir / names[i], noisy, camera.depth_scale)
        t4 = time.perf_counter()
        timing["pose"] += t1 - t0
        timing["render"] += t2 - t1
        timing["noise"] += t3 - t2
        timing["write"] += t4 - t3
        body = (face >= 0) & (face < n_body_tris)
        rows, cols = np.flatnonzero(body.any(1)), np.flatnonzero(body.any(0))
        if len(rows) == 0:
            missing.append(i)
        else:
            sides = [side for side, touch in (("top", rows[0] == 0), ("bottom", rows[-1] == camera.height - 1),
                                              ("left", cols[0] == 0), ("right", cols[-1] == camera.width - 1))
                     if touch]
            if sides:
                cut.append((i, sides))
        records.append({
            "file": names[i], "time": i / fps, "body_pixels": int(body.sum()),
            "pose": [float(x) for x in poses[i]],
            "joints": {n: [round(float(c), 6) for c in j] for n, j in zip(model.bone_names, joints)},
        })
        if progress is not None and progress((i + 1) / F, f"frame {i + 1}/{F}"):
            raise KeyboardInterrupt("cancelled")
    loop = time.perf_counter() - t_loop

    written = {"intrinsics": write_text_atomic(out_dir / "intrinsics.json", camera.to_json() + "\n")}
    written["timestamps"] = write_text_atomic(out_dir / "timestamps.txt",
                                              "".join(f"{i / fps:.9f}\n" for i in range(F)))
    keep = set(names)
    for p in out_dir.glob("frame_*.png"):
        if re.fullmatch(r"frame_\d{5,}\.png", p.name) and p.name not in keep:
            p.unlink()
    n_cam = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    p_cam = transform(T, np.array([[0.0, 0.0, floor_z]]))[0]
    truth = {
        "format": TRUTH_FORMAT, "version": TRUTH_VERSION,
        "units": "metres, radians, seconds; joints in the camera frame (OpenCV: x right, y down, z forward)",
        "fps": fps, "n_frames": F,
        "camera": json.loads(camera.to_json()),
        "camera_from_model": T.tolist(),
        "distance_m": distance, "camera_height_m": float(camera_height),
        "floor_z_model": floor_z,
        "floor_plane_camera": [*map(float, n_cam), float(-n_cam @ p_cam)],
        "vertical_shift_m": lift,
        "noise": {"model": noise, "parameters": NOISE_MODELS[noise], "seed": _jsonable(seed)},
        "scene": [name for name, _, _ in extra], "labels": LABELS,
        "body": provenance or {},
        "height_m": float(rest[:, 2].max() - floor_z),
        "bone_names": list(model.bone_names),
        "joints_note": "posed bone heads (the joint each bone turns about)",
        "dof_layout": ["translation_x", "translation_y", "translation_z"]
                      + [f"{model.bone_names[b]}.{'xyz'[a]}" for b, a in zip(model.dofs.bone, model.dofs.axis)],
        "frames": records,
    }
    written["truth"] = write_text_atomic(out_dir / "truth.json", json.dumps(truth, indent=1) + "\n")
    seconds = time.perf_counter() - t_start
    if missing:
        _log(f"warning: the body is outside the image in {len(missing)} of {F} frames (first: {missing[0]})")
    if cut:
        sides = sorted({side for _, ss in cut for side in ss})
        _log(f"warning: the body touches the {'/'.join(sides)} image border in {len(cut)} of {F} frames "
             f"(first: {cut[0][0]}); move the camera back (distance) or change its height")
    summary = {
        "out": str(out_dir), "frames": F, "fps": fps, "size": [camera.width, camera.height],
        "noise": noise, "distance_m": distance, "vertical_shift_m": round(lift, 4),
        "frames_body_missing": len(missing), "frames_body_at_border": len(cut),
        "borders_touched": sorted({side for _, ss in cut for side in ss}),
        "seconds": round(seconds, 3), "render_fps": round(F / loop, 2) if loop > 0 else None,
        "ms_per_frame": {k: round(1000 * v / F, 2) for k, v in timing.items()},
    }
    _log(f"sequence: {F} frames {camera.width}x{camera.height} rendered at {summary['render_fps']} fps "
         f"(pose {summary['ms_per_frame']['pose']} ms, render {summary['ms_per_frame']['render']} ms, "
         f"noise {summary['ms_per_frame']['noise']} ms, write {summary['ms_per_frame']['write']} ms per frame) "
         f"-> {out_dir}")
    return summary


def _jsonable(x):
    try:
        return json.loads(json.dumps(x))
    except TypeError:
        return repr(x)


def read_truth(path: str | Path) -> dict:
    """truth.json of a synthetic sequence (a folder or the file), with 'camera_from_model' (4, 4),
    'poses' (F, 3 + D) and 'joints' (F, B, 3) (camera frame) added as arrays."""
    from ..io.files import read_document

    path = Path(path)
    if path.is_dir():
        path = path / "truth.json"
    doc = read_document(path, "sequence truth file", TRUTH_FORMAT, TRUTH_VERSION, version_key="version")
    try:
        bones = doc["bone_names"]
        doc["camera_from_model"] = np.asarray(doc["camera_from_model"], dtype=np.float64).reshape(4, 4)
        doc["poses"] = np.array([f["pose"] for f in doc["frames"]], dtype=np.float64)
        doc["joints"] = np.array([[f["joints"][b] for b in bones] for f in doc["frames"]],
                                 dtype=np.float64).reshape(len(doc["frames"]), len(bones), 3)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(path, f"incomplete sequence truth file ({e})") from e
    return doc


# --------------------------------------------------------------------------------------------
# motion: resampling and placing


def resample_indices(n_src: int, src_fps: float, fps: float, max_frames: int | None = None):
    """For output frames at times j / fps covering the source (n_src frames at src_fps): the
    fractional source positions (F,) and their nearest source frames (F,) (ties round up)."""
    if n_src < 1:
        raise ValueError("no source frames")
    last = (n_src - 1) / src_fps
    n = int(math.floor(last * fps + 1e-6)) + 1
    if max_frames is not None:
        n = min(n, int(max_frames))
    pos = np.minimum(np.arange(n) * (src_fps / fps), n_src - 1)
    return pos, np.minimum(np.floor(pos + 0.5 + 1e-9).astype(np.int64), n_src - 1)


def resample_poses(poses: np.ndarray, src_fps: float, fps: float, max_frames: int | None = None) -> np.ndarray:
    """Poses (F', 3 + D) at `fps` from poses (F, 3 + D) at `src_fps`: the root translation is
    interpolated linearly, the angles are those of the nearest source frame (interpolating Euler
    angles component-wise is not a rotation interpolation, and at 120 -> 30 fps the nearest frame
    is exact)."""
    poses = np.asarray(poses, dtype=np.float64)
    pos, near = resample_indices(len(poses), src_fps, fps, max_frames)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, len(poses) - 1)
    w = (pos - lo)[:, None]
    out = poses[near].copy()
    out[:, :3] = (1 - w) * poses[lo, :3] + w * poses[hi, :3]
    return out


def place_motion(model, rest: np.ndarray, poses: np.ndarray, turn: float = 0.0) -> tuple[np.ndarray, float]:
    """The motion turned about the vertical through the first frame's root so that the first
    frame faces the camera (-Y) and then by `turn` degrees more (counter-clockwise seen from
    above: 90 faces the person's first frame towards +X, the image's right), and moved
    horizontally so that the first frame's root translation is zero in x and y (the root joint
    where the rest body's is, at the model origin in front of the camera). Returns (poses, the yaw
    removed in radians). Heights are untouched.

    The facing of a frame is the root's rotation applied to -Y, projected on the floor. The yaw is
    removed from the root's first (vertical) DOF, and that angle is unwrapped across frames so it
    stays continuous; a root with another DOF layout is turned frame by frame instead."""
    from ..body.poses import local_rotation, turn as turn_bone

    poses = np.array(poses, dtype=np.float64)
    root = int(np.flatnonzero(model.parents < 0)[0])
    root_name = model.bone_names[root]
    head = np.asarray(model.regressor[root] @ np.asarray(rest, dtype=np.float64)).ravel()
    f = local_rotation(model, poses[0], root_name) @ np.array([0.0, -1.0, 0.0])
    psi = math.atan2(f[0], -f[1]) if math.hypot(f[0], f[1]) > 1e-6 else 0.0
    angle = math.radians(float(turn)) - psi
    c, s = math.cos(angle), math.sin(angle)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    h = head + poses[:, :3]                          # root head positions (F, 3)
    h = (h - h[0]) @ Rz.T + h[0]
    poses[:, :3] = h - head
    poses[:, :2] -= poses[0, :2]
    ks = np.flatnonzero(model.dofs.bone == root)
    if len(ks) and np.allclose(model.dofs.axes[ks[0]], [0.0, 0.0, 1.0], atol=1e-9):
        col = 3 + ks[0]
        poses[:, col] = np.unwrap(poses[:, col] + angle)
    elif abs(angle) > 0:
        for i in range(len(poses)):
            turn_bone(model, poses[i], root_name, np.array([0.0, 0.0, 1.0]), math.degrees(angle))
    return poses, psi


def _retarget_bvh(bvh, model, shape, fps: float, max_frames: int | None):
    """(poses (F, 3 + D) at fps, info) from a BVH file via core.body.retarget, retargeting only the
    frames the resampling picks; the root translation is interpolated from the BVH root positions."""
    try:
        from ..io.bvh import read_bvh
        from ..body.retarget import retarget
    except ImportError as e:
        raise InputError(bvh, f"BVH motion needs core.body.retarget / core.io.bvh, not available in this build "
                              f"({e}); pass poses instead") from e
    motion = read_bvh(bvh)
    if motion.n_frames == 0:
        raise InputError(bvh, "the BVH file has no motion frames")
    # Does the file start with the MotionBuilder conversion's added T-pose? Ask retarget itself,
    # on the first two frames only (closed form, no refinement).
    first = 0
    if motion.n_frames > 1:
        probe = retarget(replace(motion, motion=motion.motion[:2]), model, shape, iterations=0)
        first = 1 if probe.skipped_tpose else 0
    n_src = motion.n_frames - first
    pos, near = resample_indices(n_src, motion.fps, fps, max_frames)
    unique, inverse = np.unique(near + first, return_inverse=True)
    r = retarget(motion, model, shape, frames=unique)
    poses = r.poses[inverse].copy()
    # linear interpolation of the root translation between the BVH frames around each time
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, n_src - 1)
    w = (pos - lo)[:, None]
    root = motion.root_positions()
    p_interp = (1 - w) * root[lo + first] + w * root[hi + first]
    poses[:, :3] += r.scale * (p_interp - root[near + first]) @ np.asarray(r.axes).T
    info = {"file": str(bvh), "bvh_fps": round(motion.fps, 4), "bvh_frames": motion.n_frames,
            "skipped_tpose": bool(first), "convention": r.convention, "scale_m_per_unit": r.scale,
            "bvh_frame_index": [int(k) for k in near + first],
            "joint_error_mm_mean": round(float(np.mean(r.joint_error_mm)), 2),
            "unmatched_model_bones": list(r.unmatched_model)}
    return poses, info


def parse_size(text: str) -> tuple[int, int]:
    """(width, height) from 'WxH' (e.g. '320x240'), for --size."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) < 8 or int(m.group(2)) < 8:
        raise InputError(None, f"size {text!r} must be WIDTHxHEIGHT in pixels, at least 8x8 (e.g. 320x240)")
    return int(m.group(1)), int(m.group(2))


def synth_sequence_command(bvh=None, poses=None, shape_seed=None, person=None, fps: float = DEFAULT_FPS,
                           noise: str = "kinect1", camera="kinect1", width: int | None = None,
                           height: int | None = None, distance: float = DEFAULT_DISTANCE,
                           frames: int | None = None, out_dir="synth_sequence", seed: int = 0,
                           model=None, sampler=None, camera_height: float = DEFAULT_CAMERA_HEIGHT,
                           poses_fps: float | None = None, place: bool = True, turn: float = 0.0,
                           progress=None,
                           model_path=None) -> dict:
    """`python -m core synth-sequence`: a motion (a BVH file, retargeted, or a poses array
    (F, 3 + D) / .npy at `poses_fps`, default `fps`) on a known body (held-out MakeHuman body
    `shape_seed`, default 0, or the rest mesh of `person` (person.json)), resampled to `fps`
    (nearest frame for the angles, linear for the root translation), placed in front of the camera
    facing it (`place_motion`; `turn` degrees more, e.g. 90 to walk across the image), at most
    `frames` frames, rendered by `render_sequence` into out_dir. `camera` is a preset name or a
    Camera; width/height resample it (Camera.resized).
    Returns a JSON-able summary."""
    if (bvh is None) == (poses is None):
        raise InputError(None, "give exactly one motion: a BVH file (--bvh) or poses")
    if shape_seed is not None and person is not None:
        raise InputError(None, "give either a held-out body (--shape-seed) or a person (--person), not both")
    if frames is not None and (isinstance(frames, bool) or int(frames) != frames or frames < 1):
        raise InputError(None, f"frames must be a whole number >= 1, got {frames!r}")
    fps = float(fps)
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise InputError(None, f"frame rate {fps} is outside {MIN_FPS:g} - {MAX_FPS:g} fps")
    cam = camera if isinstance(camera, Camera) else Camera.preset(camera)
    camera_name = None if isinstance(camera, Camera) else str(camera)
    if width or height:
        try:
            cam = cam.resized(width, height)
        except (ValueError, TypeError, ZeroDivisionError) as e:
            raise InputError(None, f"cannot resample the camera to {width}x{height}: {e}") from e
    from .render import _check_distance, _noise_params

    _noise_params(noise)
    _check_distance(distance)
    t0 = time.perf_counter()
    if model is None:
        from ..body.model import DEFAULT_MODEL, load_model

        model_path = model_path or DEFAULT_MODEL
        model = load_model(model_path)

    if person is not None:
        from ..body.person import load_person

        p = load_person(person, model, model_path)
        shape = p.shape
        rest = model.rest_vertices(shape)
        provenance = {"source": "person", "path": str(person), "shape": [float(x) for x in shape]}
    else:
        key = 0 if shape_seed is None else shape_seed
        if isinstance(key, bool) or int(key) != key or key < 0:
            raise InputError(None, f"shape seed must be a whole number >= 0, got {shape_seed!r}")
        if sampler is None:
            from ..body.makehuman import BodySampler

            sampler = BodySampler()
        params, verts = sampler.heldout(int(key))
        rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
        shape = model.project(rest)
        provenance = {"source": "makehuman.BodySampler.heldout", "key": int(key),
                      "params": {n: float(v) for n, v in zip(sampler.param_names, params)}}

    motion_info: dict
    if bvh is not None:
        motion, motion_info = _retarget_bvh(Path(bvh), model, shape, fps, frames)
    else:
        where = None
        if isinstance(poses, (str, Path)):
            where = Path(poses)
            from ..io.depth import _load_array

            if not where.is_file():
                raise InputError(where, "poses file not found")
            poses = _load_array(where, key="poses")
        arr = np.asarray(poses, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != model.dofs.size or len(arr) == 0 or not np.all(np.isfinite(arr)):
            raise InputError(where, f"poses must be finite numbers of shape (frames, {model.dofs.size}), "
                                    f"got {arr.shape}")
        src = fps if poses_fps is None else float(poses_fps)
        motion = resample_poses(arr, src, fps, frames)
        motion_info = {"file": None if where is None else str(where), "poses_fps": src,
                       "source_frames": len(arr)}
    yaw = 0.0
    if place:
        motion, yaw = place_motion(model, rest, motion, turn)
    motion_info.update({"placed": bool(place), "yaw_removed_deg": round(math.degrees(yaw), 3),
                        "turn_deg": float(turn) if place else None,
                        "resampling": "nearest frame for angles, linear for the root translation"})
    provenance.update({"camera": camera_name or "custom", "seed": int(seed), "motion": motion_info})
    summary = render_sequence(model, rest, motion, cam, out_dir, fps=fps, distance=distance,
                              camera_height=camera_height, noise=noise, seed=int(seed), floor=True,
                              progress=progress, provenance=provenance)
    summary.update({"camera": camera_name or "custom", "motion": {k: v for k, v in motion_info.items()
                                                                   if k != "bvh_frame_index"},
                    "body": {k: v for k, v in provenance.items() if k in ("source", "key", "path")},
                    "height_m": round(float(rest[:, 2].max() - rest[:, 2].min()), 4),
                    "total_seconds": round(time.perf_counter() - t0, 2)})
    return summary
