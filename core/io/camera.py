"""Depth cameras: pinhole intrinsics (OpenCV frame: x right, y down, z forward) with an optional
lens distortion, presets, the intrinsics JSON file, and the rigid transform between the model frame
and a camera.

Intrinsics JSON: {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"}: pixels, and metres
per depth unit (0.001 for depth PNGs in millimetres); optionally "distortion" (a model name of
DISTORTION_MODELS), "coeffs" (its coefficients, unitless, for normalised image coordinates) and
"max_radius" (the normalised radius beyond which the model does not hold; 0 = no limit).

Lens distortion: a model maps an ideal (pinhole) normalised image point (x, y) = (X/Z, Y/Z) to
the distorted one the sensor records, pixel u = fx xd + cx, v = fy yd + cy.
- "brown-conrady": OpenCV's rational model, coeffs (k1, k2, p1, p2[, k3[, k4, k5, k6]]):
  r2 = x^2 + y^2, f = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3),
  xd = x f + 2 p1 x y + p2 (r2 + 2 x^2), yd = y f + p1 (r2 + 2 y^2) + 2 p2 x y.
  The Azure Kinect / Orbbec Femto calibration (their "Brown-Conrady") and ROS's plumb_bob and
  rational_polynomial are this model.
- "modified-brown-conrady": librealsense's (k1, k2, p1, p2, k3): the tangential terms act on the
  radially distorted point: xq = x f, yq = y f (f = 1 + k1 r2 + k2 r2^2 + k3 r2^3),
  xd = xq + 2 p1 xq yq + p2 (r2 + 2 xq^2), yd = yq + 2 p2 xq yq + p1 (r2 + 2 yq^2). librealsense
  projects with it for both its "Modified" and its "Inverse Brown Conrady" streams.
`project` distorts; `unproject` undistorts each pixel through a ray table made once per camera
(Newton's method on the model). The tracker and the fit compute with fx, fy, cx, cy directly, so
a recording from a distorted lens is resampled once per frame into the ideal pinhole image of the
same size (`undistort_depth`) and everything downstream sees `camera.pinhole()`.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError
from .files import read_json

# Typical factory intrinsics of the depth stream (pixels). Real units differ by a few pixels;
# pass the device's own file for the best fit.
PRESETS = {
    "kinect1": dict(width=640, height=480, fx=585.0, fy=585.0, cx=319.5, cy=239.5),    # Kinect v1 depth
    # Kinect v1 depth registered to the colour camera (OpenNI/PCL clouds, e.g. five_people.pcd)
    "kinect1-registered": dict(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5),
    "kinect2": dict(width=512, height=424, fx=365.5, fy=365.5, cx=255.5, cy=211.5),    # Kinect v2 ToF
    "azure": dict(width=640, height=576, fx=504.0, fy=504.0, cx=319.5, cy=287.5),      # Azure Kinect NFOV unbinned

    # Azure Kinect (and Orbbec Femto Bolt/Mega in Azure Kinect mode) depth modes. One unit's factory
    # calibration (normalised cx, cy, fx, fy = 0.51227, 0.49451, 0.49212, 0.49217 of its 1024 x 1024
    # sensor, as printed from calibration.json in panispani/3DReconstruct pointCloudGen/calib.md)
    # put through the SDK's mode table (core/io/mkv.py DEPTH_MODES): scale to 1024 (unbinned) or
    # 512 (2x2 binned), minus the crop offset and 0.5 px. Units differ by a few pixels; a
    # recording's calibration.json is always used instead.
    "azure-nfov-unbinned": dict(width=640, height=576, fx=503.93, fy=503.98, cx=332.06, cy=325.88),
    "azure-nfov-binned": dict(width=320, height=288, fx=251.96, fy=251.99, cx=165.78, cy=162.69),
    "azure-wfov-unbinned": dict(width=1024, height=1024, fx=503.93, fy=503.98, cx=524.06, cy=505.88),
    "azure-wfov-binned": dict(width=512, height=512, fx=251.96, fy=251.99, cx=261.78, cy=252.69),

    # Intel RealSense D435 / D455 depth (both 87 x 58 deg depth FOV, +-3 deg, in the D400 datasheet):
    # one unit's `rs-enumerate-devices -c` listing (realsense-ros issue 2788: FOV 89.97 x 58.99 deg):
    # 640x480 as listed; 1280x720 is its 640x360 mode (fx 320.17, pp 319.57, 177.02) scaled by 2;
    # 848x480 takes fx from its 848x100 mode (424.23, ppx 423.43) with the principal point row at
    # the image centre. Units differ by several pixels; a .bag's own camera_info is always used instead.
    **{f"{model}-{mode}": dict(intrinsics) for model in ("d435", "d455") for mode, intrinsics in (
        ("1280x720", dict(width=1280, height=720, fx=640.35, fy=640.35, cx=639.63, cy=354.53)),
        ("848x480", dict(width=848, height=480, fx=424.23, fy=424.23, cx=423.43, cy=239.5)),
        ("640x480", dict(width=640, height=480, fx=384.21, fy=384.21, cx=319.48, cy=236.35)))},
    # Intel RealSense D415 depth: nominal, from the datasheet's 65 x 40 deg (+-2 deg) depth FOV:
    # fx = fy = 640 / tan(32.5 deg) at 1280x720, principal point at the image centre; 848x480
    # scaled by 848/1280; 640x480 by 0.6 (the ratio of the 640x480 to the 1280x720 focal length on
    # the D435 unit above, assumed the same on the D415). Real units differ by tens of pixels: use
    # the recording's camera_info.
    "d415-1280x720": dict(width=1280, height=720, fx=1004.6, fy=1004.6, cx=639.5, cy=359.5),
    "d415-848x480": dict(width=848, height=480, fx=665.55, fy=665.55, cx=423.5, cy=239.5),
    "d415-640x480": dict(width=640, height=480, fx=602.76, fy=602.76, cx=319.5, cy=239.5),

    # TUM RGB-D benchmark (Sturm et al. 2012, "File Formats" page): the published colour-camera
    # calibration of each Freiburg Kinect (the depth images are registered to colour), depth PNGs
    # in 1/5000 m.
    "tum-fr1": dict(width=640, height=480, fx=517.3, fy=516.5, cx=318.6, cy=255.3, depth_scale=0.0002),
    "tum-fr2": dict(width=640, height=480, fx=520.9, fy=521.0, cx=325.1, cy=249.7, depth_scale=0.0002),
    "tum-fr3": dict(width=640, height=480, fx=535.4, fy=539.2, cx=320.1, cy=247.6, depth_scale=0.0002),
}


# lens distortion models (see the module docstring) and how many coefficients each takes
DISTORTION_MODELS = {"none": (0,), "brown-conrady": (4, 5, 8), "modified-brown-conrady": (5,)}


@dataclass(frozen=True)
class Camera:
    """Depth camera. width, height in pixels; fx, fy, cx, cy in pixels (principal point in pixel
    coordinates, pixel centres at integers); depth_scale metres per stored depth unit; distortion:
    a DISTORTION_MODELS name, coeffs its coefficients (unitless), max_radius the normalised image
    radius past which the lens model is not valid (0: no limit). Pinhole when distortion is
    "none" or every coefficient is 0."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001
    distortion: str = "none"
    coeffs: tuple = ()
    max_radius: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))
        problems = validate_intrinsics(asdict(self))
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def distorted(self) -> bool:
        """Whether the lens model moves any point (a model other than "none", a coefficient not 0)."""
        return self.distortion != "none" and any(c != 0.0 for c in self.coeffs)

    def pinhole(self) -> "Camera":
        """The ideal pinhole camera of the same size and intrinsics (distortion removed)."""
        return replace(self, distortion="none", coeffs=(), max_radius=0.0) if self.distortion != "none" \
            or self.coeffs or self.max_radius else self

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Distorted normalised image points (N, 2) of ideal ones (N, 2) (see the module docstring)."""
        return _distort(self.distortion, self.coeffs, np.asarray(xy, dtype=np.float64))

    def undistort(self, xy_d: np.ndarray) -> np.ndarray:
        """Ideal normalised image points (N, 2) whose distortion is `xy_d` (N, 2): Newton's method
        from xy_d, to 1e-12; NaN where it does not converge or lands past max_radius."""
        xy_d = np.asarray(xy_d, dtype=np.float64)
        if not self.distorted:
            return xy_d.copy()
        return _undistort(self.distortion, self.coeffs, self.max_radius, xy_d)

    def rays(self) -> np.ndarray:
        """(H, W, 2) float64: each pixel's ideal normalised ray (x, y) (the ray through (x, y, 1)),
        NaN where the lens model gives none; made once per camera and cached (read-only)."""
        return _ray_table(self)

    @classmethod
    def preset(cls, name: str, width: int | None = None, height: int | None = None) -> "Camera":
        """A preset by name (a key of PRESETS: 'kinect1', 'kinect2', 'azure', 'azure-nfov-unbinned',
        'd435-848x480', 'tum-fr1', ...), optionally resampled to width x height."""
        if name not in PRESETS:
            raise InputError(None, f"unknown camera preset {name!r} (choose from {', '.join(PRESETS)})")
        cam = cls(**PRESETS[name])
        return cam.resized(width, height) if width or height else cam

    def resized(self, width: int | None, height: int | None) -> "Camera":
        """The same lens at another resolution (e.g. 320 x 240 from 640 x 480)."""
        width = width or round(self.width * (height / self.height))
        height = height or round(self.height * (width / self.width))
        sx, sy = width / self.width, height / self.height
        # the distortion acts on normalised coordinates: the same at every resolution
        return Camera(width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                      (self.cy + 0.5) * sy - 0.5, self.depth_scale, self.distortion, self.coeffs, self.max_radius)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def unproject(self, depth_m: np.ndarray) -> np.ndarray:
        """Points (H, W, 3) in camera coordinates (m) of a depth image in metres (H, W) (z along
        the optical axis, as depth cameras store it); pixels without a reading (0 or non-finite),
        and with a distorted lens pixels without a ray, give (0, 0, 0)."""
        H, W = depth_m.shape
        if (W, H) != (self.width, self.height):
            raise ValueError(f"depth image is {W}x{H}, the intrinsics are {self.width}x{self.height}")
        z = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
        if self.distorted:
            rays = self.rays()
            z = np.where(np.isfinite(rays[..., 0]), z, 0.0)
            return np.stack([np.nan_to_num(rays[..., 0]) * z, np.nan_to_num(rays[..., 1]) * z, z], axis=-1)
        u = np.arange(W)[None, :]
        v = np.arange(H)[:, None]
        return np.stack([(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z], axis=-1)

    def unproject_pixels(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) (m) at pixel coordinates uv (N, 2) (any sub-pixel place) and
        depths z (N,) m along the optical axis; NaN where the lens model gives no ray."""
        uv = np.asarray(uv, dtype=np.float64)
        xy = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=1)
        xy = self.undistort(xy)
        z = np.asarray(z, dtype=np.float64)
        return np.stack([xy[:, 0] * z, xy[:, 1] * z, z], axis=1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) (u, v) of camera-frame points (N, 3) with z > 0, through the
        lens distortion when there is one."""
        z = points[:, 2]
        if not self.distorted:
            return np.stack([self.fx * points[:, 0] / z + self.cx, self.fy * points[:, 1] / z + self.cy], axis=1)
        x, y = self.distort(np.stack([points[:, 0] / z, points[:, 1] / z], axis=1)).T
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)

    def to_json(self) -> str:
        """The intrinsics JSON (the lens fields only when there is a distortion model)."""
        return json.dumps(self.record(), indent=2)

    def record(self) -> dict:
        """The intrinsics as a JSON-able dict: width, height, fx, fy, cx, cy, depth_scale, and
        distortion, coeffs (a list), max_radius when the model is not "none"."""
        d = asdict(self)
        if self.distortion == "none" and not self.coeffs and not self.max_radius:
            for k in ("distortion", "coeffs", "max_radius"):
                d.pop(k)
        else:
            d["coeffs"] = list(self.coeffs)
        return d


def validate_intrinsics(d: dict) -> list[str]:
    """Problems with an intrinsics dict (empty when usable)."""
    problems = []
    for key in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale"):
        v = d.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            problems.append(f"'{key}' must be a finite number, got {v!r}")
    if problems:
        return problems
    if int(d["width"]) != d["width"] or int(d["height"]) != d["height"] or d["width"] < 8 or d["height"] < 8:
        problems.append(f"width and height must be whole numbers >= 8, got {d['width']} x {d['height']}")
    if not (0 < d["fx"] < 1e5 and 0 < d["fy"] < 1e5):
        problems.append(f"focal lengths must be positive pixels, got fx={d['fx']}, fy={d['fy']}")
    elif not 0.2 < d["fx"] / d["fy"] < 5:
        problems.append(f"fx/fy = {d['fx'] / d['fy']:.3g} is not a plausible pixel aspect")
    if not (-0.5 <= d["cx"] <= d["width"] - 0.5 and -0.5 <= d["cy"] <= d["height"] - 0.5):
        problems.append(f"principal point ({d['cx']}, {d['cy']}) lies outside the {d['width']}x{d['height']} image")
    if not 1e-6 <= d["depth_scale"] <= 1.0:
        problems.append(f"depth_scale {d['depth_scale']} m per unit is not plausible (1e-6 .. 1)")
    model = d.get("distortion", "none")
    coeffs = d.get("coeffs", ())
    if model not in DISTORTION_MODELS:
        problems.append(f"distortion model {model!r} is not one of {', '.join(DISTORTION_MODELS)}")
    elif not isinstance(coeffs, (list, tuple)) or not all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in coeffs):
        problems.append(f"'coeffs' must be a list of finite numbers, got {coeffs!r}")
    elif len(coeffs) not in DISTORTION_MODELS[model] and not (model == "none" or not any(coeffs)):
        problems.append(f"distortion {model!r} takes {' or '.join(map(str, DISTORTION_MODELS[model]))} "
                        f"coefficients, got {len(coeffs)}")
    r = d.get("max_radius", 0.0)
    if not isinstance(r, (int, float)) or isinstance(r, bool) or not math.isfinite(r) or r < 0:
        problems.append(f"'max_radius' must be a number >= 0, got {r!r}")
    return problems


# --- lens distortion ------------------------------------------------------------------------

def _distort(model: str, coeffs: tuple, xy: np.ndarray) -> np.ndarray:
    """The model's distorted normalised points (..., 2) of ideal ones (..., 2)."""
    x, y = xy[..., 0], xy[..., 1]
    if model == "none" or not any(coeffs):
        return xy.copy()
    c = list(coeffs) + [0.0] * (8 - len(coeffs))
    r2 = x * x + y * y
    if model == "brown-conrady":
        k1, k2, p1, p2, k3, k4, k5, k6 = c
        f = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * f + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    else:                                   # modified-brown-conrady (librealsense)
        k1, k2, p1, p2, k3 = c[:5]
        f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xq, yq = x * f, y * f
        xd = xq + 2 * p1 * xq * yq + p2 * (r2 + 2 * xq * xq)
        yd = yq + 2 * p2 * xq * yq + p1 * (r2 + 2 * yq * yq)
    return np.stack([xd, yd], axis=-1)


