"""The hands' tips as fit targets (core/fit/landmarks.py): found where the data's hands end, and
pulling a hand that is held wrong back towards the data."""
from __future__ import annotations

import json

import numpy as np
import pytest

from core.body.poses import abduct_arms
from core.fit import landmarks as L
from core.fit import personalize as P
from core.io.camera import Camera
from core.io.mesh import read_mesh
from core.io.views import read_view
from core.fit.segment import segment_person
from core.io.camera import load_intrinsics
from core.synth.pair import synth_command


@pytest.fixture(scope="module")
def front(model, sampler, tmp_path_factory):
    """A noisy Kinect v1 front view of a held-out body in the true model frame, its true rest
    mesh and true pose."""
    d = tmp_path_factory.mktemp("hands")
    synth_command(9, "front", "scan", "kinect1", 2.4, "kinect1", d, seed=2, model=model, sampler=sampler)
    truth = json.loads((d / "truth.json").read_text())["views"]["front"]
    camera = Camera.preset("kinect1")
    grid = read_view(d / "front.png", camera, None)
    seg = segment_person(grid.points, grid.valid, grid.camera, source=d)
    pose = np.asarray(truth["pose"])
    view, _ = P.view_from_segmentation(model, seg, grid.camera, "front", pose,
                                       frame=np.asarray(truth["camera_from_model"]))
    rest, _ = read_mesh(d / "truth_rest.obj")
    return view, rest, pose


def _tips(model, view, rest, pose):
    """Per hand (rest x sign -1, +1): the across-ray offset (3,) m of the terms in one view."""
    posed = model.pose_mesh(rest, pose)
    V = posed.vertices
    vis = P.visible_vertices(model, V, P.mesh_normals(model, V), view)
    ht = L.hand_tip_terms(model, model.project(rest), posed, vis, view, {})
    assert ht is not None
    out = {}
    for s in (-1, 1):
        rows = np.flatnonzero(np.sign(model.mean[ht.vertex, 0]) == s)
        if len(rows):
            out[s] = ht.target[rows[0]] - V[ht.vertex[rows[0]]]
            # two rows per vertex, across the ray: the normals are orthonormal, neither along the ray
            ray = ht.target[rows[0]] - view.camera_centre
            assert abs(ht.normal[rows[0]] @ ray) < 0.05 * np.linalg.norm(ray)
    return out


def test_hand_tips_are_found_where_the_data_hands_end(model, front):
    view, rest, pose = front
    off = _tips(model, view, rest, pose)
    assert set(off) == {-1, 1}                      # both hands seen from the front
    err = [1000 * np.linalg.norm(o) for o in off.values()]
    print(f"hand tip offsets at the truth: {err[0]:.1f}, {err[1]:.1f} mm")
    # measured 10-20 mm at the truth on bench bodies (9.5 mm rms across the ray, 6 bodies x 2 views)
    assert max(err) < 35.0


def test_hand_tip_terms_pull_a_hand_held_wrong_back_to_the_data(model, front):
    """Arms posed 12 deg higher than the truth: each offset points from the model's hand back to
    the data's, and is larger than at the truth."""
    view, rest, pose = front
    at_truth = _tips(model, view, rest, pose)
    from core.body.poses import rest_arm_abduction

    raised = np.array(pose, float)
    base = rest_arm_abduction(model)            # abduct_arms turns by (rest - given): 12 deg further out
    abduct_arms(model, raised, base + 12.0, base + 12.0)
    V_true = model.pose_mesh(rest, pose).vertices
    V_up = model.pose_mesh(rest, raised).vertices
    off = _tips(model, view, rest, raised)
    assert set(off) == {-1, 1}
    for s, o in off.items():
        tips = np.flatnonzero((np.sign(model.mean[:, 0]) == s) & (L.mesh_geodesic(model) > 0.8))
        moved = (V_true[tips] - V_up[tips]).mean(0)          # where the hand should go back to
        cos = o @ moved / (np.linalg.norm(o) * np.linalg.norm(moved))
        print(f"side {s}: offset {1000 * np.linalg.norm(o):.0f} mm, cos to the way back {cos:.2f}")
        assert np.linalg.norm(o) > np.linalg.norm(at_truth[s]) + 0.02 and cos > 0.7


@pytest.mark.slow
def test_hand_tips_place_the_hands_in_the_rest_mesh(model, sampler, tmp_path):
    """A noisy held-out pair fitted with the hands' tip targets (the default) and without
    (hand_weight 0): the tips fix the arm's length, which the surface pairs leave to trade against
    the shoulder and elbow angles."""
    synth_command(8, "both", "scan", "kinect1", 2.5, "kinect1", tmp_path, seed=1, model=model, sampler=sampler)
    truth, _ = read_mesh(tmp_path / "truth_rest.obj")
    cam = load_intrinsics(tmp_path / "intrinsics.json")
    names = np.array(model.bone_names)[np.asarray(model.weights.argmax(axis=1)).ravel()]
    hands = np.array([any(b in n for b in ("Hand", "Thumb", "Finger")) for n in names])

    def errors(shape):
        fit = model.rest_vertices(shape)
        e = 1000 * np.linalg.norm(fit - fit.mean(0) + truth.mean(0) - truth, axis=1)
        return e.mean(), e[hands].mean()

    with_tips = P.personalize_depth(model, tmp_path / "front.png", tmp_path / "back.png", cam)
    without = P.personalize_depth(model, tmp_path / "front.png", tmp_path / "back.png", cam, hand_weight=0.0)
    (e1, h1), (e0, h0) = errors(with_tips.shape), errors(without.shape)
    print(f"mean vertex error {e1:.2f} against {e0:.2f} mm, hands {h1:.2f} against {h0:.2f} mm")
    # measured (fit seeds 0 / 1 / 2): mean 6.11 / 5.92 / 5.75 against 6.81 / 7.39 / 7.11 mm, hands
    # 5.76 / 5.30 / 5.55 against 9.52 / 10.40 / 10.56 mm; the test runs seed 0
    assert e1 < e0 - 0.3 and h1 < h0 - 2.0
    assert with_tips.quality["verdict"] == "good"


def test_a_hand_cut_by_the_image_border_gives_no_target(model, front):
    """The image cut through one hand (a narrower image ending just past that wrist): that hand
    has no tip target, since its data extremum is where the image ends; the other hand keeps its."""
    import dataclasses

    from core.io.camera import transform

    view, rest, pose = front
    joints = model.posed_joints(model.project(rest), pose)
    wrists = {s: joints[model.bone_index(h)] for s, h in ((1, "LeftHand"), (-1, "RightHand"))}
    u = {s: float(view.camera.project(transform(view.cam_from_model, w[None]))[0, 0]) for s, w in wrists.items()}
    cut_side = max(u, key=u.get)                            # the hand at the larger u
    width = int(u[cut_side]) + 6
    camera = dataclasses.replace(view.camera, width=width)
    uv = camera.project(transform(view.cam_from_model, view.points))
    keep = uv[:, 0] < width - 0.5
    cut = P.ViewData("front", view.points[keep], view.normals[keep], view.cam_from_model, camera, view.floor)
    off = _tips(model, cut, rest, pose)
    print(f"cut at u = {width} (wrist at {u[cut_side]:.0f}): hands with targets {sorted(off)}")
    assert -cut_side in off and cut_side not in off
