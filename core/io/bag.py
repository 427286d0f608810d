"""Intel RealSense .bag recordings (ROS 1 bags) and ROS 1 / ROS 2 bags of depth images.

Read with rosbags (pure Python; it reads ROS 1 .bag files and ROS 2 bag folders, and uses the
message definitions stored in the bag). The depth stream is a sensor_msgs/Image topic:
- RealSense (librealsense's recorder, the RealSense Viewer): `/device_0/sensor_<s>/Depth_<i>/image/data`,
  encoding mono16 (16-bit depth units), its intrinsics on `.../Depth_<i>/info/camera_info`
  (sensor_msgs/CameraInfo K) and its depth units in metres on
  `/device_0/sensor_<s>/option/Depth Units/value` (std_msgs/Float32; 0.001 unless changed);
- any other ROS camera driver: an image topic with "depth" in its name, encoding 16UC1 or mono16
  (millimetres) or 32FC1 (metres), the intrinsics on the `camera_info` topic beside it.
Timestamps are the images' header stamps (the sensor's clock) in seconds; where those are not
increasing (or all zero) the bag's receive times are used and a note says so. The camera_info's
lens distortion (`lens_model`) goes into the camera; `read_sequence` then resamples each frame
into the ideal pinhole image.

Opening a ROS 1 bag with uncompressed chunks (RealSense's recorder writes them) reads only the
bag's index (rosbags: the connections, their message counts and each message's bag time and
place), the first depth message (its size and encoding) and each depth message's header stamp
(a few bytes at its place), never the images; `frame(i)` reads message i from the bag (by its
bag time) and checks it against the first. A ROS 2 bag in SQLite storage (rosbag2's default)
is opened the same way from its messages table (`_stamps_from_sqlite`: 12 bytes of each depth
message). Compressed ROS 1 bags, ROS 2 bags in MCAP storage and ROS 2 bags compressed per
message are indexed by reading every depth message once.
"""
from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from .camera import Camera
from .frames import Recording

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
REALSENSE_DEPTH = re.compile(r"/Depth_\d+/image/data$")
REALSENSE_UNITS = re.compile(r"/sensor_\d+/option/Depth[ _]Units/value$")
# encodings of depth images: numpy dtype and whether values are metres (else depth units)
ENCODINGS = {"16UC1": ("u2", False), "mono16": ("u2", False), "32FC1": ("f4", True)}
_INSTALL = "reading .bag recordings needs rosbags (the 'recordings' extra: pip install rosbags==0.11.9)"


# CameraInfo distortion_model names (ROS's, and librealsense's rs2_distortion names as its recorder
# writes them), squeezed to lower-case letters, and the core.io.camera model each one is
LENS_MODELS = {"plumbbob": "brown-conrady", "rationalpolynomial": "brown-conrady", "brownconrady": "brown-conrady",
               "modifiedbrownconrady": "modified-brown-conrady", "inversebrownconrady": "modified-brown-conrady"}


def lens_model(name: str, d: np.ndarray, notes: list) -> tuple[str, tuple]:
    """The core.io.camera distortion (model, coefficients) of a CameraInfo's distortion_model and
    D. All-zero coefficients (RealSense D400 depth streams are rectified on the device) or an
    empty D give a pinhole camera. A model not handled (equidistant, F-theta, Kannala-Brandt) is
    not applied and a line is added to `notes`. Coefficient order is OpenCV's (k1, k2, p1, p2, k3,
    k4, k5, k6), which is also librealsense's for its five."""
    d = [float(x) for x in d]
    if not any(d):
        return "none", ()
    key = re.sub(r"[^a-z]", "", name.lower())
    model = LENS_MODELS.get(key)
    if model == "brown-conrady" and len(d) in (4, 5, 8):
        return model, tuple(d)
    if model == "modified-brown-conrady" and len(d) >= 5:
        return model, tuple(d[:5])
    notes.append(f"lens distortion not applied: camera_info's model {name!r} with {len(d)} coefficients "
                 f"is not one this reader handles (plumb_bob, rational_polynomial, RealSense Brown Conrady)")
    return "none", ()


def _ros1_index_pos(path: Path) -> int | None:
    """Where a ROS 1 bag's index starts (its header record's index_pos; 0 = never written), or
    None when the header record is unreadable. The index is written last, when recording stops."""
    import struct

    with open(path, "rb") as f:
        f.seek(13)                                   # past '#ROSBAG V2.0\n'
        head = f.read(4)
        if len(head) < 4:
            return None
        fields = f.read(struct.unpack("<I", head)[0])
    pos = 0
    while pos + 4 <= len(fields):
        n = struct.unpack_from("<I", fields, pos)[0]
        name, _, value = fields[pos + 4: pos + 4 + n].partition(b"=")
        if name == b"index_pos" and len(value) == 8:
            return struct.unpack("<Q", value)[0]
        pos += 4 + n
    return None


