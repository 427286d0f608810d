"""The per-frame tracker (`Tracker`): local pose optimisation from the previous frame, checked and,
when it looks wrong, replaced by a hypothesis from the pose database (Helten et al. 2013, sect. 4,
after Baak et al. 2011).

Per frame the person's points (a fixed budget, sampled) are taken into the model frame of the
static camera. The local hypothesis is the previous pose moved on by a damped constant-velocity
prediction, refined by a few pose-only ICP / Gauss-Newton iterations on a fixed, area-uniform
subset of the person's model vertices (`Tracker.icp`), with the person's shape fixed. With a
database the fit is also anchored on free geodesic extrema (`core.track.search.anchors`).
Visibility is judged against the depth itself: a vertex counts as seen when it faces the camera,
projects inside the image and is not behind the person's depth there. The fit is then checked
(a limb over free space, much of the depth unexplained, a fit much worse than usual) and the
database asked (`core.track.search.recover`); the first frame, and a later one whose fit is poor
in absolute terms, are searched from scratch (`core.track.search.first_frame`). Every few frames,
and after such a search, each arm is re-initialized on its own (`core.track.limbs.arm_check`).

The kernels (numpy or numba, `core.track.kernels`) are chosen once, when the tracker is made."""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from ..body.model import BodyModel
from ..body.poses import sole_vertices, yaw_index
from ..body.skinning import vertex_normals
from ..fit.personalize import align_view
from ..io.camera import Camera, invert, plane_in_model, transform
from . import limbs, search
from .kernels import PoseKernel, select_kernels
from .noise import depth_noise
from .posedb import PoseDB
from .sampling import point_sample
from .search import LIMBS, hypothesis_poses
from .settings import TRACK_SCHEDULE, TrackerSettings
from .state import TrackerState
from .subset import dominant_bones, spread_subset, surface_subset
from .trackfile import TrackFrame

_DEBUG = bool(__import__("os").environ.get("SCAN_TO_RIG_TRACK_DEBUG"))
# Hands and toes are a few pixels at 320x240: their angles are held near neutral
WEAK_BONES = ("LeftHand", "RightHand", "LeftToeBase", "RightToeBase")
BEHIND = 0.06             # m: a vertex this far behind the person's depth at its pixel is hidden
HOLD_PRIOR = 100.0        # per rad^2 (m^2): the data terms are ~0.01-1 per rad^2 (normalised by the pairs)
HISTORY = 30              # poses kept for the arm check's past arms (`TrackerSettings.arm_history`)
ARM_ROWS = limbs.ARM_ROWS  # the arms' rows of the limb masks
NEAR_MARGIN = 40          # px round the person's box where the free-space term knows the silhouette


@dataclass
class FrameData:
    """A frame's person in the model frame: points (n, 3) sampled, normals (n, 3) (zero rows where
    the depth gives none), zimg (H, W) the person's camera depth (m, 0 off the person: for the
    occlusion test), centroid (3,), noise (m) the person's depth noise (`core.track.noise`, 0:
    not measured); `tree`, a k-d tree over the points, is built on first use (the numpy
    kernels' correspondences)."""

    points: np.ndarray
    normals: np.ndarray
    zimg: np.ndarray
    centroid: np.ndarray
    seg: object = None
    noise: float = 0.0                     # the person's depth noise (m, `depth_noise`)
    extrema: np.ndarray | None = None      # geodesic extrema (5, 3), model frame, when computed
    coarse: "FrameData | None" = None      # the first n of the (random) sample, for `screen`
    labels: np.ndarray | None = None       # (n,) int64 part of each point (`core.track.part_pairs`)
    # the frame's part proposals once computed (`core.track.proposals.frame_proposals`; () for none)
    proposals: tuple | None = field(default=None, repr=False)
    _tree: cKDTree | None = field(default=None, repr=False)
    _nearest: tuple | None = field(default=None, repr=False)
    _zorder: tuple | None = field(default=None, repr=False)    # the points' z order (the compiled pairs)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    @property
    def nearest(self) -> tuple:
        """(near (2, h, w) int, dist (h, w) px, origin (u0, v0)): per pixel of a window round the
        person (its box grown by NEAR_MARGIN px), the nearest person pixel (v, u) relative to the
        window and the distance to it (0 on the person): the free-space term's silhouette."""
        if self._nearest is None:
            from scipy.ndimage import distance_transform_edt

            mask = self.seg.mask
            H, W = mask.shape
            u0, v0, u1, v1 = self.seg.person_pixel_bbox
            a0, b0 = max(0, u0 - NEAR_MARGIN), max(0, v0 - NEAR_MARGIN)
            a1, b1 = min(W, u1 + NEAR_MARGIN + 1), min(H, v1 + NEAR_MARGIN + 1)
            dist, near = distance_transform_edt(~mask[b0:b1, a0:a1], return_indices=True)
            self._nearest = near, dist, np.array([a0, b0])
        return self._nearest

    def head(self, n: int) -> "FrameData":
        """The frame with only its first n sampled points (the sample is in random order, so
        they are a random subset of it): the screening level of `search.screen`."""
        if len(self.points) <= n:
            return self
        if self.coarse is None or len(self.coarse.points) != n:
            self.coarse = FrameData(self.points[:n], self.normals[:n], self.zimg, self.centroid, self.seg,
                                    noise=self.noise, labels=None if self.labels is None else self.labels[:n])
            self.coarse._nearest = self._nearest
        return self.coarse


