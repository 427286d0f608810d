"""Depth images and point clouds at the edge of the core: files in, plain arrays out.

Depth images are (H, W) float64 in metres, 0 = no reading. Depth PNGs are 16-bit unsigned
single-channel, in depth units of `Camera.depth_scale` metres (0.001: millimetres), 0 = no reading.
Point clouds are `Cloud`s: points (N, 3) float64 in metres; organized clouds (a PCD with HEIGHT > 1,
or an (H, W, 3) .npy) keep their grid, with NaN rows for the pixels without a reading.

Every problem with a file raises `InputError(path, problem)`; nothing is ever unpickled.
"""
from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera
from ..errors import InputError
from .files import NUMPY_FILE_ERRORS, atomic_path, file_kind

DEPTH_SUFFIXES = (".png", ".npy", ".npz")
CLOUD_SUFFIXES = (".pcd", ".ply", ".obj", ".npy", ".xyz")
SCAN_MESH_SUFFIXES = (".obj", ".ply", ".gltf", ".glb")

# Plausibility of depth readings (metres): beyond these the units are probably wrong.
MAX_PLAUSIBLE_DEPTH = 20.0
MIN_PLAUSIBLE_MEDIAN = 0.2


# --- depth images ------------------------------------------------------------------------------

def read_depth(path: str | Path, camera: Camera | None = None) -> np.ndarray:
    """Depth image (H, W) float64 in metres, 0 = no reading, from a 16-bit PNG, .npy or .npz.

    Integer data (PNG, integer arrays) are depth units, multiplied by `camera.depth_scale`
    (0.001 without a camera); float arrays are metres. A .npz holds the key "depth" or a single
    array. NaN/inf pixels become 0. With a camera, the size must match its intrinsics.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "depth file not found" if not path.exists() else "not a file")
    scale = camera.depth_scale if camera is not None else 0.001
    suffix = path.suffix.lower()
    if suffix == ".png":
        raw = read_png16(path)
    elif suffix in (".npy", ".npz"):
        raw = load_array(path, key="depth")
    else:
        raise InputError(path, f"unsupported depth image format {path.suffix!r} "
                               f"(use a 16-bit PNG, .npy or .npz)")
    return check_depth(raw, path, camera, scale)


# Largest depth image accepted (pixels): Azure Kinect's WFOV is 1024 x 1024; 4096 x 4096 leaves
# room for any sensor while refusing headers that would make PIL allocate gigabytes.
MAX_PIXELS = 4096 * 4096


def read_png16(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    with open(path, "rb") as f:
        head = f.read(33)
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        raise InputError(path, f"not a PNG file (it is {file_kind(path)}); expected a 16-bit depth PNG")
    if len(head) == 33 and head[12:16] == b"IHDR":
        width, height = struct.unpack(">II", head[16:24])
        if width * height > MAX_PIXELS:
            raise InputError(path, f"corrupt PNG header: {width}x{height} pixels is not a depth image "
                                   f"(at most {MAX_PIXELS} pixels)")
    try:
        with Image.open(path) as img:
            mode = img.mode
            if mode not in ("I;16", "I;16B", "I;16L", "I"):
                kind = {"L": "an 8-bit grey", "LA": "an 8-bit grey+alpha", "1": "a 1-bit",
                        "P": "a palette (8-bit)", "RGB": "an RGB colour",
                        "RGBA": "an RGBA colour"}.get(mode, f"a mode-{mode}")
                raise InputError(path, f"is {kind} PNG, not a depth image: depth PNGs are 16-bit "
                                       f"single-channel, in depth units (mm)")
            img.load()
            arr = np.array(img)
    except InputError:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError, struct.error, zlib.error,
            MemoryError, Image.DecompressionBombError) as e:
        raise InputError(path, f"truncated or corrupt PNG ({type(e).__name__}: {e})") from e
    if mode == "I" and arr.size and (arr.min() < 0 or arr.max() > 65535):
        raise InputError(path, "PNG values lie outside the 16-bit range")
    return arr


def load_array(path: Path, key: str) -> np.ndarray:
    """One array from a .npy, or from a .npz (`key`, or its only array); never unpickles."""
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic != b"\x93NUMPY" and not magic.startswith(b"PK"):
        raise InputError(path, f"not a readable NumPy file (it is {file_kind(path)}, not .npy/.npz data)")
    try:
        loaded = np.load(path, allow_pickle=False)
    except ValueError as e:
        if "pickle" in str(e).lower() or "object" in str(e).lower():
            raise InputError(path, "holds Python objects (pickled data); refusing to unpickle: "
                                   "save a plain numeric array") from e
        raise InputError(path, f"not a readable NumPy file: truncated or corrupt ({e})") from e
    except NUMPY_FILE_ERRORS as e:
        raise InputError(path, f"not a readable NumPy file: truncated or corrupt ({type(e).__name__}: {e})") from e
    if not isinstance(loaded, np.ndarray):  # an NpzFile
        with loaded:
            names = list(loaded.files)
            if key in names:
                name = key
            elif len(names) == 1:
                name = names[0]
            else:
                raise InputError(path, f"has arrays {names}; expected one named {key!r} or a single array")
            try:
                arr = loaded[name]
            except ValueError as e:
                if "pickle" in str(e).lower() or "object" in str(e).lower():
                    raise InputError(path, f"array {name!r} holds Python objects (pickled data); "
                                           f"refusing to unpickle") from e
                raise InputError(path, f"array {name!r} is unreadable ({e})") from e
            except NUMPY_FILE_ERRORS as e:
                raise InputError(path, f"array {name!r} is unreadable ({type(e).__name__}: {e})") from e
        return arr
    return loaded


def check_depth(raw: np.ndarray, path: Path, camera: Camera | None, scale: float) -> np.ndarray:
    if raw.dtype.kind not in "uif":
        raise InputError(path, f"depth must be numbers, got dtype {raw.dtype}")
    if raw.ndim != 2:
        raise InputError(path, f"a depth image is 2-D (H, W), got shape {raw.shape}")
    H, W = raw.shape
    if H == 0 or W == 0:
        raise InputError(path, f"empty depth image (shape {raw.shape})")
    if camera is not None and (W, H) != (camera.width, camera.height):
        raise InputError(path, f"depth image is {W}x{H} but the intrinsics are {camera.width}x{camera.height} "
                               f"(width x height)")
    integer = raw.dtype.kind in "ui"
    depth = raw.astype(np.float64) * scale if integer else raw.astype(np.float64)
    if raw.dtype.kind != "u":
        # (unsigned integers, a depth PNG's, are finite and never negative: a tracked sequence
        # reads one per frame, and these checks were a quarter of that)
        finite = np.isfinite(depth)
        if not finite.any():
            raise InputError(path, "every pixel is NaN or infinite: no depth readings")
        negative = finite & (depth < 0)
        if negative.any():
            raise InputError(path, f"{int(negative.sum())} pixels have negative depth (min "
                                   f"{depth[negative].min():.4g}); depth must be >= 0 (0 = no reading)")
        depth[~finite] = 0.0
    valid = depth > 0
    if not valid.any():
        raise InputError(path, "empty depth image: no pixel has a reading (all zero)")
    d = depth[valid]
    # the units check needs only a rough median: every 16th reading, unless that one fails it
    median, nearest = float(np.median(d[::16])), float(d.min())
    if median < 2 * MIN_PLAUSIBLE_MEDIAN or nearest > MAX_PLAUSIBLE_DEPTH:
        median = float(np.median(d))
    units = (f"depth units x depth_scale {scale:g} m" if integer else "float arrays are read as metres")
    if nearest > MAX_PLAUSIBLE_DEPTH:
        raise InputError(path, f"every reading is beyond {MAX_PLAUSIBLE_DEPTH:g} m (median {median:.4g} m): "
                               f"probably wrong units ({units}; millimetres stored as floats?)")
    if median < MIN_PLAUSIBLE_MEDIAN:
        raise InputError(path, f"median depth is {median:.4g} m, under {MIN_PLAUSIBLE_MEDIAN:g} m: probably "
                               f"wrong units ({units}; metres stored as integers, or a wrong depth_scale?)")
    return depth


def write_depth_png(path: str | Path, depth_m: np.ndarray, depth_scale: float = 0.001) -> Path:
    """Write a depth image (H, W) in metres as a 16-bit PNG in units of `depth_scale` m, atomically.

    0, negative and non-finite pixels are written as 0 (no reading); values are rounded to the
    nearest unit, and readings beyond 65535 units (65.5 m in mm) are clipped to 65535 silently
    (no warning: no depth camera measures that far, so it only affects garbage values).
    """
    from PIL import Image

    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth image must be 2-D (H, W), got shape {depth.shape}")
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError(f"depth_scale must be positive metres per unit, got {depth_scale}")
    units = np.where(np.isfinite(depth) & (depth > 0), depth / depth_scale, 0.0)
    units = np.clip(np.rint(units), 0, 65535).astype(np.uint16)
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(units).save(tmp, format="PNG")
    return Path(path)


# --- geometry on the depth grid --------------------------------------------------------------

def unproject(depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """Points (H, W, 3) in camera coordinates (m; OpenCV frame) of a depth image (H, W) in metres;
    pixels without a reading give (0, 0, 0)."""
    return camera.unproject(np.asarray(depth_m, dtype=np.float64))


def normals_from_depth(points_hw3: np.ndarray, valid_mask: np.ndarray | None = None,
                       jump_abs: float = 0.05, jump_rel: float = 0.03) -> np.ndarray:
    """Unit normals (H, W, 3) of an organized point grid (H, W, 3), facing the camera (n . p < 0).

    Tangents are central differences along u and v; where one side is invalid or lies across a
    depth jump (|dz| > max(jump_abs m, jump_rel * z)) the one-sided difference is used. Pixels that
    are invalid, or have no usable difference along u or v, get (0, 0, 0).
    """
    P = np.asarray(points_hw3, dtype=np.float64)
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"points must be (H, W, 3), got {P.shape}")
    valid = np.isfinite(P).all(axis=2) & (P[..., 2] > 0)
    if valid_mask is not None:
        valid &= np.asarray(valid_mask, dtype=bool)
    C = np.where(valid, np.moveaxis(P, 2, 0), 0.0)        # channels first (3, H, W): contiguous planes
    z = C[2]

    def tangent(axis: int) -> tuple[np.ndarray, np.ndarray]:
        # forward difference d_i = p_{i+1} - p_i along `axis` (1: v, 2: u); a pixel's tangent is the
        # sum of its usable forward and backward differences (central where both are usable)
        a0 = [slice(None)] * 3
        a1 = [slice(None)] * 3
        a0[axis], a1[axis] = slice(0, -1), slice(1, None)
        a0, a1 = tuple(a0), tuple(a1)
        d = C[a1] - C[a0]
        ok = valid[a0[1:]] & valid[a1[1:]]
        ok &= np.abs(d[2]) <= np.maximum(jump_abs, jump_rel * np.minimum(z[a0[1:]], z[a1[1:]]))
        d *= ok
        t = np.zeros_like(C)
        t[a0] += d
        t[a1] += d
        has = np.zeros(valid.shape, dtype=bool)
        has[a0[1:]] |= ok
        has[a1[1:]] |= ok
        return t, has

    tu, oku = tangent(2)
    tv, okv = tangent(1)
    n = np.stack([tu[1] * tv[2] - tu[2] * tv[1], tu[2] * tv[0] - tu[0] * tv[2], tu[0] * tv[1] - tu[1] * tv[0]])
    norm = np.sqrt((n * n).sum(axis=0))
    good = valid & oku & okv & (norm > 1e-12)
    scale = np.where(good, 1.0 / np.where(good, norm, 1.0), 0.0)
    scale *= np.where((n * C).sum(axis=0) > 0, -1.0, 1.0)   # face the camera: n . p < 0
    return np.moveaxis(n * scale, 0, 2).copy()


def estimate_intrinsics(points_hw3: np.ndarray, valid_mask: np.ndarray | None = None,
                        depth_scale: float = 0.001) -> Camera:
    """The pinhole Camera that produced an organized point grid (H, W, 3) (camera frame, metres),
    by least squares of u = fx x / z + cx and v = fy y / z + cy over its valid points.

    Organized PCDs carry points, not intrinsics; e.g. PCL's Kinect v1 frames give fx = fy = 525.
    """
    P = np.asarray(points_hw3, dtype=np.float64)
    H, W = P.shape[:2]
    ok = np.isfinite(P).all(axis=2) & (np.where(np.isfinite(P[..., 2]), P[..., 2], 0) > 0)
    if valid_mask is not None:
        ok &= np.asarray(valid_mask, dtype=bool)
    v, u = np.nonzero(ok)
    if len(u) < 10:
        raise ValueError("too few valid points to estimate intrinsics")
    q = P[ok]
    params = []
    for coord, pix in ((q[:, 0] / q[:, 2], u), (q[:, 1] / q[:, 2], v)):
        A = np.stack([coord, np.ones_like(coord)], axis=1)
        (f, c), *_ = np.linalg.lstsq(A, pix.astype(np.float64), rcond=None)
        params.append((float(f), float(c)))
    (fx, cx), (fy, cy) = params
    return Camera(W, H, fx, fy, cx, cy, depth_scale)


# --- point clouds ----------------------------------------------------------------------------

@dataclass
class Cloud:
    """A point cloud in metres. points (N, 3) float64; normals (N, 3) float64 or None.

    grid (H, W) for organized clouds: then N = H * W in row-major order (row v, column u) and the
    points without a reading are NaN. Unorganized clouds (grid None) hold finite points only.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    grid: tuple[int, int] | None = None

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: finite points."""
        return np.isfinite(self.points).all(axis=1)

    def as_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) points with 0 where invalid, and the (H, W) valid mask (organized clouds only)."""
        if self.grid is None:
            raise ValueError("not an organized cloud")
        H, W = self.grid
        valid = self.valid.reshape(H, W)
        P = np.where(valid[..., None], self.points.reshape(H, W, 3), 0.0)
        return P, valid


