"""The crotch's height as a fit target: where the gap between the legs closes in each view.

The surface terms barely see the upper end of the legs (the inner thighs are hidden in both
views), so the fit can raise the root and lengthen the legs with the soles and the top of the
head where they were, at almost no cost to the data (docs/experiments.md, personalization bias,
session 17). What a view does see there is the silhouette gap between the legs: going up from
the knees, the highest image row where the legs' pixels are still apart is the crotch.

The same estimator (`gap_apex`) runs on the data's mask (the view's points projected into its
camera) and on the model's (the posed mesh rendered in the same camera, the same window), so the
pixel grid's and the threshold's biases cancel; the difference of the two rows, at the crotch's
depth, is how far the model's crotch must move up or down. `crotch_terms` moves the model's
crotch vertices (the lowest midline vertices of the mean rest mesh), as one rigid set, by it
along "up" (the floor's normal).
"""
from __future__ import annotations

import numpy as np

from ..io.camera import transform
from .energies import Correspondences

MIDLINE = 0.01          # m: |x| of the rest mesh's midline vertices
APEX_VERTICES = 6       # crotch vertices in the rows: the lowest midline ones
BELOW = 0.12            # m below the model's crotch where the search for the gap starts
ABOVE = 0.08            # m above it where the window ends
HALF_WIDTH = 0.15       # m: half the window's width
NEAR_BOX = 0.4         # m: the mesh's triangles within this of the crotch (each axis) are rendered
MAX_GAP = 0.25          # m: a wider "gap" is not between the legs (the legs are not both in view)

_APEX: dict = {}        # id(model) -> (model, (APEX_VERTICES,) vertex indices)


def crotch_vertices(model) -> np.ndarray:
    """Indices of the lowest APEX_VERTICES midline vertices (|x| < MIDLINE, x lateral, z up) of
    the mean rest mesh below its centre: the crotch (the legs have no midline vertices)."""
    hit = _APEX.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    V = model.mean
    mid = np.flatnonzero((np.abs(V[:, 0]) < MIDLINE) & (V[:, 2] < np.median(V[:, 2])))
    idx = mid[np.argsort(V[mid, 2])[:APEX_VERTICES]]
    _APEX[id(model)] = (model, idx)
    return idx


def gap_apex(mask: np.ndarray, u0: float, start_row: int, max_gap_px: int) -> float | None:
    """Sub-pixel row of the top of the background gap between two foreground runs in mask
    (H, W) bool, followed up from `start_row` (the gap nearest column u0 there) row by row.
    None when there is no bounded gap of at most max_gap_px at the start row."""
    H, W = mask.shape
    c = int(round(u0))
    widths = []
    r = start_row
    last = None
    while 0 <= r < H:
        row = mask[r]
        if not 0 <= c < W:
            break
        if row[c]:
            # the gap may have drifted by a pixel: look at the neighbours first
            free = [j for j in (c - 1, c + 1) if 0 <= j < W and not row[j]]
            if not free or last is None:
                break
            c = free[0]
        fg_left = np.flatnonzero(row[:c])
        fg_right = np.flatnonzero(row[c + 1:])
        if len(fg_left) == 0 or len(fg_right) == 0:
            break                       # not bounded on both sides: not between the legs
        a, b = fg_left[-1] + 1, c + 1 + fg_right[0] - 1
        if b - a + 1 > max_gap_px:
            break
        widths.append(b - a + 1)
        last = r
        c = (a + b) // 2
        r -= 1
    if last is None:
        return None
    # the gap narrows to nothing at the apex: extrapolate its width over the last rows, at most
    # one row past the last row with a gap
    w = np.asarray(widths[-4:], float)
    if len(w) >= 2 and w[0] > w[-1]:
        slope = (w[0] - w[-1]) / (len(w) - 1)          # pixels of width lost per row up
        return float(last - min(w[-1] / slope, 1.0))
    return float(last - 0.5)


