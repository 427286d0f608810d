"""Pose database for the tracker's look-up (after Baak et al., ICCV 2011).

Each entry holds a pose (root translation and heading removed) and a feature that can also be
computed from a depth frame: the positions of the five end effectors (top of the head, both
hands, both feet) relative to the pelvis, in a frame that turns with the body's heading, divided
by the body's height. From depth, the same five points come from geodesic extrema of the
person's point cloud (`core.track.features`), unlabelled, so the look-up compares under the best
assignment of extrema to end effectors.

File: `.npz` without pickle: format_name, format_version, poses (N, 3 + D) float32, features
(N, 5, 3) float32, dof_layout (D + 3,) str (to check it fits the model), provenance (JSON str).
"""
from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import NUMPY_FILE_ERRORS, atomic_path, file_kind
from ..body.model import BodyModel
from ..body.poses import root_yaw

FORMAT_NAME = "scan_to_rig.posedb"
FORMAT_VERSION = 1
DEFAULT_POSEDB = Path(__file__).resolve().parents[1] / "data" / "posedb_default.npz"
END_EFFECTORS = ("Head", "LeftHandFinger1", "RightHandFinger1", "LeftToeBase", "RightToeBase")
PERMUTATIONS = np.array(list(itertools.permutations(range(5))))       # (120, 5)


def canonical(model: BodyModel, pose: np.ndarray) -> np.ndarray:
    """The pose with zero root translation and heading (the yaw DOF), for the database."""
    from ..body.poses import yaw_index

    p = np.asarray(pose, float).copy()
    p[:3] = 0.0
    p[yaw_index(model)] = 0.0
    return p


def end_effectors(model: BodyModel, shape, pose) -> np.ndarray:
    """World positions (5, 3) of the end effectors: the tails of Head, the index fingers, the toes."""
    kin = model.kinematics(shape, pose)
    _, tails = model.joints(shape)
    idx = [model.bone_index(n) for n in END_EFFECTORS]
    return np.einsum("bij,bj->bi", kin.R[idx], tails[idx]) + kin.t[idx]


def pose_feature(model: BodyModel, shape, pose, height: float | None = None) -> np.ndarray:
    """The feature (5, 3) of a pose: end effectors minus the pelvis, heading removed, / height."""
    height = model.height(shape) if height is None else height
    heads = model.posed_joints(shape, pose)
    pelvis = heads[model.bone_index("Hips")]
    yaw = root_yaw(model, pose)
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return (end_effectors(model, shape, pose) - pelvis) @ Rz.T / height


