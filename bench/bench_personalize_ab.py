"""A/B of personalization speed between two checkouts, on a loaded machine.

`bench_personalize.py` runs one checkout; on a machine shared with other jobs its times move by
+-20 % from one run to the next, more than most speed changes. This bench alternates the two
checkouts round by round (a fresh process each, one core, BLAS threads pinned), so both see the
same load, and prints per checkout the median wall and CPU time of `personalize_depth` on the
sample pair (sample_scans/pair of the checkout under test, so both fit the same images), the ratio
B / A, and the fit's first shape coefficient and residual median (the results should agree).

Usage (from the repository root; A is typically `git worktree add /tmp/base <commit>`)::

    PYTHONPATH=. .venv/bin/python bench/bench_personalize_ab.py --a /tmp/base --b . [--rounds 4] [--fits 3]
"""
from __future__ import annotations

from common import REPO, pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def worker(root: Path, pair: Path, fits: int) -> None:
    """In a fresh process: import `core` from root, fit the pair once to warm up, then `fits`
    times; print one JSON line with the times (s) and the result."""
    sys.path.insert(0, str(root))
    pin_one_cpu()
    from core.body.model import load_model
    from core.io.camera import load_intrinsics
    from core.fit.personalize import personalize_depth

    model = load_model()
    cam = load_intrinsics(pair / "intrinsics.json")
    args = (model, pair / "front.png", pair / "back.png", cam)
    personalize_depth(*args)
    wall, cpu = [], []
    for _ in range(fits):
        t, c = time.perf_counter(), time.process_time()
        fit = personalize_depth(*args)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    print(json.dumps({"wall": wall, "cpu": cpu, "shape0": float(fit.shape[0]),
                      "residual_median_mm": fit.stats["residual_median_mm"]}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", required=True, help="checkout A (the baseline)")
    ap.add_argument("--b", default=str(REPO), help="checkout B (default: this one)")
    ap.add_argument("--rounds", type=int, default=4, help="alternations A, B (default 4)")
    ap.add_argument("--fits", type=int, default=3, help="timed fits per process (default 3)")
    ap.add_argument("--pair", default=str(REPO / "sample_scans" / "pair"), help="front/back pair folder")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(Path(args.worker), Path(args.pair), args.fits)
        return 0
    roots = {"A": Path(args.a).resolve(), "B": Path(args.b).resolve()}
    runs = {"A": [], "B": []}
    for r in range(args.rounds):
        for name in ("A", "B") if r % 2 == 0 else ("B", "A"):
            out = subprocess.run([sys.executable, __file__, "--a", args.a, "--worker", str(roots[name]),
                                  "--pair", args.pair, "--fits", str(args.fits)],
                                 capture_output=True, text=True, check=True, cwd=roots[name])
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(f"round {r + 1}/{args.rounds} {name}: cpu {np.median(runs[name][-1]['cpu']):.2f} s",
                  file=sys.stderr)
    med = {k: {m: float(np.median(sum((x[m] for x in v), []))) for m in ("wall", "cpu")} for k, v in runs.items()}
    print(f"# personalize_depth A/B: {args.rounds} rounds x {args.fits} fits each, one core, alternating\n")
    print(f"A = {roots['A']}, B = {roots['B']}, pair = {args.pair}\n")
    rows = [[k, f"{med[k]['wall']:.2f}", f"{med[k]['cpu']:.2f}", f"{runs[k][-1]['shape0']:.6f}",
             f"{runs[k][-1]['residual_median_mm']:.3f}"] for k in ("A", "B")]
    rows.append(["B / A", f"{med['B']['wall'] / med['A']['wall']:.3f}", f"{med['B']['cpu'] / med['A']['cpu']:.3f}",
                 "", ""])
    print(table(["checkout", "wall median (s)", "CPU median (s)", "shape[0]", "residual median (mm)"], rows))
    print("\nTimes on a shared machine are upper bounds; the ratio is what the alternation makes fair.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
