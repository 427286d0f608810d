"""Build a body model: from the sampled MakeHuman corpus, or from a folder of registered meshes.

From the corpus: shape space of the S bodies (seed eqs. 1-3); a sparse joint regressor fitted so
that each bone head and tail (a joint helper cube's centre, or a mean of vertices, as the rig file
says) is a weighted mean of nearby body vertices; the cmu_mb skin weights; the DOF table.
From registered meshes: the meshes must be in the MakeHuman body topology (same vertex order), so
the rig of the default model (regressor, weights, faces) carries over; only the shape space and
the bone frames are new.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .dofs import build_dofs
from .model import BodyModel, load_model
from .rig import RigDefinition, bone_frame, load_rig, load_skin_weights
from .shape_space import ShapeSpace, build_shape_space

REGRESSOR_NEIGHBOURS = 128


def rig_targets(rig: RigDefinition, body: np.ndarray, helpers: np.ndarray, helper_names) -> np.ndarray:
    """Exact head then tail positions (S, 2B, 3) per sample from the rig's definitions."""
    col = {n: i for i, n in enumerate(helper_names)}
    out = []
    for d in rig.heads + rig.tails:
        if d.cube is not None:
            out.append(helpers[:, col[d.cube]])
        else:
            out.append(body[:, list(d.vertices)].mean(axis=1))
    return np.stack(out, axis=1).astype(np.float64)


def fit_regressor(body: np.ndarray, targets: np.ndarray, defs, k: int = REGRESSOR_NEIGHBOURS,
                  ridge: float = 1e-6) -> sp.csr_matrix:
    """Sparse regressor (K, P) with rows summing to 1, so point_k ~ sum_i r_ki v_i on every sample.

    body: (S, P, 3) meshes; targets: (S, K, 3) points; defs: K `PointDef`s. A point defined as a
    mean of body vertices gets exactly that row. A helper-cube point (the cube is not part of the
    body) uses the k body vertices nearest to its mean position, with weights from ridge least
    squares under sum(r) = 1 (which makes the regressor commute with translations). With 128
    neighbours the held-out error is about 1 mm (see tests/test_build_model.py).
    """
    mean_body = body.mean(axis=0)
    _, nn = cKDTree(mean_body).query(targets.mean(axis=0), k=k)
    rows, cols, vals = [], [], []
    for j, (idx, d) in enumerate(zip(nn, defs)):
        if d.cube is None:
            idx = np.asarray(d.vertices)
            r = np.full(len(idx), 1.0 / len(idx))
        else:
            V = body[:, idx].astype(np.float64).transpose(0, 2, 1).reshape(-1, k)   # (3S, k)
            y = targets[:, j].reshape(-1)
            # Centre on the first vertex so the sum-to-one constraint becomes unconstrained LS.
            base = V[:, :1]
            Vc = V[:, 1:] - base
            yc = y - base[:, 0]
            gram = Vc.T @ Vc
            lam = ridge * np.trace(gram) / max(1, k - 1)
            r_rest = np.linalg.solve(gram + lam * np.eye(k - 1), Vc.T @ yc)
            r = np.concatenate([[1.0 - r_rest.sum()], r_rest])
        rows += [j] * len(idx)
        cols += list(idx)
        vals += list(r)
    return sp.csr_matrix((vals, (rows, cols)), shape=(targets.shape[1], body.shape[1]))


def mean_frames(rig_roll: np.ndarray, heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """Rest frames (B, 3, 3) from heads, tails and rolls, as Blender would build the bones."""
    return np.stack([bone_frame(h, t, r) for h, t, r in zip(heads, tails, rig_roll)])


def _assemble(space: ShapeSpace, base, rig, regressor, weights, provenance) -> BodyModel:
    B = len(rig.bone_names)
    joints = np.asarray(regressor @ space.mean)
    heads, tails = joints[:B], joints[B:]
    frames = mean_frames(rig.roll, heads, tails)
    dofs = build_dofs(rig.bone_names, rig.parents, frames, heads, tails)
    return BodyModel(
        mean=space.mean, basis=space.basis, variances=space.variances, explained=space.explained,
        triangles=base["triangles"], quads=base["quads"], uvs=base["uvs"],
        bone_names=rig.bone_names, parents=rig.parents, roll=rig.roll, frames=frames,
        regressor=regressor, weights=weights, dofs=dofs, provenance=provenance)


def build_from_makehuman(samples: int = 1000, seed: int = 0, components: int | None = None,
                         target: float = 0.99, max_components: int = 40, log=print) -> BodyModel:
    """Sample `samples` bodies from the MakeHuman assets and build the model."""
    from . import makehuman

    t0 = time.perf_counter()
    root = makehuman.asset_root()
    sampler = makehuman.BodySampler(root)
    corpus = sampler.corpus(samples, seed)
    log(f"sampled {samples} bodies in {time.perf_counter() - t0:.1f} s")
    t1 = time.perf_counter()
    space = build_shape_space(corpus.body, components, target, max_components)
    log(f"shape space: {len(space.variances)} components, "
        f"{100 * space.explained[len(space.variances) - 1]:.2f}% of the variance "
        f"({time.perf_counter() - t1:.1f} s)")
    rig = load_rig(root)
    targets = rig_targets(rig, corpus.body, corpus.joints, corpus.joint_names)
    regressor = fit_regressor(corpus.body, targets, rig.heads + rig.tails)
    P = corpus.body.shape[1]
    weights = load_skin_weights(root, rig.bone_names, P)
    base = sampler.mesh
    uvs = base.uvs if base.uvs is not None else np.zeros((0, 4, 2), np.float32)
    provenance = {
        "source": "makehuman",
        "assets": "anny==0.6.2 anny/data/mpfb2 (MakeHuman, CC0)",
        "rig": "cmu_mb",
        "samples": samples, "seed": seed, "components": len(space.variances),
        "explained_variance": float(space.explained[len(space.variances) - 1]),
        "target_explained_variance": target,
        "parameters": list(corpus.param_names),
    }
    model = _assemble(space, {"triangles": base.triangles, "quads": base.quads, "uvs": uvs},
                      rig, regressor, weights, provenance)
    log(f"model built in {time.perf_counter() - t0:.1f} s")
    return model


def build_from_meshes(folder: str | Path, components: int | None = None, target: float = 0.99,
                      max_components: int = 40, rig_model: BodyModel | None = None, log=print) -> BodyModel:
    """Shape space of the user's registered meshes (OBJ or PLY, MakeHuman body topology)."""
    from ..io.mesh import read_registered_meshes

    folder = Path(folder)
    t0 = time.perf_counter()
    rig_model = rig_model or load_model()
    meshes, files = read_registered_meshes(folder, rig_model.n_vertices, rig_model.quads)
    log(f"read {len(files)} meshes in {time.perf_counter() - t0:.1f} s")
    space = build_shape_space(meshes, components, target, max_components)
    rig = RigDefinition(bone_names=rig_model.bone_names, parents=rig_model.parents,
                        roll=rig_model.roll, heads=(), tails=())
    provenance = {
        "source": f"meshes:{folder.name}",
        "meshes": [f.name for f in files],
        "rig": "cmu_mb (regressor and skin weights of the default model)",
        "samples": len(files), "components": len(space.variances),
        "explained_variance": float(space.explained[len(space.variances) - 1]),
        "target_explained_variance": target,
    }
    base = {"triangles": rig_model.triangles, "quads": rig_model.quads, "uvs": rig_model.uvs}
    return _assemble(space, base, rig, rig_model.regressor, rig_model.weights, provenance)
