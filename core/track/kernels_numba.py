"""The tracker's kernels compiled by numba (`NumbaKernels`, see `core.track.kernels.Kernels`).

The numpy kernels there are already batched, but one ICP iteration still makes a few hundred
small numpy calls (the forward kinematics walks 31 bones, the normal equations gather and sum
per vertex): the calls' overhead, not the arithmetic, is most of what an iteration costs. Here
the same formulas are plain loops compiled by numba, and they use the sparsity the dense numpy
products cannot: a vertex is weighted by at most a few bones, and its Jacobian row is non-zero
only in the translation and the DOFs of the bones above it (about a third of the 60 columns).

numba is optional. Without it (or with the environment variable SCAN_TO_RIG_JIT=0) `AVAILABLE` is
False and the tracker uses `core.track.kernels_numpy`, which stays the reference: the tests check
that both agree to rounding. The compiled code is cached on disk (numba's `cache=True`, in
`core/__pycache__/numba-numpy<version>/`, or the temporary folder when that is read-only), so only
the first run after a change compiles.

Shapes, as in `core.track.kernels.PoseKernel`: B bones, D pose DOFs (n = 3 + D parameters), N subset
vertices; sparse skin weights as padded tables widx (N, S) bone indices and ww (N, S) weights
(0 where a vertex has fewer than S bones); per vertex the non-zero Jacobian columns cols (N, C)
(padded with -1, the first ncol[v] used).
"""
from __future__ import annotations

import heapq
import os
import tempfile

import numpy as np

from ..fit.segment import NORMAL_JUMP