def read_point_cloud(path: str | Path) -> Cloud:
    """A point cloud (metres) from PCD (ascii/binary/binary_compressed), PLY (vertices), OBJ (`v`
    lines only; faces ignored), .npy ((N, 3), or (H, W, 3) organized) or .xyz (text, x y z per line,
    optionally followed by nx ny nz)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "point cloud file not found" if not path.exists() else "not a file")
    suffix = path.suffix.lower()
    readers = {".pcd": _read_pcd, ".ply": _read_ply_cloud, ".obj": _read_obj_points,
               ".npy": _read_npy_cloud, ".xyz": _read_xyz}
    if suffix not in readers:
        raise InputError(path, f"unsupported point cloud format {path.suffix!r} "
                               f"(use {', '.join(CLOUD_SUFFIXES)})")
    return _check_cloud(readers[suffix](path), path)


def _check_cloud(cloud: Cloud, path: Path) -> Cloud:
    pts = cloud.points
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(path, f"points must be (N, 3), got shape {pts.shape}")
    if len(pts) == 0:
        raise InputError(path, "empty point cloud (no points)")
    if cloud.normals is not None and cloud.normals.shape != pts.shape:
        raise InputError(path, f"{len(cloud.normals)} normals for {len(pts)} points")
    finite = np.isfinite(pts).all(axis=1)
    if cloud.grid is not None:
        # organized clouds: (0, 0, 0) is PCL's other way of saying "no reading"
        finite &= ~np.all(pts == 0, axis=1)
    if not finite.any():
        raise InputError(path, f"all {len(pts)} points are NaN/infinite (no valid point)")
    if cloud.grid is not None:
        pts = np.where(finite[:, None], pts, np.nan)
        normals = cloud.normals
        return Cloud(pts, normals, cloud.grid)
    if not finite.all():
        pts = pts[finite]
        normals = None if cloud.normals is None else cloud.normals[finite]
        return Cloud(pts, normals, None)
    return cloud


_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _pcd_header(path: Path) -> tuple[dict, int]:
    """Header fields (upper-case keys, lists of strings) and the byte offset of the data."""
    header: dict[str, list[str]] = {}
    with open(path, "rb") as f:
        offset = 0
        for _ in range(64):
            line = f.readline(4096)
            if not line:
                break
            offset += len(line)
            try:
                text = line.decode("ascii").strip()
            except UnicodeDecodeError:
                raise InputError(path, "not a PCD file (binary bytes in the header)") from None
            if not text or text.startswith("#"):
                continue
            key, *values = text.split()
            if key.upper() not in _PCD_KEYS:
                raise InputError(path, f"not a PCD file (unexpected header line {text[:60]!r})")
            header[key.upper()] = values
            if key.upper() == "DATA":
                return header, offset
    raise InputError(path, "not a PCD file (no DATA line in the header)")


def _read_pcd(path: Path) -> Cloud:
    from pypcd4 import PointCloud

    header, offset = _pcd_header(path)
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS", "DATA"):
        if key not in header:
            raise InputError(path, f"PCD header has no {key} line")
    fields = header["FIELDS"]
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise InputError(path, f"PCD has no {'/'.join(missing)} field (fields: {' '.join(fields)})")
    try:
        sizes = [int(s) for s in header["SIZE"]]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        width = int(header["WIDTH"][0])
        height = int(header.get("HEIGHT", ["1"])[0])
        points = int(header["POINTS"][0])
    except (ValueError, IndexError) as e:
        raise InputError(path, f"PCD header has a malformed number ({e})") from e
    if not (len(sizes) == len(counts) == len(header["TYPE"]) == len(fields)):
        raise InputError(path, "PCD header: FIELDS, SIZE, TYPE and COUNT have different lengths")
    if width * height != points:
        raise InputError(path, f"PCD header says WIDTH x HEIGHT = {width} x {height} = {width * height} "
                               f"but POINTS {points}")
    data = header["DATA"][0].lower() if header["DATA"] else ""
    row = sum(s * c for s, c in zip(sizes, counts))
    available = path.stat().st_size - offset
    if data == "binary" and available < points * row:
        raise InputError(path, f"truncated PCD: the header says {points} points ({points * row} bytes) but "
                               f"the file holds {available} bytes of data")
    if data == "binaryscompressed":        # a spelling some writers use
        data = "binary_compressed"
    if data == "binary_compressed":
        with open(path, "rb") as f:
            f.seek(offset)
            sizes_raw = f.read(8)
        if len(sizes_raw) < 8:
            raise InputError(path, "truncated PCD: no compressed data after the header")
        compressed, uncompressed = struct.unpack("<II", sizes_raw)
        if uncompressed != points * row:
            raise InputError(path, f"corrupt PCD: the header says {points} points ({points * row} bytes) but "
                                   f"the compressed block unpacks to {uncompressed} bytes")
        if available - 8 < compressed:
            raise InputError(path, f"truncated PCD: compressed block of {compressed} bytes, the file holds "
                                   f"{available - 8}")
    elif data not in ("ascii", "binary"):
        raise InputError(path, f"PCD DATA {data!r} is not ascii, binary or binary_compressed")
    try:
        pc = PointCloud.from_path(path)
        arr = np.atleast_1d(pc.pc_data)       # one ascii row (a file cut short) loads as a 0-d record
    except InputError:
        raise
    except Exception as e:  # pypcd4/pydantic/lzf raise many kinds on malformed files
        raise InputError(path, f"cannot read it as a PCD file ({type(e).__name__}: {e})") from e
    if len(arr) != points:
        raise InputError(path, f"truncated PCD: the header says {points} points, the data holds {len(arr)}")
    xyz = np.stack([np.asarray(arr[c], dtype=np.float64) for c in "xyz"], axis=1)
    normals = None
    if all(f"normal_{c}" in fields for c in "xyz"):
        normals = np.stack([np.asarray(arr[f"normal_{c}"], dtype=np.float64) for c in "xyz"], axis=1)
    grid = (height, width) if height > 1 else None
    return Cloud(xyz, normals, grid)


def _read_ply_cloud(path: Path) -> Cloud:
    v, _, n = _load_ply(path)
    return Cloud(v, n, None)


def _load_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Vertices, faces or None, vertex normals (only if stored in the file) or None."""
    from trimesh.exchange.ply import load_ply

    with open(path, "rb") as f:
        if f.read(3) != b"ply":
            raise InputError(path, f"not a PLY file (it is {file_kind(path)})")
        f.seek(0)
        try:
            d = load_ply(f)
        except Exception as e:  # trimesh raises many kinds on malformed files
            raise InputError(path, f"truncated or corrupt PLY ({type(e).__name__}: {e})") from e
    v = d.get("vertices")
    if v is None or len(v) == 0:
        raise InputError(path, "no vertices in this PLY")
    try:   # a damaged header can make rows of different lengths or of other types
        v = np.asarray(v, dtype=np.float64)
        faces = d.get("faces")
        faces = None if faces is None or len(faces) == 0 else np.asarray(faces, dtype=np.int64)
        n = d.get("vertex_normals")
        n = None if n is None or len(n) != len(v) else np.asarray(n, dtype=np.float64)
    except (ValueError, TypeError, OverflowError) as e:
        raise InputError(path, f"corrupt PLY: its vertex or face list is malformed ({e})") from e
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(path, f"corrupt PLY: vertices must be x y z, got shape {v.shape}")
    if faces is not None:
        if faces.ndim != 2 or faces.shape[1] < 3:
            raise InputError(path, f"corrupt PLY: faces must be lists of 3 or more vertices, got shape "
                                   f"{faces.shape}")
        if faces.min() < 0 or faces.max() >= len(v):
            raise InputError(path, f"corrupt PLY: a face refers to vertex {int(faces.max())}, the file "
                                   f"has {len(v)} vertices (0..{len(v) - 1})" if faces.min() >= 0 else
                                   f"corrupt PLY: a face refers to vertex {int(faces.min())}")
    return v, faces, n


