"""Synthetic depth sequences with ground truth: a body moving through poses rendered frame by
frame (`render_sequence`), motion resampling and placement, and the `synth-sequence` command (a
BVH motion on a known body). Reading sequences is `core.io.sequence`."""
from __future__ import annotations

import json
import math
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..io.camera import Camera, camera_from_model, transform
from ..io.sequence import DEFAULT_FPS, MAX_FPS, MIN_FPS, TRUTH_FORMAT, TRUTH_VERSION
from ..errors import InputError
from ..io.files import write_text_atomic

DEFAULT_DISTANCE = 2.5               # m, camera in front of the first frame's root
DEFAULT_CAMERA_HEIGHT = 1.0          # m above the floor


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# rendering a synthetic sequence


def frame_name(i: int, n_frames: int) -> str:
    return f"frame_{i:0{max(5, len(str(max(n_frames - 1, 0))))}d}.png"


def render_sequence(model, rest_vertices: np.ndarray, poses: np.ndarray, camera: Camera, out_dir,
                    fps: float = DEFAULT_FPS, distance: float = DEFAULT_DISTANCE,
                    camera_height: float = DEFAULT_CAMERA_HEIGHT, noise: str = "kinect1", seed=0,
                    floor: bool = True, progress=None, provenance: dict | None = None,
                    wall: float | None = None) -> dict:
    """Render a true body (rest mesh (P, 3), model topology and frame) moving through `poses`
    (F, 3 + D) (model frame) into out_dir: frame_00000.png ... (16-bit, depth units of
    camera.depth_scale), intrinsics.json, timestamps.txt (i / fps) and truth.json.

    The camera is fixed, level, `camera_height` m above the floor and `distance` m in front of the
    model origin (`camera_from_model`), as in `synth.synthesize`; the floor is the plane through
    the lowest rest point. The motion keeps its own vertical root trajectory (jumps stay jumps):
    the whole sequence is shifted once, so that the first frame's lowest point is on the floor.
    `noise` is a `synth.NOISE_MODELS` name, drawn from one generator seeded by `seed`.

    truth.json (format scan_to_rig.sequence_truth, version 1) is written last and atomically;
    `progress(fraction, message)` is called after every frame and may return True to cancel, which
    raises KeyboardInterrupt and leaves no truth.json (nor timestamps.txt): a folder with a
    truth.json is complete. Old truth.json / timestamps.txt are removed first, and frame_*.png of an
    earlier, longer run beyond the new last frame at the end. Returns a JSON-able summary with
    timings (render_fps: frames per second of the whole per-frame loop).
    """
    from ..io.depth import write_depth_png
    from .pair import LABELS, check_distance, posed_heads, scene_meshes
    from .noise import NOISE_MODELS, noise_params, add_kinect_noise
    from .raster import face_normals, incidence_angles, render_depth

    rest = np.asarray(rest_vertices, dtype=np.float64)
    if rest.shape != (model.n_vertices, 3):
        raise InputError(None, f"true body has shape {rest.shape}, expected ({model.n_vertices}, 3)")
    poses = np.array(poses, dtype=np.float64)
    if poses.ndim == 1:
        poses = poses[None]
    if poses.ndim != 2 or poses.shape[1] != model.dofs.size or len(poses) == 0:
        raise InputError(None, f"poses have shape {poses.shape}, expected (frames, {model.dofs.size})")
    if not np.all(np.isfinite(poses)):
        raise InputError(None, "poses hold NaN or infinite values")
    fps = float(fps)
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise InputError(None, f"frame rate {fps} is outside {MIN_FPS:g} - {MAX_FPS:g} fps")
    distance = check_distance(distance)
    if not 0.2 <= float(camera_height) <= 3.0:
        raise InputError(None, f"camera height {camera_height} m is outside 0.2 - 3 m")
    noise_params(noise)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out_dir, f"cannot create the output folder: {e.strerror or e}") from e
    for stale in ("truth.json", "timestamps.txt"):
        (out_dir / stale).unlink(missing_ok=True)

    t_start = time.perf_counter()
    F = len(poses)
    floor_z = float(rest[:, 2].min())
    first = model.pose_mesh(rest, poses[0])
    lift = floor_z - float(first.vertices[:, 2].min())
    poses[:, 2] += lift
    T = camera_from_model(distance, floor_z + float(camera_height))
    extra = scene_meshes(floor_z, distance, wall) if floor else []
    n_body_tris = len(model.triangles)
    tris = [np.asarray(model.triangles, dtype=np.int64)]
    offset = model.n_vertices
    extra_cam = []
    for _, v, t in extra:
        tris.append(np.asarray(t, dtype=np.int64) + offset)
        extra_cam.append(transform(T, v))
        offset += len(v)
    tris = np.concatenate(tris)
    extra_cam = np.concatenate(extra_cam) if extra_cam else np.zeros((0, 3))
    rng = np.random.default_rng(seed)

    timing = dict(pose=0.0, render=0.0, noise=0.0, write=0.0)
    records, cut, missing = [], [], []
    names = [frame_name(i, F) for i in range(F)]
    if progress is not None and progress(0.0, f"rendering {F} frames"):
        raise KeyboardInterrupt("cancelled")
    t_loop = time.perf_counter()
    for i in range(F):
        t0 = time.perf_counter()
        posed = first if (i == 0 and abs(lift) == 0.0) else model.pose_mesh(rest, poses[i])
        scene = np.concatenate([transform(T, posed.vertices), extra_cam])
        joints = transform(T, posed_heads(model, posed))
        t1 = time.perf_counter()
        depth, face = render_depth(scene, tris, camera)
        theta = incidence_angles(face, face_normals(scene, tris), camera)
        t2 = time.perf_counter()
        noisy = add_kinect_noise(depth, theta, camera, noise, rng)
        t3 = time.perf_counter()
        write_depth_png(out_dir / names[i], noisy, camera.depth_scale)
        t4 = time.perf_counter()
        timing["pose"] += t1 - t0
        timing["render"] += t2 - t1
        timing["noise"] += t3 - t2
        timing["write"] += t4 - t3
        body = (face >= 0) & (face < n_body_tris)
        rows, cols = np.flatnonzero(body.any(1)), np.flatnonzero(body.any(0))
        if len(rows) == 0:
            missing.append(i)
        else:
            sides = [side for side, touch in (("top", rows[0] == 0), ("bottom", rows[-1] == camera.height - 1),
                                              ("left", cols[0] == 0), ("right", cols[-1] == camera.width - 1))
                     if touch]
            if sides:
                cut.append((i, sides))
        records.append({
            "file": names[i], "time": i / fps, "body_pixels": int(body.sum()),
            "pose": [float(x) for x in poses[i]],
            "joints": {n: [round(float(c), 6) for c in j] for n, j in zip(model.bone_names, joints)},
        })
        if progress is not None and progress((i + 1) / F, f"frame {i + 1}/{F}"):
            raise KeyboardInterrupt("cancelled")
    loop = time.perf_counter() - t_loop

    written = {"intrinsics": write_text_atomic(out_dir / "intrinsics.json", camera.to_json() + "\n")}
    written["timestamps"] = write_text_atomic(out_dir / "timestamps.txt",
                                              "".join(f"{i / fps:.9f}\n" for i in range(F)))
    keep = set(names)
    for p in out_dir.glob("frame_*.png"):
        if re.fullmatch(r"frame_\d{5,}\.png", p.name) and p.name not in keep:
            p.unlink()
    n_cam = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    p_cam = transform(T, np.array([[0.0, 0.0, floor_z]]))[0]
    truth = {
        "format": TRUTH_FORMAT, "version": TRUTH_VERSION,
        "units": "metres, radians, seconds; joints in the camera frame (OpenCV: x right, y down, z forward)",
        "fps": fps, "n_frames": F,
        "camera": json.loads(camera.to_json()),
        "camera_from_model": T.tolist(),
        "distance_m": distance, "camera_height_m": float(camera_height),
        "floor_z_model": floor_z,
        "floor_plane_camera": [*map(float, n_cam), float(-n_cam @ p_cam)],
        "vertical_shift_m": lift,
        "noise": {"model": noise, "parameters": NOISE_MODELS[noise], "seed": _jsonable(seed)},
        "scene": [name for name, _, _ in extra], "labels": LABELS,
        "body": provenance or {},
        "height_m": float(rest[:, 2].max() - floor_z),
        "bone_names": list(model.bone_names),
        "joints_note": "posed bone heads (the joint each bone turns about)",
        "dof_layout": ["translation_x", "translation_y", "translation_z"]
                      + [f"{model.bone_names[b]}.{'xyz'[a]}" for b, a in zip(model.dofs.bone, model.dofs.axis)],
        "frames": records,
    }
    written["truth"] = write_text_atomic(out_dir / "truth.json", json.dumps(truth, indent=1) + "\n")
    seconds = time.perf_counter() - t_start
    if missing:
        _log(f"warning: the body is outside the image in {len(missing)} of {F} frames (first: {missing[0]})")
    if cut:
        sides = sorted({side for _, ss in cut for side in ss})
        _log(f"warning: the body touches the {'/'.join(sides)} image border in {len(cut)} of {F} frames "
             f"(first: {cut[0][0]}); move the camera back (distance) or change its height")
    summary = {
        "out": str(out_dir), "frames": F, "fps": fps, "size": [camera.width, camera.height],
        "noise": noise, "distance_m": distance, "vertical_shift_m": round(lift, 4),
        "frames_body_missing": len(missing), "frames_body_at_border": len(cut),
        "borders_touched": sorted({side for _, ss in cut for side in ss}),
        "seconds": round(seconds, 3), "render_fps": round(F / loop, 2) if loop > 0 else None,
        "ms_per_frame": {k: round(1000 * v / F, 2) for k, v in timing.items()},
    }
    _log(f"sequence: {F} frames {camera.width}x{camera.height} rendered at {summary['render_fps']} fps "
         f"(pose {summary['ms_per_frame']['pose']} ms, render {summary['ms_per_frame']['render']} ms, "
         f"noise {summary['ms_per_frame']['noise']} ms, write {summary['ms_per_frame']['write']} ms per frame) "
         f"-> {out_dir}")
    return summary


