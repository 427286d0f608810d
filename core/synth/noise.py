"""Kinect-like sensor noise on synthetic depth images: depth-dependent and incidence-dependent
Gaussian noise, disparity quantization, holes at edges and grazing angles, and range limits.

Frames: the model frame is metres, Z up, the person faces -Y; the camera frame is OpenCV (x right,
y down, z forward); `core.io.camera.camera_from_model` maps one to the other. Depth images are (H, W)
float64 metres of the z coordinate (not the ray length), 0 where there is no reading.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..io.camera import Camera
from .raster import angles_from_normals


# Parameters of the sensor models (metres, pixels, degrees); see `add_kinect_noise`.
NOISE_MODELS: dict[str, dict | None] = {
    "kinect1": dict(
        axial=(0.0012, 0.0019, 0.4),      # sigma_z = a + b (z - z0)^2            (Nguyen et al.)
        axial_angle=0.0001,               # + c / sqrt(z) * theta^2 / (pi/2 - theta)^2, theta > 60 deg
        lateral_px=0.8, lateral_angle=0.035,  # sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) px
        disparity=(580.0, 0.075, 1.0 / 8.0),  # focal px, baseline m, disparity step px (Khoshelham)
        graze=(75.0, 85.0),               # dropout probability ramps 0 -> 1 over these incidences
        dropout=0.002,                    # random missing pixels
        flying=0.1,                       # chance that a depth-edge pixel mixes both sides
        range=(0.4, 8.0),
    ),
    "kinect2": dict(
        axial=(0.0015, 0.0, 0.0), axial_angle=0.0001,
        lateral_px=0.5, lateral_angle=0.035,
        disparity=None,
        graze=(78.0, 88.0),
        dropout=0.001,
        flying=0.5,
        range=(0.5, 8.0),
    ),
    "none": None,
}
JUMP_ABS, JUMP_REL = 0.05, 0.03   # a depth discontinuity: neighbours differ by > max(5 cm, 3 % z)
MAX_ANGLE = math.radians(89.0)    # incidence is clipped here so the grazing terms stay finite


def noise_sigma(z: np.ndarray, theta: np.ndarray, model: str = "kinect1") -> np.ndarray:
    """Axial (depth) noise standard deviation (m) at depth z (m) and incidence theta (rad)."""
    p = noise_params(model)
    if p is None:
        return np.zeros(np.broadcast(z, theta).shape)
    a, b, z0 = p["axial"]
    z = np.maximum(np.asarray(z, dtype=np.float64), 1e-3)
    th = np.minimum(np.asarray(theta, dtype=np.float64), MAX_ANGLE)
    graze = np.where(th > math.pi / 3, p["axial_angle"] / np.sqrt(z) * th ** 2 / (math.pi / 2 - th) ** 2, 0.0)
    return a + b * (z - z0) ** 2 + graze


def disparity_step(z: np.ndarray, model: str = "kinect1") -> np.ndarray:
    """Depth quantisation step (m) at depth z: z^2 * step / (f b) for Kinect v1, else 0."""
    p = noise_params(model)
    if p is None or p["disparity"] is None:
        return np.zeros_like(np.asarray(z, dtype=np.float64))
    f, base, step = p["disparity"]
    return np.asarray(z, dtype=np.float64) ** 2 * step / (f * base)


def noise_params(model: str) -> dict | None:
    if model not in NOISE_MODELS:
        raise InputError(None, f"unknown noise model {model!r} (choose from {', '.join(NOISE_MODELS)})")
    return NOISE_MODELS[model]


def _neighbours(z: np.ndarray) -> np.ndarray:
    """The 4-neighbours (4, H, W) of every pixel (up, down, left, right), 0 beyond the border."""
    p = np.pad(z, 1)
    return np.stack([p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]])


def _jumps(z: np.ndarray) -> np.ndarray:
    """(4, H, W) True where the pixel and that neighbour both have readings and differ by a jump."""
    n = _neighbours(z)
    return (n > 0) & (z > 0) & (np.abs(n - z) > np.maximum(JUMP_ABS, JUMP_REL * z))


def add_kinect_noise(depth: np.ndarray, incidence: np.ndarray, camera: Camera,
                     model: str = "kinect1", rng=None) -> np.ndarray:
    """A noisy copy (H, W) of a clean depth image (H, W) in metres (0 = empty).

    incidence: (H, W) angles (rad) between the viewing ray and the surface normal, or (H, W, 3)
    normals at the pixels (camera frame; any sign). rng: a numpy Generator or a seed. "none"
    returns the exact depth (writing a PNG still rounds to its 1 mm units).

    The model, in the order applied:
    1. Lateral noise at depth edges (Nguyen, Izadi, Lovell, "Modeling Kinect Sensor Noise for
       Improved 3D Reconstruction and Tracking", 3DIMPVT 2012): sigma_L = 0.8 px + 0.035 px *
       theta / (pi/2 - theta). Pixels within a few px of a depth discontinuity (a jump of more
       than max(5 cm, 3 % z), or reading / no reading) take the depth of a pixel displaced by a
       rounded N(0, sigma_L) offset, so which side of the edge a pixel shows is jittered and
       silhouettes get ragged. Kinect v2: 0.5 px.
    2. Flying pixels: an edge pixel whose neighbour lies across a jump is, with probability 0.1
       (Kinect v1) or 0.5 (Kinect v2, whose time-of-flight pixels mix both returns), replaced
       by a depth between the two sides, z + U(0.1, 0.9) (z_neighbour - z).
    3. Axial noise, Gaussian in depth: Kinect v1 sigma_z = 1.2 mm + 1.9 mm (z - 0.4 m)^2, plus
       0.1 mm / sqrt(z) * theta^2 / (pi/2 - theta)^2 beyond 60 deg incidence (Nguyen et al.).
       Kinect v2: 1.5 mm, roughly constant with depth, plus the same grazing term (after
       Fankhauser et al., "Kinect v2 for Mobile Robot Navigation: Evaluation and Modeling",
       ICAR 2015, where noise grows with incidence but little with depth).
    4. Kinect v1 disparity quantisation (Khoshelham & Elberink, "Accuracy and Resolution of
       Kinect Depth Data for Indoor Mapping Applications", Sensors 2012): disparity d = f b / z
       in 1/8 px steps with f = 580 px, b = 7.5 cm, so depth comes in steps of z^2 / (8 f b)
       (11.5 mm at 2 m, 26 mm at 3 m). Nguyen's sigma_z was measured on the quantised output,
       so the Gaussian of step 3 is shrunk to sqrt(sigma_z^2 - step^2 / 12): the total spread
       matches sigma_z.
    5. Missing pixels: at grazing incidence with a probability ramping linearly from 0 at 75 deg
       to 1 at 85 deg (Kinect v2: 78 -> 88 deg), plus random dropouts (0.2 %, Kinect v2 0.1 %),
       and readings outside the range (0.4 - 8 m; Kinect v2 0.5 - 8 m).
    Not modelled: the structured-light shadow beside foreground objects, multipath,
    material-dependent dropouts, lens distortion.
    """
    p = noise_params(model)
    z = np.array(depth, dtype=np.float64)
    if z.shape != (camera.height, camera.width):
        raise ValueError(f"depth image is {z.shape[::-1]}, the camera is {camera.width}x{camera.height}")
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0)
    if p is None:
        return z
    rng = np.random.default_rng(rng)
    inc = np.asarray(incidence, dtype=np.float64)
    if inc.shape not in (z.shape, z.shape + (3,)):
        raise ValueError(f"incidence has shape {inc.shape}, expected {z.shape} angles or {z.shape + (3,)} normals")
    theta = angles_from_normals(inc, camera) if inc.ndim == 3 else inc.copy()
    theta = np.clip(np.where(z > 0, theta, 0.0), 0.0, MAX_ANGLE)
    H, W = z.shape

    # 1. lateral jitter near discontinuities
    from scipy.ndimage import binary_dilation

    valid = z > 0
    n_valid = _neighbours(valid.astype(np.float64)) > 0
    edge = _jumps(z).any(0) | (valid & ~n_valid.all(0)) | (~valid & n_valid.any(0))
    sig_l = p["lateral_px"] + p["lateral_angle"] * theta / (math.pi / 2 - theta)
    band = binary_dilation(edge, iterations=max(1, int(math.ceil(2.0 * p["lateral_px"]))))
    rows, cols = np.nonzero(band)
    s = sig_l[rows, cols]
    src_r = np.clip(rows + np.rint(rng.normal(0.0, 1.0, len(rows)) * s).astype(np.int64), 0, H - 1)
    src_c = np.clip(cols + np.rint(rng.normal(0.0, 1.0, len(cols)) * s).astype(np.int64), 0, W - 1)
    z_src, th_src = z[src_r, src_c], theta[src_r, src_c]
    z[rows, cols] = z_src
    theta[rows, cols] = th_src

    # 2. flying pixels across depth jumps
    if p["flying"] > 0:
        jumps = _jumps(z)
        cand = jumps.any(0)
        n = _neighbours(z)
        gap = np.where(jumps, np.abs(n - z), -1.0)
        far = np.take_along_axis(n, gap.argmax(0)[None], 0)[0]
        fly = cand & (rng.random(z.shape) < p["flying"])
        alpha = rng.uniform(0.1, 0.9, int(fly.sum()))
        z[fly] = z[fly] + alpha * (far[fly] - z[fly])

    # 3. axial noise (4. and the quantisation that the measured sigma includes)
    valid = z > 0
    zv, tv = z[valid], theta[valid]
    sigma = noise_sigma(zv, tv, model)
    if p["disparity"] is not None:
        f, base, step = p["disparity"]
        q = disparity_step(zv, model)
        sigma = np.sqrt(np.maximum(sigma ** 2 - q ** 2 / 12.0, 0.0))
        zn = np.maximum(zv + rng.normal(0.0, 1.0, len(zv)) * sigma, 0.05)
        disp = np.maximum(np.rint(f * base / zn / step), 1.0) * step
        zn = f * base / disp
    else:
        zn = zv + rng.normal(0.0, 1.0, len(zv)) * sigma
    z[valid] = zn

    # 5. missing pixels
    g0, g1 = np.radians(p["graze"])
    p_miss = np.clip((theta - g0) / (g1 - g0), 0.0, 1.0)
    p_miss = np.maximum(p_miss, p["dropout"])
    lo, hi = p["range"]
    z[(rng.random(z.shape) < p_miss) | (z < lo) | (z > hi)] = 0.0
    return z


