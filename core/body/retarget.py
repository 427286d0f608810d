"""Retargeting: BVH motion onto the body model's pose vector chi, and our poses back out as BVH.

Name mapping. BVH joints are matched to our bones (MakeHuman's `cmu_mb` rig) by name, case-
insensitively and ignoring a namespace prefix such as "mixamorig:". Two tables are tried and the one
that matches more bones wins (a tie goes to the first):
- `cmu_mb`: the 2010 MotionBuilder-friendly CMU conversion uses our own bone names, except that
  its index finger is LeftHandIndex1/RightHandIndex1 (our LeftHandFinger1/RightHandFinger1).
- `3dsmax`: the 3ds Max-friendly CMU conversion (e.g. bvh11's 131_*.bvh), see `MAX_TO_MODEL`.
  Its joints sit exactly where the MotionBuilder conversion's do (same CMU ASF skeleton, same
  zero-offset joints), so the table is a renaming: LeftHip->LeftUpLeg, LeftKnee->LeftLeg,
  LeftAnkle->LeftFoot, LeftToe->LeftToeBase, lowerback->LowerBack, Chest->Spine, Chest2->Spine1,
  lowerneck->Neck, Neck->Neck1, LeftCollar->LeftShoulder, LeftShoulder->LeftArm,
  LeftElbow->LeftForeArm, LeftWrist->LeftHand, lhand->LeftFingerBase, LFingers->LeftHandFinger1.
  Note that "LeftShoulder" and "Neck" mean different bones in the two conventions, which is why a
  file is read with one whole table rather than a merged one.
A BVH joint's position is the head of the bone of the same name (the joint it turns about) and its
rotation turns that bone and everything below it.

Method: rotation transfer with rest-pose alignment, refined by inverse kinematics.
1. Axes and units. The BVH's up axis is the one from the root towards the head, its left axis the
   one from the right hip to the left hip (CMU: Y up, left +X, so the character faces +Z); the
   fixed rotation `axes` maps them to our model frame (Z up, left +X, facing -Y). Lengths scale
   by our leg length over the BVH's (thigh + shin, rest pose), `scale` metres per BVH unit. The
   BVH floor (y = 0) goes to the lowest point of the person's rest mesh.
2. Rest alignment. The BVH's rest pose (all channels zero: a T-pose for the MotionBuilder
   conversion, arms hanging for the 3ds Max one, legs splayed ~20 deg in both) is not our A-pose.
   For each spine, neck, limb and hand bone, A_b is the smallest rotation that turns our rest bone
   (as the parent's alignment leaves it) to the BVH's rest bone direction: joint to the first
   joint below it with an offset (through zero-length joints: a hand's direction runs to the
   index finger, Spine1's to Neck1) or to its End Site. Other bones inherit their parent's A:
   the root, pelvis offsets, fingers, and the clavicles, because CMU's start at the base of the
   neck and rise ~20 deg while ours start lower and are level: anatomy, not pose.
3. Targets. Our bone b should have the world rotation R*_b = axes G_j axes^T A_b (G_j the BVH
   joint's world rotation). Walking our rest skeleton with these rotations gives target joints
   with our bone lengths and the BVH's bone directions: these are the "rescaled BVH joints" that
   `joint_error_mm` is measured against.
4. Pose. Each bone's local target rotation, relative to what its parent reached, is projected
   onto its DOFs in closed form (ball joints: Euler angles in DOF order, of the two equivalent
   triples the one within the limits; hinges, toes: the bone's direction; clavicles: the bone
   direction exactly; elbows: hinge from the direction, then the twist), clipped to the limits.
   A few Levenberg-Marquardt iterations then fit the constrained skeleton to the targets: every
   matched joint (fingers at weight 0.25: rigid in our rig, not in the BVH), plus two markers
   10 cm along each moving bone's x and y axes (weight 0.5) which fix the twist about the bone,
   and a weak pull towards the closed-form angles; analytic Jacobians
   (d x / d theta_k = omega'_k x (x - q'_k), identity for the translation), each step projected
   onto the joint limits. All frames are solved together (batched numpy), each from its own
   closed-form start: no warm start, so a spike in one frame stays in that frame. The root's yaw
   is unwrapped over the frames so that a turning person's yaw is continuous.

T-pose: the MotionBuilder conversion adds a T-pose as frame 0; `skip_tpose="auto"` drops frame 0
when the file names the index finger *HandIndex1 (that conversion) and frame 0's root rotation
channels are exactly zero (the added pose), so our own files and the 3ds Max conversion keep it.

Limits met on the CMU clips: the model's elbow and knee hinges stop at the MakeHuman rest bend
(elbows ~40 deg, knees ~7 deg), so straight arms and legs are out of reach; those frames carry
most of the remaining joint error (hands and ankles, up to ~7 cm).

`pose_to_bvh_motion` goes the other way for the tracker's `track.bvh`: our skeleton with offsets
in centimetres (by default, `units_per_metre=100`) in the BVH's Y-up, +Z-facing axes, root channels
Xposition Yposition Zposition Zrotation Xrotation Yrotation, every other joint Zrotation Xrotation
Yrotation, with the floor at y = 0. `retarget` reads such a file back exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..io.bvh import Motion, euler_from_matrix
from ..errors import InputError
from .kinematics import forward_kinematics, rodrigues

# 3ds Max-friendly CMU conversion (bvh11 131_*.bvh) -> our cmu_mb bone names.
MAX_TO_MODEL = {
    "Hips": "Hips",
    "LHipJoint": "LHipJoint", "LeftHip": "LeftUpLeg", "LeftKnee": "LeftLeg",
    "LeftAnkle": "LeftFoot", "LeftToe": "LeftToeBase",
    "RHipJoint": "RHipJoint", "RightHip": "RightUpLeg", "RightKnee": "RightLeg",
    "RightAnkle": "RightFoot", "RightToe": "RightToeBase",
    "lowerback": "LowerBack", "Chest": "Spine", "Chest2": "Spine1",
    "lowerneck": "Neck", "Neck": "Neck1", "Head": "Head",
    "LeftCollar": "LeftShoulder", "LeftShoulder": "LeftArm", "LeftElbow": "LeftForeArm",
    "LeftWrist": "LeftHand", "lhand": "LeftFingerBase", "LFingers": "LeftHandFinger1",
    "LThumb": "LThumb",
    "RightCollar": "RightShoulder", "RightShoulder": "RightArm", "RightElbow": "RightForeArm",
    "RightWrist": "RightHand", "rhand": "RightFingerBase", "RFingers": "RightHandFinger1",
    "RThumb": "RThumb",
}
# MotionBuilder-friendly conversion: our names, but for the index finger.
MB_ALIASES = {"LeftHandIndex1": "LeftHandFinger1", "RightHandIndex1": "RightHandFinger1"}
MIN_MATCHED = 10

# Bones whose rest direction is aligned to the BVH's (step 2 of the module docstring).
_ALIGNED = {"LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
            "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot",
            "RightToeBase", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand"}
MARKER_LENGTH = 0.10        # m, the orientation markers along a bone's x and y axes
MARKER_WEIGHT = 0.5
FINGER_WEIGHT = 0.25
PRIOR_WEIGHT = 1e-2         # m per rad: pull towards the closed-form angles
# BVH axes of our own files: Y up, the character's left +X, so it faces +Z (as CMU and MotionBuilder).
BVH_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # model = BVH_AXES @ bvh


@dataclass(frozen=True)
class Retargeted:
    """A BVH motion as our pose vectors.

    poses (F', 3 + D) pose vectors (metres, radians) of the frames `frame_index` (F',) of the file;
    fps the file's frame rate; matched {our bone: BVH joint}; unmatched_bvh / unmatched_model the
    joints / bones left over; joint_error_mm (F',) mean distance between our posed joints and the
    rescaled BVH joints (`target_joints` (F', B, 3) m, model frame) over the matched bones;
    convention "cmu_mb" or "3dsmax"; scale metres per BVH unit; axes (3, 3) with
    model = axes @ bvh; skipped_tpose whether the file's first frame was dropped as a T-pose.
    """

    poses: np.ndarray
    fps: float
    frame_index: np.ndarray
    matched: dict
    unmatched_bvh: tuple
    unmatched_model: tuple
    joint_error_mm: np.ndarray
    target_joints: np.ndarray
    convention: str
    scale: float
    axes: np.ndarray
    skipped_tpose: bool


# --- name matching ------------------------------------------------------------------------

def _key(name: str) -> str:
    return name.rsplit(":", 1)[-1].strip().lower()


def match_bones(bvh_names, model_names) -> tuple[dict, str]:
    """({our bone: BVH joint}, convention) with the table that matches more of our bones."""
    ours = {n.lower(): n for n in model_names}
    tables = {
        "cmu_mb": {**{k.lower(): v for k, v in MB_ALIASES.items()}, **{k: v for k, v in ours.items()}},
        "3dsmax": {k.lower(): v for k, v in MAX_TO_MODEL.items()},
    }
    best, best_name = {}, "cmu_mb"
    for name, table in tables.items():
        match: dict = {}
        for j in bvh_names:
            b = table.get(_key(j))
            if b is not None and b in model_names and b not in match:
                match[b] = j
        if len(match) > len(best):
            best, best_name = match, name
    return best, best_name


def _is_mb_tpose(motion: Motion, convention: str) -> bool:
    """The MotionBuilder conversion's added T-pose: its files name the index finger
    *HandIndex1, and that first frame has the root's rotation channels all zero."""
    if convention != "cmu_mb" or motion.n_frames < 2:
        return False
    if not any(_key(n) in ("lefthandindex1", "righthandindex1") for n in motion.names):
        return False
    c0 = motion.column[0]
    rot = [c0 + i for i, c in enumerate(motion.channels[0]) if c.endswith("rotation")]
    return bool(rot) and bool(np.all(motion.motion[0, rot] == 0.0))


# --- geometry helpers ---------------------------------------------------------------------

def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _min_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) turning unit vector u onto unit vector v."""
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.dot(u, v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        return rodrigues(_unit(perp), np.array(np.pi))
    return rodrigues(axis / s, np.array(np.arctan2(s, c)))


def _signed_angle(v: np.ndarray, d: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle (F,) of the rotation about `axis` (3,) taking v (F, 3) towards d (F, 3), both seen in
    the plane normal to the axis."""
    cross = np.einsum("i,fi->f", axis, np.cross(v, d))
    dot = np.einsum("fi,fi->f", v, d) - (v @ axis) * (d @ axis)
    return np.arctan2(cross, dot)


def _project(Q: np.ndarray, axes) -> np.ndarray:
    """Angles (F, n) about the frame axes `axes` (n indices, applied in order) best reproducing the
    rotations Q (F, 3, 3) given in the bone's rest frame (closed form, not a least-squares fit)."""
    E = np.eye(3)
    axes = [int(a) for a in axes]
    F = Q.shape[0]
    if len(axes) == 3:
        return euler_from_matrix(Q, axes)
    if len(axes) == 1:
        a = axes[0]
        u = E[1] if a != 1 else E[2]           # the bone direction, or for a twist the z axis
        return _signed_angle(np.broadcast_to(u, (F, 3)), Q @ u, E[a])[:, None]
    i, k = axes
    if 1 not in axes:
        # Two swings (e.g. a clavicle's x, z): point the bone axis y exactly where Q points it.
        d = Q[:, :, 1]
        f = float(np.cross(E[k], E[1]) @ E[i])  # +-1
        g = np.arcsin(np.clip(d[:, i] * f, -1.0, 1.0))
        v = np.cos(g)[:, None] * E[1] + np.sin(g)[:, None] * np.cross(E[k], E[1])
        a = _signed_angle(v, d, E[i])
    else:
        # Swing then twist (an elbow's hinge then y): the first angle from where Q sends e_k
        # (which the second rotation keeps), the second from what remains.
        a = _signed_angle(np.broadcast_to(E[k], (F, 3)), Q[:, :, k], E[i])
        Q2 = np.swapaxes(rodrigues(E[i], a), -1, -2) @ Q
        j = 3 - i - k
        g = _signed_angle(np.broadcast_to(E[j], (F, 3)), Q2[:, :, j], E[k])
    return np.stack([a, g], axis=-1)


# --- batched kinematics -------------------------------------------------------------------

class _Skeleton:
    """Our model's skeleton for one shape, with forward kinematics batched over frames."""

    def __init__(self, model, shape):
        self.model = model
        self.heads, self.tails = model.joints(shape)
        self.parents = np.asarray(model.parents)
        self.dofs = model.dofs
        self.B = len(self.parents)
        self.D = len(self.dofs.bone)
        b = np.arange(self.B)
        self.start = np.searchsorted(self.dofs.bone, b, side="left")
        self.end = np.searchsorted(self.dofs.bone, b, side="right")
        self.ancestors = model.ancestors           # (B, B) 1 where k is b or above it

    def fk(self, poses: np.ndarray):
        """R (F, B, 3, 3), t (F, B, 3), spatial axes omega (F, D, 3) and points q (F, D, 3)."""
        F = poses.shape[0]
        axes = self.dofs.axes
        rot = rodrigues(axes[None], poses[:, 3:])                  # (F, D, 3, 3)
        R = np.empty((F, self.B, 3, 3))
        t = np.empty((F, self.B, 3))
        omega = np.empty((F, self.D, 3))
        point = np.empty((F, self.D, 3))
        eye = np.broadcast_to(np.eye(3), (F, 3, 3))
        for b in range(self.B):
            p = self.parents[b]
            Rg, tg = (eye, poses[:, :3]) if p < 0 else (R[:, p], t[:, p])
            q = self.heads[b]
            for k in range(self.start[b], self.end[b]):
                omega[:, k] = Rg @ axes[k]
                point[:, k] = Rg @ q + tg
                tg = np.einsum("fij,fj->fi", Rg, q - rot[:, k] @ q) + tg
                Rg = Rg @ rot[:, k]
            R[:, b], t[:, b] = Rg, tg
        return R, t, omega, point

    def joints(self, poses: np.ndarray) -> np.ndarray:
        """Posed bone heads (F, B, 3)."""
        R, t, _, _ = self.fk(poses)
        return np.einsum("fbij,bj->fbi", R, self.heads) + t


# --- retargeting --------------------------------------------------------------------------

def _bvh_axes(motion: Motion, match: dict, rest: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) from the BVH's axes to ours: up (root to head) -> +Z, left -> +X."""
    j = {b: motion.index(n) for b, n in match.items()}

    def axis_of(v):
        k = int(np.argmax(np.abs(v)))
        out = np.zeros(3)
        out[k] = np.sign(v[k])
        return out

    up = left = None
    for top in ("Head", "Neck1", "Neck", "Spine1", "Spine"):
        if top in j and "Hips" in j:
            v = rest[j[top]] - rest[j["Hips"]]
            if np.linalg.norm(v) > 0:
                up = axis_of(v)
                break
    for l, r in (("LeftUpLeg", "RightUpLeg"), ("LeftArm", "RightArm"), ("LeftShoulder", "RightShoulder"),
                 ("LeftFoot", "RightFoot")):
        if l in j and r in j:
            v = rest[j[l]] - rest[j[r]]
            if up is not None:
                v = v - up * (v @ up)
            if np.linalg.norm(v) > 0:
                left = axis_of(v)
                break
    if up is None or left is None or abs(up @ left) > 0.5:
        up, left = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])   # CMU / MotionBuilder
    forward = np.cross(left, up)
    # model = M @ bvh with M left = +X, M up = +Z, M forward = -Y
    return np.outer([1.0, 0.0, 0.0], left) + np.outer([0.0, 0.0, 1.0], up) + np.outer([0.0, -1.0, 0.0], forward)


