"""Services: a personalized rig (armature + skinned body + its active action) as GLB or FBX, with
the settings game engines need, through Blender's own exporters (one operator call each).

Axes and units. Blender's frame is Z up with the person facing -Y. Both files are Y up with the
person facing +Z, which is glTF's convention ("the front of an asset faces +Z") and what Unity and
Unreal's FBX importers turn into their forward axis:
- glTF: `export_yup` (glTF is always metres, Y up); skins and the active action sampled at every
  frame (keys are one per frame already, so sampling is exact).
- FBX: axis_forward '-Z', axis_up 'Y' (Blender's +Y becomes FBX -Z, +Z becomes +Y); no leaf bones;
  the animation baked (bake_anim, every bone, no simplification, only the active action, no NLA);
  armature node type NULL (a plain transform node, as game engines expect); apply_unit_scale with
  'FBX_SCALE_UNITS': the file's unit is the metre (UnitScaleFactor 100, read back with Blender's
  FBX parser) with the geometry and keys in metres and every node at scale 1, so engines import
  metres at scale 1 and Blender's importer gives back metres (the Unreal preset writes
  centimetres instead, see engines.py). Mesh modifiers are not applied (the
  Armature modifier is the skin, exported as FBX skin clusters); smoothing by face.

Engine presets (addon/engines.py: Unity, Unreal, glTF for the web) change these settings and
may change what is written: the export then works on temporary copies of the armature and body
(`_export_copies`), under the rig's own names (the originals are renamed for the moment), with
the body unparented for glTF (a skinned mesh must be a root node: the validator's
NODE_SKINNED_MESH_NON_ROOT), a root bone added and the data in centimetres for Unreal, the data
turned Y up (no rotated node) and optionally the T-pose rest for Unity; the copies are removed
afterwards and the originals get their names back. Plain GLB exports take
the same unparented copy, so every GLB passes the validator without warnings.

`export_rig` selects only the rig's armature and body (not the depth points), exports with
`use_selection`, and restores the selection, the active object, the object mode and the current
frame afterwards, also when the export fails. The file is written to a temporary name beside the
destination and moved into place (core.io.files.atomic_path).
"""
from __future__ import annotations

from pathlib import Path

import bpy

from . import engines
from .rig import edit_bones_of, remove_ids, rig_body
from ..core.errors import InputError
from ..core.io.files import atomic_path

FORMATS = {"GLB": ".glb", "FBX": ".fbx"}

GLTF_SETTINGS = dict(
    export_format="GLB", use_selection=True, export_yup=True, export_apply=False,
    export_animations=True, export_animation_mode="ACTIVE_ACTIONS", export_force_sampling=True,
    export_frame_step=1, export_anim_slide_to_zero=False, export_skins=True, export_def_bones=False,
    export_leaf_bone=False, export_rest_position_armature=True, export_texcoords=True, export_normals=True,
    export_cameras=False, export_lights=False, export_extras=False, check_existing=False,
)
FBX_SETTINGS = dict(
    use_selection=True, object_types={"ARMATURE", "MESH"}, global_scale=1.0, apply_unit_scale=True,
    apply_scale_options="FBX_SCALE_UNITS", axis_forward="-Z", axis_up="Y", use_space_transform=True,
    bake_space_transform=False, use_mesh_modifiers=False, mesh_smooth_type="FACE", add_leaf_bones=False,
    primary_bone_axis="Y", secondary_bone_axis="X", use_armature_deform_only=False, armature_nodetype="NULL",
    bake_anim=True, bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
    bake_anim_force_startend_keying=True, bake_anim_step=1.0, bake_anim_simplify_factor=0.0,
    use_custom_props=False, path_mode="AUTO", embed_textures=False, use_metadata=True, check_existing=False,
)


