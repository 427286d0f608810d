"""The visual report on a tiny synthetic case: a depth pair of a held-out body with the person set
to its true shape and poses, a short rendered sequence of the project's motion, and track.json
files written by core.track.tracker.write_track from the true poses (one moved 2 cm sideways). The
pictures must be real images of the expected size, the HTML must reference only files that
exist, and the numbers must be the ones the inputs imply."""
from __future__ import annotations

import json
import re
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from core.io.camera import Camera, transform
from core.errors import InputError
from core.track.trackfile import read_track
from core.app.report import (
    BODY_SIZE,
    DPI,
    FIT_SIZE,
    STRIP_SIZE,
    TRACK_SIZE,
    tracking_errors,
    write_report,
)

KEY = 3
SHIFT = 0.02        # m: the "tracked" poses are the true ones moved this far along the model's x


def _track(path, model, shape, truth, shift: float, sequence):
    from core.track.trackfile import TrackFrame, write_track

    T = truth["camera_from_model"]
    frames = []
    for i, pose in enumerate(truth["poses"]):
        p = pose.copy()
        p[0] += shift
        frames.append(TrackFrame(i, i / truth["fps"], p, transform(T, model.posed_joints(shape, p)),
                                 0.012, "previous", 0.2 + 0.01 * i))
    tracker = SimpleNamespace(cam_from_model=T, skipped=[], revised=0, backward_seconds=0.0, smoothed=0.0,
                              backward_iterations=0)
    js, _ = write_track(path, model, shape, frames, tracker, truth["fps"], {"sequence": str(sequence)})
    return js


@pytest.fixture(scope="module")
def case(model, sampler, tmp_path_factory):
    from core.body.model import DEFAULT_MODEL
    from core.body.motions import project_motion
    from core.body.person import write_person
    from core.synth.sequence import render_sequence
    from core.io.sequence import read_truth
    from core.synth.pair import synth_command

    d = tmp_path_factory.mktemp("report")
    synth_command(KEY, "both", "scan", "kinect1", 2.8, "kinect1", d / "pair", seed=0, model=model, sampler=sampler)
    truth = json.loads((d / "pair" / "truth.json").read_text())
    shape = np.array(truth["shape"])
    views = {v: {"pose": np.array(truth["views"][v]["pose"]),
                 "camera_from_model": np.array(truth["views"][v]["camera_from_model"])} for v in ("front", "back")}
    stats = {"seconds": 1.25, "residual_mean_mm": 5.0, "residual_median_mm": 4.0}
    inputs = {"front": str(d / "pair" / "front.png"), "back": str(d / "pair" / "back.png"),
              "intrinsics": str(d / "pair" / "intrinsics.json")}
    person, _ = write_person(d / "person", model, DEFAULT_MODEL, shape, views, stats, inputs)
    bare, _ = write_person(d / "bare", model, DEFAULT_MODEL, shape, {}, {"seconds": 2.0}, {})
    _, verts = sampler.heldout(KEY)
    rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
    poses = project_motion(model)[::15]                 # 9 frames over the whole motion
    render_sequence(model, rest, poses, Camera.preset("kinect1").resized(320, 240), d / "seq", noise="kinect1")
    st = read_truth(d / "seq")
    return SimpleNamespace(dir=d, person=person, bare=bare, shape=shape, truth=d / "pair" / "truth.json",
                           seq=d / "seq", seq_truth=st,
                           track=_track(d / "track_shifted", model, shape, st, SHIFT, d / "seq"),
                           track_exact=_track(d / "track_exact", model, shape, st, 0.0, d / "seq"))


def _check_picture(path, size_inches):
    img = Image.open(path)
    img.load()
    assert img.format == "PNG"
    assert img.size == (round(size_inches[0] * DPI), round(size_inches[1] * DPI)), path.name
    a = np.asarray(img.convert("RGB"), dtype=np.float64)
    assert a.std() > 15.0, f"{path.name} looks blank"
    colours = np.unique(a.reshape(-1, 3)[::7], axis=0)
    assert len(colours) > 200, f"{path.name} has only {len(colours)} colours"


def _check_html(result):
    page = result["html"].read_text()
    srcs = re.findall(r'src="([^"]+)"', page)
    assert srcs and all((result["html"].parent / s).is_file() for s in srcs)
    assert sorted(srcs) == sorted(p.name for p in result["pictures"].values())
    assert "http" not in page and "<script" not in page          # readable offline, nothing fetched
    return page


