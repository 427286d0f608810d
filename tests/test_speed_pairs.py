"""The compiled correspondence search's faster paths give exactly what the reference sweeps give:
the unrestricted and the part-compatible pairs found in one sweep (`nearest_pairs_both`) equal
`nearest_pairs` followed by `nearest_pairs_parts`, and an ICP iteration from the points' z order
kept on the frame gives the same terms as one from a fresh order (the tracker's poses depend on
every index and every bit of these)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.track import kernels_numba

pytestmark = pytest.mark.skipif(not kernels_numba.AVAILABLE, reason="numba is not installed (or SCAN_TO_RIG_JIT=0)")


def _sets(rng, na, npts, labels):
    A = rng.normal(0, 1, (na, 3)) * [0.2, 0.15, 0.5]
    P = rng.normal(0, 1, (npts, 3)) * [0.2, 0.15, 0.5]
    if na and npts:
        # exact ties: points repeated, and A's rows on P's (distance 0 both ways)
        P[npts // 2:npts // 2 + 5] = P[:5]
        A[:3] = P[10:13]
    ok = rng.random((na, labels)) < 0.5
    return A, P, ok, rng.integers(0, labels, npts)


@pytest.mark.parametrize("na,npts,bound", [(300, 500, 0.15), (250, 480, 0.35), (400, 800, 0.05), (0, 100, 0.1),
                                           (20, 0, 0.1)])
def test_one_sweep_finds_the_same_pairs_as_the_two(rng, na, npts, bound):
    A, P, ok, lab = _sets(rng, na, npts, 6)
    plain = kernels_numba.nearest_pairs(A, P, bound)
    parts = kernels_numba.nearest_pairs_parts(A, P, bound, ok, lab, *plain)
    both = kernels_numba.nearest_pairs_both(A, P, bound, ok, lab)
    for x, y in zip(plain + parts, both):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    if na and npts:
        # the compatible pairs differ from the unrestricted ones somewhere (the test can fail)
        assert not np.array_equal(parts[1], plain[1])


def test_icp_terms_from_the_kept_z_order_equal_a_fresh_one(rng):
    """`NumbaKernels.icp_terms` twice on one frame (the z order computed, then reused) and once
    on a copy of the frame: the same H, g, count and pairs, bit for bit."""
    from core.body.model import load_model
    from core.track.kernels import PoseKernel
    from core.track.subset import surface_subset

    model = load_model()
    shape = np.zeros(model.n_components)
    k = PoseKernel(model, shape, surface_subset(model, shape, 300), "numba")
    fk = k.fk(model.zero_pose())
    V, N = k.skin(fk)
    pts = V[rng.choice(len(V), 250, replace=False)] + rng.normal(0, 0.01, (250, 3))
    data = SimpleNamespace(points=pts, normals=np.zeros_like(pts), labels=None)
    seen = rng.random(len(V)) < 0.6
    fac = np.flatnonzero(seen | (rng.random(len(V)) < 0.2))
    J = k.jacobian(fk)
    args = (V, N, seen, np.flatnonzero(seen), fac)
    first = k.backend.icp_terms(k, fk, *args, data, 0.1, 0.05, 0.15, J, 0.2)
    assert data._zorder[0] is pts                     # kept on the frame
    again = k.backend.icp_terms(k, fk, *args, data, 0.1, 0.05, 0.15, J, 0.2)
    fresh = k.backend.icp_terms(k, fk, *args, SimpleNamespace(points=pts.copy(), normals=data.normals, labels=None),
                                0.1, 0.05, 0.15, J, 0.2)
    assert first[2] > 20
    for x, y, z in zip(first, again, fresh):
        assert np.array_equal(x, y) and np.array_equal(x, z)


def test_the_compiled_posedb_bounds_give_the_same_nearest_entries(rng):
    """`PoseDB.query(compiled=True)` returns the same entries and distances as the numpy bounds,
    on the shipped database, for features near its entries (relabelled) and far from them."""
    from core.track.posedb import load_posedb

    db = load_posedb()
    for t in range(12):
        e = db.features[rng.integers(len(db))][rng.permutation(5)]
        q = e + rng.normal(0, 0.02 if t < 8 else 0.3, (5, 3))
        (i0, d0), (i1, d1) = db.query(q, 5), db.query(q, 5, compiled=True)
        assert np.array_equal(i0, i1) and np.array_equal(d0, d1)
    assert d0[0] > 0.3                                 # the far features are far from every entry
