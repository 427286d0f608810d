"""UI: properties. The sidebar's inputs for Personalize, Track and Export (Scene.scan_to_rig) and
the shape sliders of a rig (Object.scan_to_rig_shape, see addon/shape.py)."""
from __future__ import annotations

import sys

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, IntVectorProperty,
                       PointerProperty, StringProperty)

from ..core.body.rigs import RIG_DESCRIPTIONS, RIG_NAMES
from ..core.io.camera import PRESETS
from .engines import PRESET_ITEMS

SOURCE_ITEMS = [
    ("DEPTH", "Depth Images", "Front and (optionally) back depth image of the person"),
    ("SCAN", "Scan File", "A full-body scan: mesh (OBJ/PLY/glTF) or point cloud (PLY/PCD/OBJ/XYZ/NPY)"),
    ("OBJECT", "Mesh Object", "A mesh object of this scene as the scan (world coordinates, metres)"),
]
EXPORT_ITEMS = [
    ("GLB", "glTF Binary (.glb)", "glTF 2.0 binary: Y up, metres, skin and animation"),
    ("FBX", "FBX (.fbx)", "FBX 7.4: Y up, -Z forward, no leaf bones, baked animation"),
]
RIG_ITEMS = [(name, name, RIG_DESCRIPTIONS[name]) for name in RIG_NAMES]
ENGINE_ITEMS = PRESET_ITEMS
# AUTO (the default): kinect1 for depth images, a camera chosen from the points for a point cloud
# (core.io.views.view_cameras with no preset)
CAMERA_ITEMS = [("AUTO", "Auto", "kinect1 for depth images; for a point cloud, a camera chosen from its points")] + [
    (name, name, f"{p['width']}x{p['height']}, fx {p['fx']:g} px") for name, p in PRESETS.items()]


def _slider_changed(self, context):
    from . import shape

    try:
        shape.on_slider_changed(self.id_data, context)
    except Exception as e:  # an update callback cannot report to the UI: say it on the console
        print(f"Scan to Rig: shape update failed: {e}", file=sys.stderr)


class ScanToRigShapeItem(bpy.types.PropertyGroup):
    """One shape slider: a coefficient in standard deviations of the model's shape distribution."""

    value: FloatProperty(name="Value", description="Shape coefficient, in standard deviations",
                         default=0.0, min=-10.0, max=10.0, soft_min=-3.0, soft_max=3.0, step=10,
                         precision=3, update=_slider_changed)


def _is_mesh(self, obj):
    return obj.type == "MESH"


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


class ScanToRigBonePair(bpy.types.PropertyGroup):
    """One row of the retarget bone map: `name` is our rig's bone, `theirs` the target's bone
    ('' = not mapped)."""

    theirs: StringProperty(name="Target Bone", description="The target armature's bone that follows this bone "
                           "of the rig (empty: none)")


