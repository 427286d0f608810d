"""The tracker's weighted depth-point sample (`core.track.sampling`, `TrackerSettings.thin_weight`):
window counts against a brute-force count, a sample without repeats, and a thin limb drawn more
often than its share of the pixels."""
from __future__ import annotations

import numpy as np

from core.track.sampling import neighbour_counts, point_sample


def _figure() -> tuple[np.ndarray, np.ndarray]:
    """(pixels (N, 2) (u, v), is_arm (N,)) of a 40 x 100 px trunk with a 2 px wide, 40 px long
    arm raised beside it, in a 240 x 320 image."""
    mask = np.zeros((240, 320), bool)
    mask[100:200, 140:180] = True          # trunk
    mask[50:100, 182:184] = True           # arm, two pixels wide, apart from the trunk
    v, u = np.nonzero(mask)
    return np.stack([u, v], axis=1), (u >= 182) & (v < 100)


def test_window_counts_match_a_brute_force_count():
    rng = np.random.default_rng(3)
    mask = rng.random((30, 40)) < 0.4
    v, u = np.nonzero(mask)
    px = np.stack([u, v], axis=1)
    got = neighbour_counts(px, mask.shape, 2)
    pad = np.pad(mask, 2)
    want = [pad[y:y + 5, x:x + 5].sum() for x, y in px]
    assert np.array_equal(got, want)
    # at the image border the window is cut, not wrapped
    corner = np.array([[0, 0]])
    assert neighbour_counts(corner, (5, 5), 1)[0] == 1


def test_sample_has_no_repeats_and_favours_the_thin_arm():
    px, arm = _figure()
    n = 300
    share = []
    for seed in range(20):
        pick = point_sample(px, (240, 320), n, np.random.default_rng(seed), 1.0, 3)
        assert len(pick) == n and len(np.unique(pick)) == n
        share.append(arm[pick].mean())
    uniform = arm.mean()                   # 100 of 4100 pixels: 2.4 %
    # 7x7 window: 49 inside the trunk, 14 along the 2 px arm: about 3.5 times the weight
    assert np.mean(share) > 2.5 * uniform
    # without the weight the same draw is uniform
    flat = [arm[point_sample(px, (240, 320), n, np.random.default_rng(s), 0.0, 3)].mean() for s in range(20)]
    assert abs(np.mean(flat) - uniform) < 0.01


def test_the_first_points_are_a_sample_too():
    # FrameData.head(k) keeps the first k points for the screening level: they must be spread
    # like the whole sample, not the arm first (an ordered top-k would put the heaviest first)
    px, arm = _figure()
    pick = point_sample(px, (240, 320), 1000, np.random.default_rng(0), 1.0, 3)
    assert abs(arm[pick[:300]].mean() - arm[pick].mean()) < 0.05


def test_small_person_keeps_every_pixel():
    px, _ = _figure()
    pick = point_sample(px[:50], (240, 320), 800, np.random.default_rng(0), 1.0, 3)
    assert np.array_equal(np.sort(pick), np.arange(50))
