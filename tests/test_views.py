"""Point clouds as personalize views (core/io/views.py): an unorganized cloud is rendered into a
grid with a camera chosen from it (or the given --intrinsics), an organized one is used as it is."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.app.pipeline import PersonalizeRequest, personalize_job
from core.errors import InputError
from core.io.camera import PRESETS, Camera, load_intrinsics
from core.io.depth import read_depth
from core.io.views import (
    camera_for_cloud,
    camera_record,
    find_input,
    read_view,
    recorded_view_cameras,
    view_cameras,
)
from support import REPO, SHARED_DATA

PAIR = REPO / "sample_scans" / "pair"
INTR = PAIR / "intrinsics.json"
REAL = SHARED_DATA / "real" / "five_people.pcd"

needs_pair = pytest.mark.skipif(not (PAIR / "front.png").exists(), reason="sample_scans/ is missing")


def _pair_points(name: str) -> np.ndarray:
    """The sample pair's depth image `name`, back-projected: (N, 3) camera frame, metres."""
    cam = load_intrinsics(INTR)
    depth = read_depth(PAIR / f"{name}.png", cam)
    return cam.unproject(depth)[depth > 0]


def _write_ply(path, points: np.ndarray):
    import trimesh

    trimesh.PointCloud(points).export(path)
    return path


@pytest.fixture(scope="module")
def cloud_pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cloud_pair")
    return {name: _write_ply(folder / f"{name}.ply", _pair_points(name)) for name in ("front", "back")}


@pytest.fixture(scope="module")
def depth_fit():
    return personalize_job(PersonalizeRequest(front=PAIR / "front.png", back=PAIR / "back.png", intrinsics=INTR))


def _vertex_error_mm(a, b) -> np.ndarray:
    """Per-vertex distance (mm) between the rest bodies of two results."""
    return 1000 * np.linalg.norm(a.model.rest_vertices(a.person.shape) - b.model.rest_vertices(b.person.shape), axis=1)


@needs_pair
def test_cloud_rendered_with_the_depth_camera_gives_the_depth_image_back(cloud_pair):
    cam = load_intrinsics(INTR)
    grid = read_view(cloud_pair["front"], cam, cloud_camera=cam)
    depth = read_depth(PAIR / "front.png", cam)
    assert grid.kind == "cloud"
    assert np.array_equal(grid.valid, depth > 0)
    assert np.allclose(grid.points, cam.unproject(depth), atol=1e-6)


@needs_pair
def test_camera_chosen_from_a_back_projected_cloud_has_its_focal_length(cloud_pair):
    grid = read_view(cloud_pair["front"], load_intrinsics(INTR))
    assert grid.camera.fx == pytest.approx(585.0, rel=1e-3)
    # every point lands in a pixel of its own, none touches the border
    assert grid.valid.sum() == len(_pair_points("front"))
    assert not grid.valid[0].any() and not grid.valid[-1].any()
    assert not grid.valid[:, 0].any() and not grid.valid[:, -1].any()


@needs_pair
def test_unorganized_ply_pair_fits_like_the_depth_images(cloud_pair, depth_fit):
    # with the depth camera given, the cloud is the depth image again: the same fit
    same = personalize_job(PersonalizeRequest(front=cloud_pair["front"], back=cloud_pair["back"], intrinsics=INTR))
    assert _vertex_error_mm(same, depth_fit).max() < 0.5
    # with a camera chosen from the cloud (a larger canvas): measured mean 8.2 mm, max 17.6 mm,
    # height +2.2 mm, residual median 6.22 vs 6.20 mm
    chosen = personalize_job(PersonalizeRequest(front=cloud_pair["front"], back=cloud_pair["back"]))
    err = _vertex_error_mm(chosen, depth_fit)
    assert err.mean() < 12.0 and err.max() < 25.0
    assert abs(chosen.height_m - depth_fit.height_m) < 0.006
    assert abs(chosen.residual_median_mm - depth_fit.residual_median_mm) < 0.5
    assert chosen.truncated == []


@needs_pair
def test_xyz_and_unorganized_pcd_read_as_the_ply(cloud_pair, tmp_path):
    cam = load_intrinsics(INTR)
    points = _pair_points("front")
    np.savetxt(tmp_path / "front.xyz", points, fmt="%.6f")
    ply = read_view(cloud_pair["front"], cam)
    xyz = read_view(tmp_path / "front.xyz", cam)
    assert np.array_equal(ply.valid, xyz.valid) and np.allclose(ply.points, xyz.points, atol=2e-6)
    pypcd4 = pytest.importorskip("pypcd4")
    pypcd4.PointCloud.from_xyz_points(points.astype(np.float32)).save(tmp_path / "front.pcd")
    pcd = read_view(tmp_path / "front.pcd", cam)
    assert pcd.kind == "cloud" and np.array_equal(ply.valid, pcd.valid)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "core", *map(str, args)], cwd=REPO, capture_output=True, text=True)


