"""The tracker: local pose optimisation from the previous frame, stabilised by a pose-database
look-up (Helten et al. 2013, sect. 4, after Baak et al. 2011).

Per frame: segment the person; take the points into the model frame of the (static) camera;
hypotheses = the previous frame's pose and the database poses nearest to the frame's geodesic
extrema (placed at the person's estimated pelvis and heading); refine each with a few pose-only
ICP / Levenberg-Marquardt iterations on a fixed subset of model vertices (the person's shape is
fixed); keep the hypothesis whose surface best explains the depth, measured both ways (data to
model and visible model to data: a sparse, robust Hausdorff-like distance). The first frame has
no previous pose: it starts from the database and from the rest pose.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .camera import Camera, invert, plane_in_model, transform
from .errors import InputError
from .energies import Correspondences, vertex_jacobian, JacobianCache
from .fitting import Priors, View, fit
from .model import BodyModel
from .personalize import ViewData, align_view, correspondences, floor_terms, sole_vertices, visible_vertices, yaw_index
from .posedb import PoseDB, root_yaw
from .skinning import normalize, vertex_normals
from .solver import SolverOptions


@dataclass
class TrackFrame:
    """One tracked frame: pose (3 + D,) in the model frame; joints (B, 3) in camera coordinates
    (m); score (m, lower is better); hypothesis that won ("previous", "rest" or "db:<entry>")."""

    index: int
    time: float
    pose: np.ndarray
    joints: np.ndarray
    score: float
    hypothesis: str
    seconds: float


@dataclass
class Tracker:
    """State of one tracking run: the model, the person's shape, the camera and the database."""

    model: BodyModel
    shape: np.ndarray
    camera: Camera
    posedb: PoseDB | None
    n_vertices: int = 2500
    n_points: int = 2500
    candidates: int = 2
    iterations: int = 2
    seed: int = 0
    cam_from_model: np.ndarray | None = None
    previous: np.ndarray | None = None
    skipped: list = field(default_factory=list)     # frames without a person: {"index", "reason"}
    rng: np.random.Generator = field(init=False)

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)
        m = self.model
        self.subset = np.sort(self.rng.choice(m.n_vertices, min(self.n_vertices, m.n_vertices), replace=False))
        rest = m.rest_vertices(self.shape)
        self.rest_normals = vertex_normals(rest, m.triangles)[self.subset]
        self.cache = JacobianCache(m, self.subset)
        self.height = m.height(self.shape)
        self.soles = sole_vertices(m)
        self.pelvis_offset = None

    # --- data -------------------------------------------------------------------------------
    def view(self, points_cam: np.ndarray, normals_cam: np.ndarray, floor_cam=None) -> ViewData:
        """The frame's points in the model frame; floor_cam (a, b, c, d) in camera coordinates."""
        if self.cam_from_model is None:       # the camera is static: one frame for the whole run
            body = self.model.pose(self.shape, self.model.zero_pose()).vertices
            up = None if floor_cam is None else np.asarray(floor_cam[:3], float)
            self.cam_from_model = align_view(points_cam, body, up)
        M = invert(self.cam_from_model)
        if len(points_cam) > self.n_points:
            pick = self.rng.choice(len(points_cam), self.n_points, replace=False)
            points_cam, normals_cam = points_cam[pick], normals_cam[pick]
        floor = None if floor_cam is None else plane_in_model(floor_cam, self.cam_from_model)
        return ViewData("frame", transform(M, points_cam), normals_cam @ M[:3, :3].T, self.cam_from_model,
                        self.camera, floor)

    def _posed(self, pose):
        vj = vertex_jacobian(self.model, self.shape, pose, self.subset, want_shape=False, want_pose=False,
                             cache=self.cache)
        normals = normalize(np.einsum("nij,nj->ni", vj.posed.A, self.rest_normals))
        return vj.posed.vertices, normals

    def _unoccluded(self, pose, view) -> np.ndarray:
        """(subset,) bool: not hidden behind other body parts (z-buffer of the whole posed mesh at
        low resolution): an arm behind the back must not be matched to the back's points."""
        full = self.model.pose(self.shape, pose).vertices
        seen = np.zeros(self.model.n_vertices, bool)
        seen[visible_vertices(self.model, full, vertex_normals(full, self.model.triangles), view, resolution=120)] = True
        return seen[self.subset]

    def _visible(self, vertices, normals, view, unoccluded=None):
        """Subset vertices (indices into the subset) facing the camera (and unoccluded, if given)."""
        facing = np.einsum("ij,ij->i", normals, view.camera_centre - vertices) > 0
        return np.flatnonzero(facing if unoccluded is None else facing & unoccluded)

    # --- hypotheses ---------------------------------------------------------------------------
    def refine(self, pose: np.ndarray, view: ViewData, iterations: int, occlusion_each: bool = False) -> np.ndarray:
        """A few pose-only ICP iterations. Occlusion is found once per call (from frame to frame
        the pose moves little) unless `occlusion_each` (a start from far away)."""
        unoccluded = None
        for gate, robust in ((0.2, 0.08), (0.1, 0.04), (0.06, 0.02))[:iterations]:
            if unoccluded is None or occlusion_each:
                unoccluded = self._unoccluded(pose, view)
            V, N = self._posed(pose)
            vis = self._visible(V, N, view, unoccluded)
            if len(vis) < 50:
                break
            corr = correspondences(V, N, vis, view, 600, gate, self.rng)
            if len(corr.vertex) < 50:
                break
            corr = Correspondences(vertex=self.subset[corr.vertex], target=corr.target, normal=corr.normal)
            views = [View(corr, 1.0, 3.0)]
            if view.floor is not None:
                # one-sided floor contact: soles below the floor are pushed up onto it (feet may lift)
                z = self.model.pose(self.shape, pose, self.soles).vertices
                below = z @ view.floor[:3] + view.floor[3] < 0.005
                if np.any(below):
                    views.append(View(floor_terms(self.soles[below], z[below], view.floor), point_weight=0.0,
                                      normal_weight=5.0, pose_of=0, robust=False))
            _, (pose,), _ = fit(self.model, views, self.shape, [pose], fit_shape=False,
                                priors=Priors(limits=1.0),
                                options=SolverOptions(max_iterations=3, rel_tol=1e-5, robust="geman-mcclure",
                                                      robust_scale=robust))
        return pose

    def initial_fit(self, pose: np.ndarray, view: ViewData, rounds: int = 5) -> np.ndarray:
        """Repeated coarse-to-fine refinement for a start without a previous frame."""
        for _ in range(rounds):
            pose = self.refine(pose, view, 3, occlusion_each=True)
        return pose

    def score(self, pose: np.ndarray, view: ViewData, cap: float = 0.15) -> float:
        """Mean distances both ways (m), each capped at `cap`: data -> visible model vertices and
        visible model -> data. The cap keeps stray points from dominating, while a lost limb
        (many points far off) still costs; a median would not see a lost arm."""
        V, N = self._posed(pose)
        vis = self._visible(V, N, view, self._unoccluded(pose, view))
        if len(vis) < 10:
            return np.inf
        a = np.minimum(cKDTree(V[vis]).query(view.points)[0], cap)
        b = np.minimum(view.tree.query(V[vis])[0], cap)
        return float(a.mean() + b.mean())

    def _database_hypotheses(self, view: ViewData, seg) -> list[tuple[str, np.ndarray]]:
        if self.posedb is None or seg.pixels is None:
            return []
        from .features import geodesic_extrema

        try:
            ext_cam = geodesic_extrema(seg.points, seg.pixels)
        except ValueError:
            return []
        ext = transform(invert(self.cam_from_model), ext_cam)
        centroid = view.points.mean(axis=0)
        base = self.previous if self.previous is not None else self.model.zero_pose()
        if self.pelvis_offset is None:
            pelvis = self.model.posed_joints(self.shape, base)[0]
            V, N = self._posed(base)
            self.pelvis_offset = pelvis - V[self._visible(V, N, view)].mean(axis=0)
        pelvis = centroid + self.pelvis_offset
        yaw = root_yaw(self.model, base)
        c, s = np.cos(-yaw), np.sin(-yaw)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        feature = (ext - pelvis) @ Rz.T / self.height
        idx, _ = self.posedb.query(feature, self.candidates)
        out = []
        k_yaw = yaw_index(self.model)
        for i in idx:
            p = self.posedb.poses[i].astype(np.float64).copy()
            p[k_yaw] = base[k_yaw]
            p[:3] = 0.0
            p[:3] = pelvis - self.model.posed_joints(self.shape, p)[0]
            out.append((f"db:{int(i)}", p))
        return out

    def step(self, index: int, t: float, seg) -> TrackFrame:
        t0 = time.perf_counter()
        view = self.view(seg.points, seg.normals, seg.floor)
        hyps = []
        if self.previous is not None:
            hyps.append(("previous", self.previous.copy()))
        else:
            rest = self.model.zero_pose()
            hyps.append(("rest", rest))
        hyps += self._database_hypotheses(view, seg)
        best = None
        first = self.previous is None
        for name, pose in hyps:
            # the first frame has no previous pose: it gets a longer fit, coarse to fine
            n_it = self.iterations if name == "previous" else self.iterations + 1
            refined = self.refine(pose, view, n_it) if not first else self.initial_fit(pose, view)
            s = self.score(refined, view)
            if best is None or s < best[0]:
                best = (s, name, refined)
        score, name, pose = best
        self.previous = pose
        joints = transform(self.cam_from_model, self.model.posed_joints(self.shape, pose))
        return TrackFrame(index, t, pose, joints, score, name, time.perf_counter() - t0)


