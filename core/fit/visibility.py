"""Which posed model vertices a view sees, and the posed mesh's normals: the fit's correspondences
(`core.fit.personalize`) and the feet's refinement (`core.fit.toes`) both ask."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..io.camera import transform

if TYPE_CHECKING:
    from ..body.model import BodyModel
    from .personalize import ViewData

_INCIDENCE: dict = {}


def mesh_normals(model: BodyModel, vertices: np.ndarray) -> np.ndarray:
    """`skinning.vertex_normals` (V, 3) of the posed model mesh, with the vertex-face incidence
    matrix built once per model (the fit asks for normals at every iteration)."""
    key = id(model.triangles)
    entry = _INCIDENCE.get(key)
    if entry is None or entry[0] is not model.triangles:
        import scipy.sparse as sp

        tri = model.triangles
        F = len(tri)
        inc = sp.csr_matrix((np.ones(3 * F), (tri.ravel(), np.repeat(np.arange(F), 3))),
                            shape=(model.n_vertices, F))
        entry = _INCIDENCE[key] = (tri, inc)
    tri, inc = entry
    v0, v1, v2 = vertices[tri[:, 0]], vertices[tri[:, 1]], vertices[tri[:, 2]]
    n = inc @ np.cross(v1 - v0, v2 - v0)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    out[length[:, 0] == 0] = (0.0, 0.0, 1.0)
    return out


def visible_vertices(model: BodyModel, vertices: np.ndarray, normals: np.ndarray, view: ViewData,
                     resolution: int = 160) -> np.ndarray:
    """Indices of posed vertices the view's camera sees: facing it and, where a renderer is
    available, not hidden behind other parts (a z-buffer at `resolution` pixels wide)."""
    if view.camera is None:
        return np.arange(len(vertices))
    to_cam = view.camera_centre - vertices
    facing = np.einsum("ij,ij->i", normals, to_cam) > 0
    try:
        from ..synth.raster import render_depth
    except ImportError:                                       # pragma: no cover - renderer optional
        return np.flatnonzero(facing)
    cam = view.camera.resized(resolution, None)
    vc = transform(view.cam_from_model, vertices)
    depth, _ = render_depth(vc, model.triangles, cam)
    uv = np.round(cam.project(vc)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height) & (vc[:, 2] > 0)
    seen = np.zeros(len(vertices), bool)
    u, v = uv[inside, 0], uv[inside, 1]
    d = depth[v, u]
    seen[np.flatnonzero(inside)] = (d > 0) & (vc[inside, 2] <= d + 0.03)
    return np.flatnonzero(facing & seen)