def _cache_dir() -> str:
    """Where numba keeps the compiled code: one folder per numpy version (code compiled against
    numpy 1.26 is not reused on numpy 2), beside this file, or in the temporary folder when the
    package is installed read-only."""
    # numba's cache names the module it compiled (`core.track.kernels_numba`): the same file imported
    # under another package name (the Blender extension's) must not load that entry
    name = f"numba-numpy{np.__version__}-{__name__.replace('.', '_')}"
    for base in (os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__"), tempfile.gettempdir()):
        path = os.path.join(base, name if base.endswith("__pycache__") else "scan_to_rig-" + name)
        try:
            os.makedirs(path, exist_ok=True)
            if os.access(path, os.W_OK):
                return path
        except OSError:
            continue
    return ""


numba = None
# why the compiled kernels are off ("" when they are on), for a front end to say once
UNAVAILABLE_REASON = "switched off by SCAN_TO_RIG_JIT=0"
if os.environ.get("SCAN_TO_RIG_JIT", "1") != "0":
    try:
        import numba
        UNAVAILABLE_REASON = ""
    except Exception as e:       # the numpy kernels serve
        # not only ImportError: a bundled llvmlite whose shared library does not load (another
        # platform's wheel, a missing system library) raises OSError, a numpy it was not built
        # for may raise anything; none of it may take the tracker down
        numba = None
        UNAVAILABLE_REASON = f"numba cannot be imported ({type(e).__name__}: {e})"
# this module's cache folder ("" with NUMBA_CACHE_DIR set, which numba then uses as it is)
_CACHE = _cache_dir() if numba is not None and not os.environ.get("NUMBA_CACHE_DIR") else ""

AVAILABLE = numba is not None


def _compiled(f):
    """f compiled by numba (cached on disk in this module's folder), or f itself without numba.

    numba reads its global cache folder when a function is decorated. This module may be
    imported twice in one process under two package names (`core` and the add-on's `scan_to_rig`
    in the tests): each copy sets the folder for its own decorations only, so that a module
    decorated later (core.track.parts_numba) never writes entries naming one package into the
    other's folder, where a process that has only the other package cannot load them."""
    if not AVAILABLE:
        return f
    saved = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = _CACHE or saved          # NUMBA_CACHE_DIR set: numba's own, unchanged
    try:
        return numba.njit(cache=True, nogil=True)(f)
    finally:
        numba.config.CACHE_DIR = saved


@_compiled
def fk(pose, K, K2, dof_bone, heads, parents, axes):
    """Bone transforms R (B, 3, 3), t (B, 3), spatial DOF axes omega (D, 3) and axis points
    (D, 3) of pose (3 + D,): `NumpyKernels.fk` (DOFs of a bone contiguous and applied in order,
    parents before children)."""
    D = dof_bone.shape[0]
    B = parents.shape[0]
    L = np.zeros((B, 3, 3))
    for b in range(B):
        for i in range(3):
            L[b, i, i] = 1.0
    pre = np.empty((D, 3, 3))
    rot = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for k in range(D):
        th = pose[3 + k]
        s = np.sin(th)
        c = 1.0 - np.cos(th)
        for i in range(3):
            for j in range(3):
                rot[i, j] = s * K[k, i, j] + c * K2[k, i, j]
            rot[i, i] += 1.0
        b = dof_bone[k]
        for i in range(3):
            for j in range(3):
                pre[k, i, j] = L[b, i, j]
        for i in range(3):
            for j in range(3):
                tmp[i, j] = L[b, i, 0] * rot[0, j] + L[b, i, 1] * rot[1, j] + L[b, i, 2] * rot[2, j]
        L[b] = tmp
    R = np.empty((B, 3, 3))
    t = np.empty((B, 3))
    Rp = np.empty((B, 3, 3))
    tp = np.empty((B, 3))
    off = np.empty(3)
    for b in range(B):
        p = parents[b]
        if p < 0:
            for i in range(3):
                for j in range(3):
                    Rp[b, i, j] = 1.0 if i == j else 0.0
                tp[b, i] = pose[i]
        else:
            Rp[b] = R[p]
            tp[b] = t[p]
        for i in range(3):
            off[i] = heads[b, i] - (L[b, i, 0] * heads[b, 0] + L[b, i, 1] * heads[b, 1] + L[b, i, 2] * heads[b, 2])
        for i in range(3):
            for j in range(3):
                R[b, i, j] = Rp[b, i, 0] * L[b, 0, j] + Rp[b, i, 1] * L[b, 1, j] + Rp[b, i, 2] * L[b, 2, j]
            t[b, i] = Rp[b, i, 0] * off[0] + Rp[b, i, 1] * off[1] + Rp[b, i, 2] * off[2] + tp[b, i]
    omega = np.empty((D, 3))
    point = np.empty((D, 3))
    a = np.empty(3)
    for k in range(D):
        b = dof_bone[k]
        for i in range(3):
            a[i] = pre[k, i, 0] * axes[k, 0] + pre[k, i, 1] * axes[k, 1] + pre[k, i, 2] * axes[k, 2]
        for i in range(3):
            omega[k, i] = Rp[b, i, 0] * a[0] + Rp[b, i, 1] * a[1] + Rp[b, i, 2] * a[2]
            point[k, i] = Rp[b, i, 0] * heads[b, 0] + Rp[b, i, 1] * heads[b, 1] + Rp[b, i, 2] * heads[b, 2] + tp[b, i]
    return R, t, omega, point


@_compiled
def skin(R, t, X, N0, widx, ww, normals):
    """Linear blend skinning of rest points X (n, 3) (seed eq. 4) and, when `normals`, of rest
    normals N0 (n, 3) (rotation part only, eq. 5, renormalised): V (n, 3), N (n, 3) (N empty
    (0, 3) without normals)."""
    n, S = widx.shape
    V = np.empty((n, 3))
    N = np.empty((n, 3)) if normals else np.empty((0, 3))
    A = np.empty((3, 3))
    a = np.empty(3)
    for v in range(n):
        A[:] = 0.0
        a[:] = 0.0
        for s in range(S):
            w = ww[v, s]
            if w == 0.0:
                continue
            b = widx[v, s]
            for i in range(3):
                for j in range(3):
                    A[i, j] += w * R[b, i, j]
                a[i] += w * t[b, i]
        for i in range(3):
            V[v, i] = A[i, 0] * X[v, 0] + A[i, 1] * X[v, 1] + A[i, 2] * X[v, 2] + a[i]
        if normals:
            nn = 0.0
            for i in range(3):
                N[v, i] = A[i, 0] * N0[v, 0] + A[i, 1] * N0[v, 1] + A[i, 2] * N0[v, 2]
                nn += N[v, i] * N[v, i]
            nn = max(np.sqrt(nn), 1e-12)
            for i in range(3):
                N[v, i] /= nn
    return V, N


@_compiled
def _z(R, t, point, X, widx, ww, below, Wd, v, Z, cols, ncol):
    """Z[:, k] = sum_b w_vb [b below k] (R_b x_v + t_b) - W_vk q'_k for every DOF k of vertex v
    with W_vk != 0 (its Jacobian columns cols[v, 3:ncol[v]], minus 3; Z is 0 at the others: the
    twist form of the pose Jacobian: d v / d theta_k = omega_k x Z[:, k]); Z (3, D)."""
    # only the vertex's own columns (about a third of the D): the others' sums go unused
    S = widx.shape[1]
    nc = ncol[v]
    Z[:] = 0.0
    for s in range(S):
        w = ww[v, s]
        if w == 0.0:
            continue
        b = widx[v, s]
        g0 = w * (R[b, 0, 0] * X[v, 0] + R[b, 0, 1] * X[v, 1] + R[b, 0, 2] * X[v, 2] + t[b, 0])
        g1 = w * (R[b, 1, 0] * X[v, 0] + R[b, 1, 1] * X[v, 1] + R[b, 1, 2] * X[v, 2] + t[b, 1])
        g2 = w * (R[b, 2, 0] * X[v, 0] + R[b, 2, 1] * X[v, 1] + R[b, 2, 2] * X[v, 2] + t[b, 2])
        for a in range(3, nc):
            k = cols[v, a] - 3
            if below[b, k]:
                Z[0, k] += g0
                Z[1, k] += g1
                Z[2, k] += g2
    for a in range(3, nc):
        k = cols[v, a] - 3
        wk = Wd[v, k]
        Z[0, k] -= wk * point[k, 0]
        Z[1, k] -= wk * point[k, 1]
        Z[2, k] -= wk * point[k, 2]


@_compiled
def jacobian(R, t, omega, point, X, widx, ww, below, Wd, rows, cols, ncol):
    """d v / d pose (len(rows), 3, 3 + D) of the vertices `rows` (indices into X): translation
    columns the identity, DOF columns omega_k x Z (see `_z`) in each vertex's non-zero columns
    cols (N, C), ncol (N,)."""
    D = point.shape[0]
    m = rows.shape[0]
    J = np.zeros((m, 3, 3 + D))
    Z = np.empty((3, D))
    for r in range(m):
        v = rows[r]
        _z(R, t, point, X, widx, ww, below, Wd, v, Z, cols, ncol)
        for i in range(3):
            J[r, i, i] = 1.0
        for a in range(3, ncol[v]):
            k = cols[v, a] - 3
            ox, oy, oz = omega[k, 0], omega[k, 1], omega[k, 2]
            J[r, 0, 3 + k] = oy * Z[2, k] - oz * Z[1, k]
            J[r, 1, 3 + k] = oz * Z[0, k] - ox * Z[2, k]
            J[r, 2, 3 + k] = ox * Z[1, k] - oy * Z[0, k]
    return J


@_compiled
def _assemble(M, r, used, J, cols, ncol):
    """H (n, n) = sum_v J_v^T M_v J_v and g (n,) = sum_v J_v^T r_v over the `used` vertices,
    from per-vertex sums M (N, 3, 3) and r (N, 3), over each vertex's non-zero columns."""
    Nv = M.shape[0]
    n = J.shape[2]
    H = np.zeros((n, n))
    g = np.zeros(n)
    MJ = np.empty((3, n))
    for v in range(Nv):
        if not used[v]:
            continue
        nc = ncol[v]
        for a in range(nc):
            p = cols[v, a]
            for i in range(3):
                MJ[i, p] = M[v, i, 0] * J[v, 0, p] + M[v, i, 1] * J[v, 1, p] + M[v, i, 2] * J[v, 2, p]
        for a in range(nc):
            p = cols[v, a]
            g[p] += J[v, 0, p] * r[v, 0] + J[v, 1, p] * r[v, 1] + J[v, 2, p] * r[v, 2]
            for e in range(a, nc):
                q = cols[v, e]
                H[p, q] += J[v, 0, p] * MJ[0, q] + J[v, 1, p] * MJ[1, q] + J[v, 2, p] * MJ[2, q]
    for p in range(n):            # the upper triangle was summed with columns in ascending order
        for q in range(p + 1, n):
            H[q, p] = H[p, q]
    return H, g


@_compiled
def plane_normal_equations(R, t, omega, point, X, widx, ww, below, Wd, cols, ncol, rows, nrm, offset, weight):
    """H (n, n), g (n,) of sum_i weight_i (<v_i, N> - <q_i, N>)^2 over vertices `rows` against
    planes sharing the unit normal nrm (3,), offset_i = <v_i - q_i, N> (m): as
    `NumpyKernels.plane_normal_equations`, the Jacobian's projection on N only
    (N . (omega_k x Z) = Z . (N x omega_k))."""
    D = point.shape[0]
    n = 3 + D
    c = np.empty((D, 3))
    for k in range(D):
        c[k, 0] = nrm[1] * omega[k, 2] - nrm[2] * omega[k, 1]
        c[k, 1] = nrm[2] * omega[k, 0] - nrm[0] * omega[k, 2]
        c[k, 2] = nrm[0] * omega[k, 1] - nrm[1] * omega[k, 0]
    H = np.zeros((n, n))
    g = np.zeros(n)
    Z = np.empty((3, D))
    a = np.zeros(n)
    for r in range(rows.shape[0]):
        v = rows[r]
        _z(R, t, point, X, widx, ww, below, Wd, v, Z, cols, ncol)
        nc = ncol[v]
        for e in range(nc):
            p = cols[v, e]
            if p < 3:
                a[p] = nrm[p]
            else:
                k = p - 3
                a[p] = Z[0, k] * c[k, 0] + Z[1, k] * c[k, 1] + Z[2, k] * c[k, 2]
        w = weight[r]
        for e in range(nc):
            p = cols[v, e]
            wa = w * a[p]
            g[p] += wa * offset[r]
            for f in range(e, nc):
                q = cols[v, f]
                H[p, q] += wa * a[q]
    for p in range(n):
        for q in range(p + 1, n):
            H[q, p] = H[p, q]
    return H, g


@_compiled
def nearest_pairs(A, P, bound):
    """Nearest neighbours both ways between points A (a, 3) and P (p, 3) within `bound` (m):
    dA (a,), jA (a,) the distance to and index of each A's nearest P, dP (p,), jP (p,) each P's
    nearest A; inf and the other set's size where none is nearer than bound (as scipy's
    cKDTree.query with distance_upper_bound). Both directions in one sweep over the points
    sorted by z (only pairs less than bound apart in z can count): for the tracker's few hundred
    points cheaper than building a k-d tree and querying both ways."""
    op, Z = z_order(P)
    return _sweep(A, bound, op, Z)


@_compiled
def z_order(P):
    """op (p,), the order of points P (p, 3) by z, and Z (3, p) their coordinates in that order
    (coordinate by coordinate: the sweeps' inner loops read memory in sequence). The data points
    stay the same through a frame's ICP iterations: the tracker computes this once per frame
    (`NumbaKernels.z_order`)."""
    npn = P.shape[0]
    op = np.argsort(P[:, 2])
    Z = np.empty((3, npn))
    for j in range(npn):
        q = op[j]
        Z[0, j], Z[1, j], Z[2, j] = P[q, 0], P[q, 1], P[q, 2]
    return op, Z


@_compiled
def _sweep(A, bound, op, Z):
    """`nearest_pairs` from the points' z order (op, Z: `z_order`)."""
    na, npn = A.shape[0], Z.shape[1]
    b2 = bound * bound
    oa = np.argsort(A[:, 2])
    px, py, pz = Z[0], Z[1], Z[2]
    dPs = np.full(npn, b2)          # squared, in z order; -1: no A within bound
    jPs = np.full(npn, -1)
    dA = np.full(na, np.inf)
    jA = np.full(na, npn)
    lo = 0
    hi = 0
    for ii in range(na):
        i = oa[ii]
        ax, ay, az = A[i, 0], A[i, 1], A[i, 2]
        while lo < npn and pz[lo] <= az - bound:
            lo += 1
        # the A come in z order, so the window's end only moves on (not searched from lo again)
        hi = max(hi, lo)
        while hi < npn and pz[hi] < az + bound:
            hi += 1
        best = b2
        bj = -1
        for jj in range(lo, hi):
            dx = px[jj] - ax
            dy = py[jj] - ay
            dz = pz[jj] - az
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
                bj = jj
            if d2 < dPs[jj]:
                dPs[jj] = d2
                jPs[jj] = i
        if bj >= 0:
            dA[i] = np.sqrt(best)
            jA[i] = op[bj]
    dP = np.full(npn, np.inf)
    jP = np.full(npn, na)
    for jj in range(npn):
        if jPs[jj] >= 0:
            dP[op[jj]] = np.sqrt(dPs[jj])
            jP[op[jj]] = jPs[jj]
    return dA, jA, dP, jP


@_compiled
def nearest_pairs_parts(A, P, bound, okA, labP, dA0, jA, dP0, jP):
    """`nearest_pairs` among compatible pairs only: A's row i may pair with P's row j when
    okA[i, labP[j]] (okA (a, L) bool, labP (p,) int64 in [0, L)): the nearest compatible
    neighbours both ways within `bound`, inf and the other set's size where there is none.
    (dA0, jA, dP0, jP): `nearest_pairs`' result, the unrestricted nearest neighbours; a row whose
    unrestricted nearest is compatible (or that has none) keeps it, and only the pairs where one
    side is still searching are measured."""
    # nearest_pairs' loop again with the compatibility test, not one function for both: the test
    # in the inner loop would slow down the unrestricted search, which every frame runs. Most
    # rows' unrestricted nearest is compatible (with parts_arms_only every trunk and leg vertex's):
    # their pairs are skipped
    na, npn = A.shape[0], P.shape[0]
    b2 = bound * bound
    oa = np.argsort(A[:, 2])
    op = np.argsort(P[:, 2])
    needA = np.zeros(na, np.bool_)
    for i in range(na):
        needA[i] = jA[i] < npn and not okA[i, labP[jA[i]]]
    # P copied in z order, coordinate by coordinate: the inner loop reads memory in sequence
    px, py, pz = np.empty(npn), np.empty(npn), np.empty(npn)
    lz = np.empty(npn, np.int64)
    needP = np.zeros(npn, np.bool_)
    for j in range(npn):
        q = op[j]
        px[j], py[j], pz[j] = P[q, 0], P[q, 1], P[q, 2]
        lz[j] = labP[q]
        needP[j] = jP[q] < na and not okA[jP[q], labP[q]]
    dPs = np.full(npn, b2)          # squared, in z order; -1: no A within bound
    jPs = np.full(npn, -1)
    dA = np.full(na, np.inf)
    jA2 = np.full(na, npn)
    lo = 0
    for ii in range(na):
        i = oa[ii]
        ax, ay, az = A[i, 0], A[i, 1], A[i, 2]
        while lo < npn and pz[lo] <= az - bound:
            lo += 1
        hi = lo
        while hi < npn and pz[hi] < az + bound:
            hi += 1
        best = b2
        bj = -1
        ni = needA[i]
        for jj in range(lo, hi):
            if not (ni or needP[jj]) or not okA[i, lz[jj]]:
                continue
            dx = px[jj] - ax
            dy = py[jj] - ay
            dz = pz[jj] - az
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
                bj = jj
            if d2 < dPs[jj]:
                dPs[jj] = d2
                jPs[jj] = i
        if bj >= 0:
            dA[i] = np.sqrt(best)
            jA2[i] = op[bj]
    for i in range(na):
        if not needA[i]:
            dA[i], jA2[i] = dA0[i], jA[i]
    dP = np.full(npn, np.inf)
    jP2 = np.full(npn, na)
    for jj in range(npn):
        q = op[jj]
        if not needP[jj]:
            dP[q], jP2[q] = dP0[q], jP[q]
        elif jPs[jj] >= 0:
            dP[q] = np.sqrt(dPs[jj])
            jP2[q] = jPs[jj]
    return dA, jA2, dP, jP2


@_compiled
def nearest_pairs_both(A, P, bound, okA, labP):
    """`nearest_pairs` and `nearest_pairs_parts` in one sweep: (dA, jA, dP, jP) the unrestricted
    nearest neighbours both ways within `bound` (m), then (gA, gjA, gP, gjP) the pairs of
    `nearest_pairs_parts(A, P, bound, okA, labP, dA, jA, dP, jP)`; the same values and indices
    (each candidate pair is met in the same order, ties go the same way)."""
    op, Z = z_order(P)
    return _sweep_both(A, bound, okA, labP, op, Z)


@_compiled
def _sweep_both(A, bound, okA, labP, op, Z):
    """`nearest_pairs_both` from the points' z order (op, Z: `z_order`)."""
    # one pass instead of two: the window of each A and the distance of each pair are computed
    # once, and a compatible pair updates the compatible bests beside the unrestricted ones
    na, npn = A.shape[0], Z.shape[1]
    b2 = bound * bound
    oa = np.argsort(A[:, 2])
    px, py, pz = Z[0], Z[1], Z[2]
    lz = np.empty(npn, np.int64)
    for j in range(npn):
        lz[j] = labP[op[j]]
    dPs = np.full(npn, b2)          # squared, in z order; -1: no A within bound
    jPs = np.full(npn, -1)
    cPs = np.full(npn, b2)          # the same among compatible pairs
    kPs = np.full(npn, -1)
    dA = np.full(na, np.inf)
    jA = np.full(na, npn)
    cA = np.full(na, np.inf)
    kA = np.full(na, npn)
    lo = 0
    hi = 0
    for ii in range(na):
        i = oa[ii]
        ax, ay, az = A[i, 0], A[i, 1], A[i, 2]
        while lo < npn and pz[lo] <= az - bound:
            lo += 1
        # the A come in z order, so the window's end only moves on (not searched from lo again)
        hi = max(hi, lo)
        while hi < npn and pz[hi] < az + bound:
            hi += 1
        best = b2
        bj = -1
        bestc = b2
        bjc = -1
        for jj in range(lo, hi):
            dx = px[jj] - ax
            dy = py[jj] - ay
            dz = pz[jj] - az
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
                bj = jj
            if d2 < dPs[jj]:
                dPs[jj] = d2
                jPs[jj] = i
            if okA[i, lz[jj]]:
                if d2 < bestc:
                    bestc = d2
                    bjc = jj
                if d2 < cPs[jj]:
                    cPs[jj] = d2
                    kPs[jj] = i
        if bj >= 0:
            dA[i] = np.sqrt(best)
            jA[i] = op[bj]
        if bjc >= 0:
            cA[i] = np.sqrt(bestc)
            kA[i] = op[bjc]
    dP = np.full(npn, np.inf)
    jP = np.full(npn, na)
    gP = np.full(npn, np.inf)
    gjP = np.full(npn, na)
    for jj in range(npn):
        q = op[jj]
        if jPs[jj] >= 0:
            dP[q] = np.sqrt(dPs[jj])
            jP[q] = jPs[jj]
        if jPs[jj] >= 0 and not okA[jPs[jj], lz[jj]]:
            # the nearest A is incompatible: the nearest compatible one (none: inf)
            if kPs[jj] >= 0:
                gP[q] = np.sqrt(cPs[jj])
                gjP[q] = kPs[jj]
        else:
            gP[q], gjP[q] = dP[q], jP[q]
    gA = np.empty(na)
    gjA = np.empty(na, np.int64)
    for i in range(na):
        if jA[i] < npn and not okA[i, labP[jA[i]]]:
            gA[i], gjA[i] = cA[i], kA[i]
        else:
            gA[i], gjA[i] = dA[i], jA[i]
    return dA, jA, dP, jP, gA, gjA, gP, gjP


@_compiled
def visibility(V, N, T, fx, fy, cx, cy, zimg, centre, behind):
    """seen, facing (n,) bool and gap (n,) m of posed vertices V (n, 3) with normals N against
    a depth image zimg (H, W) m, as `Kernels.visibility`: T (4, 4) camera from model, (fx, fy, cx,
    cy) the intrinsics (pixels), centre (3,) the camera centre (model frame); facing: towards the
    camera and inside the image; gap: observed minus model depth where the pixel shows the
    person, inf elsewhere; seen: facing with gap > -behind."""
    n = V.shape[0]
    Hh, Ww = zimg.shape
    seen = np.zeros(n, np.bool_)
    facing = np.zeros(n, np.bool_)
    gap = np.full(n, np.inf)
    for v in range(n):
        x, y, z = V[v, 0], V[v, 1], V[v, 2]
        toward = N[v, 0] * (centre[0] - x) + N[v, 1] * (centre[1] - y) + N[v, 2] * (centre[2] - z) > 0
        xc = T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]
        yc = T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]
        zc = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
        zz = max(zc, 1e-6)
        uf = np.rint(fx * xc / zz + cx)
        vf = np.rint(fy * yc / zz + cy)
        if not (zc > 0 and uf >= 0 and uf < Ww and vf >= 0 and vf < Hh):
            continue
        zo = zimg[int(vf), int(uf)]
        if zo > 0:
            gap[v] = zo - zc
        facing[v] = toward
        seen[v] = toward and gap[v] > -behind
    return seen, facing, gap


