"""The pose prior's mean per view (`core.fit.problem.Priors.pose_mean` (V, D)): each view's
angles are pulled to its own mean, which `bench/diag_personalize.py --hold` relies on to hold
chosen bones at each view's true angles."""
from __future__ import annotations

import numpy as np

from core.fit.energies import Correspondences
from core.fit.problem import FitProblem, Priors, View


def _problem(model, poses, pose_mean):
    D = len(model.dofs.bone)
    corr = Correspondences(vertex=np.arange(3), target=model.mean[:3], normal=np.tile([0.0, 0.0, 1.0], (3, 1)))
    views = [View(corr), View(corr)]
    priors = Priors(pose=1.0, pose_mean=pose_mean, pose_sigma=np.full(D, 0.1))
    return FitProblem(model, views, np.zeros(model.n_components), poses, fit_shape=False, fit_pose=True,
                      priors=priors)


def _prior_residuals(model, poses, pose_mean):
    p = _problem(model, poses, pose_mean)
    rows = []
    p._priors(*p.unpack(p.pack()), False, p.n_params, rows, [], [])
    return rows


def test_each_view_is_pulled_to_its_own_mean(model):
    D = len(model.dofs.bone)
    rng = np.random.default_rng(0)
    poses = [np.r_[np.zeros(3), rng.normal(0, 0.05, D)] for _ in range(2)]
    means = np.array([p[3:] for p in poses])
    per_view = [r for r in _prior_residuals(model, poses, means) if len(r) == D]
    assert len(per_view) == 2 and all(np.allclose(r, 0.0) for r in per_view)
    # one shared mean (view 0's) leaves view 1 off it by its own difference / sigma
    shared = [r for r in _prior_residuals(model, poses, means[0]) if len(r) == D]
    assert np.allclose(shared[0], 0.0)
    assert np.allclose(shared[1], (poses[1][3:] - means[0]) / 0.1)
