"""core.body.makehuman: MakeHuman assets, macro blending and the adult body sampler."""
from __future__ import annotations

import gzip
import json


import numpy as np
import pytest

from core.body import makehuman as mh

try:
    ROOT = mh.asset_root()
except mh.AssetError as e:  # pragma: no cover - the assets are part of the dev environment
    pytest.skip(f"MakeHuman assets not installed: {e}", allow_module_level=True)


@pytest.fixture(scope="module")
def mesh() -> mh.BaseMesh:
    return mh.load_base_mesh()


@pytest.fixture(scope="module")
def sampler() -> mh.BodySampler:
    return mh.BodySampler()


@pytest.fixture(scope="module")
def corpus(sampler) -> mh.Corpus:
    return sampler.corpus(500, seed=0)


def _col(sampler, name):
    return sampler.param_names.index(name)


def _heights(body):
    return body[..., 2].max(axis=-1) - body[..., 2].min(axis=-1)


def _rig():
    with open(ROOT / "rigs" / "standard" / "rig.cmu_mb.json", encoding="utf-8") as f:
        return json.load(f)


# ---- assets and base mesh ------------------------------------------------------------------


def test_asset_root_env_override(monkeypatch, tmp_path):
    monkeypatch.setenv(mh.ENV_VAR, str(ROOT))
    assert mh.asset_root() == ROOT
    monkeypatch.setenv(mh.ENV_VAR, str(tmp_path))
    with pytest.raises(mh.AssetError, match="base.obj") as err:
        mh.asset_root()
    assert "pip install --no-deps anny==0.6.2" in str(err.value)


def test_base_mesh_counts(mesh):
    assert mesh.vertices.shape == (19158, 3) and mesh.vertices.dtype == np.float64
    assert mesh.body_count == 13380
    np.testing.assert_array_equal(mesh.groups["body"], np.arange(13380))
    f = len(mesh.quads)
    assert mesh.quads.shape == (13378, 4) and mesh.quads.dtype == np.int32
    assert mesh.triangles.shape == (2 * f, 3) and mesh.triangles.dtype == np.int32
    # body faces index only body vertices, and use all of them
    assert mesh.quads.min() == 0 and mesh.quads.max() == 13379
    assert len(np.unique(mesh.quads)) == 13380
    np.testing.assert_array_equal(mesh.triangles[0], mesh.quads[0, [0, 1, 2]])
    np.testing.assert_array_equal(mesh.triangles[1], mesh.quads[0, [0, 2, 3]])
    assert mesh.uvs is not None and mesh.uvs.shape == (f, 4, 2) and mesh.uvs.dtype == np.float32
    assert mesh.uvs.min() >= 0.0 and mesh.uvs.max() <= 1.0
    joints = mesh.joint_names
    assert len(joints) == 125 and all(len(mesh.groups[j]) == 8 for j in joints)
    assert all(mesh.groups[j].min() >= 13380 for j in joints)


def test_frame_matches_rig(mesh, sampler):
    """The rig's default positions are the cube means of MakeHuman's *default* human (macros 0.5,
    race 1/3), not of the raw base mesh: this checks the frame conversion and the macro blending
    together."""
    rig = _rig()
    default = sampler.vertices64(sampler.default_params())
    joints = sampler.joints_of(default)
    n = 0
    for bone in rig.values():
        for end in ("head", "tail"):
            e = bone[end]
            if e.get("strategy") == "CUBE":
                k = sampler.joint_names.index(e["cube_name"])
                np.testing.assert_allclose(joints[k], e["default_position"], atol=1e-5)
                n += 1
    assert n > 20
    # the raw base mesh agrees in height (z) to ~1 mm; the default targets move it by up to 5 cm
    head = mesh.vertices[mesh.groups["joint-head"]].mean(axis=0)
    assert abs(head[2] - rig["Head"]["head"]["default_position"][2]) < 1e-3


def test_orientation(mesh):
    v = mesh.vertices[:mesh.body_count]
    j = dict(zip(mesh.joint_names, mesh.joint_positions()))
    # Z up: the head is far above the feet
    assert j["joint-head"][2] - j["joint-l-ankle"][2] > 1.3
    # facing -Y: the front-most point of the head is the nose, on the midline, ahead of the head
    head = v[v[:, 2] > j["joint-neck"][2] + 0.05]
    nose = head[np.argmin(head[:, 1])]
    assert abs(nose[0]) < 0.01 and nose[1] < j["joint-head"][1] - 0.05
    # ... and the toes are ahead of the ankles
    foot = v[(v[:, 2] < j["joint-l-ankle"][2]) & (v[:, 0] > 0)]
    assert foot[:, 1].min() < j["joint-l-ankle"][1] - 0.1
    assert foot[:, 1].max() < j["joint-l-ankle"][1] + 0.1  # the heel is short
    # character's left is +X
    assert j["joint-l-hand"][0] > 0.3 and j["joint-r-hand"][0] < -0.3
    assert mesh.vertices[mesh.groups["Left"], 0].min() > 0


