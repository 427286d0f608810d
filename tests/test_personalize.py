"""Personalization from synthetic front/back depth pairs of held-out bodies, from one view, from a
full scan; the person.json file; and the command's clear errors on bad input."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from core.io.camera import load_intrinsics
from core.io.depth import read_depth, write_depth_png
from core.io.mesh import read_mesh
from core.body.person import load_person, sha256
from core.fit.personalize import personalize_depth, personalize_scan
from core.body.poses import named_pose
from core.synth.pair import synth_command
from support import REPO


def _rest_error_mm(model, shape, truth):
    """Mean vertex error (mm) of the fitted rest mesh after removing the constant offset, which
    depth cannot observe (the root translation absorbs it)."""
    fit = model.rest_vertices(shape)
    fit = fit - fit.mean(0) + truth.mean(0)
    return 1000 * np.linalg.norm(fit - truth, axis=1).mean()


@pytest.fixture(scope="module")
def pairs(model, sampler, tmp_path_factory):
    out = {}
    for name, key, noise, dist in (("clean", 7, "none", 2.6), ("noisy", 8, "kinect1", 2.5)):
        d = tmp_path_factory.mktemp(name)
        synth_command(key, "both", "scan", "kinect1", dist, noise, d, seed=1, model=model, sampler=sampler)
        truth, _ = read_mesh(d / "truth_rest.obj")
        out[name] = (d, truth, json.loads((d / "truth.json").read_text()))
    return out


def _fit(model, d):
    cam = load_intrinsics(d / "intrinsics.json")
    return personalize_depth(model, d / "front.png", d / "back.png", cam)


def test_noise_free_pair_recovers_shape_height_and_joints(model, pairs):
    d, truth, info = pairs["clean"]
    result = _fit(model, d)
    err = _rest_error_mm(model, result.shape, truth)
    height_err = 1000 * abs(model.height(result.shape) - np.ptp(truth[:, 2]))
    # joints of the front view, in camera coordinates, against the truth
    front = result.views[0]
    joints = model.posed_joints(result.shape, result.poses[0]) @ front.cam_from_model[:3, :3].T + front.cam_from_model[:3, 3]
    true_joints = np.array([info["views"]["front"]["joints"][n] for n in model.bone_names])
    joint_err = 1000 * np.linalg.norm(joints - true_joints, axis=1).mean()
    print(f"noise-free: rest vertex error {err:.1f} mm, height error {height_err:.1f} mm, "
          f"front joints {joint_err:.1f} mm, residual {result.stats['residual_median_mm']} mm")
    # measured 5.4 mm, 6.0 mm, 6.4 mm, 1.7 mm (session 17; 5.3, 5.7, 6.3, 1.6 in session 16)
    assert err < 10.5 and height_err < 20.0 and joint_err < 15.0
    assert result.stats["residual_median_mm"] < 3.0


def test_noisy_heldout_pair_meets_a_stated_accuracy(model, pairs):
    d, truth, _ = pairs["noisy"]
    result = _fit(model, d)
    err = _rest_error_mm(model, result.shape, truth)
    print(f"Kinect v1 noise: rest vertex error {err:.1f} mm, residual {result.stats['residual_median_mm']} mm")
    assert err < 11.0                                   # measured 6.1 mm (6.8 before session 17, 7.9 before 15)
    assert result.stats["residual_median_mm"] < 8.0    # measured 5.2 mm
    # far better than guessing the mean body
    assert err < 0.6 * _rest_error_mm(model, np.zeros(model.n_components), truth)


def _region_error_mm(model, shape, truth, bones) -> float:
    """Mean vertex error (mm, offset removed as in `_rest_error_mm`) over the vertices whose
    dominant skin bone's name contains one of `bones`."""
    fit = model.rest_vertices(shape)
    fit = fit - fit.mean(0) + truth.mean(0)
    names = np.array(model.bone_names)[np.asarray(model.weights.argmax(axis=1)).ravel()]
    sel = np.array([any(b in n for b in bones) for n in names])
    return 1000 * np.linalg.norm(fit[sel] - truth[sel], axis=1).mean()


