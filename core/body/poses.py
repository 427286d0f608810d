"""Named poses and pose helpers of the body model: the pose vector's root heading, bone rotations
by name, arm abduction, joint limits, the project's named poses and the soles. Pose vectors are
(model.dofs.size,) float64: root translation (m) then joint angles (rad)."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    from .model import BodyModel

POSE_NAMES = ("rest", "scan", "relaxed", "walk")


X, Y, Z = np.eye(3)


def bone_dofs(model, bone: str) -> np.ndarray:
    """Indices into the pose vector of the DOFs of `bone`."""
    return 3 + np.flatnonzero(model.dofs.bone == model.bone_index(bone))


def local_rotation(model, pose: np.ndarray, bone: str) -> np.ndarray:
    """The bone's own rotation (3, 3), model-frame rest axes: the product of its DOF rotations."""
    from .kinematics import rodrigues

    R = np.eye(3)
    for k in bone_dofs(model, bone):
        R = R @ rodrigues(model.dofs.axes[k - 3], np.asarray(pose[k]))
    return R


def set_local_rotation(model, pose: np.ndarray, bone: str, R: np.ndarray) -> None:
    """Write the angles of a 3-DOF bone so that its own rotation is R (Euler decomposition in the
    order of its DOFs, whose axes form an orthonormal basis)."""
    from scipy.spatial.transform import Rotation

    ks = bone_dofs(model, bone)
    G = model.dofs.axes[ks - 3].T                    # columns: the DOF axes in application order
    if len(ks) != 3 or not np.allclose(G.T @ G, np.eye(3), atol=1e-6):
        raise ValueError(f"{bone} is not a ball joint with orthonormal axes")
    flip = np.linalg.det(G) < 0
    if flip:
        G = G * np.array([1.0, 1.0, -1.0])
    angles = Rotation.from_matrix(G.T @ R @ G).as_euler("XYZ")   # intrinsic: R = R1 R2 R3
    if flip:
        angles[2] = -angles[2]
    pose[ks] = angles


def turn(model, pose: np.ndarray, bone: str, axis: np.ndarray, degrees: float) -> None:
    """Turn a ball joint further by `degrees` about a model-frame axis (as carried by its parent)."""
    from .kinematics import rodrigues

    R = rodrigues(np.asarray(axis, dtype=np.float64), np.asarray(math.radians(degrees)))
    set_local_rotation(model, pose, bone, R @ local_rotation(model, pose, bone))


def bend(model, pose: np.ndarray, bone: str, degrees: float) -> None:
    """Flex a hinge (knee, elbow) further by `degrees` in its natural direction."""
    ks = bone_dofs(model, bone)
    # the hinge is the DOF whose limits are one-sided; the elbow's second DOF is its twist (y)
    k = next(k for k in ks if model.dofs.axis[k - 3] != 1)           # not the twist (y)
    sign = 1.0 if model.dofs.upper[k - 3] > -model.dofs.lower[k - 3] else -1.0   # the long side flexes
    pose[k] += sign * math.radians(degrees)


def rest_arm_abduction(model) -> float:
    """Angle (degrees) between the mean body's upper arm and the downward vertical, in the frontal
    plane: how far MakeHuman's rest pose already holds the arms away from the body (~42 deg)."""
    heads, tails = model.joints()
    b = model.bone_index("LeftArm")
    d = tails[b] - heads[b]
    return math.degrees(math.atan2(abs(d[0]), -d[2]))


def abduct_arms(model, pose: np.ndarray, left: float, right: float) -> None:
    """Hold the upper arms `left`/`right` degrees away from the body (frontal plane)."""
    rest = rest_arm_abduction(model)
    turn(model, pose, "LeftArm", Y, rest - left)      # +Y brings the left (+X) arm down
    turn(model, pose, "RightArm", Y, -(rest - right))


def clip_to_limits(model, pose: np.ndarray) -> np.ndarray:
    """The pose with every angle inside its joint limits."""
    out = np.array(pose, dtype=np.float64)
    out[3:] = np.clip(out[3:], model.dofs.lower, model.dofs.upper)
    return out