@_compiled
def icp_terms(V, N, seen, fac, points, pnormals, gate, c, bound, J, cols, ncol, point_w, vok, plab, use_parts,
              fallback, op, Z):
    """One ICP iteration's Gauss-Newton terms, as `NumpyKernels.icp_terms` with
    `NumpyKernels.normal_equations`: correspondences both ways within `bound` (`nearest_pairs`:
    each seen vertex's nearest data point, each data point's nearest facing vertex fac (k,)),
    those nearer than `gate` whose normals agree (model and data normal dot > 0.2, or no data
    normal), Geman-McClure weights (c^2 / (c^2 + d^2))^2 divided by their count, point-to-plane
    (model normal) plus point_w point-to-point. Returns H (n, n), g (n,), the count, and for
    `Kernels.fit_stats` d1, j1 (per seen vertex, in index order), d2, j2 (per data point, j2 into fac).
    use_parts: the Gauss-Newton pairs are the nearest compatible ones instead (`nearest_pairs_parts`,
    found in the same sweep as the unrestricted ones: `nearest_pairs_both`,
    vertex v may pair with a data point of label l when vok[v, l]; plab (p,) the points' labels),
    while the returned pairs stay the unrestricted ones (the fit statistics do not change);
    fallback: a vertex or point without a compatible pair within `gate` takes its unrestricted one.
    op, Z: the points' z order (`z_order(points)`)."""
    Nv = V.shape[0]
    A = np.empty((fac.shape[0], 3))
    for a in range(fac.shape[0]):
        A[a] = V[fac[a]]
    if use_parts:
        okA = np.empty((fac.shape[0], vok.shape[1]), np.bool_)
        for a in range(fac.shape[0]):
            okA[a] = vok[fac[a]]
        dA, jA, d2, j2, gA, gjA, g2, gj2 = _sweep_both(A, bound, okA, plab, op, Z)
        if fallback:
            for a in range(fac.shape[0]):
                if not gA[a] < gate:
                    gA[a], gjA[a] = dA[a], jA[a]
            for p in range(points.shape[0]):
                if not g2[p] < gate:
                    g2[p], gj2[p] = d2[p], j2[p]
    else:
        dA, jA, d2, j2 = _sweep(A, bound, op, Z)
        gA, gjA, g2, gj2 = dA, jA, d2, j2
    nvis = 0
    for a in range(fac.shape[0]):
        if seen[fac[a]]:
            nvis += 1
    d1 = np.empty(nvis)
    j1 = np.empty(nvis, np.int64)
    e1 = np.empty(nvis)
    k1 = np.empty(nvis, np.int64)
    vis = np.empty(nvis, np.int64)
    t = 0
    for a in range(fac.shape[0]):
        if seen[fac[a]]:
            d1[t], j1[t], vis[t] = dA[a], jA[a], fac[a]
            e1[t], k1[t] = gA[a], gjA[a]
            t += 1
    M = np.zeros((Nv, 3, 3))
    r = np.zeros((Nv, 3))
    used = np.zeros(Nv, np.bool_)
    c2 = c * c
    count = 0
    npts = points.shape[0]
    for e in range(nvis + npts):
        if e < nvis:
            dist, v, p = e1[e], vis[e], k1[e]
        else:
            p = e - nvis
            dist = g2[p]
            v = fac[gj2[p]] if dist < gate else -1
        if not dist < gate:
            continue
        pn0, pn1, pn2 = pnormals[p, 0], pnormals[p, 1], pnormals[p, 2]
        n0, n1, n2 = N[v, 0], N[v, 1], N[v, 2]
        if not (n0 * pn0 + n1 * pn1 + n2 * pn2 > 0.2 or (pn0 == 0.0 and pn1 == 0.0 and pn2 == 0.0)):
            continue
        q = c2 / (c2 + dist * dist)
        w = q * q
        d0, d1_, d2_ = V[v, 0] - points[p, 0], V[v, 1] - points[p, 1], V[v, 2] - points[p, 2]
        dn = d0 * n0 + d1_ * n1 + d2_ * n2
        r[v, 0] += w * (n0 * dn + point_w * d0)
        r[v, 1] += w * (n1 * dn + point_w * d1_)
        r[v, 2] += w * (n2 * dn + point_w * d2_)
        M[v, 0, 0] += w * (n0 * n0 + point_w)
        M[v, 0, 1] += w * n0 * n1
        M[v, 0, 2] += w * n0 * n2
        M[v, 1, 0] += w * n1 * n0
        M[v, 1, 1] += w * (n1 * n1 + point_w)
        M[v, 1, 2] += w * n1 * n2
        M[v, 2, 0] += w * n2 * n0
        M[v, 2, 1] += w * n2 * n1
        M[v, 2, 2] += w * (n2 * n2 + point_w)
        used[v] = True
        count += 1
    H, g = _assemble(M, r, used, J, cols, ncol)
    if count > 0:
        H /= count
        g /= count
    return H, g, count, d1, j1, d2, j2



