"""The depth noise of a frame's person, measured on the frame itself: the tracker's robust scale
must not fall below it (`core.track.frame_tracker.Tracker.icp`)."""
from __future__ import annotations

import numpy as np

# neighbours further apart in depth than this (m) are across an edge, not noise
EDGE_JUMP = 0.10
# fewer usable pixels than this: no estimate (0.0)
MIN_PIXELS = 50


def depth_noise(zimg: np.ndarray, bbox=None) -> float:
    """Standard deviation (m) of the depth noise of the person's pixels in zimg (H, W) m (0 off the
    person), within bbox (u0, v0, u1, v1) inclusive when given: each pixel of every other row
    whose four neighbours are the person's too (and within EDGE_JUMP of it) against their mean;
    for independent noise of sd s that difference has sd s * sqrt(5 / 4), and its median
    absolute value times 1.4826 is a robust estimate of s (the body's curvature over a pixel is
    far below a sensor's noise). 0.0 when fewer than MIN_PIXELS pixels qualify."""
    z = np.asarray(zimg, dtype=np.float64)
    if bbox is not None:
        u0, v0, u1, v1 = (int(x) for x in bbox)
        r0 = max(0, v0 - 1)
        r0 -= r0 % 2                     # the rows used keep their parity: a box changes no pixel
        z = z[r0:v1 + 2, max(0, u0 - 1):u1 + 2]
    if z.shape[0] < 3 or z.shape[1] < 3:
        return 0.0
    # every other row: thousands of pixels are plenty for a median, at half the cost
    H = z.shape[0]
    c = z[1:H - 1:2, 1:-1]
    nbs = (z[0:H - 2:2, 1:-1], z[2:H:2, 1:-1], z[1:H - 1:2, :-2], z[1:H - 1:2, 2:])
    ok = c > 0
    for nb in nbs:
        ok &= (nb > 0) & (np.abs(nb - c) < EDGE_JUMP)
    if np.count_nonzero(ok) < MIN_PIXELS:
        return 0.0
    lap = c[ok] - sum(nb[ok] for nb in nbs) / 4.0
    return float(1.4826 * np.median(np.abs(lap)) / np.sqrt(1.25))
