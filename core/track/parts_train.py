"""Training the body-part forest (`core.track.parts`) on the project's own synthetic renders:
`make_training_set` renders labelled frames with `core.synth` and samples person pixels and
their features, `train_forest` grows the trees (scikit-learn, the `train` extra) and converts them
to the forest file's arrays, and `train_parts_command` is `python -m core train-parts`.

The data (all seeded by `TrainConfig.seed`): bodies drawn from the model's shape space (Gaussian
in each component with the component's standard deviation times `shape_scale`, clipped at 2.5
of them); poses from the project's own motions (`core.body.motions`) and the training CMU clips
only (`TRAINING_CLIPS`, retargeted by `core.body.retarget`; never the held-out clips of
bench/heldout/joints.py), each also mirrored left/right; per frame a random body, pose, heading
over the whole circle, camera 1.8-4.0 m away, 0.4-2.0 m high, aimed near the body's centre and
pitched at most 25 deg, a floor and sometimes a wall, and one of the sensor models `SENSORS`.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .parts import BACKGROUND, N_PARTS, PART_NAMES, Forest, features, label_image, model_triangle_parts, \
    person_depth

TRAINING_CLIPS = ("131_01", "75_17", "74_06")      # bench/heldout/joints.py TRAINING
SENSORS = ("kinect1", "kinect2")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@dataclass(frozen=True)
class TrainConfig:
    """Training settings: `frames` rendered frames of `width` x `height` (Kinect v1 intrinsics
    scaled), `pixels` person pixels sampled per frame, `n_features` candidate offset pairs of at
    most `max_offset` m (half of them unary: v = 0), `trees` trees of at most `depth` levels,
    `max_features` candidates tried per split, leaves of at least `min_leaf` samples (`balanced`:
    every part weighted by the inverse of its pixel count, as if all parts were as common;
    `pixel_balance`: a frame's pixels drawn with weight (their part's count)^-pixel_balance, see
    `sample_pixels`), `bodies`
    distinct bodies, poses at `fps` from the motions, `seed` for everything."""

    frames: int = 4000
    pixels: int = 250
    n_features: int = 400
    max_offset: float = 0.5
    trees: int = 3
    depth: int = 20
    max_features: int = 40
    min_leaf: int = 5
    balanced: bool = True
    pixel_balance: float = 1.0
    bodies: int = 60
    fps: float = 10.0
    shape_scale: float = 1.2
    width: int = 320
    height: int = 240
    seed: int = 0
    clips: tuple[str, ...] = TRAINING_CLIPS


TINY = dict(frames=6, pixels=150, n_features=40, trees=2, depth=8, max_features=10, bodies=2, fps=2.0,
            clips=())


def pose_pool(model, fps: float, cmu_dir=None, clips=TRAINING_CLIPS) -> tuple[np.ndarray, list[str]]:
    """Poses (N, 3 + D) from the project's motions and the CMU clips found in cmu_dir (missing
    ones are skipped and named in the returned sources), each with its mirror image."""
    from ..body import motions
    from ..synth.sequence import _retarget_bvh

    held = {"23_15", "09_01", "131_03", "115_06"}
    if held & set(clips):
        raise InputError(None, f"held-out clips {sorted(held & set(clips))} must never be trained on")
    parts, sources = [], []
    for name in ("walk", "run", "sit_stand", "jumping_jacks", "front_kick", "pick_up", "reach_cross",
                 "project_motion"):
        parts.append(getattr(motions, name)(model, fps=fps))
        sources.append(f"motions.{name}")
    for name in ("seated", "crouched"):
        parts.append(np.atleast_2d(getattr(motions, name)(model)))
        sources.append(f"motions.{name}")
    if cmu_dir is not None:
        for clip in clips:
            path = Path(cmu_dir) / f"{clip}.bvh"
            if path.is_file():
                poses, _info = _retarget_bvh(path, model, None, fps, None)
                parts.append(poses)
                sources.append(f"cmu.{clip}")
    poses = np.concatenate(parts)
    return np.concatenate([poses, motions.mirror_poses(model, poses)]), sources


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 camera_from_model of a camera at `centre` (3,) looking at `target` (3,), model frame
    Z up, image x to the right (OpenCV camera frame); the view must not be vertical."""
    f = target - centre
    f = f / np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.stack([r, d, f])
    T[:3, 3] = -T[:3, :3] @ centre
    return T


