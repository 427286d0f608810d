"""Body measurements: tape-measure girths on shapes with known perimeters, and on the model's
bodies (plausible values, the arms left out, and how they follow a change of the body)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.fit.measure import (
    MEASUREMENTS,
    circumference,
    hull_perimeter,
    measure_body,
    measure_shape,
    mesh_edges,
    section_points,
    trunk_edges,
)


def tube(centre_xy, a: float, b: float, n: int = 720, rings: int = 5, height: float = 1.0):
    """A closed-side elliptic tube (semi-axes a along x, b along y) from z = 0 to `height`:
    vertices (rings * n, 3), triangles."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([centre_xy[0] + a * np.cos(t), centre_xy[1] + b * np.sin(t)])
    z = np.linspace(0.0, height, rings)
    v = np.concatenate([np.column_stack([ring, np.full(n, zz)]) for zz in z])
    tris = []
    for r in range(rings - 1):
        i = np.arange(n)
        j = (i + 1) % n
        lo, hi = r * n, (r + 1) * n
        tris += [np.column_stack([lo + i, lo + j, hi + j]), np.column_stack([lo + i, hi + j, hi + i])]
    return v, np.concatenate(tris)


def ellipse_perimeter(a: float, b: float) -> float:
    """Ramanujan's second approximation (relative error ~1e-10 at this eccentricity)."""
    h = ((a - b) / (a + b)) ** 2
    return math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))


def test_girth_of_an_elliptic_tube_is_its_perimeter():
    a, b = 0.17, 0.11
    v, f = tube((0.3, -0.2), a, b)
    for z in (0.1, 0.5, 0.93):          # between the rings: the section interpolates the edges
        assert circumference(v, f, z) == pytest.approx(ellipse_perimeter(a, b), rel=1e-4)
    assert circumference(v, f, 1.5) == 0.0          # the plane misses it


def test_tape_spans_the_hollow_between_two_legs():
    """Two round legs of radius r, centres d apart: a tape around both is 2 pi r + 2 d."""
    r, d = 0.07, 0.2
    v1, f1 = tube((-d / 2, 0.0), r, r)
    v2, f2 = tube((d / 2, 0.0), r, r)
    v, f = np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])
    assert circumference(v, f, 0.4) == pytest.approx(2 * math.pi * r + 2 * d, rel=1e-4)
    # the points outline both loops: each of a leg's 720 upright and 720 diagonal edges crosses once
    p = section_points(v, mesh_edges(f), 0.4)
    assert np.sum(p[:, 0] < 0) == np.sum(p[:, 0] > 0) == 1440
    assert np.allclose(np.hypot(np.abs(p[:, 0]) - d / 2, p[:, 1]).max(), r)


def test_hull_perimeter_degenerate_inputs():
    assert hull_perimeter(np.zeros((2, 2))) == 0.0
    assert hull_perimeter(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])) == 0.0
    assert hull_perimeter(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])) == pytest.approx(4.0)


def test_mean_body_measurements_are_plausible(model):
    m = measure_shape(model)
    assert set(MEASUREMENTS) <= set(m)
    assert 1.55 < m["height"] < 1.85
    assert 0.80 < m["chest"] < 1.10
    assert 0.62 < m["waist"] < 0.95
    assert 0.85 < m["hip"] < 1.15
    assert 0.70 < m["inseam"] < 0.90
    assert 0.30 < m["shoulder_width"] < 0.45
    assert 0.40 < m["arm_length"] < 0.60
    assert m["waist"] < m["chest"] and m["waist"] < m["hip"]
    lv = m["levels"]
    assert lv["crotch"] < lv["hip"] < lv["waist"] < lv["chest"] < lv["armpit"]
    # the arms are left out: the whole mesh's section at the chest level, arms included, is far wider
    v = model.rest_vertices()
    with_arms = hull_perimeter(section_points(v, mesh_edges(model.triangles), lv["chest"]))
    assert with_arms > m["chest"] + 0.2


def test_measurements_follow_a_scaled_body(model):
    """Widening the body by 10 % widens every girth and the shoulders by 10 % and leaves the
    lengths; making it 5 % taller (about the floor) scales height and inseam by 5 %."""
    v = model.rest_vertices()
    edges = trunk_edges(model)
    m = measure_body(model, v, edges)
    wide = measure_body(model, v * [1.1, 1.1, 1.0], edges)
    for k in ("waist", "hip", "shoulder_width"):
        assert wide[k] == pytest.approx(1.1 * m[k], rel=1e-9)
    # the armpit gap widens too, so the chest may be taken a little higher: at least 10 % more
    assert 1.1 * m["chest"] * (1 - 1e-9) <= wide["chest"] < 1.1 * m["chest"] * 1.03
    for k in ("height", "inseam"):
        assert wide[k] == pytest.approx(m[k], rel=1e-9)
    floor = v[:, 2].min()
    tall = v.copy()
    tall[:, 2] = floor + 1.05 * (v[:, 2] - floor)
    t = measure_body(model, tall, edges)
    for k in ("height", "inseam"):
        assert t[k] == pytest.approx(1.05 * m[k], rel=1e-6)


def test_measurements_grow_with_height_and_weight(model, sampler):
    from core.fit.personalize import shape_for_height

    short, tall = measure_shape(model, shape_for_height(model, 1.6)), measure_shape(model, shape_for_height(model, 1.85))
    assert short["height"] == pytest.approx(1.6, abs=2e-3) and tall["height"] == pytest.approx(1.85, abs=2e-3)
    for k in ("inseam", "arm_length", "shoulder_width"):
        assert tall[k] > short[k]
    # MakeHuman's weight modifier: the same body lighter and heavier
    w = sampler.param_names.index("weight")
    bodies = []
    for weight in (0.2, 0.5, 0.9):
        p = sampler.default_params()
        p[w] = weight
        verts = np.asarray(sampler.vertices64(p)[: model.n_vertices], dtype=np.float64)
        bodies.append(measure_body(model, verts))
    for k in ("chest", "waist", "hip"):
        assert bodies[0][k] < bodies[1][k] < bodies[2][k], k
    assert bodies[2]["waist"] - bodies[0]["waist"] > 0.05


def test_wrong_mesh_size_is_refused(model):
    with pytest.raises(ValueError, match="expected"):
        measure_body(model, np.zeros((10, 3)))
