"""Specialised kernels for the real-time tracker: pose-only skinning and Jacobians of a fixed
vertex subset of one person, and a small Gauss-Newton ICP step.

The general code path (`core.fit.energies.vertex_jacobian` + `core.fit.problem.fit` + `core.fit.solver`)
handles any mix of shape and poses over many views; per tracked frame that generality costs
milliseconds of Python overhead (sparse matrices rebuilt, a Python loop over every DOF in the
forward kinematics, full-mesh z-buffers for visibility). Here the shape is fixed, so everything
that depends only on it is computed once (`PoseKernel`): the subset's shaped rest positions and
normals, its dense skin weights, which bones lie below each DOF, the bone tree by levels. Per pose
evaluation what is left is a handful of small batched matrix products:

- forward kinematics with all DOF rotations at once (Rodrigues on precomputed axis matrices),
  each bone's local rotation composed per DOF slot, then one 3x3 product per bone on plain lists
  (not a Python loop over 57 DOFs with array writes), in the same product-of-exponentials
  convention as `core.body.kinematics.forward_kinematics` (a test checks they agree);
- linear blend skinning of the subset (seed eq. 4) and its normals (rotation part only, eq. 5);
- the pose Jacobian of the subset, d v_n / d theta_k = omega'_k x (sum_b w_nb [b below k] g_b(x_n)
  - W_nk q'_k) with W_nk = sum_b w_nb [b below k] (the twist form of `core.body.kinematics`), the sum
  over bones as one dense matrix product with the bone-below-DOF table.

`gauss_newton_step` turns correspondences into the 60x60 normal equations without forming the
per-correspondence Jacobian rows: each correspondence i on vertex n contributes
w_i J_n^T (a N N^T + b I) J_n, so the rows are first summed per vertex (3x3 blocks).
"""
from __future__ import annotations

import numpy as np

from . import kernels_numba as _jit
from ..body.model import BodyModel
from ..body.skinning import vertex_normals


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


