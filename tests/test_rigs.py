"""Rig choice (core/body/rigs.py) and the motion carried onto each rig (core/body/retarget.py
motion_to_rig): joints by the rig files' own rules, skin weights, end-effector paths, bad names."""
from __future__ import annotations

import numpy as np
import pytest

from core.body import rigs
from core.body.kinematics import forward_kinematics
from core.body.motions import project_motion
from core.body.retarget import _segment_distance, motion_to_rig, rig_correspondence
from core.body.rig import load_rig
from core.errors import InputError

# Max error of a regressed (helper-cube) point against the cube's own mean on held-out MakeHuman
# bodies, over 20 bodies and every rig: measured 8.7 mm (game_engine; p95 2.6 mm, median 0.1 mm;
# the model's own cmu_mb regressor: max 5.4 mm). Vertex rules are exact: measured 0.
CUBE_BOUND_MM = 12.0
EXACT_BOUND_M = 1e-9
# End effectors (hands, feet, head) of the project's wave-march-squat motion carried onto each rig,
# against where the tracker's skeleton carries the same rest point (by the model bone whose segment
# is nearest it). Measured max over the 41 frames, this body: cmu_mb 0, game_engine 0.35 mm,
# default 0.40 mm, rigify 0.35 mm, mixamo 23.3 mm (its spine joints sit 2-4 cm in front of and
# between cmu_mb's, so no rigid chain of its bones follows cmu_mb's bending spine exactly); with
# follow_joints (heads keyed where the model carries them) every rig 0.000000 mm.
EFFECTOR_BOUND_MM = {"cmu_mb": 1e-6, "game_engine": 1.0, "default": 1.0, "rigify": 1.0, "mixamo": 30.0}
FOLLOW_BOUND_MM = 1e-3
EFFECTORS = ("LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head")


@pytest.fixture(scope="module")
def all_rigs(model):
    return {n: rigs.get_rig(n, model) for n in rigs.RIG_NAMES}


@pytest.fixture(scope="module")
def person(model):
    rng = np.random.default_rng(5)
    return rng.normal(0, 1.5, model.n_components) * np.sqrt(model.variances)


def test_five_rigs_with_their_bone_names(all_rigs, model):
    assert set(all_rigs) == {"cmu_mb", "game_engine", "mixamo", "default", "rigify"}
    assert all_rigs["cmu_mb"].bone_names == tuple(model.bone_names)
    expect = {"game_engine": ("pelvis", "spine_01", "thigh_l", "hand_r", "head"),
              "mixamo": ("mixamorig:Hips", "mixamorig:LeftHand", "mixamorig:Head"),
              "default": ("root", "spine05", "wrist.L", "head"),
              "rigify": ("spine", "upper_arm.L", "forearm.R", "thigh.L", "heel.02.L")}
    for name, bones in expect.items():
        rig = all_rigs[name]
        assert set(bones) <= set(rig.bone_names), name
        assert len(set(rig.bone_names)) == rig.n_bones
        assert np.all(rig.parents < np.arange(rig.n_bones))          # parents before children


def test_skin_weights_sum_to_one_on_every_vertex(all_rigs, model):
    for name, rig in all_rigs.items():
        W = rig.weights
        assert W.shape == (model.n_vertices, rig.n_bones), name
        assert W.data.min() >= 0, name
        np.testing.assert_allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-9, err_msg=name)


def test_rigify_keeps_the_generated_rigs_limb_weights(all_rigs):
    """The meta-rig's file keeps the second limb segments' weights under DEF-*.001 groups: they
    belong to the meta-rig's limb bone, which then skins the whole forearm, not half of it."""
    rig = all_rigs["rigify"]
    W = rig.weights.tocsc()
    fore = rig.bone_names.index("forearm.L")
    assert W[:, fore].nnz > 300


def test_joints_follow_the_rig_files_rules_on_a_personalized_body(all_rigs, model, person):
    """Points defined by body vertices (MEAN, VERTEX, XYZ, plus the file's offsets) computed
    straight on the personalized mesh; regressed points move with the shape like the mesh."""
    rest = model.rest_vertices(person)
    for name, rig in all_rigs.items():
        defs = _defs(name)
        heads, tails = rig.joints(model, person)
        got = np.concatenate([heads, tails])
        exact = np.array([d.cube is None and max(d.vertices) < model.n_vertices for d in defs])
        lengthened = np.concatenate([np.zeros(rig.n_bones, bool),
                                     np.linalg.norm(tails - heads, axis=1) <= rigs.MIN_LENGTH * 1.01])
        check = exact & ~lengthened
        if name == "cmu_mb":       # its tails lie along the model's mean-body frames (addon/posing.py)
            check[rig.n_bones:] = False
        if name != "game_engine":          # game_engine's two MEAN points are off the body mesh
            assert check.sum() >= 1, name
        if check.any():
            want = rigs.rule_points([d for d, c in zip(defs, check) if c], rest, {})
            assert np.abs(got[check] - want).max() < EXACT_BOUND_M, name
        # the joints of a different body differ: they follow the shape
        h0, _ = rig.joints(model)
        assert np.linalg.norm(heads - h0, axis=1).max() > 0.01, name


def _defs(name):
    from core.body import makehuman

    r = load_rig(makehuman.asset_root(), rigs.RIG_FILES[name][0], single_root=False)
    return r.heads + r.tails


