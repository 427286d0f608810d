"""Benchmark of personalization: shape accuracy against held-out bodies, and wall time on one core.

Issue: "20 held-out bodies, front and back views at 2-3 m with Kinect v1 noise, the person slightly
re-posed between views. Report per body and summarised: mean and median vertex error to the true
rest mesh (mm), the oracle error (the true mesh projected onto the model's shape space: the best
any fit can do), height error (mm), wall time on one core. Goals: mean vertex error <= 10 mm and
within 1.5x of the oracle plus 2 mm; median time <= 2 s per person. The same with the scan path
(noise-free full scans): mean error within 1.1x of the oracle. The real Kinect frame
(five_people.pcd): segment one person (back view) and fit one view; report the residual and show
the overlay picture. No ground truth exists: say so."

Three parts; each prints Markdown tables (nothing is asserted, timings included):

1. Depth path. Held-out MakeHuman bodies (``BodySampler.heldout(key)``, keys --first-key ..),
   each written by ``core.synth.pair.synth_command`` (pose "scan", front view and a turned-around,
   slightly re-posed back view, Kinect v1 intrinsics 640x480 and Kinect v1 noise, the distance
   drawn uniformly in [--min-distance, --max-distance] per body from --seed) into a temporary
   folder, then ``personalize_depth(model, front.png, back.png, camera)``. Only that call is
   timed (it includes reading the PNGs and segmenting the person).
2. Scan path. The same true bodies posed in ``named_pose(model, "scan")`` (``pose_mesh``), written
   as a noise-free PLY mesh (posed vertices + model.triangles) in a scanner-like frame: Y up, a
   random heading about the vertical and a random offset; then ``personalize_scan(model, path)``
   (timed, reading included).
3. The real Kinect v1 frame ``../shared/data/real/five_people.pcd`` (organized cloud, camera preset
   "kinect1-registered"): the nearest person (pixel 528, 278; seen from the back) is segmented with
   ``view_from_points`` and fitted with ``personalize`` on that one view. There is no ground truth
   for this frame: only the residual (data to fitted surface) and an overlay picture are reported.

Errors. The fitted rest mesh is ``model.rest_vertices(fit.shape)``; the true one is the held-out
body's rest mesh (truth_rest.obj, model frame). Where the whole body sits in the model frame is
not observable from depth (a constant offset of the rest mesh is absorbed by the root
translation), so the headline numbers are *centroid aligned*: the fitted rest mesh is translated
so its centroid matches the true one's. The raw (unaligned) mean is printed alongside. The oracle
is ``model.rest_vertices(model.project(true))`` against the true mesh, aligned the same way.
Height error = ``model.height(fit.shape)`` minus the true rest mesh's Z extent.

Threads are pinned to one (OMP/OpenBLAS/MKL set before numpy is imported) and the process is
bound to one CPU where the OS allows it, so times are for one core. The goal is on wall time; the
CPU time of the process is printed beside it, because on a machine shared with other jobs the
wall time also counts the time the CPU spent on them.

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_personalize.py [--bodies 20] [--scan-bodies 20]
        [--out out/bench_personalize]
"""
from __future__ import annotations

import os

from common import REPO, f1, pin_one_cpu, table, yes  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from core.io.camera import Camera, transform
from core.io.mesh import read_mesh
from core.body.model import load_model
from core.fit.personalize import (
    fit_quality,
    personalize,
    personalize_depth,
    personalize_scan,
    view_from_points,
    visible_vertices,
)
from core.body.poses import turned_pose
from core.body.skinning import vertex_normals
from core.body.poses import named_pose
from core.synth.pair import synth_command

DEFAULT_PCD = REPO.parent / "shared" / "data" / "real" / "five_people.pcd"
DEFAULT_OUT = REPO / "out" / "bench_personalize"

# goals of the issue
GOAL_DEPTH_MEAN_MM = 10.0
GOAL_DEPTH_ORACLE_FACTOR, GOAL_DEPTH_ORACLE_PLUS_MM = 1.5, 2.0
GOAL_DEPTH_MEDIAN_S = 2.0
GOAL_SCAN_ORACLE_FACTOR = 1.1


# --- helpers -----------------------------------------------------------------------------------









