"""The tracker on data its own model did not make: time-of-flight flying pixels must not carry the
followed person onto the wall behind (`core.fit.segment.mixed_pixels`, `follow_person`'s
reject_mixed / join_depth)."""
from __future__ import annotations

import numpy as np

from core.fit.segment import follow_person, mixed_pixels, segment_person
from core.io.camera import Camera

CAM = Camera.preset("kinect1").resized(320, 240)


def _scene(u0: int, rng: np.random.Generator, wall: float = 3.7, flying: float = 0.7) -> np.ndarray:
    """A (240, 320) depth image: a person-like figure (a 24 x 120 px trunk at 3.0 m with a 4 px
    wide arm out to the side at 2.95 m) in front of a wall at `wall` m, with its left edge at
    column u0, and time-of-flight flying pixels: `flying` of the pixels on either side of every
    depth edge read a depth drawn uniformly between the two surfaces."""
    z = np.full((240, 320), wall)
    z[60:180, u0:u0 + 24] = 3.0 + rng.normal(0, 0.003, (120, 24))
    z[80:84, u0 + 24:u0 + 60] = 2.95
    pad = np.pad(z, 1, mode="edge")
    near = np.minimum.reduce([pad[1:-1, 2:], pad[1:-1, :-2], pad[2:, 1:-1], pad[:-2, 1:-1], z])
    far = np.maximum.reduce([pad[1:-1, 2:], pad[1:-1, :-2], pad[2:, 1:-1], pad[:-2, 1:-1], z])
    edge = (far - near > 0.1) & (rng.random(z.shape) < flying)
    a = rng.random(z.shape)
    return np.where(edge, a * near + (1 - a) * far, z)


def test_a_flying_pixel_is_mixed_and_a_thin_limb_is_not():
    z = np.full((20, 20), 4.0)
    z[5:15, 5:8] = 3.0                  # a 3 px wide forearm in front of a wall
    z[5:15, 8] = 3.5                    # a column of mixed readings beside it
    z[2:4, 14:16] = 2.8                 # a 2 x 2 px hand with holes round it (structured light)
    z[1, 13:17] = 0.0
    z[4, 13:17] = 0.0
    m = mixed_pixels(z)
    assert m[6:14, 8].all()             # between the forearm and the wall: flagged
    assert not m[5:15, 5:8].any()       # the forearm keeps every pixel, its rim too
    assert not m[2:4, 14:16].any()      # nothing nearer beside the hand: kept
    assert not m[z == 4.0].any()        # the wall's own pixels agree with the wall


def _follow(reject: bool, frames: int = 25):
    """The person followed over `frames` frames of a figure walking right by 1 px a frame; the
    99th percentile of the followed points' depth per frame (m)."""
    rng = np.random.default_rng(0)
    depth = _scene(100, rng)
    points = CAM.unproject(depth)
    seg = segment_person(points, depth > 0, CAM, pixel=(110, 120), remove_floor=False,
                         min_height=0.5, max_floor_gap=None)
    far = []
    for i in range(1, frames):
        seg = follow_person(_scene(100 + i, rng), CAM, seg, normals=False, reject_mixed=reject, join_depth=reject)
        far.append(np.percentile(seg.points[:, 2], 99))
    return np.array(far), seg


def test_flying_pixels_do_not_carry_the_followed_person_onto_the_wall():
    far, seg = _follow(True)
    # measured: the 99th percentile stays at 3.01-3.03 m (the trunk at 3.0 m, the wall at 3.7)
    assert far.max() < 3.1
    assert seg.person_pixel_bbox[2] - seg.person_pixel_bbox[0] < 70      # the figure is 60 px wide
    # without the rejection the followed depth range grows onto the wall within a few frames
    # (measured: the 99th percentile reaches the wall's 3.7 m): the failure this guards against
    far_old, _ = _follow(False)
    assert far_old.max() > 3.5


def _free_space_case():
    """A frame: a person's mask (a 20 x 60 px block at 3.0 m) in front of a wall at 4.0 m, no
    reading (a hole) in a strip left of it, and vertices over each kind of pixel (model frame =
    camera frame shifted)."""
    from scipy.ndimage import distance_transform_edt

    depth = np.full((240, 320), 4.0)
    depth[:, 90:96] = 0.0                                   # a hole beside the person
    depth[100:160, 100:120] = 3.0
    mask = np.zeros_like(depth, bool)
    mask[100:160, 100:120] = True
    zimg = np.where(mask, depth, 0.0)
    origin = np.array([60, 60])
    dist, near = distance_transform_edt(~mask[60:200, 60:160], return_indices=True)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]                              # camera from model
    uv_z = [(110, 130, 2.9),       # on the person, 10 cm in front of its depth: back along the ray
            (110, 130, 3.02),      # on the person, at its depth: stays
            (140, 130, 3.0),       # over the wall 20 px right of the person: towards it
            (92, 130, 3.0),        # over the hole: nothing known, stays
            (150, 130, 4.1)]       # behind the wall: hidden, stays
    Vc = np.array([[(u - CAM.cx) / CAM.fx * z, (v - CAM.cy) / CAM.fy * z, z] for u, v, z in uv_z])
    V = Vc - T[:3, 3]
    facing = np.ones(len(V), bool)
    zo = zimg[[130] * 5, [110, 110, 140, 92, 150]]
    gap = np.where(zo > 0, zo - Vc[:, 2], np.inf)
    return V, facing, gap, T, depth, near, dist, origin


