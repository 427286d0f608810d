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
