"""Benchmark of `batch`: throughput (people per minute) with 1 and 2 worker processes (and, with
--dask, 2 workers of a local Dask cluster) on the same N synthetic front/back pairs, and the peak
memory of each worker.

Issue 8: "Benchmark: throughput (people per minute) with 1 and 2 workers, and memory per worker."

The inputs are N held-out MakeHuman bodies (keys --first-key ..) written by
``core.synth.pair.synth_command`` (pose "scan", both views, Kinect v1 intrinsics and noise, 2.8 m) into
one folder; each configuration runs ``core.app.batch.run_batch`` on that folder into a fresh output
folder, so nothing is skipped. Throughput = people done / wall time of the whole batch, which
includes starting the workers (a spawned interpreter each, importing numpy/scipy and loading the
model once). "s per person" is the mean wall time of one input inside its worker, "CPU s" the
worker's CPU time for it: when the machine is busy with other work the wall time grows and the
CPU time does not, so the CPU time per person says what the batch costs. Peak memory is each worker
process's VmHWM (peak resident set) after its last input, from summary.csv's peak_rss_mb column;
the parent process's own peak is printed too. The BLAS thread variables are 1 in every worker.

Timings depend on the machine's load: the load average before and after each run is printed.
On a machine with C free cores, k <= C workers should approach k times the one-worker throughput,
less the start-up of the workers; with other work on the machine, less.

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_batch.py [--people 6] [--workers 1 2] [--dask]
        [--inputs DIR]
"""
from __future__ import annotations

from common import f1, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

from core.app.batch import read_summary, run_batch


def make_inputs(root: Path, people: int, first_key: int) -> float:
    """N synthetic pairs under root/person_KK/; returns the seconds it took."""
    from core.body.makehuman import BodySampler
    from core.body.model import load_model
    from core.synth.pair import synth_command

    t0 = time.perf_counter()
    model, sampler = load_model(), BodySampler()
    for key in range(first_key, first_key + people):
        synth_command(key, "both", "scan", "kinect1", 2.8, "kinect1", root / f"person_{key:02d}", seed=0,
                      model=model, sampler=sampler)
    return time.perf_counter() - t0


def measure(inputs: Path, out: Path, workers: int, scheduler: str | None = None) -> dict:
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    result = run_batch(inputs, out, workers=workers, scheduler=scheduler, progress_bar=False, log=lambda m: None)
    wall = time.perf_counter() - t0
    rows = read_summary(result.summary)
    done = [r for r in rows if r["status"] == "done"]
    peak = defaultdict(float)
    for r in done:
        peak[r["worker"]] = max(peak[r["worker"]], float(r["peak_rss_mb"]))
    n = max(len(done), 1)
    return {"done": len(done), "failed": sum(r["status"] == "failed" for r in rows), "wall": wall,
            "per_minute": 60 * len(done) / wall, "fit": sum(float(r["seconds"]) for r in done) / n,
            "cpu": sum(float(r["cpu_seconds"]) for r in done) / n,
            "workers_used": len(peak), "peak": sorted(peak.values()), "load": (load0, os.getloadavg()[0])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--people", type=int, default=6)
    ap.add_argument("--first-key", type=int, default=20, help="first held-out body (default 20)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--dask", action="store_true", help="also run on a local Dask cluster (2 worker processes)")
    ap.add_argument("--inputs", metavar="DIR", help="use these inputs instead of synthesizing --people pairs")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        tmp = Path(tmp)
        if args.inputs:
            inputs, made = Path(args.inputs), None
        else:
            inputs = tmp / "inputs"
            made = make_inputs(inputs, args.people, args.first_key)
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        print(f"# batch throughput: {platform.processor() or platform.machine()}, {cpus} CPUs available, "
              f"Python {platform.python_version()}")
        print()
        print(f"Inputs: {inputs}" + (f" ({args.people} synthetic pairs, bodies {args.first_key}.."
                                     f"{args.first_key + args.people - 1}, made in {made:.1f} s)" if made else ""))
        print()
        results = []
        for n in args.workers:
            results.append((f"process pool, {n} worker{'s' if n > 1 else ''}", n,
                            measure(inputs, tmp / f"out_pool_{n}", n)))
        if args.dask:
            from distributed import LocalCluster

            with LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                              silence_logs=40) as cluster:
                results.append(("Dask LocalCluster, 2 workers", 2,
                                measure(inputs, tmp / "out_dask", 2, cluster.scheduler_address)))
        base = results[0][2]["per_minute"] if results else None
        rows = []
        for name, n, m in results:
            rows.append([name, f"{m['done']}/{m['done'] + m['failed']}", f1(m["wall"]), f1(m["per_minute"]),
                         f1(m["per_minute"] / base, 2) if base else "-", f1(m["fit"], 2), f1(m["cpu"], 2),
                         ", ".join(f1(p, 0) for p in m["peak"]), f"{m['load'][0]:.1f} -> {m['load'][1]:.1f}"])
        print(table(["run", "people done", "wall s", "people / min", "speed-up", "s per person (in worker)",
                     "CPU s per person",
                     "peak RSS per worker MB", "load avg"], rows))
        print()
        print(f"Parent process peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB "
              f"(it synthesized the inputs and checked the model).")
        if autogroup_enabled():
            print()
            print("Note: Linux scheduler autogroups are on: all processes of this session share one CPU share "
                  "against other sessions, so while other sessions keep the CPUs busy, more workers get no more "
                  "CPU in total (the wall time per person grows, the CPU time does not). Compare the CPU s "
                  "column; on otherwise idle cores, k workers approach k x 60 / (CPU s per person) people "
                  "per minute, less the workers' start-up.")


def autogroup_enabled() -> bool:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


if __name__ == "__main__":
    main()
