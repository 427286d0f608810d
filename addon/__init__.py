"""Blender side of Scan to Rig: properties, panels, operators, rig building, keyframes, batch.

Layout (after MPFB2): services are stateless functions over bpy data -
  posing.py  core pose vectors -> Blender bone channels, rest bones (pure numpy, no bpy)
  jobs.py    the personalization job and the worker thread it runs in (no bpy)
  rig.py     building the personalized rig, posing it, finding it again
  shape.py   shape coefficients of a rig: sliders, moving the mesh and the bones
  animation.py  a motion (tracked poses) as one Action on a rig, written in bulk
  export.py  the rig as GLB / FBX with game-engine settings; engines.py the engine presets
  retarget_user.py  the rig's motion onto another armature by a bone map; the T-pose rest
and the UI sits on top of them - props.py (properties), ops.py (operators), panel.py (sidebar).
batch.py runs it all headless (`blender -b --python addon/batch.py -- ...` or `python addon/batch.py`).

This module imports nothing from bpy at import time, so posing.py and jobs.py import anywhere
(batch.py imports bpy only when it runs).
"""
from __future__ import annotations


def _classes():
    from . import ops, panel, props, retarget_user

    return props.CLASSES + ops.CLASSES + retarget_user.CLASSES + panel.CLASSES


def register():
    import bpy

    from . import props

    for cls in _classes():
        bpy.utils.register_class(cls)
    props.register_properties()


def unregister():
    import bpy

    from . import props

    props.unregister_properties()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
