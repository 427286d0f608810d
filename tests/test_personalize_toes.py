"""The feet's points next to the floor (core.fit.toes): what the floor removal took from the feet is
handed back, and only the feet's own points, never the floor's."""
from __future__ import annotations

import json

import numpy as np
from scipy.spatial import cKDTree

from core.fit.landmarks import dominant_bones
from core.fit.segment import segment_person
from core.fit.toes import FLOOR_TOL, LOW, low_foot_points, with_low_foot_points
from core.io.camera import Camera, transform
from core.io.mesh import read_mesh
from core.io.views import read_view
from core.synth.pair import synth_command


def _view(model, sampler, tmp_path):
    """A front view of held-out body 7 at 2.7 m with Kinect v1 noise: (grid, the true posed foot
    vertices in the camera frame (n, 3))."""
    synth_command(7, "front", "scan", "kinect1", 2.7, "kinect1", tmp_path, seed=1, model=model, sampler=sampler)
    truth = json.loads((tmp_path / "truth.json").read_text())
    rest, _ = read_mesh(tmp_path / "truth_rest.obj")
    t = truth["views"]["front"]
    V = transform(np.asarray(t["camera_from_model"]), model.pose_mesh(rest, np.asarray(t["pose"])).vertices)
    names = np.asarray(model.bone_names)[dominant_bones(model)]
    feet = V[np.char.endswith(names, "Foot") | np.char.endswith(names, "ToeBase")]
    return read_view(tmp_path / "front.png", Camera.preset("kinect1"), None), feet


def test_the_feet_get_back_their_lowest_points(model, sampler, tmp_path):
    grid, feet = _view(model, sampler, tmp_path)
    seg = segment_person(grid.points, grid.valid, grid.camera, source=tmp_path)
    pts, nrm, idx = low_foot_points(grid.points, grid.valid, seg)
    # measured: 83 points, all within 20 mm of a true foot vertex (Kinect v1 noise)
    assert len(pts) > 30
    h = pts @ np.asarray(seg.floor[:3]) + seg.floor[3]
    assert np.all((h >= LOW) & (h < FLOOR_TOL))
    assert np.all(cKDTree(feet).query(pts)[0] < 0.03)       # the feet's, not the floor's
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    assert not np.any(seg.mask.ravel()[idx])                 # new pixels only
    both = with_low_foot_points(grid.points, grid.valid, seg)
    assert len(both.points) == len(seg.points) + len(pts)
    assert both.stats["low_feet_points"] == len(pts)

    # the image cut above the ankles (as for a person nearer than about 2.5 m): nothing comes back
    rows = np.nonzero(seg.mask.any(axis=1))[0]
    valid = grid.valid.copy()
    valid[rows.max() - 25:] = False
    cut = segment_person(grid.points, valid, grid.camera, source=tmp_path)
    assert "bottom" in cut.cut_sides
    assert len(low_foot_points(grid.points, valid, cut)[0]) == 0
