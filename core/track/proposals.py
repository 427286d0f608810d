"""Search hypotheses seeded by body-part proposals (Shotton et al. 2011 in the tracker's searches).

The part forest (`core.track.parts`) labels a sample of the frame's person pixels
(`TrackerSettings.search_parts_pixels`); weighted mean
shift (`core.track.parts.part_proposals`) turns the labels into one 3D point per part. Those
points give what the geodesic extrema cannot: the side of each part. From them come the
person's heading (the left parts against the right ones: the person's left is the model's +X)
and a labelled pose-database query (the head, hands and feet proposals relative to the pelvis
proposal, turned to that heading), so a search can start from hypotheses facing the right way
with their left and right limbs on the right side (`hypotheses`).

Positions are in the tracker's model frame (m), poses (3 + D,)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .part_pairs import pixel_probs
from .parts import PART_NAMES, PartLabels, part_proposals

if TYPE_CHECKING:
    from .frame_tracker import FrameData, Tracker

# left/right part pairs whose proposals give the heading (the trunk's and the upper limbs' roots:
# the forest labels them best, and they move least with the pose)
SIDE_PAIRS = tuple((PART_NAMES.index(f"{p}_left"), PART_NAMES.index(f"{p}_right"))
                   for p in ("torso_upper", "torso_lower", "shoulder", "thigh"))
# the pose database's five end effectors (`core.track.posedb.END_EFFECTORS`) as parts
EFFECTOR_PARTS = tuple(PART_NAMES.index(p) for p in ("head", "hand_left", "hand_right", "foot_left", "foot_right"))
PELVIS_PARTS = (PART_NAMES.index("torso_lower_left"), PART_NAMES.index("torso_lower_right"))
MEAN_SHIFT = (150, 12)      # points and seeds per part of `part_proposals`


def forest(tracker: "Tracker"):
    """The tracker's part forest (`part_forest`, loaded on first use)."""
    f = getattr(tracker, "part_forest", None)
    if f is None:
        from .parts import shipped_forest

        f = tracker.part_forest = shipped_forest()
    return f


def frame_proposals(tracker: "Tracker", data: "FrameData") -> tuple[np.ndarray, np.ndarray] | None:
    """(proposals (P, 3) model frame m, NaN where the part has none; confidence (P,)) of the frame,
    computed once per frame (kept on `data`), or None without person pixels."""
    cached = data.proposals
    if cached is not None:
        return cached if len(cached) else None
    seg = data.seg
    if seg is None or seg.pixels is None or len(seg.pixels) < 50:
        data.proposals = ()
        return None
    f = forest(tracker)
    px = seg.pixels
    n = tracker.settings.search_parts_pixels
    if len(px) > n:
        px = px[np.linspace(0, len(px) - 1, n).astype(np.int64)]
    px = px.astype(np.int64)
    probs, dp = pixel_probs(tracker, f, data.zimg, px)
    rows, cols = px[:, 1], px[:, 0]
    labels = PartLabels(labels=np.zeros(0, np.int16), rows=rows, cols=cols, z=dp[rows, cols].astype(np.float64),
                        probs=probs)
    # fewer mean-shift points and seeds than the defaults: the heading and five effectors need
    # no finer modes, and this runs in every search
    cam, conf = part_proposals(labels, tracker.camera, max_points=MEAN_SHIFT[0], seeds=MEAN_SHIFT[1])
    M = tracker.state.model_from_cam
    data.proposals = (cam @ M[:3, :3].T + M[:3, 3], conf)
    return data.proposals


def heading(props: np.ndarray, conf: np.ndarray, towards: np.ndarray | None = None) -> float | None:
    """The person's heading (rad, the yaw DOF's convention: the left side along (cos, sin) in the
    ground plane) from the left parts' proposals against the right ones' (`SIDE_PAIRS`): each
    pair with both sides adds its left-minus-right direction weighted by the smaller confidence,
    and, with `towards` (2,) the ground-plane direction from the person to the camera, every pair
    adds that direction times its left confidence minus its right one (side-on, the far side is
    hidden and its proposal unreliable, but the near side's parts are the ones seen). None when
    no part of a pair is seen."""
    v = np.zeros(2)
    for a, b in SIDE_PAIRS:
        ca = conf[a] if np.isfinite(props[a]).all() else 0.0
        cb = conf[b] if np.isfinite(props[b]).all() else 0.0
        if ca > 0 and cb > 0:
            d = props[a, :2] - props[b, :2]
            n = np.linalg.norm(d)
            if n > 1e-3:
                v += min(ca, cb) * d / n
        if towards is not None:
            v += (ca - cb) * towards
    if not np.any(v):
        return None
    return float(np.arctan2(v[1], v[0]))


def frame_heading(tracker: "Tracker", data: "FrameData") -> float | None:
    """The frame's heading from its part proposals (`heading`), or None."""
    fp = frame_proposals(tracker, data)
    return None if fp is None else heading(*fp, _towards(tracker, data))


def _towards(tracker: "Tracker", data: "FrameData") -> np.ndarray | None:
    """The ground-plane unit direction (2,) from the person's points to the camera, or None."""
    c = tracker.state.camera_centre
    if c is None:
        return None
    d = (np.asarray(c, float) - data.centroid)[:2]
    n = np.linalg.norm(d)
    return d / n if n > 1e-6 else None


def hypotheses(tracker: "Tracker", data: "FrameData", yaw: float | None,
               k: int = 2) -> list[tuple[str, np.ndarray]]:
    """(name, pose) search hypotheses from the frame's part proposals at their heading `yaw`
    (`frame_heading`): the relaxed and walking named poses and the k database poses nearest to
    the proposals of the head, hands and feet (relative to the pelvis proposal, turned by the
    heading, / the person's height), each turned to that heading and placed on the data. Empty
    when the parts give no heading (yaw None)."""
    fp = frame_proposals(tracker, data) if yaw is not None else None
    if fp is None:
        return []
    props, _ = fp
    out = []
    for name in ("relaxed", "walk"):
        p = tracker.named_poses[name].copy()
        p[tracker.k_yaw] += yaw
        out.append((f"parts:{name}", tracker.place(p, data)))
    eff = props[list(EFFECTOR_PARTS)]
    pel = props[list(PELVIS_PARTS)]
    pel = pel[np.isfinite(pel).all(axis=1)]
    if tracker.posedb is not None and np.isfinite(eff).all() and len(pel):
        c, s = np.cos(-yaw), np.sin(-yaw)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        idx, _ = tracker.posedb.query((eff - pel.mean(axis=0)) @ Rz.T / tracker.height, k,
                                      compiled=tracker.kernels.name == "numba")
        for i in idx:
            p = tracker.posedb.poses[i].astype(np.float64).copy()
            p[tracker.k_yaw] = yaw
            out.append((f"parts:db:{int(i)}", tracker.place(p, data)))
    return out