def vertex_errors(model, shape, true_rest) -> dict:
    """Fitted rest mesh vs the true rest mesh (mm): raw and centroid aligned; plus the oracle."""
    fit = model.rest_vertices(shape)
    raw = 1000 * np.linalg.norm(fit - true_rest, axis=1)
    offset = true_rest.mean(0) - fit.mean(0)
    aligned = 1000 * np.linalg.norm(fit + offset - true_rest, axis=1)
    oracle_mesh = model.rest_vertices(model.project(true_rest))
    oracle = 1000 * np.linalg.norm(oracle_mesh + (true_rest.mean(0) - oracle_mesh.mean(0)) - true_rest, axis=1)
    true_h = float(np.ptp(true_rest[:, 2]))
    return {
        "raw_mean_mm": float(raw.mean()), "raw_median_mm": float(np.median(raw)),
        "mean_mm": float(aligned.mean()), "median_mm": float(np.median(aligned)),
        "offset_mm": float(1000 * np.linalg.norm(offset)),
        "oracle_mean_mm": float(oracle.mean()), "oracle_median_mm": float(np.median(oracle)),
        "true_height_m": true_h,
        "height_error_mm": 1000 * (model.height(shape) - true_h),
        "oracle_height_error_mm": 1000 * (model.height(model.project(true_rest)) - true_h),
    }


def summarise(rows: list[dict], key: str) -> dict:
    vals = [r[key] for r in rows if r.get(key) is not None]
    if not vals:
        return {"mean": float("nan"), "median": float("nan"), "min": float("nan"), "max": float("nan")}
    return {"mean": float(np.mean(vals)), "median": float(np.median(vals)),
            "min": float(np.min(vals)), "max": float(np.max(vals))}


def report_height_bands(model, ok: list[dict], band_m: float = 0.10) -> dict:
    """Errors split by how far the true height is from the model's mean body's height."""
    h0 = model.height()
    near = [r for r in ok if abs(r["true_height_m"] - h0) < band_m]
    far = [r for r in ok if abs(r["true_height_m"] - h0) >= band_m]
    rows, out = [], {"mean_body_height_m": h0}
    for label, grp in ((f"within {100 * band_m:.0f} cm of the mean height", near),
                       (f"{100 * band_m:.0f} cm or more from it", far)):
        if not grp:
            rows.append([label, 0, "-", "-", "-"])
            continue
        e = float(np.mean([r["mean_mm"] for r in grp]))
        o = float(np.mean([r["oracle_mean_mm"] for r in grp]))
        h = float(np.mean([abs(r["height_error_mm"]) for r in grp]))
        rows.append([label, len(grp), f1(e), f1(o), f1(h)])
        out["near" if grp is near else "far"] = {"n": len(grp), "mean_mm": e, "oracle_mean_mm": o, "abs_height_error_mm": h}
    if len(ok) > 2:
        c = float(np.corrcoef([abs(r["true_height_m"] - h0) for r in ok], [r["mean_mm"] for r in ok])[0, 1])
        out["corr_abs_height_offset_vs_error"] = c
    print(f"By true height (the model's mean body is {h0:.3f} m tall; correlation of |true - mean height| "
          f"with the mean vertex error over the bodies: {f1(out.get('corr_abs_height_offset_vs_error'), 2)}):\n")
    print(table(["bodies", "n", "mean error (mm)", "oracle (mm)", "abs. height err (mm)"], rows) + "\n")
    return out


# --- 1. depth path -----------------------------------------------------------------------------

def run_depth(model, sampler, keys, distances, args, work: Path, arm_init: str = "data") -> list[dict]:
    """Per body a row; with several --arm-init modes, run_depth_modes fits each pair once per mode."""
    return run_depth_modes(model, sampler, keys, distances, args, work, (arm_init,))[arm_init]


