"""The tracker: local pose optimisation from the previous frame, stabilised by a pose-database
look-up (Helten et al. 2013, sect. 4, after Baak et al. 2011).

Per frame: the person is segmented (after the first frame cheaply, by following the previous
frame's person: `core.fit.segment.follow_person`); a fixed budget of its points is sampled and taken
into the model frame of the (static) camera. The local hypothesis is the previous pose moved on
by a damped constant-velocity prediction, refined by a few pose-only ICP / Gauss-Newton
iterations on a fixed, area-uniform subset of a few hundred model vertices with the person's
shape fixed (`core.track.kernels_numpy`: precomputed subset skinning and an analytic pose Jacobian).
With a database the fit is also anchored on the frame's geodesic extrema (the database's
features, Baak et al.): an extremum the predicted body does not explain (a raised hand where the
prediction still has the arm hanging, out of reach of the gated correspondences) pulls the
nearest limb's tip, or for a bent limb its elbow or knee, onto it (`Tracker.anchors`).
Visibility is judged against the depth itself: a model vertex counts as seen when it faces the
camera, projects inside the image, and is not behind the person's own depth there (an arm
behind the back). The fit is then checked: when a limb's visible vertices find no depth near
them, when much of the depth is left unexplained, or when the fit is much worse than usual, the
database is asked. The database poses nearest to the frame's geodesic extrema become whole-body
hypotheses (placed on the person's points with the current heading) and per-limb resets (the
current pose with only the failing limb's angles taken from a database pose); each is refined
the same way, and the hypothesis whose surface best explains the depth wins, measured both ways
(data to visible model and visible model to data: a sparse, capped Hausdorff-like distance).
Hypotheses are screened (`Tracker.screen`): each gets two ICP iterations on a coarse level (300
vertices and points), whose last one scores it for free, and only the best goes on to the end on
the full level.
The first frame has no previous pose: it starts from standing named poses at four headings and
from the database, screened the same way, with a longer coarse-to-fine fit; the winner is also
tried with its arms (legs) swapped for their mirror images (a forearm held in front of the
trunk looks the same to the depth whichever arm it is). A later frame whose fit is poor in
absolute terms (the tracker lost the person, or never had it) is searched the same way, with a
seated and a crouched pose among the hypotheses (`Tracker.relocalize`).
"""
from __future__ import annotations

import time
import warnings
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import kernels_numba as _jit
from ..io.camera import Camera, invert, plane_in_model, transform
from ..errors import InputError
from ..body.model import BodyModel
from ..fit.personalize import align_view
from ..body.poses import sole_vertices, yaw_index
from .posedb import PoseDB
from ..body.poses import root_yaw
from ..fit.segment import NORMAL_JUMP, pixel_normals
from ..body.skinning import vertex_normals
from .kernels_numpy import (
    PoseKernel,
    dominant_bones,
    normal_equations,
    plane_normal_equations,
    surface_subset,
)
from .trackfile import TrackFrame


class TrackWarning(UserWarning):
    """A frame of a sequence was skipped (unreadable, empty, or nobody found in it)."""


@dataclass
class FrameData:
    """A frame's person in the model frame: points (n, 3) sampled, normals (n, 3) (zero rows where
    the depth gives none), tree over the points (numpy kernels only), zimg (H, W) the person's
    camera depth (m, 0 off the person: for the occlusion test), centroid (3,)."""

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree | None                   # None with the compiled kernels (they need none)
    zimg: np.ndarray
    centroid: np.ndarray
    seg: object = None
    extrema: np.ndarray | None = None      # geodesic extrema (5, 3), model frame, when computed
    coarse: "FrameData | None" = None      # the first n of the (random) sample, for `screen`

    def head(self, n: int) -> "FrameData":
        """The frame with only its first n sampled points (the sample is in random order, so
        they are a random subset of it): the screening level of `Tracker.screen`."""
        if len(self.points) <= n:
            return self
        if self.coarse is None or len(self.coarse.points) != n:
            P = self.points[:n]
            self.coarse = FrameData(P, self.normals[:n], None if self.tree is None else cKDTree(P), self.zimg,
                                    self.centroid, self.seg)
        return self.coarse


# (gate m, robust scale m) per ICP iteration
TRACK_SCHEDULE = ((0.15, 0.05), (0.10, 0.03), (0.07, 0.02), (0.05, 0.015))
RESET_SCHEDULE = ((0.2, 0.06), (0.12, 0.04), (0.07, 0.02), (0.05, 0.015))
# the first frame's (and a search's) hypotheses end at the local fit's finest gate: stopping at 7 cm
# left a walk's first frame 108 mm off with one sampling, which the local fit never made up
INIT_SCHEDULE = ((0.35, 0.12),) * 3 + ((0.2, 0.07),) * 3 + ((0.12, 0.04),) * 3 + ((0.07, 0.02),) * 3 \
    + ((0.05, 0.015),) * 4
_DEBUG = bool(__import__("os").environ.get("SCAN_TO_RIG_TRACK_DEBUG"))
LIMBS = {"left arm": ("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"),
         "right arm": ("RightShoulder", "RightArm", "RightForeArm", "RightHand"),
         "left leg": ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"),
         "right leg": ("RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")}
# Hands and toes are a few pixels at 320x240: their angles are held near neutral
WEAK_BONES = ("LeftHand", "RightHand", "LeftToeBase", "RightToeBase")


_HYPOTHESIS_POSES: dict[int, tuple] = {}


def local_schedule(n: int) -> tuple:
    """n ICP iterations of the local fit: TRACK_SCHEDULE, its finest gate repeated beyond it."""
    return TRACK_SCHEDULE[:n] + TRACK_SCHEDULE[-1:] * max(0, n - len(TRACK_SCHEDULE))


def hypothesis_poses(model: BodyModel) -> dict[str, np.ndarray]:
    """The first frame's and the searches' whole-body hypotheses (3 + D,) each, read-only: the
    named standing poses (rest, relaxed, walk) and the seated and crouched ones. They depend on
    the model's skeleton alone, not on the person's shape, so they are made once per model: making
    them costs about 40 ms, which every tracked sequence paid."""
    hit = _HYPOTHESIS_POSES.get(id(model))
    if hit is not None and hit[0]() is model:
        return hit[1]
    from ..body.motions import crouched, seated
    from ..body.poses import named_pose

    poses = {name: named_pose(model, name) for name in ("rest", "relaxed", "walk")}
    poses |= {"seated": seated(model), "crouched": crouched(model)}
    for p in poses.values():
        p.setflags(write=False)
    _HYPOTHESIS_POSES[id(model)] = (weakref.ref(model), poses)
    return poses


