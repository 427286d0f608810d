"""The tracker's kernel interface (`Kernels`), its per-subset tables (`PoseKernel`) and the choice
of a backend (`select_kernels`).

The general code path (`core.fit.energies` + `core.fit.solver`) handles any mix of shape and
poses over many views; per tracked frame that generality costs milliseconds. Here the shape is
fixed, so everything that depends only on it is computed once per vertex subset (`PoseKernel`):
the subset's shaped rest positions and normals, its skin weights, which bones lie below each DOF.
Per pose what is left are the kernels below, implemented twice: `core.track.kernels_numpy`
(batched numpy, the reference) and `core.track.kernels_numba` (the same formulas as compiled
loops, which also use the sparsity of the skin weights and the Jacobian). Both give the same
numbers to rounding (tests/test_track.py checks it).

Shapes: B bones, D pose DOFs, n = 3 + D pose parameters (root translation m, then angles rad),
N subset vertices. A forward kinematics result `fk` is (R (B, 3, 3), t (B, 3), omega (D, 3) the
spatial DOF axes, point (D, 3) a point on each axis), in the product-of-exponentials convention
of `core.body.kinematics.forward_kinematics`."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..body.model import BodyModel
from ..body.skinning import vertex_normals
from . import kernels_numba, kernels_numpy


@runtime_checkable
class Kernels(Protocol):
    """What the tracker computes per pose and per frame; `kernel` is a `PoseKernel`."""

    name: str

    def fk(self, kernel: "PoseKernel", pose: np.ndarray) -> tuple:
        """Forward kinematics of pose (n,): (R, t, omega, point) (see the module)."""

    def skin(self, kernel: "PoseKernel", fk) -> tuple[np.ndarray, np.ndarray]:
        """Posed subset vertices (N, 3) m and unit normals (N, 3) (linear blend skinning)."""

    def positions(self, kernel: "PoseKernel", fk) -> np.ndarray:
        """Posed subset vertices (N, 3) m, without normals."""

    def jacobian(self, kernel: "PoseKernel", fk, rows: np.ndarray | None = None) -> np.ndarray:
        """d v / d pose (len(rows), 3, n) of the subset vertices `rows` (default all)."""

    def normal_equations(self, kernel: "PoseKernel", fk, V, vertex, target, normal, weight, plane: float = 1.0,
                         point: float = 0.2, jacobian: np.ndarray | None = None):
        """Gauss-Newton normal equations (H (n, n), g (n,), energy) of sum_i weight_i (plane
        <v - q, N>^2 + point |v - q|^2) over correspondences i: subset vertex `vertex` (K,) of
        the posed V (N, 3), target q (K, 3), unit normal N (K, 3), weight (K,); jacobian: (N, 3,
        n) of all subset vertices when the caller has one (a stale one is a descent direction)."""

    def plane_normal_equations(self, kernel: "PoseKernel", fk, rows, normal, offset, weight):
        """(H (n, n), g (n,)) of sum_i weight_i <v_i - q_i, N>^2 for subset vertices `rows` (K,)
        against planes sharing the unit normal N (3,), offset_i = <v_i - q_i, N> (K,) m."""

    def visibility(self, V, N, cam_from_model, camera, zimg, centre, behind: float):
        """(seen, facing (N,) bool, gap (N,) m) of posed vertices V with normals N against the
        person's depth zimg (H, W) m seen by `camera` (a `core.io.camera.Camera`): facing the
        camera centre (3,) and inside the image; gap: observed minus model depth where the pixel
        shows the person, inf elsewhere; seen: facing with gap > -behind (m)."""

    def pairs(self, V, seen, fac, data, bound: float):
        """Nearest neighbours within `bound` (m): (d1, j1) of each seen vertex (in the order of
        np.flatnonzero(seen)) its nearest data point, (d2, j2) of each data point its nearest
        facing vertex (index into fac); inf and the other set's size where none is nearer.
        data: the frame (`points` (p, 3), `tree` a k-d tree over them, built on first use)."""

    def icp_terms(self, kernel: "PoseKernel", fk, V, N, seen, vis, fac, data, gate: float, c: float, bound: float,
                  J, point_weight: float):
        """One ICP iteration's Gauss-Newton terms (H, g, count, d1, j1, d2, j2): the pairs of
        `pairs` within `bound`, those nearer than `gate` (m) whose normals agree (dot > 0.2, or
        no data normal), Geman-McClure weights of scale c (m) divided by their count,
        point-to-plane plus point_weight point-to-point. H and g may be None under 20 pairs."""

    def fit_stats(self, V, N, vis, fac, d1, j1, d2, j2, gap, points, cap: float, lost_m: float, limbs):
        """(score m, limb shares (L,), unexplained share) of posed vertices V (N, 3) with normals
        N from the pairs of `pairs`, the depth gaps (N,), residuals capped at cap (m); limbs (L, N)
        bool each limb's vertices (see `Tracker.stats`)."""

    def facing_centroid(self, V, N, centre) -> np.ndarray:
        """Centroid (3,) of the vertices V (N, 3) whose normals N face the point centre (3,)
        (all of them when none does)."""

    def gn_update(self, H, g, pose, prior, target, damping: float, lower, upper, max_angle: float,
                  max_shift: float) -> None:
        """One damped Gauss-Newton step, in place on pose (n,) (H and g are changed): prior (n,) a
        diagonal pull towards target (n,), damping Levenberg-Marquardt's share of the diagonal,
        the step scaled so no angle moves more than max_angle (rad) nor the root more than
        max_shift (m), the angles clipped to [lower, upper] (D,)."""

    def pixel_normals(self, zimg, camera, u, v) -> np.ndarray:
        """Unit normals (k, 3) facing the camera at pixels (u, v) (k,) of the depth zimg (H, W) m
        (`core.fit.segment.pixel_normals`)."""

    def geodesic_extrema(self, points, pixels) -> np.ndarray:
        """The five geodesic extrema (5, 3) of a person's points (M, 3) with pixels (M, 2)
        (`core.track.features.geodesic_extrema`; ValueError with too few points)."""