def _reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise InputError(path, _INSTALL) from None
    reader = AnyReader([path])
    try:
        reader.open()
    except Exception as e:          # AnyReaderError, and whatever else a damaged file makes rosbags raise
        raise InputError(path, f"not a readable ROS bag: {e} (truncated, or not indexed: 'rosbag reindex' "
                               f"repairs a bag whose recording was cut off)") from e
    return reader


def _message(reader, conn, path: Path, what: str):
    try:
        for c, _t, raw in reader.messages(connections=[conn]):
            return reader.deserialize(raw, c.msgtype)
    except Exception as e:
        raise InputError(path, f"the {what} on {conn.topic} is unreadable ({type(e).__name__}: {e})") from e
    return None


def _field(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


class BagFrames:
    """The depth frames of one bag's `topic`, read on demand by bag time: times (F,) ns, rank (F,)
    (which of the messages sharing a bag time)."""

    def __init__(self, path: Path, topic: str, times: np.ndarray, rank: np.ndarray,
                 first: tuple | None = None):
        self.path, self.topic, self.times, self.rank = path, topic, times, rank
        self.first = first                 # (height, width, encoding) of frame 0, when not checked on opening
        self._reader = None
        self._conns = None

    def raw(self, i: int) -> np.ndarray:
        if self._reader is None:
            self._reader = _reader(self.path)
            self._conns = [c for c in self._reader.connections if c.topic == self.topic]
        t = int(self.times[i])
        try:
            found = None
            for k, (c, _t, raw) in enumerate(self._reader.messages(connections=self._conns, start=t, stop=t + 1)):
                if k == self.rank[i]:
                    found = self._reader.deserialize(raw, c.msgtype)
                    break
        except Exception as e:
            raise InputError(self.path, f"frame {i} on {self.topic} is unreadable ({type(e).__name__}: {e})") from e
        if found is None:
            raise InputError(self.path, f"frame {i} on {self.topic} has disappeared since the bag was read")
        if self.first is not None:
            _check_like_first(found, self.first, self.path, i, self.topic)
        return _pixels(found, self.path, i, self.topic)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None


def _pixels(msg, path: Path, i: int, topic: str) -> np.ndarray:
    """(H, W) array of an Image message in its encoding's type."""
    kind, _metres = ENCODINGS[msg.encoding]
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < W * dtype.itemsize or data.size < step * H:
        raise InputError(path, f"frame {i} on {topic}: {data.size} bytes of image data for {W}x{H} "
                               f"{msg.encoding} (row step {step}): a damaged message")
    rows = data[: step * H].reshape(H, step)[:, : W * dtype.itemsize]
    return np.ascontiguousarray(rows).view(dtype).reshape(H, W).astype(dtype.newbyteorder("="))


def _check_like_first(msg, first: tuple, path: Path, k: int, topic: str) -> None:
    """Frame k's Image message has the size and encoding of the first, (height, width, encoding)."""
    if msg.encoding not in ENCODINGS:
        raise InputError(path, f"depth topic {topic} has encoding {msg.encoding!r}; expected "
                               f"16UC1 or mono16 (16-bit depth units) or 32FC1 (metres)")
    if (int(msg.height), int(msg.width), msg.encoding) != tuple(first):
        raise InputError(path, f"frame {k} on {topic} is {msg.width}x{msg.height} {msg.encoding}, "
                               f"the first is {first[1]}x{first[0]} {first[2]}: one size and encoding")
    itemsize = np.dtype(ENCODINGS[msg.encoding][0]).itemsize
    if int(msg.step) < int(msg.width) * itemsize or int(msg.step) * int(msg.height) > len(msg.data):
        raise InputError(path, f"frame {k} on {topic}: {len(msg.data)} bytes of image data for "
                               f"{msg.width}x{msg.height} {msg.encoding}: a damaged message")


def _stamps_from_index(reader, conns) -> tuple[list, list] | None:
    """(bag times ns, header stamps s) of the messages on `conns`, in bag-time order, from a ROS 1
    bag's index: each message's place in its chunk is in the index, and a std_msgs/Header starts
    its data (seq uint32, stamp sec uint32, nsec uint32), so 12 bytes per message are read, not
    the image. None when this does not apply (ROS 2, compressed chunks): then read every message."""
    import heapq
    import struct

    try:
        from rosbags.rosbag1.reader import Header, Reader as Reader1, RecordType, decompressors
    except ImportError:
        return None
    if getattr(reader, "is2", True) or len(reader.readers) != 1 or not isinstance(reader.readers[0], Reader1):
        return None
    bag = reader.readers[0]
    entries = list(heapq.merge(*(bag.indexes[c.id] for c in conns)))
    if any(bag.chunks[e.chunk_pos].decompressor is not decompressors["none"] for e in entries):
        return None
    times, stamps = [], []
    for e in entries:
        bag.bio.seek(bag.chunks[e.chunk_pos].datapos + e.offset)
        while True:                                          # connection records may come first
            header = Header.read(bag.bio)
            size = struct.unpack("<I", bag.bio.read(4))[0]
            if header.get_uint8("op") != RecordType.CONNECTION:
                break
            bag.bio.seek(size, 1)
        if header.get_uint8("op") != RecordType.MSGDATA or size < 12:
            raise ValueError(f"no message data at the place the index gives for bag time {e.time}")
        _seq, sec, nsec = struct.unpack("<III", bag.bio.read(12))
        times.append(int(e.time))
        stamps.append(sec + nsec * 1e-9)
    return times, stamps


def _stamps_from_sqlite(reader, conns) -> tuple[list, list] | None:
    """(bag times ns, header stamps s) of the messages on `conns` of a ROS 2 bag stored in SQLite
    (rosbag2's default) without per-message compression, in the order rosbags reads them (file by
    file, by time). A ROS 2 message is CDR: a 4-byte encapsulation header (its second byte 1 for
    little-endian), then the std_msgs/Header's stamp (sec int32, nanosec uint32), so 12 bytes of
    each message's data are read through SQLite's incremental blob I/O, not the image. None when
    this does not apply (ROS 1, MCAP storage, per-message compression, no sqlite3 module)."""
    import struct

    try:
        import sqlite3

        from rosbags.rosbag2.reader import DirectoryReader
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
    except ImportError:
        return None
    if not getattr(reader, "is2", False) or len(reader.readers) != 1:
        return None
    storage = getattr(reader.readers[0], "storage", None)
    if not isinstance(storage, DirectoryReader) or storage.metadata.compression_mode == "message" \
            or not hasattr(sqlite3.Connection, "blobopen") \
            or not all(isinstance(s, Sqlite3Reader) for s in storage.storages):
        return None
    wanted = {(c.topic, c.msgtype) for c in conns}
    times, stamps = [], []
    for part in storage.storages:
        ids = [x.id for x in part.connections if (x.topic, x.msgtype) in wanted]
        if not ids:
            continue
        db = sqlite3.connect(f"file:{Path(part.path).resolve().as_posix()}?mode=ro", uri=True)
        try:
            rows = db.execute(f"SELECT id, timestamp FROM messages WHERE topic_id IN ({','.join('?' * len(ids))}) "
                              f"ORDER BY timestamp", ids).fetchall()
            for rowid, t in rows:
                with db.blobopen("messages", "data", rowid, readonly=True) as blob:
                    head = blob.read(12)
                if len(head) < 12:
                    raise ValueError(f"the message at bag time {t} has {len(head)} bytes: no header")
                sec, nsec = struct.unpack("<iI" if head[1] == 1 else ">iI", head[4:12])
                times.append(int(t))
                stamps.append(sec + nsec * 1e-9)
        finally:
            db.close()
    return times, stamps


def read_bag(path: Path, camera: Camera | None = None) -> Recording:
    """Index the depth frames of a RealSense .bag, a ROS 1 .bag or a ROS 2 bag folder (see the
    module docstring). `camera` replaces the recorded intrinsics (the depth units stay the bag's).
    Problems (not a bag, no depth topic, another encoding, no frames, cut short) are InputErrors
    naming the file."""
    path = Path(path)
    if path.is_file():
        with open(path, "rb") as f:
            if not f.read(13).startswith(b"#ROSBAG V2.0"):
                from .files import file_kind

                raise InputError(path, f"not a ROS bag (it is {file_kind(path)}); a RealSense .bag starts "
                                       f"with '#ROSBAG V2.0'")
        index = _ros1_index_pos(path)
        size = path.stat().st_size
        if index == 0:
            raise InputError(path, "the bag was never closed (no index: the recording was cut off); "
                                   "'rosbag reindex' repairs it")
        if index is not None and index >= size:
            raise InputError(path, f"truncated bag: its index starts at byte {index} but the file has {size} "
                                   f"bytes (cut short while copying?)")
    reader = _reader(path)
    notes: list[str] = []
    try:
        images = sorted({c.topic for c in reader.connections if c.msgtype == IMAGE})
        candidates = [t for t in images if REALSENSE_DEPTH.search(t)] or \
                     [t for t in images if "depth" in t.lower() and "compressed" not in t.lower()]
        if not candidates:
            others = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise InputError(path, "no depth image topic: expected a RealSense .../Depth_0/image/data or a "
                                   "sensor_msgs/Image topic with 'depth' in its name (topics: " +
                                   (", ".join(others[:8]) + (", ..." if len(others) > 8 else "") if others
                                    else "none") + ")")
        topic = candidates[0]
        if len(candidates) > 1:
            notes.append(f"depth topic {topic} used (also: {', '.join(candidates[1:])})")
        conns = [c for c in reader.connections if c.topic == topic]

        times, stamps, rank, shape, encoding = [], [], [], None, None
        first = None
        try:
            indexed = _stamps_from_index(reader, conns) if not reader.is2 else _stamps_from_sqlite(reader, conns)
        except InputError:
            raise
        except Exception as e:
            raise InputError(path, f"the depth messages on {topic} are unreadable ({type(e).__name__}: {e}): "
                                   f"a truncated or damaged bag") from e
        if indexed is not None and indexed[0]:
            times, stamps = indexed
            msg = _message(reader, conns[0], path, "first depth image")
            shape, encoding = (int(msg.height), int(msg.width)), msg.encoding
            first = (shape[0], shape[1], encoding)
            _check_like_first(msg, first, path, 0, topic)
            for k, t in enumerate(times):                        # which of the messages sharing a bag time
                rank.append(rank[-1] + 1 if k and times[k - 1] == t else 0)
        try:
            for k, (c, t, raw) in enumerate(reader.messages(connections=conns) if indexed is None else ()):
                msg = reader.deserialize(raw, c.msgtype)
                if shape is None and msg.encoding in ENCODINGS:
                    shape, encoding = (int(msg.height), int(msg.width)), msg.encoding
                _check_like_first(msg, (*(shape or (None, None)), encoding), path, k, topic)
                rank.append(0 if not times or times[-1] != t else rank[-1] + 1)   # equal bag times
                times.append(t)
                st = _field(msg.header, "stamp")
                stamps.append(int(_field(st, "sec", "secs")) + int(_field(st, "nanosec", "nsecs")) * 1e-9)
        except InputError:
            raise
        except Exception as e:
            raise InputError(path, f"the depth messages on {topic} are unreadable ({type(e).__name__}: {e}): "
                                   f"a truncated or damaged bag") from e
        if not times:
            raise InputError(path, f"no depth frames: the topic {topic} has no messages")

        metres = ENCODINGS[encoding][1]
        scale = 0.001
        units = [c for c in reader.connections if REALSENSE_UNITS.search(c.topic)]
        if units and not metres:
            msg = _message(reader, units[0], path, "depth units")
            if msg is not None:
                # a float32: its shortest decimal (0.001, not 0.0010000000474974513) is the unit meant
                scale = float(str(np.float32(msg.data)))
        elif not metres:
            notes.append(f"{encoding} depth read as millimetres (the bag does not state its depth units)")

        if camera is not None:
            notes.append("the recorded intrinsics ignored: the given camera is used")
        else:
            base = topic[: -len("/image/data")] + "/info/camera_info" if REALSENSE_DEPTH.search(topic) \
                else topic.rsplit("/", 1)[0] + "/camera_info"
            info = [c for c in reader.connections if c.topic == base and c.msgtype == CAMERA_INFO]
            msg = _message(reader, info[0], path, "camera info") if info else None
            if msg is None:
                raise InputError(path, f"no intrinsics: no sensor_msgs/CameraInfo on {base} for the depth topic "
                                       f"{topic}; pass an intrinsics file (--intrinsics)")
            K = np.asarray(_field(msg, "K", "k"), dtype=np.float64)
            distortion, coeffs = lens_model(str(getattr(msg, "distortion_model", "") or ""),
                                            np.asarray(_field(msg, "D", "d"), dtype=np.float64), notes)
            try:
                camera = Camera(int(msg.width), int(msg.height), float(K[0]), float(K[4]), float(K[2]), float(K[5]),
                                0.001, distortion, coeffs)
            except (ValueError, IndexError) as e:
                raise InputError(path, f"unusable intrinsics on {base}: {e}") from e
        try:
            camera = replace(camera, depth_scale=scale)
        except ValueError as e:
            raise InputError(path, f"depth units {scale} m are not plausible: {e}") from e
        if (camera.width, camera.height) != (shape[1], shape[0]):
            raise InputError(path, f"frames are {shape[1]}x{shape[0]} but the intrinsics are "
                                   f"{camera.width}x{camera.height} (width x height)")
    finally:
        reader.close()

    t_bag = np.array(times, dtype=np.int64)
    stamp = np.array(stamps)
    if len(stamp) > 1 and np.all(np.diff(stamp) > 0):
        seconds = stamp
    elif len(stamp) == 1 and stamp[0] > 0:
        seconds = stamp
    else:
        seconds = t_bag * 1e-9
        notes.append("image header stamps are not increasing: the bag's message times are used")
    return Recording(camera=camera, timestamps=seconds.astype(np.float64), notes=notes,
                     reader=BagFrames(path, topic, t_bag, np.array(rank, dtype=np.int64), first))
