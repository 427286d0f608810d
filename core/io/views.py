"""One depth view from a file: a depth image or a point cloud, as an organized grid of points.

The fit segments and aligns a view from an organized grid (H, W, 3) of camera-frame points
(metres) with its camera. Each input gives one:
- a depth image (16-bit PNG, .npy, .npz): unprojected with the given camera (a camera with lens
  distortion: the image resampled first into the ideal pinhole image, whose camera the view has);
- an organized point cloud (a PCD with HEIGHT > 1, e.g. a Kinect frame): used as it is, with the
  pinhole camera estimated from its points (organized clouds carry points, not intrinsics);
- an unorganized cloud (PLY, PCD with HEIGHT 1, XYZ), in the depth camera's frame (OpenCV: x
  right, y down, z forward, metres): rendered into a grid, each pixel keeping its nearest point,
  with a camera chosen from the cloud (its pixel pitch the points' angular spacing) unless one is
  given.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .camera import Camera
from .depth import DEPTH_SUFFIXES, estimate_intrinsics, read_depth, read_point_cloud

VIEW_CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")

# A depth camera's view of a person holds tens of thousands of points; below this a cloud is a
# fragment or heavily decimated, too sparse to render into a grid the segmentation can follow.
MIN_CLOUD_POINTS = 2000
# The chosen camera's largest side (pixels): bounds memory for very dense clouds.
MAX_RENDER_SIDE = 1280
# Blank margin around a rendered cloud, as a fraction of its extent: more than the segmentation's
# blank-rim rule (8 % of the image), so that a cloud's own edge is not taken for the image border
# cutting the person (a cloud does not record where the sensor's border was).
RENDER_MARGIN = 0.15


@dataclass
class GridView:
    """points (H, W, 3) camera frame, metres (0 where invalid); valid (H, W) bool; camera: the
    pinhole camera of the grid; kind: 'depth', 'organized' or 'cloud' (rendered)."""

    points: np.ndarray
    valid: np.ndarray
    camera: Camera
    kind: str


def read_view(path: str | Path, camera: Camera, cloud_camera: Camera | None = None) -> GridView:
    """The view in `path`: a depth image read with `camera`, or a point cloud (.ply, .pcd, .xyz).
    cloud_camera: the camera to render an unorganized cloud with (None: chosen from the cloud);
    organized clouds use the camera of their own points."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIEW_CLOUD_SUFFIXES:
        if suffix not in DEPTH_SUFFIXES and path.is_file():
            raise InputError(path, f"unsupported depth image format {path.suffix!r} (use a 16-bit PNG, .npy "
                                   f"or .npz, or a point cloud: {', '.join(VIEW_CLOUD_SUFFIXES)})")
        depth = read_depth(path, camera)
        if camera.distorted:
            # the fit computes with fx, fy, cx, cy: hand it the ideal pinhole image of the lens
            from .camera import undistort_depth

            depth, camera = undistort_depth(camera, depth), camera.pinhole()
        return GridView(camera.unproject(depth), depth > 0, camera, "depth")
    cloud = read_point_cloud(path)
    if cloud.grid is not None:
        points, valid = cloud.as_grid()
        valid &= points[..., 2] > 0
        try:
            cam = estimate_intrinsics(points, valid)
        except ValueError:
            raise InputError(path, f"organized cloud with {int(valid.sum())} valid points: too few for a view") from None
        return GridView(points, valid, cam, "organized")
    points = cloud.points
    if len(points) < MIN_CLOUD_POINTS:
        raise InputError(path, f"{len(points)} points: too few for a view of a person (need at least "
                               f"{MIN_CLOUD_POINTS}; a depth camera's view holds tens of thousands)")
    ahead = points[:, 2] > 0
    if ahead.mean() < 0.5:
        raise InputError(path, f"{int((~ahead).sum())} of {len(points)} points have z <= 0: a view's cloud must be "
                               f"in the depth camera's frame (x right, y down, z forward, metres)")
    points = points[ahead]
    # a cloud's points are already where they are: its grid is the pinhole camera's, lens or not
    cam = cloud_camera.pinhole() if cloud_camera is not None else camera_for_cloud(points)
    grid, valid = render_points(points, cam)
    if valid.sum() < MIN_CLOUD_POINTS:
        raise InputError(path, f"only {int(valid.sum())} of its {len(points)} points fall inside the camera's "
                               f"{cam.width}x{cam.height} image: is the cloud in that camera's frame?")
    return GridView(grid, valid, cam, "cloud")


def camera_for_cloud(points: np.ndarray) -> Camera:
    """A pinhole camera at the origin looking down +z that sees all of `points` (N, 3), z > 0:
    its focal length (pixels) is the inverse of the points' median angular spacing, so that
    neighbouring points fall in neighbouring pixels (a back-projected depth image gives back its
    own focal length), and the image is the cloud's extent plus a blank margin."""
    from scipy.spatial import cKDTree

    a = points[:, :2] / points[:, 2:3]               # tangents of the viewing angles
    tree = cKDTree(a)
    sample = a[np.random.default_rng(0).choice(len(a), min(len(a), 20000), replace=False)]
    spacing = float(np.median(tree.query(sample, k=2)[0][:, 1]))
    lo, hi = a.min(axis=0), a.max(axis=0)
    extent = np.maximum(hi - lo, 1e-6) * (1 + 2 * RENDER_MARGIN)
    f = 1.0 / max(spacing, 1e-6)
    f = min(f, (MAX_RENDER_SIDE - 1) / float(extent.max()))
    W, H = (int(np.ceil(e * f)) + 1 for e in extent)
    cx, cy = (RENDER_MARGIN * (hi - lo) - lo) * f
    return Camera(W, H, f, f, float(cx), float(cy))


