"""Personalization: one body shape phi and one pose per view from depth views or a full scan.

The method (Helten et al. 2013, sect. 3.2, with the seed's derivatives), and what we added:

1. Initial alignment. The camera does not move between the front and the back image, so both
   views share one frame: "up" from the floor plane (or the camera's -y without a floor), model
   +Y horizontally away from the camera (a person facing the camera faces -Y, as the model does),
   the top of the head and the near side of the points matched to the model's. The back view
   starts turned by pi about the vertical. When a view shows the head and the floor, the initial
   shape is the most probable one of that stature (`shape_for_height`).
2. Iterations, coarse to fine (`DEFAULT_STAGES`: pose only first, then shape and pose with
   shrinking distance gates, robust scales and shape prior): pose the model; find the vertices the
   camera sees (z-buffer of the posed mesh); correspondences model -> data (visible vertices to
   their nearest data point) and data -> model (data points to their nearest visible vertex), with
   a normal-compatibility test; then a few Levenberg-Marquardt steps on d_point and d_normal with
   Geman-McClure weights, one phi shared by all views, and these priors:
   - the Mahalanobis shape prior (eigenvalues);
   - an upright-standing pose prior (trunk and head near the rest pose, limbs freer);
   - joint limits;
   - the soles on the floor plane (when one was found), one-sided (`floor_contacts`): the
     lowest sole vertices of each foot stand on it and none goes below it. The feet are often
     cut off or merged with the floor, and without it the legs' length drifts;
   - the back view's root near the front view's (the person turns on the spot);
   - in the shape stages, each hand's tip in each view (`core.fit.landmarks`, the end of the arm
     as a geodesic extremum of the points and of the mesh), across the camera ray: surface pairs
     alone let an arm slide along its own axis and trade its length against the joint angles.
   d_normal (point to plane) carries most of the weight (normal_weight 3, point_weight 0.2):
   nearest-neighbour point-to-point pairs hold surfaces from sliding along each other, so with
   equal weights the fit converges far more slowly (docs/experiments.md, Personalization).
3. Statistics: the distance from every data point to the fitted surface (libigl's
   point_mesh_squared_distance).

A full scan is the same with one "view" that sees every vertex; its units (m, cm, mm), up axis
(Y or Z) and heading are found by trying the candidates with a coarse fit.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..io.camera import Camera, invert, plane_in_model, transform
from .energies import Correspondences
from .problem import Priors, View, fit
from ..body.model import BodyModel
from ..body.skinning import vertex_normals
from .solver import SolverOptions
from .visibility import mesh_normals, visible_vertices
from ..body.poses import turned_pose, sole_vertices


@dataclass
class ViewData:
    """One view of the person in the model-aligned frame.

    points (N, 3) and normals (N, 3) or None: the person's points (m); cam_from_model (4, 4):
    takes this frame to the camera frame (identity for scans); camera: intrinsics for the
    visibility test (None: every vertex counts as visible, as for a full scan); name: label."""

    name: str
    points: np.ndarray
    normals: np.ndarray | None
    cam_from_model: np.ndarray
    camera: Camera | None = None
    floor: np.ndarray | None = None       # (a, b, c, d) in this frame: a x + b y + c z + d = 0, (a, b, c) up
    low: np.ndarray | None = None         # indices of the feet's points next to the floor (`core.fit.toes`)
    feet_points: np.ndarray | None = None  # (n, 3) the same points kept apart, for `core.fit.toes.refine_feet`
    tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self):
        self.tree = cKDTree(self.points)

    @property
    def camera_centre(self) -> np.ndarray:
        return invert(self.cam_from_model)[:3, 3]


@dataclass(frozen=True)
class Stage:
    """One coarse-to-fine stage: outer iterations, correspondence budget per direction, distance
    gate (m), robust scale (m), shape prior weight, whether the shape is free, LM steps each."""

    iterations: int
    samples: int
    gate: float
    robust: float
    shape_prior: float
    fit_shape: bool = True
    lm_steps: int = 4
    components: int | None = None     # free shape components (the rest held by a stiff prior)


# Robust scales sit above the noise of a Kinect v1 at 2-3 m (about 1 cm axial, plus disparity
# quantisation): a Geman-McClure scale at the noise level treats good points as half outliers,
# which both slows the fit and biases it. The last stage is where the shape still improves from
# one outer iteration to the next (new correspondences), not within one: 5 iterations of 2 LM
# steps fit the bench's bodies closer than 3 of 4 (docs/experiments.md, session 16).
DEFAULT_STAGES = (
    Stage(iterations=2, samples=600, gate=0.25, robust=0.05, shape_prior=3e-2, fit_shape=False),
    Stage(iterations=3, samples=800, gate=0.12, robust=0.05, shape_prior=1e-2, lm_steps=3),
    Stage(iterations=3, samples=1200, gate=0.08, robust=0.04, shape_prior=3e-3, lm_steps=3),
    Stage(iterations=5, samples=1500, gate=0.06, robust=0.03, shape_prior=1.5e-3, lm_steps=2),
)


# A full scan (noise-free, nothing hidden) supports smaller robust scales and a weaker shape
# prior late, which fit noise-free scans of held-out bodies more closely.
SCAN_STAGES = (
    DEFAULT_STAGES[0],
    Stage(iterations=3, samples=800, gate=0.12, robust=0.05, shape_prior=1e-2, lm_steps=3),
    Stage(iterations=3, samples=1200, gate=0.08, robust=0.03, shape_prior=1e-3, lm_steps=3),
    Stage(iterations=3, samples=1500, gate=0.06, robust=0.02, shape_prior=1e-4),
)


@dataclass
class PersonFit:
    """The result: shape (R,), poses (one (3 + D,) per view), views, statistics, and the quality
    verdict (`core.fit.quality.verdict`; empty until `fit_quality` fills it)."""

    shape: np.ndarray
    poses: list
    views: list
    stats: dict
    quality: dict = field(default_factory=dict)


# --- initial alignment ---------------------------------------------------------------------

def align_view(points_cam: np.ndarray, body: np.ndarray, up_cam: np.ndarray | None = None) -> np.ndarray:
    """cam_from_model (4, 4) that puts a person's camera-frame points (N, 3) upright and centred
    on `body` (V, 3), the model as initially posed for this view (e.g. turned around for a back
    view): model Z = up, model +Y = horizontally away from the camera, the top of the head at the
    body's top, and the near side of the points (a camera sees only that) at the body's near side."""
    up = np.array([0.0, -1.0, 0.0]) if up_cam is None else np.asarray(up_cam, float)
    up = up / np.linalg.norm(up)
    centre = np.median(points_cam, axis=0)
    away = centre - up * (centre @ up)                       # horizontal direction to the person
    away /= np.linalg.norm(away)
    x = np.cross(away, up)
    R_model_from_cam = np.stack([x, away, up])               # rows: model axes in camera coordinates
    p = points_cam @ R_model_from_cam.T
    shift = np.array([np.median(body[:, 0]) - np.median(p[:, 0]),
                      np.percentile(body[:, 1], 5) - np.percentile(p[:, 1], 5),
                      body[:, 2].max() - np.percentile(p[:, 2], 99.8)])
    model_from_cam = np.eye(4)
    model_from_cam[:3, :3] = R_model_from_cam
    model_from_cam[:3, 3] = shift
    return invert(model_from_cam)


# Standing for a scan, people hold the trunk and head upright; limbs vary more. Radians.
POSE_SIGMA = {"Hips": 1e3, "LowerBack": 0.1, "Spine": 0.1, "Spine1": 0.1, "Neck": 0.15, "Neck1": 0.15,
              "Head": 0.2}
LIMB_SIGMA = 0.5


# A full scan shows the whole surface: the fit can then trade a rotation of the clavicles against
# the shape of the shoulders and upper arms (the clavicles and arms turn back a few degrees to
# make up for shoulder shape). A tighter prior on them settles it.
SCAN_EXTRA_SIGMA = {"LeftShoulder": 0.2, "RightShoulder": 0.2}

# Two depth views trade pose against shape the same way, and more: from the true poses held fixed
# the shape of the bench's held-out pairs fits to 5.3 mm, with the poses free to 7.3 mm, most of
# it the hands' place in the rest mesh (4.0 against 8.9 mm): from the truth the clavicles drop
# about 3 deg and the upper arms rise 4.5 deg to make up for the shoulders' shape. A tighter
# prior on the clavicles (docs/experiments.md, session 15) takes part of that back; on the upper
# arms' abduction it does not (its prior is centred on the angle read from the data, a few
# degrees off).
DEPTH_EXTRA_SIGMA = {"LeftShoulder": 0.15, "RightShoulder": 0.15}

# The segmentation removes the points within 2.5 cm of the floor plane (`segment_person`'s
# floor_tol) with the floor; a centimetre more covers the plane's own noise.
FLOOR_BAND = 0.035

# Surface pairs let an arm slide along its own axis, so the shape can shorten an arm that the
# shoulder and elbow then stretch back over the same points; the hands' tips, each view's
# geodesic extremum (`core.fit.landmarks`), fix where the arm ends. The weight of one hand's tip
# in a view, against 0.2 and 3 per surface pair: on the bench's 20 held-out pairs 7.60 / 7.54 ->
# 6.80 / 6.79 mm (fit seeds 0 / 1); 10 to 100 fit about alike (docs/experiments.md, session 17).
HAND_WEIGHT = 30.0


def scan_pose_sigma(model: BodyModel, extra: dict | None = None) -> np.ndarray:
    """Per-DOF standard deviations (D,) of the scanning-pose prior around the rest pose (rad);
    `extra` {bone name: sigma} overrides bones."""
    table = POSE_SIGMA if not extra else {**POSE_SIGMA, **extra}
    return np.array([table.get(model.bone_names[b], LIMB_SIGMA) for b in model.dofs.bone])


# --- correspondences -----------------------------------------------------------------------


def correspondences(vertices: np.ndarray, normals: np.ndarray, visible: np.ndarray, view: ViewData,
                    samples: int, gate: float, rng, min_cos: float = 0.2,
                    floor_band: float = 0.0, low_weight: float = 1.0) -> Correspondences:
    """Model -> data and data -> model pairs (vertex, target, model normal) within `gate` metres
    whose normals agree (cos > `min_cos` when the data has normals); at most `samples` of each,
    drawn at random. Model -> data pairs of vertices seen at grazing angles are kept, though depth
    cameras lose pixels there: the silhouette carries the body's width. Visible vertices less than
    `floor_band` metres above the view's floor plane (when it has one) get no model -> data pair:
    the segmentation removed the points there with the floor, so their nearest points lie higher
    up the foot and would pull the soles up."""
    src = visible
    if floor_band > 0 and view.floor is not None:
        src = visible[vertices[visible] @ view.floor[:3] + view.floor[3] >= floor_band]
    vis = src if len(src) <= samples else rng.choice(src, samples, replace=False)
    d1, j1 = view.tree.query(vertices[vis], distance_upper_bound=gate)
    ok1 = np.isfinite(d1)
    pairs_v, pairs_t = [vis[ok1]], [view.points[j1[ok1]]]
    dn = [view.normals[j1[ok1]]] if view.normals is not None else None
    # data -> model against the visible vertices
    tree = cKDTree(vertices[visible])
    n_data = len(view.points)
    di = np.arange(n_data) if n_data <= samples else rng.choice(n_data, samples, replace=False)
    if view.low is not None and n_data > samples:
        # every point of the feet next to the floor: the only data on where the toes end
        di = np.union1d(di, view.low)
    d2, j2 = tree.query(view.points[di], distance_upper_bound=gate)
    ok2 = np.isfinite(d2)
    pairs_v.append(visible[j2[ok2]])
    pairs_t.append(view.points[di[ok2]])
    weight = None
    if view.low is not None and low_weight != 1.0:
        weight = np.ones(len(pairs_v[0]) + int(ok2.sum()))
        weight[len(pairs_v[0]):][np.isin(di[ok2], view.low)] = low_weight
    if dn is not None:
        dn.append(view.normals[di[ok2]])
    vertex = np.concatenate(pairs_v)
    target = np.concatenate(pairs_t)
    normal = normals[vertex]
    keep = np.ones(len(vertex), bool)
    if dn is not None:
        keep = np.einsum("ij,ij->i", normal, np.concatenate(dn)) > min_cos
    return Correspondences(vertex=vertex[keep], target=target[keep], normal=normal[keep],
                           weight=None if weight is None else weight[keep])


# --- the fit -------------------------------------------------------------------------------

# The top of the head is seen at grazing angles, where depth cameras drop pixels, and people stand
# a little lower than the rest mesh's straight pose: the segmented stature reads low by about 4 cm
# on our synthetic Kinect v1 views. Part of that is added back for the initial shape.
STATURE_BIAS = 0.03


def shape_for_height(model: BodyModel, height: float) -> np.ndarray:
    """The most probable shape (R,) of a given standing height (m): the minimum-Mahalanobis-norm
    phi with top-of-head z minus sole z = height (linear in phi for fixed top and sole vertices).
    Starting the fit there matters: from the mean body, a person 20 cm taller or shorter leaves
    the feet or the head outside the correspondence gates."""
    top, bottom = int(np.argmax(model.mean[:, 2])), int(np.argmin(model.mean[:, 2]))
    h0 = model.mean[top, 2] - model.mean[bottom, 2]
    g = model.basis[:, top, 2] - model.basis[:, bottom, 2]
    lam = model.variances
    return lam * g * (float(height) - h0) / float(g @ (lam * g))


def floor_terms(soles: np.ndarray, positions: np.ndarray, floor: np.ndarray) -> Correspondences:
    """Plane constraints that put vertices `soles` (posed at `positions` (N, 3)) on the floor
    plane (a, b, c, d): targets on the plane, the plane's normal as N."""
    n, d = floor[:3], floor[3]
    target = positions - np.outer(positions @ n + d, n)
    return Correspondences(vertex=soles, target=target, normal=np.tile(n, (len(soles), 1)))


