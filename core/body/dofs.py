"""Which joints move, about which axes, and how far: the pose vector's layout and joint limits.

60 pose parameters: the root translation (3) and 57 angles. The root (Hips) turns about the model
axes in the order z (yaw: turning around is one angle), x, y. Other ball joints turn about all
three axes of their bone's rest frame (x, then y along the bone = twist, then z); hinges (knees, elbows) turn
about the one frame axis closest to the anatomical flexion axis, chosen from the mean body's
geometry, and their limits let them flex only the natural way (and straighten a little past
MakeHuman's bent rest pose). Clavicles have no twist, toes
one hinge. The pelvis offset bones (LHipJoint, RHipJoint), fingers and thumbs are rigid: a
consumer depth camera does not resolve them.
"""
from __future__ import annotations

import numpy as np

from .kinematics import DofSet

# bone -> (axes, limit in degrees applied symmetrically to every axis, or per-axis dict)
BALL = "xyz"
JOINTS: dict[str, tuple[str, dict[str, float]]] = {
    "Hips": ("zxy", {"x": 360.0, "y": 360.0, "z": 360.0}),     # the root: model axes, yaw first
    "LowerBack": (BALL, {"x": 50.0, "y": 35.0, "z": 40.0}),
    "Spine": (BALL, {"x": 40.0, "y": 35.0, "z": 35.0}),
    "Spine1": (BALL, {"x": 40.0, "y": 35.0, "z": 35.0}),
    "Neck": (BALL, {"x": 60.0, "y": 60.0, "z": 50.0}),
    "Neck1": (BALL, {"x": 45.0, "y": 50.0, "z": 40.0}),
    "Head": (BALL, {"x": 65.0, "y": 60.0, "z": 50.0}),
    "LeftShoulder": ("xz", {"x": 30.0, "z": 30.0}),
    "RightShoulder": ("xz", {"x": 30.0, "z": 30.0}),
    "LeftArm": (BALL, {"x": 170.0, "y": 100.0, "z": 170.0}),
    "RightArm": (BALL, {"x": 170.0, "y": 100.0, "z": 170.0}),
    # MakeHuman's rest pose bends the elbows ~40 deg and the knees ~7 deg: "extend" is how far
    # they may straighten past the rest pose.
    "LeftForeArm": ("hinge+y", {"hinge": 155.0, "extend": 45.0, "y": 90.0}),
    "RightForeArm": ("hinge+y", {"hinge": 155.0, "extend": 45.0, "y": 90.0}),
    "LeftHand": (BALL, {"x": 80.0, "y": 40.0, "z": 80.0}),
    "RightHand": (BALL, {"x": 80.0, "y": 40.0, "z": 80.0}),
    "LeftUpLeg": (BALL, {"x": 130.0, "y": 70.0, "z": 80.0}),
    "RightUpLeg": (BALL, {"x": 130.0, "y": 70.0, "z": 80.0}),
    "LeftLeg": ("hinge", {"hinge": 160.0, "extend": 10.0}),
    "RightLeg": ("hinge", {"hinge": 160.0, "extend": 10.0}),
    "LeftFoot": (BALL, {"x": 70.0, "y": 40.0, "z": 45.0}),
    "RightFoot": (BALL, {"x": 70.0, "y": 40.0, "z": 45.0}),
    "LeftToeBase": ("x", {"x": 60.0}),
    "RightToeBase": ("x", {"x": 60.0}),
}

# Which way the bone's own tail moves when its hinge flexes. A knee is straight at rest, so it is
# told by direction: the shin swings backwards (+Y, the person faces -Y). An elbow is already bent
# in MakeHuman's rest pose, so flexion is folding: the hand moves towards the shoulder.
FLEX_MOTION = {"Leg": "backwards", "ForeArm": "fold"}


def _hinge(frame: np.ndarray, head: np.ndarray, tail: np.ndarray, motion: np.ndarray) -> tuple[int, float]:
    """(axis index, sign) of the frame axis whose positive rotation moves the tail along `motion`."""
    bone = tail - head
    want = np.cross(bone, motion)          # rotating about want moves the tail along motion
    want /= np.linalg.norm(want)
    cand = [0, 2]                           # never the twist axis y
    axis = max(cand, key=lambda a: abs(frame[:, a] @ want))
    return axis, float(np.sign(frame[:, axis] @ want))


def build_dofs(bone_names, parents: np.ndarray, frames: np.ndarray, heads: np.ndarray,
               tails: np.ndarray) -> DofSet:
    """The DOF table for a rig with these bones (parents (B,)) and mean-body rest frames
    (B, 3, 3), heads (B, 3) and tails (B, 3)."""
    bone, axis, axes_out, lower, upper = [], [], [], [], []
    for b, name in enumerate(bone_names):
        if name not in JOINTS:
            continue
        axes, limits = JOINTS[name]
        if axes.startswith("hinge"):
            kind = next(k for k in FLEX_MOTION if name.endswith(k))
            if FLEX_MOTION[kind] == "fold":
                motion = heads[parents[b]] - heads[b]
            else:
                motion = np.array([0.0, 1.0, 0.0])
            a, sign = _hinge(frames[b], heads[b], tails[b], motion)
            lim, ext = np.radians(limits["hinge"]), np.radians(limits["extend"])
            entries = [(a, (-ext, lim) if sign > 0 else (-lim, ext))]
            if axes.endswith("+y"):
                lim_y = np.radians(limits["y"])
                entries.append((1, (-lim_y, lim_y)))
            entries.sort()
        else:
            entries = [("xyz".index(c), (-np.radians(limits[c]), np.radians(limits[c]))) for c in axes]
        for a, (lo, hi) in entries:
            bone.append(b)
            axis.append(a)
            # the root turns about the model's own axes; every other joint about its bone's axes
            axes_out.append(np.eye(3)[a] if parents[b] < 0 else frames[b][:, a])
            lower.append(lo)
            upper.append(hi)
    return DofSet(bone=np.array(bone), axis=np.array(axis), axes=np.array(axes_out),
                  lower=np.array(lower), upper=np.array(upper))