def _undistort(model: str, coeffs: tuple, max_radius: float, xy_d: np.ndarray) -> np.ndarray:
    """Invert `_distort` by Newton's method with a finite-difference Jacobian (the model is smooth;
    a central difference of 1e-7 is exact to ~1e-12 in the step); NaN where no inverse is found."""
    target = xy_d.reshape(-1, 2)
    xy = target.copy()
    h = 1e-7
    done = np.zeros(len(xy), bool)
    for _ in range(30):
        act = ~done
        p = xy[act]
        r = _distort(model, coeffs, p) - target[act]
        converged = np.abs(r).max(axis=1) < 1e-12
        dx = (_distort(model, coeffs, p + [h, 0]) - _distort(model, coeffs, p - [h, 0])) / (2 * h)
        dy = (_distort(model, coeffs, p + [0, h]) - _distort(model, coeffs, p - [0, h])) / (2 * h)
        a, b, c, d = dx[:, 0], dy[:, 0], dx[:, 1], dy[:, 1]
        det = a * d - b * c
        det = np.where(np.abs(det) > 1e-12, det, np.nan)
        step = np.stack([(d * r[:, 0] - b * r[:, 1]) / det, (a * r[:, 1] - c * r[:, 0]) / det], axis=1)
        p = np.where(converged[:, None], p, p - step)
        xy[act] = p
        idx = np.flatnonzero(act)
        done[idx[converged | ~np.isfinite(p).all(axis=1)]] = True
        if done.all():
            break
    bad = ~np.isfinite(xy).all(axis=1) | (np.abs(_distort(model, coeffs, np.nan_to_num(xy)) - target).max(axis=1) > 1e-9)
    if max_radius > 0:
        bad |= np.hypot(xy[:, 0], xy[:, 1]) > max_radius
    xy[bad] = np.nan
    return xy.reshape(xy_d.shape)


