"""The project's everyday motions (core.body.motions.MOTIONS) and the default pose database made from
them (core.track.posedb.default_poses, the shipped core/data/posedb_default.npz): every motion within
the joint limits and on the floor, mirrored frames really mirror, the motions do what their names
say (a run's knees fold, a sitter's hips and knees reach ~90 deg, ...), and the shipped database
holds poses near running and sitting frames."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.motions import AIRBORNE, DEFAULT_FPS, JACK_HOP, JACK_PERIOD, MOTIONS, mirror_poses
from core.track.posedb import (
    DEFAULT_MOTION_VARIANTS,
    MOTION_SHARE,
    build_posedb,
    canonical,
    default_motion_poses,
    default_poses,
    default_provenance,
    load_posedb,
    pose_feature,
)


@pytest.fixture(scope="module")
def motions(model):
    return {name: f(model, DEFAULT_FPS) for name, f in MOTIONS.items()}


@pytest.fixture(scope="module")
def joints(model, motions):
    """name -> posed joints (F, B, 3) of the mean body."""
    return {name: np.stack([model.posed_joints(None, p) for p in P]) for name, P in motions.items()}


def _lowest(model, poses) -> np.ndarray:
    """Height (F,) of the mean body's lowest posed point above the floor (the rest body's lowest)."""
    floor = model.mean[:, 2].min()
    return np.array([model.pose(None, p).vertices[:, 2].min() for p in poses]) - floor


def _angle(J, model, a: str, b: str, c: str) -> np.ndarray:
    """Flexion (F,) degrees at joint b: the angle between the segments a->b and b->c."""
    i = model.bone_index
    u, v = J[:, i(b)] - J[:, i(a)], J[:, i(c)] - J[:, i(b)]
    cos = np.sum(u * v, 1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _forward(J, model, a: str, b: str, up: bool = False) -> np.ndarray:
    """Angle (F,) degrees by which the segment a->b is swung forward (-Y) from hanging straight
    down (or, with `up`, from pointing straight up), in the sagittal plane."""
    i = model.bone_index
    d = J[:, i(b)] - J[:, i(a)]
    return np.degrees(np.arctan2(-d[:, 1], d[:, 2] if up else -d[:, 2]))


def test_the_registry_holds_the_everyday_motions(motions):
    for name in ("walk", "run", "sit-stand", "jumping-jacks", "front-kick", "pick-up", "reach-cross",
                 "wave-march-squat"):
        assert name in motions and len(motions[name]) >= 20
    # the default database uses them all
    assert {name for name, _ in DEFAULT_MOTION_VARIANTS} == set(MOTIONS)


def test_every_motion_is_within_the_joint_limits_and_its_mirror_too(model, motions):
    for name, P in motions.items():
        for poses in (P, mirror_poses(model, P)):
            assert poses.shape[1] == model.dofs.size and np.all(np.isfinite(poses)), name
            assert np.all(poses[:, 3:] >= model.dofs.lower) and np.all(poses[:, 3:] <= model.dofs.upper), name


def test_motions_stand_on_the_floor_except_the_jumps(model, motions):
    for name, P in motions.items():
        lowest = _lowest(model, P)
        if name in AIRBORNE:
            continue
        assert np.abs(lowest).max() < 0.01, f"{name}: lowest point {np.abs(lowest).max():.3f} m off the floor"
    # jumping jacks land at the closed and open stances and hop in between
    P = motions["jumping-jacks"]
    lowest = _lowest(model, P)
    stance = np.arange(len(P)) % round(JACK_PERIOD / 2 * DEFAULT_FPS) == 0      # t = 0, 0.5, 1, ... s
    assert stance.sum() >= 4 and np.abs(lowest[stance]).max() < 0.01
    assert lowest.min() > -0.01 and lowest.max() == pytest.approx(JACK_HOP, abs=0.01)


def test_mirrored_frames_mirror_the_joints(model, motions):
    names = model.bone_names
    other = [model.bone_index(n.replace("Left", "Right", 1) if n.startswith("Left") else
                              n.replace("Right", "Left", 1) if n.startswith("Right") else
                              {"LHipJoint": "RHipJoint", "RHipJoint": "LHipJoint",
                               "LThumb": "RThumb", "RThumb": "LThumb"}.get(n, n)) for n in names]
    assert other != list(range(len(names)))
    M = np.diag([-1.0, 1.0, 1.0])
    i = model.bone_index
    for name in ("run", "front-kick", "reach-cross"):
        P = motions[name]
        Q = mirror_poses(model, P)
        assert np.abs(mirror_poses(model, Q) - P).max() < 1e-12          # mirroring twice: the same
        for p, q in zip(P[::5], Q[::5]):
            J, K = model.posed_joints(None, p), model.posed_joints(None, q)
            # the mirror's left hand is where the right hand was, reflected in the x = 0 plane
            assert K[i("LeftHand"), 0] == pytest.approx(-J[i("RightHand"), 0], abs=2e-3)
            # every joint: the mean body is symmetric to ~1 mm
            assert np.abs(K[other] @ M - J).max() < 2e-3, name
        # and it is a different pose (the kick and the reaches are one-sided)
        assert np.abs(Q[:, 3:] - P[:, 3:]).max() > 0.5


def test_run_cycle_folds_the_knees_pumps_the_arms_and_leans_forward(model, joints):
    J = joints["run"]
    for side in ("Left", "Right"):
        knee = _angle(J, model, f"{side}UpLeg", f"{side}Leg", f"{side}Foot")
        assert knee.max() > 80.0 and knee.min() < 40.0, side             # folds and extends
        thigh = _forward(J, model, f"{side}UpLeg", f"{side}Leg")
        assert 45.0 <= thigh.max() <= 65.0 and thigh.min() < -5.0, side   # forward and behind
        elbow = _angle(J, model, f"{side}Arm", f"{side}ForeArm", f"{side}Hand")
        assert np.all((elbow > 75.0) & (elbow < 95.0)), side
    # arms pump opposite to the legs: the right arm is forward while the left thigh is
    arm = _forward(J, model, "RightArm", "RightForeArm")
    thigh = _forward(J, model, "LeftUpLeg", "LeftLeg")
    assert np.corrcoef(arm, thigh)[0, 1] > 0.7
    trunk = _forward(J, model, "Hips", "Neck", up=True)
    assert np.all((trunk > 3.0) & (trunk < 20.0))


def test_walk_swings_the_arms_opposite_to_the_legs(model, joints):
    J = joints["walk"]
    left_thigh = _forward(J, model, "LeftUpLeg", "LeftLeg")
    assert left_thigh.max() > 20.0 and left_thigh.min() < -5.0
    assert np.corrcoef(_forward(J, model, "LeftArm", "LeftForeArm"), left_thigh)[0, 1] < -0.7
    assert np.corrcoef(_forward(J, model, "RightArm", "RightForeArm"), left_thigh)[0, 1] > 0.7
    swing_knee = _angle(J, model, "RightUpLeg", "RightLeg", "RightFoot")
    assert swing_knee.max() > 50.0
    assert np.abs(J[-1] - J[0]).max() < 1e-6                              # one whole cycle


def test_sitting_down_flexes_hips_and_knees_to_a_right_angle_leaning_forward(model, motions, joints):
    J = joints["sit-stand"]
    knee = _angle(J, model, "LeftUpLeg", "LeftLeg", "LeftFoot")
    hip = _forward(J, model, "LeftUpLeg", "LeftLeg")       # the thigh's world angle, the pelvis is upright
    trunk = _forward(J, model, "Hips", "Neck", up=True)
    seated = np.abs(np.arange(len(J)) / DEFAULT_FPS - 2.1) < 0.3
    assert np.all((knee[seated] > 80.0) & (knee[seated] < 110.0))
    assert np.all((hip[seated] > 80.0) & (hip[seated] < 105.0))
    assert np.all(np.abs(trunk[seated]) < 15.0)                           # sitting up straight
    going_down = np.arange(len(J)) / DEFAULT_FPS < 1.5
    assert trunk[going_down].max() > 25.0                                 # leans forward on the way
    i = model.bone_index
    assert J[0, i("Hips"), 2] - J[seated, i("Hips"), 2].max() > 0.3       # the hips come down
    assert np.abs(J[-1] - J[0]).max() < 1e-6


def test_jumping_jacks_kick_pick_up_and_reach(model, joints):
    i = model.bone_index
    jj = joints["jumping-jacks"]
    over_head = (jj[:, i("LeftHandFinger1"), 2] > jj[:, i("Head"), 2] + 0.2) & \
                (jj[:, i("RightHandFinger1"), 2] > jj[:, i("Head"), 2] + 0.2)
    feet_apart = jj[:, i("LeftFoot"), 0] - jj[:, i("RightFoot"), 0]
    assert over_head.any() and feet_apart[over_head].min() > feet_apart[0] + 0.25
    kick = joints["front-kick"]
    # the kicking foot comes up in front to above the hips, the other stays on the floor
    toe = kick[:, i("RightToeBase")]
    assert (toe[:, 2] - kick[:, i("Hips"), 2]).max() > 0.0 and toe[:, 1].min() < kick[0, i("Hips"), 1] - 0.6
    assert np.ptp(kick[:, i("LeftToeBase"), 2]) < 0.02
    pick = joints["pick-up"]
    trunk = _forward(pick, model, "Hips", "Neck", up=True)
    knee = _angle(pick, model, "LeftUpLeg", "LeftLeg", "LeftFoot")
    low = trunk.argmax()
    assert trunk[low] > 60.0 and knee[low] > 60.0
    assert pick[low, i("RightHandFinger1"), 2] - pick[low, i("RightFoot"), 2] < 0.25   # a hand near the floor
    reach = joints["reach-cross"]
    # the hands cross the midline in front of the body (left hand at the right, x < 0)
    crossed = (reach[:, i("LeftHand"), 0] < -0.05) & (reach[:, i("RightHand"), 0] > 0.05)
    assert crossed.any() and (reach[crossed, i("LeftHand"), 1] < reach[crossed, i("Spine1"), 1] - 0.2).all()
    assert (reach[:, i("LeftHand"), 1] - reach[:, i("LeftArm"), 1]).min() < -0.45      # arm's length forward


@pytest.fixture(scope="module")
def motion_pool(model):
    """`default_motion_poses(model)`, made once: every frame of the default motions (seconds)."""
    return default_motion_poses(model)


@pytest.fixture
def pooled(monkeypatch, motion_pool):
    """`default_poses` draws its motion frames from the pool made once. The pool is a pure function
    of the model (core.body.motions has no randomness), so each call making it again would only
    repeat work: the randomness under test is default_poses' own."""
    from core.track import posedb

    monkeypatch.setattr(posedb, "default_motion_poses", lambda model: motion_pool)
    return motion_pool