def floor_contacts(soles: np.ndarray, positions: np.ndarray, floor: np.ndarray, feet: np.ndarray | None = None,
                   lowest: int = 3) -> Correspondences:
    """One-sided floor constraints: `floor_terms` for the sole vertices `soles` (posed at
    `positions` (N, 3)) that are below the plane, and for the `lowest` vertices of each foot
    (`feet` (N,) labels, e.g. the sign of the rest x; None: one group), which stand on it.

    Pulling every sole vertex onto the plane (as `floor_terms` alone does) is biased: a real sole
    is not flat, a foot is a little rolled or pitched, and the mean body's "within 1 cm of the
    lowest point" includes vertices that stand above the floor; forcing them down squashes the
    legs and shifts the body along the vertical."""
    n, d = floor[:3], floor[3]
    h = positions @ n + d
    active = h < 0
    groups = np.zeros(len(soles), int) if feet is None else np.asarray(feet)
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        active[idx[np.argsort(h[idx])[:lowest]]] = True
    return floor_terms(soles[active], positions[active], floor)


ARM_CANDIDATES = (None, 20.0, 6.0)   # initial arm abduction (deg): rest (~42), lowered, hanging


def with_arms(model: BodyModel, pose: np.ndarray, abduction: float | None) -> np.ndarray:
    """`pose` with both upper arms held `abduction` degrees from the body (None: unchanged)."""
    if abduction is None:
        return pose
    from ..body.poses import abduct_arms

    pose = pose.copy()
    abduct_arms(model, pose, abduction, abduction)
    return pose