@pytest.mark.slow
def test_depth_defaults_place_the_hands_better_than_the_free_clavicles(model, pairs):
    """The depth fit's clavicle prior and floor band (core/fit/personalize.py DEPTH_EXTRA_SIGMA,
    FLOOR_BAND) against the settings before them, on the noisy held-out pair: with the
    clavicles free the arms' turn makes up for the hands' place in the rest mesh. Both without
    the hands' tip targets (hand_weight 0): those hold the arm's end and take over most of what
    the clavicle prior did (with them, the two settings fit this pair to 6.11 / 5.68 mm, seed 0;
    tests/test_personalize_hands.py checks the tips)."""
    from core.fit.personalize import scan_pose_sigma

    d, truth, _ = pairs["noisy"]
    cam = load_intrinsics(d / "intrinsics.json")
    new = personalize_depth(model, d / "front.png", d / "back.png", cam, hand_weight=0.0)
    old = personalize_depth(model, d / "front.png", d / "back.png", cam, floor_band=0.0,
                            pose_sigma=scan_pose_sigma(model), hand_weight=0.0)
    hands = ("Hand", "Thumb", "Finger")
    e_new, e_old = _rest_error_mm(model, new.shape, truth), _rest_error_mm(model, old.shape, truth)
    h_new, h_old = _region_error_mm(model, new.shape, truth, hands), _region_error_mm(model, old.shape, truth, hands)
    print(f"mean vertex error {e_new:.2f} against {e_old:.2f} mm, hands {h_new:.2f} against {h_old:.2f} mm")
    # measured (fit seeds 0, 1, 2): mean 6.91 / 7.58 / 7.50 against 7.89 / 7.94 / 7.75 mm, hands
    # 9.65 / 11.11 / 10.92 against 11.52 / 12.05 / 12.00 mm; the test runs seed 0. With session 16's
    # last stage (5 x 2 LM steps, both sides): 6.81 against 7.33 mm, hands 9.52 against 10.95; session
    # 17 (hand_weight 0 on both sides): the same
    assert e_new < e_old - 0.4 and h_new < h_old - 1.0
    assert e_new < 7.4


def test_one_view_is_enough_for_a_fit(model, pairs):
    d, truth, _ = pairs["clean"]
    result = personalize_depth(model, d / "front.png", None, load_intrinsics(d / "intrinsics.json"))
    assert len(result.views) == 1 and result.views[0].name == "front"
    assert _rest_error_mm(model, result.shape, truth) < 14.0      # measured 10.1 mm


def test_progress_covers_the_whole_fit_and_cancel_stops_in_the_first_stage(model, pairs):
    """A user watching the progress sees it from the first stage on (the arm-start candidates), the
    fractions never go back and end at 1; asking to stop there stops at once."""
    d, _, _ = pairs["clean"]
    cam = load_intrinsics(d / "intrinsics.json")
    seen = []
    personalize_depth(model, d / "front.png", d / "back.png", cam,
                      progress=lambda f, m: seen.append((f, m)) and False)
    fractions = [f for f, _ in seen]
    assert "initial arms" in seen[0][1] and fractions[0] < 0.2
    assert all(b >= a - 1e-12 for a, b in zip(fractions, fractions[1:])) and abs(fractions[-1] - 1.0) < 1e-9
    calls = []
    with pytest.raises(KeyboardInterrupt):
        personalize_depth(model, d / "front.png", d / "back.png", cam,
                          progress=lambda f, m: calls.append(m) or True)
    assert len(calls) == 1 and "initial arms" in calls[0]          # stopped at the first chance