def _leg_length(pos: dict) -> float | None:
    out = []
    for side in ("Left", "Right"):
        keys = [side + "UpLeg", side + "Leg", side + "Foot"]
        if all(k in pos for k in keys):
            a, b, c = (pos[k] for k in keys)
            out.append(np.linalg.norm(b - a) + np.linalg.norm(c - b))
    return float(np.mean(out)) if out else None


def _scale(motion: Motion, match: dict, rest: np.ndarray, heads: np.ndarray, names) -> float:
    """Metres per BVH unit: our leg length over the BVH's (or the hip-to-head distance)."""
    theirs = {b: rest[motion.index(n)] for b, n in match.items()}
    ours = {b: heads[names.index(b)] for b in match}
    lt, lo = _leg_length(theirs), _leg_length(ours)
    if lt and lo:
        return lo / lt
    for top in ("Head", "Neck1", "Neck", "Spine1"):
        if top in match and "Hips" in match:
            lt = np.linalg.norm(theirs[top] - theirs["Hips"])
            if lt > 0:
                return float(np.linalg.norm(ours[top] - ours["Hips"]) / lt)
    raise InputError(motion.source, "cannot tell the BVH skeleton's size: it has no legs and no spine "
                                    "matching our bones")


def _alignment(motion: Motion, match: dict, M: np.ndarray, skel: _Skeleton, names) -> np.ndarray:
    """Rest alignment A (B, 3, 3): our rest bone -> the BVH's rest bone, in model axes."""
    A = np.empty((skel.B, 3, 3))
    bvh_of = {names.index(b): motion.index(n) for b, n in match.items()}
    model_of = {j: b for b, j in bvh_of.items()}
    bvh_children = [[] for _ in range(motion.n_joints)]
    for j, p in enumerate(motion.parents):
        if p >= 0:
            bvh_children[p].append(j)
    for b in range(skel.B):
        p = skel.parents[b]
        Ap = A[p] if p >= 0 else np.eye(3)
        A[b] = Ap
        if names[b] not in _ALIGNED or b not in bvh_of:
            continue
        j = bvh_of[b]
        ours = theirs = None
        # the first joint below j (through zero-length joints, e.g. a hand's finger base) that has
        # an offset and is one of our bones below b: the BVH bone's rest direction
        queue = [(c, motion.offsets[c]) for c in bvh_children[j]]
        while queue and ours is None:
            c, off = queue.pop(0)
            cb = model_of.get(c)
            if np.linalg.norm(off) > 1e-9:
                if cb is not None and cb != b and skel.ancestors[cb, b]:
                    ours, theirs = skel.heads[cb] - skel.heads[b], off
            else:
                queue += [(g, off + motion.offsets[g]) for g in bvh_children[c]]
        if ours is None and not bvh_children[j] and motion.end_sites[j] is not None:
            ours, theirs = skel.tails[b] - skel.heads[b], motion.end_sites[j]
        if ours is None or np.linalg.norm(ours) < 1e-9 or np.linalg.norm(theirs) < 1e-9:
            continue
        A[b] = _min_rotation(_unit(Ap @ ours), _unit(M @ theirs)) @ Ap
    return A