_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)"


def _obj_rows(path: Path) -> tuple[np.ndarray, int, np.ndarray | None]:
    """`v` coordinates (N, 3), the number of `f` lines, and `vn` (N, 3) or None."""
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as e:
        raise InputError(path, "not a text OBJ file (binary content)") from e
    v_lines = re.findall(r"^v[ \t]+(.*)$", text, flags=re.M)
    vn_lines = re.findall(r"^vn[ \t]+(.*)$", text, flags=re.M)
    n_faces = len(re.findall(r"^f[ \t]", text, flags=re.M))

    def parse(lines: list[str], what: str) -> np.ndarray:
        out = np.empty((len(lines), 3))
        for i, line in enumerate(lines):   # OBJ lines vary (colours after xyz); parse each
            vals = line.split()
            try:
                out[i] = [float(x) for x in vals[:3]]
            except (ValueError, IndexError):
                raise InputError(path, f"malformed {what} line {i + 1}: {line[:60]!r}") from None
        return out

    v = parse(v_lines, "v")
    vn = parse(vn_lines, "vn") if vn_lines else None
    return v, n_faces, vn


def _read_obj_points(path: Path) -> Cloud:
    v, _, vn = _obj_rows(path)
    if len(v) == 0:
        raise InputError(path, "no `v` lines: not an OBJ point list")
    # a point list with one `vn` per `v` carries normals; otherwise `vn` belong to faces
    return Cloud(v, vn if vn is not None and len(vn) == len(v) else None, None)


