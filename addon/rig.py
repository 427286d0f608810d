"""Services (stateless functions over bpy data): the personalized rig of one person.

`build_person_rig` makes a collection holding
- an armature object (role "armature"): the model's bones at the person's joints, with the
  model's rest frames (see addon/posing.py), parented as the model's chain, not connected, all
  deforming; the root in QUATERNION rotation mode, the other bones in 'ZYX' Euler mode;
- the person's rest mesh (role "body"), parented to the armature, with an Armature modifier and
  one vertex group per bone holding the model's skin weights;
- optionally the depth points (role "points"): a mesh of vertices only, in the model frame.

The armature object also carries the fitted body's measurements (core.fit.measure), metres, one
custom property each: `scan_to_rig_height_m`, `scan_to_rig_chest_m`, ... (see set_measurements);
they are those of the shape the rig was built with (the shape sliders do not change them).

Rig choice (core/body/rigs.py): `rig_name` "cmu_mb" (the default, the tracker's skeleton) builds
the model's bones as above; any other rig (game_engine, mixamo, default, rigify) gets that rig's
bones at the person's joints by its own regressor, with the rig file's rolls (its rest frames are
core.body.rigs.OutputRig.frames), all deforming, every pose bone in QUATERNION mode, and that rig's
skin weights. Its name is in the rig's `scan_to_rig` property ("rig"). The model's motion goes onto
such a rig by core.body.retarget.motion_to_rig (`write_rig_motion`, `apply_rig_motion`,
`apply_rig_track`); the shape
sliders are made only for cmu_mb rigs (addon/shape.py moves the model's bones).

The model frame is Blender's world frame (metres, Z up, the person faces -Y); every object has the
identity transform unless `matrix_world` places the model frame elsewhere (a scan object's frame).
Bone data, pose channels and mesh vertices are always in the model frame (armature space).
The person's data is on the armature object and the collection as the custom property
`scan_to_rig` (see `rig_info`), so other operators (tracking, export) find the model and the
shape. All bulk data goes through foreach_set with numpy buffers.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from ..core.body.retarget import motion_to_rig
from ..core.body.rigs import DEFAULT_RIG, get_rig
from ..core.fit.measure import MEASUREMENTS, measure_body
from . import posing

INFO_KEY = "scan_to_rig"           # custom property: dict of the person's data
ROLE_KEY = "scan_to_rig_role"      # custom property on each object: "armature", "body", "points"
INFO_VERSION = 1
MEASUREMENT_KEY = "scan_to_rig_{}_m"   # custom property on the armature: one measurement, metres


@dataclass
class PersonRig:
    """The datablocks of one personalized rig (points is None when no points were given)."""

    collection: bpy.types.Collection
    armature: bpy.types.Object
    mesh: bpy.types.Object
    points: bpy.types.Object | None


# --- edit mode ---------------------------------------------------------------------------------

class edit_bones_of:
    """Context manager: the armature object in Edit mode (one switch in, one out), yielding its
    edit bones. Works in background mode: the mode switch runs in a context override, with the
    armature made the view layer's active object for the switch (Blender's mode switch needs
    that) and the previous active object restored after. The armature's previous mode comes back;
    the switches push no undo steps."""

    def __init__(self, arm_obj: bpy.types.Object, context=None):
        self.obj = arm_obj
        self.context = context or bpy.context
        self.mode = arm_obj.mode

    def _set_mode(self, mode: str):
        view_layer = self.context.view_layer
        with self.context.temp_override(active_object=self.obj, object=self.obj,
                                        selected_objects=[self.obj], selected_editable_objects=[self.obj]):
            # positional args: execution context, undo=False (no undo step per switch)
            bpy.ops.object.mode_set("EXEC_DEFAULT", False, mode=mode)
        if self.obj.mode != mode:
            raise RuntimeError(f"could not switch {self.obj.name!r} to {mode} mode (is it in view "
                               f"layer {view_layer.name!r}, and is no other object in Edit mode?)")

    def __enter__(self):
        if self.mode == "EDIT":
            return self.obj.data.edit_bones
        objects = self.context.view_layer.objects
        self.active = objects.active
        other = self.active is not None and self.active != self.obj and self.active.mode == "EDIT"
        if other:
            raise RuntimeError(f"{self.active.name!r} is in Edit mode: leave it first")
        objects.active = self.obj
        try:
            self._set_mode("EDIT")
        except BaseException:
            objects.active = self.active
            raise
        return self.obj.data.edit_bones

    def __exit__(self, *exc):
        if self.mode != "EDIT":
            try:
                self._set_mode(self.mode if self.mode in ("OBJECT", "POSE") else "OBJECT")
            finally:
                self.context.view_layer.objects.active = self.active
        return False


def write_rest_bones(edit_bones, rest: posing.RestBones) -> None:
    """Heads, tails and rolls (B,) of existing edit bones, in bone order, in bulk."""
    edit_bones.foreach_set("head", rest.heads.astype(np.float32).ravel())
    edit_bones.foreach_set("tail", rest.tails.astype(np.float32).ravel())
    edit_bones.foreach_set("roll", rest.rolls.astype(np.float32))


# --- the shape sliders' data (addon/shape.py moves the body with them) ----------------------------

SLIDERS = "scan_to_rig_shape"          # the Object collection property of the sliders (addon/props.py)


def sigmas(model) -> np.ndarray:
    """Standard deviation (R,) of each shape coefficient in the model's distribution."""
    return np.sqrt(np.maximum(model.variances, 1e-30))


