"""The extension as a user gets it: scripts/build_extension.py builds the zip with Blender's own
tool, and the `bpy` module installs it from the file as an extension of the "user_default"
repository, enables it, imports its packages and runs its code as `bl_ext.user_default.scan_to_rig`,
then uninstalls it, leaving no classes or operators registered.

Each install runs in a child interpreter whose Blender user folders (config, scripts, extensions)
are redirected to a temporary folder through BLENDER_USER_RESOURCES, so ~/.config/blender is never
touched and the bpy module of this pytest process is not disturbed. The child's working folder is
that temporary folder and its PYTHONPATH leaves out the repository, so the repo's own `core` cannot
stand in for the installed one: an absolute `import core` anywhere would fail there.

The fast test builds without wheels (the .venv provides the libraries). The slow one builds the
Linux zip with its bundled wheels and installs it into a "Blender-like" Python that sees only what
Blender itself ships (bpy, numpy, requests, zstandard, Cython and their dependencies), so the
core can only run on the wheels inside the zip.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from support import REPO

BUILD = REPO / "scripts" / "build_extension.py"
PKG = "bl_ext.user_default.scan_to_rig"
# What Blender's own Python ships besides the standard library (the bpy wheel's dependencies are
# the same set): the only packages the slow test's child may see outside the installed extension.
BLENDER_BUNDLED = ["bpy", "numpy", "requests", "zstandard", "cython", "certifi", "idna", "urllib3",
                   "charset_normalizer"]
# The core's libraries beyond numpy, by import name: all of them must come from the bundled wheels.
BUNDLED_IMPORTS = ["scipy", "igl", "PIL", "trimesh", "tqdm", "pypcd4", "pydantic", "pydantic_core",
                   "lzf", "typing_extensions"]

# Frames of the sample sequence the installed add-on tracks, and how far (mm) its joints may be
# from this process's compiled kernels'. Measured here: the numpy fallback 8.8e-12 mm from them,
# the bundled numba 0.0 (and, with the sample's true shape, the numpy kernels 7.2e-13 mm over all
# 121 frames); a tracking decision that went the other way would move joints by millimetres.
SAMPLE_FRAMES = 30
SAME_POSES_MM = 1e-6

# Runs in the child interpreter: standard library and bpy only (pytest is not importable there).
CHILD = r'''
import importlib, json, os, pkgutil, sys, tempfile, time
argv = json.loads(sys.argv[1])
t0 = time.perf_counter()
if argv.get("block_numba"):
    # what a bundled llvmlite that cannot load its shared library does: `import numba` raises
    # OSError (not ImportError); the add-on must track with the numpy kernels
    class NoNumba:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("numba", "llvmlite"):
                raise OSError("libllvmlite.so: cannot open shared object file (the test blocks numba)")
            return None
    sys.meta_path.insert(0, NoNumba())
import bpy

PKG = "bl_ext.user_default.scan_to_rig"
out = {"errors": []}

def our_classes():
    """Registered bpy classes defined in the extension's modules."""
    seen, todo, found = set(), [bpy.types.bpy_struct], []
    while todo:
        for sub in todo.pop().__subclasses__():
            if sub not in seen:
                seen.add(sub)
                todo.append(sub)
                if sub.__module__.startswith(PKG) and getattr(sub, "is_registered", False):
                    found.append(sub.__module__ + "." + sub.__qualname__)
    return sorted(found)

def state():
    return {"ops": sorted(dir(bpy.ops.scan_to_rig)), "classes": our_classes(),
            "enabled": PKG in bpy.context.preferences.addons.keys(),
            "modules": sorted(m for m in sys.modules if m == PKG or m.startswith(PKG + "."))}

repo = next(r for r in bpy.context.preferences.extensions.repos if r.module == "user_default")
out["repo_directory"] = repo.directory
out["before"] = state()
r = bpy.ops.extensions.package_install_files(filepath=argv["zip"], repo="user_default",
                                             enable_on_install=True)
out["install_result"] = sorted(r)
out["install_s"] = time.perf_counter() - t0
out["installed"] = state()
out["package_files"] = sorted(os.listdir(os.path.join(repo.directory, "scan_to_rig")))