def _jsonable(x):
    try:
        return json.loads(json.dumps(x))
    except TypeError:
        return repr(x)



# --------------------------------------------------------------------------------------------
# motion: resampling and placing


def resample_indices(n_src: int, src_fps: float, fps: float, max_frames: int | None = None):
    """For output frames at times j / fps covering the source (n_src frames at src_fps): the
    fractional source positions (F,) and their nearest source frames (F,) (ties round up)."""
    if n_src < 1:
        raise ValueError("no source frames")
    last = (n_src - 1) / src_fps
    n = int(math.floor(last * fps + 1e-6)) + 1
    if max_frames is not None:
        n = min(n, int(max_frames))
    pos = np.minimum(np.arange(n) * (src_fps / fps), n_src - 1)
    return pos, np.minimum(np.floor(pos + 0.5 + 1e-9).astype(np.int64), n_src - 1)


def resample_poses(poses: np.ndarray, src_fps: float, fps: float, max_frames: int | None = None) -> np.ndarray:
    """Poses (F', 3 + D) at `fps` from poses (F, 3 + D) at `src_fps`: the root translation is
    interpolated linearly, the angles are those of the nearest source frame (interpolating Euler
    angles component-wise is not a rotation interpolation, and at 120 -> 30 fps the nearest frame
    is exact)."""
    poses = np.asarray(poses, dtype=np.float64)
    pos, near = resample_indices(len(poses), src_fps, fps, max_frames)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, len(poses) - 1)
    w = (pos - lo)[:, None]
    out = poses[near].copy()
    out[:, :3] = (1 - w) * poses[lo, :3] + w * poses[hi, :3]
    return out