def init_sliders(arm_obj, model, shape) -> None:
    """Fill the rig's sliders with `shape` (R,), in standard deviations, without triggering their
    update callbacks (a no-op when the add-on's properties are not registered)."""
    if not hasattr(arm_obj, SLIDERS):
        return
    items = getattr(arm_obj, SLIDERS)
    items.clear()
    for i, v in enumerate(np.asarray(shape) / sigmas(model)):
        item = items.add()
        item.name = f"Shape {i + 1}"
        item["value"] = float(v)      # ID-property write: no update callback per item


# --- building ------------------------------------------------------------------------------------

def _new_bones(obj: bpy.types.Object, names, parents, rest: posing.RestBones, context) -> None:
    """Bones `names` in the empty armature of `obj` at `rest`, parented by `parents` (B,) (-1: a
    root), not connected, deforming."""
    with edit_bones_of(obj, context) as ebs:
        bones = [ebs.new(n) for n in names]        # one call per bone, not per vertex
        write_rest_bones(ebs, rest)
        for b, eb in enumerate(bones):
            p = int(parents[b])
            eb.parent = bones[p] if p >= 0 else None
            eb.use_connect = False
            eb.use_deform = True


def _add_bones(obj: bpy.types.Object, model, shape, context) -> None:
    """The model's bones in the empty armature of `obj`: at the person's joints, the model's rest
    frames, parented as the model's chain, not connected, deforming; rotation modes as posing.py
    maps the pose vector."""
    _new_bones(obj, model.bone_names, model.parents, posing.rest_bones(model, shape), context)
    root = posing.root_index(model)
    for b, pb in enumerate(obj.pose.bones):
        pb.rotation_mode = posing.ROOT_ROTATION_MODE if b == root else posing.BONE_ROTATION_MODE


def _add_rig_bones(obj: bpy.types.Object, out_rig, model, shape, context) -> None:
    """The bones of an output rig (core.body.rigs.OutputRig) in the empty armature of `obj`: at
    the joints of the body of `shape` (R,), the rig file's rolls, parented as the rig's tree, not
    connected, deforming; every pose bone in QUATERNION mode (write_rig_motion keys quaternions)."""
    heads, tails = out_rig.joints(model, shape)
    rest = posing.RestBones(heads=heads, tails=tails, rolls=np.asarray(out_rig.roll),
                            frames=out_rig.frames(heads, tails))
    _new_bones(obj, out_rig.bone_names, out_rig.parents, rest, context)
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"


def rig_of(arm_obj) -> str:
    """The output rig an armature was built as ("cmu_mb" for rigs built before rig choice)."""
    return str(arm_obj[INFO_KEY].get("rig", DEFAULT_RIG)) if INFO_KEY in arm_obj else DEFAULT_RIG


def scene_rig_name(context) -> str:
    """The panel's Rig choice (Scene.scan_to_rig.rig), or cmu_mb when the add-on's properties
    are not registered."""
    settings = getattr(context.scene, "scan_to_rig", None)
    return str(getattr(settings, "rig", DEFAULT_RIG) or DEFAULT_RIG)


