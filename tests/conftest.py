"""Shared fixtures. The shipped model is loaded once per session; tests that need the MakeHuman
assets or ../shared/data skip with a reason when those are absent."""
from __future__ import annotations

import numpy as np
import pytest

from support import REPO, SHARED_DATA


def pytest_configure(config):
    """Under pytest-xdist, this process only collects the workers' reports. A warning a worker
    reports is rebuilt here from its category's module, and the add-on's tests import the
    repository as the package `scan_to_rig` (tests/repo_package.py): make that name importable
    here too, without running the extension's __init__ (which needs bpy)."""
    if getattr(config, "workerinput", None) is None and config.getoption("numprocesses", None):
        import sys
        import types

        package = types.ModuleType("scan_to_rig")
        package.__path__ = [str(REPO)]
        sys.modules.setdefault("scan_to_rig", package)


def pytest_collection_modifyitems(config, items):
    """Tests marked `shared_data` skip, with the folder in the reason, when ../shared/data is
    absent (before any of their fixtures runs)."""
    if SHARED_DATA.is_dir():
        return
    skip = pytest.mark.skip(reason=f"the shared data folder {SHARED_DATA} is absent (CMU clips, real frames)")
    for item in items:
        if item.get_closest_marker("shared_data") is not None:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def model():
    from core.body.model import DEFAULT_MODEL, load_model

    if not DEFAULT_MODEL.exists():
        pytest.skip(f"shipped model {DEFAULT_MODEL} is missing (python -m core build-model --out it)")
    return load_model()


@pytest.fixture(scope="session")
def sampler():
    from core.body import makehuman

    try:
        return makehuman.BodySampler(makehuman.asset_root())
    except makehuman.AssetError as e:
        pytest.skip(f"MakeHuman assets not installed: {e}")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
