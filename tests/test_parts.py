"""Per-pixel body parts (core/track/parts.py): the shipped forest labels a rendered frame's person
pixels like the truth, both inference paths agree, the forest file loads without pickle and a
damaged one is refused with an error naming it, the part labels cover the body with left and
right apart, and training is reproducible."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from core.body.model import load_model
from core.errors import InputError
from core.io.camera import Camera
from core.track import parts as P
from core.track import parts_numba
from core.track.parts_train import TINY, TrainConfig, pose_pool, render_frame, train_parts_command

# Measured with the shipped forest on these FRAMES frames of the project's renderer: per-pixel
# accuracy 0.695 (frames 0.72, 0.80, 0.50, 0.68; always the commonest part, thigh_left at 11.9 % of
# the training pixels, would give about 0.12).
# The held-out numbers are bench/bench_parts.py's (docs/parts.md).
PIXEL_ACCURACY = 0.62
# The side-on jumping jacks of the tracker test, measured: mean joint error 78.8 mm without parts,
# 26.7 mm with them (ratio 0.34); the worst frame with parts 44.3 mm (without: 246 mm). With the
# arms alone restricted (the default): 26.8 mm, worst frame 40.2 mm. With the shipped clavicle
# limit (10 deg): 43.5 mm without parts, 30.6 with (worst frame 62.7 mm). With the shipped
# thin-limb point sample (thin_weight 2.5) too: 25.5 mm without parts, 19.8 with (worst 39.0).
# The arm check's own-points fit (session 24) mends the tracker without parts most: on, with
# the test's other settings off, 39.4 mm without parts and 26.8 with; off, as the test runs
# "parts alone" since, 78.8 and 30.6 (worst frame with parts 69.0).
PARTS_RATIO = 0.6
PARTS_MAX_MM = 80.0
FRAMES = 4


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def forest():
    return P.load_forest()


@pytest.fixture(scope="module")
def frames(model):
    """FRAMES labelled frames of the project's renderer: bodies and cameras drawn from a seed the
    training never uses, poses of the project's own jumping jacks and pick-up."""
    from core.body import motions

    rng = np.random.default_rng([2026, 21])
    cam = Camera.preset("kinect1", 320, 240)
    tri = P.model_triangle_parts(model)
    poses = np.concatenate([motions.jumping_jacks(model, fps=4.0), motions.pick_up(model, fps=4.0)])
    sd = np.sqrt(model.variances)
    out = []
    for k in range(FRAMES):
        rest = model.rest_vertices(np.clip(rng.standard_normal(len(sd)), -2, 2) * sd)
        depth, mask, labels, _ = render_frame(model, rest, poses[rng.integers(len(poses))], cam, rng, tri,
                                              ("kinect1", "kinect2")[k % 2])
        out.append((depth, mask, labels))
    return cam, out


def test_vertex_parts_cover_the_body_with_sides(model):
    vp = P.vertex_parts(model.weights, model.bone_names, model.mean[:, 0])
    assert set(np.unique(vp)) == set(range(P.N_PARTS))
    x = model.mean[:, 0]
    for k, name in enumerate(P.PART_NAMES):
        if name.endswith("_left"):
            assert np.median(x[vp == k]) > 0.02, name         # the person's left is +X
        elif name.endswith("_right"):
            assert np.median(x[vp == k]) < -0.02, name
    # a hand vertex is nearer the hand's joint than the elbow's
    hand = vp == P.PART_NAMES.index("hand_left")
    j = model.joint_mean
    d_hand = np.linalg.norm(model.mean[hand] - j[model.bone_index("LeftHand")], axis=1)
    d_elbow = np.linalg.norm(model.mean[hand] - j[model.bone_index("LeftForeArm")], axis=1)
    assert np.mean(d_hand < d_elbow) > 0.95


def test_labels_agree_with_the_truth(forest, frames):
    cam, data = frames
    hit = total = 0
    for depth, mask, labels in data:
        pred = P.predict_parts(forest, depth, mask, cam)
        assert np.all(pred.labels[~mask] == -1)
        hit += int((pred.labels[mask] == labels[mask]).sum())
        total += int(mask.sum())
    assert total > 1000
    assert hit / total >= PIXEL_ACCURACY


@pytest.mark.skipif(not parts_numba.AVAILABLE, reason="numba is not installed")
def test_numba_and_numpy_paths_agree(forest, frames):
    cam, data = frames
    depth, mask, _ = data[0]
    a = P.predict_parts(forest, depth, mask, cam, backend="numpy")
    b = P.predict_parts(forest, depth, mask, cam, backend="numba")
    assert np.array_equal(a.rows, b.rows)
    # the same float32 arithmetic in the same order: the same bits, so ties in argmax break alike
    assert np.array_equal(a.probs, b.probs)
    assert np.array_equal(a.labels, b.labels)


