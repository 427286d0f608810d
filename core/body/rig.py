"""MakeHuman rig files: bone tree, joint definitions, skin weights, bone rest frames.

The default is the `cmu_mb` rig (`rigs/standard/rig.cmu_mb.json`), the tracker's skeleton; the
other rigs of the same asset folder (core/body/rigs.py lists them) are read by the same functions.
A rig file places each bone's head and tail at the centre of a joint helper cube ("CUBE": mean of
the 8 vertices of group `joint-*`), at the mean of listed mesh vertices ("MEAN"), at one vertex
("VERTEX"), or at x, y, z taken from three vertices ("XYZ", model frame). The weights file maps
bone -> [[vertex, weight], ...] over all 19158 vertices of the base mesh; the body keeps vertices
0..P-1 and rows are renormalised to sum to 1.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import InputError

RIG_FILE = "rigs/standard/rig.cmu_mb.json"
WEIGHTS_FILE = "rigs/standard/weights.cmu_mb.json"


@dataclass(frozen=True)
class PointDef:
    """Where a head or tail sits: the centre of helper cube `cube`, or the mean of `vertices`, or
    (xyz True) x of vertices[0], y of vertices[1] and z of vertices[2]; plus `offset` (3,) metres
    in the model frame (the rig file's "offset", e.g. a tail 8 cm above the head's cube)."""

    cube: str | None
    vertices: tuple[int, ...] = ()
    xyz: bool = False
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RigDefinition:
    """The rig as read from the files, bones in parent-before-child order.

    bone_names: B names; parents: (B,) int, -1 for the root; roll: (B,) radians (Blender's roll);
    heads/tails: B point definitions each.
    """

    bone_names: tuple[str, ...]
    parents: np.ndarray
    roll: np.ndarray
    heads: tuple[PointDef, ...]
    tails: tuple[PointDef, ...]


def _point(d: dict, where: str) -> PointDef:
    if "offset" in d:
        try:
            offset = tuple(float(x) for x in d["offset"])
        except (TypeError, ValueError):
            offset = ()
        if len(offset) != 3:
            raise InputError(where, f"offset must be three numbers, got {d['offset']!r}")
        return replace(_point({k: v for k, v in d.items() if k != "offset"}, where), offset=offset)
    if d.get("strategy") == "CUBE":
        return PointDef(cube=d["cube_name"])
    if d.get("strategy") == "MEAN":
        return PointDef(cube=None, vertices=tuple(int(i) for i in d["vertex_indices"]))
    if d.get("strategy") == "VERTEX":
        return PointDef(cube=None, vertices=(int(d["vertex_index"]),))
    if d.get("strategy") == "XYZ" and len(d.get("vertex_indices", ())) == 3:
        return PointDef(cube=None, vertices=tuple(int(i) for i in d["vertex_indices"]), xyz=True)
    raise InputError(where, f"unsupported joint strategy {d.get('strategy')!r}")


def load_rig(root: Path, rig_file: str = RIG_FILE, single_root: bool = True) -> RigDefinition:
    """Read a rig (default `cmu_mb`) from the MakeHuman asset folder `root`; `rig_file` is relative
    to it. Newer files wrap the bones in {"bones": {...}}. With single_root False several roots are
    allowed (the Rigify meta-rig's helper bones), each followed by its subtree, in file order."""
    path = Path(root) / rig_file
    try:
        raw = json.loads(path.read_text())
        if isinstance(raw.get("bones"), dict) and "head" not in raw["bones"]:
            raw = raw["bones"]
    except (OSError, ValueError, AttributeError) as e:
        raise InputError(path, f"cannot read the rig: {e}") from e
    children: dict[str, list[str]] = {}
    roots = []
    for name, bone in raw.items():
        parent = bone.get("parent") or ""
        if parent:
            children.setdefault(parent, []).append(name)
        else:
            roots.append(name)
    if not roots or (single_root and len(roots) != 1):
        raise InputError(path, f"expected one root bone, found {roots}")
    order: list[str] = []
    stack = list(reversed(roots))
    while stack:  # depth first, children in file order: parents always precede children
        name = stack.pop()
        order.append(name)
        stack.extend(reversed(children.get(name, [])))
    if len(order) != len(raw):
        raise InputError(path, "the bone tree is not connected")
    index = {n: i for i, n in enumerate(order)}
    parents = np.array([index[raw[n]["parent"]] if raw[n].get("parent") else -1 for n in order],
                       dtype=np.int32)
    return RigDefinition(
        bone_names=tuple(order),
        parents=parents,
        roll=np.array([float(raw[n].get("roll", 0.0)) for n in order]),
        heads=tuple(_point(raw[n]["head"], f"{path} [{n}.head]") for n in order),
        tails=tuple(_point(raw[n]["tail"], f"{path} [{n}.tail]") for n in order),
    )


def load_skin_weights(root: Path, bone_names: tuple[str, ...], n_vertices: int,
                      weights_file: str = WEIGHTS_FILE,
                      merge: dict[str, str] | None = None) -> sp.csr_matrix:
    """Skin weights (n_vertices, B) as CSR, rows summing to 1 (vertices beyond n_vertices dropped).

    merge: {group in the file: bone} adds a group's weights to a bone (the Rigify meta-rig's file
    holds groups of bones that only Rigify's generated rig has); other groups without a bone are
    ignored."""
    path = Path(root) / weights_file
    try:
        table = json.loads(path.read_text())["weights"]
    except (OSError, ValueError, KeyError) as e:
        raise InputError(path, f"cannot read the skin weights: {e}") from e
    sources: dict[str, list[str]] = {name: [name] for name in bone_names}
    for group, bone in (merge or {}).items():
        sources[bone].append(group)
    rows, cols, vals = [], [], []
    for b, name in enumerate(bone_names):
        pairs = np.concatenate([np.asarray(table.get(g, []), dtype=np.float64).reshape(-1, 2)
                                for g in sources[name]])
        keep = pairs[:, 0] < n_vertices
        rows.append(pairs[keep, 0].astype(np.int64))
        cols.append(np.full(int(keep.sum()), b))
        vals.append(pairs[keep, 1])
    w = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_vertices, len(bone_names)))
    total = np.asarray(w.sum(axis=1)).ravel()
    if np.any(total <= 0):
        raise InputError(path, f"{int((total <= 0).sum())} body vertices have no skin weight")
    w.sum_duplicates()
    return sp.csr_matrix(sp.diags(1.0 / total) @ w)


