"""The tracker's kernels in numpy (`NumpyKernels`, see `core.track.kernels.Kernels`): the
reference the compiled ones in `core.track.kernels_numba` are checked against.

- forward kinematics with all DOF rotations at once (Rodrigues on precomputed axis matrices),
  each bone's local rotation composed per DOF slot, then one 3x3 product per bone on plain lists;
- linear blend skinning of the subset (seed eq. 4) and its normals (rotation part only, eq. 5);
- the pose Jacobian of the subset, d v_n / d theta_k = omega'_k x (sum_b w_nb [b below k] g_b(x_n)
  - W_nk q'_k) with W_nk = sum_b w_nb [b below k] (the twist form of `core.body.kinematics`), the
  sum over bones as one dense matrix product with the bone-below-DOF table;
- the normal equations without forming the per-correspondence Jacobian rows: correspondence i
  on vertex n contributes w_i J_n^T (a N N^T + b I) J_n, so the rows are first summed per vertex;
- visibility against the depth, correspondences by k-d trees, the fit statistics and the
  Gauss-Newton update.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..fit.segment import pixel_normals
from .features import geodesic_extrema
from .part_pairs import compatible_pairs, part_tables


def free_space_targets(V, facing, gap, T, fx, fy, cx, cy, depth, near, near_dist, origin, min_px, ahead, max_push):
    """Where the free-space term pushes posed vertices V (n, 3) (model frame, m) that the camera
    sees through: (rows (K,) int into V, targets (K, 3) model frame). Only vertices `facing` the
    camera (n,) bool count, with `gap` (n,) (observed minus vertex depth, inf where the pixel shows
    no person; see `Kernels.visibility`), T (4, 4) camera from model, (fx, fy, cx, cy) the
    intrinsics (px). In front of the person's depth by more than `ahead` m: back along the ray
    onto that depth. Over pixels without the person whose reading in the frame's whole `depth`
    (H, W) m lies behind the vertex by more than `ahead` (the camera sees past it; no reading, the
    floor under a foot or a box in front tell nothing), `near_dist` (h, w) px or more from the
    person: to the nearest person pixel `near` (2, h, w) (v, u) at the vertex's depth; both
    tables cover the image window from pixel `origin` (u0, v0), pixels beyond it are clamped onto
    it. Each push is at most `max_push` m long."""
    Vc = V @ T[:3, :3].T + T[:3, 3]
    z = np.maximum(Vc[:, 2], 1e-6)
    h, w = near_dist.shape
    H, W = depth.shape
    ui = np.clip(np.rint(fx * Vc[:, 0] / z + cx).astype(np.int64), 0, W - 1)   # facing: inside already
    vi = np.clip(np.rint(fy * Vc[:, 1] / z + cy).astype(np.int64), 0, H - 1)
    u, v = np.clip(ui - origin[0], 0, w - 1), np.clip(vi - origin[1], 0, h - 1)
    front = facing & np.isfinite(gap) & (gap > ahead)
    out = facing & ~np.isfinite(gap) & (depth[vi, ui] > Vc[:, 2] + ahead) & (near_dist[v, u] >= min_px)
    target = Vc.copy()
    target[front] *= ((z[front] + gap[front]) / z[front])[:, None]
    nu = near[1, v[out], u[out]] + origin[0]
    nv = near[0, v[out], u[out]] + origin[1]
    target[out, 0] = (nu - cx) / fx * z[out]
    target[out, 1] = (nv - cy) / fy * z[out]
    rows = np.flatnonzero(front | out)
    d = target[rows] - Vc[rows]
    length = np.sqrt((d * d).sum(axis=1))
    d *= np.minimum(1.0, max_push / np.maximum(length, 1e-12))[:, None]
    return rows, (Vc[rows] + d - T[:3, 3]) @ T[:3, :3]


class NumpyKernels:
    """`core.track.kernels.Kernels` in numpy."""

    name = "numpy"

    # --- kinematics -------------------------------------------------------------------------
    def fk(self, k, pose: np.ndarray):
        th = pose[3:]
        rot = np.eye(3) + np.sin(th)[:, None, None] * k.K + (1.0 - np.cos(th))[:, None, None] * k.K2
        L = np.array(k.eye)
        pre = np.empty((k.D, 3, 3))
        for ks in k.slots:
            bs = k.dof_bone[ks]
            pre[ks] = L[bs]
            L[bs] = L[bs] @ rot[ks]
        q = k.heads
        off = q - np.einsum("bij,bj->bi", L, q)            # (I - L_b) q_b: the joint stays put
        # one small product per bone in tree order, on Python lists of 3x3 arrays: cheaper than
        # batching by tree level, whose fancy indexing costs more than the products themselves
        Ls, offs = list(L), list(off)
        eye, t0 = np.eye(3), pose[:3]
        # the root's parent frame last, so that parent -1 indexes it below
        Rl, tl = [None] * k.B + [eye], [None] * k.B + [t0]
        for b, p in k.order:
            Rpb, tpb = Rl[p], tl[p]
            # ndarray.dot: on 3 x 3 operands its call costs less than the matmul operator's
            Rl[b] = Rpb.dot(Ls[b])
            tl[b] = Rpb.dot(offs[b]) + tpb
        Re, te = np.array(Rl), np.array(tl)                 # (B + 1, 3, 3), (B + 1, 3)
        R, t = Re[:-1], te[:-1]
        b = k.dof_bone
        pb = k.parents[b]
        Rpb = Re[pb]
        omega = np.einsum("kij,kj->ki", Rpb @ pre, k.axes)
        point = np.einsum("kij,kj->ki", Rpb, q[b]) + te[pb]
        return R, t, omega, point

    def positions(self, k, fk) -> np.ndarray:
        R, t = fk[:2]
        A = (k.W @ R.reshape(k.B, 9)).reshape(-1, 3, 3)
        return np.einsum("nij,nj->ni", A, k.X) + k.W @ t

    def skin(self, k, fk) -> tuple[np.ndarray, np.ndarray]:
        R, t = fk[:2]
        A = (k.W @ R.reshape(k.B, 9)).reshape(-1, 3, 3)
        V = np.einsum("nij,nj->ni", A, k.X) + k.W @ t
        N = np.einsum("nij,nj->ni", A, k.normals0)
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        return V, N

    def jacobian(self, k, fk, rows: np.ndarray | None = None) -> np.ndarray:
        R, t, omega, point = fk
        sel = slice(None) if rows is None else rows
        X, Wd, W = k.X[sel], k.Wd[sel], k.W[sel]
        n, B = len(X), k.B
        # g_b(x_n) for every bone, weighted, coordinate-major: P_inb = w_nb (R_b x_n + t_b)_i
        # (3, n, B); then Y_ink = sum_b w_nb [b below k] g_b(x_n)_i is one matrix product with
        # below_dof (B, D). Dense over all 31 bones, but a few BLAS products on contiguous arrays
        # beat gathering the few bones that weight each vertex and multiplying in small batches.
        # every operand contiguous along the last axis: numpy's broadcasting over a strided
        # (3, 1, D) view such as point.T[:, None, :] falls back to short inner loops and costs
        # more than the matrix product itself
        G = np.matmul(X, np.ascontiguousarray(R.transpose(1, 2, 0)))                 # (3, n, B)
        G += np.ascontiguousarray(t.T)[:, None, :]
        G *= W
        Z = (G.reshape(3 * n, B) @ k.below_dof_f).reshape(3, n, k.D)
        pc = np.ascontiguousarray(point.T)
        for i in range(3):
            Z[i] -= pc[i] * Wd                                                     # (3, n, D)
        J = np.empty((n, 3, 3 + k.D))
        J[:, :, :3] = np.eye(3)
        ox, oy, oz = np.ascontiguousarray(omega.T)
        J[:, 0, 3:] = oy * Z[2] - oz * Z[1]
        J[:, 1, 3:] = oz * Z[0] - ox * Z[2]
        J[:, 2, 3:] = ox * Z[1] - oy * Z[0]
        return J

    # --- normal equations -------------------------------------------------------------------
    def plane_normal_equations(self, k, fk, rows, normal, offset, weight):
        # only the Jacobian's projection on N is formed: N . (omega_k x Z) = Z . (N x omega_k),
        # so no per-vertex 3 x n blocks (the floor term)
        R, t, omega, point = fk
        X, Wd, W = k.X[rows], k.Wd[rows], k.W[rows]
        m, B = len(X), k.B
        G = np.matmul(X, np.ascontiguousarray(R.transpose(1, 2, 0)))           # (3, m, B)
        G += np.ascontiguousarray(t.T)[:, None, :]
        G *= W
        Y = (G.reshape(3 * m, B) @ k.below_dof_f).reshape(3, m, k.D)
        c = np.cross(normal[None, :], omega)                                     # (D, 3): N x omega_k
        a = np.empty((m, 3 + k.D))
        a[:, :3] = normal
        # sum_i Z_i c_ki with Z = Y - W_nk q'_k: the q' part is W_nk (q'_k . c_k); the sum over i
        # as three contiguous products (cheaper than an einsum over the strided c.T)
        cc = np.ascontiguousarray(c.T)
        a[:, 3:] = Y[0] * cc[0] + Y[1] * cc[1] + Y[2] * cc[2] - Wd * np.einsum("ki,ki->k", point, c)[None]
        aw = a * weight[:, None]
        return aw.T @ a, aw.T @ offset

    def normal_equations(self, k, fk, V, vertex, target, normal, weight, plane: float = 1.0, point: float = 0.2,
                         jacobian: np.ndarray | None = None):
        d = V[vertex] - target                                                  # (K, 3)
        dn = np.einsum("ki,ki->k", d, normal)
        energy = float(np.sum(weight * (plane * dn * dn + point * np.einsum("ki,ki->k", d, d))))
        # the used vertices and each correspondence's place among them: np.unique's result in
        # O(N + K), without its sort
        present = np.zeros(len(V), bool)
        present[vertex] = True
        used = np.flatnonzero(present)
        inv = (np.cumsum(present) - 1)[vertex]
        m = len(used)
        # per correspondence M_i = w_i (plane N N^T + point I), summed per vertex as the six
        # entries of sum w_i plane N N^T, sum w_i point and r = sum M_i d_i: one bincount over
        # (vertex, column) bins (the same sums, in the same order, as one bincount per column)
        pw = plane * weight
        cols = np.empty((len(vertex), 10))
        nn = normal[:, :, None] * normal[:, None, :]
        cols[:, :6] = nn.reshape(-1, 9)[:, [0, 1, 2, 4, 5, 8]] * pw[:, None]
        cols[:, 6] = point * weight
        cols[:, 7:] = (pw * dn)[:, None] * normal + (point * weight)[:, None] * d
        bins = (inv[:, None] * 10 + np.arange(10)).ravel()
        s = np.bincount(bins, weights=cols.ravel(), minlength=10 * m).reshape(m, 10)
        a00, a01, a02, a11, a12, a22 = s[:, 0] + s[:, 6], s[:, 1], s[:, 2], s[:, 3] + s[:, 6], s[:, 4], s[:, 5] + s[:, 6]
        J = self.jacobian(k, fk, used) if jacobian is None else jacobian[used]  # (m, 3, n)
        n = J.shape[2]
        if point > 0 and len(weight) and weight.min() > 0:
            # M_v is positive definite (eigenvalues >= point * its weight): with M_v = L_v L_v^T
            # (3 x 3 Cholesky, closed form), H = A^T A for A_v = L_v^T J_v, which BLAS forms as a
            # symmetric rank-k update at half the cost of J^T (M J)
            Lt = np.zeros((m, 3, 3))
            Lt[:, 0, 0] = l00 = np.sqrt(a00)
            Lt[:, 0, 1] = l10 = a01 / l00
            Lt[:, 0, 2] = l20 = a02 / l00
            Lt[:, 1, 1] = l11 = np.sqrt(a11 - l10 * l10)
            Lt[:, 1, 2] = l21 = (a12 - l20 * l10) / l11
            Lt[:, 2, 2] = np.sqrt(a22 - l20 * l20 - l21 * l21)
            A = np.matmul(Lt, J).reshape(3 * m, n)
            H = A.T @ A
        else:                           # plane only (or zero weights): M_v may be singular
            Ms = np.stack([a00, a01, a02, a01, a11, a12, a02, a12, a22], axis=1)
            MJ = np.matmul(Ms.reshape(m, 3, 3), J)
            H = J.reshape(3 * m, n).T @ MJ.reshape(3 * m, n)
        g = J.reshape(3 * m, n).T @ s[:, 7:].reshape(3 * m)
        return H, g, energy

    # --- the frame: visibility, correspondences, statistics -----------------------------------
    def visibility(self, V, N, cam_from_model, camera, zimg, centre, behind: float):
        T = cam_from_model
        facing = np.einsum("ij,ij->i", N, centre - V) > 0
        Vc = V @ T[:3, :3].T + T[:3, 3]
        z = np.maximum(Vc[:, 2], 1e-6)
        u = np.rint(camera.fx * Vc[:, 0] / z + camera.cx).astype(np.int64)
        v = np.rint(camera.fy * Vc[:, 1] / z + camera.cy).astype(np.int64)
        inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height) & (Vc[:, 2] > 0)
        zo = np.zeros(len(V))
        zo[inside] = zimg[v[inside], u[inside]]
        gap = np.where(zo > 0, zo - Vc[:, 2], np.inf)
        facing &= inside
        return facing & (gap > -behind), facing, gap

    def pairs(self, V, seen, fac, data, bound: float):
        d1, j1 = data.tree.query(V[seen], distance_upper_bound=bound)
        d2, j2 = cKDTree(V[fac]).query(data.points, distance_upper_bound=bound)
        return d1, j1, d2, j2

    def icp_terms(self, k, fk, V, N, seen, vis, fac, data, gate: float, c: float, bound: float, J,
                  point_weight: float):
        vok, plab = part_tables(k, data)
        if vok is None:
            d1, j1, d2, j2 = self.pairs(V, seen, fac, data, bound)
            e1, k1, e2, k2 = d1, j1, d2, j2
        else:
            # the Gauss-Newton pairs: the nearest compatible ones (core.track.part_pairs); the
            # statistics keep the unrestricted ones
            d1, j1, d2, j2, e1, k1, e2, k2 = compatible_pairs(V, seen, fac, vok, data.points, plab, bound, data.tree)
            if getattr(k, "part_fallback", False):
                # no compatible pair within the gate: the unrestricted one
                m1, m2 = ~(e1 < gate), ~(e2 < gate)
                e1, k1 = np.where(m1, d1, e1), np.where(m1, j1, k1)
                e2, k2 = np.where(m2, d2, e2), np.where(m2, j2, k2)
        ok1, ok2 = e1 < gate, e2 < gate
        vertex = np.concatenate([vis[ok1], fac[k2[ok2]]])
        source = np.concatenate([k1[ok1], np.flatnonzero(ok2)])         # data point of each pair
        dist = np.concatenate([e1[ok1], e2[ok2]])
        nm = N[vertex]
        dn = data.normals[source]
        agree = (np.einsum("ij,ij->i", nm, dn) > 0.2) | ~np.any(dn, axis=1)
        vertex, source, nm, dist = vertex[agree], source[agree], nm[agree], dist[agree]
        target = data.points[source]
        if len(vertex) < 20:
            return None, None, len(vertex), d1, j1, d2, j2
        w = (c * c / (c * c + dist * dist)) ** 2 / len(vertex)
        H, g, _ = self.normal_equations(k, fk, V, vertex, target, nm, w, point=point_weight, jacobian=J)
        return H, g, len(vertex), d1, j1, d2, j2

    def fit_stats(self, V, N, vis, fac, d1, j1, d2, j2, gap, points, cap: float, lost_m: float, limbs):
        f1, f2 = np.isfinite(d1), np.isfinite(d2)
        r1 = np.full(len(d1), cap)
        r1[f1] = np.abs(np.einsum("ij,ij->i", V[vis[f1]] - points[j1[f1]], N[vis[f1]])) + 0.25 * d1[f1]
        r2 = np.full(len(d2), cap)
        v2 = fac[j2[f2]]
        r2[f2] = np.abs(np.einsum("ij,ij->i", points[f2] - V[v2], N[v2])) + 0.25 * d2[f2]
        g = np.minimum(np.abs(gap[vis]), cap)
        score = float(np.minimum(r1, cap).mean() + np.minimum(r2, cap).mean() + g.mean())
        free = np.zeros(len(gap), bool)
        free[vis] = gap[vis] > lost_m
        seen = np.zeros(len(gap), bool)
        seen[vis] = True
        limbs = np.asarray(limbs, dtype=bool).reshape(len(limbs), len(gap))
        n = (limbs & seen).sum(axis=1)
        nfree = (limbs & free).sum(axis=1)
        shares = np.where(n >= 5, nfree / np.maximum(n, 1), 0.0)
        return score, shares, float(np.mean(d2 > lost_m))

    def facing_centroid(self, V, N, centre) -> np.ndarray:
        facing = np.einsum("ij,ij->i", N, centre - V) > 0
        return V[facing].mean(axis=0) if facing.any() else V.mean(axis=0)

    def gn_update(self, H, g, pose, prior, target, damping: float, lower, upper, max_angle: float,
                  max_shift: float) -> None:
        H.flat[::len(H) + 1] += prior + damping * np.diagonal(H) + 1e-9
        g += prior * (pose - target)
        dx = -np.linalg.solve(H, g)
        s = max(1.0, np.abs(dx[3:]).max() / max_angle, np.abs(dx[:3]).max() / max_shift)
        pose += dx / s
        pose[3:] = np.clip(pose[3:], lower, upper)

    # --- depth features -----------------------------------------------------------------------
    def pixel_normals(self, zimg, camera, u, v) -> np.ndarray:
        return pixel_normals(zimg, camera, u, v)

    def geodesic_extrema(self, points, pixels) -> np.ndarray:
        return geodesic_extrema(points, pixels)

    def free_space_targets(self, V, facing, gap, cam_from_model, camera, depth, near, near_dist, origin,
                           min_px: float, ahead: float, max_push: float):
        return free_space_targets(V, facing, gap, cam_from_model, camera.fx, camera.fy, camera.cx, camera.cy, depth,
                                  near, near_dist, origin, min_px, ahead, max_push)
