"""Memory of tracking a long recording: peak RSS against the frame count.

A recording of any length at 640x576 (the Azure Kinect's NFOV unbinned mode) is made on the fly:
a short clip of held-out body 7 performing the sample motion (sample_scans/motion, rendered once
by the project's renderer into a cache folder) played forwards and backwards in a loop (so the
motion has no jump), `LoopedSource`, a `core.io.frames.FrameSource` that decodes each frame from
the clip's PNGs when asked. Nothing of the recording is in memory but one frame.

Each frame count is tracked in a fresh process, through `core.app.pipeline.track_job` as the
command line runs it (forward and backward pass, smoothing, checkpoints every 100 frames into a
temporary output folder, track.json and track.bvh written at the end). The process samples its
resident memory (/proc/self/statm) every 50 frames of each pass; the table gives the RSS before
tracking (model, pose database and compiled kernels loaded: the baseline), the peak RSS of the
whole run (getrusage ru_maxrss, the write of track.json included), their ratio, and the growth
of the RSS from frame 200 to the end of the forward pass per 1000 frames (a line fitted through
the samples). `--tracemalloc` also lists the allocation sites that grew most over the forward
pass (tracemalloc slows the run several times: use it with short runs).

Part 2 measures what does grow, the per-frame results, at 1000 and 18 000 frames without
tracking; part 3 (`--npz N`) the resident memory while reading every frame of an uncompressed
.npz stack of N 640x576 frames. Part 4 (`--recording mkv bag --recording-frames N`) writes the
looped clip into a real recording file of N frames, each with its format's library (an Azure
Kinect .mkv with ebmlite's element encoder, one cluster at a time, its calibration.json with one
unit's Brown-Conrady lens, the clip's frames as that lens records them, so every frame is also
undistorted; a RealSense .bag with rosbags' writer, uncompressed as librealsense writes it), and tracks it through `track_job` reading the
file (`read_sequence`) in a fresh process, as in part 1 (`mkv-pinhole`: the .mkv with the lens
coefficients 0, the baseline of what undistorting costs). The file (~2.9 GB at 4000 frames) is
written before the child starts and removed after.

    .venv/bin/python bench/bench_memory.py                       # 500, 1000, 2000 frames; part 2
    .venv/bin/python bench/bench_memory.py --frames 18000        # the 10-minute recording
    .venv/bin/python bench/bench_memory.py --frames --results --npz 2000     # part 3 alone
    .venv/bin/python bench/bench_memory.py --frames --results --recording mkv bag --recording-frames 4000

The frame counts are run one after the other (one process each); speed numbers taken on a
shared machine are upper bounds of the time a run needs.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common  # noqa: F401  (one BLAS thread, repo on sys.path)
from common import REPO, f1, table

import numpy as np

CLIP = Path(tempfile.gettempdir()) / "scan_to_rig_bench" / "clip_azure_nfov_40"
CLIP_FRAMES = 40
SAMPLE_EVERY = 50


class LoopedSource:
    """A FrameSource (core/io/frames.py) of `n` frames at 30 fps from the frames of `base` (a
    `core.io.sequence.Sequence`) played forwards and backwards in a loop; frame(i) decodes the
    base's frame from its file each time."""

    def __init__(self, base, n: int):
        self.base, self.n = base, int(n)
        self.camera, self.notes, self.path = base.camera, [f"looped from {base.path}"], base.path
        self.fps = 30.0
        self.timestamps = np.arange(self.n) / self.fps
        self.frames = None

    def __len__(self) -> int:
        return self.n

    def _source_index(self, i: int) -> int:
        L = len(self.base)
        period = 2 * (L - 1)
        j = int(i) % period
        return j if j < L else period - j

    def frame(self, i: int) -> np.ndarray:
        if not 0 <= int(i) < self.n:
            raise IndexError(f"frame {i} of a {self.n}-frame sequence")
        return self.base.frame(self._source_index(i))

    def iter_frames(self, start: int = 0, stop: int | None = None):
        for i in range(start, self.n if stop is None else min(stop, self.n)):
            yield i, float(self.timestamps[i]), self.frame(i)