def test_free_space_pushes_what_the_camera_sees_through_and_both_backends_agree():
    import pytest

    from core.track import kernels_numba, kernels_numpy

    case = _free_space_case()
    V, facing, gap, T, depth, near, dist, origin = case
    rows, goal = kernels_numpy.NumpyKernels().free_space_targets(V, facing, gap, T, CAM, depth, near, dist, origin,
                                                                 2.0, 0.05, 0.1)
    assert rows.tolist() == [0, 2]
    # the vertex in front of the person goes back by its 10 cm along its ray (the push's cap)
    assert np.linalg.norm(goal[0] - V[0]) == pytest.approx(0.1, abs=1e-9)
    assert (goal[0] + T[:3, 3])[2] == pytest.approx(3.0, abs=2e-3)
    # the vertex over the wall goes left towards the person's edge (column 119), at its depth
    g = goal[1] + T[:3, 3]
    assert g[2] == pytest.approx(3.0, abs=1e-9)
    assert g[0] < (V[2] + T[:3, 3])[0]
    assert np.linalg.norm(goal[1] - V[2]) == pytest.approx(0.1, abs=1e-9)      # 21 px at 3 m > 0.1 m
    if not kernels_numba.AVAILABLE:
        pytest.skip("numba is not available")
    rows_b, goal_b = kernels_numba.NumbaKernels().free_space_targets(V, facing, gap, T, CAM, depth, near, dist, origin,
                                                                     2.0, 0.05, 0.1)
    assert rows_b.tolist() == rows.tolist()
    np.testing.assert_allclose(goal_b, goal, atol=1e-12)


def test_free_space_targets_agree_between_the_backends_on_a_random_frame():
    import pytest
    from scipy.ndimage import distance_transform_edt

    from core.track import kernels_numba, kernels_numpy

    if not kernels_numba.AVAILABLE:
        pytest.skip("numba is not available")
    rng = np.random.default_rng(3)
    depth = _scene(140, rng)
    depth[rng.random(depth.shape) < 0.05] = 0.0                   # holes
    mask = np.zeros(depth.shape, bool)
    mask[60:180, 140:164] = True
    zimg = np.where(mask, depth, 0.0)
    dist, near = distance_transform_edt(~mask[20:220, 100:204], return_indices=True)
    origin = np.array([100, 20])
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T[:3, :3] *= np.sign(np.linalg.det(T[:3, :3]))                # a rotation (det +1)
    T[:3, 3] = [0.1, -0.2, 0.3]
    # 2000 camera points round the figure, 2.6-4.2 m deep, then into the model frame
    u, v = rng.uniform(80, 230, 2000), rng.uniform(0, 239, 2000)
    z = rng.uniform(2.6, 4.2, 2000)
    Vc = np.stack([(u - CAM.cx) / CAM.fx * z, (v - CAM.cy) / CAM.fy * z, z], axis=1)
    V = (Vc - T[:3, 3]) @ T[:3, :3]
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    zo = zimg[vi, ui]
    gap = np.where(zo > 0, zo - z, np.inf)
    facing = rng.random(2000) < 0.7
    a = kernels_numpy.NumpyKernels().free_space_targets(V, facing, gap, T, CAM, depth, near, dist, origin, 2.0,
                                                        0.05, 0.1)
    b = kernels_numba.NumbaKernels().free_space_targets(V, facing, gap, T, CAM, depth, near, dist, origin, 2.0,
                                                        0.05, 0.1)
    front = np.isfinite(gap[a[0]])
    # both kinds of push occur (measured: 24 in front of the figure, the rest over the wall)
    assert front.sum() > 10 and (~front).sum() > 100
    assert a[0].tolist() == b[0].tolist()
    np.testing.assert_allclose(b[1], a[1], atol=1e-9)


def test_flying_pixels_are_dropped_only_for_a_sensor_that_has_them():
    """reject_mixed=None (the default) decides on the first person found: a time-of-flight-like
    frame (70 % of the edge pixels flying) turns the rejection on, the same frame without flying
    pixels leaves it off (its sequence is tracked as before)."""
    from types import SimpleNamespace

    from core.track.tracker import _People

    seq = SimpleNamespace(camera=CAM, path="synthetic")
    decided = []
    for flying in (0.7, 0.0):
        depth = _scene(100, np.random.default_rng(1), flying=flying)
        depth[180:, :] = 0.0                         # no floor: the figure stands in the air
        people = _People(seq, 6.0, (110, 120), None)
        seg = people.find(0, depth)
        decided.append(people.reject_mixed)
        assert np.percentile(seg.points[:, 2], 99) < 3.1
    assert decided == [True, False]
