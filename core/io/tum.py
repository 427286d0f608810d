"""TUM RGB-D benchmark folders (Sturm et al., IROS 2012): `depth.txt` and 16-bit depth PNGs.

`depth.txt` lists one frame per line, `timestamp filename` (seconds, a path relative to the
folder, e.g. `1305031102.160407 depth/1305031102.160407.png`); lines starting with '#' and blank
lines are comments. The PNGs hold depth in units of 1/5000 m (depth_scale 0.0002), 0 = no
reading, registered to the colour camera. Intrinsics: an `intrinsics.json` in the folder (its
depth_scale is replaced by the format's 1/5000 m), else the benchmark's published colour-camera
calibration (presets tum-fr1, tum-fr2, tum-fr3) chosen by the folder name
(`rgbd_dataset_freiburg1_xyz` -> tum-fr1). Frames are decoded one at a time like any PNG folder.
"""
from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from .camera import Camera, PRESETS, load_intrinsics
from .files import data_lines, parse_time
from .frames import Recording

DEPTH_LIST = "depth.txt"
TUM_DEPTH_SCALE = 1.0 / 5000.0
_FREIBURG = re.compile(r"freiburg([123])", re.IGNORECASE)


def is_tum_folder(folder: Path) -> bool:
    return (Path(folder) / DEPTH_LIST).is_file()


def read_depth_list(path: Path) -> tuple[np.ndarray, list[Path]]:
    """Times (F,) s and frame files of a TUM depth.txt; errors name the file and line."""
    times, files = [], []
    for k, s in data_lines(path, "frame list"):
        parts = s.split()
        if len(parts) != 2:
            raise InputError(path, f"line {k}: {s[:60]!r} is not 'timestamp filename'")
        t = parse_time(path, k, parts[0])
        file = path.parent / parts[1]
        if not file.is_file():
            raise InputError(file, f"depth frame listed in {path.name} line {k} not found")
        times.append(t)
        files.append(file)
    if not files:
        raise InputError(path, "no depth frames listed (lines 'timestamp filename')")
    return np.array(times), files


def benchmark_preset(folder: Path) -> str | None:
    """The preset of the benchmark's camera that the folder's name gives ('tum-fr1' for
    rgbd_dataset_freiburg1_...), or None."""
    m = _FREIBURG.search(Path(folder).resolve().name)
    return None if m is None else f"tum-fr{m.group(1)}"


def tum_camera(folder: Path, camera: Camera | None, notes: list[str]) -> Camera:
    """The folder's camera (see the module docstring), at 1/5000 m per depth unit."""
    if camera is not None:
        notes.append("the given camera is used, with the TUM depth scale (1/5000 m)")
    elif (folder / "intrinsics.json").is_file():
        camera = load_intrinsics(folder / "intrinsics.json")
        notes.append("intrinsics.json used, with the TUM depth scale (1/5000 m)")
    else:
        name = benchmark_preset(folder)
        if name is None:
            raise InputError(folder, "TUM RGB-D folder without intrinsics: add intrinsics.json, pass a camera, or "
                                     "keep the benchmark's folder name (rgbd_dataset_freiburg1_..., 2 or 3) so "
                                     "its calibration is used")
        notes.append(f"intrinsics: the {name} preset (the benchmark's published calibration)")
        return Camera(**PRESETS[name])
    return replace(camera, depth_scale=TUM_DEPTH_SCALE)


def read_tum(folder: Path, camera: Camera | None = None) -> Recording:
    """A TUM RGB-D folder's frames, times and camera (see the module docstring)."""
    folder = Path(folder)
    notes: list[str] = []
    times, files = read_depth_list(folder / DEPTH_LIST)
    return Recording(camera=tum_camera(folder, camera, notes), timestamps=times, notes=notes, frames=files)