def write_rig_pose(arm_obj, location: np.ndarray, quaternion: np.ndarray) -> None:
    """Pose channels of every bone: location (B, 3), quaternion (B, 4) (w, x, y, z), in bulk."""
    bones = arm_obj.pose.bones
    B = len(bones)
    bones.foreach_set("location", np.asarray(location, np.float32).ravel())
    bones.foreach_set("rotation_quaternion", np.asarray(quaternion, np.float32).ravel())
    bones.foreach_set("scale", np.ones(3 * B, np.float32))
    arm_obj.update_tag()


def write_rig_motion(arm_obj, model, shape, poses, frames, name: str | None = None,
                     follow_joints: bool | None = None):
    """One new Action, assigned to `arm_obj` (an output rig built by build_person_rig): the model's
    pose vectors `poses` (F, 3 + D) carried onto the rig (core.body.retarget.motion_to_rig), keyed
    at frame numbers `frames` (F,): every bone's location (3 curves) and rotation_quaternion (4),
    written in bulk (animation.write_keys). follow_joints (None: the panel's Follow Joints) keys
    every head where the model carries it, not rotations alone. Returns the action and the
    RigMotion."""
    from . import animation

    out_rig = get_rig(rig_of(arm_obj), model)
    if [b.name for b in arm_obj.pose.bones] != list(out_rig.bone_names):
        raise ValueError(f"{arm_obj.name!r} does not have the bones of the rig {out_rig.name!r}")
    frames = np.asarray(frames, dtype=np.float64).ravel()
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    if len(poses) != len(frames) or not len(poses):
        raise ValueError(f"{len(poses)} poses for {len(frames)} frame numbers (need at least one of each)")
    if follow_joints is None:
        settings = getattr(bpy.context.scene, "scan_to_rig", None)
        follow_joints = bool(getattr(settings, "rig_follow_joints", False))
    motion = motion_to_rig(model, shape, poses, out_rig, follow_joints=follow_joints)
    action = bpy.data.actions.new(name or f"{arm_obj.name} motion")
    try:
        new_fcurve, slot = animation._fcurve_maker(action, arm_obj)
        for b, bone in enumerate(out_rig.bone_names):
            for i in range(3):
                animation.write_keys(new_fcurve(animation._path(bone, "location"), i, bone),
                                     frames, motion.location[:, b, i])
            for i in range(4):
                animation.write_keys(new_fcurve(animation._path(bone, "rotation_quaternion"), i, bone),
                                     frames, motion.quaternion[:, b, i])
        action.use_frame_range = True
        action.frame_start, action.frame_end = float(frames[0]), float(frames[-1])
        for pb in arm_obj.pose.bones:
            pb.rotation_mode = "QUATERNION"
        write_rig_pose(arm_obj, motion.location[0], motion.quaternion[0])
        animation.assign_action(arm_obj, action, slot)
    except BaseException:
        bpy.data.actions.remove(action)
        raise
    return action, motion


def apply_rig_motion(arm_obj, model, poses, times, fps: float, info: dict | None = None, scene=None,
                     start: int = 1, name: str | None = None, follow_joints: bool | None = None):
    """A whole motion of the model, `poses` (F, 3 + D) at `times` (F,) seconds and `fps` frames/s,
    onto a rig of any kind: cmu_mb rigs through animation.apply_motion, the others as one Action
    of write_rig_motion (the rig's current shape) at frames start + (t - t0) * fps. The scene's
    range and rate follow; `info` (JSON-able) goes into the rig's `scan_to_rig` property as
    "motion" and onto the action, with the frame numbers; a previous motion action of ours that
    nothing else uses is removed."""
    from . import animation

    if rig_of(arm_obj) == DEFAULT_RIG:
        return animation.apply_motion(arm_obj, model, poses, times, fps, info, scene, start, name)
    scene = scene or bpy.context.scene
    frames = animation.frame_numbers(times, fps, start)
    shape = np.asarray(arm_obj[INFO_KEY]["shape"], dtype=np.float64)
    name = name or f"{arm_obj.name} motion"
    old = arm_obj.animation_data.action if arm_obj.animation_data is not None else None
    action, _ = write_rig_motion(arm_obj, model, shape, poses, frames, name, follow_joints)
    data = idprop_safe({**(info or {}), "rig": rig_of(arm_obj), "action": action.name,
                        "frames": len(frames), "fps": float(fps),
                        "frame_start": float(frames[0]), "frame_end": float(frames[-1])})
    action[INFO_KEY] = data
    arm_obj[INFO_KEY]["motion"] = data
    animation.set_scene_range(scene, frames, fps)
    if old is not None and old != action and INFO_KEY in old and old.users == 0:
        bpy.data.actions.remove(old)
    return action