pkg = sys.modules[PKG]
out["pkg_file"] = pkg.__file__
addon = importlib.import_module(PKG + ".addon")
core = importlib.import_module(PKG + ".core")
out["addon_file"], out["core_file"] = addon.__file__, core.__file__
modules = [m.name[len(PKG + ".core."):] for m in pkgutil.walk_packages(core.__path__, PKG + ".core.")
           if not m.name.endswith("__main__")]
for name in modules:
    try:
        importlib.import_module(PKG + ".core." + name)
    except Exception as e:
        out["errors"].append("core.%s: %s: %s" % (name, type(e).__name__, e))
out["core_modules"] = modules
# An absolute `import core` / `from core ...` somewhere would have imported a top-level `core`
# (or failed: the repository is not on this interpreter's path).
out["top_level_core"] = sorted(m for m in sys.modules if m == "core" or m.startswith("core."))

lib_files = {}
for name in argv["libs"]:
    try:
        lib_files[name] = importlib.import_module(name).__file__
    except Exception as e:
        out["errors"].append("import %s: %s: %s" % (name, type(e).__name__, e))
out["lib_files"] = lib_files

# Run the installed core: the shipped model (scipy.sparse), and, through the core's own readers
# and writers, PNG (Pillow), OBJ through trimesh, PCD binary_compressed (pypcd4, pydantic, lzf),
# a point-to-mesh distance (libigl).
import numpy as np
model_mod = importlib.import_module(PKG + ".core.body.model")
model = model_mod.load_model()
out["model"] = {"path": str(model_mod.DEFAULT_MODEL), "vertices": int(model.mean.shape[0]),
                "bones": len(model.bone_names)}
work = tempfile.mkdtemp(dir=argv["work"])
depthio = importlib.import_module(PKG + ".core.io.depth")
meshio = importlib.import_module(PKG + ".core.io.mesh")
depth = np.full((4, 6), 2.5)
depth[0, 0] = 0.0
back = depthio.read_depth(depthio.write_depth_png(os.path.join(work, "d.png"), depth))
out["png_roundtrip"] = bool(np.allclose(back, depth, atol=1e-3))
tri = model.triangles[:50]
obj = meshio.write_obj(os.path.join(work, "m.obj"), model.mean, tri)
v, f = meshio.read_mesh(obj)
out["obj_roundtrip"] = [int(v.shape[0]), bool(np.allclose(v, model.mean, atol=1e-5))]
from pypcd4 import Encoding, PointCloud
pts = np.tile(np.round(model.mean[::97], 2), (4, 1)).astype(np.float32)  # compressible, else
# pypcd4 falls back to plain binary
PointCloud.from_xyz_points(pts).save(os.path.join(work, "c.pcd"), encoding=Encoding.BINARY_COMPRESSED)
with open(os.path.join(work, "c.pcd"), "rb") as fh:
    compressed = b"DATA binary_compressed" in fh.read(400)
cloud = depthio.read_point_cloud(os.path.join(work, "c.pcd"))
out["pcd_roundtrip"] = compressed and bool(np.allclose(cloud.points, pts, atol=1e-6))
import igl
d2, _, _ = igl.point_mesh_squared_distance(model.mean[:5], model.mean, model.triangles.astype(np.int64))
out["igl_on_surface"] = bool(np.all(d2 < 1e-12))

# The add-on's Personalize operator from the installed package, on the synthetic pair (the bpy
# module runs in background mode, so the operator runs synchronously).
pair = argv["pair"]
t1 = time.perf_counter()
r = bpy.ops.scan_to_rig.personalize(front=os.path.join(pair, "front.png"),
                                    back=os.path.join(pair, "back.png"),
                                    intrinsics=os.path.join(pair, "intrinsics.json"),
                                    output_dir=os.path.join(work, "person"), name="Subject")
out["personalize_result"] = sorted(r)
out["personalize_s"] = time.perf_counter() - t1
coll = bpy.data.collections.get("Subject")
objs = list(coll.all_objects) if coll else []
arms = [o for o in objs if o.type == "ARMATURE"]
out["rig"] = {
    "armatures": len(arms),
    "bones": len(arms[0].data.bones) if arms else 0,
    "skinned_meshes": sorted(len(o.data.vertices) for o in objs if o.type == "MESH" and any(
        m.type == "ARMATURE" and m.object in arms for m in o.modifiers)),
}
out["person_json"] = os.path.exists(os.path.join(work, "person", "person.json"))
out["person_path"] = os.path.join(work, "person", "person.json")