@_compiled
def fit_stats(V, N, vis, fac, d1, j1, d2, j2, gap, points, cap, lost_m, limbs):
    """`Kernels.fit_stats` compiled: (score, limb shares (L,), unexplained share) of posed vertices
    V (n, 3), normals N, from the pairs d1, j1 (per visible vertex vis), d2, j2 (per data point
    of points (p, 3), j2 into fac), the depth gaps gap (n,), capped at cap (m); limbs (L, n)
    bool: each limb's vertices; lost_m (m) the free-space depth gap of a lost limb."""
    s1 = 0.0
    for e in range(vis.shape[0]):
        r = cap
        if np.isfinite(d1[e]):
            v, p = vis[e], j1[e]
            dn = (V[v, 0] - points[p, 0]) * N[v, 0] + (V[v, 1] - points[p, 1]) * N[v, 1] \
                + (V[v, 2] - points[p, 2]) * N[v, 2]
            r = min(abs(dn) + 0.25 * d1[e], cap)
        s1 += r
    s2 = 0.0
    far = 0
    for p in range(d2.shape[0]):
        r = cap
        if np.isfinite(d2[p]):
            v = fac[j2[p]]
            dn = (points[p, 0] - V[v, 0]) * N[v, 0] + (points[p, 1] - V[v, 1]) * N[v, 1] \
                + (points[p, 2] - V[v, 2]) * N[v, 2]
            r = min(abs(dn) + 0.25 * d2[p], cap)
        s2 += r
        if d2[p] > lost_m:
            far += 1
    sg = 0.0
    n = V.shape[0]
    seen = np.zeros(n, np.bool_)
    free = np.zeros(n, np.bool_)
    for e in range(vis.shape[0]):
        v = vis[e]
        sg += min(abs(gap[v]), cap)
        seen[v] = True
        free[v] = gap[v] > lost_m
    nv = max(vis.shape[0], 1)
    score = s1 / nv + s2 / max(d2.shape[0], 1) + sg / nv
    L = limbs.shape[0]
    shares = np.zeros(L)
    for li in range(L):
        ns, nf = 0, 0
        for v in range(n):
            if limbs[li, v] and seen[v]:
                ns += 1
                if free[v]:
                    nf += 1
        if ns >= 5:
            shares[li] = nf / ns
    return score, shares, far / max(d2.shape[0], 1)


