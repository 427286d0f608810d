"""Fitting problems: one shape phi shared by V views, a pose chi_v per view.

Parameters x = [phi (R) if the shape is free] + [chi_1 .. chi_V (3 + D each) if poses are free];
blocks that are not free stay at their given values. Residual rows, in order:

    per view: point rows sqrt(a_v w) (M(p) - T(q))        (3 per correspondence, robust group each)
              normal rows sqrt(b_v w) <M(p) - T(q), N(p)>  (1 per correspondence, robust group each)
    shape prior  sqrt(lambda_s) phi_i / sigma_i            (Mahalanobis with the eigenvalues)
    placement    sqrt(lambda_c) (t_v - t_1) / sigma_c      (views 2..V: the person turned on the spot)
    pose prior   sqrt(lambda_p) (theta - mean) / sigma     (optional, angles only)
    joint limits sqrt(lambda_l) (theta - clip(theta, lower, upper))   (zero inside the limits)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .energies import Correspondences, JacobianCache, vertex_jacobian
from ..body.kinematics import joint_translation_jacobian
from ..body.model import BodyModel
from .solver import Evaluation, SolverOptions, SolverResult, levenberg_marquardt


@dataclass(frozen=True)
class View:
    """One depth view's correspondences and the weights of its point and normal terms.

    pose_of: index of the pose this view's model is in (default: the view's own index), so that
    extra terms can share a view's pose, e.g. plane constraints (normal term only, the plane's
    normal as N) that keep the soles on the floor. robust: False keeps the rows quadratic (a
    constraint that must hold, not data that may hold outliers)."""

    corr: Correspondences
    point_weight: float = 1.0
    normal_weight: float = 0.0
    pose_of: int | None = None
    robust: bool = True


@dataclass(frozen=True)
class Priors:
    """shape: lambda_s of the Mahalanobis shape prior (a number, or one per component (R,)); pose_mean (D,) or (V, D) per view / pose_sigma (D,) radians and
    pose: lambda_p of an optional pose prior; limits: lambda_l of the joint-limit penalty;
    placement: lambda_c and placement_sigma (3,) metres: the root translations of views 2..V stay
    near view 1's (all views share one frame: the camera did not move, the person turned on the
    spot). This is what fixes the body's front-to-back thickness, which no single view sees."""

    shape: float = 0.0
    placement: float = 0.0
    placement_sigma: tuple = (0.05, 0.05, 0.02)
    pose: float = 0.0
    pose_mean: np.ndarray | None = None
    pose_sigma: np.ndarray | None = None
    limits: float = 0.0


