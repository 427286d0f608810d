"""Depth features for the pose-database look-up: geodesic extrema of the person's point cloud.

Following Baak et al. (ICCV 2011): on a graph joining neighbouring depth pixels of the person
(8-neighbours, edges across depth jumps dropped, weights = 3D distances), start at the point
nearest the centroid and repeatedly take the point geodesically farthest from all points taken
so far. The first five extrema are, for most poses, the head, the hands and the feet.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra



def pixel_graph(pixels: np.ndarray, points: np.ndarray, max_jump: float = 0.05) -> sp.csr_matrix:
    """Sparse symmetric graph (M, M) over person pixels (M, 2) (u, v) with their 3D points (M, 3)."""
    u, v = pixels[:, 0].astype(np.int64), pixels[:, 1].astype(np.int64)
    W = int(u.max()) + 2
    key = v * W + u
    order = np.argsort(key)
    skey = key[order]
    rows, cols = [], []
    for du, dv in ((1, 0), (0, 1), (1, 1), (-1, 1)):
        target = (v + dv) * W + (u + du)
        pos = np.searchsorted(skey, target)
        pos = np.minimum(pos, len(skey) - 1)
        hit = skey[pos] == target
        rows.append(np.flatnonzero(hit))
        cols.append(order[pos[hit]])
    r, c = np.concatenate(rows), np.concatenate(cols)
    w = np.linalg.norm(points[r] - points[c], axis=1)
    keep = w < max_jump
    r, c, w = r[keep], c[keep], np.maximum(w[keep], 1e-6)
    g = sp.csr_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                      shape=(len(points), len(points)))
    return g


def geodesic_extrema(points: np.ndarray, pixels: np.ndarray, n: int = 5, step: int = 2,
                     graph_search=None) -> np.ndarray:
    """The first n geodesic extrema (n, 3) of a person's points (M, 3) with pixels (M, 2); the
    grid is thinned to every `step`-th pixel for speed. Points unreachable from the centre (other
    blobs) are ignored. graph_search(U, P, max_jump): the shortest-path search over the thinned
    pixels U (m, 2) and points P (m, 3), a function search(start, limit) -> distances (m,)
    (`core.track.kernels_numba.graph_search`, compiled); default scipy's sparse graph and
    dijkstra (the reference: the same extrema)."""
    keep = (pixels[:, 0] % step == 0) & (pixels[:, 1] % step == 0)
    P, U = points[keep], pixels[keep] // step
    if len(P) < n + 1:
        raise ValueError("too few points for geodesic extrema")
    start = int(np.argmin(np.linalg.norm(P - P.mean(axis=0), axis=1)))
    if graph_search is not None:
        search = graph_search(U, P, 0.05 * step)
    else:
        g = pixel_graph(U, P, max_jump=0.05 * step)

        def search(i, limit=np.inf):
            return dijkstra(g, indices=i, limit=limit)
    dist = search(start)
    reach = np.isfinite(dist)
    out = []
    best = np.where(reach, dist, -1.0)
    for i in range(n):
        far = int(np.argmax(best))
        out.append(P[far])
        if i == n - 1:
            break
        # only points nearer to the new extremum than the current farthest distance can change
        # the minimum: the search stops there (points beyond come back as inf), which prunes
        # most of the graph once a few extrema are taken
        d = search(far, float(best[far]))
        best = np.minimum(best, np.where(reach, d, -1.0))
    return np.array(out)
