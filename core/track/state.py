"""The per-run state of a tracker (`TrackerState`): what one run learns and counts as it goes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NEVER = -10 ** 9            # a frame index long before the first: "not yet"


@dataclass
class TrackerState:
    """One tracking run's state.

    Camera frame, fixed on the first frame (the camera is static): cam_from_model (4, 4),
    model_from_cam (4, 4) its inverse, floor (4,) the floor plane in the model frame (n, d:
    n . x + d = 0, None without one), camera_centre (3,) m in the model frame.

    Motion: previous (3 + D,) the last pose, before (3 + D,) the one before it (None: no
    velocity, after a jump to another hypothesis), last_centroid (3,) the last frame's data
    centroid (model frame, m), scores: the fit scores so far (m).

    Look-ups: last_lookup / last_global the frame indices of the last database look-up and the
    last search like the first frame's, wait: frames between look-ups now, global_wait: frames
    between such searches now (0: relocalize_every), bad_in_vain: the
    last look-up for a bad fit changed nothing, lost_before: limbs lost in the last frame,
    suspect: the next frame looks for extremum anchors. search_reference: the fit score (m) a
    search from scratch last failed to beat (None: none since the last one that won), the
    reference of `relocalize_ratio`.

    Counters for the track file and the reports: lookups, relocalizations, skipped (frames
    without a person: {"index", "reason"}), and the backward pass's revised (frames changed),
    backward_seconds (s), backward_iterations (per frame, 0: no pass) and smoothed (the
    smoothing's sigma in frames, 0.0: none).

    rng: the point sampling's generator."""

    rng: np.random.Generator
    wait: int
    cam_from_model: np.ndarray | None = None
    model_from_cam: np.ndarray | None = None
    floor: np.ndarray | None = None
    camera_centre: np.ndarray | None = None
    previous: np.ndarray | None = None
    before: np.ndarray | None = None
    last_centroid: np.ndarray | None = None
    scores: list[float] = field(default_factory=list)
    history: list = field(default_factory=list)
    last_lookup: int = NEVER
    last_global: int = NEVER
    global_wait: int = 0
    bad_in_vain: bool = False
    lost_before: set = field(default_factory=set)
    suspect: bool = True
    lookups: int = 0
    relocalizations: int = 0
    skipped: list = field(default_factory=list)
    revised: int = 0
    backward_seconds: float = 0.0
    backward_iterations: int = 0
    smoothed: float = 0.0
    search_reference: float | None = None
