"""Retargeting the rig's motion onto the user's own armature (addon/retarget_user.py): a Mixamo-named
armature imported the way Mixamo FBX files come in (centimetres, Y up, object rotated 90 deg and
at scale 0.01) in a T-pose, an Unreal-named one (root and twist bones, 15 % taller, turned to
face the other way, elsewhere in the scene), a Rigify one (10 % smaller) and a CMU-named one,
all with other bone rolls, follow the rig's motion: their end effectors (evaluated by Blender)
trace our paths, scaled by their size. The detected map shows
in the panel's collection and an edited one is used; the T-pose rest of an export copy keeps the
motion."""
from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from repo_package import repo_module  # noqa: E402
from support import random_pose  # noqa: E402

rig = repo_module("addon.rig")
animation = repo_module("addon.animation")
retarget_user = repo_module("addon.retarget_user")
bonemap = repo_module("core.body.bonemap")

FPS = 30.0
N = 8
# our bone -> the end effector whose path is compared (their bone via the convention's table)
EFFECTORS = ["LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head", "LeftToeBase", "RightHandFinger1"]


@pytest.fixture(scope="module")
def scene(registered, model):
    rng = np.random.default_rng(5)
    shape = rng.normal(0, 1.0, model.n_components) * np.sqrt(model.variances)
    poses = np.array([random_pose(model, rng, 0.35) for _ in range(N)])
    poses[:, :3] += np.linspace([0, 0, 0], [0.4, -0.5, 0.1], N)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = rig.build_person_rig(model, shape, None, name="Mover")
    animation.apply_motion(built.armature, model, poses, np.arange(N) / FPS, FPS, {"source": "test"})
    return built.armature


