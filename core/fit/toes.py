"""The feet's lowest centimetres, given back to a segmented person: the toes' front.

`segment_person` removes every point within its floor tolerance (2.5 cm) of the floor plane
with the floor. The toes lie wholly in that band (on the bench's held-out bodies the front half of
each foot's visible surface is below 3.1 cm), so in the front view nothing holds where the foot
ends, and the fit lengthened the feet: toes up to 24 mm ahead of the truth while the heels, seen by
the back view on surfaces facing the camera, stayed within 4 mm (docs/experiments.md, session 18).

The floor itself is flat to a few millimetres (about 4.6 mm sd along the vertical on synthetic
Kinect v1 views at 2-3 m), so the pixels next to the feet between `LOW` and the floor tolerance
above the plane are mostly the feet's own: they are grown from the person's foot pixels over the
image grid and handed back with their normals; those facing up (the toes' top, floor specks) are
left out, the toes' front faces the camera.

As the fit's own data (`personalize_depth(..., low_feet=True)`, with `personalize`'s low_weight
for their pairs) they pull the seen toes back, but the shape space ties the feet's length to the
rest of the body. `refine_feet` (`low_feet="refine"`) lets the same points set the feet's length
alone: after the fit, along the one shape direction that moves the feet and little else. Both are
off: the refined shapes fit better but track the held-out clips' trunk worse (docs/experiments.md,
"Personalization accuracy (session 18)", its session-19 part).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..io.depth import normals_from_depth

LOW = 0.012            # m above the floor plane: about 2.6 sd of the floor's own noise
FLOOR_TOL = 0.025      # m: `segment_person`'s floor tolerance (what it removed)
FEET_HEIGHT = 0.12     # m: the person's pixels below this height are the feet to grow from
GROW_PX = 8            # rings of pixels grown from the feet (the toes' front is ~5 px tall at 2.5 m)
REACH = 0.04           # m: a grown point farther than this from every foot point is not the foot's
MAX_UP = 0.6           # points whose normal points up more than this (the toes' top, floor specks) are dropped


def low_foot_points(points: np.ndarray, valid: np.ndarray | None, seg, low: float | None = None,
                    floor_tol: float = FLOOR_TOL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The feet's points the floor removal took: (points (n, 3) camera frame m, normals (n, 3)
    unit facing the camera, pixel indices (n,) row-major) of the pixels grown from the person's
    foot pixels (`seg.mask` below FEET_HEIGHT) over pixels between `low` (None: LOW) and
    `floor_tol` above `seg.floor`, within REACH of a foot point, with normals whose upward
    component is at most MAX_UP. Empty without a floor or a pixel mask.

    points (H, W, 3): the organized grid the person was segmented in; valid (H, W) or None."""
    empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
    low = LOW if low is None else low
    if seg.mask is None or seg.floor is None:
        return empty
    P = np.asarray(points, dtype=np.float64)
    ok = np.isfinite(P).all(axis=2)
    ok &= np.where(ok, P[..., 2], 0) > 0
    if valid is not None:
        ok &= np.asarray(valid, bool)
    fl = np.asarray(seg.floor, float)
    h = np.where(ok, np.where(ok[..., None], P, 0.0) @ fl[:3] + fl[3], np.inf)
    feet = seg.mask & (h < FEET_HEIGHT)
    if not feet.any():
        return empty
    cand = ok & ~seg.mask & (h >= low) & (h < floor_tol)
    grown = feet.copy()
    for _ in range(GROW_PX):
        nxt = ndimage.binary_dilation(grown) & (cand | grown)
        if np.array_equal(nxt, grown):
            break
        grown = nxt
    new = grown & ~seg.mask
    if not new.any():
        return empty
    d, _ = cKDTree(P[feet]).query(P[new], distance_upper_bound=REACH)
    keep = np.flatnonzero(new.ravel())[np.isfinite(d)]
    if len(keep) == 0:
        return empty
    v, u = np.divmod(keep, P.shape[1])
    sv = slice(max(0, v.min() - 2), v.max() + 3)
    su = slice(max(0, u.min() - 2), u.max() + 3)
    area = np.zeros_like(seg.mask)
    area.ravel()[keep] = True
    N = np.zeros_like(P)
    N[sv, su] = normals_from_depth(P[sv, su], (seg.mask | area)[sv, su])
    nrm = N.reshape(-1, 3)[keep]
    # no normal (no usable neighbours): the correspondences' normal test would drop them anyway
    facing = (nrm @ fl[:3] <= MAX_UP) & (np.linalg.norm(nrm, axis=1) > 0.5)
    keep = keep[facing]
    return P.reshape(-1, 3)[keep].copy(), nrm[facing], keep.astype(np.int64)


def with_feet_points(points: np.ndarray, valid: np.ndarray | None, seg, **kw):
    """`seg` with `low_foot_points` in its feet_points (camera frame; None when there are none),
    its points unchanged: for `refine_feet`."""
    from dataclasses import replace

    pts = low_foot_points(points, valid, seg, **kw)[0]
    return replace(seg, feet_points=pts if len(pts) else None)


