"""Which of a frame's person pixels the tracker fits: a sample that gives thin limbs more than
their share of the pixels (`TrackerSettings.thin_weight`).

A uniform sample of n_points pixels gives each body part points in proportion to its image
area: an arm raised at 4 m, two or three pixels wide, gets a dozen of 800 and the trunk the rest,
so the fit moves the trunk and leaves the arm. Here each pixel's weight falls with the number of
person pixels around it (a box window), which is the body's full window inside the trunk and a
fraction of it on a limb a few pixels wide or at the outline."""
from __future__ import annotations

import numpy as np


def neighbour_counts(pixels: np.ndarray, shape: tuple[int, int], radius: int) -> np.ndarray:
    """Person pixels in the (2 radius + 1)^2 window around each of `pixels` (N, 2) int (u, v),
    counting itself: (N,) int. shape (H, W): the image's."""
    H, W = shape
    u, v = pixels[:, 0], pixels[:, 1]
    u0, v0 = max(int(u.min()) - radius, 0), max(int(v.min()) - radius, 0)
    u1, v1 = min(int(u.max()) + radius + 1, W), min(int(v.max()) + radius + 1, H)
    mask = np.zeros((v1 - v0, u1 - u0), np.int32)
    mask[v - v0, u - u0] = 1
    # summed-area table with a zero row and column in front: a window sum is four look-ups
    S = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int32)
    S[1:, 1:] = mask.cumsum(0).cumsum(1)
    uu, vv = u - u0, v - v0
    a0, a1 = np.clip(uu - radius, 0, mask.shape[1]), np.clip(uu + radius + 1, 0, mask.shape[1])
    b0, b1 = np.clip(vv - radius, 0, mask.shape[0]), np.clip(vv + radius + 1, 0, mask.shape[0])
    return S[b1, a1] - S[b0, a1] - S[b1, a0] + S[b0, a0]


def point_sample(pixels: np.ndarray, shape: tuple[int, int], n: int, rng: np.random.Generator,
                 weight: float, radius: int) -> np.ndarray:
    """Indices of n of the N person `pixels` (N, 2) (u, v), without replacement, drawn with
    probabilities proportional to neighbour_counts(...)^-weight (Gumbel top-k: one draw of N
    keys), in the order of a sequential draw, so that the first k of them are a sample of k
    (`FrameData.head`). N <= n: all of them."""
    N = len(pixels)
    if N <= n:
        return np.arange(N)
    logw = -weight * np.log(neighbour_counts(pixels, shape, radius).astype(float))
    keys = logw + rng.gumbel(size=N)
    top = np.argpartition(-keys, n - 1)[:n]
    return top[np.argsort(-keys[top])]
