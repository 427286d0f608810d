"""The statistical body model: shape space, skeleton that follows the shape, skinning.

    rest(phi)      = mean + sum_i phi_i Phi_i                      (P, 3) metres
    joints(phi)    = regressor @ rest(phi) = J_mean + J_basis phi   heads and tails (B, 3) each
    posed(phi,chi) = Theta_chi(p)[rest(phi)(p)]                     linear blend skinning

The model file is a `.npz` without pickled objects; see `save_model` / `load_model` and
docs/design.md ("The model file") for its arrays.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..io.files import NUMPY_FILE_ERRORS, atomic_path, file_kind
from .kinematics import DofSet, Kinematics, ancestors_matrix, forward_kinematics
from .skinning import blend_transforms, skin_basis, skin_directions, skin_points

FORMAT_NAME = "scan_to_rig.body_model"
FORMAT_VERSION = 1
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "data" / "body_model.npz"


@dataclass(frozen=True)
class Posed:
    """One posed body. vertices (N, 3) metres; A (N, 3, 3), a (N, 3) the blended skinning
    transforms of those vertices; kin the skeleton's transforms and spatial twists; rest (N, 3)
    the shaped rest positions; index (N,) the model vertices they are (None: all)."""

    vertices: np.ndarray
    A: np.ndarray
    a: np.ndarray
    kin: Kinematics
    rest: np.ndarray
    index: np.ndarray | None


@dataclass(frozen=True)
class BodyModel:
    """Arrays of the model (P vertices, R components, B bones, D rotational DOFs).

    mean (P, 3) and basis (R, P, 3) in metres, variances (R,) in m^2 (eigenvalues of C), explained
    (K,) cumulative explained-variance fractions; triangles (F, 3), quads (Q, 4), uvs (Q, 4, 2) or
    (0, 4, 2); bone_names (B,), parents (B,), roll (B,) Blender bone roll (rad), frames (B, 3, 3)
    rest bone frames of the mean body whose columns are the DOF axes; regressor (2B, P) sparse rows
    giving heads then tails as weighted means of vertices; weights (P, B) sparse skin weights whose
    rows sum to 1; dofs the rotational DOFs and limits; provenance a JSON-able dict.
    """

    mean: np.ndarray
    basis: np.ndarray
    variances: np.ndarray
    explained: np.ndarray
    triangles: np.ndarray
    quads: np.ndarray
    uvs: np.ndarray
    bone_names: tuple[str, ...]
    parents: np.ndarray
    roll: np.ndarray
    frames: np.ndarray
    regressor: sp.csr_matrix
    weights: sp.csr_matrix
    dofs: DofSet
    provenance: dict
    # Derived once at construction (not stored in the file):
    joint_mean: np.ndarray = field(init=False, repr=False)    # (2B, 3)
    joint_basis: np.ndarray = field(init=False, repr=False)   # (2B, 3, R)
    ancestors: np.ndarray = field(init=False, repr=False)     # (B, B)

    def __post_init__(self):
        R = len(self.variances)
        object.__setattr__(self, "joint_mean", np.asarray(self.regressor @ self.mean))
        jb = np.asarray(self.regressor @ self.basis.transpose(1, 0, 2).reshape(self.n_vertices, 3 * R))
        object.__setattr__(self, "joint_basis", jb.reshape(-1, R, 3).transpose(0, 2, 1).copy())
        object.__setattr__(self, "ancestors", ancestors_matrix(self.parents))

    # --- sizes -----------------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return self.mean.shape[0]

    @property
    def n_components(self) -> int:
        return len(self.variances)

    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    def bone_index(self, name: str) -> int:
        return self.bone_names.index(name)

    # --- shape -----------------------------------------------------------------------------
    def _shape(self, shape) -> np.ndarray:
        if shape is None:
            return np.zeros(self.n_components)
        shape = np.asarray(shape, dtype=np.float64)
        if shape.shape != (self.n_components,):
            raise ValueError(f"shape has {shape.shape}, the model has {self.n_components} components")
        return shape

    def rest_vertices(self, shape=None, index=None) -> np.ndarray:
        """Shaped rest-pose vertices (N, 3) metres, all or those of `index`."""
        shape = self._shape(shape)
        if index is None:
            return self.mean + np.tensordot(shape, self.basis, axes=1)
        return self.mean[index] + np.tensordot(shape, self.basis[:, index], axes=1)

    def project(self, mesh) -> np.ndarray:
        """Least-squares shape coefficients phi (R,) of a rest mesh (P, 3) in the model's topology."""
        d = np.asarray(mesh, dtype=np.float64) - self.mean
        return np.tensordot(self.basis, d, axes=([1, 2], [0, 1]))

    def joints(self, shape=None) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose bone heads (B, 3) and tails (B, 3) of the shaped body, metres."""
        j = self.joint_mean + self.joint_basis @ self._shape(shape)
        return j[: self.n_bones], j[self.n_bones:]

    def height(self, shape=None) -> float:
        """Standing height (m) of the rest mesh: top of the head minus the lowest point (Z up)."""
        z = self.rest_vertices(shape)[:, 2]
        return float(z.max() - z.min())

    # --- pose ------------------------------------------------------------------------------
    def zero_pose(self) -> np.ndarray:
        """The rest pose chi_0: zero translation and angles, (3 + D,)."""
        return np.zeros(self.dofs.size)

    def kinematics(self, shape, pose) -> Kinematics:
        heads, _ = self.joints(shape)
        return forward_kinematics(self.parents, heads, self.dofs, pose)

    def pose(self, shape, pose, index=None) -> Posed:
        """Pose the shaped body with linear blend skinning (seed eq. 4); `index` picks vertices."""
        shape = self._shape(shape)
        kin = self.kinematics(shape, pose)
        w = self.weights if index is None else self.weights[index]
        A, a = blend_transforms(w, kin.R, kin.t)
        rest = self.rest_vertices(shape, index)
        return Posed(skin_points(A, a, rest), A, a, kin, rest,
                     None if index is None else np.asarray(index))

    def pose_mesh(self, rest: np.ndarray, pose) -> Posed:
        """Pose any rest mesh (P, 3) in the model's topology (e.g. a held-out body that is not in
        the shape space): joints from the regressor on that mesh, then the same skinning."""
        rest = np.asarray(rest, dtype=np.float64)
        if rest.shape != (self.n_vertices, 3):
            raise ValueError(f"rest mesh has shape {rest.shape}, expected ({self.n_vertices}, 3)")
        heads = np.asarray(self.regressor[: self.n_bones] @ rest)
        kin = forward_kinematics(self.parents, heads, self.dofs, pose)
        A, a = blend_transforms(self.weights, kin.R, kin.t)
        return Posed(skin_points(A, a, rest), A, a, kin, rest, None)

    def posed_joints(self, shape, pose) -> np.ndarray:
        """Posed bone heads (B, 3), metres: each head moves with its parent's transform."""
        heads, _ = self.joints(shape)
        kin = self.kinematics(shape, pose)
        # A bone turns about its own head, so its head moves like any point of the bone itself.
        return np.einsum("bij,bj->bi", kin.R, heads) + kin.t

    def posed_basis(self, posed: Posed) -> np.ndarray:
        """Skinned eigenvectors Phi_chi (R, N, 3) of the vertices of `posed` (seed eq. 6)."""
        basis = self.basis if posed.index is None else self.basis[:, posed.index]
        return skin_basis(posed.A, basis)

    def posed_directions(self, posed: Posed, directions: np.ndarray) -> np.ndarray:
        """Rest directions (N, 3) of the vertices of `posed`, rotated (seed eq. 5)."""
        return skin_directions(posed.A, directions)

    def summary(self) -> dict:
        """What `python -m core info` prints."""
        prov = self.provenance
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "vertices": self.n_vertices,
            "faces": int(len(self.quads) or len(self.triangles)),
            "triangles": int(len(self.triangles)),
            "components": self.n_components,
            "explained_variance": [round(float(x), 6) for x in self.explained[: self.n_components]],
            "joints": list(self.bone_names),
            "dofs": int(self.dofs.size),
            "dof_layout": ["translation_x", "translation_y", "translation_z"]
                          + [f"{self.bone_names[b]}.{'xyz'[a]}" for b, a in zip(self.dofs.bone, self.dofs.axis)],
            "mean_height_m": round(self.height(), 4),
            "source": prov.get("source"),
            "provenance": prov,
        }