def with_low_foot_points(points: np.ndarray, valid: np.ndarray | None, seg, **kw):
    """`seg` (a `Segmentation`) with `low_foot_points` appended to its points, normals, pixels and
    indices, their count in stats["low_feet_points"] (the mask and the rest unchanged)."""
    from dataclasses import replace

    pts, nrm, idx = low_foot_points(points, valid, seg, **kw)
    if len(pts) == 0:
        return seg
    W = np.asarray(points).shape[1]
    v, u = np.divmod(idx, W)
    pixels = None if seg.pixels is None else np.concatenate([seg.pixels, np.stack([u, v], axis=1)])
    return replace(seg, points=np.concatenate([seg.points, pts]), normals=np.concatenate([seg.normals, nrm]),
                   pixels=pixels, indices=np.concatenate([seg.indices, idx]),
                   stats=dict(seg.stats, low_feet_points=int(len(pts))))


# --- the feet's length from the toes' points, along the shape's foot-only directions ---------

FOOT_DIRECTIONS = 1        # how many foot-only shape directions the refinement moves
REFINE_ITERATIONS = 3      # correspondences found again this many times
REFINE_GATE = 0.03         # m: data -> foot vertex pairs within this
REFINE_ROBUST = 0.02       # m: Geman-McClure scale of the pairs
# m: how far behind the true surface (along its normal) the toes' points lie on average, point to
# the nearest vertex's plane: measured at the truth on synthetic Kinect v1 pairs of bodies outside
# the bench's (the sensor's noise near the floor; docs/experiments.md); subtracted from the residuals
TOE_OFFSET = 0.003

_FOOT_DIRS: dict = {}


def foot_vertex_mask(model) -> np.ndarray:
    """(V,) bool: the vertices whose dominant skin bone is a foot or its toes."""
    from .landmarks import dominant_bones

    names = np.asarray(model.bone_names)
    feet = np.char.endswith(names, "Foot") | np.char.endswith(names, "ToeBase")
    return feet[dominant_bones(model)]


def foot_directions(model, k: int = FOOT_DIRECTIONS) -> np.ndarray:
    """(R, k) shape directions that move the feet's rest vertices most against all other vertices
    (generalized eigenvectors of the feet's and the rest's basis Gram matrices, largest first).
    On the shipped model the first moves the feet 340x more (in summed squared displacement) than
    the rest of the body: a foot-length coordinate inside the shape space."""
    from scipy.linalg import eigh

    hit = _FOOT_DIRS.get(id(model))
    if hit is None or hit[0] is not model:
        F = foot_vertex_mask(model)
        B = model.basis
        AF = np.einsum("rvi,svi->rs", B[:, F], B[:, F])
        AN = np.einsum("rvi,svi->rs", B[:, ~F], B[:, ~F])
        _, U = eigh(AF, AN + 1e-6 * np.eye(len(AF)))
        hit = _FOOT_DIRS[id(model)] = (model, U[:, ::-1].copy())
    return hit[1][:, :k]


def refine_feet(model, shape: np.ndarray, poses, views, shape_prior: float = 1.5e-3,
                normal_weight: float = 3.0, k: int = FOOT_DIRECTIONS, offset: float = TOE_OFFSET) -> np.ndarray:
    """The fitted shape (R,) moved along `foot_directions` only so that the feet fit the toes'
    points: each view's `feet_points` (`low_foot_points`, model frame m) paired with the nearest
    visible vertex (kept when it is a foot's, within REFINE_GATE), point to plane less `offset` (m),
    Geman-McClure, against the Mahalanobis shape prior (weight `shape_prior`, as the last stage's).
    The poses stay. Views without feet points add nothing; with none at all the shape comes back
    unchanged. The view's other points near the floor are not used: they pull the feet's length
    the wrong way at the truth."""
    from .energies import vertex_jacobian
    from .visibility import mesh_normals, visible_vertices

    D = foot_directions(model, k)
    feet = foot_vertex_mask(model)
    sigma2 = np.asarray(model.variances, float)
    shape = np.asarray(shape, float).copy()
    if not any(getattr(v, "feet_points", None) is not None and len(v.feet_points) for v in views):
        return shape
    for _ in range(REFINE_ITERATIONS):
        H = shape_prior * (D.T / sigma2) @ D
        g = shape_prior * D.T @ (shape / sigma2)
        for view, pose in zip(views, poses):
            data = getattr(view, "feet_points", None)
            if data is None or len(data) < 10:
                continue
            V = model.pose(shape, pose).vertices
            N = mesh_normals(model, V)
            vis = visible_vertices(model, V, N, view)
            # the nearest visible vertex of any part: a shin's point is not the foot's
            dist, j = cKDTree(V[vis]).query(data, distance_upper_bound=REFINE_GATE)
            ok = np.isfinite(dist)
            ok[ok] = feet[vis[j[ok]]]
            if ok.sum() < 10:
                continue
            vert, target = vis[j[ok]], data[ok]
            uniq, inv = np.unique(vert, return_inverse=True)
            vj = vertex_jacobian(model, shape, pose, uniq, want_shape=True, want_pose=False)
            n = N[vert]
            r = np.einsum("ij,ij->i", n, V[vert] - target) - offset
            J = np.einsum("ij,ijr->ir", n, vj.shape[inv]) @ D                   # (m, k)
            w = normal_weight * (REFINE_ROBUST ** 2 / (REFINE_ROBUST ** 2 + r ** 2)) ** 2
            H += (J * w[:, None]).T @ J
            g += (J * w[:, None]).T @ r
        shape = shape - D @ np.linalg.solve(H, g)
    return shape
