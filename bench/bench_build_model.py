"""Benchmark of the body-model build: wall time and peak memory for S sampled bodies.

Issue: "Benchmark: build time and peak memory for S = 1000 and S = 2000. Goal: S = 2000 in under
60 s with under 3 GB peak memory on this 2-core machine."

Two parts, both print tables only (nothing is asserted):

1. End to end. ``python -m core build-model --samples S --components 20 --out TMP.npz`` (asset
   loading, sampling, PCA, joint regressor, rig, save), each run in a fresh subprocess, so the
   peak memory is that process's own. Wall time is measured around the child (interpreter
   start-up and imports included). Peak RSS is the child's ``VmHWM`` read from
   ``/proc/self/status`` by a tiny wrapper just before it exits; ``VmHWM`` belongs to the
   process's own address space, created at exec. The child's ``ru_maxrss`` from ``os.wait4`` is
   printed as a cross-check; on Linux it can also count the parent's resident size at spawn
   (the kernel carries the pre-exec address space's high-water mark over into ``ru_maxrss``),
   so these runs happen first, while this process is still small.

2. Stages, in this process: loading the assets (``BodySampler`` construction), sampling the
   corpus, PCA through the S x S Gram matrix (``build_shape_space``), and as the baseline the
   same PCA by a thin SVD of the centred data matrix in float64. Both PCAs are checked to agree
   (the leading 20 eigenvalues and the 20-dimensional subspace). The explicit 3P x 3P covariance
   is not run (its size is printed).

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_build_model.py [--sizes 1000 2000] [--runs 3]

GB here means 10^9 bytes.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

GOAL_SECONDS = 60.0
GOAL_GB = 3.0
GOAL_S = 2000
COMPONENTS = 20
GB = 1e9

# Runs `python -m core ARGS...` in this (fresh) interpreter, then writes its own peak memory to
# the JSON file named by argv[1], whatever the exit status.
WRAPPER = r"""
import json, resource, runpy, sys
report, args = sys.argv[1], sys.argv[2:]
sys.argv = ["core"] + args
rc = 0
try:
    runpy.run_module("core", run_name="__main__", alter_sys=True)
except SystemExit as e:
    rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
finally:
    hwm_kb = None
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    hwm_kb = int(line.split()[1])
    except OSError:
        pass
    with open(report, "w") as f:
        json.dump({"vmhwm_kb": hwm_kb,
                   "ru_maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}, f)
sys.exit(rc)
"""


# ---- helpers -------------------------------------------------------------------------------

def _status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _reset_peak() -> bool:
    """Reset this process's VmHWM to its current RSS (Linux >= 4.0); False if not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _fmt_stats(values: list[float], fmt: str = "{:.2f}") -> tuple[str, str, str]:
    return (fmt.format(statistics.median(values)), fmt.format(min(values)), fmt.format(max(values)))


def _blas_info() -> str:
    try:
        from threadpoolctl import threadpool_info  # optional
        info = threadpool_info()
        return ", ".join(f"{d.get('internal_api')} {d.get('version')} ({d.get('num_threads')} threads)"
                         for d in info) or "unknown"
    except Exception:
        pass
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg["Build Dependencies"]["blas"]
        return f"{blas.get('name')} {blas.get('version')}"
    except Exception:
        return "unknown"


def _mem_total_gb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024 / GB
    except OSError:
        pass
    return None


# ---- part 1: end-to-end builds in subprocesses ---------------------------------------------

def run_build(S: int, tmp: Path, tag: str) -> dict:
    out = tmp / f"model_{S}_{tag}.npz"
    report = tmp / f"mem_{S}_{tag}.json"
    log = tmp / f"log_{S}_{tag}.txt"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, "-c", WRAPPER, str(report), "build-model", "--samples", str(S),
           "--components", str(COMPONENTS), "--out", str(out)]
    with open(log, "wb") as logf:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=logf, stderr=subprocess.STDOUT)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    text = log.read_text(errors="replace")
    if p.returncode != 0:
        raise RuntimeError(f"build-model --samples {S} failed (exit {p.returncode}):\n{text}")
    mem = json.loads(report.read_text())
    size = out.stat().st_size
    out.unlink()
    hwm_kb = mem.get("vmhwm_kb")
    return {
        "wall": wall,
        "cpu": ru.ru_utime + ru.ru_stime,
        "peak_gb": (hwm_kb if hwm_kb is not None else mem["ru_maxrss_kb"]) * 1024 / GB,
        "ru_maxrss_gb": ru.ru_maxrss * 1024 / GB,
        "file_mb": size / 1e6,
        "log": text.strip().splitlines(),
    }