# --- whole sequences and files ---------------------------------------------------------------

TRACK_FORMAT = "scan_to_rig.track"
TRACK_VERSION = 1


def track_sequence(model: BodyModel, shape, sequence, posedb: PoseDB | None = None, pixel=None,
                   progress=None, far: float = 6.0) -> tuple[list[TrackFrame], "Tracker"]:
    """Track every frame of a `core.sequence.Sequence`. The person is chosen in the first frame
    (the image centre, or `pixel`) and followed by the centre of the previous frame's person.
    Frames where nobody can be found are skipped and listed in `tracker.skipped`.
    progress(fraction, message) may return True to stop: the frames done so far are returned."""
    from .depthio import normals_from_depth
    from .segment import segment_person

    cam = sequence.camera
    tracker = Tracker(model, np.asarray(shape, float), cam, posedb)
    frames: list[TrackFrame] = []
    t0 = time.perf_counter()
    n = len(sequence)
    for i in range(n):
        depth = sequence.frame(i)
        points, valid = cam.unproject(depth), depth > 0
        if not valid.any():
            continue                                  # a frame without readings: nothing to fit
        normals = normals_from_depth(points, valid)
        source = f"{sequence.path} (frame {i})"
        try:
            seg = segment_person(points, valid, cam, pixel=pixel, far=far, source=source, normals=normals)
        except InputError as first_error:
            # The followed pixel can land beside the person (or on a piece the segmentation split
            # off): look for the person again as in a first frame; a frame without one is skipped,
            # the tracker keeps its last pose and says so, rather than losing the whole run.
            try:
                seg = segment_person(points, valid, cam, pixel=None, far=far, source=source, normals=normals)
            except InputError:
                tracker.skipped.append({"index": i, "reason": str(first_error)})
                continue
        frames.append(tracker.step(i, float(sequence.timestamps[i]), seg))
        pixel = (int(np.median(seg.pixels[:, 0])), int(np.median(seg.pixels[:, 1])))
        fps = len(frames) / (time.perf_counter() - t0)
        if progress is not None and progress((i + 1) / n, f"frame {i + 1}/{n}, {fps:.1f} frames/s"):
            break
    return frames, tracker


