"""Synthetic depth: the rasterizer against analytic scenes and brute-force ray casting, the sensor
noise statistics, named poses, and the `synth` command's files."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.io.camera import Camera, camera_from_model, load_intrinsics, transform
from core.errors import InputError
from core.synth.noise import NOISE_MODELS, add_kinect_noise, disparity_step, noise_sigma
from core.synth.raster import face_normals, incidence_angles, render_depth, ray_directions
from core.synth.pair import grid_mesh, synth_command, synthesize, write_synth
from core.body.poses import POSE_NAMES, named_pose, perturb, rest_arm_abduction, turn_around

CAM = Camera.preset("kinect1")


def _rot_y(deg):
    t = math.radians(deg)
    return np.array([[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]])


def _plane(z, tilt_deg=0.0, half=1.5, n=24):
    """A square plane in camera coordinates through (0, 0, z), facing the camera, turned by
    tilt_deg about the camera's y axis; tessellated so no piece reaches behind the camera."""
    v, t = grid_mesh([-half, half, 0], [2 * half, 0, 0], [0, -2 * half, 0], n, n)   # normal -z
    return v @ _rot_y(tilt_deg).T + [0, 0, z], t


def _brute_force_depth(vertices, triangles, direction):
    """Nearest hit (z, triangle) of the ray from the origin along `direction` (Moller-Trumbore)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = -a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not hit.any():
        return 0.0, -1
    k = np.flatnonzero(hit)[np.argmin(t[hit])]
    return float(t[k] * direction[2]), int(k)


# --- rasterizer ------------------------------------------------------------------------------

def test_fronto_parallel_plane_has_exact_depth_and_footprint():
    v = np.array([[-0.3, -0.2, 2.0], [0.5, -0.2, 2.0], [0.5, 0.4, 2.0], [-0.3, 0.4, 2.0]])
    t = np.array([[0, 2, 1], [0, 3, 2]])          # counter-clockwise seen from the camera
    depth, face = render_depth(v, t, CAM)
    hit = depth > 0
    assert np.allclose(depth[hit], 2.0, atol=1e-12)
    assert set(np.unique(face[hit])) == {0, 1} and np.all(face[~hit] == -1)
    u0, u1 = CAM.cx + CAM.fx * np.array([-0.3, 0.5]) / 2.0
    v0, v1 = CAM.cy + CAM.fy * np.array([-0.2, 0.4]) / 2.0
    cols, rows = np.arange(CAM.width), np.arange(CAM.height)
    expect = ((cols >= u0) & (cols <= u1))[None, :] & ((rows >= v0) & (rows <= v1))[:, None]
    assert np.array_equal(hit, expect)
    # seen from behind, the same quad is a back face
    back, _ = render_depth(v, t[:, ::-1], CAM)
    assert not back.any()
    assert np.array_equal(render_depth(v, t[:, ::-1], CAM, cull_back=False)[0], depth)


def test_tilted_plane_depth_is_perspective_correct():
    """Two big triangles of the plane z = 2 + 0.5 x: depth must follow the plane, not the
    screen-space interpolation of z."""
    v = np.array([[x, y, 2.0 + 0.5 * x] for x, y in [(-1, -1), (1, -1), (1, 1), (-1, 1)]], float)
    depth, _ = render_depth(v, np.array([[0, 2, 1], [0, 3, 2]]), CAM)
    a = (np.arange(CAM.width) - CAM.cx) / CAM.fx
    expect = np.broadcast_to(2.0 / (1.0 - 0.5 * a), depth.shape)
    hit = depth > 0
    assert hit.mean() > 0.5
    assert np.abs(depth[hit] - expect[hit]).max() < 1e-9


def test_sphere_silhouette_and_centre_depth():
    trimesh = pytest.importorskip("trimesh")
    r, D = 0.3, 2.0
    s = trimesh.creation.icosphere(subdivisions=4, radius=r)
    v = np.asarray(s.vertices) + [0, 0, D]
    depth, face = render_depth(v, np.asarray(s.faces), CAM)
    r_px = CAM.fx * r / math.sqrt(D * D - r * r)       # the silhouette cone of a sphere
    assert abs((depth > 0).sum() / (math.pi * r_px ** 2) - 1.0) < 0.02
    assert abs(depth[round(CAM.cy), round(CAM.cx)] - (D - r)) < 1.5e-3
    # a closed mesh: culling back faces changes nothing
    assert np.array_equal(render_depth(v, np.asarray(s.faces), CAM, cull_back=False)[0], depth)


def test_triangles_behind_the_camera_are_skipped():
    v = np.array([[-1, -1, -2.0], [1, -1, -2.0], [0, 1, -2.0], [0, 0, 0.01]])
    depth, face = render_depth(v, np.array([[0, 1, 2], [0, 2, 1], [0, 1, 3], [0, 3, 1]]), CAM)
    assert not depth.any() and np.all(face == -1)


def test_body_render_matches_brute_force_rays(model):
    rest = model.rest_vertices()
    vc = transform(camera_from_model(2.5, rest[:, 2].min() + 0.9), rest)
    depth, face = render_depth(vc, model.triangles, CAM)
    rng = np.random.default_rng(0)
    body = np.argwhere(depth > 0)
    empty = np.argwhere(depth == 0)
    picks = np.concatenate([body[rng.choice(len(body), 60, replace=False)],
                            empty[rng.choice(len(empty), 20, replace=False)]])
    rays = ray_directions(CAM)
    for i, j in picks:
        z, k = _brute_force_depth(vc, model.triangles, rays[i, j])
        assert abs(z - depth[i, j]) < 1e-6, (i, j, z, depth[i, j])
        if k >= 0 and face[i, j] != k:      # a tie on a shared edge: same depth either way
            assert abs(z - depth[i, j]) < 1e-9


def test_incidence_angles_of_a_tilted_plane():
    v, t = _plane(2.0, 40.0)
    depth, face = render_depth(v, t, CAM)
    theta = incidence_angles(face, face_normals(v, t), CAM)
    n = _rot_y(40.0) @ [0, 0, -1.0]
    expect = np.degrees(np.arccos(np.abs(ray_directions(CAM) @ n)))
    assert np.abs(np.degrees(theta) - expect)[depth > 0].max() < 1e-6
    assert abs(expect[240, 320] - 40.0) < 0.1


# --- noise -----------------------------------------------------------------------------------

def _wall(z):
    v, t = _plane(z, 0.0, half=4.0, n=2)
    depth, face = render_depth(v, t, CAM)
    return depth, incidence_angles(face, face_normals(v, t), CAM)


@pytest.mark.parametrize("z", [2.0, 3.0])
def test_axial_noise_matches_nguyen_on_a_wall(z):
    depth, theta = _wall(z)
    noisy = add_kinect_noise(depth, theta, CAM, "kinect1", np.random.default_rng(7))
    ok = noisy > 0
    err = (noisy - depth)[ok]
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2          # Nguyen et al. 2012, theta < 60 deg
    assert noise_sigma(z, 0.0) == pytest.approx(sigma)
    assert abs(err.std() / sigma - 1.0) < 0.15, err.std()
    assert abs(err.mean()) < 0.2 * sigma
    assert 0.99 < ok.mean() <= 1.0                     # only the random dropouts are missing
    k2 = add_kinect_noise(depth, theta, CAM, "kinect2", np.random.default_rng(7))
    assert abs((k2 - depth)[k2 > 0].std() / 0.0015 - 1.0) < 0.15


def test_kinect1_depth_is_quantised_in_disparity():
    depth, theta = _wall(3.0)
    noisy = add_kinect_noise(depth, theta, CAM, "kinect1", np.random.default_rng(1))
    values = np.unique(noisy[noisy > 0])
    f, b, step = NOISE_MODELS["kinect1"]["disparity"]
    k = f * b / values / step                          # whole numbers of 1/8 px
    assert np.allclose(k, np.rint(k), atol=1e-6)
    assert len(values) < 15
    gaps = np.diff(values)
    assert np.allclose(gaps, disparity_step(values[:-1]), rtol=0.05)   # ~26 mm at 3 m
    assert 0.02 < gaps.min() < 0.03
    none = add_kinect_noise(depth, theta, CAM, "none")
    assert np.array_equal(none, depth)
    k2 = add_kinect_noise(depth, theta, CAM, "kinect2", np.random.default_rng(1))
    assert len(np.unique(k2[k2 > 0])) > 1000           # time of flight: no disparity steps


def test_grazing_incidence_drops_pixels():
    kept = {}
    for tilt, band in ((30.0, (25.0, 35.0)), (82.0, (81.0, 84.0))):
        v, t = _plane(2.5, tilt, half=4.0, n=80)
        depth, face = render_depth(v, t, CAM)
        theta = incidence_angles(face, face_normals(v, t), CAM)
        noisy = add_kinect_noise(depth, theta, CAM, "kinect1", np.random.default_rng(3))
        sel = (depth > 0) & (np.degrees(theta) > band[0]) & (np.degrees(theta) < band[1])
        assert sel.sum() > 2000
        kept[tilt] = (noisy[sel] > 0).mean()
    assert kept[30.0] > 0.98
    assert kept[82.0] < 0.5
    # the normals can be passed instead of the angles
    n_pix = np.zeros(depth.shape + (3,))
    n_pix[face >= 0] = face_normals(v, t)[face[face >= 0]]
    again = add_kinect_noise(depth, n_pix, CAM, "kinect1", np.random.default_rng(3))
    assert np.array_equal(again, noisy)


def test_edges_get_flying_pixels_and_ragged_silhouettes():
    fg = np.array([[-0.3, -0.3, 2.0], [0.3, -0.3, 2.0], [0.3, 0.3, 2.0], [-0.3, 0.3, 2.0]])
    bg, bgt = _plane(3.0, 0.0, half=3.0, n=2)
    v = np.concatenate([fg, bg])
    t = np.concatenate([[[0, 2, 1], [0, 3, 2]], bgt + 4])
    depth, face = render_depth(v, t, CAM)
    theta = incidence_angles(face, face_normals(v, t), CAM)
    a = add_kinect_noise(depth, theta, CAM, "kinect2", np.random.default_rng(5))
    b = add_kinect_noise(depth, theta, CAM, "kinect2", np.random.default_rng(5))
    assert np.array_equal(a, b)                        # seeded
    mixed = (a > 2.1) & (a < 2.9)
    assert mixed.sum() > 50
    edge = np.abs(np.gradient(depth)[0]) + np.abs(np.gradient(depth)[1]) > 0.1
    from scipy.ndimage import binary_dilation
    assert not (mixed & ~binary_dilation(edge, iterations=4)).any()   # only near the edge
    # the lateral jitter moves the silhouette: some pixels change side
    side_a = np.abs(a - 2.0) < 0.05
    assert (side_a != (np.abs(depth - 2.0) < 1e-9)).sum() > 20


def test_noise_rejects_unknown_model():
    depth, theta = _wall(2.0)
    with pytest.raises(InputError, match="noise model"):
        add_kinect_noise(depth, theta, CAM, "kinect9")


# --- poses -----------------------------------------------------------------------------------

def test_named_poses_are_within_limits_and_distinct(model):
    poses = {n: named_pose(model, n) for n in POSE_NAMES}
    assert np.all(poses["rest"] == 0)
    for name, p in poses.items():
        assert p.shape == (model.dofs.size,)
        assert np.all(p[3:] >= model.dofs.lower) and np.all(p[3:] <= model.dofs.upper), name
    for a in POSE_NAMES:
        for b in POSE_NAMES:
            if a < b:
                assert np.abs(poses[a] - poses[b]).max() > 0.05
    with pytest.raises(InputError, match="unknown pose"):
        named_pose(model, "dab")
    varied = named_pose(model, "scan", rng=1)
    assert 0 < np.abs(varied - poses["scan"]).max() < 0.2


def test_scan_pose_holds_the_arms_35_degrees_out(model):
    assert 35 < rest_arm_abduction(model) < 50             # MakeHuman's rest A pose
    rest = model.rest_vertices()
    heads, tails = model.joints()
    kin = model.pose_mesh(rest, named_pose(model, "scan")).kin
    for side in ("Left", "Right"):
        b = model.bone_index(f"{side}Arm")
        d = kin.R[b] @ (tails[b] - heads[b])
        assert math.degrees(math.atan2(abs(d[0]), -d[2])) == pytest.approx(35.0, abs=0.5)


def test_turn_around_is_a_half_turn_about_the_vertical(model):
    rng = np.random.default_rng(2)
    for name in ("scan", "walk"):
        p = perturb(named_pose(model, name), model, rng, 0.03)
        q = turn_around(p, model)
        rest = model.rest_vertices()
        R0 = model.pose_mesh(rest, p).kin.R[0]
        R1 = model.pose_mesh(rest, q).kin.R[0]
        half = np.diag([-1.0, -1.0, 1.0])
        assert np.allclose(R1, half @ R0, atol=1e-9)
        assert np.allclose(q[6:], p[6:])                 # only the root turns


# --- whole scenes ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def body(sampler, model):
    _, v = sampler.heldout(0)
    return v[: model.n_vertices]


@pytest.fixture(scope="module")
def scene(model, body):
    front = named_pose(model, "scan")
    return synthesize(model, body, front, turn_around(front, model), CAM, distance=2.5, height=0.9,
                      noise="none", rng=0)


def test_body_at_2_5_m_has_the_expected_depth_and_size(scene):
    v = scene["views"]["front"]
    on_body = v["labels"] == 1
    d = v["depth"][on_body]
    # the front surface lies 5 - 35 cm before the model origin (hands and toes reach forward)
    assert np.quantile(d, 0.95) < 2.8 and np.quantile(d, 0.05) > 2.2 and d.min() > 2.1 and d.max() < 2.8
    rows = np.flatnonzero(on_body.any(1))
    assert 0 < rows[0] and rows[-1] < CAM.height - 1                          # the whole body in frame
    size = rows[-1] - rows[0] + 1
    # the front surface is ~10 cm nearer than the model origin: use the body's own median depth
    assert size == pytest.approx(CAM.fy * scene["height_m"] / np.median(d), rel=0.05)
    assert size == pytest.approx(CAM.fy * scene["height_m"] / 2.5, rel=0.08)
    # the floor is in the image too, below the feet
    assert (v["labels"] == 2).sum() > 1000


def test_back_view_shows_the_back(model, scene, body):
    head = body[:, 2] > body[:, 2].max() - 0.25
    nose = np.flatnonzero(head)[np.argmin(body[head, 1])]     # the most forward head vertex
    for view, visible in (("front", True), ("back", False)):
        v = scene["views"][view]
        p = v["vertices"][nose]
        u, r = np.rint(CAM.project(p[None])[0]).astype(int)
        if visible:
            assert abs(v["depth"][r, u] - p[2]) < 0.01
            assert p[2] < np.quantile(v["vertices"][head, 2], 0.02)    # nose ~ nearest head point
        else:
            assert v["depth"][r, u] < p[2] - 0.1                      # the back of the head hides it
    # the person's left side is on the image's right in the front view, left in the back view
    left = model.bone_index("LeftArm")
    assert scene["views"]["front"]["joints"][left, 0] > 0.1
    assert scene["views"]["back"]["joints"][left, 0] < -0.1


def test_written_png_reads_back_within_a_millimetre(tmp_path, model, body, scene):
    from PIL import Image

    small = Camera.preset("kinect1", 320, 240)
    res = synthesize(model, body, named_pose(model, "relaxed"), None, small, 3.0, noise="kinect1", rng=4)
    write_synth(tmp_path, res, model, body, {"source": "test"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["front.png", "intrinsics.json", "truth.json",
                                                         "truth_rest.obj"]
    raw = np.array(Image.open(tmp_path / "front.png"))
    assert raw.shape == (240, 320) and raw.dtype.kind in "ui"
    depth = res["views"]["front"]["depth"]
    assert np.array_equal(raw > 0, depth > 0)
    assert np.abs(raw * 0.001 - depth).max() <= 0.0005 + 1e-9
    assert load_intrinsics(tmp_path / "intrinsics.json") == small


def test_synth_command_writes_the_five_files(tmp_path, model, sampler):
    from PIL import Image

    out = tmp_path / "synth"
    summary = synth_command(2, "both", "scan", "kinect1", 2.8, "kinect1", out, seed=3,
                            model=model, sampler=sampler)
    names = ["back.png", "front.png", "intrinsics.json", "truth.json", "truth_rest.obj"]
    assert sorted(p.name for p in out.iterdir()) == names and summary["files"] == names
    truth = json.loads((out / "truth.json").read_text())
    assert truth["format"] == "scan_to_rig.synth_truth" and truth["version"] == 1
    assert truth["body"]["key"] == 2 and len(truth["shape"]) == model.n_components
    assert 1.4 < truth["height_m"] < 2.1 and truth["noise"]["model"] == "kinect1"
    _, verts = sampler.heldout(2)
    assert np.allclose(truth["shape"], model.project(verts[: model.n_vertices]))
    cam = load_intrinsics(out / "intrinsics.json")
    for view in ("front", "back"):
        v = truth["views"][view]
        assert len(v["pose"]) == model.dofs.size and np.array(v["camera_from_model"]).shape == (4, 4)
        depth = np.array(Image.open(out / v["file"])).astype(np.float64) * cam.depth_scale
        joints = np.array([v["joints"][n] for n in model.bone_names])
        uv = cam.project(joints)
        assert np.all((uv >= 0) & (uv < [cam.width, cam.height]))
        on_body = 0
        for (u, r), j in zip(np.rint(uv).astype(int), joints):
            patch = depth[max(r - 2, 0):r + 3, max(u - 2, 0):u + 3]
            # a joint lies inside the body: the surface seen at its pixel is a little in front of it
            on_body += bool(((patch > j[2] - 0.25) & (patch < j[2] + 0.02)).any())
        assert on_body >= len(joints) - 1, view
    # the floor plane in camera coordinates holds the lowest point of the true body
    n, d = np.array(truth["floor_plane_camera"][:3]), truth["floor_plane_camera"][3]
    T = np.array(truth["views"]["front"]["camera_from_model"])
    low = transform(T, verts[: model.n_vertices])
    assert abs((low @ n + d).min()) < 1e-6 and (low @ n + d).max() > 1.4   # height above the floor


def test_synth_command_rejects_bad_arguments(tmp_path, model):
    for kwargs, msg in [({"distance": 0.3}, "distance"), ({"pose_name": "dab"}, "pose"),
                        ({"noise": "kinect9"}, "noise"), ({"view": "side"}, "view"),
                        ({"camera_name": "webcam"}, "camera"), ({"shape_seed": -1}, "shape seed")]:
        args = {"shape_seed": 0, "out_dir": tmp_path / "x", "model": model, "sampler": object(), **kwargs}
        with pytest.raises(InputError, match=msg):
            synth_command(**args)
    assert not (tmp_path / "x").exists()
