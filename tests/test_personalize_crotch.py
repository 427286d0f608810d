"""The crotch-height target (core.fit.crotch): the top of the gap between the legs, found the
same way in the data's mask and the model's, gives how far the model's crotch must move."""
from __future__ import annotations

import numpy as np

from core.fit.crotch import crotch_offset, crotch_terms, crotch_vertices, gap_apex
from core.fit.personalize import ViewData
from core.io.camera import Camera, invert, transform
from core.synth.raster import render_depth


def _legs(apex_row: int, h: int = 40, w: int = 30) -> np.ndarray:
    """A mask (h, w): two legs whose gap (6 px wide at the bottom) narrows to nothing at apex_row."""
    m = np.zeros((h, w), bool)
    m[:, 5:25] = True
    for r in range(apex_row + 1, h):
        half = min(3, (r - apex_row + 1) // 2)
        m[r, 15 - half: 15 + half] = False
    return m


def test_gap_apex_finds_where_the_legs_meet():
    for apex in (10, 17):
        top = gap_apex(_legs(apex), 15, 38, 20)
        assert apex <= top <= apex + 1.5
    # legs together: no gap at the start row
    assert gap_apex(np.ones((40, 30), bool), 15, 38, 20) is None
    # a gap open to one side is not between two legs
    m = _legs(10)
    m[:, 16:] = False
    assert gap_apex(m, 15, 38, 20) is None


def _view(model, lift: float) -> tuple[ViewData, np.ndarray]:
    """A front view, 2.5 m away, of the mean rest mesh raised by `lift` (m): its pixels as points."""
    cam = Camera.preset("kinect1")
    cam_from_model = np.eye(4)
    cam_from_model[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]      # model z up -> camera -y
    cam_from_model[:3, 3] = [0.0, 0.0, 2.5]
    V = model.mean + [0.0, 0.0, lift]
    depth, _ = render_depth(transform(cam_from_model, V), model.triangles, cam)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    pc = np.stack([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z], axis=1)
    return ViewData("front", transform(invert(cam_from_model), pc), None, cam_from_model, cam), model.mean


def test_crotch_offset_follows_the_data(model):
    view, V = _view(model, 0.0)
    off, up = crotch_offset(model, V, view)
    assert abs(off) < 1e-9                        # the same mesh in the same camera: no offset
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-12)
    # the data 20 mm higher (lower): the target is 20 mm up (down), within a pixel (4.3 mm at
    # 2.5 m) and a bit; measured +21.1 / -16.9 mm
    view, V = _view(model, 0.02)
    off, _ = crotch_offset(model, V, view)
    assert abs(1000 * off - 20) < 6
    view, V = _view(model, -0.02)
    off, _ = crotch_offset(model, V, view)
    assert abs(1000 * off + 20) < 6
    # the rows move the crotch vertices by the offset along up, with a robust weight below 1
    terms = crotch_terms(model, V, view, scale=0.03)
    idx = crotch_vertices(model)
    np.testing.assert_array_equal(terms.vertex, idx)
    np.testing.assert_allclose(np.sum((terms.target - V[idx]) * terms.normal, axis=1), off, atol=1e-12)
    assert 0 < terms.weights().sum() < 1