def run_depth_modes(model, sampler, keys, distances, args, work: Path, modes) -> dict[str, list[dict]]:
    """{arm_init mode: rows}: each body's pair is rendered once and fitted once per mode, the modes
    interleaved body by body, so that load on a shared machine falls on all of them alike."""
    camera = Camera.preset(args.camera)
    rows = {m: [] for m in modes}
    for key, dist in zip(keys, distances):
        d = work / f"depth_{key}"
        try:
            t = time.perf_counter()
            synth_command(key, "both", args.pose, args.camera, float(dist), args.noise, d, args.seed,
                          args.camera_height, model=model, sampler=sampler)
            synth_s = time.perf_counter() - t
            true_rest, _ = read_mesh(d / "truth_rest.obj")
        except Exception as e:   # report and go on: a benchmark, not a test
            for m in modes:
                rows[m].append({"key": key, "distance_m": float(dist), "error": f"{type(e).__name__}: {e}"})
            continue
        for mode in modes:
            row = {"key": key, "distance_m": float(dist), "synth_s": synth_s, "arm_init": mode}
            try:
                t, c = time.perf_counter(), time.process_time()
                fit = personalize_depth(model, d / "front.png", d / "back.png", camera, arm_init=mode)
                row["seconds"] = time.perf_counter() - t
                row["cpu_s"] = time.process_time() - c
                row.update(vertex_errors(model, fit.shape, true_rest))
                row["residual_mean_mm"] = fit.stats["residual_mean_mm"]
                row["residual_median_mm"] = fit.stats["residual_median_mm"]
                row["verdict"] = fit.quality.get("verdict")
                row["off_model_share"] = max(v["off_model_share"] for v in fit.quality["views"].values())
                seg = fit.stats.get("segmentation", {})
                row["truncated"] = "+".join(v for v, s in seg.items() if s.get("truncated")) or "-"
            except Exception as e:   # report and go on: a benchmark, not a test
                row["error"] = f"{type(e).__name__}: {e}"
                if args.verbose:
                    traceback.print_exc()
            rows[mode].append(row)
            print(f"  depth body {key} ({mode} arms): " + (row.get("error") or
                  f"{row['mean_mm']:.1f} mm (oracle {row['oracle_mean_mm']:.1f}), {row['seconds']:.2f} s"),
                  file=sys.stderr, flush=True)
    return rows


def report_arm_init(by_mode: dict[str, dict]) -> None:
    """Side by side: the summaries of each --arm-init mode, and the ratio to the first mode."""
    modes = list(by_mode)
    base = by_mode[modes[0]]
    print("## Initial arm pose: " + " vs ".join(modes) + " (same bodies, same process)\n")
    print("fixed = the first stage from three fixed arm starts (rest, 20, 6 deg), the best kept; data = "
          "one start, the arms' abduction read from each view's points (core/fit/init_pose.py). "
          f"Ratios against `{modes[0]}`. Times on a shared machine are upper bounds.\n")
    rows = []
    for m in modes:
        s = by_mode[m]
        rows.append([m, s["n"], f1(s["mean_mm"]["mean"]), f1(s["mean_mm"]["mean"] / base["mean_mm"]["mean"], 3),
                     f1(s["seconds"]["median"], 2), f1(s["cpu_s"]["median"], 2),
                     f1(s["cpu_s"]["median"] / base["cpu_s"]["median"], 2),
                     f"{s.get('good', 0)}/{s['n']}", f1(100 * s.get("max_off_model_share", float("nan")), 2)])
    print(table(["arm start", "bodies", "mean vertex error (mm)", "error ratio", "median wall (s)",
                 "median CPU (s)", "CPU ratio", "verdict good", "max % points off the model"], rows) + "\n")


