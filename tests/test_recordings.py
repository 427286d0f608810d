"""Sensor recordings read through `read_sequence`: Azure Kinect / Orbbec .mkv, RealSense / ROS 1
.bag, ROS 2 bag folders and TUM RGB-D folders. Each test file is written here with the format's
own library (ebmlite for Matroska, rosbags for bags), read back and compared with what was
written: frames, intrinsics, timestamps; damaged files (truncated, no depth stream, another
codec or encoding, no frames) give an InputError naming the file and the problem. The sample
sequence written into a bag and an .mkv reads frame for frame as the PNG folder, and tracks
through `python -m core track` like it."""
from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from core.errors import InputError
from core.io.camera import PRESETS, Camera, undistort_depth
from core.io.frames import FrameSource
from core.io.sequence import Sequence, read_sequence
from support import REPO

ebmlite = pytest.importorskip("ebmlite", reason="the 'recordings' extra (ebmlite) is not installed")
pytest.importorskip("rosbags", reason="the 'recordings' extra (rosbags) is not installed")

SEQUENCE = REPO / "sample_scans" / "sequence"
RNG = np.random.default_rng(7)


def _depth_frames(F: int, W: int, H: int) -> np.ndarray:
    """(F, H, W) uint16 mm: a plausible scene (1-3 m) with holes (0 = no reading)."""
    d = RNG.integers(1000, 3000, size=(F, H, W)).astype(np.uint16)
    d[RNG.random((F, H, W)) < 0.1] = 0
    return d


# --------------------------------------------------------------------------------------------
# Matroska (Azure Kinect) files, written with ebmlite

AZURE_NORMALISED = [0.5122697949409485, 0.49451231956481934, 0.4921168386936188, 0.4921667277812958]


