"""Sensor noise for the held-out evaluation, written apart from `core.synth` on purpose: the
tracker's own synthetic data must not share its noise model with the data it is judged on.

Both functions take a clean depth image (H, W) in metres (0 = nothing hit) with the camera's
focal length in pixels at that image size, and return a new (H, W) float64 image in metres
(0 = no reading). They draw from the Generator they are given, so a seeded run is reproducible.

- `kinect1`: structured light (Kinect v1, PrimeSense). Depth comes from the disparity between the
  camera and the IR projector 7.5 cm beside it: the disparity is noisy (0.06 px at 580 px focal,
  Khoshelham & Elberink 2012's 1.4 mm at 1 m) and quantized to 1/8 px, so the depth steps grow
  with z squared (2.6 cm at 3 m); points the projector cannot see (the shadow beside every
  foreground edge) get no reading; pixels at depth edges lose the correlation window half the
  time.
- `tof`: time of flight (Kinect v2, Azure Kinect). Gaussian noise of a few millimetres, and
  flying pixels: a pixel on a depth edge integrates light from both surfaces and reads a depth
  between them. With a `corner` map (the wide scene set, `scene.corner_distance`), multipath
  too: light that reaches a surface after a bounce off the floor (or off the wall, for the floor
  next to it) travels farther, so near the floor/wall corner and at the feet the depth reads
  long. Reported for Kinect v2 / Azure Kinect as errors of a few cm in concave corners that fade
  away from them (Fuchs 2010, "Multipath interference compensation in time-of-flight camera
  images"; Sarbolandi et al. 2015, "Kinect range sensing: structured-light versus
  time-of-flight Kinect"). Modelled simply: depth + MP_BIAS * exp(-distance / MP_FALLOFF), the
  distance being the point's height above the floor (the floor's own pixels: their distance to
  the wall or box), so 4 cm at the corner, 1.5 cm at 20 cm up, under 2 mm above 0.6 m.
  Structured light (Kinect v1) reads a projected pattern's position, not a path length: no
  such bias there.
"""
from __future__ import annotations

import numpy as np

SENSORS = ("kinect1", "tof")

# Kinect v1: the native (640 px wide) focal length and baseline set the disparity scale.
K1_FOCAL_NATIVE = 580.0       # px at 640 x 480
K1_BASELINE = 0.075           # m, camera to projector
K1_DISPARITY_SD = 0.062       # px (native), random error
K1_SUBPIXEL = 8               # disparity steps per native pixel
K1_RANGE = (0.4, 8.0)         # m
K1_EDGE_JUMP = 0.04           # m between neighbours counts as an edge
K1_EDGE_DROP = 0.5            # share of edge pixels without a reading

EDGE_RATIO = 3.0              # a jump this many times the step on the other side is an edge

TOF_SD = (0.0015, 0.0005)     # m: sd = a + b * z
TOF_RANGE = (0.5, 6.0)        # m
TOF_EDGE_JUMP = 0.05          # m
TOF_FLYING = 0.7              # share of edge pixels that read a mixed depth
MP_BIAS = 0.04                # m, multipath: the extra depth at the floor/wall corner
MP_FALLOFF = 0.2              # m, its decay length away from the corner (height above the floor)


def _edges(depth: np.ndarray, jump: float) -> tuple[np.ndarray, np.ndarray]:
    """(edge mask (H, W), the depth of the neighbour across the largest jump (H, W)): a pixel is
    on an edge when the depth to one of its 4 neighbours jumps by more than `jump` and by more
    than EDGE_RATIO times the step to the neighbour on the other side (a floor seen at a grazing
    angle steps by many cm from row to row, but steadily: a slope, not a discontinuity). A
    missing neighbour counts as a jump to nothing: the edge of a surface against empty space."""
    H, W = depth.shape
    pad = np.pad(depth, 1, mode="edge")
    best = np.zeros_like(depth)
    other = depth.copy()
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb = pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W]
        op = pad[1 - dy:1 - dy + H, 1 - dx:1 - dx + W]
        d = np.where(nb > 0, np.abs(nb - depth), np.inf)
        slope = np.where(op > 0, np.abs(depth - op), 0.0)
        d = np.where(d > EDGE_RATIO * slope, d, 0.0)
        take = d > best
        best = np.where(take, d, best)
        other = np.where(take, nb, other)
    return (best > jump) & (depth > 0), other