def place_motion(model, rest: np.ndarray, poses: np.ndarray, turn: float = 0.0) -> tuple[np.ndarray, float]:
    """The motion turned about the vertical through the first frame's root so that the first
    frame faces the camera (-Y) and then by `turn` degrees more (counter-clockwise seen from
    above: 90 faces the person's first frame towards +X, the image's right), and moved
    horizontally so that the first frame's root translation is zero in x and y (the root joint
    where the rest body's is, at the model origin in front of the camera). Returns (poses, the yaw
    removed in radians). Heights are untouched.

    The facing of a frame is the root's rotation applied to -Y, projected on the floor. The yaw is
    removed from the root's first (vertical) DOF, and that angle is unwrapped across frames so it
    stays continuous; a root with another DOF layout is turned frame by frame instead."""
    from ..body.poses import local_rotation, turn as turn_bone

    poses = np.array(poses, dtype=np.float64)
    root = int(np.flatnonzero(model.parents < 0)[0])
    root_name = model.bone_names[root]
    head = np.asarray(model.regressor[root] @ np.asarray(rest, dtype=np.float64)).ravel()
    f = local_rotation(model, poses[0], root_name) @ np.array([0.0, -1.0, 0.0])
    psi = math.atan2(f[0], -f[1]) if math.hypot(f[0], f[1]) > 1e-6 else 0.0
    angle = math.radians(float(turn)) - psi
    c, s = math.cos(angle), math.sin(angle)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    h = head + poses[:, :3]                          # root head positions (F, 3)
    h = (h - h[0]) @ Rz.T + h[0]
    poses[:, :3] = h - head
    poses[:, :2] -= poses[0, :2]
    ks = np.flatnonzero(model.dofs.bone == root)
    if len(ks) and np.allclose(model.dofs.axes[ks[0]], [0.0, 0.0, 1.0], atol=1e-9):
        col = 3 + ks[0]
        poses[:, col] = np.unwrap(poses[:, col] + angle)
    elif abs(angle) > 0:
        for i in range(len(poses)):
            turn_bone(model, poses[i], root_name, np.array([0.0, 0.0, 1.0]), math.degrees(angle))
    return poses, psi