def named_pose(model, name: str, rng=None) -> np.ndarray:
    """A named pose vector (model.dofs.size,) within the joint limits.

    rest     all zeros: MakeHuman's rest pose (an A pose, arms ~42 deg from the body, elbows bent
             ~40 deg forward).
    scan     the personalization pose: standing straight, arms 35 deg away from the body, the
             elbows at their rest bend (the elbow hinge cannot straighten beyond MakeHuman's rest
             bend: its lower limit is the rest pose), head level.
    relaxed  arms hanging lower (14 / 11 deg), elbows a little more bent, small natural
             asymmetries: head turned and tilted, weight on the left leg, right knee soft.
    walk     mid-stride: left leg forward, right leg back with the knee bent and the heel up,
             arms swinging opposite to the legs, pelvis and shoulders counter-rotated.
    With `rng` (a Generator or seed), the pose is varied a little (`perturb`, scale 0.03 rad).
    """
    if name not in POSE_NAMES:
        raise InputError(None, f"unknown pose {name!r} (choose from {', '.join(POSE_NAMES)})")
    pose = model.zero_pose()
    if name == "scan":
        abduct_arms(model, pose, 35.0, 35.0)
    elif name == "relaxed":
        abduct_arms(model, pose, 14.0, 11.0)
        bend(model, pose, "LeftForeArm", 8.0)
        bend(model, pose, "RightForeArm", 16.0)
        turn(model, pose, "Head", Z, 6.0)
        turn(model, pose, "Head", Y, -3.0)
        turn(model, pose, "Hips", Y, 2.0)           # pelvis drops on the relaxed right side
        turn(model, pose, "LowerBack", Y, -2.5)     # the trunk stays upright
        bend(model, pose, "RightLeg", 6.0)
        turn(model, pose, "RightUpLeg", X, -3.0)
        turn(model, pose, "Spine1", Z, 3.0)
    elif name == "walk":
        abduct_arms(model, pose, 12.0, 12.0)
        turn(model, pose, "LeftUpLeg", X, -22.0)    # -X: the thigh swings forward (-Y)
        bend(model, pose, "LeftLeg", 5.0)
        turn(model, pose, "RightUpLeg", X, 14.0)
        bend(model, pose, "RightLeg", 22.0)
        turn(model, pose, "RightFoot", X, 12.0)     # toes down, heel up
        turn(model, pose, "RightArm", X, -20.0)     # right arm forward with the left leg
        turn(model, pose, "LeftArm", X, 16.0)
        bend(model, pose, "LeftForeArm", 12.0)
        bend(model, pose, "RightForeArm", 18.0)
        turn(model, pose, "Hips", Z, -5.0)          # left hip forward
        turn(model, pose, "Spine1", Z, 8.0)         # right shoulder forward
    pose = clip_to_limits(model, pose)
    if rng is not None:
        pose = perturb(pose, model, np.random.default_rng(rng), 0.03)
    return pose


def perturb(pose: np.ndarray, model, rng, scale: float = 0.03) -> np.ndarray:
    """The pose of a person who is not perfectly still: every angle moved by N(0, scale) radians
    (a third of that at the root, half along the spine and head), the root by N(0, scale / 2)
    metres horizontally; then clipped to the joint limits."""
    rng = np.random.default_rng(rng)
    out = np.array(pose, dtype=np.float64)
    names = [model.bone_names[b] for b in model.dofs.bone]
    weight = np.array([1 / 3 if n == "Hips" else
                       0.5 if n in ("LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head") else 1.0
                       for n in names])
    out[3:] += rng.normal(0.0, 1.0, len(weight)) * weight * scale
    out[:2] += rng.normal(0.0, 1.0, 2) * scale / 2
    return clip_to_limits(model, out)


def turn_around(pose: np.ndarray, model) -> np.ndarray:
    """The same pose with the whole body turned by pi about the vertical (model Z) axis through
    the root joint: the back view. Works for any root DOF layout (Euler re-decomposition)."""
    out = np.array(pose, dtype=np.float64)
    turn(model, out, model.bone_names[int(np.flatnonzero(model.parents < 0)[0])], Z, 180.0)
    return out


def yaw_index(model: BodyModel) -> int:
    """Index in the pose vector of the root DOF that turns the body about the vertical (+Z)."""
    root = int(np.flatnonzero(model.parents < 0)[0])
    ks = np.flatnonzero(model.dofs.bone == root)
    return 3 + int(ks[np.argmax(model.dofs.axes[ks, 2])])


def turned_pose(model: BodyModel, angle: float) -> np.ndarray:
    """The rest pose turned by `angle` radians about the vertical."""
    pose = model.zero_pose()
    pose[yaw_index(model)] = angle
    return pose


def sole_vertices(model: BodyModel, height: float = 0.01) -> np.ndarray:
    """Vertices of the soles: within `height` m of the lowest point of the mean rest body."""
    z = model.mean[:, 2]
    return np.flatnonzero(z < z.min() + height)


def root_yaw(model: BodyModel, pose: np.ndarray) -> float:
    """Heading (rad) of the pelvis about +Z: the model faces -Y at 0."""
    kin = model.kinematics(None, pose)
    R = kin.R[model.bone_index("Hips")]
    fwd = -R[:, 1]                                  # the model's facing direction (-Y at rest)
    return float(np.arctan2(fwd[0], -fwd[1]))       # fwd = Rz(yaw) (0, -1, 0)
