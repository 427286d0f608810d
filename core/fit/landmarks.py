"""The ends of the arms as fit targets: each view's hand tips, found as geodesic extrema.

Nearest-point and point-to-plane pairs hold the arm's surface but let it slide along its own
axis: the fit can make an arm shorter in shape and reach the same points by turning the shoulder
and the elbow (docs/experiments.md, personalization accuracy, sessions 15-17). The end of the arm
is what fixes its length. It is found the same way on both sides:

- data: the geodesic distance from the chest over a k-nearest-neighbour graph of the view's
  points (thinned to one per VOXEL; edges at most MAX_EDGE long, so that gaps in the image are
  not crossed). Of the points within RADIUS of the current wrist whose nearest visible model
  vertex lies on that side's forearm or hand (not on the thigh it may touch), those within BAND
  of the largest distance are the hand's tip; their centroid is the target;
- model: the surface geodesic from the chest on the mean rest mesh (pose barely changes it, so
  it is made once), over the vertices the view's camera sees near the posed wrist, the same band.

At the true shape and pose of synthetic Kinect v1 views the two centroids differ by 9.5 mm rms
across the camera ray, without bias (6 bodies x 2 views x 2 hands); in 3-D (a 3 cm band) they
differ by 13.4 mm rms, the data's tip 4.7 mm deeper on average (the finger's end is seen at
grazing angles, where depth is noisiest). So only the offset across the ray is a target:
`hand_tip_terms` moves the model's tip vertices, as one rigid set, by it.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ..io.camera import transform
from .energies import Correspondences

HANDS = ("LeftHand", "RightHand")
VOXEL = 0.012              # m: the data points are thinned to one per voxel for the geodesic graph
NEIGHBOURS = 8
MAX_EDGE = 0.05            # m: longer kNN edges are dropped (gaps in the image are not crossed)
RADIUS = 0.25              # m around the posed wrist: the hand and the end of the forearm
BAND = 0.045               # m of geodesic distance below the extremum that count as the tip
MAX_TIP_VERTICES = 40      # model tip vertices per hand in the rows
MIN_TIP = 3                # fewer tip points or vertices: no target for that hand
BORDER_PX = 3              # a data tip this close to the image border is where the image cuts the hand

_MESH_GEO: dict = {}       # id(model) -> (model, (V,) geodesic distance on the rest mean mesh)


def _chest(model, joints: np.ndarray) -> np.ndarray:
    return joints[model.bone_index("Spine1")]


def mesh_geodesic(model) -> np.ndarray:
    """Geodesic distance (V,) m over the edges of the model's mean rest mesh from the vertex
    nearest to the chest joint (Spine1): pose changes barely move it, so it is made once."""
    hit = _MESH_GEO.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    tri = model.triangles
    V = model.mean
    i = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]])
    j = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0]])
    w = np.linalg.norm(V[i] - V[j], axis=1)
    g = coo_matrix((w, (i, j)), shape=(len(V), len(V))).tocsr()
    heads, _ = model.joints(None)
    src = int(np.argmin(np.linalg.norm(V - heads[model.bone_index("Spine1")], axis=1)))
    dist = dijkstra(g, directed=False, indices=src)
    _MESH_GEO[id(model)] = (model, dist)
    return dist


def data_geodesic(points: np.ndarray, source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(subset (n, 3), geodesic distance (n,) m, inf where not connected) over a kNN graph of the
    points (N, 3) thinned to one per VOXEL (a random subset leaves gaps that cut thin limbs off),
    from the subset point nearest to `source` (3,)."""
    cell = np.floor(points / VOXEL).astype(np.int64)
    cell -= cell.min(0)
    key = (cell[:, 0] * (cell[:, 1].max() + 1) + cell[:, 1]) * (cell[:, 2].max() + 1) + cell[:, 2]
    _, first = np.unique(key, return_index=True)
    pts = points[np.sort(first)]
    tree = cKDTree(pts)
    d, j = tree.query(pts, NEIGHBOURS + 1)
    i = np.repeat(np.arange(len(pts)), NEIGHBOURS)
    d, j = d[:, 1:].ravel(), j[:, 1:].ravel()
    ok = np.isfinite(d) & (d <= MAX_EDGE)
    g = coo_matrix((d[ok] + 1e-9, (i[ok], j[ok])), shape=(len(pts), len(pts))).tocsr()
    src = int(tree.query(source)[1])
    return pts, dijkstra(g, directed=False, indices=src)