def bench_end_to_end(sizes: list[int], runs: int) -> dict[int, list[dict]]:
    print("## End to end: `python -m core build-model --samples S --components 20` "
          "(fresh subprocess per run)\n")
    parent_kb = _status_kb("VmRSS")
    if parent_kb is not None:
        print(f"(benchmark process RSS when spawning: {parent_kb * 1024 / GB:.3f} GB)\n")
    results: dict[int, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_build_model_") as d:
        tmp = Path(d)
        for S in sizes:
            results[S] = []
            for r in range(runs):
                res = run_build(S, tmp, str(r))
                results[S].append(res)
                print(f"S={S} run {r + 1}/{runs}: wall {res['wall']:.2f} s, CPU {res['cpu']:.2f} s, "
                      f"peak RSS {res['peak_gb']:.3f} GB (wait4 ru_maxrss {res['ru_maxrss_gb']:.3f} GB), "
                      f"model {res['file_mb']:.1f} MB")
                for line in res["log"]:
                    print(f"    | {line}")
    print()
    print("| S | runs | wall median (s) | wall min (s) | wall max (s) | CPU median (s) "
          "| peak RSS median (GB) | peak RSS min (GB) | peak RSS max (GB) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for S, rs in results.items():
        w = _fmt_stats([r["wall"] for r in rs])
        c = _fmt_stats([r["cpu"] for r in rs])
        m = _fmt_stats([r["peak_gb"] for r in rs], "{:.3f}")
        print(f"| {S} | {len(rs)} | {w[0]} | {w[1]} | {w[2]} | {c[0]} | {m[0]} | {m[1]} | {m[2]} |")
    print()
    return results


# ---- part 2: stages in this process --------------------------------------------------------

def _svd_pca(body: np.ndarray):
    """Thin SVD of the centred (S, 3P) data in float64: eigenvalues s^2 / S and rows of Vt."""
    S = body.shape[0]
    X = body.reshape(S, -1).astype(np.float64)
    X -= X.mean(axis=0)
    _, s, vt = np.linalg.svd(X, full_matrices=False)
    return s ** 2 / S, vt


def _compare(space, lam_svd: np.ndarray, vt: np.ndarray) -> dict:
    from scipy.linalg import subspace_angles

    R = len(space.variances)
    lam_g = space.variances
    rel = np.abs(lam_g - lam_svd[:R]) / lam_svd[:R]
    A = space.basis.reshape(R, -1)           # (R, 3P), rows orthonormal
    B = vt[:R]
    cos = np.linalg.svd(A @ B.T, compute_uv=False)
    angles = subspace_angles(A.T, B.T)      # accurate for small angles too
    per_vector = np.abs(np.sum(A * B, axis=1))  # |cos| between matching eigenvectors
    gap = lam_svd[R - 1] / lam_svd[R] if len(lam_svd) > R else float("inf")
    return {"max_rel_eig": float(rel.max()), "min_cos": float(cos.min()),
            "max_angle": float(angles.max()), "min_vec_cos": float(per_vector.min()),
            "worst_vec": int(per_vector.argmin()) + 1, "gap": float(gap)}


def bench_stages(sizes: list[int], runs: int, svd_runs: int) -> dict[int, dict]:
    from core.body import makehuman
    from core.body.shape_space import build_shape_space

    can_reset = _reset_peak()
    print("## Stages (one process; peak RSS = this process's high-water mark during the stage, "
          "absolute, including what earlier stages still hold)\n")
    if not can_reset:
        print("(/proc/self/clear_refs not writable: per-stage peak RSS not available)\n")
    root = makehuman.asset_root()
    out: dict[int, dict] = {}

    def timed(fn, *args):
        # fn and its arguments are passed, not closed over: the loop below `del`s what it is done
        # with (the peak memory of the next stage must not count it), and a closure over a
        # deleted name is an undefined name
        _reset_peak()
        t0 = time.perf_counter()
        val = fn(*args)
        dt = time.perf_counter() - t0
        hwm = _status_kb("VmHWM") if can_reset else None
        return val, dt, (hwm * 1024 / GB if hwm is not None else None)

    for S in sizes:
        rec = {k: [] for k in ("load", "sample", "gram", "svd")}
        mem = {k: [] for k in rec}
        comparison = None
        for r in range(max(runs, svd_runs)):
            sampler, dt, m = timed(makehuman.BodySampler, root)
            if r < runs:
                rec["load"].append(dt); mem["load"].append(m)
            corpus, dt, m = timed(sampler.corpus, S, 0)
            if r < runs:
                rec["sample"].append(dt); mem["sample"].append(m)
            body = corpus.body
            del corpus, sampler
            space, dt, m = timed(build_shape_space, body, COMPONENTS)
            if r < runs:
                rec["gram"].append(dt); mem["gram"].append(m)
            if r < svd_runs:
                (lam_svd, vt), dt, m = timed(_svd_pca, body)
                rec["svd"].append(dt); mem["svd"].append(m)
                comparison = _compare(space, lam_svd, vt)
                del lam_svd, vt
            del space, body
            print(f"S={S} run {r + 1}: " + ", ".join(
                f"{k} {rec[k][r]:.2f} s" for k in rec if len(rec[k]) > r))
        out[S] = {"t": rec, "mem": mem, "cmp": comparison}
    print()
    return out


# ---- report --------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description="Benchmark the body-model build (python -m core build-model): wall time and "
                    "peak RSS per S in fresh subprocesses, plus per-stage timings with a thin-SVD "
                    "baseline for the Gram-matrix PCA. Prints tables; asserts nothing.")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 2000], metavar="S",
                    help="corpus sizes S (default: 1000 2000)")
    ap.add_argument("--runs", type=int, default=3,
                    help="runs per S for the end-to-end builds and the stage timings (default 3)")
    ap.add_argument("--svd-runs", type=int, default=1,
                    help="runs of the slow thin-SVD baseline per S (default 1: it takes about a "
                         "minute at S = 2000 on 2 cores); 0 skips it")
    ap.add_argument("--skip-end-to-end", action="store_true", help="only the stage timings")
    ap.add_argument("--skip-stages", action="store_true", help="only the end-to-end builds")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.svd_runs < 0 or any(S < COMPONENTS + 1 for S in args.sizes):
        ap.error(f"need --runs >= 1, --svd-runs >= 0 and every S > {COMPONENTS}")

    t_start = time.perf_counter()
    mt = _mem_total_gb()
    print("# Body-model build benchmark\n")
    print(f"- machine: {os.cpu_count()} logical CPUs, "
          f"{f'{mt:.1f} GB RAM' if mt else 'RAM unknown'}, {platform.platform()}")
    print(f"- python {platform.python_version()}, numpy {np.__version__}, BLAS: {_blas_info()}")
    print(f"- sizes {args.sizes}, runs {args.runs}, SVD baseline runs {args.svd_runs}, "
          f"components {COMPONENTS}; GB = 10^9 bytes\n")

    e2e = {} if args.skip_end_to_end else bench_end_to_end(args.sizes, args.runs)
    stages = {} if args.skip_stages else bench_stages(args.sizes, args.runs, args.svd_runs)

    print("# Summary\n")
    if e2e:
        print(f"## End to end (median of {args.runs} runs; goal: S = {GOAL_S} in < {GOAL_SECONDS:.0f} s "
              f"with < {GOAL_GB:.0f} GB peak RSS)\n")
        print("| S | median wall time (s) | min / max (s) | peak RSS (GB) | min / max (GB) "
              "| goal (60 s / 3 GB) met |")
        print("|---:|---:|---:|---:|---:|:---|")
        for S, rs in e2e.items():
            w = [r["wall"] for r in rs]
            m = [r["peak_gb"] for r in rs]
            ok = statistics.median(w) < GOAL_SECONDS and statistics.median(m) < GOAL_GB
            note = "" if S == GOAL_S else " (goal is stated for S = 2000)"
            print(f"| {S} | {statistics.median(w):.2f} | {min(w):.2f} / {max(w):.2f} | "
                  f"{statistics.median(m):.3f} | {min(m):.3f} / {max(m):.3f} | "
                  f"{'yes' if ok else 'no'}{note} |")
        print()
    if stages:
        print(f"## Stages (median of runs: {args.runs} for load/sample/Gram, {args.svd_runs} for SVD)\n")
        print("| S | load assets (s) | sample corpus (s) | PCA via Gram (s) | PCA via thin SVD (s) "
              "| SVD / Gram | peak RSS Gram (GB) | peak RSS SVD (GB) |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for S, st in stages.items():
            t, mem = st["t"], st["mem"]
            med = {k: (statistics.median(v) if v else None) for k, v in t.items()}
            pk = {k: (max(x for x in v if x is not None) if v and any(x is not None for x in v)
                      else None) for k, v in mem.items()}
            svd = f"{med['svd']:.2f}" if med["svd"] is not None else "not run"
            ratio = f"{med['svd'] / med['gram']:.1f}x" if med["svd"] is not None else "-"
            fm = lambda x: f"{x:.3f}" if x is not None else "n/a"  # noqa: E731
            print(f"| {S} | {med['load']:.2f} | {med['sample']:.2f} | {med['gram']:.2f} | {svd} "
                  f"| {ratio} | {fm(pk['gram'])} | {fm(pk['svd'])} |")
        print()
        if any(st["cmp"] for st in stages.values()):
            print(f"### Gram vs SVD agreement (leading {COMPONENTS} components)\n")
            print("| S | max rel. diff eigenvalues | min singular value of Phi_gram^T Phi_svd "
                  "| max principal angle (rad) | min per-vector abs(cos) (component) | lam_20 / lam_21 |")
            print("|---:|---:|---:|---:|---:|---:|")
            for S, st in stages.items():
                c = st["cmp"]
                if c:
                    print(f"| {S} | {c['max_rel_eig']:.2e} | {c['min_cos']:.12f} | {c['max_angle']:.2e} "
                          f"| {c['min_vec_cos']:.9f} ({c['worst_vec']}) | {c['gap']:.3f} |")
            print()
        from core.body.makehuman import N_BODY
        p3 = 3 * N_BODY
        print(f"Not run: PCA through the explicit 3P x 3P covariance (3P = {p3}): the float64 "
              f"matrix alone is {p3 * p3 * 8 / GB:.1f} GB ({p3 * p3 * 8 / 2**30:.1f} GiB), beyond "
              f"the {GOAL_GB:.0f} GB goal, and its eigendecomposition is O((3P)^3).")
        print("The SVD baseline computes all min(S, 3P) singular triplets (LAPACK gesdd via "
              "np.linalg.svd, float64 copy of the centred data); the Gram route needs only the "
              "S x S eigenproblem plus two passes over the data.\n")
    print(f"total benchmark time: {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
