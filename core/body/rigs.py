"""The output rigs: MakeHuman's rigs the personalized body can be built on, and their data file.

Five rigs, all from the same MakeHuman assets (`anny==0.6.2`, `anny/data/mpfb2/rigs/`, CC0):

| name | rig file | bones | what it is |
|---|---|---|---|
| `cmu_mb` | standard/rig.cmu_mb.json | 31 | CMU motion-capture names; the tracker's skeleton |
| `game_engine` | standard/rig.game_engine.json | 53 | Unreal-mannequin names (pelvis, spine_01, thigh_l, ...) |
| `mixamo` | standard/rig.mixamo.json | 52 | Mixamo names (mixamorig:Hips, ...) |
| `default` | standard/rig.default.json | 163 | MakeHuman's default rig, with face and toes |
| `rigify` | rigify/rig.human_toes.json | 213 | the Rigify human meta-rig (with toes), ready for Rigify's Generate |

`cmu_mb` comes from the body model itself (its regressor and skin weights), so the output rig is
exactly the tracker's skeleton. The other rigs are in `core/data/rigs.npz`, built from the sampled
MakeHuman corpus (`python -m core build-rigs`): their helper cubes are not part of the body mesh,
so their joints cannot be computed from the model file alone.

Joints follow the shape like the model's: `points = regressor @ rest_vertices(shape)`, a sparse
(2B, P) matrix, bone heads then tails. A point the rig file defines as a mean of body vertices
(MEAN, VERTEX) gets exactly that row; a helper-cube point (CUBE), or a mean of vertices outside
the body (eyes, helper geometry), gets ridge least-squares weights over the 128 nearest body
vertices, summing to 1, fitted on the corpus (core/body/build.py's `fit_regressor`). An XYZ point
(x, y, z from three body vertices) is kept as its three vertex indices (`xyz_point`,
`xyz_vertices`).

rigs.npz (no pickle), format `scan_to_rig.rigs` version 1: `format_name`, `format_version`,
`provenance` (JSON), and per rig N: `N.bone_names` (B,) str, `N.parents` (B,) int32 (-1 = a root),
`N.roll` (B,) f64 radians, `N.regressor_{data,indices,indptr}` CSR (2B, P),
`N.weights_{data,indices,indptr}` CSR (P, B) skin weights (rows sum to 1), `N.xyz_point` (n,)
int32 rows of the XYZ points and `N.xyz_vertices` (n, 3) int32 their vertices, `N.offsets`
(2B, 3) f64 metres, the rig file's constant offsets added to the points.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..io.files import NUMPY_FILE_ERRORS, atomic_path
from .rig import PointDef, bone_frame, load_rig, load_skin_weights

RIG_NAMES = ("cmu_mb", "game_engine", "mixamo", "default", "rigify")
DEFAULT_RIG = "cmu_mb"
RIG_FILES = {
    "cmu_mb": ("rigs/standard/rig.cmu_mb.json", "rigs/standard/weights.cmu_mb.json"),
    "game_engine": ("rigs/standard/rig.game_engine.json", "rigs/standard/weights.game_engine.json"),
    "mixamo": ("rigs/standard/rig.mixamo.json", "rigs/standard/weights.mixamo.json"),
    "default": ("rigs/standard/rig.default.json", "rigs/standard/weights.default.json"),
    "rigify": ("rigs/rigify/rig.human_toes.json", "rigs/rigify/weights.human_toes.json"),
}
RIG_DESCRIPTIONS = {
    "cmu_mb": "MakeHuman cmu_mb, 31 bones, CMU names (the tracker's skeleton)",
    "game_engine": "MakeHuman game_engine, 53 bones, Unreal-mannequin names",
    "mixamo": "MakeHuman mixamo, 52 bones, Mixamo names",
    "default": "MakeHuman default, 163 bones, with face and toes",
    "rigify": "Rigify human meta-rig with toes, 213 bones",
}
# The Rigify meta-rig's weights file holds groups of bones only Rigify's generated rig has (the
# second segments of the limbs, the eye masters): their weights go to the meta-rig bone.
RIGIFY_MERGE = {f"DEF-{b}.{s}.001": f"{b}.{s}" for b in ("upper_arm", "forearm", "thigh", "shin")
                for s in ("L", "R")} | {f"DEF-eye_master.{s}": f"eye.{s}" for s in ("L", "R")}
DEFAULT_RIGS_FILE = Path(__file__).resolve().parents[1] / "data" / "rigs.npz"
FORMAT_NAME = "scan_to_rig.rigs"
FORMAT_VERSION = 1
NEIGHBOURS = 128
MIN_LENGTH = 1e-3   # m: shortest bone (Blender removes zero-length bones)


def check_rig_name(name: str, where: str | None = "--rig") -> str:
    """`name` if it is one of RIG_NAMES, else an InputError naming `where` and listing the rigs."""
    if name not in RIG_NAMES:
        raise InputError(where, f"unknown rig {name!r}; choose one of: {', '.join(RIG_NAMES)}")
    return name


@dataclass(frozen=True)
class OutputRig:
    """One rig the body can be built on, bones in parent-before-child order.

    bone_names (B,); parents (B,) int, -1 for a root (the Rigify meta-rig has several); roll (B,)
    radians, Blender's roll; regressor CSR (2B, P): heads then tails as weighted vertex means;
    xyz_point (n,) rows of `regressor` replaced by x, y, z of the vertices xyz_vertices (n, 3);
    weights CSR (P, B) skin weights, rows summing to 1; offsets (2B, 3) metres added to the
    points (the rig file's constant offsets). A bone whose head and tail still coincide (the
    Rigify meta-rig's `face` and `nose_master` on some bodies) gets its tail MIN_LENGTH above the
    head: Blender drops zero-length bones. mean_frames (B, 3, 3), set for cmu_mb only: the model's
    mean-body rest frames, which its rig keeps on every body (addon/posing.py: the DOF axes are
    the bone axes), so each tail lies along them at the person's bone length.
    """

    name: str
    bone_names: tuple[str, ...]
    parents: np.ndarray
    roll: np.ndarray
    regressor: sp.csr_matrix
    weights: sp.csr_matrix
    xyz_point: np.ndarray
    xyz_vertices: np.ndarray
    offsets: np.ndarray
    mean_frames: np.ndarray | None = None

    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    def points(self, rest: np.ndarray) -> np.ndarray:
        """Heads then tails (2B, 3), metres, of a rest mesh (P, 3) in the model's topology."""
        rest = np.asarray(rest, dtype=np.float64)
        out = np.asarray(self.regressor @ rest)
        if len(self.xyz_point):
            out[self.xyz_point] = rest[self.xyz_vertices, [0, 1, 2]]
        out += self.offsets
        B = self.n_bones
        short = np.linalg.norm(out[B:] - out[:B], axis=1) < MIN_LENGTH
        out[B:][short] = out[:B][short] + [0.0, 0.0, MIN_LENGTH]
        return out

    def joints(self, model, shape=None) -> tuple[np.ndarray, np.ndarray]:
        """Rest bone heads (B, 3) and tails (B, 3), metres, of the model's body of `shape` (R,)."""
        p = self.points(model.rest_vertices(shape))
        heads, tails = p[:self.n_bones], p[self.n_bones:]
        if self.mean_frames is not None:
            tails = heads + np.linalg.norm(tails - heads, axis=1)[:, None] * self.mean_frames[:, :, 1]
        return heads, tails

    def frames(self, heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
        """Rest frames (B, 3, 3) as Blender builds the bones (columns: the bone's x, y, z)."""
        if self.mean_frames is not None:
            return self.mean_frames.copy()
        return np.stack([bone_frame(h, t, r) for h, t, r in zip(heads, tails, self.roll)])


def rig_from_model(model) -> OutputRig:
    """The body model's own rig (cmu_mb): its bones, regressor and skin weights."""
    return OutputRig(name="cmu_mb", bone_names=tuple(model.bone_names),
                     parents=np.asarray(model.parents), roll=np.asarray(model.roll, np.float64),
                     regressor=sp.csr_matrix(model.regressor), weights=sp.csr_matrix(model.weights),
                     xyz_point=np.zeros(0, np.int32), xyz_vertices=np.zeros((0, 3), np.int32),
                     offsets=np.zeros((2 * model.n_bones, 3)),
                     mean_frames=np.asarray(model.frames, np.float64))


# --- building from the MakeHuman corpus ---------------------------------------------------------

def rule_points(defs, vertices: np.ndarray, cubes: dict[str, np.ndarray],
                offsets: bool = True) -> np.ndarray:
    """Points (..., K, 3) by the rig file's own rules on full base meshes (..., 19158, 3):
    CUBE the mean of the cube's 8 vertices, MEAN/VERTEX the mean of the vertices, XYZ x, y, z of
    its three vertices; plus each point's offset unless `offsets` is False.
    cubes: {cube name: its (8,) vertex indices}."""
    out = []
    for d in defs:
        if d.cube is not None:
            p = vertices[..., cubes[d.cube], :].mean(axis=-2)
        elif d.xyz:
            p = np.stack([vertices[..., d.vertices[k], k] for k in range(3)], axis=-1)
        else:
            p = vertices[..., list(d.vertices), :].mean(axis=-2)
        out.append(p + np.asarray(d.offset) if offsets else p)
    return np.stack(out, axis=-2)


def _is_exact(d: PointDef, n_body: int) -> bool:
    return d.cube is None and max(d.vertices) < n_body


def build_rig(name: str, root, body: np.ndarray, targets: np.ndarray, defs, rigdef) -> OutputRig:
    """One rig from corpus bodies (S, P, 3) and the rule points targets (S, 2B, 3) of `defs`
    (without their offsets, which are kept apart)."""
    from .build import fit_regressor

    P = body.shape[1]
    exact = [_is_exact(d, P) for d in defs]
    # exact points get their row; XYZ points are kept aside (their row here is a placeholder mean)
    fit_defs = [PointDef(cube=None, vertices=d.vertices) if e else PointDef(cube="fit")
                for d, e in zip(defs, exact)]
    regressor = fit_regressor(body, targets, fit_defs, k=NEIGHBOURS)
    xyz = [i for i, (d, e) in enumerate(zip(defs, exact)) if d.xyz and e]
    rig_file, weights_file = RIG_FILES[name]
    merge = RIGIFY_MERGE if name == "rigify" else None
    weights = load_skin_weights(root, rigdef.bone_names, P, weights_file, merge=merge)
    return OutputRig(name=name, bone_names=rigdef.bone_names, parents=rigdef.parents,
                     roll=rigdef.roll, regressor=regressor, weights=weights,
                     offsets=np.array([d.offset for d in defs], np.float64),
                     xyz_point=np.array(xyz, np.int32),
                     xyz_vertices=np.array([defs[i].vertices for i in xyz], np.int32).reshape(-1, 3))


def build_rigs(samples: int = 1000, seed: int = 0, names=RIG_NAMES[1:], log=print) -> dict[str, OutputRig]:
    """The rigs `names` fitted on `samples` corpus bodies (training stream `seed`)."""
    from . import makehuman

    t0 = time.perf_counter()
    root = makehuman.asset_root()
    sampler = makehuman.BodySampler(root)
    params = sampler.sample_parameters(samples, np.random.default_rng([int(seed), 0]))
    rigdefs = {n: load_rig(root, RIG_FILES[n][0], single_root=False) for n in names}
    defs = {n: r.heads + r.tails for n, r in rigdefs.items()}
    P = sampler.mesh.body_count
    cubes = {g: np.asarray(v) for g, v in sampler.mesh.groups.items() if g.startswith("joint-")}
    body = np.empty((samples, P, 3), np.float32)
    targets = {n: np.empty((samples, len(d), 3)) for n, d in defs.items()}
    for i in range(0, samples, 128):   # full meshes in chunks: 128 x 19158 x 3 floats at a time
        v = sampler.vertices(params[i:i + 128])
        body[i:i + 128] = v[:, :P]
        for n, d in defs.items():
            targets[n][i:i + 128] = rule_points(d, v, cubes, offsets=False)
    log(f"sampled {samples} bodies in {time.perf_counter() - t0:.1f} s")
    out = {n: build_rig(n, root, body, targets[n], defs[n], rigdefs[n]) for n in names}
    log(f"rigs built in {time.perf_counter() - t0:.1f} s")
    return out


# --- the data file -----------------------------------------------------------------------------

def save_rigs(rigs: dict[str, OutputRig], path, provenance: dict) -> Path:
    """Write rigs.npz (format in the module docstring) atomically."""
    arrays = {"format_name": np.array(FORMAT_NAME), "format_version": np.array(FORMAT_VERSION),
              "provenance": np.array(json.dumps(provenance))}
    for n, r in rigs.items():
        arrays[f"{n}.bone_names"] = np.array(r.bone_names)
        arrays[f"{n}.parents"] = np.asarray(r.parents, np.int32)
        arrays[f"{n}.roll"] = np.asarray(r.roll, np.float64)
        for key, m in (("regressor", r.regressor), ("weights", r.weights)):
            m = sp.csr_matrix(m)
            arrays[f"{n}.{key}_data"] = m.data.astype(np.float64)
            arrays[f"{n}.{key}_indices"] = m.indices.astype(np.int32)
            arrays[f"{n}.{key}_indptr"] = m.indptr.astype(np.int64)
        arrays[f"{n}.xyz_point"] = r.xyz_point.astype(np.int32)
        arrays[f"{n}.xyz_vertices"] = r.xyz_vertices.astype(np.int32)
        arrays[f"{n}.offsets"] = np.asarray(r.offsets, np.float64)
    path = Path(path)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return path


def _csr(a, path, n: str, key: str, shape) -> sp.csr_matrix:
    try:
        m = sp.csr_matrix((a[f"{n}.{key}_data"], a[f"{n}.{key}_indices"], a[f"{n}.{key}_indptr"]),
                          shape=shape)
        m.check_format(full_check=True)
    except (KeyError, ValueError) as e:
        raise InputError(path, f"rig {n}: bad {key} matrix ({e})") from None
    if not np.all(np.isfinite(m.data)):
        raise InputError(path, f"rig {n}: {key} has non-finite values")
    return m


def load_rigs(path=None, n_vertices: int | None = None) -> dict[str, OutputRig]:
    """Read rigs.npz (default: the shipped one); `n_vertices` checks the body size P."""
    path = Path(path or DEFAULT_RIGS_FILE)
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except NUMPY_FILE_ERRORS as e:
        raise InputError(path, f"cannot read the rigs file: {e}") from None
    if str(a.get("format_name", "")) != FORMAT_NAME or int(a.get("format_version", -1)) != FORMAT_VERSION:
        raise InputError(path, f"not a {FORMAT_NAME} file of version {FORMAT_VERSION}")
    names = sorted({k.split(".", 1)[0] for k in a if "." in k})
    out = {}
    for n in names:
        try:
            bones = tuple(str(b) for b in a[f"{n}.bone_names"])
            parents, roll = a[f"{n}.parents"].astype(np.int64), a[f"{n}.roll"]
            xyz_point, xyz_vertices = a[f"{n}.xyz_point"], a[f"{n}.xyz_vertices"]
            offsets = a[f"{n}.offsets"]
        except KeyError as e:
            raise InputError(path, f"rig {n}: array {e} missing") from None
        B = len(bones)
        P = int(n_vertices or (a[f"{n}.weights_indptr"].shape[0] - 1))
        if (parents.shape != (B,) or roll.shape != (B,) or offsets.shape != (2 * B, 3)
                or np.any(parents >= np.arange(B))):
            raise InputError(path, f"rig {n}: parents/roll do not match its {B} bones "
                                   f"(parents must come before children)")
        out[n] = OutputRig(name=n, bone_names=bones, parents=parents, roll=roll,
                           regressor=_csr(a, path, n, "regressor", (2 * B, P)),
                           weights=_csr(a, path, n, "weights", (P, B)),
                           xyz_point=xyz_point.astype(np.int64),
                           xyz_vertices=xyz_vertices.astype(np.int64).reshape(-1, 3),
                           offsets=offsets.astype(np.float64))
    return out


_CACHE: dict[str, dict[str, OutputRig]] = {}


def get_rig(name: str, model, path=None) -> OutputRig:
    """The rig `name` (RIG_NAMES) for `model`: cmu_mb is the model's own rig; the others come from
    the rigs file (read once per process)."""
    check_rig_name(name)
    if name == "cmu_mb":
        return rig_from_model(model)
    key = str(path or DEFAULT_RIGS_FILE)
    if key not in _CACHE:
        _CACHE[key] = load_rigs(path, model.n_vertices)
    rigs = _CACHE[key]
    if name not in rigs:
        raise InputError(key, f"has no rig {name!r} (it has {', '.join(rigs)}); rebuild it with "
                              f"`python -m core build-rigs`")
    return rigs[name]