def apply_rig_track(arm_obj, model, outcome, scene=None, start: int = 1, add_points: bool = True,
                    name: str | None = None, follow_joints: bool | None = None):
    """A tracking run (core.app.pipeline.TrackResult or the track.json reader's outcome) onto an
    output rig that is not cmu_mb: the frames as one Action (apply_rig_motion), the track's data
    in the rig's `scan_to_rig` property as "motion" (kind "track"), and with add_points the first
    tracked frame's depth points (role "track_points") as animation.apply_track does for cmu_mb
    rigs."""
    scene = scene or bpy.context.scene
    info = {"kind": "track", "inputs": getattr(outcome, "inputs", {}),
            "frame_indices": [int(f.index) for f in outcome.frames]}
    action = apply_rig_motion(arm_obj, model, outcome.poses, outcome.times, outcome.fps, info, scene, start,
                              name or f"{arm_obj.name} track", follow_joints)
    if add_points and len(getattr(outcome, "points", ())):
        coll = arm_obj.users_collection[0] if arm_obj.users_collection else scene.collection
        old_points = [o for o in coll.objects if o.get(ROLE_KEY) == "track_points"]
        pts = points_object(outcome.points, f"{arm_obj.name} track points", coll)
        pts[ROLE_KEY] = "track_points"
        pts.matrix_world = arm_obj.matrix_world
        remove_ids([d for o in old_points for d in (o, o.data)])
    return action


def skin_vertex_groups(obj: bpy.types.Object, model) -> None:
    """One vertex group per bone (model.bone_names) holding the sparse skin weights (P, B); `model`
    is the body model or an output rig (core.body.rigs.OutputRig: the same two fields).

    VertexGroup.add takes one weight for a list of vertices; the weights here are almost all
    distinct (13286 distinct values among 23905 entries), so one call per entry takes about 2/3
    of the time of one call per distinct weight (20 vs 30 ms; bench/bench_blender.py). The bpy
    API has no bulk setter for vertex-group weights (they are not exposed as attributes)."""
    W = model.weights.tocsc()
    for b, name in enumerate(model.bone_names):
        group = obj.vertex_groups.new(name=name)
        lo, hi = W.indptr[b], W.indptr[b + 1]
        add = group.add
        for i, w in zip(W.indices[lo:hi].tolist(), W.data[lo:hi].tolist()):
            add((i,), w, "REPLACE")


def body_mesh(model, shape, name: str) -> bpy.types.Mesh:
    """The person's rest mesh (model.rest_vertices(shape)) with the model's quads and UVs."""
    verts = model.rest_vertices(shape)
    quads = np.asarray(model.quads)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", verts.astype(np.float32).ravel())
    me.loops.add(quads.size)
    me.loops.foreach_set("vertex_index", quads.astype(np.int32).ravel())
    me.polygons.add(len(quads))
    me.polygons.foreach_set("loop_start", np.arange(0, quads.size, 4, dtype=np.int32))
    me.update(calc_edges=True)
    if len(model.uvs) == len(quads):
        uv = me.uv_layers.new(name="UVMap")
        uv.data.foreach_set("uv", np.asarray(model.uvs, np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.ones(len(quads), dtype=bool))
    if me.validate(verbose=False):       # True when Blender had to repair something
        bpy.data.meshes.remove(me)
        raise ValueError("the model's faces do not form a valid Blender mesh")
    return me


def points_object(points: np.ndarray, name: str, collection) -> bpy.types.Object:
    """A mesh object with vertices only at `points` (N, 3), metres, world frame."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(pts))
    me.vertices.foreach_set("co", pts.ravel())
    me.update()
    obj = bpy.data.objects.new(name, me)
    obj[ROLE_KEY] = "points"
    collection.objects.link(obj)
    return obj


def set_pose(arm_obj: bpy.types.Object, model, pose) -> None:
    """Pose the rig as the core pose vector `pose` (3 + D,): root location and quaternion, every
    other bone's 'ZYX' Euler angles (posing.pose_channels), written in bulk."""
    ch = posing.pose_channels(model, pose)
    B = model.n_bones
    root = posing.root_index(model)
    loc = np.zeros((B, 3))
    loc[root] = ch.location[0]
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (B, 1))
    quat[root] = ch.quaternion[0]
    bones = arm_obj.pose.bones
    bones.foreach_set("location", loc.astype(np.float32).ravel())
    bones.foreach_set("rotation_quaternion", quat.astype(np.float32).ravel())
    bones.foreach_set("rotation_euler", ch.euler[0].astype(np.float32).ravel())
    bones.foreach_set("scale", np.ones(3 * B, np.float32))
    arm_obj.update_tag()


