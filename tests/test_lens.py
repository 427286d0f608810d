"""Lens distortion in `core.io.camera`: points projected through a distorted lens unproject back to
themselves; the per-pixel ray table is the inverse of the lens model; a depth image recorded
through a lens resamples into the pinhole image of the same scene without blending surfaces at
depth edges; intrinsics JSON files carry the model and refuse a bad one."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from core.errors import InputError
from core.io.camera import Camera, load_intrinsics, undistort_depth

# Two Azure Kinect depth calibrations as printed from units' calibration.json (normalised
# ModelParameters: k1..k6 then p2, p1), put in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6).
AZURE_A = (6.0841460, 4.3754911, -5.5295703e-5, 6.5029337e-5, 0.2361860, 6.4087334, 6.4182959, 1.2202921)
AZURE_B = (0.5479398, -0.0209714, 2.0557534e-5, -7.2104158e-5, -0.0026522, 0.8896791, 0.0861302, -0.0139104)
WFOV = dict(width=1024, height=1024, fx=503.93, fy=503.98, cx=524.06, cy=505.88)
NFOV = dict(width=640, height=576, fx=503.93, fy=503.98, cx=332.06, cy=325.88)


def _lenses():
    yield Camera(**WFOV, distortion="brown-conrady", coeffs=AZURE_A, max_radius=1.74)
    yield Camera(**NFOV, distortion="brown-conrady", coeffs=AZURE_B, max_radius=1.74)
    # a RealSense-style lens (librealsense's modified Brown-Conrady), strong barrel
    yield Camera(640, 480, 384.2, 384.2, 319.5, 236.4, distortion="modified-brown-conrady",
                 coeffs=(-0.25, 0.07, 1e-3, -8e-4, -0.01))


@pytest.mark.parametrize("cam", list(_lenses()), ids=["azure-wfov-a", "azure-nfov-b", "realsense"])
def test_points_round_trip_through_the_lens(cam):
    rng = np.random.default_rng(3)
    z = rng.uniform(0.5, 4.0, 20000)
    xy = rng.uniform(-1.2, 1.2, (20000, 2))
    points = np.c_[xy * z[:, None], z]
    uv = cam.project(points)
    inside = (uv[:, 0] > -0.5) & (uv[:, 0] < cam.width - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < cam.height - 0.5)
    inside &= np.hypot(*xy.T) < (cam.max_radius or np.inf)
    assert inside.sum() > 1000
    back = cam.unproject_pixels(uv[inside], z[inside])
    err = np.linalg.norm(back - points[inside], axis=1)
    assert np.all(np.isfinite(err))
    assert err.max() < 1e-4              # 0.1 mm; measured 1.3e-11 m
    # the lens matters: read as a pinhole camera the same pixels are far off at the borders
    flat = cam.pinhole().unproject_pixels(uv[inside], z[inside])
    assert np.linalg.norm(flat - points[inside], axis=1).max() > 0.05


@pytest.mark.parametrize("cam", list(_lenses())[1:], ids=["azure-nfov-b", "realsense"])
def test_the_ray_table_is_the_lens_inverse_at_every_pixel(cam):
    rays = cam.rays()
    assert rays.shape == (cam.height, cam.width, 2) and np.isfinite(rays).all()
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    uv = np.stack([u, v], axis=-1).reshape(-1, 2).astype(float)
    again = cam.project(np.c_[rays.reshape(-1, 2), np.ones(u.size)])
    assert np.abs(again - uv).max() < 1e-6              # pixels; measured 5e-10
    # unproject goes through the table: a depth image of a plane gives points on the plane
    n, d = np.array([0.2, -0.1, 1.0]), 2.0               # n . P = d
    z = d / (rays.reshape(-1, 2) @ n[:2] + n[2])
    points = cam.unproject(z.reshape(cam.height, cam.width))
    assert np.abs(points.reshape(-1, 3) @ n - d).max() < 1e-9


def _through_lens(cam: Camera, scene) -> np.ndarray:
    """The depth image (H, W) m a lens records of `scene(x, y) -> z` (ideal normalised rays)."""
    rays = cam.rays()
    return scene(rays[..., 0], rays[..., 1])


@pytest.mark.parametrize("cam", list(_lenses())[1:], ids=["azure-nfov-b", "realsense"])
def test_a_recorded_image_resamples_into_the_pinhole_image(cam):
    n, d = np.array([0.3, 0.2, 1.0]), 2.5
    raw = _through_lens(cam, lambda x, y: d / (n[0] * x + n[1] * y + n[2]))
    ideal = undistort_depth(cam, raw)
    pin = cam.pinhole()
    points = pin.unproject(ideal)
    valid = ideal > 0
    assert valid.mean() > 0.9                      # the corners of the ideal image may see past the raw one
    off = np.abs(points[valid] @ n - d)
    assert off.max() < 1e-4                        # 0.1 mm from the plane; measured 1.1e-5 m (bilinear)
    # without the resampling, the raw image read as pinhole bends the plane
    bent = pin.unproject(raw)
    assert np.abs(bent[raw > 0] @ n - d).max() > 0.02


def test_depth_edges_are_not_blended():
    cam = list(_lenses())[1]
    raw = _through_lens(cam, lambda x, y: np.where(x < 0.05, 1.0, 2.0))    # a step edge, 1 m before 2 m
    ideal = undistort_depth(cam, raw)
    values = np.unique(ideal[ideal > 0])
    np.testing.assert_array_equal(values, [1.0, 2.0])     # no point in the air between the two
    # pixels without a reading stay without one, and do not pull their neighbours to 0
    holes = raw.copy()
    holes[::7, ::5] = 0
    ideal = undistort_depth(cam, holes)
    assert set(np.unique(ideal)) <= {0.0, 1.0, 2.0}
    assert (ideal == 0).mean() < 0.2


def test_resized_keeps_the_lens_and_pinhole_drops_it():
    cam = list(_lenses())[1]
    half = cam.resized(320, 288)
    assert (half.distortion, half.coeffs, half.max_radius) == (cam.distortion, cam.coeffs, cam.max_radius)
    assert not cam.pinhole().distorted and cam.pinhole().fx == cam.fx
    assert not replace(cam, coeffs=(0.0,) * 8).distorted


def test_intrinsics_json_carries_the_lens(tmp_path):
    cam = list(_lenses())[1]
    path = tmp_path / "intrinsics.json"
    path.write_text(cam.to_json())
    assert load_intrinsics(path) == cam
    pin = tmp_path / "pinhole.json"
    pin.write_text(cam.pinhole().to_json())
    assert "distortion" not in json.loads(pin.read_text())          # pinhole files as before
    for bad, message in ((dict(distortion="fisheye"), "distortion model 'fisheye'"),
                         (dict(coeffs=[0.1, 0.2, 0.3]), "takes 4 or 5 or 8 coefficients, got 3"),
                         (dict(coeffs=[0.1, "x", 0, 0]), "'coeffs' must be a list of finite numbers"),
                         (dict(max_radius=-1), "'max_radius' must be a number >= 0")):
        doc = {**json.loads(cam.to_json()), **bad}
        path.write_text(json.dumps(doc))
        with pytest.raises(InputError, match=message) as e:
            load_intrinsics(path)
        assert e.value.path == str(path)


def test_a_depth_view_read_through_a_lens_is_its_pinhole_view(tmp_path):
    """personalize's views: a depth image with a distorted camera becomes the pinhole grid the
    segmentation walks, and person.json's record of it (the pinhole camera and the intrinsics
    file) reads it with the lens again."""
    from core.io.views import camera_record, read_view, recorded_view_cameras, view_cameras

    cam = list(_lenses())[2]
    n, d = np.array([0.1, -0.2, 1.0]), 2.0
    raw = _through_lens(cam, lambda x, y: d / (n[0] * x + n[1] * y + n[2]))
    np.save(tmp_path / "front.npy", raw)
    intr = tmp_path / "lens.json"
    intr.write_text(cam.to_json())
    cams = view_cameras(intr)
    view = read_view(tmp_path / "front.npy", cams.depth)
    assert view.camera == cam.pinhole() and view.kind == "depth"
    assert np.abs(view.points[view.valid] @ n - d).max() < 1e-4     # measured 2.8e-6 m
    assert cams.source(view.camera) == str(intr)
    record = camera_record(view.camera, cams.source(view.camera))
    again = recorded_view_cameras({"cameras": {"front": record}}, "front")
    assert again.depth == cam
