"""Every bad input through the user-facing commands: one line `error: FILE: problem`, exit
status 2, no traceback and no output left behind. The table in docs/bad-input.md ("Bad input:
what you get") lists each case with the message the user gets and the test id here.

Cases run in-process (`core.app.cli.main(argv)` returns the exit code). Almost all of them fail
before any fitting; the few graceful results (a person cut by the image border, an empty frame
in a sequence) run one short fit or three tracked frames.

A case with `fix=` set is a known gap, run as a strict xfail naming the fix: it fails loudly
once the fix lands, so the marker is removed with it.
"""
from __future__ import annotations

import json
import re
import shutil
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from PIL import Image

from core.app.cli import main
from support import REPO

SAMPLES = REPO / "sample_scans"
PAIR = SAMPLES / "pair"
SEQUENCE = SAMPLES / "sequence"
INTR = PAIR / "intrinsics.json"

pytestmark = pytest.mark.skipif(not (PAIR / "front.png").exists() or not (SEQUENCE / "intrinsics.json").exists(),
                                reason="sample_scans/ is missing (scripts/make_sample_scans.py makes it)")


@dataclass
class Case:
    """argv(tmp) -> (argv, file the message must name, problem regex); out: the output the
    command must not leave behind (default tmp/out)."""

    build: Callable[[Path], tuple[list, Path | str, str]]
    fix: str | None = None                 # xfail reason: the fix needed in another file
    marks: list = field(default_factory=list)


def _front_depth() -> np.ndarray:
    return np.array(Image.open(PAIR / "front.png"))


