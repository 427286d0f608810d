"""The fit's quality verdict (core.fit.quality): body parts, points off the model by part, the
warnings a user sees, person.json's "quality" object; and the wall seen between a tall person's
legs, which the segmentation once took for the person."""
from __future__ import annotations

import json

import numpy as np
import pytest

from core.body.person import load_person, person_document, write_document
from core.body.poses import abduct_arms, named_pose, perturb, rest_arm_abduction, turn_around
from core.fit import quality as Q
from core.fit.personalize import segmentation_notes
from core.fit.segment import segment_person
from core.io.camera import Camera, transform
from core.io.depth import unproject
from core.synth.pair import synthesize


def test_parts_follow_the_skin_weights(model):
    parts = Q.vertex_parts(model)
    z = model.mean[:, 2]
    head, torso, arms, legs = (np.flatnonzero(parts == Q.PARTS.index(p)) for p in Q.PARTS)
    assert min(len(head), len(torso), len(arms), len(legs)) > 300
    # head above the trunk above the legs; the arms reach out sideways farther than the trunk
    assert np.median(z[head]) > np.median(z[torso]) > np.median(z[legs])
    assert np.percentile(np.abs(model.mean[arms, 0]), 90) > np.percentile(np.abs(model.mean[torso, 0]), 99)


@pytest.fixture(scope="module")
def arms_out(model, sampler):
    """A held-out body with the arms 45 deg out, rendered (Kinect v1 noise, 2.5 m): the person's
    depth points (camera frame), the true posed mesh (camera frame), its rest mesh and pose."""
    _, verts = sampler.heldout(3)
    rest = np.asarray(verts[: model.n_vertices], float)
    pose = model.zero_pose()
    abduct_arms(model, pose, 45.0, 45.0)
    cam = Camera.preset("kinect1")
    r = synthesize(model, rest, pose, None, cam, 2.5, 1.0, "kinect1", np.random.default_rng(0), floor=False)
    v = r["views"]["front"]
    pts = unproject(v["depth"], cam)[(v["labels"] == 1) & (v["depth"] > 0)]
    return pts, v, rest


def test_the_true_body_is_good_and_arms_along_the_body_are_poor(model, arms_out):
    """The rendered body's own posed mesh explains its depth points; the same body with the upper
    arms lowered 35 deg (a fit stuck with the arms along the body) leaves the arms' points off the
    model, and the verdict says so by part."""
    pts, v, rest = arms_out
    parts = Q.vertex_parts(model)
    good = Q.view_quality(pts, v["vertices"], model.triangles, parts)
    # measured: 0.0 % of points off the model, residual median 4.3 mm (noise only)
    assert good["off_model_share"] < 0.02 and good["residual_median_mm"] < 8.0
    assert all(p["off_model_share"] < 0.02 for p in good["parts"].values())
    q = Q.verdict({"front": good})
    assert q["verdict"] == "good" and q["warnings"] == []

    low = np.array(v["pose"])
    down = rest_arm_abduction(model) - 35.0            # abduct_arms turns further by (rest - this)
    abduct_arms(model, low, down, down)                 # both upper arms 35 deg lower: 10 deg out
    T = v["camera_from_model"]
    bad_mesh = transform(T, model.pose_mesh(rest, low).vertices)
    bad = Q.view_quality(pts, bad_mesh, model.triangles, parts)
    arms = bad["parts"]["arms"]
    # measured: arms 59 % off the model (median 62 mm); trunk, head and legs 0 %
    assert arms["off_model_share"] > 0.3 and arms["residual_median_mm"] > 30.0
    assert bad["parts"]["legs"]["off_model_share"] < 0.02 and bad["parts"]["head"]["off_model_share"] < 0.02
    q = Q.verdict({"front": bad})
    assert q["verdict"] == "poor"
    assert any(w.startswith("front, arms: ") and "% of points off the model; check the pose" in w
               for w in q["warnings"]), q["warnings"]


def test_person_json_keeps_the_verdict_and_old_files_read_as_empty(model, tmp_path):
    from core.body.model import DEFAULT_MODEL

    views = {"front": {"pose": model.zero_pose(), "camera_from_model": np.eye(4)}}
    verdict = Q.verdict({"front": {"points": 100, "off_model_share": 0.3, "residual_median_mm": 20.0,
                                   "residual_p90_mm": 60.0, "parts": {}}})
    doc = person_document(model, DEFAULT_MODEL, np.zeros(model.n_components), views, {}, {}, verdict)
    js, _ = write_document(tmp_path / "new", model, doc)
    person = load_person(js, model)
    assert person.quality["verdict"] == "poor" and person.quality["warnings"] == verdict["warnings"]
    assert "quality" not in person.extra
    old = json.loads(js.read_text())
    del old["quality"]                                   # a person.json written before the verdict
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert load_person(tmp_path / "old.json", model).quality == {}


