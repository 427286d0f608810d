"""Body parts in the tracker's correspondences: which data labels a model vertex may pair with.

With `TrackerSettings.parts` the frame's sampled points carry the part forest's labels
(`FrameData.labels`, `core.track.parts`), and each fitted vertex the part of its dominant bone
(`core.track.parts.vertex_parts`). A vertex then pairs, in the Gauss-Newton terms of
`Kernels.icp_terms`, only with the nearest data point whose label is its own part or a part
next to it on the body (`part_neighbours`: the parts sharing a triangle of the model's mesh), or
a point the forest is unsure of. The fit statistics keep the unrestricted pairs, so the checks
and hypothesis scores are those of the tracker without parts.
"""
from __future__ import annotations

import numpy as np

from .parts import N_PARTS, PART_NAMES, vertex_parts

UNKNOWN = N_PARTS            # the label column of a point without a confident label


def part_neighbours(model) -> np.ndarray:
    """(P, P) bool: parts p and q are the same or share a triangle of the model's mesh."""
    vp = vertex_parts(model.weights, model.bone_names, model.mean[:, 0])
    tri = vp[np.asarray(model.triangles, dtype=np.int64)]
    out = np.eye(N_PARTS, dtype=bool)
    for a in range(tri.shape[1]):
        for b in range(tri.shape[1]):
            out[tri[:, a], tri[:, b]] = True
    return out


ARM_PARTS = tuple(PART_NAMES.index(f"{p}_{side}") for side in ("left", "right")
                  for p in ("upper_arm", "forearm", "hand"))


def vertex_compat(model, index: np.ndarray, neighbours: np.ndarray | None = None,
                  arms_only: bool = False) -> np.ndarray:
    """(N, P + 1) bool, C-contiguous: per model vertex of `index` (N,), the data labels it may
    pair with (its own part, the parts next to it, and `UNKNOWN`). arms_only: only the vertices
    of the upper arms, forearms and hands (`ARM_PARTS`) are restricted; every other vertex may
    pair with any label."""
    nb = part_neighbours(model) if neighbours is None else neighbours
    vp = vertex_parts(model.weights, model.bone_names, model.mean[:, 0])[np.asarray(index, dtype=np.int64)]
    out = np.ones((len(vp), N_PARTS + 1), dtype=bool)
    out[:, :N_PARTS] = nb[vp]
    if arms_only:
        out[~np.isin(vp, ARM_PARTS)] = True
    return np.ascontiguousarray(out)


def point_labels(probs: np.ndarray, min_prob: float) -> np.ndarray:
    """Labels (n,) int64 of points with part probabilities (n, P): the most probable part, or
    `UNKNOWN` where its probability is below min_prob."""
    if len(probs) == 0:
        return np.zeros(0, dtype=np.int64)
    lab = np.argmax(probs, axis=1).astype(np.int64)
    return np.where(probs[np.arange(len(lab)), lab] >= min_prob, lab, UNKNOWN)


def part_tables(kernel, data):
    """(vertex compat (N, P + 1) bool, point labels (p,) int64) when both the kernel (its
    `part_ok`) and the frame (its `labels`) have parts, else (None, None)."""
    ok = getattr(kernel, "part_ok", None)
    lab = getattr(data, "labels", None)
    if ok is None or lab is None or len(lab) != len(data.points):
        return None, None
    return ok, lab


# neighbours a k-d tree query returns per vertex or point: the nearest compatible one is the first
# compatible among them; a row with none among them and all of them within reach asks for K_WIDE
# (an arm vertex in the trunk's points: the 8 nearest are all trunk), then is searched in full
K_NEAR = 8
K_WIDE = 64