def test_full_scan_in_another_frame_and_units(model, sampler, tmp_path):
    """A noise-free scan, Y-up, in centimetres, turned and shifted like a scanner's own frame."""
    _, verts = sampler.heldout(9)
    truth = verts[: model.n_vertices]
    posed = model.pose_mesh(truth, named_pose(model, "scan")).vertices
    yaw = np.radians(30)
    R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    y_up = posed[:, [0, 2, 1]] * [1, 1, -1]                    # Z-up model frame -> Y-up
    scan = (y_up @ R.T + [0.4, 0.9, -1.2]) * 100.0              # metres -> centimetres
    path = tmp_path / "scan.ply"
    trimesh.Trimesh(scan, model.triangles, process=False).export(path)
    result = personalize_scan(model, path)
    assert result.stats["scan"]["units_m"] == 0.01 and result.stats["scan"]["up"] == "Y"
    err = _rest_error_mm(model, result.shape, truth)
    oracle = _rest_error_mm(model, model.project(truth), truth)
    print(f"scan: rest vertex error {err:.1f} mm (oracle {oracle:.1f} mm)")
    assert err < 1.5 * oracle + 0.6                  # measured 2.5 mm, oracle 2.0 mm


def test_floor_contacts_hold_the_lowest_sole_vertices_and_stop_penetration(model):
    """One-sided floor terms: every sole vertex below the floor, plus the lowest few of each foot,
    get a plane constraint; sole vertices above the floor (a rolled foot, the arch) are left free."""
    from core.fit.personalize import floor_contacts
    from core.body.poses import sole_vertices

    soles = sole_vertices(model)
    feet = np.sign(model.mean[soles, 0])
    assert set(np.unique(feet)) == {-1.0, 1.0}
    rng = np.random.default_rng(0)
    positions = model.mean[soles] - [0.0, 0.0, model.mean[:, 2].min() - 0.02]  # 2 cm above z = 0 ...
    positions[:, 2] += rng.uniform(0.0, 0.01, len(soles))
    sunk = rng.choice(len(soles), 5, replace=False)
    positions[sunk, 2] -= 0.05                                  # ... except five vertices below it
    floor = np.array([0.0, 0.0, 1.0, 0.0])
    c = floor_contacts(soles, positions, floor, feet, lowest=3)
    lowest = set()
    for f in (-1.0, 1.0):
        idx = np.flatnonzero(feet == f)
        lowest |= set(soles[idx[np.argsort(positions[idx, 2])[:3]]])
    assert set(c.vertex) == set(soles[sunk]) | lowest
    assert np.allclose(c.target[:, 2], 0.0) and np.allclose(c.normal, [0.0, 0.0, 1.0])
    row = {v: i for i, v in enumerate(soles)}
    assert np.allclose(c.target[:, :2], positions[[row[v] for v in c.vertex], :2])


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "core", *args], cwd=REPO, capture_output=True, text=True)


def _main(capsys, *args) -> tuple[int, str]:
    """`python -m core ARGS` in this process (core.app.cli.main): (exit status, stderr). The
    entry point itself is run as a subprocess by the test above."""
    from core.app.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def test_cli_writes_person_json_and_rest_obj(model, pairs, tmp_path):
    d, truth, _ = pairs["clean"]
    out = tmp_path / "out"
    r = _cli("personalize", "--front", str(d / "front.png"), "--back", str(d / "back.png"),
             "--intrinsics", str(d / "intrinsics.json"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "person.json").read_text())
    for key in ("format", "format_version", "model", "shape", "height_m", "joints_rest", "views", "fit"):
        assert key in doc
    assert doc["model"]["sha256"] == sha256(REPO / "core" / "data" / "body_model.npz")
    assert set(doc["views"]) == {"front", "back"} and len(doc["joints_rest"]) == 31
    assert np.asarray(doc["views"]["back"]["camera_from_model"]).shape == (4, 4)
    for key in ("iterations", "seconds", "residual_mean_mm", "residual_median_mm"):
        assert key in doc["fit"]
    person = load_person(out / "person.json", model)
    assert np.allclose(person.shape, doc["shape"])
    rest, _ = read_mesh(out / "rest.obj")
    assert np.allclose(rest, model.rest_vertices(person.shape), atol=1e-5)
    assert abs(doc["height_m"] - np.ptp(truth[:, 2])) < 0.03


