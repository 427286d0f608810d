"""A motion the project writes itself (no outside motion-capture data): a few seconds of a person
standing in front of the camera who waves, marches on the spot while turning a little, squats and
stands up again. It drives the sample depth sequence (sample_scans/sequence) and the tests.

The motion is a list of keyframes, each a model pose built with the helpers of `core.body.poses`
(`named_pose`, `abduct_arms`, `turn`, `bend`), interpolated per pose parameter with monotone
cubic (PCHIP) curves: C1-smooth, and between two keys a value never leaves the range of those two
keys, so every frame is within the joint limits when the keys are (they are clipped to them).
Every frame's root height is then set so that the lowest point of the mean body stands on the
floor (z of the lowest rest point): a squat lowers the hips, a raised knee does not lift the body.

The same way the module writes the everyday motions of the tracker's default pose database
(`core.track.posedb.default_poses`), registered in MOTIONS by name: a walk and a run cycle on the spot,
sitting down on a chair and standing up, jumping jacks (hopping: AIRBORNE), a front kick, bending
down to pick something up, arms reaching and crossing in front of the body, and the wave-march-
squat above. Each is `f(model, fps, **variation)` -> poses, within the joint limits, on the floor
unless it jumps; `mirror_poses` gives their left/right mirror images.

Poses are (F, 3 + D): the root translation (m) and the angles (rad) of `model.dofs`, model frame.
`write_motion_bvh` writes them as BVH (`core.body.retarget.pose_to_bvh_motion`: centimetres, Y up), which
`python -m core synth-sequence --bvh FILE` renders on any body.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from .poses import X, Y, Z, bend, turn, abduct_arms, clip_to_limits, named_pose

DEFAULT_FPS = 30.0
MOTION_NAME = "wave-march-squat"


def _standing(model) -> np.ndarray:
    """The starting stance: the scan pose with the arms lower (25 deg) and the elbows a little bent."""
    pose = named_pose(model, "rest")
    abduct_arms(model, pose, 25.0, 25.0)
    bend(model, pose, "LeftForeArm", 8.0)
    bend(model, pose, "RightForeArm", 8.0)
    return pose


def _wave(model, abduction: float) -> np.ndarray:
    """Right arm raised above the shoulder, `abduction` degrees from the body in the frontal plane
    (the wave swings it between about 135 and 165 deg), the elbow a little bent; the left arm
    stays down and the head turns towards the hand."""
    pose = _standing(model)
    abduct_arms(model, pose, 25.0, abduction)
    bend(model, pose, "RightForeArm", 15.0)
    turn(model, pose, "Head", Z, -10.0)
    return pose


def _knee_up(model, side: str, yaw: float) -> np.ndarray:
    """Marching on the spot: the `side` thigh raised ~60 deg, the knee bent ~75 deg, the opposite
    arm forward; the whole body turned by `yaw` degrees about the vertical."""
    other = "Right" if side == "Left" else "Left"
    pose = _standing(model)
    turn(model, pose, f"{side}UpLeg", X, -60.0)    # -X: the thigh swings forward (-Y)
    bend(model, pose, f"{side}Leg", 75.0)
    turn(model, pose, f"{side}Foot", X, 15.0)      # toes pointing down a little
    turn(model, pose, f"{other}Arm", X, -30.0)     # opposite arm forward
    turn(model, pose, f"{side}Arm", X, 20.0)       # same-side arm back
    bend(model, pose, f"{other}ForeArm", 20.0)
    turn(model, pose, "Hips", Z, yaw)
    return pose


def _squat(model, depth: float) -> np.ndarray:
    """A squat of `depth` (0..1): hips flexed up to 70 deg, knees 100 deg, ankles flexed, the trunk
    leaning forward, the arms raised forward for balance."""
    pose = _standing(model)
    for side in ("Left", "Right"):
        turn(model, pose, f"{side}UpLeg", X, -70.0 * depth)
        bend(model, pose, f"{side}Leg", 100.0 * depth)
        turn(model, pose, f"{side}Foot", X, -30.0 * depth)  # shins forward over the feet
        turn(model, pose, f"{side}Arm", X, -50.0 * depth)
    turn(model, pose, "LowerBack", X, 25.0 * depth)        # +X tips the trunk forward (-Y)
    turn(model, pose, "Spine", X, 15.0 * depth)
    return pose


def keyframes(model) -> tuple[np.ndarray, np.ndarray]:
    """The keys of the motion: times (K,) seconds from 0 and poses (K, 3 + D) within the joint
    limits, the root height set so the mean body's lowest point is on the floor. 4 s:
    stand, wave (two swings), march two steps on the spot turning 20 deg left and back, squat,
    stand."""
    stand = _standing(model)
    keys = [
        (0.0, stand),
        (0.45, _wave(model, 140.0)),
        (0.7, _wave(model, 165.0)),
        (0.95, _wave(model, 135.0)),
        (1.2, _wave(model, 165.0)),
        (1.75, stand),
        (2.1, _knee_up(model, "Left", 10.0)),
        (2.45, _turn_only(model, stand, 20.0)),
        (2.8, _knee_up(model, "Right", 10.0)),
        (3.1, stand),
        (3.55, _squat(model, 0.85)),
        (4.0, stand),
    ]
    times = np.array([t for t, _ in keys])
    poses = np.stack([_on_floor(model, clip_to_limits(model, p)) for _, p in keys])
    return times, poses


def _turn_only(model, pose: np.ndarray, yaw: float) -> np.ndarray:
    out = np.array(pose, dtype=np.float64)
    turn(model, out, "Hips", Z, yaw)
    return out


def _on_floor(model, pose: np.ndarray) -> np.ndarray:
    """The pose with its root height set so the mean body's lowest posed point is at the rest
    body's lowest point (the floor)."""
    out = np.array(pose, dtype=np.float64)
    floor = float(model.mean[:, 2].min())
    out[2] += floor - float(model.pose(None, out).vertices[:, 2].min())
    return out


