"""The Levenberg-Marquardt solver recovers known shape and pose from synthetic correspondences."""
from __future__ import annotations

import numpy as np
import pytest

from core.fit.energies import Correspondences
from core.fit.problem import Priors, View, fit
from core.body.skinning import vertex_normals
from core.fit.solver import SolverOptions, robust_rho_and_weight
from support import random_pose


def _truth(model, seed, n=1500, scale=0.5):
    rng = np.random.default_rng(seed)
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    pose = random_pose(model, rng, scale=scale)
    idx = rng.choice(model.n_vertices, n, replace=False)
    posed = model.pose(shape, pose)
    normals = vertex_normals(posed.vertices, model.triangles)
    return rng, shape, pose, idx, posed.vertices[idx], normals[idx]


def _start(model, pose, rng, spread=0.15):
    """A start near the truth, as the previous frame or an initial alignment would give."""
    start = pose.copy()
    start[:3] += rng.normal(scale=0.05, size=3)
    start[3:] += rng.normal(scale=spread, size=len(pose) - 3)
    return start


def _joint_error_mm(model, shape_a, pose_a, shape_b, pose_b):
    return 1000 * np.linalg.norm(model.posed_joints(shape_a, pose_a) - model.posed_joints(shape_b, pose_b), axis=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_shape_and_pose_exactly_without_noise(model, seed):
    rng, shape, pose, idx, target, normals = _truth(model, seed)
    corr = Correspondences(vertex=idx, target=target, normal=normals)
    views = [View(corr, point_weight=1.0, normal_weight=1.0)]
    x_shape, (x_pose,), res = fit(model, views, np.zeros(model.n_components), [_start(model, pose, rng)],
                                  options=SolverOptions(max_iterations=60, rel_tol=1e-14))
    assert np.linalg.norm(x_shape - shape) / np.linalg.norm(shape) < 1e-6, res.reason
    assert np.linalg.norm(x_pose - pose) / np.linalg.norm(pose) < 1e-6, res.reason
    assert np.all(np.diff(res.energies) < 0)                       # every accepted step lowers E
    assert res.reason.startswith("converged")


def test_two_views_share_one_shape(model):
    rng, shape, pose_a, idx_a, tgt_a, n_a = _truth(model, 3, n=800)
    pose_b = random_pose(model, rng, scale=0.3)
    yaw = 3 + int(np.flatnonzero((model.dofs.bone == 0) & (model.dofs.axes[:, 2] == 1))[0])
    pose_b[yaw] += np.pi                                             # turned around
    idx_b = rng.choice(model.n_vertices, 800, replace=False)
    posed_b = model.pose(shape, pose_b)
    views = [View(Correspondences(idx_a, tgt_a, n_a)),
             View(Correspondences(idx_b, posed_b.vertices[idx_b]))]
    x_shape, poses, res = fit(model, views, np.zeros(model.n_components),
                              [_start(model, pose_a, rng), _start(model, pose_b, rng)],
                              options=SolverOptions(max_iterations=60, rel_tol=1e-14))
    assert np.linalg.norm(x_shape - shape) / np.linalg.norm(shape) < 1e-6, res.reason
    # The root's three angles are Euler-like: a turned body can have another, equivalent triple.
    # The posed skeleton is what must come back.
    for fitted, true in zip(poses, (pose_a, pose_b)):
        assert np.abs(model.posed_joints(x_shape, fitted) - model.posed_joints(shape, true)).max() < 1e-6


def test_noisy_targets_give_a_stated_accuracy(model):
    """5 mm Gaussian noise on 1500 targets: joints within 2.5 mm, vertices within 1.8 mm (mean)."""
    rng, shape, pose, idx, target, normals = _truth(model, 4)
    noisy = target + rng.normal(scale=0.005, size=target.shape)
    corr = Correspondences(vertex=idx, target=noisy, normal=normals)
    x_shape, (x_pose,), res = fit(model, [View(corr, 1.0, 1.0)], np.zeros(model.n_components),
                                  [_start(model, pose, rng)], priors=Priors(shape=1e-4, limits=1.0))
    err = _joint_error_mm(model, shape, pose, x_shape, x_pose)
    verts = 1000 * np.linalg.norm(model.pose(x_shape, x_pose).vertices - model.pose(shape, pose).vertices, axis=1)
    print(f"noise 5 mm: joint error mean {err.mean():.2f} mm max {err.max():.2f} mm; "
          f"vertex error mean {verts.mean():.2f} mm; {res.iterations} iterations, {res.reason}")
    assert err.mean() < 2.5 and verts.mean() < 1.8        # measured 1.44 mm and 1.01 mm


def test_robust_kernel_survives_twenty_percent_outliers(model):
    rng, shape, pose, idx, target, normals = _truth(model, 5, n=2000)
    bad = rng.choice(len(idx), len(idx) // 5, replace=False)
    corrupted = target.copy()
    corrupted[bad] += rng.uniform(-0.4, 0.4, size=(len(bad), 3))      # 20% wild targets
    corr = Correspondences(vertex=idx, target=corrupted)
    start = _start(model, pose, rng, spread=0.08)
    errors = {}
    for kernel in ("none", "geman-mcclure", "huber"):
        s, (p,), res = fit(model, [View(corr)], np.zeros(model.n_components), [start],
                           priors=Priors(shape=1e-4),
                           options=SolverOptions(robust=kernel, robust_scale=0.02, max_iterations=80))
        errors[kernel] = _joint_error_mm(model, shape, pose, s, p).mean()
    print("mean joint error with 20% outliers (mm):", {k: round(v, 2) for k, v in errors.items()})
    assert errors["geman-mcclure"] < 0.5                 # measured 0.26 mm (no kernel: 22.3 mm)
    assert errors["geman-mcclure"] < 0.25 * errors["none"]
    assert errors["huber"] < errors["none"]


def test_robust_kernels_and_stopping_reasons():
    s = np.array([0.0, 0.01, 0.02, 0.1, 1.0])
    rho, w = robust_rho_and_weight(s, "huber", 0.02)
    assert np.allclose(rho[:3], s[:3] ** 2) and np.allclose(w[:3], 1) and np.allclose(w[3:], 0.02 / s[3:])
    rho, w = robust_rho_and_weight(s, "geman-mcclure", 0.02)
    assert np.all(np.diff(rho) >= 0) and rho[-1] < 0.02 ** 2 and np.all(np.diff(w) < 0)
    with pytest.raises(ValueError, match="unknown robust kernel"):
        robust_rho_and_weight(s, "cauchy?", 1.0)


def test_solver_stops_at_the_iteration_cap_and_reports_it(model):
    rng, shape, pose, idx, target, _ = _truth(model, 6, n=300)
    _, _, res = fit(model, [View(Correspondences(idx, target))], np.zeros(model.n_components),
                    [_start(model, pose, rng)], options=SolverOptions(max_iterations=2))
    assert res.iterations == 2 and "2 iterations" in res.reason and len(res.energies) <= 3