def _window(camera, u: float, v: float, depth: float) -> tuple[int, int, int, int] | None:
    """(first column, first row, end column, end row) of the image window around pixel (u, v) at
    depth (m) where the gap is looked for; None when it is (nearly) outside the image."""
    hw = int(np.ceil(HALF_WIDTH * camera.fx / depth))
    up, down = int(np.ceil(ABOVE * camera.fy / depth)), int(np.ceil(BELOW * camera.fy / depth))
    u0, v0 = max(int(u) - hw, 0), max(int(v) - up, 0)
    u1, v1 = min(int(u) + hw + 1, camera.width), min(int(v) + down + 1, camera.height)
    if u1 - u0 < 3 or v1 - v0 < 3:
        return None
    return u0, v0, u1, v1


def crotch_offset(model, vertices: np.ndarray, view) -> tuple[float, np.ndarray] | None:
    """(height offset (m) of the data's crotch above the model's, up (3,)) in one view, or None
    when either mask shows no gap between the legs (legs together, out of view, no camera).
    vertices (V, 3): the posed model in the view's frame."""
    from ..synth.raster import render_depth
    if view.camera is None:
        return None
    idx = crotch_vertices(model)
    up = (np.asarray(view.floor[:3], float) if view.floor is not None
          else -view.cam_from_model[1, :3])      # the camera's -y in this frame
    up = up / np.linalg.norm(up)
    apex_cam = transform(view.cam_from_model, vertices[idx].mean(0)[None])[0]
    if apex_cam[2] <= 0:
        return None
    u, v = view.camera.project(apex_cam[None])[0]
    cam = view.camera
    win = _window(cam, u, v, apex_cam[2])
    if win is None:
        return None
    u0, v0, u1, v1 = win
    # model mask: the triangles near the crotch, rendered (only they can reach the window)
    near = np.all(np.abs(vertices - vertices[idx].mean(0)) < NEAR_BOX, axis=1)
    tri = model.triangles[np.all(near[model.triangles], axis=1)]
    depth, _ = render_depth(transform(view.cam_from_model, vertices), tri, cam)
    model_mask = depth[v0:v1, u0:u1] > 0
    # data mask: the view's points in the same window
    pc = transform(view.cam_from_model, view.points)
    pc = pc[pc[:, 2] > 0]
    uv = np.round(cam.project(pc)).astype(int) - [u0, v0]
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < u1 - u0) & (uv[:, 1] >= 0) & (uv[:, 1] < v1 - v0)
    data_mask = np.zeros_like(model_mask)
    data_mask[uv[ok, 1], uv[ok, 0]] = True
    # a pixel with no depth inside the person (a dropout) is not a gap: close single-pixel holes
    # in both masks alike
    for m in (data_mask, model_mask):
        hole = ~m[:, 1:-1] & m[:, :-2] & m[:, 2:]
        m[:, 1:-1] |= hole
    start = min(int(round(v - v0 + 0.8 * BELOW * cam.fy / apex_cam[2])), v1 - v0 - 1)
    max_gap = int(np.ceil(MAX_GAP * cam.fx / apex_cam[2]))
    rm = gap_apex(model_mask, u - u0, start, max_gap)
    rd = gap_apex(data_mask, u - u0, start, max_gap)
    if rm is None or rd is None:
        return None
    # rows grow downwards: a data apex above the model's (smaller row) moves the crotch up
    return float((rm - rd) * apex_cam[2] / cam.fy), up


def crotch_terms(model, vertices: np.ndarray, view, scale: float = 0.03) -> Correspondences | None:
    """Plane targets (normal: up) that move the crotch vertices by `crotch_offset` in one view;
    the rows' weights sum to the offset's Geman-McClure weight (c^2 / (c^2 + offset^2))^2,
    c = `scale` (m), so they can stay quadratic. None when no offset is found."""
    found = crotch_offset(model, vertices, view)
    if found is None:
        return None
    dh, up = found
    idx = crotch_vertices(model)
    robust = (scale ** 2 / (scale ** 2 + dh ** 2)) ** 2
    return Correspondences(vertex=idx, target=vertices[idx] + dh * up, normal=np.tile(up, (len(idx), 1)),
                           weight=np.full(len(idx), robust / len(idx)))