def _two_people(depth):
    """The same person twice, left and right of the image centre (the centre sees the floor)."""
    mask = (depth > 0) & (depth < 3.2)
    out = np.where(mask, 0.0, depth)
    v, u = np.nonzero(mask)
    for shift in (-170, 170):
        keep = (u + shift >= 0) & (u + shift < depth.shape[1])
        out[v[keep], u[keep] + shift] = depth[v[keep], u[keep]]
    return out


def test_cli_bad_inputs_give_one_clear_line_and_write_nothing(pairs, tmp_path, capsys):
    d, _, _ = pairs["noisy"]
    intr = str(d / "intrinsics.json")
    depth = read_depth(d / "front.png", load_intrinsics(intr))
    write_depth_png(tmp_path / "empty.png", np.zeros_like(depth))
    floor_only = np.where(depth > 3.0, depth, 0.0)               # the floor and nothing else
    write_depth_png(tmp_path / "nobody.png", floor_only)
    write_depth_png(tmp_path / "two.png", _two_people(depth))
    write_depth_png(tmp_path / "small.png", depth[::2, ::2])
    (tmp_path / "corrupt.png").write_bytes((d / "front.png").read_bytes()[:300])
    cases = {
        "missing.png": "not found",
        "empty.png": "empty depth image",
        "nobody.png": "nobody",
        "two.png": "pixel",
        "small.png": "320x240",
        "corrupt.png": "corrupt.png",
    }
    for name, words in cases.items():
        out = tmp_path / f"out_{name}"
        code, err = _main(capsys, "personalize", "--front", tmp_path / name, "--intrinsics", intr, "--out", out)
        assert code == 2, (name, err)
        last = err.strip().splitlines()[-1]
        assert last.startswith("error:") and name in last and "Traceback" not in err, (name, err)
        assert words.lower() in err.lower(), (name, err)
        assert not (out / "person.json").exists()
    # a pixel on one of the two people makes the same image work
    code, err = _main(capsys, "personalize", "--front", tmp_path / "two.png", "--intrinsics", intr,
                      "--front-pixel", "150", "240", "--out", tmp_path / "out_two_pixel")
    assert code == 0, err
    code, err = _main(capsys, "personalize", "--front", d / "front.png", "--intrinsics", tmp_path / "nope.json",
                      "--out", tmp_path / "o")
    assert code == 2 and "nope.json" in err


@pytest.mark.shared_data
def test_real_kinect_frame_one_view_fit(model):
    """The real Kinect v1 frame (five_people.pcd): the nearest person, seen from the back, fits
    with small residuals both ways (no ground truth exists for this frame)."""
    from core.io.camera import Camera
    from core.io.depth import read_point_cloud
    from core.fit.personalize import personalize, view_from_points
    from core.body.poses import turned_pose
    from support import SHARED_DATA

    path = SHARED_DATA / "real" / "five_people.pcd"
    if not path.exists():
        pytest.skip(f"{path} is absent (the shared data folder is not beside the repo)")
    points, valid = read_point_cloud(path).as_grid()
    pose0 = turned_pose(model, np.pi)
    view, seg, _ = view_from_points(model, points, valid, Camera.preset("kinect1-registered"), "back", pose0,
                                    pixel=(528, 278), far=10.0, source=path)
    assert seg.truncated and "bottom" in seg.cut_sides
    result = personalize(model, [view], [pose0])
    stats = result.stats
    print(f"real frame: residual median {stats['residual_median_mm']} mm, model->data median "
          f"{stats['model_to_data_median_mm']} mm, height {model.height(result.shape):.3f} m, "
          f"arms {stats.get('initial_arm_abduction_deg')} deg")
    # measured 9.6 mm and 7.4 mm (session 17, with the hand tips; 9.7 and 7.4 before)
    assert stats["residual_median_mm"] < 14.0 and stats["model_to_data_median_mm"] < 12.0
    assert 1.5 < model.height(result.shape) < 1.95
