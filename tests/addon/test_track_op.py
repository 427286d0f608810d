"""The Track Sequence operator on a short synthetic depth sequence (160x120, 10 frames): one Action
with a key per tracked frame, Blender's evaluated joints equal to the core tracker's, the scene's
frame range and rate; cancelling keeps a consistent Action of the frames done; bad inputs report
an error and leave the scene as it was."""
from __future__ import annotations

import json
import shutil
import time
import types

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core.body.model import DEFAULT_MODEL
from core.body.person import write_person
from core.synth.sequence import synth_sequence_command
from core.body.poses import named_pose
from repo_package import repo_module  # noqa: E402
from support import PanelLayout, ProgressGate  # noqa: E402
from ui_standins import ESC, TIMER, StandIns, evaluated_vertices  # noqa: E402

rig = repo_module("addon.rig")
jobs = repo_module("addon.jobs")
animation = repo_module("addon.animation")
track = repo_module("core.track.tracker")           # the extension's own copy of the core, as jobs uses

N_FRAMES = 10
KINDS = ("objects", "meshes", "armatures", "collections", "actions")


def scene_state() -> dict:
    state = {k: sorted(getattr(bpy.data, k).keys()) for k in KINDS}
    sc = bpy.context.scene
    state["scene"] = (sc.frame_start, sc.frame_end, sc.render.fps, sc.render.fps_base)
    state["rigs"] = {o.name: sorted(rig.rig_info(o)) for o in rig.find_rigs(sc)}
    return state


@pytest.fixture(scope="module")
def shape(model):
    rng = np.random.default_rng(5)
    return rng.normal(0, 0.8, model.n_components) * np.sqrt(model.variances)


@pytest.fixture(scope="module")
def sequence(model, shape, tmp_path_factory):
    """A person of known shape going from the scanning pose a third of the way into a stride."""
    d = tmp_path_factory.mktemp("track")
    write_person(d / "person", model, DEFAULT_MODEL, shape, {}, {}, {})
    a, b = named_pose(model, "scan"), named_pose(model, "walk")
    poses = np.array([(1 - w) * a + w * b for w in np.linspace(0.0, 0.35, N_FRAMES)])
    synth_sequence_command(poses=poses, person=d / "person" / "person.json", fps=30, noise="kinect1", width=160,
                           out_dir=d / "seq", model=model, model_path=DEFAULT_MODEL)
    return d / "seq"


def new_rig(model, shape, name="Walker"):
    return rig.build_person_rig(model, shape, None, name=name)


