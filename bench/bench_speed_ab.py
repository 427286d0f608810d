"""A/B of the tracker's forward-pass speed between two checkouts, on a loaded machine.

`bench_heldout.py --speed` compares settings within one checkout (the same process); a change
of the code itself needs the old code beside it. This bench alternates two checkouts round by
round (a fresh process each, one core, BLAS threads pinned), so both see the same load: each
process tracks the Blender renders of one clip from the held-out cache forward only (no backward
pass), each sensor and kernel backend once after an untimed run of its first few frames, with the same
personalized shape (fitted once, by checkout B). Per sensor and backend it prints the median
frames/s of CPU time of each checkout, the ratio B / A, the largest difference between the
two checkouts' poses (0 when the change keeps the results), and the split of each frame's CPU
time between `Tracker.step` (the tracker alone) and the rest (reading and decoding the frames,
following the person, the tracker's set-up).

Usage (from the repository root; A is typically an extracted earlier commit,
`git archive REV | tar -x -C /tmp/base`)::

    PYTHONPATH=. .venv/bin/python bench/bench_speed_ab.py --a /tmp/base --b . [--rounds 3] \\
        [--clip 131_01] [--frames 60] [--option-b NAME=VALUE]

`--option-a` / `--option-b` set tracker settings for one side only (e.g. a new option of B).
"""
from __future__ import annotations

from common import pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

SENSORS = ("kinect1", "tof")
BACKENDS = ("numba", "numpy")
WARM_FRAMES = 5             # the untimed run before each timed one: imports, numba, the forest


def _options(pairs) -> dict:
    from bench_heldout import _option

    return dict(_option(p) for p in pairs or [])