# The add-on's Track operator on that rig, forward pass only, writing track.json.
if argv.get("sequence"):
    t1 = time.perf_counter()
    r = bpy.ops.scan_to_rig.track(sequence=argv["sequence"], output_dir=os.path.join(work, "track"),
                                  backward=False, add_points=False, rig=arms[0].name if arms else "")
    out["track_result"] = sorted(r)
    out["track_s"] = time.perf_counter() - t1
    knb = sys.modules[PKG + ".core.track.kernels_numba"]
    out["kernels"] = addon.tracker_kernels()
    out["kernels_reason"] = knb.UNAVAILABLE_REASON
    with open(os.path.join(work, "track", "track.json")) as fh:
        doc = json.load(fh)
    out["track_frames"] = [[f["index"], f["pose"]] for f in doc["frames"]]
    out["track_shape"] = [float(x) for x in importlib.import_module(PKG + ".addon.shape").get_shape(arms[0])]

t1 = time.perf_counter()
r = bpy.ops.extensions.package_uninstall(repo_directory=repo.directory, pkg_id="scan_to_rig")
out["uninstall_result"] = sorted(r)
out["uninstall_s"] = time.perf_counter() - t1
out["after"] = state()
out["package_left"] = os.path.exists(os.path.join(repo.directory, "scan_to_rig"))
site = os.path.join(os.path.dirname(repo.directory), ".local", "lib",
                    "python%d.%d" % sys.version_info[:2], "site-packages")
