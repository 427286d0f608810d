"""Benchmark of person segmentation (core.fit.segment.segment_person): wall time per frame.

One row per input frame; each is segmented --runs times (after one untimed warm-up run) and the
median is reported, beside the median of a baseline computed in the same process on the same
points: a k-d tree of the frame's valid points and its 8 nearest neighbours of every point
(scipy's cKDTree), the neighbourhood search any point-cloud segmentation pays for. The ratio
segmentation / baseline depends much less on the machine and on other jobs sharing it than the
seconds do.

Frames:
- the sample pair (sample_scans/pair/front.png and back.png: 640x480, Kinect v1 noise), as an
  organized grid, the person found without a pixel;
- the real Kinect v1 frame ../shared/data/real/five_people.pcd (640x480, five people) as an
  organized grid (the person at the centre) and as an unorganized cloud with the nearest
  person's pixel (528, 278); skipped when the file or pypcd4 is absent.

Threads are pinned to one (before numpy loads) and the process is bound to one CPU where the OS
allows it. Prints a Markdown table; asserts nothing.

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_segment.py [--runs 7]
"""
from __future__ import annotations

from common import REPO, f1, pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

PAIR = REPO / "sample_scans" / "pair"
REAL = REPO.parent / "shared" / "data" / "real" / "five_people.pcd"


def _frames() -> list[tuple[str, dict, str]]:
    """(label, segment_person keyword arguments, note) per frame; absent inputs get a note."""
    from core.io.camera import load_intrinsics
    from core.io.depth import estimate_intrinsics, read_depth, read_point_cloud

    rows = []
    cam = load_intrinsics(PAIR / "intrinsics.json")
    for view in ("front", "back"):
        depth = read_depth(PAIR / f"{view}.png", cam)
        rows.append((f"sample pair {view}.png (grid 640x480)",
                     dict(points=cam.unproject(depth), valid=depth > 0, camera=cam), ""))
    try:
        cloud = read_point_cloud(REAL)
    except Exception as e:                  # absent file or pypcd4: say so in the table
        note = f"skipped: {type(e).__name__}: {e}"
        return rows + [("five_people.pcd (grid)", {}, note), ("five_people.pcd (cloud)", {}, note)]
    P, valid = cloud.as_grid()
    rows.append(("five_people.pcd (grid 640x480, centre)", dict(points=P, valid=valid, far=10.0), ""))
    rows.append(("five_people.pcd (cloud, pixel 528, 278)",
                 dict(points=P[valid], camera=estimate_intrinsics(P, valid), far=10.0, pixel=(528, 278)), ""))
    return rows


def _valid_points(kw: dict) -> np.ndarray:
    P = np.asarray(kw["points"], dtype=np.float64)
    if P.ndim == 3:
        ok = np.isfinite(P).all(-1) & (P[..., 2] > 0)
        if kw.get("valid") is not None:
            ok &= kw["valid"]
        P = P[ok]
    return P


def _median_seconds(fn, runs: int) -> float:
    fn()                                    # warm-up: caches, first-touch allocations
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Benchmark person segmentation: median wall time per frame "
                                             "and its ratio to a k-d tree baseline. Prints a table.")
    ap.add_argument("--runs", type=int, default=7, help="timed runs per frame (default 7; median reported)")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    from scipy.spatial import cKDTree

    from core.fit.segment import segment_person

    print("# Segmentation benchmark\n")
    print(f"{platform.platform()}, Python {platform.python_version()}, numpy {np.__version__}; "
          f"{pin_one_cpu()}; {args.runs} runs per frame (median)\n")
    rows = []
    for label, kw, note in _frames():
        if note:
            rows.append([label, "-", "-", "-", "-", note])
            continue
        seg = segment_person(**kw)
        pts = _valid_points(kw)
        t_seg = _median_seconds(lambda: segment_person(**kw), args.runs)
        t_base = _median_seconds(lambda: cKDTree(pts).query(pts, k=8), args.runs)
        rows.append([label, len(pts), f1(1000 * t_seg), f1(1000 * t_base), f1(t_seg / t_base, 2),
                     f"person at {seg.distance_m:.2f} m, {seg.height_m:.2f} m tall, {len(seg.points)} points"])
    print(table(["frame", "valid points", "segment (ms)", "k-d tree baseline (ms)", "ratio", "found"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