def _first_compatible(tree, Q, n_other: int, ok_of, bound: float, other: np.ndarray, ok_rows):
    """Per query row of Q (m, 3): (distance (m,), index (m,)) of its nearest row of `other` (the
    n_other points of `tree`) that ok_of(rows (m,), candidates (m, k)) -> (m, k) bool allows,
    within bound (inf and n_other where none); ok_rows(rows) -> (r, n_other) bool for the full
    search."""
    m = len(Q)
    d, j = np.full(m, np.inf), np.full(m, n_other, dtype=np.int64)
    if not m or not n_other:
        return d, j
    rest = np.arange(m)
    for k in sorted({min(K_NEAR, n_other), min(K_WIDE, n_other)}):
        # the k nearest in order of distance: the first compatible one among them is the nearest
        dd, jj = tree.query(Q[rest], k=k, distance_upper_bound=bound)
        dd, jj = dd.reshape(len(rest), k), jj.reshape(len(rest), k)
        valid = jj < n_other
        comp = valid & ok_of(rest, np.minimum(jj, n_other - 1))
        has = comp.any(axis=1)
        first = comp.argmax(axis=1)
        rows = np.flatnonzero(has)
        d[rest[rows]], j[rest[rows]] = dd[rows, first[rows]], jj[rows, first[rows]]
        # k within reach and none compatible: look farther (with all of them, there is none)
        rest = rest[~has & valid[:, -1]] if k < n_other else rest[:0]
        if not len(rest):
            break
    for lo in range(0, len(rest), 256):
        r = rest[lo:lo + 256]
        D = np.linalg.norm(Q[r, None, :] - other[None], axis=2)
        D[~ok_rows(r) | ~(D < bound)] = np.inf
        best = np.argmin(D, axis=1)
        db = D[np.arange(len(r)), best]
        hit = np.isfinite(db)
        d[r[hit]], j[r[hit]] = db[hit], best[hit]
    return d, j


def nearest_compatible(V: np.ndarray, vok: np.ndarray, P: np.ndarray, labP: np.ndarray, bound: float,
                       tree=None):
    """Nearest neighbours both ways between vertices V (a, 3) and points P (p, 3) with labels labP
    (p,) among compatible pairs only (vok (a, L) bool: vertex i may pair with point j when
    vok[i, labP[j]]), within `bound` m: (d1 (a,), j1 (a,)) each vertex's nearest point, (d2 (p,),
    j2 (p,)) each point's nearest vertex; inf and the other set's size where there is none (as
    cKDTree.query with distance_upper_bound). Each side's K_NEAR nearest of the other from one
    k-d tree, the first compatible of them; rows with none compatible among them, all within
    bound, are searched in full. `tree`: a cKDTree over P the caller keeps (made here without)."""
    from scipy.spatial import cKDTree

    labP = np.asarray(labP, dtype=np.int64)
    if tree is None and len(P):
        tree = cKDTree(P)
    d1, j1 = _first_compatible(tree, V, len(P), lambda i, c: vok[i[:, None], labP[c]], bound, P,
                               lambda r: vok[r][:, labP])
    d2, j2 = _first_compatible(cKDTree(V) if len(V) else None, P, len(V), lambda i, c: vok[c, labP[i][:, None]],
                               bound, V, lambda r: vok[:, labP[r]].T)
    return d1, j1, d2, j2


def compatible_pairs(V: np.ndarray, seen: np.ndarray, fac: np.ndarray, vok: np.ndarray, P: np.ndarray,
                     labP: np.ndarray, bound: float, tree):
    """The unrestricted and the compatible nearest pairs of one ICP iteration in one go: (d1, j1,
    d2, j2) as `Kernels.pairs` (each seen vertex's nearest point of P (p, 3), in the order of
    np.flatnonzero(seen); each point's nearest facing vertex, index into fac) and (e1, k1, e2, k2)
    the same among compatible pairs only (`nearest_compatible`: vertex i may pair with point j
    when vok[i, labP[j]]), within `bound` m; `tree` a cKDTree over P. A row whose unrestricted
    nearest is compatible (or that has none) keeps it; only the others search their K_NEAR
    nearest (with parts_arms_only every trunk and leg vertex allows every label, so that is the
    arms' few rows and the points nearest to them). The same pairs as `nearest_compatible` on
    V[fac] up to ties, with one k-d tree over the facing vertices and one nearest query each way
    instead of two trees and a K_NEAR query each way."""
    from scipy.spatial import cKDTree

    labP = np.asarray(labP, dtype=np.int64)
    nP, nF = len(P), len(fac)
    vis = np.flatnonzero(seen)
    Vf = V[fac]
    d1, j1 = tree.query(V[vis], distance_upper_bound=bound)
    ftree = cKDTree(Vf)
    d2, j2 = ftree.query(P, distance_upper_bound=bound)
    e1, k1 = d1.copy(), j1.copy()
    need = np.flatnonzero((j1 < nP) & ~vok[vis, labP[np.minimum(j1, nP - 1)]])
    if len(need):
        rows = vis[need]
        e1[need], k1[need] = _first_compatible(tree, V[rows], nP, lambda i, c: vok[rows[i][:, None], labP[c]], bound,
                                               P, lambda r: vok[rows[r]][:, labP])
    e2, k2 = d2.copy(), j2.copy()
    need = np.flatnonzero((j2 < nF) & ~vok[fac[np.minimum(j2, nF - 1)], labP])
    if len(need):
        vf = vok[fac]
        e2[need], k2[need] = _first_compatible(ftree, P[need], nF, lambda i, c: vf[c, labP[need[i]][:, None]], bound,
                                               Vf, lambda r: vf[:, labP[need[r]]].T)
    return d1, j1, d2, j2, e1, k1, e2, k2