@dataclass
class PoseDB:
    """poses (N, 3 + D) canonical; features (N, 5, 3); provenance dict."""

    poses: np.ndarray
    features: np.ndarray
    provenance: dict

    def __len__(self) -> int:
        return len(self.poses)

    def query(self, feature: np.ndarray, k: int = 3, shortlist: int = 64,
              compiled: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Indices (k,) and distances (k,) of the entries nearest to an unlabelled feature (5, 3)
        (sum of point distances under the best of the 120 assignments).

        Exact, but fast: the sum over effectors of each effector's nearest extremum (and the
        same the other way round) is a lower bound of every assignment's cost, so the 120
        assignments are tried only on the entries whose bound beats the k-th best exact cost
        found on a shortlist of the `shortlist` lowest bounds. compiled: the bounds from
        `core.track.kernels_numba.posedb_bounds` when numba is there (the same entries and
        distances: the bounds only choose which entries get the exact cost)."""
        q = np.asarray(feature, float)
        if compiled:
            from . import kernels_numba

            if kernels_numba.AVAILABLE:
                if getattr(self, "_f64", None) is None or len(self._f64) != len(self.features):
                    self._f64 = np.ascontiguousarray(self.features, dtype=np.float64)
                return self._top(q, kernels_numba.posedb_bounds(self._f64, np.ascontiguousarray(q)), k, shortlist)
        # distances between every entry's effector i and every extremum j, (N, 5, 5)
        F = self.features.reshape(-1, 3)
        if getattr(self, "_sq", None) is None or len(self._sq) != len(F):
            self._sq = (F * F).sum(axis=1)
        D2 = self._sq[:, None] + (q * q).sum(axis=1)[None] - 2.0 * (F @ q.T)
        D = np.sqrt(np.maximum(D2, 0.0)).reshape(len(self.features), 5, 5)
        # minima over the short axes by pairwise np.minimum of slices and sums by a product:
        # cheaper than numpy's reductions over a length-5 axis of a (N, 5, 5) array
        by_effector, by_extremum = D[:, :, 0], D[:, 0, :]
        for j in range(1, 5):
            by_effector = np.minimum(by_effector, D[:, :, j])
            by_extremum = np.minimum(by_extremum, D[:, j, :])
        ones = np.ones(5)
        return self._top(q, np.maximum(by_effector @ ones, by_extremum @ ones), k, shortlist)

    def _top(self, q: np.ndarray, bound: np.ndarray, k: int, shortlist: int) -> tuple[np.ndarray, np.ndarray]:
        """`query`'s result from the entries' lower bounds (N,): the exact costs of the entries
        that can still be among the k nearest."""
        k = min(k, len(bound))

        # the expanded squares above lose digits near zero: the bound is loosened by that much
        # and the shortlisted entries' distances are computed directly
        bound -= 1e-3

        def exact(idx):
            # cost of each assignment i -> PERMUTATIONS[p, i], summed over the five effectors
            Dx = np.linalg.norm(self.features[idx][:, :, None, :] - q[None, None], axis=3)
            return Dx[:, np.arange(5), PERMUTATIONS].sum(axis=2).min(axis=1)

        m = min(len(bound), max(shortlist, k))
        first = np.argpartition(bound, m - 1)[:m]
        cost = exact(first)
        kth = np.partition(cost, k - 1)[k - 1]
        rest = np.setdiff1d(np.flatnonzero(bound < kth), first, assume_unique=False)
        idx = np.concatenate([first, rest])
        cost = np.concatenate([cost, exact(rest)]) if len(rest) else cost
        top = np.argpartition(cost, k - 1)[:k]
        top = top[np.argsort(cost[top])]
        return idx[top], cost[top]


def build_posedb(model: BodyModel, poses: np.ndarray, provenance: dict, min_distance: float = 0.02) -> PoseDB:
    """A database of canonical poses (near-duplicates closer than `min_distance` in feature space,
    in units of body height, are dropped) with the features of the mean body."""
    canon = np.array([canonical(model, p) for p in poses])
    feats = np.array([pose_feature(model, None, p) for p in canon])
    keep = []
    flat = feats.reshape(len(feats), -1)
    for i in range(len(feats)):      # greedy thinning; databases are thousands of entries
        if not keep or np.min(np.linalg.norm(flat[keep] - flat[i], axis=1)) >= min_distance:
            keep.append(i)
    return PoseDB(poses=canon[keep].astype(np.float32), features=feats[keep].astype(np.float32),
                  provenance={**provenance, "entries": len(keep), "candidates": len(poses)})


# motions in the default database: (name in core.body.motions.MOTIONS, keyword variations); each is
# sampled at every rate of DEFAULT_MOTION_FPS (different rates catch different instants of a
# cycle: phases) and mirrored left/right
DEFAULT_MOTION_VARIANTS = (
    ("wave-march-squat", {}),
    ("walk", {"stride": 0.6}), ("walk", {"stride": 1.0}), ("walk", {"stride": 1.3}),
    ("run", {"stride": 0.8}), ("run", {"stride": 1.0}), ("run", {"stride": 1.2}),
    ("sit-stand", {"depth": 0.9}), ("sit-stand", {"depth": 1.1}),
    ("jumping-jacks", {}),
    ("front-kick", {"height": 0.8}), ("front-kick", {"height": 1.0}),
    ("pick-up", {"depth": 0.8}), ("pick-up", {"depth": 1.1}),
    ("reach-cross", {}),
)
DEFAULT_MOTION_FPS = (15.0, 11.0)
MOTION_SHARE = 0.6        # `build-posedb --motion-share`'s suggested share of motion frames (not the default)
MOTION_JITTER = 0.3       # the motion frames' random variations: this times the named poses' sigma


def _variation_sigma(model: BodyModel) -> np.ndarray:
    """Per-DOF standard deviation (D,) radians of the random variations: 0.35 for the limbs, 0.2
    at hands, feet, toes and clavicles, 0.12 along the spine and neck, none at the root."""
    sigma = np.full(len(model.dofs.bone), 0.35)
    for k, b in enumerate(model.dofs.bone):
        name = model.bone_names[b]
        if name in ("Hips",):
            sigma[k] = 0.0
        elif name in ("LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head"):
            sigma[k] = 0.12
        elif name.endswith(("Hand", "Foot", "ToeBase", "Shoulder")):
            sigma[k] = 0.2
    return sigma


def default_motion_poses(model: BodyModel) -> np.ndarray:
    """Every frame (P, 3 + D) of the DEFAULT_MOTION_VARIANTS at every DEFAULT_MOTION_FPS rate,
    followed by their left/right mirror images: all within the joint limits."""
    from ..body.motions import MOTIONS, mirror_poses

    frames = np.concatenate([MOTIONS[name](model, fps, **kw)
                             for name, kw in DEFAULT_MOTION_VARIANTS for fps in DEFAULT_MOTION_FPS])
    return np.concatenate([frames, mirror_poses(model, frames)])


def default_provenance(samples: int, seed: int, motion_share: float = 0.0) -> dict:
    """What `build-posedb` without --bvh records about `default_poses(model, samples, seed,
    motion_share)`."""
    from ..body.poses import POSE_NAMES

    if not motion_share:
        return {"source": "project", "samples": int(samples), "seed": int(seed)}
    return {"source": "project", "samples": int(samples), "seed": int(seed),
            "motions": sorted({name for name, _ in DEFAULT_MOTION_VARIANTS}),
            "motion_variants": [[name, kw] for name, kw in DEFAULT_MOTION_VARIANTS],
            "motion_fps": list(DEFAULT_MOTION_FPS), "mirrored": True, "motion_share": float(motion_share),
            "named_poses": list(POSE_NAMES)}


def default_poses(model: BodyModel, n: int = 3000, seed: int = 0, motion_share: float = 0.0) -> np.ndarray:
    """n poses (n, 3 + D) the project makes itself, within the joint limits, deterministic for a
    seed. With motion_share 0 (the shipped database: n=3000, seed 0) all are random variations of
    the named poses. Otherwise about motion_share of them are frames of the project's own motions
    (`core.body.motions`: walking, running, sitting down and standing up, jumping jacks, a front kick,
    picking something up, reaching and crossing the arms, waving/marching/squatting;
    `default_motion_poses`): every
    frame once as it is (drawn evenly if there are more frames than slots), the further slots
    frames again with small random variations (MOTION_JITTER of the sigma below). The rest are
    the named poses (rest, scan, relaxed, walk) with random limb and trunk variations (per-DOF
    sigma `_variation_sigma`, times U(0.3, 1.5) per pose)."""
    from ..body.poses import POSE_NAMES, clip_to_limits, named_pose

    n = int(n)
    if n < 0:
        raise ValueError(f"need n >= 0 poses, got {n}")
    if not 0.0 <= motion_share <= 1.0:
        raise ValueError(f"motion_share must be within 0..1, got {motion_share}")
    rng = np.random.default_rng(seed)
    sigma = _variation_sigma(model)
    n_motion = int(round(motion_share * n))
    out = []
    if n_motion:
        pool = default_motion_poses(model)
        if n_motion <= len(pool):
            # evenly over the pool: every motion and its mirror image get their share
            out.extend(pool[np.linspace(0, len(pool) - 1, n_motion).round().astype(int)])
        else:
            out.extend(pool)
            for i in range(n_motion - len(pool)):
                p = pool[rng.integers(len(pool))].copy()
                p[3:] += rng.normal(size=len(sigma)) * sigma * MOTION_JITTER * rng.uniform(0.3, 1.5)
                out.append(clip_to_limits(model, p))
    bases = [named_pose(model, name) for name in POSE_NAMES]
    for i in range(n - n_motion):
        p = bases[i % len(bases)].copy()
        p[3:] += rng.normal(size=len(sigma)) * sigma * rng.uniform(0.3, 1.5)
        out.append(clip_to_limits(model, p))
    return np.array(out).reshape(n, model.dofs.size)


def save_posedb(db: PoseDB, model: BodyModel, path) -> Path:
    layout = np.array(model.summary()["dof_layout"])
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, format_name=np.array(FORMAT_NAME), format_version=np.array(FORMAT_VERSION),
                                poses=db.poses, features=db.features, dof_layout=layout,
                                provenance=np.array(json.dumps(db.provenance)))
    return Path(path)


def load_posedb(path=None, model: BodyModel | None = None) -> PoseDB:
    """Read and check a pose database (default: the shipped one). Never unpickles."""
    path = Path(path) if path is not None else DEFAULT_POSEDB
    if not path.is_file():
        raise InputError(path, "pose database not found")
    with open(path, "rb") as f:
        if not f.read(4).startswith(b"PK"):
            raise InputError(path, f"not a pose database: not an .npz (it is {file_kind(path)})")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format_name" not in z.files or str(z["format_name"]) != FORMAT_NAME:
                raise InputError(path, f"not a {FORMAT_NAME} file")
            version = z["format_version"] if "format_version" in z.files else np.array("missing")
            if version.shape != () or version.dtype.kind not in "iu":
                raise InputError(path, f"'format_version' must be one integer, got {version.dtype} {version.shape}")
            if int(version) != FORMAT_VERSION:
                raise InputError(path, f"format version {int(version)}, this program reads {FORMAT_VERSION}")
            poses, feats, layout = z["poses"], z["features"], z["dof_layout"]
            prov = json.loads(str(z["provenance"]))
    except InputError:
        raise
    except NUMPY_FILE_ERRORS as e:
        raise InputError(path, f"cannot read the pose database ({type(e).__name__}: {e})") from e
    if (poses.dtype.kind != "f" or feats.dtype.kind != "f" or layout.dtype.kind != "U" or layout.ndim != 1
            or poses.ndim != 2 or feats.shape != (len(poses), 5, 3) or not len(poses)):
        raise InputError(path, f"inconsistent arrays: poses {poses.dtype} {poses.shape}, features "
                               f"{feats.dtype} {feats.shape}, dof_layout {layout.dtype} {layout.shape}")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(feats))):
        raise InputError(path, "poses or features hold NaN or infinite values")
    if not isinstance(prov, dict):
        raise InputError(path, "'provenance' is not a JSON object")
    if model is not None and list(layout) != model.summary()["dof_layout"]:
        raise InputError(path, "its pose layout does not match the body model's")
    return PoseDB(poses=poses.astype(np.float64), features=feats.astype(np.float64), provenance=prov)
