"""Synthetic front/back pairs of a known body with their ground truth: the scene (floor, wall),
the body placed on the floor in a named pose, and the `synth` command that writes both views.

Frames: the model frame is metres, Z up, the person faces -Y; the camera frame is OpenCV (x right,
y down, z forward); `core.io.camera.camera_from_model` maps one to the other. Depth images are (H, W)
float64 metres of the z coordinate (not the ray length), 0 where there is no reading.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..io.camera import Camera, camera_from_model, transform
from ..errors import InputError
from ..io.files import write_text_atomic
from ..body.poses import POSE_NAMES, named_pose, perturb, turn_around, Z
from .noise import NOISE_MODELS, add_kinect_noise, noise_params
from .raster import face_normals, incidence_angles, render_depth


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# scene


def grid_mesh(origin, edge_u, edge_v, n_u: int, n_v: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat quad grid as triangles: vertices ((n_u + 1) (n_v + 1), 3) spanning the
    parallelogram origin + s edge_u + t edge_v, faces (2 n_u n_v, 3) whose normal is
    edge_u x edge_v (counter-clockwise seen from that side)."""
    o, eu, ev = (np.asarray(a, dtype=np.float64) for a in (origin, edge_u, edge_v))
    s, t = np.meshgrid(np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1), indexing="ij")
    verts = o + s.reshape(-1, 1) * eu + t.reshape(-1, 1) * ev
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    a = (i * (n_v + 1) + j).ravel()
    b, c, d = a + (n_v + 1), a + (n_v + 1) + 1, a + 1
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, tris


def scene_meshes(floor_z: float, distance: float, wall: float | None = None, extent: float = 4.0,
                 cell: float = 0.25):
    """Floor and optional back wall in the model frame: [(name, vertices, triangles)].

    The floor is the plane z = floor_z from under the camera (y = -distance) to `extent` m behind
    the person and `extent` m to either side, normal up; the wall stands `wall` m from the
    camera (y = wall - distance), from the floor up to 3 m, facing the camera. Both are tessellated
    into `cell`-sized quads, so the renderer's near-plane skip only loses pieces at the camera.
    """
    out = []
    length = distance + extent
    nu, nv = int(math.ceil(2 * extent / cell)), int(math.ceil(length / cell))
    out.append(("floor", *grid_mesh([-extent, -distance, floor_z], [2 * extent, 0, 0], [0, length, 0], nu, nv)))
    if wall is not None:
        y = wall - distance
        out.append(("wall", *grid_mesh([-extent, y, floor_z], [2 * extent, 0, 0], [0, 0, 3.0],
                                       nu, int(math.ceil(3.0 / cell)))))
    return out


# --------------------------------------------------------------------------------------------
# synthesize a front and a back view

TRUTH_FORMAT = "scan_to_rig.synth_truth"
TRUTH_VERSION = 1
LABELS = {"none": 0, "body": 1, "floor": 2, "wall": 3}
DEFAULT_DISTANCE = 2.8       # m: with a Kinect v1 at 1 m the feet of a tall person stay in frame
DEFAULT_CAMERA_HEIGHT = 1.0  # m above the floor


def check_distance(distance: float) -> float:
    d = float(distance)
    if not (math.isfinite(d) and 0.5 <= d <= 8.0):
        raise InputError(None, f"distance {distance} m is outside 0.5 - 8 m")
    return d


def _on_floor(model, rest: np.ndarray, pose: np.ndarray, floor_z: float):
    """(pose, posed) with the root raised or lowered so the lowest posed point is on the floor."""
    pose = np.array(pose, dtype=np.float64)
    posed = model.pose_mesh(rest, pose)
    dz = floor_z - posed.vertices[:, 2].min()
    if abs(dz) > 1e-9:
        pose[2] += dz
        posed = model.pose_mesh(rest, pose)
    return pose, posed


def posed_heads(model, posed) -> np.ndarray:
    """Posed bone heads (B, 3) of a `Posed` from `pose_mesh`: each rest head (regressor on the
    rest mesh) moved by its own bone's transform, head' = R_b head + t_b."""
    heads = np.asarray(model.regressor[: model.n_bones] @ posed.rest)
    return np.einsum("bij,bj->bi", posed.kin.R, heads) + posed.kin.t


