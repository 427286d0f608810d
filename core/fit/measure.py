"""Body measurements of a rest mesh, as a tailor's tape would take them.

All lengths are metres, in the model frame (Z up, the person faces -Y), on a rest mesh in the
model's topology (P, 3) (e.g. `model.rest_vertices(shape)`). The landmarks come from the
skeleton the mesh implies (`model.regressor @ vertices`: the bone heads and tails), so they move
with the body:

- height: top of the head minus the soles (the lowest point).
- chest, waist and hip circumferences: the perimeter of the convex hull of a horizontal cross
  section of the trunk, which is what a tape pulled tight around the body measures (it bridges
  the hollows, e.g. between the breasts or the buttocks). The arms are taken out of the section
  first: in MakeHuman's rest pose they hang ~42 deg from the body and at chest height the upper
  arm nearly touches the trunk, so every face with a vertex skinned mostly to an arm bone is left
  out. The chest is the largest girth between the middle of the Spine bone and 5 cm below the
  shoulder joints (the armpits), the waist the smallest between the LowerBack and Spine1 heads,
  the hips the largest between the crotch and 2 cm above the Hips joint (the fullest part of the
  buttocks); the legs below the crotch are two loops, and the hull then runs around both, as the
  tape does.
- inseam: crotch (the lowest vertex on the body's mid-plane x = 0 below the Hips joint) to the
  floor (the lowest point).
- shoulder width: between the two shoulder joints (LeftArm and RightArm heads).
- arm length: shoulder joint to elbow to wrist (LeftArm, LeftForeArm, LeftHand heads), the mean
  of both sides.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

SLICE_STEP = 0.005           # m between the horizontal sections searched for a girth
ARM_BONES = ("Arm", "ForeArm", "Hand", "Thumb", "FingerBase", "HandFinger1")
ARMPIT_GAP = 0.01           # m: the clearance between trunk and arm that a clean chest section needs
MIDPLANE_TOL = 1e-3          # m: vertices this close to x = 0 are on the mid-plane (the mesh is symmetric)

# name -> (label, what it is); the order of the report's table
MEASUREMENTS = {
    "height": "height",
    "chest": "chest circumference",
    "waist": "waist circumference",
    "hip": "hip circumference",
    "inseam": "inseam (crotch to floor)",
    "shoulder_width": "shoulder width (between the shoulder joints)",
    "arm_length": "arm length (shoulder to wrist)",
}

# name -> one line saying how it is taken (the module docstring has the details); written with
# the values into measurements.json / .csv
DEFINITIONS = {
    "height": "top of the head minus the soles (the lowest point) of the rest mesh",
    "chest": "largest tape girth (convex hull of the trunk's horizontal section, arms left out) "
             "between mid-spine and the armpits",
    "waist": "smallest tape girth of the trunk between the LowerBack and Spine1 joints",
    "hip": "largest tape girth between the crotch and 2 cm above the Hips joint (around both legs)",
    "inseam": "crotch (lowest mid-plane vertex below the Hips joint) to the floor",
    "shoulder_width": "distance between the two shoulder joints (LeftArm and RightArm heads)",
    "arm_length": "shoulder joint to elbow to wrist (LeftArm, LeftForeArm, LeftHand heads), mean of both sides",
}


def section_points(vertices: np.ndarray, edges: np.ndarray, z: float) -> np.ndarray:
    """Points (N, 2) (x, y) where the mesh edges (E, 2) (vertex index pairs into vertices (V, 3))
    cross the horizontal plane at height z (m). Every closed surface the plane cuts contributes
    one point per crossing edge, so the points outline each loop of the cross section."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b = v[edges[:, 0]], v[edges[:, 1]]
    da, db = a[:, 2] - z, b[:, 2] - z
    cross = (da * db < 0) | ((da == 0) & (db != 0))
    t = (da[cross] / (da[cross] - db[cross]))[:, None]
    return (a[cross] + t * (b[cross] - a[cross]))[:, :2]


def hull_ring(points_2d: np.ndarray) -> np.ndarray:
    """The convex hull of points (N, 2) as its corners (K, 2) in counter-clockwise order; empty
    (0, 2) for fewer than 3 points or points on a line."""
    p = np.asarray(points_2d, dtype=np.float64)
    if len(p) < 3:
        return np.zeros((0, 2))
    try:
        return p[ConvexHull(p).vertices]
    except QhullError:
        return np.zeros((0, 2))


def hull_perimeter(points_2d: np.ndarray) -> float:
    """Perimeter (same units) of the convex hull of points (N, 2): the length of a tape pulled
    tight around them; 0 for fewer than 3 points or points on a line."""
    ring = hull_ring(points_2d)
    if len(ring) == 0:
        return 0.0
    return float(np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1).sum())


def circumference(vertices: np.ndarray, triangles: np.ndarray, z: float) -> float:
    """Tape-measure girth (m) of a mesh (vertices (V, 3), triangles (F, 3)) at height z (m): the
    convex-hull perimeter of its horizontal cross section there (0 if the plane misses it)."""
    return hull_perimeter(section_points(vertices, mesh_edges(triangles), z))


def mesh_edges(triangles: np.ndarray) -> np.ndarray:
    """The unique undirected edges (E, 2) of triangles (F, 3)."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


_EDGE_CACHE: dict = {}


def _all_edges(model) -> np.ndarray:
    """mesh_edges of the model's triangles, computed once per model."""
    key = id(model.triangles)
    if key not in _EDGE_CACHE:
        _EDGE_CACHE.clear()
        _EDGE_CACHE[key] = mesh_edges(model.triangles)
    return _EDGE_CACHE[key]


