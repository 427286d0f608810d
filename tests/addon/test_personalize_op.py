"""The Personalize operator on a synthetic front/back pair (background mode: it runs synchronously),
its errors on bad input (the scene stays as it was), and the worker-thread job and its cancelling."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core.io.camera import load_intrinsics
from core.io.depth import read_depth, write_depth_png
from core.body.person import load_person
from repo_package import repo_module  # noqa: E402
from support import ProgressGate  # noqa: E402
from ui_standins import ESC, TIMER, StandIns, evaluated_vertices  # noqa: E402

rig = repo_module("addon.rig")
jobs = repo_module("addon.jobs")

KINDS = ("objects", "meshes", "armatures", "collections", "actions", "materials")


def scene_state() -> dict:
    return {k: sorted(getattr(bpy.data, k).keys()) for k in KINDS}


@pytest.fixture(scope="module")
def personalized(registered, pair, tmp_path_factory):
    """One Personalize run (a few seconds), shared by the checks below."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("out")
    t0 = time.perf_counter()
    result = bpy.ops.scan_to_rig.personalize(front=str(pair / "front.png"), back=str(pair / "back.png"),
                                             intrinsics=str(pair / "intrinsics.json"), output_dir=str(out),
                                             name="Subject")
    print(f"personalize operator: {time.perf_counter() - t0:.1f} s")
    return result, out


def test_personalize_builds_the_rig(personalized, model):
    result, out = personalized
    assert result == {"FINISHED"}
    person = load_person(out / "person.json", model)
    doc = json.loads((out / "person.json").read_text())
    coll = bpy.data.collections["Subject"]
    arm = bpy.data.objects["Subject rig"]
    body, points = bpy.data.objects["Subject"], bpy.data.objects["Subject points"]
    assert {o.name for o in coll.objects} == {arm.name, body.name, points.name}
    info = rig.rig_info(arm)
    assert np.allclose(info["shape"], person.shape) and info["model_path"] == ""
    assert info["model_sha256"] == person.model_sha256 and info["view"] == "front"
    assert info["person_json"] == str(out / "person.json")
    # bones: names, count, at the joints of person.json within 1 mm
    assert [b.name for b in arm.data.bones] == list(model.bone_names)
    heads = np.array([b.head_local for b in arm.data.bones])
    want = np.array([doc["joints_rest"][n] for n in model.bone_names])
    assert 1000 * np.abs(heads - want).max() < 1.0
    # the mesh and its groups
    assert len(body.data.vertices) == model.n_vertices
    assert {g.name for g in body.vertex_groups} == set(model.bone_names)
    # posed as in the front image: Blender's posed mesh equals the core's
    front_pose = person.views["front"]["pose"]
    err = 1000 * np.abs(evaluated_vertices(body, world=False) - model.pose(person.shape, front_pose).vertices).max()
    assert err < 1.0
    # the points are the front view's, in the model frame: they lie on the posed body
    pts = np.empty(3 * len(points.data.vertices), np.float32)
    points.data.vertices.foreach_get("co", pts)
    from scipy.spatial import cKDTree

    d = cKDTree(evaluated_vertices(body, world=False)).query(pts.reshape(-1, 3))[0]
    assert len(pts) > 3000 and np.median(d) < 0.02