@_compiled
def posedb_bounds(F, q):
    """`core.track.posedb.PoseDB.query`'s lower bound per entry (N,): for entry features F (N, 5, 3)
    and an unlabelled query q (5, 3), the larger of the sum over effectors of each one's nearest
    query point and the sum over query points of each one's nearest effector (a lower bound of
    every assignment's summed distance, in the features' units)."""
    # one pass over the entries: numpy's version makes a dozen (N, 5, 5)-sized temporaries; the
    # minima are taken on the squares (the square root is monotone: the same minima), so 10
    # square roots an entry instead of 25
    n = F.shape[0]
    out = np.empty(n)
    D = np.empty((5, 5))
    for e in range(n):
        for i in range(5):
            for j in range(5):
                dx = F[e, i, 0] - q[j, 0]
                dy = F[e, i, 1] - q[j, 1]
                dz = F[e, i, 2] - q[j, 2]
                D[i, j] = dx * dx + dy * dy + dz * dz
        by_effector = 0.0
        by_point = 0.0
        for i in range(5):
            m = D[i, 0]
            c = D[0, i]
            for j in range(1, 5):
                m = min(m, D[i, j])
                c = min(c, D[j, i])
            by_effector += np.sqrt(m)
            by_point += np.sqrt(c)
        out[e] = max(by_effector, by_point)
    return out


