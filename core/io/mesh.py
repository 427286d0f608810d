"""Mesh files at the edge of the core: reading registered meshes (OBJ, PLY) and writing OBJ.

Reading goes through trimesh with `process=False, maintain_order=True`, so vertices keep the
file's order (registered meshes are matched vertex by vertex). Writing OBJ is a few lines of our
own because trimesh's exporter triangulates and we want to keep the quads of the base mesh.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import InputError
from .files import file_kind, write_text_atomic

MESH_SUFFIXES = (".obj", ".ply")


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of an OBJ/PLY/glTF mesh file, file order."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    _check_gltf(path)
    try:
        loaded = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    except IndexError as e:   # trimesh indexes the vertex list with the faces as read
        raise InputError(path, f"corrupt mesh: a face refers to a vertex the file does not have ({e})") from e
    except Exception as e:  # trimesh raises many kinds on malformed files
        raise InputError(path, f"cannot read it as a mesh ({type(e).__name__}: {e})") from e
    try:
        v = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
        f = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    except (ValueError, TypeError, OverflowError) as e:
        raise InputError(path, f"corrupt mesh: malformed vertex or face list ({e})") from e
    if v.ndim != 2 or v.shape[0] == 0 or v.shape[1] != 3:
        # trimesh gives an empty mesh for a file with vertices but no faces (a point list, or a
        # mesh file cut short before its faces)
        raise InputError(path, "no mesh in this file: no vertices, or vertices without faces "
                               "(a point cloud, or a mesh file cut short?)")
    if not np.all(np.isfinite(v)):
        raise InputError(path, "vertex coordinates contain NaN or infinity")
    if f.size == 0:
        f = np.zeros((0, 3), dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(path, f"corrupt mesh: faces must be triangles (F, 3), got shape {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise InputError(path, f"corrupt mesh: a face refers to vertex {int(f.max() if f.min() >= 0 else f.min())}, "
                               f"the file has {len(v)} vertices")
    return v, f


def _check_gltf(path: Path) -> None:
    """Refuse a .gltf/.glb that is not one before trimesh trips over it with an AttributeError."""
    import json

    suffix = path.suffix.lower()
    if suffix == ".glb":
        with open(path, "rb") as f:
            head = f.read(12)
        if head[:4] != b"glTF":
            raise InputError(path, f"not a binary glTF file (it is {file_kind(path)})")
    elif suffix == ".gltf":
        try:
            doc = json.loads(path.read_bytes())
        except (ValueError, UnicodeDecodeError) as e:
            raise InputError(path, f"not a glTF file: not JSON ({e})") from e
        if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict):
            raise InputError(path, "not a glTF file: no 'asset' object (a glTF 2.0 file is a JSON object "
                                   "with asset, meshes, accessors and buffers)")
        for key in ("meshes", "accessors", "buffers", "bufferViews", "nodes", "scenes"):
            if key in doc and not isinstance(doc[key], list):
                raise InputError(path, f"corrupt glTF file: '{key}' must be a list")


def _edges(faces: np.ndarray) -> set:
    """Undirected boundary edges of polygons (F, n) as a set of (i, j) with i < j."""
    e = np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)
    e = np.sort(e, axis=1)
    return set(map(tuple, np.unique(e, axis=0).tolist()))


def read_registered_meshes(folder: str | Path, n_vertices: int, quads: np.ndarray):
    """Meshes (S, P, 3) float32 and their paths from a folder of OBJ/PLY files in one topology.

    The first file must be in the body model's topology (n_vertices, and every edge of `quads`,
    triangulated or not); every other file must have exactly the first file's vertex count and
    face list. The first file that does not is named in the error.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if len(files) < 2:
        raise InputError(folder, f"need at least two .obj/.ply meshes, found {len(files)}")
    v0, f0 = read_mesh(files[0])
    if len(v0) != n_vertices:
        raise InputError(files[0], f"has {len(v0)} vertices; meshes must be registered to the "
                                   f"MakeHuman body topology ({n_vertices} vertices, same order) so "
                                   f"the rig carries over")
    missing = _edges(quads) - _edges(f0)
    if missing:
        raise InputError(files[0], f"{n_vertices} vertices but not the MakeHuman body faces "
                                   f"({len(missing)} of its edges are absent)")
    out = np.empty((len(files), n_vertices, 3), dtype=np.float32)
    out[0] = v0
    for s, path in enumerate(files[1:], start=1):
        v, f = read_mesh(path)
        if len(v) != n_vertices:
            raise InputError(path, f"has {len(v)} vertices, {files[0].name} has {n_vertices}: "
                                   f"all meshes must share one topology")
        if f.shape != f0.shape or not np.array_equal(f, f0):
            raise InputError(path, f"its face list differs from {files[0].name}'s: "
                                   f"all meshes must share one topology")
        out[s] = v
    return out, files


def write_obj(path: str | Path, vertices: np.ndarray, faces: np.ndarray, header: str = "") -> Path:
    """Write a mesh as OBJ (metres, model frame), faces (F, 3) or (F, 4), atomically."""
    buf = io.StringIO()
    for line in header.splitlines():
        buf.write(f"# {line}\n")
    np.savetxt(buf, np.asarray(vertices, dtype=np.float64), fmt="v %.6f %.6f %.6f")
    np.savetxt(buf, np.asarray(faces, dtype=np.int64) + 1, fmt="f" + " %d" * faces.shape[1])
    return write_text_atomic(path, buf.getvalue())
