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


def test_refine_feet_moves_the_feet_back_and_little_else(model, sampler, tmp_path):
    from core.fit.personalize import view_from_segmentation
    from core.fit.toes import foot_directions, foot_vertex_mask, refine_feet, with_feet_points

    grid, _ = _view(model, sampler, tmp_path)
    truth = json.loads((tmp_path / "truth.json").read_text())
    t = truth["views"]["front"]
    rest, _ = read_mesh(tmp_path / "truth_rest.obj")
    seg = with_feet_points(grid.points, grid.valid, segment_person(grid.points, grid.valid, grid.camera))
    assert seg.feet_points is not None
    pose = np.asarray(t["pose"])
    view, _ = view_from_segmentation(model, seg, grid.camera, "front", pose, frame=np.asarray(t["camera_from_model"]))
    feet = foot_vertex_mask(model)
    d = foot_directions(model)[:, 0]
    d *= 0.02 / np.sqrt((np.tensordot(d, model.basis, axes=1)[feet] ** 2).sum(1).mean())   # feet 20 mm rms

    def feet_err(s):
        return 1000 * np.linalg.norm(model.rest_vertices(s)[feet] - rest[feet], axis=1).mean()

    # measured: feet 19.0 -> 3.6 mm (start +d) and 6.4 mm (start -d); the rest moved 0.3-0.5 mm rms
    for sign in (1, -1):
        start = model.project(rest) + sign * d
        out = refine_feet(model, start, [pose], [view])
        assert feet_err(out) < 0.5 * feet_err(start)
        moved = 1000 * np.linalg.norm(model.rest_vertices(out)[~feet] - model.rest_vertices(start)[~feet], axis=1)
        assert np.sqrt((moved ** 2).mean()) < 1.5
    # no feet points in any view: the shape comes back as it was
    view.feet_points = None
    np.testing.assert_array_equal(refine_feet(model, start, [pose], [view]), start)