def project_motion(model, fps: float = DEFAULT_FPS) -> np.ndarray:
    """The motion sampled at `fps`: poses (F, 3 + D), F = floor(duration * fps) + 1, within the
    joint limits, the mean body's lowest point on the floor (see the module docstring)."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    times, keys = keyframes(model)
    t = np.arange(int(math.floor(times[-1] * fps + 1e-9)) + 1) / fps
    poses = PchipInterpolator(times, keys, axis=0)(t)
    # PCHIP keeps each value between its neighbouring keys; the clip only removes round-off
    poses[:, 3:] = np.clip(poses[:, 3:], model.dofs.lower, model.dofs.upper)
    # between keys the interpolated root height does not follow the legs (a half-bent knee
    # would sink the feet into the floor): stand every frame on the floor
    return np.stack([_on_floor(model, p) for p in poses])


def write_motion_bvh(path: str | Path, model, poses: np.ndarray | None = None, fps: float = DEFAULT_FPS,
                     shape=None) -> Path:
    """Write poses (F, 3 + D) (default `project_motion(model, fps)`) as a BVH file on the
    skeleton of `shape` (default the mean body), atomically. Returns the path."""
    from ..io.bvh import write_motion
    from .retarget import pose_to_bvh_motion

    if poses is None:
        poses = project_motion(model, fps)
    return write_motion(path, pose_to_bvh_motion(model, shape, poses, fps))


# --------------------------------------------------------------------------------------------
# everyday motions for the tracker's default pose database
#
# Sign conventions of the helpers (checked by posing the mean body and reading joint positions;
# the person faces -Y, their left is +X):
#   turn(UpLeg/Arm, X, -a)   swings the thigh / upper arm forward by a degrees
#   turn(Foot, X, +a)        points the toes down (plantar flexion), -a pulls them up
#   turn(LowerBack/Spine/Hips, X, +a) tips the trunk forward
#   turn(LeftUpLeg, Y, -a)   spreads the left leg sideways (the right leg: +a)
#   turn(LeftArm, Z, -a)     brings the forward-held left arm across to the right (right arm: +a)
#   turn(Hips, Z, +a)        turns the body to its left (left shoulder back)
#   bend(Leg/ForeArm, a)     flexes a knee / elbow a degrees more; MakeHuman's rest knee is bent
#                             ~7 deg, the elbow ~50 deg in `_standing`

def _leg(model, pose: np.ndarray, side: str, thigh: float, knee: float, foot: float | None = None,
         spread: float = 0.0) -> None:
    """Place one leg: the thigh swung `thigh` degrees forward (negative: back) relative to the
    pelvis, the knee flexed `knee` degrees more than at rest, the leg spread `spread` degrees
    sideways. `foot` is the ankle's plantar flexion in degrees; None keeps the sole level with the
    pelvis's floor plane (the shin's forward tilt undone at the ankle)."""
    turn(model, pose, f"{side}UpLeg", X, -thigh)
    if spread:
        turn(model, pose, f"{side}UpLeg", Y, -spread if side == "Left" else spread)
    bend(model, pose, f"{side}Leg", knee)
    # the shin swings thigh - knee degrees forward; turning the foot by that much about X levels it
    turn(model, pose, f"{side}Foot", X, thigh - knee if foot is None else foot)


def _arm(model, pose: np.ndarray, side: str, swing: float, elbow: float = 0.0, across: float = 0.0) -> None:
    """Swing one upper arm `swing` degrees forward (negative: back) from `_standing`'s hanging
    arm, then `across` degrees towards the body's midline in front of it; flex the elbow
    `elbow` degrees more (negative straightens it, down to its limit)."""
    turn(model, pose, f"{side}Arm", X, -swing)
    if across:
        turn(model, pose, f"{side}Arm", Z, -across if side == "Left" else across)
    bend(model, pose, f"{side}ForeArm", elbow)


def _lean(model, pose: np.ndarray, degrees: float) -> None:
    """Lean the trunk forward (negative: back) by bending the lower back and spine 2:1."""
    turn(model, pose, "LowerBack", X, degrees * 2.0 / 3.0)
    turn(model, pose, "Spine", X, degrees / 3.0)


def _tilt_pelvis(model, pose: np.ndarray, degrees: float) -> None:
    """Tip the pelvis (and everything above it) forward at the hip joints while the thighs keep
    their direction in the world: the hips flex by `degrees` more."""
    turn(model, pose, "Hips", X, degrees)
    for side in ("Left", "Right"):
        turn(model, pose, f"{side}UpLeg", X, -degrees)


def _mirror_map(model) -> tuple[np.ndarray, np.ndarray]:
    """(source, sign), both (3 + D,): the left/right mirror image (x -> -x) of a pose p is
    q = sign * p[source]. Each DOF takes the angle of its counterpart on the other side (itself
    for the trunk, head and root): mirroring a rotation about axis a by theta gives the rotation
    about M a by -theta (M = diag(-1, 1, 1)), so with the counterpart's axis a' = s M a the angle
    is -s theta. Needs a left/right symmetric rig (MakeHuman's is)."""
    names = [model.bone_names[b] for b in model.dofs.bone]
    M = np.diag([-1.0, 1.0, 1.0])
    source = np.arange(model.dofs.size)
    sign = np.ones(model.dofs.size)
    sign[0] = -1.0                                   # root x translation
    for k, (name, ax) in enumerate(zip(names, model.dofs.axis)):
        other = ("Right" + name[4:] if name.startswith("Left") else
                 "Left" + name[5:] if name.startswith("Right") else name)
        ks = np.flatnonzero((model.dofs.bone == model.bone_index(other)) & (model.dofs.axis == ax))
        if len(ks) != 1:
            raise ValueError(f"the rig is not left/right symmetric at {name} axis {'xyz'[ax]}")
        c = int(ks[0])
        s = float(model.dofs.axes[c] @ M @ model.dofs.axes[k])
        if abs(abs(s) - 1.0) > 1e-3:
            raise ValueError(f"the rig is not left/right symmetric at {name} axis {'xyz'[ax]}")
        source[3 + c] = 3 + k
        sign[3 + c] = -np.sign(s)
    return source, sign


def mirror_poses(model, poses: np.ndarray) -> np.ndarray:
    """The left/right mirror images (x -> -x in the model frame) of poses (F, 3 + D) or one pose
    (3 + D,): the left hand goes where the mirrored right hand was. Mirrored joint limits are the
    same limits (the rig is symmetric), so poses within them stay within them."""
    source, sign = _mirror_map(model)
    return np.asarray(poses, dtype=np.float64)[..., source] * sign


def _sample(model, keys: list[tuple[float, np.ndarray]], fps: float,
            lift: list[tuple[float, float]] | None = None) -> np.ndarray:
    """Keyframes [(time s, pose)] sampled at `fps` like `project_motion`: poses (F, 3 + D),
    F = floor(duration * fps) + 1, each key clipped to the joint limits, PCHIP per parameter, every
    frame stood on the floor (`_on_floor`). `lift` [(time s, height m)] raises the body above the
    floor by a PCHIP curve through those heights (a jump; 0 = on the floor)."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    times = np.array([t for t, _ in keys])
    poses = np.stack([clip_to_limits(model, p) for _, p in keys])
    t = np.arange(int(math.floor(times[-1] * fps + 1e-9)) + 1) / fps
    out = PchipInterpolator(times, poses, axis=0)(t)
    out[:, 3:] = np.clip(out[:, 3:], model.dofs.lower, model.dofs.upper)
    out = np.stack([_on_floor(model, p) for p in out])
    if lift is not None:
        lt = np.array([a for a, _ in lift])
        out[:, 2] += np.maximum(PchipInterpolator(lt, [h for _, h in lift])(np.clip(t, lt[0], lt[-1])), 0.0)
    return out


def _cycle(model, half: list[np.ndarray], period: float, fps: float, cycles: int) -> np.ndarray:
    """A symmetric gait: the keys `half` span the first half of the cycle (left leg leading),
    the second half is their mirror image, `cycles` times round, ending at the first key."""
    keys = list(half) + [mirror_poses(model, p) for p in half]
    n = len(keys)
    seq = [(period * i / n, keys[i % n]) for i in range(cycles * n + 1)]
    return _sample(model, seq, fps)


def walk(model, fps: float = DEFAULT_FPS, stride: float = 1.0, cycles: int = 1) -> np.ndarray:
    """Walking on the spot (the feet do not travel: the database and tracker remove the root
    translation): a gait cycle of 1.1 s / stride**0.5, arms swinging opposite to the legs with the
    elbows flexed 15-35 deg, pelvis and shoulders counter-rotating. `stride` scales the joint
    excursions (1 = a brisk walk, thigh 25 deg forward and 15 back, swing knee 60 deg). Poses
    (F, 3 + D), feet on the floor."""
    s = float(stride)

    def key(front_thigh, front_knee, front_foot, back_thigh, back_knee, back_foot, arm, yaw):
        p = _standing(model)
        abduct_arms(model, p, 12.0, 12.0)
        _leg(model, p, "Left", s * front_thigh, s * front_knee, s * front_foot)
        _leg(model, p, "Right", s * back_thigh, s * back_knee, s * back_foot)
        # opposite arm forward; walking elbows are flexed only ~15-35 deg (`_standing`: ~58)
        _arm(model, p, "Right", s * arm, -25.0 + 8.0 * s)
        _arm(model, p, "Left", -s * arm * 0.8, -33.0)
        turn(model, p, "Hips", Z, -s * yaw)                        # left hip forward
        turn(model, p, "Spine1", Z, s * yaw * 1.6)                 # right shoulder forward
        _lean(model, p, 3.0)
        return p

    half = [key(25.0, 3.0, -10.0, -15.0, 25.0, 15.0, 20.0, 5.0),     # left heel strike
            key(0.0, 12.0, 0.0, 20.0, 60.0, 10.0, 0.0, 0.0)]         # left mid-stance, right swing
    return _cycle(model, half, 1.1 / math.sqrt(max(s, 0.2)), fps, cycles)


def run(model, fps: float = DEFAULT_FPS, stride: float = 1.0, cycles: int = 1) -> np.ndarray:
    """Running on the spot: a 0.7 s cycle (stride scales the excursions and shortens the cycle),
    the back-swing knee flexed 100-110 deg, the swing thigh up to 55 deg forward, elbows flexed
    ~85 deg pumping opposite to the legs, the trunk leaning 10 deg forward. Every frame is stood
    on the floor (the flight phase is not lifted: the database ignores the root height)."""
    s = float(stride)

    def key(lt, lk, lf, rt, rk, rf, right_arm, yaw):
        p = _standing(model)
        abduct_arms(model, p, 15.0, 15.0)
        _leg(model, p, "Left", s * lt, lk * (0.6 + 0.4 * s), lf)
        _leg(model, p, "Right", s * rt, rk * (0.6 + 0.4 * s), rf)
        _arm(model, p, "Right", s * right_arm, 35.0)      # ~85 deg elbows (rest ~50)
        _arm(model, p, "Left", -s * right_arm, 35.0)
        turn(model, p, "Hips", Z, -s * yaw)
        turn(model, p, "Spine1", Z, s * yaw * 1.5)
        _lean(model, p, 10.0)
        return p

    half = [key(35.0, 20.0, -5.0, -10.0, 100.0, 25.0, 40.0, 6.0),     # left foot lands, right heel up
            key(5.0, 40.0, None, 35.0, 110.0, 15.0, 0.0, 0.0),        # left mid-stance, right passes
            key(-20.0, 15.0, 30.0, 55.0, 85.0, 0.0, -40.0, -6.0)]     # left toe-off, right thigh up
    return _cycle(model, half, 0.7 / math.sqrt(max(s, 0.2)), fps, cycles)


def _seated(model, hip: float, knee: float, lean: float, arms: float, elbows: float) -> np.ndarray:
    p = _standing(model)
    abduct_arms(model, p, 15.0, 15.0)
    for side in ("Left", "Right"):
        _leg(model, p, side, hip, knee)
        _arm(model, p, side, arms, elbows)
    _lean(model, p, lean)
    return p


# the deepest key poses of `sit_stand` and `pick_up` (at depth 1), also whole-body hypotheses of
# the tracker's searches (`seated`, `crouched`): hip, knee, lean, arms, elbows (deg) of `_seated`;
# pelvis, thigh, knee, lean, arms, elbows of `_stoop`
SEATED = (90.0, 92.0, 2.0, 35.0, 45.0)
CROUCHED = (45.0, 45.0, 85.0, 40.0, 85.0, -20.0)


def seated(model) -> np.ndarray:
    """Seated (3 + D,): hips and knees flexed about 90 deg, trunk upright, hands on the thighs
    (`sit_stand`'s seated key pose)."""
    return _seated(model, *SEATED)


def crouched(model) -> np.ndarray:
    """Crouched to pick something up (3 + D,): knees 85 deg, trunk about 85 deg forward, hands
    reaching down (`pick_up`'s lowest key pose)."""
    return _stoop(model, *CROUCHED)


def sit_stand(model, fps: float = DEFAULT_FPS, depth: float = 1.0) -> np.ndarray:
    """Sitting down on a chair (not modelled) and standing up again, 4.4 s: the trunk leans
    forward up to 40 deg while going down and getting up, seated the hips and knees are flexed
    ~90 deg (`depth` scales that: 1.15 is a low seat) with the hands on the thighs. Feet on the
    floor throughout (the seat carries the weight)."""
    d = float(depth)
    stand = _standing(model)
    keys = [
        (0.0, stand),
        (0.6, _seated(model, 20 * d, 25 * d, 20.0, 15.0, 5.0)),
        (1.2, _seated(model, 60 * d, 75 * d, 38.0, 30.0, 15.0)),
        (1.7, _seated(model, 90 * d, 90 * d, 10.0, 40.0, 35.0)),
        (2.5, _seated(model, SEATED[0] * d, SEATED[1] * d, *SEATED[2:])),
        (3.0, _seated(model, 88 * d, 95 * d, 40.0, 30.0, 10.0)),
        (3.6, _seated(model, 45 * d, 50 * d, 25.0, 20.0, 5.0)),
        (4.4, stand),
    ]
    return _sample(model, keys, fps)


def _jack(model, openness: float) -> np.ndarray:
    """Jumping-jack pose: 0 arms down and legs together, 1 arms over the head and legs apart."""
    p = _standing(model)
    abduct_arms(model, p, 10.0 + 160.0 * openness, 10.0 + 160.0 * openness)
    bend(model, p, "LeftForeArm", -10.0 * openness)      # arms straighter overhead
    bend(model, p, "RightForeArm", -10.0 * openness)
    for side in ("Left", "Right"):
        _leg(model, p, side, 0.0, 5.0, 0.0, spread=18.0 * openness)
        # the sole stays on the floor: turn the foot back by the spread
        turn(model, p, f"{side}Foot", Y, 18.0 * openness if side == "Left" else -18.0 * openness)
    return p


JACK_PERIOD = 1.0     # s per jack (out and in)
JACK_HOP = 0.08       # m: the feet leave the floor this high between the closed and open stances


def jumping_jacks(model, fps: float = DEFAULT_FPS, jacks: int = 2) -> np.ndarray:
    """Jumping jacks: `jacks` times (1 s each) from arms down / legs together to arms over the
    head / legs apart and back, hopping between the two: the feet are on the floor at the closed
    and open stances (t = k * 0.5 s) and up to JACK_HOP above it between them."""
    keys, lift = [], []
    for j in range(jacks):
        t0 = j * JACK_PERIOD
        keys += [(t0, _jack(model, 0.0)), (t0 + 0.25, _jack(model, 0.55)), (t0 + 0.5, _jack(model, 1.0)),
                 (t0 + 0.75, _jack(model, 0.45))]
        lift += [(t0, 0.0), (t0 + 0.25, JACK_HOP), (t0 + 0.5, 0.0), (t0 + 0.75, JACK_HOP)]
    keys.append((jacks * JACK_PERIOD, _jack(model, 0.0)))
    lift.append((jacks * JACK_PERIOD, 0.0))
    return _sample(model, keys, fps, lift)


def _kick_pose(model, thigh: float, knee: float, foot: float) -> np.ndarray:
    """Right front kick phase: the right thigh `thigh` deg forward, knee `knee` deg, the left
    (standing) knee soft, fists up in a guard, the trunk leaning back a little."""
    p = _standing(model)
    abduct_arms(model, p, 20.0, 20.0)
    r = min(thigh / 80.0, 1.0)
    _leg(model, p, "Right", thigh, knee, foot)
    _leg(model, p, "Left", 0.0, 8.0 * r)
    for side in ("Left", "Right"):
        _arm(model, p, side, 35.0 * r + 10.0, 70.0 * r + 15.0, across=15.0 * r)
    _lean(model, p, -12.0 * r)
    return p


def front_kick(model, fps: float = DEFAULT_FPS, height: float = 1.0) -> np.ndarray:
    """A right front kick, 2.2 s: guard, the knee chambered (thigh 85 deg forward, knee 100 deg),
    the leg snapped straight (thigh 95 deg, knee 5 deg, toes pointed: the foot at hip height),
    chambered again, set down.
    `height` scales the thigh angles. The standing foot stays on the floor."""
    h = float(height)
    keys = [
        (0.0, _standing(model)),
        (0.4, _kick_pose(model, 10.0 * h, 20.0, None)),
        (0.8, _kick_pose(model, 85.0 * h, 100.0, 20.0)),
        (1.05, _kick_pose(model, 95.0 * h, 5.0, 35.0)),
        (1.35, _kick_pose(model, 80.0 * h, 100.0, 20.0)),
        (1.8, _kick_pose(model, 10.0 * h, 15.0, None)),
        (2.2, _standing(model)),
    ]
    return _sample(model, keys, fps)


def _stoop(model, pelvis: float, thigh: float, knee: float, lean: float, arms: float, elbows: float) -> np.ndarray:
    """Bending down: the pelvis tipped `pelvis` deg forward at the hips, the thighs `thigh` deg
    forward in the world, the knees `knee` deg, the soles level, the spine bent `lean` deg more,
    the arms `arms` deg forward of the trunk."""
    p = _standing(model)
    abduct_arms(model, p, 15.0, 15.0)
    _tilt_pelvis(model, p, pelvis)
    for side in ("Left", "Right"):
        _leg(model, p, side, thigh, knee)         # thigh `thigh` deg forward in the world, sole level
        _arm(model, p, side, arms, elbows)
    _lean(model, p, lean)
    return p


def pick_up(model, fps: float = DEFAULT_FPS, depth: float = 1.0) -> np.ndarray:
    """Bending down to pick something up from the floor in front of the feet and standing up
    with it held at the waist, 3 s: knees flexed up to 85 deg (`depth` scales the knees and
    thighs), the trunk ~85 deg forward (pelvis 45 deg, spine 40 deg), the hands reaching down."""
    d = float(depth)
    stand = _standing(model)
    held = _standing(model)
    for side in ("Left", "Right"):
        _arm(model, held, side, 25.0, 55.0, across=10.0)
    keys = [
        (0.0, stand),
        (0.5, _stoop(model, 20.0, 15.0 * d, 30.0 * d, 20.0, 40.0, 0.0)),
        (1.0, _stoop(model, 45.0, 40.0 * d, 75.0 * d, 40.0, 80.0, -20.0)),
        (1.4, _stoop(model, CROUCHED[0], CROUCHED[1] * d, CROUCHED[2] * d, *CROUCHED[3:])),
        (2.1, _stoop(model, 25.0, 25.0 * d, 45.0 * d, 15.0, 45.0, 40.0)),
        (2.6, held),
        (3.0, stand),
    ]
    return _sample(model, keys, fps)


def _reach(model, left: tuple, right: tuple, twist: float = 0.0, lean: float = 0.0) -> np.ndarray:
    """Both arms placed by `_arm` arguments (swing, elbow, across); the trunk twisted `twist` deg
    to the left at the chest and leaning `lean` deg forward."""
    p = _standing(model)
    abduct_arms(model, p, 12.0, 12.0)
    _arm(model, p, "Left", *left)
    _arm(model, p, "Right", *right)
    turn(model, p, "Spine1", Z, twist)
    _lean(model, p, lean)
    return p


def reach_cross(model, fps: float = DEFAULT_FPS) -> np.ndarray:
    """Arms reaching and crossing in front of the body, 5 s: both arms reach forward straight,
    cross in front of the chest, fold (arms crossed), reach forward and up, the right hand
    reaches over to the left with the trunk turning, the left hand to the right, back down."""
    stand = _standing(model)
    keys = [
        (0.0, stand),
        (0.6, _reach(model, (85.0, -40.0), (85.0, -40.0), lean=5.0)),                 # both forward
        (1.2, _reach(model, (80.0, -10.0, 45.0), (75.0, -10.0, 45.0))),              # crossed, straight
        (1.8, _reach(model, (45.0, 85.0, 35.0), (40.0, 85.0, 35.0))),                 # arms folded
        (2.5, _reach(model, (140.0, -35.0), (140.0, -35.0), lean=-5.0)),              # forward and up
        (3.2, _reach(model, (20.0, 10.0), (95.0, -30.0, 60.0), twist=25.0, lean=10.0)),   # right to the left
        (3.9, _reach(model, (95.0, -30.0, 60.0), (20.0, 10.0), twist=-25.0, lean=10.0)),  # left to the right
        (4.4, _reach(model, (35.0, 30.0), (35.0, 30.0))),
        (5.0, stand),
    ]
    return _sample(model, keys, fps)


# name -> function(model, fps=DEFAULT_FPS, **variation) -> poses (F, 3 + D)
MOTIONS = {
    MOTION_NAME: project_motion,
    "walk": walk,
    "run": run,
    "sit-stand": sit_stand,
    "jumping-jacks": jumping_jacks,
    "front-kick": front_kick,
    "pick-up": pick_up,
    "reach-cross": reach_cross,
}
# motions whose body leaves the floor on purpose (the others stand on it in every frame)
AIRBORNE = ("jumping-jacks",)


def arm_poses(model) -> dict[str, np.ndarray]:
    """Whole poses (3 + D,) whose arms are the arm check's fixed alternatives
    (`TrackerSettings.arm_canonical`): "raised" both arms over the head, "out" both held out
    sideways at the shoulders, "forward" both swung forward to the horizontal."""
    forward = _standing(model)
    for side in ("Left", "Right"):
        _arm(model, forward, side, 90.0)
    return {"raised": _jack(model, 1.0), "out": _jack(model, 0.5), "forward": clip_to_limits(model, forward)}
