"""Fuzz every file reader with mutated valid files, for minutes, outside CI.

    .venv/bin/python bench/fuzz_readers.py --minutes 5 [--targets png,bvh,...] [--seed N]

Each target is a reader and a small valid file (or folder) it accepts. Hypothesis draws a list
of mutations of that file: byte flips, truncation, inserted garbage, deleted runs, changed
header numbers (PLY/PCD/BVH/OBJ/npy headers are text), PNG IHDR fields with a valid CRC,
changed JSON values, and changed arrays of .npz files (dtype, shape, values, missing keys).
The reader must then either accept the file or raise `core.errors.ScanToRigError` (the user's
one-line `error: FILE: problem`) with the file named; any other exception is a finding. The
same targets and strategies run, bounded, in tests/test_fuzz_readers.py.

A finding is printed once per (target, exception type, place in the code) with the mutation
recipe that caused it, and its file is kept under --keep (default out/fuzz_readers/) for
reproduction. The process runs under an address-space limit (--mem-gb,
default 3) so that a header claiming billions of points shows up as a MemoryError finding
instead of exhausting the machine.
"""
from __future__ import annotations

import argparse
import io
import json
import re
import shutil
import struct
import sys
import tempfile
import time
import traceback
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hypothesis import strategies as st  # noqa: E402

# --- mutations -------------------------------------------------------------------------------

# replacement values for numbers found in text headers and JSON values
WEIRD_NUMBERS = ("0", "-1", "1", "2", "3", "-3", "7", "65536", "4294967297", "99999999999", "1e308",
                 "-1e308", "nan", "inf", "-0", "0.5", "x", "", "1 2", "\x00", "-2147483649")
WEIRD_JSON = (None, 0, -1, 1, 0.5, 1e308, -1e308, 1e-320, True, "", "x", [], [1, 2], [[1], [2, 3]], {},
              {"a": 1}, 10**30, "nan")

POSITION = st.one_of(st.floats(0.0, 0.02), st.floats(0.0, 1.0))   # fraction of the file; headers often
_OP = st.one_of(
    st.tuples(st.just("flip"), POSITION, st.integers(1, 255)),
    st.tuples(st.just("set"), POSITION, st.integers(0, 255)),
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("insert"), POSITION, st.binary(min_size=1, max_size=48)),
    st.tuples(st.just("delete"), POSITION, st.integers(1, 64)),
    st.tuples(st.just("duplicate"), POSITION, st.integers(1, 200)),
    st.tuples(st.just("number"), st.integers(0, 400), st.sampled_from(WEIRD_NUMBERS)),
)


def mutate_bytes(data: bytes, ops) -> bytes:
    """Apply byte-level mutation ops (see _OP) in turn; positions are fractions of the length."""
    b = bytearray(data)
    for op in ops:
        kind = op[0]
        at = min(int(op[1] * len(b)), max(len(b) - 1, 0)) if kind != "number" else 0
        if kind == "flip" and b:
            b[at] ^= op[2]
        elif kind == "set" and b:
            b[at] = op[2]
        elif kind == "truncate":
            del b[int(op[1] * len(b)):]
        elif kind == "insert":
            b[at:at] = op[2]
        elif kind == "delete":
            del b[at:at + op[2]]
        elif kind == "duplicate":
            b[at:at] = b[at:at + op[2]]
        elif kind == "number":
            b = bytearray(_replace_number(bytes(b), op[1], op[2]))
    return bytes(b)


