"""The part forest's per-pixel descent compiled by numba (`predict`), the same arithmetic as
`core.track.parts._predict_numpy`: tree by tree, each pixel down it on its own, on one core.

numba is optional (and off with SCAN_TO_RIG_JIT=0): then `AVAILABLE` is False and
`core.track.parts.predict_parts` uses the numpy path. Compiled code is cached beside the
tracker's kernels (`core.track.kernels_numba`'s cache folder).
"""
from __future__ import annotations

import numpy as np

from . import kernels_numba

AVAILABLE = kernels_numba.AVAILABLE


def _descend(offsets, thresholds, left, right, leaf, roots, dist, dp, rows, cols, fx, fy, bg):
    H, W = dp.shape
    n = rows.shape[0]
    P = dist.shape[1]
    T = roots.shape[0]
    out = np.zeros((n, P), dtype=np.float32)
    scale = np.float32(1.0) / np.float32(T)
    fxd = np.empty(n, np.float32)
    fyd = np.empty(n, np.float32)
    key = np.empty(n, np.int64)
    for i in range(n):
        d = dp[rows[i], cols[i]]
        fxd[i] = np.float32(fx) / d
        fyd[i] = np.float32(fy) / d
        key[i] = rows[i] * W + cols[i]
    # tree by tree, the pixels in image order: a tree's upper nodes and the probed depth stay in
    # cache; each pixel still adds its trees' leaves in tree order, so the sums are the same
    order = np.argsort(key)
    for t in range(T):
        for ii in range(n):
            i = order[ii]
            r0 = rows[i]
            c0 = cols[i]
            node = roots[t]
            while left[node] >= 0:
                c = c0 + np.int64(np.rint(offsets[node, 0] * fxd[i]))
                r = r0 + np.int64(np.rint(offsets[node, 1] * fyd[i]))
                a = dp[r, c] if (r >= 0 and r < H and c >= 0 and c < W) else bg
                c = c0 + np.int64(np.rint(offsets[node, 2] * fxd[i]))
                r = r0 + np.int64(np.rint(offsets[node, 3] * fyd[i]))
                b = dp[r, c] if (r >= 0 and r < H and c >= 0 and c < W) else bg
                node = left[node] if a - b <= thresholds[node] else right[node]
            row = leaf[node]
            for p in range(P):
                out[i, p] += dist[row, p]
    for i in range(n):
        for p in range(P):
            out[i, p] *= scale
    return out


_descend_jit = kernels_numba._compiled(_descend)


def predict(forest, dp: np.ndarray, rows: np.ndarray, cols: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Part probabilities (n, P) float32 of person pixels (rows, cols) (n,) of a person depth
    (H, W) float32 (`core.track.parts.person_depth`), camera focal lengths fx, fy in pixels."""
    return _descend_jit(forest.offsets, forest.thresholds, forest.left, forest.right, forest.leaf, forest.roots,
                        forest.distributions, np.ascontiguousarray(dp, dtype=np.float32),
                        np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(cols, dtype=np.int64),
                        np.float32(fx), np.float32(fy), np.float32(forest.background))