@pytest.mark.skipif(not parts_numba.AVAILABLE, reason="numba is not installed")
def test_pixels_in_any_order_get_the_same_bits(forest, frames, rng):
    """The tracker labels a random sample of the person's pixels (`predict_pixels`): in any
    order, each pixel gets exactly the probabilities the whole-image prediction gives it, on
    both paths (the compiled descent goes through them in image order, tree by tree)."""
    cam, data = frames
    depth, mask, _ = data[0]
    whole = P.predict_parts(forest, depth, mask, cam, backend="numpy")
    pick = rng.permutation(len(whole.rows))[:500]
    dp = P.person_depth(depth, mask, forest.background)
    for backend in ("numpy", "numba"):
        probs = P.predict_pixels(forest, dp, whole.rows[pick], whole.cols[pick], cam, backend)
        assert np.array_equal(probs, whole.probs[pick])


def test_proposals_lie_on_the_person(forest, frames):
    cam, data = frames
    for depth, mask, labels in data:
        pred = P.predict_parts(forest, depth, mask, cam)
        prop, conf = P.part_proposals(pred, cam)
        r, c = np.nonzero(mask)
        z = depth[r, c]
        pts = np.stack([(c - cam.cx) / cam.fx * z, (r - cam.cy) / cam.fy * z, z], 1)
        found = np.isfinite(prop).all(1)
        assert found.sum() >= 10 and np.all(conf[found] > 0) and np.all(conf[~found] == 0)
        for k in np.flatnonzero(found):
            # a mode of the person's points, pushed 39 mm into the body
            assert np.min(np.linalg.norm(pts - prop[k], axis=1)) < 0.039 + 0.02, P.PART_NAMES[k]
        # the head is the best-labelled part (86-92 % in the bench): its proposal is on its pixels
        head = labels == P.PART_NAMES.index("head")
        if head.sum() > 30:
            hp = pts[head[r, c]]
            assert np.min(np.linalg.norm(hp - prop[0], axis=1)) < 0.039 + 0.02