def hand_tip_terms(model, shape, posed, visible: np.ndarray, view, cache: dict,
                   scale: float = 0.03) -> Correspondences | None:
    """Plane targets for the hands' tips in one view: `Correspondences` whose rows, two per tip
    vertex with the two unit directions across the camera ray through the data tip as normals,
    move each hand's visible tip vertices (at most MAX_TIP_VERTICES of them) by the offset from
    their centroid to the data tip's centroid, across the ray only (the depth of a thin finger's
    end is the noisiest part of a depth image; the surface terms hold the depth). Each hand's
    weights sum to its Geman-McClure weight (c^2 / (c^2 + |offset|^2))^2, c = `scale` (m), fixed
    here, so the rows can stay quadratic: a target far off counts little. None when no hand's tip
    is found (out of view, too few points, or cut by the image border: `_at_border`).

    posed: the `Posed` model (all vertices) in this view's pose, shape (R,) its shape; visible:
    the vertex indices the camera sees; cache: a dict kept over one fit for this view (it holds
    the view's data geodesic)."""
    heads, _ = model.joints(shape)
    joints = np.einsum("bij,bj->bi", posed.kin.R, heads) + posed.kin.t
    if "geo" not in cache:
        cache["geo"] = data_geodesic(view.points, _chest(model, joints))
    pts, geo = cache["geo"]
    mgeo = mesh_geodesic(model)
    dominant = dominant_bones(model)
    V = posed.vertices
    wrists = [joints[model.bone_index(hand)] for hand in HANDS]
    # the visible vertices near either wrist, and the data points near either wrist
    vnear = visible[np.min([np.linalg.norm(V[visible] - w, axis=1) for w in wrists], axis=0) < RADIUS]
    if len(vnear) < MIN_TIP:
        return None
    pnear = np.flatnonzero(np.isfinite(geo) & (np.min([np.linalg.norm(pts - w, axis=1) for w in wrists], axis=0) < RADIUS))
    if len(pnear) < MIN_TIP:
        return None
    _, nv = cKDTree(V[vnear]).query(pts[pnear])
    verts, targets, normals, weights = [], [], [], []
    for hand, wrist in zip(HANDS, wrists):
        # only points whose nearest visible vertex lies on this hand or forearm (not the thigh)
        near = pnear[_arm_bone(model, dominant[vnear[nv]], hand)
                     & (np.linalg.norm(pts[pnear] - wrist, axis=1) < RADIUS)]
        mv = vnear[_arm_bone(model, dominant[vnear], hand) & (np.linalg.norm(V[vnear] - wrist, axis=1) < RADIUS)]
        if len(near) < MIN_TIP or len(mv) < MIN_TIP:
            continue
        tip = near[geo[near] >= geo[near].max() - BAND]
        mtip = mv[mgeo[mv] >= mgeo[mv].max() - BAND]
        if len(tip) < MIN_TIP or _at_border(view, pts[tip]):
            continue
        centre = pts[tip].mean(0)
        ray = centre - view.camera_centre
        ray /= np.linalg.norm(ray)
        e1 = np.cross(ray, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(ray, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(ray, e1)
        offset = centre - V[mtip].mean(0)
        offset -= (offset @ ray) * ray
        robust = (scale ** 2 / (scale ** 2 + float(offset @ offset))) ** 2
        if len(mtip) > MAX_TIP_VERTICES:        # a rigid pull: a spread-out subset carries it
            mtip = mtip[np.linspace(0, len(mtip) - 1, MAX_TIP_VERTICES).astype(int)]
        n = len(mtip)
        verts.append(np.repeat(mtip, 2))
        targets.append(np.repeat(V[mtip] + offset, 2, axis=0))
        normals.append(np.tile(np.stack([e1, e2]), (n, 1)))
        weights.append(np.full(2 * n, robust / n))
    if not verts:
        return None
    return Correspondences(vertex=np.concatenate(verts), target=np.concatenate(targets),
                           normal=np.concatenate(normals), weight=np.concatenate(weights))


def _at_border(view, points: np.ndarray) -> bool:
    """Whether any of the points (n, 3, this view's model frame) projects within BORDER_PX of the
    view's image border: there the image, not the hand, ends (no target then)."""
    cam = view.camera
    uv = cam.project(transform(view.cam_from_model, points))
    return bool(np.any((uv[:, 0] < BORDER_PX) | (uv[:, 0] > cam.width - 1 - BORDER_PX)
                       | (uv[:, 1] < BORDER_PX) | (uv[:, 1] > cam.height - 1 - BORDER_PX)))


_ARM_BONES: dict = {}
_DOMINANT: dict = {}


def dominant_bones(model) -> np.ndarray:
    """The dominant skin bone of every vertex (V,) int, made once per model (a sparse argmax
    over the skin weights takes a tenth of a second)."""
    hit = _DOMINANT.get(id(model))
    if hit is None or hit[0] is not model:
        hit = _DOMINANT[id(model)] = (model, np.asarray(model.weights.argmax(axis=1)).ravel())
    return hit[1]


def _arm_bone(model, dominant: np.ndarray, hand: str) -> np.ndarray:
    """Mask: the dominant bones `dominant` (n,) are `hand`'s side's forearm, hand or fingers."""
    key = (id(model), hand)
    hit = _ARM_BONES.get(key)
    if hit is None or hit[0] is not model:
        side = "Left" if hand.startswith("Left") else "Right"
        letter = side[0]
        names = model.bone_names
        ok = np.array([n.startswith(side) and any(k in n for k in ("ForeArm", "Hand", "Finger"))
                       or n == f"{letter}Thumb" for n in names])
        hit = _ARM_BONES[key] = (model, ok)
    return hit[1][dominant]