def _select_frames(motion: Motion, frames, skip: bool) -> np.ndarray:
    if frames is None:
        return np.arange(1 if skip else 0, motion.n_frames)
    idx = np.arange(motion.n_frames)[frames]
    return np.atleast_1d(idx).astype(np.int64)


def _wrap_into(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Shift angles by whole turns towards [lo, hi] where that helps."""
    a = np.where(a > hi, a - 2 * np.pi * np.ceil((a - hi) / (2 * np.pi)), a)
    a = np.where(a < lo, a + 2 * np.pi * np.ceil((lo - a) / (2 * np.pi)), a)
    return a


def _best_euler(ang: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Of the two Euler triples of one rotation, (a, b, c) and (a + pi, pi - b, c + pi), the one
    that violates the joint limits least (F, 3)."""
    alt = np.stack([ang[:, 0] + np.pi, np.pi - ang[:, 1], ang[:, 2] + np.pi], axis=-1)
    cands = [_wrap_into(ang, lo, hi), _wrap_into(alt, lo, hi)]
    viol = [np.sum(np.maximum(c - hi, 0) + np.maximum(lo - c, 0), axis=1) for c in cands]
    return np.where((viol[1] < viol[0] - 1e-12)[:, None], cands[1], cands[0])


def _closed_form(skel: _Skeleton, Rt: np.ndarray) -> np.ndarray:
    """Angles (F, D) projecting the target world rotations Rt (F, B, 3, 3) onto our DOFs, parents
    first, each bone relative to the rotation its parent actually reached (within limits)."""
    F = Rt.shape[0]
    dofs = skel.dofs
    theta = np.zeros((F, skel.D))
    Rach = np.empty_like(Rt)
    frames = skel.model.frames
    for b in range(skel.B):
        p = skel.parents[b]
        Rp = Rach[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (F, 3, 3))
        k0, k1 = skel.start[b], skel.end[b]
        if k1 == k0:
            Rach[:, b] = Rp
            continue
        Fb = np.eye(3) if p < 0 else frames[b]
        Q = Fb.T @ (np.swapaxes(Rp, -1, -2) @ Rt[:, b]) @ Fb
        ang = _project(Q, dofs.axis[k0:k1])
        if k1 - k0 == 3:
            ang = _best_euler(ang, dofs.lower[k0:k1], dofs.upper[k0:k1])
        if p < 0 and len(ang):
            ang[:, 0] = np.unwrap(ang[:, 0])       # the yaw of a turning person, kept continuous
            # keep inside the root's limits, shifting whole turns
            lo, hi = dofs.lower[k0], dofs.upper[k0]
            ang[:, 0] -= 2 * np.pi * np.ceil(np.maximum(ang[:, 0] - hi, 0) / (2 * np.pi))
            ang[:, 0] += 2 * np.pi * np.ceil(np.maximum(lo - ang[:, 0], 0) / (2 * np.pi))
        ang = np.clip(ang, dofs.lower[k0:k1], dofs.upper[k0:k1])
        theta[:, k0:k1] = ang
        Rb = Rp
        for k in range(k0, k1):
            Rb = Rb @ rodrigues(dofs.axes[k], ang[:, k - k0])
        Rach[:, b] = Rb
    return theta


def _refine(skel: _Skeleton, poses0: np.ndarray, pt_bone: np.ndarray, pt_rest: np.ndarray,
            pt_w: np.ndarray, targets: np.ndarray, iterations: int, chunk: int = 256) -> np.ndarray:
    """Batched Levenberg-Marquardt on the weighted point residuals w (x(chi) - target), plus a
    weak prior towards the start angles, projected onto the joint limits."""
    dofs = skel.dofs
    lo = np.concatenate([np.full(3, -np.inf), dofs.lower])
    hi = np.concatenate([np.full(3, np.inf), dofs.upper])
    mask = skel.ancestors[pt_bone][:, dofs.bone]             # (N, D) DOF k moves point i
    out = poses0.copy()
    N = len(pt_bone)
    n = poses0.shape[1]
    w = pt_w[None, :, None]

    def residual(ch, tg, start):
        R, t, om, q = skel.fk(ch)
        x = np.einsum("fnij,nj->fni", R[:, pt_bone], pt_rest) + t[:, pt_bone]
        r = (w * (x - tg)).reshape(len(ch), -1)
        prior = PRIOR_WEIGHT * (ch[:, 3:] - start[:, 3:])
        return x, om, q, np.sum(r * r, 1) + np.sum(prior * prior, 1), r

    for s in range(0, len(out), chunk):
        ch = out[s:s + chunk].copy()
        start, tg = ch.copy(), targets[s:s + chunk]
        F = len(ch)
        lam = np.full(F, 1e-3)
        x, om, q, cost, r = residual(ch, tg, start)
        J = np.zeros((F, N, 3, n))
        J[:, :, :, :3] = np.eye(3)
        for _ in range(iterations):
            # d x_i / d theta_k = omega_k x (x_i - q_k) for the DOFs above point i's bone
            d = x[:, :, None, :] - q[:, None, :, :]                               # (F, N, D, 3)
            o = om[:, None]
            J[:, :, 0, 3:] = (o[..., 1] * d[..., 2] - o[..., 2] * d[..., 1]) * mask
            J[:, :, 1, 3:] = (o[..., 2] * d[..., 0] - o[..., 0] * d[..., 2]) * mask
            J[:, :, 2, 3:] = (o[..., 0] * d[..., 1] - o[..., 1] * d[..., 0]) * mask
            Jw = (J * w[..., None]).reshape(F, 3 * N, n)
            Jt = np.swapaxes(Jw, 1, 2)
            H = Jt @ Jw
            g = (Jt @ r[..., None])[..., 0]
            H[:, 3:, 3:] += PRIOR_WEIGHT ** 2 * np.eye(n - 3)
            g[:, 3:] += PRIOR_WEIGHT ** 2 * (ch[:, 3:] - start[:, 3:])
            diag = np.einsum("fii->fi", H)
            Hd = H + (lam[:, None] * diag + 1e-9)[:, :, None] * np.eye(n)
            step = np.linalg.solve(Hd, -g[..., None])[..., 0]
            trial = np.clip(ch + step, lo, hi)
            xt, omt, qt, ct, rt = residual(trial, tg, start)
            ok = ct < cost
            gain = float(np.sum(np.where(ok, cost - ct, 0.0)))
            ch[ok], x[ok], om[ok], q[ok], cost[ok], r[ok] = trial[ok], xt[ok], omt[ok], qt[ok], ct[ok], rt[ok]
            lam = np.where(ok, np.maximum(lam * 0.3, 1e-7), np.minimum(lam * 10.0, 1e7))
            if gain <= 1e-9 * float(np.sum(cost)) and np.all(ok):
                break
        out[s:s + chunk] = ch
    return out


def retarget(motion: Motion, model, shape=None, frames=None, skip_tpose="auto",
             iterations: int = 8) -> Retargeted:
    """Our pose vectors for the frames of a BVH motion (see the module docstring for the method).

    shape: the person's shape coefficients (default the mean body). frames: which of the file's
    frames (index, slice or array; 0 is the first motion line); when given, skip_tpose is not
    applied. skip_tpose: True, False or "auto" (drop frame 0 of a MotionBuilder-conversion file
    whose first frame is its added T-pose). iterations: Levenberg-Marquardt steps (0: closed form
    only). Raises InputError (naming the file) when fewer than 10 of our bones match.
    """
    names = list(model.bone_names)
    match, convention = match_bones(motion.names, names)
    if len(match) < MIN_MATCHED or names[0] not in match:
        raise InputError(motion.source, f"unknown skeleton: only {len(match)} of the body model's "
                                        f"{len(names)} bones match joint names of the BVH file"
                                        + ("" if names[0] in match else f" and its root {names[0]!r} is not among them")
                                        + f" (joints: {', '.join(motion.names[:12])}"
                                        + ("..." if motion.n_joints > 12 else "") + ")")
    if skip_tpose == "auto":
        skip = _is_mb_tpose(motion, convention)
    else:
        skip = bool(skip_tpose) and motion.n_frames > 1
    idx = _select_frames(motion, frames, skip)
    skipped = frames is None and skip
    skel = _Skeleton(model, shape)
    rest = motion.rest_positions()
    M = _bvh_axes(motion, match, rest)
    s = _scale(motion, match, rest, skel.heads, names)
    A = _alignment(motion, match, M, skel, names)
    floor = float(model.rest_vertices(shape)[:, 2].min())

    G, P = motion.world(idx)                                   # (F, J, 3, 3), (F, J, 3)
    F = len(idx)
    bvh_of = {names.index(b): motion.index(n) for b, n in match.items()}
    Rt = np.empty((F, skel.B, 3, 3))
    T = np.empty((F, skel.B, 3))
    for b in range(skel.B):
        p = skel.parents[b]
        if b in bvh_of:
            Rt[:, b] = M @ G[:, bvh_of[b]] @ M.T @ A[b]
        else:
            Rt[:, b] = Rt[:, p]
        if p < 0:
            T[:, b] = s * P[:, bvh_of[b]] @ M.T + np.array([0.0, 0.0, floor])
        else:
            T[:, b] = T[:, p] + Rt[:, p] @ (skel.heads[b] - skel.heads[p])

    poses = np.zeros((F, 3 + skel.D))
    poses[:, :3] = T[:, 0] - skel.heads[0]
    poses[:, 3:] = _closed_form(skel, Rt)

    matched_idx = np.array(sorted(bvh_of), dtype=np.int64)
    if iterations > 0 and F:
        moving = skel.end > skel.start
        has_dof_below = skel.ancestors.T @ moving.astype(float) > 0      # bone or a descendant moves
        pt_bone, pt_rest, pt_w, tg = [], [], [], []
        for b in matched_idx:
            pt_bone.append(b)
            pt_rest.append(skel.heads[b])
            pt_w.append(1.0 if has_dof_below[b] or skel.parents[b] < 0 else FINGER_WEIGHT)
            tg.append(T[:, b])
            if moving[b]:
                frame = np.eye(3) if skel.parents[b] < 0 else model.frames[b]
                for a in (0, 1):
                    pt_bone.append(b)
                    pt_rest.append(skel.heads[b] + MARKER_LENGTH * frame[:, a])
                    pt_w.append(MARKER_WEIGHT)
                    tg.append(T[:, b] + MARKER_LENGTH * (Rt[:, b] @ frame[:, a]))
        poses = _refine(skel, poses, np.array(pt_bone), np.array(pt_rest), np.array(pt_w),
                        np.stack(tg, axis=1), iterations)

    posed = skel.joints(poses)
    err = np.linalg.norm(posed[:, matched_idx] - T[:, matched_idx], axis=-1).mean(axis=1) * 1000.0
    matched = {b: match[b] for b in names if b in match}
    return Retargeted(
        poses=poses, fps=motion.fps, frame_index=idx, matched=matched,
        unmatched_bvh=tuple(n for n in motion.names if n not in set(match.values())),
        unmatched_model=tuple(b for b in names if b not in match),
        joint_error_mm=err, target_joints=T, convention=convention, scale=float(s), axes=M,
        skipped_tpose=bool(skipped))


# --- our poses as BVH ---------------------------------------------------------------------

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


def pose_to_bvh_motion(model, shape, poses, fps: float, units_per_metre: float = 100.0) -> Motion:
    """Our skeleton and poses (F, 3 + D) as a BVH `Motion` (write it with `bvh.write_motion`).

    Joints are `model.bone_names` at the person's rest heads; offsets and root positions are in
    centimetres by default (`units_per_metre`), in BVH axes Y up with the character facing +Z and
    its left +X, the floor (lowest point of the rest mesh) at y = 0. Root channels
    Xposition Yposition Zposition Zrotation Xrotation Yrotation, others Zrotation Xrotation
    Yrotation, degrees; leaves get an End Site at their bone's tail. A standard BVH player then
    puts joint j at M^T (posed_joints[j] - floor) * units_per_metre, M = `BVH_AXES`.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    if poses.shape[1] != model.dofs.size:
        raise ValueError(f"poses have shape {poses.shape}, expected (F, {model.dofs.size})")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError("fps must be positive")
    skel = _Skeleton(model, shape)
    M = BVH_AXES
    u = float(units_per_metre)
    floor = np.array([0.0, 0.0, float(model.rest_vertices(shape)[:, 2].min())])
    R, t, _, _ = skel.fk(poses)
    B = skel.B
    F = len(poses)
    offsets = np.zeros((B, 3))
    for b in range(1, B):
        offsets[b] = M.T @ (skel.heads[b] - skel.heads[skel.parents[b]]) * u
    has_child = np.zeros(B, bool)
    has_child[skel.parents[skel.parents >= 0]] = True
    end_sites = tuple(None if has_child[b] else M.T @ (skel.tails[b] - skel.heads[b]) * u for b in range(B))
    cols = []
    for b in range(B):
        p = skel.parents[b]
        local = R[:, b] if p < 0 else np.swapaxes(R[:, p], -1, -2) @ R[:, b]
        # unwrapped per channel over the frames (a whole turn in one angle is the same rotation),
        # so that players and importers that interpolate Euler curves see no 360-degree jumps
        ang = np.degrees(np.unwrap(euler_from_matrix(M.T @ local @ M, "ZXY"), axis=0))
        if p < 0:
            head = np.einsum("fij,j->fi", R[:, b], skel.heads[b]) + t[:, b]
            cols.append((head - floor) @ M * u)          # rows: M^T (head - floor)
        cols.append(ang)
    channels = tuple(ROOT_CHANNELS if skel.parents[b] < 0 else JOINT_CHANNELS for b in range(B))
    return Motion(names=tuple(model.bone_names), parents=skel.parents.astype(np.int64), offsets=offsets,
                  channels=channels, end_sites=end_sites, frame_time=1.0 / float(fps),
                  motion=np.concatenate(cols, axis=1).reshape(F, -1), source=None)


# --- the tracked motion onto another output rig (core/body/rigs.py) ----------------------------

JOINT_MATCH = 0.01     # m: a rig bone starting this close to a model bone's head starts at its joint
SEGMENT_MATCH = 0.03   # m: a rig bone whose midpoint is this close to a model bone lies along it
MIN_ARM = 0.01         # m: points nearer a bone's head than this give it no direction
TWIST_WEIGHT = 0.1     # weight of the model bone's own axes beside each direction (weight 1)
ALIGN_MATCH = 0.06     # m: head and tail this close to model bones are carried by them (Mixamo's
                       # spine runs 2-4 cm in front of the model's)


@dataclass(frozen=True)
class RigMotion:
    """A motion of the body model (pose vectors on cmu_mb) carried onto an output rig.

    source (B,) the cmu_mb bone each rig bone turns with; location (F, B, 3) and quaternion
    (F, B, 4) (w, x, y, z) Blender's pose channels of every bone (local, in the bone's rest frame:
    zero location except on the roots); heads (F, B, 3) posed bone heads, metres, model frame;
    rotations (F, B, 3, 3) each bone's world rotation (rest -> posed), so that bone j moves a rest
    point x to rotations[:, j] @ (x - rest_heads[j]) + heads[:, j] (what its skin follows);
    rest_heads (B, 3) and frames (B, 3, 3) the rig's rest heads and rest frames.
    """

    source: np.ndarray
    location: np.ndarray
    quaternion: np.ndarray
    heads: np.ndarray
    rotations: np.ndarray
    rest_heads: np.ndarray
    frames: np.ndarray


def _segment_distance(x: np.ndarray, heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """Distances (N, B) of points x (N, 3) to the segments head -> tail (B, 3) each."""
    d = tails - heads
    t = np.einsum("nbk,bk->nb", x[:, None] - heads[None], d) / np.maximum(np.einsum("bk,bk->b", d, d), 1e-12)
    closest = heads[None] + np.clip(t, 0.0, 1.0)[..., None] * d[None]
    return np.linalg.norm(x[:, None] - closest, axis=2)


def _ancestors(parents, j: int) -> list[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = int(parents[j])
    return out


def rig_correspondence(model, rig, shape=None) -> np.ndarray:
    """(B_rig,) index of the cmu_mb bone each bone of `rig` turns with, -1 = follows its parent.

    Both rigs are placed by the same joint helpers on the same mesh, so:
    1. a rig bone that starts at a model bone's joint (heads within JOINT_MATCH) is that bone; of
       several model bones starting there (Hips, LHipJoint and RHipJoint share the pelvis) the one
       pointing most the same way;
    2. any other bone (the extra spine, arm and neck segments) turns with the model bone whose
       segment is nearest its midpoint, when that is within SEGMENT_MATCH;
    3. the rest (face, breasts, Rigify's helpers) with the model bone that skins the same
       vertices most, the largest entry of rig.weights^T @ model.weights; bones without weights
       follow their parent;
    4. the rig's pelvis, the lowest common ancestor of the first bones of both legs and the chest
       (the model's LeftUpLeg, RightUpLeg, Spine1), turns with the model's root.
    The model's own rig (cmu_mb) maps bone to bone.
    """
    if tuple(rig.bone_names) == tuple(model.bone_names):
        return np.arange(rig.n_bones)            # the model's own rig (cmu_mb)
    heads, tails = rig.joints(model, shape)
    m_heads, m_tails = model.joints(shape)
    overlap = (sp.csr_matrix(rig.weights).T @ sp.csr_matrix(model.weights)).toarray()
    src = overlap.argmax(axis=1).astype(np.int64)
    src[overlap.max(axis=1) <= 0] = -1
    seg = _segment_distance(0.5 * (heads + tails), m_heads, m_tails)       # (B_rig, B_model)
    near_seg = seg.min(axis=1) < SEGMENT_MATCH
    src[near_seg] = seg.argmin(axis=1)[near_seg]
    d = _unit(tails - heads)
    md = _unit(m_tails - m_heads)
    near = np.linalg.norm(heads[:, None] - m_heads[None], axis=2) < JOINT_MATCH   # (B_rig, B_model)
    for j in np.flatnonzero(near.any(axis=1)):
        cand = np.flatnonzero(near[j])
        src[j] = cand[np.argmax(md[cand] @ d[j])]
    firsts = []
    for name in ("LeftUpLeg", "RightUpLeg", "Spine1"):
        hit = np.flatnonzero(src == model.bone_index(name))
        if len(hit):
            firsts.append(_ancestors(rig.parents, int(hit[0])))
    if len(firsts) == 3:
        common = [j for j in firsts[0] if all(j in f for f in firsts[1:])]
        if common:
            src[common[0]] = int(np.flatnonzero(np.asarray(model.parents) < 0)[0])
    return src


def _fit_rotations(head, targets, R_src, carried, carry_head) -> np.ndarray:
    """World rotations (F, 3, 3) of a bone that best point it at `targets` [(model bone, rest
    point)] as the model carries them (Wahba's problem, SVD per frame): unit directions from the
    carried head to each carried point, weight 1, plus the model bone's rotated axes R_src e_k at
    TWIST_WEIGHT, which fix the turn about a single direction."""
    h = carried(carry_head, head)                                                   # (F, 3)
    H = np.zeros(R_src.shape)
    for b, x in targets:
        a = _unit(x - head)
        v = _unit(carried(b, x) - h)
        H += v[:, :, None] * a[None, None, :]
    H += TWIST_WEIGHT * R_src
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= d[:, None]
    return U @ Vt


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (F, B, 4) (w, x, y, z) of rotations (F, B, 3, 3), the first frame's with
    w >= 0 and each next frame's sign nearest the previous one (keys interpolate the short way)."""
    from scipy.spatial.transform import Rotation

    F, B = R.shape[:2]
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()[:, [3, 0, 1, 2]].reshape(F, B, 4)
    q[0] *= np.where(q[0, :, :1] < 0, -1.0, 1.0)
    flip = np.sign(np.einsum("fbk,fbk->fb", q[1:], q[:-1]))
    flip[flip == 0] = 1.0
    q[1:] *= np.cumprod(flip, axis=0)[..., None]
    return q


def motion_to_rig(model, shape, poses, rig, follow_joints: bool = False) -> RigMotion:
    """Carry pose vectors `poses` (F, 3 + D) of the model's body of `shape` (R,) onto `rig`.

    World-rotation retargeting by bone correspondence (`rig_correspondence`): each rig bone takes
    the posed world rotation (rest -> posed) of its model bone, D_j = R_s(j), re-aimed
    (`_fit_rotations`) at its tail and children's heads as the model carries them when those lie
    on other model bones than its head (e.g. Mixamo's spine, whose joints are not the model's);
    a bone without a model bone keeps its parent's (a root without one stays put). A root's head,
    and the head of a bone right below a root that stays put (Unreal's pelvis under Root), moves
    as its model bone carries it,
    P_j = R_s h_j + t_s; every other head is where its parent puts it (only rotations are keyed
    there, as engines expect). Blender's pose channels follow from
    posed_j = posed_parent @ rest_parent^-1 @ rest_j @ L_j: L_j's rotation is F_j^T D_p^T D_j F_j
    (F the rest frame, D_p the parent's world rotation), its location F_j^T D_p^T (P_j - P0_j), with
    P0_j where the parent alone puts the head. With follow_joints every head near the model's
    skeleton is also keyed where the model carries it (location keys on every such bone: exact
    joint paths, but engines' humanoid retargeting ignores or dislikes them, so it is off by
    default).
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    F, B = len(poses), rig.n_bones
    heads, tails = rig.joints(model, shape)
    frames = rig.frames(heads, tails)
    src = rig_correspondence(model, rig, shape)
    m_heads, m_tails = model.joints(shape)
    kin = [forward_kinematics(model.parents, m_heads, model.dofs, p) for p in poses]
    mR = np.stack([k.R for k in kin])                     # (F, Bm, 3, 3)
    mt = np.stack([k.t for k in kin])                     # (F, Bm, 3)
    D = np.empty((F, B, 3, 3))
    P = np.empty((F, B, 3))
    loc = np.zeros((F, B, 3))
    Q = np.empty((F, B, 3, 3))
    static = np.zeros(B, bool)   # bones that never move: weightless roots and their like children
    # the model bone that carries each head and tail: the one whose segment is nearest
    dist = _segment_distance(np.concatenate([heads, tails]), m_heads, m_tails)
    carry = dist.argmin(axis=1)
    close = dist.min(axis=1) < ALIGN_MATCH
    carry_h = carry[:B]
    # the points each bone should point at: its tail and its children's heads, when the model
    # carries them and the bone's head by different bones (else the model bone's rotation is exact)
    targets: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(B)]
    for j in range(B):
        c = int(rig.parents[j])
        if close[j] and c >= 0 and close[c] and np.linalg.norm(heads[j] - heads[c]) > MIN_ARM:
            targets[c].append((int(carry[j]), heads[j]))
        if close[j] and close[B + j] and np.linalg.norm(tails[j] - heads[j]) > MIN_ARM:
            targets[j].append((int(carry[B + j]), tails[j]))
    own = tuple(rig.bone_names) == tuple(model.bone_names)       # cmu_mb: the model's bones exactly
    targets = [t if close[j] and not own and any(b != carry_h[j] for b, _ in t) else []
               for j, t in enumerate(targets)]

    def carried(b: int, x: np.ndarray) -> np.ndarray:
        return np.einsum("fik,k->fi", mR[:, b], x) + mt[:, b]

    for j in range(B):          # parents first; every step is vectorised over the frames
        p = int(rig.parents[j])
        s = int(src[j])
        static[j] = s < 0 and (p < 0 or static[p])
        if s >= 0:
            D[:, j] = mR[:, s]
            if len(targets[j]):
                D[:, j] = _fit_rotations(heads[j], targets[j], mR[:, s], carried, carry_h[j])
        elif p >= 0:
            D[:, j] = D[:, p]
        else:
            D[:, j] = np.eye(3)
        Fj = frames[j]
        if p < 0:
            Dp, P0 = np.broadcast_to(np.eye(3), (F, 3, 3)), np.broadcast_to(heads[j], (F, 3))
        else:
            Dp = D[:, p]
            P0 = P[:, p] + np.einsum("fik,k->fi", Dp, heads[j] - heads[p])
        if s >= 0 and (p < 0 or static[p]):
            # a root, or a top bone under a root that stays on the floor (Unreal's pelvis under
            # Root): its head goes where its model bone carries it
            P[:, j] = np.einsum("fik,k->fi", mR[:, s], heads[j]) + mt[:, s]
            loc[:, j] = np.einsum("fki,fk->fi", Dp @ Fj, P[:, j] - P0)
        elif follow_joints and s >= 0 and close[j]:
            P[:, j] = carried(int(carry_h[j]), heads[j])
            loc[:, j] = np.einsum("fki,fk->fi", Dp @ Fj, P[:, j] - P0)
        else:
            P[:, j] = P0
        Q[:, j] = Fj.T @ np.swapaxes(Dp, 1, 2) @ D[:, j] @ Fj
    return RigMotion(source=src, location=loc, quaternion=_quat(Q), heads=P, rotations=D,
                     rest_heads=heads, frames=frames)