def build_person_rig(model, shape, pose=None, *, name: str = "Person", points=None, parent=None,
                     info: dict | None = None, matrix_world=None, context=None,
                     rig_name: str | None = None) -> PersonRig:
    """Build the rig of one person (see the module docstring) and return its datablocks.

    model: core.body.model.BodyModel; shape (R,) its coefficients; pose (3 + D,) or None (rest pose);
    points (N, 3) model-frame points to show beside it, or None; parent: the collection to put
    the new collection in (default: the scene's); info: extra JSON-able data for the `scan_to_rig`
    custom property (e.g. model_path, model_sha256, inputs, person_json); matrix_world (4, 4):
    where the model frame goes in the scene, set on the armature and the points objects (default
    identity: the model frame is the world frame); rig_name: the output rig (core.body.rigs
    RIG_NAMES; None = the panel's Rig choice, scene_rig_name). The new armature is made the active,
    selected object. On failure nothing is left behind."""
    context = context or bpy.context
    shape = posing.coefficients(model, shape)
    rig_name = rig_name or scene_rig_name(context)
    out_rig = None if rig_name == DEFAULT_RIG else get_rig(rig_name, model)   # InputError if unknown
    if pose is not None and np.shape(pose) != (model.dofs.size,):
        raise ValueError(f"pose has shape {np.shape(pose)}, the model has {model.dofs.size} parameters")
    created = []
    try:
        coll = bpy.data.collections.new(name)
        created.append(coll)
        (parent or context.scene.collection).children.link(coll)
        arm = bpy.data.armatures.new(f"{name} rig")
        created.append(arm)
        arm.display_type = "OCTAHEDRAL"
        arm_obj = bpy.data.objects.new(f"{name} rig", arm)
        created.append(arm_obj)
        arm_obj.show_in_front = True
        arm_obj[ROLE_KEY] = "armature"
        coll.objects.link(arm_obj)
        if out_rig is None:
            _add_bones(arm_obj, model, shape, context)
        else:
            _add_rig_bones(arm_obj, out_rig, model, shape, context)
        me = body_mesh(model, shape, name)
        created.append(me)
        body = bpy.data.objects.new(name, me)
        created.append(body)
        body[ROLE_KEY] = "body"
        coll.objects.link(body)
        body.parent = arm_obj
        mod = body.modifiers.new("Armature", "ARMATURE")
        mod.object = arm_obj
        skin_vertex_groups(body, model if out_rig is None else out_rig)
        pts = None
        if points is not None and len(points):
            pts = points_object(points, f"{name} points", coll)
            created += [pts, pts.data]
        data = {"version": INFO_VERSION, "rig": rig_name,
                "bone_names": list(model.bone_names if out_rig is None else out_rig.bone_names),
                "shape": [float(x) for x in shape], "fitted_shape": [float(x) for x in shape],
                "pose": [float(x) for x in (model.zero_pose() if pose is None else pose)]}
        data.update(idprop_safe(info or {}))
        arm_obj[INFO_KEY] = data
        set_measurements(arm_obj, model, shape)
        # the collection points to its armature and holds what never changes (no shape: the
        # sliders change the armature's copy)
        coll[INFO_KEY] = {"armature": arm_obj,
                          **{k: v for k, v in data.items() if k not in ("bone_names", "shape", "fitted_shape", "pose")}}
        if out_rig is None:
            init_sliders(arm_obj, model, shape)
        if matrix_world is not None:
            import mathutils

            M = mathutils.Matrix(np.asarray(matrix_world, dtype=np.float64).tolist())
            arm_obj.matrix_world = M
            if pts is not None:
                pts.matrix_world = M
        if pose is not None and out_rig is None:
            set_pose(arm_obj, model, pose)
        elif pose is not None:
            m = motion_to_rig(model, shape, np.asarray(pose)[None], out_rig)
            write_rig_pose(arm_obj, m.location[0], m.quaternion[0])
        for o in context.view_layer.objects:
            o.select_set(False)
        arm_obj.select_set(True)
        context.view_layer.objects.active = arm_obj
    except BaseException:
        remove_ids(created)
        raise
    return PersonRig(collection=coll, armature=arm_obj, mesh=body, points=pts)


