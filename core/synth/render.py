"""Synthetic depth images of a known body: a z-buffer rasterizer, Kinect-like sensor noise, scenes
(floor, wall), and the `synth` command that writes a front and a back view with their ground
truth (the named poses are `core.body.poses`').

Frames: the model frame is metres, Z up, the person faces -Y; the camera frame is OpenCV (x right,
y down, z forward); `core.io.camera.camera_from_model` maps one to the other. Depth images are (H, W)
float64 metres of the z coordinate (not the ray length), 0 where there is no reading.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..io.camera import Camera, camera_from_model, transform
from ..errors import InputError
from ..io.files import write_text_atomic
from ..body.poses import POSE_NAMES, named_pose, perturb, turn_around, Y, Z

NEAR = 0.05          # m: triangles with a vertex closer than this (or behind the camera) are skipped
CHUNK_CANDIDATES = 1 << 20  # candidate (triangle, pixel) pairs tested at once: ~100 MB of temporaries


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# rasterizer


def face_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (F, 3) of triangles (F, 3) over vertices (V, 3), by the right-hand rule on
    the vertex order (counter-clockwise seen from outside = outward); degenerate faces give 0."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def render_depth(vertices_cam: np.ndarray, triangles: np.ndarray, camera: Camera,
                 cull_back: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer rendering of a triangle mesh given in camera coordinates.

    vertices_cam (V, 3) metres, OpenCV frame; triangles (F, 3) vertex indices, counter-clockwise
    seen from outside. Pixel (row i, column j) samples the ray through its centre (u, v) = (j, i).
    Returns depth (H, W) float64 metres (z, perspective-correct), 0 where nothing is hit, and
    face_index (H, W) int64, the visible triangle, -1 where nothing is hit.

    Back faces (cull_back) and triangles with a vertex nearer than NEAR are skipped, so meshes that
    reach behind the camera (a floor) should be tessellated finely enough to lose only the pieces
    there. Fully vectorised: triangles are processed in chunks of bounded candidate count; each
    chunk expands bounding boxes into (triangle, pixel) candidates with repeat/cumsum, tests them
    against the edge functions at pixel centres, and keeps the nearest hit per pixel by sorting.
    """
    W, H = camera.width, camera.height
    depth = np.zeros(H * W)
    faces = np.full(H * W, -1, dtype=np.int64)
    V = np.asarray(vertices_cam, dtype=np.float64)
    T = np.asarray(triangles, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or T.ndim != 2 or T.shape[1] != 3:
        raise ValueError(f"need vertices (V, 3) and triangles (F, 3), got {V.shape} and {T.shape}")
    if len(T) == 0:
        return depth.reshape(H, W), faces.reshape(H, W)

    z = V[:, 2]
    zsafe = np.where(z > NEAR, z, 1.0)
    uv = np.stack([camera.fx * V[:, 0] / zsafe + camera.cx, camera.fy * V[:, 1] / zsafe + camera.cy], 1)

    p0, p1, p2 = uv[T[:, 0]], uv[T[:, 1]], uv[T[:, 2]]
    z0, z1, z2 = z[T[:, 0]], z[T[:, 1]], z[T[:, 2]]
    # Twice the signed screen area. With y down, a triangle counter-clockwise from the viewer's
    # side (a front face) has negative area here.
    e1, e2 = p1 - p0, p2 - p0
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    keep = (np.minimum(np.minimum(z0, z1), z2) > NEAR) & (np.abs(area) > 1e-12)
    if cull_back:
        keep &= area < 0
    lo = np.ceil(np.minimum(np.minimum(p0, p1), p2))     # first pixel centre >= the minimum
    hi = np.floor(np.maximum(np.maximum(p0, p1), p2))
    umin = np.clip(lo[:, 0], 0, W)
    vmin = np.clip(lo[:, 1], 0, H)
    umax = np.clip(hi[:, 0], -1, W - 1)
    vmax = np.clip(hi[:, 1], -1, H - 1)
    bw = (umax - umin + 1).astype(np.int64)
    bh = (vmax - vmin + 1).astype(np.int64)
    keep &= (bw > 0) & (bh > 0)
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return depth.reshape(H, W), faces.reshape(H, W)

    # Per-triangle affine coefficients in screen space: barycentrics b1, b2 and inverse depth
    # 1/z (affine in screen space, hence perspective-correct) as  c0 * u + c1 * v + c2.
    inv_a = 1.0 / area[idx]
    P0, E1, E2 = p0[idx], e1[idx], e2[idx]
    # b1 = ((p - p0) x e2) / area,  b2 = (e1 x (p - p0)) / area
    b1u, b1v = E2[:, 1] * inv_a, -E2[:, 0] * inv_a
    b2u, b2v = -E1[:, 1] * inv_a, E1[:, 0] * inv_a
    b1c = -(b1u * P0[:, 0] + b1v * P0[:, 1])
    b2c = -(b2u * P0[:, 0] + b2v * P0[:, 1])
    w0, w1, w2 = 1.0 / z0[idx], 1.0 / z1[idx], 1.0 / z2[idx]
    wu = (w1 - w0) * b1u + (w2 - w0) * b2u
    wv = (w1 - w0) * b1v + (w2 - w0) * b2v
    wc = w0 + (w1 - w0) * b1c + (w2 - w0) * b2c
    coef = np.stack([b1u, b1v, b1c, b2u, b2v, b2c, wu, wv, wc])      # (9, n) rows
    bw, bh = bw[idx], bh[idx]
    umin, vmin = umin[idx].astype(np.int64), vmin[idx].astype(np.int64)
    counts = bw * bh

    best = np.zeros(H * W)          # inverse depth of the nearest hit so far (0 = none)
    # chunk boundaries so that each chunk holds at most CHUNK_CANDIDATES candidates (or one triangle)
    csum = np.cumsum(counts)
    starts = [0]
    while starts[-1] < len(idx):
        base = csum[starts[-1] - 1] if starts[-1] else 0
        end = int(np.searchsorted(csum, base + CHUNK_CANDIDATES, side="right"))
        starts.append(max(end, starts[-1] + 1))
    for a, b in zip(starts[:-1], starts[1:]):
        n = counts[a:b]
        tri = np.repeat(np.arange(a, b), n)
        first = np.cumsum(n) - n
        local = np.arange(len(tri)) - np.repeat(first, n)
        w_box = bw[tri]
        u = umin[tri] + local % w_box
        v = vmin[tri] + local // w_box
        uf, vf = u.astype(np.float64), v.astype(np.float64)
        l1 = coef[0][tri] * uf + coef[1][tri] * vf + coef[2][tri]
        l2 = coef[3][tri] * uf + coef[4][tri] * vf + coef[5][tri]
        eps = -1e-9   # shared edges: a pixel centre exactly on one belongs to both triangles
        inside = (l1 >= eps) & (l2 >= eps) & (l1 + l2 <= 1.0 - eps)
        if not inside.any():
            continue
        t_hit, uf, vf = tri[inside], uf[inside], vf[inside]
        pix = (v * W + u)[inside]
        w = coef[6][t_hit] * uf + coef[7][t_hit] * vf + coef[8][t_hit]
        # nearest per pixel = largest inverse depth: sort by pixel, then by -w
        order = np.lexsort((-w, pix))
        pix, w, t_hit = pix[order], w[order], t_hit[order]
        head = np.ones(len(pix), dtype=bool)
        head[1:] = pix[1:] != pix[:-1]
        pix, w, t_hit = pix[head], w[head], t_hit[head]
        better = w > best[pix]
        best[pix[better]] = w[better]
        faces[pix[better]] = idx[t_hit[better]]
    hit = best > 0
    depth[hit] = 1.0 / best[hit]
    return depth.reshape(H, W), faces.reshape(H, W)


def ray_directions(camera: Camera) -> np.ndarray:
    """Unit viewing rays (H, W, 3) through the pixel centres, camera frame."""
    u = np.arange(camera.width, dtype=np.float64)[None, :]
    v = np.arange(camera.height, dtype=np.float64)[:, None]
    d = np.stack(np.broadcast_arrays((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                                     np.ones((1, 1))), axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def incidence_angles(face_index: np.ndarray, normals_cam: np.ndarray, camera: Camera) -> np.ndarray:
    """Angle (H, W) radians between the viewing ray and the normal of the visible face
    (0 = facing the camera, pi/2 = grazing); 0 where nothing is hit. normals_cam (F, 3)."""
    hit = face_index >= 0
    n = np.zeros(face_index.shape + (3,))
    n[hit] = normals_cam[face_index[hit]]
    return _angles_from_normals(n, camera)


def _angles_from_normals(normals: np.ndarray, camera: Camera) -> np.ndarray:
    cos = np.abs(np.einsum("hwk,hwk->hw", normals, ray_directions(camera)))
    ang = np.arccos(np.clip(cos, 0.0, 1.0))
    return np.where(np.linalg.norm(normals, axis=-1) > 0, ang, 0.0)


# --------------------------------------------------------------------------------------------
# sensor noise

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
    p = _noise_params(model)
    if p is None:
        return np.zeros(np.broadcast(z, theta).shape)
    a, b, z0 = p["axial"]
    z = np.maximum(np.asarray(z, dtype=np.float64), 1e-3)
    th = np.minimum(np.asarray(theta, dtype=np.float64), MAX_ANGLE)
    graze = np.where(th > math.pi / 3, p["axial_angle"] / np.sqrt(z) * th ** 2 / (math.pi / 2 - th) ** 2, 0.0)
    return a + b * (z - z0) ** 2 + graze


def disparity_step(z: np.ndarray, model: str = "kinect1") -> np.ndarray:
    """Depth quantisation step (m) at depth z: z^2 * step / (f b) for Kinect v1, else 0."""
    p = _noise_params(model)
    if p is None or p["disparity"] is None:
        return np.zeros_like(np.asarray(z, dtype=np.float64))
    f, base, step = p["disparity"]
    return np.asarray(z, dtype=np.float64) ** 2 * step / (f * base)


def _noise_params(model: str) -> dict | None:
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
    p = _noise_params(model)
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
    theta = _angles_from_normals(inc, camera) if inc.ndim == 3 else inc.copy()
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


# --------------------------------------------------------------------------------------------
# poses


# --------------------------------------------------------------------------------------------
# scene


def grid_mesh(origin, edge_u, edge_v, n_u: int, n_v: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat quad grid as triangles: vertices ((n_u + 1) (n_v + 1), 3) spanning the
    parallelogram origin + s edge_u + t edge_v, faces (2 n_u n_v, 3) whose normal is
    edge_u x edge_v (counter-clockwise seen from that side)."""
    o, eu, ev = (np.asarray(a, dtype=np.float64) for a in (origin, edge_u, edge_v))
    s, t = np.meshgrid(np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1), indexing="ij")
    verts = o + s.reshape(-1, 1) * eu + t.reshape(-1, 1) * ev
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    a = (i * (n_v + 1) + j).ravel()
    b, c, d = a + (n_v + 1), a + (n_v + 1) + 1, a + 1
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, tris


def scene_meshes(floor_z: float, distance: float, wall: float | None = None, extent: float = 4.0,
                 cell: float = 0.25):
    """Floor and optional back wall in the model frame: [(name, vertices, triangles)].

    The floor is the plane z = floor_z from under the camera (y = -distance) to `extent` m behind
    the person and `extent` m to either side, normal up; the wall stands `wall` m from the
    camera (y = wall - distance), from the floor up to 3 m, facing the camera. Both are tessellated
    into `cell`-sized quads, so the renderer's near-plane skip only loses pieces at the camera.
    """
    out = []
    length = distance + extent
    nu, nv = int(math.ceil(2 * extent / cell)), int(math.ceil(length / cell))
    out.append(("floor", *grid_mesh([-extent, -distance, floor_z], [2 * extent, 0, 0], [0, length, 0], nu, nv)))
    if wall is not None:
        y = wall - distance
        out.append(("wall", *grid_mesh([-extent, y, floor_z], [2 * extent, 0, 0], [0, 0, 3.0],
                                       nu, int(math.ceil(3.0 / cell)))))
    return out


# --------------------------------------------------------------------------------------------
# synthesize a front and a back view

TRUTH_FORMAT = "scan_to_rig.synth_truth"
TRUTH_VERSION = 1
LABELS = {"none": 0, "body": 1, "floor": 2, "wall": 3}
DEFAULT_DISTANCE = 2.8       # m: with a Kinect v1 at 1 m the feet of a tall person stay in frame
DEFAULT_CAMERA_HEIGHT = 1.0  # m above the floor


def _check_distance(distance: float) -> float:
    d = float(distance)
    if not (math.isfinite(d) and 0.5 <= d <= 8.0):
        raise InputError(None, f"distance {distance} m is outside 0.5 - 8 m")
    return d


def _on_floor(model, rest: np.ndarray, pose: np.ndarray, floor_z: float):
    """(pose, posed) with the root raised or lowered so the lowest posed point is on the floor."""
    pose = np.array(pose, dtype=np.float64)
    posed = model.pose_mesh(rest, pose)
    dz = floor_z - posed.vertices[:, 2].min()
    if abs(dz) > 1e-9:
        pose[2] += dz
        posed = model.pose_mesh(rest, pose)
    return pose, posed


def posed_heads(model, posed) -> np.ndarray:
    """Posed bone heads (B, 3) of a `Posed` from `pose_mesh`: each rest head (regressor on the
    rest mesh) moved by its own bone's transform, head' = R_b head + t_b."""
    heads = np.asarray(model.regressor[: model.n_bones] @ posed.rest)
    return np.einsum("bij,bj->bi", posed.kin.R, heads) + posed.kin.t


def synthesize(model, rest_vertices: np.ndarray, pose_front, pose_back, camera: Camera,
               distance: float = DEFAULT_DISTANCE, height: float = DEFAULT_CAMERA_HEIGHT,
               noise: str = "kinect1", rng=None, floor: bool = True, wall: float | None = None) -> dict:
    """Render a true body (rest mesh (P, 3) in the model's topology, model frame) in one or two
    poses (None skips a view) seen by `camera`, level at `height` m above the floor and `distance`
    m in front of the model origin; the floor is the plane through the lowest rest point, and each
    pose's root is raised or lowered so its lowest point stands on it.

    Returns {"floor_z", "height_m", "distance", "camera_height", "noise", "camera",
    "views": {"front"/"back": {"pose" (adjusted to the floor), "camera_from_model" (4, 4),
    "depth" (H, W) noisy metres, "depth_clean", "labels" (H, W) uint8 (LABELS), "incidence"
    (H, W) rad, "joints" (B, 3) posed heads in camera coordinates, "vertices" (P, 3) posed,
    camera coordinates}}}.
    """
    rest = np.asarray(rest_vertices, dtype=np.float64)
    if rest.shape != (model.n_vertices, 3):
        raise InputError(None, f"true body has shape {rest.shape}, expected ({model.n_vertices}, 3)")
    distance = _check_distance(distance)
    if not 0.2 <= float(height) <= 3.0:
        raise InputError(None, f"camera height {height} m is outside 0.2 - 3 m")
    if wall is not None and not distance + 0.5 <= float(wall) <= 12.0:
        raise InputError(None, f"wall at {wall} m must be behind the person ({distance + 0.5:g} - 12 m)")
    _noise_params(noise)
    rng = np.random.default_rng(rng)
    floor_z = float(rest[:, 2].min())
    T = camera_from_model(distance, floor_z + float(height))
    extra = scene_meshes(floor_z, distance, wall) if floor else []
    out = {"floor_z": floor_z, "height_m": float(rest[:, 2].max() - floor_z), "distance": distance,
           "camera_height": float(height), "noise": noise, "camera": camera, "views": {}}
    for view, pose in (("front", pose_front), ("back", pose_back)):
        if pose is None:
            continue
        pose, posed = _on_floor(model, rest, pose, floor_z)
        verts = [posed.vertices] + [v for _, v, _ in extra]
        tris, labels, offset = [], [], 0
        for (name, v, t) in [("body", posed.vertices, model.triangles)] + extra:
            tris.append(np.asarray(t, dtype=np.int64) + offset)
            labels.append(np.full(len(t), LABELS[name], dtype=np.uint8))
            offset += len(v)
        scene = transform(T, np.concatenate(verts))
        tris, labels = np.concatenate(tris), np.concatenate(labels)
        depth, face = render_depth(scene, tris, camera)
        theta = incidence_angles(face, face_normals(scene, tris), camera)
        noisy = add_kinect_noise(depth, theta, camera, noise, rng)
        lab = np.where(face >= 0, labels[np.maximum(face, 0)], 0).astype(np.uint8)
        body_rows = np.flatnonzero((lab == 1).any(1))
        body_cols = np.flatnonzero((lab == 1).any(0))
        if len(body_rows) == 0:
            _log(f"warning: the body is not in the {view} image")
        elif (body_rows[0] == 0 or body_rows[-1] == camera.height - 1 or body_cols[0] == 0
              or body_cols[-1] == camera.width - 1):
            _log(f"warning: the body touches the border of the {view} image (move the camera back)")
        out["views"][view] = {
            "pose": pose, "camera_from_model": T, "depth": noisy, "depth_clean": depth,
            "labels": lab, "incidence": theta, "joints": transform(T, posed_heads(model, posed)),
            "vertices": scene[: model.n_vertices],
        }
    return out


def write_synth(out_dir, result: dict, model, rest_vertices: np.ndarray, provenance: dict,
                pose_name: str | None = None) -> dict[str, Path]:
    """Write a `synthesize` result: <view>.png (16-bit mm), intrinsics.json, truth.json and
    truth_rest.obj (the true rest mesh, model frame, metres, the model's quads). Returns the paths.

    truth.json: format, version; shape = model.project(true rest), the least-squares in-span
    coefficients (the true body is a held-out MakeHuman body, not exactly in the span;
    shape_residual_mm says how far); body provenance; height_m of the true rest mesh; noise model,
    distance, camera height, the floor plane; dof_layout; per view the file, the pose vector, the
    4x4 camera_from_model and the joints {bone: [x, y, z]} (posed heads, camera frame, metres).
    """
    from ..io.depth import write_depth_png
    from ..io.mesh import write_obj

    out_dir = Path(out_dir)
    rest = np.asarray(rest_vertices, dtype=np.float64)
    camera: Camera = result["camera"]
    written = {}
    for view, v in result["views"].items():
        written[view] = write_depth_png(out_dir / f"{view}.png", v["depth"], camera.depth_scale)
    written["intrinsics"] = write_text_atomic(out_dir / "intrinsics.json", camera.to_json() + "\n")
    shape = model.project(rest)
    residual = np.linalg.norm(model.rest_vertices(shape) - rest, axis=1)
    any_view = next(iter(result["views"].values()))
    T = any_view["camera_from_model"]
    n_cam = T[:3, :3] @ Z
    p_cam = transform(T, np.array([[0.0, 0.0, result["floor_z"]]]))[0]
    truth = {
        "format": TRUTH_FORMAT, "version": TRUTH_VERSION,
        "units": "metres; joints in the camera frame (OpenCV: x right, y down, z forward)",
        "shape": [float(x) for x in shape],
        "shape_note": "model.project(true rest mesh): least-squares coefficients of the model's shape "
                      "space; the true body is not exactly in the span (see shape_residual_mm)",
        "shape_residual_mm": {"mean": round(float(residual.mean()) * 1000, 3),
                              "max": round(float(residual.max()) * 1000, 3)},
        "body": provenance,
        "height_m": result["height_m"],
        "noise": {"model": result["noise"], "parameters": NOISE_MODELS[result["noise"]]},
        "distance_m": result["distance"],
        "camera_height_m": result["camera_height"],
        "floor_z_model": result["floor_z"],
        "floor_plane_camera": [*map(float, n_cam), float(-n_cam @ p_cam)],
        "pose_name": pose_name,
        "dof_layout": ["translation_x", "translation_y", "translation_z"]
                      + [f"{model.bone_names[b]}.{'xyz'[a]}" for b, a in zip(model.dofs.bone, model.dofs.axis)],
        "views": {
            view: {"file": f"{view}.png", "pose": [float(x) for x in v["pose"]],
                   "camera_from_model": np.asarray(v["camera_from_model"]).tolist(),
                   "joints": {name: [float(c) for c in j] for name, j in zip(model.bone_names, v["joints"])}}
            for view, v in result["views"].items()
        },
    }
    written["truth"] = write_text_atomic(out_dir / "truth.json", json.dumps(truth, indent=1) + "\n")
    written["truth_rest"] = write_obj(out_dir / "truth_rest.obj", rest, model.quads,
                                      header=f"true rest body, model frame (m, Z up, faces -Y)\n"
                                             f"{json.dumps(provenance)}")
    return written


def synth_command(shape_seed: int, view: str = "both", pose_name: str = "scan",
                  camera_name: str = "kinect1", distance: float = DEFAULT_DISTANCE,
                  noise: str = "kinect1", out_dir="synth", seed: int = 0,
                  camera_height: float = DEFAULT_CAMERA_HEIGHT, wall: float | None = None,
                  model=None, sampler=None) -> dict:
    """`python -m core synth`: held-out MakeHuman body `shape_seed` (never a training body) in the
    named pose, seen from the front and/or the back (turned around, slightly moved: `perturb`),
    written by `write_synth` to out_dir. Returns a JSON-able summary."""
    if view not in ("front", "back", "both"):
        raise InputError(None, f"unknown view {view!r} (choose front, back or both)")
    if pose_name not in POSE_NAMES:
        raise InputError(None, f"unknown pose {pose_name!r} (choose from {', '.join(POSE_NAMES)})")
    _noise_params(noise)
    distance = _check_distance(distance)
    if isinstance(shape_seed, bool) or int(shape_seed) != shape_seed or shape_seed < 0:
        raise InputError(None, f"shape seed must be a whole number >= 0, got {shape_seed!r}")
    camera = Camera.preset(camera_name)
    t0 = time.perf_counter()
    if model is None:
        from ..body.model import load_model

        model = load_model()
    if sampler is None:
        from ..body.makehuman import BodySampler

        sampler = BodySampler()
    params, verts = sampler.heldout(int(shape_seed))
    rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
    rng = np.random.default_rng([int(seed), int(shape_seed)])
    base = named_pose(model, pose_name)
    front = perturb(base, model, rng, 0.02) if view in ("front", "both") else None
    back = turn_around(perturb(base, model, rng, 0.03), model) if view in ("back", "both") else None
    result = synthesize(model, rest, front, back, camera, distance, camera_height, noise, rng, wall=wall)
    provenance = {"source": "makehuman.BodySampler.heldout", "key": int(shape_seed),
                  "params": {n: float(p) for n, p in zip(sampler.param_names, params)},
                  "camera": camera_name, "seed": int(seed), "wall_m": wall}
    written = write_synth(out_dir, result, model, rest, provenance, pose_name)
    summary = {"out": str(out_dir), "files": sorted(p.name for p in written.values()),
               "shape_seed": int(shape_seed), "pose": pose_name, "views": list(result["views"]),
               "camera": camera_name, "distance_m": distance, "noise": noise,
               "height_m": round(result["height_m"], 4),
               "seconds": round(time.perf_counter() - t0, 2)}
    _log(f"synth: held-out body {shape_seed} ({result['height_m']:.3f} m), pose {pose_name}, "
         f"{'+'.join(result['views'])} at {distance:g} m, {camera_name}, noise {noise} -> {out_dir}")
    return summary