def report_depth(model, rows: list[dict]) -> dict:
    print("## 1. Depth path: front + back depth images (Kinect v1 640x480, Kinect v1 noise)\n")
    print("Per body. Vertex errors are centroid aligned unless marked raw (see the note below); "
          "oracle = the true rest mesh projected onto the shape space; residual = data points to the "
          "fitted posed surface; truncated = views whose person touches the image border; "
          "time = `personalize_depth` only (one core).\n")
    hdr = ["body", "dist (m)", "true height (m)", "mean (mm)", "median (mm)", "raw mean (mm)",
           "oracle mean (mm)", "oracle median (mm)", "mean / oracle", "height err (mm)",
           "residual mean/median (mm)", "truncated", "time (s)"]
    out = []
    for r in rows:
        if "error" in r:
            out.append([r["key"], f1(r["distance_m"], 2)] + ["-"] * 10 + [f"failed: {r['error']}"])
            continue
        out.append([r["key"], f1(r["distance_m"], 2), f1(r["true_height_m"], 3), f1(r["mean_mm"]),
                    f1(r["median_mm"]), f1(r["raw_mean_mm"]), f1(r["oracle_mean_mm"]), f1(r["oracle_median_mm"]),
                    f1(r["mean_mm"] / r["oracle_mean_mm"], 2), f"{r['height_error_mm']:+.1f}",
                    f"{r['residual_mean_mm']:.1f} / {r['residual_median_mm']:.1f}", r["truncated"],
                    f1(r["seconds"], 2)])
    print(table(hdr, out) + "\n")
    ok = [r for r in rows if "error" not in r]
    s = {k: summarise(ok, k) for k in ("mean_mm", "median_mm", "raw_mean_mm", "oracle_mean_mm",
                                         "oracle_median_mm", "seconds", "cpu_s", "synth_s")}
    s["abs_height_error_mm"] = summarise([{"v": abs(r["height_error_mm"])} for r in ok], "v")
    s["height_error_mm"] = summarise(ok, "height_error_mm")
    s["n"], s["failed"] = len(ok), len(rows) - len(ok)
    s["good"] = sum(r.get("verdict") == "good" for r in ok)
    s["max_off_model_share"] = max((r.get("off_model_share", 0.0) for r in ok), default=float("nan"))
    s["per_body_within_oracle"] = sum(r["mean_mm"] <= GOAL_DEPTH_ORACLE_FACTOR * r["oracle_mean_mm"]
                                      + GOAL_DEPTH_ORACLE_PLUS_MM for r in ok)
    s["per_body_le_10mm"] = sum(r["mean_mm"] <= GOAL_DEPTH_MEAN_MM for r in ok)
    print(f"Summary over {s['n']} bodies ({s['failed']} failed):\n")
    hdr = ["quantity", "mean over bodies", "median over bodies", "min", "max"]
    out = []
    for label, k in (("mean vertex error, aligned (mm)", "mean_mm"), ("median vertex error, aligned (mm)", "median_mm"),
                     ("mean vertex error, raw (mm)", "raw_mean_mm"), ("oracle mean error (mm)", "oracle_mean_mm"),
                     ("oracle median error (mm)", "oracle_median_mm"), ("height error (mm)", "height_error_mm"),
                     ("abs. height error (mm)", "abs_height_error_mm"), ("personalize_depth wall time (s)", "seconds"),
                     ("personalize_depth CPU time of this process (s)", "cpu_s"),
                     ("synth (not timed for the goal) (s)", "synth_s")):
        v = s[k]
        nd = 2 if k in ("seconds", "cpu_s", "synth_s") else 1
        out.append([label, f1(v["mean"], nd), f1(v["median"], nd), f1(v["min"], nd), f1(v["max"], nd)])
    print(table(hdr, out) + "\n")
    s["height_bands"] = report_height_bands(model, ok)
    return s


# --- 2. scan path ------------------------------------------------------------------------------

Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])    # model (x, y, z) Z-up -> (x, z, -y) Y-up


def write_scan(model, true_rest, yaw, offset, path: Path) -> None:
    import trimesh

    posed = model.pose_mesh(true_rest, named_pose(model, "scan")).vertices
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ Y_UP     # heading about the scanner's +Y
    trimesh.Trimesh(posed @ R.T + offset, model.triangles, process=False).export(path)


def run_scan(model, sampler, keys, args, work: Path) -> list[dict]:
    rng = np.random.default_rng([args.seed, 1])
    rows = []
    for key in keys:
        yaw = float(rng.uniform(0, 2 * np.pi))
        offset = rng.uniform(-1.0, 1.0, 3)
        row = {"key": key, "yaw_deg": float(np.degrees(yaw))}
        try:
            _, verts = sampler.heldout(int(key))
            true_rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
            path = work / f"scan_{key}.ply"
            write_scan(model, true_rest, yaw, offset, path)
            t, c = time.perf_counter(), time.process_time()
            fit = personalize_scan(model, path)
            row["seconds"] = time.perf_counter() - t
            row["cpu_s"] = time.process_time() - c
            row.update(vertex_errors(model, fit.shape, true_rest))
            row["residual_mean_mm"] = fit.stats["residual_mean_mm"]
            row["residual_median_mm"] = fit.stats["residual_median_mm"]
            row["heading"] = f"{fit.stats['scan']['up']}-up {fit.stats['scan']['heading_deg']}"
        except Exception as e:
            row["error"] = f"{type(e).__name__}: {e}"
            if args.verbose:
                traceback.print_exc()
        rows.append(row)
        print(f"  scan body {key}: " + (row.get("error") or
              f"{row['mean_mm']:.1f} mm (oracle {row['oracle_mean_mm']:.1f}), {row['seconds']:.2f} s"),
              file=sys.stderr, flush=True)
    return rows