# --- file format ---------------------------------------------------------------------------

# name -> (dtype kind(s), ndim). Shapes are cross-checked in `_check_shapes`.
_SCHEMA = {
    "format_name": ("U", 0), "format_version": ("iu", 0), "provenance": ("U", 0),
    "mean": ("f", 2), "basis": ("f", 3), "variances": ("f", 1), "explained": ("f", 1),
    "triangles": ("iu", 2), "quads": ("iu", 2), "uvs": ("f", 3),
    "bone_names": ("U", 1), "parents": ("i", 1), "roll": ("f", 1), "frames": ("f", 3),
    "regressor_data": ("f", 1), "regressor_indices": ("iu", 1), "regressor_indptr": ("iu", 1),
    "weights_data": ("f", 1), "weights_indices": ("iu", 1), "weights_indptr": ("iu", 1),
    "dof_bone": ("iu", 1), "dof_axis": ("iu", 1), "dof_axes": ("f", 2), "dof_lower": ("f", 1),
    "dof_upper": ("f", 1),
}


def save_model(model: BodyModel, path: str | Path) -> Path:
    """Write the model as a compressed `.npz` (no pickle), atomically."""
    arrays = {
        "format_name": np.array(FORMAT_NAME), "format_version": np.array(FORMAT_VERSION),
        "provenance": np.array(json.dumps(model.provenance, sort_keys=True)),
        "mean": model.mean.astype(np.float64), "basis": model.basis.astype(np.float32),
        "variances": model.variances.astype(np.float64), "explained": model.explained.astype(np.float64),
        "triangles": model.triangles.astype(np.int32), "quads": model.quads.astype(np.int32),
        "uvs": model.uvs.astype(np.float32), "bone_names": np.array(model.bone_names),
        "parents": model.parents.astype(np.int32), "roll": model.roll.astype(np.float64),
        "frames": model.frames.astype(np.float64),
        "regressor_data": model.regressor.data, "regressor_indices": model.regressor.indices,
        "regressor_indptr": model.regressor.indptr,
        "weights_data": model.weights.data.astype(np.float32),
        "weights_indices": model.weights.indices, "weights_indptr": model.weights.indptr,
        "dof_bone": model.dofs.bone.astype(np.int32), "dof_axis": model.dofs.axis.astype(np.int8),
        "dof_axes": model.dofs.axes.astype(np.float64),
        "dof_lower": model.dofs.lower, "dof_upper": model.dofs.upper,
    }
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:  # a file object stops savez from appending another ".npz"
            np.savez_compressed(f, **arrays)
    return Path(path)


