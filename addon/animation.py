"""Services (stateless functions over bpy data): a motion - core pose vectors (F, 3 + D) - as ONE
Action on a person's rig, written in bulk.

Channels (addon/posing.py's exact mapping): the root bone's `location` (3 curves) and
`rotation_quaternion` (4, sign-continuous over the frames), every other bone's `rotation_euler`
in 'ZYX' mode (3 each; bones without DOFs get constant zero curves so that nothing left on the
pose bones from before leaks into the motion). 7 + 3 (B - 1) F-curves, 97 for the shipped model.

Each F-curve is written with `keyframe_points.add(F)` and one `foreach_set("co", ...)` of the
interleaved (frame, value) float32 pairs, one `foreach_set("interpolation", ...)` (LINEAR: the
motion is sampled, one key per tracked frame, and anything smoother would invent motion between
samples), then `fcurve.update()`. No keyframe_insert loop: 3000 frames x 31 bones take tens of
milliseconds (bench/bench_blender.py).

Blender 4.4+ actions are layered: Action -> slot (one per animated ID) -> layer -> keyframe strip
-> channelbag(slot) -> fcurves. We make one slot for the armature object, one layer, one strip.
Blender 4.2/4.3 (the manifest's minimum) have only the legacy `action.fcurves`: used when the
layered API is absent (not tested here: the test environment is Blender 5.0).

Frames: a frame at time t (s) goes to frame number start + (t - t0) * fps, rounded to whole frames
when that keeps them strictly increasing (timestamps jitter by far less than half a frame), so
a dropped or skipped frame leaves a gap of whole frames; the scene's frame range and rate follow.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from . import posing
from .rig import INFO_KEY, idprop_safe

# BezTriple interpolation enum value of 'LINEAR' (Blender's BEZT_IPO_LIN), for foreach_set
_LINEAR = 1


def frame_numbers(times, fps: float, start: int = 1) -> np.ndarray:
    """Frame numbers (F,) float64 of samples at `times` (F,) seconds, increasing, at `fps` frames/s:
    start + (t - t0) * fps, rounded to whole frames unless two samples would share a frame."""
    t = np.asarray(times, dtype=np.float64).ravel()
    if not len(t):
        return np.zeros(0)
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError("sample times must be finite and strictly increasing")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"frame rate must be positive, got {fps}")
    exact = start + (t - t[0]) * fps
    whole = np.rint(exact)
    return whole if np.all(np.diff(whole) > 0) else exact


def scene_rate(fps: float) -> tuple[int, float]:
    """Blender's (render.fps, render.fps_base) for a rate of `fps` frames/s: fps = fps / fps_base,
    an integer fps and a base near 1 (29.97 -> (30, 1.001))."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"frame rate must be positive, got {fps}")
    whole = max(1, int(round(fps)))
    base = whole / fps
    # timestamps written to microseconds give 30.0000003 fps: that is 30
    return whole, 1.0 if abs(base - 1.0) < 1e-5 else base


def _path(bone: str, channel: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{channel}'


def motion_curves(model, poses) -> list[tuple[str, int, str, np.ndarray]]:
    """(data_path, array_index, group (bone name), values (F,)) of every F-curve of `poses` (F, 3 + D)."""
    ch = posing.pose_channels(model, poses)
    root = posing.root_index(model)
    out = []
    for b, name in enumerate(model.bone_names):
        if b == root:
            out += [(_path(name, "location"), i, name, ch.location[:, i]) for i in range(3)]
            out += [(_path(name, "rotation_quaternion"), i, name, ch.quaternion[:, i]) for i in range(4)]
        else:
            out += [(_path(name, "rotation_euler"), i, name, ch.euler[:, b, i]) for i in range(3)]
    return out


def _fcurve_maker(action, arm_obj):
    """new(data_path, index, group) -> a new F-curve of the object's curves in `action`, and the
    slot they belong to (None on legacy actions)."""
    if hasattr(action, "layers") and hasattr(action, "slots"):
        slot = action.slots.new(id_type="OBJECT", name=arm_obj.name)
        layer = action.layers.new("Layer")
        strip = layer.strips.new(type="KEYFRAME")
        fcurves = strip.channelbag(slot, ensure=True).fcurves
        return (lambda path, index, group: fcurves.new(path, index=index, group_name=group)), slot
    # Blender 4.2 / 4.3: the legacy flat list (its keyword is action_group)
    return (lambda path, index, group: action.fcurves.new(path, index=index, action_group=group)), None


def write_keys(fcurve, frames: np.ndarray, values: np.ndarray) -> None:
    """Keys (frames[i], values[i]) on an empty F-curve, in bulk, LINEAR."""
    n = len(frames)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2], co[1::2] = frames, values
    kp = fcurve.keyframe_points
    kp.add(n)
    kp.foreach_set("co", co)
    kp.foreach_set("interpolation", np.full(n, _LINEAR, dtype=np.int32))
    fcurve.update()