def report_scan(model, rows: list[dict]) -> dict:
    print("## 2. Scan path: noise-free full scans (PLY mesh, Y up, random heading and offset)\n")
    print("Per body; the same metrics; yaw = the scan's random heading about its vertical, "
          "found = the up axis and 90-degree heading personalize_scan's coarse search picked "
          "(the rest of the heading is left to the fit's root rotation); time = `personalize_scan`.\n")
    hdr = ["body", "yaw (deg)", "found", "mean (mm)", "median (mm)", "raw mean (mm)", "oracle mean (mm)",
           "oracle median (mm)", "mean / oracle", "height err (mm)", "residual mean/median (mm)", "time (s)"]
    out = []
    for r in rows:
        if "error" in r:
            out.append([r["key"], f1(r["yaw_deg"], 0)] + ["-"] * 9 + [f"failed: {r['error']}"])
            continue
        out.append([r["key"], f1(r["yaw_deg"], 0), r["heading"], f1(r["mean_mm"]), f1(r["median_mm"]),
                    f1(r["raw_mean_mm"]), f1(r["oracle_mean_mm"]), f1(r["oracle_median_mm"]),
                    f1(r["mean_mm"] / r["oracle_mean_mm"], 2), f"{r['height_error_mm']:+.1f}",
                    f"{r['residual_mean_mm']:.1f} / {r['residual_median_mm']:.1f}", f1(r["seconds"], 2)])
    print(table(hdr, out) + "\n")
    ok = [r for r in rows if "error" not in r]
    s = {k: summarise(ok, k) for k in ("mean_mm", "median_mm", "raw_mean_mm", "oracle_mean_mm",
                                         "oracle_median_mm", "height_error_mm", "seconds", "cpu_s")}
    s["abs_height_error_mm"] = summarise([{"v": abs(r["height_error_mm"])} for r in ok], "v")
    s["n"], s["failed"] = len(ok), len(rows) - len(ok)
    s["good"] = sum(r.get("verdict") == "good" for r in ok)
    s["max_off_model_share"] = max((r.get("off_model_share", 0.0) for r in ok), default=float("nan"))
    s["per_body_within_oracle"] = sum(r["mean_mm"] <= GOAL_SCAN_ORACLE_FACTOR * r["oracle_mean_mm"] for r in ok)
    print(f"Summary over {s['n']} scans ({s['failed']} failed):\n")
    hdr = ["quantity", "mean over bodies", "median over bodies", "min", "max"]
    out = []
    for label, k in (("mean vertex error, aligned (mm)", "mean_mm"), ("median vertex error, aligned (mm)", "median_mm"),
                     ("mean vertex error, raw (mm)", "raw_mean_mm"), ("oracle mean error (mm)", "oracle_mean_mm"),
                     ("oracle median error (mm)", "oracle_median_mm"), ("height error (mm)", "height_error_mm"),
                     ("abs. height error (mm)", "abs_height_error_mm"), ("personalize_scan wall time (s)", "seconds"),
                     ("personalize_scan CPU time of this process (s)", "cpu_s")):
        v = s[k]
        nd = 2 if k in ("seconds", "cpu_s") else 1
        out.append([label, f1(v["mean"], nd), f1(v["median"], nd), f1(v["min"], nd), f1(v["max"], nd)])
    print(table(hdr, out) + "\n")
    s["height_bands"] = report_height_bands(model, ok)
    return s


# --- 3. the real frame -------------------------------------------------------------------------

