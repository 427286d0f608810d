#!/usr/bin/env python3
"""Build the Scan to Rig Blender extension: one zip per platform, with the Python wheels the core
needs beyond Blender's own numpy, built and validated by Blender's own tool.

    .venv/bin/python scripts/build_extension.py [--platform linux-x64|windows-x64|macos-arm64|all]
                                                [--no-wheels] [--offline] [--out-dir dist]

Steps:
1. Wheels: the core's pins (pyproject.toml `dependencies`, and the `fast` extra: numba and
   llvmlite, the compiled tracker kernels) and everything they need at run time,
   taken with their exact versions from .venv (which `python3 dev.py env` installed from the pins
   and requirements.lock), with environment markers evaluated for each target platform. numpy is
   never bundled: Blender ships it, and a second numpy would break Blender and other add-ons.
   `pip download --only-binary=:all: --no-deps` fetches them for CPython 3.11 into
   build/wheels/<platform>/ (outside git) unless that cache already has them all; `--offline`
   uses the cache only and fails if it lacks a wheel.
2. Stage, per platform: a clean copy of the extension (root __init__.py, blender_manifest.toml,
   addon/, core/ with core/data/*.npz; no tests, bench, .venv, out) in build/stage/<platform>, with
   that platform's wheels in wheels/ and `platforms` and `wheels` written into the staged manifest
   only (the source manifest declares neither).
3. `blender_ext.py build --split-platforms` (from the bpy wheel) writes
   dist/scan_to_rig-<version>-<platform>.zip; `blender_ext.py validate` checks each zip. A table
   of zip sizes ends the run.

`--no-wheels` skips step 1: a fast development zip for a Python where the packages are already
importable (the tests use it with the .venv's bpy module). Exit status: 0 when every zip was built
and validated, 1 otherwise, 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_PYTHON = ROOT / ".venv" / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
MANIFEST = "blender_manifest.toml"
PYTHON_VERSION = "3.11"  # Blender 4.2 to 5.0 embed CPython 3.11; the wheels must match it.

# Blender's platform names (blender_ext.py: platform_from_this_system) -> how pip and the
# environment markers of the wheels' dependencies see that platform.
PLATFORMS = {
    "linux-x64": {
        # Blender 4.2+ needs glibc 2.28; pip does not expand manylinux_2_28 to the older tags by
        # itself, so every accepted tag is listed (newest first).
        "pip": [f"manylinux_2_{minor}_x86_64" for minor in range(28, 4, -1)]
        + ["manylinux2014_x86_64", "manylinux2010_x86_64", "manylinux1_x86_64"],
        "markers": {"sys_platform": "linux", "platform_system": "Linux", "os_name": "posix",
                    "platform_machine": "x86_64"},
    },
    "windows-x64": {
        "pip": ["win_amd64"],
        "markers": {"sys_platform": "win32", "platform_system": "Windows", "os_name": "nt",
                    "platform_machine": "AMD64"},
    },
    "macos-arm64": {
        # pip expands macosx_12_0 to 12.0, 11.x and the universal2 tags. SciPy 1.17's oldest
        # arm64 wheel needs macOS 12, so the macOS package needs macOS 12 or newer.
        "pip": ["macosx_12_0_arm64"],
        "markers": {"sys_platform": "darwin", "platform_system": "Darwin", "os_name": "posix",
                    "platform_machine": "arm64"},
    },
}

# Provided by Blender itself: never bundled.
BLENDER_PROVIDES = {"numpy"}
# Optional extras of pyproject.toml bundled too: `fast` is numba (and llvmlite), the compiled
# tracker kernels, about 4x the numpy kernels' speed in Blender. The add-on falls back to the numpy
# kernels when its import fails (core/track/kernels_numba.py).
BUNDLED_EXTRAS = ("fast",)
# Run-time dependencies that .venv (Linux) does not install, so it cannot give their version:
# pinned here. tqdm needs colorama on Windows.
EXTRA_PINS = {"colorama": "0.4.6"}


def fail(msg: str) -> None:
    print(f"build_extension: {msg}", file=sys.stderr)
    sys.exit(1)


def blender_ext_path() -> Path:
    """blender_ext.py from the bpy wheel of .venv."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        fail("the bpy module is not installed in this Python; run `python3 dev.py env` first")
    for base in spec.submodule_search_locations:
        hits = sorted(Path(base).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if hits:
            return hits[-1]
    fail("blender_ext.py not found in the bpy module")


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def runtime_requirements(platform: str) -> dict[str, str]:
    """{distribution: version} that the core needs at run time on `platform`, numpy excluded.

    Starts from pyproject.toml's `dependencies` and follows each installed distribution's
    Requires-Dist (extras excluded), with markers evaluated for the target platform. Versions are
    .venv's, i.e. the pins of pyproject.toml and requirements.lock."""
    from importlib import metadata

    from packaging.markers import Marker
    from packaging.requirements import Requirement

    env = {"python_version": PYTHON_VERSION, "python_full_version": PYTHON_VERSION + ".0",
           "implementation_name": "cpython", "platform_python_implementation": "CPython",
           "extra": "", **PLATFORMS[platform]["markers"]}
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"] + [d for e in BUNDLED_EXTRAS for d in project["optional-dependencies"][e]]
    todo = [Requirement(d) for d in deps]
    found: dict[str, str] = {}
    while todo:
        req = todo.pop()
        name = normalize(req.name)
        if name in found or name in BLENDER_PROVIDES:
            continue
        if req.marker is not None and not Marker(str(req.marker)).evaluate(env):
            continue
        try:
            version = metadata.version(req.name)
            requires = metadata.requires(req.name) or []
        except metadata.PackageNotFoundError:
            if name not in EXTRA_PINS:
                fail(f"{req.name} (needed on {platform}) is neither in .venv nor in EXTRA_PINS")
            version, requires = EXTRA_PINS[name], []
        if not req.specifier.contains(version, prereleases=True):
            fail(f"{req.name} {version} does not satisfy {req}")
        found[name] = version
        todo += [Requirement(r) for r in requires]
    return dict(sorted(found.items()))


def supported_tags(platform: str) -> list:
    """Wheel tags CPython 3.11 on `platform` accepts, best first (the order pip uses)."""
    from packaging import tags

    pip_platforms = PLATFORMS[platform]["pip"]
    if platform.startswith("macos"):  # expand like pip: 12.0 -> 12.0, 11.x, universal2
        pip_platforms = list(tags.mac_platforms((12, 0), "arm64"))
    version = tuple(int(v) for v in PYTHON_VERSION.split("."))
    return [*tags.cpython_tags(version, platforms=pip_platforms),
            *tags.compatible_tags(version, platforms=pip_platforms)]


def fetch_wheels(platform: str, cache: Path, offline: bool) -> list[Path]:
    """Download (or, offline, find in `cache`) the wheels of `platform`; return their paths."""
    from packaging.utils import parse_wheel_filename

    reqs = runtime_requirements(platform)
    cache.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q",
           "--only-binary=:all:", "--no-deps", "--python-version", PYTHON_VERSION,
           "--implementation", "cp", "--abi", "cp" + PYTHON_VERSION.replace(".", ""),
           "--abi", "abi3", "--abi", "none", "--dest", str(cache)]
    for tag in PLATFORMS[platform]["pip"]:
        cmd += ["--platform", tag]
    cmd += [f"{n}=={v}" for n, v in reqs.items()]
    shown = cache.relative_to(ROOT) if cache.is_relative_to(ROOT) else cache
    # First the same resolution from the cache alone (no network); then, unless --offline, from
    # the index, which downloads only what the cache lacks.
    from_cache = subprocess.run(cmd + ["--no-index", "--find-links", str(cache)], capture_output=True, text=True)
    if from_cache.returncode == 0:
        print(f"[{platform}] {len(reqs)} wheels from the cache {shown}", flush=True)
    elif offline:
        print(from_cache.stdout + from_cache.stderr, file=sys.stderr)
        fail(f"--offline: the cache {shown} lacks wheels for {platform}")
    else:
        print(f"[{platform}] pip download {len(reqs)} wheels -> {shown}", flush=True)
        if subprocess.run(cmd).returncode != 0:
            fail(f"pip download failed for {platform}")

    # The cache may hold other versions or tags from earlier pins: pick, per requirement, the
    # wheel of the pinned version with the best tag for the platform.
    rank = {t: i for i, t in enumerate(supported_tags(platform))}
    chosen = []
    for name, version in reqs.items():
        best = None
        for whl in cache.glob("*.whl"):
            wname, wversion, _, wtags = parse_wheel_filename(whl.name)
            if normalize(wname) != name or str(wversion) != version:
                continue
            score = min((rank[t] for t in wtags if t in rank), default=None)
            if score is not None and (best is None or score < best[0]):
                best = (score, whl)
        if best is None:
            fail(f"no {platform} wheel of {name}=={version} in {cache}")
        chosen.append(best[1])
    return chosen