# two cameras' tables at a time (a WFOV unbinned one is 16 MB of rays, 35 MB of resampling map)
@lru_cache(maxsize=2)
def _ray_table(camera: Camera) -> np.ndarray:
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    xy_d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy], axis=-1)
    rays = camera.undistort(xy_d)
    rays.setflags(write=False)
    return rays


# Neighbouring raw depths are interpolated only when they differ by at most this fraction of the
# nearest: over a depth edge (a hand before the body, the body before a wall) the nearest raw
# pixel is taken instead, so no point is made in the air between two surfaces.
EDGE_FRACTION = 0.02


@lru_cache(maxsize=2)
def _resample_map(camera: Camera) -> tuple:
    """For each pixel of the ideal pinhole image, where its ray lands on the raw image: the flat
    indices (int32) of the 2x2 raw neighbourhood around that place (top-left, top-right,
    bottom-left, bottom-right), the bilinear weights along x and y (float32), and the flat index of
    the nearest raw pixel. A ray that lands outside the raw image (or past max_radius) points every
    index at H * W, one past the image, where `undistort_depth` keeps a 0 (no reading)."""
    W, H = camera.width, camera.height
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    xy = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy], axis=-1).reshape(-1, 2)
    inside_model = np.ones(len(xy), bool)
    if camera.max_radius > 0:
        inside_model = np.hypot(xy[:, 0], xy[:, 1]) <= camera.max_radius
    d = camera.distort(xy)
    ud, vd = camera.fx * d[:, 0] + camera.cx, camera.fy * d[:, 1] + camera.cy
    ok = inside_model & np.isfinite(ud) & np.isfinite(vd) & (ud > -0.5) & (ud < W - 0.5) & (vd > -0.5) & (vd < H - 0.5)
    ud, vd = np.where(ok, ud, 0.0), np.where(ok, vd, 0.0)
    i0 = np.clip(np.floor(ud), 0, W - 2).astype(np.int64)
    j0 = np.clip(np.floor(vd), 0, H - 2).astype(np.int64)
    wx, wy = np.clip(ud - i0, 0, 1).astype(np.float32), np.clip(vd - j0, 0, 1).astype(np.float32)
    nearest = np.clip(np.rint(vd), 0, H - 1).astype(np.int64) * W + np.clip(np.rint(ud), 0, W - 1).astype(np.int64)
    top_left = j0 * W + i0
    out = tuple(np.where(ok, a, H * W).astype(np.int32)
                for a in (top_left, top_left + 1, top_left + W, top_left + W + 1, nearest)) + (wx, wy)
    for a in out:
        a.setflags(write=False)
    return out