def test_cube_joints_match_the_helper_cubes_on_heldout_bodies(all_rigs, sampler, model):
    """On MakeHuman bodies the corpus never held, every point by the file's own rule on the full
    mesh (helper cubes included) against the rig's regressor on the body alone."""
    cubes = {g: np.asarray(v) for g, v in sampler.mesh.groups.items() if g.startswith("joint-")}
    bodies = [sampler.heldout(k)[1] for k in range(3)]
    P = model.n_vertices
    for name, rig in all_rigs.items():
        defs = _defs(name)
        exact = np.array([d.cube is None and max(d.vertices) < P for d in defs])
        for v in bodies:
            want = rigs.rule_points(defs, v, cubes)
            got = rig.points(v[:P])
            B = rig.n_bones
            short = np.linalg.norm(want[B:] - want[:B], axis=1) < rigs.MIN_LENGTH
            ok = ~np.concatenate([np.zeros(B, bool), short])
            if name == "cmu_mb":
                ok[B:] = False              # tails along the mean-body frames, not the file's rule
            err = np.linalg.norm(got - want, axis=1)
            assert err[exact & ok].max(initial=0) < EXACT_BOUND_M, name
            assert 1000 * err[~exact & ok].max() < CUBE_BOUND_MM, name


def test_unknown_rig_name_lists_the_choices(model):
    with pytest.raises(InputError) as e:
        rigs.get_rig("unreal", model)
    msg = str(e.value)
    assert "--rig" in msg and "'unreal'" in msg
    for n in rigs.RIG_NAMES:
        assert n in msg


def test_bad_rigs_file_is_named(tmp_path, model):
    bad = tmp_path / "rigs.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError) as e:
        rigs.load_rigs(bad, model.n_vertices)
    assert str(bad) in str(e.value)


def test_rigs_file_round_trip(all_rigs, tmp_path, model):
    path = rigs.save_rigs({"mixamo": all_rigs["mixamo"]}, tmp_path / "r.npz", {"test": True})
    back = rigs.load_rigs(path, model.n_vertices)["mixamo"]
    a, b = all_rigs["mixamo"], back
    assert a.bone_names == b.bone_names and np.array_equal(a.parents, b.parents)
    assert (a.regressor != b.regressor).nnz == 0 and (a.weights != b.weights).nnz == 0
    assert np.array_equal(a.offsets, b.offsets)


def test_correspondence_of_the_main_bones(all_rigs, model):
    expect = {"game_engine": {"pelvis": "Hips", "thigh_l": "LeftUpLeg", "calf_r": "RightLeg",
                              "upperarm_l": "LeftArm", "lowerarm_r": "RightForeArm", "hand_l": "LeftHand",
                              "clavicle_l": "LeftShoulder", "head": "Head", "Root": None},
              "mixamo": {"mixamorig:Hips": "Hips", "mixamorig:LeftArm": "LeftArm",
                         "mixamorig:RightUpLeg": "RightUpLeg", "mixamorig:LeftHand": "LeftHand"},
              "rigify": {"spine": "Hips", "upper_arm.L": "LeftArm", "shin.R": "RightLeg", "hand.L": "LeftHand"},
              "cmu_mb": {n: n for n in model.bone_names}}
    for name, table in expect.items():
        rig = all_rigs[name]
        src = rig_correspondence(model, rig)
        for bone, want in table.items():
            s = src[rig.bone_names.index(bone)]
            assert (model.bone_names[s] if s >= 0 else None) == want, (name, bone)


def test_motion_keeps_end_effector_paths_on_every_rig(all_rigs, model, person):
    poses = project_motion(model)[::3]                 # 41 of the 121 frames: wave, march, squat
    m_heads, m_tails = model.joints(person)
    kin = [forward_kinematics(model.parents, m_heads, model.dofs, p) for p in poses]

    def carrier(x):      # the model bone that carries rest point x: the one whose segment is nearest
        return int(_segment_distance(x[None], m_heads, m_tails)[0].argmin())

    def effector_error(motion) -> float:
        """Max distance (mm) over frames and effectors from where the model carries each point."""
        worst = 0.0
        for e in EFFECTORS:
            b = model.bone_index(e)
            j = int(np.argmin(np.linalg.norm(motion.rest_heads - m_heads[b], axis=1)))
            c = carrier(motion.rest_heads[j])
            truth = np.array([k.R[c] @ motion.rest_heads[j] + k.t[c] for k in kin])
            worst = max(worst, 1000 * np.linalg.norm(motion.heads[:, j] - truth, axis=1).max())
        return worst

    for name, rig in all_rigs.items():
        motion = motion_to_rig(model, person, poses, rig)
        assert motion.quaternion.shape == (len(poses), rig.n_bones, 4)
        np.testing.assert_allclose(np.linalg.norm(motion.quaternion, axis=2), 1.0, atol=1e-9)
        # keys interpolate the short way: consecutive quaternions on the same side
        assert np.all(np.einsum("fbk,fbk->fb", motion.quaternion[1:], motion.quaternion[:-1]) >= 0)
        worst = effector_error(motion)
        assert worst < EFFECTOR_BOUND_MM[name], (name, worst)
        followed = motion_to_rig(model, person, poses, rig, follow_joints=True)
        assert effector_error(followed) < FOLLOW_BOUND_MM, name
        # the motion is really there: the hands travel
        assert np.ptp(motion.heads[:, rig.bone_names.index(_hand(name))], axis=0).max() > 0.2


def _hand(name):
    return {"cmu_mb": "LeftHand", "game_engine": "hand_l", "mixamo": "mixamorig:LeftHand",
            "default": "wrist.L", "rigify": "hand.L"}[name]


def test_rest_pose_gives_identity_channels(all_rigs, model, person):
    for name, rig in all_rigs.items():
        motion = motion_to_rig(model, person, model.zero_pose()[None], rig)
        np.testing.assert_allclose(np.abs(motion.quaternion[0, :, 0]), 1.0, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(motion.location, 0.0, atol=1e-9, err_msg=name)