def _bad(path, problem):
    return InputError(path, f"not a usable body model: {problem}")


def _check_shapes(path, a: dict) -> None:
    P = a["mean"].shape[0]
    R = a["variances"].shape[0]
    B = a["bone_names"].shape[0]
    D = a["dof_bone"].shape[0]
    expect = {
        "mean": (P, 3), "basis": (R, P, 3), "frames": (B, 3, 3), "parents": (B,), "roll": (B,),
        "dof_axis": (D,), "dof_axes": (D, 3), "dof_lower": (D,), "dof_upper": (D,),
        "regressor_indptr": (2 * B + 1,), "weights_indptr": (P + 1,),
    }
    for name, shape in expect.items():
        if a[name].shape != shape:
            raise _bad(path, f"array '{name}' has shape {a[name].shape}, expected {shape}")
    if a["triangles"].shape[1:] != (3,) or a["quads"].shape[1:] != (4,):
        raise _bad(path, "faces must be (F, 3) triangles and (Q, 4) quads")
    for faces in ("triangles", "quads"):
        f = a[faces]
        if f.size and (f.min() < 0 or f.max() >= P):
            raise _bad(path, f"'{faces}' index vertices outside 0..{P - 1}")
    if a["explained"].shape[0] < R:
        raise _bad(path, "fewer explained-variance entries than components")
    if not np.all((a["parents"] >= -1) & (a["parents"] < np.arange(B))):
        raise _bad(path, "bones are not in parent-before-child order")
    if D and (a["dof_bone"].max() >= B or np.any(np.diff(a["dof_bone"]) < 0) or a["dof_axis"].max() > 2):
        raise _bad(path, "DOF table does not fit the bones")
    for name in a:
        if a[name].dtype.kind == "f" and not np.all(np.isfinite(a[name])):
            raise _bad(path, f"array '{name}' holds NaN or infinite values")


