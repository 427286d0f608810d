"""Motion onto an armature the user already has: the motion (the active Action) of one of our rigs
retargeted onto another armature by a bone map (core/body/bonemap.py: detected from the names,
editable in the panel), and the T-pose rest of an export copy (the Unity preset's option), both
written as one Action in bulk.

Method: world-space rotation transfer with rest-pose correction.
1. Our rig's motion is sampled from its Action's F-curves (keyframe_points read with foreach_get,
   linear between keys: the motion is written LINEAR, one key per frame, by addon/animation.py)
   and posed with Blender's own bone formula, pose_b = pose_parent @ rest_parent^-1 @ rest_b @
   basis_b (numpy over all frames at once; no frame_set, no depsgraph).
2. Rest correction. Their rest need not be ours (a T-pose against our A-pose, other bone rolls,
   other axes). For each mapped bone, A turns their rest bone onto ours in the world: the
   directions from the bone's head to the heads of its nearest mapped descendants, theirs onto
   ours (one direction: the smallest rotation, so no twist is added; two or more: the best
   rotation of the unit directions, Kabsch). A bone without mapped descendants keeps its mapped
   parent's A.
3. Their bone's world rotation at frame f is D @ A @ their rest rotation, D = our bone's world
   rotation at f times its rest rotation's inverse: their bones turn as ours do from where ours
   rest. Where we have bones between two mapped ones that they lack (Mixamo has one neck bone
   for our two), D is corrected at each frame so that the directions to the mapped descendants
   are where ours are (smallest rotation for one, Kabsch for several). The topmost mapped bones
   (the hips) also move: their rest head plus our head's displacement from its rest, times
   their leg length over ours.
4. Their pose channels follow from Blender's bone formula, parents first (unmapped bones at rest):
   a rotation_quaternion per mapped bone (their rotation mode becomes QUATERNION) and a location
   for the topmost ones, one key per frame, written with keyframe_points.add and foreach_set.

The bones of their armature must inherit rotation and scale from their parents (Blender's
default); constraints on them (a generated Rigify rig's DEF bones follow its ORG and control
bones) are left as they are and win over the keys.
"""
from __future__ import annotations

import numpy as np

import bpy

from . import animation, posing
from .ops import ScanToRigOperator, active_rig
from .rig import INFO_KEY, edit_bones_of, idprop_safe, rig_armature
from ..core.body.bonemap import check_bone_map, detect_bone_map
from ..core.errors import InputError

_EULER = {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"}


# --- pure numpy --------------------------------------------------------------------------------

def _axis_rot(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1
    R[..., i, i], R[..., j, j], R[..., i, j], R[..., j, i] = c, c, -s, s
    return R


def euler_matrix(euler: np.ndarray, mode: str) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of Blender Euler angles (..., 3) in `mode` ('XYZ': X is
    applied first, R = Rz @ Ry @ Rx)."""
    R = np.broadcast_to(np.eye(3), np.shape(euler)[:-1] + (3, 3))
    for ch in mode:
        a = "XYZ".index(ch)
        R = _axis_rot(a, euler[..., a]) @ R
    return R


def rigid_inverse(M: np.ndarray) -> np.ndarray:
    """Inverses (..., 4, 4) of rigid transforms (rotation + translation)."""
    out = np.zeros_like(M)
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, M[..., :3, 3])
    out[..., 3, 3] = 1
    return out


def forward_kinematics(rest: np.ndarray, parents, basis: np.ndarray) -> np.ndarray:
    """Armature-space pose matrices (F, B, 4, 4) from rest matrices (B, 4, 4) (Bone.matrix_local),
    parent indices (B,) (-1: none; parents before children) and bases (F, B, 4, 4)
    (PoseBone.matrix_basis): Blender's pose_b = pose_parent @ rest_parent^-1 @ rest_b @ basis_b."""
    pose = np.empty_like(basis)
    for b, p in enumerate(parents):                 # a loop over bones, each step over all frames
        local = rest[b] @ basis[:, b]
        pose[:, b] = local if p < 0 else pose[:, p] @ (rigid_inverse(rest[p]) @ local)
    return pose


def smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) of least angle turning direction a (3,) onto direction b (3,)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:                               # opposite: half a turn about any normal
        n = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        n /= np.linalg.norm(n)
        return 2 * np.outer(n, n) - np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1 + c)


def smallest_rotations(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """smallest_rotation for each row of directions a, b (F, 3): rotations (F, 3, 3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    v, c = np.cross(a, b), np.einsum("fi,fi->f", a, b)
    V = np.zeros(a.shape[:-1] + (3, 3))
    V[..., 0, 1], V[..., 0, 2], V[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    V[..., 1, 0], V[..., 2, 0], V[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    out = np.eye(3) + V + V @ V / np.maximum(1 + c, 1e-12)[..., None, None]
    for f in np.flatnonzero(c < -1 + 1e-9):          # opposite directions: rare, one at a time
        out[f] = smallest_rotation(a[f], b[f])
    return out


def align_many(theirs: np.ndarray, ours: np.ndarray) -> np.ndarray:
    """align_directions for each frame: their (F, K, 3) onto our (F, K, 3) directions -> (F, 3, 3)."""
    if theirs.shape[1] == 1:
        return smallest_rotations(theirs[:, 0], ours[:, 0])
    u = theirs / np.linalg.norm(theirs, axis=-1, keepdims=True)
    w = ours / np.linalg.norm(ours, axis=-1, keepdims=True)
    U, _, Vt = np.linalg.svd(np.einsum("fki,fkj->fij", w, u))
    d = np.sign(np.linalg.det(U @ Vt))
    S = np.tile(np.eye(3), (len(d), 1, 1))
    S[:, 2, 2] = d
    return U @ S @ Vt


def align_directions(theirs: np.ndarray, ours: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) turning their directions (K, 3) onto ours (K, 3): the smallest one for
    K = 1, the least-squares one of the unit directions (Kabsch) otherwise."""
    if len(theirs) == 1:
        return smallest_rotation(theirs[0], ours[0])
    u = theirs / np.linalg.norm(theirs, axis=1, keepdims=True)
    w = ours / np.linalg.norm(ours, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(w.T @ u)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1, 1, d]) @ Vt


def _rotation(M: np.ndarray) -> np.ndarray:
    """The rotation part (3, 3) of a 4x4 matrix with uniform or per-axis scale."""
    R = np.asarray(M, float)[:3, :3]
    return R / np.linalg.norm(R, axis=0, keepdims=True)


def retarget_poses(src_rest, src_parents, src_pose, src_world, dst_rest, dst_parents, dst_world, pairs,
                   scale: float | None = None, legs=()):
    """Their pose-bone bases for our poses (see the module docstring).

    src_rest (Bs, 4, 4), src_pose (F, Bs, 4, 4): our rest and posed bone matrices (armature
    space); dst_rest (Bd, 4, 4): theirs; *_parents (B,) parent indices (parents first);
    *_world (4, 4): the armatures' object matrices (rotation, uniform scale, translation); pairs
    {our index: their index}; scale: their lengths over ours (None: leg_ratio over `legs`, our
    shin and foot indices). Returns (basis (F, Bd, 4, 4), keyed, moved, scale): the bases of all
    their bones (unmapped: identity), their mapped bone indices (sorted), the topmost of those
    (whose location is keyed) and the scale used."""
    Ms, Md = np.asarray(src_world, float), np.asarray(dst_world, float)
    Rs, Rd = _rotation(Ms), _rotation(Md)
    sd = float(np.linalg.norm(Md[:3, 0]))
    heads_s = src_rest[:, :3, 3] @ Ms[:3, :3].T + Ms[:3, 3]              # world rest heads
    heads_d = dst_rest[:, :3, 3] @ Md[:3, :3].T + Md[:3, 3]
    rot_s = Rs @ src_rest[:, :3, :3]                                       # world rest rotations
    rot_d = Rd @ dst_rest[:, :3, :3]
    ours = dict(pairs)
    src_children = [[] for _ in src_parents]
    for b, p in enumerate(src_parents):
        if p >= 0:
            src_children[p].append(b)

    def mapped_below(a):
        out, stack = [], list(src_children[a])
        while stack:
            c = stack.pop()
            if c in ours:
                out.append(c)
            else:
                stack += src_children[c]
        return out

    align, below = {}, {}
    for a in range(len(src_parents)):                # parents first: a leaf inherits its parent's
        if a not in ours:
            continue
        vs, vd, kids = [], [], []
        for c in mapped_below(a):
            u, v = heads_s[c] - heads_s[a], heads_d[ours[c]] - heads_d[ours[a]]
            if np.linalg.norm(u) > 1e-4 and np.linalg.norm(v) > 1e-4 * sd:
                vs.append(u)
                vd.append(v)
                kids.append(c)
        if vs:
            align[a] = align_directions(np.array(vd), np.array(vs))
            below[a] = (kids, np.array(vs))
        else:
            p = src_parents[a]
            while p >= 0 and p not in align:
                p = src_parents[p]
            align[a] = align[p] if p >= 0 else np.eye(3)
    if scale is None:
        scale = leg_ratio(heads_s, heads_d, src_parents, ours, legs)
    F = len(src_pose)
    pose_rot_s = np.einsum("ij,fbjk->fbik", Rs, src_pose[:, :, :3, :3])
    pose_head_s = np.einsum("ij,fbj->fbi", Ms[:3, :3], src_pose[:, :, :3, 3]) + Ms[:3, 3]
    theirs = {d: a for a, d in ours.items()}
    Bd = len(dst_parents)
    basis = np.tile(np.eye(4), (F, Bd, 1, 1))
    pose_d = np.empty((F, Bd, 4, 4))
    moved = []
    for b, p in enumerate(dst_parents):
        P = np.broadcast_to(dst_rest[b], (F, 4, 4)) if p < 0 else pose_d[:, p] @ (rigid_inverse(dst_rest[p]) @ dst_rest[b])
        a = theirs.get(b)
        if a is None:
            pose_d[:, b] = P
            continue
        D = pose_rot_s[:, a] @ rot_s[a].T                                # our world turn from rest
        if a in below:
            # our unmapped bones between a and its mapped descendants turn too (Mixamo has no
            # Neck1): turn D's rest directions onto where those descendants are at each frame
            kids, vs = below[a]
            now = pose_head_s[:, kids] - pose_head_s[:, a, None]
            D = align_many(np.einsum("fij,kj->fki", D, vs), now) @ D
        want = np.empty((F, 4, 4))
        want[:, 3] = [0, 0, 0, 1]
        want[:, :3, :3] = Rd.T @ (D @ (align[a] @ rot_d[b]))             # armature space
        q = p
        while q >= 0 and q not in theirs:
            q = dst_parents[q]
        if q < 0:                                                         # topmost mapped: it moves
            moved.append(b)
            world = heads_d[b] + scale * (pose_head_s[:, a] - heads_s[a])
            want[:, :3, 3] = ((world - Md[:3, 3]) @ Rd) / sd
        else:
            want[:, :3, 3] = P[:, :3, 3]
        basis[:, b] = rigid_inverse(P) @ want
        pose_d[:, b] = want
    return basis, sorted(theirs), moved, scale


def leg_ratio(heads_s, heads_d, src_parents, ours, legs) -> float:
    """Their leg length over ours: the distances from each of our bones in `legs` (shins and feet)
    to its nearest mapped ancestor, summed, theirs over ours (world rest heads); 1 when the legs
    are not mapped."""
    total_s = total_d = 0.0
    for a in range(len(src_parents)):
        p = src_parents[a]
        while p >= 0 and p not in ours:
            p = src_parents[p]
        if a in ours and a in legs and p >= 0:
            total_s += np.linalg.norm(heads_s[a] - heads_s[p])
            total_d += np.linalg.norm(heads_d[ours[a]] - heads_d[ours[p]])
    return total_d / total_s if total_s > 0 and total_d > 0 else 1.0


# --- bpy: reading and writing -----------------------------------------------------------------

def bone_table(arm_obj):
    """(names (B,), parents (B,) indices in the same order, rest (B, 4, 4) Bone.matrix_local) of
    an armature, parents before children."""
    bones = arm_obj.data.bones
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    order, seen = [], set()

    def visit(i):
        if i in seen:
            return
        if parents[i] >= 0:
            visit(parents[i])
        seen.add(i)
        order.append(i)

    for i in range(len(names)):
        visit(i)
    flat = np.empty(16 * len(bones), np.float32)
    bones.foreach_get("matrix_local", flat)
    rest = flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)       # column-major
    new = {old: k for k, old in enumerate(order)}
    return ([names[i] for i in order], [new[parents[i]] if parents[i] >= 0 else -1 for i in order],
            rest[order])


def sample_motion(arm_obj, names):
    """(frames (F,), bases (F, B, 4, 4)) of the armature's active Action for the bones `names`:
    every key frame of its F-curves, each channel linear between its keys; channels without
    curves take the pose bone's current value. InputError when there is no Action."""
    ad = arm_obj.animation_data
    if ad is None or ad.action is None:
        raise InputError(None, f"{arm_obj.name!r} has no motion (no active Action): track a sequence first")
    curves = []
    for fc in animation.action_fcurves(ad.action, arm_obj):
        n = len(fc.keyframe_points)
        if not n or not fc.data_path.startswith("pose.bones["):
            continue
        co = np.empty(2 * n, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        bone = fc.data_path[len('pose.bones["'):fc.data_path.rindex('"]')]
        bone = bone.replace('\\"', '"').replace("\\\\", "\\")        # undo escape_identifier
        curves.append((bone, fc.data_path.rsplit(".", 1)[1], fc.array_index, co.reshape(-1, 2).astype(np.float64)))
    if not curves:
        raise InputError(None, f"the Action of {arm_obj.name!r} has no bone keys")
    frames = np.unique(np.concatenate([c[3][:, 0] for c in curves]))
    index = {n: i for i, n in enumerate(names)}
    B, F = len(names), len(frames)
    pbs = arm_obj.pose.bones
    chan = {}
    for key, width in (("location", 3), ("rotation_quaternion", 4), ("rotation_euler", 3), ("scale", 3)):
        flat = np.empty(width * len(pbs), np.float32)
        pbs.foreach_get(key, flat)
        cur = np.zeros((B, width))
        cur[[index[p.name] for p in pbs]] = flat.reshape(-1, width)
        chan[key] = np.repeat(cur[None], F, axis=0)
    for bone, key, i, co in curves:
        if bone in index and key in chan:
            chan[key][:, index[bone], i] = np.interp(frames, co[:, 0], co[:, 1])
    modes = [""] * B
    for p in pbs:
        modes[index[p.name]] = p.rotation_mode
    R = np.empty((F, B, 3, 3))
    for b, mode in enumerate(modes):
        if mode == "QUATERNION":
            R[:, b] = posing.quaternion_to_matrix(chan["rotation_quaternion"][:, b])
        elif mode in _EULER:
            R[:, b] = euler_matrix(chan["rotation_euler"][:, b], mode)
        else:
            raise InputError(None, f"bone {names[b]!r} of {arm_obj.name!r} uses rotation mode {mode}: "
                                   "quaternion or Euler is needed")
    basis = np.tile(np.eye(4), (F, B, 1, 1))
    basis[..., :3, :3] = R * chan["scale"][..., None, :]
    basis[..., :3, 3] = chan["location"]
    return frames, basis


def write_bases(arm_obj, names, frames, basis, keyed, moved, name: str):
    """One new Action on `arm_obj` (assigned): for each bone index in `keyed`, its
    rotation_quaternion (sign-continuous) from `basis` (F, B, 4, 4) at `frames` (F,), and for
    those in `moved` its location too; the keyed bones turn to QUATERNION mode and every pose
    bone's channels are reset to rest first (unmapped bones stay at rest)."""
    action = bpy.data.actions.new(name)
    try:
        new_fcurve, slot = animation._fcurve_maker(action, arm_obj)
        for b in keyed:
            bone = names[b]
            q = posing.continuous_quaternions(posing.matrix_to_quaternion(basis[:, b, :3, :3]))
            path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"]'
            if b in moved:
                for i in range(3):
                    animation.write_keys(new_fcurve(f"{path}.location", i, bone), frames, basis[:, b, i, 3])
            for i in range(4):
                animation.write_keys(new_fcurve(f"{path}.rotation_quaternion", i, bone), frames, q[:, i])
        action.use_frame_range = True
        action.frame_start, action.frame_end = float(frames[0]), float(frames[-1])
        pbs = arm_obj.pose.bones
        n = len(pbs)
        pbs.foreach_set("location", np.zeros(3 * n, np.float32))
        pbs.foreach_set("scale", np.ones(3 * n, np.float32))
        pbs.foreach_set("rotation_quaternion", np.tile(np.float32([1, 0, 0, 0]), n))
        pbs.foreach_set("rotation_euler", np.zeros(3 * n, np.float32))
        for b in keyed:
            pbs[names[b]].rotation_mode = "QUATERNION"
        animation.assign_action(arm_obj, action, slot)
    except BaseException:
        bpy.data.actions.remove(action)
        raise
    return action


def retarget_onto(src_arm, dst_arm, pairs: dict, name: str | None = None, scale: float | None = None):
    """Retarget the active Action of our rig `src_arm` onto the armature `dst_arm` with `pairs`
    {our bone: their bone}; returns the new Action (assigned to dst_arm), with the map and the
    length ratio in its `scan_to_rig` property. The target's previous Action is removed when it
    was an earlier retarget of ours that nothing else uses."""
    if dst_arm is None or dst_arm.type != "ARMATURE":
        raise InputError(None, "pick an armature to retarget onto")
    if dst_arm == src_arm:
        raise InputError(None, "the target armature is the rig itself")
    s_names, s_parents, s_rest = bone_table(src_arm)
    d_names, d_parents, d_rest = bone_table(dst_arm)
    pairs = check_bone_map(pairs, s_names, d_names)
    frames, basis_s = sample_motion(src_arm, s_names)
    pose_s = forward_kinematics(s_rest, s_parents, basis_s)
    si, di = {n: i for i, n in enumerate(s_names)}, {n: i for i, n in enumerate(d_names)}
    idx = {si[a]: di[b] for a, b in pairs.items()}
    legs = {si[n] for n in ("LeftLeg", "LeftFoot", "RightLeg", "RightFoot") if n in si}
    basis, keyed, moved, ratio = retarget_poses(s_rest, s_parents, pose_s, np.array(src_arm.matrix_world),
                                                d_rest, d_parents, np.array(dst_arm.matrix_world), idx, scale, legs)
    old = dst_arm.animation_data.action if dst_arm.animation_data is not None else None
    action = write_bases(dst_arm, d_names, frames, basis, keyed, moved, name or f"{dst_arm.name} retarget")
    src_action = src_arm.animation_data.action
    action[INFO_KEY] = idprop_safe({"kind": "retarget", "source_rig": src_arm.name, "source_action": src_action.name,
                                    "pairs": pairs, "scale": float(ratio)})
    # an earlier retarget of ours that nothing else uses goes (the user's own actions stay)
    if old is not None and old != action and old.get(INFO_KEY, {}).get("kind") == "retarget" and old.users == 0:
        bpy.data.actions.remove(old)
        action.name = name or f"{dst_arm.name} retarget"
    return action


def constrained(dst_arm, pairs: dict) -> list[str]:
    """The target's mapped bones (names) that carry an active constraint: those follow the
    constraint, not the keys (a generated Rigify rig's DEF bones copy its ORG bones)."""
    bones = dst_arm.pose.bones
    return sorted(b for b in set(pairs.values()) if b in bones and any(not c.mute for c in bones[b].constraints))


def detect_map(src_arm, dst_arm):
    """core.body.bonemap.detect_bone_map of the target's bone names, limited to our rig's bones."""
    m = detect_bone_map([b.name for b in dst_arm.data.bones])
    ours = {b.name for b in src_arm.data.bones}
    return m, {a: b for a, b in m.pairs.items() if a in ours}


# --- the T-pose rest of an export copy ------------------------------------------------------------

# (bone, the bone its direction runs to, the direction in armature space: x left, -z down; None:
# back to its rest direction) of the T-pose, in our cmu_mb names (other rigs through their bone map)
_TPOSE = [("LeftArm", "LeftForeArm", (1, 0, 0)), ("LeftForeArm", "LeftHand", (1, 0, 0)),
          ("LeftHand", "LeftHandFinger1", (1, 0, 0)), ("RightArm", "RightForeArm", (-1, 0, 0)),
          ("RightForeArm", "RightHand", (-1, 0, 0)), ("RightHand", "RightHandFinger1", (-1, 0, 0)),
          ("LeftUpLeg", "LeftLeg", (0, 0, -1)), ("LeftLeg", "LeftFoot", (0, 0, -1)),
          ("LeftFoot", "LeftToeBase", None), ("RightUpLeg", "RightLeg", (0, 0, -1)),
          ("RightLeg", "RightFoot", (0, 0, -1)), ("RightFoot", "RightToeBase", None)]


def tpose_bases(names, parents, rest, pairs=None) -> np.ndarray:
    """Bases (B, 4, 4) that put a rest skeleton (names, parents, rest (B, 4, 4)) in a T-pose:
    arms level and straight along +-x, legs straight down, feet as at rest. pairs {our cmu_mb
    bone: this rig's bone} names the bones (default: our names)."""
    pairs = pairs or {n: n for n in names}
    index = {n: i for i, n in enumerate(names)}
    want = {}
    for bone, child, direction in _TPOSE:
        if bone in pairs and child in pairs and pairs[bone] in index and pairs[child] in index:
            b, c = index[pairs[bone]], index[pairs[child]]
            d = rest[c, :3, 3] - rest[b, :3, 3]
            want[b] = (c, np.asarray(direction, float) if direction is not None else d)
    B = len(names)
    basis = np.tile(np.eye(4), (B, 1, 1))
    pose = np.empty((B, 4, 4))
    for b, p in enumerate(parents):
        P = rest[b] if p < 0 else pose[p] @ rigid_inverse(rest[p]) @ rest[b]
        if b in want:
            c, target = want[b]
            local = rest[b, :3, :3].T @ (rest[c, :3, 3] - rest[b, :3, 3])   # in b's rest frame
            Q = smallest_rotation(P[:3, :3] @ local, target)
            basis[b, :3, :3] = P[:3, :3].T @ Q @ P[:3, :3]
        pose[b] = P @ basis[b]
    return basis


def tpose_rest(arm_obj, body, context=None) -> list:
    """Make the T-pose the rest of `arm_obj` (an export copy) and of its `body` (its mesh replaced
    by the T-posed one) and re-express its active Action against that rest, so the motion is the
    same: each bone's armature-space pose matrix at every frame is kept. Returns the new
    datablocks (the mesh and the Action) for the caller to remove."""
    context = context or bpy.context
    names, parents, rest = bone_table(arm_obj)
    m = detect_bone_map(names)
    pairs = m.pairs if m.score >= 0.5 else None
    basis_t = tpose_bases(names, parents, rest, pairs)
    pose_t = forward_kinematics(rest, parents, basis_t[None])[0]
    ad = arm_obj.animation_data
    motion = sample_motion(arm_obj, names) if ad is not None and ad.action is not None else None
    created = []
    # the body in the T-pose, through its Armature modifier (Blender's own deformation)
    if ad is not None:
        ad.action = None
    pbs = arm_obj.pose.bones
    order = {n: i for i, n in enumerate(names)}
    for pb in pbs:                                   # a loop over bones, not keys
        pb.rotation_mode = "QUATERNION"
        pb.location, pb.scale = (0, 0, 0), (1, 1, 1)
        pb.rotation_quaternion = posing.matrix_to_quaternion(basis_t[order[pb.name], :3, :3])
    context.view_layer.update()
    if body is not None:
        deps = context.evaluated_depsgraph_get()
        ev = body.evaluated_get(deps)
        me = ev.to_mesh()
        co = np.empty(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", co)
        ev.to_mesh_clear()
        new_me = body.data.copy()
        created.append(new_me)
        new_me.vertices.foreach_set("co", co)
        new_me.update()
        body.data = new_me
    import mathutils

    with edit_bones_of(arm_obj, context) as ebs:
        for n in names:                              # a loop over bones
            eb = ebs[n]
            eb.use_connect = False
            eb.matrix = mathutils.Matrix(pose_t[order[n]].tolist())
    pbs.foreach_set("rotation_quaternion", np.tile(np.float32([1, 0, 0, 0]), len(pbs)))
    if motion is not None:
        frames, basis = motion
        pose = forward_kinematics(rest, parents, basis)
        # the same pose matrices against the new rest
        new_basis = np.empty_like(basis)
        for b, p in enumerate(parents):
            P = pose_t[b] if p < 0 else pose[:, p] @ (rigid_inverse(pose_t[p]) @ pose_t[b])
            new_basis[:, b] = rigid_inverse(P) @ pose[:, b]
        roots = [b for b, p in enumerate(parents) if p < 0]
        moved = [b for b in range(len(names)) if b in roots or np.abs(new_basis[:, b, :3, 3]).max() > 1e-6]
        created.append(write_bases(arm_obj, names, frames, new_basis, list(range(len(names))), moved,
                                   f"{arm_obj.name} T-pose rest"))
    context.view_layer.update()
    return created


# --- operators ---------------------------------------------------------------------------------


def _target(context, name: str):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise InputError(None, f"no object named {name!r}")
    else:
        settings = getattr(context.scene, "scan_to_rig", None)
        obj = settings.retarget_target if settings is not None else None
    if obj is None or obj.type != "ARMATURE":
        raise InputError(None, "pick the armature to retarget onto (Target)")
    if rig_armature(obj) is obj:
        raise InputError(None, f"{obj.name!r} is a personalized rig of ours: pick another armature")
    return obj


class SCAN_TO_RIG_OT_detect_bone_map(ScanToRigOperator, bpy.types.Operator):
    """Detect the bone map from the target armature's bone names (Mixamo, Rigify, Unreal, CMU)"""

    bl_idname = "scan_to_rig.detect_bone_map"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    rig: bpy.props.StringProperty(name="Rig", options={"SKIP_SAVE"})
    target: bpy.props.StringProperty(name="Target", options={"SKIP_SAVE"})

    def run(self, context):
        src, dst = active_rig(context, self.rig), _target(context, self.target)
        m, pairs = detect_map(src, dst)
        s = context.scene.scan_to_rig
        s.retarget_pairs.clear()
        for b in src.data.bones:
            item = s.retarget_pairs.add()
            item.name, item.theirs = b.name, pairs.get(b.name, "")
        s.retarget_convention, s.retarget_score = m.convention, m.score
        self.report({"INFO"}, f"{dst.name}: {m.convention} names, {len(pairs)} bones mapped "
                              f"({100 * m.score:.0f} % of the convention's)")
        return {"FINISHED"}


class SCAN_TO_RIG_OT_retarget(ScanToRigOperator, bpy.types.Operator):
    """Retarget the rig's motion onto the target armature with the bone map (detected when empty)"""

    bl_idname = "scan_to_rig.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    rig: bpy.props.StringProperty(name="Rig", options={"SKIP_SAVE"})
    target: bpy.props.StringProperty(name="Target", options={"SKIP_SAVE"})

    def run(self, context):
        src, dst = active_rig(context, self.rig), _target(context, self.target)
        settings = getattr(context.scene, "scan_to_rig", None)
        pairs = {i.name: i.theirs for i in settings.retarget_pairs} if settings is not None else {}
        if not any(pairs.values()):
            m, pairs = detect_map(src, dst)
            if m.score < 0.5:
                raise InputError(None, f"cannot tell {dst.name!r}'s bones ({m.convention} names match "
                                       f"{100 * m.score:.0f} %): fill in the bone map")
        action = retarget_onto(src, dst, pairs)
        self.report({"INFO"}, f"Retargeted {src.name!r} onto {dst.name!r}: {len(action[INFO_KEY]['pairs'])} "
                              f"bones, {action.frame_range[1] - action.frame_range[0] + 1:.0f} frames")
        held = constrained(dst, action[INFO_KEY]["pairs"].to_dict())
        if held:
            self.report({"WARNING"}, f"{len(held)} mapped bones of {dst.name!r} have constraints, which win over "
                                     f"the keys ({', '.join(held[:4])}{', ...' if len(held) > 4 else ''}): map "
                                     "the bones they follow (on a Rigify rig, its FK controls) or mute them")
        return {"FINISHED"}


CLASSES = (SCAN_TO_RIG_OT_detect_bone_map, SCAN_TO_RIG_OT_retarget)