@_compiled
def facing_centroid(V, N, centre):
    """Centroid (3,) of the vertices V (n, 3) whose normals N face the point centre (3,) (all of
    them when none does): `Kernels.facing_centroid`."""
    acc = np.zeros(3)
    tot = np.zeros(3)
    k = 0
    for v in range(V.shape[0]):
        for i in range(3):
            tot[i] += V[v, i]
        if N[v, 0] * (centre[0] - V[v, 0]) + N[v, 1] * (centre[1] - V[v, 1]) + N[v, 2] * (centre[2] - V[v, 2]) > 0:
            for i in range(3):
                acc[i] += V[v, i]
            k += 1
    return acc / k if k > 0 else tot / max(V.shape[0], 1)


@_compiled
def pixel_normals(zimg, fx, fy, cx, cy, u, v, jump):
    """`core.fit.segment.pixel_normals` compiled: unit normals (n, 3) facing the camera at pixels
    (u, v) (n,) of the depth image zimg (H, W) m, from the 4 neighbours' central differences;
    zero where a neighbour is missing or across a depth jump > jump (m), and at the border."""
    H, W = zimg.shape
    n = u.shape[0]
    out = np.zeros((n, 3))
    for e in range(n):
        uu, vv = u[e], v[e]
        if not (uu >= 1 and uu < W - 1 and vv >= 1 and vv < H - 1):
            continue
        c = zimg[vv, uu]
        zr, zl, zd, zu = zimg[vv, uu + 1], zimg[vv, uu - 1], zimg[vv + 1, uu], zimg[vv - 1, uu]
        if not (zr > 0 and zl > 0 and zd > 0 and zu > 0 and abs(zr - c) < jump and abs(zl - c) < jump
                and abs(zd - c) < jump and abs(zu - c) < jump):
            continue
        # right - left and down - up, in camera coordinates
        ax = (uu + 1 - cx) / fx * zr - (uu - 1 - cx) / fx * zl
        ay = (vv - cy) / fy * zr - (vv - cy) / fy * zl
        az = zr - zl
        bx = (uu - cx) / fx * zd - (uu - cx) / fx * zu
        by = (vv + 1 - cy) / fy * zd - (vv - 1 - cy) / fy * zu
        bz = zd - zu
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        if not norm > 1e-12:
            continue
        nx, ny, nz = nx / norm, ny / norm, nz / norm
        px, py = (uu - cx) / fx * c, (vv - cy) / fy * c
        if nx * px + ny * py + nz * c > 0:
            nx, ny, nz = -nx, -ny, -nz
        out[e, 0], out[e, 1], out[e, 2] = nx, ny, nz
    return out


@_compiled
def gn_update(H, g, pose, prior, target, damping, lower, upper, max_angle, max_shift):
    """One damped Gauss-Newton step of `Tracker.icp`, in place on pose (3 + D,): H (n, n) and
    g (n,) the normal equations (H is changed), prior (n,) a diagonal pull towards target (n,),
    damping Levenberg-Marquardt's share of the diagonal; the step scaled down so that no angle
    moves more than max_angle (rad) nor the root more than max_shift (m); the angles clipped to
    [lower, upper] (D,)."""
    n = H.shape[0]
    for i in range(n):
        H[i, i] += prior[i] + damping * H[i, i] + 1e-9
        g[i] += prior[i] * (pose[i] - target[i])
    dx = np.linalg.solve(H, g)
    s = 1.0
    for i in range(n):
        s = max(s, abs(dx[i]) / (max_shift if i < 3 else max_angle))
    for i in range(n):
        pose[i] -= dx[i] / s
        if i >= 3:
            pose[i] = min(max(pose[i], lower[i - 3]), upper[i - 3])


@_compiled
def pixel_neighbours(U, P, max_jump):
    """The 8-neighbour pixel graph of `core.track.features.pixel_graph` as tables: nbr (M, 8) the
    neighbouring point of each point (-1: none, or a depth jump: 3D distance >= max_jump m) and
    wt (M, 8) the edge lengths (m, at least 1e-6). U (M, 2) integer pixels (u, v), P (M, 3)."""
    M = U.shape[0]
    W = 0
    H = 0
    for a in range(M):
        W = max(W, U[a, 0] + 2)
        H = max(H, U[a, 1] + 2)
    grid = np.full((H + 1, W + 1), -1, np.int64)
    for a in range(M):
        grid[U[a, 1] + 1, U[a, 0] + 1] = a            # a one-pixel border: no bounds checks
    nbr = np.full((M, 8), -1, np.int64)
    wt = np.zeros((M, 8))
    for a in range(M):
        u, v = U[a, 0] + 1, U[a, 1] + 1
        e = 0
        for dv in range(-1, 2):
            for du in range(-1, 2):
                if du == 0 and dv == 0:
                    continue
                b = grid[v + dv, u + du]
                if b >= 0:
                    dx = P[a, 0] - P[b, 0]
                    dy = P[a, 1] - P[b, 1]
                    dz = P[a, 2] - P[b, 2]
                    w = np.sqrt(dx * dx + dy * dy + dz * dz)
                    if w < max_jump:
                        nbr[a, e] = b
                        wt[a, e] = max(w, 1e-6)
                e += 1
    return nbr, wt


@_compiled
def graph_dijkstra(nbr, wt, start, limit):
    """Shortest-path lengths (M,) over the graph (nbr, wt) of `pixel_neighbours` from point
    `start`; inf where unreachable or farther than `limit` (as scipy's dijkstra with limit)."""
    M = nbr.shape[0]
    dist = np.full(M, np.inf)
    dist[start] = 0.0
    heap = [(0.0, start)]
    while len(heap):
        d, a = heapq.heappop(heap)
        if d > dist[a] or d > limit:
            continue
        for e in range(8):
            b = nbr[a, e]
            if b < 0:
                continue
            nd = d + wt[a, e]
            if nd < dist[b]:
                dist[b] = nd
                heapq.heappush(heap, (nd, b))
    for a in range(M):
        if dist[a] > limit:
            dist[a] = np.inf
    return dist