@pytest.fixture(scope="module")
def tall_before_wall(model, sampler):
    """A 2.24 m person 1.6 m from a Kinect v1 (head and feet cut by the image) before a wall 4.7 m
    away: the scene of issue 22, rendered by the project's renderer."""
    _, verts = sampler.heldout(3)
    rest = np.asarray(verts[: model.n_vertices], float)
    z0 = rest[:, 2].min()
    rest = (rest - [0, 0, z0]) * (2.24 / np.ptp(rest[:, 2])) + [0, 0, z0]
    cam = Camera.preset("kinect1")
    rng = np.random.default_rng(0)
    pose = named_pose(model, "scan")
    r = synthesize(model, rest, perturb(pose, model, rng, 0.02), turn_around(perturb(pose, model, rng, 0.03), model),
                   cam, 1.6, 1.0, "kinect1", rng, wall=4.7)
    return r, cam


def test_the_wall_between_a_tall_persons_legs_is_not_taken_for_them(model, tall_before_wall):
    r, cam = tall_before_wall
    for name, v in r["views"].items():
        seg = segment_person(unproject(v["depth"], cam), v["depth"] > 0, cam)
        # the person is ~1.5 m away; the wall seen between the legs, 4.7 m away, was chosen before
        assert seg.distance_m < 2.0, (name, seg.distance_m)
        mask_labels = v["labels"][seg.mask]
        assert np.mean(mask_labels == 1) > 0.95
        assert "top" in seg.cut_sides
        assert len(seg.candidates) == 1                  # the fragment is listed as background


def test_head_cut_in_every_view_warns_that_the_height_is_a_guess(model, tall_before_wall):
    r, cam = tall_before_wall
    segs = {name: segment_person(unproject(v["depth"], cam), v["depth"] > 0, cam) for name, v in r["views"].items()}
    notes = segmentation_notes(model, np.zeros(model.n_components), segs)
    assert len(notes) == 1 and "head is out of view in every image" in notes[0]
    assert Q.verdict({}, notes)["verdict"] == "poor"
    # one view showing the head is enough to measure the height: no note
    class Whole:
        cut_sides = ("bottom",)
    assert segmentation_notes(model, None, {"front": segs["front"], "back": Whole()}) == []


def test_personalize_prints_the_verdicts_warnings(monkeypatch, tmp_path, capsys):
    """The command prints each warning of a poor verdict as one `warning:` line (the job itself is
    replaced: what is checked is the printing of what person.json holds)."""
    from types import SimpleNamespace

    from core.app import cli, pipeline

    warnings = ["front, arms: 31 % of points off the model; check the pose (arms 20-45 deg out)"]
    result = SimpleNamespace(person=SimpleNamespace(quality={"verdict": "poor", "warnings": warnings}),
                             truncated=[], inputs={}, stats={}, person_json=tmp_path / "person.json",
                             rest_obj=tmp_path / "rest.obj", height_m=1.7, residual_median_mm=20.0, seconds=1.0)
    monkeypatch.setattr(pipeline, "personalize_job", lambda request, progress=None: result)
    front = tmp_path / "front.png"
    front.write_bytes(b"")
    assert cli.main(["personalize", "--front", str(front), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr()
    assert f"warning: {warnings[0]}\n" in out.err
    assert json.loads(out.out)["verdict"] == "poor"


def test_the_report_shows_the_verdict(model, tmp_path):
    pytest.importorskip("matplotlib")
    from core.app.report import write_report
    from core.body.model import DEFAULT_MODEL

    views = {"front": {"points": 900, "off_model_share": 0.2, "residual_median_mm": 9.0, "residual_p90_mm": 70.0,
                       "parts": {"arms": {"points": 300, "off_model_share": 0.55, "residual_median_mm": 48.0,
                                          "residual_p90_mm": 90.0, "visible_vertices": 800, "model_off_share": 0.4},
                                 "head": {"points": 0}}}}
    verdict = Q.verdict(views)
    doc = person_document(model, DEFAULT_MODEL, np.zeros(model.n_components), {}, {"seconds": 1.0}, {}, verdict)
    js, _ = write_document(tmp_path / "person", model, doc)
    r = write_report(tmp_path / "report", js, model=model)
    assert r["numbers"]["quality"]["verdict"] == "poor"
    page = r["html"].read_text()
    assert "Fit quality: poor" in page
    assert "front, arms: 55 % of points off the model; check the pose" in page
    assert "<td>arms</td><td>300</td><td>55.0 %</td><td>48.0 / 90.0 mm</td><td>40.0 %</td>" in page