def run_real(model, args, out: Path) -> dict | None:
    print("## 3. Real Kinect v1 frame (five_people.pcd): one person, back view, one-view fit\n")
    pcd = Path(args.pcd)
    if not pcd.is_file():
        print(f"Skipped: {pcd} is absent.\n")
        return None
    try:
        from core.io.depth import read_point_cloud

        cloud = read_point_cloud(pcd)
    except Exception as e:
        print(f"Skipped: cannot read {pcd} ({type(e).__name__}: {e}).\n")
        return None
    camera = Camera.preset("kinect1-registered")
    P, valid = cloud.as_grid()
    pose0 = turned_pose(model, np.pi)
    t = time.perf_counter()
    view, seg, _ = view_from_points(model, P, valid, camera, "back", pose0, pixel=tuple(args.pixel),
                                    far=10.0, source=pcd)
    t_seg = time.perf_counter() - t
    t = time.perf_counter()
    fit = personalize(model, [view], [pose0])
    t_fit = time.perf_counter() - t
    posed = model.pose(fit.shape, fit.poses[0]).vertices
    normals = vertex_normals(posed, model.triangles)
    vis = visible_vertices(model, posed, normals, view)
    d_model, _ = view.tree.query(posed[vis])
    d_model *= 1000
    res = {"file": str(pcd), "pixel": list(args.pixel), "points": int(len(view.points)),
           "distance_m": float(seg.distance_m), "truncated": bool(seg.truncated), "cut_sides": list(seg.cut_sides),
           "segment_height_m": float(seg.height_m),
           "top_above_floor_m": None if seg.top_above_floor_m is None else float(seg.top_above_floor_m),
           "floor": seg.floor is not None,
           "residual_mean_mm": fit.stats["residual_mean_mm"], "residual_median_mm": fit.stats["residual_median_mm"],
           "visible_vertices": int(len(vis)),
           "model_to_data_mean_mm": float(d_model.mean()), "model_to_data_median_mm": float(np.median(d_model)),
           "visible_within_50mm": float(np.mean(d_model <= 50.0)),
           "fitted_height_m": model.height(fit.shape), "segment_s": t_seg, "fit_s": t_fit}
    quality = fit_quality(model, fit.shape, fit.poses, fit.views)
    res["quality"] = quality
    print("**No ground truth exists for this frame**: the person's true shape, height and pose are "
          "unknown, so only the residual (how well the fitted surface explains the points) and the "
          "picture below can be judged; a small residual does not prove a correct shape.\n")
    hdr = ["quantity", "value"]
    rows = [["person pixel (u, v)", f"({args.pixel[0]}, {args.pixel[1]})"],
            ["person points", res["points"]],
            ["median distance (m)", f1(res["distance_m"], 2)],
            ["truncated", f"{res['truncated']} ({', '.join(res['cut_sides']) or '-'})"],
            ["floor found", res["floor"]],
            ["visible extent of the segment (m)", f1(res["segment_height_m"], 3)],
            ["top of the segment above the floor (m; a rough stature cue, not ground truth)",
             f1(res["top_above_floor_m"], 3) if res["top_above_floor_m"] is not None else "-"],
            ["fitted height (m)", f1(res["fitted_height_m"], 3)],
            ["residual data -> surface, mean / median (mm)",
             f"{res['residual_mean_mm']:.1f} / {res['residual_median_mm']:.1f}"],
            ["visible model vertices -> nearest data point, mean / median (mm)",
             f"{res['model_to_data_mean_mm']:.1f} / {res['model_to_data_median_mm']:.1f} ({res['visible_vertices']} vertices)"],
            ["share of those vertices within 50 mm of a data point",
             f"{100 * res['visible_within_50mm']:.0f} %"],
            ["quality verdict (core/fit/quality.py)", f"{quality['verdict']}"
             + (f": {'; '.join(quality['warnings'])}" if quality["warnings"] else "")],
            ["points off the model (> 40 mm) by part",
             ", ".join(f"{k} {100 * v['off_model_share']:.1f} %" for k, v in quality["views"]["back"]["parts"].items()
                       if v.get("points"))],
            ["segmentation + alignment time (s)", f1(t_seg, 2)],
            ["personalize (one view) wall time (s)", f1(t_fit, 2)]]
    print(table(hdr, rows) + "\n")
    png = out / "five_people_overlay.png"
    try:
        overlay(png, P, valid, camera, seg, view, posed, vis, d_model)
        res["overlay"] = str(png)
        print(f"Overlay picture: `{png}`\n")
    except ImportError as e:
        print(f"No overlay picture: matplotlib is not installed ({e}).\n")
    return res


