"""Depth cameras: pinhole intrinsics (OpenCV frame: x right, y down, z forward), presets, the
intrinsics JSON file, and the rigid transform between the model frame and a camera.

Intrinsics JSON: {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"}: pixels, and metres
per depth unit (0.001 for depth PNGs in millimetres).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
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
}


@dataclass(frozen=True)
class Camera:
    """Pinhole depth camera. width, height in pixels; fx, fy, cx, cy in pixels (principal point
    in pixel coordinates, pixel centres at integers); depth_scale metres per stored depth unit."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001

    def __post_init__(self):
        problems = validate_intrinsics(asdict(self))
        if problems:
            raise ValueError("; ".join(problems))

    @classmethod
    def preset(cls, name: str, width: int | None = None, height: int | None = None) -> "Camera":
        """A preset by name ('kinect1', 'kinect2', 'azure'), optionally resampled to width x height."""
        if name not in PRESETS:
            raise InputError(None, f"unknown camera preset {name!r} (choose from {', '.join(PRESETS)})")
        cam = cls(**PRESETS[name])
        return cam.resized(width, height) if width or height else cam

    def resized(self, width: int | None, height: int | None) -> "Camera":
        """The same lens at another resolution (e.g. 320 x 240 from 640 x 480)."""
        width = width or round(self.width * (height / self.height))
        height = height or round(self.height * (width / self.width))
        sx, sy = width / self.width, height / self.height
        return Camera(width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                      (self.cy + 0.5) * sy - 0.5, self.depth_scale)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def unproject(self, depth_m: np.ndarray) -> np.ndarray:
        """Points (H, W, 3) in camera coordinates (m) of a depth image in metres (H, W); pixels
        without a reading (0 or non-finite) give (0, 0, 0)."""
        H, W = depth_m.shape
        if (W, H) != (self.width, self.height):
            raise ValueError(f"depth image is {W}x{H}, the intrinsics are {self.width}x{self.height}")
        z = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
        u = np.arange(W)[None, :]
        v = np.arange(H)[:, None]
        return np.stack([(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) (u, v) of camera-frame points (N, 3) with z > 0."""
        z = points[:, 2]
        return np.stack([self.fx * points[:, 0] / z + self.cx, self.fy * points[:, 1] / z + self.cy], axis=1)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)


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
    return problems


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
                  float(d["cy"]), float(d["depth_scale"]))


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
