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
    .venv/bin/python bench/bench_bag_open.py --ros2              # ROS 2 bags (SQLite storage)

`--ros2` writes a ROS 2 bag folder instead (rosbags' rosbag2 writer, SQLite storage, the
/camera/depth/image_raw topic, 16UC1): index is `_stamps_from_sqlite` (12 bytes of each depth
message's row), scan the reader made to deserialize every depth message.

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
from test_recordings import _camera_info, _image, write_realsense_bag  # noqa: E402


def write_ros2_bag(path: Path, frame: np.ndarray, times: np.ndarray, cam: Camera) -> Path:
    """A ROS 2 bag folder (SQLite storage) of len(times) copies of `frame` (H, W) uint16 on
    /camera/depth/image_raw, its camera_info, a small colour topic alongside."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8) as w:
        img = w.add_connection("/camera/depth/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        col = w.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        info = w.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        w.write(info, 1, ts.serialize_cdr(_camera_info(ts, cam), "sensor_msgs/msg/CameraInfo"))
        for k, t in enumerate(times):
            t_bag = 1000 + k * 33_000_000
            w.write(col, t_bag, ts.serialize_cdr(_image(ts, t, np.zeros((4, 6, 3), np.uint8), "rgb8"),
                                                 "sensor_msgs/msg/Image"))
            w.write(img, t_bag, ts.serialize_cdr(_image(ts, t, frame, "16UC1"), "sensor_msgs/msg/Image"))
    return path


def _size_mb(path: Path) -> float:
    files = [path] if path.is_file() else list(path.iterdir())
    return sum(f.stat().st_size for f in files) / 1e6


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
    ap.add_argument("--ros2", action="store_true", help="ROS 2 bag folders (SQLite storage) instead")
    args = ap.parse_args()
    hook = "_stamps_from_sqlite" if args.ros2 else "_stamps_from_index"
    W, H = 848, 480
    cam = Camera(W, H, 421.0, 421.0, 423.5, 239.5)
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        for F in args.frames:
            frame = rng.integers(500, 4000, size=(H, W)).astype(np.uint16)
            if args.ros2:
                path = write_ros2_bag(Path(tmp) / f"rec{F}", frame, 1.7e9 + np.arange(F) / 30, cam)
            else:
                path = Path(tmp) / f"rec{F}.bag"
                frames = [frame] * F               # the content does not matter to opening
                write_realsense_bag(path, frame[None], 1.7e9 + np.arange(F) / 30, cam, raw=frames)
            fast = _open_seconds(path, args.repeats)
            real = getattr(bagmod, hook)
            setattr(bagmod, hook, lambda reader, conns: None)
            try:
                slow = _open_seconds(path, args.repeats)
            finally:
                setattr(bagmod, hook, real)
            rows.append((F, _size_mb(path), fast, slow))
            for f in [path] if path.is_file() else list(path.iterdir()):
                f.unlink()
            if path.is_dir():
                path.rmdir()
    print(f"{'frames':>7} {'bag MB':>8} {'index s':>9} {'scan s':>9} {'scan/index':>11} "
          f"{'index MB read':>14} {'scan MB read':>13}")
    for F, mb, (fast, fast_mb), (slow, slow_mb) in rows:
        print(f"{F:>7} {mb:>8.0f} {fast:>9.3f} {slow:>9.3f} {slow / fast:>11.1f} {fast_mb:>14.2f} {slow_mb:>13.0f}")


if __name__ == "__main__":
    main()