def test_full_report(model, case, tmp_path):
    out = tmp_path / "out"
    r = write_report(out, case.person, model=model, truth=case.truth, track=case.track)
    assert set(r["pictures"]) == {"body", "fit_front", "fit_back", "tracking", "tracking_strip"}
    sizes = {"body": BODY_SIZE, "fit_front": FIT_SIZE, "fit_back": FIT_SIZE, "tracking": TRACK_SIZE,
             "tracking_strip": STRIP_SIZE}
    for name, path in r["pictures"].items():
        assert path.parent == out
        _check_picture(path, sizes[name])
    page = _check_html(r)
    n = r["numbers"]
    assert json.loads((out / "report.json").read_text()) == n
    # the person is the truth's own shape in the true poses: the depth points lie on its surface
    # up to the sensor noise, and its joints are the true ones up to the shape space's reach
    for view in ("front", "back"):
        v = n["views"][view]
        assert v["points"] > 5000
        assert v["residual_mm"]["median"] < 8.0
        assert v["joint_error_mm"]["mean"] < 8.0
    s = n["shape_vs_truth"]
    assert s["vertex_mean_mm"] == pytest.approx(s["oracle_mean_mm"], abs=0.02) and s["vertex_mean_mm"] < 6.0
    assert abs(s["height_error_mm"]) < 10.0
    # the "tracked" joints are the true ones moved 2 cm sideways
    t = n["tracking"]
    assert t["frames"] == len(case.seq_truth["poses"])
    assert 1000 * SHIFT - 3.0 < t["joint_error_mm"]["mean"] < 1000 * SHIFT + 3.0
    assert t["frames_per_second"] == pytest.approx(t["frames"] / sum(0.2 + 0.01 * i for i in range(t["frames"])), rel=1e-2)
    assert n["measurements_cm"]["height"] == pytest.approx(100 * model.height(case.shape), abs=0.05)
    assert set(n["truth_measurements_cm"]) == set(n["measurements_cm"])
    assert "hip circumference" in page and "frames/s" in page and "1.25 s" in page      # the fit time


def test_exact_track_has_small_error(model, case):
    track = read_track(case.track_exact)
    err = tracking_errors(track, case.seq_truth, track.bone_names)
    assert err["per_joint"].shape == (len(case.seq_truth["poses"]), model.n_bones)
    # only the difference between the true mesh and its projection on the shape space remains
    assert err["mean"].max() < 6.0
    shifted = tracking_errors(read_track(case.track), case.seq_truth, track.bone_names)
    assert np.all(shifted["mean"] > err["mean"] + 10.0)


def test_report_with_only_a_person_and_with_a_track_without_truth(model, case, tmp_path):
    r = write_report(tmp_path / "only", case.bare, model=model)
    assert set(r["pictures"]) == {"body"}
    _check_picture(r["pictures"]["body"], BODY_SIZE)
    _check_html(r)
    assert r["numbers"]["views"] == {} and "tracking" not in r["numbers"]
    # a sequence without truth.json: the tracking pictures show the fit score instead of errors
    seq = tmp_path / "seq"
    shutil.copytree(case.seq, seq)
    (seq / "truth.json").unlink()
    r = write_report(tmp_path / "tracked", case.bare, model=model, track=case.track, sequence=seq)
    assert set(r["pictures"]) == {"body", "tracking", "tracking_strip"}
    _check_picture(r["pictures"]["tracking"], TRACK_SIZE)
    _check_picture(r["pictures"]["tracking_strip"], STRIP_SIZE)
    _check_html(r)
    assert "joint_error_mm" not in r["numbers"]["tracking"]


def test_bad_inputs_name_the_file(model, case, tmp_path):
    bad = tmp_path / "track.json"
    bad.write_text('{"format": "scan_to_rig.track", "format_version": 1, "frames": []}')
    with pytest.raises(InputError, match="track.json"):
        write_report(tmp_path / "o1", case.bare, model=model, track=bad)
    assert not (tmp_path / "o1").exists()          # inputs are checked before anything is written
    with pytest.raises(InputError, match="no view 'side'"):
        write_report(tmp_path / "o2", case.bare, model=model, depth={"side": case.dir / "pair" / "front.png"},
                     camera=case.dir / "pair" / "intrinsics.json")
