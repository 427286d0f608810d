"""Fitting problems: one shape phi shared by V views, a pose chi_v per view.

Parameters x = [phi (R) if the shape is free] + [chi_1 .. chi_V (3 + D each) if poses are free];
blocks that are not free stay at their given values. Residual rows, in order:

    per view: point rows sqrt(a_v w) (M(p) - T(q))        (3 per correspondence, robust group each)
              normal rows sqrt(b_v w) <M(p) - T(q), N(p)>  (1 per correspondence, robust group each)
    shape prior  sqrt(lambda_s) phi_i / sigma_i            (Mahalanobis with the eigenvalues)
    pose prior   sqrt(lambda_p) (theta - mean) / sigma     (optional, angles only)
    joint limits sqrt(lambda_l) (theta - clip(theta, lower, upper))   (zero inside the limits)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .energies import Correspondences, JacobianCache, normal_residuals, point_residuals, vertex_jacobian
from .model import BodyModel
from .solver import Evaluation, SolverOptions, SolverResult, levenberg_marquardt


@dataclass(frozen=True)
class View:
    """One depth view's correspondences and the weights of its point and normal terms."""

    corr: Correspondences
    point_weight: float = 1.0
    normal_weight: float = 0.0


@dataclass(frozen=True)
class Priors:
    """shape: lambda_s of the Mahalanobis shape prior; pose_mean / pose_sigma (D,) radians and
    pose: lambda_p of an optional pose prior; limits: lambda_l of the joint-limit penalty."""

    shape: float = 0.0
    pose: float = 0.0
    pose_mean: np.ndarray | None = None
    pose_sigma: np.ndarray | None = None
    limits: float = 0.0


class FitProblem:
    """Residuals and Jacobians of the views above, for `core.solver.levenberg_marquardt`."""

    def __init__(self, model: BodyModel, views: list[View], shape, poses, fit_shape: bool = True,
                 fit_pose: bool = True, priors: Priors = Priors()):
        self.model = model
        self.views = list(views)
        self.shape0 = np.asarray(shape, dtype=np.float64)
        self.poses0 = [np.asarray(p, dtype=np.float64) for p in poses]
        if len(self.poses0) != len(self.views):
            raise ValueError("one pose per view")
        self.fit_shape, self.fit_pose = fit_shape, fit_pose
        self.priors = priors
        self.caches = [JacobianCache(model, v.corr.vertex) for v in self.views]
        self.R, self.np_ = model.n_components, model.dofs.size

    # --- parameter packing ---------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.R * self.fit_shape + self.np_ * len(self.views) * self.fit_pose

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
            poses = [x[i + v * self.np_: i + (v + 1) * self.np_] for v in range(len(self.views))]
        return shape, poses

    # --- residuals -----------------------------------------------------------------------
    def evaluate(self, x: np.ndarray, jacobian: bool = True) -> Evaluation:
        shape, poses = self.unpack(x)
        n = self.n_params
        rows_r, rows_J, rows_g = [], [], []
        group = 0
        for v, (view, cache) in enumerate(zip(self.views, self.caches)):
            vj = vertex_jacobian(self.model, shape, poses[v], view.corr.vertex,
                                 want_shape=jacobian and self.fit_shape,
                                 want_pose=jacobian and self.fit_pose, cache=cache)
            dM = None
            if jacobian:
                blocks = []
                if self.fit_shape:
                    blocks.append(vj.shape)
                if self.fit_pose:
                    N = len(view.corr.vertex)
                    full = np.zeros((N, 3, self.np_ * len(self.views)))
                    full[:, :, v * self.np_: (v + 1) * self.np_] = vj.pose
                    blocks.append(full)
                dM = np.concatenate(blocks, axis=2) if blocks else np.zeros((len(view.corr.vertex), 3, 0))
            M = vj.posed.vertices
            Nc = len(view.corr.vertex)
            if view.point_weight > 0:
                r, J = point_residuals(M, view.corr, dM)
                s = np.sqrt(view.point_weight)
                rows_r.append(s * r)
                rows_J.append(None if J is None else s * J)
                rows_g.append(group + np.repeat(np.arange(Nc), 3))
                group += Nc
            if view.normal_weight > 0 and view.corr.normal is not None:
                r, J = normal_residuals(M, view.corr, dM)
                s = np.sqrt(view.normal_weight)
                rows_r.append(s * r)
                rows_J.append(None if J is None else s * J)
                rows_g.append(group + np.arange(Nc))
                group += Nc
        self._priors(shape, poses, jacobian, n, rows_r, rows_J, rows_g)
        r = np.concatenate(rows_r)
        g = np.concatenate(rows_g).astype(np.int64)
        J = np.concatenate(rows_J, axis=0) if jacobian else None
        return Evaluation(r, J, g)

    def _priors(self, shape, poses, jacobian, n, rows_r, rows_J, rows_g) -> None:
        p = self.priors
        R = self.R
        if p.shape > 0 and self.fit_shape:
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
        for v, pose in enumerate(poses):
            cols = off + v * self.np_ + 3 + np.arange(D)
            theta = pose[3:]
            if p.pose > 0 and p.pose_sigma is not None:
                mean = np.zeros(D) if p.pose_mean is None else p.pose_mean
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
    result: SolverResult = levenberg_marquardt(problem, problem.pack(), options, callback)
    shape, poses = problem.unpack(result.x)
    return shape, poses, result
