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
  'FBX_SCALE_UNITS': the unit scale goes into the data, the file says 1 unit = 1 cm with the
  objects at scale 1 and the geometry in centimetres, so engines (Unity, Unreal) import metres
  at scale 1 and Blender's importer gives back metres. Mesh modifiers are not applied (the
  Armature modifier is the skin, exported as FBX skin clusters); smoothing by face.

`export_rig` selects only the rig's armature and body (not the depth points), exports with
`use_selection`, and restores the selection, the active object, the object mode and the current
frame afterwards, also when the export fails. The file is written to a temporary name beside the
destination and moved into place (core.io.files.atomic_path).
"""
from __future__ import annotations

from pathlib import Path

import bpy

from .rig import rig_body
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


def export_rig(arm_obj, filepath, fmt: str | None = None, context=None) -> Path:
    """Export the rig of `arm_obj` (its armature and skinned body, with the active action) to
    `filepath` as GLB or FBX (see the module docstring); returns the path written."""
    context = context or bpy.context
    filepath = Path(bpy.path.abspath(str(filepath)))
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
    with _kept_state(context):
        for o in vl.objects:
            o.select_set(False)
        for o in objects:
            o.select_set(True)
        hidden = [o.name for o in objects if not o.select_get()]
        if hidden:
            raise InputError(None, f"cannot select {', '.join(hidden)} (hidden or disabled): show it to export")
        vl.objects.active = arm_obj
        with atomic_path(filepath) as tmp:
            if fmt == "GLB":
                result = bpy.ops.export_scene.gltf(filepath=str(tmp), **GLTF_SETTINGS)
            else:
                result = bpy.ops.export_scene.fbx(filepath=str(tmp), **FBX_SETTINGS)
            if result != {"FINISHED"} or not tmp.exists() or tmp.stat().st_size == 0:
                raise InputError(filepath, f"the {fmt} exporter did not write the file ({result})")
    return filepath
