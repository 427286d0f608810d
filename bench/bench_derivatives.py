"""Analytic Jacobians vs finite differences on one fitting problem; cost of one evaluation.

    python bench/bench_derivatives.py [--correspondences 5000] [--runs 5]

The problem: a shaped, posed held-out-like body (random shape within the prior, random pose
within the limits), ~5000 model-vertex -> target correspondences with point and normal terms,
2 mm noise on the targets, 20 shape + 60 pose parameters, a weak shape prior. The start: zero shape,
the pose perturbed by ~0.1 rad per joint.

(a) our Levenberg-Marquardt with the analytic Jacobians; (b) scipy.optimize.least_squares on the
same residual function with its finite-difference ('2-point') Jacobian. Both run in this process;
we report the time (b) needs to get within 1% of (a)'s final energy, and the ratio. Threads are
pinned to one (OMP/OpenBLAS), so the numbers are for one core.
"""
from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.fit.energies import Correspondences, vertex_jacobian
from core.fit.problem import FitProblem, Priors, View
from core.body.model import load_model
from core.body.skinning import vertex_normals
from core.fit.solver import SolverOptions, levenberg_marquardt


def make_problem(model, n, seed):
    rng = np.random.default_rng(seed)
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    lo, hi = model.dofs.lower, model.dofs.upper
    angles = np.clip(rng.normal(scale=0.3, size=len(lo)), lo + 1e-3, hi - 1e-3)
    pose = np.concatenate([[0.1, 2.5, 0.0], angles])
    posed = model.pose(shape, pose)
    normals = vertex_normals(posed.vertices, model.triangles)
    idx = rng.choice(model.n_vertices, n, replace=False)
    target = posed.vertices[idx] + rng.normal(scale=0.002, size=(n, 3))
    corr = Correspondences(vertex=idx, target=target, normal=normals[idx])
    start = pose.copy()
    start[:3] += rng.normal(scale=0.03, size=3)
    start[3:] = np.clip(start[3:] + rng.normal(scale=0.1, size=len(lo)), lo, hi)
    problem = FitProblem(model, [View(corr, 1.0, 1.0)], np.zeros(model.n_components), [start],
                         priors=Priors(shape=1e-3))
    return problem, shape, pose


def time_evaluations(model, problem, runs):
    corr = problem.views[0].corr
    x = problem.pack()
    rows = []
    for label, kw in (("dM/d(phi, chi), vertex Jacobian only", dict(kind="vj")),
                      ("residuals + Jacobian (point + normal rows)", dict(kind="full")),
                      ("residuals only", dict(kind="r"))):
        times = []
        for _ in range(runs * 10):
            t = time.perf_counter()
            if kw["kind"] == "vj":
                vertex_jacobian(model, problem.shape0, problem.poses0[0], corr.vertex, cache=problem.caches[0])
            else:
                problem.evaluate(x, jacobian=kw["kind"] == "full")
            times.append(time.perf_counter() - t)
        rows.append((label, 1000 * statistics.median(times), 1000 * min(times)))
    return rows


def run_analytic(problem):
    """Our LM; returns (trace of (time, energy) after each accepted step, result)."""
    t0 = time.perf_counter()
    trace = [(0.0, None)]

    def callback(it, x, energy):
        trace.append((time.perf_counter() - t0, energy))

    res = levenberg_marquardt(problem, problem.pack(), SolverOptions(max_iterations=100, rel_tol=1e-10),
                              callback=callback)
    trace[0] = (0.0, res.energies[0])
    return trace, res


def run_scipy(problem, method):
    """least_squares with the 2-point FD Jacobian; returns (trace of (time, energy) per residual
    evaluation, final energy, residual evaluations)."""
    trace = []
    t0 = time.perf_counter()

    def fun(x):
        r = problem.evaluate(x, jacobian=False).r
        trace.append((time.perf_counter() - t0, float(r @ r)))
        return r

    kw = dict(x_scale="jac") if method == "trf" else {}
    res = least_squares(fun, problem.pack(), jac="2-point", method=method,
                        ftol=1e-10, xtol=1e-12, gtol=1e-12, max_nfev=20000, **kw)
    return trace, float(res.fun @ res.fun), len(trace)


def time_to(trace, energy):
    """First time in a (time, energy) trace at which the energy is within 1% of `energy`."""
    return next((t for t, e in trace if e <= 1.01 * energy), float("nan"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--correspondences", type=int, default=5000)
    ap.add_argument("--runs", type=int, default=5, help="fits per method (median reported)")
    args = ap.parse_args(argv)
    model = load_model()
    print("# Analytic derivatives benchmark (one core)\n")
    print(f"- {args.correspondences} correspondences (point + normal rows), {model.n_components} shape + "
          f"{model.dofs.size} pose parameters; numpy {np.__version__}\n")

    problem, _, _ = make_problem(model, args.correspondences, seed=0)
    print("## One evaluation (median / min of", args.runs * 10, "calls)\n")
    print("| what | median (ms) | min (ms) |\n|---|---:|---:|")
    for label, med, mn in time_evaluations(model, problem, args.runs):
        print(f"| {label} | {med:.2f} | {mn:.2f} |")
    print("\nGoal: residual plus Jacobian for 5000 correspondences under 10 ms on one core.\n")

    rows = []
    for run in range(args.runs):
        problem, shape, pose = make_problem(model, args.correspondences, seed=100 + run)
        trace_a, res = run_analytic(problem)
        trace_t, e_t, nfev_t = run_scipy(problem, "trf")
        trace_l, e_l, nfev_l = run_scipy(problem, "lm")
        final = min(res.energy, e_t, e_l)          # the common final energy
        ta, tt, tl = time_to(trace_a, final), time_to(trace_t, final), time_to(trace_l, final)
        rows.append((ta, tt, tl, res.energy / final, e_t / final, e_l / final))
        print(f"run {run}: to within 1% of E={final:.6g}: analytic {ta:.3f} s "
              f"({res.iterations} iterations to converge in {trace_a[-1][0]:.3f} s); "
              f"scipy trf {tt:.3f} s ({nfev_t} residual evaluations); scipy lm {tl:.3f} s ({nfev_l})",
              flush=True)
    med = [statistics.median(r[i] for r in rows) for i in range(6)]
    print("\n## Time to within 1% of the same final energy (median of", args.runs, "problems)\n")
    print("| method | time (s) | ratio to (a) | final E / best |\n|---|---:|---:|---:|")
    print(f"| (a) our LM, analytic Jacobians | {med[0]:.3f} | 1.0x | {med[3]:.4f} |")
    print(f"| (b) scipy least_squares 'trf', 2-point FD Jacobian | {med[1]:.3f} | {med[1] / med[0]:.1f}x | {med[4]:.4f} |")
    print(f"| (b') scipy least_squares 'lm' (MINPACK), 2-point FD Jacobian | {med[2]:.3f} | {med[2] / med[0]:.1f}x | {med[5]:.4f} |")
    print("\nGoal: (a) at least 20x faster than (b).")


if __name__ == "__main__":
    main()