def attach(tracker) -> None:
    """Give the tracker's fitted and screening kernels their vertices' compatible labels
    (`part_ok`) and the tracker the forest (`part_forest`)."""
    from .parts import shipped_forest

    nb = part_neighbours(tracker.model)
    for k in {id(tracker.kernel): tracker.kernel, id(tracker.coarse_kernel): tracker.coarse_kernel}.values():
        k.part_ok = vertex_compat(tracker.model, k.index, nb, tracker.settings.parts_arms_only)
        k.part_fallback = tracker.settings.parts_fallback
    tracker.part_forest = shipped_forest()


def pixel_probs(tracker, forest, zimg: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The forest's part probabilities (n, P) float32 at person pixels (n, 2) (u, v) of a frame
    whose person depth is zimg (H, W) m (0 off the person), on the tracker's backend, and the
    person depth image (H, W) the forest read (`core.track.parts.person_depth`)."""
    from .parts import person_depth, predict_pixels

    dp = person_depth(zimg, zimg > 0, forest.background)
    backend = "numpy" if tracker.settings.backend == "numpy" else "auto"
    return predict_pixels(forest, dp, pixels[:, 1], pixels[:, 0], tracker.camera, backend), dp


def sample_labels(tracker, zimg: np.ndarray, pixels: np.ndarray, person: np.ndarray | None = None) -> np.ndarray:
    """Labels (n,) int64 of the sampled person pixels (n, 2) (u, v) of a frame whose person depth
    is zimg (H, W) m (0 off the person): the forest's most probable part, or `UNKNOWN`. With
    `TrackerSettings.parts_smooth` r > 0 and `person` (m, 2) (u, v), every person pixel is
    labelled and each sample takes the mean of the probabilities over the person pixels of its
    (2r + 1)^2 window (`smooth_probs`)."""
    r = tracker.settings.parts_smooth
    if r > 0 and person is not None and len(person):
        probs, _ = pixel_probs(tracker, tracker.part_forest, zimg, person)
        probs = smooth_probs(probs, person, pixels, zimg.shape, r)
    else:
        probs, _ = pixel_probs(tracker, tracker.part_forest, zimg, pixels)
    return point_labels(probs, tracker.settings.parts_min_prob)


def smooth_probs(probs: np.ndarray, person: np.ndarray, pixels: np.ndarray, shape: tuple, r: int) -> np.ndarray:
    """(n, P) float32: per pixel of `pixels` (n, 2) (u, v), the mean of the part probabilities
    `probs` (m, P) of the person pixels `person` (m, 2) (u, v) within its (2r + 1)^2 window of an
    image of `shape` (H, W) (the pixel itself counts when it is a person pixel). A structured-light
    person's depth noise scatters single wrong labels over the trunk (arm parts among them, which
    the arm's vertices then pair with); the window's vote removes most of them
    (docs/experiments.md, "A runner's far arm under Kinect v1 noise (session 23)")."""
    from scipy.ndimage import uniform_filter

    H, W = shape
    u, v = person[:, 0], person[:, 1]
    # only the person's box (grown by r) is filtered
    u0, v0 = max(0, int(u.min()) - r), max(0, int(v.min()) - r)
    u1, v1 = min(W, int(u.max()) + r + 1), min(H, int(v.max()) + r + 1)
    k = probs.shape[1]
    img = np.zeros((k + 1, v1 - v0, u1 - u0), np.float32)
    img[:k, v - v0, u - u0] = probs.T
    img[k, v - v0, u - u0] = 1.0
    img = uniform_filter(img, size=(1, 2 * r + 1, 2 * r + 1), mode="constant")
    pu, pv = pixels[:, 0] - u0, pixels[:, 1] - v0
    out = img[:k, pv, pu] / np.maximum(img[k, pv, pu], 1e-12)
    return np.ascontiguousarray(out.T, dtype=np.float32)