def track_document(model: BodyModel, frames: list[TrackFrame], tracker: Tracker, fps: float, inputs: dict) -> dict:
    return {
        "format": TRACK_FORMAT, "format_version": TRACK_VERSION, "fps": fps,
        "bone_names": list(model.bone_names), "dof_layout": model.summary()["dof_layout"],
        "camera_from_model": np.asarray(tracker.cam_from_model).tolist(),
        "inputs": inputs,
        "skipped_frames": tracker.skipped,
        "frames": [{"index": f.index, "time": round(f.time, 6), "pose": [float(x) for x in f.pose],
                    "joints": {n: [round(float(c), 5) for c in f.joints[b]] for b, n in enumerate(model.bone_names)},
                    "fit_score_m": round(f.score, 6), "hypothesis": f.hypothesis,
                    "seconds": round(f.seconds, 4)} for f in frames],
    }


def write_track(out_dir, model: BodyModel, shape, frames: list[TrackFrame], tracker: Tracker, fps: float,
                inputs: dict):
    """out_dir/track.json and out_dir/track.bvh (the motion on the person's skeleton), atomically."""
    import json
    from pathlib import Path

    from .bvh import write_motion
    from .fileio import write_text_atomic
    from .retarget import pose_to_bvh_motion

    out_dir = Path(out_dir)
    poses = np.array([f.pose for f in frames])
    bvh = write_motion(out_dir / "track.bvh", pose_to_bvh_motion(model, shape, poses, fps))
    js = write_text_atomic(out_dir / "track.json", json.dumps(track_document(model, frames, tracker, fps, inputs)))
    return js, bvh