def rodrigues(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def their_armature(src, convention, name, world, scale=1.0, tpose=True, extra=(), in_place=True):
    """An armature with `convention`'s names for our bones, its joints at our rest joints scaled by
    `scale` about the hips, arms turned rigidly about the shoulders to level (tpose), other bone
    rolls, parents as ours through the mapped bones, `extra` (name, parent, offset) bones added;
    its object matrix `world` (4, 4). in_place: the bone data undo `world`, so the skeleton
    stands where ours does (an imported file's axes and units); else the data is in our frame and
    `world` moves and turns it."""
    ours_to_theirs = bonemap.native_names(convention)
    heads = {b.name: np.array(b.head_local) for b in src.data.bones}
    hips = heads["Hips"].copy()
    joints = {b: hips + scale * (h - hips) for b, h in heads.items()}
    if tpose:
        for side, sign in (("Left", 1), ("Right", -1)):
            shoulder = joints[f"{side}Arm"]
            d = joints[f"{side}ForeArm"] - shoulder
            axis = np.cross(d, [sign, 0, 0])
            R = rodrigues(axis, math.acos(np.clip(d @ [sign, 0, 0] / np.linalg.norm(d), -1, 1)))
            chain = {b.name for b in src.data.bones[f"{side}Arm"].children_recursive} | {f"{side}Arm"}
            for b in chain:
                joints[b] = shoulder + R @ (joints[b] - shoulder)
    M = np.asarray(world, float)
    to_local = np.linalg.inv(M) if in_place else np.eye(4)
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    import mathutils

    obj.matrix_world = mathutils.Matrix(M.tolist())
    mapped = [b.name for b in src.data.bones if b.name in ours_to_theirs]
    rng = np.random.default_rng(len(name))
    with rig.edit_bones_of(obj) as ebs:
        made = {}
        for b in mapped:                                  # our order: parents first
            eb = ebs.new(ours_to_theirs[b])
            kids = [c.name for c in src.data.bones[b].children_recursive if c.name in ours_to_theirs]
            head = joints[b]
            tail = joints[kids[0]] if kids and np.linalg.norm(joints[kids[0]] - head) > 1e-3 else head + [0, 0, 0.08]
            eb.head = (to_local[:3, :3] @ head + to_local[:3, 3]).tolist()
            eb.tail = (to_local[:3, :3] @ tail + to_local[:3, 3]).tolist()
            eb.roll = float(rng.uniform(-math.pi, math.pi))
            made[b] = eb
            p = src.data.bones[b].parent
            while p is not None and p.name not in made:
                p = p.parent
            eb.parent = made[p.name] if p is not None else None
        for extra_name, parent, offset in extra:
            eb = ebs.new(extra_name)
            base = np.array(ebs[parent].head) if parent else to_local[:3, :3] @ (hips * [1, 1, 0]) + to_local[:3, 3]
            offset = to_local[:3, :3] @ offset
            eb.head = (base + offset).tolist()
            eb.tail = (base + offset + to_local[:3, :3] @ np.array([0, 0.1, 0])).tolist()
            if parent:
                eb.parent = ebs[parent]
            else:                                          # a new root above the old one
                for e in ebs:
                    if e.parent is None and e != eb:
                        e.parent = eb
    return obj, {b: ours_to_theirs[b] for b in mapped}


def paths(obj, bones, frames):
    """World head positions (F, len(bones), 3) evaluated by Blender at `frames`."""
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        M = np.array(obj.matrix_world)
        out.append([M[:3, :3] @ np.array(obj.pose.bones[b].head) + M[:3, 3] for b in bones])
    return np.array(out)


def mixamo_world():
    M = np.eye(4)
    M[:3, :3] = rodrigues([1, 0, 0], math.pi / 2) * 0.01           # a Mixamo FBX: cm, Y up in the data
    return M


def unreal_world():
    M = np.eye(4)
    M[:3, :3] = rodrigues([0, 0, 1], math.pi)                      # faces +Y
    M[:3, 3] = (2.0, 1.0, 0.0)
    return M


@pytest.mark.parametrize("convention, world, scale", [("mixamo", mixamo_world(), 1.0),
                                                      ("unreal", unreal_world(), 1.15),
                                                      ("rigify", np.eye(4), 0.9), ("cmu", unreal_world(), 1.0)])
def test_motion_follows_on_an_armature_with_other_names_rest_and_axes(scene, model, convention, world, scale):
    extra = [] if convention != "unreal" else [("root", None, np.zeros(3)),
                                               ("upperarm_twist_01_l", "upperarm_l", np.array([0.05, 0, 0])),
                                               ("calf_twist_01_r", "calf_r", np.array([0, 0, -0.1]))]
    target, theirs = their_armature(scene, convention, f"{convention} target", world, scale, extra=extra,
                                    in_place=convention != "unreal")
    bpy.context.scene.scan_to_rig.retarget_target = target
    assert bpy.ops.scan_to_rig.detect_bone_map(rig=scene.name) == {"FINISHED"}
    s = bpy.context.scene.scan_to_rig
    assert s.retarget_convention == convention and s.retarget_score == pytest.approx(1.0)
    shown = {i.name: i.theirs for i in s.retarget_pairs if i.theirs}
    assert shown == theirs
    assert bpy.ops.scan_to_rig.retarget(rig=scene.name) == {"FINISHED"}
    action = target.animation_data.action
    assert tuple(action.frame_range) == (1.0, float(N))
    frames = np.arange(1, N + 1)
    effectors = [e for e in EFFECTORS if e in theirs]
    ours = paths(scene, effectors, frames)
    got = paths(target, [theirs[e] for e in effectors], frames)
    hips_ours = np.array(scene.data.bones["Hips"].head_local) @ np.array(scene.matrix_world)[:3, :3].T
    Mt = np.array(target.matrix_world)
    hips_theirs = Mt[:3, :3] @ np.array(target.data.bones[theirs["Hips"]].head_local) + Mt[:3, 3]
    expected = hips_theirs + scale * (ours - hips_ours)
    err = 1000 * np.linalg.norm(got - expected, axis=-1)
    moved = 1000 * np.linalg.norm(ours - ours[:1], axis=-1).max()
    head = effectors.index("Head")
    limbs = np.delete(err, head, axis=1)
    print(f"{convention}: hands, feet, toes, finger max {limbs.max():.4f} mm, head {err[:, head].max():.2f} mm from "
          f"our paths x {scale} (they move up to {moved:.0f} mm)")
    # measured: limbs 0.0022 mm (Mixamo), 0.0036 (Unreal), 0.0008 (Rigify), 0.0010 (CMU): float32 keys
    assert limbs.max() < 0.1 and moved > 300
    # Mixamo has one neck bone for our Neck and Neck1: bending Neck1 shortens the neck's chord,
    # which one bone cannot (measured 11.6 mm); the others have two neck bones (0.0036 mm)
    assert err[:, head].max() < (20.0 if convention == "mixamo" else 0.1)
    # the unmapped bones stay at rest (the twist bones follow their parents)
    assert all(pb.matrix_basis == pb.matrix_basis.Identity(4) for pb in target.pose.bones if pb.name in
               {"root", "upperarm_twist_01_l", "calf_twist_01_r"})


def test_an_edited_map_is_used_and_a_bad_one_is_refused(scene):
    target, theirs = their_armature(scene, "mixamo", "edited target", mixamo_world())
    s = bpy.context.scene.scan_to_rig
    s.retarget_target = target
    assert bpy.ops.scan_to_rig.detect_bone_map(rig=scene.name) == {"FINISHED"}
    for item in s.retarget_pairs:
        if item.name in ("LeftForeArm", "LeftHand"):
            item.theirs = ""                                  # the user unmaps the left forearm and hand
    assert bpy.ops.scan_to_rig.retarget(rig=scene.name) == {"FINISHED"}
    keyed = {fc.data_path.split('"')[1] for fc in animation.action_fcurves(target.animation_data.action, target)}
    assert theirs["LeftForeArm"] not in keyed and theirs["LeftHand"] not in keyed and theirs["LeftArm"] in keyed
    assert theirs["RightForeArm"] in keyed
    # retargeting again replaces our earlier action; an action of the user's own is kept
    assert bpy.ops.scan_to_rig.retarget(rig=scene.name) == {"FINISHED"}
    ours = [a.name for a in bpy.data.actions if a.get("scan_to_rig", {}).get("kind") == "retarget"
            and a.users and target.animation_data.action == a]
    assert ours == ["edited target retarget"] and "edited target retarget.001" not in bpy.data.actions
    mine = bpy.data.actions.new("walk cycle")
    mine.use_fake_user = False
    target.animation_data.action = mine
    assert bpy.ops.scan_to_rig.retarget(rig=scene.name) == {"FINISHED"}
    assert "walk cycle" in bpy.data.actions
    # a constrained target bone is named (it would not follow the keys)
    c = target.pose.bones[theirs["LeftArm"]].constraints.new("COPY_ROTATION")
    assert retarget_user.constrained(target, theirs) == [theirs["LeftArm"]]
    assert bpy.ops.scan_to_rig.retarget(rig=scene.name) == {"FINISHED"}          # with a warning
    c.mute = True
    assert retarget_user.constrained(target, theirs) == []
    before = sorted(bpy.data.actions.keys())
    s.retarget_pairs[0].theirs = "no such bone"
    with pytest.raises(RuntimeError, match="target armature does not have: no such bone"):
        bpy.ops.scan_to_rig.retarget(rig=scene.name)
    assert sorted(bpy.data.actions.keys()) == before
    with pytest.raises(RuntimeError, match="is a personalized rig of ours"):
        bpy.ops.scan_to_rig.retarget(rig=scene.name, target=scene.name)


def test_tpose_rest_levels_the_arms_and_keeps_the_motion(scene, model, tmp_path):
    from scipy.spatial import cKDTree

    from ui_standins import evaluated_vertices

    bpy.context.view_layer.objects.active = scene
    path = tmp_path / "unity_t.fbx"
    body = rig.rig_body(scene)

    def state():
        rest = np.empty(16 * len(scene.data.bones), np.float32)
        scene.data.bones.foreach_get("matrix_local", rest)
        co = np.empty(3 * len(body.data.vertices), np.float32)
        body.data.vertices.foreach_get("co", co)
        return (sorted(bpy.data.objects.keys()), sorted(bpy.data.actions.keys()), sorted(bpy.data.meshes.keys()),
                scene.animation_data.action.name, rest.tobytes(), co.tobytes())

    before = state()
    assert bpy.ops.scan_to_rig.export(preset="UNITY", tpose=True, filepath=str(path), rig=scene.name) == {"FINISHED"}
    assert state() == before                      # the rig itself keeps its rest, mesh and motion
    frames = np.arange(1, N + 1)
    names = list(model.bone_names)
    ours = paths(scene, names, frames)
    ours_mesh = []
    for f in (1, N):
        bpy.context.scene.frame_set(f)
        ours_mesh.append(evaluated_vertices(body))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    mesh = next(o for o in bpy.data.objects if o.type == "MESH" and o.vertex_groups)
    M = np.array(arm.matrix_world)
    rest = {b.name: M[:3, :3] @ np.array(b.head_local) + M[:3, 3] for b in arm.data.bones}
    for side, sign in (("Left", 1), ("Right", -1)):
        for a, b in ((f"{side}Arm", f"{side}ForeArm"), (f"{side}ForeArm", f"{side}Hand")):
            d = rest[b] - rest[a]
            assert d @ [sign, 0, 0] / np.linalg.norm(d) > 0.9999, (a, d)      # level and straight
        d = rest[f"{side}Foot"] - rest[f"{side}UpLeg"]
        assert d @ [0, 0, -1] / np.linalg.norm(d) > 0.9999                      # legs straight down
    got = paths(arm, names, frames)
    err = 1000 * np.linalg.norm(got - ours, axis=-1).max()
    mesh_err = []
    for k, f in enumerate((1, N)):
        bpy.context.scene.frame_set(f)
        mesh_err.append(1000 * np.percentile(cKDTree(evaluated_vertices(mesh)).query(ours_mesh[k])[0], 99))
    print(f"T-pose rest: joints max {err:.4f} mm, mesh 99th percentile {max(mesh_err):.2f} mm")
    # measured: joints 0.0038 mm; the mesh 7.3 mm at the 99th percentile: vertices blended between
    # bones that the T-pose turns apart (shoulders, hips) are bound again at the T-pose, as
    # Blender's Apply Pose as Rest does, and linear blending does not undo that exactly
    assert err < 1.0 and max(mesh_err) < 10.0


def test_retarget_and_export_panels_draw_the_map_and_the_tpose_option(registered, model):
    import types

    from support import PanelLayout

    class Layout(PanelLayout):
        def __getattr__(self, name):                   # boxes and columns are Layouts too
            if name in ("column", "row", "box", "split"):
                return lambda *a, **k: Layout(self.log, self.containers)
            raise AttributeError(name)

        def prop_search(self, data, name, search_data, search_name, text="", **kw):
            assert hasattr(data, name) and hasattr(search_data, search_name), name
            self.log.append(("prop_search", text, getattr(data, name)))

    panel = repo_module("addon.panel")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = rig.build_person_rig(model, np.zeros(model.n_components), name="Drawn")
    target, theirs = their_armature(built.armature, "unreal", "drawn target", np.eye(4))
    s = bpy.context.scene.scan_to_rig
    s.retarget_target = target
    assert bpy.ops.scan_to_rig.detect_bone_map(rig=built.armature.name) == {"FINISHED"}
    log = []
    panel.VIEW3D_PT_scan_to_rig_retarget.draw(types.SimpleNamespace(layout=Layout(log)), bpy.context)
    assert log[0] == ("prop", "retarget_target") and log[-1] == ("operator", "scan_to_rig.retarget")
    rows = {e[1]: e[2] for e in log if e[0] == "prop_search"}
    assert list(rows) == list(model.bone_names) and rows["LeftArm"] == "upperarm_l" and rows["Neck1"] == "neck_02"
    s.export_preset = "UNITY"
    log = []
    panel.VIEW3D_PT_scan_to_rig_export.draw(types.SimpleNamespace(layout=Layout(log)), bpy.context)
    assert ("prop", "export_tpose") in log