class PoseKernel:
    """Everything about one person's vertex subset that does not change with the pose.

    model, shape (R,); index (N,) vertex indices. Attributes: X (N, 3) shaped rest positions,
    normals0 (N, 3) rest normals (of the full shaped mesh), W (N, B) dense skin weights, heads
    (B, 3) rest joints, below_dof (B, D) 1 where bone b is DOF k's bone or lies below it,
    Wd (N, D) = W @ below_dof; for the compiled kernels (`core.track.kernels_numba`) the same weights as
    padded sparse tables widx / ww (N, S) and each vertex's non-zero Jacobian columns cols (N, C),
    ncol (N,). jit: use the compiled kernels (None: when numba is there); the numpy path is the
    reference and gives the same numbers to rounding.
    """

    def __init__(self, model: BodyModel, shape, index: np.ndarray, jit: bool | None = None,
                 rest: tuple[np.ndarray, np.ndarray] | None = None):
        shape = model._shape(shape)
        self.model = model
        self.index = np.asarray(index, dtype=np.int64)
        # rest: the person's rest vertices and their normals (V, 3) each, when the caller has
        # them (the full mesh's normals are most of a kernel's set-up)
        if rest is None:
            full = model.rest_vertices(shape)
            rest = (full, vertex_normals(full, model.triangles))
        full, normals = rest
        self.X = full[self.index]
        self.normals0 = normals[self.index]
        self.W = model.weights[self.index].toarray()
        # contiguous and of fixed dtypes: the compiled kernels take them as they are
        self.heads = np.ascontiguousarray(model.joints(shape)[0], dtype=np.float64)
        self.parents = np.ascontiguousarray(model.parents, dtype=np.int64)
        dofs = model.dofs
        self.dof_bone = np.ascontiguousarray(dofs.bone, dtype=np.int64)
        self.axes = np.ascontiguousarray(dofs.axes, dtype=np.float64)
        self.lower, self.upper = np.asarray(dofs.lower), np.asarray(dofs.upper)
        B, D = model.n_bones, len(dofs.bone)
        self.B, self.D = B, D
        self.below_dof = np.ascontiguousarray(model.ancestors[:, self.dof_bone])
        self.Wd = self.W @ self.below_dof
        self.below_dof_f = self.below_dof.astype(np.float64)
        # Rodrigues: exp(K theta) = I + sin(theta) K + (1 - cos(theta)) K^2 for the unit axes
        a = self.axes
        K = np.zeros((D, 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        self.K, self.K2 = K, K @ K
        # each DOF's position within its bone (DOFs of a bone are contiguous and apply in order)
        slot = np.zeros(D, dtype=np.int64)
        for k in range(1, D):
            slot[k] = slot[k - 1] + 1 if self.dof_bone[k] == self.dof_bone[k - 1] else 0
        self.slots = [np.flatnonzero(slot == j) for j in range(int(slot.max()) + 1)]
        self.order = [(int(b), int(self.parents[b])) for b in range(B)]    # parents come first
        self.eye = np.broadcast_to(np.eye(3), (B, 3, 3))
        self.jit = _jit.AVAILABLE if jit is None else bool(jit) and _jit.AVAILABLE
        self._sparse_tables()

    def _sparse_tables(self) -> None:
        """widx, ww, cols, ncol (see the class) from W and Wd."""
        nz = self.W > 0
        S = max(1, int(nz.sum(axis=1).max())) if len(self.W) else 1
        order = np.argsort(~nz, axis=1, kind="stable")[:, :S]           # each row's bones first
        self.widx = np.ascontiguousarray(order, dtype=np.int64)
        self.ww = np.ascontiguousarray(np.take_along_axis(self.W, order, axis=1) * np.take_along_axis(nz, order, axis=1))
        live = np.concatenate([np.ones((len(self.Wd), 3), bool), self.Wd != 0], axis=1)
        C = int(live.sum(axis=1).max()) if len(self.Wd) else 3
        cols = np.argsort(~live, axis=1, kind="stable")[:, :C]
        self.ncol = np.ascontiguousarray(live.sum(axis=1), dtype=np.int64)
        self.cols = np.ascontiguousarray(np.where(np.arange(C)[None] < self.ncol[:, None], cols, -1), dtype=np.int64)

    def with_index(self, index: np.ndarray) -> "PoseKernel":
        """A kernel on another vertex subset of the same person (shares the skeleton tables)."""
        k = object.__new__(PoseKernel)
        k.__dict__.update(self.__dict__)
        k.index = np.asarray(index, dtype=np.int64)
        pos = np.searchsorted(self.index, k.index)
        if np.any(pos >= len(self.index)) or np.any(self.index[np.minimum(pos, len(self.index) - 1)] != k.index):
            raise ValueError("with_index needs a subset of the kernel's vertices")
        k.X, k.normals0, k.W, k.Wd = self.X[pos], self.normals0[pos], self.W[pos], self.Wd[pos]
        k._sparse_tables()
        return k

    # --- kinematics -------------------------------------------------------------------------
    def fk(self, pose: np.ndarray):
        """Bone transforms R (B, 3, 3), t (B, 3) and the spatial DOF axes omega (D, 3) and axis
        points (D, 3) of pose (3 + D,), as `core.body.kinematics.forward_kinematics`."""
        pose = np.asarray(pose, dtype=np.float64)
        if self.jit:
            return _jit.fk(pose, self.K, self.K2, self.dof_bone, self.heads, self.parents, self.axes)
        th = pose[3:]
        rot = np.eye(3) + np.sin(th)[:, None, None] * self.K + (1.0 - np.cos(th))[:, None, None] * self.K2
        L = np.array(self.eye)
        pre = np.empty((self.D, 3, 3))
        for ks in self.slots:
            bs = self.dof_bone[ks]
            pre[ks] = L[bs]
            L[bs] = L[bs] @ rot[ks]
        q = self.heads
        off = q - np.einsum("bij,bj->bi", L, q)            # (I - L_b) q_b: the joint stays put
        # one small product per bone in tree order, on Python lists of 3x3 arrays: cheaper than
        # batching by tree level, whose fancy indexing costs more than the products themselves
        Ls, offs = list(L), list(off)
        Rl, tl, Rpl, tpl = [None] * self.B, [None] * self.B, [None] * self.B, [None] * self.B
        eye, t0 = np.eye(3), pose[:3]
        for b, p in self.order:
            Rpb, tpb = (eye, t0) if p < 0 else (Rl[p], tl[p])
            Rpl[b], tpl[b] = Rpb, tpb
            Rl[b] = Rpb @ Ls[b]
            tl[b] = Rpb @ offs[b] + tpb
        R, t, Rp, tp = np.array(Rl), np.array(tl), np.array(Rpl), np.array(tpl)
        b = self.dof_bone
        omega = np.einsum("kij,kj->ki", Rp[b] @ pre, self.axes)
        point = np.einsum("kij,kj->ki", Rp[b], q[b]) + tp[b]
        return R, t, omega, point

    def joints(self, pose: np.ndarray, fk=None) -> np.ndarray:
        """Posed bone heads (B, 3), as `BodyModel.posed_joints`."""
        R, t = (fk or self.fk(pose))[:2]
        return np.einsum("bij,bj->bi", R, self.heads) + t

    def positions(self, fk) -> np.ndarray:
        """Posed subset vertices (N, 3) for fk = self.fk(pose), without their normals."""
        R, t = fk[:2]
        if self.jit:
            return _jit.skin(R, t, self.X, self.normals0, self.widx, self.ww, False)[0]
        A = (self.W @ R.reshape(self.B, 9)).reshape(-1, 3, 3)
        return np.einsum("nij,nj->ni", A, self.X) + self.W @ t

    def skin(self, fk) -> tuple[np.ndarray, np.ndarray]:
        """Posed subset vertices (N, 3) and unit normals (N, 3) for fk = self.fk(pose)."""
        R, t = fk[:2]
        if self.jit:
            return _jit.skin(R, t, self.X, self.normals0, self.widx, self.ww, True)
        A = (self.W @ R.reshape(self.B, 9)).reshape(-1, 3, 3)
        V = np.einsum("nij,nj->ni", A, self.X) + self.W @ t
        N = np.einsum("nij,nj->ni", A, self.normals0)
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        return V, N

    def jacobian(self, fk, rows: np.ndarray | None = None) -> np.ndarray:
        """d v_n / d pose (n, 3, 3 + D) of the subset vertices `rows` (default all)."""
        R, t, omega, point = fk
        if self.jit:
            rows = np.arange(len(self.X)) if rows is None else np.asarray(rows, dtype=np.int64)
            return _jit.jacobian(R, t, omega, point, self.X, self.widx, self.ww, self.below_dof, self.Wd, rows)
        sel = slice(None) if rows is None else rows
        X, Wd, W = self.X[sel], self.Wd[sel], self.W[sel]
        n, B = len(X), self.B
        # g_b(x_n) for every bone, weighted, coordinate-major: P_inb = w_nb (R_b x_n + t_b)_i
        # (3, n, B); then Y_ink = sum_b w_nb [b below k] g_b(x_n)_i is one matrix product with
        # below_dof (B, D). Dense over all 31 bones, but a few BLAS products on contiguous arrays
        # beat gathering the few bones that weight each vertex and multiplying in small batches.
        G = np.matmul(X, R.transpose(1, 2, 0)) + t.T[:, None, :]           # (3, n, B)
        G *= W[None]
        Y = (G.reshape(3 * n, B) @ self.below_dof_f).reshape(3, n, self.D)
        Z = Y - point.T[:, None, :] * Wd[None]                              # (3, n, D)
        J = np.empty((n, 3, 3 + self.D))
        J[:, :, :3] = np.eye(3)
        ox, oy, oz = omega[:, 0], omega[:, 1], omega[:, 2]
        J[:, 0, 3:] = oy * Z[2] - oz * Z[1]
        J[:, 1, 3:] = oz * Z[0] - ox * Z[2]
        J[:, 2, 3:] = ox * Z[1] - oy * Z[0]
        return J


def plane_normal_equations(kernel: PoseKernel, fk, rows: np.ndarray, normal: np.ndarray, offset: np.ndarray,
                           weight: np.ndarray):
    """Gauss-Newton normal equations (H (n, n), g (n,)) of sum_i weight_i (<v_i, N> - <q_i, N>)^2
    for subset vertices `rows` (K,) against planes sharing one unit normal N (3,), offset_i (K,) =
    <v_i - q_i, N> (m) at the current pose; n = 3 + D. The same as `normal_equations` with
    plane=1, point=0 and every normal N, but only the Jacobian's projection on N is formed:
    N . (omega_k x Z) = Z . (N x omega_k), so no per-vertex 3 x n blocks (the floor term)."""
    R, t, omega, point = fk
    k = kernel
    if k.jit:
        return _jit.plane_normal_equations(R, t, omega, point, k.X, k.widx, k.ww, k.below_dof, k.Wd, k.cols, k.ncol,
                                           np.asarray(rows, dtype=np.int64), np.asarray(normal, dtype=np.float64),
                                           np.asarray(offset, dtype=np.float64), np.asarray(weight, dtype=np.float64))
    X, Wd, W = k.X[rows], k.Wd[rows], k.W[rows]
    m, B = len(X), k.B
    G = np.matmul(X, R.transpose(1, 2, 0)) + t.T[:, None, :]               # (3, m, B)
    G *= W[None]
    Y = (G.reshape(3 * m, B) @ k.below_dof_f).reshape(3, m, k.D)
    c = np.cross(normal[None, :], omega)                                     # (D, 3): N x omega_k
    a = np.empty((m, 3 + k.D))
    a[:, :3] = normal
    # sum_i Z_i c_ki with Z = Y - W_nk q'_k: the q' part is W_nk (q'_k . c_k)
    a[:, 3:] = np.einsum("imk,ki->mk", Y, c) - Wd * np.einsum("ki,ki->k", point, c)[None]
    aw = a * weight[:, None]
    return aw.T @ a, aw.T @ offset


def normal_equations(kernel: PoseKernel, fk, V: np.ndarray, vertex: np.ndarray, target: np.ndarray,
                     normal: np.ndarray, weight: np.ndarray, plane: float = 1.0, point: float = 0.2,
                     jacobian: np.ndarray | None = None):
    """Gauss-Newton normal equations (H (n, n), g (n,), energy) of sum_i weight_i (plane
    <v - q, N>^2 + point |v - q|^2) over correspondences i: subset vertex `vertex` (K,), target
    q (K, 3), unit normal N (K, 3), weight (K,). n = 3 + D. jacobian: optional (N, 3, n) of all
    subset vertices, e.g. from an earlier iteration of the same frame (a slightly stale Jacobian
    still gives a descent direction, for a fraction of the cost); else computed here."""
    d = V[vertex] - target                                                  # (K, 3)
    dn = np.einsum("ki,ki->k", d, normal)
    energy = float(np.sum(weight * (plane * dn * dn + point * np.einsum("ki,ki->k", d, d))))
    # per correspondence M_i = w_i (plane N N^T + point I), summed per vertex
    used, inv = np.unique(vertex, return_inverse=True)
    M = (plane * weight)[:, None, None] * normal[:, :, None] * normal[:, None, :]
    M[:, [0, 1, 2], [0, 1, 2]] += (point * weight)[:, None]
    Mr = np.einsum("kij,kj->ki", M, d)
    m = len(used)
    cols = np.concatenate([M.reshape(-1, 9), Mr], axis=1)                  # (K, 12)
    # per-vertex sums, one bincount per column (much faster than np.add.at or a sparse product)
    sums = np.stack([np.bincount(inv, weights=c, minlength=m) for c in cols.T], axis=1)
    Ms, rs = sums[:, :9], sums[:, 9:]
    J = kernel.jacobian(fk, used) if jacobian is None else jacobian[used]  # (m, 3, n)
    MJ = np.matmul(Ms.reshape(m, 3, 3), J)
    n = J.shape[2]
    H = J.reshape(3 * m, n).T @ MJ.reshape(3 * m, n)
    g = J.reshape(3 * m, n).T @ rs.reshape(3 * m)
    return H, g, energy