@pytest.mark.shared_data
def test_real_organized_pcd_personalizes_from_the_command_line(tmp_path):
    pytest.importorskip("pypcd4")
    by_pixel = _cli("personalize", "--front", REAL, "--front-pixel", 528, 278, "--out", tmp_path / "pixel")
    assert by_pixel.returncode == 0, by_pixel.stderr[-2000:]
    assert "cut by the image border" in by_pixel.stderr          # the nearest person's feet
    doc = json.loads(by_pixel.stdout)
    # measured 1.824 m, residual median 13.6 mm (the person is seen from the back, fitted as front)
    assert 1.6 < doc["height_m"] < 1.95 and doc["fit"]["residual_median_mm"] < 16.0
    person = json.loads((tmp_path / "pixel" / "person.json").read_text())
    assert person["inputs"]["front"] == str(REAL)
    # the same person chosen by a point of the cloud
    from core.io.depth import read_point_cloud

    x, y, z = read_point_cloud(REAL).points[278 * 640 + 528]
    by_point = _cli("personalize", "--front", REAL, "--front-point", x, y, z, "--out", tmp_path / "point")
    assert by_point.returncode == 0, by_point.stderr[-2000:]
    assert json.loads(by_point.stdout)["height_m"] == pytest.approx(doc["height_m"], abs=0.01)


def _wall(n_u=300, n_v=200, z=3.0) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(-1.5, 1.5, n_u), np.linspace(-1.0, 1.0, n_v))
    return np.stack([u.ravel(), v.ravel(), np.full(u.size, z)], axis=1)


BAD_CLOUDS = {
    "empty": (lambda p: p.write_text("# no points\n"), "empty point cloud"),
    "too-few-points": (lambda p: np.savetxt(p, _wall()[:500]), "500 points: too few for a view of a person"),
    "behind-the-camera": (lambda p: np.savetxt(p, _wall() * [1, 1, -1]), "in the depth camera's frame"),
    "no-person": (lambda p: np.savetxt(p, _wall()), "nobody in view"),
}


@pytest.mark.parametrize("case", sorted(BAD_CLOUDS))
def test_bad_cloud_gives_one_clear_error_naming_the_file(case, tmp_path):
    write, message = BAD_CLOUDS[case]
    path = tmp_path / f"{case}.xyz"
    write(path)
    out = tmp_path / "out"
    with pytest.raises(InputError, match=message) as e:
        personalize_job(PersonalizeRequest(front=path, out=out))
    assert str(e.value).startswith(f"{path}: ")
    assert not out.exists()


def test_bad_cloud_from_the_command_line(tmp_path):
    path = tmp_path / "few.xyz"
    np.savetxt(path, _wall()[:500])
    run = _cli("personalize", "--front", path, "--out", tmp_path / "out")
    assert run.returncode == 2
    assert run.stderr.strip().splitlines()[-1].startswith(f"error: {path}: 500 points: too few")
    assert not (tmp_path / "out").exists()


def test_chosen_camera_sees_every_point_with_a_margin():
    points = _wall(60, 40)
    cam = camera_for_cloud(points)
    uv = cam.project(points)
    assert (uv[:, 0] > 0.1 * cam.width).all() and (uv[:, 0] < 0.9 * cam.width).all()
    assert (uv[:, 1] > 0.1 * cam.height).all() and (uv[:, 1] < 0.9 * cam.height).all()


@pytest.fixture(scope="module")
def chosen_fit(cloud_pair, tmp_path_factory):
    """The cloud pair personalized with neither --intrinsics nor --camera, written out."""
    out = tmp_path_factory.mktemp("chosen") / "p"
    return personalize_job(PersonalizeRequest(front=cloud_pair["front"], back=cloud_pair["back"], out=out)), out