def render_frame(model, rest: np.ndarray, pose: np.ndarray, camera, rng: np.random.Generator, tri_parts,
                 sensor: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """One randomized labelled frame: (noisy depth (H, W) m, person mask (H, W) bool, part labels
    (H, W) int16, -1 off the person, scene info: heading, camera, sensor and `camera_from_pose`
    (4, 4), the transform from the pose's model frame to the camera's). See the module docstring
    for the scene."""
    from ..io.camera import transform
    from ..synth.noise import add_kinect_noise
    from ..synth.pair import scene_meshes
    from ..synth.raster import face_normals, incidence_angles, render_depth

    posed = model.pose_mesh(rest, pose).vertices
    yaw = rng.uniform(-math.pi, math.pi)
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    mid = posed.mean(axis=0)
    v = (posed - [mid[0], mid[1], 0.0]) @ Rz.T
    floor_z = float(v[:, 2].min())
    v[:, 2] -= floor_z
    distance = rng.uniform(1.8, 4.0)
    height = rng.uniform(0.4, 2.0)
    target = v.mean(axis=0) + [rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-0.3, 0.3)]
    centre = np.array([0.0, -distance, height])
    pitch = math.degrees(math.atan2(target[2] - height, distance))
    if abs(pitch) > 25:                       # keep the camera within +-25 deg of level
        target[2] = height + math.tan(math.radians(math.copysign(25, pitch))) * distance
    T = look_at(centre, target)
    wall = float(distance + rng.uniform(1.0, 3.0)) if rng.random() < 0.5 else None
    extra = scene_meshes(0.0, distance, wall)
    verts, tris, off = [transform(T, v)], [np.asarray(model.triangles, dtype=np.int64)], model.n_vertices
    for _, ev, et in extra:
        verts.append(transform(T, ev))
        tris.append(np.asarray(et, dtype=np.int64) + off)
        off += len(ev)
    scene, tris = np.concatenate(verts), np.concatenate(tris)
    depth, face = render_depth(scene, tris, camera)
    theta = incidence_angles(face, face_normals(scene, tris), camera)
    noisy = add_kinect_noise(depth, theta, camera, sensor, rng)
    labels = label_image(face, tri_parts)
    mask = (labels >= 0) & (noisy > 0)
    labels = np.where(mask, labels, -1).astype(np.int16)
    M = np.eye(4)                            # the pose's model frame -> the placed frame
    M[:3, :3] = Rz
    M[:3, 3] = -Rz @ [mid[0], mid[1], 0.0] - [0.0, 0.0, floor_z]
    info = {"yaw_deg": math.degrees(yaw), "distance_m": distance, "height_m": height, "sensor": sensor,
            "wall": wall is not None, "camera_from_pose": T @ M}
    return noisy, mask, labels, info