def graph_search(U, P, max_jump):
    """The shortest-path search of `core.track.features.geodesic_extrema` compiled: over the
    8-neighbour graph of pixels U (m, 2) with points P (m, 3) (`pixel_neighbours`), a function
    search(start, limit=inf) -> distances (m,) (`graph_dijkstra`)."""
    nbr, wt = pixel_neighbours(np.ascontiguousarray(U, dtype=np.int64), np.ascontiguousarray(P, float), max_jump)

    def search(i, limit=np.inf):
        return graph_dijkstra(nbr, wt, i, limit)

    return search


_warm = False


@_compiled
def free_space_targets(V, facing, gap, T, fx, fy, cx, cy, depth, near, near_dist, origin, min_px, ahead, max_push):
    """rows (K,) and targets (K, 3) of the free-space term, as
    `core.track.kernels_numpy.free_space_targets` (the same arguments), one vertex at a time."""
    n = V.shape[0]
    h, w = near_dist.shape
    Hh, Ww = depth.shape
    rows = np.empty(n, np.int64)
    out = np.empty((n, 3))
    k = 0
    for i in range(n):
        if not facing[i]:
            continue
        x, y, zm = V[i, 0], V[i, 1], V[i, 2]
        xc = T[0, 0] * x + T[0, 1] * y + T[0, 2] * zm + T[0, 3]
        yc = T[1, 0] * x + T[1, 1] * y + T[1, 2] * zm + T[1, 3]
        zc = T[2, 0] * x + T[2, 1] * y + T[2, 2] * zm + T[2, 3]
        z = max(zc, 1e-6)
        if np.isfinite(gap[i]):
            if not gap[i] > ahead:
                continue
            f = (z + gap[i]) / z
            tx, ty, tz = xc * f, yc * f, zc * f
        else:
            ui = min(max(int(np.rint(fx * xc / z + cx)), 0), Ww - 1)
            vi = min(max(int(np.rint(fy * yc / z + cy)), 0), Hh - 1)
            if not depth[vi, ui] > zc + ahead:
                continue
            u = min(max(ui - origin[0], 0), w - 1)
            v = min(max(vi - origin[1], 0), h - 1)
            if not near_dist[v, u] >= min_px:
                continue
            tx = (near[1, v, u] + origin[0] - cx) / fx * z
            ty = (near[0, v, u] + origin[1] - cy) / fy * z
            tz = zc
        dx, dy, dz = tx - xc, ty - yc, tz - zc
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        sc = min(1.0, max_push / max(length, 1e-12))
        px, py, pz = xc + sc * dx - T[0, 3], yc + sc * dy - T[1, 3], zc + sc * dz - T[2, 3]
        rows[k] = i
        for a in range(3):
            out[k, a] = T[0, a] * px + T[1, a] * py + T[2, a] * pz
        k += 1
    return rows[:k], out[:k]


# the arguments of `icp_terms` without parts (use_parts False)
_NO_PARTS = (np.ones((1, 1), np.bool_), np.zeros(0, np.int64))


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel with the argument types the tracker
    passes, on tiny inputs, so that no compilation lands inside a timed or interactive run;
    seconds spent (0 when already done in this process, or without numba). The first run after
    an install or an upgrade compiles the kernels; later ones load them from numba's cache."""
    global _warm, AVAILABLE, UNAVAILABLE_REASON
    if _warm or not AVAILABLE:
        return 0.0
    import time

    t0 = time.perf_counter()
    try:
        _compile_all()
    except Exception as e:          # a broken numba install or cache: the numpy kernels serve
        import warnings

        AVAILABLE = False
        UNAVAILABLE_REASON = f"the compiled kernels failed to compile ({type(e).__name__}: {e})"
        warnings.warn(f"the compiled tracker kernels are unavailable ({type(e).__name__}: {e}); "
                      f"tracking with the numpy kernels (same results, about a quarter of the speed)", RuntimeWarning)
        return time.perf_counter() - t0
    _warm = True
    return time.perf_counter() - t0


def _compile_all() -> None:
    """Every kernel once, on tiny inputs of the tracker's argument types (see `warm_up`)."""
    f8, i8 = np.float64, np.int64
    B, D, n = 2, 3, 4
    K = np.zeros((D, 3, 3))
    dof_bone, parents = np.array([0, 1, 1], i8), np.array([-1, 0], i8)
    heads, axes = np.zeros((B, 3)), np.eye(3)
    R, t, omega, point = fk(np.zeros(3 + D), K, K.copy(), dof_bone, heads, parents, axes)
    X = np.random.default_rng(0).normal(size=(n, 3))
    widx, ww = np.zeros((n, 1), i8), np.ones((n, 1))
    below, Wd = np.ones((B, D)), np.ones((n, D))
    cols, ncol = np.tile(np.arange(3 + D, dtype=i8), (n, 1)), np.full(n, 3 + D, i8)
    V, N = skin(R, t, X, X.copy(), widx, ww, True)
    skin(R, t, X, X.copy(), widx, ww, False)
    J = jacobian(R, t, omega, point, X, widx, ww, below, Wd, np.arange(n, dtype=i8), cols, ncol)
    rows = np.arange(n, dtype=i8)
    plane_normal_equations(R, t, omega, point, X, widx, ww, below, Wd, cols, ncol, rows, np.array([0.0, 0.0, 1.0]),
                           np.zeros(n), np.ones(n))
    nearest_pairs(X, X.copy(), 0.1)
    seen, facing, gap = visibility(V, N, np.eye(4), 1.0, 1.0, 1.0, 1.0, np.ones((3, 3)), np.zeros(3), 0.06)
    order = z_order(X.copy())
    icp_terms(V, N, seen, np.flatnonzero(facing), X.copy(), N.copy(), 0.1, 0.05, 0.15, J, cols, ncol, 0.2,
              *_NO_PARTS, False, False, *order)
    icp_terms(V, N, seen, np.flatnonzero(facing), X.copy(), N.copy(), 0.1, 0.05, 0.15, J, cols, ncol, 0.2,
              np.ones((n, 2), np.bool_), np.zeros(n, i8), True, True, *order)
    _sweep(X, 0.1, *order)
    d = np.ones(n)
    fit_stats(V, N, np.arange(n, dtype=i8), np.arange(n, dtype=i8), d, np.arange(n, dtype=i8), d.copy(),
              np.arange(n, dtype=i8), d.copy(), X.copy(), 0.15, 0.06, np.ones((2, n), np.bool_))
    facing_centroid(V, N, np.zeros(3))
    posedb_bounds(np.zeros((2, 5, 3)), np.ones((5, 3)))
    px = np.ones((2, 2), i8)            # the tracker passes the columns of a pixel table (strided)
    pixel_normals(np.ones((3, 3)), 1.0, 1.0, 1.0, 1.0, px[:, 0], px[:, 1], 0.05)
    m = 3 + D
    gn_update(np.eye(m), np.ones(m), np.zeros(m), np.ones(m), np.zeros(m), 0.0, -np.ones(D), np.ones(D), 0.35, 0.15)
    nbr, wt = pixel_neighbours(np.array([[0, 0], [1, 0]], i8), np.zeros((2, 3), f8), 0.1)
    graph_dijkstra(nbr, wt, 0, np.inf)
    free_space_targets(V, facing, gap, np.eye(4), 1.0, 1.0, 1.0, 1.0, np.ones((3, 3)), np.zeros((2, 3, 3), i8),
                       np.ones((3, 3)),
                       np.zeros(2, i8), 2.0, 0.05, 0.1)