def test_default_poses_are_deterministic_and_hold_the_motions(model, pooled):
    a = default_poses(model, 400, seed=3, motion_share=MOTION_SHARE)
    assert a.shape == (400, model.dofs.size)
    assert np.all(a[:, 3:] >= model.dofs.lower) and np.all(a[:, 3:] <= model.dofs.upper)
    db1 = build_posedb(model, a, {"source": "test"})
    db2 = build_posedb(model, default_poses(model, 400, seed=3, motion_share=MOTION_SHARE), {"source": "test"})
    assert np.array_equal(db1.poses, db2.poses) and np.array_equal(db1.features, db2.features)
    other = default_poses(model, 400, seed=4, motion_share=MOTION_SHARE)
    assert not np.array_equal(other, a)
    # the motion frames come first, drawn evenly from the pool while it is larger than their
    # share (no randomness there): seeds differ only in the named-pose variations
    pool = pooled
    rows = {r.tobytes() for r in pool}
    n_motion = int(round(MOTION_SHARE * len(a)))
    assert all(r.tobytes() in rows for r in a[:n_motion]) and np.array_equal(a[:n_motion], other[:n_motion])
    assert not any(r.tobytes() in rows for r in a[n_motion:])
    # with more motion slots than frames, every frame is there once and the further slots are
    # varied frames (within the limits), again fixed by the seed
    big = default_poses(model, 2 * len(pool), seed=3, motion_share=MOTION_SHARE)
    assert np.array_equal(big, default_poses(model, 2 * len(pool), seed=3, motion_share=MOTION_SHARE))
    assert np.array_equal(big[:len(pool)], pool)
    extra = big[len(pool): int(round(MOTION_SHARE * len(big)))]
    assert len(extra) > 100 and not any(r.tobytes() in rows for r in extra)
    assert np.all(extra[:, 3:] >= model.dofs.lower) and np.all(extra[:, 3:] <= model.dofs.upper)
    assert default_poses(model, 5, seed=0, motion_share=MOTION_SHARE).shape == (5, model.dofs.size)
    # without motions (the shipped database's recipe) no pose comes from them
    plain = default_poses(model, 50, seed=3)
    assert not any(r.tobytes() in rows for r in plain)
    with pytest.raises(ValueError, match="motion_share"):
        default_poses(model, 5, motion_share=1.5)