def synthesize(model, rest_vertices: np.ndarray, pose_front, pose_back, camera: Camera,
               distance: float = DEFAULT_DISTANCE, height: float = DEFAULT_CAMERA_HEIGHT,
               noise: str = "kinect1", rng=None, floor: bool = True, wall: float | None = None) -> dict:
    """Render a true body (rest mesh (P, 3) in the model's topology, model frame) in one or two
    poses (None skips a view) seen by `camera`, level at `height` m above the floor and `distance`
    m in front of the model origin; the floor is the plane through the lowest rest point, and each
    pose's root is raised or lowered so its lowest point stands on it.

    Returns {"floor_z", "height_m", "distance", "camera_height", "noise", "camera",
    "views": {"front"/"back": {"pose" (adjusted to the floor), "camera_from_model" (4, 4),
    "depth" (H, W) noisy metres, "depth_clean", "labels" (H, W) uint8 (LABELS), "incidence"
    (H, W) rad, "joints" (B, 3) posed heads in camera coordinates, "vertices" (P, 3) posed,
    camera coordinates}}}.
    """
    rest = np.asarray(rest_vertices, dtype=np.float64)
    if rest.shape != (model.n_vertices, 3):
        raise InputError(None, f"true body has shape {rest.shape}, expected ({model.n_vertices}, 3)")
    distance = check_distance(distance)
    if not 0.2 <= float(height) <= 3.0:
        raise InputError(None, f"camera height {height} m is outside 0.2 - 3 m")
    if wall is not None and not distance + 0.5 <= float(wall) <= 12.0:
        raise InputError(None, f"wall at {wall} m must be behind the person ({distance + 0.5:g} - 12 m)")
    noise_params(noise)
    rng = np.random.default_rng(rng)
    floor_z = float(rest[:, 2].min())
    T = camera_from_model(distance, floor_z + float(height))
    extra = scene_meshes(floor_z, distance, wall) if floor else []
    out = {"floor_z": floor_z, "height_m": float(rest[:, 2].max() - floor_z), "distance": distance,
           "camera_height": float(height), "noise": noise, "camera": camera, "views": {}}
    for view, pose in (("front", pose_front), ("back", pose_back)):
        if pose is None:
            continue
        pose, posed = _on_floor(model, rest, pose, floor_z)
        verts = [posed.vertices] + [v for _, v, _ in extra]
        tris, labels, offset = [], [], 0
        for (name, v, t) in [("body", posed.vertices, model.triangles)] + extra:
            tris.append(np.asarray(t, dtype=np.int64) + offset)
            labels.append(np.full(len(t), LABELS[name], dtype=np.uint8))
            offset += len(v)
        scene = transform(T, np.concatenate(verts))
        tris, labels = np.concatenate(tris), np.concatenate(labels)
        depth, face = render_depth(scene, tris, camera)
        theta = incidence_angles(face, face_normals(scene, tris), camera)
        noisy = add_kinect_noise(depth, theta, camera, noise, rng)
        lab = np.where(face >= 0, labels[np.maximum(face, 0)], 0).astype(np.uint8)
        body_rows = np.flatnonzero((lab == 1).any(1))
        body_cols = np.flatnonzero((lab == 1).any(0))
        if len(body_rows) == 0:
            _log(f"warning: the body is not in the {view} image")
        elif (body_rows[0] == 0 or body_rows[-1] == camera.height - 1 or body_cols[0] == 0
              or body_cols[-1] == camera.width - 1):
            _log(f"warning: the body touches the border of the {view} image (move the camera back)")
        out["views"][view] = {
            "pose": pose, "camera_from_model": T, "depth": noisy, "depth_clean": depth,
            "labels": lab, "incidence": theta, "joints": transform(T, posed_heads(model, posed)),
            "vertices": scene[: model.n_vertices],
        }
    return out