def worker(root: Path, cache: Path, clip: str, frames: int, shape_file: Path, poses_file: Path, options: dict) -> None:
    """In a fresh process: import `core` (and bench helpers) from root, track each sensor's
    sequence with each backend once untimed, then once timed; print one JSON line of frames/s
    and write the poses to poses_file (.npz)."""
    sys.path[:0] = [str(root), str(root / "bench")]
    from types import SimpleNamespace

    from bench_heldout import blender_sequence, tracked_window

    from core.body.model import load_model
    from core.track import kernels_numba
    from core.track.posedb import load_posedb
    from core.track.tracker import track_sequence

    import core
    from core.track.frame_tracker import Tracker

    if not Path(core.__file__).resolve().is_relative_to(root.resolve()):
        raise SystemExit(f"core imported from {core.__file__}, not from {root}")
    # CPU time inside Tracker.step (the tracker itself); the rest of a pass is reading and
    # decoding the frames, following the person and the tracker's set-up
    inside = [0.0]
    step = Tracker.step

    def timed_step(self, *a, **kw):
        t0 = time.process_time()
        try:
            return step(self, *a, **kw)
        finally:
            inside[0] += time.process_time() - t0

    Tracker.step = timed_step
    kernels_numba.warm_up()
    model, posedb = load_model(), load_posedb()
    shape = np.load(shape_file)
    out, poses = {}, {}
    for sensor in SENSORS:
        rendered = blender_sequence(model, cache / clip / sensor)
        seq, _, pixel, _ = tracked_window(model, *rendered, SimpleNamespace(track_frames=frames))
        warm, _, _, _ = tracked_window(model, *rendered, SimpleNamespace(track_frames=WARM_FRAMES))
        for backend in BACKENDS:
            run = dict(posedb=posedb, pixel=pixel, backward=False, backend=backend, **options)
            track_sequence(model, shape, warm, **run)                 # warm: imports, caches
            inside[0] = 0.0
            t = time.process_time()
            tracked, _ = track_sequence(model, shape, seq, **run)
            total = time.process_time() - t
            out[f"{sensor} {backend}"] = len(tracked) / total
            out[f"{sensor} {backend} step"] = inside[0] / len(tracked)
            out[f"{sensor} {backend} rest"] = (total - inside[0]) / len(tracked)
            poses[f"{sensor}_{backend}"] = np.array([f.pose for f in tracked])
    np.savez(poses_file, **poses)
    print(json.dumps(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", required=True, help="checkout A (the baseline)")
    ap.add_argument("--b", default=".", help="checkout B (default: this one)")
    ap.add_argument("--cache", default="/work/heldout-cache", help="held-out render cache (bench_heldout.py)")
    ap.add_argument("--clip", default="131_01")
    ap.add_argument("--frames", type=int, default=60, help="frames tracked per sequence")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--option-a", action="append", metavar="NAME=VALUE", help="a tracker setting for A only")
    ap.add_argument("--option-b", action="append", metavar="NAME=VALUE", help="a tracker setting for B only")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--shape-file", help=argparse.SUPPRESS)
    ap.add_argument("--poses-file", help=argparse.SUPPRESS)
    ap.add_argument("--options-json", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    if args.worker:
        worker(Path(args.worker), cache, args.clip, args.frames, Path(args.shape_file), Path(args.poses_file),
               json.loads(args.options_json))
        return 0
    print(f"# bench_speed_ab: {' '.join(sys.argv)}\n\n{pin_one_cpu()}\n")
    roots = {"A": Path(args.a).resolve(), "B": Path(args.b).resolve()}
    opts = {"A": _options(args.option_a), "B": _options(args.option_b)}
    tmp = Path(tempfile.mkdtemp(prefix="bench_speed_ab-"))
    shape_file = tmp / "shape.npy"
    from bench_heldout import personalize

    from core.body.model import load_model
    from core.io.camera import load_intrinsics

    pair = cache / args.clip / "pair"
    shape, _ = personalize(load_model(), pair, load_intrinsics(pair / "intrinsics.json"))
    np.save(shape_file, shape)
    fps = {name: {} for name in roots}
    for r in range(args.rounds):
        for name, root in roots.items():
            poses_file = tmp / f"poses_{name}.npz"
            res = subprocess.run([sys.executable, __file__, "--a", args.a, "--worker", str(root), "--cache", str(cache),
                                  "--clip", args.clip, "--frames", str(args.frames), "--shape-file", str(shape_file),
                                  "--poses-file", str(poses_file), "--options-json", json.dumps(opts[name])],
                                 capture_output=True, text=True, check=True)
            for key, v in json.loads(res.stdout.strip().splitlines()[-1]).items():
                fps[name].setdefault(key, []).append(v)
            print(f"round {r + 1}/{args.rounds} {name}: done", file=sys.stderr, flush=True)
    pa, pb = np.load(tmp / "poses_A.npz"), np.load(tmp / "poses_B.npz")
    rows = []
    for sensor in SENSORS:
        for backend in BACKENDS:
            key = f"{sensor} {backend}"
            a, b = float(np.median(fps["A"][key])), float(np.median(fps["B"][key]))
            x, y = pa[f"{sensor}_{backend}"], pb[f"{sensor}_{backend}"]
            diff = f"{np.abs(x - y).max():.2g}" if x.shape == y.shape else "frames differ"
            ms = {f"{n} {part}": 1e3 * float(np.median(fps[n][f"{key} {part}"])) if f"{key} {part}" in fps[n] else np.nan
                  for n in fps for part in ("step", "rest")}
            rows.append([args.clip, sensor, backend, f"{a:.1f}", f"{b:.1f}", f"{b / a:.2f}", diff,
                         f"{ms['A step']:.1f} / {ms['A rest']:.1f}", f"{ms['B step']:.1f} / {ms['B rest']:.1f}",
                         f"{1e3 / ms['B step']:.1f}"])
    print(f"## Forward pass, {args.frames} frames: frames/s of CPU time, median of {args.rounds} rounds\n")
    print(table(["clip", "sensor", "backend", "A", "B", "B / A", "max pose difference (last round)",
                 "A ms/frame: step / rest", "B ms/frame: step / rest", "B frames/s inside step"], rows))
    print("\nstep: CPU time inside Tracker.step (the tracker alone); rest: reading and decoding the frames, "
          "following the person, the tracker's set-up")
    print(f"\nA = {roots['A']} {opts['A'] or ''}, B = {roots['B']} {opts['B'] or ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