def export_format(filepath: str, fmt: str | None = None) -> str:
    """'GLB' or 'FBX': `fmt` when given, else from the file's suffix; InputError when they disagree
    or neither says."""
    suffix = Path(filepath).suffix.lower()
    by_suffix = {v: k for k, v in FORMATS.items()}.get(suffix)
    if fmt:
        fmt = fmt.upper()
        if fmt not in FORMATS:
            raise InputError(filepath, f"unknown export format {fmt!r} (GLB or FBX)")
        if suffix and by_suffix != fmt:
            raise InputError(filepath, f"the file name ends in {suffix!r} but the format is {fmt} "
                                       f"(use {FORMATS[fmt]})")
        return fmt
    if by_suffix is None:
        raise InputError(filepath, "cannot tell the export format: the file name must end in .glb or .fbx")
    return by_suffix


class _kept_state:
    """Context manager: restores the view layer's selection, active object, the active object's
    mode and the scene's current frame on exit."""

    def __init__(self, context):
        self.context = context

    def __enter__(self):
        vl = self.context.view_layer
        self.selected = [o for o in vl.objects if o.select_get()]
        self.active = vl.objects.active
        self.mode = self.active.mode if self.active is not None else "OBJECT"
        self.frame = (self.context.scene.frame_current, self.context.scene.frame_subframe)
        if self.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        return self

    def __exit__(self, *exc):
        vl = self.context.view_layer
        for o in vl.objects:
            o.select_set(o in self.selected)
        vl.objects.active = self.active
        if self.active is not None and self.mode != "OBJECT" and self.active.mode != self.mode:
            bpy.ops.object.mode_set(mode=self.mode)
        self.context.scene.frame_set(self.frame[0], subframe=self.frame[1])
        return False


_TMP_SUFFIX = " (scan_to_rig export)"


class _export_copies:
    """Context manager: temporary copies of the rig's armature and body for an export, linked to a
    temporary collection of the scene, yielding [armature copy, body copy]. The copies carry the
    originals' names (the originals are renamed while they exist) or the preset's armature name;
    the body copy is unparented when `unparent` (its world matrix kept, the Armature modifier
    pointing to the armature copy); then, as the preset says, its root bone is added, the data is
    scaled to its file unit (the scene's unit set to match while the copies exist), the T-pose
    becomes the rest (`tpose`, addon/retarget_user.py) and the data is turned Y up. Everything is
    removed on exit and the names and units come back, also when the export fails."""

    def __init__(self, context, arm_obj, body, preset, unparent: bool, tpose: bool):
        self.context, self.arm, self.body, self.preset = context, arm_obj, body, preset
        self.unparent, self.tpose = unparent, tpose
        self.created, self.renamed = [], []

    def _rename_away(self, obj, name):
        self.renamed.append((obj, obj.name))
        obj.name = name[:63 - len(_TMP_SUFFIX)] + _TMP_SUFFIX

    def __enter__(self):
        try:
            return self._make()
        except BaseException:
            self.__exit__()
            raise

    def _make(self):
        coll = bpy.data.collections.new("scan_to_rig export")
        self.created.append(coll)
        self.context.scene.collection.children.link(coll)
        arm_name = (self.preset.armature_name if self.preset and self.preset.armature_name else self.arm.name)
        arm_copy = self.arm.copy()
        arm_copy.data = self.arm.data.copy()
        self.created += [arm_copy, arm_copy.data]
        for key in list(arm_copy.keys()):
            del arm_copy[key]                      # not a rig of ours: rig_armature must not find it
        clash = bpy.data.objects.get(arm_name)
        if clash is not None:
            self._rename_away(clash, arm_name)
        arm_copy.name = arm_name
        coll.objects.link(arm_copy)
        out = [arm_copy]
        if self.body is not None:
            body_copy = self.body.copy()
            self.created.append(body_copy)
            for key in list(body_copy.keys()):
                del body_copy[key]
            name = self.body.name
            self._rename_away(self.body, name)
            body_copy.name = name
            coll.objects.link(body_copy)
            for mod in body_copy.modifiers:
                if mod.type == "ARMATURE" and mod.object == self.arm:
                    mod.object = arm_copy
            if self.unparent:
                body_copy.parent = None
                body_copy.matrix_world = self.body.matrix_world
            else:
                body_copy.parent = arm_copy
            out.append(body_copy)
        if self.preset is not None and self.preset.root_bone:
            add_root_bone(arm_copy, self.preset.root_bone, self.body, self.context)
        if self.preset is not None and self.preset.metres_per_unit != 1.0:
            self.created += scale_copies(out, 1.0 / self.preset.metres_per_unit, self.context)
            units = self.context.scene.unit_settings
            self.units = (units.system, units.scale_length)
            # the exporter's file unit is the scene's: 1 scene unit = metres_per_unit metres
            units.system, units.scale_length = "METRIC", self.preset.metres_per_unit
        if self.tpose:
            from .retarget_user import tpose_rest

            self.created += tpose_rest(arm_copy, out[1] if len(out) > 1 else None, self.context)
        if self.preset is not None and self.preset.yup_data:
            self.created += yup_data(out, self.context)
        self.context.view_layer.update()
        return out

    units = None

    def __exit__(self, *exc):
        if self.units is not None:
            units = self.context.scene.unit_settings
            units.system, units.scale_length = self.units
        remove_ids(self.created)
        for obj, name in reversed(self.renamed):
            obj.name = name
        return False