@needs_pair
def test_report_of_a_person_fitted_from_clouds_reads_the_clouds(chosen_fit, tmp_path):
    """The report segments each view again: a cloud view is read as personalize read it (with the
    camera chosen from the cloud), not refused as an unknown depth image format."""
    from core.app.report import write_report

    fit, person_dir = chosen_fit
    out = write_report(tmp_path / "report", person_dir / "person.json")
    numbers = json.loads(Path(out["json"]).read_text())
    recorded = json.loads((person_dir / "person.json").read_text())["inputs"]["cameras"]
    for name in ("front", "back"):
        view = numbers["views"][name]
        assert view["points"] > 5000
        # the report's residuals are the fit's: measured 5.80 / 6.54 mm against 5.87 / 6.56
        assert abs(view["residual_mm"]["median"] - fit.person.views[name]["residual_median_mm"]) < 0.2
        assert view["camera"] == recorded[name]                     # and it says which camera


@needs_pair
def test_person_json_records_the_camera_chosen_from_the_cloud(chosen_fit, cloud_pair):
    """Not 'preset:kinect1' (the default for depth images, which no view here used): the camera
    each cloud was rendered with, which reads the cloud into the same grid again."""
    fit, person_dir = chosen_fit
    inputs = json.loads((person_dir / "person.json").read_text())["inputs"]
    assert inputs["intrinsics"] is None
    for name in ("front", "back"):
        rec = inputs["cameras"][name]
        chosen = read_view(cloud_pair[name], Camera.preset("kinect2")).camera     # no cloud camera: chosen
        assert rec["source"] == "cloud"
        assert Camera(**{k: v for k, v in rec.items() if k != "source"}) == chosen
        assert rec["fx"] == pytest.approx(585.0, rel=1e-3)         # the back-projection's own focal length


@needs_pair
def test_a_camera_preset_renders_an_unorganized_cloud(cloud_pair, depth_fit, tmp_path):
    """--camera kinect1 (the sample pair's own intrinsics) makes the clouds the depth images again:
    the same fit as from the PNGs, and person.json and the report name the preset."""
    from core.app.report import write_report

    assert view_cameras(None, "kinect2").cloud == Camera.preset("kinect2")
    assert view_cameras().cloud is None and view_cameras().depth == Camera.preset("kinect1")
    fit = personalize_job(PersonalizeRequest(front=cloud_pair["front"], back=cloud_pair["back"], camera="kinect1",
                                             out=tmp_path / "p"))
    assert _vertex_error_mm(fit, depth_fit).max() < 0.5            # chosen from the cloud: mean 8.2 mm
    inputs = json.loads((tmp_path / "p" / "person.json").read_text())["inputs"]
    assert inputs["intrinsics"] == "preset:kinect1"
    assert inputs["cameras"]["front"] == {"source": "preset:kinect1", **PRESETS["kinect1"], "depth_scale": 0.001}
    numbers = json.loads(Path(write_report(tmp_path / "r", tmp_path / "p" / "person.json")["json"]).read_text())
    assert numbers["views"]["back"]["camera"]["source"] == "preset:kinect1"
    assert abs(numbers["views"]["back"]["residual_mm"]["median"] - fit.person.views["back"]["residual_median_mm"]) < 0.2


def test_person_json_cameras_are_read_back_by_one_rule(tmp_path):
    """recorded_view_cameras: the recorded camera for images and clouds alike; person.json files
    without one keep their old meaning (a preset there left clouds to a chosen camera)."""
    cam = Camera(320, 240, 290.0, 290.0, 159.5, 119.5)
    rec = {"cameras": {"front": camera_record(cam, "cloud")}, "intrinsics": "preset:kinect1"}
    got = recorded_view_cameras(rec, "front")
    assert got.depth == cam and got.cloud == cam and got.source(cam) == "cloud"
    old = recorded_view_cameras({"intrinsics": "preset:kinect2"}, "front")
    assert old.depth == Camera.preset("kinect2") and old.cloud is None
    (tmp_path / "cam").mkdir()
    (tmp_path / "cam" / "intr.json").write_text(json.dumps(PRESETS["kinect2"]))
    moved = recorded_view_cameras({"intrinsics": "/elsewhere/intr.json"}, "back", [tmp_path / "cam"])
    assert moved.depth == moved.cloud == Camera.preset("kinect2")
    assert recorded_view_cameras({"intrinsics": "gone.json"}, "back", [tmp_path]) is None
    assert recorded_view_cameras({"intrinsics": "preset:kinect1"}, "front", camera=cam).cloud == cam
    # find_input: as given, relative to a base, or by its name in a base
    assert find_input("cam/intr.json", tmp_path) == tmp_path / "cam" / "intr.json"
    assert find_input("/old/place/intr.json", tmp_path / "cam") == tmp_path / "cam" / "intr.json"
    assert find_input("nothing.json", tmp_path) is None and find_input(None, tmp_path) is None
