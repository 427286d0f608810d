"""Recorded depth sequences, read lazily as a `Sequence` (the `core.io.frames.FrameSource` every
format shares); and `read_truth` for the truth.json beside a synthetic one.

`read_sequence` picks the reader from the path: a folder with `depth.txt` is a TUM RGB-D folder
(`core.io.tum`), a folder with `metadata.yaml` a ROS 2 bag and a `.bag` file a RealSense / ROS 1
bag (`core.io.bag`), an `.mkv` an Azure Kinect / Orbbec Femto recording (`core.io.mkv`); else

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

import re
import struct
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera, load_intrinsics
from .frames import FrameReader, Recording, stack_frame
from ..errors import InputError
from .files import NUMPY_FILE_ERRORS, data_lines, parse_time

DEFAULT_FPS = 30.0
MIN_FPS, MAX_FPS = 0.5, 2000.0       # plausible frame rates: outside them the time units are wrong
TRUTH_FORMAT = "scan_to_rig.sequence_truth"
TRUTH_VERSION = 1
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
IEND = b"IEND\xaeB`\x82"             # the IEND chunk type and its (fixed) CRC
_NUMBER = re.compile(r"(\d+)(?!.*\d)")
_DECIMAL_NAME = re.compile(r"^\d+\.\d+$")


# --------------------------------------------------------------------------------------------
# reading


@dataclass
class Sequence:
    """A depth sequence (a `core.io.frames.FrameSource`). frames: the PNG files in order (None for
    an .npz stack or a recording); camera: the intrinsics; timestamps (F,) seconds; fps: 1 / the
    median frame interval; notes: what was assumed or noticed while reading; reader: the frames
    of an .mkv or .bag recording. `frame(i)` decodes frame i as (H, W) float64 metres (0 = no
    reading); nothing else is decoded."""

    frames: list[Path] | None
    camera: Camera
    timestamps: np.ndarray
    fps: float
    notes: list[str] = field(default_factory=list)
    path: Path | None = None                     # the folder, the .npz or the recording
    numbers: np.ndarray | None = None            # frame numbers from the file names (folders)
    _stack: np.ndarray | None = field(default=None, repr=False)   # (F, H, W), memmap or array
    reader: FrameReader | None = field(default=None, repr=False)  # a recording's frames (.mkv, .bag)
    lens: Camera | None = None                   # the recorded camera with its lens distortion, if any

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
        """Depth (H, W) float64 metres of frame i (negative i counts from the end), as the pinhole
        `camera` sees it (undistorted through `lens` when there is one). A corrupt frame raises
        InputError naming its file."""
        depth = self._decoded(i)
        if self.lens is not None:
            from .camera import undistort_depth

            depth = undistort_depth(self.lens, depth)
        return depth

    def _decoded(self, i: int) -> np.ndarray:
        n = len(self)
        if not -n <= int(i) < n:
            raise IndexError(f"frame {i} of a {n}-frame sequence")
        i = int(i) % n
        if self.frames is not None:
            from .depth import read_png16

            path = self.frames[i]
            if not path.is_file():
                raise InputError(path, "depth frame has disappeared since the sequence was read")
            return _frame_depth(read_png16(path), path, self.camera)
        if self.reader is not None:
            return _frame_depth(self.reader.raw(i), f"{self.path} (frame {i})", self.camera)
        try:
            raw = stack_frame(self._stack, i)
        except (OSError, ValueError) as e:                    # a memmap of a file cut short
            raise InputError(self.path, f"frame {i} is unreadable ({e})") from e
        return _frame_depth(raw, f"{self.path} (frame {i})", self.camera)

    def iter_frames(self, start: int = 0, stop: int | None = None):
        """Yield (i, time, depth) for frames start..stop-1, decoding one at a time."""
        for i in range(start, len(self) if stop is None else min(stop, len(self))):
            yield i, float(self.timestamps[i]), self.frame(i)


def _frame_depth(raw: np.ndarray, where, camera: Camera) -> np.ndarray:
    from .depth import check_depth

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
    return check_depth(raw, where, camera, camera.depth_scale)


RECORDING_SUFFIXES = (".mkv", ".bag")
_KINDS = ("a folder of 16-bit depth PNGs, a TUM RGB-D folder (depth.txt), an .npz stack, an Azure Kinect "
          "/ Orbbec .mkv, a RealSense / ROS .bag or a ROS 2 bag folder")


def read_sequence(path: str | Path, camera: Camera | None = None) -> Sequence:
    """Read a depth sequence's metadata (see `_read_any`). A camera with lens distortion (a
    recording's calibration, an intrinsics.json with a distortion model, or the given camera) is
    kept as `Sequence.lens`: each frame is resampled into the ideal pinhole image of the same size
    (`core.io.camera.undistort_depth`) and `Sequence.camera` is that pinhole camera, so the fit and
    the tracker (which compute with fx, fy, cx, cy) need not know the lens."""
    seq = _read_any(path, camera)
    if seq.camera.distorted:
        seq.lens, seq.camera = seq.camera, seq.camera.pinhole()
        seq.notes.append(f"lens distortion ({seq.lens.distortion}) removed: each frame is resampled into the "
                         f"pinhole image of the same intrinsics")
    return seq


def _read_any(path: str | Path, camera: Camera | None = None) -> Sequence:
    """Read a depth sequence's metadata (see the module docstring): a folder of 16-bit PNG
    frames, a TUM RGB-D folder, an .npz stack, an .mkv or .bag recording or a ROS 2 bag folder.
    `camera` overrides the intrinsics on disk (a recording keeps its own depth units). Every
    problem (no frames, a missing or duplicated frame number, bad timestamps, frames of different
    sizes or of another size than the intrinsics, a corrupt or truncated file, a recording without
    a depth stream) is an InputError naming the file."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, f"depth sequence not found (expected {_KINDS})")
    if path.is_dir():
        from .tum import is_tum_folder, read_tum

        if is_tum_folder(path):
            return _from_recording(path, read_tum(path, camera))
        if (path / "metadata.yaml").is_file():
            from .bag import read_bag

            return _from_recording(path, read_bag(path, camera))
        return _read_folder(path, camera)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _read_stack(path, camera)
    if suffix == ".mkv":
        from .mkv import read_mkv

        return _from_recording(path, read_mkv(path, camera))
    if suffix == ".bag":
        from .bag import read_bag

        return _from_recording(path, read_bag(path, camera))
    raise InputError(path, f"not a depth sequence: expected {_KINDS}, got a {path.suffix or 'suffix-less'} file")


