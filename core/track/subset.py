"""The tracker's vertex subsets of one person: area-uniform over the surface (the fitted and
the screening levels) and spread over a region (the soles)."""
from __future__ import annotations

import numpy as np

from ..body.model import BodyModel


def vertex_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """A third of the area of the triangles around each vertex (V,), m^2."""
    v0, v1, v2 = (vertices[triangles[:, i]] for i in range(3))
    a = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    return np.bincount(triangles.ravel(), weights=np.repeat(a / 3.0, 3), minlength=len(vertices))


def dominant_bones(model: BodyModel) -> np.ndarray:
    """The bone with the largest skin weight of each vertex (V,)."""
    return np.asarray(model.weights.toarray().argmax(axis=1)).ravel()     # dense: sparse argmax is slow


def surface_subset(model: BodyModel, shape, n: int, min_per_bone: int = 6, seed: int = 0,
                   rest: np.ndarray | None = None, dominant: np.ndarray | None = None) -> np.ndarray:
    """Sorted vertex indices (about n) spread evenly over the body's surface (area-weighted
    sampling: the mesh is much denser on the face and hands than on the trunk), with at least
    `min_per_bone` vertices dominated by each bone that has degrees of freedom, so that every
    moving limb segment, however small, has vertices to be fitted with (rigid bones such as the
    fingers get no minimum: over-sampling a hand makes it cling to whatever depth is near).
    rest (V, 3) m, dominant (V,): the person's rest vertices and `dominant_bones(model)`, when
    the caller has them already (a tracker makes several subsets of one body)."""
    rng = np.random.default_rng(seed)
    rest = model.rest_vertices(shape) if rest is None else rest
    area = vertex_areas(rest, model.triangles)
    p = area / area.sum()
    n = min(n, int(np.count_nonzero(p)))
    pick = set(rng.choice(model.n_vertices, n, replace=False, p=p).tolist())
    dominant = dominant_bones(model) if dominant is None else dominant
    for b in np.intersect1d(np.unique(dominant), model.dofs.bone):
        own = np.flatnonzero(dominant == b)
        have = [i for i in own if i in pick]
        need = min(min_per_bone, len(own)) - len(have)
        if need > 0:
            rest_own = np.setdiff1d(own, have)
            q = area[rest_own] + 1e-12
            pick.update(rng.choice(rest_own, need, replace=False, p=q / q.sum()).tolist())
    return np.array(sorted(pick), dtype=np.int64)


def spread_subset(points: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sorted at most n of the vertices `index` spread over their positions points[index]
    (farthest-point sampling from the first), for a cheaper floor term than all ~600 sole
    vertices (`TrackerSettings.n_soles`)."""
    index = np.asarray(index)
    if len(index) <= n:
        return index
    P = points[index]
    pick = [0]
    d = np.linalg.norm(P - P[0], axis=1)
    for _ in range(n - 1):
        pick.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(P - P[pick[-1]], axis=1))
    return np.sort(index[pick])