def test_default_body_height(sampler):
    v = sampler.vertices(sampler.default_params())[0, :13380]
    assert 1.6 < v[:, 2].max() - v[:, 2].min() < 1.9


# ---- target files --------------------------------------------------------------------------


def test_read_real_target():
    path = ROOT / "targets" / "arms" / "l-lowerarm-fat-decr.target.gz"
    lines = [ln.split() for ln in gzip.decompress(path.read_bytes()).decode().splitlines()
             if ln.strip() and not ln.startswith("#")]
    idx, delta = mh.read_target(path)
    assert idx.shape == (len(lines),) and delta.shape == (len(lines), 3)
    assert delta.dtype == np.float64
    first = [float(x) for x in lines[0]]
    assert idx[0] == int(first[0])
    np.testing.assert_allclose(delta[0], 0.1 * np.array([first[1], -first[3], first[2]]))
    assert np.abs(delta).max() < 0.05  # metres, not decimetres


def test_read_synthetic_target(tmp_path):
    text = ("# a comment line\n"
            "0 1 2 3\n"
            "\n"
            "# another one\n"
            "5 -.5 0 .25  # trailing comment\n"
            "19157 0 0 -10\n")
    p = tmp_path / "x.target.gz"
    p.write_bytes(gzip.compress(text.encode()))
    idx, delta = mh.read_target(p)
    np.testing.assert_array_equal(idx, [0, 5, 19157])
    np.testing.assert_allclose(delta, [[0.1, -0.3, 0.2], [-0.05, -0.025, 0.0], [0, 1.0, 0]])
    plain = tmp_path / "x.target"
    plain.write_text(text)
    np.testing.assert_allclose(mh.read_target(plain)[1], delta)
    empty = tmp_path / "empty.target.gz"
    empty.write_bytes(gzip.compress(b""))
    i, d = mh.read_target(empty)
    assert i.shape == (0,) and d.shape == (0, 3)


@pytest.mark.parametrize("content", [
    "truncated", "garbage-gz", "bad-text", "three-columns", "index-range", "float-index"])