def assign_action(arm_obj, action, slot) -> None:
    """Make `action` (and its `slot`) the object's active action."""
    ad = arm_obj.animation_data or arm_obj.animation_data_create()
    ad.action = action
    # Assigning the slot that is already assigned crashes the bpy 5.0.1 module: only when needed
    if slot is not None and (ad.action_slot is None or ad.action_slot.handle != slot.handle):
        ad.action_slot = action.slots[slot.identifier]


def write_motion(arm_obj, model, poses, frames, name: str | None = None) -> bpy.types.Action:
    """One new Action holding `poses` (F, 3 + D) at frame numbers `frames` (F,) for the rig
    `arm_obj` (built by rig.build_person_rig with `model`), assigned to it. The pose bones'
    rotation modes are set as the mapping needs, and the channels the action does not key
    (locations of non-root bones, scales, unused rotation channels) are reset to rest values."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    frames = np.asarray(frames, dtype=np.float64).ravel()
    if len(poses) != len(frames) or not len(poses):
        raise ValueError(f"{len(poses)} poses for {len(frames)} frame numbers (need at least one of each)")
    if [b.name for b in arm_obj.pose.bones] != list(model.bone_names):
        raise ValueError(f"{arm_obj.name!r} does not have the model's bones")
    curves = motion_curves(model, poses)
    action = bpy.data.actions.new(name or f"{arm_obj.name} motion")
    try:
        new_fcurve, slot = _fcurve_maker(action, arm_obj)
        for path, index, group, values in curves:
            write_keys(new_fcurve(path, index, group), frames, values)
        action.use_frame_range = True
        action.frame_start, action.frame_end = float(frames[0]), float(frames[-1])
        root = posing.root_index(model)
        B = model.n_bones
        bones = arm_obj.pose.bones
        for b, pb in enumerate(bones):
            pb.rotation_mode = posing.ROOT_ROTATION_MODE if b == root else posing.BONE_ROTATION_MODE
        bones.foreach_set("location", np.zeros(3 * B, np.float32))
        bones.foreach_set("scale", np.ones(3 * B, np.float32))
        bones.foreach_set("rotation_quaternion", np.tile(np.float32([1, 0, 0, 0]), B))
        bones.foreach_set("rotation_euler", np.zeros(3 * B, np.float32))
        assign_action(arm_obj, action, slot)
    except BaseException:
        bpy.data.actions.remove(action)
        raise
    return action


def action_fcurves(action, arm_obj=None):
    """The F-curves of `action` for the object's assigned slot (layered actions; the first
    channelbag when no object is given), or the legacy action.fcurves."""
    if not hasattr(action, "layers"):
        return list(action.fcurves)
    slot = None
    if arm_obj is not None and arm_obj.animation_data is not None:
        slot = arm_obj.animation_data.action_slot
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                if slot is None or bag.slot_handle == slot.handle:
                    return list(bag.fcurves)
    return []


def set_scene_range(scene, frames: np.ndarray, fps: float) -> None:
    """The scene's frame range (whole frames covering `frames`) and rate (`fps` frames/s)."""
    scene.render.fps, scene.render.fps_base = scene_rate(fps)
    scene.frame_start = int(math.floor(frames[0]))
    scene.frame_end = int(math.ceil(frames[-1]))
    scene.frame_current = scene.frame_start