def undistort_depth(camera: Camera, depth_m: np.ndarray) -> np.ndarray:
    """The depth image (H, W) float64 metres a pinhole camera (`camera.pinhole()`) would record,
    from one recorded through `camera`'s lens (H, W) metres (0 = no reading). Depth is z along the
    optical axis, so each ideal pixel takes the raw depth where its ray lands: bilinear among the
    4 raw neighbours when all have a reading within EDGE_FRACTION of each other, else the nearest
    raw pixel's. Ideal pixels whose ray falls outside the raw image (or past max_radius) get 0.
    Computed in float32 (0.24 um steps at 2 m) through a map made once per camera (`_resample_map`)."""
    if not camera.distorted:
        return depth_m
    H, W = depth_m.shape
    if (W, H) != (camera.width, camera.height):
        raise ValueError(f"depth image is {W}x{H}, the intrinsics are {camera.width}x{camera.height}")
    i00, i01, i10, i11, nearest, wx, wy = _resample_map(camera)
    flat = np.zeros(H * W + 1, dtype=np.float32)           # the last: "outside the raw image"
    flat[:-1] = depth_m.ravel()
    if not np.all(np.isfinite(flat)) or np.any(flat < 0):
        flat = np.where(np.isfinite(flat) & (flat > 0), flat, np.float32(0))
    d00, d01, d10, d11 = (np.take(flat, i) for i in (i00, i01, i10, i11))
    lo = np.minimum(np.minimum(d00, d01), np.minimum(d10, d11))
    hi = np.maximum(np.maximum(d00, d01), np.maximum(d10, d11))
    smooth = (lo > 0) & (hi - lo <= np.float32(EDGE_FRACTION) * lo)
    # a + (b - a) w: exactly a where the neighbours are equal (a flat surface stays flat)
    d0 = d00 + (d01 - d00) * wx
    d1 = d10 + (d11 - d10) * wx
    return np.where(smooth, d0 + (d1 - d0) * wy, np.take(flat, nearest)).astype(np.float64).reshape(H, W)


