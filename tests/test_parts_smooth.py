"""`TrackerSettings.parts_smooth`: the part probabilities averaged over a window of person pixels
(`core.track.part_pairs.smooth_probs`) take a single wrong label out of a uniform region, keep a
strip three pixels wide, and never count pixels off the person."""
from __future__ import annotations

import numpy as np

from core.track.part_pairs import smooth_probs


def one_hot(labels, k=4):
    out = np.zeros((len(labels), k), np.float32)
    out[np.arange(len(labels)), labels] = 1.0
    return out


def grid(h, w):
    v, u = np.mgrid[:h, :w]
    return np.column_stack([u.ravel(), v.ravel()])


def test_a_single_wrong_label_in_a_uniform_region_is_voted_out():
    person = grid(9, 9)
    lab = np.zeros(len(person), int)
    centre = np.flatnonzero((person[:, 0] == 4) & (person[:, 1] == 4))
    lab[centre] = 2                                         # an arm label speckled onto the trunk
    out = smooth_probs(one_hot(lab), person, person, (12, 12), 1)
    assert out.argmax(1)[centre] == 0
    assert (out.argmax(1) == 0).all()
    np.testing.assert_allclose(out.sum(1), 1.0, rtol=1e-5)   # still probabilities


def test_a_strip_three_pixels_wide_keeps_its_label_and_off_person_pixels_do_not_count():
    person = grid(9, 12)
    lab = np.where(person[:, 0] >= 9, 1, 0)                 # columns 9-11: a 3 px arm at the edge
    out = smooth_probs(one_hot(lab), person, person, (20, 20), 1)
    mid = person[:, 0] == 10
    assert (out.argmax(1)[mid] == 1).all()
    # the outer column (11) borders the background: its window holds 6 person pixels, all arm,
    # so it stays certain, not diluted by the empty pixels beyond the person
    edge = person[:, 0] == 11
    np.testing.assert_allclose(out[edge, 1], 1.0)


def test_radius_zero_like_window_one_returns_the_pixel_itself():
    rng = np.random.default_rng(0)
    person = grid(5, 5)
    probs = rng.dirichlet(np.ones(4), len(person)).astype(np.float32)
    pick = person[[0, 7, 24]]
    out = smooth_probs(probs, person, pick, (5, 5), 0)
    np.testing.assert_allclose(out, probs[[0, 7, 24]], rtol=1e-5)
