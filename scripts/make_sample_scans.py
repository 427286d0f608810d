"""Make sample_scans/: the small sample inputs of the main job, with their truth, from the
project's own commands and functions only (no outside data). Reproducible: every seed is fixed
here, and sample_scans/README.md says what each folder holds and how it was made.

    pair/      front/back depth pair of held-out body 7 (Kinect v1, 640x480, Kinect v1 noise):
               `python -m core synth --shape-seed 7 --pose scan --distance 2.8 --seed 0 --out sample_scans/pair`
    scan/      noise-free full scan (PLY mesh) of held-out body 8 in the scan pose, in a
               scanner-like frame (Y up, a fixed random heading and offset, metres), as
               bench/bench_personalize.py part 2 makes them; truth.json and truth_rest.obj
    sequence/  4 s at 30 fps, 320x240, Kinect v1 noise, of body 7 performing the project's own
               motion (core.body.motions): `python -m core synth-sequence --bvh
               sample_scans/motion/wave_march_squat.bvh --shape-seed 7 --size 320x240 ...`
    motion/    that motion as BVH (core.body.motions.write_motion_bvh, on the mean body's skeleton)

Run from the repository root:  PYTHONPATH=. .venv/bin/python scripts/make_sample_scans.py
(add --out DIR to write elsewhere). It replaces the four folders and leaves README.md alone.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.io.files import write_text_atomic
from core.io.mesh import write_obj

PAIR_KEY = 7            # held-out body of the pair and the sequence
SCAN_KEY = 8            # held-out body of the full scan (another person)
PAIR_SEED = 0           # `synth --seed`: pose perturbation and noise
PAIR_DISTANCE = 2.8      # m: the CLI default (2.5 m) cuts the feet or the head of this person
SEQUENCE_SEED = 0       # `synth-sequence --seed`: noise
SCAN_SEED = 0           # heading and offset of the scan: default_rng([SCAN_SEED, SCAN_KEY])
SCAN_TRUTH_FORMAT = "scan_to_rig.scan_truth"
Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])    # model (x, y, z) Z up -> scanner (x, z, -y) Y up


def run_cli(*args: str) -> dict:
    """Run `python -m core ARGS` in a fresh interpreter, as a user would; its stdout JSON."""
    cmd = [sys.executable, "-m", "core", *args]
    print("$", "python -m core", " ".join(args), file=sys.stderr, flush=True)
    out = subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    return json.loads(out.stdout)


def rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def make_scan(out: Path, model, sampler) -> dict:
    """scan/scan.ply (binary PLY, posed mesh, triangles), truth.json, truth_rest.obj."""
    import trimesh

    from core.body.poses import named_pose
    from core.synth.pair import posed_heads

    out.mkdir(parents=True, exist_ok=True)
    params, verts = sampler.heldout(SCAN_KEY)
    rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
    pose = named_pose(model, "scan")
    posed = model.pose_mesh(rest, pose)
    rng = np.random.default_rng([SCAN_SEED, SCAN_KEY])
    yaw = float(rng.uniform(0, 2 * np.pi))
    offset = rng.uniform(-1.0, 1.0, 3)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ Y_UP     # heading about the scanner's +Y
    scan_from_model = np.eye(4)
    scan_from_model[:3, :3], scan_from_model[:3, 3] = R, offset
    mesh = trimesh.Trimesh(posed.vertices @ R.T + offset, model.triangles, process=False)
    ply = out / "scan.ply"
    tmp = out / ".scan.ply.tmp"
    mesh.export(tmp, file_type="ply")        # binary little-endian
    tmp.replace(ply)
    shape = model.project(rest)
    residual = np.linalg.norm(model.rest_vertices(shape) - rest, axis=1)
    joints = posed_heads(model, posed) @ R.T + offset
    truth = {
        "format": SCAN_TRUTH_FORMAT, "version": 1,
        "units": "metres; the scan's own frame: Y up (scan_from_model maps the model frame, Z up, to it)",
        "file": "scan.ply",
        "body": {"source": "makehuman.BodySampler.heldout", "key": SCAN_KEY,
                 "params": {n: float(p) for n, p in zip(sampler.param_names, params)}},
        "height_m": float(np.ptp(rest[:, 2])),
        "shape": [float(x) for x in shape],
        "shape_note": "model.project(true rest mesh), as in the synth truth",
        "shape_residual_mm": {"mean": round(float(residual.mean()) * 1000, 3),
                              "max": round(float(residual.max()) * 1000, 3)},
        "pose_name": "scan", "pose": [float(x) for x in pose],
        "heading_deg": float(np.degrees(yaw)), "offset_m": [float(x) for x in offset], "seed": SCAN_SEED,
        "scan_from_model": scan_from_model.tolist(),
        "joints": {n: [float(v) for v in j] for n, j in zip(model.bone_names, joints)},
    }
    write_text_atomic(out / "truth.json", json.dumps(truth, indent=1) + "\n")
    write_obj(out / "truth_rest.obj", rest, model.quads,
              header=f"true rest body, model frame (m, Z up, faces -Y)\n{json.dumps(truth['body'])}")
    return {"height_m": round(truth["height_m"], 4), "heading_deg": round(truth["heading_deg"], 2),
            "vertices": len(mesh.vertices), "faces": len(mesh.faces)}


def folder_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "sample_scans")
    args = ap.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    from core.body.makehuman import BodySampler
    from core.body.model import load_model
    from core.body.motions import DEFAULT_FPS, MOTION_NAME, project_motion, write_motion_bvh

    model = load_model()
    sampler = BodySampler()
    for name in ("pair", "scan", "sequence", "motion"):
        shutil.rmtree(out / name, ignore_errors=True)

    summary = {"pair": run_cli("synth", "--shape-seed", str(PAIR_KEY), "--pose", "scan", "--camera", "kinect1",
                               "--distance", str(PAIR_DISTANCE),
                               "--noise", "kinect1", "--seed", str(PAIR_SEED), "--out", rel(out / "pair"))}
    summary["scan"] = make_scan(out / "scan", model, sampler)
    poses = project_motion(model, DEFAULT_FPS)
    bvh = write_motion_bvh(out / "motion" / f"{MOTION_NAME.replace('-', '_')}.bvh", model, poses, DEFAULT_FPS)
    summary["motion"] = {"file": rel(bvh), "frames": len(poses), "fps": DEFAULT_FPS}
    summary["sequence"] = run_cli("synth-sequence", "--bvh", rel(bvh), "--shape-seed", str(PAIR_KEY),
                                  "--fps", "30", "--size", "320x240", "--noise", "kinect1",
                                  "--seed", str(SEQUENCE_SEED), "--out", rel(out / "sequence"))
    sizes = {name: folder_size(out / name) for name in ("pair", "scan", "sequence", "motion")}
    sizes["total"] = folder_size(out)
    print(json.dumps({"seconds": round(time.perf_counter() - t0, 1),
                      "sizes_mb": {k: round(v / 1e6, 2) for k, v in sizes.items()},
                      "pair_height_m": summary["pair"]["height_m"], "scan": summary["scan"],
                      "sequence_frames": summary["sequence"]["frames"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