def overlay(png: Path, P, valid, camera, seg, view, posed, vis, d_mm, vmax: float = 100.0) -> None:
    """Picture: the frame (light), the person's depth pixels (gray) and the fitted mesh's visible
    vertices projected into the image, coloured by their distance to the nearest data point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    H, W = valid.shape
    vc = transform(view.cam_from_model, posed[vis])
    uv_mesh = camera.project(vc)
    order = np.argsort(-vc[:, 2])            # far first, so nearer vertices are drawn on top
    uv_mesh, d_show = uv_mesh[order], d_mm[order]
    # background: the whole frame's depth, light; the person's pixels: uniform gray
    z = np.where(valid, P[..., 2], np.nan)
    zn = (z - np.nanmin(z)) / max(1e-9, np.nanmax(z) - np.nanmin(z))
    img = np.where(valid, 0.97 - 0.12 * zn, 1.0)
    if seg.pixels is not None:
        img[seg.pixels[:, 1], seg.pixels[:, 0]] = 0.62
    else:
        uv = np.round(camera.project(seg.points)).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        img[uv[ok, 1], uv[ok, 0]] = 0.62
    rgb = np.repeat(img[..., None], 3, axis=2)

    fig, axes = plt.subplots(1, 2, figsize=(15, 6.4), gridspec_kw={"width_ratios": [1.33, 1]})
    u0, v0, u1, v1 = seg.person_pixel_bbox or (0, 0, W - 1, H - 1)
    inside = (uv_mesh[:, 0] > -50) & (uv_mesh[:, 0] < W + 50) & (uv_mesh[:, 1] > -50) & (uv_mesh[:, 1] < H + 50)
    if inside.any():
        u0, v0 = min(u0, uv_mesh[inside, 0].min()), min(v0, uv_mesh[inside, 1].min())
        u1, v1 = max(u1, uv_mesh[inside, 0].max()), max(v1, uv_mesh[inside, 1].max())
    m = 15
    for ax, crop in zip(axes, (False, True)):
        ax.imshow(rgb, interpolation="nearest")
        sc = ax.scatter(uv_mesh[:, 0], uv_mesh[:, 1], s=1.5 if not crop else 5.0, c=d_show, cmap="turbo",
                        vmin=0, vmax=vmax, marker=".", linewidths=0)
        if crop:
            ax.set_xlim(u0 - m, u1 + m)
            ax.set_ylim(v1 + m, v0 - m)
            ax.set_title("zoom on the person")
        else:
            ax.set_xlim(-0.5, W - 0.5)
            ax.set_ylim(H - 0.5, -0.5)
            ax.set_title("gray: the person's depth pixels (nearest person, seen from the back);\n"
                         "dots: the fitted mesh's camera-visible vertices", fontsize=10)
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
    cb = fig.colorbar(sc, ax=axes, shrink=0.85, pad=0.02, extend="max")
    cb.set_label("fitted vertex to the nearest data point (mm)")
    fig.suptitle("five_people.pcd, one-view fit: no ground truth exists for this frame", fontsize=11)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


# --- main --------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Prints Markdown tables; writes results.json and the overlay PNG to --out.")
    ap.add_argument("--bodies", type=int, default=20, help="held-out bodies for the depth path (default 20)")
    ap.add_argument("--first-key", type=int, default=100, help="first held-out body key (default 100)")
    ap.add_argument("--scan-bodies", type=int, default=None,
                    help="bodies for the scan path, the first N of the same keys (default: --bodies)")
    ap.add_argument("--min-distance", type=float, default=2.0, help="m (default 2.0)")
    ap.add_argument("--max-distance", type=float, default=3.0, help="m (default 3.0)")
    ap.add_argument("--camera", default="kinect1", help="camera preset of the synthetic views (default kinect1)")
    ap.add_argument("--noise", default="kinect1", help="noise model (default kinect1)")
    ap.add_argument("--pose", default="scan", help="named pose of the synthetic person (default scan)")
    ap.add_argument("--camera-height", type=float, default=1.0, help="m above the floor (default 1.0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of distances, noise, re-posing, scan frames")
    ap.add_argument("--pcd", default=str(DEFAULT_PCD), help="the real frame (default ../shared/data/real/five_people.pcd)")
    ap.add_argument("--pixel", type=int, nargs=2, default=(528, 278), metavar=("U", "V"),
                    help="a pixel on the person to fit in the real frame (default 528 278: the nearest)")
    ap.add_argument("--out", default=str(DEFAULT_OUT),
                    help="folder for results.json and the overlay PNG (default out/bench_personalize, git-ignored)")
    ap.add_argument("--keep-data", action="store_true", help="keep the synthetic images and scans in OUT/data")
    ap.add_argument("--skip", nargs="*", default=(), choices=("depth", "scan", "real"), help="parts to skip")
    ap.add_argument("--verbose", action="store_true", help="tracebacks of failed bodies")
    ap.add_argument("--arm-init", nargs="+", default=["data"], choices=("fixed", "data"),
                    help="initial arm pose of the depth fits (default data); several: each body fitted with "
                         "each, compared side by side (the goals use the last)")
    args = ap.parse_args(argv)
    if args.scan_bodies is None:
        args.scan_bodies = args.bodies
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    t_start = time.perf_counter()
    affinity = pin_one_cpu()
    print("# Personalization benchmark\n")
    print(f"Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs; OMP/OPENBLAS/MKL_NUM_THREADS=1, {affinity}.\n")
    t = time.perf_counter()
    model = load_model()
    from core.body.makehuman import BodySampler

    sampler = BodySampler()
    print(f"Model: {model.n_vertices} vertices, {model.n_components} shape components, {model.dofs.size} pose "
          f"parameters; model + MakeHuman assets loaded in {time.perf_counter() - t:.1f} s (not timed below).\n")
    print("Note on the vertex errors: a depth camera (or a scan in its own frame) cannot tell where the "
          "body sits in the model frame, because a constant offset of the whole rest mesh is absorbed by the "
          "root translation. The headline errors therefore translate the fitted rest mesh so its centroid "
          "matches the true rest mesh's (\"aligned\"); the raw, unaligned mean is shown as well. The oracle "
          "(true rest mesh projected onto the shape space, `rest_vertices(project(true))`) is aligned the "
          "same way; it is the best any fit in this shape space can do.\n")

    keys = list(range(args.first_key, args.first_key + args.bodies))
    distances = np.random.default_rng([args.seed, 0]).uniform(args.min_distance, args.max_distance, len(keys))
    results = {"args": vars(args) | {"pixel": list(args.pixel)}, "affinity": affinity}
    goals = []
    tmp = tempfile.TemporaryDirectory(prefix="bench_personalize_")
    work = out / "data" if args.keep_data else Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    try:
        if "depth" not in args.skip and keys:
            print(f"Running the depth path on {len(keys)} bodies (progress on stderr) ...\n", file=sys.stderr)
            by_mode = run_depth_modes(model, sampler, keys, distances, args, work, args.arm_init)
            summaries = {}
            for mode in args.arm_init:
                if len(args.arm_init) > 1:
                    print(f"### Initial arms: {mode}\n")
                summaries[mode] = report_depth(model, by_mode[mode])
            if len(args.arm_init) > 1:
                report_arm_init(summaries)
                results["depth_by_arm_init"] = {m: {"bodies": by_mode[m], "summary": summaries[m]} for m in by_mode}
            rows, s = by_mode[args.arm_init[-1]], summaries[args.arm_init[-1]]
            results["depth"] = {"bodies": rows, "summary": s}
            m, o, tm = s["mean_mm"]["mean"], s["oracle_mean_mm"]["mean"], s["seconds"]["median"]
            lim = GOAL_DEPTH_ORACLE_FACTOR * o + GOAL_DEPTH_ORACLE_PLUS_MM
            goals += [
                ("depth: mean vertex error (aligned) <= 10 mm", f"{m:.1f} mm "
                 f"({s['per_body_le_10mm']}/{s['n']} bodies)", yes(m <= GOAL_DEPTH_MEAN_MM and s["failed"] == 0)),
                ("depth: mean error <= 1.5 x oracle + 2 mm", f"{m:.1f} vs 1.5 x {o:.1f} + 2 = {lim:.1f} mm "
                 f"({s['per_body_within_oracle']}/{s['n']} bodies)", yes(m <= lim and s["failed"] == 0)),
                ("depth: median personalize_depth time <= 2 s", f"{tm:.2f} s wall (min {s['seconds']['min']:.2f}, "
                 f"max {s['seconds']['max']:.2f})", yes(tm <= GOAL_DEPTH_MEDIAN_S)),
            ]
        if "scan" not in args.skip and args.scan_bodies > 0:
            scan_keys = list(range(args.first_key, args.first_key + args.scan_bodies))
            print(f"Running the scan path on {len(scan_keys)} bodies ...\n", file=sys.stderr)
            rows = run_scan(model, sampler, scan_keys, args, work)
            s = report_scan(model, rows)
            results["scan"] = {"bodies": rows, "summary": s}
            m, o = s["mean_mm"]["mean"], s["oracle_mean_mm"]["mean"]
            goals.append(("scan: mean error <= 1.1 x oracle", f"{m:.1f} vs 1.1 x {o:.1f} = "
                          f"{GOAL_SCAN_ORACLE_FACTOR * o:.1f} mm ({s['per_body_within_oracle']}/{s['n']} bodies)",
                          yes(m <= GOAL_SCAN_ORACLE_FACTOR * o and s["failed"] == 0)))
            goals.append(("scan: median personalize_scan time (no goal)", f"{s['seconds']['median']:.2f} s", "-"))
        if "real" not in args.skip:
            res = run_real(model, args, out)
            results["real"] = res
            if res is not None:
                goals.append(("real frame: residual (no ground truth exists)",
                              f"mean {res['residual_mean_mm']:.1f} / median {res['residual_median_mm']:.1f} mm, "
                              f"fitted height {res['fitted_height_m']:.3f} m", "n/a"))
    finally:
        tmp.cleanup()

    print("## Goals\n")
    print("Errors are means over bodies of each body's mean vertex error, centroid aligned; "
          "'n bodies' counts the bodies that meet the goal on their own.\n")
    print(table(["goal", "measured", "met"], goals) + "\n")
    total = time.perf_counter() - t_start
    results["total_s"] = total
    (out / "results.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(f"Total benchmark time {total:.0f} s. Results: `{out / 'results.json'}`.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
