"""Held-out benchmark of the initial arm pose and the fit's quality verdict: front/back pairs
rendered by Blender (bench/heldout/render.py: the full MakeHuman mesh, Blender's armature
deformation, ray-cast depth, Kinect v1 640x480 with bench.heldout.noise's Kinect v1 noise, a level
camera 2.8 m away, floor and a wall behind), the arms held --arms degrees out, each pair fitted
with ``personalize_depth`` in each of --modes, in the same process: from the fixed arm starts
("fixed"), from the arms read from the data ("data", the shipped fit), or the same without the
hands' tip targets ("data-notips", hand_weight 0). Nothing here was made by the code under test.

Per pair: the mean vertex error of the fitted rest body against the true skin (centroid aligned,
as bench_personalize.py), the height error, the share of the points off the model (> 40 mm) in the
worst view and of the arms' points, the verdict, and the CPU time of the fit. Printed as Markdown
tables; nothing is asserted.

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_arms_heldout.py [--bodies 2] [--arms 10 45 60]
"""
from __future__ import annotations

from common import f1, pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from bench_personalize import vertex_errors  # noqa: E402
from core.body.model import load_model  # noqa: E402
from core.fit.personalize import personalize_depth  # noqa: E402
from core.io.camera import load_intrinsics  # noqa: E402


def render_pairs(sampler, seeds, arms, work: Path) -> list[dict]:
    """Render each body (one per seed) with the arms at each angle: [{seed, arms, folder, rest}]."""
    from bench.heldout import render as R

    out = []
    for seed in seeds:
        rng = np.random.default_rng([int(seed), 22])
        _params, verts, info = R.make_body(sampler, rng)
        R.reset_blender()
        arm, obj = R.build_person(sampler, verts)
        tgt = R.target_rest(arm)
        for a in arms:
            R.PAIR_ARM_DEG = float(a)          # render_pair reads the module constant
            folder = work / f"body{seed}_arms{a:g}"
            R.render_pair(arm, obj, tgt, folder, np.random.default_rng([int(seed), int(a)]))
            out.append({"seed": seed, "arms": float(a), "folder": folder, "verts": verts, "info": info})
            print(f"  rendered body {seed} ({info['height_m']:.3f} m), arms {a:g} deg", file=sys.stderr, flush=True)
    return out


# the personalize_depth keywords of each --modes name
MODES = {"fixed": {"arm_init": "fixed"}, "data": {"arm_init": "data"},
         "data-notips": {"arm_init": "data", "hand_weight": 0.0}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bodies", type=int, default=2, help="held-out bodies (default 2)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--arms", type=float, nargs="+", default=[10.0, 45.0, 60.0], help="arm angles (deg)")
    ap.add_argument("--modes", nargs="+", default=["fixed", "data"], choices=tuple(MODES),
                    help="arm starts: fixed, data (the shipped fit), data-notips (data, no hand-tip targets)")
    args = ap.parse_args(argv)
    affinity = pin_one_cpu()
    from core.body.makehuman import BodySampler

    model = load_model()
    sampler = BodySampler()
    print("# Arms from the data on Blender-rendered held-out pairs\n")
    print(f"{affinity}; CPU times of this process (on a shared machine, upper bounds).\n")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_arms_") as tmp:
        pairs = render_pairs(sampler, range(args.first_seed, args.first_seed + args.bodies), args.arms, Path(tmp))
        for p in pairs:
            cam = load_intrinsics(p["folder"] / "intrinsics.json")
            true_rest = np.asarray(p["verts"][: model.n_vertices], float)
            for mode in args.modes:
                c = time.process_time()
                fit = personalize_depth(model, p["folder"] / "front.png", p["folder"] / "back.png", cam,
                                        **MODES[mode])
                cpu = time.process_time() - c
                e = vertex_errors(model, fit.shape, true_rest)
                q = fit.quality
                worst = max(q["views"].values(), key=lambda v: v["off_model_share"])
                arms_off = max(v["parts"]["arms"].get("off_model_share", 0.0) for v in q["views"].values())
                start = fit.stats.get("initial_arm_abduction_deg")
                rows.append({"seed": p["seed"], "arms": p["arms"], "mode": mode, "mean_mm": e["mean_mm"],
                             "oracle_mm": e["oracle_mean_mm"], "height_mm": e["height_error_mm"],
                             "off": worst["off_model_share"], "arms_off": arms_off, "verdict": q["verdict"],
                             "warnings": q["warnings"], "cpu_s": cpu, "start": start})
                print(f"  body {p['seed']} arms {p['arms']:g} {mode}: {e['mean_mm']:.1f} mm, arms off "
                      f"{100 * arms_off:.1f} %, {q['verdict']}, {cpu:.2f} s CPU", file=sys.stderr, flush=True)
    print(table(["body", "arms (deg)", "arm start", "mean vertex error (mm)", "oracle (mm)", "height error (mm)",
                 "points off the model, worst view", "arms' points off the model", "verdict", "CPU (s)"],
                [[r["seed"], f1(r["arms"], 0), r["mode"], f1(r["mean_mm"]), f1(r["oracle_mm"]),
                  f"{r['height_mm']:+.1f}", f"{100 * r['off']:.1f} %", f"{100 * r['arms_off']:.1f} %", r["verdict"],
                  f1(r["cpu_s"], 2)] for r in rows]) + "\n")
    summary = []
    base = None
    for mode in args.modes:
        rs = [r for r in rows if r["mode"] == mode]
        cpu = float(np.median([r["cpu_s"] for r in rs]))
        base = cpu if base is None else base
        summary.append([mode, len(rs), f1(np.mean([r["mean_mm"] for r in rs])),
                        f"{sum(r['arms_off'] <= 0.10 for r in rs)}/{len(rs)}",
                        f"{sum(r['verdict'] == 'good' for r in rs)}/{len(rs)}", f1(cpu, 2), f1(cpu / base, 2)])
    print(table(["arm start", "pairs", "mean vertex error (mm)", "arms on the data (<= 10 % off)",
                 "verdict good", "median CPU (s)", f"CPU ratio to {args.modes[0]}"], summary) + "\n")
    for r in rows:
        if r["warnings"]:
            print(f"- body {r['seed']}, arms {r['arms']:g}, {r['mode']}: " + "; ".join(r["warnings"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