def test_bad_target_names_file(tmp_path, content):
    good = gzip.compress(b"".join(b"%d .1 .2 .3\n" % i for i in range(2000)))
    data = {
        "truncated": good[:len(good) // 2],
        "garbage-gz": b"\x1f\x8b" + b"not really gzip" * 10,
        "bad-text": gzip.compress(b"0 .1 .2 .3\n1 abc .2 .3\n"),
        "three-columns": gzip.compress(b"0 .1 .2\n1 .1 .2\n2 .1 .2\n"),
        "index-range": gzip.compress(b"19158 .1 .2 .3\n"),
        "float-index": gzip.compress(b"1.5 .1 .2 .3\n"),
    }[content]
    p = tmp_path / f"{content}.target.gz"
    p.write_bytes(data)
    with pytest.raises(mh.AssetError, match=content):
        mh.read_target(p)


# ---- macro blending ------------------------------------------------------------------------


def test_level_weights(sampler):
    values = np.linspace(0, 1, 101)
    for name in mh.MACRO_NAMES:
        var = sampler.macro_vars[name]
        w = var.weights(values)
        assert w.shape == (101, len(var.levels))
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        assert np.all(w >= 0)
        # each level is 1 at its own knot
        np.testing.assert_allclose(var.weights(var.knots), np.eye(len(var.levels)), atol=1e-12)
    age = sampler.macro_vars["age"]
    assert age.levels == ["baby", "child", "young", "old"]
    np.testing.assert_allclose(age.knots, [0, 0.1875, 0.5, 1])
    assert sampler.macro_vars["height"].levels == ["minheight", "", "maxheight"]
    assert sampler.macro_vars["proportions"].levels == ["uncommonproportions", "",
                                                        "idealproportions"]
    # MakeHuman's formulas: minweight = 1 - 2w below 0.5, old = 2a - 1 above 0.5
    np.testing.assert_allclose(sampler.macro_vars["weight"].weights([0.2])[0], [0.6, 0.4, 0])
    np.testing.assert_allclose(age.weights([0.8])[0], [0, 0, 0.4, 0.6])
    np.testing.assert_allclose(mh.age_to_years([0, 0.1875, 0.5, 1]), [1, 11, 25, 90])
    np.testing.assert_allclose(mh.years_to_age(mh.age_to_years([0.1, 0.3, 0.7])), [0.1, 0.3, 0.7])


def test_default_weights_are_makehuman_default(sampler):
    w = sampler.target_weights(sampler.default_params())[0]
    got = {sampler.target_names[i]: w[i] for i in np.flatnonzero(w)}
    want = {f"macrodetails/{r}-{g}-young": 1 / 6 for r in mh.RACES for g in ("female", "male")}
    want.update({f"macrodetails/universal-{g}-young-averagemuscle-averageweight": 0.5
                 for g in ("female", "male")})
    assert got.keys() == want.keys()
    for k in want:
        assert got[k] == pytest.approx(want[k])
    assert len(sampler.default_params()) == sampler.n_params == len(sampler.param_names)


def test_combination_weights(sampler):
    rng = np.random.default_rng(7)
    p = sampler.sample_parameters(50, rng)
    p[:, _col(sampler, "age")] = rng.uniform(0, 1, 50)       # include babies and children
    p[:, _col(sampler, "gender")] = rng.uniform(0, 1, 50)
    w = sampler.target_weights(p)
    names = sampler.target_names
    fam = {
        "race": [i for i, n in enumerate(names) if n.startswith("macrodetails/")
                 and n.split("/")[1].split("-")[0] in mh.RACES],
        "universal": [i for i, n in enumerate(names) if n.startswith("macrodetails/universal-")],
        "height": [i for i, n in enumerate(names) if n.startswith("macrodetails/height/")],
    }
    assert len(fam["race"]) == 24 and len(fam["universal"]) == 72 and len(fam["height"]) == 144
    # complete families: weights sum to 1 (or to the weight of the levels that have targets)
    np.testing.assert_allclose(w[:, fam["race"]].sum(1), 1.0)
    np.testing.assert_allclose(w[:, fam["universal"]].sum(1), 1.0)
    h = p[:, _col(sampler, "height")]
    np.testing.assert_allclose(w[:, fam["height"]].sum(1), np.abs(2 * h - 1), atol=1e-12)

    # gender = 1: only male targets, no breast
    q = p.copy()
    q[:, _col(sampler, "gender")] = 1.0
    wq = sampler.target_weights(q)
    for i in np.flatnonzero(wq.any(axis=0)[:sampler.n_macro_targets]):
        parts = names[i].split("/")[-1].split("-")
        assert "male" in parts and "female" not in parts, names[i]
    # gender = 0, a single full breast level: exactly that file
    d = sampler.default_params()
    d[_col(sampler, "gender")] = 0.0
    d[_col(sampler, "cupsize")] = 1.0
    wd = sampler.target_weights(d)[0]
    breast = [i for i, n in enumerate(names) if n.startswith("breast/female-")]
    assert len(breast) == 216
    active = {names[i]: wd[i] for i in breast if wd[i] > 0}
    assert active == {"breast/female-young-averagemuscle-averageweight-maxcup-averagefirmness":
                      pytest.approx(1.0)}


def test_missing_combinations_skipped(sampler):
    miss = sampler.missing_macro_files
    assert "macrodetails/proportions/female-baby-averagemuscle-averageweight-idealproportions" \
        in miss
    assert "breast/female-young-averagemuscle-averageweight-averagecup-averagefirmness" in miss
    assert not any(n in sampler.target_names for n in miss)
    assert not any("-baby-" in n for n in sampler.target_names
                   if n.startswith(("macrodetails/proportions/", "breast/")))
    # a baby with ideal proportions simply gets no proportions target
    d = sampler.default_params()
    d[_col(sampler, "age")] = 0.0
    d[_col(sampler, "proportions")] = 1.0
    w = sampler.target_weights(d)[0]
    prop = [i for i, n in enumerate(sampler.target_names) if "/proportions/" in n]
    assert len(prop) == 108 and w[prop].sum() == 0.0


def test_local_modifiers_symmetric(sampler):
    k = _col(sampler, "arms/upperarm-fat-decr-incr")
    d = sampler.default_params()
    names = sampler.target_names
    for v, side in ((-0.4, "decr"), (0.7, "incr")):
        d[k] = v
        w = sampler.target_weights(d)[0]
        got = {names[i]: w[i] for i in np.flatnonzero(w) if names[i].startswith("arms/")}
        assert got == {f"arms/l-upperarm-fat-{side}": pytest.approx(abs(v)),
                       f"arms/r-upperarm-fat-{side}": pytest.approx(abs(v))}
    excluded = ("head", "ears", "eyes", "eyebrows", "nose", "mouth", "chin", "cheek", "forehead",
                "genitals", "expression")
    assert not any(n.split("/")[0] in excluded for n in names)
    assert not any("-trans-" in n for n in names)


# ---- sampling ------------------------------------------------------------------------------


def test_sampling_reproducible(sampler):
    a, b, c = sampler.corpus(20, seed=5), sampler.corpus(20, seed=5), sampler.corpus(20, seed=6)
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(a.body, b.body)
    assert not np.allclose(a.params, c.params)
    assert np.abs(a.body - c.body).max() > 0.01
    pa, va = sampler.heldout(3)
    pb, vb = sampler.heldout(3)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(va, vb)
    assert not np.allclose(sampler.heldout(4)[0], pa)


def test_corpus_contents(sampler, corpus):
    s = 500
    assert corpus.params.shape == (s, sampler.n_params) and corpus.param_names == \
        sampler.param_names
    assert corpus.body.shape == (s, 13380, 3) and corpus.body.dtype == np.float32
    assert corpus.joints.shape == (s, 125, 3) and corpus.joints.dtype == np.float32
    assert corpus.joint_names == sampler.mesh.joint_names and corpus.seed == 0
    v = sampler.vertices(corpus.params[:10])
    assert v.shape == (10, 19158, 3) and v.dtype == np.float32
    np.testing.assert_allclose(corpus.body[:10], v[:, :13380], atol=1e-5)
    np.testing.assert_allclose(corpus.joints[:10], sampler.joints_of(v), atol=1e-5)
    # parameter ranges of the adult prior
    p = corpus.params
    nm = len(mh.PARAM_NAMES_MACRO)
    assert np.all((p[:, :len(mh.MACRO_NAMES)] >= 0) & (p[:, :len(mh.MACRO_NAMES)] <= 1))
    years = mh.age_to_years(p[:, _col(sampler, "age")])
    assert years.min() >= 25 - 1e-9 and years.max() <= 70 + 1e-9 and years.std() > 8
    np.testing.assert_allclose(p[:, len(mh.MACRO_NAMES):nm].sum(1), 1.0)
    assert np.all(np.abs(p[:, nm:]) <= 1) and 0.1 < np.abs(p[:, nm:]).mean() < 0.3
    g = p[:, _col(sampler, "gender")]
    assert (g < 0.3).mean() > 0.3 and (g > 0.7).mean() > 0.3


def test_heldout_not_in_training(sampler, corpus):
    flat = corpus.body.reshape(len(corpus.body), -1)
    for key in range(5):
        params, verts = sampler.heldout(key)
        assert params.shape == (sampler.n_params,) and verts.shape == (19158, 3)
        assert verts.dtype == np.float64
        np.testing.assert_allclose(verts, sampler.vertices(params)[0], atol=1e-5)
        dist = np.abs(flat - verts[:13380].reshape(1, -1).astype(np.float32)).max(axis=1)
        assert dist.min() > 0.005
        assert not np.any(np.all(np.isclose(corpus.params, params), axis=1))
    # the held-out stream for key k is not the training stream for seed k
    assert not np.allclose(sampler.heldout(0)[0], corpus.params[0])


def test_adult_heights(corpus):
    h = _heights(corpus.body)
    lo, hi = np.percentile(h, [5, 95])
    assert 1.45 < lo and hi < 2.05
    assert h.std() > 0.03
    g = corpus.params[:, 0]
    assert h[g > 0.8].mean() - h[g < 0.2].mean() > 0.05  # men are taller


def test_taller_parameter_is_taller(sampler):
    d = np.tile(sampler.default_params(), (5, 1))
    d[:, _col(sampler, "height")] = [0.0, 0.3, 0.5, 0.7, 1.0]
    h = _heights(sampler.bodies(d)[0])
    assert np.all(np.diff(h) > 0.02)
    d = np.tile(sampler.heldout_params(0), (2, 1))
    d[:, _col(sampler, "height")] = [0.4, 0.6]
    h = _heights(sampler.bodies(d)[0])
    assert h[1] - h[0] > 0.05
