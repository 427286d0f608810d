"""A z-buffer rasterizer of triangle meshes into depth images, and the rays and incidence angles
of a camera's pixels.

Frames: the model frame is metres, Z up, the person faces -Y; the camera frame is OpenCV (x right,
y down, z forward); `core.io.camera.camera_from_model` maps one to the other. Depth images are (H, W)
float64 metres of the z coordinate (not the ray length), 0 where there is no reading.
"""
from __future__ import annotations

import numpy as np

from ..io.camera import Camera

NEAR = 0.05          # m: triangles with a vertex closer than this (or behind the camera) are skipped
CHUNK_CANDIDATES = 1 << 20  # candidate (triangle, pixel) pairs tested at once: ~100 MB of temporaries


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
    return angles_from_normals(n, camera)


def angles_from_normals(normals: np.ndarray, camera: Camera) -> np.ndarray:
    cos = np.abs(np.einsum("hwk,hwk->hw", normals, ray_directions(camera)))
    ang = np.arccos(np.clip(cos, 0.0, 1.0))
    return np.where(np.linalg.norm(normals, axis=-1) > 0, ang, 0.0)