def yup_data(objects, context=None) -> list:
    """Export copies [armature, body] with their data turned Y up (-90 deg about x: bones with
    their rolls, the mesh) and their objects turned back (+90 deg), so the world is unchanged
    and the FBX exporter's Z-up-to-Y-up turn cancels on the nodes: no node carries a rotation.
    The bones' pose channels are in their own rest frames, which turn with them, so the motion
    needs no change. The body gets a turned copy of its mesh; returns it (for removal)."""
    import math

    import mathutils

    turn = mathutils.Matrix.Rotation(math.pi / 2, 4, "X")
    back = turn.inverted()
    arm, body = objects[0], (objects[1] if len(objects) > 1 else None)
    body_world = body.matrix_world.copy() if body is not None else None
    with edit_bones_of(arm, context) as ebs:
        for eb in ebs:                               # a loop over bones
            eb.transform(back)
    arm.matrix_world = arm.matrix_world @ turn
    created = []
    if body is not None:
        me = body.data.copy()
        created.append(me)
        me.transform(back)
        body.data = me
        body.matrix_world = body_world @ turn
    return created


def scale_copies(objects, factor: float, context=None) -> list:
    """Lengths of export copies [armature, body] multiplied by `factor` in their data (bone heads
    and tails, mesh vertices, the objects' translations, the motion's location keys), so that a
    file written with scene unit 1/factor m has every node at scale 1. The body's mesh and the
    action are replaced by scaled copies; returns the new datablocks (for removal)."""
    import numpy as np

    from .animation import action_fcurves, assign_action

    arm, body = objects[0], (objects[1] if len(objects) > 1 else None)
    created = []
    with edit_bones_of(arm, context) as ebs:
        for attr in ("head", "tail"):
            v = np.empty(3 * len(ebs), np.float32)
            ebs.foreach_get(attr, v)
            ebs.foreach_set(attr, v * factor)
    for obj in objects:
        M = obj.matrix_world.copy()
        M.translation *= factor
        obj.matrix_world = M
    if body is not None:
        me = body.data.copy()
        created.append(me)
        co = np.empty(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", co)
        me.vertices.foreach_set("co", co * factor)
        me.update()
        body.data = me
    ad = arm.animation_data
    if ad is not None and ad.action is not None:
        action = ad.action.copy()
        created.append(action)
        assign_action(arm, action, action.slots[ad.action_slot.identifier] if getattr(ad, "action_slot", None)
                      else None)
        for fc in action_fcurves(action, arm):
            if fc.data_path.endswith(".location"):
                kp = fc.keyframe_points
                co = np.empty(2 * len(kp), np.float32)
                kp.foreach_get("co", co)
                co[1::2] *= factor
                kp.foreach_set("co", co)
                for h in ("handle_left", "handle_right"):
                    kp.foreach_get(h, co)
                    co[1::2] *= factor
                    kp.foreach_set(h, co)
                fc.update()
    return created


def add_root_bone(arm_obj, name: str, body=None, context=None) -> bool:
    """A bone `name` as the new root of `arm_obj`'s armature: at the floor (the lowest point of
    `body`'s rest mesh, else z = 0 in armature space) below the old root's head, its tail 10 cm
    along +Y (an identity rest frame), not deforming; the old roots become its children. Nothing
    is added when the only root is already called `name` (any case); returns whether a bone was
    added."""
    import numpy as np

    roots = [b for b in arm_obj.data.bones if b.parent is None]
    if len(roots) == 1 and roots[0].name.lower() == name.lower():
        return False
    floor = 0.0
    if body is not None and len(body.data.vertices):
        co = np.empty(3 * len(body.data.vertices), np.float32)
        body.data.vertices.foreach_get("co", co)
        M = np.linalg.inv(np.array(arm_obj.matrix_world)) @ np.array(body.matrix_world)
        floor = float((co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3])[:, 2].min())
    x, y = roots[0].head_local[0], roots[0].head_local[1]
    with edit_bones_of(arm_obj, context) as ebs:
        root = ebs.new(name)
        root.head, root.tail, root.roll = (x, y, floor), (x, y + 0.1, floor), 0.0
        root.use_deform = False
        for eb in ebs:
            if eb.parent is None and eb != root:
                eb.parent = root
                eb.use_connect = False
    return True