out["wheel_files_left"] = sorted(os.listdir(site)) if os.path.isdir(site) else []
out["total_s"] = time.perf_counter() - t0
print("RESULT " + json.dumps(out))
'''


def _blender_platform() -> str | None:
    """This machine as blender_ext.py names platforms (linux-x64, windows-x64, macos-arm64)."""
    system = {"darwin": "macos"}.get(platform.system().lower(), platform.system().lower())
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(
        platform.machine().lower(), platform.machine().lower())
    name = f"{system}-{machine}"
    return name if name in {"linux-x64", "windows-x64", "macos-arm64"} else None


def build(tmp: Path, *flags: str) -> Path:
    """Build this platform's zip into tmp/dist (stage in tmp/stage); return the zip's path."""
    pf = _blender_platform()
    if pf is None:
        pytest.skip(f"no extension build for {platform.system()} {platform.machine()}")
    r = subprocess.run([sys.executable, str(BUILD), "--platform", pf, *flags,
                        "--out-dir", str(tmp / "dist"), "--stage-dir", str(tmp / "stage")],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    zips = sorted((tmp / "dist").glob("scan_to_rig-*.zip"))
    version = tomllib.loads((REPO / "blender_manifest.toml").read_text())["version"]
    assert [z.name for z in zips] == [f"scan_to_rig-{version}-{pf.replace('-', '_')}.zip"], r.stdout
    # The build validated the zip with blender_ext.py; the table says so.
    assert f"{zips[0].name}" in r.stdout and "FAILED" not in r.stdout, r.stdout
    return zips[0]


def install_in_child(zip_path: Path, tmp: Path, python_path: list[str], site: bool,
                     libs: list[str], pair: Path, sequence: Path | None = None,
                     block_numba: bool = False) -> dict:
    """Install, use and uninstall the zip in a fresh interpreter with its own Blender user folders;
    with `sequence`, the Track operator also tracks it (forward pass) onto the personalized rig;
    block_numba: `import numba` fails there as a broken bundled llvmlite makes it fail."""
    work = tmp / "child"
    (work / "user").mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_", "PYTHON"))}
    env.update(BLENDER_USER_RESOURCES=str(work / "user"), HOME=str(work / "home"),
               PYTHONPATH=os.pathsep.join(python_path), PYTHONNOUSERSITE="1")
    args = json.dumps({"zip": str(zip_path), "work": str(work), "libs": libs, "pair": str(pair),
                       "sequence": str(sequence) if sequence else "", "block_numba": block_numba})
    cmd = [sys.executable, *([] if site else ["-S"]), "-c", CHILD, args]
    r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=600)
    lines = [l for l in r.stdout.splitlines() if l.startswith("RESULT ")]
    assert r.returncode == 0 and lines, f"child failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    out = json.loads(lines[-1][len("RESULT "):])
    out["user_root"] = str(work / "user")
    out["stderr"] = r.stderr
    print(f"extension install {out['install_s']:.1f} s, personalize {out['personalize_s']:.1f} s, "
          f"uninstall {out['uninstall_s']:.1f} s, child total {out['total_s']:.1f} s")
    return out


def check_round_trip(out: dict) -> None:
    """What every install must show: isolated, installed, importable, working, then gone."""
    user = out["user_root"]
    assert out["repo_directory"].startswith(user), "the child must use the temporary user folders"
    assert out["errors"] == []
    empty = {"ops": [], "classes": [], "enabled": False, "modules": []}
    assert out["before"] == empty

    assert out["install_result"] == ["FINISHED"]
    inst = out["installed"]
    assert inst["enabled"], "enable_on_install must enable the extension"
    assert {PKG, PKG + ".addon"} <= set(inst["modules"])
    assert {"__init__.py", "blender_manifest.toml", "addon", "core"} <= set(out["package_files"])
    assert not {"tests", "bench", "dev.py", ".venv"} & set(out["package_files"])
    root = os.path.join(out["repo_directory"], "scan_to_rig")
    for key in ("pkg_file", "addon_file", "core_file"):
        assert out[key].startswith(root + os.sep), (key, out[key])
    assert out["model"]["path"].startswith(root + os.sep), "the shipped model must come from the zip"
    assert "fit.personalize" in out["core_modules"] and "body.model" in out["core_modules"]
    assert out["top_level_core"] == [], "core must be imported relatively, as a subpackage"
    # The add-on registered its classes, all from addon/ (core never defines a bpy class).
    assert inst["classes"], "enabling must register the add-on's classes"
    for name in inst["classes"]:
        assert name.startswith(PKG + ".addon."), name

    assert out["model"]["vertices"] == 13380 and out["model"]["bones"] == 31
    assert out["png_roundtrip"] and out["pcd_roundtrip"] and out["igl_on_surface"]
    assert out["obj_roundtrip"] == [13380, True]

    assert {"personalize", "reset_shape"} <= set(inst["ops"])
    assert out["personalize_result"] == ["FINISHED"]
    assert out["rig"] == {"armatures": 1, "bones": 31, "skinned_meshes": [13380]}
    assert out["person_json"]

    assert out["uninstall_result"] == ["FINISHED"]
    assert out["after"] == empty, "uninstalling must leave no classes, operators or modules"
    assert not out["package_left"]


def short_sample(tmp: Path, n: int = SAMPLE_FRAMES) -> Path:
    """The first n frames of sample_scans/sequence (its intrinsics and timestamps) in tmp."""
    src, dst = REPO / "sample_scans" / "sequence", tmp / "sample_sequence"
    dst.mkdir()
    for i in range(n):
        shutil.copy2(src / f"frame_{i:05d}.png", dst / f"frame_{i:05d}.png")
    shutil.copy2(src / "intrinsics.json", dst / "intrinsics.json")
    stamps = (src / "timestamps.txt").read_text().splitlines()[:n]
    (dst / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return dst


_REFERENCE: dict = {}        # shape -> (frame indices, poses) of the compiled kernels on short_sample


def check_same_poses_as_the_compiled_kernels(out: dict, sequence: Path, model) -> float:
    """The child's tracked poses against this process's, tracked by the repository's core with the
    compiled kernels on the same shape (the rig's); returns the largest joint difference in mm."""
    from core.app.pipeline import TrackRequest, track_job
    from core.track import kernels_numba

    if not kernels_numba.AVAILABLE:
        pytest.skip("numba is not importable here: no compiled reference")
    assert out["track_result"] == ["FINISHED"]
    shape = np.array(out["track_shape"])
    key = shape.tobytes()             # the sequence is always short_sample's
    if key not in _REFERENCE:           # both tests personalize the same pair: one reference run
        ref = track_job(TrackRequest(sequence=sequence, shape=shape, backward=False))
        _REFERENCE[key] = ([f.index for f in ref.frames], np.array([f.pose for f in ref.frames]))
    indices, theirs = _REFERENCE[key]
    assert [i for i, _ in out["track_frames"]] == indices == list(range(SAMPLE_FRAMES))
    mine = np.array([p for _, p in out["track_frames"]])
    joints = lambda poses: np.array([model.posed_joints(shape, p) for p in poses])  # noqa: E731
    worst = 1000 * float(np.linalg.norm(joints(mine) - joints(theirs), axis=-1).max())
    print(f"{out['kernels']} kernels in the installed add-on vs this process's numba: joints at most "
          f"{worst:.2e} mm apart over {SAMPLE_FRAMES} frames ({out['track_s']:.1f} s)")
    return worst


def test_extension_installs_enables_runs_and_uninstalls(tmp_path, pair, model):
    """The development zip (no wheels) on the .venv's packages, with `import numba` failing as a
    broken bundled llvmlite makes it fail: the add-on says once that it tracks with the numpy
    kernels, and tracks the sample to the compiled kernels' poses."""
    zip_path = build(tmp_path, "--no-wheels")
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
    assert "core/data/body_model.npz" in names and "core/data/posedb_default.npz" in names
    assert not any(n.endswith(".whl") for n in names)
    assert not any(n.startswith(("tests/", "bench/", ".venv")) or "__pycache__" in n for n in names)

    sequence = short_sample(tmp_path)
    out = install_in_child(zip_path, tmp_path, [], site=True, libs=BUNDLED_IMPORTS, pair=pair,
                           sequence=sequence, block_numba=True)
    check_round_trip(out)
    assert out["kernels"] == "numpy"
    assert "numba cannot be imported (OSError: libllvmlite.so" in out["kernels_reason"]
    # said once on the console, though the operator asks twice (before the run, in its report)
    assert out["stderr"].count("tracking with the numpy kernels") == 1, out["stderr"]
    worst = check_same_poses_as_the_compiled_kernels(out, sequence, model)
    assert worst < SAME_POSES_MM, f"numpy fallback vs compiled kernels: joints {worst:.2e} mm apart"


@pytest.mark.slow
def test_extension_with_bundled_wheels_runs_on_blenders_own_packages(tmp_path, pair, model):
    """The Linux zip with its wheels, in a Python that has only what Blender ships. Fetches the
    wheels into build/wheels/ (PyPI) on the first run; later runs use that cache."""
    if _blender_platform() != "linux-x64":
        pytest.skip("the Blender-like interpreter is assembled for Linux only")
    zip_path = build(tmp_path)
    with zipfile.ZipFile(zip_path) as zf:
        wheels = sorted(Path(n).name.split("-")[0].lower() for n in zf.namelist() if n.endswith(".whl"))
    assert "numpy" not in wheels, "Blender ships numpy: bundling another one breaks it"
    assert {"scipy", "libigl", "pillow", "trimesh", "tqdm", "pypcd4", "pydantic_core",
            "python_neo_lzf", "numba", "llvmlite"} <= set(wheels)

    # A folder of links to exactly the packages Blender bundles, as the child's only path entry
    # besides the standard library (-S: no site-packages).
    farm = tmp_path / "blender_python"
    farm.mkdir()
    site_packages = Path(metadata.distribution("bpy").locate_file("")).resolve()
    tops = {f.parts[0] for d in BLENDER_BUNDLED for f in metadata.distribution(d).files or ()
            if not f.parts[0].startswith("..")}
    for top in sorted(tops):
        (farm / top).symlink_to(site_packages / top)

    sequence = short_sample(tmp_path)
    out = install_in_child(zip_path, tmp_path, [str(farm)], site=False, libs=BUNDLED_IMPORTS + ["numba", "llvmlite"],
                           pair=pair, sequence=sequence)
    check_round_trip(out)
    # the bundled numba compiles the kernels in the installed package and tracks the sample to
    # the poses this process's numba gives
    assert out["kernels"] == "numba" and out["kernels_reason"] == ""
    assert out["stderr"].count("tracking with the compiled (numba) kernels") == 1, out["stderr"]
    worst = check_same_poses_as_the_compiled_kernels(out, sequence, model)
    assert worst < SAME_POSES_MM, f"bundled vs .venv numba: joints {worst:.2e} mm apart"
    local = os.path.join(out["user_root"], "extensions", ".local")
    for name, path in out["lib_files"].items():
        assert path.startswith(local + os.sep), f"{name} must come from the bundled wheels: {path}"
    assert not any(n.startswith(("scipy", "igl")) for n in out["wheel_files_left"])
