"""The tracker: the pose database, geodesic extrema of a depth frame, the fast pose kernels,
frame-to-frame tracking of a synthetic CMU walk, recovery after dropped frames, the written
track.json / track.bvh, and sequences with bad frames."""
from __future__ import annotations

import numpy as np
import pytest

from core.io.camera import Camera, invert, transform
from core.io.depth import normals_from_depth
from core.errors import InputError
from core.track.features import geodesic_extrema
from core.track.posedb import (
    PERMUTATIONS,
    build_posedb,
    default_poses,
    end_effectors,
    load_posedb,
    pose_feature,
    save_posedb,
)
from core.fit.segment import segment_person
from core.body.poses import named_pose
from core.synth.pair import synthesize
from core.track import search
from core.track.kernels import select_kernels
from core.track.tracker import (
    RESET_SCHEDULE,
    SMOOTH_SIGMA,
    TRACK_SCHEDULE,
    Tracker,
    TrackerSettings,
    TrackWarning,
    track_sequence,
)
from core.track.trackfile import write_track

CAM = Camera.preset("kinect1").resized(320, 240)


def _needs_numba(backend: str) -> None:
    from core.track import kernels_numba

    if backend == "numba" and not kernels_numba.AVAILABLE:
        pytest.skip("numba is not installed (or SCAN_TO_RIG_JIT=0): only the numpy kernels run")


@pytest.fixture(params=["numpy", "numba"])
def backend(request) -> str:
    """The tracker's kernels: each test that takes this runs once per backend (numba skipped
    when it cannot be imported)."""
    _needs_numba(request.param)
    return request.param


@pytest.fixture(scope="module")
def body(model, sampler):
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    return rest, model.project(rest)


def _frame(model, rest, pose, seed=0):
    out = synthesize(model, rest, pose, None, CAM, 2.8, 1.0, "kinect1", np.random.default_rng(seed))
    view = out["views"]["front"]
    depth = view["depth"]
    points, valid = CAM.unproject(depth), depth > 0
    return view, segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))


def test_posedb_finds_its_own_entries_under_any_labelling(model, tmp_path):
    db = build_posedb(model, default_poses(model, 200, seed=3), {"source": "test"})
    assert 50 < len(db) <= 200
    rng = np.random.default_rng(0)
    for i in rng.choice(len(db), 5, replace=False):
        shuffled = db.features[i][PERMUTATIONS[rng.integers(120)]]
        idx, dist = db.query(shuffled, k=2)
        assert idx[0] == i and dist[0] < 1e-9
    path = save_posedb(db, model, tmp_path / "db.npz")
    again = load_posedb(path, model)
    assert np.allclose(again.poses, db.poses, atol=1e-6) and again.provenance["source"] == "test"
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        load_posedb(tmp_path / "bad.npz")


def test_pose_feature_ignores_heading_and_position(model):
    pose = named_pose(model, "walk")
    moved = pose.copy()
    moved[:3] += (0.5, -1.0, 0.1)
    from core.body.poses import yaw_index

    moved[yaw_index(model)] += 1.3
    assert np.allclose(pose_feature(model, None, pose), pose_feature(model, None, moved), atol=1e-9)


def test_geodesic_extrema_find_head_hands_and_feet(model, body):
    rest, shape = body
    view, seg = _frame(model, rest, named_pose(model, "scan"))
    ext = geodesic_extrema(seg.points, seg.pixels)
    effectors = transform(view["camera_from_model"], end_effectors(model, shape, view["pose"]))
    d = np.linalg.norm(ext[:, None] - effectors[None], axis=2)
    # every end effector has an extremum near it (head top, finger tips and toes are rounded ends)
    assert np.all(d.min(axis=0) < 0.08), np.round(d.min(axis=0) * 1000)


def test_geodesic_extrema_pruned_search_matches_the_full_one(model, body):
    """The extrema search stops each Dijkstra run at the current farthest distance: the same
    points as taking the minimum over complete runs."""
    from scipy.sparse.csgraph import dijkstra

    from core.track.features import pixel_graph

    rest, _ = body
    _, seg = _frame(model, rest, named_pose(model, "walk"), seed=3)
    keep = (seg.pixels[:, 0] % 2 == 0) & (seg.pixels[:, 1] % 2 == 0)
    P, U = seg.points[keep], seg.pixels[keep] // 2
    g = pixel_graph(U, P, max_jump=0.1)
    best = dijkstra(g, indices=int(np.argmin(np.linalg.norm(P - P.mean(axis=0), axis=1))))
    best = np.where(np.isfinite(best), best, -1.0)
    full = []
    for _ in range(5):
        far = int(np.argmax(best))
        full.append(P[far])
        d = dijkstra(g, indices=far)
        best = np.minimum(best, np.where(np.isfinite(d), d, np.inf))
    assert np.allclose(geodesic_extrema(seg.points, seg.pixels), np.array(full))