@pytest.mark.slow
def test_a_motion_database_holds_poses_near_running_and_sitting(model, motions, pooled):
    """`build-posedb --motion-share 1` (here 2500 poses: every motion frame and some varied ones)
    covers running and sitting, which the shipped database of named-pose variations does not."""
    db = build_posedb(model, default_poses(model, 2500, seed=0, motion_share=1.0),
                      default_provenance(2500, 0, 1.0))
    for name in ("run", "sit-stand", "jumping-jacks", "pick-up"):
        assert name in db.provenance["motions"]
    shipped = load_posedb(model=model)
    run, sit = motions["run"], motions["sit-stand"]
    # a running frame (right knee folded behind) and a seated frame; the seat depth 1.0 is
    # between the database's variants (0.9 and 1.1). The shipped database of named-pose
    # variations is 0.43-0.65 from these (sum of 5 effector distances / height).
    t = np.arange(len(sit)) / DEFAULT_FPS
    for pose in (run[len(run) // 6], run[len(run) // 2], sit[np.argmin(np.abs(t - 2.2))],
                 mirror_poses(model, run[len(run) // 6])):
        feature = pose_feature(model, None, canonical(model, pose))
        _, dist = db.query(feature, k=1)
        _, far = shipped.query(feature, k=1)
        assert dist[0] < 0.1 and far[0] > 0.3


@pytest.mark.parametrize("name", ["run", "sit-stand"])
def test_motion_command_writes_any_project_motion_as_bvh(model, motions, tmp_path, name, capsys):
    """`python -m core motion --name NAME` writes that motion; read back it has every frame."""
    from core.io.bvh import read_bvh
    from core.app.cli import main

    out = tmp_path / f"{name}.bvh"
    assert main(["motion", "--name", name, "--fps", "30", "--out", str(out)]) == 0
    clip = read_bvh(out)
    assert clip.n_frames == len(motions[name]) and clip.fps == pytest.approx(30.0)


def test_motion_and_posedb_commands_refuse_bad_numbers(tmp_path, capsys):
    from core.app.cli import main

    assert main(["motion", "--fps", "0", "--out", str(tmp_path / "m.bvh")]) == 2
    assert "--fps must be within (0, 1000], got 0" in capsys.readouterr().err
    assert main(["build-posedb", "--motion-share", "1.5", "--out", str(tmp_path / "db.npz")]) == 2
    assert "--motion-share must be within 0..1, got 1.5" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