def apply_motion(arm_obj, model, poses, times, fps: float, info: dict | None = None, scene=None,
                 start: int = 1, name: str | None = None) -> bpy.types.Action:
    """A whole motion onto a rig: `poses` (F, 3 + D) sampled at `times` (F,) seconds, at a rate
    of `fps` frames/s, as one Action (write_motion) at frames start + (t - t0) * fps; the
    scene's range and rate follow; `info` (JSON-able) goes into the rig's `scan_to_rig` property
    as "motion" and onto the action, with the frame numbers. A previous motion action of ours
    that nothing else uses is removed (after the new one is in place)."""
    scene = scene or bpy.context.scene
    frames = frame_numbers(times, fps, start)
    name = name or f"{arm_obj.name} motion"
    old = arm_obj.animation_data.action if arm_obj.animation_data is not None else None
    action = write_motion(arm_obj, model, poses, frames, name)
    data = idprop_safe({**(info or {}), "action": action.name, "frames": len(frames), "fps": float(fps),
                         "frame_start": float(frames[0]), "frame_end": float(frames[-1])})
    action[INFO_KEY] = data
    arm_obj[INFO_KEY]["motion"] = data
    set_scene_range(scene, frames, fps)
    if old is not None and old != action and INFO_KEY in old and old.users == 0:
        bpy.data.actions.remove(old)
        if action.name != name:                 # "X.001" because the old one had the name
            action.name = name
            arm_obj[INFO_KEY]["motion"]["action"] = action[INFO_KEY]["action"] = action.name
    return action


def apply_track(arm_obj, model, outcome, scene=None, start: int = 1, add_points: bool = True,
                name: str | None = None) -> bpy.types.Action:
    """A tracking run (core.app.pipeline.TrackResult) onto its rig: the frames done as one Action
    (apply_motion), the track's data in the rig's `scan_to_rig` property as "motion" (kind
    "track": sequence, camera_from_model (4x4, the tracker's model frame in the sequence's camera),
    the tracked frame indices, skipped frames, whether it was cancelled, track.json/.bvh written),
    and, with add_points, the first tracked frame's depth points as an object of the rig's
    collection (role "track_points", replacing an earlier one) with the armature's matrix_world:
    poses and points are both in the tracker's model frame, so they stay together wherever the rig
    is placed."""
    from .rig import ROLE_KEY, points_object, remove_ids

    info = {"kind": "track", "sequence": outcome.inputs.get("sequence"), "inputs": outcome.inputs,
            "camera_from_model": np.asarray(outcome.camera_from_model).tolist(),
            "frame_indices": [int(f.index) for f in outcome.frames], "frames_total": int(outcome.n_frames),
            "cancelled": bool(outcome.cancelled), "skipped": list(outcome.skipped),
            "track_json": str(outcome.written[0]) if outcome.written else "",
            "track_bvh": str(outcome.written[1]) if len(outcome.written) > 1 else ""}
    scene = scene or bpy.context.scene
    coll = arm_obj.users_collection[0] if arm_obj.users_collection else scene.collection
    old_points = [o for o in coll.objects if o.get(ROLE_KEY) == "track_points"]
    new_points = None
    if add_points and len(outcome.points):
        new_points = points_object(outcome.points, f"{arm_obj.name} track points", coll)
        new_points[ROLE_KEY] = "track_points"
        new_points.matrix_world = arm_obj.matrix_world
    try:
        action = apply_motion(arm_obj, model, outcome.poses, outcome.times, outcome.fps, info, scene, start,
                              name or f"{arm_obj.name} track")
    except BaseException:
        if new_points is not None:
            remove_ids([new_points, new_points.data])
        raise
    if old_points:
        remove_ids([d for o in old_points for d in (o, o.data)])
    if new_points is not None:
        new_points.name = new_points.data.name = f"{arm_obj.name} track points"
    return action
