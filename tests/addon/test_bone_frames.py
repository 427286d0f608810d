"""core.body.rig.bone_frame must give exactly the axes Blender gives a bone with that head, tail, roll."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core.body.rig import bone_frame


def _blender_frames(cases):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = bpy.data.armatures.new("frames")
    obj = bpy.data.objects.new("frames", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for i, (head, tail, roll) in enumerate(cases):
        eb = arm.edit_bones.new(f"b{i}")
        eb.head, eb.tail, eb.roll = head, tail, roll
    bpy.ops.object.mode_set(mode="OBJECT")
    out = [np.array(arm.bones[f"b{i}"].matrix_local)[:3, :3] for i in range(len(cases))]
    bpy.data.objects.remove(obj)
    bpy.data.armatures.remove(arm)
    return out


def test_bone_frames_match_blender():
    rng = np.random.default_rng(7)
    cases = [(rng.normal(size=3), rng.normal(size=3), float(rng.uniform(-3, 3))) for _ in range(20)]
    # near the -Y singularity and exactly along the axes
    cases += [((0, 0, 0), (1e-4, -1, 2e-4), 0.3), ((0, 0, 0), (0, -1, 0), 0.0),
              ((0, 0, 0), (0, 0, 1), 1.0), ((1, 2, 3), (1, 3, 3), -2.0)]
    cases = [(np.asarray(h, float), np.asarray(t, float), r) for h, t, r in cases]
    for (head, tail, roll), blender in zip(cases, _blender_frames(cases)):
        assert np.allclose(bone_frame(head, tail, roll), blender, atol=2e-5), (head, tail, roll)