def bone_frame(head: np.ndarray, tail: np.ndarray, roll: float) -> np.ndarray:
    """Rest frame (3, 3) of a bone as Blender builds it: columns are the bone's local x, y, z axes.

    y points from head to tail; x and z follow Blender's `vec_roll_to_mat3` (the shortest rotation
    taking +Y to the bone direction, then `roll` radians about the bone), so the rig we build in
    Blender has exactly these axes.
    """
    nor = np.asarray(tail, float) - np.asarray(head, float)
    length = np.linalg.norm(nor)
    if length <= 0:
        raise ValueError("bone of zero length")
    x, y, z = nor / length
    theta = 1.0 + y
    theta_alt = x * x + z * z
    if theta > 6.1e-3 or theta_alt > 2.5e-4 ** 2:
        if theta <= 6.1e-3:  # close to -Y: Blender's series expansion of 1 + y
            theta = theta_alt * 0.5 + theta_alt * theta_alt * 0.125
        b = np.array([[1 - x * x / theta, x, -x * z / theta],
                      [-x, y, -z],
                      [-x * z / theta, z, 1 - z * z / theta]])
    else:
        b = np.diag([-1.0, -1.0, 1.0])
    return rotation_about(np.array([x, y, z]), roll) @ b


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) of `angle` radians about the unit vector `axis` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
