"""The core runs anywhere: importing every core module (and locating the MakeHuman assets) never
imports bpy, anny or torch. Checked in a fresh interpreter, since other tests import bpy."""
from __future__ import annotations

import subprocess
import sys

from support import REPO

SCRIPT = """
import importlib, pkgutil, sys
import core
for m in pkgutil.walk_packages(core.__path__, "core."):
    if not m.name.endswith("__main__"):
        importlib.import_module(m.name)
from core.body import makehuman
try:
    makehuman.asset_root()
except makehuman.AssetError:
    pass
bad = sorted({"bpy", "anny", "torch"} & set(sys.modules))
print(bad)
sys.exit(1 if bad else 0)
"""


def test_core_never_imports_bpy_anny_or_torch():
    r = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