def render_points(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) (camera frame, z > 0) into the camera's grid: (H, W, 3) with each pixel's
    nearest point (0 where none) and the (H, W) mask of pixels that received one."""
    uv = np.rint(camera.project(points)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    pts, uv = points[inside], uv[inside]
    pixel = uv[:, 1] * camera.width + uv[:, 0]
    order = np.lexsort((pts[:, 2], pixel))           # by pixel, nearest first
    first = np.unique(pixel[order], return_index=True)[1]
    keep = order[first]
    grid = np.zeros((camera.height * camera.width, 3))
    grid[pixel[keep]] = pts[keep]
    valid = np.zeros(camera.height * camera.width, bool)
    valid[pixel[keep]] = True
    return grid.reshape(camera.height, camera.width, 3), valid.reshape(camera.height, camera.width)


# --- which camera a view is read with, and what person.json records of it -------------------

DEFAULT_PRESET = "kinect1"


@dataclass(frozen=True)
class ViewCameras:
    """The cameras personalize reads its views with. depth: the camera of depth images (the
    intrinsics file, else the preset, else DEFAULT_PRESET); cloud: the camera an unorganized
    cloud is rendered with (the intrinsics or preset the user gave; None: chosen from the cloud);
    given: what the user gave ('preset:NAME', an intrinsics path, or None)."""

    depth: Camera
    cloud: Camera | None
    given: str | None

    def source(self, used: Camera) -> str:
        """Where the camera a view was read with (`GridView.camera`) came from: the intrinsics or
        preset given (or the default preset, for a depth image), else 'cloud' (chosen from an
        unorganized cloud's points, or estimated from an organized cloud's)."""
        if used == self.depth or used == self.depth.pinhole():
            # (a depth image read through a distorted lens is a view of its pinhole camera)
            return self.given or f"preset:{DEFAULT_PRESET}"
        return "cloud"


def view_cameras(intrinsics: str | Path | None = None, preset: str | None = None) -> ViewCameras:
    """The one rule of which camera a view uses: an intrinsics JSON wins, then a preset name
    (core.io.camera.PRESETS); both apply to depth images and unorganized clouds alike. With
    neither, depth images use DEFAULT_PRESET and unorganized clouds a camera chosen from the cloud.
    Organized clouds always use the camera of their own points (see `read_view`)."""
    from .camera import load_intrinsics

    if intrinsics:
        cam = load_intrinsics(intrinsics)
        return ViewCameras(cam, cam, str(intrinsics))
    if preset:
        cam = Camera.preset(preset)
        return ViewCameras(cam, cam, f"preset:{preset}")
    return ViewCameras(Camera.preset(DEFAULT_PRESET), None, None)


def camera_record(camera: Camera, source: str) -> dict:
    """A view's camera as person.json's `inputs.cameras.<view>` records it: {"source": where it
    came from (see `ViewCameras.source`), "width", "height", "fx", "fy", "cx", "cy" (pixels),
    "depth_scale" (m per unit), and the lens fields of a distorted camera (`Camera.record`)}."""
    return {"source": source, **camera.record()}


def find_input(path, *bases) -> Path | None:
    """An existing file for a path stored in a document (person.json's inputs, track.json's
    sequence): as given, else relative to each base folder, else its name in a base folder
    (the document moved with its inputs); None when none exists."""
    if not path:
        return None
    p = Path(path)
    if p.exists():
        return p
    for b in bases:
        for q in (Path(b) / p, Path(b) / p.name):
            if q.exists():
                return q
    return None


def recorded_view_cameras(inputs: dict, view: str, bases=(), camera=None) -> ViewCameras | None:
    """The cameras to read `view` of a person.json's `inputs` with, as personalize read it.
    camera: a Camera or intrinsics JSON path given by the caller, used instead of the record.
    Else the view's recorded camera (`inputs["cameras"][view]`), used for a depth image and an
    unorganized cloud alike (a camera chosen from a cloud renders it again the same way); else,
    in person.json files without it, `inputs["intrinsics"]` by the rule of `view_cameras` (a
    'preset:NAME' there was the default: an unorganized cloud had a camera chosen from it).
    None when the recorded intrinsics file cannot be found (relative paths are tried against
    `bases`, see `find_input`)."""
    from .camera import load_intrinsics

    if camera is not None:
        cam = camera if isinstance(camera, Camera) else load_intrinsics(camera)
        return ViewCameras(cam, cam, str(camera) if not isinstance(camera, Camera) else None)
    rec = (inputs.get("cameras") or {}).get(view)
    if isinstance(rec, dict):
        try:
            cam = Camera(**{k: rec[k] for k in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale")})
        except (KeyError, TypeError, ValueError):
            cam = None
        if cam is not None:
            lens = _recorded_lens(rec.get("source"), cam, bases)
            return ViewCameras(lens, lens, rec.get("source"))
    intr = inputs.get("intrinsics")
    if isinstance(intr, str) and intr.startswith("preset:"):
        return ViewCameras(Camera.preset(intr.split(":", 1)[1]), None, intr)
    if intr:
        found = find_input(intr, *bases)
        return view_cameras(found) if found is not None else None
    return view_cameras()


def _recorded_lens(source, cam: Camera, bases) -> Camera:
    """The camera a view recorded as `cam` (its pinhole camera) was read with: the intrinsics file
    `source` when it still has that pinhole camera with a lens distortion (person.json records the
    pinhole camera of the view), else `cam`."""
    from .camera import load_intrinsics

    if not source or str(source).startswith("preset:") or source == "cloud":
        return cam
    found = find_input(source, *bases)
    if found is None or found.suffix.lower() != ".json":
        return cam
    try:
        lens = load_intrinsics(found)
    except InputError:
        return cam
    return lens if lens.distorted and lens.pinhole() == cam else cam