def trunk_edges(model) -> np.ndarray:
    """Edges (E, 2) of the model's triangles without the arms: faces with any vertex whose skin
    weights are mostly (> 0.5) on arm, hand or finger bones are dropped."""
    arm = np.array([any(name.endswith(s) for s in ARM_BONES) and not name.endswith("Shoulder")
                    for name in model.bone_names])
    arm_weight = np.asarray(model.weights[:, np.flatnonzero(arm)].sum(axis=1)).ravel()
    tris = np.asarray(model.triangles, dtype=np.int64)
    keep = ~(arm_weight[tris] > 0.5).any(axis=1)
    return mesh_edges(tris[keep])


def armpit_height(vertices: np.ndarray, all_edges: np.ndarray, trunk: np.ndarray, lo: float, hi: float) -> float:
    """Height z (m) of the armpits: going up from lo in SLICE_STEP steps, the first section where,
    on either side, the whole mesh (all_edges) has points within ARMPIT_GAP outside the trunk's
    (trunk edges) widest point without a gap of ARMPIT_GAP between them; hi if none."""
    for z in np.arange(lo, hi + 1e-9, SLICE_STEP):
        t = section_points(vertices, trunk, z)
        if len(t) < 3:
            continue
        x = section_points(vertices, all_edges, z)[:, 0]
        for side in (1.0, -1.0):
            edge = float((side * t[:, 0]).max())
            outside = np.sort(side * x[side * x > edge])
            if len(outside) == 0:
                continue                      # no arm beside the trunk at this height (arms raised)
            gaps = np.diff(np.concatenate([[edge], outside]))
            # the points just outside the trunk's edge come from faces it shares with the arm; a
            # clean section has a gap of ARMPIT_GAP before the arm's own loop
            if not np.any(gaps >= ARMPIT_GAP):
                return float(z)
    return float(hi)


def _girths(vertices, edges, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Heights (K,) from lo to hi every SLICE_STEP and the girth (K,) at each (m)."""
    if hi <= lo:
        hi = lo + SLICE_STEP
    zs = np.arange(lo, hi + 1e-9, SLICE_STEP)
    return zs, np.array([hull_perimeter(section_points(vertices, edges, z)) for z in zs])


def measure_body(model, vertices: np.ndarray, edges: np.ndarray | None = None) -> dict:
    """Measurements (m) of a rest mesh `vertices` (P, 3) in the model's topology and frame:
    {name: value} for the names of MEASUREMENTS, plus "levels" {chest/waist/hip/crotch: the
    height z (m, model frame) each was taken at, and the armpits'}. `edges`: `trunk_edges(model)`, passed in to
    save recomputing it for many bodies. See the module docstring for the definitions."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.shape != (model.n_vertices, 3):
        raise ValueError(f"rest mesh has shape {v.shape}, expected ({model.n_vertices}, 3)")
    if edges is None:
        edges = trunk_edges(model)
    joints = np.asarray(model.regressor @ v)
    heads = joints[: model.n_bones]

    def head(name):
        return heads[model.bone_index(name)]

    floor, top = float(v[:, 2].min()), float(v[:, 2].max())
    hips_z = float(head("Hips")[2])
    mid = (np.abs(v[:, 0]) < MIDPLANE_TOL) & (v[:, 2] < hips_z)
    crotch = float(v[mid, 2].min()) if mid.any() else float(head("LeftUpLeg")[2])
    shoulder_z = 0.5 * float(head("LeftArm")[2] + head("RightArm")[2])
    spine_mid = 0.5 * float(head("Spine")[2] + head("Spine1")[2])

    armpit = armpit_height(v, _all_edges(model), edges, spine_mid, shoulder_z)
    zs, g = _girths(v, edges, spine_mid, armpit - SLICE_STEP)
    chest_i = int(np.argmax(g))
    chest = (float(g[chest_i]), float(zs[chest_i]))
    zs, g = _girths(v, edges, float(head("LowerBack")[2]), float(head("Spine1")[2]))
    g = np.where(g > 0, g, np.inf)
    waist_i = int(np.argmin(g))
    waist = (float(g[waist_i]), float(zs[waist_i]))
    zs, g = _girths(v, edges, crotch + SLICE_STEP, hips_z + 0.02)
    hip_i = int(np.argmax(g))
    hip = (float(g[hip_i]), float(zs[hip_i]))

    def arm(side):
        a, e, w = head(f"{side}Arm"), head(f"{side}ForeArm"), head(f"{side}Hand")
        return float(np.linalg.norm(e - a) + np.linalg.norm(w - e))

    return {
        "height": top - floor,
        "chest": chest[0], "waist": waist[0], "hip": hip[0],
        "inseam": crotch - floor,
        "shoulder_width": float(np.linalg.norm(head("LeftArm") - head("RightArm"))),
        "arm_length": 0.5 * (arm("Left") + arm("Right")),
        "levels": {"chest": chest[1], "waist": waist[1], "hip": hip[1], "crotch": crotch,
                   "armpit": armpit},
    }


def measure_shape(model, shape=None) -> dict:
    """`measure_body` of the model's rest mesh for shape coefficients (R,) (None: the mean body)."""
    return measure_body(model, model.rest_vertices(shape))