@pytest.fixture(scope="module")
def tracked(registered, model, shape, sequence, tmp_path_factory):
    """One Track Sequence run (background mode: synchronous), shared by the checks below."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = new_rig(model, shape)
    out = tmp_path_factory.mktemp("track_out")
    t0 = time.perf_counter()
    result = bpy.ops.scan_to_rig.track(sequence=str(sequence), output_dir=str(out))
    print(f"track operator, {N_FRAMES} frames at 160x120: {time.perf_counter() - t0:.1f} s")
    return result, built, json.loads((out / "track.json").read_text())


def keys(fcurve) -> np.ndarray:
    co = np.empty(2 * len(fcurve.keyframe_points), np.float32)
    fcurve.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def world_heads(arm) -> np.ndarray:
    """Evaluated pose-bone heads (B, 3) in world coordinates at the current frame."""
    M = np.array(arm.matrix_world)
    heads = np.array([pb.head for pb in arm.pose.bones])
    return heads @ M[:3, :3].T + M[:3, 3]


def camera_to_model(track_doc, joints_cam) -> np.ndarray:
    C = np.asarray(track_doc["camera_from_model"])
    Ci = np.linalg.inv(C)
    return joints_cam @ Ci[:3, :3].T + Ci[:3, 3]


def joints_of(track_doc, frame, model) -> np.ndarray:
    return np.array([frame["joints"][n] for n in model.bone_names])


def test_track_writes_one_action_with_a_key_per_frame(tracked, model):
    result, built, doc = tracked
    assert result == {"FINISHED"}
    arm = built.armature
    assert len(doc["frames"]) == N_FRAMES
    action = arm.animation_data.action
    assert [a.name for a in bpy.data.actions] == [action.name]
    assert arm.animation_data.action_slot is not None
    curves = animation.action_fcurves(action, arm)
    assert len(curves) == 7 + 3 * (model.n_bones - 1)
    # one key per tracked frame, at its timestamp's frame (30 fps, frame 1 first)
    want = 1 + np.array([round(30 * f["time"]) for f in doc["frames"]])
    for fc in curves:
        k = keys(fc)
        assert np.array_equal(k[:, 0], want), fc.data_path
        assert {p.interpolation for p in fc.keyframe_points} == {"LINEAR"}
    sc = bpy.context.scene
    assert (sc.frame_start, sc.frame_end) == (1, N_FRAMES)
    assert sc.render.fps / sc.render.fps_base == pytest.approx(doc["fps"], rel=1e-6)
    info = rig.rig_info(arm)["motion"]
    assert info["kind"] == "track" and info["frames"] == N_FRAMES and not info["cancelled"]
    assert info["frame_indices"] == list(range(N_FRAMES)) and info["action"] == action.name
    assert np.allclose(info["camera_from_model"], doc["camera_from_model"])
    assert action[rig.INFO_KEY]["frames"] == N_FRAMES


def test_evaluated_joints_equal_the_trackers(tracked, model):
    """Blender's pose-bone heads at sampled frames equal the tracker's joints (track.json, camera
    coordinates, taken into the model frame by its camera_from_model) within 1 mm."""
    _, built, doc = tracked
    arm, sc = built.armature, bpy.context.scene
    errors = []
    for frame in (doc["frames"][0], doc["frames"][N_FRAMES // 2], doc["frames"][-1]):
        sc.frame_set(1 + round(30 * frame["time"]))
        want = camera_to_model(doc, joints_of(doc, frame, model))
        errors.append(1000 * np.abs(world_heads(arm) - want).max())
    print("evaluated joints vs tracker (mm):", np.round(errors, 4))
    assert max(errors) < 1.0


def test_track_points_lie_on_the_tracked_body(tracked, model):
    """The first tracked frame's depth points are in the rig's (the tracker's model) frame."""
    from scipy.spatial import cKDTree

    _, built, doc = tracked
    arm = built.armature
    pts_obj = bpy.data.objects[f"{arm.name} track points"]
    assert pts_obj.get(rig.ROLE_KEY) == "track_points" and rig.rig_armature(pts_obj) == arm
    assert np.allclose(np.array(pts_obj.matrix_world), np.array(arm.matrix_world))
    bpy.context.scene.frame_set(1)
    co = evaluated_vertices(built.mesh, world=False)
    pts = np.empty(3 * len(pts_obj.data.vertices), np.float32)
    pts_obj.data.vertices.foreach_get("co", pts)
    d = cKDTree(co).query(pts.reshape(-1, 3))[0]
    print(f"{len(d)} track points, median distance to the body {1000 * np.median(d):.1f} mm")
    assert len(d) > 300 and np.median(d) < 0.02


def test_tracking_again_replaces_the_motion(tracked, registered, model, sequence):
    """A second run on the same rig leaves one motion action (the new one) and one points object."""
    _, built, _ = tracked
    arm = built.armature
    assert bpy.ops.scan_to_rig.track(sequence=str(sequence), use_posedb=False, add_points=True,
                                     frame_start=101) == {"FINISHED"}
    assert len(bpy.data.actions) == 1 and arm.animation_data.action == bpy.data.actions[0]
    assert bpy.data.actions[0].name == f"{arm.name} track"
    sc = bpy.context.scene
    assert (sc.frame_start, sc.frame_end) == (101, 100 + N_FRAMES)
    assert len([o for o in bpy.data.objects if o.get(rig.ROLE_KEY) == "track_points"]) == 1
    assert rig.rig_info(arm)["motion"]["inputs"]["posedb"] == ""          # None (no database) as an ID property


def test_the_panels_backward_pass_setting_reaches_the_tracker(tracked, registered, model, shape, sequence,
                                                              tmp_path):
    """With the panel's Backward Pass off the operator tracks the forward pass alone, as in real
    time: track.json says no frame was revised and no frame's pose comes from the backward pass
    (the default run's backward pass revised some)."""
    _, _, full = tracked
    assert full["backward_pass"]["frames_revised"] > 0
    assert any(f["hypothesis"] in ("backward", "refined") for f in full["frames"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    new_rig(model, shape, "Forward")
    bpy.context.scene.scan_to_rig.track_backward = False
    out = tmp_path / "forward"
    assert bpy.ops.scan_to_rig.track(sequence=str(sequence), output_dir=str(out)) == {"FINISHED"}
    doc = json.loads((out / "track.json").read_text())
    assert len(doc["frames"]) == N_FRAMES and doc["backward_pass"]["frames_revised"] == 0
    assert not any(f["hypothesis"] in ("backward", "refined") for f in doc["frames"])


def test_the_panels_backward_iterations_reach_the_tracker(tracked, registered, model, shape, sequence, tmp_path):
    """The panel's Backward Iterations (and the operator's) default to the tracker's own and set
    the backward pass's ICP iterations per frame (a quicker pass for a long recording without
    numba)."""
    _, _, full = tracked
    assert full["backward_pass"]["iterations"] == track.TrackerSettings.revisit_iterations
    bpy.ops.wm.read_factory_settings(use_empty=True)
    new_rig(model, shape, "Quick")
    settings = bpy.context.scene.scan_to_rig
    assert settings.track_backward_iterations == track.TrackerSettings.revisit_iterations
    op_default = bpy.ops.scan_to_rig.track.get_rna_type().properties["backward_iterations"].default
    assert op_default == track.TrackerSettings.revisit_iterations            # a script's call without the panel
    settings.track_backward_iterations = 2
    out = tmp_path / "quick"
    assert bpy.ops.scan_to_rig.track(sequence=str(sequence), output_dir=str(out)) == {"FINISHED"}
    doc = json.loads((out / "track.json").read_text())
    assert len(doc["frames"]) == N_FRAMES and doc["backward_pass"]["iterations"] == 2


# --- the interactive path: a worker thread, a modal timer, Esc -----------------------------------

class _StandIns(StandIns):
    def operator(self, job, arm_name, model):
        return self.bind("SCAN_TO_RIG_OT_track", job, ("_apply",), _arm_name=arm_name, _model=model, rig="")


def test_esc_keeps_a_consistent_action_of_the_frames_done(tracked, registered, model, shape, sequence):
    """Esc stops the tracker after the frame it is on; the rig gets one Action with exactly the
    frames tracked so far (every curve, the frame range, the info), and they are the frames an
    uncancelled forward pass gives (the tracker is deterministic; a run stopped in its forward
    pass has no backward pass, which may revise any frame of a whole run)."""
    _, _, full = tracked
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = new_rig(model, shape, "Stopped").armature
    s = bpy.context.scene.scan_to_rig
    s.track_sequence = str(sequence)
    prepared = jobs.prepare_track(jobs.TrackInputs(sequence=str(sequence)), model, shape)
    # the worker is held at its report of the second frame: Esc arrives while it is there
    gate = ProgressGate(at=lambda fraction, message: f"frame 2/{N_FRAMES}" in message)
    ui = _StandIns()
    op = ui.operator(jobs.BackgroundJob(gate.wrap(jobs.run_track), prepared).start(), arm.name, model)
    gate.wait()
    assert op.modal(ui.context, TIMER) == {"RUNNING_MODAL"} and not op._job.done
    assert op.modal(ui.context, ESC) == {"RUNNING_MODAL"}   # the worker finishes its frame first
    assert bpy.data.actions.keys() == []
    gate.release()
    assert op._job.wait(120)
    result = op.modal(ui.context, TIMER)
    assert result == {"FINISHED"} and ui.log[-1][0] == "WARNING" and "cancelled" in ui.log[-1][1]
    assert f"2 of {N_FRAMES} frames" in ui.log[-1][1]
    statuses = [e[1] for e in ui.log if e[0] == "status" and e[1]]
    assert f"frame 2/{N_FRAMES}" in statuses[0] and "Esc to stop" in statuses[0]
    assert any("stopping" in t for t in statuses)
    assert ("progress_end",) in ui.log and ("status", None) in ui.log
    info = rig.rig_info(arm)["motion"]
    n = info["frames"]
    assert n == 2 and info["cancelled"] and info["frame_indices"] == [0, 1]
    action = arm.animation_data.action
    assert len(bpy.data.actions) == 1
    for fc in animation.action_fcurves(action, arm):
        assert np.array_equal(keys(fc)[:, 0], 1 + np.arange(n))
    sc = bpy.context.scene
    assert (sc.frame_start, sc.frame_end) == (1, n) and tuple(action.frame_range) == (1, n)
    sc.frame_set(n)
    forward, _ = track.track_sequence(prepared.model, prepared.shape, prepared.sequence, prepared.posedb,
                                      None, backward=False)
    want = camera_to_model(full, forward[n - 1].joints)
    assert 1000 * np.abs(world_heads(arm) - want).max() < 1.0


def test_esc_during_the_first_frame_keeps_that_frame(registered, model, shape, sequence):
    """The tracker finishes the frame it is on: Esc at once gives a one-frame Action."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = new_rig(model, shape, "Early").armature
    prepared = jobs.prepare_track(jobs.TrackInputs(sequence=str(sequence)), model, shape)
    job = jobs.BackgroundJob(jobs.run_track, prepared)
    job.cancel()
    ui = _StandIns()
    op = ui.operator(job.start(), arm.name, model)
    assert job.wait(120)
    assert op.modal(ui.context, TIMER) == {"FINISHED"} and ui.log[-1][0] == "WARNING"
    assert "1 of 10 frames" in ui.log[-1][1]
    action = arm.animation_data.action
    assert all(len(fc.keyframe_points) == 1 for fc in animation.action_fcurves(action, arm))
    sc = bpy.context.scene
    assert (sc.frame_start, sc.frame_end) == (1, 1) and rig.rig_info(arm)["motion"]["frame_indices"] == [0]


# --- bad inputs --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bad_sequences(sequence, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_track")
    cut = d / "cut"
    shutil.copytree(sequence, cut)
    f = cut / "frame_00003.png"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])          # truncated: seen when reading
    garbled = d / "garbled"
    shutil.copytree(sequence, garbled)
    f = garbled / "frame_00005.png"
    data = bytearray(f.read_bytes())
    i = data.index(b"IDAT") + 8
    data[i:i + 200] = bytes(200)                                     # header and end intact: seen at frame 5
    f.write_bytes(bytes(data))
    (d / "notes.txt").write_text("not a sequence")
    (d / "db.npz").write_bytes(b"not a zip")
    return d


@pytest.mark.parametrize("case, words", [
    ("missing", "not found"), ("cut", "frame_00003.png"),
    ("text", "not a depth sequence"), ("posedb", "db.npz"), ("no_rig", "no personalized rig"),
    ("two_rigs", "select a personalized rig"), ("empty", "no depth sequence given")])
def test_bad_inputs_report_and_leave_the_scene_unchanged(registered, model, shape, sequence, bad_sequences,
                                                         tmp_path, case, words):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if case != "no_rig":
        new_rig(model, shape, "Subject")
    if case == "two_rigs":
        new_rig(model, shape, "Other")
        bpy.ops.mesh.primitive_cube_add()                      # the active object is not a rig
    before = scene_state()
    seq = {"missing": bad_sequences / "nope", "cut": bad_sequences / "cut", "garbled": bad_sequences / "garbled",
           "text": bad_sequences / "notes.txt", "empty": ""}.get(case, sequence)
    extra = {"posedb": {"posedb": str(bad_sequences / "db.npz")}}.get(case, {})
    out = tmp_path / "out"
    with pytest.raises(RuntimeError) as err:                   # bpy.ops raises on an ERROR report
        bpy.ops.scan_to_rig.track(sequence=str(seq), output_dir=str(out), **extra)
    assert words.lower() in str(err.value).lower()
    assert scene_state() == before
    assert not out.exists() or not any(out.iterdir())          # no track.json of a failed run


def test_a_corrupt_frame_is_skipped_and_left_as_a_gap(registered, model, shape, bad_sequences):
    """A frame that cannot be decoded (found only while tracking) is skipped by the tracker: the
    motion has a gap there, and the rig's info says which frame and why."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = new_rig(model, shape, "Gappy").armature
    with pytest.warns(track.TrackWarning, match="frame 5 skipped: .*frame_00005.png"):
        assert bpy.ops.scan_to_rig.track(sequence=str(bad_sequences / "garbled"), use_posedb=False) == {"FINISHED"}
    info = rig.rig_info(arm)["motion"]
    assert info["frame_indices"] == [i for i in range(N_FRAMES) if i != 5]
    assert [s["index"] for s in info["skipped"]] == [5] and "frame_00005.png" in info["skipped"][0]["reason"]
    for fc in animation.action_fcurves(arm.animation_data.action, arm):
        assert np.array_equal(keys(fc)[:, 0], 1 + np.array(info["frame_indices"]))
    assert (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == (1, N_FRAMES)


def test_track_and_export_panels_draw(registered, model, shape):
    panel = repo_module("addon.panel")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = new_rig(model, shape)
    animation.apply_motion(built.armature, model, np.tile(model.zero_pose(), (3, 1)), [0.0, 0.1, 0.2], 10.0)
    bpy.context.view_layer.objects.active = built.mesh          # any of the rig's objects
    drawn = {}
    for cls in (panel.VIEW3D_PT_scan_to_rig_track, panel.VIEW3D_PT_scan_to_rig_export):
        log = []
        cls.draw(types.SimpleNamespace(layout=PanelLayout(log)), bpy.context)
        drawn[cls.bl_label] = log
    assert ("operator", "scan_to_rig.track") in drawn["Track"]
    assert ("prop", "track_sequence") in drawn["Track"] and ("prop", "track_posedb") in drawn["Track"]
    assert ("prop", "track_backward") in drawn["Track"] and ("prop", "track_backward_iterations") in drawn["Track"]
    assert any(e[0] == "label" and e[1].startswith("Motion: ") for e in drawn["Track"])
    assert drawn["Export"] == [("prop", "export_preset"), ("prop", "export_format"), ("prop", "export_path"),
                               ("operator", "scan_to_rig.export")]
    assert panel.VIEW3D_PT_scan_to_rig_export.poll(bpy.context)