def make_clip() -> Path:
    """The clip (rendered once, ~40 s here): CLIP_FRAMES frames of the sample motion on held-out
    body 7, 640x576, Kinect v1 noise, 2.8 m away."""
    if (CLIP / "intrinsics.json").exists() and len(list(CLIP.glob("frame_*.png"))) == CLIP_FRAMES:
        return CLIP
    from core.synth.sequence import synth_sequence_command

    print(f"rendering the clip into {CLIP} ...", file=sys.stderr)
    synth_sequence_command(bvh=REPO / "sample_scans" / "motion" / "wave_march_squat.bvh", shape_seed=7,
                           camera="azure-nfov-unbinned", frames=CLIP_FRAMES, out_dir=CLIP, seed=0)
    return CLIP


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


# one Azure Kinect unit's depth calibration (normalised cx, cy, fx, fy; k1..k6, codx, cody, p2, p1 in
# the SDK's order), as printed from its calibration.json
AZURE_DEPTH = [0.5122698, 0.4945123, 0.4921168, 0.4921667, 0.5479398, -0.0209714, -0.0026522, 0.8896791,
               0.0861302, -0.0139104, 0.0, 0.0, -7.2104158e-5, 2.0557534e-5]


def _looped_mm(clip: Path, n: int, lens=None):
    """The looped clip's frames 0..n-1 as (576, 640) uint16 millimetres, one at a time; with
    `lens` (a distorted Camera of the clip's intrinsics) as that lens records them: each raw pixel
    takes the clip's depth where its ray lands in the clip's pinhole image (nearest pixel; 0 where
    it lands outside), so undistorting gives the clip back."""
    from core.io.sequence import read_sequence

    source = LoopedSource(read_sequence(clip), n)
    if lens is not None:
        rays = lens.rays()
        u = np.rint(lens.fx * np.nan_to_num(rays[..., 0], nan=-1e3) + lens.cx).astype(np.int64)
        v = np.rint(lens.fy * np.nan_to_num(rays[..., 1], nan=-1e3) + lens.cy).astype(np.int64)
        seen = (u >= 0) & (u < lens.width) & (v >= 0) & (v < lens.height)
        u, v = u.clip(0, lens.width - 1), v.clip(0, lens.height - 1)
    cache = {}
    for i in range(n):
        j = source._source_index(i)
        if j not in cache:
            mm = np.rint(source.base.frame(j) * 1000).astype(np.uint16)
            cache[j] = mm if lens is None else np.where(seen, mm[v, u], 0).astype(np.uint16)
        yield cache[j]