def set_measurements(arm_obj, model, shape) -> dict:
    """The body measurements of the rest body of `shape` (R,) (core.fit.measure.measure_body,
    metres) as custom properties of the armature object, one per measurement:
    `scan_to_rig_<name>_m` (e.g. scan_to_rig_height_m), in MEASUREMENTS' order; returns them."""
    values = measure_body(model, model.rest_vertices(shape))
    out = {}
    for name in MEASUREMENTS:
        out[name] = arm_obj[MEASUREMENT_KEY.format(name)] = float(values[name])
    return out


def rig_measurements(arm_obj) -> dict:
    """{name: metres} of the measurements stored on the armature (set_measurements); the names
    not stored are left out."""
    return {name: float(arm_obj[MEASUREMENT_KEY.format(name)]) for name in MEASUREMENTS
            if MEASUREMENT_KEY.format(name) in arm_obj}


def idprop_safe(value):
    """A JSON-able value as ID properties hold it: None -> '', tuples -> lists, numpy -> lists."""
    if value is None:
        return ""
    if isinstance(value, dict):
        return {str(k): idprop_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [idprop_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return idprop_safe(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def remove_ids(ids) -> None:
    """Remove datablocks (any of them may already be gone)."""
    alive = []
    for i in ids:
        try:
            i.name                                  # raises ReferenceError once removed
            alive.append(i)
        except ReferenceError:
            pass
    if alive:
        bpy.data.batch_remove(alive)


# --- finding a rig ---------------------------------------------------------------------------------

def rig_armature(obj) -> bpy.types.Object | None:
    """The rig's armature object for any of its objects (or the armature itself), else None."""
    while obj is not None:
        if obj.get(ROLE_KEY) == "armature" and INFO_KEY in obj:
            return obj
        if obj.get(ROLE_KEY) in ("points", "track_points"):
            for coll in obj.users_collection:
                arm = coll[INFO_KEY].get("armature") if INFO_KEY in coll else None
                if isinstance(arm, bpy.types.Object):
                    return arm
            return None
        obj = obj.parent
    return None


def rig_body(arm_obj) -> bpy.types.Object | None:
    """The rig's skinned mesh object (the child with role "body" deformed by `arm_obj`)."""
    for child in arm_obj.children:
        if child.get(ROLE_KEY) == "body":
            return child
    return None


def rig_info(arm_obj) -> dict:
    """The person's data stored on the armature, as plain Python: version, bone_names, shape
    (the current coefficients, R; the sliders change it), fitted_shape (as fitted), pose
    (3 + D, the pose it was built in) and whatever `info` the builder got (the operator stores
    model_path ('' = the shipped model), model_sha256, view, inputs, person_json ('' = none
    written) and fit statistics). The collection's `scan_to_rig` holds "armature" (the object)
    and the same, minus bone_names, shape, fitted_shape and pose."""
    return arm_obj[INFO_KEY].to_dict()


def find_rigs(scene=None) -> list:
    """Armature objects of the personalized rigs in the scene."""
    scene = scene or bpy.context.scene
    return [o for o in scene.objects if o.get(ROLE_KEY) == "armature" and INFO_KEY in o]