def test_forest_file_loads_without_pickle(forest):
    assert P.DEFAULT_FOREST.stat().st_size <= 20e6
    with np.load(P.DEFAULT_FOREST, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    assert forest.part_names == P.PART_NAMES
    assert forest.n_trees >= 1 and forest.depth() >= 10


def test_damaged_forest_is_refused(tmp_path):
    cut = tmp_path / "cut.npz"
    data = P.DEFAULT_FOREST.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cut.npz"):
        P.load_forest(cut)
    with pytest.raises(InputError, match="not found"):
        P.load_forest(tmp_path / "missing.npz")
    # an intact zip whose trees point out of range
    with np.load(P.DEFAULT_FOREST, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    split = np.flatnonzero(arrays["left"] >= 0)[0]
    arrays["left"] = arrays["left"].copy()
    arrays["left"][split] = len(arrays["left"]) + 5
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(InputError, match="bad.npz.*out of range"):
        P.load_forest(bad)
    shutil.copy(P.DEFAULT_FOREST, tmp_path / "ok.npz")
    P.load_forest(tmp_path / "ok.npz")


@pytest.mark.slow
def test_train_parts_is_reproducible(tmp_path, model):
    pytest.importorskip("sklearn", reason="training needs the `train` extra (scikit-learn)")
    cfg = TrainConfig(**TINY)
    a = train_parts_command(tmp_path / "a.npz", cfg, model=model)
    b = train_parts_command(tmp_path / "b.npz", cfg, model=model)
    fa, fb = P.load_forest(a["out"]), P.load_forest(b["out"])
    for k in ("roots", "offsets", "thresholds", "left", "right", "leaf", "distributions"):
        assert np.array_equal(getattr(fa, k), getattr(fb, k)), k
    c = train_parts_command(tmp_path / "c.npz", TrainConfig(**{**TINY, "seed": 1}), model=model)
    fc = P.load_forest(c["out"])
    assert len(fc.thresholds) != len(fa.thresholds) or not np.array_equal(fc.thresholds, fa.thresholds)


def test_training_never_sees_heldout_clips(model):
    with pytest.raises(InputError, match="held-out"):
        pose_pool(model, 2.0, clips=("131_01", "23_15"))


def test_proposals_from_true_labels_sit_inside_their_parts(frames):
    cam, data = frames
    depth, mask, labels = data[0]
    parts = P.labels_to_parts(labels, depth)
    assert np.array_equal(parts.labels[mask], labels[mask])
    prop, conf = P.part_proposals(parts, cam)
    for k in range(P.N_PARTS):
        own = labels == k
        if own.sum() < 30:
            continue
        r, c = np.nonzero(own)
        z = depth[r, c]
        pts = np.stack([(c - cam.cx) / cam.fx * z, (r - cam.cy) / cam.fy * z, z], 1)
        # the mode of the part's own points, 39 mm behind them
        assert np.min(np.linalg.norm(pts - prop[k], axis=1)) < 0.039 + 0.02, P.PART_NAMES[k]


def test_part_compatible_pairs_are_the_nearest_compatible_ones_on_both_backends(model):
    """With parts (core/track/part_pairs.py) a vertex pairs with the nearest data point of its own
    or a neighbouring part: the numpy search equals a brute-force search, the compiled one the
    numpy one, and the two backends' ICP terms agree; the statistics' pairs do not change."""
    from types import SimpleNamespace

    from scipy.spatial import cKDTree

    from core.track.kernels import PoseKernel
    from core.track.part_pairs import UNKNOWN, nearest_compatible, part_neighbours, vertex_compat
    from core.track.subset import surface_subset

    nb = part_neighbours(model)
    assert np.array_equal(nb, nb.T) and nb.all(axis=1).sum() == 0
    hl, fl, hr = (P.PART_NAMES.index(n) for n in ("hand_left", "forearm_left", "hand_right"))
    assert nb[hl, fl] and not nb[hl, hr]
    rng = np.random.default_rng(5)
    shape = np.zeros(model.n_components)
    index = surface_subset(model, shape, 300)
    ok = vertex_compat(model, index, nb)
    kernels = {b: PoseKernel(model, shape, index, b) for b in ("numpy", "numba")
               if b == "numpy" or parts_numba.AVAILABLE}
    fk = kernels["numpy"].fk(model.zero_pose())
    V, N = kernels["numpy"].skin(fk)
    pts = V[rng.integers(0, len(V), 500)] + rng.normal(0, 0.03, (500, 3))
    lab = rng.integers(0, UNKNOWN + 1, 500).astype(np.int64)
    d1, j1, d2, j2 = nearest_compatible(V, ok, pts, lab, 0.15)
    D = np.linalg.norm(V[:, None] - pts[None], axis=2)
    D[~ok[:, lab]] = np.inf
    for d, j, M, other in ((d1, j1, D, len(pts)), (d2, j2, D.T, len(V))):
        best = M.min(axis=1)
        assert np.array_equal(np.isinf(d), ~(best < 0.15))
        assert np.array_equal(j, np.where(best < 0.15, np.argmin(M, axis=1), other))
        assert np.allclose(d[np.isfinite(d)], best[best < 0.15], atol=1e-12)
    seen = np.ones(len(V), bool)
    seen[::3] = False
    fac, vis = np.arange(len(V)), np.flatnonzero(seen)
    data = SimpleNamespace(points=pts, normals=np.zeros_like(pts), labels=lab, tree=cKDTree(pts))
    out = {}
    for b, k in kernels.items():
        k.part_ok = ok
        out[b] = k.backend.icp_terms(k, fk, V, N, seen, vis, fac, data, 0.1, 0.05, 0.15, k.jacobian(fk), 0.2)
    plain = kernels["numpy"].backend.icp_terms(kernels["numpy"], fk, V, N, seen, vis, fac,
                                               SimpleNamespace(**{**data.__dict__, "labels": None}), 0.1, 0.05,
                                               0.15, kernels["numpy"].jacobian(fk), 0.2)
    assert 0 < out["numpy"][2] < plain[2]              # fewer pairs: the incompatible ones are gone
    for x, y in zip(out["numpy"][3:], plain[3:]):      # the statistics' pairs are the unrestricted ones
        assert np.array_equal(x, y)
    if "numba" in out:
        from core.track.kernels_numba import nearest_pairs, nearest_pairs_parts

        e1, k1, e2, k2 = nearest_pairs_parts(V, pts, 0.15, ok, lab, *nearest_pairs(V, pts, 0.15))
        assert np.array_equal(k1, j1) and np.array_equal(k2, j2)
        a, b = out["numpy"], out["numba"]
        assert a[2] == b[2]
        assert np.abs(a[0] - b[0]).max() < 1e-9 * np.abs(a[0]).max() and np.abs(a[1] - b[1]).max() < 1e-12
        for x, y in zip(a[3:], b[3:]):
            assert np.array_equal(np.isinf(x), np.isinf(y)) and np.allclose(x[np.isfinite(x)], y[np.isfinite(y)])
    # parts_fallback: a vertex or point without a compatible pair within the gate takes its
    # unrestricted one; more pairs than restricted, at most as many as unrestricted, the same on both
    for b, k in kernels.items():
        k.part_fallback = True
        out[b] = k.backend.icp_terms(k, fk, V, N, seen, vis, fac, data, 0.1, 0.05, 0.15, k.jacobian(fk), 0.2)
        k.part_fallback = False
    restricted = kernels["numpy"].backend.icp_terms(kernels["numpy"], fk, V, N, seen, vis, fac, data, 0.1, 0.05,
                                                    0.15, kernels["numpy"].jacobian(fk), 0.2)
    assert restricted[2] < out["numpy"][2] <= plain[2]
    if "numba" in out:
        a, b = out["numpy"], out["numba"]
        assert a[2] == b[2]
        assert np.abs(a[0] - b[0]).max() < 1e-9 * np.abs(a[0]).max() and np.abs(a[1] - b[1]).max() < 1e-12


def test_arms_only_restricts_the_arm_vertices_alone(model):
    """parts_arms_only: an arm vertex keeps its part's compatible labels, every other vertex
    may pair with any label."""
    from core.track.part_pairs import ARM_PARTS, part_neighbours, vertex_compat

    nb = part_neighbours(model)
    index = np.arange(model.n_vertices)
    full, arms = vertex_compat(model, index, nb), vertex_compat(model, index, nb, arms_only=True)
    vp = P.vertex_parts(model.weights, model.bone_names, model.mean[:, 0])
    arm = np.isin(vp, ARM_PARTS)
    assert {P.PART_NAMES[p] for p in ARM_PARTS} == {f"{a}_{s}" for a in ("upper_arm", "forearm", "hand")
                                                    for s in ("left", "right")}
    assert arm.any() and (~arm).any()
    assert np.array_equal(arms[arm], full[arm]) and arms[~arm].all()
    assert not full[~arm].all()                # without arms_only the trunk and legs are restricted too


@pytest.mark.slow
def test_tracker_with_parts_beats_the_tracker_without_on_side_on_jumping_jacks(model):
    """The project's renderer: a held-out body doing the project's jumping jacks turned 34 deg
    from the camera (the far arm half hidden), 20 frames at 15 fps, 320x240 Kinect v1 noise,
    tracked with the shipped pose database from a searched first frame. With parts the mean
    joint error is far below the tracker's without them."""
    from core.body import motions
    from core.body.makehuman import BodySampler
    from core.body.poses import yaw_index
    from core.fit.segment import segment_person
    from core.io.depth import normals_from_depth
    from core.synth.pair import synthesize
    from core.track.posedb import load_posedb
    from core.track.tracker import Tracker

    cam = Camera.preset("kinect1").resized(320, 240)
    _, verts = BodySampler().heldout(3)
    rest = verts[: model.n_vertices]
    shape = model.project(rest)
    poses = motions.jumping_jacks(model, fps=15.0)[:20].copy()
    poses[:, yaw_index(model)] += 0.6
    frames = []
    for i, pose in enumerate(poses):
        view = synthesize(model, rest, pose, None, cam, 3.0, 1.0, "kinect1", np.random.default_rng(i))["views"]["front"]
        points, valid = cam.unproject(view["depth"]), view["depth"] > 0
        frames.append((view, segment_person(points, valid, cam, normals=normals_from_depth(points, valid))))
    db = load_posedb(model=model)
    errors = {}
    # the parts' own effect is measured without the clavicle limit, the noise floor of the
    # robust scale, the thin-limb point sample and the arm check's own-points fit, which mend
    # part of the same failure (the far arm dropped behind the trunk) and so narrow the gap;
    # with the shipped settings the parts must still win
    configs = {"parts alone": {"clavicle_drop": None, "noise_scale": 0.0, "thin_weight": 0.0, "arm_own": 0.0,
                               "arm_canonical": ()}, "shipped": {}}
    for name, options in configs.items():
        for parts in (False, True):
            tracker = Tracker(model, shape, cam, db, parts=parts, cam_from_model=frames[0][0]["camera_from_model"],
                              **options)
            errors[name, parts] = [1000 * np.linalg.norm(tracker.step(i, i / 15, seg).joints - view["joints"],
                                                         axis=1).mean() for i, (view, seg) in enumerate(frames)]
    mean = {k: float(np.mean(v)) for k, v in errors.items()}
    for name in configs:
        print(f"{name}: mean joint error (mm) without / with parts:", round(mean[name, False], 1),
              round(mean[name, True], 1), "worst frame with parts:", round(max(errors[name, True]), 1))
    assert mean["parts alone", True] < PARTS_RATIO * mean["parts alone", False]
    assert mean["shipped", True] < mean["shipped", False]
    assert max(errors["parts alone", True]) < PARTS_MAX_MM and max(errors["shipped", True]) < PARTS_MAX_MM
