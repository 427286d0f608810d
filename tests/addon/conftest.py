"""Add-on tests need Blender as a Python module (`bpy`); without it they skip cleanly."""
import pytest

bpy = pytest.importorskip("bpy", reason="the bpy module (Blender 5.0 as a Python module) is not installed")


@pytest.fixture(scope="module")
def registered():
    """The add-on registered for one test module (imported as the package Blender installs)."""
    from repo_package import repo_module

    addon = repo_module("addon")
    addon.register()
    yield
    addon.unregister()


@pytest.fixture(scope="session")
def pair(model, sampler, tmp_path_factory):
    """A synthetic front/back depth pair (Kinect v1, 2.7 m, with noise) of held-out body 11, made
    once for every add-on test that fits a person from depth images (they only read it)."""
    from core.synth.pair import synth_command

    d = tmp_path_factory.mktemp("pair")
    synth_command(11, "both", "scan", "kinect1", 2.7, "kinect1", d, seed=2, model=model, sampler=sampler)
    return d
