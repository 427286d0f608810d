"""Building models: from the MakeHuman corpus (a small rebuild), from registered meshes, the file."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from core.body.build import build_from_makehuman, build_from_meshes, rig_targets
from core.errors import InputError
from core.io.mesh import write_obj
from core.body.model import FORMAT_VERSION, load_model, save_model
from core.body.rig import load_rig
from core.body.shape_space import build_shape_space
from support import REPO


@pytest.fixture(scope="module")
def small(sampler):
    """A model rebuilt from the assets with S = 60 and the default 99% rule."""
    return build_from_makehuman(samples=60, seed=3, log=lambda *_: None)


def test_small_rebuild_is_a_valid_model(small, model):
    R = small.n_components
    assert small.explained[R - 1] >= 0.99 and (R == 1 or small.explained[R - 2] < 0.99)
    Phi = small.basis.reshape(R, -1)
    assert np.allclose(Phi @ Phi.T, np.eye(R), atol=1e-10)
    assert small.bone_names == model.bone_names and small.dofs.size == 60
    # Same assets, other corpus: the mean bodies agree to within a few centimetres.
    assert np.abs(small.mean - model.mean).max() < 0.05


def test_full_basis_reconstructs_training_meshes(sampler):
    corpus = sampler.corpus(30, seed=5)
    space = build_shape_space(corpus.body, components=29)       # all nonzero components
    coeffs = np.tensordot(corpus.body - space.mean, space.basis, axes=([1, 2], [1, 2]))
    rebuilt = space.mean + np.tensordot(coeffs, space.basis, axes=1)
    assert np.abs(rebuilt - corpus.body).max() < 1e-5             # metres; float32 input


def test_heldout_projection_error_is_small(model, sampler, record_property):
    """Held-out bodies (not in the corpus) projected on the shipped 20-component basis."""
    P = model.n_vertices
    errors = []
    for key in range(10):
        _, verts = sampler.heldout(key)
        fit = model.rest_vertices(model.project(verts[:P]))
        errors.append(np.linalg.norm(fit - verts[:P], axis=1))
    errors = np.array(errors) * 1000
    record_property("heldout_projection_mean_mm", float(errors.mean()))
    print(f"held-out projection error: mean {errors.mean():.2f} mm, max {errors.max():.1f} mm")
    assert errors.mean() < 4.0 and errors.max() < 60.0


def test_joint_regressor_is_accurate_on_heldout_bodies(model, sampler):
    rig = load_rig(sampler.root)
    P = model.n_vertices
    errs = []
    for key in range(10):
        _, v = sampler.heldout(key)
        truth = rig_targets(rig, v[None, :P], sampler.mesh.joint_positions(v)[None],
                            sampler.mesh.joint_names)[0]
        errs.append(np.linalg.norm(np.asarray(model.regressor @ v[:P]) - truth, axis=1))
    errs = np.array(errs) * 1000
    print(f"joint regressor error on held-out bodies: mean {errs.mean():.2f} mm, max {errs.max():.1f} mm")
    assert errs.mean() < 2.0 and errs.max() < 10.0


def test_save_load_roundtrip(small, tmp_path):
    path = save_model(small, tmp_path / "m.npz")
    again = load_model(path)
    assert np.allclose(again.mean, small.mean) and np.allclose(again.basis, small.basis, atol=1e-7)
    assert again.bone_names == small.bone_names and again.provenance == small.provenance
    assert np.array_equal(again.dofs.axis, small.dofs.axis)
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]     # no temporary files left


def test_bad_model_files_give_clear_errors(small, tmp_path):
    good = save_model(small, tmp_path / "good.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(good[: len(good) // 2])
    (tmp_path / "text.npz").write_text("hello")
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    arrays = dict(np.load(tmp_path / "good.npz"))
    np.savez(tmp_path / "version.npz", **{**arrays, "format_version": np.array(FORMAT_VERSION + 1)})
    np.savez(tmp_path / "shapes.npz", **{**arrays, "basis": arrays["basis"][:, :10]})
    np.savez(tmp_path / "nan.npz", **{**arrays, "mean": np.full_like(arrays["mean"], np.nan)})
    cases = {"truncated.npz": "cannot read", "text.npz": "cannot read", "foreign.npz": "missing arrays",
             "version.npz": "format version", "shapes.npz": "shape", "nan.npz": "NaN",
             "absent.npz": "not found"}
    for name, words in cases.items():
        with pytest.raises(InputError, match=words) as err:
            load_model(tmp_path / name)
        assert name in str(err.value)


def _write_corpus(sampler, folder, n, model):
    corpus = sampler.corpus(n, seed=11)
    folder.mkdir()
    for i, body in enumerate(corpus.body):
        write_obj(folder / f"scan_{i:02d}.obj", body, model.quads)
    return corpus


def test_build_from_registered_meshes(sampler, model, tmp_path):
    corpus = _write_corpus(sampler, tmp_path / "scans", 8, model)
    built = build_from_meshes(tmp_path / "scans", rig_model=model, log=lambda *_: None)
    assert built.n_vertices == model.n_vertices and built.n_components <= 7
    assert built.provenance["samples"] == 8
    assert np.allclose(built.mean, corpus.body.mean(axis=0), atol=1e-5)
    assert built.dofs.size == 60


def test_meshes_of_another_topology_name_the_first_offending_file(sampler, model, tmp_path):
    corpus = _write_corpus(sampler, tmp_path / "scans", 4, model)
    extra = np.vstack([corpus.body[2], np.zeros((10, 3))])          # 10 stray vertices
    write_obj(tmp_path / "scans" / "scan_02.obj", extra, model.quads)
    with pytest.raises(InputError, match="scan_02.obj.*vertices"):
        build_from_meshes(tmp_path / "scans", rig_model=model, log=lambda *_: None)
    faces = model.quads.copy()
    faces[[0, 1]] = faces[[1, 0]]                                   # same vertices, other face list
    write_obj(tmp_path / "scans" / "scan_02.obj", corpus.body[2], faces)
    with pytest.raises(InputError, match="scan_02.obj.*face list"):
        build_from_meshes(tmp_path / "scans", rig_model=model, log=lambda *_: None)
    other = tmp_path / "other"
    other.mkdir()
    for i in range(3):
        write_obj(other / f"m{i}.obj", np.random.default_rng(i).normal(size=(100, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="m0.obj.*MakeHuman body topology"):
        build_from_meshes(other, rig_model=model, log=lambda *_: None)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "core", *args], cwd=REPO, capture_output=True, text=True)


def test_cli_lists_commands_and_each_has_help(capsys):
    top = _cli("--help")                 # as a user runs it; each command's help then in-process
    assert top.returncode == 0
    from core.app.cli import main

    for command in ("build-model", "info", "synth", "personalize", "synth-sequence", "build-posedb", "track", "main"):
        assert command in top.stdout
        capsys.readouterr()
        with pytest.raises(SystemExit) as done:
            main([command, "--help"])
        assert done.value.code == 0 and "usage" in capsys.readouterr().out, command


def test_cli_info_prints_one_json_object():
    r = _cli("info")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["vertices"] == 13380 and info["components"] == 20 and info["dofs"] == 60
    assert len(info["joints"]) == 31 and info["source"] == "makehuman"
    assert len(info["explained_variance"]) == 20


def test_cli_errors_are_one_clear_line(tmp_path):
    r = _cli("info", str(tmp_path / "nope.npz"))
    assert r.returncode == 2 and "nope.npz" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o500)
    r = _cli("build-model", "--meshes", str(tmp_path), "--out", str(tmp_path / "ro" / "x" / "m.npz"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
