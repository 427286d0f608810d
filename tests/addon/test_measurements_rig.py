"""The body measurements in Blender: the Personalize operator writes measurements.json / .csv beside
person.json, the rig it builds carries the same values as custom properties of the armature
object (read back from a saved and reopened .blend), and the Shape panel shows them."""
from __future__ import annotations

import types

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core.body.person import load_person
from core.fit.measure import MEASUREMENTS, measure_body
from core.fit.measure_files import read_measurements, read_measurements_csv
from repo_package import repo_module  # noqa: E402
from support import PanelLayout  # noqa: E402

rig = repo_module("addon.rig")


@pytest.fixture(scope="module")
def personalized(registered, pair, tmp_path_factory):
    """One Personalize run with an output folder, its scene saved to a .blend."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("out")
    result = bpy.ops.scan_to_rig.personalize(front=str(pair / "front.png"), back=str(pair / "back.png"),
                                             intrinsics=str(pair / "intrinsics.json"), output_dir=str(out),
                                             name="Measured")
    assert result == {"FINISHED"}
    blend = out / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return out, blend


def test_the_operator_writes_the_measurement_files(personalized, model):
    out, _ = personalized
    person = load_person(out / "person.json", model)
    want = measure_body(model, model.rest_vertices(person.shape))
    got = read_measurements(out / "measurements.json")
    assert got == read_measurements_csv(out / "measurements.csv")
    assert all(got[k] == pytest.approx(want[k], abs=5e-7) for k in MEASUREMENTS)


def test_the_rig_carries_the_measurements_after_reopening(personalized, model):
    out, blend = personalized
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert "Measured rig" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    arm = bpy.data.objects["Measured rig"]
    files = read_measurements(out / "measurements.json")
    for name in MEASUREMENTS:
        key = f"scan_to_rig_{name}_m"
        assert key in arm.keys(), key
        assert isinstance(arm[key], float)
        assert arm[key] == pytest.approx(files[name], abs=5e-7), name
    assert rig.rig_measurements(arm) == {n: arm[f"scan_to_rig_{n}_m"] for n in MEASUREMENTS}
    assert list(rig.rig_measurements(arm)) == list(MEASUREMENTS)
    person = load_person(out / "person.json", model)
    assert arm["scan_to_rig_height_m"] == pytest.approx(model.height(person.shape), abs=1e-9)


def test_a_rig_built_without_a_fit_carries_them_too(registered, model):
    """build_person_rig itself sets them (batch `build` from a person.json, scripts)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    shape = np.random.default_rng(3).normal(0, 0.8, model.n_components) * np.sqrt(model.variances)
    built = rig.build_person_rig(model, shape, name="Scripted")
    want = measure_body(model, model.rest_vertices(shape))
    got = rig.rig_measurements(built.armature)
    assert set(got) == set(MEASUREMENTS)
    assert all(got[k] == pytest.approx(want[k], abs=1e-12) for k in MEASUREMENTS)
    assert got["height"] != pytest.approx(measure_body(model, model.rest_vertices(None))["height"], abs=1e-3)


def test_the_shape_panel_shows_a_measurements_box(registered, model):
    panel = repo_module("addon.panel")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    shape = np.zeros(model.n_components)
    built = rig.build_person_rig(model, shape, name="Shown")
    bpy.context.view_layer.objects.active = built.mesh          # any of the rig's objects
    log = []
    panel.VIEW3D_PT_scan_to_rig_shape.draw(types.SimpleNamespace(layout=PanelLayout(log, containers=True)), bpy.context)
    box = log.index(("box",))
    assert log[box + 1] == ("label", "Measurements")
    labels = [e[1] for e in log[box + 2:] if e[0] == "label"][: len(MEASUREMENTS)]
    m = rig.rig_measurements(built.armature)
    assert labels[0] == f"Height: {100 * m['height']:.1f} cm"
    assert labels[-1] == f"Arm length: {100 * m['arm_length']:.1f} cm"
    assert len(labels) == len(MEASUREMENTS)
    # the sliders and the reset button are still drawn after it
    assert ("operator", "scan_to_rig.reset_shape") in log[box:]
