"""addon/batch.py as a plain-Python script (the bpy module): `build` makes the scene from a person.json
and a track.json the core wrote (no fit), `personalize` runs the operators; the .blend opens with
the rig and its action; bad input gives `error: FILE: problem`, exit status 2 and no .blend."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core.body.model import DEFAULT_MODEL
from core.body.person import write_person
from core.track.posedb import load_posedb
from core.synth.sequence import synth_sequence_command
from core.io.sequence import read_sequence
from core.body.poses import named_pose
from core.track.tracker import track_sequence
from core.track.trackfile import write_track
from support import REPO  # noqa: E402
from ui_standins import evaluated_vertices  # noqa: E402

BATCH = REPO / "addon" / "batch.py"
N_FRAMES = 4


def run_batch(*args, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    env.pop("PYTHONPATH", None)                  # the script makes the repository importable itself
    return subprocess.run([sys.executable, str(BATCH), *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def summary(stdout: str) -> dict:
    """The JSON summary: the last top-level {...} block of stdout (exporters log there too)."""
    start = stdout.rindex("\n{") + 1 if not stdout.startswith("{") else 0
    return json.loads(stdout[start:])


@pytest.fixture(scope="module")
def computed(model, tmp_path_factory):
    """What the core computed before: a person.json whose 'front' view is the sequence's first
    frame (pose and camera frame from the tracker), and the track.json of that sequence."""
    d = tmp_path_factory.mktemp("batch")
    rng = np.random.default_rng(9)
    shape = rng.normal(0, 0.8, model.n_components) * np.sqrt(model.variances)
    write_person(d / "body", model, DEFAULT_MODEL, shape, {}, {}, {})
    a, b = named_pose(model, "scan"), named_pose(model, "walk")
    poses = np.array([(1 - w) * a + w * b for w in np.linspace(0.0, 0.2, N_FRAMES)])
    synth_sequence_command(poses=poses, person=d / "body" / "person.json", fps=30, noise="kinect1", width=160,
                           out_dir=d / "seq", model=model, model_path=DEFAULT_MODEL)
    seq = read_sequence(d / "seq")
    frames, tracker = track_sequence(model, shape, seq, load_posedb(None, model))
    write_track(d / "track", model, shape, frames, tracker, seq.fps, {"sequence": str(d / "seq")})
    views = {"front": {"pose": frames[0].pose, "camera_from_model": tracker.cam_from_model}}
    inputs = {"front": str(d / "seq" / "frame_00000.png"), "back": None,
              "intrinsics": str(d / "seq" / "intrinsics.json")}
    write_person(d / "person", model, DEFAULT_MODEL, shape, views, {"residual_median_mm": 1.0}, inputs)
    return d


def _assert_points_on_body(body, points):
    """The depth points object lies on the body mesh as evaluated now: median distance < 2 cm."""
    from scipy.spatial import cKDTree

    co = evaluated_vertices(body, world=False)
    pts = np.empty(3 * len(points.data.vertices), np.float32)
    points.data.vertices.foreach_get("co", pts)
    d = cKDTree(co).query(pts.reshape(-1, 3))[0]
    assert len(d) > 300 and np.median(d) < 0.02


def test_build_makes_a_blend_with_the_rig_and_its_action(computed, model, tmp_path):
    out = tmp_path / "out"
    r = run_batch("build", "--person", computed / "person" / "person.json", "--track-json",
                  computed / "track" / "track.json", "--points-view", "front", "--out", out / "scene.blend",
                  "--export", out / "scene.glb", "--name", "Walker", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = summary(r.stdout)
    assert s["blend"] == str(out / "scene.blend") and s["motion_frames"] == N_FRAMES and s["bones"] == model.n_bones
    assert sorted(p.name for p in out.iterdir()) == ["scene.blend", "scene.glb"]
    # the saved file, opened again
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    arm = bpy.data.objects["Walker rig"]
    info = arm["scan_to_rig"].to_dict()
    assert np.allclose(info["shape"], json.loads((computed / "person" / "person.json").read_text())["shape"])
    assert info["view"] == "front" and info["motion"]["frames"] == N_FRAMES
    assert [b.name for b in arm.data.bones] == list(model.bone_names)
    action = arm.animation_data.action
    assert action is not None and action.name == info["motion"]["action"] and len(bpy.data.actions) == 1
    sc = bpy.context.scene
    assert (sc.frame_start, sc.frame_end, sc.render.fps) == (1, N_FRAMES, 30)
    track = json.loads((computed / "track" / "track.json").read_text())
    Ci = np.linalg.inv(np.asarray(track["camera_from_model"]))
    for k in (0, N_FRAMES - 1):
        sc.frame_set(1 + k)
        cam = np.array([track["frames"][k]["joints"][n] for n in model.bone_names])
        heads = np.array([pb.head for pb in arm.pose.bones])
        assert 1000 * np.abs(heads - (cam @ Ci[:3, :3].T + Ci[:3, 3])).max() < 1.0
    # the front view's depth points (segmented again, no fit) lie on the body at frame 1
    sc.frame_set(1)
    body, points = bpy.data.objects["Walker"], bpy.data.objects["Walker points"]
    _assert_points_on_body(body, points)
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_build_without_a_view_or_track_gives_the_rest_pose(computed, model, tmp_path):
    r = run_batch("build", "--person", computed / "body" / "person.json", "--out", tmp_path / "rest.blend",
                  cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = summary(r.stdout)
    assert s["motion_frames"] == 0 and s["rig"] == "Person rig"


@pytest.fixture(scope="module")
def bad_files(computed, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_batch")
    (d / "other.json").write_text(json.dumps({"format": "something.else", "format_version": 1}))
    doc = json.loads((computed / "track" / "track.json").read_text())
    doc["bone_names"] = doc["bone_names"][::-1]
    (d / "bones.json").write_text(json.dumps(doc))
    return d


@pytest.mark.parametrize("case, file, words", [
    ("missing_person", "missing.json", "person file not found"),
    ("foreign_track", "other.json", "not a scan_to_rig.track file"),
    ("wrong_bones", "bones.json", "bones are not the body model's"),
    ("blend_suffix", "scene.txt", "must end in .blend"),
    ("export_suffix", "scene.obj", "must end in .glb or .fbx"),
    ("no_view", "person.json", "has no view 'side'"),
])
def test_bad_input_exits_2_with_the_file_and_writes_nothing(computed, bad_files, tmp_path, case, file, words):
    out = tmp_path / "out"
    out.mkdir()
    person = computed / "person" / "person.json"
    args = {"missing_person": ["--person", bad_files / "missing.json"],
            "foreign_track": ["--person", person, "--track-json", bad_files / "other.json"],
            "wrong_bones": ["--person", person, "--track-json", bad_files / "bones.json"],
            "blend_suffix": ["--person", person],
            "export_suffix": ["--person", person, "--export", out / "scene.obj"],
            "no_view": ["--person", person, "--view", "side"]}[case]
    blend = out / ("scene.txt" if case == "blend_suffix" else "scene.blend")
    r = run_batch("build", *args, "--out", blend, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and file in last and words in last, last
    assert list(out.iterdir()) == []                    # no .blend, no temporary file


def test_backward_iterations_below_one_are_refused(tmp_path):
    r = run_batch("personalize", "--front", tmp_path / "f.png", "--track", tmp_path / "seq",
                  "--backward-iterations", "0", "--out", tmp_path / "scene.blend", cwd=tmp_path)
    assert r.returncode == 2 and "--backward-iterations: must be at least 1, got 0" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_personalize_command_fits_tracks_and_exports(computed, model, pair, tmp_path):
    """The whole chain through the operators: a synthetic front/back pair, the fit, the sequence
    tracked onto the new rig, an FBX export and the .blend."""
    out = tmp_path / "out"
    r = run_batch("personalize", "--front", pair / "front.png", "--back", pair / "back.png", "--intrinsics",
                  pair / "intrinsics.json", "--person-out", out / "person", "--track", computed / "seq",
                  "--no-posedb", "--no-backward", "--track-out", out / "track", "--out", out / "scene.blend",
                  "--export", out / "scene.fbx", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = summary(r.stdout)
    assert s["motion_frames"] == N_FRAMES and s["exports"] == [str(out / "scene.fbx")]
    assert (out / "person" / "person.json").exists() and (out / "track" / "track.json").exists()
    # --no-backward: the forward pass alone
    assert json.loads((out / "track" / "track.json").read_text())["backward_pass"]["frames_revised"] == 0
    assert (out / "scene.fbx").stat().st_size > 100_000
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    arm = bpy.data.objects["Person rig"]
    info = arm["scan_to_rig"].to_dict()
    assert info["person_json"] == str(out / "person" / "person.json")
    assert info["motion"]["track_json"] == str(out / "track" / "track.json")
    assert len(arm.animation_data.action.layers[0].strips[0].channelbags[0].fcurves[0].keyframe_points) == N_FRAMES
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_points_view_of_a_person_fitted_from_point_clouds(tmp_path):
    """--points-view reads a view the way personalize read it: a .ply cloud, drawn with the
    camera chosen from the cloud, gives the depth points on the fitted body."""
    import trimesh

    from core.app.pipeline import PersonalizeRequest, personalize_job
    from core.io.camera import load_intrinsics
    from core.io.depth import read_depth

    pair = REPO / "sample_scans" / "pair"
    cam = load_intrinsics(pair / "intrinsics.json")
    for name in ("front", "back"):
        depth = read_depth(pair / f"{name}.png", cam)
        trimesh.PointCloud(cam.unproject(depth)[depth > 0]).export(tmp_path / f"{name}.ply")
    personalize_job(PersonalizeRequest(front=tmp_path / "front.ply", back=tmp_path / "back.ply", out=tmp_path / "p"))
    r = run_batch("build", "--person", tmp_path / "p" / "person.json", "--view", "front", "--points-view", "front",
                  "--out", tmp_path / "cloud.blend", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "cloud.blend"))
    body, points = bpy.data.objects["Person"], bpy.data.objects["Person points"]
    _assert_points_on_body(body, points)
    bpy.ops.wm.read_factory_settings(use_empty=True)