def spread_subset(points: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sorted at most n of the vertices `index` spread over their positions points[index]
    (farthest-point sampling from the first), for a cheaper floor term than all ~600 sole
    vertices (`Tracker.n_soles`)."""
    index = np.asarray(index)
    if len(index) <= n:
        return index
    P = points[index]
    pick = [0]
    d = np.linalg.norm(P - P[0], axis=1)
    for _ in range(n - 1):
        pick.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(P - P[pick[-1]], axis=1))
    return np.sort(index[pick])


@dataclass
class Tracker:
    """State of one tracking run: the model, the person's shape, the camera and the database
    (None: the local-only tracker, frame-to-frame fitting alone).

    Budgets: n_vertices model vertices fitted (an area-uniform subset), n_points depth points
    sampled per frame (800 and 800: 51.7 mm on the benchmark, three seeds, against 59.5 with 500
    and 500; 700 to 1200 measured 51-55 mm, 1200 about 30 % slower; either alone at 800 no
    gain), n_soles sole vertices kept above the floor (None: all ~600; 200 makes an ICP
    iteration about a quarter cheaper, but measured worse on the sitting clip, whose feet carry
    the fit), candidates database poses per look-up, n_coarse the vertices and points of the
    screening level (`screen`; None: the full budgets; 300: 1.2-1.3x the forward pass's speed,
    the error within the seed noise: 6 seeds 48.7 against 50.2 mm; 200 and 400 measured 56.0
    and 51.6). local_iterations: ICP iterations of the local fit per frame, the last ones at
    TRACK_SCHEDULE's finest gate (5: 48.5 -> 46.7 mm over 9 seeds against 4, 1-2 % slower, as
    the better fits ask for fewer look-ups; 6: no better, 7 % slower). revisit_iterations: those
    of each of the backward pass's local fits (`revisit`; None: local_iterations), which is
    offline. With one fit (from the later frame) over 6 seeds: 42.15 mm with 5, 41.16 with 8,
    40.51 with 12, 40.11 with 16, 39.26 with 24 (32: 39.05, 3 seeds), the whole run 0.67x as
    fast with 24 as with 5. revisit_refine: the frame's own forward pose is refined too, by as
    many iterations, and the better fit kept: 12 + 12 iterations 38.27 mm over 6 seeds (frames
    within 100 mm 45.4 -> 47.6 %) at the cost of 24 from the later frame alone; 24 + 24: 37.85 mm
    for 1.5x the whole run's time; seeds 0-2, 8 + 8: 39.86, 16 + 16: 38.92, 12 + 24: 38.54
    against 38.60 for 12 + 12. The local fit (`icp`): data
    residuals are normalised by the number of correspondences, so `temporal` (the pull towards
    the prediction, per (angle / 0.5 rad)^2 and (translation / 0.1 m)^2), `weak_prior` (hands and
    toes towards neutral, per rad^2) and the sole/floor weight are relative to the mean squared
    residual; point_weight: the point-to-point share next to point-to-plane (1); velocity: the
    damping of the constant-velocity prediction; damping: Levenberg-Marquardt's on the diagonal;
    refresh: the pose Jacobian is recomputed every `refresh` iterations (in between the stale
    one still gives a descent direction). Look-ups: a limb is lost when more than lost_share of
    its visible vertices sit in free space or over background by more than lost_m (two frames
    running); the fit is bad when its score exceeds bad_ratio times the median of the last 30;
    either triggers a look-up, at most one per `cooldown` frames unless bad (10 measured as
    accurate as 5 on the benchmark, with a third fewer look-ups; 20 worse); with `backoff` the
    wait doubles after each look-up that changed nothing, up to max_cooldown frames, and a bad
    fit skips the wait only while look-ups for it help (about a third fewer look-ups on the
    benchmark clips, but some arm resets come later: off by default); a look-up's
    hypothesis replaces a good local fit only when its score is below switch_margin times that
    fit's. first_coarse: iterations of the first frame's coarse pass over all its hypotheses;
    first_keep: how many of them are then fitted to the end (4: 88.8 -> 85.5 mm on the benchmark,
    and 109.5 -> 88.0 mm for the local-only tracker, against 2; 6 gives the tracker no more).
    first_halve / search_halve: successive halving of those kept hypotheses in the first frame /
    in a later search: after this many more iterations only the better half is fitted to the
    end (None: all are; `screen`). For searches 4: the same errors (43.26 against 43.24 mm, 3
    seeds, with the 10 cm threshold) with 2 of the 4 fitted to the end.
    first_swaps: the winner of a first frame (or a search) is also tried with its arms, and its
    legs, swapped for their mirror images (`swaps`).
    database_only: no local tracking, every frame from the database alone (`_database_only`: the
    benchmark's second baseline). follow_centroid: the root's prediction follows the person's
    points (see `step`). anchor_*: the extremum anchors of the local fit (`anchors`, `icp`);
    used with a database only: they share its depth features, and the local-only tracker is
    frame-to-frame fitting alone (on the benchmark they took the tracker from 91.7 to 80.1 mm,
    mean of three sampling seeds). anchor_gate: anchors are only looked for in a frame after a
    suspect one (a limb lost, more than this share of the depth unexplained, or a bad fit; None:
    every frame): the geodesic extrema cost about 3 ms, and the gate measured as accurate.
    relocalize: when the local fit's score (m) is above this, the frame is searched like the
    first one (`_first`), at most once every relocalize_every frames, and the search's pose wins
    when its score is below switch_margin times the fit's (None: never; needs a database). The
    bad-fit look-up compares the score with the fit's own history, which cannot see a tracker
    lost from its first frame (a crouched first frame cut off at the knees): this does. On the
    benchmark, over three seeds, 80.0 -> 59.3 mm (every 10 frames: 63.2; every 2: 58.1 but 16 %
    slower); with the coarse screening level a search costs less, and every 3 frames instead of
    5 measured 46.7 -> 45.3 mm over 9 seeds at the same speed (every 2: 5 % slower, no better).
    With the compiled statistics and search_halve (a search and a local fit cheaper) the
    threshold came down from 12 to 10 cm: 45.5 -> 43.3 mm (3 seeds), the forward pass 0.94x as
    fast; 9 cm: 42.4 mm at 0.84x, 8 cm: 0.70x.
    search_low: those later searches (not the first frame's) also try a seated and a
    crouched pose (`core.body.motions.seated`, `crouched`) at the four headings: a person who sat
    down while frames were dropped is found again after 4-24 frames instead of 46-54 (in the
    first frame they made the local-only tracker's start worse, 104.7 -> 116.5 mm).
    jit: the compiled kernels of `core.track.kernels_numba` (None: when numba is installed; False: the
    numpy kernels, the reference: the same results to rounding, about a third of the speed).
    skipped: the frames `track_sequence` could not use; lookups: how many frames asked the
    database."""

    model: BodyModel
    shape: np.ndarray
    camera: Camera
    posedb: PoseDB | None
    n_vertices: int = 800
    n_points: int = 800
    n_soles: int | None = None
    n_coarse: int | None = 300
    local_iterations: int = 5
    revisit_iterations: int | None = 12
    revisit_refine: bool = True
    candidates: int = 2
    seed: int = 0
    temporal: float = 3e-6
    velocity: float = 0.5
    lost_m: float = 0.06
    lost_share: float = 0.35
    damping: float = 0.0
    refresh: int = 4
    first_keep: int = 4
    first_coarse: int = 4
    first_halve: int | None = None
    search_halve: int | None = 4
    first_swaps: bool = True
    cooldown: int = 10
    max_cooldown: int = 20
    backoff: bool = False
    switch_margin: float = 0.85
    bad_ratio: float = 1.5
    point_weight: float = 0.2
    weak_prior: float = 1e-4
    database_only: bool = False
    follow_centroid: bool = True
    anchor_weight: float = 0.1
    anchor_explained: float = 0.16
    anchor_iterations: int = 4
    anchor_min: float = 0.15
    anchor_mid: float = 0.65
    anchor_gate: float | None = 0.10
    relocalize: float | None = 0.10
    relocalize_every: int = 3
    search_low: bool = True
    jit: bool | None = None
    cam_from_model: np.ndarray | None = None
    previous: np.ndarray | None = None
    skipped: list = field(default_factory=list)     # frames without a person: {"index", "reason"}
    rng: np.random.Generator = field(init=False)

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)
        m = self.model
        # the local fit's schedules, forward and in the backward pass (`revisit`)
        self.schedule = local_schedule(self.local_iterations)
        self.revisit_schedule = local_schedule(self.revisit_iterations or self.local_iterations)
        self.shape = np.asarray(self.shape, dtype=np.float64)
        # the person's rest mesh, made once for every subset and kernel below
        rest_v = m.rest_vertices(self.shape)
        rest = (rest_v, vertex_normals(rest_v, m.triangles))
        dominant_all = dominant_bones(m)
        self.subset = surface_subset(m, self.shape, self.n_vertices, seed=self.seed, rest=rest_v, dominant=dominant_all)
        self.kernel = PoseKernel(m, self.shape, self.subset, jit=self.jit, rest=rest)
        # the screening level (`screen`): fewer vertices and points for the coarse iterations
        self.coarse_kernel = self.kernel if self.n_coarse is None else PoseKernel(
            m, self.shape, surface_subset(m, self.shape, self.n_coarse, seed=self.seed, rest=rest_v,
                                          dominant=dominant_all), jit=self.jit, rest=rest)
        self.soles = sole_vertices(m)
        if self.n_soles is not None:
            self.soles = spread_subset(rest_v, self.soles, self.n_soles)
        self.sole_kernel = PoseKernel(m, self.shape, self.soles, jit=self.jit, rest=rest)
        self.height = m.height(self.shape)
        self.before = None                     # the pose two frames back, for the velocity
        self.last_centroid = None              # the previous frame's data centroid (model frame)
        self.last_lookup = -10 ** 9
        self.wait = self.cooldown              # frames between look-ups now (see `step`)
        self.bad_in_vain = False               # the last look-up for a bad fit changed nothing
        self.lookups = 0                       # frames that asked the database
        self.backward_seconds = 0.0            # the backward pass of `track_sequence`: its time (s)
        self.revised = 0                       # and the frames it changed
        self.smoothed = 0.0                    # the temporal smoothing's sigma (frames; 0: none)
        self.backward_iterations = 0           # ICP iterations per frame of the backward pass run (0: none)
        # whole-body hypotheses of the later searches (`relocalize`, which needs a database) besides
        # the named poses: a person seated or crouched is far from every standing pose, and the
        # database's features (the geodesic extrema) miss the hands on the knees or the cut-off legs
        poses = hypothesis_poses(m)
        self.search_poses = {name: poses[name] for name in ("seated", "crouched")} \
            if self.search_low and self.posedb is not None else {}
        # every whole-body hypothesis of `_first`
        self.named_poses = {name: poses[name] for name in ("rest", "relaxed", "walk")} | self.search_poses
        self.last_global = -10 ** 9            # the last frame searched like the first (`relocalize`)
        self.relocalizations = 0
        self.lost_before: set = set()
        self.suspect = True
        self.scores: list[float] = []
        D = len(m.dofs.bone)
        names = m.bone_names
        sigma = np.full(3 + D, 0.5)
        sigma[:3] = 0.1
        self.sigma_t = sigma
        weak = np.zeros(3 + D, bool)
        weak[3:] = [names[b] in WEAK_BONES for b in m.dofs.bone]
        self.weak = weak
        dominant = dominant_all[self.subset]
        dominant_coarse = dominant_all[self.coarse_kernel.index] if self.n_coarse is not None else None
        self.limb_dofs, self.limb_vertices, self.coarse_limb_vertices = {}, {}, {}
        for limb, bones in LIMBS.items():
            ids = [m.bone_index(b) for b in bones]
            below = m.ancestors[:, ids].any(axis=1)             # the limb's bones and all below
            self.limb_dofs[limb] = 3 + np.flatnonzero(np.isin(m.dofs.bone, ids))
            self.limb_vertices[limb] = below[dominant]
            if dominant_coarse is not None:
                self.coarse_limb_vertices[limb] = below[dominant_coarse]
        # the same as (L, n) tables for the compiled `_stats`, by the id of the dict they come from
        self.limb_masks = {id(d): np.array(list(d.values()), dtype=bool) for d in
                           (self.limb_vertices, self.coarse_limb_vertices) if d}
        self.k_yaw = yaw_index(m)
        self.swap_dofs = {"arms swapped": np.concatenate([self.limb_dofs["left arm"], self.limb_dofs["right arm"]]),
                          "legs swapped": np.concatenate([self.limb_dofs["left leg"], self.limb_dofs["right leg"]])}
        # each limb's tip (the vertex nearest its last bone's tail) and reach from its root joint,
        # for resets of a lost limb onto a geodesic extremum
        heads, tails = m.joints(self.shape)
        tips, self.limb_root, self.limb_reach = [], {}, {}
        for limb, bones in LIMBS.items():
            tip = tails[m.bone_index(bones[-1])] if "leg" in limb else tails[m.bone_index(bones[-1][:-4] + "HandFinger1")]
            tips.append(int(np.argmin(np.linalg.norm(rest_v - tip, axis=1))))
            root = m.bone_index(bones[1] if "arm" in limb else bones[0])
            self.limb_root[limb] = root
            self.limb_reach[limb] = float(np.linalg.norm(rest_v[tips[-1]] - heads[root]))
        # a fifth row: the top of the head (the head's geodesic extremum); then each limb's middle
        # joint (elbow, knee): a bent arm's geodesic extremum is its elbow
        tips.append(int(np.argmin(np.linalg.norm(rest_v - tails[m.bone_index("Head")], axis=1))))
        for limb, bones in LIMBS.items():
            mid = heads[m.bone_index(bones[2] if "arm" in limb else bones[1])]
            tips.append(int(np.argmin(np.linalg.norm(rest_v - mid, axis=1))))
        self.tip_kernel = PoseKernel(m, self.shape, np.array(tips), jit=self.jit, rest=rest)

    # --- data -------------------------------------------------------------------------------
    def frame_data(self, seg) -> FrameData:
        """The frame's sampled points in the model frame (the camera is static: its frame is
        fixed on the first frame)."""
        points_cam, normals_cam = seg.points, seg.normals
        if getattr(self, "model_from_cam", None) is None:
            if self.cam_from_model is None:
                body = self.model.pose(self.shape, self.model.zero_pose()).vertices
                up = None if seg.floor is None else np.asarray(seg.floor[:3], float)
                self.cam_from_model = align_view(points_cam, body, up)
            M = invert(self.cam_from_model)
            self.model_from_cam = M
            self.floor = None if seg.floor is None else plane_in_model(seg.floor, self.cam_from_model)
            self.camera_centre = np.ascontiguousarray(M[:3, 3])
        M = self.model_from_cam
        zimg = np.zeros((self.camera.height, self.camera.width))
        if seg.pixels is not None:
            zimg[seg.pixels[:, 1], seg.pixels[:, 0]] = points_cam[:, 2]
        if len(points_cam) > self.n_points:
            pick = self.rng.choice(len(points_cam), self.n_points, replace=False)
            points_cam, normals_cam = points_cam[pick], normals_cam[pick]
            if seg.pixels is not None and not np.any(normals_cam):
                # a followed frame comes without normals: compute them at the samples only
                px = seg.pixels[pick]
                cam = self.camera
                if self.kernel.jit:
                    normals_cam = _jit.pixel_normals(zimg, float(cam.fx), float(cam.fy), float(cam.cx),
                                                     float(cam.cy), px[:, 0], px[:, 1], NORMAL_JUMP)
                else:
                    normals_cam = pixel_normals(zimg, cam, px[:, 0], px[:, 1])
        P = points_cam @ M[:3, :3].T + M[:3, 3]
        # the k-d tree serves the numpy path only (the compiled one sweeps the points itself)
        tree = None if self.kernel.jit else cKDTree(P)
        return FrameData(P, normals_cam @ M[:3, :3].T, tree, zimg, P.mean(axis=0), seg)

    def _visible(self, V, N, data: FrameData):
        """Visibility of posed subset vertices V (n, 3) with normals N against the frame's depth:
        (seen, facing, gap). facing (n,) bool: facing the camera and projecting inside the image;
        seen: facing and not behind the person's depth there (an arm behind the back); gap (n,)
        m: observed depth minus the vertex's depth where the person is seen at its pixel (> 0:
        the camera sees through the model there, free space), `inf` where the pixel shows no
        person (the model covers background)."""
        T = self.cam_from_model
        cam = self.camera
        if self.kernel.jit:
            return _jit.visibility(V, N, np.ascontiguousarray(T, dtype=np.float64), float(cam.fx), float(cam.fy),
                                   float(cam.cx), float(cam.cy), data.zimg, self.camera_centre, 0.06)
        facing = np.einsum("ij,ij->i", N, self.camera_centre - V) > 0
        Vc = V @ T[:3, :3].T + T[:3, 3]
        z = np.maximum(Vc[:, 2], 1e-6)
        u = np.rint(cam.fx * Vc[:, 0] / z + cam.cx).astype(np.int64)
        v = np.rint(cam.fy * Vc[:, 1] / z + cam.cy).astype(np.int64)
        inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height) & (Vc[:, 2] > 0)
        zo = np.zeros(len(V))
        zo[inside] = data.zimg[v[inside], u[inside]]
        gap = np.where(zo > 0, zo - Vc[:, 2], np.inf)
        facing &= inside
        return facing & (gap > -0.06), facing, gap

    # --- the local fit ----------------------------------------------------------------------
    def icp(self, pose: np.ndarray, data: FrameData, schedule=TRACK_SCHEDULE, ref: np.ndarray | None = None,
            cap: float = 0.15, anchors=None, coarse: bool = False) -> tuple[np.ndarray, tuple]:
        """Pose-only ICP: per (gate, robust scale) one Gauss-Newton step on fresh correspondences
        (model -> data and data -> model within the gate, normals agreeing), robust
        Geman-McClure weights, a pull towards `ref` (the prediction), hands and toes held near
        neutral, the soles kept above the floor, the joint limits as bounds. anchors: optional
        (rows, targets) from `anchors`, each `tip_kernel` row pulled onto its target (weight
        anchor_weight per m^2, in the first anchor_iterations iterations): the pull brings a limb
        the correspondences cannot reach (they are gated) back to where the depth has it.

        coarse: on the screening level (`screen`): the `n_coarse` vertices of `coarse_kernel`
        and as many of the frame's points.

        Returns the pose and the fit statistics of the last iteration's correspondences (see
        `evaluate`; they describe the pose before that last, small, step)."""
        k, limbs = self.kernel, self.limb_vertices
        if coarse and self.n_coarse is not None:
            k, limbs, data = self.coarse_kernel, self.coarse_limb_vertices, data.head(self.n_coarse)
        pose = np.array(pose, dtype=np.float64)
        ref = pose.copy() if ref is None else ref
        prior = self.temporal / self.sigma_t ** 2 + np.where(self.weak, self.weak_prior, 0.0)
        target = np.where(self.weak, 0.0, ref)         # the weak bones are pulled to neutral
        stats = (np.inf, {}, 1.0)
        J = None
        for it, (gate, c) in enumerate(schedule):
            fk = k.fk(pose)
            if it % self.refresh == 0:
                J = k.jacobian(fk)
            V, N = k.skin(fk)
            seen, facing, gap = self._visible(V, N, data)
            vis, fac = np.flatnonzero(seen), np.flatnonzero(facing)
            if len(vis) < 20:
                break
            # data -> model against every vertex facing the camera, hidden or not: a limb that
            # slipped behind the trunk is still pulled out by the depth of the real limb
            # only the last iteration's statistics look beyond the gate (up to cap)
            last = it == len(schedule) - 1
            bound = max(gate, cap) if last else gate
            if k.jit:      # the same terms, compiled (`core.track.kernels_numba.icp_terms`)
                H, g, n, d1, j1, d2, j2 = _jit.icp_terms(V, N, seen, fac, data.points, data.normals, gate, c,
                                                         bound, J, k.cols, k.ncol, self.point_weight)
            else:
                d1, j1, d2, j2 = self._pairs(V, seen, fac, data, bound)
            if last:
                stats = self._stats(V, N, vis, fac, d1, j1, d2, j2, gap, data, cap, limbs)
            if not k.jit:
                H, g, n = self._terms(k, fk, V, N, vis, fac, d1, j1, d2, j2, data, gate, c, J)
            if n < 20:
                break
            if self.floor is not None:
                # one-sided floor contact: soles below the floor are pushed up onto it (feet may
                # lift); the sole kernel shares the skeleton, so the same fk serves
                # (positions only, and only the Jacobian's projection on the floor normal)
                S = self.sole_kernel.positions(fk)
                h = S @ self.floor[:3] + self.floor[3]
                below = np.flatnonzero(h < 0)
                if len(below):
                    Hf, gf = plane_normal_equations(self.sole_kernel, fk, below, np.asarray(self.floor[:3], float),
                                                    h[below], np.full(len(below), 0.5 / len(below)))
                    H += Hf
                    g += gf
            if anchors is not None and it < self.anchor_iterations and len(anchors[0]):
                rows, goal = anchors
                T = self.tip_kernel.skin(fk)[0][rows] - goal
                Jt = self.tip_kernel.jacobian(fk, rows)
                wa = self.anchor_weight
                H += wa * np.einsum("kip,kiq->pq", Jt, Jt)
                g += wa * np.einsum("kip,ki->p", Jt, T)
            # a step is at most 0.35 rad / 0.15 m: far correspondences must not throw a limb around
            if k.jit:
                _jit.gn_update(H, g, pose, prior, target, self.damping, k.lower, k.upper, 0.35, 0.15)
                continue
            H.flat[::len(H) + 1] += prior + self.damping * np.diagonal(H) + 1e-9
            g += prior * (pose - target)
            dx = -np.linalg.solve(H, g)
            s = max(1.0, np.abs(dx[3:]).max() / 0.35, np.abs(dx[:3]).max() / 0.15)
            pose += dx / s
            pose[3:] = np.clip(pose[3:], k.lower, k.upper)
        return pose, stats

    def _terms(self, k: PoseKernel, fk, V, N, vis, fac, d1, j1, d2, j2, data: FrameData, gate: float, c: float,
               J):
        """The numpy path of one ICP iteration's Gauss-Newton terms (H, g, count; H and g None
        under 20 correspondences), from the pairs of `_pairs`: those nearer than `gate` whose
        normals agree (dot > 0.2, or no data normal), Geman-McClure weights with scale c divided by
        their count, point-to-plane plus point_weight point-to-point (`track_jit.icp_terms`
        compiled)."""
        ok1, ok2 = d1 < gate, d2 < gate
        vertex = np.concatenate([vis[ok1], fac[j2[ok2]]])
        target = np.concatenate([data.points[j1[ok1]], data.points[ok2]])
        dn = np.concatenate([data.normals[j1[ok1]], data.normals[ok2]])
        dist = np.concatenate([d1[ok1], d2[ok2]])
        nm = N[vertex]
        agree = (np.einsum("ij,ij->i", nm, dn) > 0.2) | ~np.any(dn, axis=1)
        vertex, target, nm, dist = vertex[agree], target[agree], nm[agree], dist[agree]
        if len(vertex) < 20:
            return None, None, len(vertex)
        w = (c * c / (c * c + dist * dist)) ** 2 / len(vertex)
        H, g, _ = normal_equations(k, fk, V, vertex, target, nm, w, point=self.point_weight, jacobian=J)
        return H, g, len(vertex)

    def _pairs(self, V, seen, fac, data: FrameData, bound: float):
        """Correspondences within `bound` (m): (d1, j1) the distance to and index of the nearest
        data point of each seen vertex (in the order of np.flatnonzero(seen)), (d2, j2) of each
        data point the nearest facing vertex (index into fac); inf and the other set's size
        where none is nearer (cKDTree.query's convention)."""
        if self.kernel.jit:
            dA, jA, d2, j2 = _jit.nearest_pairs(V[fac], data.points, bound)
            inner = seen[fac]              # the seen vertices are facing ones
            return dA[inner], jA[inner], d2, j2
        d1, j1 = data.tree.query(V[seen], distance_upper_bound=bound)
        d2, j2 = cKDTree(V[fac]).query(data.points, distance_upper_bound=bound)
        return d1, j1, d2, j2

    def _stats(self, V, N, vis, fac, d1, j1, d2, j2, gap, data, cap, limbs=None):
        """(score, limb shares, unexplained share) of posed subset vertices V with normals N,
        from the nearest data point j1 (distance d1, m) of each visible vertex vis, the nearest
        facing vertex fac[j2] (distance d2) of each data point (inf beyond the query bound),
        and the depth gaps of all subset vertices (see `_visible`).

        Per pair the residual is the distance to the vertex's tangent plane plus a quarter of
        the full distance, capped at `cap`: with a few hundred vertices the full distance alone
        is a few centimetres everywhere and hides real misfits. score (m): the mean residual
        both ways (a sparse Hausdorff-like distance: a lost limb, many points far off, still
        costs where a median would not see it) plus the capped mean depth gap of the visible
        vertices (a limb floating in front of the trunk is close to the trunk's points in 3D,
        but the camera sees through it). A limb's share: of its visible vertices, those in
        free space or over background (gap > lost_m). Unexplained: the share of data points
        without a visible vertex within lost_m. limbs: each limb's vertices among V's (default
        `limb_vertices`, the fitted subset's)."""
        limbs = self.limb_vertices if limbs is None else limbs
        if self.kernel.jit:
            masks = self.limb_masks.get(id(limbs))
            if masks is None:
                masks = np.array(list(limbs.values()), dtype=bool)
            score, sh, unexplained = _jit.fit_stats(V, N, vis, fac, d1, j1, d2, j2, gap, data.points, cap,
                                                    self.lost_m, masks)
            return score, dict(zip(limbs, sh.tolist())), unexplained
        f1, f2 = np.isfinite(d1), np.isfinite(d2)
        r1 = np.full(len(d1), cap)
        r1[f1] = np.abs(np.einsum("ij,ij->i", V[vis[f1]] - data.points[j1[f1]], N[vis[f1]])) + 0.25 * d1[f1]
        r2 = np.full(len(d2), cap)
        v2 = fac[j2[f2]]
        r2[f2] = np.abs(np.einsum("ij,ij->i", data.points[f2] - V[v2], N[v2])) + 0.25 * d2[f2]
        g = np.minimum(np.abs(gap[vis]), cap)
        score = float(np.minimum(r1, cap).mean() + np.minimum(r2, cap).mean() + g.mean())
        free = np.zeros(len(gap), bool)
        free[vis] = gap[vis] > self.lost_m
        seen = np.zeros(len(gap), bool)
        seen[vis] = True
        shares = {}
        for limb, own in limbs.items():
            n = int((own & seen).sum())
            shares[limb] = float((free & own).sum() / n) if n >= 5 else 0.0
        return score, shares, float(np.mean(d2 > self.lost_m))

    def evaluate(self, pose: np.ndarray, data: FrameData, cap: float = 0.15):
        """(score, limb shares, unexplained share) of a pose (see `_stats`)."""
        V, N = self.kernel.skin(self.kernel.fk(pose))
        seen, facing, gap = self._visible(V, N, data)
        vis, fac = np.flatnonzero(seen), np.flatnonzero(facing)
        if len(vis) < 10:
            return np.inf, {}, 1.0
        d1, j1, d2, j2 = self._pairs(V, seen, fac, data, cap)
        return self._stats(V, N, vis, fac, d1, j1, d2, j2, gap, data, cap)

    def visible_centroid(self, pose: np.ndarray) -> np.ndarray:
        """Centroid (3,) of the subset vertices facing the camera in `pose` (model frame, m)."""
        V, N = self.kernel.skin(self.kernel.fk(pose))
        if self.kernel.jit:
            return _jit.facing_centroid(V, N, self.camera_centre)
        facing = np.einsum("ij,ij->i", N, self.camera_centre - V) > 0
        return V[facing].mean(axis=0) if facing.any() else V.mean(axis=0)

    def place(self, pose: np.ndarray, data: FrameData) -> np.ndarray:
        """The pose moved (root translation only) so its visible vertices' centroid lies on the
        data's centroid."""
        pose = np.array(pose, dtype=np.float64)
        pose[:3] += data.centroid - self.visible_centroid(pose)
        return pose

    # --- the database -------------------------------------------------------------------------
    def extrema(self, data: FrameData) -> np.ndarray | None:
        """The frame's five geodesic extrema (5, 3) in the model frame (computed once per frame),
        or None when the segmentation has no pixels or too few points."""
        if data.extrema is None and data.seg is not None and data.seg.pixels is not None:
            from .features import geodesic_extrema

            try:
                ext = geodesic_extrema(data.seg.points, data.seg.pixels, jit=self.kernel.jit)
            except ValueError:
                ext = np.zeros((0, 3))
            data.extrema = ext @ self.model_from_cam[:3, :3].T + self.model_from_cam[:3, 3]
        return data.extrema if data.extrema is not None and len(data.extrema) else None

    def limb_ik(self, pose: np.ndarray, limb: str, target: np.ndarray, iterations: int = 8) -> np.ndarray:
        """The pose with only `limb`'s angles changed so that its tip reaches `target` (3,)
        (model frame, m) as closely as the joint limits allow (damped Gauss-Newton)."""
        k = self.tip_kernel
        row = list(LIMBS).index(limb)
        dofs = self.limb_dofs[limb]
        pose = np.array(pose, dtype=np.float64)
        lo, hi = k.lower[dofs - 3], k.upper[dofs - 3]
        for _ in range(iterations):
            fk = k.fk(pose)
            V, _ = k.skin(fk)
            r = V[row] - target
            if r @ r < 1e-6:
                break
            J = k.jacobian(fk, np.array([row]))[0][:, dofs]
            dx = -np.linalg.solve(J.T @ J + 1e-3 * np.eye(len(dofs)), J.T @ r)
            pose[dofs] = np.clip(pose[dofs] + dx / max(1.0, np.abs(dx).max() / 0.5), lo, hi)
        return pose

    def ik_hypotheses(self, pose: np.ndarray, data: FrameData, lost: list[str]) -> list[tuple[str, np.ndarray]]:
        """Per lost limb, the pose with that limb reset onto each geodesic extremum that no
        `tip_kernel` point (limb tips, elbows, knees, top of the head) nor the head joint explains
        and that lies within the limb's reach (Baak et al.'s features used directly: an
        outstretched arm ends in an extremum)."""
        ext = self.extrema(data)
        if ext is None or not lost:
            return []
        fk = self.kernel.fk(pose)
        tips, _ = self.tip_kernel.skin(fk)
        joints = self.kernel.joints(pose, fk)
        head = joints[self.model.bone_index("Head")]
        known = np.vstack([tips, head[None]])
        free = ext[np.linalg.norm(ext[:, None] - known[None], axis=2).min(axis=1) > 0.12]
        out = []
        for limb in lost:
            root = joints[self.limb_root[limb]]
            reach = np.linalg.norm(free - root, axis=1) < 1.1 * self.limb_reach[limb]
            for e in free[reach][:2]:
                out.append((f"ik:{limb.replace(' ', '-')}", self.limb_ik(pose, limb, e)))
        return out

    def anchors(self, pose: np.ndarray, data: FrameData) -> tuple[np.ndarray, np.ndarray]:
        """Extremum anchors for the local fit from `pose` (the prediction): (rows (k,) of
        `tip_kernel`, targets (k, 3) model frame, m).

        A geodesic extremum of the frame's depth is free when no posed subset vertex lies within
        anchor_explained of it (the model has nothing there: a raised arm the prediction left
        hanging), it is not at the image border (where the body leaves the image its cut end is
        an extremum) and no limb tip, elbow, knee nor the head is within anchor_min (near one it
        is that part's, the local fit's business). Each free extremum goes to the limb whose tip
        or middle joint is nearest and whose root is within 1.15 x its reach: to the limb's tip
        when it lies farther from the root than anchor_mid x the reach, else to the elbow (knee):
        a bent arm's extremum is its elbow. One anchor per limb, the nearest."""
        ext = self.extrema(data)
        if ext is None:
            return np.zeros(0, int), np.zeros((0, 3))
        fk = self.kernel.fk(pose)
        V, _ = self.kernel.skin(fk)
        d = cKDTree(V).query(ext)[0]
        # where the body leaves the image its cut end is an extremum, but no limb's end
        cam = self.camera
        u, v = cam.project(transform(self.cam_from_model, ext)).T
        m = 3.0 * cam.width / 320
        inside = (u > m) & (u < cam.width - 1 - m) & (v > m) & (v < cam.height - 1 - m)
        free = ext[(d > self.anchor_explained) & inside]
        if not len(free):
            return np.zeros(0, int), np.zeros((0, 3))
        tips, _ = self.tip_kernel.skin(fk)
        joints = self.kernel.joints(pose, fk)
        known = np.vstack([tips, joints[self.model.bone_index("Head")][None]])
        # an extremum near a limb tip or the head is that tip's: the local fit's business
        free = free[np.linalg.norm(free[:, None] - known[None], axis=2).min(axis=1) > self.anchor_min]
        n = len(LIMBS)
        best = {}
        for e in free:
            dist = np.minimum(np.linalg.norm(e - tips[:n], axis=1), np.linalg.norm(e - tips[n + 1:], axis=1))
            for row in np.argsort(dist):
                limb = list(LIMBS)[row]
                r = np.linalg.norm(e - joints[self.limb_root[limb]]) / self.limb_reach[limb]
                if r <= 1.15:
                    # near the limb's root it is the elbow's (knee's) extremum, farther out the tip's
                    target = row if r > self.anchor_mid else n + 1 + row
                    if row not in best or dist[row] < best[row][0]:
                        best[row] = (float(dist[row]), e, target)
                    break
        rows = np.array([best[r][2] for r in sorted(best)], int)
        goal = np.array([best[r][1] for r in sorted(best)]).reshape(-1, 3)
        return rows, goal

    def database_poses(self, data: FrameData, yaw: float, k: int) -> list[tuple[int, np.ndarray]]:
        """(entry, pose) of the k database poses nearest to the frame's geodesic extrema, turned
        to heading `yaw` (rad) and placed on the data (empty without a database)."""
        if self.posedb is None or self.extrema(data) is None:
            return []
        # the pelvis sits about where the points' centroid is, a little behind it (the camera sees
        # the front): one body-depth quarter back along the view
        pelvis = data.centroid + np.array([0.0, 0.05, 0.0])
        c, s = np.cos(-yaw), np.sin(-yaw)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        idx, _ = self.posedb.query((data.extrema - pelvis) @ Rz.T / self.height, k)
        out = []
        for i in idx:
            p = self.posedb.poses[i].astype(np.float64).copy()
            p[self.k_yaw] = yaw
            out.append((int(i), self.place(p, data)))
        return out

    # --- one frame ----------------------------------------------------------------------------
    def screen(self, hyps: list[tuple[str, np.ndarray]], data: FrameData, schedule, keep: int = 1,
               split: int = 2, halve: int | None = None) -> list[tuple[float, str, np.ndarray]]:
        """Early rejection: every hypothesis (name, pose) gets the first `split` iterations of
        `schedule` (their last one scores it, at no extra cost: the correspondences are there),
        only the `keep` best get the rest (with `halve`, only the better half of those after
        `halve` more iterations). Returns (score, name, pose) of those, best first
        (scores of the last iteration's correspondences, m)."""
        first = []
        for name, p in hyps:
            # the screening iterations are coarse: they rank far-apart hypotheses, which fewer
            # vertices and points tell apart as well (`n_coarse`: 300 of 800 each)
            q, (sc, _, _) = self.icp(p, data, schedule[:split], ref=p, coarse=len(schedule) > split)
            first.append((sc, name, q, p))
        first.sort(key=lambda x: x[0])
        kept, rest = first[:keep], schedule[split:]
        if halve is not None and len(kept) > 1 and 0 < halve < len(rest):
            # successive halving: after `halve` more iterations only the better half goes on
            mid = []
            for sc, name, q, p in kept:
                q, (sc, _, _) = self.icp(q, data, rest[:halve], ref=p)
                mid.append((sc, name, q, p))
            mid.sort(key=lambda x: x[0])
            kept, rest = mid[:(len(mid) + 1) // 2], rest[halve:]
        out = []
        for sc, name, q, p in kept:
            if rest:
                q, (sc, _, _) = self.icp(q, data, rest, ref=p)
            out.append((sc, name, q))
        out.sort(key=lambda x: x[0])
        return out

    def limb_alternatives(self, pose: np.ndarray, data: FrameData, limb: str, db: list) -> list:
        """(name, pose) hypotheses for one limb of `pose`: reset onto a free geodesic extremum
        (`ik_hypotheses`), or its angles taken from each of the (entry, pose) database poses
        `db`."""
        dofs = self.limb_dofs[limb]
        tag = limb.replace(" ", "-")
        out = list(self.ik_hypotheses(pose, data, [limb])[:1])
        for i, p in db:
            if np.abs(p[dofs] - pose[dofs]).max() < 0.05:
                continue                              # the limb is already there
            q = pose.copy()
            q[dofs] = p[dofs]
            out.append((f"db:{i}:{tag}", q))
        return out

    def _first(self, data: FrameData, low: bool = False) -> tuple[float, str, np.ndarray]:
        """The first frame (and, with low, a later one searched again: see `relocalize`): named
        poses (with low, `search_poses` too) at four headings and database poses, screened after
        a short coarse fit (`screen`: `first_coarse` iterations); the `first_keep` best are
        fitted on to the end of the coarse-to-fine schedule and the one that explains the depth
        best wins, unless the same with its arms or its legs swapped (`swaps`, first_swaps)
        explains it better. (Trying each limb's angles from the other hypotheses on the winner as
        well was measured worse: the score is too flat between arm configurations against the
        trunk, and free-extremum resets of an arm won on the wrong side.)"""
        hyps = []
        extra = tuple(self.search_poses) if low else ()
        for yaw in (0.0, np.pi / 2, -np.pi / 2, np.pi):
            for name in (("rest", "relaxed", "walk") if yaw == 0.0 else ("relaxed", "walk")) + extra:
                p = self.named_poses[name].copy()
                p[self.k_yaw] += yaw
                hyps.append((name if yaw == 0.0 else f"{name}@{np.degrees(yaw):.0f}", self.place(p, data)))
            hyps += [(f"db:{i}", p) for i, p in self.database_poses(data, yaw, 1)]
        fitted = self.screen(hyps, data, INIT_SCHEDULE, keep=self.first_keep, split=self.first_coarse,
                             halve=self.search_halve if low else self.first_halve)
        best = min(((self.evaluate(p, data)[0], name, p) for _, name, p in fitted), key=lambda x: x[0])
        if self.first_swaps:
            # a swapped limb starts up to a limb's length off the depth: the reset schedule's coarse
            # gates, and one more fine iteration; both swaps are fitted to the end
            schedule = RESET_SCHEDULE + RESET_SCHEDULE[-1:]
            for _, name, p in self.screen(self.swaps(best[2]), data, schedule, keep=len(self.swap_dofs)):
                sc = self.evaluate(p, data)[0]
                if sc < best[0]:
                    best = (sc, f"{best[1]}+{name}", p)
        return best

    def swaps(self, pose: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """The pose with both arms' (legs') angles swapped for their mirror images: a forearm
        bent towards the camera in front of the trunk looks the same to the depth whichever arm
        it is, and the coarse fit settles on either."""
        from ..body.motions import mirror_poses

        mirrored = mirror_poses(self.model, pose)
        out = []
        for name, dofs in self.swap_dofs.items():
            q = pose.copy()
            q[dofs] = mirrored[dofs]
            out.append((name, q))
        return out

    def _database_only(self, data: FrameData) -> tuple[float, str, np.ndarray]:
        """The database-only baseline: every frame on its own, from the `candidates` database
        poses nearest to its geodesic extrema at each of four headings, screened and refined
        (`screen`); no previous pose, no local tracking (Baak et al.'s look-up alone)."""
        if self.posedb is None:
            raise ValueError("the database-only tracker needs a pose database")
        hyps = [(f"db:{i}", p) for yaw in (0.0, np.pi / 2, -np.pi / 2, np.pi)
                for i, p in self.database_poses(data, yaw, self.candidates)]
        if not hyps:                       # no extrema: the frame's points are too few
            hyps = [("rest", self.place(self.model.zero_pose(), data))]
        return self.screen(hyps, data, RESET_SCHEDULE, keep=1)[0]

    def step(self, index: int, t: float, seg) -> TrackFrame:
        """Track one frame given its segmentation (`core.fit.segment.Segmentation`, camera frame)."""
        t0 = time.perf_counter()
        data = self.frame_data(seg)
        if self.database_only:
            score, name, pose = self._database_only(data)
        elif self.previous is None:
            score, name, pose = self._first(data)
        else:
            pred = self.extrapolate(self.previous, self.before)
            if self.follow_centroid and self.last_centroid is not None:
                # the root moves with the person's points: a runner crossing the view moves
                # 10-15 cm a frame, more than the damped velocity and the ICP's gates catch up
                # with. The points' centroid also moves when the body bends (sitting down lowers
                # it without moving the root as much), so the model's own centroid change
                # between the previous pose and the predicted angles is taken off
                pred[:3] = self.previous[:3]
                moved = self.visible_centroid(pred) - self.visible_centroid(self.previous)
                pred[:3] += (data.centroid - self.last_centroid) - moved
            # the extremum anchors share the database's depth features: the local-only tracker
            # (no database, the benchmark's baseline) is frame-to-frame fitting alone
            anchors = self.anchors(pred, data) if self.anchor_weight > 0 and self.posedb is not None \
                and (self.anchor_gate is None or self.suspect) else None
            if _DEBUG and anchors is not None:
                print(f"   anchors on tip-kernel rows {anchors[0]}")
            pose, (score, shares, unexplained) = self.icp(pred, data, self.schedule, ref=pred, anchors=anchors)
            name = "previous"
            typical = float(np.median(self.scores[-30:])) if self.scores else score
            # a limb counts as lost in its second frame running: one bad frame is often noise
            lost_now = {limb for limb, sh in shares.items() if sh > self.lost_share}
            lost = sorted(lost_now & self.lost_before)
            self.lost_before = lost_now
            bad = score > self.bad_ratio * typical
            # the next frame looks for extremum anchors (`anchor_gate`) after this one
            self.suspect = bool(lost_now) or bad or (self.anchor_gate is not None and unexplained > self.anchor_gate)
            # a look-up costs several local fits: at most one per `cooldown` frames, unless the
            # fit is much worse than usual. With `backoff`, after each look-up that changed
            # nothing the wait doubles (up to max_cooldown): a limb that stays "lost" while no
            # hypothesis explains it better (an arm against the trunk) asks every few frames in
            # vain. Likewise a bad fit then skips the wait only while look-ups for it help: a
            # jump is bad in one frame; a motion the local fit follows poorly (sitting down) is
            # bad for many, and moving the old pose or database poses onto it loses every time
            due = index - self.last_lookup >= self.wait or (bad and not (self.backoff and self.bad_in_vain))
            if not bad:
                self.bad_in_vain = False
            if _DEBUG:
                print(f"frame {index}: score {score * 1000:.0f} typical {typical * 1000:.0f} lost {lost} "
                      f"shares {[round(v, 2) for v in shares.values()]} unexplained {unexplained:.2f} due {due}")
            if self.posedb is not None and (lost or bad) and due:
                self.last_lookup = index
                self.lookups += 1
                score, name, pose = self._recover(pose, score, data, lost, bad)
                if self.backoff:
                    self.wait = self.cooldown if name != "previous" else min(2 * self.wait, self.max_cooldown)
                self.bad_in_vain = bad and name == "previous"
            if self.posedb is not None and self.relocalize is not None and score > self.relocalize \
                    and index - self.last_global >= self.relocalize_every:
                # lost from the start (the first frame's search found nothing near), the fit is
                # poor in absolute terms while its own history calls it typical: search again
                self.last_global = index
                self.relocalizations += 1
                g = self._first(data, low=True)
                if _DEBUG:
                    print(f"   relocalize: {g[1]} {g[0] * 1000:.0f} against {score * 1000:.0f}")
                if g[0] < score * self.switch_margin:
                    score, name, pose = g[0], f"global:{g[1]}", g[2]
        self.scores.append(score)
        self.last_centroid = data.centroid
        # a jump to another hypothesis is no motion: the velocity restarts from it
        self.before = self.previous if name == "previous" else None
        self.previous = pose
        joints = transform(self.cam_from_model, self.kernel.joints(pose))
        return TrackFrame(index, t, pose, joints, score, name, time.perf_counter() - t0)

    def extrapolate(self, last: np.ndarray, before: np.ndarray | None) -> np.ndarray:
        """The damped constant-velocity prediction (3 + D,) from the pose `last` and the one
        before it (None: no velocity, `last` itself), the angles clipped to the joint limits."""
        pred = np.array(last, dtype=np.float64)
        if before is not None:
            pred += self.velocity * (last - before)
            pred[3:] = np.clip(pred[3:], self.kernel.lower, self.kernel.upper)
        return pred

    def revisit(self, frame: TrackFrame, seg, later: np.ndarray, before: np.ndarray | None) -> TrackFrame | None:
        """The backward pass's step (`track_sequence`): `frame` again, from `later` (the pose of
        the frame after it, (3 + D,)) moved back by the damped velocity from `before` (the one
        after that, None: no velocity) and placed on the person's points, refined by the local
        fit. With revisit_refine, the frame's own pose is also refined by the same iterations
        (the forward pass's 5 leave it short of where the fit goes: hypothesis "refined"). Each
        pose and the frame's own are scored on the same fresh sample of the frame's points; the
        revisited frame with the best one when that is not the frame's own, else None."""
        data = self.frame_data(seg)
        pred = self.place(self.extrapolate(later, before), data)
        pose, _ = self.icp(pred, data, self.revisit_schedule, ref=pred)
        score, name = self.evaluate(pose, data)[0], "backward"
        forward = self.evaluate(frame.pose, data)[0]
        if self.revisit_refine:
            refined, _ = self.icp(frame.pose, data, self.revisit_schedule, ref=frame.pose)
            refined_score = self.evaluate(refined, data)[0]
            if refined_score < score:
                pose, score, name = refined, refined_score, "refined"
        if not score < forward:
            return None
        joints = transform(self.cam_from_model, self.kernel.joints(pose))
        # seconds stays the forward step's: the real-time cost (the pass has its own total)
        return TrackFrame(frame.index, frame.time, pose, joints, score, name, frame.seconds)

    def _recover(self, pose, score, data: FrameData, lost: list[str], bad: bool = False):
        """Hypotheses for a frame whose local fit looks wrong. In turn, each refined and kept
        when it explains the depth best: when the fit is `bad` (much worse than usual: a jump,
        dropped frames), the previous pose moved onto the person's points; the database poses
        nearest to the frame's features, whole, at the current heading; then, one lost limb
        after the other, starting from the best so far, that limb reset onto a free geodesic
        extremum (`ik_hypotheses`) or to a database pose's limb angles. Unless the local fit is
        bad, a hypothesis must beat it by a margin (`switch_margin`): the score is noisy, and an
        unneeded switch makes the motion jitter. Each group of hypotheses is screened
        (`screen`): all get two ICP iterations, only the best of the group is refined to the end,
        which makes a look-up cost about half the local fits it used to."""
        best = [score, "previous", pose]

        def consider(hyps, margin):
            if not hyps:
                return
            sc, name, q = self.screen(hyps, data, RESET_SCHEDULE, keep=1)[0]
            if _DEBUG:
                print(f"   {name}: {sc * 1000:.0f}")
            if sc < best[0] * margin:
                best[:] = [sc, name, q]

        db = self.database_poses(data, root_yaw(self.model, pose), self.candidates)
        if bad:
            consider([("placed", self.place(self.previous, data))] + [(f"db:{i}", p) for i, p in db], 1.0)
        for limb in lost:
            # a limb reset must always win clearly: limbs against the trunk are ambiguous
            consider(self.limb_alternatives(best[2], data, limb, db), self.switch_margin)
        return tuple(best)


# --- whole sequences and files ---------------------------------------------------------------


# The temporal smoothing after the backward pass: a Gaussian of 0.7 frames (weights 0.57 on the
# frame, 0.21 on each neighbour). Measured on the benchmark's sequences, from the same tracked
# poses: 43.26 -> 42.09 mm (seeds 0-2) and 43.20 -> 42.10 (seeds 3-5), frames within 100 mm
# 45.8 -> 46.5 %; sigma 0.5: 42.4, 1.0: 42.4, 1.5: 44.3; runs split wherever an angle changes by
# more than 0.3 rad between frames: 43.2 (the gain is in those frames); a 3-frame median first: 43.0
SMOOTH_SIGMA = 0.7


def track_sequence(model: BodyModel, shape, sequence, posedb: PoseDB | None = None, pixel=None,
                   progress=None, far: float = 6.0, backward: bool = True, smooth: float = SMOOTH_SIGMA,
                   **options) -> tuple[list[TrackFrame], "Tracker"]:
    """Track every frame of a `core.io.sequence.Sequence`. The person is chosen in the first frame
    (the image centre, or `pixel`) and then followed inside the previous frame's person box
    (`core.fit.segment.follow_person`, the floor of the first frame reused: the camera is static);
    when that fails, the frame is segmented from scratch at the previous person's centre pixel.
    Frames that cannot be read, have no readings, or where nobody can be found are skipped:
    listed in `tracker.skipped` and reported as a `TrackWarning`; the run goes on.

    backward: the sequence is recorded, so after the forward pass every frame is visited again
    from the last to the first (`Tracker.revisit`): the local fit from the later frame's pose
    and, refined further, the forward pass's own, the better kept where it explains the depth
    better than the forward pass's pose ("backward" / "refined" in the frame's hypothesis).
    The start, which the forward pass reaches from a pose found from scratch, and stretches the
    forward pass reached late are then tracked from the frames after them. Not for the
    database-only baseline (its frames are independent by design). `tracker.backward_seconds`
    is its time, `tracker.revised` the frames it changed.

    smooth: after the backward pass, the poses are smoothed over time (`smooth_frames`, a
    Gaussian of this many frames; 0: not). Like the backward pass it needs the later frames, so
    it is not done without it (nor when the run is stopped). `tracker.smoothed` is the sigma
    applied (0.0: none).

    progress(fraction, message) may return True to stop: the frames done so far are returned
    (a stop in the backward pass keeps the forward poses of the frames it had not reached).
    options: `Tracker` settings (e.g. n_vertices, n_points, candidates)."""
    from ..fit.segment import follow_person, segment_person

    cam = sequence.camera
    if options.get("jit") is not False:
        # the first run after an install compiles (~15 s), later ones load from numba's cache;
        # should that fail, the numpy kernels serve (a warning says so)
        _jit.warm_up()
    tracker = Tracker(model, np.asarray(shape, float), cam, posedb, **options)
    backward = backward and not tracker.database_only
    share = 0.75 if backward else 1.0          # of the progress bar, the forward pass's
    frames: list[TrackFrame] = []
    t0 = time.perf_counter()
    n = len(sequence)

    def skip(i, reason):
        # the run goes on: a frame that cannot be used is listed (track.json "skipped_frames")
        # and reported as a warning, the tracker keeps its last pose
        tracker.skipped.append({"index": i, "reason": reason})
        warnings.warn(f"frame {i} skipped: {reason}", TrackWarning, stacklevel=3)

    def segment(i, depth, previous, pixel):
        """The person in frame i: followed from the previous segmentation, else from scratch
        (InputError when nobody is found)."""
        # after the first frame the person is followed cheaply inside its previous box (the
        # camera is static); from scratch only when that fails
        followed = follow_person(depth, cam, previous, normals=False) if previous is not None else None
        if followed is not None:
            return followed
        points, valid, source = cam.unproject(depth), depth > 0, f"{sequence.path} (frame {i})"
        try:
            return segment_person(points, valid, cam, pixel=pixel, far=far, source=source)
        except InputError as first_error:
            # The followed pixel can land beside the person (or on a piece the segmentation split
            # off): look for the person again as in a first frame; a frame without one is skipped,
            # the tracker keeps its last pose and says so, rather than losing the whole run.
            try:
                return segment_person(points, valid, cam, pixel=None, far=far, source=source)
            except InputError as error:
                raise error if pixel is not None else first_error

    def centre(seg):
        # the person's median pixel: where the next frame looks for it when following fails
        return int(np.median(seg.pixels[:, 0])), int(np.median(seg.pixels[:, 1]))

    seg = None
    for i in range(n):
        try:
            depth = sequence.frame(i)
        except InputError as e:                       # unreadable, vanished, wrong size
            skip(i, str(e))
            seg = None
            continue
        if not (depth > 0).any():
            skip(i, "the frame has no depth readings")
            continue                                  # a frame without readings: nothing to fit
        try:
            seg = segment(i, depth, seg, pixel)
        except InputError as error:
            skip(i, str(error))
            seg = None
            continue
        frames.append(tracker.step(i, float(sequence.timestamps[i]), seg))
        pixel = centre(seg)
        fps = len(frames) / (time.perf_counter() - t0)
        if progress is not None and progress(share * (i + 1) / n, f"frame {i + 1}/{n}, {fps:.1f} frames/s"):
            return frames, tracker
    if not backward or len(frames) < 2:
        return frames, tracker
    # the backward pass: each frame from the later one (its segmentation followed backwards);
    # a frame that cannot be read or segmented again keeps its forward pose
    t1 = time.perf_counter()
    tracker.backward_iterations = len(tracker.revisit_schedule)
    later, before = frames[-1].pose, None
    stopped = False
    for k in range(len(frames) - 2, -1, -1):
        f = frames[k]
        try:
            seg = segment(f.index, sequence.frame(f.index), seg, pixel)
        except InputError:
            seg, later, before = None, f.pose, None
            continue
        pixel = centre(seg)
        better = tracker.revisit(f, seg, later, before)
        if better is not None:
            frames[k] = better
            tracker.revised += 1
            before, later = later, better.pose
        else:                                  # the forward pose stays, the motion restarts from it
            later, before = f.pose, None
        done = len(frames) - 1 - k
        if progress is not None and progress(share + (1 - share) * done / (len(frames) - 1),
                                             f"backward pass: frame {done}/{len(frames) - 1}"):
            stopped = True
            break
    if smooth > 0 and not stopped:
        frames = smooth_frames(tracker, frames, smooth)
        tracker.smoothed = float(smooth)
    tracker.backward_seconds = time.perf_counter() - t1
    return frames, tracker


def smooth_frames(tracker: "Tracker", frames: list[TrackFrame], sigma: float) -> list[TrackFrame]:
    """The frames with their poses smoothed over time by a Gaussian of `sigma` frames (and the
    joints posed again from them), within each run of consecutive frames: a skipped frame, or a
    time step over 1.5 times the median one (frames dropped by the camera), splits a run. The
    root's angles, whose range spans more than a turn, are unwrapped first (a heading of 179
    and one of -181 degrees are the same) and brought back within their limits after; the
    others stay within theirs (a weighted mean of poses inside them). Scores and hypotheses stay
    those of the fit."""
    from scipy.ndimage import gaussian_filter1d

    k = tracker.kernel
    lower, upper = k.lower, k.upper
    turn = np.flatnonzero(upper - lower >= 2 * np.pi - 1e-9)          # angles that wrap (root)
    idx = np.array([f.index for f in frames])
    dt = np.diff([f.time for f in frames])
    gap = dt > 1.5 * np.median(dt) if len(dt) else np.zeros(0, bool)
    cuts = np.flatnonzero((np.diff(idx) != 1) | gap) + 1
    out = list(frames)
    for run in np.split(np.arange(len(frames)), cuts):
        if len(run) < 2:
            continue
        P = np.array([frames[i].pose for i in run], dtype=np.float64)
        P[:, 3 + turn] = np.unwrap(P[:, 3 + turn], axis=0)
        Q = gaussian_filter1d(P, sigma, axis=0, mode="nearest")
        ang = Q[:, 3:]
        ang[:, turn] = np.where(ang[:, turn] > upper[turn], ang[:, turn] - 2 * np.pi, ang[:, turn])
        ang[:, turn] = np.where(ang[:, turn] < lower[turn], ang[:, turn] + 2 * np.pi, ang[:, turn])
        Q[:, 3:] = np.clip(ang, lower, upper)
        for i, q in zip(run, Q):
            f = frames[i]
            out[i] = TrackFrame(f.index, f.time, q, transform(tracker.cam_from_model, k.joints(q)), f.score,
                                f.hypothesis, f.seconds)
    return out