def personalize(model: BodyModel, views: list[ViewData], poses0: list[np.ndarray],
                stages=None, normal_weight: float = 3.0, seed: int = 0,
                progress=None, shape0=None, placement: float = 0.1, pose_prior: float = 0.1,
                floor_weight: float = 5.0, arm_candidates=ARM_CANDIDATES, point_weight: float = 0.2,
                one_sided_floor: bool = True, min_cos: float = 0.2,
                pose_sigma: np.ndarray | None = None, arm_init: str = "data",
                floor_band: float = FLOOR_BAND, hand_weight: float = HAND_WEIGHT,
                crotch_weight: float = 0.0, low_weight: float = 1.0, statistics: bool = True) -> PersonFit:
    """Fit one shape and a pose per view. progress(fraction, message) may return True to cancel.

    stages: the coarse-to-fine schedule (None: `DEFAULT_STAGES`); point_weight, normal_weight:
    the weights of d_point and d_normal; one_sided_floor: `floor_contacts` instead of pulling
    every sole vertex onto the floor (`floor_terms`); min_cos: the normal-compatibility threshold
    of the correspondences; pose_sigma (D,): the pose prior's standard deviations (rad; None:
    `scan_pose_sigma(model, DEPTH_EXTRA_SIGMA)` when every view has a camera, else
    `scan_pose_sigma(model)`); floor_band (m): no model -> data pairs for vertices this close to a
    view's floor (`correspondences`); hand_weight: the weight of each hand's tip target per view
    in the shape stages (`core.fit.landmarks.hand_tip_terms`; 0: none); crotch_weight: the
    weight of the crotch's height target per view in the shape stages (`core.fit.crotch`; 0: none);
    statistics: False leaves `fit_statistics` out of the result's stats (a caller that changes the fit after).

    People do not all hold their arms like the model's rest pose, and ICP alone does not swing an
    arm 40 degrees. arm_init "data": each view's arms start at the abduction read from its points
    (`core.fit.init_pose.estimate_arms`), and the pose prior is centred there; "fixed": the first
    stage runs once from each initial arm pose in `arm_candidates` and the one whose fit leaves the
    smallest data residual goes on. Neither is used without `arm_candidates`, or when the first
    stage fits the shape (a scan's refinement)."""
    if arm_init not in ("data", "fixed"):
        raise ValueError(f"arm_init must be 'data' or 'fixed', not {arm_init!r}")
    stages = DEFAULT_STAGES if stages is None else stages
    if pose_sigma is None and views and all(v.camera is not None for v in views):
        pose_sigma = scan_pose_sigma(model, DEPTH_EXTRA_SIGMA)
    kw = dict(normal_weight=normal_weight, seed=seed, placement=placement, pose_prior=pose_prior, pose_sigma=pose_sigma,
              floor_weight=floor_weight, point_weight=point_weight,
              one_sided_floor=one_sided_floor, min_cos=min_cos, floor_band=floor_band,
              hand_weight=hand_weight, crotch_weight=crotch_weight, low_weight=low_weight)
    if (arm_init == "data" and arm_candidates and stages and not stages[0].fit_shape
            and all(v.camera is not None for v in views)):
        return _fit_from_data_arms(model, views, poses0, stages, shape0, progress, kw, statistics)
    if arm_candidates and len(arm_candidates) > 1 and stages and not stages[0].fit_shape:
        first, rest = (stages[0],), tuple(stages[1:])
        n = len(arm_candidates)
        # progress over the whole fit: each candidate's first stage, then the remaining stages
        unit = 1.0 / (n * first[0].iterations + sum(s.iterations for s in rest))
        tries = []
        for i, arms in enumerate(arm_candidates):
            start = [with_arms(model, p, arms) for p in poses0]
            sub = sub_progress(progress, i * first[0].iterations * unit, (i + 1) * first[0].iterations * unit,
                               f"initial arms {'as in the rest pose' if arms is None else f'{arms:g} deg'} ({i + 1}/{n})")
            t = _run_stages(model, views, start, first, shape0=shape0, statistics=False, progress=sub, **kw)
            tries.append((_quick_score(model, t.shape, t.poses, views), arms, t))
        _, arms, best = min(tries, key=lambda c: c[0])
        # the pose prior is centred on the arm pose that won: the limbs stay free to settle
        # near it rather than being pulled back to the model's rest pose
        mean = with_arms(model, model.zero_pose(), arms)[3:]
        result = _run_stages(model, views, best.poses, rest, shape0=best.shape,
                             progress=sub_progress(progress, n * first[0].iterations * unit, 1.0, "refining"),
                             pose_mean=mean, statistics=statistics, **kw)
        result.stats["initial_arm_abduction_deg"] = arms
        return result
    return _run_stages(model, views, poses0, stages, shape0=shape0, progress=progress, statistics=statistics, **kw)