def stage(stage_dir: Path, platforms: list[str], wheels: list[Path]) -> None:
    """A clean copy of the extension in `stage_dir`, its manifest declaring platforms and wheels."""
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".*")
    shutil.copy2(ROOT / "__init__.py", stage_dir / "__init__.py")
    for pkg in ("addon", "core"):
        shutil.copytree(ROOT / pkg, stage_dir / pkg, ignore=ignore)
    if (ROOT / "LICENSE").exists():
        shutil.copy2(ROOT / "LICENSE", stage_dir / "LICENSE")

    rel = []
    if wheels:
        (stage_dir / "wheels").mkdir()
        for whl in sorted(wheels, key=lambda p: p.name):
            shutil.copy2(whl, stage_dir / "wheels" / whl.name)
            rel.append(f"./wheels/{whl.name}")

    # tomllib cannot write: insert the two top-level keys before the first table of the source
    # manifest (top-level keys must come before any [table]), then check the result parses back.
    text = (ROOT / MANIFEST).read_text()
    source = tomllib.loads(text)
    if "platforms" in source or "wheels" in source:
        fail(f"{MANIFEST} must not declare platforms or wheels: this script writes them")
    lines = text.splitlines(keepends=True)
    at = next((i for i, line in enumerate(lines) if line.startswith("[")), len(lines))
    generated = ("# Written by scripts/build_extension.py into the staged copy only.\n"
                 f"platforms = [{', '.join(repr_toml(p) for p in platforms)}]\n"
                 + ("wheels = [\n" + "".join(f"  {repr_toml(w)},\n" for w in rel) + "]\n" if rel else "")
                 + "\n")
    out = "".join(lines[:at]) + generated + "".join(lines[at:])
    parsed = tomllib.loads(out)
    assert parsed["platforms"] == platforms and parsed.get("wheels", []) == rel
    (stage_dir / MANIFEST).write_text(out)


