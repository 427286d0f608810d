"""Helpers shared by the tests (not fixtures)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def random_pose(model, rng, scale=0.6):
    """A random pose within the joint limits, far from rest (angles up to `scale` of the range)."""
    lo, hi = model.dofs.lower, model.dofs.upper
    span = np.minimum(hi - lo, np.pi)
    centre = np.clip(0.0, lo, hi)
    # strictly inside the limits, so a joint-limit penalty is not evaluated on its kink
    angles = np.clip(centre + scale * span * (rng.random(len(lo)) - 0.5) * 2, lo + 1e-3, hi - 1e-3)
    return np.concatenate([rng.normal(0, 0.5, 3), angles])
