"""Add-on tests need Blender as a Python module (`bpy`); without it they skip cleanly."""
import pytest

bpy = pytest.importorskip("bpy", reason="the bpy module (Blender 5.0 as a Python module) is not installed")
