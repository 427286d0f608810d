"""Analytic derivatives of d_point and d_normal (seed section II) against central finite differences."""
from __future__ import annotations

import numpy as np
import pytest

from core.fit import energies
from core.fit.energies import (
    Correspondences,
    d_normal,
    d_normal_gradient,
    d_point,
    d_point_gradient,
    vertex_jacobian,
)
from core.fit.problem import FitProblem, Priors, View
from core.body.skinning import normalize
from support import random_pose

H = 1e-6          # central differences in float64: truncation ~h^2, round-off ~1e-16/h
TOL = 1e-5        # relative error allowed per Jacobian block (the bound)


def _rel_err(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


def _setup(model, seed, n=400):
    rng = np.random.default_rng(seed)
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances) * 1.5
    pose = random_pose(model, rng, scale=0.8)            # far from rest
    idx = rng.choice(model.n_vertices, n, replace=False)
    return rng, shape, pose, idx


def _fd_vertices(model, shape, pose, idx):
    """Finite-difference dM/dphi (N, 3, R) and dM/dchi (N, 3, 3 + D)."""
    def verts(s, p):
        return model.pose(s, p, idx).vertices
    R, P = model.n_components, model.dofs.size
    Js = np.stack([(verts(shape + H * e, pose) - verts(shape - H * e, pose)) / (2 * H)
                   for e in np.eye(R)], axis=2)
    Jp = np.stack([(verts(shape, pose + H * e) - verts(shape, pose - H * e)) / (2 * H)
                   for e in np.eye(P)], axis=2)
    return Js, Jp


@pytest.fixture(scope="module", params=[0, 1, 2])
def case(request, model):
    rng, shape, pose, idx = _setup(model, request.param)
    return shape, pose, idx, _fd_vertices(model, shape, pose, idx)


def test_vertex_jacobian_blocks_match_finite_differences(model, case):
    shape, pose, idx, (fd_shape, fd_pose) = case
    vj = vertex_jacobian(model, shape, pose, idx)
    assert _rel_err(vj.shape, fd_shape) <= TOL                       # eqs. 6-7 (+ joint term)
    assert _rel_err(vj.pose[:, :, :3], fd_pose[:, :, :3]) <= TOL     # root translation
    assert _rel_err(vj.pose[:, :, 3:6], fd_pose[:, :, 3:6]) <= TOL   # root rotation
    assert _rel_err(vj.pose[:, :, 6:], fd_pose[:, :, 6:]) <= TOL     # every other joint's twist
    # also column by column, so no small DOF hides behind a large one
    for k in range(3, model.dofs.size):
        assert _rel_err(vj.pose[:, :, k], fd_pose[:, :, k]) <= 1e-4, k


def test_shape_only_and_pose_only_blocks_are_the_same(model, case):
    shape, pose, idx, _ = case
    both = vertex_jacobian(model, shape, pose, idx)
    s_only = vertex_jacobian(model, shape, pose, idx, want_pose=False)
    p_only = vertex_jacobian(model, shape, pose, idx, want_shape=False)
    assert s_only.pose is None and p_only.shape is None
    assert np.array_equal(s_only.shape, both.shape) and np.array_equal(p_only.pose, both.pose)


def test_seed_distance_gradients_match_finite_differences(model, case):
    """eqs. 7-10: gradients of d_point and d_normal, with N(p) held fixed."""
    shape, pose, idx, _ = case
    rng = np.random.default_rng(9)
    vj = vertex_jacobian(model, shape, pose, idx)
    M = vj.posed.vertices
    T = M + rng.normal(scale=0.02, size=M.shape)
    N = normalize(rng.normal(size=M.shape))
    dM = np.concatenate([vj.shape, vj.pose], axis=2)
    g_point, g_normal = d_point_gradient(M, T, dM), d_normal_gradient(M, T, N, dM)
    R = model.n_components
    x0 = np.concatenate([shape, pose])

    def dists(x):
        m = model.pose(x[:R], x[R:], idx).vertices
        return d_point(m, T), d_normal(m, T, N)

    fd_p, fd_n = [], []
    for e in np.eye(len(x0)):
        (pp, np_), (pm, nm) = dists(x0 + H * e), dists(x0 - H * e)
        fd_p.append((pp - pm) / (2 * H))
        fd_n.append((np_ - nm) / (2 * H))
    fd_p, fd_n = np.stack(fd_p, 1), np.stack(fd_n, 1)
    for block in (slice(0, R), slice(R, R + 3), slice(R + 3, None)):
        assert _rel_err(g_point[:, block], fd_p[:, block]) <= TOL
        assert _rel_err(g_normal[:, block], fd_n[:, block]) <= TOL