def load_model(path: str | Path | None = None) -> BodyModel:
    """Read and validate a model file (default: the shipped model). Never unpickles."""
    path = Path(path) if path is not None else DEFAULT_MODEL
    if not path.is_file():
        hint = " (build it with `python -m core build-model --out FILE.npz`)" if path == DEFAULT_MODEL else ""
        raise InputError(path, f"model file not found{hint}")
    with open(path, "rb") as f:
        magic = f.read(4)
    if not magic.startswith(b"PK"):
        raise _bad(path, f"cannot read it as .npz: not a zip archive (it is {file_kind(path)})")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "format_name" in files and str(z["format_name"]) != FORMAT_NAME:
                raise _bad(path, f"format is {str(z['format_name'])[:80]!r}, expected {FORMAT_NAME!r}")
            # the version before the arrays: another version may well have other arrays
            if "format_version" in files:
                version = z["format_version"]
                if version.shape != () or version.dtype.kind not in "iu":
                    raise _bad(path, f"'format_version' must be one integer, got {version.dtype} {version.shape}")
                if int(version) != FORMAT_VERSION:
                    raise _bad(path, f"format version {int(version)}, this program reads version {FORMAT_VERSION}")
            missing = sorted(set(_SCHEMA) - files)
            if missing:
                raise _bad(path, f"missing arrays {missing}")
            a = {k: z[k] for k in _SCHEMA}
    except InputError:
        raise
    except ValueError as e:
        if "pickle" in str(e).lower() or "object" in str(e).lower():
            raise _bad(path, "holds Python objects (pickled data); refusing to unpickle") from e
        raise _bad(path, f"cannot read it as .npz: truncated or corrupt ({type(e).__name__}: {e})") from e
    except NUMPY_FILE_ERRORS as e:
        raise _bad(path, f"cannot read it as .npz: truncated or corrupt ({type(e).__name__}: {e})") from e
    for name, (kinds, ndim) in _SCHEMA.items():
        if a[name].dtype.kind not in kinds or a[name].ndim != ndim:
            raise _bad(path, f"array '{name}' has dtype {a[name].dtype} and {a[name].ndim} dims, "
                             f"expected kind {kinds!r} with {ndim}")
    _check_shapes(path, a)
    P, B = a["mean"].shape[0], a["bone_names"].shape[0]
    try:
        regressor = sp.csr_matrix((a["regressor_data"], a["regressor_indices"], a["regressor_indptr"]),
                                  shape=(2 * B, P))
        weights = sp.csr_matrix((a["weights_data"].astype(np.float64), a["weights_indices"],
                                 a["weights_indptr"]), shape=(P, B))
        regressor.check_format(full_check=True)
        weights.check_format(full_check=True)
        # Stored in float32; renormalise in float64 so every row sums to 1 exactly (rigid root motion).
        total = np.asarray(weights.sum(axis=1)).ravel()
        if np.any(total <= 0):
            raise ValueError(f"{int(np.sum(total <= 0))} vertices have no skin weight")
        weights = sp.csr_matrix(sp.diags(1.0 / total) @ weights)
        provenance = json.loads(str(a["provenance"]))
        if not isinstance(provenance, dict):
            raise ValueError("provenance is not a JSON object")
    except ValueError as e:
        raise _bad(path, f"inconsistent sparse arrays or provenance ({e})") from e
    return BodyModel(
        mean=a["mean"].astype(np.float64), basis=a["basis"].astype(np.float64),
        variances=a["variances"].astype(np.float64), explained=a["explained"].astype(np.float64),
        triangles=a["triangles"].astype(np.int64), quads=a["quads"].astype(np.int64),
        uvs=a["uvs"].astype(np.float32), bone_names=tuple(str(n) for n in a["bone_names"]),
        parents=a["parents"].astype(np.int64), roll=a["roll"].astype(np.float64),
        frames=a["frames"].astype(np.float64), regressor=regressor, weights=weights,
        dofs=DofSet(bone=a["dof_bone"].astype(np.int64), axis=a["dof_axis"].astype(np.int64),
                    axes=a["dof_axes"].astype(np.float64),
                    lower=a["dof_lower"].astype(np.float64), upper=a["dof_upper"].astype(np.float64)),
        provenance=provenance,
    )