def _w(path: Path, data: bytes | str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def _png(path: Path, arr: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path)
    return path


def _intr(tmp: Path, **change) -> Path:
    d = {**json.loads(INTR.read_text()), **change}
    d = {k: v for k, v in d.items() if v != "DROP"}
    return _w(tmp / "intrinsics.json", json.dumps(d))


def _depth(tmp: Path, f: Path, *extra) -> list:
    return ["personalize", "--front", f, "--intrinsics", INTR, *extra, "--out", tmp / "out"]


def _scan(tmp: Path, f: Path) -> list:
    return ["personalize", "--scan", f, "--out", tmp / "out"]


def _flip_middle(data: bytes, n: int = 64) -> bytes:
    b = bytearray(data)
    m = len(b) // 2
    b[m:m + n] = bytes(n)
    return bytes(b)


def _png_with_size(tmp: Path, width: int, height: int) -> Path:
    data = (PAIR / "front.png").read_bytes()
    w, h, rest = *struct.unpack(">II", data[16:24]), data[24:29]
    payload = struct.pack(">II", width, height) + rest
    chunk = struct.pack(">I", 13) + b"IHDR" + payload + struct.pack(">I", zlib.crc32(b"IHDR" + payload))
    return _w(tmp / "huge.png", data[:8] + chunk + data[33:])


def _two_people(tmp: Path) -> Path:
    """The sample front view with its person moved 170 px left and another copy 170 px right."""
    d = _front_depth()
    person = (d > 0) & (d < 3200)
    two = d.copy()
    two[person] = 0
    for dx in (-170, 170):
        moved = np.roll(person, dx, axis=1)
        two[moved] = np.roll(d, dx, axis=1)[moved]
    return _png(tmp / "two.png", two)


def _person(tmp: Path, change: Callable[[dict], dict] | None = None, name: str = "person.json") -> Path:
    """A valid person.json of the shipped model (zero shape, no fit needed), optionally changed."""
    from core.body.model import DEFAULT_MODEL, load_model
    from core.body.person import person_document

    model = load_model(DEFAULT_MODEL)
    doc = person_document(model, DEFAULT_MODEL, np.zeros(model.n_components),
                          {"front": {"pose": np.zeros(3 + model.dofs.size), "camera_from_model": np.eye(4)}},
                          {"iterations": 0}, {})
    if change:
        doc = change(doc)
    return _w(tmp / "person" / name, json.dumps(doc))


def _sequence(tmp: Path, n: int = 6) -> Path:
    d = tmp / "seq"
    d.mkdir(parents=True)
    for f in sorted(SEQUENCE.glob("frame_*.png"))[:n]:
        shutil.copy(f, d / f.name)
    shutil.copy(SEQUENCE / "intrinsics.json", d)
    return d


def _track(tmp: Path, seq: Path, *extra) -> list:
    return ["track", "--sequence", seq, "--person", _person(tmp), *extra, "--out", tmp / "out"]


def _seq_case(edit: Callable[[Path], Path]):
    def build(tmp):
        seq = _sequence(tmp)
        named = edit(seq)
        return _track(tmp, seq), named, None
    return build


def _model_arrays() -> dict:
    from core.body.model import DEFAULT_MODEL

    with np.load(DEFAULT_MODEL, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _model_file(tmp: Path, name: str, **change) -> Path:
    np.savez(tmp / name, **{**_model_arrays(), **change})
    return tmp / name


def _meshes(tmp: Path, files: dict) -> Path:
    d = tmp / "meshes"
    d.mkdir()
    for name, text in files.items():
        (d / name).write_text(text)
    return d


def _rest_obj() -> str:
    return (PAIR / "truth_rest.obj").read_text()


def _drop_some_vertices(text: str) -> str:
    lines = text.splitlines()
    return "\n".join(ln for i, ln in enumerate(lines) if not (ln.startswith("v ") and i % 1000 == 5)) + "\n"


def _wrong_faces(text: str) -> str:
    v = [ln for ln in text.splitlines() if ln.startswith("v ")]
    return "\n".join(v + [f"f {i + 1} {i + 2} {i + 3}" for i in range(0, len(v) - 2, 3)]) + "\n"


def _unknown_bones() -> str:
    text = (SAMPLES / "motion" / "wave_march_squat.bvh").read_text()
    for a, b in (("Hips", "Pelvis0"), ("Spine", "Torso"), ("Left", "L_"), ("Right", "R_"), ("Neck", "Nk"),
                 ("Head", "Hd"), ("Arm", "Limb"), ("Leg", "Lg")):
        text = text.replace(a, b)
    return text


def _bvh(tmp: Path, text: str | bytes) -> Path:
    return _w(tmp / "clip.bvh", text)


BVH = SAMPLES / "motion" / "wave_march_squat.bvh"

CASES: dict[str, Case] = {
    # --- depth images (personalize --front) ---------------------------------------------------
    "png-truncated": Case(lambda t: (_depth(t, f := _w(t / "d.png", (PAIR / "front.png").read_bytes()[:40000])),
                                     f, "truncated or corrupt PNG")),
    "png-corrupt-data": Case(lambda t: (_depth(t, f := _w(t / "d.png", _flip_middle((PAIR / "front.png").read_bytes()))),
                                        f, "truncated or corrupt PNG")),
    "png-header-absurd-size": Case(lambda t: (_depth(t, f := _png_with_size(t, 65535, 65535)), f,
                                              r"corrupt PNG header: 65535x65535 pixels")),
    "jpeg-behind-png": Case(lambda t: (_depth(t, f := _w(t / "d.png", b"\xff\xd8\xff\xe0" + bytes(200))), f,
                                       "not a PNG file \\(it is a JPEG image\\)")),
    "text-behind-png": Case(lambda t: (_depth(t, f := _w(t / "d.png", "depth in mm\n")), f,
                                       "not a PNG file \\(it is a text file\\)")),
    "npy-behind-png": Case(lambda t: (_depth(t, f := _w(t / "d.png", b"\x93NUMPY" + bytes(100))), f,
                                      "not a PNG file \\(it is a NumPy .npy array\\)")),
    "png-8-bit": Case(lambda t: (_depth(t, f := _png(t / "d.png", (_front_depth() // 20).astype(np.uint8))), f,
                                 "8-bit grey PNG, not a depth image")),
    "png-rgb": Case(lambda t: (_depth(t, f := _png(t / "d.png", np.zeros((480, 640, 3), np.uint8))), f,
                               "RGB colour PNG, not a depth image")),
    "depth-empty-all-zero": Case(lambda t: (_depth(t, f := _png(t / "d.png", np.zeros((480, 640), np.uint16))), f,
                                            "empty depth image: no pixel has a reading")),
    "depth-all-nan": Case(lambda t: (_depth(t, f := t / "d.npy"), f, "every pixel is NaN")
                          if np.save(t / "d.npy", np.full((480, 640), np.nan)) is None else None),
    "depth-negative": Case(lambda t: (_depth(t, f := t / "d.npy"), f, "pixels have negative depth")
                           if np.save(t / "d.npy", -_front_depth().astype(np.float64) / 1000.0) is None else None),
    "depth-wrong-units": Case(lambda t: (_depth(t, f := t / "d.npy"), f, "probably wrong units")
                              if np.save(t / "d.npy", _front_depth().astype(np.float64)) is None else None),
    "depth-pickled-npy": Case(lambda t: (_depth(t, f := t / "d.npy"), f, "refusing to unpickle")
                              if np.save(t / "d.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
                              is None else None),
    "npz-truncated": Case(lambda t: (_depth(t, f := _w(t / "d.npz", (np.savez(t / "g.npz", depth=_front_depth()),
                                                                      (t / "g.npz").read_bytes()[:5000])[1])),
                                     f, "not a readable NumPy file")),
    "depth-size-differs-from-intrinsics": Case(lambda t: (_depth(t, f := _png(t / "d.png", _front_depth()[::2, ::2].copy())),
                                                          f, "depth image is 320x240 but the intrinsics are 640x480")),
    "depth-unsupported-format": Case(lambda t: (_depth(t, f := _w(t / "d.tif", b"II*\x00")), f,
                                                "unsupported depth image format")),
    "depth-missing-file": Case(lambda t: (_depth(t, t / "nope.png"), t / "nope.png", "depth file not found")),
    # --- intrinsics -----------------------------------------------------------------------------
    "intrinsics-fx-zero": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                           f := _intr(t, fx=0), "--out", t / "out"], f, "focal lengths must be positive")),
    "intrinsics-fx-negative": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                               f := _intr(t, fy=-585), "--out", t / "out"], f, "focal lengths must be positive")),
    "intrinsics-cx-outside": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                              f := _intr(t, cx=900), "--out", t / "out"], f,
                                             r"principal point \(900, 239.5\) lies outside the 640x480 image")),
    "intrinsics-missing-keys": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                                f := _intr(t, fx="DROP", cy="DROP"), "--out", t / "out"], f,
                                               "'fx' must be a finite number, got None.*'cy'")),
    "intrinsics-depth-scale-zero": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                                    f := _intr(t, depth_scale=0), "--out", t / "out"], f,
                                                   "depth_scale 0 m per unit is not plausible")),
    "intrinsics-width-string": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                                f := _intr(t, width="640"), "--out", t / "out"], f,
                                               "'width' must be a finite number, got '640'")),
    "intrinsics-not-json": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                            f := _w(t / "i.json", "{width: 640"), "--out", t / "out"], f,
                                           "not a JSON intrinsics file")),
    "intrinsics-not-an-object": Case(lambda t: (["personalize", "--front", PAIR / "front.png", "--intrinsics",
                                                 f := _w(t / "i.json", "[640, 480]"), "--out", t / "out"], f,
                                                "intrinsics must be a JSON object")),
    # --- who is in view -------------------------------------------------------------------------
    "nobody-in-view": Case(lambda t: (_depth(t, f := _png(t / "wall.png", np.full((480, 640), 3000, np.uint16))),
                                      f, "nobody in view")),
    "two-people-no-pixel": Case(lambda t: (_depth(t, f := _two_people(t)), f,
                                           "2 people in view and none at the image centre; pass the pixel")),
    "pixel-on-nobody": Case(lambda t: (_depth(t, f := _two_people(t), "--front-pixel", "5", "5"), f,
                                       r"pixel \(5, 5\) hits no person")),
    "pixel-outside-image": Case(lambda t: (_depth(t, f := PAIR / "front.png", "--front-pixel", "700", "5"), f,
                                           r"pixel \(700, 5\) is outside the 640x480 image")),
    # --- scans (personalize --scan) ---------------------------------------------------------------
    "ply-truncated": Case(lambda t: (_scan(t, f := _w(t / "s.ply", (SAMPLES / "scan/scan.ply").read_bytes()[:20000])),
                                     f, "truncated or corrupt PLY")),
    "ply-corrupt-header": Case(lambda t: (_scan(t, f := _w(t / "s.ply", "ply\nformat ascii 1.0\nelement vertex 3\n"
                                                           "property float x\nend_header\n1 2\nzz\n")), f,
                                          "truncated or corrupt PLY")),
    "ply-face-out-of-range": Case(lambda t: (_scan(t, f := _w(t / "s.ply", "ply\nformat ascii 1.0\nelement vertex 3\n"
                                                              "property float x\nproperty float y\nproperty float z\n"
                                                              "element face 1\nproperty list uchar int vertex_indices\n"
                                                              "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")), f,
                                             "a face refers to vertex 7, the file has 3 vertices")),
    "jpeg-behind-ply": Case(lambda t: (_scan(t, f := _w(t / "s.ply", b"\xff\xd8\xff\xe0" + bytes(50))), f,
                                       r"not a PLY file \(it is a JPEG image\)")),
    "obj-malformed-vertex": Case(lambda t: (_scan(t, f := _w(t / "s.obj", "v 1 2\nf 1 2 3\n")), f, "malformed v line 1")),
    "obj-binary": Case(lambda t: (_scan(t, f := _w(t / "s.obj", bytes(range(256)) * 4)), f, "not a text OBJ file")),
    "obj-face-out-of-range": Case(lambda t: (_scan(t, f := _w(t / "s.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n")), f,
                                             "corrupt mesh: a face refers to a vertex the file does not have")),
    "pcd-truncated": Case(lambda t: (_scan(t, f := _w(t / "s.pcd", "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                                                      "COUNT 1 1 1\nWIDTH 100\nHEIGHT 1\nPOINTS 100\nDATA binary\n"
                                                      + "\0" * 50)), f, "truncated PCD")),
    "png-behind-pcd": Case(lambda t: (_scan(t, f := _w(t / "s.pcd", (PAIR / "front.png").read_bytes()[:3000])), f,
                                      "not a PCD file")),
    "glb-corrupt": Case(lambda t: (_scan(t, f := _w(t / "s.glb", b"glTF\x02\x00\x00\x00" + bytes(30))), f,
                                   "cannot read it as a mesh")),
    "gltf-not-gltf": Case(lambda t: (_scan(t, f := _w(t / "s.gltf", '{"asset": 3}')), f, "not a glTF file: no 'asset' object")),
    "scan-absurd-units": Case(lambda t: (_scan(t, f := t / "s.xyz"), f, "units across: not a person")
                              if np.savetxt(t / "s.xyz", np.random.default_rng(0).uniform(0, 1e6, (500, 3))) is None
                              else None),
    "scan-unsupported-format": Case(lambda t: (_scan(t, f := _w(t / "s.stl", "solid x")), f, "unsupported scan format")),
    "scan-too-few-points": Case(lambda t: (_scan(t, f := _w(t / "s.xyz", "0 0 0\n1 1 1\n")), f, "points")),
    "scan-not-a-person": Case(lambda t: (_scan(t, f := t / "s.xyz"), f, "does not look like a person")
                              if np.savetxt(t / "s.xyz", np.random.default_rng(0).uniform(0, 1.7, (3000, 3))) is None
                              else None),
    # --- build-model --meshes -------------------------------------------------------------------
    "meshes-wrong-vertex-count": Case(lambda t: (["build-model", "--meshes", d := _meshes(t, {
        "a.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "b.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"}),
        "--out", t / "out" / "m.npz"], d / "a.obj", "has 3 vertices; meshes must be registered to the MakeHuman body")),
    "meshes-wrong-faces": Case(lambda t: (["build-model", "--meshes", d := _meshes(t, {
        "a.obj": _wrong_faces(_rest_obj()), "b.obj": _wrong_faces(_rest_obj())}), "--out", t / "out" / "m.npz"],
        d / "a.obj", "13380 vertices but not the MakeHuman body faces")),
    "meshes-second-differs": Case(lambda t: (["build-model", "--meshes", d := _meshes(t, {
        "a.obj": _rest_obj(), "b.obj": _drop_some_vertices(_rest_obj())}), "--out", t / "out" / "m.npz"],
        d / "b.obj", "a face refers to a vertex the file does not have")),
    "meshes-second-truncated": Case(lambda t: (["build-model", "--meshes", d := _meshes(t, {
        "a.obj": _rest_obj(), "b.obj": _rest_obj()[:len(_rest_obj()) // 2]}), "--out", t / "out" / "m.npz"],
        d / "b.obj", "")),
    "meshes-only-one": Case(lambda t: (["build-model", "--meshes", d := _meshes(t, {"a.obj": _rest_obj()}),
                                        "--out", t / "out" / "m.npz"], d, "need at least two .obj/.ply meshes")),
    "meshes-not-a-folder": Case(lambda t: (["build-model", "--meshes", t / "nope", "--out", t / "out" / "m.npz"],
                                           t / "nope", "not a folder")),
    # --- BVH --------------------------------------------------------------------------------------
    # (synth-sequence with --person: a held-out body would first take ~10 s to sample)
    "bvh-truncated": Case(lambda t: (["synth-sequence", "--bvh", f := _bvh(t, BVH.read_text()[:BVH.stat().st_size // 2]),
                                      "--person", _person(t), "--frames", "2", "--out", t / "out"], f,
                                     "truncated BVH file")),
    "bvh-no-frames": Case(lambda t: (["build-posedb", "--bvh", f := _bvh(t, BVH.read_text()[:BVH.read_text().index("MOTION")]
                                                                     + "MOTION\nFrames: 0\nFrame Time: 0.04\n"),
                                      "--out", t / "out" / "db.npz"], f, "'Frames: 0'.*no motion")),
    "bvh-absurd-values": Case(lambda t: (["build-posedb", "--bvh", f := _bvh(t, re.sub(r"(?m)^(MOTION\n.*\n.*\n)(\S+)",
                                                                                     r"\g<1>1e300", BVH.read_text())),
                                          "--out", t / "out" / "db.npz"], f, "has the value 1e\\+300")),
    "bvh-binary": Case(lambda t: (["build-posedb", "--bvh", f := _bvh(t, bytes(range(256))), "--out", t / "out" / "db.npz"],
                                  f, "not a BVH file")),
    "bvh-unknown-bones": Case(lambda t: (["build-posedb", "--bvh", f := _bvh(t, _unknown_bones()),
                                          "--out", t / "out" / "db.npz"], f, "unknown skeleton")),
    "bvh-unknown-bones-synth": Case(lambda t: (["synth-sequence", "--bvh", f := _bvh(t, _unknown_bones()), "--frames", "2",
                                                "--person", _person(t), "--out", t / "out"], f, "unknown skeleton")),
    "bvh-missing": Case(lambda t: (["synth-sequence", "--bvh", t / "nope.bvh", "--person", _person(t), "--out", t / "out"],
                                   t / "nope.bvh", "BVH file not found")),
    "bvh-folder-without-clips": Case(lambda t: (["build-posedb", "--bvh", (t / "clips").mkdir() or t / "clips",
                                                 "--out", t / "out" / "db.npz"], t / "clips", "no .bvh files")),
    # --- sequences (track) ------------------------------------------------------------------------
    "sequence-missing-frame": Case(_seq_case(lambda s: ((s / "frame_00003.png").unlink(), s / "frame_00004.png")[1])),
    "sequence-duplicated-frame": Case(_seq_case(lambda s: (shutil.copy(s / "frame_00003.png", s / "frame_3.png"),
                                                           s / "frame_3.png")[1])),
    "sequence-missing-intrinsics": Case(_seq_case(lambda s: ((s / "intrinsics.json").unlink(), s / "intrinsics.json")[1])),
    "sequence-truncated-frame": Case(_seq_case(lambda s: (_w(s / "frame_00002.png", (s / "frame_00002.png").read_bytes()[:3000]),
                                                          s / "frame_00002.png")[1])),
    "sequence-mixed-sizes": Case(_seq_case(lambda s: _png(s / "frame_00004.png", np.zeros((10, 10), np.uint16)))),
    "sequence-8-bit-frame": Case(_seq_case(lambda s: _png(s / "frame_00001.png", np.zeros((240, 320), np.uint8)))),
    "sequence-npz-garbage": Case(lambda t: (_track(t, f := _w(t / "seq.npz", b"PK\x03\x04garbage")), f,
                                            "not a readable .npz")),
    "sequence-empty-folder": Case(lambda t: (_track(t, (t / "empty").mkdir() or t / "empty"), t / "empty",
                                             "no PNG depth frames")),
    # --- model files ------------------------------------------------------------------------------
    "model-truncated": Case(lambda t: (["info", f := _w(t / "m.npz", (REPO / "core/data/body_model.npz").read_bytes()[:100000])],
                                       f, "cannot read it as .npz: truncated or corrupt")),
    "model-other-version": Case(lambda t: (["info", f := _model_file(t, "m.npz", format_version=np.array(2))], f,
                                           "format version 2, this program reads version 1")),
    "model-other-version-personalize": Case(lambda t: (_depth(t, PAIR / "front.png", "--model",
                                                              f := _model_file(t, "m.npz", format_version=np.array(2))),
                                                       f, "format version 2")),
    "model-text-file": Case(lambda t: (["info", f := _w(t / "m.npz", "hello")], f, r"not a zip archive \(it is a text file\)")),
    "model-foreign-npz": Case(lambda t: (["info", f := t / "m.npz"], f, "missing arrays")
                              if np.savez(t / "m.npz", a=np.zeros(3)) is None else None),
    "model-pickled-array": Case(lambda t: (["info", f := t / "m.npz"], f, "refusing to unpickle")
                                if np.savez(t / "m.npz", **{**_model_arrays(), "mean": np.array([{}], dtype=object)})
                                is None else None),
    "model-nan": Case(lambda t: (["info", f := _model_file(t, "m.npz", mean=np.full((13380, 3), np.nan))], f,
                                 "'mean' holds NaN")),
    "model-wrong-shapes": Case(lambda t: (["info", f := _model_file(t, "m.npz", mean=_model_arrays()["mean"][:100])], f,
                                          r"array 'basis' has shape")),
    # --- person.json --------------------------------------------------------------------------
    "person-other-model-file": Case(lambda t: (_track(t, SEQUENCE)[:3] + ["--person", f := _person(
        t, lambda d: {**d, "model": {**d["model"], "sha256": "0" * 64}}, "p.json"), "--out", t / "out"], f,
        "was fitted with another model file")),
    "person-other-component-count": Case(lambda t: (_track(t, SEQUENCE)[:3] + ["--person", f := _person(
        t, lambda d: {**d, "shape": d["shape"][:5]}, "p.json"), "--out", t / "out"], f,
        "has 5 shape coefficients, the model has 20")),
    "person-other-format-version": Case(lambda t: (_track(t, SEQUENCE)[:3] + ["--person", f := _person(
        t, lambda d: {**d, "format_version": 2}, "p.json"), "--out", t / "out"], f, "format version 2")),
    "person-not-json": Case(lambda t: (_track(t, SEQUENCE)[:3] + ["--person", f := _w(t / "p.json", "{"), "--out", t / "out"],
                                       f, "not a JSON person file")),
    "person-views-not-an-object": Case(lambda t: (_track(t, SEQUENCE)[:3] + ["--person", f := _person(
        t, lambda d: {**d, "views": 5}, "p.json"), "--out", t / "out"], f, "views")),
    "person-of-synth-sequence-other-model": Case(lambda t: (["synth-sequence", "--bvh", BVH, "--frames", "2", "--person",
                                                             f := _person(t, lambda d: {**d, "shape": [0.0] * 3}, "p.json"),
                                                             "--out", t / "out"], f, "has 3 shape coefficients")),
    # --- pose database ------------------------------------------------------------------------
    "posedb-garbage": Case(lambda t: (_track(t, _sequence(t), "--posedb", f := _w(t / "db.npz", "garbage")), f,
                                      "pose database")),
    # --- outputs that cannot be written ----------------------------------------------------------
    "out-under-a-regular-file-posedb": Case(lambda t: (["build-posedb", "--samples", "5", "--out",
                                                        (_w(t / "afile", "x"), t / "afile" / "db.npz")[1]],
                                                       t / "afile" / "db.npz", "is a file, not a folder")),
    "out-under-a-regular-file-track": Case(lambda t: (_track(t, _sequence(t, 3), "--no-posedb")[:-1]
                                                       + [(_w(t / "afile", "x"), t / "afile" / "sub")[1]],
                                                       t / "afile" / "sub", "is a file, not a folder")),
    "out-in-proc": Case(lambda t: (["build-posedb", "--samples", "5", "--out", "/proc/scan_to_rig_test/db.npz"],
                                   "/proc/scan_to_rig_test/db.npz", "cannot write here")),
}


def _run(capsys, argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err


def _params():
    for name, case in CASES.items():
        marks = list(case.marks)
        if case.fix:
            marks.append(pytest.mark.xfail(reason=case.fix, strict=True))
        yield pytest.param(name, marks=marks, id=name)


def _files_under(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file()] if folder.exists() else []


@pytest.mark.parametrize("name", list(_params()))
def test_bad_input_gives_one_clear_error(name, tmp_path, capsys):
    argv, named, problem = CASES[name].build(tmp_path)
    code, err = _run(capsys, argv)
    errors = [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("error:")]
    assert code == 2, f"exit status {code}; stderr:\n{err[-2000:]}"
    assert "Traceback" not in err
    assert len(errors) == 1, err[-2000:]
    line = errors[0]
    # the file (or, for an output folder, a file in it), then the problem
    assert line.startswith(f"error: {named}: ") or line.startswith(f"error: {named}/"), line
    if problem:
        assert re.search(problem, line), line
    # nothing half-written: no output, and no temporary file beside it
    out = tmp_path / "out"
    assert _files_under(out) == [], _files_under(out)


# --- graceful results -------------------------------------------------------------------------

def test_person_partly_out_of_view_is_fitted_flagged_and_warned(tmp_path, capsys):
    """The person's feet below the image border: the fit goes on, person.json says `truncated`,
    and stderr says so."""
    d = _front_depth()
    cut = np.zeros_like(d)
    cut[150:] = d[:-150]
    f = _png(tmp_path / "cut.png", cut)
    code, err = _run(capsys, _depth(tmp_path, f))
    assert code == 0, err[-2000:]
    doc = json.loads((tmp_path / "out" / "person.json").read_text())
    assert doc["fit"]["segmentation"]["front"]["truncated"] is True
    assert 1.5 < doc["height_m"] < 1.8                           # the sample person is 1.636 m
    assert re.search(rf"warning: {re.escape(str(f))}: .*cut by the image border", err)


def test_empty_and_corrupt_frames_in_a_sequence_are_skipped(tmp_path, capsys):
    """A frame without readings, or with damaged image data (a valid PNG header and end), is
    skipped with a warning and listed in track.json; the frames around it are tracked."""
    seq = _sequence(tmp_path, 4)
    _png(seq / "frame_00001.png", np.zeros((240, 320), np.uint16))
    _w(seq / "frame_00002.png", _flip_middle((seq / "frame_00002.png").read_bytes(), 40))
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, err = _run(capsys, _track(tmp_path, seq, "--no-posedb"))
    assert code == 0, err[-2000:]
    doc = json.loads((tmp_path / "out" / "track.json").read_text())
    assert [s["index"] for s in doc["skipped_frames"]] == [1, 2]
    assert "frame_00002.png" in doc["skipped_frames"][1]["reason"]
    # the user is told, as a Python warning or (once the CLI prints them itself) a stderr line
    told = [str(w.message) for w in caught] + [ln for ln in err.replace("\r", "\n").splitlines()
                                               if ln.startswith("warning:")]
    for i in (1, 2):
        assert any(f"frame {i} skipped" in m for m in told), told


# --- outputs: checked before the work, never half-written --------------------------------------

def test_unwritable_output_is_refused_before_fitting(tmp_path, capsys, monkeypatch):
    import core.fit.personalize

    def no_fit(*a, **k):
        raise AssertionError("fitted before checking the output folder")

    monkeypatch.setattr(core.fit.personalize, "personalize_depth", no_fit)
    _w(tmp_path / "afile", "x")
    code, err = _run(capsys, _depth(tmp_path, PAIR / "front.png")[:-1] + [tmp_path / "afile" / "sub"])
    assert code == 2 and "is a file, not a folder" in err


def test_unwritable_output_after_a_fit_leaves_nothing(tmp_path, capsys):
    """Today the fit runs and the write fails: one clear error naming the output, nothing left."""
    _w(tmp_path / "afile", "x")
    out = tmp_path / "afile" / "sub"
    code, err = _run(capsys, ["personalize", "--front", PAIR / "front.png", "--intrinsics", INTR, "--out", out])
    assert code == 2
    line = [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("error:")][-1]
    assert (line.startswith(f"error: {out}/") or line.startswith(f"error: {out}: ")) and \
        "is a file, not a folder" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_no_reader_unpickles():
    """Every np.load in the core and the add-on passes allow_pickle=False, and nothing imports pickle."""
    import ast

    calls = 0
    for path in sorted((REPO / "core").rglob("*.py")) + sorted((REPO / "addon").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not any(n.split(".")[0] in ("pickle", "cPickle", "dill") for n in names), path
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "load" \
                    and isinstance(node.func.value, ast.Name) and node.func.value.id in ("np", "numpy"):
                calls += 1
                kw = {k.arg: k.value for k in node.keywords}
                assert isinstance(kw.get("allow_pickle"), ast.Constant) and kw["allow_pickle"].value is False, \
                    f"{path}:{node.lineno}: np.load without allow_pickle=False"
    assert calls >= 4          # depthio, model, posedb, sequence: the test sees the readers


@pytest.mark.parametrize("where", ["under-a-file", "proc"])
def test_check_writable_folder_names_the_folder_and_why(tmp_path, where):
    """The helper the commands can call before their work (see docs/bad-input.md)."""
    from core.errors import InputError
    from core.io.files import check_writable_folder

    if where == "under-a-file":
        _w(tmp_path / "afile", "x")
        folder, why = tmp_path / "afile" / "sub" / "deeper", f"{tmp_path / 'afile'} is a file, not a folder"
    else:
        folder, why = Path("/proc/scan_to_rig_probe/out"), "cannot write here"
    with pytest.raises(InputError) as err:
        check_writable_folder(folder)
    assert err.value.path == str(folder) and why in err.value.problem
    ok = check_writable_folder(tmp_path / "new" / "out")
    assert ok.is_dir() and list(ok.iterdir()) == []           # the probe file is gone