def _calibration() -> dict:
    params = AZURE_NORMALISED + [3.13, 2.32, 0.13, 3.46, 3.35, 0.66, 0.0, 0.0, -5.1e-5, 8.1e-5]
    return {"CalibrationInformation": {"Cameras": [
        {"Location": "CALIBRATION_CameraLocationD0", "Purpose": "CALIBRATION_CameraPurposeDepth",
         "Intrinsics": {"ModelType": "CALIBRATION_LensDistortionModelBrownConrady", "ModelParameterCount": 14,
                        "ModelParameters": params},
         "SensorWidth": 1024, "SensorHeight": 1024, "MetricRadius": 1.74,
         "Rt": {"Rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "Translation": [0, 0, 0]}},
        {"Location": "CALIBRATION_CameraLocationPV0", "Purpose": "CALIBRATION_CameraPurposePhotoVideo",
         "Intrinsics": {"ModelParameters": [0.5, 0.5, 0.47, 0.63] + [0.0] * 10},
         "SensorWidth": 4096, "SensorHeight": 3072, "MetricRadius": 0,
         "Rt": {"Rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "Translation": [-0.032, -0.002, 0.004]}}]}}


def _track(number: int, name: str, W: int, H: int, fourcc: bytes = b"b16g", codec: str = "V_MS/VFW/FOURCC") -> dict:
    bih = struct.pack("<IiiHH4sIiiII", 40, W, H, 1, 16, fourcc, W * H * 2, 0, 0, 0, 0)
    return {"TrackNumber": number, "TrackUID": 1000 + number, "TrackType": 1, "Name": name, "CodecID": codec,
            "CodecPrivate": bih, "Video": {"PixelWidth": W, "PixelHeight": H}}


def write_mkv(path: Path, depth: np.ndarray, times: np.ndarray, *, calibration: dict | None = None,
              name: str = "DEPTH", fourcc: bytes = b"b16g", codec: str = "V_MS/VFW/FOURCC", colour: bool = True) -> Path:
    """An Azure Kinect-style .mkv, written with ebmlite's encoder: a COLOR track (junk blocks),
    the depth track (`depth` (F, H, W) mm as big-endian b16g, one cluster per frame at `times` s,
    timecodes in microseconds as k4arecorder writes them), calibration.json attached. (ebmlite
    encodes a master element from a dict; a list value repeats the element.)"""
    schema = ebmlite.loadSchema("matroska.xml")
    F, H, W = depth.shape
    tracks = [_track(2, name, W, H, fourcc, codec)]
    if colour:
        tracks.insert(0, {"TrackNumber": 1, "TrackUID": 1001, "TrackType": 1, "Name": "COLOR", "CodecID": "V_MJPEG",
                          "Video": {"PixelWidth": 64, "PixelHeight": 48}})
    segment = {"Info": {"TimecodeScale": 1000, "MuxingApp": "test", "WritingApp": "test"},
               "Tracks": {"TrackEntry": tracks}}
    if calibration is not None:
        segment["Attachments"] = {"AttachedFile": [{
            "FileName": "calibration.json", "FileMimeType": "application/octet-stream",
            "FileData": json.dumps(calibration).encode(), "FileUID": 77}]}
    clusters = []
    for k in range(F):
        blocks = [b"\x81" + struct.pack(">hB", 0, 0x80) + b"\xff\xd8junk\xff\xd9"] if colour else []
        blocks.append(b"\x82" + struct.pack(">hB", 0, 0x80) + depth[k].astype(">u2").tobytes())
        clusters.append({"Timecode": int(round(times[k] * 1e6)), "SimpleBlock": blocks})
    if clusters:
        segment["Cluster"] = clusters
    data = schema.encodes({"EBML": {"EBMLVersion": 1, "EBMLReadVersion": 1, "EBMLMaxIDLength": 4,
                                    "EBMLMaxSizeLength": 8, "DocType": "matroska", "DocTypeVersion": 4,
                                    "DocTypeReadVersion": 2},
                           "Segment": segment})
    path.write_bytes(data)
    return path


def test_mkv_reads_back_frames_intrinsics_and_times(tmp_path):
    W, H = 320, 288                                           # Azure Kinect NFOV 2x2 binned
    depth = _depth_frames(4, W, H)
    times = np.array([0.0, 0.033333, 0.066667, 0.1])
    path = write_mkv(tmp_path / "rec.mkv", depth, times, calibration=_calibration())
    seq = read_sequence(path)
    assert isinstance(seq, Sequence) and isinstance(seq, FrameSource)
    assert len(seq) == 4 and seq.frames is None
    np.testing.assert_allclose(seq.timestamps, times, atol=1e-6)
    cx, cy, fx, fy = AZURE_NORMALISED
    # the SDK's NFOV 2x2 binned mode: 512 px binned sensor, crop (96, 90), pixel centres at 0
    assert seq.camera == Camera(W, H, fx * 512, fy * 512, cx * 512 - 96 - 0.5, cy * 512 - 90 - 0.5, 0.001)
    # the lens: calibration.json's k1..k6 and p2, p1 (the SDK's order) as OpenCV's k1, k2, p1, p2, k3..k6
    assert seq.lens == Camera(W, H, seq.camera.fx, seq.camera.fy, seq.camera.cx, seq.camera.cy, 0.001,
                              "brown-conrady", (3.13, 2.32, 8.1e-5, -5.1e-5, 0.13, 3.46, 3.35, 0.66), 1.74)
    for i, t, d in seq.iter_frames():
        np.testing.assert_array_equal(seq.reader.raw(i), depth[i])
        np.testing.assert_array_equal(d, undistort_depth(seq.lens, depth[i] * 0.001))
    np.testing.assert_array_equal(seq.frame(-1), undistort_depth(seq.lens, depth[-1] * 0.001))


def test_mkv_calibration_gives_the_preset_of_each_depth_mode(tmp_path):
    names = {(640, 576): "azure-nfov-unbinned", (320, 288): "azure-nfov-binned",
             (1024, 1024): "azure-wfov-unbinned", (512, 512): "azure-wfov-binned"}
    from core.io.mkv import depth_intrinsics

    for (W, H), name in names.items():
        cam = depth_intrinsics(_calibration(), W, H, "x.mkv")
        p = PRESETS[name]
        assert (cam.width, cam.height) == (p["width"], p["height"])
        np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [p["fx"], p["fy"], p["cx"], p["cy"]], atol=0.01)


def _expect(path: Path, pattern: str):
    with pytest.raises(InputError) as e:
        read_sequence(path)
    assert e.value.path == str(path)
    assert re.search(pattern, e.value.problem), e.value.problem


def test_damaged_mkv_files_say_what_is_wrong(tmp_path):
    W, H = 320, 288
    depth, times = _depth_frames(3, W, H), np.array([0.0, 1 / 30, 2 / 30])
    good = write_mkv(tmp_path / "good.mkv", depth, times, calibration=_calibration())
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(good.read_bytes()[: int(good.stat().st_size * 0.7)])
    _expect(cut, r"truncated recording")
    _expect(write_mkv(tmp_path / "nodepth.mkv", depth, times, calibration=_calibration(), name="IR"),
            r"no depth track.*COLOR \(V_MJPEG\), IR")
    _expect(write_mkv(tmp_path / "mjpg.mkv", depth, times, calibration=_calibration(), fourcc=b"MJPG"),
            r"codec is V_MS/VFW/FOURCC \(fourcc 'MJPG'\); expected 16-bit raw depth")
    _expect(write_mkv(tmp_path / "empty.mkv", depth[:0], times[:0], calibration=_calibration()),
            r"no depth frames: the DEPTH track is empty")
    _expect(write_mkv(tmp_path / "nocal.mkv", depth, times), r"no calibration.json attachment")
    (tmp_path / "text.mkv").write_text("not a video")
    _expect(tmp_path / "text.mkv", r"not a Matroska \(.mkv\) file")


# --------------------------------------------------------------------------------------------
# bags, written with rosbags

def _ros1():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def _header(ts, t: float):
    """A std_msgs/Header at t s (ROS 1 has a seq field, ROS 2 not)."""
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    sec = int(t)
    extra = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}
    return Header(**extra, stamp=Time(sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id="depth")


def _image(ts, t: float, depth: np.ndarray, encoding: str = "mono16"):
    H, W = depth.shape[:2]
    data = np.ascontiguousarray(depth).view(np.uint8).reshape(-1)
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, t), height=H, width=W, encoding=encoding,
                                             is_bigendian=0, step=data.size // H, data=data)


def _camera_info(ts, cam: Camera, model: str = "plumb_bob"):
    CameraInfo, Roi = ts.types["sensor_msgs/msg/CameraInfo"], ts.types["sensor_msgs/msg/RegionOfInterest"]
    K = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1.0])
    kw = dict(header=_header(ts, 0.0), height=cam.height, width=cam.width, distortion_model=model)
    d = np.array(cam.coeffs) if cam.coeffs else np.zeros(5)
    mats = dict(d=d, k=K, r=np.eye(3).reshape(-1), p=np.zeros(12))
    lower = "k" in CameraInfo.__dataclass_fields__                  # ROS 2 field names
    kw.update(mats if lower else {k.upper(): v for k, v in mats.items()})
    return CameraInfo(**kw, binning_x=0, binning_y=0,
                      roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


REALSENSE = "/device_0/sensor_0/Depth_0"


def write_realsense_bag(path: Path, depth: np.ndarray, times: np.ndarray, cam: Camera | None, *,
                        units: float | None = 0.001, encoding: str = "mono16", topic: str = REALSENSE + "/image/data",
                        raw: np.ndarray | None = None, compression: str | None = None,
                        lens_model: str = "plumb_bob") -> Path:
    """A RealSense-style ROS 1 bag: depth (F, H, W) on `topic` (header stamps `times` s; bag times
    from 0), camera_info, the Depth Units option; a colour topic alongside. `raw`: frames as
    stored when not `depth` (e.g. 0.1 mm units; or a list of frames of any sizes); compression:
    'LZ4' or 'BZ2' chunks (None: uncompressed, as RealSense's recorder writes)."""
    from rosbags.rosbag1 import Writer

    ts = _ros1()
    frames = depth if raw is None else raw
    writer = Writer(path)
    if compression:
        writer.set_compression(Writer.CompressionFormat[compression])
    with writer as w:
        img = w.add_connection(topic, "sensor_msgs/msg/Image", typestore=ts)
        col = w.add_connection("/device_0/sensor_1/Color_0/image/data", "sensor_msgs/msg/Image", typestore=ts)
        if cam is not None:
            info = w.add_connection(topic.rsplit("/image/data", 1)[0] + "/info/camera_info",
                                    "sensor_msgs/msg/CameraInfo", typestore=ts)
            w.write(info, 0, ts.serialize_ros1(_camera_info(ts, cam, lens_model), "sensor_msgs/msg/CameraInfo"))
        if units is not None:
            unit = w.add_connection("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32", typestore=ts)
            w.write(unit, 0, ts.serialize_ros1(ts.types["std_msgs/msg/Float32"](data=units), "std_msgs/msg/Float32"))
        for k in range(len(frames)):
            t_bag = int(1e6 + k * 33_000_000)
            w.write(col, t_bag, ts.serialize_ros1(_image(ts, times[k], np.zeros((4, 6, 3), np.uint8), "rgb8"),
                                                  "sensor_msgs/msg/Image"))
            w.write(img, t_bag, ts.serialize_ros1(_image(ts, times[k], frames[k], encoding), "sensor_msgs/msg/Image"))
    return path


def test_realsense_bag_reads_back_frames_intrinsics_units_and_times(tmp_path):
    W, H = 64, 48
    cam = Camera(W, H, 38.4, 38.5, 31.7, 23.2, 0.001)
    depth = _depth_frames(5, W, H)
    times = 1700000000.0 + np.arange(5) / 30 + 0.0001 * np.arange(5) ** 2
    raw = (depth * 10).astype(np.uint16)                 # stored in 0.1 mm units (Depth Units 0.0001)
    path = write_realsense_bag(tmp_path / "rec.bag", depth, times, cam, units=0.0001, raw=raw)
    seq = read_sequence(path)
    assert len(seq) == 5 and seq.camera == Camera(W, H, 38.4, 38.5, 31.7, 23.2, 0.0001)
    np.testing.assert_allclose(seq.timestamps, times, rtol=0, atol=1e-6)
    order = [3, 0, 4, 1, 2]                              # random access, as the backward pass reads
    for i in order:
        np.testing.assert_allclose(seq.frame(i), depth[i] * 0.001, atol=1e-12)


def _count_image_reads(monkeypatch) -> list:
    """Record the message type of every message rosbags deserializes (AnyReader.deserialize)."""
    from rosbags.highlevel import AnyReader

    seen, real = [], AnyReader.deserialize
    monkeypatch.setattr(AnyReader, "deserialize", lambda self, raw, typ: (seen.append(typ), real(self, raw, typ))[1])
    return seen


def test_opening_a_bag_reads_its_index_not_its_images(tmp_path, monkeypatch):
    """Frames and stamps come from the bag's index and the messages' headers: opening a
    RealSense-style bag deserializes one depth image (the first: size, encoding), not all 30;
    frames read later are the ones written, and the compressed bag (read the slow way) agrees."""
    W, H, F = 32, 24, 30
    cam = Camera(W, H, 30.0, 30.0, 15.5, 11.5)
    depth = _depth_frames(F, W, H)
    times = 1700000000.0 + np.arange(F) / 30 + 0.0001 * np.arange(F) ** 2
    plain = write_realsense_bag(tmp_path / "plain.bag", depth, times, cam)
    packed = write_realsense_bag(tmp_path / "lz4.bag", depth, times, cam, compression="LZ4")
    seen = _count_image_reads(monkeypatch)
    seq = read_sequence(plain)
    assert seen.count("sensor_msgs/msg/Image") == 1           # before: 30, one per frame
    assert len(seq) == F and seq.camera == Camera(W, H, 30.0, 30.0, 15.5, 11.5, 0.001)
    np.testing.assert_allclose(seq.timestamps, times, rtol=0, atol=1e-6)
    for i in (F - 1, 0, 17):
        np.testing.assert_allclose(seq.frame(i), depth[i] * 0.001, atol=1e-12)
    slow = read_sequence(packed)
    np.testing.assert_array_equal(slow.timestamps, seq.timestamps)
    np.testing.assert_array_equal(slow.frame(17), seq.frame(17))


def test_a_bag_frame_of_another_size_is_named_when_it_is_read(tmp_path):
    """Opening no longer reads every image: a frame of another size is an InputError naming the
    bag and the frame when the tracker reaches it (and at opening for a compressed bag)."""
    W, H = 32, 24
    cam = Camera(W, H, 30.0, 30.0, 15.5, 11.5)
    frames = list(_depth_frames(4, W, H))
    frames[2] = _depth_frames(1, W // 2, H // 2)[0]
    path = write_realsense_bag(tmp_path / "sizes.bag", frames[0][None], np.arange(4) / 30, cam, raw=frames)
    seq = read_sequence(path)
    seq.frame(1)
    with pytest.raises(InputError, match=r"frame 2 on /device_0/sensor_0/Depth_0/image/data is 16x12 mono16, "
                                         r"the first is 32x24 mono16") as e:
        seq.frame(2)
    assert str(e.value).startswith(f"{path}: ")
    packed = write_realsense_bag(tmp_path / "sizes-lz4.bag", frames[0][None], np.arange(4) / 30, cam, raw=frames,
                                 compression="LZ4")
    _expect(packed, r"frame 2 on .* is 16x12 mono16, the first is 32x24 mono16")


def test_ros_bag_with_float_depth_and_a_camera_info_beside_it(tmp_path):
    from rosbags.rosbag1 import Writer

    ts = _ros1()
    W, H = 64, 48
    cam = Camera(W, H, 50.0, 50.0, 32.0, 24.0)
    metres = _depth_frames(3, W, H).astype(np.float32) * np.float32(0.001)
    with Writer(tmp_path / "ros.bag") as w:
        img = w.add_connection("/camera/depth/image_rect", "sensor_msgs/msg/Image", typestore=ts)
        info = w.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        w.write(info, 1, ts.serialize_ros1(_camera_info(ts, cam), "sensor_msgs/msg/CameraInfo"))
        for k in range(3):
            w.write(img, 10 + k * 50_000_000, ts.serialize_ros1(_image(ts, 5.0 + k * 0.05, metres[k], "32FC1"),
                                                                 "sensor_msgs/msg/Image"))
    seq = read_sequence(tmp_path / "ros.bag")
    assert (seq.camera.fx, seq.camera.cx, seq.camera.width) == (50.0, 32.0, W)
    np.testing.assert_allclose(seq.timestamps, [5.0, 5.05, 5.1], atol=1e-6)
    np.testing.assert_array_equal(seq.frame(1), metres[1].astype(np.float64))


def test_ros2_bag_folder(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    W, H = 64, 48
    cam = Camera(W, H, 40.0, 40.0, 31.5, 23.5)
    depth = _depth_frames(3, W, H)
    with Writer(tmp_path / "bag2", version=8) as w:
        img = w.add_connection("/camera/depth/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        info = w.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        w.write(info, 1, ts.serialize_cdr(_camera_info(ts, cam), "sensor_msgs/msg/CameraInfo"))
        for k in range(3):
            w.write(img, 100 + k, ts.serialize_cdr(_image(ts, 2.0 + k / 15, depth[k], "16UC1"), "sensor_msgs/msg/Image"))
    seq = read_sequence(tmp_path / "bag2")
    assert seq.camera == Camera(W, H, 40.0, 40.0, 31.5, 23.5, 0.001)
    np.testing.assert_allclose(seq.timestamps, 2.0 + np.arange(3) / 15, atol=1e-6)
    np.testing.assert_array_equal(seq.frame(2), depth[2] * 0.001)


def test_a_ros2_bag_opens_from_its_database_not_its_images(tmp_path, monkeypatch):
    """A ROS 2 bag in SQLite storage: opening reads each depth message's header stamp (12 bytes
    of its row) and deserializes one image (the first: size, encoding), not all 30; the stamps
    and frames are those written, and the same as when every message is read."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    import core.io.bag as bag

    ts = get_typestore(Stores.ROS2_HUMBLE)
    W, H, F = 32, 24, 30
    cam = Camera(W, H, 30.0, 30.0, 15.5, 11.5)
    depth = _depth_frames(F, W, H)
    times = 1700000000.0 + np.arange(F) / 30 + 0.0001 * np.arange(F) ** 2
    with Writer(tmp_path / "bag2", version=8) as w:
        img = w.add_connection("/camera/depth/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        col = w.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        info = w.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        w.write(info, 1, ts.serialize_cdr(_camera_info(ts, cam), "sensor_msgs/msg/CameraInfo"))
        for k in range(F):
            t_bag = 1000 + k * 33_000_000
            w.write(col, t_bag, ts.serialize_cdr(_image(ts, times[k], np.zeros((4, 6, 3), np.uint8), "rgb8"),
                                                 "sensor_msgs/msg/Image"))
            w.write(img, t_bag, ts.serialize_cdr(_image(ts, times[k], depth[k], "16UC1"), "sensor_msgs/msg/Image"))
    seen = _count_image_reads(monkeypatch)
    seq = read_sequence(tmp_path / "bag2")
    assert seen.count("sensor_msgs/msg/Image") == 1           # before: 30, one per frame
    assert len(seq) == F and seq.camera == Camera(W, H, 30.0, 30.0, 15.5, 11.5, 0.001)
    np.testing.assert_allclose(seq.timestamps, times, rtol=0, atol=1e-6)
    for i in (F - 1, 0, 17):
        np.testing.assert_array_equal(seq.frame(i), depth[i] * 0.001)
    monkeypatch.setattr(bag, "_stamps_from_sqlite", lambda reader, conns: None)
    slow = read_sequence(tmp_path / "bag2")
    assert seen.count("sensor_msgs/msg/Image") > F
    np.testing.assert_array_equal(slow.timestamps, seq.timestamps)
    np.testing.assert_array_equal(slow.frame(17), seq.frame(17))


def test_damaged_bags_say_what_is_wrong(tmp_path):
    W, H = 64, 48
    cam = Camera(W, H, 38.4, 38.5, 31.7, 23.2)
    depth, times = _depth_frames(4, W, H), np.arange(4) / 30
    good = write_realsense_bag(tmp_path / "good.bag", depth, times, cam)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[: int(good.stat().st_size * 0.6)])
    _expect(cut, r"truncated bag: its index starts at byte \d+ but the file has \d+ bytes")
    _expect(write_realsense_bag(tmp_path / "notopic.bag", depth, times, cam, topic="/device_0/sensor_0/Infrared_1/image/data"),
            r"no depth image topic.*Infrared_1/image/data")
    rgb = np.repeat(depth[..., None].astype(np.uint8), 3, axis=-1)
    _expect(write_realsense_bag(tmp_path / "rgb.bag", rgb, times, cam, encoding="rgb8"),
            r"has encoding 'rgb8'; expected 16UC1 or mono16")
    _expect(write_realsense_bag(tmp_path / "empty.bag", depth[:0], times[:0], cam),
            r"no depth frames: the topic /device_0/sensor_0/Depth_0/image/data has no messages")
    _expect(write_realsense_bag(tmp_path / "nocam.bag", depth, times, None), r"no intrinsics: no sensor_msgs/CameraInfo")
    from rosbags.rosbag1 import Writer

    with Writer(tmp_path / "open.bag") as w:                 # a recording killed before it closed
        w.add_connection(REALSENSE + "/image/data", "sensor_msgs/msg/Image", typestore=_ros1())
        w.bio.flush()
        (tmp_path / "killed.bag").write_bytes((tmp_path / "open.bag").read_bytes())
    _expect(tmp_path / "killed.bag", r"the bag was never closed \(no index")
    (tmp_path / "text.bag").write_text("not a bag")
    _expect(tmp_path / "text.bag", r"not a ROS bag")


# --------------------------------------------------------------------------------------------
# TUM RGB-D folders

def _tum_folder(folder: Path, depth_5000: np.ndarray, times: np.ndarray) -> Path:
    from PIL import Image

    (folder / "depth").mkdir(parents=True)
    lines = ["# depth maps", "# file: 'rgbd_dataset_freiburg1_xyz.bag'", "# timestamp filename"]
    for k, t in enumerate(times):
        name = f"depth/{t:.6f}.png"
        Image.fromarray(depth_5000[k].astype(np.uint16)).save(folder / name)
        lines.append(f"{t:.6f} {name}")
    (folder / "depth.txt").write_text("\n".join(lines) + "\n")
    (folder / "rgb").mkdir()
    return folder


def test_tum_folder_reads_at_5000_units_per_metre_with_the_freiburg_preset(tmp_path):
    raw = (_depth_frames(3, 640, 480).astype(np.uint32) * 5).astype(np.uint16)     # 1/5000 m units
    times = np.array([1305031102.160407, 1305031102.194330, 1305031102.226738])
    folder = _tum_folder(tmp_path / "rgbd_dataset_freiburg1_xyz", raw, times)
    seq = read_sequence(folder)
    assert seq.camera == Camera(**PRESETS["tum-fr1"]) and seq.camera.depth_scale == 0.0002
    np.testing.assert_array_equal(seq.timestamps, times)
    np.testing.assert_allclose(seq.frame(1), raw[1] * 0.0002)
    assert any("tum-fr1" in n for n in seq.notes)


def test_tum_folder_problems(tmp_path):
    raw = _depth_frames(2, 64, 48) * 5
    folder = _tum_folder(tmp_path / "mine", raw, np.array([1.0, 1.1]))
    _expect(folder, r"TUM RGB-D folder without intrinsics")
    (folder / "intrinsics.json").write_text(Camera(64, 48, 50.0, 50.0, 31.5, 23.5).to_json())
    seq = read_sequence(folder)
    assert seq.camera == Camera(64, 48, 50.0, 50.0, 31.5, 23.5, 0.0002)
    (folder / "depth" / "1.100000.png").unlink()
    with pytest.raises(InputError) as e:
        read_sequence(folder)
    assert e.value.path == str(folder / "depth" / "1.100000.png") and "listed in depth.txt line 5" in e.value.problem
    (folder / "depth.txt").write_text("# nothing\n")
    with pytest.raises(InputError, match="no depth frames listed"):
        read_sequence(folder)


# --------------------------------------------------------------------------------------------
# the sample sequence as a recording

def _sample():
    if not (SEQUENCE / "intrinsics.json").exists():
        pytest.skip("sample_scans/ is missing (scripts/make_sample_scans.py makes it)")
    return read_sequence(SEQUENCE)


def _raw_mm(seq: Sequence, i: int) -> np.ndarray:
    from PIL import Image

    return np.array(Image.open(seq.frames[i])).astype(np.uint16)


def test_the_sample_sequence_as_a_bag_and_an_mkv_reads_as_the_png_folder(tmp_path):
    png = _sample()
    raw = np.stack([_raw_mm(png, i) for i in range(len(png))])
    bag = read_sequence(write_realsense_bag(tmp_path / "sample.bag", raw, png.timestamps, png.camera))
    mkv = read_sequence(write_mkv(tmp_path / "sample.mkv", raw, png.timestamps, colour=False), png.camera)
    for rec in (bag, mkv):
        assert rec.camera == png.camera and len(rec) == len(png)
        np.testing.assert_allclose(rec.timestamps, png.timestamps, atol=1e-6)
        assert rec.fps == pytest.approx(png.fps, rel=1e-4)
        for i in range(len(png)):
            np.testing.assert_array_equal(rec.frame(i), png.frame(i))


def _through_barrel_lens(png: Sequence, frames) -> tuple[Camera, np.ndarray]:
    """A lens with strong barrel distortion on the sample's camera, and the sample's `frames` as
    it records them (F, H, W) uint16 mm: each raw pixel takes the depth where its ray lands in the
    pinhole image (nearest pixel; 0 where it lands outside)."""
    from dataclasses import replace

    cam = png.camera
    lens = replace(cam, distortion="brown-conrady", coeffs=(-0.28, 0.08, 1e-3, -5e-4, 0.0))
    rays = lens.rays()
    u = np.rint(lens.fx * rays[..., 0] + lens.cx).astype(int)
    v = np.rint(lens.fy * rays[..., 1] + lens.cy).astype(int)
    seen = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    raw = [np.where(seen, np.rint(png.frame(i) * 1000)[v.clip(0, cam.height - 1), u.clip(0, cam.width - 1)], 0)
           for i in frames]
    return lens, np.stack(raw).astype(np.uint16)


def test_a_frame_recorded_through_a_lens_unprojects_like_the_pinhole_frame(tmp_path):
    """A sample frame as a lens with strong barrel distortion records it (each raw pixel takes the
    pinhole image's depth where its ray lands), written into a bag with the lens in camera_info:
    read back, the frame is the pinhole image again, its points where the sample's are."""
    png = _sample()
    cam = png.camera
    lens, raw = _through_barrel_lens(png, (0, 60))
    ideal = [png.frame(i) for i in (0, 60)]
    for model in ("plumb_bob", "Brown Conrady"):       # ROS's name, and librealsense's
        seq = read_sequence(write_realsense_bag(tmp_path / f"{model[0]}.bag", raw, png.timestamps[:2], lens,
                                                lens_model=model))
        assert seq.lens == lens and seq.camera == cam
        assert any("lens distortion (brown-conrady) removed" in n for n in seq.notes)
        for k, truth in enumerate(ideal):
            got = seq.frame(k)
            both = (got > 0) & (truth > 0)
            assert both.sum() > 0.95 * (truth > 0).sum()          # measured 0.984
            err = np.linalg.norm(cam.unproject(got) - cam.unproject(truth), axis=-1)[both]
            # measured: median 0.5 mm on both frames; the raw frame read as pinhole: 123 and 126 mm
            assert np.median(err) < 0.005
            flat = raw[k] * 0.001
            off = (flat > 0) & (truth > 0)
            assert np.median(np.linalg.norm(cam.unproject(flat) - cam.unproject(truth), axis=-1)[off]) > 0.02


def test_mkv_with_another_lens_model_is_read_as_pinhole_with_a_note(tmp_path):
    cal = _calibration()
    cal["CalibrationInformation"]["Cameras"][0]["Intrinsics"]["ModelType"] = "CALIBRATION_LensDistortionModelRational6KT"
    seq = read_sequence(write_mkv(tmp_path / "r.mkv", _depth_frames(2, 320, 288), np.array([0.0, 0.1]), calibration=cal))
    assert seq.lens is None and not seq.camera.distorted
    assert any("Rational6KT is not Brown-Conrady" in n for n in seq.notes)


def _zero_person(folder: Path) -> Path:
    """A valid person.json of the shipped model (zero shape, no fit needed)."""
    from core.body.model import DEFAULT_MODEL, load_model
    from core.body.person import person_document

    model = load_model(DEFAULT_MODEL)
    doc = person_document(model, DEFAULT_MODEL, np.zeros(model.n_components),
                          {"front": {"pose": np.zeros(3 + model.dofs.size), "camera_from_model": np.eye(4)}},
                          {"iterations": 0}, {})
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "person.json").write_text(json.dumps(doc))
    return folder / "person.json"


def _png_folder(png, n: int, folder):
    """The first n frames of the sample sequence `png` copied into a PNG folder with its
    intrinsics and timestamps (the reference the recordings are tracked against)."""
    import shutil

    folder.mkdir()
    for i in range(n):
        shutil.copy(png.frames[i], folder / png.frames[i].name)
    shutil.copy(SEQUENCE / "intrinsics.json", folder)
    (folder / "timestamps.txt").write_text("".join(f"{t!r}\n" for t in png.timestamps[:n]))
    return folder


@pytest.mark.slow
def test_track_command_on_a_bag_tracks_as_on_the_png_folder(tmp_path):
    """`python -m core track --sequence rec.bag` through the normal path: the same poses as the
    same frames from a PNG folder (forward and backward pass: the bag is read out of order)."""
    from core.app.cli import main

    png = _sample()
    n = 6
    folder = _png_folder(png, n, tmp_path / "png")
    raw = np.stack([_raw_mm(png, i) for i in range(n)])
    bag = write_realsense_bag(tmp_path / "rec.bag", raw, png.timestamps[:n], png.camera)
    person = _zero_person(tmp_path / "person")
    poses = {}
    for name, seq in (("png", folder), ("bag", bag)):
        assert main(["track", "--sequence", str(seq), "--person", str(person), "--out", str(tmp_path / name)]) == 0
        doc = json.loads((tmp_path / name / "track.json").read_text())
        poses[name] = np.array([f["pose"] for f in doc["frames"]])
    assert poses["bag"].shape[0] == n
    np.testing.assert_array_equal(poses["bag"], poses["png"])


@pytest.mark.filterwarnings("ignore::UnicodeWarning")       # ebmlite warns on the bad strings it meets
def test_randomly_damaged_recordings_give_input_errors_only(tmp_path):
    """Cut short or with bytes overwritten (a fixed seed), an .mkv and a .bag either read or fail
    with an InputError naming the file: never another exception."""
    rng = np.random.default_rng(3)
    files = {"x.mkv": write_mkv(tmp_path / "g.mkv", _depth_frames(2, 320, 288), np.arange(2) / 30,
                                calibration=_calibration()).read_bytes(),
             "x.bag": write_realsense_bag(tmp_path / "g.bag", _depth_frames(2, 64, 48), np.arange(2) / 30,
                                          Camera(64, 48, 40.0, 40.0, 31.5, 23.5)).read_bytes()}
    for name, data in files.items():
        path = tmp_path / name
        for trial in range(100):
            b = bytearray(data[: int(rng.integers(1, len(data)))] if trial < 15 else data)
            for _ in range(0 if trial < 15 else int(rng.integers(1, 8))):
                b[int(rng.integers(0, min(512 if trial % 2 else len(b), len(b))))] = int(rng.integers(0, 256))
            path.write_bytes(bytes(b))
            try:
                seq = read_sequence(path)
                for i in range(len(seq)):
                    seq.frame(i)
            except InputError as e:
                assert e.path == str(path)


def test_a_camera_preset_does_not_replace_a_recordings_own_calibration(tmp_path):
    """`track --camera PRESET` is for sequences without intrinsics of their own: a bag's
    camera_info, an .mkv's calibration and a TUM folder named for the benchmark keep theirs,
    while a folder of PNGs without intrinsics.json (or a plain TUM folder) takes the preset."""
    from core.app.pipeline import TrackRequest, prepare_track
    from core.io.sequence import has_own_intrinsics

    W, H = 64, 48
    cam = Camera(W, H, 38.4, 38.5, 31.7, 23.2, 0.001)
    depth = _depth_frames(2, W, H)
    bag = write_realsense_bag(tmp_path / "rec.bag", depth, np.array([1.0, 1.1]), cam)
    mkv = write_mkv(tmp_path / "rec.mkv", _depth_frames(2, 320, 288), np.array([0.0, 0.1]), calibration=_calibration())
    bench = _tum_folder(tmp_path / "rgbd_dataset_freiburg2_desk", depth * 5, np.array([1.0, 1.1]))
    plain = _tum_folder(tmp_path / "my_tum_capture", _depth_frames(2, 640, 480) * 5, np.array([1.0, 1.1]))
    assert has_own_intrinsics(bag) and has_own_intrinsics(mkv) and has_own_intrinsics(bench)
    assert not has_own_intrinsics(plain) and not has_own_intrinsics(REPO / "sample_scans" / "motion")
    prepared = prepare_track(TrackRequest(sequence=bag, camera="d435-640x480", shape=np.zeros(1), use_posedb=False))
    assert prepared.sequence.camera == cam and prepared.intrinsics is None
    prepared = prepare_track(TrackRequest(sequence=plain, camera="kinect1", shape=np.zeros(1), use_posedb=False))
    assert prepared.intrinsics == "preset:kinect1"
    assert (prepared.sequence.camera.fx, prepared.sequence.camera.depth_scale) == (PRESETS["kinect1"]["fx"], 0.0002)


@pytest.mark.slow
def test_a_recording_through_a_lens_tracks_like_the_pinhole_frames(tmp_path):
    """`track` on a bag of sample frames recorded through a barrel lens (its coefficients in
    camera_info) follows the person as on the pinhole PNG frames; the same bag with the lens left
    out of camera_info does not."""
    from core.app.cli import main

    png = _sample()
    n = 6
    folder = _png_folder(png, n, tmp_path / "png")
    lens, raw = _through_barrel_lens(png, range(n))
    person = _zero_person(tmp_path / "person")
    joints = {}
    for name, seq in (("png", folder), ("lens", write_realsense_bag(tmp_path / "lens.bag", raw, png.timestamps[:n], lens)),
                      ("ignored", write_realsense_bag(tmp_path / "flat.bag", raw, png.timestamps[:n], png.camera))):
        assert main(["track", "--sequence", str(seq), "--person", str(person), "--out", str(tmp_path / name)]) == 0
        doc = json.loads((tmp_path / name / "track.json").read_text())
        joints[name] = np.array([[f["joints"][b] for b in doc["bone_names"]] for f in doc["frames"]])
    off = {k: np.linalg.norm(joints[k] - joints["png"], axis=-1) for k in ("lens", "ignored")}
    # measured: through the lens mean 10.9 mm, max 31 mm from the PNG track, which is the tracker's
    # own spread (the PNG frames with +-1 mm noise: mean 8.5 mm, max 26 mm); lens ignored: mean 31 mm
    assert off["lens"].mean() < 0.02
    assert off["ignored"].mean() > off["lens"].mean() + 0.01
