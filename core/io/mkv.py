"""Azure Kinect / Orbbec Femto recordings (.mkv, Matroska): the depth track and the calibration.

The Azure Kinect recorder (k4arecorder, and Orbbec's Femto SDK through its Azure Kinect wrapper)
writes a Matroska file with a video track named "DEPTH": codec V_MS/VFW/FOURCC, fourcc "b16g",
16-bit big-endian millimetres (0 = no reading), one block per frame, in clusters; and an attached
file "calibration.json" with each camera's factory intrinsics for its 1024 x 1024 raw sensor
(normalised cx, cy, fx, fy). The depth intrinsics of the recorded mode follow the SDK's mode
table: scaled to the mode's binned resolution (1024 or 512), shifted by its crop offset and by
-0.5 px (pixel centres at integers). The lens distortion (Brown-Conrady k1..k6, p1, p2, valid
within the calibration's MetricRadius) goes into the camera; `read_sequence` then resamples each
frame into the ideal pinhole image.

Timestamps are the blocks' times: (cluster timecode + block timecode) x TimecodeScale, in
seconds from the start of the recording. Parsing uses ebmlite (EBML elements, the Matroska
schema it ships); the block header (track number, relative time, flags) and the raw frame are
read here. Reading builds an index of where each depth frame is (offset, size, time): no frame
is decoded until `frame(i)` asks for it.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from .camera import Camera
from .frames import Recording

EBML_MAGIC = b"\x1a\x45\xdf\xa3"
DEPTH_TRACK = "DEPTH"
DEPTH_FOURCC = b"b16g"
# depth modes by output size: (name, binned calibration resolution, crop offset (x, y)), as the
# Azure Kinect SDK's transformation_get_mode_specific_depth_camera_calibration
DEPTH_MODES = {
    (640, 576): ("NFOV_UNBINNED", 1024, (192, 180)),
    (320, 288): ("NFOV_2X2BINNED", 512, (96, 90)),
    (1024, 1024): ("WFOV_UNBINNED", 1024, (0, 0)),
    (512, 512): ("WFOV_2X2BINNED", 512, (0, 0)),
}
_INSTALL = "reading .mkv recordings needs ebmlite (the 'recordings' extra: pip install ebmlite==3.4.1)"


def depth_intrinsics(calibration: dict, width: int, height: int, where, notes: list | None = None) -> Camera:
    """The depth camera of an Azure Kinect calibration.json (a dict) for the recorded width x
    height mode, with its lens distortion ("brown-conrady", see core.io.camera) and the metric
    radius that bounds it; InputError (naming `where`) when the file lacks the depth camera.
    A lens model other than Brown-Conrady, or a centre of distortion off the principal point, is
    not applied (the camera is then pinhole) and a line is added to `notes`."""
    notes = notes if notes is not None else []
    try:
        cams = calibration["CalibrationInformation"]["Cameras"]
        depth = [c for c in cams if c.get("Purpose") == "CALIBRATION_CameraPurposeDepth"
                 or c.get("Location") == "CALIBRATION_CameraLocationD0"]
        if not depth:
            raise InputError(where, "calibration.json has no depth camera (Purpose "
                                    "CALIBRATION_CameraPurposeDepth)")
        cam = depth[0]
        params = [float(v) for v in cam["Intrinsics"]["ModelParameters"]]
        cx, cy, fx, fy = params[:4]
        sensor = (int(cam["SensorWidth"]), int(cam["SensorHeight"]))
        model = str(cam["Intrinsics"].get("ModelType", ""))
        radius = float(cam.get("MetricRadius", 0.0) or 0.0)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise InputError(where, f"calibration.json is not an Azure Kinect calibration ({type(e).__name__}: {e})") from e
    if sensor != (1024, 1024):
        raise InputError(where, f"calibration.json: the depth sensor is {sensor[0]}x{sensor[1]}, expected 1024x1024")
    if (width, height) not in DEPTH_MODES:
        raise InputError(where, f"the depth track is {width}x{height}, not an Azure Kinect depth mode "
                                f"({', '.join(f'{w}x{h} {m[0]}' for (w, h), m in DEPTH_MODES.items())})")
    _mode, res, (ox, oy) = DEPTH_MODES[(width, height)]
    # ModelParameters: cx, cy, fx, fy, k1..k6, codx, cody, p2, p1 (the SDK's parameter order)
    distortion, coeffs = "none", ()
    if len(params) >= 14 and any(params[4:14]):
        k, (codx, cody, p2, p1) = params[4:10], params[10:14]
        if model.endswith("BrownConrady") and codx == 0 and cody == 0:
            distortion, coeffs = "brown-conrady", (k[0], k[1], p1, p2, k[2], k[3], k[4], k[5])
        else:
            notes.append(f"lens distortion not applied: calibration.json's model {model or '?'}"
                         + (f" with its centre of distortion at ({codx}, {cody})" if codx or cody else "")
                         + " is not Brown-Conrady about the principal point")
    # a radius at or below 1e-4 means the factory estimate failed; the SDK then uses 1.7
    radius = (radius if radius > 1e-4 else 1.7) if distortion != "none" else 0.0
    try:
        return Camera(width, height, fx * res, fy * res, cx * res - ox - 0.5, cy * res - oy - 0.5, 0.001,
                      distortion, coeffs, radius)
    except ValueError as e:
        raise InputError(where, f"calibration.json gives unusable depth intrinsics: {e}") from e


def _vint(buf: bytes, pos: int) -> tuple[int, int]:
    """An EBML variable-size integer (a block's track number) at buf[pos]: (value, length)."""
    first = buf[pos]
    length = 1
    while length <= 8 and not first & (0x80 >> (length - 1)):
        length += 1
    if length > 8 or pos + length > len(buf):
        raise ValueError("bad variable-size integer")
    value = first & (0xFF >> length)
    for b in buf[pos + 1: pos + length]:
        value = (value << 8) | b
    return value, length


class MkvFrames:
    """The depth frames of one .mkv, read on demand: offsets (F,), sizes (F,) bytes."""

    def __init__(self, path: Path, offsets: np.ndarray, width: int, height: int):
        self.path, self.offsets, self.width, self.height = path, offsets, width, height
        self._file = None

    def raw(self, i: int) -> np.ndarray:
        n = self.width * self.height * 2
        try:
            if self._file is None:
                self._file = open(self.path, "rb")
            self._file.seek(int(self.offsets[i]))
            data = self._file.read(n)
        except OSError as e:
            raise InputError(self.path, f"frame {i} is unreadable ({e.strerror or e})") from e
        if len(data) != n:
            raise InputError(self.path, f"frame {i} is cut short ({len(data)} of {n} bytes): truncated recording")
        return np.frombuffer(data, dtype=">u2").reshape(self.height, self.width).astype(np.uint16)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _children(el, path: Path, what: str):
    try:
        return list(el)
    except Exception as e:          # ebmlite raises what its parsing hits (IOError, ValueError, ...)
        raise InputError(path, f"corrupt or truncated Matroska file: the {what} is unreadable "
                               f"({type(e).__name__}: {e})") from e


def _first(children, name):
    return next((c for c in children if c.name == name), None)


def read_mkv(path: Path, camera: Camera | None = None) -> Recording:
    """Index the depth frames of an Azure Kinect / Orbbec Femto .mkv (see the module docstring).
    `camera` replaces the calibration's geometry (the depth stays in millimetres). Problems (not
    Matroska, no depth track, another codec, no frames, cut short) are InputErrors naming the file."""
    from .files import file_kind

    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(4)
    if head != EBML_MAGIC:
        raise InputError(path, f"not a Matroska (.mkv) file (it is {file_kind(path)})")
    try:
        import ebmlite
    except ImportError:
        raise InputError(path, _INSTALL) from None
    size = path.stat().st_size
    notes: list[str] = []
    schema = ebmlite.loadSchema("matroska.xml")
    doc = schema.load(str(path))
    try:
        segment = _first(_children(doc, path, "file"), "Segment")
        if segment is None:
            raise InputError(path, "Matroska file without a Segment (no tracks, no frames)")
        if segment.payloadOffset + segment.size > size:
            raise InputError(path, f"truncated recording: its segment needs {segment.payloadOffset + segment.size} "
                                   f"bytes, the file has {size} (cut short while copying or recording?)")
        top = _children(segment, path, "segment")

        info = _first(top, "Info")
        scale_el = _first(_children(info, path, "Info element"), "TimecodeScale") if info is not None else None
        timecode_scale = int(scale_el.value) if scale_el is not None else 1_000_000     # ns per tick

        tracks = _first(top, "Tracks")
        entries = [] if tracks is None else [c for c in _children(tracks, path, "track list") if c.name == "TrackEntry"]
        found = [{c.name: c for c in _children(entry, path, "track entry")} for entry in entries]
        names = [(str(t["Name"].value) if "Name" in t else "?", str(t["CodecID"].value) if "CodecID" in t else "?")
                 for t in found]
        depth = [t for t in found if "Name" in t and str(t["Name"].value) == DEPTH_TRACK]
        if not depth:
            listing = ", ".join(f"{n} ({c})" for n, c in names) or "none"
            raise InputError(path, f"no depth track: an Azure Kinect recording has a video track named "
                                   f"{DEPTH_TRACK!r} (tracks: {listing}); was it recorded with depth off?")
        track = depth[0]
        codec = str(track["CodecID"].value) if "CodecID" in track else "?"
        private = bytes(track["CodecPrivate"].value) if "CodecPrivate" in track else b""
        fourcc = private[16:20] if len(private) >= 20 else b""
        if codec != "V_MS/VFW/FOURCC" or fourcc != DEPTH_FOURCC:
            raise InputError(path, f"the depth track's codec is {codec}" +
                             (f" (fourcc {fourcc.decode('latin-1')!r})" if fourcc else "") +
                             "; expected 16-bit raw depth (V_MS/VFW/FOURCC, fourcc 'b16g')")
        if "ContentEncodings" in track:
            raise InputError(path, "the depth track is compressed (ContentEncodings); expected raw b16g frames")
        video = {c.name: c for c in _children(track["Video"], path, "depth track's video settings")} \
            if "Video" in track else {}
        if "PixelWidth" not in video or "PixelHeight" not in video:
            raise InputError(path, "the depth track has no frame size (PixelWidth, PixelHeight)")
        W, H = int(video["PixelWidth"].value), int(video["PixelHeight"].value)
        number = int(track["TrackNumber"].value)

        calibration = None
        attachments = _first(top, "Attachments")
        if attachments is not None:
            for att in _children(attachments, path, "attachments"):
                fields = {c.name: c for c in _children(att, path, "attached file")}
                if "FileName" in fields and str(fields["FileName"].value) == "calibration.json" and "FileData" in fields:
                    data = fields["FileData"]
                    if data.payloadOffset + data.size > size:
                        raise InputError(path, "truncated recording: the calibration.json attachment is cut short")
                    try:
                        calibration = json.loads(bytes(data.value).decode("utf-8"))
                    except (UnicodeDecodeError, json.JSONDecodeError) as e:
                        raise InputError(path, f"the calibration.json attachment is not JSON ({e})") from e

        offsets, times = [], []
        for cluster in (el for el in top if el.name == "Cluster"):
            items = _children(cluster, path, f"cluster at byte {cluster.offset}")
            tc = _first(items, "Timecode")
            base = int(tc.value) if tc is not None else 0
            for el in items:
                block = el
                if el.name == "BlockGroup":
                    block = _first(_children(el, path, "block group"), "Block")
                    if block is None:
                        continue
                elif el.name != "SimpleBlock":
                    continue
                end = block.payloadOffset + block.size
                doc.stream.seek(block.payloadOffset)
                head = doc.stream.read(min(block.size, 12))
                try:
                    track_no, n = _vint(head, 0)
                except (ValueError, IndexError):
                    raise InputError(path, f"corrupt block at byte {block.offset}") from None
                if track_no != number:
                    continue
                if len(head) < n + 3:
                    raise InputError(path, f"truncated recording: depth frame {len(offsets)} is cut short")
                rel = int.from_bytes(head[n:n + 2], "big", signed=True)
                if head[n + 2] & 0x06:
                    raise InputError(path, "laced depth blocks (several frames per block) are not supported")
                data_offset = block.payloadOffset + n + 3
                if end > size:
                    raise InputError(path, f"truncated recording: depth frame {len(offsets)} needs bytes up to "
                                           f"{end}, the file has {size} (cut short while copying or recording?)")
                if end - data_offset != W * H * 2:
                    raise InputError(path, f"depth frame {len(offsets)} has {end - data_offset} bytes, expected "
                                           f"{W * H * 2} ({W}x{H} 16-bit)")
                offsets.append(data_offset)
                times.append((base + rel) * timecode_scale * 1e-9)
    except InputError:
        raise
    except Exception as e:          # an element value ebmlite cannot decode (bad UTF-8, a cut header)
        raise InputError(path, f"corrupt Matroska file ({type(e).__name__}: {e})") from e
    finally:
        doc.close()
    if not offsets:
        raise InputError(path, f"no depth frames: the {DEPTH_TRACK} track is empty")

    if camera is not None:
        camera = replace(camera, depth_scale=0.001)
        notes.append("the recording's calibration ignored: the given camera is used (depth in mm)")
    elif calibration is not None:
        camera = depth_intrinsics(calibration, W, H, path, notes)
    else:
        raise InputError(path, "no calibration.json attachment: the recording does not say its intrinsics; "
                               "pass an intrinsics file (--intrinsics)")
    if (camera.width, camera.height) != (W, H):
        raise InputError(path, f"frames are {W}x{H} but the given intrinsics are {camera.width}x{camera.height}")
    return Recording(camera=camera, timestamps=np.array(times, dtype=np.float64), notes=notes,
                     reader=MkvFrames(path, np.array(offsets, dtype=np.int64), W, H))
