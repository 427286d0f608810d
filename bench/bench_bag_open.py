"""Opening a RealSense-style .bag: the time until tracking can start, against the bag's length.

A ROS 1 bag is written with rosbags' own writer in the layout of librealsense's recorder
(848x480 mono16 depth on /device_0/sensor_0/Depth_0/image/data, its camera_info and Depth Units,
a small colour topic alongside; uncompressed chunks, as the recorder writes them), and opened
with `core.io.sequence.read_sequence`:
- index: the reader as shipped (the bag's index, the first image, each message's header stamp);
- scan: the same reader made to deserialize every depth message (`_stamps_from_index` returning
  None), which is how it opened every bag before, and still opens compressed and ROS 2 bags.
Each is the median of --repeats opens in this process (the file is in the page cache after the
first write, so this is the parsing cost, not the disk's: a bag on a disk that is not cached
also has to be read, see the MB read columns, /proc/self/io rchar); the ratio is scan / index.

    .venv/bin/python bench/bench_bag_open.py                     # 100, 400 and 1200 frames
    .venv/bin/python bench/bench_bag_open.py --frames 1800       # a minute at 30 fps (1.5 GB)

On a shared machine the times are upper bounds.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from core.io import bag as bagmod  # noqa: E402
from core.io.camera import Camera  # noqa: E402
from core.io.sequence import read_sequence  # noqa: E402
from test_recordings import write_realsense_bag  # noqa: E402


def _rchar() -> int:
    """Bytes this process has read through system calls (page-cache hits included)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    return 0


def _open_seconds(path: Path, repeats: int) -> tuple[float, float]:
    """(median seconds, MB read) of opening `path`."""
    runs, read = [], []
    for _ in range(repeats):
        r, t = _rchar(), time.perf_counter()
        seq = read_sequence(path)
        runs.append(time.perf_counter() - t)
        read.append((_rchar() - r) / 1e6)
        assert len(seq) > 0
    return statistics.median(runs), statistics.median(read)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 400, 1200])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    W, H = 848, 480
    cam = Camera(W, H, 421.0, 421.0, 423.5, 239.5)
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        for F in args.frames:
            path = Path(tmp) / f"rec{F}.bag"
            frame = rng.integers(500, 4000, size=(H, W)).astype(np.uint16)
            frames = [frame] * F               # the content does not matter to opening
            write_realsense_bag(path, frame[None], 1.7e9 + np.arange(F) / 30, cam, raw=frames)
            fast = _open_seconds(path, args.repeats)
            real = bagmod._stamps_from_index
            bagmod._stamps_from_index = lambda reader, conns: None
            try:
                slow = _open_seconds(path, args.repeats)
            finally:
                bagmod._stamps_from_index = real
            rows.append((F, path.stat().st_size / 1e6, fast, slow))
            path.unlink()
    print(f"{'frames':>7} {'bag MB':>8} {'index s':>9} {'scan s':>9} {'scan/index':>11} "
          f"{'index MB read':>14} {'scan MB read':>13}")
    for F, mb, (fast, fast_mb), (slow, slow_mb) in rows:
        print(f"{F:>7} {mb:>8.0f} {fast:>9.3f} {slow:>9.3f} {slow / fast:>11.1f} {fast_mb:>14.2f} {slow_mb:>13.0f}")


if __name__ == "__main__":
    main()