def test_two_view_problem_jacobian_matches_finite_differences(model):
    """Shared shape, one pose per view, point and normal terms, priors and violated limits."""
    rng, shape, pose_a, idx_a = _setup(model, 5, n=200)
    pose_b = random_pose(model, rng, scale=0.8)
    pose_b[3 + 1] += np.pi                                            # turned around
    pose_b[3 + 5] = model.dofs.upper[5] + 0.2                         # beyond a joint limit
    idx_b = rng.choice(model.n_vertices, 150, replace=False)
    views = []
    for idx in (idx_a, idx_b):
        corr = Correspondences(vertex=idx, target=rng.normal(size=(len(idx), 3)),
                               normal=normalize(rng.normal(size=(len(idx), 3))),
                               weight=rng.uniform(0.5, 2.0, len(idx)))
        views.append(View(corr, point_weight=1.0, normal_weight=0.7))
    priors = Priors(shape=0.3, pose=0.2, pose_sigma=np.full(len(model.dofs.bone), 0.5), limits=10.0)
    problem = FitProblem(model, views, shape, [pose_a, pose_b], priors=priors)
    x = problem.pack()
    ev = problem.evaluate(x)
    fd = np.stack([(problem.evaluate(x + H * e, False).r - problem.evaluate(x - H * e, False).r) / (2 * H)
                   for e in np.eye(len(x))], axis=1)
    assert ev.J.shape == fd.shape == (len(ev.r), model.n_components + 2 * model.dofs.size)
    assert _rel_err(ev.J, fd) <= TOL
    # view A's rows do not depend on view B's pose, and the other way round
    R, P = model.n_components, model.dofs.size
    rows_a = slice(0, 4 * len(idx_a))
    assert np.all(ev.J[rows_a, R + P: R + 2 * P] == 0)


def test_block_normal_equations_match_the_dense_product(model):
    """FitProblem.normal_equations (used by the solver) equals J^T W J and J^T W r, with views
    sharing a pose (a depth view and its floor terms), priors and robust weights."""
    rng, shape, pose_a, idx_a = _setup(model, 6, n=120)
    pose_b = random_pose(model, rng, scale=0.5)
    views = []
    for k, idx in enumerate((idx_a, rng.choice(model.n_vertices, 90, replace=False), idx_a[:20])):
        corr = Correspondences(vertex=idx, target=rng.normal(size=(len(idx), 3)),
                               normal=normalize(rng.normal(size=(len(idx), 3))))
        views.append(View(corr, point_weight=(1.0, 0.3, 0.0)[k], normal_weight=(0.7, 2.0, 5.0)[k],
                          pose_of=(0, 1, 0)[k], robust=k < 2))
    priors = Priors(shape=0.3, pose=0.2, pose_sigma=np.full(len(model.dofs.bone), 0.5), limits=10.0,
                    placement=0.1)
    for fit_shape, fit_pose in ((True, True), (False, True), (True, False)):
        problem = FitProblem(model, views, shape, [pose_a, pose_b], fit_shape=fit_shape, fit_pose=fit_pose,
                             priors=priors)
        ev = problem.evaluate(problem.pack())
        w = rng.uniform(0.1, 1.0, len(ev.r))
        H_dense, g_dense = ev.J.T @ (w[:, None] * ev.J), ev.J.T @ (w * ev.r)
        H, g = problem.normal_equations(ev, w)
        assert np.allclose(H, H_dense, rtol=1e-10, atol=1e-12)
        assert np.allclose(g, g_dense, rtol=1e-10, atol=1e-12)
        problem.compact = True                     # what fit() uses: blocks instead of J
        ev_c = problem.evaluate(problem.pack())
        assert ev_c.J is None and np.array_equal(ev_c.r, ev.r) and np.array_equal(ev_c.groups, ev.groups)
        H, g = problem.normal_equations(ev_c, w)
        assert np.allclose(H, H_dense, rtol=1e-10, atol=1e-12)
        assert np.allclose(g, g_dense, rtol=1e-10, atol=1e-12)
        # fit()'s setting: the data rows' J^T W J in float32 (float32 rounding, about 1e-7
        # relative; measured here at most 7e-8 of the largest entry), the gradient float64
        problem.float32_hessian = True
        H32, g32 = problem.normal_equations(ev_c, w)
        assert np.abs(H32 - H_dense).max() <= 1e-5 * np.abs(H_dense).max()
        assert np.allclose(g32, g_dense, rtol=1e-10, atol=1e-12)


def test_a_broken_derivative_is_caught(model, case, monkeypatch):
    """Translating the eigenvectors (treating them as positions, against eq. 6) must fail the check."""
    shape, pose, idx, (fd_shape, _) = case

    original = energies.skinned_basis

    def translated(A, a, basis, out=None):
        result = original(A, a, basis, out=out)
        result += a[:, :, None]
        return result

    monkeypatch.setattr(energies, "skinned_basis", translated)
    broken = vertex_jacobian(model, shape, pose, idx)
    assert _rel_err(broken.shape, fd_shape) > 1e-2
