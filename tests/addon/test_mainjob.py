"""The main job (`python -m core main`, what `python3 dev.py main` runs) on sample_scans, end to end:
every output exists, the .blend opens with the rig and its animation, the GLB and FBX re-import."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from PIL import Image

from support import REPO

pytestmark = pytest.mark.slow

CHECK_BLENDER = r"""
import json, sys
import bpy
blend, glb, fbx = sys.argv[1:4]
out = {}
bpy.ops.wm.open_mainfile(filepath=blend)
arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
meshes = [o for o in bpy.data.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
act = arms[0].animation_data.action if arms and arms[0].animation_data else None
out["blend"] = {"armatures": len(arms), "bones": len(arms[0].data.bones) if arms else 0,
                "skinned_meshes": len(meshes), "vertices": len(meshes[0].data.vertices) if meshes else 0,
                "groups": len(meshes[0].vertex_groups) if meshes else 0,
                "points": sum(1 for o in bpy.data.objects if o.type == "MESH" and len(o.data.polygons) == 0
                              and len(o.data.vertices) > 1000),
                "action": act is not None, "frame_range": list(act.frame_range) if act else None,
                "scene_range": [bpy.context.scene.frame_start, bpy.context.scene.frame_end]}
for name, path, op in (("glb", glb, "gltf"), ("fbx", fbx, "fbx")):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if op == "gltf":
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        bpy.ops.import_scene.fbx(filepath=path)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    out[name] = {"armatures": len(arms), "bones": len(arms[0].data.bones) if arms else 0,
                 "vertices": max((len(m.data.vertices) for m in meshes), default=0),
                 "actions": len(bpy.data.actions)}
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def main_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("main") / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "core", "main", "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads(proc.stdout), proc.stderr


def test_main_job_writes_every_output(main_run):
    out, summary, stderr = main_run
    for rel in ("person/person.json", "person/rest.obj", "track/track.json", "track/track.bvh",
                "person.blend", "person.glb", "person.fbx", "report.html", "report.json"):
        assert (out / rel).is_file() and (out / rel).stat().st_size > 0, rel
    # it says where everything went and gives the headline numbers
    assert str(out / "report.html") in stderr and "joint error vs truth" in stderr
    h = summary["headline"]
    assert 1.4 < h["height_m"] < 2.0
    assert h["shape_error_mm"] < 12 and h["tracking_joint_error_mm"] < 25    # measured 7.8 mm and 13.7 mm
    assert summary["track"]["frames"] == 121
    # the fit's quality verdict reaches the main job's summary (the sample pair is a good fit:
    # no warning line)
    assert summary["personalize"]["verdict"] == "good" and "warning:" not in stderr
    # the frame rate is the forward pass's; the offline backward pass's time is given beside it
    assert summary["track"]["backward_seconds"] > 0 and 0 <= summary["track"]["frames_revised"] <= 121
    assert "frames/s (forward pass; backward pass" in stderr
    report = json.loads((out / "report.json").read_text())["tracking"]
    assert report["backward_pass"]["seconds"] == summary["track"]["backward_seconds"]


def test_report_pictures_are_real_images(main_run):
    out, summary, _ = main_run
    html = (out / "report.html").read_text()
    expected = {"fit_front.png": (1000, 600), "fit_back.png": (1000, 600), "body.png": (1200, 600),
                "tracking.png": (1200, 400), "tracking_strip.png": (1200, 400)}
    for name, size in expected.items():
        assert name in html
        with Image.open(out / name) as im:
            assert im.size == size, name
            rgb = im.convert("RGB")
            colours = rgb.getcolors(maxcolors=1 << 20)
            assert colours is not None and len(colours) > 50, name
            extrema = rgb.getextrema()
            assert max(hi - lo for lo, hi in extrema) > 100, name


def test_blend_opens_and_exports_reimport(main_run):
    pytest.importorskip("bpy")
    out, summary, _ = main_run
    proc = subprocess.run([sys.executable, "-c", CHECK_BLENDER, str(out / "person.blend"), str(out / "person.glb"),
                           str(out / "person.fbx")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")][-1]
    r = json.loads(line[len("RESULT "):])
    b = r["blend"]
    assert b["armatures"] == 1 and b["bones"] == 31
    assert b["skinned_meshes"] == 1 and b["vertices"] == 13380 and b["groups"] == 31
    assert b["points"] >= 1                       # the depth points, to compare with the fit
    assert b["action"] and b["scene_range"][1] - b["scene_range"][0] + 1 == summary["track"]["frames"]
    for fmt in ("glb", "fbx"):
        assert r[fmt]["armatures"] == 1 and r[fmt]["bones"] == 31, (fmt, r[fmt])
        assert r[fmt]["vertices"] >= 13380 and r[fmt]["actions"] >= 1, (fmt, r[fmt])