def offset_pool(n: int, max_offset: float, rng: np.random.Generator) -> np.ndarray:
    """Candidate offset pairs (n, 4) m: directions uniform, lengths max_offset * U^1.5 (more short
    offsets than long ones), v = 0 for the first half (unary features: depth relative to x)."""
    out = np.zeros((n, 4))
    for k in (0, 2):
        r = max_offset * rng.random(n) ** 1.5
        a = rng.uniform(0, 2 * math.pi, n)
        out[:, k], out[:, k + 1] = r * np.cos(a), r * np.sin(a)
    out[: n // 2, 2:] = 0.0
    return out.astype(np.float32)


def _frame_key(config: TrainConfig, cmu_dir) -> str:
    """Name of the cache folder of the rendered frames: a hash of every setting they depend on."""
    import hashlib

    keys = ("seed", "bodies", "fps", "shape_scale", "width", "height", "clips")
    doc = {k: getattr(config, k) for k in keys}
    doc.update(cmu=cmu_dir is not None, version=2)
    return hashlib.sha1(json.dumps(doc, sort_keys=True, default=list).encode()).hexdigest()[:12]


def rendered_frames(model, config: TrainConfig, cmu_dir=None, cache=None, progress=None):
    """Yield (frame index, noisy depth (H, W) float32 m, labels (H, W) int16, -1 off the person)
    of the training frames. Frame i draws everything from its own generator ([seed, 21, i]), so a
    frame is the same whatever the frame count; with `cache` (a folder) each frame is kept there
    as a compressed .npz and read back on the next run of the same settings."""
    from ..io.camera import Camera
    from ..io.files import atomic_path

    camera = Camera.preset("kinect1", config.width, config.height)
    folder = Path(cache) / _frame_key(config, cmu_dir) if cache is not None else None
    state = {}

    def setup():                                 # the model's bodies and poses, only when a frame is rendered
        if not state:
            sd = np.sqrt(model.variances) * config.shape_scale
            shapes = np.clip(np.random.default_rng([config.seed, 22]).standard_normal((config.bodies, len(sd))),
                             -2.5, 2.5) * sd
            state["rests"] = [model.rest_vertices(s) for s in shapes]
            state["poses"], state["sources"] = pose_pool(model, config.fps, cmu_dir, config.clips)
            state["tri_parts"] = model_triangle_parts(model)
        return state

    for i in range(config.frames):
        path = folder / f"frame{i:05d}.npz" if folder is not None else None
        if path is not None and path.is_file():
            with np.load(path, allow_pickle=False) as z:
                depth, labels = z["depth"], z["labels"].astype(np.int16)
        else:
            st = setup()
            rng = np.random.default_rng([config.seed, 21, i])
            sensor = SENSORS[i % len(SENSORS)]
            rest = st["rests"][rng.integers(len(st["rests"]))]
            pose = st["poses"][rng.integers(len(st["poses"]))]
            depth, _mask, labels, _info = render_frame(model, rest, pose, camera, rng, st["tri_parts"], sensor)
            depth = depth.astype(np.float32)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                with atomic_path(path, suffix=".npz") as tmp:
                    with open(tmp, "wb") as f:
                        np.savez_compressed(f, depth=depth, labels=labels.astype(np.int8))
        if progress is not None:
            progress((i + 1) / config.frames, f"frame {i + 1}/{config.frames}")
        yield i, depth, labels


def sample_pixels(labels: np.ndarray, n: int, balance: float, rng: np.random.Generator):
    """Rows, cols of up to n person pixels (labels >= 0) drawn without replacement, each with
    weight (its part's pixel count in the frame)^-balance: 0 is uniform (Shotton et al.), 1 gives
    every visible part the same share, so small parts (hands) are seen in more poses."""
    rows, cols = np.nonzero(labels >= 0)
    if len(rows) <= n:
        return rows, cols
    lab = labels[rows, cols]
    w = np.bincount(lab, minlength=N_PARTS)[lab].astype(np.float64) ** -balance
    pick = rng.choice(len(rows), size=n, replace=False, p=w / w.sum())
    return rows[pick], cols[pick]


def make_training_set(model, config: TrainConfig, cmu_dir=None, progress=None, cache=None):
    """(X (N, K) float32 features, y (N,) int16 parts, offset pool (K, 4), info) from
    `config.frames` rendered frames (`rendered_frames`; `cache` a folder to keep them in)."""
    from ..io.camera import Camera

    camera = Camera.preset("kinect1", config.width, config.height)
    pool = offset_pool(config.n_features, config.max_offset, np.random.default_rng([config.seed, 23]))
    X = np.empty((config.frames * config.pixels, len(pool)), dtype=np.float32)
    y = np.empty(config.frames * config.pixels, dtype=np.int16)
    n, n_person = 0, []
    t0 = time.perf_counter()
    for i, depth, labels in rendered_frames(model, config, cmu_dir, cache, progress):
        mask = labels >= 0
        n_person.append(int(mask.sum()))
        rows, cols = sample_pixels(labels, config.pixels, config.pixel_balance,
                                   np.random.default_rng([config.seed, 24, i]))
        if len(rows) == 0:
            continue
        X[n:n + len(rows)] = features(person_depth(depth, mask), rows, cols, pool, camera.fx, camera.fy)
        y[n:n + len(rows)] = labels[rows, cols]
        n += len(rows)
    poses, sources = pose_pool(model, config.fps, cmu_dir, config.clips)
    info = {"poses": len(poses), "pose_sources": sources, "frames": config.frames,
            "person_pixels_median": int(np.median(n_person)) if n_person else 0,
            "render_seconds": round(time.perf_counter() - t0, 1)}
    return X[:n], y[:n], pool, info


def _sklearn():
    try:
        from sklearn.ensemble import RandomForestClassifier
    except ImportError as e:
        raise InputError(None, "training the part forest needs scikit-learn: pip install 'scan-to-rig[train]' "
                               f"(scikit-learn==1.9.1) ({e})") from e
    return RandomForestClassifier


def train_forest(X: np.ndarray, y: np.ndarray, pool: np.ndarray, config: TrainConfig,
                 provenance: dict | None = None) -> Forest:
    """Grow `config.trees` trees (scikit-learn's RandomForestClassifier: bootstrap samples, best
    split among `max_features` random candidates of the pool) and convert them to a Forest
    whose feature offsets are the pool's and whose leaves hold part distributions."""
    RandomForestClassifier = _sklearn()
    rf = RandomForestClassifier(n_estimators=config.trees, max_depth=config.depth - 1,
                                max_features=min(config.max_features, X.shape[1]),
                                min_samples_leaf=config.min_leaf, bootstrap=True, n_jobs=1,
                                class_weight="balanced" if config.balanced else None,
                                random_state=config.seed)
    rf.fit(X, y)
    classes = rf.classes_.astype(np.int64)
    offs, thr, left, right, leaf, dist, roots = [], [], [], [], [], [], []
    base, lbase = 0, 0
    for est in rf.estimators_:
        t = est.tree_
        n = t.node_count
        is_leaf = t.children_left < 0
        roots.append(base)
        f = np.where(is_leaf, 0, t.feature)
        offs.append(np.where(is_leaf[:, None], 0.0, pool[f]))
        thr.append(np.where(is_leaf, 0.0, t.threshold))
        left.append(np.where(is_leaf, -1, t.children_left + base))
        right.append(np.where(is_leaf, -1, t.children_right + base))
        lidx = np.full(n, -1)
        lidx[is_leaf] = lbase + np.arange(int(is_leaf.sum()))
        leaf.append(lidx)
        v = t.value[is_leaf, 0, :]
        d = np.zeros((len(v), N_PARTS))
        d[:, classes] = v / v.sum(axis=1, keepdims=True)
        dist.append(d)
        base += n
        lbase += int(is_leaf.sum())
    return Forest(part_names=PART_NAMES, background=BACKGROUND, roots=np.array(roots, dtype=np.int32),
                  offsets=np.concatenate(offs).astype(np.float32), thresholds=np.concatenate(thr).astype(np.float32),
                  left=np.concatenate(left).astype(np.int32), right=np.concatenate(right).astype(np.int32),
                  leaf=np.concatenate(leaf).astype(np.int32), distributions=np.concatenate(dist).astype(np.float32),
                  provenance=provenance or {})


def train_parts_command(out, config: TrainConfig | None = None, model=None, cmu_dir=None, progress=None,
                        cache=None) -> dict:
    """`python -m core train-parts`: render the training set, grow the forest, write it to `out`
    (atomically). Returns a JSON-able summary."""
    from ..body.model import load_model
    from .parts import save_forest

    config = config or TrainConfig()
    if config.frames < 1 or config.trees < 1 or config.depth < 2 or config.pixels < 1:
        raise InputError(None, f"frames, trees, pixels must be >= 1 and depth >= 2, got {config}")
    model = model or load_model()
    t0 = time.perf_counter()
    X, y, pool, info = make_training_set(model, config, cmu_dir, progress, cache)
    t1 = time.perf_counter()
    _log(f"train-parts: {len(y)} pixels from {config.frames} frames in {t1 - t0:.1f} s; growing {config.trees} trees")
    provenance = {"source": "core.track.parts_train", "config": {k: (list(v) if isinstance(v, tuple) else v)
                                                                 for k, v in asdict(config).items()},
                  "data": info, "samples": int(len(y)),
                  "part_counts": np.bincount(y, minlength=N_PARTS).tolist()}
    forest = train_forest(X, y, pool, config, provenance)
    t2 = time.perf_counter()
    provenance.update({"seconds": {"data": round(t1 - t0, 1), "fit": round(t2 - t1, 1)}})
    path = save_forest(forest, out)
    summary = {"out": str(path), "bytes": path.stat().st_size, "trees": forest.n_trees, "nodes": len(forest.left),
               "leaves": len(forest.distributions), "depth": forest.depth(), "samples": int(len(y)),
               "seconds": {"data": round(t1 - t0, 1), "fit": round(t2 - t1, 1)}}
    _log(f"train-parts: wrote {path} ({summary['bytes'] / 1e6:.2f} MB, {summary['nodes']} nodes) in "
         f"{t2 - t0:.0f} s")
    return json.loads(json.dumps(summary))
