"""The person's depth noise measured on the frame (`core.track.noise.depth_noise`), which sets the
floor of the tracker's robust scale."""
from __future__ import annotations

import numpy as np
import pytest

from core.track.noise import depth_noise


def plane(h=120, w=100, z0=3.0, tilt=0.002):
    """A tilted plane's depth (h, w) m: z0 at the top row, deeper by `tilt` m per row."""
    return z0 + tilt * np.arange(h)[:, None] + np.zeros((1, w))


@pytest.mark.parametrize("sd", [0.003, 0.01, 0.025])
def test_the_noise_of_a_plane_is_measured(sd):
    rng = np.random.default_rng(0)
    z = plane() + rng.normal(0.0, sd, (120, 100))
    assert depth_noise(z) == pytest.approx(sd, rel=0.1)


def test_depth_edges_and_pixels_off_the_person_do_not_count_as_noise():
    rng = np.random.default_rng(1)
    z = plane() + rng.normal(0.0, 0.004, (120, 100))
    z[:, 50:] -= 0.3                           # an arm in front of the trunk: a 30 cm step
    z[::7, ::5] = 0.0                          # holes
    z[:10] = 0.0                               # off the person
    assert depth_noise(z) == pytest.approx(0.004, rel=0.1)
    # the box only: the same pixels, the same estimate
    box = np.zeros((300, 400))
    box[100:220, 200:300] = z
    assert depth_noise(box, (200, 100, 299, 219)) == pytest.approx(depth_noise(z), rel=1e-12)


def test_too_few_pixels_give_no_estimate():
    z = np.zeros((50, 50))
    z[20:25, 20:25] = 3.0
    assert depth_noise(z) == 0.0
    assert depth_noise(np.zeros((2, 2))) == 0.0
