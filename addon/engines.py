"""Engine presets for Export: what Unity, Unreal and glTF viewers (three.js, Godot, the web) each
expect of a skinned, animated character, as exporter settings on top of addon/export.py's
(which hold for every preset: selection only, the rig's armature and body, Y up with the person
facing +Z, the active action baked at every frame, no leaf bones).

- UNITY: FBX for a Humanoid avatar, units and axes in the data: the file's unit is the metre
  (`FBX_SCALE_ALL`), every node is at scale 1, and the export copies' data is turned Y up inside
  Blender with their objects turned back, so the exporter's axis change cancels and no node
  carries a rotation: Unity imports the character at scale 1, Y up, with no -90 deg on the root
  (Blender's "Apply Transform", bake_space_transform, does that for meshes but not armatures). Optional
  T-pose rest (arms level and straight, legs straight down): the armature's rest and the body's
  rest mesh become that pose and the motion is re-expressed against it, so the animation is
  the same while Unity's Humanoid mapping finds its T-pose without "Enforce T-Pose".
- UNREAL: FBX in centimetres, as the Unreal Engine works (`FBX_SCALE_UNITS`: the file's unit is
  the centimetre, the geometry and the keys in centimetres, the objects at scale 1). A bone
  `root` at the floor below the pelvis is added as the skeleton's root (unless the rig's root is
  already called root), unanimated, and the armature node is named `Armature`, which Unreal's
  importer drops instead of making it one more bone above `root`. Bone names are the rig's: with
  MakeHuman's `game_engine` rig they are the Unreal mannequin's.
- GLTF_WEB: glTF binary. The skinned mesh is written as a root node of the scene beside the
  armature (glTF's rule: a skinned mesh's own node transform is ignored, so the Khronos validator
  warns with NODE_SKINNED_MESH_NON_ROOT when it hangs under the skeleton).

The presets take the rig the scene has (any bone names and count).
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class EnginePreset:
    """One engine's export settings.

    key, label, description: the UI's enum item; fmt: 'GLB' or 'FBX'; settings: exporter
    keywords overriding export.GLTF_SETTINGS / FBX_SETTINGS; metres_per_unit: the length of one
    file unit as the engine reads the file (m); root_bone: a bone of that name added at the floor
    as the skeleton's root (None: none added); armature_name: the armature node's name in the
    file (None: the rig's name); tpose: whether the T-pose rest option applies; yup_data: the
    copies' data turned Y up inside Blender so that no node of the file carries a rotation."""

    key: str
    label: str
    description: str
    fmt: str
    settings: dict = field(default_factory=dict)
    metres_per_unit: float = 1.0
    root_bone: str | None = None
    armature_name: str | None = None
    tpose: bool = False
    yup_data: bool = False


PRESETS = {
    "UNITY": EnginePreset(
        "UNITY", "Unity (FBX)", "FBX for a Unity Humanoid: metres, Y up, scale 1, no root correction; "
        "optional T-pose rest", "FBX",
        settings=dict(apply_scale_options="FBX_SCALE_ALL"), metres_per_unit=1.0, tpose=True, yup_data=True),
    "UNREAL": EnginePreset(
        "UNREAL", "Unreal (FBX)", "FBX for Unreal Engine: centimetres, a root bone at the floor, "
        "the armature node dropped on import", "FBX",
        settings=dict(apply_scale_options="FBX_SCALE_UNITS"), metres_per_unit=0.01,
        root_bone="root", armature_name="Armature"),
    "GLTF_WEB": EnginePreset(
        "GLTF_WEB", "glTF (web, three.js, Godot)", "glTF binary whose skinned mesh is a root node, "
        "so it moves in every glTF viewer", "GLB", metres_per_unit=1.0),
}

PRESET_ITEMS = [("NONE", "None", "Format from the file name or the Format field, generic engine settings")] + \
    [(p.key, p.label, p.description) for p in PRESETS.values()]


def preset(key: str | None) -> EnginePreset | None:
    """The preset of `key` (None or 'NONE': no preset); ValueError for an unknown key."""
    if not key or key == "NONE":
        return None
    try:
        return PRESETS[key.upper()]
    except KeyError:
        raise ValueError(f"unknown engine preset {key!r} ({', '.join(PRESETS)})") from None