def write_synth(out_dir, result: dict, model, rest_vertices: np.ndarray, provenance: dict,
                pose_name: str | None = None) -> dict[str, Path]:
    """Write a `synthesize` result: <view>.png (16-bit mm), intrinsics.json, truth.json and
    truth_rest.obj (the true rest mesh, model frame, metres, the model's quads). Returns the paths.

    truth.json: format, version; shape = model.project(true rest), the least-squares in-span
    coefficients (the true body is a held-out MakeHuman body, not exactly in the span;
    shape_residual_mm says how far); body provenance; height_m of the true rest mesh; noise model,
    distance, camera height, the floor plane; dof_layout; per view the file, the pose vector, the
    4x4 camera_from_model and the joints {bone: [x, y, z]} (posed heads, camera frame, metres).
    """
    from ..io.depth import write_depth_png
    from ..io.mesh import write_obj

    out_dir = Path(out_dir)
    rest = np.asarray(rest_vertices, dtype=np.float64)
    camera: Camera = result["camera"]
    written = {}
    for view, v in result["views"].items():
        written[view] = write_depth_png(out_dir / f"{view}.png", v["depth"], camera.depth_scale)
    written["intrinsics"] = write_text_atomic(out_dir / "intrinsics.json", camera.to_json() + "\n")
    shape = model.project(rest)
    residual = np.linalg.norm(model.rest_vertices(shape) - rest, axis=1)
    any_view = next(iter(result["views"].values()))
    T = any_view["camera_from_model"]
    n_cam = T[:3, :3] @ Z
    p_cam = transform(T, np.array([[0.0, 0.0, result["floor_z"]]]))[0]
    truth = {
        "format": TRUTH_FORMAT, "version": TRUTH_VERSION,
        "units": "metres; joints in the camera frame (OpenCV: x right, y down, z forward)",
        "shape": [float(x) for x in shape],
        "shape_note": "model.project(true rest mesh): least-squares coefficients of the model's shape "
                      "space; the true body is not exactly in the span (see shape_residual_mm)",
        "shape_residual_mm": {"mean": round(float(residual.mean()) * 1000, 3),
                              "max": round(float(residual.max()) * 1000, 3)},
        "body": provenance,
        "height_m": result["height_m"],
        "noise": {"model": result["noise"], "parameters": NOISE_MODELS[result["noise"]]},
        "distance_m": result["distance"],
        "camera_height_m": result["camera_height"],
        "floor_z_model": result["floor_z"],
        "floor_plane_camera": [*map(float, n_cam), float(-n_cam @ p_cam)],
        "pose_name": pose_name,
        "dof_layout": ["translation_x", "translation_y", "translation_z"]
                      + [f"{model.bone_names[b]}.{'xyz'[a]}" for b, a in zip(model.dofs.bone, model.dofs.axis)],
        "views": {
            view: {"file": f"{view}.png", "pose": [float(x) for x in v["pose"]],
                   "camera_from_model": np.asarray(v["camera_from_model"]).tolist(),
                   "joints": {name: [float(c) for c in j] for name, j in zip(model.bone_names, v["joints"])}}
            for view, v in result["views"].items()
        },
    }
    written["truth"] = write_text_atomic(out_dir / "truth.json", json.dumps(truth, indent=1) + "\n")
    written["truth_rest"] = write_obj(out_dir / "truth_rest.obj", rest, model.quads,
                                      header=f"true rest body, model frame (m, Z up, faces -Y)\n"
                                             f"{json.dumps(provenance)}")
    return written


def synth_command(shape_seed: int, view: str = "both", pose_name: str = "scan",
                  camera_name: str = "kinect1", distance: float = DEFAULT_DISTANCE,
                  noise: str = "kinect1", out_dir="synth", seed: int = 0,
                  camera_height: float = DEFAULT_CAMERA_HEIGHT, wall: float | None = None,
                  model=None, sampler=None) -> dict:
    """`python -m core synth`: held-out MakeHuman body `shape_seed` (never a training body) in the
    named pose, seen from the front and/or the back (turned around, slightly moved: `perturb`),
    written by `write_synth` to out_dir. Returns a JSON-able summary."""
    if view not in ("front", "back", "both"):
        raise InputError(None, f"unknown view {view!r} (choose front, back or both)")
    if pose_name not in POSE_NAMES:
        raise InputError(None, f"unknown pose {pose_name!r} (choose from {', '.join(POSE_NAMES)})")
    noise_params(noise)
    distance = check_distance(distance)
    if isinstance(shape_seed, bool) or int(shape_seed) != shape_seed or shape_seed < 0:
        raise InputError(None, f"shape seed must be a whole number >= 0, got {shape_seed!r}")
    camera = Camera.preset(camera_name)
    t0 = time.perf_counter()
    if model is None:
        from ..body.model import load_model

        model = load_model()
    if sampler is None:
        from ..body.makehuman import BodySampler

        sampler = BodySampler()
    params, verts = sampler.heldout(int(shape_seed))
    rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
    rng = np.random.default_rng([int(seed), int(shape_seed)])
    base = named_pose(model, pose_name)
    front = perturb(base, model, rng, 0.02) if view in ("front", "both") else None
    back = turn_around(perturb(base, model, rng, 0.03), model) if view in ("back", "both") else None
    result = synthesize(model, rest, front, back, camera, distance, camera_height, noise, rng, wall=wall)
    provenance = {"source": "makehuman.BodySampler.heldout", "key": int(shape_seed),
                  "params": {n: float(p) for n, p in zip(sampler.param_names, params)},
                  "camera": camera_name, "seed": int(seed), "wall_m": wall}
    written = write_synth(out_dir, result, model, rest, provenance, pose_name)
    summary = {"out": str(out_dir), "files": sorted(p.name for p in written.values()),
               "shape_seed": int(shape_seed), "pose": pose_name, "views": list(result["views"]),
               "camera": camera_name, "distance_m": distance, "noise": noise,
               "height_m": round(result["height_m"], 4),
               "seconds": round(time.perf_counter() - t0, 2)}
    _log(f"synth: held-out body {shape_seed} ({result['height_m']:.3f} m), pose {pose_name}, "
         f"{'+'.join(result['views'])} at {distance:g} m, {camera_name}, noise {noise} -> {out_dir}")
    return summary
