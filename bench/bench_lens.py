"""Lens distortion: what undistorting each frame costs, and how far off points are without it.

For each Azure Kinect depth mode an .mkv of a few frames of the looped bench clip (or random depth
for the WFOV sizes the clip has no render of) is written twice with ebmlite (tests/test_recordings
`write_mkv`): with one unit's Brown-Conrady lens in calibration.json, and with the same intrinsics
and zero coefficients (the baseline: read exactly as before lens support). Per recording:
- open: `read_sequence` (the index; with the lens, nothing is made until the first frame);
- first frame: `frame(0)` (with the lens: the resampling map of the camera is made here);
- frame: the median over --repeats reads of frames 1.. (each decoded from the file and, with the
  lens, resampled into the pinhole image), and its ratio to the baseline's;
- off: how far the lens moves a pixel at most, in the middle half of the image (where a person
  stands; pixels, and mm sideways at 2 m) and in the whole image, which is what reading the
  recording as a pinhole camera got wrong; and which raw pixels have a ray (within the metric
  radius) and land inside the pinhole image of the same size (the rest is field of view lost).
Times on a shared machine are upper bounds.

    .venv/bin/python bench/bench_lens.py
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from core.io.sequence import read_sequence  # noqa: E402
from test_recordings import _calibration, write_mkv  # noqa: E402

MODES = [(640, 576, "NFOV unbinned"), (320, 288, "NFOV 2x2 binned"), (1024, 1024, "WFOV unbinned"),
         (512, 512, "WFOV 2x2 binned")]
# one unit's depth lens (ModelParameters 4..13: k1..k6, codx, cody, p2, p1), as printed from its calibration.json
LENS = [0.5479398, -0.0209714, -0.0026522, 0.8896791, 0.0861302, -0.0139104, 0.0, 0.0, -7.2104158e-5, 2.0557534e-5]


def _calib(lens: bool) -> dict:
    cal = copy.deepcopy(_calibration())
    depth = cal["CalibrationInformation"]["Cameras"][0]["Intrinsics"]
    depth["ModelParameters"] = depth["ModelParameters"][:4] + (LENS if lens else [0.0] * 10)
    return cal


def _timed(f):
    t = time.perf_counter()
    out = f()
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="frames per recording")
    ap.add_argument("--repeats", type=int, default=3, help="passes over frames 1.. (the median is taken)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_lens_") as tmp:
        for W, H, name in MODES:
            depth = rng.integers(1500, 3500, size=(args.frames, H, W)).astype(np.uint16)
            times = np.arange(args.frames) / 30
            res = {}
            for lens in (False, True):
                path = write_mkv(Path(tmp) / f"{W}x{H}{'-lens' * lens}.mkv", depth, times, calibration=_calib(lens),
                                 colour=False)
                t_open, seq = _timed(lambda: read_sequence(path))
                t_first, _ = _timed(lambda: seq.frame(0))
                per = []
                for _ in range(args.repeats):
                    for i in range(1, len(seq)):
                        per.append(_timed(lambda: seq.frame(i))[0])
                res[lens] = (t_open, t_first, statistics.median(per), seq)
                path.unlink()
            seq = res[True][3]
            cam = seq.lens
            u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
            rays = cam.rays()
            ideal = np.stack([cam.fx * rays[..., 0] + cam.cx - u, cam.fy * rays[..., 1] + cam.cy - v], -1)
            move = np.hypot(ideal[..., 0], ideal[..., 1])
            ok = np.isfinite(move)
            # the middle half of the image (a person standing in it), and all of it
            mid = np.zeros_like(ok)
            mid[H // 4: 3 * H // 4, W // 4: 3 * W // 4] = True
            px_mid, px_all = float(np.nanmax(np.where(mid, move, np.nan))), float(np.nanmax(move))
            iu, iv = ideal[..., 0] + u, ideal[..., 1] + v
            kept = ok & (iu > -0.5) & (iu < W - 0.5) & (iv > -0.5) & (iv < H - 0.5)
            rows.append((f"{name} {W}x{H}", res[False][0], res[True][0], res[False][1], res[True][1],
                         res[False][2] * 1e3, res[True][2] * 1e3, res[True][2] / res[False][2],
                         px_mid, px_mid / cam.fx * 2000.0, px_all, ok.mean(), kept.mean()))
    head = ("mode", "open s (pinhole)", "open s (lens)", "first frame s (pinhole)", "first frame s (lens)",
            "frame ms (pinhole)", "frame ms (lens)", "lens / pinhole", "most a pixel moves, middle half (px)",
            "that at 2 m (mm)", "most, whole image (px)", "raw pixels with a ray",
            "raw pixels inside the pinhole image")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print(f"| {r[0]} | {r[1]:.3f} | {r[2]:.3f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.1f} | {r[6]:.1f} | {r[7]:.2f} "
              f"| {r[8]:.1f} | {r[9]:.0f} | {r[10]:.0f} | {r[11]:.3f} | {r[12]:.3f} |")


if __name__ == "__main__":
    main()