def _fit_from_data_arms(model: BodyModel, views, poses0, stages, shape0, progress, kw,
                        statistics: bool = True) -> PersonFit:
    """`personalize` with each view's arms started where its points hold them
    (`core.fit.init_pose`), the pose prior centred on their mean over the views."""
    from .init_pose import arm_table, arms_pose, estimate_arms
    from ..body.poses import rest_arm_abduction

    rest = rest_arm_abduction(model)
    starts, found = [], []
    shape = np.zeros(model.n_components) if shape0 is None else np.asarray(shape0, float)
    table = arm_table(model, shape, poses0[0])
    for view, pose in zip(views, poses0):
        est = estimate_arms(model, shape, pose, view.points, table)
        starts.append(arms_pose(model, pose, est["left"], est["right"]))
        found.append({"left": est["left"], "right": est["right"]})
    left = [f["left"] for f in found if f["left"] is not None]
    right = [f["right"] for f in found if f["right"] is not None]
    mean = arms_pose(model, model.zero_pose(), float(np.mean(left)) if left else rest,
                     float(np.mean(right)) if right else rest)[3:]
    first, rest_stages = (stages[0],), tuple(stages[1:])
    unit = 1.0 / sum(s.iterations for s in stages)
    text = ", ".join(f"{v.name} {f['left'] if f['left'] is not None else 'rest'}/"
                     f"{f['right'] if f['right'] is not None else 'rest'} deg" for v, f in zip(views, found))
    t0 = time.perf_counter()
    start = _run_stages(model, views, starts, first, shape0=shape0, statistics=False, pose_mean=mean,
                        progress=sub_progress(progress, 0.0, first[0].iterations * unit,
                                              f"initial arms from the data (left/right: {text})"), **kw)
    result = _run_stages(model, views, start.poses, rest_stages, shape0=start.shape, pose_mean=mean,
                         progress=sub_progress(progress, first[0].iterations * unit, 1.0, "refining"),
                         statistics=statistics, **kw)
    result.stats["seconds"] = round(time.perf_counter() - t0, 3)
    result.stats["initial_arm_abduction_deg"] = {v.name: f for v, f in zip(views, found)}
    return result


