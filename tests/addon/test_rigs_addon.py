"""Rig choice in Blender (addon/rig.py): each output rig built headless at the person's joints with
its own skin weights, and a tracked motion played on it (keyframes written in bulk) against the
core's retargeted motion (core.body.retarget.motion_to_rig)."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from repo_package import repo_module  # noqa: E402
from ui_standins import evaluated_vertices  # noqa: E402

from core.body import rigs  # noqa: E402
from core.body.motions import project_motion  # noqa: E402
from core.body.retarget import motion_to_rig  # noqa: E402
from core.body.skinning import blend_transforms, skin_points  # noqa: E402
rig = repo_module("addon.rig")
InputError = repo_module("core.errors").InputError      # the add-on's own copy of the class

# Blender's evaluated mesh and bones against the core's: float32 bone data and matrices. Measured
# max over the five rigs and the two frames: bones 0.012 mm, mesh 0.013 mm (default rig).
BLENDER_BOUND_MM = 0.1


@pytest.fixture(scope="module")
def person(model):
    rng = np.random.default_rng(8)
    return rng.normal(0, 1.2, model.n_components) * np.sqrt(model.variances)


@pytest.fixture(scope="module")
def scene(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _posed_core(out_rig, model, person, motion, f):
    """The core's skinned mesh (P, 3) of motion frame f with the rig's own weights."""
    R = motion.rotations[f]
    t = motion.heads[f] - np.einsum("bij,bj->bi", R, motion.rest_heads)
    A, a = blend_transforms(out_rig.weights, R, t)
    return skin_points(A, a, model.rest_vertices(person))


@pytest.mark.parametrize("name", rigs.RIG_NAMES)
def test_each_rig_builds_and_plays_a_motion(scene, model, person, name):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out_rig = rigs.get_rig(name, model)
    built = rig.build_person_rig(model, person, name=f"P_{name}", rig_name=name)
    arm, body = built.armature, built.mesh
    assert rig.rig_of(arm) == name
    bones = arm.data.bones
    assert [b.name for b in bones] == list(out_rig.bone_names)
    for b, bone in enumerate(bones):
        p = int(out_rig.parents[b])
        assert (bone.parent.name if bone.parent else None) == (out_rig.bone_names[p] if p >= 0 else None)
    heads, tails = out_rig.joints(model, person)
    got = np.array([b.head_local for b in bones])
    assert 1000 * np.abs(got - heads).max() < BLENDER_BOUND_MM
    # Blender's rest frames are the ones the core retargets with
    frames = np.array([np.array(b.matrix_local)[:3, :3] for b in bones])
    assert np.abs(frames - out_rig.frames(heads, tails)).max() < 1e-4
    assert [g.name for g in body.vertex_groups] == list(out_rig.bone_names)
    W = out_rig.weights.toarray()
    for i in (0, 4321, model.n_vertices - 1):
        w = np.zeros(out_rig.n_bones)
        for g in body.data.vertices[i].groups:
            w[g.group] = g.weight
        np.testing.assert_allclose(w, W[i], atol=1e-6)
    assert (len(arm.scan_to_rig_shape) > 0) == (name == "cmu_mb")   # sliders move cmu_mb bones only

    poses = project_motion(model)[::20]                                 # 7 frames of wave, march, squat
    frame_numbers = np.arange(1, len(poses) + 1, dtype=float)
    action, motion = rig.write_rig_motion(arm, model, person, poses, frame_numbers)
    assert arm.animation_data.action == action
    sc = bpy.context.scene
    for f in (2, 5):
        sc.frame_set(int(frame_numbers[f]))
        posed = np.array([pb.head for pb in arm.pose.bones])
        bone_err = 1000 * np.abs(posed - motion.heads[f]).max()
        mesh_err = 1000 * np.abs(evaluated_vertices(body) - _posed_core(out_rig, model, person, motion, f)).max()
        print(f"{name} frame {f}: Blender vs core bones {bone_err:.4f} mm, mesh {mesh_err:.4f} mm")
        assert bone_err < BLENDER_BOUND_MM and mesh_err < BLENDER_BOUND_MM, name
    # the motion moves the body: frame 5 is far from frame 2
    assert np.abs(motion.heads[5] - motion.heads[2]).max() > 0.1


def test_unknown_rig_is_an_error_and_leaves_nothing(scene, model, person):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    before = (len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.collections))
    with pytest.raises(InputError, match="choose one of: cmu_mb, game_engine, mixamo, default, rigify"):
        rig.build_person_rig(model, person, rig_name="unreal")
    assert (len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.collections)) == before


def test_panel_rig_choice_is_used(scene, model, person):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.scan_to_rig.rig = "mixamo"
    built = rig.build_person_rig(model, person)
    assert rig.rig_of(built.armature) == "mixamo"
    assert built.armature.data.bones[0].name == "mixamorig:Hips"


def test_a_track_goes_onto_a_chosen_rig(scene, model, person):
    """apply_rig_track (the Track operator's and batch.py build's path for rigs other than cmu_mb):
    one action with a key per tracked frame, the scene's rate and range following the track."""
    from types import SimpleNamespace

    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = rig.build_person_rig(model, person, name="Tracked", rig_name="game_engine")
    poses = project_motion(model)[::10][:12]                  # 12 frames over wave, march, squat
    fps = 25.0
    outcome = SimpleNamespace(poses=poses, times=np.arange(12) / fps, fps=fps, inputs={"sequence": "seq"},
                              frames=[SimpleNamespace(index=i) for i in range(12)],
                              points=np.random.default_rng(1).normal(size=(50, 3)))
    action = rig.apply_rig_track(built.armature, model, outcome, bpy.context.scene, start=10)
    sc = bpy.context.scene
    assert (sc.frame_start, sc.frame_end, sc.render.fps) == (10, 21, 25)
    assert tuple(action.frame_range) == (10.0, 21.0)
    info = rig.rig_info(built.armature)["motion"]
    assert info["frames"] == 12 and info["rig"] == "game_engine"
    pts = [o for o in built.collection.objects if o.get(rig.ROLE_KEY) == "track_points"]
    assert len(pts) == 1 and len(pts[0].data.vertices) == 50
    # the pelvis carries the root motion; the Root bone stays on the floor
    sc.frame_set(21)
    bones = built.armature.pose.bones
    assert np.allclose(bones["Root"].head, built.armature.data.bones["Root"].head_local, atol=1e-6)
    # Follow Joints keys bone locations too: Blender's bones land where the core puts them
    rig.apply_rig_track(built.armature, model, outcome, sc, start=10, add_points=False, follow_joints=True)
    want = motion_to_rig(model, person, poses, rigs.get_rig("game_engine", model), follow_joints=True)
    sc.frame_set(21)
    got = np.array([pb.head for pb in built.armature.pose.bones])
    assert 1000 * np.abs(got - want.heads[11]).max() < BLENDER_BOUND_MM
    # locations below the pelvis are keyed (measured max 0.21 mm here: game_engine nearly follows)
    assert np.abs(want.location[:, 2:]).max() > 1e-4