def projector_shadow(depth: np.ndarray, focal: float, baseline: float = K1_BASELINE) -> np.ndarray:
    """(H, W) bool: the pixels the projector cannot light. The projector sits `baseline` m to the
    camera's right (+x), so a point at pixel column u and depth z is lit along projector column
    u - f b / z; a pixel is shadowed when a pixel to its right maps to a projector column at or
    left of its own (a nearer surface is on the same projector ray). Rows are independent: one
    reversed running minimum per row."""
    H, W = depth.shape
    u = np.arange(W, dtype=np.float64)[None, :]
    with np.errstate(divide="ignore"):
        up = np.where(depth > 0, u - focal * baseline / np.where(depth > 0, depth, 1.0), np.inf)
    # running minimum of the columns strictly to the right
    right = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
    right = np.concatenate([right[:, 1:], np.full((H, 1), np.inf)], axis=1)
    return (depth > 0) & (right < up - 1e-6)


def kinect1(depth: np.ndarray, focal: float, rng: np.random.Generator) -> np.ndarray:
    """Kinect v1 noise on a clean depth image (H, W) metres; `focal` in px at this image size."""
    z = np.asarray(depth, dtype=np.float64)
    valid = z > 0
    shadow = projector_shadow(z, focal)
    edge, _ = _edges(z, K1_EDGE_JUMP)
    drop = edge & (rng.random(z.shape) < K1_EDGE_DROP)
    fb = K1_FOCAL_NATIVE * K1_BASELINE
    with np.errstate(divide="ignore"):
        disp = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)          # native px
    disp = disp + rng.normal(0.0, K1_DISPARITY_SD, z.shape)
    disp = np.round(disp * K1_SUBPIXEL) / K1_SUBPIXEL
    with np.errstate(divide="ignore"):
        out = np.where(valid & (disp > 0), fb / np.where(disp > 0, disp, 1.0), 0.0)
    out[shadow | drop] = 0.0
    out[(out < K1_RANGE[0]) | (out > K1_RANGE[1])] = 0.0
    return out


def multipath(corner: np.ndarray) -> np.ndarray:
    """(H, W) m the time-of-flight depth reads long by, from (H, W) m distances to the floor/wall
    corner (`scene.corner_distance`; inf: none)."""
    return MP_BIAS * np.exp(-np.asarray(corner, dtype=np.float64) / MP_FALLOFF)


def tof(depth: np.ndarray, focal: float, rng: np.random.Generator, corner: np.ndarray | None = None) -> np.ndarray:
    """Time-of-flight noise on a clean depth image (H, W) metres (`focal` unused: kept for one
    signature with `kinect1`); with `corner` (H, W) m, multipath near the floor (`multipath`).
    The same draws from `rng` either way."""
    z = np.asarray(depth, dtype=np.float64)
    valid = z > 0
    if corner is not None:
        z = np.where(valid, z + multipath(corner), 0.0)
    edge, other = _edges(z, TOF_EDGE_JUMP)
    fly = edge & (rng.random(z.shape) < TOF_FLYING)
    a = rng.random(z.shape)
    # against empty space the mixed return is weak and far: it reads as a point behind the edge
    behind = np.where(other > 0, other, z + 0.5)
    out = np.where(fly, a * z + (1.0 - a) * behind, z)
    out = out + rng.normal(0.0, 1.0, z.shape) * (TOF_SD[0] + TOF_SD[1] * out)
    out[~valid & ~fly] = 0.0
    out[(out < TOF_RANGE[0]) | (out > TOF_RANGE[1])] = 0.0
    return out


def apply(sensor: str, depth: np.ndarray, focal: float, rng: np.random.Generator,
          corner: np.ndarray | None = None) -> np.ndarray:
    """The noise of `sensor` (one of SENSORS) on a clean depth image; `corner` (H, W) m (the
    floor/wall corner distances) adds multipath to time of flight and is unused by Kinect v1."""
    if sensor == "kinect1":
        return kinect1(depth, focal, rng)
    if sensor == "tof":
        return tof(depth, focal, rng, corner)
    raise ValueError(f"unknown sensor model {sensor!r} (choose from {', '.join(SENSORS)})")
