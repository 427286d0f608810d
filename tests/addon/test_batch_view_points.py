"""addon/batch.py's --points-view reads a person.json's view through the core's one rule
(core.io.views.find_input and recorded_view_cameras), as the report does."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("bpy")

from core.fit.segment import segment_person  # noqa: E402
from core.io.camera import load_intrinsics  # noqa: E402
from core.io.views import read_view  # noqa: E402
from repo_package import repo_module  # noqa: E402
from support import REPO  # noqa: E402

PAIR = REPO / "sample_scans" / "pair"


@pytest.mark.skipif(not (PAIR / "front.png").exists(), reason="sample_scans/ is missing")
def test_points_view_finds_relative_inputs_and_names_a_missing_intrinsics_file(tmp_path):
    view_points = repo_module("addon.batch")._view_points
    person_json = PAIR / "person.json"                  # not read: its folder is the base of the paths
    person = SimpleNamespace(extra={"inputs": {"front": "front.png", "intrinsics": "intrinsics.json"}})
    got = view_points(person, person_json, "front", np.eye(4))
    cam = load_intrinsics(PAIR / "intrinsics.json")
    grid = read_view(PAIR / "front.png", cam)
    want = segment_person(grid.points, grid.valid, grid.camera).points
    np.testing.assert_array_equal(got, want)
    gone = SimpleNamespace(extra={"inputs": {"front": "front.png", "intrinsics": "gone.json"}})
    InputError = repo_module("core.errors").InputError        # the add-on's own import of the core
    with pytest.raises(InputError, match="the intrinsics file gone.json it names is missing") as e:
        view_points(gone, person_json, "front", np.eye(4))
    assert str(e.value).startswith(str(person_json))