def write_long_mkv(path: Path, clip: Path, n: int, lens: bool = True) -> Path:
    """An Azure Kinect-style .mkv of n looped clip frames at 30 fps (the layout of k4arecorder: a
    DEPTH track of b16g frames, a cluster per frame, calibration.json attached, with AZURE_DEPTH's
    lens, or `lens` False: its coefficients 0), written with ebmlite's element encoder one cluster
    at a time (the Segment's size patched in at the end)."""
    import struct

    import ebmlite
    from ebmlite.encoding import encodeId, encodeSize

    schema = ebmlite.loadSchema("matroska.xml")
    W, H = 640, 576
    bih = struct.pack("<IiiHH4sIiiII", 40, W, H, 1, 16, b"b16g", W * H * 2, 0, 0, 0, 0)
    calibration = {"CalibrationInformation": {"Cameras": [{
        "Location": "CALIBRATION_CameraLocationD0", "Purpose": "CALIBRATION_CameraPurposeDepth",
        "Intrinsics": {"ModelType": "CALIBRATION_LensDistortionModelBrownConrady", "ModelParameterCount": 14,
                       "ModelParameters": AZURE_DEPTH if lens else AZURE_DEPTH[:4] + [0.0] * 10},
        "SensorWidth": 1024, "SensorHeight": 1024, "MetricRadius": 1.74,
        "Rt": {"Rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "Translation": [0, 0, 0]}}]}}
    with open(path, "wb") as f:
        f.write(schema["EBML"].encode({"EBMLVersion": 1, "EBMLReadVersion": 1, "EBMLMaxIDLength": 4,
                                       "EBMLMaxSizeLength": 8, "DocType": "matroska", "DocTypeVersion": 4,
                                       "DocTypeReadVersion": 2}))
        f.write(encodeId(schema["Segment"].id) + encodeSize(0, 8))
        start = f.tell()
        f.write(schema["Info"].encode({"TimecodeScale": 1000, "MuxingApp": "bench", "WritingApp": "bench"}))
        f.write(schema["Tracks"].encode({"TrackEntry": [{
            "TrackNumber": 1, "TrackUID": 1001, "TrackType": 1, "Name": "DEPTH", "CodecID": "V_MS/VFW/FOURCC",
            "CodecPrivate": bih, "Video": {"PixelWidth": W, "PixelHeight": H}}]}))
        f.write(schema["Attachments"].encode({"AttachedFile": [{
            "FileName": "calibration.json", "FileMimeType": "application/octet-stream",
            "FileData": json.dumps(calibration).encode(), "FileUID": 77}]}))
        from core.io.mkv import depth_intrinsics

        cam = depth_intrinsics(calibration, W, H, path)
        for k, mm in enumerate(_looped_mm(clip, n, cam if cam.distorted else None)):
            block = b"\x81" + struct.pack(">hB", 0, 0x80) + mm.astype(">u2").tobytes()
            f.write(schema["Cluster"].encode({"Timecode": int(round(k / 30 * 1e6)), "SimpleBlock": [block]}))
        end = f.tell()
        f.seek(start - 8)
        f.write(encodeSize(end - start, 8))
    return path


def write_long_bag(path: Path, clip: Path, n: int) -> Path:
    """A RealSense-style ROS 1 .bag of n looped clip frames at 30 fps, written with rosbags' writer
    (uncompressed chunks, as librealsense's recorder): the depth topic, its camera_info (the
    clip's pinhole camera: D400 depth is rectified) and the Depth Units option."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from core.io.sequence import read_sequence

    cam = read_sequence(clip).camera
    ts = get_typestore(Stores.ROS1_NOETIC)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    Image, Info = ts.types["sensor_msgs/msg/Image"], ts.types["sensor_msgs/msg/CameraInfo"]
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]

    def header(t):
        return Header(seq=0, stamp=Time(sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id="depth")

    topic = "/device_0/sensor_0/Depth_0"
    with Writer(path) as w:
        img = w.add_connection(topic + "/image/data", Image.__msgtype__, typestore=ts)
        info = w.add_connection(topic + "/info/camera_info", Info.__msgtype__, typestore=ts)
        unit = w.add_connection("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32", typestore=ts)
        K = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1.0])
        w.write(info, 0, ts.serialize_ros1(Info(
            header=header(0.0), height=cam.height, width=cam.width, distortion_model="Brown Conrady", D=np.zeros(5),
            K=K, R=np.eye(3).reshape(-1), P=np.zeros(12), binning_x=0, binning_y=0,
            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)), Info.__msgtype__))
        w.write(unit, 0, ts.serialize_ros1(ts.types["std_msgs/msg/Float32"](data=0.001), "std_msgs/msg/Float32"))
        for k, mm in enumerate(_looped_mm(clip, n)):
            data = np.ascontiguousarray(mm).view(np.uint8).reshape(-1)
            msg = Image(header=header(1.0 + k / 30), height=mm.shape[0], width=mm.shape[1], encoding="mono16",
                        is_bigendian=0, step=mm.shape[1] * 2, data=data)
            w.write(img, int(1e9 + k * 1e9 / 30), ts.serialize_ros1(msg, Image.__msgtype__))
    return path


def child(n: int, clip: Path, trace: bool, recording: Path | None = None) -> dict:
    """One run of n frames in this process (of the looped clip, or of the frames of `recording`,
    read through read_sequence); returns its numbers."""
    import tracemalloc

    from core.app.pipeline import PreparedTrack, TrackRequest, load_model_cached, load_posedb_cached, track_job
    from core.io.sequence import read_sequence
    from core.track import kernels_numba

    model = load_model_cached()
    posedb = load_posedb_cached(None, model)
    kernels_numba.warm_up()
    shape = np.array(json.loads((REPO / "sample_scans" / "pair" / "truth.json").read_text())["shape"])
    source = LoopedSource(read_sequence(clip), n) if recording is None else read_sequence(recording)
    samples = []
    snapshots = {}
    out = Path(tempfile.mkdtemp(prefix="bench_memory_"))

    def progress(fraction, message):
        stage, done = getattr(message, "stage", None), getattr(message, "done", 0)
        if done % SAMPLE_EVERY == 0:
            samples.append((stage, done, _rss_mb()))
        if trace and stage == "forward" and done in (min(200, n // 2), n):
            snapshots[done] = tracemalloc.take_snapshot()
        return False

    if trace:
        tracemalloc.start(5)
    base = _rss_mb()
    t0 = time.perf_counter()
    request = TrackRequest(sequence=recording or clip, person="(bench)", out=out)
    result = track_job(PreparedTrack(request, model, shape, source, posedb), progress=progress)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    fwd = np.array([(d, r) for s, d, r in samples if s == "forward" and d >= 200])
    slope = float(np.polyfit(fwd[:, 0], fwd[:, 1], 1)[0] * 1000) if len(fwd) >= 3 else None
    grew = []
    if len(snapshots) == 2:
        a, b = (snapshots[k] for k in sorted(snapshots))
        for st in b.compare_to(a, "traceback")[:6]:
            frame = st.traceback[-1]
            grew.append(f"{st.size_diff / 2 ** 20:+.2f} MB {Path(frame.filename).name}:{frame.lineno}")
    track_kb = (out / "track.json").stat().st_size / 1024
    left = sorted(p.name for p in out.iterdir())
    for p in out.iterdir():
        p.unlink()
    out.rmdir()
    return {"frames": n, "tracked": len(result.frames), "seconds": seconds, "base_mb": base, "peak_mb": peak,
            "slope_mb_per_1000": slope, "end_forward_mb": samples and max(r for s, d, r in samples if s == "forward"),
            "track_json_kb": track_kb, "left": left, "grew": grew}


def results(counts, clip: Path) -> list[list]:
    """Part 2, what does grow: the per-frame results of n frames (the TrackFrame list, a checkpoint
    of them, the writing of track.json and track.bvh), made up without tracking (poses near rest,
    the tracker's state after one real frame): the traced Python allocations (tracemalloc; numpy
    arrays included), MB."""
    import tracemalloc

    from core.app.pipeline import load_model_cached, load_posedb_cached
    from core.io.sequence import read_sequence
    from core.track.checkpoint import Checkpoint
    from core.track.tracker import Tracker, _People
    from core.track.trackfile import TrackFrame, write_track

    model = load_model_cached()
    posedb = load_posedb_cached(None, model)
    shape = np.array(json.loads((REPO / "sample_scans" / "pair" / "truth.json").read_text())["shape"])
    seq = read_sequence(clip)
    tracker = Tracker(model, shape, seq.camera, posedb)
    people = _People(seq, 6.0, None)
    tracker.step(0, 0.0, people.find(0, seq.frame(0)))
    rng = np.random.default_rng(0)
    rows = []
    for n in counts:
        tracker.state.scores = [float(x) for x in rng.random(n) * 0.02]
        tracemalloc.start()
        frames = [TrackFrame(i, i / 30, model.zero_pose() + rng.normal(0, 0.01, model.zero_pose().shape),
                             rng.normal(0, 1, (len(model.bone_names), 3)), 0.01, "previous", 0.05) for i in range(n)]
        held = tracemalloc.get_traced_memory()[0] / 2 ** 20
        out = Path(tempfile.mkdtemp(prefix="bench_memory_results_"))
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        ck = Checkpoint(out / "track-checkpoint.npz", {"bench": n})
        ck.key = "bench"
        ck._save("forward", n, frames, tracker, people)
        ck_peak = (tracemalloc.get_traced_memory()[1] - base) / 2 ** 20
        tracemalloc.stop()
        times = []
        for _ in range(3):                     # the time of a write, untraced: median of 3
            t0 = time.perf_counter()
            ck._save("forward", n, frames, tracker, people)
            times.append(time.perf_counter() - t0)
        ck_s = float(np.median(times))
        tracemalloc.start()
        ck_mb = (out / "track-checkpoint.npz").stat().st_size / 2 ** 20
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        write_track(out, model, shape, frames, tracker, 30.0, {"bench": n})
        wr_peak = (tracemalloc.get_traced_memory()[1] - base) / 2 ** 20
        tracemalloc.stop()
        js = (out / "track.json").stat().st_size / 2 ** 20
        for f in out.iterdir():
            f.unlink()
        out.rmdir()
        rows.append([n, f1(held), f1(ck_mb), f1(ck_s, 2), f1(ck_peak), f1(js), f1(wr_peak),
                     f1(held + max(ck_peak, wr_peak))])
        del frames
    return rows


def npz_reading(n: int) -> list:
    """Part 3 (--npz N): the resident memory while reading every frame of an uncompressed .npz
    stack of N 640x576 frames (written to the temporary folder, removed after) through
    `core.io.sequence.read_sequence`, in a fresh process: the stack is a memory map, and the
    pages read count as resident (file cache the system may take back) until they are dropped."""
    folder = Path(tempfile.mkdtemp(prefix="bench_memory_npz_"))
    path = folder / "stack.npz"
    try:
        frame = np.full((576, 640), 2500, np.uint16)
        # written member by member: np.savez would need the whole stack in memory
        import zipfile

        with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
            with zf.open("depth.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array_header_1_0(f, {"descr": "<u2", "fortran_order": False,
                                                         "shape": (n, 576, 640)})
                for _ in range(n):
                    f.write(frame.tobytes())
            for k, v in {"fx": 504.0, "fy": 504.0, "cx": 320.0, "cy": 288.0, "depth_scale": 0.001}.items():
                with zf.open(f"{k}.npy", "w") as f:
                    np.lib.format.write_array(f, np.array(v))
        code = ("import json, os, resource, sys; sys.path.insert(0, sys.argv[2])\n"
                "from core.io.sequence import read_sequence\n"
                "rss = lambda: int(open('/proc/self/statm').read().split()[1]) * os.sysconf('SC_PAGE_SIZE') / 2 ** 20\n"
                "seq = read_sequence(sys.argv[1]); before = rss(); out = []\n"
                "for i in range(len(seq)):\n"
                "    seq.frame(i)\n"
                "    if (i + 1) % (len(seq) // 4) == 0: out.append([i + 1, rss()])\n"
                "print(json.dumps({'before': before, 'samples': out,\n"
                "    'peak': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))")
        r = subprocess.run([sys.executable, "-c", code, str(path), str(REPO)], capture_output=True, text=True,
                           check=True)
        run = json.loads(r.stdout)
        return [[n, f1(path.stat().st_size / 2 ** 20, 0), f1(run["before"], 0),
                 ", ".join(f"{k}: {f1(v, 0)}" for k, v in run["samples"]), f1(run["peak"], 0)]]
    finally:
        for f in folder.iterdir():
            f.unlink()
        folder.rmdir()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs="*", default=[500, 1000, 2000])
    ap.add_argument("--tracemalloc", action="store_true", help="list the allocations that grew most")
    ap.add_argument("--results", type=int, nargs="*", default=[1000, 18000],
                    help="frame counts of part 2 (the per-frame results)")
    ap.add_argument("--npz", type=int, metavar="N", help="part 3: read an uncompressed .npz stack of N frames")
    ap.add_argument("--recording", nargs="*", choices=("mkv", "mkv-pinhole", "bag"), default=[],
                    help="part 4: track a long .mkv (with a lens, or mkv-pinhole: without) / .bag file")
    ap.add_argument("--recording-frames", type=int, default=4000, help="frames of each part-4 recording")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--child-recording", help=argparse.SUPPRESS)
    args = ap.parse_args()
    clip = make_clip()
    if args.child:
        rec = Path(args.child_recording) if args.child_recording else None
        print(json.dumps(child(args.child, clip, args.tracemalloc, rec)))
        return
    rows, runs = [], []
    for n in args.frames:
        cmd = [sys.executable, __file__, "--child", str(n)] + (["--tracemalloc"] if args.tracemalloc else [])
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            sys.exit(f"the run of {n} frames failed:\n{r.stderr[-3000:]}")
        run = json.loads(r.stdout.strip().splitlines()[-1])
        runs.append(run)
        print(f"{n} frames: {run}", file=sys.stderr)
        rows.append([n, run["tracked"], f1(run["seconds"], 0), f1(n / run["seconds"]), f1(run["base_mb"], 0),
                     f1(run["end_forward_mb"], 0), f1(run["peak_mb"], 0), f1(run["peak_mb"] / run["base_mb"], 2),
                     f1(run["slope_mb_per_1000"], 1), f1(run["track_json_kb"] / 1024, 1), ", ".join(run["left"])])
    if rows:
        print(f"\nTracking a looped {CLIP_FRAMES}-frame 640x576 clip through track_job (both passes, checkpoints "
              f"every 100 frames), one process per row\n")
        print(table(["frames", "tracked", "s", "frames/s (both passes)", "RSS before (MB)", "RSS end of forward (MB)",
                     "peak RSS (MB)", "peak / before", "RSS growth in the forward pass (MB / 1000 frames)",
                     "track.json (MB)", "left in the output folder"], rows))
    if len(runs) >= 2:
        x = np.array([r["frames"] for r in runs], float)
        y = np.array([r["peak_mb"] for r in runs])
        k, c = np.polyfit(x, y, 1)
        print(f"\npeak RSS ~ {c:.0f} MB + {k * 1000:.1f} MB per 1000 frames: {c + k * 18000:.0f} MB at 18 000 frames "
              f"(10 min at 30 fps; the goal is <= 1536 MB)")
    if args.results:
        print("\nPart 2: the per-frame results, without tracking (tracemalloc, MB)\n")
        print(table(["frames", "TrackFrame list held", "checkpoint file", "checkpoint write (s, median of 3)",
                     "checkpoint write peak", "track.json file", "track.json + .bvh write peak",
                     "results at their peak"], results(args.results, clip)))
    if args.npz:
        print("\nPart 3: reading every frame of an uncompressed .npz stack (a memory map), RSS (MB)\n")
        print(table(["frames", "file (MB)", "RSS after reading the index", "RSS after frames read", "peak RSS"],
                    npz_reading(args.npz)))
    if args.recording:
        rec_rows = []
        for kind in args.recording:
            folder = Path(tempfile.mkdtemp(prefix="bench_memory_rec_"))
            n = args.recording_frames
            try:
                t0 = time.perf_counter()
                suffix = kind.split("-")[0]
                path = write_long_bag(folder / "long.bag", clip, n) if kind == "bag" else \
                    write_long_mkv(folder / f"long.{suffix}", clip, n, lens=kind == "mkv")
                write_s = time.perf_counter() - t0
                size = path.stat().st_size / 2 ** 30
                r = subprocess.run([sys.executable, __file__, "--child", str(n), "--child-recording", str(path)],
                                   capture_output=True, text=True)
                if r.returncode:
                    sys.exit(f"the {kind} run of {n} frames failed:\n{r.stderr[-3000:]}")
                run = json.loads(r.stdout.strip().splitlines()[-1])
                print(f"{kind} {n} frames: {run}", file=sys.stderr)
            finally:
                for f in folder.iterdir():
                    f.unlink()
                folder.rmdir()
            rec_rows.append([kind, n, f1(size, 2), f1(write_s, 0), run["tracked"], f1(run["seconds"], 0),
                             f1(n / run["seconds"]), f1(run["base_mb"], 0), f1(run["end_forward_mb"], 0),
                             f1(run["peak_mb"], 0), f1(run["slope_mb_per_1000"], 1), ", ".join(run["left"])])
        print("\nPart 4: tracking a recording file of the looped clip through track_job (read_sequence), one "
              "process per row\n")
        print(table(["file", "frames", "size (GB)", "written in (s)", "tracked", "s", "frames/s (both passes)",
                     "RSS before (MB)", "RSS end of forward (MB)", "peak RSS (MB)",
                     "RSS growth in the forward pass (MB / 1000 frames)", "left in the output folder"], rec_rows))
    for run in runs:
        if run["grew"]:
            print(f"\n{run['frames']} frames, grew most over the forward pass (tracemalloc):")
            for g in run["grew"]:
                print("   ", g)


if __name__ == "__main__":
    main()