def _retarget_bvh(bvh, model, shape, fps: float, max_frames: int | None):
    """(poses (F, 3 + D) at fps, info) from a BVH file via core.body.retarget, retargeting only the
    frames the resampling picks; the root translation is interpolated from the BVH root positions."""
    try:
        from ..io.bvh import read_bvh
        from ..body.retarget import retarget
    except ImportError as e:
        raise InputError(bvh, f"BVH motion needs core.body.retarget / core.io.bvh, not available in this build "
                              f"({e}); pass poses instead") from e
    motion = read_bvh(bvh)
    if motion.n_frames == 0:
        raise InputError(bvh, "the BVH file has no motion frames")
    # Does the file start with the MotionBuilder conversion's added T-pose? Ask retarget itself,
    # on the first two frames only (closed form, no refinement).
    first = 0
    if motion.n_frames > 1:
        probe = retarget(replace(motion, motion=motion.motion[:2]), model, shape, iterations=0)
        first = 1 if probe.skipped_tpose else 0
    n_src = motion.n_frames - first
    pos, near = resample_indices(n_src, motion.fps, fps, max_frames)
    unique, inverse = np.unique(near + first, return_inverse=True)
    r = retarget(motion, model, shape, frames=unique)
    poses = r.poses[inverse].copy()
    # linear interpolation of the root translation between the BVH frames around each time
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, n_src - 1)
    w = (pos - lo)[:, None]
    root = motion.root_positions()
    p_interp = (1 - w) * root[lo + first] + w * root[hi + first]
    poses[:, :3] += r.scale * (p_interp - root[near + first]) @ np.asarray(r.axes).T
    info = {"file": str(bvh), "bvh_fps": round(motion.fps, 4), "bvh_frames": motion.n_frames,
            "skipped_tpose": bool(first), "convention": r.convention, "scale_m_per_unit": r.scale,
            "bvh_frame_index": [int(k) for k in near + first],
            "joint_error_mm_mean": round(float(np.mean(r.joint_error_mm)), 2),
            "unmatched_model_bones": list(r.unmatched_model)}
    return poses, info