_NUMBER = re.compile(rb"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def _replace_number(data: bytes, k: int, value: str) -> bytes:
    """Replace the k-th number (mod the count) among the first 64 kB of a file by `value`."""
    head = data[:65536]
    found = list(_NUMBER.finditer(head))
    if not found:
        return data
    m = found[k % len(found)]
    return data[:m.start()] + value.encode("latin-1") + data[m.end():]


def _png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


_IHDR = st.tuples(st.sampled_from(["width", "height", "bits", "colour", "interlace"]),
                  st.sampled_from([0, 1, 2, 3, 4, 6, 8, 16, 17, 255, 65535, 2**31 - 1, 2**32 - 1]))


def mutate_png_ihdr(data: bytes, field_value) -> bytes:
    """Change one IHDR field of a PNG and fix its CRC, so the change reaches the decoder."""
    name, value = field_value
    if len(data) < 33 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return data
    w, h, bits, colour, comp, filt, inter = struct.unpack(">IIBBBBB", data[16:29])
    vals = dict(width=w, height=h, bits=bits, colour=colour, interlace=inter)
    limit = 2**32 - 1 if name in ("width", "height") else 255
    vals[name] = min(value, limit)
    payload = struct.pack(">IIBBBBB", vals["width"], vals["height"], vals["bits"], vals["colour"], comp,
                          filt, vals["interlace"])
    return data[:8] + _png_chunk(b"IHDR", payload) + data[33:]


def _json_paths(doc, prefix=()):
    """Every (path, value) in a JSON document, depth first."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _json_paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:8]):
            yield from _json_paths(v, prefix + (i,))


def mutate_json(data: bytes, edits) -> bytes:
    """Replace values (or delete keys) at document paths chosen by index: edits [(k, value|DELETE)]."""
    doc = json.loads(data)
    for k, value in edits:
        paths = [p for p, _ in _json_paths(doc)]
        path = paths[k % len(paths)]
        if not path:
            doc = value if value != "DELETE" else {}
            continue
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if value == "DELETE":
            del parent[path[-1]]
        else:
            parent[path[-1]] = value
    return json.dumps(doc).encode()


_JSON_EDITS = st.lists(st.tuples(st.integers(0, 10**6), st.sampled_from(WEIRD_JSON + ("DELETE",))),
                       min_size=1, max_size=3)

_ARRAY_OP = st.tuples(st.integers(0, 10**6),
                      st.sampled_from(["drop", "dtype_str", "dtype_obj", "scalar", "empty", "transpose",
                                       "half", "nan", "negative", "huge", "int8", "bool", "flatten",
                                       "add_axis", "garbage_key"]))


def mutate_npz(data: bytes, edits, compressed: bool) -> bytes:
    """Change arrays of an .npz (by index): drop one, change its dtype or shape, poison values."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, op in edits:
        names = sorted(arrays)
        if not names:
            break
        name = names[k % len(names)]
        a = arrays[name]
        if op == "drop":
            del arrays[name]
        elif op == "dtype_str":
            arrays[name] = np.array(a.astype(str) if a.size < 100000 else "x")
        elif op == "dtype_obj":
            arrays[name] = np.array([None, 1], dtype=object)
        elif op == "scalar":
            arrays[name] = np.array(a.ravel()[0] if a.size else 0)
        elif op == "empty":
            arrays[name] = a[:0] if a.ndim else np.zeros(0)
        elif op == "transpose":
            arrays[name] = a.T.copy()
        elif op == "half":
            arrays[name] = a[: len(a) // 2] if a.ndim else a
        elif op in ("nan", "negative", "huge") and a.dtype.kind in "fiu" and a.size:
            b = a.astype(np.float64) if op == "nan" else a.copy()
            if op == "nan":
                value = np.nan
            elif op == "negative":
                value = 0 if b.dtype.kind == "u" else -1
            else:                # the largest value of the array's own type (numpy 2 refuses overflow)
                value = np.iinfo(b.dtype).max if b.dtype.kind in "iu" else 1e300
            b.reshape(-1)[k % b.size] = value
            arrays[name] = b
        elif op == "int8":
            arrays[name] = np.zeros(a.shape, np.int8)
        elif op == "bool":
            arrays[name] = np.ones(a.shape, bool)
        elif op == "flatten":
            arrays[name] = a.reshape(-1)
        elif op == "add_axis":
            arrays[name] = a[None]
        elif op == "garbage_key":
            arrays["zz_" + name] = a
    buf = io.BytesIO()
    if any(a.dtype == object for a in arrays.values()):
        np.savez(buf, **arrays)          # object arrays need pickling to save: what we test refusing
    else:
        (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


# --- targets ---------------------------------------------------------------------------------

@dataclass
class Target:
    """A reader and a valid seed. make(dir) writes the seed and returns its path; read(path)
    calls the reader (and a cheap use of the result). structural: extra hypothesis mutations,
    a strategy of functions bytes -> bytes."""

    name: str
    make: Callable[[Path], Path]
    read: Callable[[Path], object]
    structural: list = field(default_factory=list)


def _depth_image(W=64, H=48) -> np.ndarray:
    """A small depth image (mm): a floor gradient and a person-sized blob."""
    v, u = np.mgrid[0:H, 0:W]
    d = np.where(v > H * 0.7, 2500 + 20 * (H - v), 0).astype(np.uint16)
    d[(abs(u - W / 2) < W / 8) & (v > H / 8) & (v < H * 0.8)] = 2300
    return d


def _camera(W=64, H=48):
    from core.io.camera import Camera

    return Camera(W, H, 58.5, 58.5, (W - 1) / 2, (H - 1) / 2, 0.001)


def _make_png(d: Path) -> Path:
    from core.io.depth import write_depth_png

    return write_depth_png(d / "depth.png", _depth_image() / 1000.0)


def _read_png(p: Path):
    from core.io.depth import read_depth

    read_depth(p)
    return read_depth(p, _camera())


def _make_npy(d: Path) -> Path:
    np.save(d / "depth.npy", _depth_image().astype(np.float32) / 1000)
    return d / "depth.npy"


def _make_npz(d: Path) -> Path:
    np.savez(d / "depth.npz", depth=_depth_image())
    return d / "depth.npz"


def _read_depth_array(p: Path):
    from core.io.depth import read_depth

    return read_depth(p, _camera())


def _cloud_points() -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.round(rng.uniform(-0.5, 1.5, (40, 3)), 2)


def _make_pcd(data: str):
    def make(d: Path) -> Path:
        pts = _cloud_points().astype(np.float32)
        path = d / f"cloud_{data}.pcd"
        if data == "binary_compressed":
            from pypcd4 import Encoding, PointCloud

            pc = PointCloud.from_points(pts, ("x", "y", "z"), [np.float32] * 3)
            pc.metadata = pc.metadata.derive(width=8, height=5)
            pc.save(str(path), encoding=Encoding.BINARY_COMPRESSED)
            return path
        head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA {data}\n")
        body = ("".join(" ".join(f"{v:.3f}" for v in r) + "\n" for r in pts).encode() if data == "ascii"
                else pts.tobytes())
        path.write_bytes(head.encode() + body)
        return path
    return make


def _read_cloud(p: Path):
    from core.io.depth import read_point_cloud

    c = read_point_cloud(p)
    if c.grid is not None:
        c.as_grid()
    return c


def _read_scan(p: Path):
    from core.io.depth import read_scan

    return read_scan(p)


def _mesh():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=1, radius=0.9)
    return m


def _make_ply(encoding: str, faces: bool):
    def make(d: Path) -> Path:
        import trimesh

        m = _mesh()
        path = d / f"scan_{encoding}_{'mesh' if faces else 'cloud'}.ply"
        obj = m if faces else trimesh.PointCloud(m.vertices)
        path.write_bytes(obj.export(file_type="ply", encoding=encoding))
        return path
    return make


def _make_obj(faces: bool):
    def make(d: Path) -> Path:
        m = _mesh()
        lines = [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in m.vertices]
        if faces:
            lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in m.faces]
        path = d / f"scan_{'mesh' if faces else 'points'}.obj"
        path.write_text("\n".join(lines) + "\n")
        return path
    return make


def _make_gltf(kind: str):
    def make(d: Path) -> Path:
        from trimesh.exchange.gltf import export_glb, export_gltf

        m = _mesh()
        path = d / f"scan.{kind}"
        if kind == "glb":
            path.write_bytes(export_glb(m))
        else:                                  # one JSON file with its buffer embedded (data: URI)
            files = export_gltf(m, embed_buffers=True)
            path.write_bytes(files["model.gltf"])
        return path
    return make


def _make_xyz(d: Path) -> Path:
    np.savetxt(d / "cloud.xyz", _cloud_points(), fmt="%.3f")
    return d / "cloud.xyz"


BVH_SEED = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Knee
\t{
\t\tOFFSET 0 -2 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Ankle
\t\t{
\t\t\tOFFSET 0 -3 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 0 1
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.04
1 2 3 90 0 0 0 0 0 0 0 0
0 0 0 0 0 0 90 90 0 10 0 0
0 0 1 0 0 0 45 0 0 0 0 5
"""


def _make_bvh(d: Path) -> Path:
    (d / "clip.bvh").write_text(BVH_SEED)
    return d / "clip.bvh"


def _read_bvh(p: Path):
    from core.io.bvh import read_bvh

    m = read_bvh(p)
    _, P = m.world()
    if not (np.all(np.isfinite(P)) and m.n_frames > 0 and np.isfinite(m.fps)):
        raise AssertionError("accepted a BVH file whose joint positions are not finite, or without frames")
    return m.fps


def _make_intrinsics(d: Path) -> Path:
    (d / "intrinsics.json").write_text(json.dumps(dict(width=64, height=48, fx=58.5, fy=58.5, cx=31.5,
                                                       cy=23.5, depth_scale=0.001)))
    return d / "intrinsics.json"


def _read_intrinsics(p: Path):
    from core.io.camera import load_intrinsics

    return load_intrinsics(p)


_MODEL_CACHE: dict = {}


def shipped_model():
    """The shipped model and its path (loaded once)."""
    from core.body.model import DEFAULT_MODEL, load_model

    if "model" not in _MODEL_CACHE:
        _MODEL_CACHE["model"] = load_model(DEFAULT_MODEL)
    return _MODEL_CACHE["model"], DEFAULT_MODEL


def _make_person(d: Path) -> Path:
    from core.body.person import write_person

    model, path = shipped_model()
    pose = np.zeros(3 + model.dofs.size)
    views = {"front": {"pose": pose, "camera_from_model": np.eye(4), "points": 100}}
    js, _ = write_person(d, model, path, np.zeros(model.n_components), views,
                         {"iterations": 1, "seconds": 0.1, "residual_mean_mm": 1.0,
                          "residual_median_mm": 1.0}, {"front": "front.png"})
    return js


def _read_person(p: Path):
    from core.body.person import load_person

    model, path = shipped_model()
    return load_person(p, model, path)


def _make_model(d: Path) -> Path:
    """A valid model file of the shipped model cut to 2 shape components (small and quick)."""
    from dataclasses import replace

    from core.body.model import save_model

    model, _ = shipped_model()
    small = replace(model, basis=model.basis[:2], variances=model.variances[:2])
    return save_model(small, d / "model.npz")


def _read_model(p: Path):
    from core.body.model import load_model

    m = load_model(p)
    m.summary()
    return m


def _make_posedb(d: Path) -> Path:
    from core.track.posedb import build_posedb, default_poses, save_posedb

    model, _ = shipped_model()
    db = build_posedb(model, default_poses(model, 20, 0), {"source": "fuzz seed"})
    save_posedb(db, model, d / "posedb.npz")
    return d / "posedb.npz"


def _read_posedb(p: Path):
    from core.track.posedb import load_posedb

    model, _ = shipped_model()
    return load_posedb(p, model)


def _make_sequence_folder(d: Path) -> Path:
    from core.io.depth import write_depth_png

    seq = d / "sequence"
    seq.mkdir()
    for i in range(4):
        write_depth_png(seq / f"frame_{i:05d}.png", np.roll(_depth_image(), i, axis=1) / 1000.0)
    _make_intrinsics(seq)
    (seq / "timestamps.txt").write_text("".join(f"{i / 30:.6f}\n" for i in range(4)))
    return seq


def _read_sequence(p: Path):
    from core.io.sequence import read_sequence

    s = read_sequence(p)
    for _ in s.iter_frames():
        pass
    return s


def _make_sequence_npz(d: Path) -> Path:
    stack = np.stack([np.roll(_depth_image(), i, axis=1) for i in range(4)])
    cam = _camera()
    np.savez(d / "stack.npz", depth=stack, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
             depth_scale=cam.depth_scale, timestamps=np.arange(4) / 30.0)
    return d / "stack.npz"


def _png_ihdr():
    return st.tuples(st.just("png_ihdr"), _IHDR)


def _json_edit():
    return st.tuples(st.just("json"), _JSON_EDITS)


def _npz_edit(compressed: bool):
    return st.tuples(st.just("npz_compressed" if compressed else "npz"), st.lists(_ARRAY_OP, min_size=1, max_size=3))


def _structural(data: bytes, kind: str, arg) -> bytes:
    """Apply one structural edit (see the strategies above) to a file's bytes."""
    if kind == "png_ihdr":
        return mutate_png_ihdr(data, arg)
    if kind == "json":
        return mutate_json(data, arg)
    return mutate_npz(data, arg, kind == "npz_compressed")


def targets() -> dict[str, Target]:
    """Every reader under fuzz, by name."""
    t = [
        Target("png", _make_png, _read_png, [_png_ihdr()]),
        Target("npy", _make_npy, _read_depth_array),
        Target("npz", _make_npz, _read_depth_array, [_npz_edit(False)]),
        Target("pcd_ascii", _make_pcd("ascii"), _read_cloud),
        Target("pcd_binary", _make_pcd("binary"), _read_cloud),
        Target("pcd_binary_compressed", _make_pcd("binary_compressed"), _read_cloud),
        Target("ply_ascii_mesh", _make_ply("ascii", True), _read_scan),
        Target("ply_binary_mesh", _make_ply("binary", True), _read_scan),
        Target("ply_binary_cloud", _make_ply("binary", False), _read_cloud),
        Target("obj_mesh", _make_obj(True), _read_scan),
        Target("obj_points", _make_obj(False), _read_cloud),
        Target("xyz", _make_xyz, _read_cloud),
        Target("gltf", _make_gltf("gltf"), _read_scan, [_json_edit()]),
        Target("glb", _make_gltf("glb"), _read_scan),
        Target("bvh", _make_bvh, _read_bvh),
        Target("intrinsics", _make_intrinsics, _read_intrinsics, [_json_edit()]),
        Target("person", _make_person, _read_person, [_json_edit()]),
        Target("model", _make_model, _read_model, [_npz_edit(True)]),
        Target("posedb", _make_posedb, _read_posedb, [_npz_edit(True)]),
        Target("sequence_npz", _make_sequence_npz, _read_sequence, [_npz_edit(False)]),
        Target("sequence_folder", _make_sequence_folder, _read_sequence),
    ]
    return {x.name: x for x in t}


# the sequence folder is mutated file by file: which member, and how
_FOLDER_MEMBERS = ("frame_00001.png", "frame_00003.png", "intrinsics.json", "timestamps.txt")
_FOLDER_OPS = st.one_of(
    st.tuples(st.just("mutate"), st.sampled_from(_FOLDER_MEMBERS), st.lists(_OP, min_size=1, max_size=3)),
    st.tuples(st.just("remove"), st.sampled_from(_FOLDER_MEMBERS)),
    st.tuples(st.just("copy"), st.sampled_from(_FOLDER_MEMBERS),
              st.sampled_from(["frame_2.png", "frame_00007.png", "frame_x.png", "img_00001.png",
                               "frame_00001.PNG", "frame_-1.png"])),
    st.tuples(st.just("png_ihdr"), st.sampled_from(_FOLDER_MEMBERS[:2]), _IHDR),
)


def mutation_strategy(target: Target):
    """Hypothesis strategy of one mutation recipe for `target` (a list of steps)."""
    if target.name == "sequence_folder":
        return st.lists(_FOLDER_OPS, min_size=1, max_size=3)
    steps = [st.tuples(st.just("bytes"), st.lists(_OP, min_size=1, max_size=4))]
    steps += target.structural
    return st.lists(st.one_of(*steps), min_size=1, max_size=2)


def apply(target: Target, seed: Path, recipe, workdir: Path) -> Path:
    """Write the mutated copy of `seed` under `workdir` and return its path."""
    if workdir.exists():
        shutil.rmtree(workdir)
    workdir.mkdir(parents=True)
    if seed.is_dir():
        out = workdir / seed.name
        shutil.copytree(seed, out)
        for step in recipe:
            kind, member = step[0], out / step[1]
            if not member.exists():
                continue
            if kind == "mutate":
                member.write_bytes(mutate_bytes(member.read_bytes(), step[2]))
            elif kind == "remove":
                member.unlink()
            elif kind == "copy":
                shutil.copy(member, out / step[2])
            elif kind == "png_ihdr":
                member.write_bytes(mutate_png_ihdr(member.read_bytes(), step[2]))
        return out
    data = seed.read_bytes()
    for kind, arg in recipe:
        if kind == "bytes":
            data = mutate_bytes(data, arg)
        else:
            try:
                data = _structural(data, kind, arg)
            except Exception:      # a structural edit of an already broken file: keep the bytes
                pass
    out = workdir / seed.name
    out.write_bytes(data)
    return out


def check(target: Target, path: Path) -> str | None:
    """Run the reader; None if it accepted the file or refused it properly, else the finding."""
    from core.errors import InputError, ScanToRigError

    try:
        target.read(path)
    except ScanToRigError as e:
        if isinstance(e, InputError) and e.path is None:
            return f"InputError without a file: {e}"
        return None
    except Exception as e:  # noqa: BLE001 - anything else is what we are looking for
        tb = traceback.extract_tb(e.__traceback__)
        where = next((f"{Path(f.filename).name}:{f.lineno}" for f in reversed(tb)
                      if "/core/" in f.filename), f"{Path(tb[-1].filename).name}:{tb[-1].lineno}")
        return f"{type(e).__name__} at {where}: {str(e)[:200]}"
    return None


def limit_memory(gb: float) -> None:
    """Cap the address space, so a huge allocation raises MemoryError (Linux)."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        want = int(gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (want if hard == resource.RLIM_INFINITY else min(want, hard), hard))
    except (ImportError, ValueError, OSError):
        pass


# --- the long run ----------------------------------------------------------------------------

def main(argv=None) -> int:
    import warnings

    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hseed

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0, help="total run time (default 5)")
    ap.add_argument("--targets", help="comma-separated target names (default: all)")
    ap.add_argument("--seed", type=int, default=0, help="first hypothesis seed (rounds use seed, seed+1, ...)")
    ap.add_argument("--round-examples", type=int, default=200, help="examples per target per round")
    ap.add_argument("--mem-gb", type=float, default=3.0, help="address-space limit (default 3 GB)")
    ap.add_argument("--keep", default=str(REPO / "out" / "fuzz_readers"), help="folder for reproducing files")
    args = ap.parse_args(argv)
    limit_memory(args.mem_gb)
    warnings.simplefilter("ignore")
    all_targets = targets()
    names = args.targets.split(",") if args.targets else list(all_targets)
    keep = Path(args.keep)
    findings: dict[tuple[str, str], tuple[str, object]] = {}
    counts = {n: 0 for n in names}
    end = time.monotonic() + 60 * args.minutes
    with tempfile.TemporaryDirectory(prefix="fuzz_readers_") as tmp:
        tmp = Path(tmp)
        seeds = {}
        for n in names:
            (tmp / "seed" / n).mkdir(parents=True)
            seeds[n] = all_targets[n].make(tmp / "seed" / n)
            all_targets[n].read(seeds[n])          # the seed must be accepted, not merely refused well
        rnd = args.seed
        while time.monotonic() < end:
            for n in names:
                if time.monotonic() >= end:
                    break
                target = all_targets[n]

                @settings(max_examples=args.round_examples, deadline=None, database=None,
                          suppress_health_check=list(HealthCheck), derandomize=False)
                @given(recipe=mutation_strategy(target))
                def run(recipe):
                    if time.monotonic() >= end:
                        return
                    counts[n] += 1
                    path = apply(target, seeds[n], recipe, tmp / "work" / n)
                    finding = check(target, path)
                    if finding is not None:
                        key = (n, finding.split(": ")[0])
                        if key not in findings:
                            dest = keep / n / f"finding_{len(findings):03d}"
                            if dest.exists():
                                shutil.rmtree(dest)
                            shutil.copytree(path.parent, dest)
                            findings[key] = (finding, recipe)
                            print(f"[{n}] {finding}\n    recipe {recipe!r}\n    file kept in {dest}", flush=True)

                hseed(rnd)(run)()
            rnd += 1
    print(f"\n{sum(counts.values())} files tried in {args.minutes:g} min: "
          + ", ".join(f"{n} {c}" for n, c in counts.items()))
    print(f"{len(findings)} distinct findings" + (":" if findings else " (every reader accepted the file "
                                                                       "or refused it with a clear error)"))
    for (n, _), (finding, _) in sorted(findings.items()):
        print(f"  [{n}] {finding}")
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