def load_intrinsics(path: str | Path) -> Camera:
    """Read an intrinsics JSON file; errors name the file and the field."""
    path = Path(path)
    d = read_json(path, "intrinsics file")
    if not isinstance(d, dict):
        raise InputError(path, "intrinsics must be a JSON object with width, height, fx, fy, cx, cy, depth_scale")
    d = {**{"depth_scale": 0.001}, **d}
    problems = validate_intrinsics(d)
    if problems:
        raise InputError(path, "bad intrinsics: " + "; ".join(problems))
    return Camera(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]),
                  float(d["cy"]), float(d["depth_scale"]), str(d.get("distortion", "none")),
                  tuple(d.get("coeffs", ())), float(d.get("max_radius", 0.0)))


# --- model <-> camera ----------------------------------------------------------------------

# Camera axes in the model frame for a camera that looks at the person's front (the person faces
# -Y, Z up): camera x = model +X, camera y (down) = model -Z, camera z (forward) = model +Y.
R_CAM_FROM_MODEL_FRONT = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def camera_from_model(distance: float, height: float, yaw: float = 0.0) -> np.ndarray:
    """4x4 rigid transform taking model-frame points to the camera frame, for a level camera at
    `height` m above the model origin and `distance` m in front of it (on -Y), looking at it.
    `yaw` turns the camera about the vertical axis through the model origin (radians)."""
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    centre = Rz @ np.array([0.0, -distance, height])
    R = R_CAM_FROM_MODEL_FRONT @ Rz.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ centre
    return T


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to points (N, 3)."""
    return points @ T[:3, :3].T + T[:3, 3]


def plane_in_model(plane_cam, cam_from_model: np.ndarray) -> np.ndarray:
    """A plane (a, b, c, d), a x + b y + c z + d = 0 in camera coordinates, expressed in the model
    frame of `cam_from_model`: n.(R x + t) + d = 0, so (R^T n, n.t + d)."""
    n, d = np.asarray(plane_cam[:3], float), float(plane_cam[3])
    return np.append(cam_from_model[:3, :3].T @ n, n @ cam_from_model[:3, 3] + d)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti
