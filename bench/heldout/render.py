"""Held-out depth sequences rendered by Blender (the `bpy` module), independent of the tracker's
model: the full MakeHuman skin mesh (13380 vertices, shaped by MakeHuman's own macro targets),
MakeHuman's `cmu_mb` armature and skin weights as a Blender armature and vertex groups, a CMU clip
imported once with Blender's BVH importer and retargeted with Blender's bone math, Blender's
armature deformation, depth by ray casts against the evaluated mesh (`mathutils.bvhtree`), true
joints from the pose bones, sensor noise from `bench.heldout.noise`.

Only the raw asset readers of the core are used (`core.body.makehuman.BodySampler` for the base
mesh and the targets, `core.body.rig.load_rig` for the rig file), and `core.io` to write files;
never the body model, its skinning, retargeting or rasterizer.

Per clip, `render_clip` writes into out_dir/<clip>:

- `<sensor>/` for each sensor model: frame_00000.png ... (16-bit, mm), intrinsics.json,
  timestamps.txt and truth.json (format scan_to_rig.sequence_truth, read by
  `core.io.sequence.read_truth`): joints per frame are the posed heads of the 31 `cmu_mb` bones in
  camera coordinates (OpenCV), `camera_from_model` is camera_from_world (the world is the model's
  frame: Z up, metres). The frames' `pose` lists are empty: the motion is not in the model's DOFs.
- `pair/`: front.png, back.png (Kinect v1 640x480, Kinect v1 noise) and intrinsics.json of the
  same body standing in the personalization pose (arms 35 deg from the body), and pair.json.
- `clean.npz`: the noise-free depth (F, H, W) uint16 mm and labels (F, H, W) uint8
  (`scene.LABEL_*`) of the sequence, for tests.
- `render.json` (written last: a folder with it is complete): body, scene, clip and timings.
- with `parts=True` (`--parts`) only, `parts.npz`: the true body part (F, H, W) int8 of each
  pixel (`core.track.parts.PART_NAMES` order, -1 off the person) and `part_names`: the part of
  the ray cast's face, from MakeHuman's `cmu_mb` weights (`core.track.parts.face_parts`, a table
  of bone-to-part names; not the model).

Retargeting (`retarget_rotations`): each of our bones takes its BVH bone's rotation from that
bone's rest, applied to our bone's rest turned onto the BVH bone's rest direction (after one yaw
that lines up the two skeletons' left-right hip axes), so every bone points where the captured
bone points; the pelvis's hip-joint bones (LHipJoint, RHipJoint) stay rigid in the pelvis (as in a
body). The root follows the BVH root, scaled by the ratio of the leg lengths, with the clip's own
heading and path; the clip is lifted once so that its first frame's lowest skin vertex is on the
floor. Frames: the BVH at 120 fps is taken every `step` frames (4: 30 fps; a clip at another rate
keeps that output rate, `bvh_step`), the MotionBuilder
conversion's added T-pose frame skipped, at most `max_frames`.

The wide scene set (`scene_set="wide"`, `--scenes wide`; bench/heldout/README.md): the motion
turned by `scenes.Extras`' heading and turn (`turn_motion`), a static second person merged into
the background (`add_other`), ToF multipath (`scenes.corner_distance`). render.json and
truth.json's `heldout` record its draws under `wide`.

Run as a script (from the repository root)::

    .venv/bin/python bench/heldout/render.py --clip 23_15 --out /tmp/heldout [--seed 0]
        [--frames 150] [--size 320x240] [--sensors kinect1 tof] [--scenes default|wide]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
import zlib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.heldout import noise as sensor_noise  # noqa: E402
from bench.heldout import scene as scenes  # noqa: E402

CMU = REPO.parent / "shared" / "data" / "cmu"
CMU_EXTRA = Path(__file__).resolve().parent / "cmu_extra"     # extra training clips (30 fps copies)
CMU_UNIT = 0.056444          # m per CMU skeleton unit ((1 / 0.45) inch)
BVH_FPS = 120.0
RIGID = ("LHipJoint", "RHipJoint")
PAIR_ARM_DEG = 35.0          # arms from the body in the personalization pose
PAIR_DISTANCE = 2.8          # m
PAIR_CAMERA_HEIGHT = 1.0     # m
HEIGHTS = (1.45, 2.00)       # m, top of head to sole
RENDER_VERSION = 4
WIDE_STREAM = 7              # the wide scene set's draws: their own stream of the clip's seed

# 3ds Max-friendly conversion (bvh11 131_*) -> cmu_mb bone names; the MotionBuilder conversion
# uses cmu_mb's names but for the index finger.
MAX_NAMES = {
    "Hips": "Hips", "LHipJoint": "LHipJoint", "LeftHip": "LeftUpLeg", "LeftKnee": "LeftLeg",
    "LeftAnkle": "LeftFoot", "LeftToe": "LeftToeBase", "RHipJoint": "RHipJoint", "RightHip": "RightUpLeg",
    "RightKnee": "RightLeg", "RightAnkle": "RightFoot", "RightToe": "RightToeBase", "lowerback": "LowerBack",
    "Chest": "Spine", "Chest2": "Spine1", "lowerneck": "Neck", "Neck": "Neck1", "Head": "Head",
    "LeftCollar": "LeftShoulder", "LeftShoulder": "LeftArm", "LeftElbow": "LeftForeArm", "LeftWrist": "LeftHand",
    "lhand": "LeftFingerBase", "LFingers": "LeftHandFinger1", "LThumb": "LThumb",
    "RightCollar": "RightShoulder", "RightShoulder": "RightArm", "RightElbow": "RightForeArm",
    "RightWrist": "RightHand", "rhand": "RightFingerBase", "RFingers": "RightHandFinger1", "RThumb": "RThumb",
}
MB_ALIASES = {"LeftHandIndex1": "LeftHandFinger1", "RightHandIndex1": "RightHandFinger1"}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# the body: MakeHuman's mesh shaped by its targets


def body_height(verts: np.ndarray, n_body: int) -> float:
    """Top of head to sole (m) of (19158, 3) vertices, over the skin vertices."""
    z = verts[:n_body, 2]
    return float(z.max() - z.min())


def make_body(sampler, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """(params, vertices (19158, 3) m, info): a MakeHuman body of either sex (half each, gender
    near its end), the other macros and local modifiers from the sampler's adult prior, and its
    height macro set by bisection to a height drawn uniformly from HEIGHTS."""
    p = sampler.sample_parameters(1, rng)[0]
    col = {n: k for k, n in enumerate(sampler.param_names)}
    male = bool(rng.random() < 0.5)
    g = float(rng.beta(1.5, 12.0))
    p[col["gender"]] = 1.0 - g if male else g
    target = float(rng.uniform(*HEIGHTS))
    nb = sampler.mesh.body_count
    lo, hi = 0.0, 1.0
    for _ in range(20):
        p[col["height"]] = 0.5 * (lo + hi)
        h = body_height(sampler.vertices64(p), nb)
        lo, hi = (p[col["height"]], hi) if h < target else (lo, p[col["height"]])
    verts = sampler.vertices64(p)
    info = {"sex": "male" if male else "female", "target_height_m": target,
            "height_m": body_height(verts, nb),
            "params": {n: float(v) for n, v in zip(sampler.param_names, p)}}
    return p, verts, info


# --------------------------------------------------------------------------------------------
# Blender scene


def _bpy():
    import bpy

    return bpy


def reset_blender() -> None:
    bpy = _bpy()
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _point(pd, verts: np.ndarray, groups: dict) -> np.ndarray:
    if pd.cube is not None:
        return verts[groups[pd.cube]].mean(axis=0)
    return verts[list(pd.vertices)].mean(axis=0)


def build_person(sampler, verts: np.ndarray, name: str = "person"):
    """(armature object, mesh object) in the current Blender scene: the skin of `verts` with the
    `cmu_mb` bones placed on its joint cubes and MakeHuman's weights as vertex groups."""
    bpy = _bpy()
    from core.body.rig import WEIGHTS_FILE, load_rig

    rig = load_rig(sampler.root)
    mesh = sampler.mesh
    nb = mesh.body_count
    arm_data = bpy.data.armatures.new(name + "_rig")
    arm = bpy.data.objects.new(name + "_rig", arm_data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    ebs = {}
    for b, bname in enumerate(rig.bone_names):
        eb = arm_data.edit_bones.new(bname)
        eb.head = tuple(_point(rig.heads[b], verts, mesh.groups))
        eb.tail = tuple(_point(rig.tails[b], verts, mesh.groups))
        eb.roll = float(rig.roll[b])
        eb.use_connect = False
        if rig.parents[b] >= 0:
            eb.parent = ebs[rig.bone_names[rig.parents[b]]]
        ebs[bname] = eb
    bpy.ops.object.mode_set(mode="OBJECT")

    faces = []
    for q in mesh.quads.tolist():
        f = [q[0], q[1], q[2]] if q[2] == q[3] else q
        faces.append(f)
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts[:nb].tolist(), [], faces)
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    table = json.loads((Path(sampler.root) / WEIGHTS_FILE).read_text())["weights"]
    for bname in rig.bone_names:
        vg = obj.vertex_groups.new(name=bname)
        for v, w in table.get(bname, []):
            if int(v) < nb and w > 0:
                vg.add([int(v)], float(w), "REPLACE")
    mod = obj.modifiers.new("armature", "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups = True
    for pb in arm.pose.bones:
        pb.rotation_mode = "QUATERNION"
    bpy.context.view_layer.update()
    return arm, obj


def import_bvh(path: Path):
    """(armature object, convention 'mb' or 'max'): the clip imported once by Blender's BVH
    importer, in metres (CMU_UNIT), Y up in the file -> Z up."""
    bpy = _bpy()
    before = set(bpy.data.objects)
    with contextlib.redirect_stdout(sys.stderr):        # the importer's log is not a result
        bpy.ops.import_anim.bvh(filepath=str(path), global_scale=CMU_UNIT, frame_start=1, use_fps_scale=False,
                                update_scene_fps=False, update_scene_duration=False, rotate_mode="NATIVE",
                                axis_forward="-Z", axis_up="Y")
    src = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
    names = {b.name for b in src.data.bones}
    return src, ("mb" if "LeftUpLeg" in names else "max")


def _m3(m) -> np.ndarray:
    a = np.array([[m[i][j] for j in range(3)] for i in range(3)], dtype=np.float64)
    return a / np.linalg.norm(a, axis=0, keepdims=True)


def _m4(m) -> np.ndarray:
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64)


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction a to direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-9:                                  # opposite: half a turn about any normal
        n = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        n /= np.linalg.norm(n)
        return 2 * np.outer(n, n) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def source_frames(src, convention: str, n_lines: int, step: int, max_frames: int) -> list[int]:
    """Blender frame numbers (1-based) of the BVH motion lines used."""
    first = 1 if convention == "mb" else 0           # the MotionBuilder conversion's T-pose line
    lines = list(range(first, n_lines, step))[:max_frames]
    return [k + 1 for k in lines]


def read_source(src, frames: list[int]) -> tuple[dict, dict, np.ndarray]:
    """(rest {bone: (R (3, 3), head (3,))}, posed {bone: R (F, 3, 3)}, root heads (F, 3)) of the
    imported BVH armature, world frame, at the Blender frames given."""
    bpy = _bpy()
    mw = _m4(src.matrix_world)
    rest = {b.name: (_m3(mw[:3, :3] @ _m3(b.matrix_local)), (mw @ _m4(b.matrix_local))[:3, 3],
                     b.parent.name if b.parent else None) for b in src.data.bones}
    posed = {b.name: np.empty((len(frames), 3, 3)) for b in src.data.bones}
    root = src.pose.bones[src.data.bones[0].name]
    heads = np.empty((len(frames), 3))
    scene = bpy.context.scene
    for i, f in enumerate(frames):
        scene.frame_set(f)
        for pb in src.pose.bones:
            posed[pb.name][i] = _m3(mw[:3, :3] @ _m3(pb.matrix))
        heads[i] = (mw @ np.append(np.array(root.head), 1.0))[:3]
    return rest, posed, heads


def target_rest(arm) -> dict:
    """{bone: (R (3, 3), head (3,), parent name or None)} of our armature (world = armature)."""
    return {b.name: (_m3(b.matrix_local), np.array(b.head_local), b.parent.name if b.parent else None)
            for b in arm.data.bones}


# Where a bone points, for aligning rests: towards this child's head (else its only child's),
# passing through children whose heads coincide with it (the BVH's zero-length bones).
MAIN_CHILD = {"Hips": "LowerBack", "Spine1": "Neck", "LeftHand": "LeftFingerBase", "RightHand": "RightFingerBase"}


def rest_direction(name: str, rest: dict) -> np.ndarray:
    """Unit direction (3,) of bone `name` in a rest {bone: (R, head, parent)} (names ours): to the
    first head down the main-child chain that is at least 1 cm away, or the bone's own y axis (to
    its tail) at a leaf."""
    children: dict[str, list[str]] = {}
    for n, (_R, _h, parent) in rest.items():
        children.setdefault(parent, []).append(n)
    head = rest[name][1]
    cur = name
    while True:
        kids = children.get(cur, [])
        if not kids:
            return rest[name][0][:, 1]
        cur = MAIN_CHILD.get(cur) if MAIN_CHILD.get(cur) in kids else kids[0]
        d = rest[cur][1] - head
        if np.linalg.norm(d) >= 0.01:
            return d / np.linalg.norm(d)


def retarget_rotations(tgt: dict, src_rest: dict, src_posed: dict, convention: str) -> tuple[dict, float]:
    """({our bone: world rotations (F, 3, 3)}, leg-length scale): see the module docstring."""
    names = MAX_NAMES if convention == "max" else {n: MB_ALIASES.get(n, n) for n in src_rest}
    to_src = {t: s for s, t in names.items() if s in src_rest}
    # the source's rest in our names
    src_ours = {t: (src_rest[s][0], src_rest[s][1], names.get(src_rest[s][2])) for t, s in to_src.items()}

    def hip_axis(rest, name_of):
        return rest[name_of("LeftUpLeg")][1] - rest[name_of("RightUpLeg")][1]

    a_t = hip_axis({k: (v[0], v[1]) for k, v in tgt.items()}, lambda n: n)
    a_s = hip_axis(src_rest, lambda n: to_src[n])
    yaw = math.atan2(a_s[1], a_s[0]) - math.atan2(a_t[1], a_t[0])
    Ryaw = _rz(yaw)

    def leg(rest, name_of):
        p = [rest[name_of(n)][1] for n in ("LeftUpLeg", "LeftLeg", "LeftFoot")]
        return float(np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[1]))

    scale = leg({k: (v[0], v[1]) for k, v in tgt.items()}, lambda n: n) / leg(src_rest, lambda n: to_src[n])
    F = len(next(iter(src_posed.values())))
    world: dict[str, np.ndarray] = {}
    for name, (A, _h, parent) in tgt.items():          # bones are listed parents first
        s = to_src.get(name)
        if s is None or name in RIGID:
            if parent is None:
                world[name] = np.broadcast_to(A, (F, 3, 3)).copy()
            else:
                Ap = tgt[parent][0]
                world[name] = world[parent] @ (Ap.T @ A)
            continue
        Rs0 = src_rest[s][0]
        turned = Ryaw @ A
        align = _min_rotation(Ryaw @ rest_direction(name, tgt), rest_direction(name, src_ours))
        Q = Rs0.T @ align @ turned
        world[name] = src_posed[s] @ Q
    return world, scale


def set_pose(arm, tgt: dict, world: dict, i: int, root_head: np.ndarray) -> None:
    """Pose bone bases of frame i from world rotations (armature = world) and the root head."""
    import mathutils

    for name, (A, h, parent) in tgt.items():
        W = world[name][i]
        if parent is None:
            B = A.T @ W
        else:
            Ap = tgt[parent][0]
            B = A.T @ Ap @ world[parent][i].T @ W
        pb = arm.pose.bones[name]
        pb.rotation_quaternion = mathutils.Matrix(B.tolist()).to_quaternion()
        if parent is None:
            pb.location = tuple(A.T @ (root_head - h))


def evaluated_vertices(obj) -> np.ndarray:
    """(N, 3) world vertices of the deformed mesh (object at the origin: local = world)."""
    bpy = _bpy()
    dg = bpy.context.evaluated_depsgraph_get()
    me = obj.evaluated_get(dg).data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def pose_heads(arm, names) -> np.ndarray:
    """(B, 3) world heads of the pose bones `names` (armature at the origin)."""
    return np.array([tuple(arm.pose.bones[n].head) for n in names], dtype=np.float64)


def ray_depth(obj, verts: np.ndarray, T: np.ndarray, camera, bg_depth: np.ndarray,
              bg_label: np.ndarray, face_part: np.ndarray | None = None):
    """(depth (H, W) m, labels (H, W)): the background with the person's ray casts over it. Rays
    are cast only inside the person's projected bounding box (+2 px); one `BVHTree` from the
    evaluated mesh per frame. With `face_part` (Q,) (a part per mesh polygon), also the parts
    (H, W) int8 of the pixels the person is seen at (-1 elsewhere), as a third item."""
    bpy = _bpy()
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree

    depth, label = bg_depth.copy(), bg_label.copy()
    part = np.full(bg_depth.shape, -1, dtype=np.int8)
    done = (lambda: (depth, label)) if face_part is None else (lambda: (depth, label, part))
    uvz = scenes.project(T, camera, verts)
    front = uvz[:, 2] > 0.05
    if not front.any():
        return done()
    u0 = max(int(np.floor(uvz[front, 0].min())) - 2, 0)
    u1 = min(int(np.ceil(uvz[front, 0].max())) + 2, camera.width - 1)
    v0 = max(int(np.floor(uvz[front, 1].min())) - 2, 0)
    v1 = min(int(np.ceil(uvz[front, 1].max())) + 2, camera.height - 1)
    if u0 > u1 or v0 > v1:
        return done()
    dg = bpy.context.evaluated_depsgraph_get()
    tree = BVHTree.FromObject(obj, dg)
    R = T[:3, :3]
    C = -R.T @ T[:3, 3]
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    uu, vv = uu.ravel(), vv.ravel()
    dirs = np.column_stack([(uu - camera.cx) / camera.fx, (vv - camera.cy) / camera.fy, np.ones(len(uu))]) @ R
    origin = Vector(C.tolist())
    cast = tree.ray_cast
    hits = []
    for k, d in enumerate(dirs.tolist()):
        loc, _normal, face, _dist = cast(origin, Vector(d))
        if loc is not None:
            hits.append((k, loc[0], loc[1], loc[2], face))
    if hits:
        h = np.array(hits)
        k = h[:, 0].astype(np.int64)
        z = (h[:, 1:4] - C) @ R[2]
        r, c = vv[k], uu[k]
        nearer = (bg_depth[r, c] <= 0) | (z < bg_depth[r, c])
        depth[r[nearer], c[nearer]] = z[nearer]
        label[r[nearer], c[nearer]] = scenes.LABEL_BODY
        if face_part is not None:
            part[r[nearer], c[nearer]] = face_part[h[nearer, 4].astype(np.int64)]
    return done()


# --------------------------------------------------------------------------------------------
# files


def _write_sequence(folder: Path, depths: list, camera, T: np.ndarray, joints: np.ndarray, bone_names,
                    fps: float, meta: dict) -> None:
    from core.io.depth import write_depth_png
    from core.io.files import write_text_atomic
    from core.io.sequence import TRUTH_FORMAT, TRUTH_VERSION

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "truth.json").unlink(missing_ok=True)
    F = len(depths)
    names = [f"frame_{i:05d}.png" for i in range(F)]
    for p in folder.glob("frame_*.png"):
        if p.name not in names:
            p.unlink()
    for name, d in zip(names, depths):
        write_depth_png(folder / name, d, camera.depth_scale)
    write_text_atomic(folder / "intrinsics.json", camera.to_json() + "\n")
    write_text_atomic(folder / "timestamps.txt", "".join(f"{i / fps:.9f}\n" for i in range(F)))
    n_cam = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    truth = {
        "format": TRUTH_FORMAT, "version": TRUTH_VERSION,
        "units": "metres, seconds; joints in the camera frame (OpenCV: x right, y down, z forward)",
        "fps": fps, "n_frames": F, "camera": json.loads(camera.to_json()),
        "camera_from_model": T.tolist(),
        "floor_plane_camera": [*map(float, n_cam), float(-(T[:3, 3] @ n_cam))],
        "bone_names": list(bone_names),
        "joints_note": "posed bone heads of Blender's pose bones (the cmu_mb rig on the MakeHuman mesh)",
        "pose_note": "empty: the motion is Blender's retargeted BVH, not in the model's DOFs",
        **meta,
        "frames": [{"file": n, "time": i / fps, "pose": [],
                    "joints": {b: [round(float(c), 6) for c in j] for b, j in zip(bone_names, joints[i])}}
                   for i, n in enumerate(names)],
    }
    write_text_atomic(folder / "truth.json", json.dumps(truth, indent=1) + "\n")


def _pair_pose(tgt: dict, back: bool) -> tuple[dict, np.ndarray]:
    """World rotations (1 frame) of the personalization pose: rest, the upper arms PAIR_ARM_DEG
    from the body in the frontal plane, the whole body turned half a turn for the back view."""
    world = {}
    a = math.radians(PAIR_ARM_DEG)
    turn = _rz(math.pi) if back else np.eye(3)
    for name, (A, _h, parent) in tgt.items():
        if parent is None:
            W = turn @ A
        else:
            W = world[parent][0] @ (tgt[parent][0].T @ A)
            if name in ("LeftArm", "RightArm"):
                side = 1.0 if name == "LeftArm" else -1.0
                want = turn @ np.array([side * math.sin(a), 0.0, -math.cos(a)])
                W = _min_rotation(W[:, 1], want) @ W
        world[name] = W[None]
    return world, tgt[next(iter(tgt))][1]


def render_pair(arm, obj, tgt: dict, folder: Path, rng: np.random.Generator) -> dict:
    """front.png and back.png of the body in the personalization pose, Kinect v1 640x480 with
    Kinect v1 noise, a level camera PAIR_DISTANCE m in front, floor and a wall 1.5 m behind."""
    from core.io.camera import Camera
    from core.io.depth import write_depth_png
    from core.io.files import write_text_atomic

    camera = Camera.preset("kinect1")
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    T = scenes.look(np.array([0.0, -PAIR_DISTANCE, PAIR_CAMERA_HEIGHT]), np.array([0.0, 1.0]), 0.0)
    s = scenes.Scene(distance=PAIR_DISTANCE, height=PAIR_CAMERA_HEIGHT, pitch=0.0, yaw=0.0, centre=(0.0, 0.0),
                     wall=PAIR_DISTANCE + 1.5, box=None, draws=1)
    bg_d, bg_l = scenes.background(s, T, camera)
    for view in ("front", "back"):
        world, head = _pair_pose(tgt, view == "back")
        # stand on the floor, a few cm off the centre (people do not stand on a mark)
        head = head.copy()
        head[:2] = rng.uniform(-0.05, 0.05, 2)
        set_pose(arm, tgt, world, 0, head)
        _bpy().context.view_layer.update()
        v = evaluated_vertices(obj)
        head[2] -= v[:, 2].min()
        set_pose(arm, tgt, world, 0, head)
        _bpy().context.view_layer.update()
        v = evaluated_vertices(obj)
        depth, _ = ray_depth(obj, v, T, camera, bg_d, bg_l)
        write_depth_png(folder / f"{view}.png", sensor_noise.kinect1(depth, camera.fx, rng), camera.depth_scale)
        out[view] = {"root_head_world": head.tolist()}
    write_text_atomic(folder / "intrinsics.json", camera.to_json() + "\n")
    doc = {"format": "scan_to_rig.heldout_pair", "version": 1, "camera_from_world": T.tolist(),
           "noise": "kinect1 (bench.heldout.noise)", "arms_deg": PAIR_ARM_DEG, "views": out}
    write_text_atomic(folder / "pair.json", json.dumps(doc, indent=1) + "\n")
    return doc


def clip_seed(clip: str, seed: int) -> list[int]:
    """The seed sequence of a clip's render: the clip name's CRC and the run's seed."""
    return [int(seed), zlib.crc32(clip.encode())]


def mesh_face_parts(sampler, verts: np.ndarray) -> np.ndarray:
    """True body part (Q,) of each skin polygon of `build_person`'s mesh (MakeHuman's quads):
    the dominant `cmu_mb` bone of each vertex in MakeHuman's weights, named by
    `core.track.parts.BONE_PART`, the trunk split at x = 0 of `verts`."""
    from core.body.rig import WEIGHTS_FILE, load_rig
    from core.track.parts import face_parts, vertex_parts

    rig = load_rig(sampler.root)
    nb = sampler.mesh.body_count
    table = json.loads((Path(sampler.root) / WEIGHTS_FILE).read_text())["weights"]
    w = np.zeros((nb, len(rig.bone_names)))
    for b, bname in enumerate(rig.bone_names):
        for v, wt in table.get(bname, []):
            if int(v) < nb:
                w[int(v), b] = float(wt)
    return face_parts(sampler.mesh.quads, vertex_parts(w, rig.bone_names, verts[:nb, 0]))


def render_clip(clip: str, out_dir, seed: int = 0, size=(320, 240), sensors=sensor_noise.SENSORS,
                max_frames: int = 150, step: int = 4, cmu=CMU, sampler=None, pair: bool = True,
                parts: bool = False, scene_set: str = "default", extras: scenes.Extras | None = None) -> dict:
    """Render one CMU clip (see the module docstring) into out_dir/<clip>; returns render.json's
    content. A folder whose render.json records the same settings is reused as it is. `parts`
    adds parts.npz (true body parts per pixel); it changes nothing else. `scene_set` "wide" adds
    the heading, turn, second person and multipath of `scenes.sample_extras` (drawn from a stream
    of their own: the default set's draws are unchanged); `extras` gives them instead of drawing
    them (tests)."""
    from core.body.makehuman import BodySampler
    from core.io.camera import Camera

    out = Path(out_dir) / clip
    settings = {"version": RENDER_VERSION, "clip": clip, "seed": int(seed), "size": list(size),
                "sensors": list(sensors), "max_frames": int(max_frames), "step": int(step), "pair": bool(pair)}
    if parts:                                # only then: the default settings (and caches) stay as they were
        settings["parts"] = True
    if scene_set not in scenes.SCENE_SETS:
        raise ValueError(f"unknown scene set {scene_set!r} (choose from {', '.join(scenes.SCENE_SETS)})")
    if scene_set != "default" or extras is not None:
        settings["scenes"] = scene_set
        if extras is not None:
            settings["extras"] = extras.to_json()
    done = out / "render.json"
    if done.is_file():
        doc = json.loads(done.read_text())
        if doc.get("settings") == settings:
            return doc
        done.unlink()
    t0 = time.perf_counter()
    rng = np.random.default_rng(clip_seed(clip, seed))
    sampler = sampler or BodySampler()
    _params, verts, body = make_body(sampler, rng)
    reset_blender()
    arm, obj = build_person(sampler, verts)
    tgt = target_rest(arm)
    bone_names = list(tgt)
    path = clip_path(clip, cmu)
    src, convention = import_bvh(path)
    n_lines = _bvh_frame_count(path)
    lines_step, fps = bvh_step(path, step)
    frames = source_frames(src, convention, n_lines, lines_step, max_frames)
    src_rest, src_posed, src_root = read_source(src, frames)
    world, scale = retarget_rotations(tgt, src_rest, src_posed, convention)
    root_rest = tgt[bone_names[0]][1]
    root_path = scale * src_root
    root_path[:, :2] -= root_path[0, :2] - root_rest[:2]
    root_path[:, 2] += root_rest[2] - root_path[0, 2]
    # hide the source armature from now on: only our person is in the depsgraph's mesh
    src.hide_set(True)
    bpy = _bpy()
    set_pose(arm, tgt, world, 0, root_path[0])
    bpy.context.view_layer.update()
    root_path[:, 2] -= evaluated_vertices(obj)[:, 2].min()     # first frame's lowest vertex on the floor
    F = len(frames)
    if extras is None and scene_set == "wide":
        from bench.heldout.joints import HELDOUT, TRAINING

        extras = scenes.sample_extras(np.random.default_rng(clip_seed(clip, seed) + [WIDE_STREAM]), F, clip,
                                      HELDOUT + TRAINING)
    if extras is not None:
        world, root_path = turn_motion(world, root_path, scenes.turn_yaws(extras, F))
        set_pose(arm, tgt, world, 0, root_path[0])
    t_setup = time.perf_counter() - t0

    joints_w = np.empty((F, len(bone_names), 3))
    tops = np.empty((F, 3))
    for i in range(F):
        set_pose(arm, tgt, world, i, root_path[i])
        bpy.context.view_layer.update()
        joints_w[i] = pose_heads(arm, bone_names)
        tops[i] = np.array(arm.pose.bones["Head"].tail)
    camera = Camera.preset("kinect1", *size)
    sc = scenes.sample_scene(rng, camera, np.concatenate([joints_w.reshape(-1, 3), tops]))
    T = scenes.camera_pose(sc)
    bg_d, bg_l = scenes.background(sc, T, camera)
    other = None
    if extras is not None and extras.other is not None:
        other = add_other(extras.other, sampler, sc, T, camera, np.concatenate([joints_w.reshape(-1, 3), tops]),
                          step, max_frames, cmu, bg_d, bg_l)

    t1 = time.perf_counter()
    clean, labels, part_images = [], [], []
    face_part = mesh_face_parts(sampler, verts) if parts else None
    for i in range(F):
        set_pose(arm, tgt, world, i, root_path[i])
        bpy.context.view_layer.update()
        d, lab, *part_image = ray_depth(obj, evaluated_vertices(obj), T, camera, bg_d, bg_l, face_part)
        clean.append(d)
        labels.append(lab)
        part_images.extend(part_image)
    t_render = time.perf_counter() - t1
    joints_c = joints_w @ T[:3, :3].T + T[:3, 3]
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "clean.npz", depth_mm=np.round(np.array(clean) * 1000).astype(np.uint16),
                        labels=np.array(labels, dtype=np.uint8))
    if parts:
        from core.track.parts import PART_NAMES

        np.savez_compressed(out / "parts.npz", parts=np.array(part_images, dtype=np.int8),
                            part_names=np.array(PART_NAMES))
    meta = {"heldout": {"clip": clip, "body": body, "scene": sc.to_json(), "bvh_convention": convention,
                        "bvh_frames": frames, "leg_scale": scale}}
    wide = None
    if extras is not None:
        wide = {"set": scene_set, **extras.to_json(), "other_placed": other}
        meta["heldout"]["wide"] = wide
    for k, sensor in enumerate(sensors):
        nrng = np.random.default_rng(clip_seed(clip, seed) + [k + 1])
        if extras is not None and extras.multipath and sensor == "tof":
            noisy = [sensor_noise.apply(sensor, d, camera.fx, nrng, scenes.corner_distance(sc, T, camera, d, lab))
                     for d, lab in zip(clean, labels)]
        else:
            noisy = [sensor_noise.apply(sensor, d, camera.fx, nrng) for d in clean]
        _write_sequence(out / sensor, noisy, camera, T, joints_c, bone_names, fps,
                        {**meta, "noise": {"model": sensor, "source": "bench.heldout.noise"}})
    pair_doc = render_pair(arm, obj, tgt, out / "pair", rng) if pair else None
    doc = {"settings": settings, "clip": clip, "frames": F, "fps": fps, "body": body, "scene": sc.to_json(),
           "bvh_convention": convention, "leg_scale": scale, "sensors": list(sensors),
           "pair": pair_doc is not None, **({"wide": wide} if wide is not None else {}), "seconds": {"setup": round(t_setup, 2), "render": round(t_render, 2),
                                                      "total": round(time.perf_counter() - t0, 2)}}
    from core.io.files import write_text_atomic

    write_text_atomic(done, json.dumps(doc, indent=1) + "\n")
    _log(f"heldout: {clip}: {F} frames {size[0]}x{size[1]}, body {body['sex']} {body['height_m']:.2f} m, "
         f"camera {sc.distance:.2f} m / {sc.height:.2f} m / pitch {sc.pitch:+.0f} deg, "
         f"{t_render / F * 1000:.0f} ms per frame -> {out}")
    return doc


def turn_motion(world: dict, root_path: np.ndarray, yaws: np.ndarray) -> tuple[dict, np.ndarray]:
    """(world rotations, root path (F, 3)) of a motion turned by (F,) yaws (rad) about the
    vertical through each frame's root: every bone's world rotation turned, the path's steps
    turned with them (`scenes.turn_path`)."""
    Rz = np.stack([_rz(float(a)) for a in yaws])
    return {n: Rz @ W for n, W in world.items()}, scenes.turn_path(root_path, yaws)


def add_other(other: dict, sampler, sc, T: np.ndarray, camera, points: np.ndarray, step: int, max_frames: int,
              cmu, bg_d: np.ndarray, bg_l: np.ndarray) -> dict | None:
    """The second person (`scenes.Extras.other`): a MakeHuman body of its own (seeded by
    other["body_seed"]) standing still in one frame of another clip, at `scenes.place_other`'s
    place; its depth is merged into the background (bg_d, bg_l: changed in place, its pixels
    labelled LABEL_OTHER), so the tracked person's ray casts go over it. Returns where it stands
    and what it is, or None when the place does not fit the scene (then no second person)."""
    placed = scenes.place_other(sc, points, other)
    if placed is None:
        return None
    pos, heading = placed
    bpy = _bpy()
    _p, verts, body = make_body(sampler, np.random.default_rng(other["body_seed"]))
    arm, obj = build_person(sampler, verts, name="other")
    tgt = target_rest(arm)
    path = clip_path(other["clip"], cmu)
    src, convention = import_bvh(path)
    frames = source_frames(src, convention, _bvh_frame_count(path), bvh_step(path, step)[0], max_frames)
    k = min(int(other["frame_u"] * len(frames)), len(frames) - 1)
    rest, posed, _root = read_source(src, [frames[k]])
    src.hide_set(True)
    world, _scale = retarget_rotations(tgt, rest, posed, convention)
    world = {n: _rz(math.radians(heading)) @ W for n, W in world.items()}
    head = np.array([pos[0], pos[1], tgt[next(iter(tgt))][1][2]])
    set_pose(arm, tgt, world, 0, head)
    bpy.context.view_layer.update()
    head[2] -= evaluated_vertices(obj)[:, 2].min()          # its lowest vertex on the floor
    set_pose(arm, tgt, world, 0, head)
    bpy.context.view_layer.update()
    d, lab = ray_depth(obj, evaluated_vertices(obj), T, camera, bg_d, bg_l)
    seen = lab == scenes.LABEL_BODY
    bg_d[:] = d
    bg_l[:] = np.where(seen, scenes.LABEL_OTHER, lab)
    return {"clip": other["clip"], "frame": k, "place": other["place"], "root_world": head.tolist(),
            "heading_deg": heading, "sex": body["sex"], "height_m": body["height_m"], "pixels": int(seen.sum())}


def clip_path(clip: str, cmu) -> Path:
    """The BVH file of `clip`: in the folder `cmu` (../shared/data/cmu), else one of the extra
    training clips kept in the repository (bench/heldout/cmu_extra, see its README)."""
    path = Path(cmu) / f"{clip}.bvh"
    extra = CMU_EXTRA / f"{clip}.bvh"
    return extra if not path.is_file() and extra.is_file() else path


def _bvh_header(path: Path) -> tuple[int, float]:
    """(motion lines, seconds per line) from the BVH file's MOTION header, read up to its
    'Frame Time:' line only (the motion after it can be megabytes)."""
    frames = None
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line.startswith("Frames:"):
                frames = int(line.split(":")[1])
            elif line.startswith("Frame Time:"):
                if frames is None:
                    break
                return frames, float(line.split(":")[1])
    raise ValueError(f"{path}: no 'Frames:' and 'Frame Time:' lines")


def _bvh_frame_count(path: Path) -> int:
    return _bvh_header(path)[0]


def bvh_step(path: Path, step: int) -> tuple[int, float]:
    """(motion lines per output frame, output fps) for `step`, which is given for a 120 fps clip:
    a clip with another 'Frame Time' (e.g. a 30 fps copy of a CMU trial) keeps the output rate
    BVH_FPS / step."""
    file_fps = 1.0 / _bvh_header(path)[1]
    lines = max(1, round(step * file_fps / BVH_FPS))
    return lines, file_fps / lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Render a held-out depth sequence of a CMU clip with Blender.")
    ap.add_argument("--clip", required=True, nargs="+", help="CMU clip names, e.g. 23_15 09_01")
    ap.add_argument("--out", required=True, help="output folder (one subfolder per clip)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=150, help="at most this many frames per clip")
    ap.add_argument("--step", type=int, default=4, help="BVH frames per output frame (4: 120 -> 30 fps)")
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--sensors", nargs="+", default=list(sensor_noise.SENSORS), choices=sensor_noise.SENSORS)
    ap.add_argument("--cmu", default=str(CMU))
    ap.add_argument("--no-pair", action="store_true")
    ap.add_argument("--parts", action="store_true", help="also write parts.npz: the true body part of each pixel")
    ap.add_argument("--scenes", default="default", choices=scenes.SCENE_SETS,
                    help="scene set: default, or wide (any heading, turning, a second person, ToF multipath)")
    args = ap.parse_args(argv)
    w, h = (int(x) for x in args.size.lower().split("x"))
    for clip in args.clip:
        render_clip(clip, args.out, args.seed, (w, h), args.sensors, args.frames, args.step, args.cmu,
                    pair=not args.no_pair, parts=args.parts, scene_set=args.scenes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