@pytest.fixture(scope="module")
def bad_images(pair, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    cam = load_intrinsics(pair / "intrinsics.json")
    depth = read_depth(pair / "front.png", cam)
    write_depth_png(d / "small.png", depth[::2, ::2])
    write_depth_png(d / "nobody.png", np.where(depth > 3.0, depth, 0.0))   # the floor only
    # the same person twice, left and right of the image centre: which one is meant?
    mask = (depth > 0) & (depth < 3.2)
    two = np.where(mask, 0.0, depth)
    v, u = np.nonzero(mask)
    for shift in (-170, 170):
        keep = (u + shift >= 0) & (u + shift < depth.shape[1])
        two[v[keep], u[keep] + shift] = depth[v[keep], u[keep]]
    write_depth_png(d / "two.png", two)
    return d


@pytest.mark.parametrize("case, words", [("missing", "not found"), ("small", "320x240"), ("nobody", "nobody"),
                                         ("no_front", "no front"), ("two", "pass the pixel"),
                                         ("two_outside", "outside the 640x480 image")])
def test_bad_inputs_report_and_leave_the_scene_unchanged(registered, pair, bad_images, case, words):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # something in the scene already, which must stay as it is
    bpy.ops.mesh.primitive_cube_add()
    before = scene_state()
    front = {"missing": str(bad_images / "missing.png"), "small": str(bad_images / "small.png"),
             "nobody": str(bad_images / "nobody.png"), "no_front": ""}.get(case, str(bad_images / "two.png"))
    pixel = {"two_outside": {"front_pixel": (700, 100)}}.get(case, {})   # the pixel reaches the core
    with pytest.raises(RuntimeError) as err:                 # bpy.ops raises on an ERROR report
        bpy.ops.scan_to_rig.personalize(front=front, intrinsics=str(pair / "intrinsics.json"), **pixel)
    assert words.lower() in str(err.value).lower()
    if front:
        assert front.split("/")[-1] in str(err.value)        # the message names the file
    assert scene_state() == before


def test_panel_settings_are_the_default_inputs(registered, pair):
    """Without operator arguments the operator reads the panel's settings (Scene.scan_to_rig)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene.scan_to_rig
    s.front = str(pair / "nope.png")
    s.intrinsics = str(pair / "intrinsics.json")
    with pytest.raises(RuntimeError, match="nope.png"):
        bpy.ops.scan_to_rig.personalize()
    s.source = "OBJECT"
    with pytest.raises(RuntimeError, match="select a mesh object"):
        bpy.ops.scan_to_rig.personalize()
    assert scene_state()["objects"] == []


def test_background_job_reports_progress_and_cancels():
    steps = []

    def work(n, progress=None):
        for i in range(n):
            steps.append(i)
            if progress((i + 1) / n, f"step {i + 1}"):
                raise KeyboardInterrupt("cancelled")
        return "done"

    job = jobs.BackgroundJob(work, 5).start()
    assert job.wait(5) and job.result == "done" and job.error is None and not job.cancelled
    assert job.fraction == 1.0 and job.message == "step 5" and steps == [0, 1, 2, 3, 4]
    # cancelled while the worker is held at its third report: it stops there, at that step
    steps.clear()
    gate = ProgressGate(at=lambda fraction, message: message == "step 3")
    job = jobs.BackgroundJob(gate.wrap(work), 10).start()
    assert gate.wait() == (0.3, "step 3") and not job.done and not job.cancel_requested
    assert (job.fraction, job.message) == (0.3, "step 3")
    job.cancel()
    gate.release()
    assert job.wait(5) and job.cancelled and job.result is None and steps == [0, 1, 2]
    assert isinstance(job.error, jobs.Cancelled) and job.message == "step 3"
    failing = jobs.BackgroundJob(lambda progress=None: 1 / 0).start()
    assert failing.wait(5) and isinstance(failing.error, ZeroDivisionError) and not failing.cancelled


def test_a_real_fit_stops_when_cancelled(pair):
    """The personalization job stops at its first progress report once cancelled."""
    inputs = jobs.PersonalizeInputs(front=str(pair / "front.png"), back=str(pair / "back.png"),
                                    intrinsics=str(pair / "intrinsics.json"))
    job = jobs.BackgroundJob(jobs.run_personalize, inputs)
    job.cancel()
    job.start()
    assert job.wait(120) and job.cancelled and job.result is None


def test_a_mesh_object_as_the_scan(registered, model, sampler):
    """The selected mesh object is the scan: a held-out body in the scanning pose, moved and turned in
    the scene; the fit finds its shape and the rig lies on it."""
    from core.body.poses import named_pose

    bpy.ops.wm.read_factory_settings(use_empty=True)
    _, verts = sampler.heldout(12)
    truth = verts[: model.n_vertices]
    posed = model.pose_mesh(truth, named_pose(model, "scan")).vertices
    me = bpy.data.meshes.new("scan")
    me.from_pydata(posed.tolist(), [], model.triangles.tolist())
    obj = bpy.data.objects.new("Scan", me)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (1.0, 2.0, 0.0)
    obj.rotation_euler = (0.0, 0.0, np.radians(60))
    bpy.context.view_layer.objects.active = obj
    t0 = time.perf_counter()
    assert bpy.ops.scan_to_rig.personalize(source="OBJECT", name="Scanned") == {"FINISHED"}
    print(f"personalize from a mesh object: {time.perf_counter() - t0:.1f} s")
    arm = bpy.data.objects["Scanned rig"]
    shape = np.asarray(rig.rig_info(arm)["shape"])
    fit = model.rest_vertices(shape)
    err = 1000 * np.linalg.norm(fit - fit.mean(0) - truth + truth.mean(0), axis=1).mean()
    print(f"rest vertex error {err:.1f} mm")
    assert err < 15.0
    # the rig stands on the scan object, where it is in the scene
    body = bpy.data.objects["Scanned"]
    M = np.array(obj.matrix_world)
    scan_world = posed @ M[:3, :3].T + M[:3, 3]
    Mb = np.array(body.matrix_world)
    from scipy.spatial import cKDTree

    d = cKDTree(evaluated_vertices(body, world=False) @ Mb[:3, :3].T + Mb[:3, 3]).query(scan_world)[0]
    assert np.median(d) < 0.005, np.median(d)
    assert rig.rig_info(arm)["inputs"]["scan"] == "blender object Scan"
    # the scan object itself is untouched, and cannot be taken for a scan once it is a rig
    assert np.allclose(obj.location, (1, 2, 0)) and len(obj.data.vertices) == model.n_vertices
    bpy.context.view_layer.objects.active = bpy.data.objects["Scanned"]
    with pytest.raises(RuntimeError, match="part of a personalized rig"):
        bpy.ops.scan_to_rig.personalize(source="OBJECT")


class _StandIns(StandIns):
    def operator(self, job):
        return self.bind("SCAN_TO_RIG_OT_personalize", job, ("_build",))


def test_interactive_run_progress_esc_and_errors(registered, pair):
    """The UI path: the fit in a worker thread, the modal timer showing its progress, the rig built
    on the main thread at the end; Esc cancels at once; a failed fit reports and builds nothing."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene.scan_to_rig
    s.front, s.back, s.intrinsics, s.name = (str(pair / "front.png"), str(pair / "back.png"),
                                             str(pair / "intrinsics.json"), "Live")
    inputs = jobs.PersonalizeInputs(front=s.front, back=s.back, intrinsics=s.intrinsics)
    # the timer's view of a running fit: the worker is held at its first iteration's report
    gate = ProgressGate(at=lambda fraction, message: "iteration" in message)
    ui = _StandIns()
    op = ui.operator(jobs.BackgroundJob(gate.wrap(jobs.run_personalize), inputs).start())
    gate.wait()
    assert op.modal(ui.context, TIMER) == {"RUNNING_MODAL"}
    assert scene_state()["objects"] == []                  # nothing is built while the fit runs
    statuses = [e[1] for e in ui.log if e[0] == "status" and e[1]]
    assert len(statuses) == 1 and "iteration" in statuses[0] and "Esc to cancel" in statuses[0]
    gate.release()
    assert op._job.wait(120)
    assert op.modal(ui.context, TIMER) == {"FINISHED"} and "Live rig" in bpy.data.objects
    assert ("progress", 100) in ui.log and ("progress_end",) in ui.log and ("status", None) in ui.log
    assert ui.log[-1][0] == "INFO"
    # Esc: cancelled at once, the worker stops at its next progress report, nothing is built
    before = scene_state()
    gate = ProgressGate(at=lambda fraction, message: "iteration" in message)
    ui = _StandIns()
    op = ui.operator(jobs.BackgroundJob(gate.wrap(jobs.run_personalize), inputs).start())
    fraction, _ = gate.wait()
    assert op.modal(ui.context, ESC) == {"CANCELLED"} and ui.log[-1] == ("WARNING", "Personalize: cancelled")
    gate.release()
    assert op._job.wait(120) and op._job.cancelled and isinstance(op._job.error, jobs.Cancelled)
    assert op._job.fraction == fraction < 1.0              # no report after the one that saw the Esc
    assert scene_state() == before
    # a fit that fails in the worker is reported when the timer sees it end
    bad = jobs.PersonalizeInputs(front=str(pair / "front.png"), camera="kinect2")
    ui = _StandIns()
    op = ui.operator(jobs.BackgroundJob(jobs.run_personalize, bad).start())
    op._job.wait(60)
    assert op.modal(ui.context, TIMER) == {"CANCELLED"}
    assert ui.log[-1][0] == "ERROR" and "front.png" in ui.log[-1][1] and "512x424" in ui.log[-1][1]
    assert scene_state() == before


def test_a_point_cloud_view_with_the_auto_camera_uses_a_camera_chosen_from_the_cloud(registered, pair, tmp_path):
    """The Camera setting's default, Auto, leaves the camera to the data: a PLY cloud as the front
    view is rendered with a camera chosen from its points (person.json says "cloud"), not with a
    preset that the user never picked."""
    import json

    import trimesh

    from repo_package import repo_module

    load_intrinsics = repo_module("core.io.camera").load_intrinsics
    read_depth = repo_module("core.io.depth").read_depth
    cam = load_intrinsics(pair / "intrinsics.json")
    depth = read_depth(pair / "front.png", cam)
    ply = tmp_path / "front.ply"
    trimesh.PointCloud(cam.unproject(depth)[depth > 0]).export(ply)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path / "out"
    assert bpy.ops.scan_to_rig.personalize(front=str(ply), output_dir=str(out)) == {"FINISHED"}
    inputs = json.loads((out / "person.json").read_text())["inputs"]
    assert inputs["intrinsics"] is None and inputs["cameras"]["front"]["source"] == "cloud"