def sub_progress(progress, lo: float, hi: float, label: str):
    """progress(fraction, message) for one part of a longer job: maps the part's fraction 0..1 to
    lo..hi of the whole and prefixes its messages; its True (cancel) is passed back. None stays None."""
    if progress is None:
        return None
    return lambda fraction, message: progress(lo + (hi - lo) * fraction, f"{label}: {message}")


def _quick_score(model: BodyModel, shape, poses, views, samples: int = 3000) -> float:
    """Median distances (m) both ways, data -> posed vertices and visible vertices -> data, summed:
    a cheap ranking of fits (a body part held where there is no data scores badly too)."""
    rng = np.random.default_rng(0)
    score = 0.0
    for view, pose in zip(views, poses):
        V = model.pose(shape, pose).vertices
        vis = visible_vertices(model, V, mesh_normals(model, V), view)
        pts = view.points if len(view.points) <= samples else view.points[rng.choice(len(view.points), samples, replace=False)]
        score += np.median(cKDTree(V[vis]).query(pts)[0]) + np.median(view.tree.query(V[vis])[0])
    return float(score)


def _run_stages(model: BodyModel, views, poses0, stages, normal_weight, seed, progress=None,
                shape0=None, placement=0.1, pose_prior=0.1, floor_weight=5.0, pose_mean=None,
                statistics: bool = True, point_weight: float = 0.2,
                one_sided_floor: bool = True, min_cos: float = 0.2,
                pose_sigma: np.ndarray | None = None, floor_band: float = 0.0,
                hand_weight: float = 0.0, crotch_weight: float = 0.0, low_weight: float = 1.0) -> PersonFit:
    t0 = time.perf_counter()
    hand_caches = [{} for _ in views]
    if hand_weight > 0:
        from .landmarks import hand_tip_terms
    rng = np.random.default_rng(seed)
    shape = np.zeros(model.n_components) if shape0 is None else np.asarray(shape0, float)
    poses = [np.asarray(p, float).copy() for p in poses0]
    total = sum(s.iterations for s in stages)
    soles = sole_vertices(model)
    feet = np.sign(model.mean[soles, 0])
    done = 0
    lm_iterations = 0
    for stage in stages:
        for _ in range(stage.iterations):
            fit_views, floors = [], []
            for k, (view, pose) in enumerate(zip(views, poses)):
                posed = model.pose(shape, pose)
                normals = mesh_normals(model, posed.vertices)
                vis = visible_vertices(model, posed.vertices, normals, view)
                corr = correspondences(posed.vertices, normals, vis, view, stage.samples, stage.gate, rng,
                                       min_cos=min_cos, floor_band=floor_band, low_weight=low_weight)
                fit_views.append(View(corr, point_weight=point_weight, normal_weight=normal_weight))
                terms = []      # plane rows in this view's pose (weight: plane_w times theirs)
                has_floor = view.floor is not None and floor_weight > 0
                plane_w = floor_weight if has_floor else 1.0
                if has_floor:
                    terms.append(floor_contacts(soles, posed.vertices[soles], view.floor, feet) if one_sided_floor
                                 else floor_terms(soles, posed.vertices[soles], view.floor))
                if hand_weight > 0 and stage.fit_shape and view.camera is not None:
                    ht = hand_tip_terms(model, shape, posed, vis, view, hand_caches[k], scale=stage.robust)
                    if ht is not None:
                        # its own robust weights (`hand_tip_terms`): quadratic rows, as the floor's
                        terms.append(Correspondences(ht.vertex, ht.target, ht.normal,
                                                     hand_weight / plane_w * ht.weights()))
                if crotch_weight > 0 and stage.fit_shape and view.camera is not None:
                    from .crotch import crotch_terms
                    ct = crotch_terms(model, posed.vertices, view, scale=stage.robust)
                    if ct is not None:
                        terms.append(Correspondences(ct.vertex, ct.target, ct.normal,
                                                     crotch_weight / plane_w * ct.weights()))
                if terms:
                    floors.append(View(_join(terms), point_weight=0.0, pose_of=k, robust=False,
                                       normal_weight=plane_w))
            if min(len(v.corr.vertex) for v in fit_views) < 50:
                raise RuntimeError("too few correspondences between the body model and the points: "
                                   "is the person in view and upright?")
            prior = np.full(model.n_components, stage.shape_prior)
            if stage.components is not None:
                prior[stage.components:] = 1e3      # coarse to fine in shape: the leading components first
            priors = Priors(shape=prior, limits=1.0, placement=placement, pose=pose_prior,
                            pose_mean=pose_mean, pose_sigma=scan_pose_sigma(model) if pose_sigma is None else pose_sigma)
            options = SolverOptions(max_iterations=stage.lm_steps, rel_tol=1e-6, robust="geman-mcclure",
                                    robust_scale=stage.robust)
            shape, poses, res = fit(model, fit_views + floors, shape, poses, fit_shape=stage.fit_shape,
                                    priors=priors, options=options)
            lm_iterations += res.iterations
            done += 1
            if progress is not None and progress(done / total, f"iteration {done}/{total}: "
                                                 f"energy {res.energy:.4g}"):
                raise KeyboardInterrupt("cancelled")
    stats = fit_statistics(model, shape, poses, views) if statistics else {}
    stats.update(iterations=total, lm_iterations=lm_iterations, seconds=round(time.perf_counter() - t0, 3))
    return PersonFit(shape=shape, poses=poses, views=views, stats=stats)


