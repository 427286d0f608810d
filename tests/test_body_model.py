"""The shipped body model: shape space (seed eqs. 1-3), joints that follow the shape, LBS (eqs. 4-6)."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.skinning import normalize, vertex_normals
from support import random_pose


def test_basis_is_orthonormal_and_variances_sorted(model):
    Phi = model.basis.reshape(model.n_components, -1)
    assert np.allclose(Phi @ Phi.T, np.eye(model.n_components), atol=1e-5)
    v = model.variances
    assert np.all(v >= 0) and np.all(np.diff(v) <= 0)
    e = model.explained
    assert np.all(np.diff(e) >= -1e-12) and e[-1] == pytest.approx(1.0)


def test_shipped_model_provenance(model):
    prov = model.provenance
    assert prov["source"] == "makehuman" and prov["samples"] == 2000 and prov["components"] == 20
    assert prov["explained_variance"] == pytest.approx(model.explained[19])
    assert model.explained[19] > 0.99


def test_model_summary_keys(model):
    s = model.summary()
    for key in ("vertices", "faces", "components", "explained_variance", "joints", "dofs", "source"):
        assert key in s
    assert s["vertices"] == 13380 and len(s["joints"]) == 31 and s["source"] == "makehuman"
    assert s["dofs"] == 60


def test_zero_pose_gives_rest_mesh(model, rng):
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    posed = model.pose(shape, model.zero_pose())
    assert np.allclose(posed.vertices, model.rest_vertices(shape), atol=1e-12)


def _root_only(model, rng):
    pose = model.zero_pose()
    pose[:3] = rng.normal(size=3)
    hips = np.flatnonzero(model.dofs.bone == model.bone_index("Hips")) + 3
    pose[hips] = rng.uniform(-2, 2, size=len(hips))
    return pose


def test_root_motion_moves_every_vertex_rigidly(model, rng):
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    rest = model.rest_vertices(shape)
    posed = model.pose(shape, _root_only(model, rng)).vertices
    # One rigid transform explains all vertices (Kabsch), to numerical precision.
    a, b = rest - rest.mean(0), posed - posed.mean(0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    Rk = (U @ Vt).T
    assert np.allclose(a @ Rk.T, b, atol=1e-9)
    assert np.linalg.det(Rk) == pytest.approx(1.0)


def test_directions_are_rotated_never_translated(model, rng):
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    idx = rng.choice(model.n_vertices, 500, replace=False)
    normals = vertex_normals(model.rest_vertices(shape), model.triangles)[idx]
    # Pure translation: directions and eigenvectors must not change at all.
    pose = model.zero_pose()
    pose[:3] = (0.5, -2.0, 1.0)
    moved = model.pose(shape, pose, idx)
    assert np.allclose(model.posed_directions(moved, normals), normals)
    assert np.allclose(model.posed_basis(moved), model.basis[:, idx])
    # Root rotation: they turn with the body's rotation and nothing else.
    pose = _root_only(model, rng)
    posed = model.pose(shape, pose, idx)
    Rroot = posed.kin.R[model.bone_index("Hips")]
    assert np.allclose(model.posed_directions(posed, normals), normals @ Rroot.T)
    assert np.allclose(model.posed_basis(posed), model.basis[:, idx] @ Rroot.T)


def test_posed_normals_stay_unit_length(model, rng):
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    posed = model.pose(shape, random_pose(model, rng))
    n = vertex_normals(posed.vertices, model.triangles)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    rest_n = vertex_normals(model.rest_vertices(shape), model.triangles)
    skinned = normalize(model.posed_directions(posed, rest_n))
    assert np.allclose(np.linalg.norm(skinned, axis=1), 1.0)
    # skinned rest normals agree with the posed mesh's own normals for most vertices
    assert np.median(np.sum(skinned * n, axis=1)) > 0.98


def test_pose_derivative_of_posed_points_matches_finite_differences(model, rng):
    """d M(p) / d theta_k = omega'_k x (sum_{b below k} w_pb g_b p - W q'_k), checked per DOF."""
    shape = rng.normal(size=model.n_components) * np.sqrt(model.variances)
    pose = random_pose(model, rng)
    idx = rng.choice(model.n_vertices, 300, replace=False)
    posed = model.pose(shape, pose, idx)
    w = model.weights[idx].toarray()                                   # (N, B)
    kin = posed.kin
    gx = np.einsum("bij,nj->nbi", kin.R, posed.rest) + kin.t           # each bone's transform of p
    below = model.ancestors                                            # [b, k]: k is b or above b
    h = 1e-6
    for k in range(3, model.dofs.size):
        j = model.dofs.bone[k - 3]
        sel = w * below[:, j]                                          # weights of bones below j
        Y = np.einsum("nb,nbi->ni", sel, gx)
        analytic = np.cross(kin.omega[k - 3], Y - sel.sum(1, keepdims=True) * kin.point[k - 3])
        d = np.zeros_like(pose)
        d[k] = h
        fd = (model.pose(shape, pose + d, idx).vertices - model.pose(shape, pose - d, idx).vertices) / (2 * h)
        assert np.allclose(fd, analytic, atol=1e-7), model.summary()["dof_layout"][k]


def test_joint_limits_let_knees_and_elbows_bend_only_the_natural_way(model):
    """Within the limits a knee swings the ankle backwards (+Y) and an elbow folds the hand
    towards the shoulder; the other way is outside the limits."""
    j0 = model.posed_joints(None, model.zero_pose())
    for side in ("Left", "Right"):
        for bone, child, root in ((f"{side}Leg", f"{side}Foot", f"{side}UpLeg"),
                                  (f"{side}ForeArm", f"{side}Hand", f"{side}Arm")):
            b = model.bone_index(bone)
            k = int(np.flatnonzero((model.dofs.bone == b) & (model.dofs.axis != 1))[0])
            lo, hi = model.dofs.lower[k], model.dofs.upper[k]
            # flexion one way (> 120 deg); the other way only straightening past the bent rest pose
            assert min(abs(lo), abs(hi)) <= np.radians(45) and max(abs(lo), abs(hi)) > np.radians(120), bone
            pose = model.zero_pose()
            pose[3 + k] = 0.5 * (hi if hi > -lo else lo)        # halfway into the flexing range
            j = model.posed_joints(None, pose)
            c, r = model.bone_index(child), model.bone_index(root)
            closer = np.linalg.norm(j0[c] - j0[r]) - np.linalg.norm(j[c] - j[r])
            assert closer > 0.03, bone
            if bone.endswith("Leg"):
                assert j[c][1] - j0[c][1] > 0.1, bone              # backwards: the person faces -Y


def test_joints_follow_the_shape(model, sampler):
    """A taller sampled body gets a longer femur, through the joint regressor alone."""
    heights, femurs = [], []
    for key in range(12):
        _, verts = sampler.heldout(key)
        shape = model.project(verts[: model.n_vertices])
        heads, _ = model.joints(shape)
        heights.append(model.height(shape))
        femurs.append(np.linalg.norm(heads[model.bone_index("LeftLeg")] - heads[model.bone_index("LeftUpLeg")]))
    heights, femurs = np.array(heights), np.array(femurs)
    tall, short = heights.argmax(), heights.argmin()
    assert heights[tall] - heights[short] > 0.05
    assert femurs[tall] > femurs[short]
    assert np.corrcoef(heights, femurs)[0, 1] > 0.7
