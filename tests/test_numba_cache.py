"""numba's on-disk cache when the core is imported under two package names in one process (the
tests import `core` and the add-on's `scan_to_rig.core`): each copy's compiled code goes to its own
folder, so a process that has only one of the packages (the add-on's batch script) never meets an
entry naming the other, which it could not load ("No module named 'core'")."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from support import REPO

# A fresh interpreter: the order that crossed the folders (the second copy of kernels_numba
# imported before the first copy's parts_numba is decorated).
CHILD = r'''
import importlib, importlib.util, json, sys
repo = sys.argv[1]
spec = importlib.util.spec_from_file_location("scan_to_rig", repo + "/__init__.py", submodule_search_locations=[repo])
pkg = importlib.util.module_from_spec(spec)
sys.modules["scan_to_rig"] = pkg
spec.loader.exec_module(pkg)
sys.path.insert(0, repo)
out = {}
for name in ("core", "scan_to_rig.core"):
    importlib.import_module(name + ".track.kernels_numba")
for name in ("core", "scan_to_rig.core"):
    k = importlib.import_module(name + ".track.kernels_numba")
    p = importlib.import_module(name + ".track.parts_numba")
    out[name] = {"available": k.AVAILABLE, "folder": k._CACHE, "parts": p._descend_jit._cache._cache_path,
                 "kernel": k.fk._cache._cache_path}
print(json.dumps(out))
'''


def test_each_package_copy_caches_its_compiled_code_in_its_own_folder():
    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR is set: numba uses that one folder as it is")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-c", CHILD, str(REPO)], capture_output=True, text=True, env=env, cwd=REPO)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.splitlines()[-1])
    if not out["core"]["available"]:
        pytest.skip("numba is not importable here")
    folders = {name: o["folder"] for name, o in out.items()}
    assert folders["core"] != folders["scan_to_rig.core"] and all(folders.values())
    for name, o in out.items():
        assert o["parts"].startswith(o["folder"]), (name, o)
        assert o["kernel"].startswith(o["folder"]), (name, o)