@pytest.mark.parametrize("name, seed", [("walk", 3), ("scan", 1), ("relaxed", 7)])
def test_compiled_geodesic_extrema_match_scipy_dijkstra(model, body, name, seed):
    """The compiled pixel graph and Dijkstra (core.track.kernels_numba) give the same graph distances as
    scipy's csgraph, with and without a search limit, and so the same extrema."""
    from scipy.sparse.csgraph import dijkstra

    from core.track.features import pixel_graph
    from core.track.kernels_numba import graph_dijkstra, pixel_neighbours

    _needs_numba("numba")
    rest, _ = body
    _, seg = _frame(model, rest, named_pose(model, name), seed=seed)
    keep = (seg.pixels[:, 0] % 2 == 0) & (seg.pixels[:, 1] % 2 == 0)
    P, U = seg.points[keep], seg.pixels[keep] // 2
    g = pixel_graph(U, P, max_jump=0.1)
    nbr, wt = pixel_neighbours(U.astype(np.int64), P, 0.1)
    assert (nbr >= 0).sum() == g.nnz                  # the same edges, each seen from both ends
    for start, limit in ((0, np.inf), (len(P) // 2, np.inf), (len(P) // 3, 0.3)):
        ref = dijkstra(g, indices=start, limit=limit)
        mine = graph_dijkstra(nbr, wt, start, limit)
        assert np.array_equal(np.isinf(ref), np.isinf(mine))
        assert np.allclose(mine[np.isfinite(mine)], ref[np.isfinite(ref)], atol=1e-12)
    assert np.allclose(select_kernels("numba").geodesic_extrema(seg.points, seg.pixels),
                       select_kernels("numpy").geodesic_extrema(seg.points, seg.pixels))


@pytest.mark.parametrize("n_coarse", [None, 300])
def test_screening_keeps_the_hypothesis_that_fits(model, body, n_coarse):
    """Early rejection (`Tracker.screen`): of a pose near the truth and poses far from it (other
    headings, another stance), after two iterations each only the best is refined on, and that
    is the one near the truth, ending within a few centimetres of it; also when the two
    screening iterations run on the coarse level (300 vertices and points, the default)."""
    from core.body.poses import yaw_index

    rest, shape = body
    truth = named_pose(model, "walk")
    view, seg = _frame(model, rest, truth, seed=5)
    tracker = Tracker(model, shape, CAM, None, n_coarse=n_coarse)
    tracker.step(0, 0.0, seg)                          # fixes the camera frame on the person
    data = tracker.frame_data(seg)
    near = truth.copy()
    near[3:] += np.random.default_rng(2).normal(0, 0.05, len(near) - 3)
    hyps = [("near", near)]
    for name, yaw in (("turned", np.pi / 2), ("back", np.pi)):
        p = truth.copy()
        p[yaw_index(model)] += yaw
        hyps.append((name, p))
    hyps.append(("rest", model.zero_pose()))
    hyps = [(n, tracker.place(p, data)) for n, p in hyps]
    out = search.screen(tracker, hyps[::-1], data, ((0.2, 0.06), (0.12, 0.04), (0.07, 0.02), (0.05, 0.015)), keep=1)
    assert len(out) == 1 and out[0][1] == "near"
    joints = transform(tracker.cam_from_model, tracker.kernel.joints(out[0][2]))
    assert 1000 * np.linalg.norm(joints - view["joints"], axis=1).mean() < 40.0


def test_a_raised_arm_out_of_reach_of_the_local_fit_is_anchored_on_its_extremum(model, body, backend):
    """The prediction has the right arm hanging, the depth shows it raised above the shoulder
    (the wave motion's frames 5 and 20): the raised hand is a geodesic extremum the predicted body
    does not explain, so `Tracker.anchors` gives it to the right arm's tip; the local fit with
    that anchor brings the hand up, without it the gated correspondences leave it down; on the
    fitted pose no anchor is left."""
    from core.body.motions import project_motion

    rest, shape = body
    motion = project_motion(model)
    down, up = motion[5], motion[20]
    view0, seg0 = _frame(model, rest, down, seed=1)
    tracker = Tracker(model, shape, CAM, load_posedb(model=model), backend=backend)
    tracker.step(0, 0.0, seg0)
    view, seg = _frame(model, rest, up, seed=2)
    data = tracker.frame_data(seg)
    rows, goal = search.anchors(tracker, tracker.previous, data)
    hand = model.bone_index("RightHand")
    true_joints = transform(invert(tracker.cam_from_model), view["joints"])
    nearest = model.bone_names[int(np.argmin(np.linalg.norm(true_joints - goal[0], axis=1)))] if len(goal) else None
    print("anchor rows:", rows, "nearest true joint:", nearest, "target to the true wrist (mm):",
          np.round(1000 * np.linalg.norm(goal - true_joints[hand], axis=1)))
    assert list(rows) == [1]                                  # the right arm's tip, nothing else
    # the target is the raised hand: its nearest true joint is one of the right hand's (the
    # extremum lies at the fingertips, 186 mm from the wrist)
    assert nearest.startswith("RightHand") and np.linalg.norm(goal[0] - true_joints[hand]) < 0.25
    err, fitted = {}, {}
    for name, anchors in (("anchored", (rows, goal)), ("free", None)):
        fitted[name], _ = tracker.icp(tracker.previous, data, ref=tracker.previous, anchors=anchors)
        joints = transform(tracker.cam_from_model, tracker.kernel.joints(fitted[name]))
        err[name] = 1000 * np.linalg.norm(joints[hand] - view["joints"][hand])
    print("right hand error (mm):", {k: round(v) for k, v in err.items()})
    assert err["anchored"] < 100.0 and err["free"] > 250.0       # measured 74 and 397 mm
    # once the arm is up, the extremum is explained: no anchor pulls on a fit that is right
    assert len(search.anchors(tracker, fitted["anchored"], data)[0]) == 0


def test_a_tracker_lost_from_the_start_finds_the_person_by_searching_like_the_first_frame(model, body, backend):
    """The tracker starts half a metre beside the person (as when the first frame's search chose
    wrong): the gated correspondences cannot reach the depth, and since the fit has never been
    better its own history calls the poor score typical, so no look-up is asked for. The score
    is poor in absolute terms, so the frame is searched like the first one
    (`Tracker.relocalize`) and the person is found at once; with relocalize=None the fit stays
    beside the person."""
    rest, shape = body
    pose = named_pose(model, "walk")
    views = [_frame(model, rest, pose, seed=s) for s in range(4)]
    start = Tracker(model, shape, CAM, None, backend=backend)
    start.step(0, 0.0, views[0][1])
    off = start.previous.copy()
    off[0] += 0.5                                            # the model frame's x: sideways
    err = {}
    for label, relocalize in (("relocalize", TrackerSettings.relocalize), ("none", None)):
        tracker = Tracker(model, shape, CAM, load_posedb(model=model), relocalize=relocalize, backend=backend,
                          cam_from_model=start.cam_from_model, previous=off.copy())
        errors = []
        for i in (1, 2, 3):
            frame = tracker.step(i, i / 30, views[i][1])
            errors.append(1000 * np.linalg.norm(frame.joints - views[i][0]["joints"], axis=1).mean())
        err[label] = (np.round(errors), tracker.relocalizations)
    print("joint error per frame from the pose beside the person (mm), searches:", err)
    # measured 50, 57, 62 mm with the search; 524, 522, 522 mm without
    assert err["relocalize"][1] >= 1 and max(err["relocalize"][0]) < 80.0
    assert err["none"][1] == 0 and min(err["none"][0]) > 200.0


def test_tracker_follows_a_slow_motion(model, body, backend):
    """From the scan pose a quarter of the way into a stride over 6 frames: joints within 40 mm
    on average in every frame."""
    rest, shape = body
    a, b = named_pose(model, "scan"), named_pose(model, "walk")
    tracker = Tracker(model, shape, CAM, None, backend=backend)
    errors = []
    for i, w in enumerate(np.linspace(0.0, 0.25, 6)):
        view, seg = _frame(model, rest, (1 - w) * a + w * b, seed=i)
        frame = tracker.step(i, i / 30, seg)
        errors.append(1000 * np.linalg.norm(frame.joints - view["joints"], axis=1).mean())
    print("tracked joint error per frame (mm):", np.round(errors, 1))
    assert max(errors) < 40.0


@pytest.mark.shared_data
def test_track_command_writes_track_json_and_bvh(model, sampler, tmp_path, capsys):
    """synth-sequence (a CMU walk, 12 frames, 320x240) -> track -> track.json and track.bvh that
    other tools can read; the joints settle near the truth after the first frames."""
    import json
    import subprocess
    import sys

    from core.io.bvh import read_bvh
    from core.body.model import DEFAULT_MODEL
    from core.body.person import write_person
    from support import REPO, SHARED_DATA

    clip = SHARED_DATA / "cmu" / "131_01.bvh"
    if not clip.exists():
        pytest.skip(f"{clip} is absent (the shared data folder is not beside the repo)")
    seq = tmp_path / "seq"
    r = subprocess.run([sys.executable, "-m", "core", "synth-sequence", "--bvh", str(clip), "--shape-seed", "4",
                        "--size", "320x240", "--frames", "12", "--out", str(seq)], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    _, verts = sampler.heldout(4)
    shape = model.project(verts[: model.n_vertices])
    write_person(tmp_path / "person", model, DEFAULT_MODEL, shape, {}, {}, {})
    out = tmp_path / "track"
    r = subprocess.run([sys.executable, "-m", "core", "track", "--sequence", str(seq), "--person",
                        str(tmp_path / "person" / "person.json"), "--out", str(out)], cwd=REPO,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    track = json.loads((out / "track.json").read_text())
    truth = json.loads((seq / "truth.json").read_text())
    assert track["format"] == "scan_to_rig.track" and len(track["frames"]) == 12
    names = track["bone_names"]
    errors = [1000 * np.linalg.norm(np.array([f["joints"][n] for n in names])
                                    - np.array([truth["frames"][f["index"]]["joints"][n] for n in names]), axis=1).mean()
              for f in track["frames"]]
    print("track joint error per frame (mm):", np.round(errors))
    assert np.median(errors[4:]) < 40.0        # measured 19 mm
    motion = read_bvh(out / "track.bvh")
    assert motion.n_frames == 12 and set(names) <= set(motion.names)
    # the backward pass is recorded; --no-backward leaves the forward pass's poses
    done = json.loads(r.stdout)
    assert track["backward_pass"]["frames_revised"] == done["frames_revised"]
    # a revised frame is named by the backward pass: "backward", "refined", or either of them or
    # "forward" (the forward pose) with the arm check's winner after a "+"
    assert sum(f["hypothesis"].split("+")[0] in ("backward", "refined", "forward")
               for f in track["frames"]) == done["frames_revised"]
    # the further options through the same entry point in this process: a subprocess each would
    # repeat the start-up (imports, model, pose database) that the run above has covered
    from core.app.cli import main

    person = str(tmp_path / "person" / "person.json")
    assert main(["track", "--sequence", str(seq), "--person", person, "--no-backward",
                 "--out", str(tmp_path / "fwd")]) == 0
    forward = json.loads((tmp_path / "fwd" / "track.json").read_text())
    assert forward["backward_pass"] == {"frames_revised": 0, "seconds": 0.0, "iterations": 0,
                                        "smoothing_sigma_frames": 0.0}
    assert track["backward_pass"]["smoothing_sigma_frames"] == 0.7
    assert track["backward_pass"]["iterations"] == TrackerSettings.revisit_iterations == 12
    assert all(f["hypothesis"] not in ("backward", "refined") for f in forward["frames"])
    # a quicker backward pass on request; a count below 1 is refused before anything runs. Here
    # without timestamps.txt: what the reader assumed is said on the console
    (seq / "timestamps.txt").unlink()
    capsys.readouterr()
    assert main(["track", "--sequence", str(seq), "--person", person, "--backward-iterations", "3",
                 "--out", str(tmp_path / "quick")]) == 0
    assert f"note: {seq}: no timestamps.txt: 30 fps assumed" in capsys.readouterr().err
    assert json.loads((tmp_path / "quick" / "track.json").read_text())["backward_pass"]["iterations"] == 3
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        main(["track", "--sequence", str(seq), "--person", person, "--backward-iterations", "0",
              "--out", str(tmp_path / "zero")])
    assert stop.value.code == 2 and "--backward-iterations: must be at least 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "zero").exists()



def test_smoothing_follows_runs_of_frames_and_keeps_headings_and_limits(model):
    """The temporal smoothing after the backward pass: jitter around a smooth motion is reduced;
    a skipped frame or a time gap (frames dropped) splits the runs, so no pose is blended with
    one across it; a heading of 179 degrees next to one of -179 (the same turn, 2 degrees
    apart) is smoothed as such, not averaged to 0; every pose stays within the joint limits; the
    joints are those of the smoothed pose."""
    from core.track.tracker import smooth_frames
    from core.track.trackfile import TrackFrame

    rng = np.random.default_rng(0)
    tracker = Tracker(model, np.zeros(model.n_components), CAM, None, cam_from_model=np.eye(4))
    k, yaw = tracker.kernel, tracker.k_yaw
    n = 30
    t = np.arange(n) / 30.0
    true = np.zeros((n, len(k.lower) + 3))
    true[:, 3:] = np.clip(0.3 * np.sin(2 * np.pi * t)[:, None], k.lower, k.upper)
    true[:, yaw] = np.pi - 0.1 + 0.2 * t / t[-1]                 # 174 -> 186 degrees: past the wrap
    noisy = true + rng.normal(0, 0.03, true.shape)
    noisy[:, 3:] = np.clip(noisy[:, 3:], k.lower, k.upper)
    wrapped = noisy.copy()
    wrapped[:, yaw] = np.angle(np.exp(1j * noisy[:, yaw]))     # as a tracker may give them: in (-pi, pi]
    assert (wrapped[:, yaw] < 0).any() and (wrapped[:, yaw] > 0).any()
    frames = [TrackFrame(i, float(t[i]), wrapped[i], np.zeros((model.n_bones, 3)), 0.01, "previous", 0.0)
              for i in range(n)]
    out = smooth_frames(tracker, frames, 0.7)
    Q = np.array([f.pose for f in out])
    turn = lambda a, b: np.abs(np.angle(np.exp(1j * (a - b))))      # noqa: E731
    assert turn(Q[:, yaw], true[:, yaw]).max() < 0.1                 # never averaged across the wrap
    assert np.all(Q[:, 3:] >= k.lower - 1e-12) and np.all(Q[:, 3:] <= k.upper + 1e-12)
    err = lambda P: np.abs(P[:, 6:] - true[:, 6:]).mean()          # noqa: E731
    assert err(Q) < 0.8 * err(noisy)
    for f in out:
        assert np.allclose(f.joints, transform(tracker.cam_from_model, k.joints(f.pose)))
    assert [(f.index, f.time, f.hypothesis) for f in out] == [(f.index, f.time, f.hypothesis) for f in frames]
    # a split: frame 15 skipped (index gap), then frames 20.. a second later (time gap)
    keep = [f for f in frames if f.index != 15]
    late = [TrackFrame(f.index, f.time + (1.0 if f.index >= 20 else 0.0), f.pose, f.joints, f.score,
                       f.hypothesis, f.seconds) for f in keep]
    for split in (keep, late):
        moved = [TrackFrame(f.index, f.time, f.pose + (0.5 * (f.index >= 20) if split is late else 0.0) *
                            np.r_[np.ones(3), np.zeros(len(f.pose) - 3)], f.joints, f.score, f.hypothesis,
                            f.seconds) for f in split]
        smoothed = {f.index: f.pose for f in smooth_frames(tracker, moved, 0.7)}
        alone = {f.index: f.pose for f in smooth_frames(tracker, [f for f in moved if f.index < 15], 0.7)}
        assert all(np.allclose(smoothed[i], alone[i]) for i in range(15))
        if split is late:
            after = {f.index: f.pose for f in smooth_frames(tracker, [f for f in moved if f.index >= 20], 0.7)}
            assert all(np.allclose(smoothed[i], after[i]) for i in range(20, n))


# --- the fast kernels ------------------------------------------------------------------------

def test_pose_kernel_matches_the_general_model_code(model, rng, backend):
    """The tracker's specialised kinematics, skinning and pose Jacobian on a vertex subset agree
    with BodyModel.kinematics / pose / posed_joints and energies.vertex_jacobian, both in numpy
    and compiled (core.track.kernels_numba), and so does the pose Jacobian with finite differences."""
    from core.fit.energies import vertex_jacobian
    from core.track.kernels import PoseKernel
    from core.track.subset import surface_subset
    from support import random_pose

    shape = rng.normal(0, 1, model.n_components) * np.sqrt(model.variances)
    index = surface_subset(model, shape, 300)
    # spread over the body: every bone with DOFs dominates some of the chosen vertices
    dominant = np.asarray(model.weights[index].argmax(axis=1)).ravel()
    assert set(model.dofs.bone) <= set(dominant)
    kernel = PoseKernel(model, shape, index, backend)
    assert kernel.backend.name == backend
    pose = random_pose(model, rng)
    fk = kernel.fk(pose)
    kin = model.kinematics(shape, pose)
    for mine, theirs in zip(fk, (kin.R, kin.t, kin.omega, kin.point)):
        assert np.allclose(mine, theirs, atol=1e-12)
    V, N = kernel.skin(fk)
    assert np.allclose(V, model.pose(shape, pose, index).vertices, atol=1e-12)
    assert np.allclose(np.linalg.norm(N, axis=1), 1.0)
    assert np.allclose(kernel.joints(pose), model.posed_joints(shape, pose), atol=1e-12)
    J = kernel.jacobian(fk)
    assert np.allclose(J, vertex_jacobian(model, shape, pose, index, want_shape=False).pose, atol=1e-12)
    rows = rng.choice(len(index), 40, replace=False)
    assert np.allclose(kernel.jacobian(fk, rows), J[rows], atol=1e-12)
    step = 1e-6
    for k in rng.choice(len(pose), 8, replace=False):
        e = np.zeros(len(pose))
        e[k] = step
        numeric = (kernel.positions(kernel.fk(pose + e)) - kernel.positions(kernel.fk(pose - e))) / (2 * step)
        assert np.allclose(J[:, :, k], numeric, atol=1e-7)
    sub = kernel.with_index(index[rows[:10]])
    assert np.allclose(sub.skin(fk)[0], V[rows[:10]], atol=1e-12)
    assert np.allclose(sub.jacobian(fk), J[rows[:10]], atol=1e-12)
    # the normal equations' gradient is half the derivative of their energy
    K = 200
    vert = rng.integers(0, len(index), K)
    target = V[vert] + rng.normal(0, 0.02, (K, 3))
    w = rng.random(K)
    H, g, E = kernel.normal_equations(fk, V, vert, target, N[vert], w)

    def energy(p):
        d = kernel.skin(kernel.fk(p))[0][vert] - target
        return np.sum(w * (np.einsum("ij,ij->i", d, N[vert]) ** 2 + 0.2 * np.einsum("ij,ij->i", d, d)))

    assert E == pytest.approx(energy(pose))
    step = np.eye(len(pose)) * 1e-6
    numeric = np.array([(energy(pose + e) - energy(pose - e)) / 2e-6 for e in step])
    assert np.allclose(2 * g, numeric, atol=1e-6 * max(1.0, np.abs(numeric).max()))
    assert np.allclose(H, H.T) and np.all(np.linalg.eigvalsh(H) > -1e-9)
    # the floor term's shortcut (one shared plane normal, only J's projection on it) is the same
    assert np.allclose(kernel.positions(fk), V, atol=1e-12)
    n = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    h = rng.normal(0, 0.02, K)
    Hp, gp, _ = kernel.normal_equations(fk, V, vert, V[vert] - h[:, None] * n, np.tile(n, (K, 1)), w,
                                        plane=1.0, point=0.0)
    Hq, gq = kernel.plane_normal_equations(fk, vert, n, h, w)
    assert np.allclose(Hq, Hp, atol=1e-12 * np.abs(Hp).max()) and np.allclose(gq, gp, atol=1e-12 * np.abs(gp).max())
    # a stale Jacobian passed in gives the same equations as one computed there
    H2, g2, E2 = kernel.normal_equations(fk, V, vert, target, N[vert], w, jacobian=J)
    assert np.allclose(H2, H, atol=1e-12 * np.abs(H).max()) and np.allclose(g2, g) and E2 == pytest.approx(E)


def test_the_two_backends_give_the_same_kernel_outputs(model, rng):
    """The numpy and the numba kernels (`core.track.kernels`) on one pose and one vertex subset:
    the same forward kinematics, skinning, Jacobian (all rows and some), normal equations (point
    and plane) and Gauss-Newton update, to 1e-9."""
    from core.track.kernels import PoseKernel
    from core.track.subset import surface_subset
    from support import random_pose

    _needs_numba("numba")
    shape = rng.normal(0, 1, model.n_components) * np.sqrt(model.variances)
    index = surface_subset(model, shape, 300)
    a, b = PoseKernel(model, shape, index, "numpy"), PoseKernel(model, shape, index, "numba")
    pose = random_pose(model, rng)
    fa, fb = a.fk(pose), b.fk(pose)
    for x, y in zip(fa, fb):
        assert np.abs(x - y).max() < 1e-9
    for x, y in zip(a.skin(fa), b.skin(fb)):
        assert np.abs(x - y).max() < 1e-9
    rows = np.sort(rng.choice(len(index), 40, replace=False))
    J = a.jacobian(fa)
    assert np.abs(J - b.jacobian(fb)).max() < 1e-9
    assert np.abs(a.jacobian(fa, rows) - b.jacobian(fb, rows)).max() < 1e-9
    V, N = a.skin(fa)
    vert = rng.integers(0, len(index), 200)
    target = V[vert] + rng.normal(0, 0.02, (200, 3))
    w = rng.random(200)
    (Ha, ga, Ea), (Hb, gb, Eb) = (k.normal_equations(f, V, vert, target, N[vert], w, jacobian=J)
                                  for k, f in ((a, fa), (b, fb)))
    assert np.abs(Ha - Hb).max() < 1e-9 * max(1.0, np.abs(Ha).max()) and np.abs(ga - gb).max() < 1e-9
    assert Ea == pytest.approx(Eb, abs=1e-12)
    n = np.array([0.0, 0.0, 1.0])
    h = rng.normal(0, 0.02, 40)
    (Pa, qa), (Pb, qb) = (k.plane_normal_equations(f, rows, n, h, w[:40]) for k, f in ((a, fa), (b, fb)))
    assert np.abs(Pa - Pb).max() < 1e-9 and np.abs(qa - qb).max() < 1e-9
    steps = []
    for k in (a, b):
        p = pose.copy()
        k.backend.gn_update(Ha.copy(), ga.copy(), p, np.full(len(p), 1e-3), pose, 0.0, k.lower, k.upper, 0.35, 0.15)
        steps.append(p)
    assert np.abs(steps[0] - steps[1]).max() < 1e-9 and np.abs(steps[0] - pose).max() > 1e-6


def test_the_backend_is_chosen_once_and_auto_falls_back_on_numpy(model, monkeypatch):
    """The "auto" backend is numba when it can be imported, else numpy; asking for numba without it is an
    error, as is an unknown backend; both backends implement the whole `Kernels` interface."""
    from core.track import kernels_numba
    from core.track.kernels import Kernels
    from core.track.kernels_numpy import NumpyKernels

    assert isinstance(NumpyKernels(), Kernels) and isinstance(kernels_numba.NumbaKernels(), Kernels)
    expected = "numba" if kernels_numba.AVAILABLE else "numpy"
    assert select_kernels("auto").name == expected == select_kernels().name
    monkeypatch.setattr(kernels_numba, "AVAILABLE", False)
    assert select_kernels("auto").name == "numpy"
    with pytest.raises(ValueError, match="numba"):
        select_kernels("numba")
    with pytest.raises(ValueError, match="backend"):
        TrackerSettings(backend="cuda")
    with pytest.raises(Exception):
        TrackerSettings().n_points = 5                 # frozen: a run's settings do not change
    tracker = Tracker(model, np.zeros(model.n_components), CAM, None, n_points=500)
    assert tracker.settings.n_points == 500 and tracker.kernels.name == "numpy"
    assert all(k.backend is tracker.kernels for k in (tracker.kernel, tracker.coarse_kernel, tracker.sole_kernel,
                                                      tracker.tip_kernel))


def test_nearest_pairs_match_kd_tree_queries_both_ways(rng):
    """The compiled correspondence search gives what cKDTree.query with distance_upper_bound
    gives, both ways: the same neighbours and distances, inf and the other set's size where
    nothing is within the bound (also for an empty set)."""
    from scipy.spatial import cKDTree

    _needs_numba("numba")
    from core.track.kernels_numba import nearest_pairs

    for na, npts, bound in ((300, 500, 0.15), (250, 480, 0.35), (40, 500, 0.05), (0, 100, 0.1), (20, 0, 0.1)):
        A = rng.normal(0, 1, (na, 3)) * [0.2, 0.15, 0.5]
        P = rng.normal(0, 1, (npts, 3)) * [0.2, 0.15, 0.5]
        dA, jA, dP, jP = nearest_pairs(A, P, bound)
        for (d, j), (X, Y) in (((dA, jA), (A, P)), ((dP, jP), (P, A))):
            if len(Y) == 0:
                assert np.all(np.isinf(d)) and np.all(j == 0)
                continue
            de, je = cKDTree(Y).query(X, distance_upper_bound=bound)
            assert np.array_equal(np.isinf(d), np.isinf(de)) and np.array_equal(j, je)
            assert np.allclose(d[np.isfinite(d)], de[np.isfinite(de)], atol=1e-12)
        assert np.isfinite(dA).any() or na == 0 or npts == 0


# --- a synthetic CMU walk ----------------------------------------------------------------------

WALK_FRAMES = 36


@pytest.fixture(scope="module")
def walk(model, sampler, tmp_path_factory):
    """36 frames (30 fps, 320x240, Kinect v1 noise) of CMU 131_01 on held-out body 4 at 2.6 m,
    and that body's shape (its projection into the shape space: these tests are about tracking,
    not personalization)."""
    from core.synth.sequence import synth_sequence_command
    from core.io.sequence import read_sequence, read_truth
    from support import SHARED_DATA

    clip = SHARED_DATA / "cmu" / "131_01.bvh"
    if not clip.exists():
        pytest.skip(f"{clip} is absent (the shared data folder is not beside the repo)")
    out = tmp_path_factory.mktemp("walk")
    synth_sequence_command(bvh=clip, shape_seed=4, width=320, height=240, frames=WALK_FRAMES, distance=2.6,
                           out_dir=out, model=model, sampler=sampler)
    _, verts = sampler.heldout(4)
    return read_sequence(out), read_truth(out), model.project(verts[: model.n_vertices])


def _subsequence(seq, keep):
    from dataclasses import replace

    keep = list(keep)
    return replace(seq, frames=[seq.frames[i] for i in keep], timestamps=seq.timestamps[keep], numbers=None)


def _errors(frames, true_joints) -> np.ndarray:
    """Per tracked frame, the mean joint error (mm) against the true joints (F, B, 3)."""
    return np.array([1000 * np.linalg.norm(f.joints - true_joints[f.index], axis=1).mean() for f in frames])


@pytest.mark.shared_data
@pytest.mark.parametrize("backend", ["numba", pytest.param("numpy", marks=pytest.mark.slow)])
def test_tracker_follows_a_cmu_walk(model, walk, backend):
    """With the shipped database, the walk is followed: after the first few frames (the first
    frame starts from scratch) the mean joint error stays low, every frame is tracked, and the
    fast path segments the frames after the first. (The numpy kernels' run is `slow`: left out of
    the numpy-2 run, where the next tests but one track the walk with both backends to the same
    joints.)"""
    _needs_numba(backend)
    seq, truth, shape = walk
    frames, tracker = track_sequence(model, shape, _subsequence(seq, range(24)), posedb=load_posedb(model=model),
                                     backend=backend)
    err = _errors(frames, truth["joints"])
    print("joint error per frame (mm):", np.round(err).astype(int))
    assert len(frames) == 24 and not tracker.skipped
    assert np.median(err[6:]) < 30.0 and err[6:].max() < 50.0     # measured 19 and 28 mm
    assert all(f.hypothesis for f in frames) and np.all(np.isfinite([f.score for f in frames]))


def test_compiled_icp_iteration_matches_the_numpy_one(model, body):
    """One frame's visibility test and ICP fit (correspondences both ways, gating, normal
    agreement, robust weights, normal equations, floor) give the same result compiled and in
    numpy, from a start 5 cm and a few degrees off, on the full and on the coarse level."""
    _needs_numba("numba")
    rest, shape = body
    truth = named_pose(model, "walk")
    view, seg = _frame(model, rest, truth, seed=3)
    start = truth.copy()
    start[3:] += np.random.default_rng(4).normal(0, 0.08, len(start) - 3)
    start[:3] += [0.05, -0.03, 0.02]
    out = []
    for backend in ("numpy", "numba"):
        tracker = Tracker(model, shape, CAM, None, backend=backend)
        assert tracker.kernel.backend.name == backend
        tracker.step(0, 0.0, seg)                      # fixes the camera frame on the person
        data = tracker.frame_data(seg)
        V, N = tracker.kernel.skin(tracker.kernel.fk(start))
        out.append((tracker.visible(V, N, data), tracker.icp(start, data), tracker.icp(start, data, coarse=True)))
    (vis_a, (pose_a, stats_a), coarse_a), (vis_b, (pose_b, stats_b), coarse_b) = out
    # the screening level (fewer vertices and points) too
    assert np.abs(coarse_a[0] - coarse_b[0]).max() < 1e-9 and coarse_a[1][0] == pytest.approx(coarse_b[1][0], abs=1e-12)
    assert np.abs(coarse_a[0] - pose_a).max() > 1e-6          # it is another fit
    assert np.array_equal(vis_a[0], vis_b[0]) and np.array_equal(vis_a[1], vis_b[1])
    assert np.array_equal(np.isinf(vis_a[2]), np.isinf(vis_b[2]))
    assert np.allclose(vis_a[2][np.isfinite(vis_a[2])], vis_b[2][np.isfinite(vis_b[2])], atol=1e-12)
    assert vis_a[0].sum() > 100
    assert np.abs(pose_a - pose_b).max() < 1e-9
    assert stats_a[0] == pytest.approx(stats_b[0], abs=1e-12) and stats_a[1] == pytest.approx(stats_b[1])
    assert np.abs(pose_a - start).max() > 0.01               # the fit moved


@pytest.mark.shared_data
def test_compiled_kernels_track_as_the_numpy_ones(model, walk):
    """With and without numba the tracker (look-ups and searches included) follows the walk
    to the same joints: the compiled kernels change the speed, not the result."""
    from core.track.posedb import load_posedb
    from core.track.tracker import track_sequence

    _needs_numba("numba")
    seq, truth, shape = walk
    short = _subsequence(seq, range(12))
    runs = [track_sequence(model, shape, short, load_posedb(), backend=b)[0] for b in ("numpy", "numba")]
    assert [f.index for f in runs[0]] == [f.index for f in runs[1]] == list(range(12))
    gap = max(float(np.abs(a.joints - b.joints).max()) for a, b in zip(*runs))
    assert gap < 1e-4, f"joints {gap * 1000:.3f} mm apart"


@pytest.mark.shared_data
def test_database_only_baseline_tracks_each_frame_on_its_own(model, walk):
    """The benchmark's database-only baseline: every frame from database poses alone (no
    previous pose), so every winner is a database entry; it finds the person's rough pose but is
    much worse than tracking (the database holds no walk). Without a database it refuses."""
    seq, truth, shape = walk
    short = _subsequence(seq, range(6))
    frames, _ = track_sequence(model, shape, short, posedb=load_posedb(model=model), database_only=True)
    err = _errors(frames, truth["joints"])
    print("database-only joint error per frame (mm):", np.round(err).astype(int))
    assert len(frames) == 6 and all(f.hypothesis.startswith("db:") for f in frames)
    assert np.median(err) < 120.0                                  # measured 94 mm (tracking: 19)
    with pytest.raises(ValueError, match="needs a pose database"):
        track_sequence(model, shape, short, posedb=None, database_only=True)


@pytest.fixture(scope="module")
def side_step(model, sampler, tmp_path_factory):
    """40 frames of the CMU walk 131_01 on held-out body 4, facing the camera at 2.6 m, while the
    whole body slides sideways at 3 cm per frame (0.9 m/s) from 0.6 m left to 0.6 m right: a
    motion that frame-to-frame tracking follows, until frames are dropped."""
    from core.synth.sequence import _retarget_bvh, place_motion, synth_sequence_command
    from core.io.sequence import read_sequence, read_truth
    from support import SHARED_DATA

    clip = SHARED_DATA / "cmu" / "131_01.bvh"
    if not clip.exists():
        pytest.skip(f"{clip} is absent (the shared data folder is not beside the repo)")
    _, verts = sampler.heldout(4)
    rest = verts[: model.n_vertices]
    shape = model.project(rest)
    motion, _ = _retarget_bvh(clip, model, shape, 30.0, 40)
    motion, _ = place_motion(model, rest, motion, 0.0)
    motion[:, 0] += 0.03 * (np.arange(len(motion)) - len(motion) / 2)
    out = tmp_path_factory.mktemp("side_step")
    synth_sequence_command(poses=motion, poses_fps=30.0, place=False, shape_seed=4, width=320, height=240,
                           distance=2.6, out_dir=out, model=model, sampler=sampler)
    return read_sequence(out), read_truth(out), shape


@pytest.mark.shared_data
def test_a_sideways_jump_is_followed_at_once(model, side_step):
    """Frames 10..24 dropped: the person jumps 0.45 m sideways between two frames. The root's
    prediction follows the person's points (`Tracker.follow_centroid`), so both the full tracker
    and the local-only one are with the person on the first frame after the jump; without that
    prediction the local-only tracker loses the person for good."""
    seq, truth, shape = side_step
    keep = list(range(10)) + list(range(25, 40))
    cut = _subsequence(seq, keep)
    true = truth["joints"][keep]
    # the forward pass alone (as in real time): the backward pass would mend the frames after
    # the jump from the later ones, whichever prediction the forward pass used
    runs = {"local": track_sequence(model, shape, cut, posedb=None, backward=False)[0],
            "full": track_sequence(model, shape, cut, posedb=load_posedb(model=model), backward=False)[0],
            "local, no centroid": track_sequence(model, shape, cut, posedb=None, follow_centroid=False,
                                                 backward=False)[0]}
    err = {k: _errors(v, true) for k, v in runs.items()}
    for k, e in err.items():
        print(f"joint error (mm) {k}:", np.round(e).astype(int))
    for k in ("local", "full"):               # measured: local 23 mm and 20 mm, full 43 and 46 mm
        assert np.median(err[k][4:10]) < 50.0 and err[k][10] < 60.0 and np.median(err[k][10:]) < 55.0
    assert err["local, no centroid"][10:].min() > 200.0                 # measured > 380 mm


@pytest.fixture(scope="module")
def wave_jump(model, sampler, tmp_path_factory):
    """The project's wave-march-squat motion (`core.body.motions`), 45 frames, held-out body 4 at 2.6 m,
    320x240, with frames 6..19 dropped: the right arm jumps from hanging to raised above the
    shoulder between two frames."""
    from core.body.motions import project_motion
    from core.synth.sequence import place_motion, synth_sequence_command
    from core.io.sequence import read_sequence, read_truth

    _, verts = sampler.heldout(4)
    rest = verts[: model.n_vertices]
    motion, _ = place_motion(model, rest, project_motion(model)[:45], 0.0)
    out = tmp_path_factory.mktemp("wave_jump")
    synth_sequence_command(poses=motion, poses_fps=30.0, place=False, shape_seed=4, width=320, height=240,
                           distance=2.6, out_dir=out, model=model, sampler=sampler)
    seq, truth = read_sequence(out), read_truth(out)
    keep = list(range(6)) + list(range(20, 45))
    return _subsequence(seq, keep), truth["joints"][keep], model.project(rest)


def test_tracker_recovers_after_dropped_frames_where_local_tracking_fails(model, wave_jump):
    """After the jump (frame 6 of the cut sequence) the local-only tracker (no database) keeps
    the arm down for several frames; the full tracker notices the lost arm and resets it onto
    the free geodesic extremum, back with the person within 2 frames."""
    cut, true, shape = wave_jump
    # the forward pass alone: how soon each tracker is back, as in real time
    local, _ = track_sequence(model, shape, cut, posedb=None, backward=False)
    full, tracker = track_sequence(model, shape, cut, posedb=load_posedb(model=model), backward=False)
    e_local, e_full = _errors(local, true), _errors(full, true)
    print("joint error (mm) local-only:", np.round(e_local).astype(int), "full:", np.round(e_full).astype(int))
    print("hypotheses after the jump:", [f.hypothesis for f in full[6:10]])
    # both follow the first six frames
    assert np.median(e_local[:6]) < 40.0 and np.median(e_full[:6]) < 40.0
    # the five frames after the jump: local-only off by 60-90 mm, the full tracker back after 1
    assert e_local[6:11].mean() > 60.0                                   # measured 72 mm
    assert e_full[8:11].max() < 40.0 and e_full[6:11].mean() < 0.6 * e_local[6:11].mean()   # 25-27 mm; 37 mm
    assert np.median(e_full[6:]) < 25.0                                  # measured 16 mm


def test_the_backward_pass_mends_the_frames_after_a_jump_from_the_later_ones(model, wave_jump):
    """The local-only tracker keeps the arm down for a few frames after the jump and then finds
    it; the backward pass (on by default: the sequence is recorded) tracks those frames again
    from the later ones, where the arm is up, and keeps those poses where they explain the depth
    better. Three sampling seeds (which frames the forward pass gets late depends on them)."""
    cut, true, shape = wave_jump
    after, whole = [], []
    for seed in (0, 1, 2):
        forward, _ = track_sequence(model, shape, cut, posedb=None, seed=seed, backward=False)
        both, tracker = track_sequence(model, shape, cut, posedb=None, seed=seed)
        e_f, e_b = _errors(forward, true), _errors(both, true)
        print(f"seed {seed}, joint error (mm) forward:", np.round(e_f).astype(int), "with the backward pass:",
              np.round(e_b).astype(int), "frames revised:", tracker.revised)
        assert tracker.revised > 0 and tracker.backward_seconds > 0
        assert [f.index for f in both] == [f.index for f in forward]
        assert e_b[6] < e_f[6]                         # measured 34, 18, 42 against 79, 71, 70 mm
        after.append((e_f[6:11].mean(), e_b[6:11].mean()))
        whole.append((e_f.mean(), e_b.mean()))
    after, whole = np.array(after), np.array(whole)
    # measured: the five frames after the jump 38, 13, 27 against 69, 41, 39 mm; the whole
    # sequence 18.0, 11.6, 13.5 against 21.6, 16.6, 15.5 mm
    assert after[:, 1].mean() < 0.7 * after[:, 0].mean()
    assert (whole[:, 1] < whole[:, 0]).all()


@pytest.mark.shared_data
def test_a_stop_in_the_backward_pass_keeps_the_forward_poses_it_had_not_reached(model, walk):
    """progress() returning True in the backward pass ends the run: every frame is returned, the
    frames the pass had not reached with their forward poses, and the smoothing (which needs the
    whole pass) is not applied; its time so far is recorded."""
    seq, truth, shape = walk
    short = _subsequence(seq, range(12))
    forward, _ = track_sequence(model, shape, short, posedb=None, backward=False)

    def stop_after_four(fraction, message):
        return message.startswith("backward pass: frame 4/")

    frames, tracker = track_sequence(model, shape, short, posedb=None, progress=stop_after_four)
    assert [f.index for f in frames] == [f.index for f in forward]
    # the pass runs from frame 10 down; stopped after 4 of them, frames 0..6 are the forward ones
    for f, g in zip(frames[:7], forward[:7]):
        assert np.array_equal(f.pose, g.pose) and f.hypothesis == g.hypothesis
    assert tracker.smoothed == 0.0 and tracker.backward_seconds > 0
    whole, tracker = track_sequence(model, shape, short, posedb=None)
    assert tracker.smoothed == SMOOTH_SIGMA


def test_the_backward_pass_refines_a_forward_pose_that_stopped_short(model, body):
    """A frame whose forward pose has its left thigh 0.35 rad off about each axis (five forward
    iterations left it short), and a later frame whose pose faces away (nothing to track it
    from): the backward pass refines the frame's own pose by its iterations (hypothesis
    "refined") and keeps it, nearer the truth than the forward pose; without revisit_refine what it may keep is no nearer (the
    turned-away fit, measured 325 mm off: front and back are alike in depth)."""
    from core.body.poses import yaw_index
    from core.track.trackfile import TrackFrame

    rest, shape = body
    view, seg = _frame(model, rest, named_pose(model, "walk"), seed=1)
    truth = np.asarray(view["pose"], dtype=np.float64)

    def error(tracker, p):
        return 1000 * np.linalg.norm(transform(tracker.cam_from_model, tracker.kernel.joints(p))
                                     - view["joints"], axis=1).mean()

    results = {}
    for refine in (True, False):
        tracker = Tracker(model, shape, CAM, None, revisit_refine=refine, cam_from_model=view["camera_from_model"],
                          previous=truth.copy())
        short = truth.copy()
        thigh = np.flatnonzero(model.dofs.bone == model.bone_index("LeftUpLeg"))
        short[3 + thigh] += 0.35
        short[3:] = np.clip(short[3:], tracker.kernel.lower, tracker.kernel.upper)
        away = truth.copy()
        away[yaw_index(model)] += np.pi
        frame = TrackFrame(1, 1 / 30, short, transform(tracker.cam_from_model, tracker.kernel.joints(short)),
                           0.0, "previous", 0.0)
        better = tracker.revisit(frame, seg, away, None)
        results[refine] = (error(tracker, short), None if better is None else
                           (better.hypothesis, error(tracker, better.pose)))
    print("forward pose, revisited (joint error mm):", results)
    forward_mm, revisited = results[True]
    # measured 35.4 -> 12.4 mm
    assert revisited is not None and revisited[0] == "refined" and revisited[1] < 0.5 * forward_mm
    assert results[False][1] is None or results[False][1][1] > forward_mm


@pytest.fixture(scope="module")
def sit_jump(model, sampler, tmp_path_factory):
    """CMU 75_17 (sitting down), 40 frames, held-out body 4 at 2.6 m, 320x240, with frames
    10..24 dropped: standing before the jump, sitting down or seated after it."""
    from core.synth.sequence import synth_sequence_command
    from core.io.sequence import read_sequence, read_truth
    from support import SHARED_DATA

    clip = SHARED_DATA / "cmu" / "75_17.bvh"
    if not clip.exists():
        pytest.skip(f"{clip} is absent (the shared data folder is not beside the repo)")
    out = tmp_path_factory.mktemp("sit_jump")
    synth_sequence_command(bvh=clip, shape_seed=4, width=320, height=240, frames=40, distance=2.6,
                           out_dir=out, model=model, sampler=sampler)
    _, verts = sampler.heldout(4)
    seq, truth = read_sequence(out), read_truth(out)
    keep = list(range(10)) + list(range(25, 40))
    return _subsequence(seq, keep), truth["joints"][keep], model.project(verts[: model.n_vertices])


NEAR_MM = 110.0        # a tracker this near the sitter (mean joint error) has found it


@pytest.mark.shared_data
def test_a_person_who_sat_down_during_dropped_frames_is_found_by_the_search(model, sit_jump):
    """After the jump the person is sitting down: far from the standing pose the local fit
    starts from, out of reach of its gated correspondences, and of every standing hypothesis.
    The full tracker's search (`Tracker.relocalize`, with the seated pose among its hypotheses)
    is near the person by the fifth frame after the jump and stays nearer than the local-only
    tracker; without the seated and crouched hypotheses (search_low=False) it stays lost.
    Whether a search lands is chaotic (it turns on the sampled points), so each tracker runs
    with three sampling seeds: every run must behave so, and the full tracker's closeness by the
    fifth frame is asked of the median run."""
    cut, true, shape = sit_jump
    db = load_posedb(model=model)
    near = []
    for seed in (0, 1, 2):
        # the forward pass alone: how soon each tracker finds the sitter, as in real time
        runs = {"local": track_sequence(model, shape, cut, posedb=None, seed=seed, backward=False)[0],
                "full": track_sequence(model, shape, cut, posedb=db, seed=seed, backward=False)[0],
                "full, standing hypotheses only": track_sequence(model, shape, cut, posedb=db, search_low=False,
                                                                 seed=seed, backward=False)[0]}
        err = {k: _errors(v, true) for k, v in runs.items()}
        for k, e in err.items():
            print(f"seed {seed}, joint error (mm), {k}:", np.round(e).astype(int))
        print("hypotheses after the jump:", [f.hypothesis for f in runs["full"][10:16]])
        for e in err.values():
            assert np.median(e[:10]) < 50.0                   # all follow the standing frames (11-31 mm)
        full, local = err["full"], err["local"]
        # measured (seeds 0, 1, 2): local only 200-298 mm in every frame after the jump; full by
        # the fifth frame after the jump 114, 36 and 22 mm
        lost = 150.0          # every frame after the jump farther than this: the person is lost
        assert local[10:].min() > lost
        # without the low hypotheses the search does not get near in the five frames after the
        # jump (where the full tracker is held to NEAR_MM below: 142-293 mm), and stays farther
        # than the full tracker (the local fit then drifts towards the sitter: at best 94 mm,
        # 9 frames after the jump, seed 2)
        standing = err["full, standing hypotheses only"]
        assert standing[10:16].min() > NEAR_MM
        assert standing[15:].mean() > full[15:].mean()
        assert full[15:].mean() < 0.8 * local[15:].mean()
        near.append(full[10:16].min())
    assert np.median(near) < NEAR_MM


@pytest.mark.shared_data
def test_tracked_bvh_rereads_to_the_tracked_joints(model, walk, tmp_path):
    """track.bvh, read back and posed by a standard BVH player (our reader's world positions),
    puts every joint where track.json says it is (camera coordinates)."""
    import json

    from core.io.bvh import read_bvh
    from core.io.camera import transform
    from core.body.retarget import BVH_AXES

    seq, truth, shape = walk
    frames, tracker = track_sequence(model, shape, _subsequence(seq, range(8)), posedb=None)
    js, bvh = write_track(tmp_path, model, shape, frames, tracker, seq.fps, {"test": True})
    doc = json.loads(js.read_text())
    motion = read_bvh(bvh)
    assert motion.n_frames == len(frames) == len(doc["frames"]) and motion.names == model.bone_names
    _, P = motion.world()                                        # (F, B, 3) centimetres, Y up
    floor = model.rest_vertices(shape)[:, 2].min()
    ours = P / 100.0 @ BVH_AXES.T + [0.0, 0.0, floor]            # model frame
    cam = transform(np.array(doc["camera_from_model"]), ours.reshape(-1, 3)).reshape(ours.shape)
    written = np.array([[f["joints"][n] for n in doc["bone_names"]] for f in doc["frames"]])
    assert np.abs(cam - written).max() < 1e-3                    # BVH decimals and JSON rounding


@pytest.mark.shared_data
def test_bad_frames_are_skipped_with_a_warning(model, walk, tmp_path):
    """A folder sequence with an empty frame, a frame of only a far wall (nobody in it) and a
    frame whose file vanished after the sequence was read: those three are skipped with a
    TrackWarning and listed in track.json; the others are tracked."""
    import shutil

    from core.io.depth import write_depth_png
    from core.io.sequence import read_sequence

    seq, truth, shape = walk
    folder = tmp_path / "seq"
    folder.mkdir()
    shutil.copy(seq.path / "intrinsics.json", folder)
    for i in range(8):
        shutil.copy(seq.frames[i], folder / seq.frames[i].name)
    H, W = seq.camera.height, seq.camera.width
    write_depth_png(folder / seq.frames[3].name, np.zeros((H, W)))
    write_depth_png(folder / seq.frames[5].name, np.full((H, W), 4.5))
    bad = read_sequence(folder)
    (folder / seq.frames[6].name).unlink()
    with pytest.warns(TrackWarning) as caught:
        frames, tracker = track_sequence(model, shape, bad, posedb=None)
    assert [f.index for f in frames] == [0, 1, 2, 4, 7]
    assert [s["index"] for s in tracker.skipped] == [3, 5, 6]
    reasons = " | ".join(s["reason"] for s in tracker.skipped)
    assert "no depth readings" in reasons and "nobody" in reasons and "disappeared" in reasons
    assert len(caught) == 3 and "frame 6" in str(caught[-1].message)


def test_sequences_that_cannot_be_tracked_give_clear_errors(tmp_path):
    """A folder without intrinsics, or with frames of mixed sizes, is refused when it is read
    (before any tracking), naming the file and the problem."""
    from core.io.depth import write_depth_png
    from core.io.sequence import read_sequence

    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(3):
        write_depth_png(folder / f"frame_{i:05d}.png", np.full((240, 320), 2.0))
    with pytest.raises(InputError, match="intrinsics.json") as e:
        read_sequence(folder)
    assert "intrinsics.json" in str(e.value.path)
    (folder / "intrinsics.json").write_text(CAM.to_json())
    write_depth_png(folder / "frame_00001.png", np.full((480, 640), 2.0))
    with pytest.raises(InputError, match="640x480 but the other frames") as e:
        read_sequence(folder)
    assert str(e.value.path).endswith("frame_00001.png")
    (folder / "frame_00001.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    with pytest.raises(InputError) as e:
        read_sequence(folder)
    assert str(e.value.path).endswith("frame_00001.png")


def test_a_forearm_across_the_trunk_fitted_to_the_wrong_arm_is_swapped_back(model, body):
    """The left forearm is held in front of the belly, the right arm hangs. A fit that put the
    right forearm there instead (started from the true pose with the arms mirrored) stays so
    under the local fit: in the depth a forearm in front of the trunk is a forearm either way.
    The first frame's arm swap (`Tracker.swaps`), refined, explains the depth better and has
    both hands where they are."""
    from core.body.poses import bend, turn

    rest, shape = body
    pose = named_pose(model, "relaxed")
    turn(model, pose, "LeftArm", np.array([1.0, 0.0, 0.0]), -30.0)       # the upper arm forward
    bend(model, pose, "LeftForeArm", 60.0)                                # the forearm across
    view, seg = _frame(model, rest, pose)
    truth = view["pose"]
    tracker = Tracker(model, shape, CAM, None, cam_from_model=view["camera_from_model"])
    data = tracker.frame_data(seg)
    names = list(model.bone_names)
    hands = [names.index("LeftHand"), names.index("RightHand")]

    def hand_errors(p):
        joints = transform(tracker.cam_from_model, tracker.kernel.joints(p))
        return 1000 * np.linalg.norm(joints[hands] - view["joints"][hands], axis=1)

    arms = dict(search.swaps(tracker, truth))["arms swapped"]
    wrong, _ = tracker.icp(arms, data, TRACK_SCHEDULE * 3, ref=arms)
    swapped = {name: p for _, name, p in search.screen(tracker, search.swaps(tracker, wrong), data, RESET_SCHEDULE * 2,
                                                       keep=2)}
    right = swapped["arms swapped"]
    scores = tracker.evaluate(wrong, data)[0], tracker.evaluate(right, data)[0]
    print("hand errors (mm) of the wrong-arm fit:", np.round(hand_errors(wrong)), "swapped back:",
          np.round(hand_errors(right)), "scores (mm):", np.round(np.array(scores) * 1000, 1))
    assert hand_errors(wrong).min() > 100.0                 # the local fit keeps the wrong arm
    assert scores[1] < scores[0] and hand_errors(right).max() < 50.0
