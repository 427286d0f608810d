"""The forward pass's faster paths give what the plain ones gave: the numpy forest descent (all
trees at once, probes clamped onto a background border) gives the compiled descent's bits, also
for pixels whose probes leave the image; the numpy ICP terms' compatible pairs from one nearest
query each way (`core.track.part_pairs.compatible_pairs`) are `nearest_compatible`'s; the
shipped forest is read once per process."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from core.body.model import load_model
from core.track import parts as P
from core.track import parts_numba
from core.track.part_pairs import UNKNOWN, compatible_pairs, nearest_compatible, part_neighbours, vertex_compat


@pytest.fixture(scope="module")
def forest():
    return P.shipped_forest()


@pytest.mark.skipif(not parts_numba.AVAILABLE, reason="numba is not installed")
def test_numpy_descent_equals_the_compiled_one_at_the_image_border(forest):
    # a person cut by all four image borders: many probes land outside the image, where both
    # paths must read the background
    rng = np.random.default_rng(3)
    H, W = 60, 80
    dp = np.full((H, W), forest.background, np.float32)
    dp[:, 10:70] = (1.2 + rng.normal(0, 0.05, (H, 60))).astype(np.float32)
    dp[20:40, :] = (1.0 + rng.normal(0, 0.05, (20, W))).astype(np.float32)
    rows, cols = np.nonzero(dp < forest.background)
    a = P._predict_numpy(forest, dp, rows, cols, 285.6, 285.6)
    b = parts_numba.predict(forest, dp, rows, cols, 285.6, 285.6)
    assert a.shape == (len(rows), forest.n_parts)
    assert np.array_equal(a, b)
    # the labels depend on the depth: a flat wall of the same outline labels differently
    flat = np.where(dp < forest.background, np.float32(1.1), dp)
    assert not np.array_equal(P._predict_numpy(forest, flat, rows, cols, 285.6, 285.6), a)


def test_compatible_pairs_equal_nearest_compatible():
    model = load_model()
    from core.track.kernels import PoseKernel
    from core.track.subset import surface_subset

    rng = np.random.default_rng(8)
    shape = np.zeros(model.n_components)
    index = surface_subset(model, shape, 400)
    k = PoseKernel(model, shape, index, "numpy")
    V, _ = k.skin(k.fk(model.zero_pose()))
    pts = V[rng.integers(0, len(V), 600)] + rng.normal(0, 0.03, (600, 3))
    lab = rng.integers(0, UNKNOWN + 1, 600).astype(np.int64)
    fac = np.flatnonzero(rng.random(len(V)) < 0.7)
    seen = np.zeros(len(V), bool)
    seen[fac[rng.random(len(fac)) < 0.8]] = True
    tree = cKDTree(pts)
    for arms_only in (False, True):
        ok = vertex_compat(model, index, part_neighbours(model), arms_only)
        d1, j1, d2, j2, e1, k1, e2, k2 = compatible_pairs(V, seen, fac, ok, pts, lab, 0.15, tree)
        a1, b1, a2, b2 = nearest_compatible(V[fac], ok[fac], pts, lab, 0.15, tree)
        inner = seen[fac]
        assert np.array_equal(k1, b1[inner]) and np.array_equal(k2, b2)
        assert np.allclose(e1, a1[inner], rtol=1e-12) and np.allclose(e2, a2, rtol=1e-12)
        assert np.isfinite(e1).any() and (k1 != j1).any()      # some pairs were restricted
        # the unrestricted pairs are the k-d trees' nearest
        u1, i1 = tree.query(V[seen], distance_upper_bound=0.15)
        u2, i2 = cKDTree(V[fac]).query(pts, distance_upper_bound=0.15)
        assert np.array_equal(j1, i1) and np.array_equal(j2, i2)
        assert np.array_equal(d1, u1) and np.array_equal(d2, u2)


def test_shipped_forest_is_read_once():
    a, b = P.shipped_forest(), P.shipped_forest()
    assert a is b
    assert a.n_trees == P.load_forest().n_trees