class Tracker:
    """One tracking run: the model, the person's shape (R,), the camera and the pose database
    (None: the local-only tracker, frame-to-frame fitting alone), with `settings` (a
    `TrackerSettings`; keyword `options` override its fields). cam_from_model (4, 4): a known
    camera frame (default: found on the first frame); previous (3 + D,): a pose to track on
    from (default: the first frame is searched). The per-run state is `state` (its counters
    are also readable as attributes: skipped, lookups, revised, ...)."""

    def __init__(self, model: BodyModel, shape, camera: Camera, posedb: PoseDB | None,
                 settings: TrackerSettings | None = None, *, cam_from_model: np.ndarray | None = None,
                 previous: np.ndarray | None = None, **options):
        self.settings = s = replace(settings or TrackerSettings(), **options)
        self.model, self.camera, self.posedb = model, camera, posedb
        self.shape = np.asarray(shape, dtype=np.float64)
        self.kernels = select_kernels(s.backend)
        self.state = TrackerState(rng=np.random.default_rng(s.seed), wait=s.cooldown, previous=previous,
                                  cam_from_model=cam_from_model)
        self.schedule, self.revisit_schedule = s.schedule, s.revisit_schedule
        self._kernels_and_levels()
        self._limb_tables()
        if s.clavicle_drop is not None:
            self._clavicle_limits(np.radians(s.clavicle_drop))
        if s.parts:
            from .part_pairs import attach

            attach(self)

    def _kernels_and_levels(self) -> None:
        """The vertex subsets and their kernels: the fitted level, the screening level, the soles."""
        m, s = self.model, self.settings
        # the person's rest mesh, made once for every subset and kernel
        self.rest = m.rest_vertices(self.shape)
        self._rest = (self.rest, vertex_normals(self.rest, m.triangles))
        self.dominant = dominant_bones(m)
        self.subset = surface_subset(m, self.shape, s.n_vertices, seed=s.seed, rest=self.rest, dominant=self.dominant)
        self.kernel = self._kernel(self.subset)
        self.coarse_kernel = self.kernel if s.n_coarse is None else self._kernel(
            surface_subset(m, self.shape, s.n_coarse, seed=s.seed, rest=self.rest, dominant=self.dominant))
        soles = sole_vertices(m)
        if s.n_soles is not None:
            soles = spread_subset(self.rest, soles, s.n_soles)
        self.sole_kernel = self._kernel(soles)
        self.height = m.height(self.shape)
        D = len(m.dofs.bone)
        self.sigma_t = np.full(3 + D, 0.5)
        self.sigma_t[:3] = 0.1
        self.weak = np.zeros(3 + D, bool)
        self.weak[3:] = [m.bone_names[b] in WEAK_BONES for b in m.dofs.bone]
        self.k_yaw = yaw_index(m)
        # whole-body hypotheses of the later searches (which need a database) besides the named
        # poses: a person seated or crouched is far from every standing pose, and the database's
        # features (the geodesic extrema) miss the hands on the knees or the cut-off legs
        poses = hypothesis_poses(m)
        self.search_poses = {name: poses[name] for name in ("seated", "crouched")} \
            if s.search_low and self.posedb is not None else {}
        self.named_poses = {name: poses[name] for name in ("rest", "relaxed", "walk")} | self.search_poses
        self.arm_poses = {name: poses[name] for name in s.arm_canonical}

    def _kernel(self, index) -> PoseKernel:
        return PoseKernel(self.model, self.shape, index, self.kernels, rest=self._rest)

    def _limb_tables(self) -> None:
        """Per limb: its DOFs, its vertices on each level (L, N) bool, its root joint and reach,
        and `tip_kernel`: the limb tips, the top of the head, then the elbows and knees."""
        m, rest_v = self.model, self.rest
        self.limb_dofs, self.limb_root, self.limb_reach = {}, {}, {}
        masks, coarse = [], []
        for limb, bones in LIMBS.items():
            ids = [m.bone_index(b) for b in bones]
            below = m.ancestors[:, ids].any(axis=1)             # the limb's bones and all below
            self.limb_dofs[limb] = 3 + np.flatnonzero(np.isin(m.dofs.bone, ids))
            masks.append(below[self.dominant[self.kernel.index]])
            coarse.append(below[self.dominant[self.coarse_kernel.index]])
        self.limb_masks, self.coarse_limb_masks = np.array(masks, bool), np.array(coarse, bool)
        # the clavicles' DOFs (both sides), of `clavicle_prior` and `arm_keep_clavicle`
        self.clavicle_dofs = 3 + np.flatnonzero(np.isin(m.dofs.bone, [m.bone_index("LeftShoulder"),
                                                                       m.bone_index("RightShoulder")]))
        self.clavicle = np.zeros(3 + len(m.dofs.bone), bool)
        self.clavicle[self.clavicle_dofs] = True
        self.swap_dofs = {"arms swapped": np.concatenate([self.limb_dofs["left arm"], self.limb_dofs["right arm"]]),
                          "legs swapped": np.concatenate([self.limb_dofs["left leg"], self.limb_dofs["right leg"]])}
        # each limb's tip (the vertex nearest its last bone's tail) and reach from its root joint,
        # for resets of a lost limb onto a geodesic extremum
        heads, tails = m.joints(self.shape)
        tips = []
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
        self.tip_kernel = self._kernel(np.array(tips))

    def _clavicle_limits(self, drop: float) -> None:
        """Each clavicle may turn down from the model's rest by at most `drop` (rad) in this
        tracker's fits: its kernels' limit on the DOF that lowers the clavicle's tail most.

        The model's clavicles are level at rest, a person's rise about 20 deg (core.body.retarget),
        and people hardly lower theirs; the model's limit (30 deg either way) lets a lost arm's
        fit drop the whole arm chain (docs/experiments.md, "Why arms are lost (session 18)")."""
        m = self.model
        heads, tails = m.joints(self.shape)
        up = heads[m.bone_index("Head")] - heads[m.bone_index("Hips")]
        up /= np.linalg.norm(up)
        kernels = {id(k): k for k in (self.kernel, self.coarse_kernel, self.sole_kernel, self.tip_kernel)}
        for k in kernels.values():
            k.lower, k.upper = k.lower.copy(), k.upper.copy()
        for side in ("Left", "Right"):
            b = m.bone_index(f"{side}Shoulder")
            rows = np.flatnonzero(m.dofs.bone == b)
            # how fast each DOF raises the tail (m/rad): the axis crossed with the bone
            lift = np.cross(m.dofs.axes[rows], tails[b] - heads[b]) @ up
            a = np.argmax(np.abs(lift))
            j, raises = rows[a], lift[a] > 0              # raises: a positive angle raises the tail
            for k in kernels.values():
                if raises:
                    k.lower[j] = max(k.lower[j], -drop)
                else:
                    k.upper[j] = min(k.upper[j], drop)

    # the state's counters and camera frame, for the track file and the reports
    cam_from_model = property(lambda self: self.state.cam_from_model)
    previous = property(lambda self: self.state.previous)
    skipped = property(lambda self: self.state.skipped)
    lookups = property(lambda self: self.state.lookups)
    relocalizations = property(lambda self: self.state.relocalizations)
    revised = property(lambda self: self.state.revised)
    backward_seconds = property(lambda self: self.state.backward_seconds)
    backward_iterations = property(lambda self: self.state.backward_iterations)
    smoothed = property(lambda self: self.state.smoothed)

    # --- data -------------------------------------------------------------------------------
    def _fix_camera(self, cam_from_model: np.ndarray, floor) -> None:
        st = self.state
        st.cam_from_model = cam_from_model
        st.model_from_cam = invert(cam_from_model)
        st.floor = None if floor is None else plane_in_model(floor, cam_from_model)
        st.camera_centre = np.ascontiguousarray(st.model_from_cam[:3, 3])

    def frame_data(self, seg) -> FrameData:
        """The frame's sampled points in the model frame (the camera is static: its frame is
        fixed on the first frame, as is the floor)."""
        st = self.state
        points_cam, normals_cam = seg.points, seg.normals
        if st.model_from_cam is None:
            cam_from_model = st.cam_from_model
            if cam_from_model is None:
                body = self.model.pose(self.shape, self.model.zero_pose()).vertices
                up = None if seg.floor is None else np.asarray(seg.floor[:3], float)
                cam_from_model = align_view(points_cam, body, up)
            self._fix_camera(cam_from_model, seg.floor)
        M = st.model_from_cam
        zimg = np.zeros((self.camera.height, self.camera.width))
        if seg.pixels is not None:
            zimg[seg.pixels[:, 1], seg.pixels[:, 0]] = points_cam[:, 2]
        pick = None
        centroid = None
        if len(points_cam) > self.settings.n_points:
            if self.settings.thin_weight > 0 and seg.pixels is not None:
                # the weighted sample's mean leans towards the limbs: the centroid the root
                # follows is all the person's points'
                centroid = M[:3, :3] @ points_cam.mean(axis=0) + M[:3, 3]
                pick = point_sample(seg.pixels, zimg.shape, self.settings.n_points, st.rng,
                                    self.settings.thin_weight, self.settings.thin_radius)
            else:
                pick = st.rng.choice(len(points_cam), self.settings.n_points, replace=False)
            points_cam, normals_cam = points_cam[pick], normals_cam[pick]
            if seg.pixels is not None and not np.any(normals_cam):
                # a followed frame comes without normals: compute them at the samples only
                px = seg.pixels[pick]
                normals_cam = self.kernels.pixel_normals(zimg, self.camera, px[:, 0], px[:, 1])
        P = points_cam @ M[:3, :3].T + M[:3, 3]
        labels = None
        if self.settings.parts and seg.pixels is not None:
            from .part_pairs import sample_labels

            labels = sample_labels(self, zimg, seg.pixels if pick is None else seg.pixels[pick], seg.pixels)
        measure = self.settings.noise_scale > 0 or self.settings.relocalize_noise > 0
        noise = depth_noise(zimg, getattr(seg, "person_pixel_bbox", None)) if measure else 0.0
        centroid = P.mean(axis=0) if centroid is None else centroid
        return FrameData(P, normals_cam @ M[:3, :3].T, zimg, centroid, seg, labels=labels, noise=noise)

    def visible(self, V, N, data: FrameData):
        """Visibility of posed subset vertices V (n, 3) with normals N against the frame's depth:
        (seen, facing, gap). facing (n,) bool: facing the camera and projecting inside the image;
        seen: facing and not behind the person's depth there (an arm behind the back); gap (n,)
        m: observed depth minus the vertex's depth where the person is seen at its pixel (> 0:
        the camera sees through the model there, free space), `inf` where the pixel shows no
        person (the model covers background)."""
        return self.kernels.visibility(V, N, self.state.cam_from_model, self.camera, data.zimg,
                                       self.state.camera_centre, BEHIND)

    def over_holes(self, V, seen, gap, data: FrameData) -> np.ndarray | None:
        """(n,) bool: the seen vertices of V (n, 3) whose pixel, off the person (gap inf, see
        `visible`), is a hole of the frame's depth (`holes`); None when there are none or
        hole_neutral is off. Such a vertex has no evidence for or against it."""
        holes = self.holes(data.seg) if self.settings.hole_neutral > 0 else None
        if holes is None:
            return None
        off = np.flatnonzero(seen & ~np.isfinite(gap))
        if not len(off):
            return None
        # the pixel of each vertex as the visibility kernels take it (pinhole, rounded); those
        # vertices are seen, so in front of the camera and inside the image
        cam = self.camera
        uv = np.rint(cam.pinhole().project(transform(self.state.cam_from_model, V[off]))).astype(np.int64)
        u, v = np.clip(uv[:, 0], 0, cam.width - 1), np.clip(uv[:, 1], 0, cam.height - 1)
        hole = holes[v, u]
        if not hole.any():
            return None
        out = np.zeros(len(V), bool)
        out[off[hole]] = True
        return out

    def holes(self, seg) -> np.ndarray | None:
        """(H, W) bool, cached on the segmentation `seg`: pixels without a reading in the frame's
        whole depth (`seg.depth`) inside a 4-connected region of such pixels no larger than the
        person (`seg.pixels`); none at all when the frame has more than hole_neutral times the
        person's pixel count of them. None without the frame's depth."""
        factor = self.settings.hole_neutral
        cached = getattr(seg, "_holes", None)
        holes = cached[1] if cached is not None and cached[0] == factor else None
        if holes is None:
            from scipy.ndimage import label

            depth = getattr(seg, "depth", None) if seg is not None else None
            if depth is None or seg.pixels is None:
                return None
            zero = depth <= 0
            n_person = len(seg.pixels)
            if np.count_nonzero(zero) > factor * n_person:
                holes = np.zeros(zero.shape, bool)
            else:
                regions, n = label(zero)
                small = np.bincount(regions.ravel(), minlength=n + 1) <= n_person
                small[0] = False
                holes = small[regions]
            seg._holes = factor, holes
        return holes

    def hidden_arms(self, pose: np.ndarray, data: FrameData) -> np.ndarray | None:
        """The hidden-arm prior of the local fit from `pose` (the prediction): (3 + D,) per-DOF
        pulls (per rad^2) of `hidden_prior` on the DOFs of each arm of which fewer than
        hidden_share of its fitted vertices are seen in `pose` against the frame's depth (see
        `visible`), else 0; None when no arm is hidden or the prior is off. An arm behind the
        trunk has no depth of its own, and the unrestricted pairs pull it onto the near arm's
        points: it is held near where it was going instead (Ganapathi et al. 2012)."""
        s = self.settings
        if s.hidden_prior <= 0:
            return None
        out = None
        for limb in self.hidden_limbs(pose, data):
            out = np.zeros(len(pose)) if out is None else out
            out[self.limb_dofs[limb]] = s.hidden_prior
        return out

    def hidden_limbs(self, pose: np.ndarray, data: FrameData) -> list[str]:
        """The arms (`limbs.ARMS` names) of which fewer than hidden_share of the fitted vertices
        are seen in `pose` against the frame's depth (see `visible`)."""
        V, N = self.kernel.skin(self.kernel.fk(pose))
        seen = self.visible(V, N, data)[0]
        share = self.settings.hidden_share
        return [limb for row, limb in zip(ARM_ROWS, limbs.ARMS)
                if np.count_nonzero(seen & self.limb_masks[row]) < share * np.count_nonzero(self.limb_masks[row])]

    def side_on_labels(self, pose: np.ndarray, data: FrameData) -> FrameData:
        """`data` without its part labels when `parts_hidden_off` and an arm of `pose` (the
        prediction) is hidden (`hidden_limbs`): a person seen side-on, whose near and far sides
        the forest labels alike; else `data` itself."""
        if not self.settings.parts_hidden_off or data.labels is None or not self.hidden_limbs(pose, data):
            return data
        return replace(data, labels=None, coarse=None)

    # --- the local fit ----------------------------------------------------------------------
    def icp(self, pose: np.ndarray, data: FrameData, schedule=None, ref: np.ndarray | None = None,
            cap: float = 0.15, anchors=None, coarse: bool = False, hold=None,
            stiff=None) -> tuple[np.ndarray, tuple]:
        """Pose-only ICP: per (gate, robust scale) of `schedule` (default TRACK_SCHEDULE) one Gauss-Newton step on fresh correspondences (model ->
        data and data -> model within the gate, normals agreeing), robust Geman-McClure weights,
        a pull towards `ref` (the prediction), hands and toes held near neutral, the soles kept
        above the floor, the joint limits as bounds. anchors: optional (rows, targets) from
        `search.anchors`, each `tip_kernel` row pulled onto its target in the first
        anchor_iterations iterations: the pull brings a limb the gated correspondences cannot
        reach back to where the depth has it. coarse: on the screening level (`coarse_kernel`
        and as many of the frame's points). hold: optional (3 + D,) bool, DOFs held at `ref` by a
        stiff prior (a limb refitted with the rest of the body fixed: `core.track.limbs`).
        stiff: optional (3 + D,) float, a pull towards `ref` added per DOF (per rad^2, relative
        to the mean squared residual like `temporal`): a hidden arm's (`hidden_arms`).

        Returns the pose and the fit statistics of the last iteration's correspondences (see
        `stats`; they describe the pose before that last, small, step)."""
        s, kern, st = self.settings, self.kernels, self.state
        schedule = TRACK_SCHEDULE if schedule is None else schedule
        k, limbs, data = self.level(data, coarse)
        pose = np.array(pose, dtype=np.float64)
        if s.clavicle_drop is not None:
            # a start from outside the tracker's own clavicle limits (a database pose, the model's
            # limits): put inside them first, so the first step does not bend the arm to make up
            pose[3:] = np.clip(pose[3:], k.lower, k.upper)
        ref = pose.copy() if ref is None else ref
        prior = s.temporal / self.sigma_t ** 2 + np.where(self.weak, s.weak_prior, 0.0)
        if hold is not None:
            prior = prior + np.where(hold, HOLD_PRIOR, 0.0)
        if stiff is not None:
            prior = prior + stiff
        if s.clavicle_prior > 0:
            # people move their clavicles little: a fit that drops one lowers the whole arm
            prior = prior + np.where(self.clavicle, s.clavicle_prior, 0.0)
        target = np.where(self.weak, 0.0, ref)         # the weak bones are pulled to neutral
        stats = (np.inf, {}, 1.0)
        J = None
        for it, (gate, c) in enumerate(schedule):
            # a robust scale below the sensor's noise weighs down every right pair (a far
            # structured-light person's depth scatters by 2-3 cm): it is kept above the noise
            c = max(c, s.noise_scale * data.noise)
            fk = k.fk(pose)
            if it % s.refresh == 0:
                J = k.jacobian(fk)
            V, N = k.skin(fk)
            seen, facing, gap = self.visible(V, N, data)
            vis, fac = np.flatnonzero(seen), np.flatnonzero(facing)
            if len(vis) < 20:
                break
            # data -> model against every vertex facing the camera, hidden or not: a limb that
            # slipped behind the trunk is still pulled out by the depth of the real limb;
            # only the last iteration's statistics look beyond the gate (up to cap)
            last = it == len(schedule) - 1
            bound = max(gate, cap) if last else gate
            H, g, n, d1, j1, d2, j2 = kern.icp_terms(k, fk, V, N, seen, vis, fac, data, gate, c, bound, J,
                                                     s.point_weight)
            if last:
                sv, sd1, sj1 = vis, d1, j1
                holes = self.over_holes(V, seen, gap, data)
                if holes is not None:
                    # the statistics without the vertices over holes; the pairs keep them
                    keep = ~holes[vis]
                    sv, sd1, sj1 = vis[keep], d1[keep], j1[keep]
                stats = self.stats(V, N, sv, fac, sd1, sj1, d2, j2, gap, data, cap, limbs)
            if n < 20:
                break
            if s.free_space > 0 and data.seg is not None and data.seg.mask is not None \
                    and getattr(data.seg, "depth", None) is not None:
                # free space (Ganapathi et al. 2012, Wei et al. 2012): what the camera sees
                # through cannot hold the body, so a vertex in front of the person's depth goes
                # back along its ray and one over background towards the silhouette; a hidden
                # arm has no depth to pull it, but it must not stick out where the camera sees
                # the wall
                rows, goal = kern.free_space_targets(V, facing, gap, st.cam_from_model, self.camera, data.seg.depth,
                                                     *data.nearest,
                                                     s.free_space_px, s.free_space_ahead, 0.1)
                if s.free_space_arms and len(rows):
                    # only the arms: on the whole body the term made the held-out error worse
                    keep = limbs[ARM_ROWS].any(axis=0)[rows]
                    rows, goal = rows[keep], goal[keep]
                if len(rows):
                    Hs, gs, _ = kern.normal_equations(k, fk, V, rows, goal, np.zeros_like(goal),
                                                      np.full(len(rows), s.free_space / n), plane=0.0, point=1.0,
                                                      jacobian=J)
                    H += Hs
                    g += gs
            if st.floor is not None:
                # one-sided floor contact: soles below the floor are pushed up onto it (feet may
                # lift); the sole kernel shares the skeleton, so the same fk serves
                S = self.sole_kernel.positions(fk)
                h = S @ st.floor[:3] + st.floor[3]
                below = np.flatnonzero(h < 0)
                if len(below):
                    Hf, gf = self.sole_kernel.plane_normal_equations(fk, below, np.asarray(st.floor[:3], float),
                                                                     h[below], np.full(len(below), 0.5 / len(below)))
                    H += Hf
                    g += gf
            if anchors is not None and it < s.anchor_iterations and len(anchors[0]):
                rows, goal = anchors
                T = self.tip_kernel.skin(fk)[0][rows] - goal
                Jt = self.tip_kernel.jacobian(fk, rows)
                H += s.anchor_weight * np.einsum("kip,kiq->pq", Jt, Jt)
                g += s.anchor_weight * np.einsum("kip,ki->p", Jt, T)
            # a step is at most 0.35 rad / 0.15 m: far correspondences must not throw a limb around
            kern.gn_update(H, g, pose, prior, target, s.damping, k.lower, k.upper, 0.35, 0.15)
        return pose, stats

    def stats(self, V, N, vis, fac, d1, j1, d2, j2, gap, data, cap, limbs=None):
        """(score, limb shares, unexplained share) of posed subset vertices V with normals N,
        from the nearest data point j1 (distance d1, m) of each visible vertex vis, the nearest
        facing vertex fac[j2] (distance d2) of each data point (inf beyond the query bound),
        and the depth gaps of all subset vertices (see `visible`).

        Per pair the residual is the distance to the vertex's tangent plane plus a quarter of
        the full distance, capped at `cap`: with a few hundred vertices the full distance alone
        is a few centimetres everywhere and hides real misfits. score (m): the mean residual
        both ways (a sparse Hausdorff-like distance: a lost limb, many points far off, still
        costs where a median would not see it) plus the capped mean depth gap of the visible
        vertices (a limb floating in front of the trunk is close to the trunk's points in 3D,
        but the camera sees through it). A limb's share {limb: share}: of its visible vertices,
        those in free space or over background (gap > lost_m). Unexplained: the share of data
        points without a visible vertex within lost_m. limbs (L, N) bool: each limb's vertices
        among V's (default `limb_masks`, the fitted subset's)."""
        limbs = self.limb_masks if limbs is None else limbs
        score, shares, unexplained = self.kernels.fit_stats(V, N, vis, fac, d1, j1, d2, j2, gap, data.points, cap,
                                                            self.settings.lost_m, limbs)
        return score, dict(zip(LIMBS, shares.tolist())), unexplained

    def level(self, data: FrameData, coarse: bool = False):
        """(kernel, limb masks, frame data) of the fitted level, or with coarse (and n_coarse set)
        of the screening level: `coarse_kernel` and the first n_coarse of the frame's points."""
        if coarse and self.settings.n_coarse is not None:
            return self.coarse_kernel, self.coarse_limb_masks, data.head(self.settings.n_coarse)
        return self.kernel, self.limb_masks, data

    def evaluate(self, pose: np.ndarray, data: FrameData, cap: float = 0.15, coarse: bool = False):
        """(score, limb shares, unexplained share) of a pose (see `stats`), without fitting; with
        coarse on the screening level (`level`), what `search.screen`'s first iterations score."""
        k, limbs, data = self.level(data, coarse)
        V, N = k.skin(k.fk(pose))
        seen, facing, gap = self.visible(V, N, data)
        holes = self.over_holes(V, seen, gap, data)
        if holes is not None:
            seen = seen & ~holes
        vis, fac = np.flatnonzero(seen), np.flatnonzero(facing)
        if len(vis) < 10:
            return np.inf, {}, 1.0
        d1, j1, d2, j2 = self.kernels.pairs(V, seen, fac, data, cap)
        return self.stats(V, N, vis, fac, d1, j1, d2, j2, gap, data, cap, limbs)

    def visible_centroid(self, pose: np.ndarray) -> np.ndarray:
        """Centroid (3,) of the subset vertices facing the camera in `pose` (model frame, m)."""
        V, N = self.kernel.skin(self.kernel.fk(pose))
        return self.kernels.facing_centroid(V, N, self.state.camera_centre)

    def place(self, pose: np.ndarray, data: FrameData) -> np.ndarray:
        """The pose moved (root translation only) so its visible vertices' centroid lies on the
        data's centroid."""
        pose = np.array(pose, dtype=np.float64)
        pose[:3] += data.centroid - self.visible_centroid(pose)
        return pose

    def extrapolate(self, last: np.ndarray, before: np.ndarray | None) -> np.ndarray:
        """The damped constant-velocity prediction (3 + D,) from the pose `last` and the one
        before it (None: no velocity, `last` itself), the angles clipped to the joint limits."""
        pred = np.array(last, dtype=np.float64)
        if before is not None:
            pred += self.settings.velocity * (last - before)
            pred[3:] = np.clip(pred[3:], self.kernel.lower, self.kernel.upper)
        return pred

    # --- one frame ----------------------------------------------------------------------------
    def step(self, index: int, t: float, seg) -> TrackFrame:
        """Track one frame given its segmentation (`core.fit.segment.Segmentation`, camera frame)."""
        t0 = time.perf_counter()
        s, st = self.settings, self.state
        data = self.frame_data(seg)
        if s.database_only:
            score, name, pose = search.database_only(self, data)
        elif st.previous is None:
            score, name, pose = search.first_frame(self, data)
            score, name, pose = self._arm_check(score, name, pose, data, s.arm_first)
        else:
            score, name, pose = self._local(index, data)
        st.scores.append(score)
        st.last_centroid = data.centroid
        # a jump to another hypothesis is no motion: the velocity restarts from it
        st.before = st.previous if name == "previous" else None
        if name.startswith("previous+"):
            # the local fit with an arm re-initialized: the body's velocity goes on, the arm's
            # restarts from where it was put
            st.before = st.previous.copy()
            for limb in limbs.ARMS:
                if limb.replace(" ", "-") in name:
                    st.before[self.limb_dofs[limb]] = pose[self.limb_dofs[limb]]
        st.previous = pose
        st.history = (st.history + [pose])[-HISTORY:]
        joints = transform(st.cam_from_model, self.kernel.joints(pose))
        return TrackFrame(index, t, pose, joints, score, name, time.perf_counter() - t0)

    def _predict(self, data: FrameData) -> np.ndarray:
        st = self.state
        pred = self.extrapolate(st.previous, st.before)
        if self.settings.follow_centroid and st.last_centroid is not None:
            # the root moves with the person's points: a runner crossing the view moves 10-15 cm
            # a frame, more than the damped velocity and the ICP's gates catch up with. The
            # points' centroid also moves when the body bends (sitting down lowers it without
            # moving the root as much), so the model's own centroid change between the previous
            # pose and the predicted angles is taken off
            pred[:3] = st.previous[:3]
            moved = self.visible_centroid(pred) - self.visible_centroid(st.previous)
            pred[:3] += (data.centroid - st.last_centroid) - moved
        return pred

    def _local(self, index: int, data: FrameData) -> tuple[float, str, np.ndarray]:
        """A later frame: the local fit from the prediction, then, when it looks wrong, a
        database look-up, and when it is poor in absolute terms, a search like the first frame's."""
        s, st = self.settings, self.state
        pred = self._predict(data)
        data = self.side_on_labels(pred, data)
        # the extremum anchors share the database's depth features: the local-only tracker
        # (no database, the benchmark's baseline) is frame-to-frame fitting alone
        anchors = search.anchors(self, pred, data) if s.anchor_weight > 0 and self.posedb is not None \
            and (s.anchor_gate is None or st.suspect) else None
        if _DEBUG and anchors is not None:
            print(f"   anchors on tip-kernel rows {anchors[0]}")
        pose, (score, shares, unexplained) = self.icp(pred, data, self.schedule, ref=pred, anchors=anchors,
                                                      stiff=self.hidden_arms(pred, data))
        name = "previous"
        typical = float(np.median(st.scores[-30:])) if st.scores else score
        # a limb counts as lost in its second frame running: one bad frame is often noise
        lost_now = {limb for limb, sh in shares.items() if sh > s.lost_share}
        lost = sorted(lost_now & st.lost_before)
        st.lost_before = lost_now
        bad = score > s.bad_ratio * typical
        # the next frame looks for extremum anchors (`anchor_gate`) after this one
        st.suspect = bool(lost_now) or bad or (s.anchor_gate is not None and unexplained > s.anchor_gate)
        # a look-up costs several local fits: at most one per `cooldown` frames, unless the fit
        # is much worse than usual. With `backoff`, after each look-up that changed nothing the
        # wait doubles (up to max_cooldown): a limb that stays "lost" while no hypothesis
        # explains it better (an arm against the trunk) asks every few frames in vain. Likewise
        # a bad fit then skips the wait only while look-ups for it help: a jump is bad in one
        # frame; a motion the local fit follows poorly (sitting down) is bad for many, and
        # moving the old pose or database poses onto it loses every time
        due = index - st.last_lookup >= st.wait or (bad and not (s.backoff and st.bad_in_vain))
        if not bad:
            st.bad_in_vain = False
        if _DEBUG:
            print(f"frame {index}: score {score * 1000:.0f} typical {typical * 1000:.0f} lost {lost} "
                  f"shares {[round(v, 2) for v in shares.values()]} unexplained {unexplained:.2f} due {due}")
        if self.posedb is not None and (lost or bad) and due:
            st.last_lookup = index
            st.lookups += 1
            score, name, pose = search.recover(self, pose, score, data, lost, bad)
            if s.backoff:
                st.wait = s.cooldown if name != "previous" else min(2 * st.wait, s.max_cooldown)
            st.bad_in_vain = bad and name == "previous"
        score, name, pose = self._arm_check(score, name, pose, data, (s.arm_every and index % s.arm_every == 0)
                                            or (s.arm_suspect and st.suspect))
        if self.posedb is not None and s.relocalize is not None and score > self._search_mark(data.noise) \
                and index - st.last_global >= max(s.relocalize_every, st.global_wait):
            # lost from the start (the first frame's search found nothing near), the fit is poor
            # in absolute terms while its own history calls it typical: search again
            st.last_global = index
            st.relocalizations += 1
            g = search.first_frame(self, data, low=True, current=pose)
            if _DEBUG:
                print(f"   relocalize: {g[1]} {g[0] * 1000:.0f} against {score * 1000:.0f}")
            if g[0] < score * s.switch_margin:
                score, name, pose = self._arm_check(g[0], f"global:{g[1]}", g[2], data, s.arm_first)
                st.global_wait = s.relocalize_every
                st.search_reference = None
            else:
                # the fit kept is as good as a search finds here: its score is the reference
                st.search_reference = score
                # a far-away person scores above `relocalize` in most frames: after a search that
                # found nothing better the next one waits twice as long
                st.global_wait = min(2 * max(st.global_wait, s.relocalize_every), s.relocalize_max_every)
        return score, name, pose

    def _search_mark(self, noise: float = 0.0) -> float:
        """The score (m) above which a later frame is searched from scratch: `relocalize`, at
        least relocalize_noise times the frame's depth noise `noise` (m), or with
        relocalize_ratio that times the score the last search in vain failed to beat, capped at
        relocalize_cap (a right fit's score grows with the sensor's noise at the person's
        distance: a fixed mark searches a far-away person in most frames)."""
        s, ref = self.settings, self.state.search_reference
        fixed = max(s.relocalize, s.relocalize_noise * noise)
        if s.relocalize_ratio is None or ref is None:
            return fixed
        return max(fixed, min(s.relocalize_ratio * ref, s.relocalize_cap))

    def _arm_check(self, score: float, name: str, pose: np.ndarray, data: FrameData, due) -> tuple:
        """(score, name, pose) after `limbs.arm_check` when `due` (and a database is there), the
        winning arms' names added to the hypothesis's."""
        if not due or self.posedb is None:
            return score, name, pose
        sc, arm, q = limbs.arm_check(self, pose, data)
        if _DEBUG:
            print(f"   arm check: {arm} {sc * 1000:.0f}")
        if arm is None:
            return score, name, pose
        return sc, f"{name}+{arm}", q

    def revisit(self, frame: TrackFrame, seg, later: np.ndarray, before: np.ndarray | None) -> TrackFrame | None:
        """The backward pass's step (`core.track.tracker.track_sequence`): `frame` again, from
        `later` (the pose of the frame after it, (3 + D,)) moved back by the damped velocity from
        `before` (the one after that, None: no velocity) and placed on the person's points,
        refined by the local fit. With revisit_refine, the frame's own pose is also refined by
        the same iterations (hypothesis "refined"). Each pose and the frame's own are scored on
        the same fresh sample of the frame's points; every arm_backward-th frame the best of them
        also gets the arm check (`core.track.limbs.arm_check`). Returns the revisited frame with
        the best pose when that is not the frame's own, else None."""
        data = self.frame_data(seg)
        pred = self.place(self.extrapolate(later, before), data)
        data = self.side_on_labels(pred, data)
        pose, _ = self.icp(pred, data, self.revisit_schedule, ref=pred, stiff=self.hidden_arms(pred, data))
        score, name = self.evaluate(pose, data)[0], "backward"
        forward = self.evaluate(frame.pose, data)[0]
        if self.settings.revisit_refine:
            refined, _ = self.icp(frame.pose, data, self.revisit_schedule, ref=frame.pose,
                                  stiff=self.hidden_arms(frame.pose, data))
            refined_score = self.evaluate(refined, data)[0]
            if refined_score < score:
                pose, score, name = refined, refined_score, "refined"
        if self.settings.arm_backward and frame.index % self.settings.arm_backward == 0:
            best = (score, name, pose) if score < forward else (forward, "forward", frame.pose)
            sc, checked, q = self._arm_check(*best, data, True)
            if checked != best[1]:
                pose, score, name = q, sc, checked
        if not score < forward:
            return None
        joints = transform(self.state.cam_from_model, self.kernel.joints(pose))
        # seconds stays the forward step's: the real-time cost (the pass has its own total)
        return TrackFrame(frame.index, frame.time, pose, joints, score, name, frame.seconds)
