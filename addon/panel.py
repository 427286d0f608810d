"""UI: the 3D viewport sidebar tab "Personalize": the inputs and the Personalize button, the
active rig's measurements (cm) and shape sliders, tracking a depth sequence onto the rig, and
exporting it."""
from __future__ import annotations

import bpy

from . import rig


class _Sidebar:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Personalize"


class VIEW3D_PT_scan_to_rig_personalize(_Sidebar, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_scan_to_rig_personalize"
    bl_label = "Personalize"

    def draw(self, context):
        s = context.scene.scan_to_rig
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "source")
        col = layout.column()
        if s.source == "DEPTH":
            col.prop(s, "front")
            col.prop(s, "back")
            col.prop(s, "front_pixel")
            col.prop(s, "back_pixel")
            col.prop(s, "intrinsics")
            sub = col.column()
            sub.enabled = not s.intrinsics
            sub.prop(s, "camera")
        elif s.source == "SCAN":
            col.prop(s, "scan")
        else:
            col.prop(s, "scan_object")
        layout.prop(s, "model", placeholder="shipped model")
        layout.prop(s, "output_dir")
        layout.prop(s, "name")
        layout.prop(s, "rig")
        if s.rig != "cmu_mb":
            layout.prop(s, "rig_follow_joints")
        layout.prop(s, "add_points")
        layout.operator("scan_to_rig.personalize", icon="ARMATURE_DATA")


class VIEW3D_PT_scan_to_rig_shape(_Sidebar, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_scan_to_rig_shape"
    bl_label = "Shape"

    @classmethod
    def poll(cls, context):
        return rig.rig_armature(context.active_object) is not None

    def draw(self, context):
        arm = rig.rig_armature(context.active_object)
        layout = self.layout
        info = arm[rig.INFO_KEY]
        fit = info.get("fit", {})
        if "residual_median_mm" in fit:
            layout.label(text=f"Fit residual median {fit['residual_median_mm']:.1f} mm")
        measurements = rig.rig_measurements(arm)
        if measurements:
            box = layout.box()
            box.label(text="Measurements")
            col = box.column(align=True)
            for name, metres in measurements.items():
                col.label(text=f"{name.replace('_', ' ').capitalize()}: {100 * metres:.1f} cm")
        col = layout.column(align=True)
        for item in arm.scan_to_rig_shape:
            col.prop(item, "value", text=item.name, slider=True)
        if len(arm.scan_to_rig_shape):
            layout.operator("scan_to_rig.reset_shape", icon="LOOP_BACK")
        else:
            layout.label(text=f"Rig {rig.rig_of(arm)}: shape sliders are on cmu_mb rigs only")


class VIEW3D_PT_scan_to_rig_track(_Sidebar, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_scan_to_rig_track"
    bl_label = "Track"

    def draw(self, context):
        s = context.scene.scan_to_rig
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        arm = rig.rig_armature(context.active_object)
        rigs = rig.find_rigs(context.scene) if arm is None else [arm]
        layout.label(text=f"Rig: {rigs[0].name}" if len(rigs) == 1 else
                     ("Select a personalized rig" if rigs else "No rig yet: Personalize first"),
                     icon="ARMATURE_DATA")
        layout.prop(s, "track_sequence")
        layout.prop(s, "track_use_posedb")
        sub = layout.column()
        sub.enabled = s.track_use_posedb
        sub.prop(s, "track_posedb", placeholder="shipped database")
        layout.prop(s, "track_intrinsics", placeholder="the sequence's own")
        layout.prop(s, "track_pixel")
        layout.prop(s, "track_output_dir")
        layout.prop(s, "track_backward")
        sub = layout.column()
        sub.enabled = s.track_backward
        sub.prop(s, "track_backward_iterations")
        layout.prop(s, "track_frame_start")
        layout.prop(s, "track_add_points")
        layout.operator("scan_to_rig.track", icon="ANIM")
        if arm is not None and "motion" in arm[rig.INFO_KEY]:
            m = arm[rig.INFO_KEY]["motion"]
            layout.label(text=f"Motion: {m.get('frames', 0)} frames, {m.get('frame_start', 0):.0f}-"
                              f"{m.get('frame_end', 0):.0f} at {m.get('fps', 0):g} fps"
                              + (" (cancelled)" if m.get("cancelled") else ""))


class VIEW3D_PT_scan_to_rig_retarget(_Sidebar, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_scan_to_rig_retarget"
    bl_label = "Retarget"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return bool(rig.find_rigs(context.scene))

    def draw(self, context):
        s = context.scene.scan_to_rig
        layout = self.layout
        layout.prop(s, "retarget_target")
        layout.operator("scan_to_rig.detect_bone_map", icon="BONE_DATA")
        if s.retarget_pairs:
            box = layout.box()
            box.label(text=f"{s.retarget_convention} names, {100 * s.retarget_score:.0f} % found")
            col = box.column(align=True)
            target = s.retarget_target
            for item in s.retarget_pairs:
                if target is not None and target.type == "ARMATURE":
                    col.prop_search(item, "theirs", target.data, "bones", text=item.name)
                else:
                    col.prop(item, "theirs", text=item.name)
        layout.operator("scan_to_rig.retarget", icon="ANIM")


class VIEW3D_PT_scan_to_rig_export(_Sidebar, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_scan_to_rig_export"
    bl_label = "Export"

    @classmethod
    def poll(cls, context):
        return bool(rig.find_rigs(context.scene))

    def draw(self, context):
        s = context.scene.scan_to_rig
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "export_preset")
        sub = layout.column()
        sub.enabled = s.export_preset == "NONE"
        sub.prop(s, "export_format")
        if s.export_preset == "UNITY":
            layout.prop(s, "export_tpose")
        layout.prop(s, "export_path")
        layout.operator("scan_to_rig.export", icon="EXPORT")


CLASSES = (VIEW3D_PT_scan_to_rig_personalize, VIEW3D_PT_scan_to_rig_shape, VIEW3D_PT_scan_to_rig_track,
           VIEW3D_PT_scan_to_rig_retarget, VIEW3D_PT_scan_to_rig_export)
