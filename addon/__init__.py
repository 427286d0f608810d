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

_KERNELS_SAID: list[str] = []


def tracker_kernels() -> str:
    """Which tracker kernels this Blender runs: "numba" (the bundled wheels, compiled) or "numpy"
    (the fallback when numba cannot be imported or compiled; the same poses, about a quarter of
    the speed). The first call logs it, with the reason for a fallback, on the console; later
    calls only return it. Imports numba, so call it when tracking starts, not at register()."""
    import logging

    from ..core.track import kernels_numba  # noqa: F401  (imports numba when bundled)

    name = "numba" if kernels_numba.AVAILABLE else "numpy"
    said = name if kernels_numba.AVAILABLE else f"{name}: {kernels_numba.UNAVAILABLE_REASON}"
    if said not in _KERNELS_SAID:         # once per outcome (a failed compile changes it later)
        _KERNELS_SAID.append(said)
        log = logging.getLogger(__name__)
        if kernels_numba.AVAILABLE:
            log.warning("Scan to Rig: tracking with the compiled (numba) kernels")
        else:
            log.warning("Scan to Rig: tracking with the numpy kernels, about a quarter of the "
                        "compiled speed, because %s", kernels_numba.UNAVAILABLE_REASON)
    return name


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