class FitProblem:
    """Residuals and Jacobians of the views above, for `core.fit.solver.levenberg_marquardt`."""

    def __init__(self, model: BodyModel, views: list[View], shape, poses, fit_shape: bool = True,
                 fit_pose: bool = True, priors: Priors = Priors()):
        self.model = model
        self.views = list(views)
        self.shape0 = np.asarray(shape, dtype=np.float64)
        self.poses0 = [np.asarray(p, dtype=np.float64) for p in poses]
        self.pose_index = [v.pose_of if v.pose_of is not None else i for i, v in enumerate(self.views)]
        if max(self.pose_index) >= len(self.poses0):
            raise ValueError("a view refers to a pose that is not given")
        self.fit_shape, self.fit_pose = fit_shape, fit_pose
        self.priors = priors
        self.caches = [JacobianCache(model, v.corr.vertex) for v in self.views]
        self.R, self.np_ = model.n_components, model.dofs.size
        self.compact = False      # evaluate(): dense J (False) or blocks for normal_equations
        # normal_equations with blocks: the data rows' J^T W J in float32 (what `fit` sets). That
        # product over thousands of rows is the largest part of a step, and float32 takes about
        # 3/4 of its time; the step is only a proposal (the solver keeps it only if it lowers the
        # float64 energy) and the gradient, which fixes where the fit converges, stays float64.
        self.float32_hessian = False
        self._kin_cache = {}      # pose index -> ((index, shape, pose bytes), Kinematics): `_skeletons`
        # per view: (first row, end row, the columns of J its rows touch), for normal_equations
        layout, _ = self._data_layout()
        self._rows = []
        for v, (row, has_p, has_n, Nc) in enumerate(layout):
            cols = [np.arange(d.start, d.stop) for _, d in self._view_columns(v)]
            self._rows.append((row, row + 3 * Nc * has_p + Nc * has_n,
                               np.concatenate(cols) if cols else np.zeros(0, int)))

    # --- parameter packing ---------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.R * self.fit_shape + self.np_ * len(self.poses0) * self.fit_pose

    def pack(self, shape=None, poses=None) -> np.ndarray:
        shape = self.shape0 if shape is None else shape
        poses = self.poses0 if poses is None else poses
        parts = ([shape] if self.fit_shape else []) + (list(poses) if self.fit_pose else [])
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        x = np.asarray(x, dtype=np.float64)
        i = 0
        shape = self.shape0
        if self.fit_shape:
            shape, i = x[: self.R], self.R
        poses = self.poses0
        if self.fit_pose:
            poses = [x[i + v * self.np_: i + (v + 1) * self.np_] for v in range(len(self.poses0))]
        return shape, poses

    # --- residuals -----------------------------------------------------------------------
    def _view_columns(self, v: int) -> list[tuple[slice, slice]]:
        """(columns of the view's compact Jacobian, columns of the full one) for view v."""
        cols = []
        if self.fit_shape:
            cols.append((slice(0, self.R), slice(0, self.R)))
        if self.fit_pose:
            src = self.R * self.fit_shape
            dst = src + self.pose_index[v] * self.np_
            cols.append((slice(src, src + self.np_), slice(dst, dst + self.np_)))
        return cols

    def _data_layout(self):
        """Per view: (first row, has point rows, has normal rows, correspondences); total rows."""
        layout, row = [], 0
        for view in self.views:
            Nc = len(view.corr.vertex)
            has_p = view.point_weight > 0
            has_n = view.normal_weight > 0 and view.corr.normal is not None
            layout.append((row, has_p, has_n, Nc))
            row += 3 * Nc * has_p + Nc * has_n
        return layout, row

    def _skeletons(self, shape, poses, jacobian: bool):
        """Per pose index: the skeleton's Kinematics and (if the shape is free and a Jacobian is
        wanted) its joint translation Jacobian. Views in one pose (a depth view and its floor
        terms) share them."""
        kins, joint_jacs = {}, {}
        for k in set(self.pose_index):
            # the solver evaluates a trial point's residuals, then (if it is accepted) its
            # Jacobian at the same point: the skeleton is posed once for both
            key = (k, shape.tobytes(), poses[k].tobytes())
            if self._kin_cache.get(k, (None,))[0] != key:
                self._kin_cache[k] = (key, self.model.kinematics(shape, poses[k]))
            kins[k] = self._kin_cache[k][1]
            if jacobian and self.fit_shape:
                joint_jacs[k] = joint_translation_jacobian(kins[k], self.model.ancestors,
                                                           self.model.joint_basis[: self.model.n_bones])
        return kins, joint_jacs

    def evaluate(self, x: np.ndarray, jacobian: bool = True) -> Evaluation:
        """Residuals, groups and the dense Jacobian (m, n) at x; with `self.compact` (what `fit`
        sets) the Jacobian comes as blocks instead (`Evaluation.blocks`: per view its rows'
        compact Jacobian over the columns it touches, then the prior rows), for
        `normal_equations`, and `Evaluation.J` is None. The dense J is those blocks scattered into
        their columns (each view's rows leave the other views' pose columns at zero)."""
        shape, poses = self.unpack(x)
        n = self.n_params
        nv = self.R * self.fit_shape + self.np_ * self.fit_pose    # columns one view touches
        want = jacobian and nv > 0
        prior_r, prior_J, prior_g = [], [], []
        self._priors(shape, poses, jacobian, n, prior_r, prior_J, prior_g)
        layout, n_data = self._data_layout()
        m = n_data + sum(len(p) for p in prior_r)
        r = np.empty(m)
        g = np.empty(m, dtype=np.int64)
        kins, joint_jacs = self._skeletons(shape, poses, want)
        blocks = []
        group = 0
        for v, (view, cache, (row, has_p, has_n, Nc)) in enumerate(zip(self.views, self.caches, layout)):
            k = self.pose_index[v]
            w = view.corr.weights()
            n_row = row + 3 * Nc * has_p
            Jc = dM = None
            if want:
                # dM (Nc, 3, nv): the shape block, then the pose block; written straight into
                # the point rows of the view's block when it has them
                Jc = np.empty((3 * Nc * has_p + Nc * has_n, nv))
                dM = Jc[: 3 * Nc].reshape(Nc, 3, nv) if has_p else np.empty((Nc, 3, nv))
            vj = vertex_jacobian(self.model, shape, poses[k], view.corr.vertex,
                                 want_shape=want and self.fit_shape, want_pose=want and self.fit_pose,
                                 cache=cache, out=dM, kin=kins[k], joint_jac=joint_jacs.get(k))
            diff = vj.posed.vertices - view.corr.target
            if has_n:   # before the point rows are scaled in place: they hold dM
                nrm = view.corr.normal
                s = np.sqrt(view.normal_weight * w)
                r[n_row: n_row + Nc] = s * np.sum(diff * nrm, axis=1)
                if want:
                    # <dM, N> with N held fixed within this linearisation (seed eqs. 8, 10)
                    np.matmul((s[:, None] * nrm)[:, None, :], dM, out=Jc[3 * Nc * has_p:, None, :])
            if has_p:
                s = np.sqrt(view.point_weight * w)
                r[row: n_row] = (s[:, None] * diff).ravel()
                g[row: n_row] = group + np.repeat(np.arange(Nc), 3) if view.robust else -1
                group += Nc * view.robust
                if want and np.any(s != 1.0):
                    dM *= s[:, None, None]
            if has_n:
                g[n_row: n_row + Nc] = group + np.arange(Nc) if view.robust else -1
                group += Nc * view.robust
            blocks.append(Jc)
        row = n_data
        for pr, pg in zip(prior_r, prior_g):
            r[row: row + len(pr)] = pr
            g[row: row + len(pr)] = pg
            row += len(pr)
        if not jacobian:
            return Evaluation(r, None, g)
        J_prior = np.concatenate(prior_J) if prior_J else np.zeros((0, n))
        if self.compact:
            return Evaluation(r, None, g, blocks=tuple(blocks) + (J_prior,))
        J = np.zeros((m, n))
        for (start, stop, cols), Jc in zip(self._rows, blocks):
            if Jc is not None and len(cols):
                J[start:stop, cols] = Jc
        J[n_data:] = J_prior
        return Evaluation(r, J, g)

    def normal_equations(self, ev: Evaluation, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J^T W J (n, n) and J^T W r (n,) of an evaluation `ev` (with its Jacobian) and row
        weights (m,), using the block structure: a view's rows touch only the shape columns and its
        own pose's, so with two views this does about a third of the dense product's work."""
        n = self.n_params
        H = np.zeros((n, n))
        g = np.zeros(n)
        r = ev.r
        if ev.blocks is not None:
            end = 0
            for (start, stop, cols), Jc in zip(self._rows, ev.blocks):
                end = max(end, stop)
                if stop == start or len(cols) == 0:
                    continue
                sw = np.sqrt(weights[start:stop])
                if self.float32_hessian:
                    Js = np.multiply(Jc, sw[:, None], dtype=np.float32)
                else:
                    Js = Jc * sw[:, None]
                H[np.ix_(cols, cols)] += Js.T @ Js
                g[cols] += Jc.T @ (r[start:stop] * weights[start:stop])
            Jp = ev.blocks[-1]
            if len(Jp):
                sw = np.sqrt(weights[end:])
                Jp = Jp * sw[:, None]
                H += Jp.T @ Jp
                g += Jp.T @ (r[end:] * sw)
            return H, g
        J = ev.J
        end = 0
        for start, stop, cols in self._rows:
            end = max(end, stop)
            if stop == start or len(cols) == 0:
                continue
            sw = np.sqrt(weights[start:stop])
            Jv = J[start:stop, cols] if len(cols) < n else J[start:stop]
            Jv = Jv * sw[:, None]
            H[np.ix_(cols, cols)] += Jv.T @ Jv
            g[cols] += Jv.T @ (r[start:stop] * sw)
        if end < len(r):                      # prior rows: few, dense
            sw = np.sqrt(weights[end:])
            Jp = J[end:] * sw[:, None]
            H += Jp.T @ Jp
            g += Jp.T @ (r[end:] * sw)
        return H, g

    def _priors(self, shape, poses, jacobian, n, rows_r, rows_J, rows_g) -> None:
        p = self.priors
        R = self.R
        if np.any(np.asarray(p.shape) > 0) and self.fit_shape:
            sigma = np.sqrt(self.model.variances)
            s = np.sqrt(p.shape)
            rows_r.append(s * shape / sigma)
            if jacobian:
                J = np.zeros((R, n))
                J[:, :R] = np.diag(s / sigma)
                rows_J.append(J)
            else:
                rows_J.append(None)
            rows_g.append(np.full(R, -1))
        if not self.fit_pose:
            return
        off = R if self.fit_shape else 0
        D = len(self.model.dofs.bone)
        if p.placement > 0 and len(poses) > 1:
            s = np.sqrt(p.placement) / np.asarray(p.placement_sigma, float)
            for v in range(1, len(poses)):
                rows_r.append(s * (poses[v][:3] - poses[0][:3]))
                if jacobian:
                    J = np.zeros((3, n))
                    J[np.arange(3), off + v * self.np_ + np.arange(3)] = s
                    J[np.arange(3), off + np.arange(3)] = -s
                rows_J.append(J if jacobian else None)
                rows_g.append(np.full(3, -1))
        for v, pose in enumerate(poses):
            cols = off + v * self.np_ + 3 + np.arange(D)
            theta = pose[3:]
            if p.pose > 0 and p.pose_sigma is not None:
                mean = np.zeros(D) if p.pose_mean is None else np.asarray(p.pose_mean)
                if mean.ndim == 2:      # one mean per view
                    mean = mean[v]
                s = np.sqrt(p.pose) / p.pose_sigma
                rows_r.append(s * (theta - mean))
                if jacobian:
                    J = np.zeros((D, n))
                    J[np.arange(D), cols] = s
                rows_J.append(J if jacobian else None)
                rows_g.append(np.full(D, -1))
            if p.limits > 0:
                lo, hi = self.model.dofs.lower, self.model.dofs.upper
                s = np.sqrt(p.limits)
                over = theta - np.clip(theta, lo, hi)
                rows_r.append(s * over)
                if jacobian:
                    J = np.zeros((D, n))
                    J[np.arange(D), cols] = s * (over != 0)
                rows_J.append(J if jacobian else None)
                rows_g.append(np.full(D, -1))


def fit(model: BodyModel, views: list[View], shape, poses, fit_shape=True, fit_pose=True,
        priors: Priors = Priors(), options: SolverOptions = SolverOptions(), callback=None):
    """Solve one fitting problem; returns (shape, poses, SolverResult)."""
    problem = FitProblem(model, views, shape, poses, fit_shape, fit_pose, priors)
    problem.compact = True        # the solver only needs the normal equations
    problem.float32_hessian = True
    result: SolverResult = levenberg_marquardt(problem, problem.pack(), options, callback)
    shape, poses = problem.unpack(result.x)
    return shape, poses, result