def npz_has(path, array: str) -> bool:
    """Whether the .npz at `path` holds an array named `array`, judged from its member names (an
    unreadable file holds none): `depth` marks a depth sequence stack, `fx` one with intrinsics."""
    try:
        with zipfile.ZipFile(path) as zf:
            return f"{array}.npy" in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def has_own_intrinsics(path) -> bool:
    """Whether the sequence at `path` carries its own camera, which a preset must not replace: a
    folder's intrinsics.json; a TUM folder's, or the benchmark camera its name gives; a stack's
    fx, fy, cx, cy or the intrinsics.json beside it; an .mkv's calibration attachment or a bag's
    camera_info (a recording without them is refused by its reader, which asks for intrinsics)."""
    p = Path(path)
    if p.is_dir():
        from .tum import benchmark_preset, is_tum_folder

        return ((p / "intrinsics.json").is_file() or (p / "metadata.yaml").is_file()
                or (is_tum_folder(p) and benchmark_preset(p) is not None))
    suffix = p.suffix.lower()
    if suffix in (".mkv", ".bag"):
        return True
    return (p.parent / "intrinsics.json").is_file() or (suffix == ".npz" and npz_has(p, "fx"))


def _from_recording(path: Path, rec: Recording) -> Sequence:
    """A Sequence over a recording reader's result, its times checked like a folder's."""
    notes = list(rec.notes)
    times = np.asarray(rec.timestamps, dtype=np.float64)
    if rec.frames is not None:
        W, H = _common_size(rec.frames)
        if (W, H) != (rec.camera.width, rec.camera.height):
            raise InputError(rec.frames[0], f"frames are {W}x{H} but the intrinsics are "
                                            f"{rec.camera.width}x{rec.camera.height} (width x height)")
        _check_times(times, path, lambda k: rec.frames[k].name)
    else:
        _check_times(times, path, lambda k: f"frame {k}")
    fps = _fps_of(times, notes)
    return Sequence(frames=rec.frames, camera=rec.camera, timestamps=times, fps=fps, notes=notes, path=path,
                    reader=rec.reader)


def png_header(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk, without decoding; a file
    that is not a PNG, or is cut short (no IEND chunk at its end), raises InputError."""
    from .files import file_kind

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
        raise InputError(path, f"not a PNG file (it is {file_kind(path)}); expected a 16-bit depth PNG")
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
    rows = data_lines(path, "timestamps")
    times = [parse_time(path, k, s, " (one number per line)") for k, s in rows]
    lines = [k for k, _ in rows]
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


def _common_size(frames: list[Path]) -> tuple[int, int]:
    """(width, height) shared by depth PNG files, from their headers (no decoding)."""
    sizes = np.array([_check_depth_png(p) for p in frames])
    values, counts = np.unique(sizes, axis=0, return_counts=True)
    if len(values) > 1:
        ref = values[np.argmax(counts)]
        k = int(np.flatnonzero(np.any(sizes != ref, axis=1))[0])
        first_ref = int(np.flatnonzero(np.all(sizes == ref, axis=1))[0])
        raise InputError(frames[k], f"frame is {sizes[k][0]}x{sizes[k][1]} but the other frames (e.g. "
                                    f"{frames[first_ref].name}) are {ref[0]}x{ref[1]}: all frames must "
                                    f"have one size")
    return int(sizes[0][0]), int(sizes[0][1])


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
    W, H = _common_size(frames)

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
            from .files import file_kind

            raise InputError(path, f"not an .npz file (it is {file_kind(path)})")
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




def read_truth(path: str | Path) -> dict:
    """truth.json of a synthetic sequence (a folder or the file), with 'camera_from_model' (4, 4),
    'poses' (F, 3 + D) and 'joints' (F, B, 3) (camera frame) added as arrays."""
    from .files import read_document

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