class NumbaKernels:
    """`core.track.kernels.Kernels` compiled (the functions above); `kernel` is a
    `core.track.kernels.PoseKernel`. Made only when `AVAILABLE`."""

    name = "numba"

    def fk(self, k, pose):
        return fk(pose, k.K, k.K2, k.dof_bone, k.heads, k.parents, k.axes)

    def positions(self, k, f):
        R, t = f[:2]
        return skin(R, t, k.X, k.normals0, k.widx, k.ww, False)[0]

    def skin(self, k, f):
        R, t = f[:2]
        return skin(R, t, k.X, k.normals0, k.widx, k.ww, True)

    def jacobian(self, k, f, rows=None):
        R, t, omega, point = f
        rows = np.arange(len(k.X)) if rows is None else np.asarray(rows, dtype=np.int64)
        return jacobian(R, t, omega, point, k.X, k.widx, k.ww, k.below_dof, k.Wd, rows, k.cols, k.ncol)

    def plane_normal_equations(self, k, f, rows, normal, offset, weight):
        R, t, omega, point = f
        return plane_normal_equations(R, t, omega, point, k.X, k.widx, k.ww, k.below_dof, k.Wd, k.cols, k.ncol,
                                      np.asarray(rows, dtype=np.int64), np.asarray(normal, dtype=np.float64),
                                      np.asarray(offset, dtype=np.float64), np.asarray(weight, dtype=np.float64))

    def normal_equations(self, k, f, V, vertex, target, normal, weight, plane=1.0, point=0.2, jacobian=None):
        # the tracker's own normal equations are inside `icp_terms`; this is the same assembly
        # from correspondences given one by one (per-vertex sums, then `_assemble`)
        d = V[vertex] - target
        dn = np.einsum("ki,ki->k", d, normal)
        energy = float(np.sum(weight * (plane * dn * dn + point * np.einsum("ki,ki->k", d, d))))
        M = (plane * weight)[:, None, None] * normal[:, :, None] * normal[:, None, :]
        M[:, [0, 1, 2], [0, 1, 2]] += (point * weight)[:, None]
        Ms, rs = np.zeros((len(V), 3, 3)), np.zeros((len(V), 3))
        np.add.at(Ms, vertex, M)
        np.add.at(rs, vertex, np.einsum("kij,kj->ki", M, d))
        used = np.zeros(len(V), np.bool_)
        used[vertex] = True
        J = self.jacobian(k, f) if jacobian is None else np.ascontiguousarray(jacobian, dtype=np.float64)
        H, g = _assemble(Ms, rs, used, J, k.cols, k.ncol)
        return H, g, energy

    def visibility(self, V, N, cam_from_model, camera, zimg, centre, behind):
        return visibility(V, N, np.ascontiguousarray(cam_from_model, dtype=np.float64), float(camera.fx),
                          float(camera.fy), float(camera.cx), float(camera.cy), zimg, centre, behind)

    @staticmethod
    def z_order(data):
        """`z_order(data.points)`, computed once per frame data (kept on it: its points do not
        change) instead of in every ICP iteration."""
        cached = getattr(data, "_zorder", None)
        if cached is None or cached[0] is not data.points:
            cached = (data.points, *z_order(data.points))
            try:
                data._zorder = cached
            except AttributeError:      # a frame object without the field: not kept
                pass
        return cached[1], cached[2]

    def pairs(self, V, seen, fac, data, bound):
        dA, jA, d2, j2 = _sweep(V[fac], bound, *self.z_order(data))
        inner = seen[fac]              # the seen vertices are facing ones
        return dA[inner], jA[inner], d2, j2

    def icp_terms(self, k, f, V, N, seen, vis, fac, data, gate, c, bound, J, point_weight):
        # core.track.part_pairs.part_tables, inline: importing it would close an import circle
        # (part_pairs -> parts -> parts_numba -> this module)
        vok, plab = getattr(k, "part_ok", None), getattr(data, "labels", None)
        use = vok is not None and plab is not None and len(plab) == len(data.points)
        if not use:
            vok, plab = _NO_PARTS
        return icp_terms(V, N, seen, fac, data.points, data.normals, gate, c, bound, J, k.cols, k.ncol, point_weight,
                         vok, plab, use, bool(getattr(k, "part_fallback", False)), *self.z_order(data))

    def fit_stats(self, V, N, vis, fac, d1, j1, d2, j2, gap, points, cap, lost_m, limbs):
        return fit_stats(V, N, vis, fac, d1, j1, d2, j2, gap, points, cap, lost_m, limbs)

    def facing_centroid(self, V, N, centre):
        return facing_centroid(V, N, centre)

    def gn_update(self, H, g, pose, prior, target, damping, lower, upper, max_angle, max_shift):
        gn_update(H, g, pose, prior, target, damping, lower, upper, max_angle, max_shift)

    def pixel_normals(self, zimg, camera, u, v):
        return pixel_normals(zimg, float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy), u, v,
                             NORMAL_JUMP)

    def geodesic_extrema(self, points, pixels):
        from .features import geodesic_extrema

        return geodesic_extrema(points, pixels, graph_search=graph_search)

    def free_space_targets(self, V, facing, gap, cam_from_model, camera, depth, near, near_dist, origin, min_px,
                           ahead, max_push):
        return free_space_targets(V, facing, gap, np.ascontiguousarray(cam_from_model, dtype=np.float64),
                                  float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                                  np.ascontiguousarray(depth, dtype=np.float64),
                                  np.ascontiguousarray(near, dtype=np.int64), np.ascontiguousarray(near_dist),
                                  np.asarray(origin, dtype=np.int64), float(min_px), float(ahead), float(max_push))