def export_rig(arm_obj, filepath, fmt: str | None = None, context=None, preset: str | None = None,
               tpose: bool = False) -> Path:
    """Export the rig of `arm_obj` (its armature and skinned body, with the active action) to
    `filepath` as GLB or FBX (see the module docstring), with an engine preset's settings
    (engines.PRESETS key; None: the generic ones) and, for presets that have it, the T-pose rest;
    returns the path written."""
    context = context or bpy.context
    filepath = Path(bpy.path.abspath(str(filepath)))
    try:
        engine = engines.preset(preset)
    except ValueError as e:
        raise InputError(filepath, str(e)) from None
    if engine is not None:
        if fmt and fmt.upper() != engine.fmt:
            raise InputError(filepath, f"the {engine.label} preset writes {engine.fmt}, not {fmt.upper()}")
        fmt = engine.fmt
    if tpose and (engine is None or not engine.tpose):
        raise InputError(filepath, "the T-pose rest is an option of the Unity preset")
    fmt = export_format(str(filepath), fmt)
    if not filepath.suffix:
        filepath = filepath.with_suffix(FORMATS[fmt])
    body = rig_body(arm_obj)
    objects = [arm_obj] + ([body] if body is not None else [])
    vl = context.view_layer
    for o in objects:
        if o.name not in vl.objects:
            raise InputError(None, f"{o.name!r} is not in view layer {vl.name!r}: cannot export it")
    if filepath.is_dir():
        raise InputError(filepath, "is a folder, not a file name")
    settings = dict(GLTF_SETTINGS if fmt == "GLB" else FBX_SETTINGS)
    settings.update(engine.settings if engine is not None else {})
    with _kept_state(context):
        for o in vl.objects:
            o.select_set(False)
        for o in objects:
            o.select_set(True)
        hidden = [o.name for o in objects if not o.select_get()]
        if hidden:
            raise InputError(None, f"cannot select {', '.join(hidden)} (hidden or disabled): show it to export")
        for o in objects:
            o.select_set(False)
        with _export_copies(context, arm_obj, body, engine, unparent=fmt == "GLB", tpose=tpose) as copies, \
                atomic_path(filepath) as tmp:
            for o in copies:
                o.select_set(True)
            vl.objects.active = copies[0]
            if fmt == "GLB":
                result = bpy.ops.export_scene.gltf(filepath=str(tmp), **settings)
            else:
                result = bpy.ops.export_scene.fbx(filepath=str(tmp), **settings)
            if result != {"FINISHED"} or not tmp.exists() or tmp.stat().st_size == 0:
                raise InputError(filepath, f"the {fmt} exporter did not write the file ({result})")
    return filepath
