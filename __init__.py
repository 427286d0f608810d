"""Scan to Rig: Blender extension entry point. Everything Blender-specific lives in addon/,
the numpy core in core/ (which never imports bpy). Imports are relative because Blender installs
the extension as a package of its own (bl_ext.<repository>.scan_to_rig)."""


def register():
    from . import addon

    addon.register()


def unregister():
    from . import addon

    addon.unregister()