def _join(terms: list) -> Correspondences:
    """One `Correspondences` of several with normals (weights None counting as ones)."""
    if len(terms) == 1:
        return terms[0]
    return Correspondences(vertex=np.concatenate([t.vertex for t in terms]),
                           target=np.concatenate([t.target for t in terms]),
                           normal=np.concatenate([t.normal for t in terms]),
                           weight=np.concatenate([t.weights() for t in terms]))


_SURFACES: dict = {}      # id(view) -> (model, shape, pose, view, surface): `_view_surface`'s last results


def _view_surface(model: BodyModel, shape, pose, view: ViewData, max_points: int = 10000) -> dict:
    """The fitted, posed surface against one view's points: posed vertices "V" (V, 3), the
    visible vertex indices "visible", a fixed random subset "points" (n, 3) of at most
    `max_points` data points (seed 0) and libigl's point_mesh_squared_distance of them to the
    surface, "nearest" (squared distances (n,), faces (n,), closest points (n, 3)).

    `fit_statistics` and `fit_quality` both need it for the same fit; the exact distances are
    their costly part, so the last results per view are kept and reused when the model, shape,
    pose and view are the same."""
    import igl

    shape = np.asarray(shape, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    hit = _SURFACES.get(id(view))
    if (hit is not None and hit[0] is model and hit[3] is view and np.array_equal(hit[1], shape)
            and np.array_equal(hit[2], pose)):
        return hit[4]
    V = model.pose(shape, pose).vertices
    vis = visible_vertices(model, V, mesh_normals(model, V), view)
    pts = view.points
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    pts = np.asarray(pts, dtype=np.float64)
    nearest = igl.point_mesh_squared_distance(pts, V, model.triangles.astype(np.int64))
    surface = {"V": V, "visible": vis, "points": pts, "nearest": nearest}
    if len(_SURFACES) >= 4:             # a fit has one or two views: keep little alive
        _SURFACES.clear()
    _SURFACES[id(view)] = (model, shape.copy(), pose.copy(), view, surface)
    return surface


def fit_statistics(model: BodyModel, shape, poses, views, max_points: int = 10000) -> dict:
    """Distances (mm) from each view's points to the fitted, posed surface, and from its visible
    vertices to the nearest point. Views with more than `max_points` points are measured on a
    fixed random subset of that many: the exact distance to the surface is the costly part, and
    the mean and median barely move. "points" is the view's full count."""
    out = {}
    all_d, all_m = [], []
    for view, pose in zip(views, poses):
        surface = _view_surface(model, shape, pose, view, max_points)
        d = 1000 * np.sqrt(surface["nearest"][0])
        dm = 1000 * view.tree.query(surface["V"][surface["visible"]])[0]
        all_d.append(d)
        all_m.append(dm)
        out[view.name] = {"points": int(len(view.points)), "residual_mean_mm": round(float(d.mean()), 3),
                          "residual_median_mm": round(float(np.median(d)), 3),
                          "model_to_data_median_mm": round(float(np.median(dm)), 3)}
    d = np.concatenate(all_d)
    out["residual_mean_mm"] = round(float(d.mean()), 3)
    out["residual_median_mm"] = round(float(np.median(d)), 3)
    out["model_to_data_median_mm"] = round(float(np.median(np.concatenate(all_m))), 3)
    return out


def fit_quality(model: BodyModel, shape, poses, views, notes: list[str] | None = None) -> dict:
    """The quality verdict (`core.fit.quality.verdict`) of a fitted shape and poses on the views:
    per view the share of points off the model and the residuals by body part; `notes`: warnings
    from elsewhere (the segmentation's) that make it poor too."""
    from .quality import verdict, vertex_parts, view_quality

    parts = vertex_parts(model)
    out = {}
    for view, pose in zip(views, poses):
        surface = _view_surface(model, shape, pose, view)
        vis = surface["visible"] if view.camera is not None else None
        out[view.name] = view_quality(view.points, surface["V"], model.triangles, parts, vis, view.tree,
                                      nearest=(surface["points"], surface["nearest"]))
    return verdict(out, notes)


def segmentation_notes(model: BodyModel, shape, segs: dict) -> list[str]:
    """Warnings about what the views do not show, from their segmentations {view name:
    Segmentation}: the head out of view in every image, so that the height is the shape prior's
    guess from the body below it."""
    notes = []
    if segs and all("top" in s.cut_sides for s in segs.values()):
        notes.append(f"the top of the head is out of view in every image: the height ({model.height(shape):.2f} m) "
                     f"is not measured, only inferred from the body below it; move the camera back or tilt it up")
    return notes


# --- from files ----------------------------------------------------------------------------

def view_from_depth(model: BodyModel, path, camera: Camera, name: str, initial_pose: np.ndarray,
                    pixel=None, far: float = 6.0, frame: np.ndarray | None = None, shape=None,
                    point=None, cloud_camera: Camera | None = None, low_feet: bool | str = False):
    """Read a view (a depth image, or a point cloud: see `core.io.views.read_view`), segment the
    person, align it: (ViewData, Segmentation, own alignment).

    pixel (u, v) or point (x, y, z) (camera frame, m; used when pixel is None): on the person when
    several are in view. cloud_camera: the camera to render an unorganized cloud with (None: one
    chosen from the cloud). frame: a cam_from_model to express the points in (the first view's,
    so that all views share one frame); by default the view's own alignment. low_feet: True gives
    the feet's points that the floor removal took back to the view's points (`core.fit.toes`);
    "refine" keeps them apart in its feet_points (for `core.fit.toes.refine_feet`)."""
    from ..io.views import read_view

    grid = read_view(path, camera, cloud_camera)
    if pixel is None and point is not None:
        pixel = _pixel_of_point(grid, point, path)
    return view_from_points(model, grid.points, grid.valid, grid.camera, name, initial_pose, pixel, far, frame,
                            source=path, shape=shape, low_feet=low_feet)


def _pixel_of_point(grid, point, path) -> tuple[int, int]:
    """The pixel (u, v) of the grid's valid point nearest to `point` (x, y, z)."""
    from ..errors import InputError

    point = np.asarray(point, dtype=np.float64)
    P = grid.points[grid.valid]
    d = np.linalg.norm(P - point, axis=1)
    i = int(np.argmin(d))
    if d[i] > 0.1:
        raise InputError(path, f"point ({', '.join(f'{c:g}' for c in point)}) is {d[i]:.2f} m from the "
                               f"nearest point of the view: give a point on the person (camera frame, m)")
    v, u = np.argwhere(grid.valid)[i]
    return int(u), int(v)


def view_from_points(model: BodyModel, points: np.ndarray, valid: np.ndarray, camera: Camera, name: str,
                     initial_pose: np.ndarray, pixel=None, far: float = 6.0, frame: np.ndarray | None = None,
                     source=None, shape=None, low_feet: bool | str = False):
    """Like `view_from_depth` for an organized grid of camera-frame points (H, W, 3) (e.g. a PCD
    frame) with its valid mask (H, W)."""
    from .segment import segment_person

    # a grid's normals are found by the segmentation, on the person's pixel box only
    seg = segment_person(points, valid, camera, pixel=pixel, far=far, source=source)
    if low_feet == "refine":
        from .toes import with_feet_points

        seg = with_feet_points(points, valid, seg)
    elif low_feet:
        from .toes import with_low_foot_points

        seg = with_low_foot_points(points, valid, seg)
    view, own = view_from_segmentation(model, seg, camera, name, initial_pose, frame, shape)
    return view, seg, own


def view_from_segmentation(model: BodyModel, seg, camera: Camera, name: str, initial_pose: np.ndarray,
                           frame: np.ndarray | None = None, shape=None):
    """The aligned view of a segmented person (`core.fit.segment.Segmentation`): (ViewData, own
    alignment), as in `view_from_points` (which segments and then calls this)."""
    up = None if seg.floor is None else np.asarray(seg.floor[:3])
    own = align_view(seg.points, model.pose(shape, initial_pose).vertices, up)
    cam_from_model = own if frame is None else frame
    model_from_cam = invert(cam_from_model)
    floor = None if seg.floor is None else plane_in_model(seg.floor, cam_from_model)
    n_low = int(seg.stats.get("low_feet_points", 0))
    view = ViewData(name, transform(model_from_cam, seg.points), seg.normals @ model_from_cam[:3, :3].T,
                    cam_from_model, camera, floor,
                    low=np.arange(len(seg.points) - n_low, len(seg.points)) if n_low else None,
                    feet_points=None if seg.feet_points is None else transform(model_from_cam, seg.feet_points))
    return view, own


def personalize_depth(model: BodyModel, front, back, camera: Camera, pixels=(None, None),
                      progress=None, points=(None, None), cloud_camera: Camera | None = None,
                      low_feet: bool | str = False, refine_kw: dict | None = None, **kw) -> PersonFit:
    """Personalize from a front view and (optionally, None) a back one: depth images or point
    clouds (see `view_from_depth`); pixels / points: (u, v) / (x, y, z) on the person per view.

    The camera stays put between the two images, so both views share the front view's frame;
    the back view starts turned around and placed by its own alignment. low_feet (off): "refine"
    moves the fitted shape afterwards along the feet's own shape direction to fit the toes' points
    next to the floor, which the segmentation leaves out (`core.fit.toes.refine_feet`, refine_kw
    its keywords); True adds those points to the fit's data instead
    (`core.fit.toes.with_low_foot_points`, with `personalize`'s low_weight); False: neither."""
    views, poses0, segs = [], [], []
    frame = None
    shape0 = None
    for name, path, turn, pixel, point in (("front", front, 0.0, pixels[0], points[0]),
                                           ("back", back, np.pi, pixels[1], points[1])):
        if path is None:
            continue
        pose0 = turned_pose(model, turn)
        view, seg, own = view_from_depth(model, path, camera, name, pose0, pixel, frame=frame,
                                         shape=shape0, point=point, cloud_camera=cloud_camera,
                                         low_feet=low_feet)
        stature = seg.top_above_floor_m
        if shape0 is None and stature is not None and "top" not in seg.cut_sides and 1.2 < stature < 2.3:
            # the first view that shows the head and the floor gives the height: start there
            shape0 = shape_for_height(model, stature + STATURE_BIAS)
            # align again to the body of that stature (the segmentation stays)
            view, own = view_from_segmentation(model, seg, view.camera, name, pose0, frame=frame, shape=shape0)
        if frame is None:
            frame = own
        else:   # start where this view's own alignment puts the body, in the shared frame
            delta = invert(frame) @ own
            pose0 = turned_pose(model, turn + np.arctan2(delta[1, 0], delta[0, 0]))
            pose0[:3] = delta[:3, 3]
        views.append(view)
        poses0.append(pose0)
        segs.append(seg)
    refine = low_feet == "refine"
    # with the refinement the statistics are of the refined shape: computed once, after it
    result = personalize(model, views, poses0, progress=progress, shape0=shape0,
                         **({**kw, "statistics": False} if refine else kw))
    if refine:
        from .toes import refine_feet

        result.shape = refine_feet(model, result.shape, result.poses, result.views, **(refine_kw or {}))
        result.stats.update(fit_statistics(model, result.shape, result.poses, result.views))
    result.stats["initial_height_m"] = None if shape0 is None else round(model.height(shape0), 4)
    result.stats["segmentation"] = {v.name: {"points": int(len(s.points)), "distance_m": round(s.distance_m, 3),
                                             "truncated": bool(s.truncated), "floor": s.floor is not None}
                                    for v, s in zip(views, segs)}
    result.quality = fit_quality(model, result.shape, result.poses, result.views,
                                 segmentation_notes(model, result.shape, {v.name: s for v, s in zip(views, segs)}))
    return result


def _scan_units(vertices: np.ndarray) -> float:
    """Metres per scan unit, from the size of the body (a person is 1-2.5 m tall)."""
    extent = float(np.max(vertices.max(0) - vertices.min(0)))
    for scale in (1.0, 0.01, 0.001):
        if 0.8 <= extent * scale <= 2.6:
            return scale
    raise ValueError(f"the scan is {extent:g} units across: not a person in metres, centimetres or millimetres")


SCAN_MAX_RESIDUAL_MM = 50.0      # above this median residual a "scan" is refused as not a person


def personalize_scan(model: BodyModel, path, progress=None, **kw) -> PersonFit:
    """Personalize from a full scan (mesh or point cloud, any of Y-up or Z-up, m/cm/mm): the up
    axis and facing direction are found by trying Y-up and Z-up at four headings with a coarse
    fit and keeping the best."""
    from ..io.depth import read_scan
    from ..errors import InputError

    kw.setdefault("pose_sigma", scan_pose_sigma(model, SCAN_EXTRA_SIGMA))
    vertices, faces = read_scan(path)
    try:
        scale = _scan_units(vertices)
    except ValueError as e:
        raise InputError(path, str(e)) from e
    pts = vertices * scale
    if len(pts) < 1000:
        raise InputError(path, f"{len(pts)} points: too few for a body scan (a full scan has tens of thousands)")
    normals = vertex_normals(pts, faces) if faces is not None and len(faces) else None
    if len(pts) > 60000:                                   # plenty for the fit; keeps KD-trees fast
        keep = np.random.default_rng(0).choice(len(pts), 60000, replace=False)
        pts = pts[keep]
        normals = None if normals is None else normals[keep]
    body = model.mean
    candidates = []
    ups = {"Z": np.eye(3), "Y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])}   # rows: model axes
    tried = 0
    for up_name, R_up in ups.items():
        for k in range(4):
            c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
            R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ R_up
            p = pts @ R.T
            shift = np.median(body, 0) - np.median(p, 0)
            shift[2] = body[:, 2].max() - p[:, 2].max()
            model_from_scan = np.eye(4)
            model_from_scan[:3, :3], model_from_scan[:3, 3] = R, shift
            scan_from_model = invert(model_from_scan)
            shape0 = shape_for_height(model, float(np.ptp(p[:, 2])))
            body = model.rest_vertices(shape0)
            shift = np.median(body, 0) - np.median(p, 0)
            shift[2] = body[:, 2].max() - p[:, 2].max()
            model_from_scan[:3, 3] = shift
            scan_from_model = invert(model_from_scan)
            view = ViewData("scan", transform(model_from_scan, pts),
                            None if normals is None else normals @ R.T, scan_from_model, None)
            i, tried = tried, tried + 1
            try:
                coarse = personalize(model, [view], [model.zero_pose()], stages=SCAN_STAGES[:1],
                                     shape0=shape0, arm_candidates=None,
                                     progress=sub_progress(progress, 0.05 * i, 0.05 * (i + 1),
                                                           f"orientation {i + 1}/8 ({up_name} up, {90 * k} deg)"),
                                     **kw)
            except RuntimeError:               # too few correspondences in this orientation
                continue
            candidates.append((coarse.stats["residual_median_mm"], up_name, k, view, coarse))
    if not candidates:
        raise InputError(path, "no correspondences between the body model and the scan in any orientation: "
                               "is it a whole person?")
    best = min(candidates, key=lambda c: c[0])
    _, up_name, k, view, coarse = best
    result = personalize(model, [view], coarse.poses, stages=SCAN_STAGES[1:],
                         progress=sub_progress(progress, 0.4, 1.0, "fitting"), shape0=coarse.shape, **kw)
    result.stats["scan"] = {"units_m": scale, "up": up_name, "heading_deg": 90 * k,
                            "points": int(len(pts))}
    # fits of real people leave 2-20 mm (median); a cloud that is no person leaves hundreds
    if result.stats["residual_median_mm"] > SCAN_MAX_RESIDUAL_MM:
        raise InputError(path, f"the scan does not look like a person: the best fit leaves "
                               f"{result.stats['residual_median_mm']:.0f} mm median residual "
                               f"(a person's scan leaves under {SCAN_MAX_RESIDUAL_MM:.0f})")
    result.quality = fit_quality(model, result.shape, result.poses, result.views)
    return result