def repr_toml(s: str) -> str:
    assert '"' not in s and "\\" not in s
    return f'"{s}"'


def blender_ext(tool: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(tool), *args], capture_output=True, text=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--platform", default="all", choices=[*PLATFORMS, "all"])
    p.add_argument("--no-wheels", action="store_true", help="no bundled wheels (fast development zip)")
    p.add_argument("--offline", action="store_true", help="take the wheels from the cache only (no network)")
    p.add_argument("--out-dir", type=Path, default=ROOT / "dist", help="where the zips go (dist/)")
    p.add_argument("--stage-dir", type=Path, default=ROOT / "build" / "stage")
    p.add_argument("--wheel-cache", type=Path, default=ROOT / "build" / "wheels",
                   help="wheel cache, one folder per platform (build/wheels/)")
    args = p.parse_args(argv)
    platforms = list(PLATFORMS) if args.platform == "all" else [args.platform]
    tool = blender_ext_path()
    t0 = time.perf_counter()

    wheels: dict[str, list[Path]] = {pf: [] for pf in platforms}
    if not args.no_wheels:
        for pf in platforms:
            wheels[pf] = fetch_wheels(pf, args.wheel_cache.resolve() / pf, args.offline)

    out_dir = args.out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    version = tomllib.loads((ROOT / MANIFEST).read_text())["version"]
    zips = {}
    for pf in platforms:
        # One stage per platform: blender_ext.py's own split would put every pure-Python wheel of
        # every platform (e.g. Windows-only colorama) into all zips.
        stage_dir = args.stage_dir.resolve() / pf
        stage(stage_dir, [pf], wheels[pf])
        zips[pf] = out_dir / f"scan_to_rig-{version}-{pf.replace('-', '_')}.zip"
        zips[pf].unlink(missing_ok=True)  # never report a stale zip from an earlier run
        r = blender_ext(tool, "build", "--source-dir", str(stage_dir), "--output-dir", str(out_dir),
                        "--split-platforms")
        print(r.stdout, r.stderr, sep="", end="", flush=True)
        if r.returncode != 0 or not zips[pf].exists():
            fail(f"blender_ext.py build failed for {pf}")

    ok = True
    rows = []
    for pf, z in zips.items():
        v = blender_ext(tool, "validate", str(z))
        said = (v.stdout + v.stderr).strip().replace("\n", " / ")
        ok &= v.returncode == 0
        with zipfile.ZipFile(z) as zf:
            n_wheels = sum(1 for n in zf.namelist() if n.endswith(".whl"))
        rows.append((pf, z, z.stat().st_size, n_wheels, said, v.returncode))

    print(f"\n{'platform':<12} {'zip':<36} {'size':>9} {'wheels':>6}  validate")
    for pf, z, size, n, said, code in rows:
        print(f"{pf:<12} {z.name:<36} {size / 1e6:>6.1f} MB {n:>6}  {'ok' if code == 0 else 'FAILED'}: {said}")
    print(f"({time.perf_counter() - t0:.1f} s; zips in {out_dir})")
    return 0 if ok else 1


if __name__ == "__main__":
    # The dependency closure reads .venv's metadata and blender_ext.py comes from its bpy wheel:
    # run under .venv's Python even when started as `python3 scripts/build_extension.py`.
    if Path(sys.prefix).resolve() != (ROOT / ".venv").resolve() and VENV_PYTHON.exists():
        os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])
    sys.exit(main())