def select_kernels(backend: str = "auto") -> Kernels:
    """The kernels of `backend`: "numpy", "numba" (ValueError when numba cannot be imported or
    is switched off by SCAN_TO_RIG_JIT=0) or "auto" (numba when available, else numpy)."""
    if backend == "numpy" or (backend == "auto" and not kernels_numba.AVAILABLE):
        return kernels_numpy.NumpyKernels()
    if backend in ("numba", "auto"):
        if not kernels_numba.AVAILABLE:
            raise ValueError("the numba tracker kernels are unavailable (numba is not installed, failed to "
                             "compile, or SCAN_TO_RIG_JIT=0): use backend='numpy' or 'auto'")
        return kernels_numba.NumbaKernels()
    raise ValueError(f"backend must be 'auto', 'numpy' or 'numba', got {backend!r}")


class PoseKernel:
    """Everything about one person's vertex subset that does not change with the pose, and its
    kernels (`backend`) bound to it.

    model, shape (R,); index (N,) vertex indices; backend: a `Kernels` or its name; rest: the
    person's rest vertices and their normals (V, 3) each, when the caller has them (the full
    mesh's normals are most of a kernel's set-up). Attributes: X (N, 3) shaped rest positions,
    normals0 (N, 3) rest normals (of the full shaped mesh), W (N, B) dense skin weights, heads
    (B, 3) rest joints, below_dof (B, D) 1 where bone b is DOF k's bone or lies below it,
    Wd (N, D) = W @ below_dof, lower / upper (D,) the joint limits (rad); the same weights as
    padded sparse tables widx / ww (N, S) and each vertex's non-zero Jacobian columns cols (N,
    C) (padded with -1), ncol (N,)."""

    def __init__(self, model: BodyModel, shape, index: np.ndarray, backend: Kernels | str = "auto",
                 rest: tuple[np.ndarray, np.ndarray] | None = None):
        shape = model._shape(shape)
        self.backend = select_kernels(backend) if isinstance(backend, str) else backend
        self.model = model
        self.index = np.asarray(index, dtype=np.int64)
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

    # the backend's per-pose kernels on this subset (see `Kernels`)
    def fk(self, pose: np.ndarray):
        """(R (B, 3, 3), t (B, 3), omega (D, 3), point (D, 3)) of pose (n,)."""
        return self.backend.fk(self, np.asarray(pose, dtype=np.float64))

    def joints(self, pose: np.ndarray, fk=None) -> np.ndarray:
        """Posed bone heads (B, 3) m, as `BodyModel.posed_joints`."""
        R, t = (fk or self.fk(pose))[:2]
        return np.einsum("bij,bj->bi", R, self.heads) + t

    def positions(self, fk) -> np.ndarray:
        """Posed subset vertices (N, 3) m."""
        return self.backend.positions(self, fk)

    def skin(self, fk) -> tuple[np.ndarray, np.ndarray]:
        """Posed subset vertices (N, 3) m and unit normals (N, 3)."""
        return self.backend.skin(self, fk)

    def jacobian(self, fk, rows: np.ndarray | None = None) -> np.ndarray:
        """d v / d pose (len(rows), 3, n) of the subset vertices `rows` (default all)."""
        return self.backend.jacobian(self, fk, rows)

    def normal_equations(self, fk, V, vertex, target, normal, weight, plane: float = 1.0, point: float = 0.2,
                         jacobian: np.ndarray | None = None):
        """(H, g, energy): see `Kernels.normal_equations`."""
        return self.backend.normal_equations(self, fk, V, vertex, target, normal, weight, plane, point, jacobian)

    def plane_normal_equations(self, fk, rows, normal, offset, weight):
        """(H, g): see `Kernels.plane_normal_equations`."""
        return self.backend.plane_normal_equations(self, fk, rows, normal, offset, weight)