class ScanToRigSettings(bpy.types.PropertyGroup):
    """Inputs of the Personalize panel (the operator uses them unless given its own values)."""

    source: EnumProperty(name="Input", items=SOURCE_ITEMS, default="DEPTH")
    front: StringProperty(name="Front", description="Depth image of the person facing the camera "
                          "(16-bit PNG in mm, .npy or .npz)", subtype="FILE_PATH")
    back: StringProperty(name="Back", description="Depth image of the person turned around (optional)",
                         subtype="FILE_PATH")
    front_pixel: IntVectorProperty(name="Front Pixel", size=2, default=(-1, -1), min=-1,
                                   description="A pixel (column, row) on the person in the front image, "
                                   "when several people are in view (-1: find the person)")
    back_pixel: IntVectorProperty(name="Back Pixel", size=2, default=(-1, -1), min=-1,
                                  description="The same for the back image")
    scan: StringProperty(name="Scan", description="Full-body scan file", subtype="FILE_PATH")
    scan_object: PointerProperty(name="Scan Object", type=bpy.types.Object, poll=_is_mesh,
                                 description="Mesh object to use as the scan (empty: the active object)")
    intrinsics: StringProperty(name="Intrinsics", description="Camera intrinsics JSON "
                               "(empty: use the preset)", subtype="FILE_PATH")
    camera: EnumProperty(name="Camera", items=CAMERA_ITEMS, description="Camera preset used when no "
                         "intrinsics file is given")
    model: StringProperty(name="Body Model", description="Body model file (.npz); empty: the shipped model",
                          subtype="FILE_PATH")
    output_dir: StringProperty(name="Output Folder", description="Where person.json and rest.obj are "
                               "written (empty: not written)", subtype="DIR_PATH")
    name: StringProperty(name="Name", default="Person", description="Name of the new collection and objects")
    rig: EnumProperty(name="Rig", items=RIG_ITEMS, default="cmu_mb",
                      description="The armature Personalize builds; tracked motion is retargeted onto it")
    rig_follow_joints: BoolProperty(name="Follow Joints", default=False,
                                    description="Retargeting onto a rig other than cmu_mb: also key bone "
                                                "locations so every joint follows the tracked skeleton exactly "
                                                "(off: rotations only, as engines retarget)")
    add_points: BoolProperty(name="Add Points", default=True,
                             description="Also add the person's depth points, to compare with the fit")
    # Track Sequence (operator scan_to_rig.track)
    track_sequence: StringProperty(name="Sequence", description="Depth sequence: a folder of 16-bit depth PNGs "
                                   "(with intrinsics.json), an .npz stack, an Azure Kinect .mkv, a RealSense .bag "
                                   "or a TUM folder",
                                   subtype="FILE_PATH")
    track_use_posedb: BoolProperty(name="Use Pose Database", default=True,
                                   description="Recover lost limbs from the pose database")
    track_posedb: StringProperty(name="Pose Database", description="Pose database file (.npz); empty: the "
                                 "shipped one", subtype="FILE_PATH")
    track_intrinsics: StringProperty(name="Intrinsics", description="Camera intrinsics JSON overriding the "
                                     "sequence's own (empty: the sequence's)", subtype="FILE_PATH")
    track_pixel: IntVectorProperty(name="Pixel", size=2, default=(-1, -1), min=-1,
                                   description="A pixel (column, row) on the person in the first frame, "
                                   "when several people are in view (-1: find the person)")
    track_output_dir: StringProperty(name="Output Folder", description="Where track.json and track.bvh are "
                                     "written (empty: not written)", subtype="DIR_PATH")
    track_backward: BoolProperty(name="Backward Pass", default=True,
                                 description="After the forward pass, track the frames again from the last "
                                 "to the first and keep the better fit of each, then smooth the motion (off: the "
                                 "forward pass alone, as in real time)")
    track_backward_iterations: IntProperty(name="Backward Iterations", default=12, min=1, max=100,
                                           description="ICP iterations per frame of each of the backward "
                                           "pass's two fits (from the later frame, and the forward pass's "
                                           "pose refined; the forward pass runs 5): fewer is faster, more "
                                           "follows the depth more closely")
    track_add_points: BoolProperty(name="Add Points", default=True,
                                   description="Also add the first tracked frame's depth points")
    track_frame_start: IntProperty(name="Start Frame", default=1,
                                   description="Frame number of the sequence's first frame")
    # Retarget onto another armature (operators scan_to_rig.detect_bone_map, scan_to_rig.retarget)
    retarget_target: PointerProperty(name="Target", type=bpy.types.Object, poll=_is_armature,
                                     description="The armature the rig's motion goes onto")
    retarget_pairs: CollectionProperty(type=ScanToRigBonePair)
    retarget_convention: StringProperty(name="Convention", description="The bone names the map was detected from")
    retarget_score: FloatProperty(name="Match", subtype="FACTOR", min=0.0, max=1.0,
                                  description="Share of the convention's bones found on the target")
    # Export (operator scan_to_rig.export)
    export_format: EnumProperty(name="Format", items=EXPORT_ITEMS, default="GLB")
    export_path: StringProperty(name="File", description="The .glb or .fbx file to write", subtype="FILE_PATH")
    export_preset: EnumProperty(name="Engine", items=ENGINE_ITEMS, default="NONE",
                                description="Engine preset: the format and settings that engine expects")
    export_tpose: BoolProperty(name="T-Pose Rest", default=False,
                               description="Unity: export with the T-pose as the rest pose (same motion)")


CLASSES = (ScanToRigShapeItem, ScanToRigBonePair, ScanToRigSettings)


def register_properties():
    bpy.types.Scene.scan_to_rig = PointerProperty(type=ScanToRigSettings)
    bpy.types.Object.scan_to_rig_shape = CollectionProperty(type=ScanToRigShapeItem)


def unregister_properties():
    del bpy.types.Object.scan_to_rig_shape
    del bpy.types.Scene.scan_to_rig
