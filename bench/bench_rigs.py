"""Rig choice: each output rig's joints against its rig file's own rules, and the tracked motion
carried onto each rig (core/body/rigs.py, core.body.retarget.motion_to_rig).

1. Joints. On held-out MakeHuman bodies (``BodySampler.heldout(k)``, stream ``[k, 1]``: never in
   the corpus the regressors were fitted on), every head and tail by the rig file's rule on the
   full base mesh (helper cubes included) against the rig's regressor on the 13380 body vertices.
   Vertex-defined points (MEAN, VERTEX, XYZ) and regressed points (CUBE, or vertices off the body)
   separately. Baseline in the same run: the shipped model's own cmu_mb regressor (2000 bodies).
2. Motion. End effectors (both hands, both feet, head: the rig bone whose rest head is nearest the
   cmu_mb bone's) of each motion carried onto each rig, against where the tracker's skeleton moves
   the same rest point x (R_b x + t_b of the cmu_mb bone b whose segment is nearest x: Mixamo's
   Head starts at cmu_mb's Neck1 joint, so Neck1 carries it). Motions: the project's own
   wave-march-squat, and CMU clips from ../shared/data/cmu (real motion capture, which this code
   did not make) retargeted onto the model first with ``core.body.retarget.retarget``.
   Rotations only (the default: what engines retarget), and with follow_joints (every head keyed
   where the model carries it) for the two rigs whose spine joints are not cmu_mb's.
   Time: median of --repeats runs of motion_to_rig per frame, beside the model's own forward
   kinematics of the same frames (the ratio is against that baseline, same process).

Usage: ``.venv/bin/python bench/bench_rigs.py [--bodies 20] [--clips 23_15 115_06] [--frames 240]``
(numbers taken on a shared 2-core machine: times are upper bounds).
"""
from __future__ import annotations

from common import REPO, f1, pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from core.body import makehuman, rigs  # noqa: E402
from core.body.kinematics import forward_kinematics  # noqa: E402
from core.body.model import load_model  # noqa: E402
from core.body.motions import project_motion  # noqa: E402
from core.body.retarget import _segment_distance, motion_to_rig, retarget  # noqa: E402
from core.body.rig import load_rig  # noqa: E402
from core.io.bvh import read_bvh  # noqa: E402

EFFECTORS = ("LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head")
CMU = REPO.parent / "shared" / "data" / "cmu"


def joints_table(model, n_bodies: int) -> str:
    sampler = makehuman.BodySampler(makehuman.asset_root())
    cubes = {g: np.asarray(v) for g, v in sampler.mesh.groups.items() if g.startswith("joint-")}
    bodies = [sampler.heldout(k)[1] for k in range(n_bodies)]
    P = model.n_vertices
    rows = []
    for name in rigs.RIG_NAMES:
        rig = rigs.get_rig(name, model)
        d = load_rig(sampler.root, rigs.RIG_FILES[name][0], single_root=False)
        defs = d.heads + d.tails
        exact = np.array([x.cube is None and max(x.vertices) < P for x in defs])
        if name == "cmu_mb":
            keep = np.r_[np.ones(rig.n_bones, bool), np.zeros(rig.n_bones, bool)]   # tails: mean frames
        else:
            keep = np.ones(2 * rig.n_bones, bool)
        err = []
        for v in bodies:
            want = rigs.rule_points(defs, v, cubes)
            short = np.r_[np.zeros(rig.n_bones, bool),
                          np.linalg.norm(want[rig.n_bones:] - want[:rig.n_bones], axis=1) < rigs.MIN_LENGTH]
            e = np.linalg.norm(rig.points(v[:P]) - want, axis=1)
            e[short | ~keep] = np.nan
            err.append(e)
        err = 1000 * np.array(err)
        ex, fit = err[:, exact], err[:, ~exact]
        rows.append([name + (" (model's, baseline)" if name == "cmu_mb" else ""), rig.n_bones,
                     int(np.isfinite(ex[0]).sum()), f1(np.nanmax(ex) if np.isfinite(ex).any() else 0.0, 6),
                     int(np.isfinite(fit[0]).sum()), f1(np.nanmedian(fit), 2), f1(np.nanpercentile(fit, 95), 2),
                     f1(np.nanmax(fit), 2)])
    return table(["rig", "bones", "vertex points", "max mm", "regressed points", "median mm", "p95 mm",
                  "max mm"], rows)


def motions(model, clips, frames: int) -> dict:
    out = {"wave-march-squat (project)": project_motion(model)}
    for c in clips:
        path = CMU / f"{c}.bvh"
        if not path.is_file():
            print(f"(CMU clip {path} absent: skipped)")
            continue
        m = read_bvh(path)
        # every 4th frame (30 frames/s of the 120), from 1: frame 0 may be the conversion's T-pose
        r = retarget(m, model, frames=np.arange(1, m.motion.shape[0], 4)[:frames])
        out[f"CMU {c} ({len(r.poses)} frames)"] = r.poses
    return out


def motion_table(model, shape, named: dict, repeats: int) -> str:
    m_heads, m_tails = model.joints(shape)

    def carrier(x):      # the model bone that carries rest point x: the one whose segment is nearest
        return int(_segment_distance(x[None], m_heads, m_tails)[0].argmin())

    rows = []
    for label, poses in named.items():
        t_fk = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            kin = [forward_kinematics(model.parents, m_heads, model.dofs, p) for p in poses]
            t_fk.append(time.perf_counter() - t0)
        fk = np.median(t_fk) / len(poses)
        for name, follow in [(n, False) for n in rigs.RIG_NAMES] + [("game_engine", True), ("mixamo", True)]:
            rig = rigs.get_rig(name, model)
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                m = motion_to_rig(model, shape, poses, rig, follow_joints=follow)
                ts.append(time.perf_counter() - t0)
            per = np.median(ts) / len(poses)
            errs = []
            for e in EFFECTORS:
                b = model.bone_index(e)
                j = int(np.argmin(np.linalg.norm(m.rest_heads - m_heads[b], axis=1)))
                c = carrier(m.rest_heads[j])
                truth = np.array([k.R[c] @ m.rest_heads[j] + k.t[c] for k in kin])
                errs.append(1000 * np.linalg.norm(m.heads[:, j] - truth, axis=1))
            errs = np.concatenate(errs)
            rows.append([label, name + (" follow_joints" if follow else ""), f1(np.median(errs), 2),
                         f1(np.percentile(errs, 95), 2), f1(errs.max(), 2), f1(1000 * per, 2), f1(per / fk, 1)])
    return table(["motion", "rig", "effector median mm", "p95 mm", "max mm", "ms/frame", "x model FK"], rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bodies", type=int, default=20, help="held-out bodies for the joints (default 20)")
    ap.add_argument("--clips", nargs="*", default=["23_15", "115_06"], help="CMU clips (default 23_15 115_06)")
    ap.add_argument("--frames", type=int, default=120, help="frames per CMU clip, every 4th (default 120)")
    ap.add_argument("--repeats", type=int, default=3, help="timing runs, median (default 3)")
    args = ap.parse_args()
    print(pin_one_cpu())
    model = load_model()
    print("\n## Joints against the rig files' own rules (held-out MakeHuman bodies)\n")
    print(joints_table(model, args.bodies))
    shape = np.random.default_rng(3).normal(0, 1, model.n_components) * np.sqrt(model.variances)
    print("\n## End effectors of a motion carried onto each rig\n")
    print(motion_table(model, shape, motions(model, args.clips, args.frames), args.repeats))


if __name__ == "__main__":
    main()