def _run_batch(*args, cwd):
    import os
    import subprocess
    import sys

    from support import REPO

    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    env.pop("PYTHONPATH", None)
    return subprocess.run([sys.executable, str(REPO / "addon" / "batch.py"), *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=600)


def test_batch_build_with_a_rig_and_a_bad_rig_name(model, person, tmp_path):
    from core.body.model import DEFAULT_MODEL
    from core.body.person import write_person

    write_person(tmp_path / "p", model, DEFAULT_MODEL, person, {}, {}, {})
    pj = tmp_path / "p" / "person.json"
    bad = _run_batch("build", "--person", pj, "--rig", "unreal", "--out", tmp_path / "bad.blend", cwd=tmp_path)
    assert bad.returncode == 2 and "choose one of: cmu_mb, game_engine, mixamo, default, rigify" in bad.stderr
    assert not (tmp_path / "bad.blend").exists()
    ok = _run_batch("build", "--person", pj, "--rig", "rigify", "--view", "rest", "--out", tmp_path / "r.blend",
                    cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert '"rig_type": "rigify"' in ok.stdout and '"bones": 213' in ok.stdout
    assert (tmp_path / "r.blend").is_file()
    # any BVH: retargeted onto the person, then onto the chosen rig, keyed in bulk
    from core.body.motions import write_motion_bvh

    write_motion_bvh(tmp_path / "m.bvh", model, project_motion(model)[:30])
    ok = _run_batch("build", "--person", pj, "--rig", "mixamo", "--bvh", tmp_path / "m.bvh", "--view", "rest",
                    "--out", tmp_path / "m.blend", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert '"rig_type": "mixamo"' in ok.stdout and '"motion_frames": 30' in ok.stdout
