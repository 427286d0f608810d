"""The initial arm pose from the data: how far each arm is held from the body in a view.

ICP alone does not swing an arm 40 degrees, so the fit must start near the arms' true
abduction. Here it is read from the view's points, in the view's model-aligned frame (Z up):
around each shoulder joint of the initial body, the points between 0.3 m and the arm's length
from the joint, on the arm's side, are measured in the frontal plane by their angle from the
downward vertical, theta = atan2(outward offset, drop). The trunk below a shoulder lies near
theta = 0; an arm held a degrees out puts its points near theta = a, its outer edge a few degrees
beyond. The 90th percentile of theta is compared with the same statistic of the model's own
vertices posed with the arms at 0, 10, ..., 90 degrees, and the abduction is interpolated from
that table, so that most of the arm's thickness and the rest pose's bent elbows cancel out. On
synthetic Kinect v1 pairs (3 held-out bodies, arms 10-60 deg out) it reads -10 to +13 deg from
the truth, mean +3.7: close enough for the fit's correspondences to pull the arm into place.
"""
from __future__ import annotations

import numpy as np

from ..body.poses import abduct_arms

GRID_DEG = np.arange(0.0, 91.0, 10.0)       # the model's table of abductions (deg)
MIN_RADIUS = 0.3                            # m from the shoulder joint: nearer, the shoulder's own bulk
PERCENTILE = 90.0                           # of theta: the arm, not its outer edge (the outer edge reads 6 deg high)
MIN_POINTS = 30                             # fewer points on a side: no estimate for that arm
SIDES = (("LeftArm", "left"), ("RightArm", "right"))


def _side_theta(points: np.ndarray, shoulder: np.ndarray, outward: np.ndarray, reach: float) -> tuple[float, int]:
    """The PERCENTILE-th percentile of the frontal-plane angle (deg) from the downward vertical of
    the points (N, 3) around `shoulder` (3,), `outward` the unit horizontal direction away from the
    trunk, within MIN_RADIUS..reach m; and how many points were measured."""
    rel = points - shoulder
    u = rel @ outward
    w = -rel[:, 2]
    forward = rel - np.outer(u, outward)
    forward[:, 2] = 0.0
    r = np.hypot(u, w)
    sel = (r >= MIN_RADIUS) & (r <= reach) & (u > -0.05) & (np.linalg.norm(forward, axis=1) < 0.3) & (w > -0.2)
    if sel.sum() < MIN_POINTS:
        return float("nan"), int(sel.sum())
    theta = np.degrees(np.arctan2(u[sel], w[sel]))
    return float(np.percentile(theta, PERCENTILE)), int(sel.sum())


def _geometry(model, shape, pose) -> dict:
    """Per side: the shoulder joint (3,), the outward unit vector and the arm's reach (m) of the
    posed body."""
    joints = model.posed_joints(shape, pose)
    centre = joints[model.bone_index("Spine1")]
    out = {}
    for bone, side in SIDES:
        b = model.bone_index(bone)
        s = joints[b]
        o = s - centre
        o[2] = 0.0
        o /= max(np.linalg.norm(o), 1e-9)
        hand = joints[model.bone_index(bone.replace("Arm", "Hand"))]
        reach = float(np.linalg.norm(hand - s)) + 0.15          # the hand itself beyond its joint
        out[side] = (s, o, reach)
    return out


def arm_table(model, shape, pose) -> dict:
    """The model's statistic per side at each abduction of GRID_DEG: {side: (len(GRID_DEG),)} deg,
    measured on the posed vertices of the arms' and trunk's side, as on data."""
    table = {side: [] for _, side in SIDES}
    for a in GRID_DEG:
        p = np.array(pose, dtype=np.float64)
        abduct_arms(model, p, a, a)
        V = model.pose(shape, p).vertices
        geo = _geometry(model, shape, p)
        for _, side in SIDES:
            s, o, reach = geo[side]
            table[side].append(_side_theta(V, s, o, reach)[0])
    return {k: np.asarray(v) for k, v in table.items()}


def estimate_arms(model, shape, pose, points: np.ndarray, table: dict | None = None) -> dict:
    """Abduction (deg) of each arm in one view, read from its points (N, 3) in the view's
    model-aligned frame, with the body `shape` (R,) in its initial `pose` (3 + D,) there:
    {"left": deg or None, "right": deg or None, "points": {side: n}}. None where too few points
    lie around a shoulder (an arm out of view). table: `arm_table` of this shape (it does not
    depend on the root's pose: views of one fit can share it); None: made here."""
    shape = np.zeros(model.n_components) if shape is None else np.asarray(shape, float)
    table = arm_table(model, shape, pose) if table is None else table
    geo = _geometry(model, shape, pose)
    out = {"points": {}}
    for _, side in SIDES:
        s, o, reach = geo[side]
        theta, n = _side_theta(np.asarray(points, float), s, o, reach)
        out["points"][side] = n
        t = table[side]
        ok = np.isfinite(t)
        if not np.isfinite(theta) or ok.sum() < 2:
            out[side] = None
            continue
        # the table rises with the abduction; np.interp needs it increasing
        tt = np.maximum.accumulate(t[ok])
        out[side] = round(float(np.interp(theta, tt, GRID_DEG[ok])), 1)
    return out


def arms_pose(model, pose, left: float | None, right: float | None) -> np.ndarray:
    """`pose`, whose arms are as in the rest pose (e.g. `turned_pose`), with the arms at `left` /
    `right` degrees from the body (None: left as in the rest pose)."""
    from ..body.poses import rest_arm_abduction

    rest = rest_arm_abduction(model)
    p = np.array(pose, dtype=np.float64)
    abduct_arms(model, p, rest if left is None else left, rest if right is None else right)
    return p
