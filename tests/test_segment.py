"""Person segmentation on synthetic depth frames (ray-cast floor, wall and box/cylinder people) and
on the real Kinect frame in ../shared/data/real (skipped when absent)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.io.camera import Camera
from core.io.depth import estimate_intrinsics, normals_from_depth, unproject
from core.errors import InputError
from core.fit.segment import fit_floor, head_split, segment_person
from support import SHARED_DATA

CAM = Camera.preset("kinect1", 320, 240)
CAM_HEIGHT = 1.0       # m above the floor
PITCH = math.radians(5)    # camera looks down a little


# --- a tiny ray caster ------------------------------------------------------------------------
# Geometry lives in the "level" frame L: the camera at the origin, x right, y down (floor at
# y = +CAM_HEIGHT), z forward, horizontal. The camera is pitched down by PITCH.

def _rot_pitch(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]])    # camera -> level: pitch down by a


def _rays(cam, pitch):
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rc = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(u.shape)], -1)
    return rc @ _rot_pitch(pitch).T          # level-frame directions whose camera z is 1


def _plane_hit(r, n, d):
    """t with n . (t r) + d = 0, inf when behind or parallel."""
    den = r @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -d / den
    return np.where((den != 0) & (t > 0), t, np.inf)


def _box_hit(r, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - 0.0) / r
        t2 = (np.asarray(hi) - 0.0) / r
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def _cyl_hit(r, cx, cz, radius, y0, y1):
    a = r[..., 0] ** 2 + r[..., 2] ** 2
    b = -2 * (r[..., 0] * cx + r[..., 2] * cz)
    c = cx ** 2 + cz ** 2 - radius ** 2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    y = t * r[..., 1]
    return np.where((disc >= 0) & (t > 0) & (y >= y0) & (y <= y1), t, np.inf)


def person_box(x, z, width=0.45, depth=0.3, height=1.7):
    return ("box", (x - width / 2, CAM_HEIGHT - height, z), (x + width / 2, CAM_HEIGHT, z + depth))


def person_cyl(x, z, radius=0.22, height=1.7):
    return ("cyl", x, z, radius, CAM_HEIGHT - height, CAM_HEIGHT)


def person_with_head(x, z, width=0.45, height=1.72):
    """A body box plus a narrower head box on top (two objects, one person)."""
    body = ("box", (x - width / 2, CAM_HEIGHT - height + 0.28, z), (x + width / 2, CAM_HEIGHT, z + 0.3))
    head = ("box", (x - 0.1, CAM_HEIGHT - height, z + 0.05), (x + 0.1, CAM_HEIGHT - height + 0.3, z + 0.25))
    return [body, head]


def render(objects, cam=CAM, pitch=PITCH, floor=True, wall_z=5.0, noise=0.0, seed=0):
    """Depth (H, W) in metres and the index (H, W) of the object seen (-1 floor/wall/nothing)."""
    r = _rays(cam, pitch)
    ts = []
    if floor:
        ts.append(_plane_hit(r, np.array([0, -1.0, 0]), CAM_HEIGHT))
    if wall_z:
        ts.append(_plane_hit(r, np.array([0, 0, -1.0]), wall_z))
    n_bg = len(ts)
    for ob in objects:
        if ob[0] == "box":
            ts.append(_box_hit(r[..., None, :].squeeze(-2), ob[1], ob[2]))
        else:
            ts.append(_cyl_hit(r, *ob[1:]))
    T = np.stack(ts) if ts else np.full((1,) + r.shape[:2], np.inf)
    which = np.argmin(T, axis=0)
    t = np.min(T, axis=0)
    depth = np.where(np.isfinite(t), t, 0.0)          # camera z of the ray is 1, so t is depth
    if noise:
        rng = np.random.default_rng(seed)
        depth = np.where(depth > 0, depth + rng.normal(0, noise, depth.shape) * depth ** 2, 0.0)
    obj = np.where(np.isfinite(t) & (which >= n_bg), which - n_bg, -1)
    return depth, obj


def grid(depth, cam=CAM):
    return unproject(depth, cam), depth > 0


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


# --- unprojection and normals ----------------------------------------------------------------

def test_unproject_round_trips_through_project():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 8.0, (CAM.height, CAM.width))
    depth[rng.random(depth.shape) < 0.1] = 0.0
    P = unproject(depth, CAM)
    ok = depth > 0
    assert np.allclose(P[..., 2], depth)
    assert np.all(P[~ok] == 0)
    uv = CAM.project(P[ok])
    v, u = np.nonzero(ok)
    assert np.allclose(uv, np.stack([u, v], 1), atol=1e-9)


def test_intrinsics_are_recovered_from_an_organized_grid():
    depth, _ = render([person_cyl(0.0, 2.5)])
    cam = estimate_intrinsics(*grid(depth))
    assert (cam.width, cam.height) == (CAM.width, CAM.height)
    assert np.allclose([cam.fx, cam.fy, cam.cx, cam.cy], [CAM.fx, CAM.fy, CAM.cx, CAM.cy], atol=1e-6)


def test_normals_of_planes_are_the_plane_normals():
    depth, _ = render([], pitch=0.0, wall_z=4.0)
    P, valid = grid(depth)
    N = normals_from_depth(P, valid)
    y = P[..., 1]
    wall = valid & (P[..., 2] > 3.99) & (y < 0.9)      # away from the floor-wall corner
    floor = valid & (P[..., 2] < 3.7)
    assert wall.sum() > 1000 and floor.sum() > 1000
    assert np.allclose(N[wall], [0, 0, -1], atol=1e-6)      # facing the camera
    assert np.allclose(N[floor], [0, -1, 0], atol=1e-6)     # up, towards the camera above
    assert np.all(N[~valid] == 0)
    assert np.allclose(np.linalg.norm(N[valid & (N != 0).any(-1)], axis=-1), 1)


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(1.0, 4.0))
def test_normals_of_any_tilted_plane(nx, ny, dist):
    n = np.array([nx, ny, -1.0])
    n /= np.linalg.norm(n)                    # facing the camera
    r = _rays(CAM, 0.0)
    t = -dist / (r @ n)                       # n . (t r) = -dist
    depth = np.where((t > 0) & (t < 20), t, 0.0)
    P, valid = grid(depth)
    N = normals_from_depth(P, valid)
    has = (N != 0).any(-1)
    assert has.sum() > 0.5 * valid.sum()
    assert np.allclose(N[has], n, atol=1e-6)


def test_normals_do_not_mix_across_depth_jumps():
    depth, obj = render([person_box(0.0, 2.5)], pitch=0.0, floor=False)
    P, valid = grid(depth)
    N = normals_from_depth(P, valid)
    front = obj == 0
    front &= np.abs(P[..., 2] - 2.5) < 1e-6            # the box's front face, silhouette included
    assert front.sum() > 500
    assert np.allclose(N[front], [0, 0, -1], atol=1e-6)
    wall = valid & (np.abs(P[..., 2] - 5.0) < 1e-6)
    assert np.allclose(N[wall], [0, 0, -1], atol=1e-6)


def test_normals_face_the_camera():
    depth, _ = render([person_cyl(0.3, 2.0)], noise=0.002)
    P, valid = grid(depth)
    N = normals_from_depth(P, valid)
    has = (N != 0).any(-1)
    assert has.sum() > 0.9 * valid.sum()
    assert np.all(np.einsum("hwk,hwk->hw", N, P)[has] < 0)


# --- segmentation ----------------------------------------------------------------------------

def test_floor_ransac_finds_the_floor():
    depth, _ = render([person_cyl(0.0, 2.5)], noise=0.002)
    P, valid = grid(depth)
    plane = fit_floor(P[valid])
    assert plane is not None
    # the true floor in the camera frame: up = R^T (0, -1, 0), height 1 m
    up = _rot_pitch(PITCH).T @ np.array([0, -1.0, 0])
    assert np.degrees(np.arccos(np.clip(plane[:3] @ up, -1, 1))) < 1.0
    assert abs(plane[3] - CAM_HEIGHT) < 0.02


def test_no_floor_without_a_floor():
    depth, _ = render([person_cyl(0.0, 2.5)], floor=False)
    P, valid = grid(depth)
    assert fit_floor(P[valid]) is None


@pytest.mark.parametrize("person", [person_cyl(0.1, 2.8), person_box(-0.1, 3.2)], ids=["cylinder", "box"])
def test_finds_the_person_and_removes_the_floor(person):
    depth, obj = render([person], noise=0.002)
    P, valid = grid(depth)
    seg = segment_person(P, valid, camera=CAM, source="synthetic")
    truth = obj == 0
    assert iou(seg.mask, truth) > 0.95
    assert seg.floor is not None and abs(seg.floor[3] - CAM_HEIGHT) < 0.03
    assert not seg.truncated and seg.cut_sides == ()
    assert 1.55 < seg.height_m < 1.75 and 1.6 < seg.top_above_floor_m < 1.75
    assert len(seg.candidates) == 1 and seg.chosen == 0
    assert seg.points.shape == seg.normals.shape == (seg.mask.sum(), 3)
    assert np.array_equal(seg.pixels[:, 1] * CAM.width + seg.pixels[:, 0], seg.indices)
    assert np.allclose(seg.points, P.reshape(-1, 3)[seg.indices])
    u0, v0, u1, v1 = seg.person_pixel_bbox
    vv, uu = np.nonzero(truth)
    assert abs(u0 - uu.min()) <= 1 and abs(u1 - uu.max()) <= 1 and abs(v0 - vv.min()) <= 1
    # the floor is gone: no point of the segment lies on it
    floor_dist = seg.points @ np.array(seg.floor[:3]) + seg.floor[3]
    assert floor_dist.min() > 0.02


def test_nobody_in_view_says_what_it_found():
    depth, _ = render([])
    P, valid = grid(depth)
    with pytest.raises(InputError, match="nobody in view") as e:
        segment_person(P, valid, source="empty_room.png")
    assert "empty_room.png" in str(e.value) and "floor" in str(e.value)


def test_nobody_within_the_depth_band():
    depth, _ = render([person_cyl(0, 2.5)], floor=False, wall_z=0)
    P, valid = grid(depth)
    with pytest.raises(InputError, match=r"outside \[3.0, 6.0\] m") as e:
        segment_person(P, valid, near=3.0, source="frame.png")
    assert "frame.png" in str(e.value)


def test_two_people_need_a_pixel():
    a, b = person_cyl(-0.8, 2.5), person_box(0.8, 3.2)
    depth, obj = render([a, b], noise=0.002)
    P, valid = grid(depth)
    with pytest.raises(InputError, match="2 people in view") as e:
        segment_person(P, valid, source="two.png")
    msg = str(e.value)
    assert "two.png" in msg and "pass the pixel" in msg and msg.count("m away") == 2
    depth_clean, _ = render([a, b])          # noise-free: the box's grazing side is a sliver, not a person
    with pytest.raises(InputError, match="2 people in view"):
        segment_person(*grid(depth_clean))
    for k in (0, 1):
        v, u = np.nonzero(obj == k)
        px = (int(np.median(u)), int(np.median(v)))
        seg = segment_person(P, valid, pixel=px, source="two.png")
        assert iou(seg.mask, obj == k) > 0.95
        assert len(seg.candidates) == 2
        assert seg.candidates[seg.chosen]["distance_m"] == pytest.approx(seg.distance_m)
    # nearest first; every listed pixel lies inside its candidate
    cands = segment_person(P, valid, pixel=px).candidates
    assert cands[0]["distance_m"] < cands[1]["distance_m"]
    for c in cands:
        assert segment_person(P, valid, pixel=c["pixel"]).candidates[0] == cands[0]


def test_pixel_on_the_wall_or_floor_is_refused_with_what_it_hit():
    depth, obj = render([person_cyl(-0.8, 2.5), person_cyl(0.8, 2.5)])
    P, valid = grid(depth)
    with pytest.raises(InputError, match="hits no person: .*not person-sized") as e:
        segment_person(P, valid, pixel=(CAM.width // 2, 20), far=6.0, source="f.png")
    assert "f.png" in str(e.value) and "person-sized segments: #1" in str(e.value)
    with pytest.raises(InputError, match="the floor"):
        segment_person(P, valid, pixel=(CAM.width // 2, CAM.height - 3))
    with pytest.raises(InputError, match="outside the 320x240 image"):
        segment_person(P, valid, pixel=(400, 10))


def test_person_at_the_centre_wins_over_others():
    depth, obj = render([person_cyl(0.0, 3.0), person_cyl(-1.2, 2.5)])
    P, valid = grid(depth)
    seg = segment_person(P, valid)
    assert len(seg.candidates) == 2
    assert iou(seg.mask, obj == 0) > 0.95


def test_person_cut_by_the_image_side_is_flagged_truncated():
    # half-way out of the left border
    x = -2.8 * (CAM.cx / CAM.fx)
    depth, obj = render([person_box(x, 2.8, width=0.5)])
    P, valid = grid(depth)
    seg = segment_person(P, valid)
    assert seg.truncated and seg.cut_sides == ("left",)
    assert iou(seg.mask, obj == 0) > 0.95
    assert seg.person_pixel_bbox[0] == 0


def test_close_person_with_feet_out_of_view_is_truncated():
    depth, obj = render([person_cyl(0.0, 1.3)], pitch=0.0)
    P, valid = grid(depth)
    assert obj[-1].any()                   # the legs run off the bottom edge
    seg = segment_person(P, valid)
    assert seg.truncated and "bottom" in seg.cut_sides
    assert iou(seg.mask, obj == 0) > 0.95
    assert seg.height_m < 1.2              # only part of the body is visible


def test_blank_sensor_rim_counts_as_the_border():
    depth, obj = render([person_cyl(0.0, 1.3)], pitch=0.0)
    depth[-6:] = 0.0                        # Kinect's registered depth has a blank rim
    depth[:, :8] = 0.0
    P, valid = grid(depth)
    seg = segment_person(P, valid)
    assert "bottom" in seg.cut_sides


def test_people_side_by_side_are_split_between_their_heads():
    objs = person_with_head(-0.25, 2.6, width=0.5) + person_with_head(0.25, 2.62, width=0.5)   # touching
    depth, obj = render(objs, noise=0.001)
    P, valid = grid(depth)
    truth_left, truth_right = np.isin(obj, [0, 1]), np.isin(obj, [2, 3])
    # with the split switched off, the pair is one wide segment
    whole = segment_person(P, valid, split_width=10.0, pixel=(150, 120))
    assert whole.width_m > 0.9 and iou(whole.mask, truth_left | truth_right) > 0.95
    segs = [segment_person(P, valid, pixel=(int(np.median(np.nonzero(t)[1])), 120))
            for t in (truth_left, truth_right)]
    assert len(segs[0].candidates) == 2
    assert iou(segs[0].mask, truth_left) > 0.9 and iou(segs[1].mask, truth_right) > 0.9


def test_one_person_in_a_t_pose_is_not_split():
    body = person_with_head(0.0, 2.8)
    arms = ("box", (-0.85, CAM_HEIGHT - 1.45, 2.85), (0.85, CAM_HEIGHT - 1.35, 2.95))
    depth, obj = render(body + [arms], noise=0.001)
    P, valid = grid(depth)
    seg = segment_person(P, valid)
    assert len(seg.candidates) == 1
    assert iou(seg.mask, obj >= 0) > 0.95 and seg.width_m > 1.5


def test_head_split_finds_one_head_on_one_person():
    depth, obj = render(person_with_head(0.0, 2.6))
    P, valid = grid(depth)
    assert head_split(P[obj >= 0], np.array([0, -1.0, 0])) is None


def test_unorganized_cloud_path():
    depth, obj = render([person_cyl(0.0, 2.5)], noise=0.002)
    P, valid = grid(depth)
    rng = np.random.default_rng(3)
    order = rng.permutation(int(valid.sum()))
    pts = P[valid][order]
    truth = (obj[valid] == 0)[order]
    seg = segment_person(pts, camera=CAM, radius=0.04)
    got = np.zeros(len(pts), bool)
    got[seg.indices] = True
    assert iou(got, truth) > 0.95
    assert seg.mask is None and seg.pixels.shape == (len(seg.indices), 2)
    assert np.all(np.einsum("nk,nk->n", seg.normals, seg.points) <= 0)
    assert seg.floor is not None
    # without a camera: the centre is the optical axis; no pixel choice
    assert iou(np.isin(np.arange(len(pts)), segment_person(pts, radius=0.04).indices), truth) > 0.95
    with pytest.raises(ValueError, match="needs the camera"):
        segment_person(pts, pixel=(10, 10))


def test_unorganized_cloud_cut_by_the_border_is_truncated():
    x = -2.8 * (CAM.cx / CAM.fx)
    depth, obj = render([person_box(x, 2.8, width=0.5)])
    P, valid = grid(depth)
    seg = segment_person(P[valid], camera=CAM, radius=0.04)
    assert seg.truncated and seg.cut_sides == ("left",)
    seg = segment_person(P[valid], radius=0.04)          # no camera: truncation is unknown
    assert not seg.truncated and seg.pixels is None


def test_unorganized_two_people_and_nobody():
    depth, obj = render([person_cyl(-0.8, 2.5), person_cyl(0.8, 3.0)])
    P, valid = grid(depth)
    pts = P[valid]
    with pytest.raises(InputError, match="2 people in view"):
        segment_person(pts, camera=CAM, source="cloud.pcd", radius=0.04)
    v, u = np.nonzero(obj == 1)
    seg = segment_person(pts, camera=CAM, pixel=(int(np.median(u)), int(np.median(v))), radius=0.04)
    assert abs(seg.distance_m - 3.0) < 0.3
    depth, _ = render([])
    P, valid = grid(depth)
    with pytest.raises(InputError, match="cloud.pcd: nobody in view"):
        segment_person(P[valid], camera=CAM, source="cloud.pcd", radius=0.04)


# --- the real Kinect frame ------------------------------------------------------------------

REAL = SHARED_DATA / "real" / "five_people.pcd"


@pytest.fixture(scope="module")
def real_frame():
    pytest.importorskip("pypcd4", reason="pypcd4 is not installed in this environment")
    if not REAL.is_file():
        pytest.skip(f"real depth frame {REAL} is absent")
    from core.io.depth import read_point_cloud

    return read_point_cloud(REAL)


@pytest.mark.shared_data
def test_real_frame_reads_as_an_organized_kinect_cloud(real_frame):
    assert real_frame.grid == (480, 640)
    assert real_frame.points.shape == (480 * 640, 3)
    n = int(real_frame.valid.sum())
    assert 200_000 < n < 307_200
    z = real_frame.points[real_frame.valid, 2]
    assert 1.7 < z.min() < 1.9 and 9.5 < z.max() < 10.0
    cam = estimate_intrinsics(*real_frame.as_grid())       # PCL's Kinect v1 default, not our preset
    assert cam.fx == pytest.approx(525, abs=0.5) and cam.cx == pytest.approx(319.5, abs=0.5)


@pytest.mark.shared_data
def test_real_frame_default_picks_the_person_at_the_centre(real_frame):
    P, valid = real_frame.as_grid()
    seg = segment_person(P, valid, far=10.0, source=REAL.name)
    # five people, the two in the middle touch in the image and are split between their heads
    people = [c for c in seg.candidates if c["height_m"] > 1.2]
    assert len(people) == 5
    assert seg.mask[235:245, 315:325].sum() > 50          # the chosen one covers the image centre
    assert 2.6 < seg.distance_m < 2.9 and 1.5 < seg.height_m < 1.85
    assert seg.stats["split"]
    assert seg.floor is not None and 1.1 < seg.floor[3] < 1.5


@pytest.mark.shared_data
def test_real_frame_nearest_person_by_pixel_is_truncated(real_frame):
    P, valid = real_frame.as_grid()
    nearest = segment_person(P, valid, far=10.0).candidates[0]
    assert 1.7 < nearest["distance_m"] < 2.0
    seg = segment_person(P, valid, far=10.0, pixel=nearest["pixel"], source=REAL.name)
    assert 1.2 < seg.height_m < 2.0
    assert seg.truncated and "bottom" in seg.cut_sides     # feet cut at the bottom edge
    assert 1.6 < seg.top_above_floor_m < 1.9
    assert seg.width_m < 0.8 and seg.points.shape[0] > 20_000
    assert np.all(np.isfinite(seg.points))


@pytest.mark.shared_data
def test_real_frame_pixel_on_the_back_wall_is_refused(real_frame):
    P, valid = real_frame.as_grid()
    with pytest.raises(InputError, match=r"five_people.pcd: pixel \(250, 100\) hits no person: a segment "
                                         r"that is not person-sized \(3.\d+ m tall"):
        segment_person(P, valid, far=10.0, pixel=(250, 100), source=REAL.name)
    with pytest.raises(InputError, match="no depth reading there"):
        segment_person(P, valid, far=10.0, pixel=(5, 5), source=REAL.name)


@pytest.mark.shared_data
def test_real_frame_as_an_unorganized_cloud(real_frame):
    P, valid = real_frame.as_grid()
    cam = estimate_intrinsics(P, valid)
    grid_seg = segment_person(P, valid, far=10.0, pixel=(528, 278))
    seg = segment_person(P[valid], camera=cam, far=10.0, pixel=(528, 278))
    assert seg.truncated and "bottom" in seg.cut_sides
    got = set(np.flatnonzero(valid)[seg.indices].tolist())
    want = set(grid_seg.indices.tolist())
    assert len(got & want) / len(got | want) > 0.9


def test_segmentation_of_a_vga_frame_finds_the_person():
    """The full Kinect v1 resolution (640x480; the rules' point counts scale with the pixels).
    Its time per frame is a row of bench/bench_segment.py, not a bound here."""
    cam = Camera.preset("kinect1")
    depth, obj = render([person_cyl(0.0, 2.5)], cam=cam, noise=0.002)
    P, valid = grid(depth, cam)
    seg = segment_person(P, valid)
    assert iou(seg.mask, obj == 0) > 0.95
    assert 1.55 < seg.height_m < 1.75 and len(seg.candidates) == 1


# --- a person cut in two, and following a person from frame to frame -------------------------

def split_walker(x, z):
    """Legs (0.7 m) and, 12 cm further away, the upper body above them: a depth step that the
    grid's neighbour rule does not join, so each part alone is not person-sized (the legs are
    too short, the upper body floats above the floor)."""
    legs = ("box", (x - 0.18, CAM_HEIGHT - 0.7, z), (x + 0.18, CAM_HEIGHT, z + 0.25))
    upper = ("box", (x - 0.24, CAM_HEIGHT - 1.72, z + 0.12), (x + 0.24, CAM_HEIGHT - 0.7, z + 0.4))
    return [legs, upper]


def test_a_walker_cut_into_legs_and_upper_body_is_joined():
    depth, obj = render(split_walker(0.05, 2.6), noise=0.002)
    P, valid = grid(depth)
    seg = segment_person(P, valid, camera=CAM, source="synthetic")
    assert iou(seg.mask, obj >= 0) > 0.95
    assert 1.55 < seg.height_m < 1.8 and len(seg.candidates) == 1
    # each part alone is refused, for the reason that made the join necessary
    legs_only, _ = render(split_walker(0.05, 2.6)[:1], noise=0.002)
    with pytest.raises(InputError, match="tall"):
        segment_person(*grid(legs_only), camera=CAM)
    upper_only, _ = render(split_walker(0.05, 2.6)[1:], noise=0.002)
    with pytest.raises(InputError, match="floats"):
        segment_person(*grid(upper_only), camera=CAM)


def test_follow_person_tracks_a_moving_person_and_hands_back_when_lost():
    from core.fit.segment import NORMAL_JUMP, follow_person, pixel_normals

    depth0, _ = render([person_cyl(-0.2, 2.8), person_box(1.1, 3.0)], noise=0.002)
    P, valid = grid(depth0)
    seg = segment_person(P, valid, camera=CAM, pixel=(int(CAM.cx - 0.2 / 2.8 * CAM.fx), int(CAM.cy)))
    # the person moves 8 cm right and 5 cm back; the other one stays
    depth1, obj1 = render([person_cyl(-0.12, 2.85), person_box(1.1, 3.0)], noise=0.002)
    nxt = follow_person(depth1, CAM, seg)
    assert nxt is not None and iou(nxt.mask, obj1 == 0) > 0.95
    assert nxt.floor == seg.floor and nxt.stats["followed"]
    assert np.allclose(nxt.points, unproject(depth1, CAM).reshape(-1, 3)[nxt.indices])
    # normals: the fast ones agree with depthio's where both exist (the cylinder's side faces the camera)
    full = normals_from_depth(*grid(depth1)).reshape(-1, 3)[nxt.indices]
    both = np.any(nxt.normals, axis=1) & np.any(full, axis=1)
    assert both.mean() > 0.8 and np.median(np.einsum("ij,ij->i", nxt.normals[both], full[both])) > 0.99
    zimg = np.where(nxt.mask, depth1, 0.0)
    few = pixel_normals(zimg, CAM, nxt.pixels[::50, 0], nxt.pixels[::50, 1])
    ok = np.any(few, axis=1) & both[::50]
    assert ok.mean() > 0.7 and np.median(np.einsum("ij,ij->i", few[ok], full[::50][ok])) > 0.99
    # the tracker's compiled copy (core.track.kernels_numba) gives the same normals, border pixels included
    from core.track import kernels_numba as track_jit

    if track_jit.AVAILABLE:
        u = np.concatenate([nxt.pixels[:, 0], [0, CAM.width - 1, 5, 5]])
        v = np.concatenate([nxt.pixels[:, 1], [5, 5, 0, CAM.height - 1]])
        compiled = track_jit.pixel_normals(zimg, float(CAM.fx), float(CAM.fy), float(CAM.cx), float(CAM.cy),
                                           u, v, NORMAL_JUMP)
        assert np.abs(compiled - pixel_normals(zimg, CAM, u, v)).max() < 1e-12
        assert np.any(compiled, axis=1).mean() > 0.8 and not np.any(compiled[-4:])
    # gone from its box: hand back to a full segmentation
    depth2, _ = render([person_box(1.1, 3.0)], noise=0.002)
    assert follow_person(depth2, CAM, nxt) is None


def jumping_jack(x, z):
    """Both arms raised above the head, legs spread wider than the arms: the top profile has
    two maxima (the hands), 0.5 m apart, each with a dip beside it."""
    top = lambda h: CAM_HEIGHT - h                                       # noqa: E731
    return [("box", (x - 0.2, top(1.35), z), (x + 0.2, top(0.8), z + 0.25)),              # trunk
            ("box", (x - 0.1, top(1.6), z + 0.03), (x + 0.1, top(1.35), z + 0.23)),        # head
            ("box", (x + 0.2, top(1.85), z + 0.05), (x + 0.3, top(1.2), z + 0.15)),        # arms
            ("box", (x - 0.3, top(1.85), z + 0.05), (x - 0.2, top(1.2), z + 0.15)),
            ("box", (x + 0.1, top(0.85), z + 0.03), (x + 0.45, top(0.0), z + 0.2)),        # legs
            ("box", (x - 0.45, top(0.85), z + 0.03), (x - 0.1, top(0.0), z + 0.2))]


def test_raised_hands_are_not_heads():
    depth, obj = render(jumping_jack(0.0, 3.3), noise=0.002)
    seg = segment_person(*grid(depth), camera=CAM, source="synthetic")
    assert len(seg.candidates) == 1 and not seg.stats["split"]
    assert iou(seg.mask, obj >= 0) > 0.95 and 1.75 < seg.height_m < 1.95
    # the hands are the profile's maxima; with the outer drop unbounded they pass for two heads
    P, valid = grid(depth)
    Q = P[seg.mask]
    assert head_split(Q, np.asarray(seg.floor[:3])) is None
    assert len(head_split(Q, np.asarray(seg.floor[:3]), max_drop=np.inf)) == 2


def test_follow_person_keeps_a_hand_parted_from_the_arm_only_with_attach():
    """A hand a few pixels wide, parted from the body by a gap of 2 px (its edge readings
    missing), that has moved further than its own width since the previous frame: it overlaps
    nothing of the previous person. attach_px keeps it; a piece as near in the image but 0.4 m
    behind (the wall side of the depth range) stays out, as does one as large as the body."""
    from core.fit.segment import follow_person

    z = 2.8
    px = z / CAM.fx                                       # m per pixel at the person's depth
    body = person_box(0.0, z, width=0.45, height=1.5)
    depth0, _ = render([body], noise=0.002)
    seg = segment_person(*grid(depth0), camera=CAM, pixel=(int(CAM.cx), int(CAM.cy)))
    right = 0.225 + 2.5 * px                              # 2 px of wall between the body and the hand
    hand = ("box", (right, CAM_HEIGHT - 1.3, z), (right + 0.06, CAM_HEIGHT - 1.15, z + 0.05))
    zb = z + 0.4
    left = -right * zb / z                                # the same 2 px gap in the image, 0.4 m behind
    behind = ("box", (left - 0.06, CAM_HEIGHT - 1.3, zb), (left, CAM_HEIGHT - 1.15, zb + 0.05))
    depth1, obj1 = render([body, hand, behind], noise=0.002)
    assert (obj1 == 1).sum() > 15 and (obj1 == 2).sum() > 15
    plain = follow_person(depth1, CAM, seg)
    assert plain is not None and not plain.mask[obj1 == 1].any()
    kept = follow_person(depth1, CAM, seg, attach_px=4)
    assert kept.mask[obj1 == 1].all() and not kept.mask[obj1 == 2].any()
    assert np.all(kept.mask >= plain.mask)                # it only adds pieces
    # farther than attach_px from the body: left out
    assert not follow_person(depth1, CAM, seg, attach_px=1).mask[obj1 == 1].any()
    # a piece as large as the body beside it is another thing, not a hand
    other = ("box", (right, CAM_HEIGHT - 1.5, z), (right + 0.45, CAM_HEIGHT - 0.3, z + 0.02))  # (its side unseen)
    depth2, obj2 = render([body, other], noise=0.002)
    assert not follow_person(depth2, CAM, seg).mask[obj2 == 1].any()
    assert not follow_person(depth2, CAM, seg, attach_px=4).mask[obj2 == 1].any()