def parse_size(text: str) -> tuple[int, int]:
    """(width, height) from 'WxH' (e.g. '320x240'), for --size."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) < 8 or int(m.group(2)) < 8:
        raise InputError(None, f"size {text!r} must be WIDTHxHEIGHT in pixels, at least 8x8 (e.g. 320x240)")
    return int(m.group(1)), int(m.group(2))


def synth_sequence_command(bvh=None, poses=None, shape_seed=None, person=None, fps: float = DEFAULT_FPS,
                           noise: str = "kinect1", camera="kinect1", width: int | None = None,
                           height: int | None = None, distance: float = DEFAULT_DISTANCE,
                           frames: int | None = None, out_dir="synth_sequence", seed: int = 0,
                           model=None, sampler=None, camera_height: float = DEFAULT_CAMERA_HEIGHT,
                           poses_fps: float | None = None, place: bool = True, turn: float = 0.0,
                           progress=None,
                           model_path=None) -> dict:
    """`python -m core synth-sequence`: a motion (a BVH file, retargeted, or a poses array
    (F, 3 + D) / .npy at `poses_fps`, default `fps`) on a known body (held-out MakeHuman body
    `shape_seed`, default 0, or the rest mesh of `person` (person.json)), resampled to `fps`
    (nearest frame for the angles, linear for the root translation), placed in front of the camera
    facing it (`place_motion`; `turn` degrees more, e.g. 90 to walk across the image), at most
    `frames` frames, rendered by `render_sequence` into out_dir. `camera` is a preset name or a
    Camera; width/height resample it (Camera.resized).
    Returns a JSON-able summary."""
    if (bvh is None) == (poses is None):
        raise InputError(None, "give exactly one motion: a BVH file (--bvh) or poses")
    if shape_seed is not None and person is not None:
        raise InputError(None, "give either a held-out body (--shape-seed) or a person (--person), not both")
    if frames is not None and (isinstance(frames, bool) or int(frames) != frames or frames < 1):
        raise InputError(None, f"frames must be a whole number >= 1, got {frames!r}")
    fps = float(fps)
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise InputError(None, f"frame rate {fps} is outside {MIN_FPS:g} - {MAX_FPS:g} fps")
    cam = camera if isinstance(camera, Camera) else Camera.preset(camera)
    camera_name = None if isinstance(camera, Camera) else str(camera)
    if width or height:
        try:
            cam = cam.resized(width, height)
        except (ValueError, TypeError, ZeroDivisionError) as e:
            raise InputError(None, f"cannot resample the camera to {width}x{height}: {e}") from e
    from .pair import check_distance
    from .noise import noise_params

    noise_params(noise)
    check_distance(distance)
    t0 = time.perf_counter()
    if model is None:
        from ..body.model import DEFAULT_MODEL, load_model

        model_path = model_path or DEFAULT_MODEL
        model = load_model(model_path)

    if person is not None:
        from ..body.person import load_person

        p = load_person(person, model, model_path)
        shape = p.shape
        rest = model.rest_vertices(shape)
        provenance = {"source": "person", "path": str(person), "shape": [float(x) for x in shape]}
    else:
        key = 0 if shape_seed is None else shape_seed
        if isinstance(key, bool) or int(key) != key or key < 0:
            raise InputError(None, f"shape seed must be a whole number >= 0, got {shape_seed!r}")
        if sampler is None:
            from ..body.makehuman import BodySampler

            sampler = BodySampler()
        params, verts = sampler.heldout(int(key))
        rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
        shape = model.project(rest)
        provenance = {"source": "makehuman.BodySampler.heldout", "key": int(key),
                      "params": {n: float(v) for n, v in zip(sampler.param_names, params)}}

    motion_info: dict
    if bvh is not None:
        motion, motion_info = _retarget_bvh(Path(bvh), model, shape, fps, frames)
    else:
        where = None
        if isinstance(poses, (str, Path)):
            where = Path(poses)
            from ..io.depth import load_array

            if not where.is_file():
                raise InputError(where, "poses file not found")
            poses = load_array(where, key="poses")
        arr = np.asarray(poses, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != model.dofs.size or len(arr) == 0 or not np.all(np.isfinite(arr)):
            raise InputError(where, f"poses must be finite numbers of shape (frames, {model.dofs.size}), "
                                    f"got {arr.shape}")
        src = fps if poses_fps is None else float(poses_fps)
        motion = resample_poses(arr, src, fps, frames)
        motion_info = {"file": None if where is None else str(where), "poses_fps": src,
                       "source_frames": len(arr)}
    yaw = 0.0
    if place:
        motion, yaw = place_motion(model, rest, motion, turn)
    motion_info.update({"placed": bool(place), "yaw_removed_deg": round(math.degrees(yaw), 3),
                        "turn_deg": float(turn) if place else None,
                        "resampling": "nearest frame for angles, linear for the root translation"})
    provenance.update({"camera": camera_name or "custom", "seed": int(seed), "motion": motion_info})
    summary = render_sequence(model, rest, motion, cam, out_dir, fps=fps, distance=distance,
                              camera_height=camera_height, noise=noise, seed=int(seed), floor=True,
                              progress=progress, provenance=provenance)
    summary.update({"camera": camera_name or "custom", "motion": {k: v for k, v in motion_info.items()
                                                                   if k != "bvh_frame_index"},
                    "body": {k: v for k, v in provenance.items() if k in ("source", "key", "path")},
                    "height_m": round(float(rest[:, 2].max() - rest[:, 2].min()), 4),
                    "total_seconds": round(time.perf_counter() - t0, 2)})
    return summary
