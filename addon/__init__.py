"""Blender side of Scan to Rig: properties, panels, operators, rig building, keyframes, batch.

Only this package imports bpy. The panels and operators come with the extension issue; for now
registration has nothing to add, so enabling the extension is safe and leaves no classes behind.
"""

CLASSES: tuple = ()


def register():
    import bpy

    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    import bpy

    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