def _read_npy_cloud(path: Path) -> Cloud:
    arr = load_array(path, key="points")
    if arr.dtype.kind not in "uif":
        raise InputError(path, f"points must be numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.shape[0] > 1:
        H, W = arr.shape[:2]
        return Cloud(arr.reshape(H * W, 3), None, (H, W))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(path, f"points must be (N, 3) (or an organized (H, W, 3)), got shape {arr.shape}")
    return Cloud(arr, None, None)


def _read_xyz(path: Path) -> Cloud:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise InputError(path, "not a text .xyz file (binary content)") from e
    rows = [ln.replace(",", " ").split() for ln in text.splitlines()]
    rows = [r for r in rows if r and not r[0].startswith(("#", "//"))]
    if not rows:
        raise InputError(path, "empty point cloud (no points)")
    ncol = len(rows[0])
    if ncol < 3 or any(len(r) != ncol for r in rows):
        bad = next((i for i, r in enumerate(rows) if len(r) != ncol), 0)
        raise InputError(path, f"each line must hold x y z [nx ny nz] with the same column count "
                               f"(data line {bad + 1} differs)")
    try:
        arr = np.array(rows, dtype=np.float64)
    except ValueError as e:
        raise InputError(path, f"not numbers ({e})") from e
    normals = arr[:, 3:6] if ncol >= 6 else None
    return Cloud(arr[:, :3], normals, None)


# --- scans (mesh or cloud) -------------------------------------------------------------------

def read_scan(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64, or faces None for a point cloud, of a full
    body scan: a mesh (OBJ/PLY/glTF/GLB, in the file's own coordinates; glTF scenes are flattened
    with their node transforms) or a point cloud (PCD/PLY/OBJ point list/.npy/.xyz)."""
    from .mesh import read_mesh

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "scan file not found" if not path.exists() else "not a file")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        v, n_faces, _ = _obj_rows(path)
        if n_faces:
            return read_mesh(path)
        cloud = _check_cloud(Cloud(v), path) if len(v) else None
        if cloud is None:
            raise InputError(path, "no `v` lines: neither a mesh nor a point list")
        return cloud.points, None
    if suffix == ".ply":
        v, faces, _ = _load_ply(path)
        if faces is not None:
            return read_mesh(path)
        return _check_cloud(Cloud(v), path).points, None
    if suffix in (".gltf", ".glb"):
        return read_mesh(path)
    if suffix in CLOUD_SUFFIXES:
        cloud = read_point_cloud(path)
        return cloud.points[cloud.valid], None
    raise InputError(path, f"unsupported scan format {path.suffix!r} (meshes: .obj .ply .gltf .glb; "
                           f"clouds: .pcd .ply .obj .npy .xyz)")
