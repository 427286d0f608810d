"""Benchmark of the tracker: joint error against synthetic ground truth, and speed on one core.

Issue: "Sequences rendered from the CMU clips in ../shared/data/cmu at 30 fps, 320x240 and 640x480,
Kinect v1 noise, 2-3 m, two held-out body shapes, the person personalized first from its own
synthetic front/back pair (not from the true shape)."

For every held-out body (``--bodies``, MakeHuman ``BodySampler.heldout(key)``):

1. Personalization. ``core.synth.pair.synth_command`` writes the body's front/back pair (pose "scan",
   Kinect v1 640x480, Kinect v1 noise, at the body's distance) and ``personalize_depth`` fits the
   shape. The tracker gets that fitted shape, never the true one.
2. For every clip (``--clips``) and image size (``--sizes``; the 640x480 size only for the clips
   of ``--big-clips``): ``synth_sequence_command`` renders the clip on the *true* body (30 fps,
   Kinect v1 noise, at most ``--frames`` frames, the MotionBuilder conversion's T-pose frame
   skipped by the renderer itself) into a temporary folder with truth.json; then, in the same
   process and on the same frames,
   - the tracker as shipped: ``track_sequence(model, shape, seq, posedb=load_posedb())``, and
   - the local-only baseline: the same tracker without the pose database (``posedb=None``:
     frame-to-frame refinement from the previous pose only), and
   - the database-only baseline (``database_only=True``): every frame on its own, from the
     database poses nearest to its geodesic extrema at four headings, refined; no previous pose
     (--no-dbonly skips it).
   Only ``track_sequence`` is timed (frame decoding and segmentation included), with its
   backward pass (on by default; not for the database-only baseline); "forward pass alone" is
   the same time without the backward pass: what runs in real time.

   Three things keep a sequence trackable, all reported: (a) a turned clip (the runner) is placed
   as synth_sequence_command places it and then shifted sideways so its crossing is centred on
   the camera (--no-centre: start in the image centre and leave the view); (b) only the longest
   run of frames in which the body is mostly in view is tracked (--in-view: the share of
   truth.json's joints that project inside the image); (c) the tracker is given the first frame's person pixel (the depth pixel nearest
   the projected true chest joint) instead of the image centre. If ``track_sequence`` raises at
   frame N (segmentation loses the person), the error is printed and frames 0..N-1 are tracked
   again and scored, so the row still has numbers and says where it broke.

Joint error: per frame, the mean over all 31 model joints (posed bone heads, camera coordinates)
of the distance between the tracked joint and truth.json's joint; then mean and median over
frames, and the mean over the frames after the first 10 (the start-up frames excluded). Group
errors (torso / arms / legs) and "lost limb" counts (frames where a hand (LeftHand/RightHand
joint) or a foot (LeftFoot/RightFoot) is more than --lost-mm away) show *where* it fails.
Note that part of every error is the personalized shape's own bone-length error (the joints of
the fitted skeleton cannot all coincide with the true ones even in the true pose): the
"shape floor" column is the joint error of the fitted shape in the *true* poses (truth.json's
pose, joints placed with the same camera_from_model), a lower bound no tracker can beat with
that shape.

Forced jump (--jump A:B, default 10:25): every 320x240 sequence is also tracked with frames A..B-1
removed, by both trackers, and the table says after how many frames each is back within
max(--recovered-mm, 1.5 x its error before the jump), or that it stays lost. Frames with every
joint within 100 mm are counted too (the issue's ">= 98 %" goal), and also those with the 23 joints
other than the fingers, thumbs and toes within 100 mm (SMALL_JOINTS: a few pixels each at
320x240, held near neutral by the tracker), and frames per second are given
by the wall clock and by this process's CPU time (other jobs on the machine slow the former). The
summary also splits the cost: the first frame's `Tracker.step` (it starts from scratch, median
over sequences), the step rate of the later frames (wall clock of `Tracker.step` alone: no
decoding or segmentation), how many frames per 100 asked the pose database (look-ups) and how
many were searched like the first frame because the fit was poor (searches, `Tracker.relocalize`).

Tracker seeds (--track-seeds 0 1 2): the tracker samples its depth points at random, and it is
chaotic: whether a limb is lost and found again can turn on that sampling, so one sequence can
track to twice the error with one seed as with another (docs/benchmarks.md). Each sequence is
then tracked once per seed by each tracker, all runs' frames are scored together, and the tables
list each seed's mean too; an A/B on one seed is not to be trusted below some 10 mm.

Threads are pinned to one (OMP/OpenBLAS/MKL set before numpy is imported) and the process is
bound to one CPU, so frames per second are for one core.

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_track.py [--frames 60] [--clips 131_01 09_01:90 75_17]
        [--bodies 200 201] [--sizes 320x240 640x480] [--big-clips 131_01] [--out out/bench_track]
        [--posedb FILE] [--option NAME=VALUE ...] [--no-dbonly] [--track-seeds 0 1 2]

--option sets a `Tracker` field for the tracker and both baselines (an A/B in one command line,
e.g. --option cooldown=5); --posedb compares another database against the same frames.

A clip is NAME or NAME:TURN (TURN degrees about the vertical after facing the camera, e.g. 90 so
a runner crosses the view).
"""
from __future__ import annotations

import os

from common import REPO, f1, pin_one_cpu, table  # first: pins BLAS threads before numpy loads
from common import drop_frames, recovery  # noqa: E402

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import re  # noqa: E402
import traceback  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from core.io.camera import Camera, transform
from core.body.model import load_model
from core.fit.personalize import personalize_depth
from core.track.posedb import load_posedb
from core.synth.sequence import _retarget_bvh, parse_size, place_motion, synth_sequence_command
from core.io.sequence import read_sequence, read_truth
from core.synth.pair import synth_command
from core.track.tracker import track_sequence

DEFAULT_CMU = REPO.parent / "shared" / "data" / "cmu"
DEFAULT_OUT = REPO / "out" / "bench_track"
DEFAULT_CLIPS = ("131_01", "09_01:90", "75_17")
CLIP_LABEL = {"131_01": "walk", "09_01": "run", "75_17": "sit", "131_03": "hop", "23_15": "jumping jacks",
              "74_06": "kick", "115_06": "pick up box"}
TORSO = ("Hips", "LHipJoint", "RHipJoint", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
         "LeftShoulder", "RightShoulder")
# the joints a depth camera barely sees at 320x240 (a few pixels each) and the tracker holds near
# neutral: without them, "every joint within 100 mm" is also counted over the other 23
SMALL_JOINTS = ("LThumb", "LeftFingerBase", "LeftHandFinger1", "RThumb", "RightFingerBase", "RightHandFinger1",
                "LeftToeBase", "RightToeBase")
LIMBS = {"left hand": "LeftHand", "right hand": "RightHand", "left foot": "LeftFoot", "right foot": "RightFoot"}
SKIP_FRAMES = 10


# --- helpers -----------------------------------------------------------------------------------







def parse_clip(text: str) -> tuple[str, float]:
    name, _, turn = text.partition(":")
    return name, float(turn) if turn else 0.0


def groups(model) -> dict[str, np.ndarray]:
    names = list(model.bone_names)
    torso = [i for i, n in enumerate(names) if n in TORSO]
    legs = [i for i, n in enumerate(names) if any(k in n for k in ("UpLeg", "Leg", "Foot", "ToeBase"))]
    arms = [i for i in range(len(names)) if i not in torso and i not in legs]
    return {"torso": np.array(torso), "arms": np.array(arms), "legs": np.array(legs)}




def shape_floor(model, shape, truth: dict, true_joints: np.ndarray, true_poses: np.ndarray) -> float:
    """Mean joint error (mm) of the fitted shape posed in the true poses: what the shape costs."""
    T = np.asarray(truth["camera_from_model"], dtype=np.float64)      # the stored poses include the lift
    errs = [np.linalg.norm(transform(T, model.posed_joints(shape, p)) - tj, axis=1).mean()
            for p, tj in zip(true_poses, true_joints)]
    return 1000 * float(np.mean(errs))


def evaluate(model, frames, true_joints: np.ndarray, seconds: float, n_seq: int, lost_mm: float) -> dict:
    g = groups(model)
    idx = [f.index for f in frames]
    tracked = np.array([f.joints for f in frames])                       # (F, B, 3)
    err = 1000 * np.linalg.norm(tracked - true_joints[idx], axis=2)      # (F, B) mm
    per_frame = err.mean(axis=1)
    late = per_frame[np.array(idx) >= SKIP_FRAMES]
    bi = {n: model.bone_index(n) for n in LIMBS.values()}
    lost = {k: int(np.sum(err[:, bi[b]] > lost_mm)) for k, b in LIMBS.items()}
    any_lost = np.zeros(len(frames), bool)
    for b in bi.values():
        any_lost |= err[:, b] > lost_mm
    hyp = Counter("db" if f.hypothesis.startswith("db:") else f.hypothesis for f in frames)
    worst = int(np.argmax(per_frame))
    return {
        "frames": len(frames), "sequence_frames": n_seq,
        "mean_mm": float(per_frame.mean()), "median_mm": float(np.median(per_frame)),
        "after10_mean_mm": float(late.mean()) if late.size else float("nan"),
        "after10_median_mm": float(np.median(late)) if late.size else float("nan"),
        "max_frame_mm": float(per_frame.max()), "worst_frame": idx[worst],
        "groups_mm": {k: float(err[:, v].mean()) for k, v in g.items()},
        "lost_frames": lost, "frames_any_limb_lost": int(any_lost.sum()),
        "first_lost_frame": int(idx[int(np.argmax(any_lost))]) if any_lost.any() else None,
        "within100_share": float(np.mean(err.max(axis=1) <= 100.0)),
        "within100_body_share": float(np.mean(np.delete(err, [model.bone_index(n) for n in SMALL_JOINTS],
                                                        axis=1).max(axis=1) <= 100.0)),
        "seconds": seconds, "fps": len(frames) / seconds if seconds > 0 else float("nan"),
        "hypotheses": dict(hyp),
        "db_entries_used": len({f.hypothesis for f in frames if f.hypothesis.startswith("db:")}),
        "per_frame_mm": [round(float(x), 2) for x in per_frame],
        "mean_score_mm": 1000 * float(np.mean([f.score for f in frames])),
        # Tracker.step alone (no decoding or segmentation): the first frame, and the rest
        "first_step_ms": 1000 * frames[0].seconds,
        "later_step_seconds": float(sum(f.seconds for f in frames[1:])),
    }


def run_tracker(model, shape, seq, posedb, true_joints, lost_mm, label, pixel, seeds=(0,), **options) -> dict:
    """track_sequence on seq, timed, once per tracker seed (the seed of its point sampling: the
    tracker is chaotic, one sampling can lose a limb where another does not); the frames of all
    runs are scored together, and seed_means_mm lists each run's mean. If a run raises at frame N
    (> 0) -- the error names the frame -- it is run again on frames 0..N-1 and the row says where
    it broke."""
    def progress(frac, msg):
        print(f"\r    {label}: {msg}   ", end="", file=sys.stderr, flush=True)
        return False

    every, seconds, cpu, lookups, searches, seed_means, broke = [], 0.0, 0.0, 0, 0, [], None
    backward, revised = 0.0, 0
    first_ms, later_s = [], 0.0
    for seed in seeds:
        run_seq, retried = seq, False
        while True:
            t, tc = time.perf_counter(), time.process_time()
            try:
                frames, tracker = track_sequence(model, shape, run_seq, posedb=posedb, pixel=pixel, progress=progress,
                                                 **{"seed": seed, **options})
                break
            except Exception as e:
                m = re.search(r"\(frame (\d+)\)", str(e))
                n = int(m.group(1)) if m else 0
                print(file=sys.stderr)
                if n <= 0 or retried:
                    raise
                # each seed's run is retried once; the row reports the first break
                retried = True
                broke = broke or {"frame": n, "error": f"{type(e).__name__}: {e}"}
                print(f"    {label}: failed at frame {n}, tracking frames 0..{n - 1} again", file=sys.stderr)
                run_seq = subsequence(run_seq, 0, n)
        seconds += time.perf_counter() - t
        cpu += time.process_time() - tc
        print(file=sys.stderr)
        if not frames:
            raise RuntimeError("no frame tracked")
        every += frames
        lookups += int(tracker.lookups)
        backward += tracker.backward_seconds
        revised += tracker.revised
        searches += int(tracker.relocalizations)
        first_ms.append(1000 * frames[0].seconds)
        later_s += sum(f.seconds for f in frames[1:])
        seed_means.append(evaluate(model, frames, true_joints, 1.0, len(seq), lost_mm)["mean_mm"])
    res = evaluate(model, every, true_joints, seconds, len(seq), lost_mm)
    res["broke"] = broke
    res["lookups"] = lookups
    res["relocalizations"] = searches
    # the forward pass alone is what runs in real time; the backward pass comes after it
    res["backward_seconds"] = backward
    res["revised"] = revised
    res["forward_fps"] = len(every) / (seconds - backward) if seconds > backward else float("nan")
    res["seeds"] = len(seeds)
    res["seed_means_mm"] = seed_means
    res["first_step_ms"] = float(np.median(first_ms))
    res["later_step_seconds"] = later_s
    # CPU time of this process: on a machine shared with other jobs the wall clock also counts
    # the time the pinned core spent on them
    res["cpu_seconds"] = cpu
    res["cpu_fps"] = len(every) / cpu if cpu > 0 else float("nan")
    return res


def forced_jump(model, shape, seq, true_joints, posedb, pixel, args) -> dict:
    """Frames a..b-1 (--jump a:b) removed from the sequence, both trackers run on the rest. A
    tracker has recovered k frames after the jump (k = 0: on the first frame after it) when its
    mean joint error there is within max(--recovered-mm, 1.5 x its median error over the frames
    before the jump, from frame 3 on); lost = never, within the sequence."""
    a, b = (int(x) for x in args.jump.split(":"))
    n = len(seq)
    if n < b + 5 or a < 5:
        return {"skipped": f"{n} frames: too short for --jump {args.jump}"}
    cut, keep = drop_frames(seq, a, b)
    tj = true_joints[keep]
    out = {"removed": [a, b], "frames": len(keep)}
    for label, db in (("baseline", None), ("tracker", posedb)):
        runs = []
        for seed in args.track_seeds:
            try:
                # the forward pass alone: how soon a tracker is back is a real-time question
                # (the backward pass mends the frames after the jump from the later ones)
                frames, _ = track_sequence(model, shape, cut, posedb=db, pixel=pixel,
                                           **{"seed": seed, **tracker_options(args), "backward": False})
            except Exception as e:
                runs = {"error": f"{type(e).__name__}: {e}"}
                break
            err = {f.index: 1000 * float(np.linalg.norm(f.joints - tj[f.index], axis=1).mean()) for f in frames}
            runs.append(recovery(err, a, len(keep), args.recovered_mm))
        if isinstance(runs, dict):
            out[label] = runs
            continue
        # per seed: when it was back (None: never); the errors averaged over the seeds
        out[label] = {"recovered_after": [r["recovered_after"] for r in runs], "seeds": len(runs),
                      **{key: float(np.mean([r[key] for r in runs if r[key] is not None] or [np.nan]))
                         for key in ("before_median_mm", "limit_mm", "after_mean_mm", "after5_mean_mm")}}
    return out


def tracker_options(args) -> dict:
    """--option NAME=VALUE settings as `track_sequence` keyword arguments (a `TrackerSettings`
    field, or far / backward / smooth): the value is a Python literal where it reads as one (5,
    0.1, False, None), else the text; an unknown NAME is an error."""
    import ast

    from core.track.settings import TrackerSettings

    out = {}
    for text in args.option:
        name, _, value = text.partition("=")
        if name not in TrackerSettings.names() + ("far", "backward", "smooth"):
            raise SystemExit(f"--option {text}: no tracker setting {name!r} (core/track/settings.py)")
        try:
            out[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[name] = value
    return out


def subsequence(seq, a: int, b: int):
    """Frames a..b-1 of a folder sequence (frame indices restart at 0)."""
    return replace(seq, frames=seq.frames[a:b], timestamps=seq.timestamps[a:b],
                   numbers=None if seq.numbers is None else seq.numbers[a:b])


def in_view_window(true_joints: np.ndarray, camera, share: float) -> tuple[int, int]:
    """The longest run of consecutive frames in which at least `share` of the true joints project
    inside the image (in front of the camera)."""
    F, B, _ = true_joints.shape
    P = true_joints.reshape(-1, 3)
    z = np.maximum(P[:, 2], 1e-6)
    uv = camera.project(np.column_stack([P[:, :2], z]))
    inside = (P[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width - 1) & (uv[:, 1] >= 0) \
        & (uv[:, 1] <= camera.height - 1)
    good = inside.reshape(F, B).mean(axis=1) >= share
    best, start = (0, 0), None
    for i, g in enumerate(list(good) + [False]):
        if g and start is None:
            start = i
        elif not g and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return best


def start_pixel(seq, joint_cam: np.ndarray) -> tuple[int, int]:
    """A pixel with a depth reading on the person in the first frame: the nearest one to the
    projected chest joint whose depth is within 0.3 m of the joint's."""
    depth = seq.frame(0)
    u, v = seq.camera.project(joint_cam[None])[0]
    vv, uu = np.nonzero(np.abs(depth - joint_cam[2]) < 0.3)
    if not len(uu):
        return int(round(u)), int(round(v))
    k = int(np.argmin((uu - u) ** 2 + (vv - v) ** 2))
    return int(uu[k]), int(vv[k])


# --- parts -------------------------------------------------------------------------------------

def personalize_body(model, sampler, key: int, distance: float, args, work: Path) -> dict:
    d = work / f"person_{key}"
    synth_command(key, "both", "scan", "kinect1", float(distance), "kinect1", d, args.seed,
                  model=model, sampler=sampler)
    t = time.perf_counter()
    fit = personalize_depth(model, d / "front.png", d / "back.png", Camera.preset("kinect1"))
    seconds = time.perf_counter() - t
    _, verts = sampler.heldout(key)
    true_rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
    fitted = model.rest_vertices(fit.shape)
    aligned = fitted + (true_rest.mean(0) - fitted.mean(0))
    true_h = float(np.ptp(true_rest[:, 2]))
    return {"shape": fit.shape, "seconds": seconds, "distance_m": float(distance),
            "vertex_mean_mm": 1000 * float(np.linalg.norm(aligned - true_rest, axis=1).mean()),
            "true_height_m": true_h, "height_error_mm": 1000 * (model.height(fit.shape) - true_h)}


def run_one(model, sampler, posedb, person: dict, key: int, clip: str, turn: float, size, args,
            work: Path) -> dict:
    row = {"clip": clip, "turn_deg": turn, "body": key, "size": f"{size[0]}x{size[1]}",
           "distance_m": person.get("distance_m")}
    d = work / f"seq_{clip}_{key}_{size[0]}x{size[1]}"
    try:
        if "error" in person:
            raise RuntimeError(f"personalization failed: {person['error']}")
        t = time.perf_counter()
        bvh = Path(args.cmu) / f"{clip}.bvh"
        common = dict(shape_seed=key, fps=30, noise="kinect1", camera="kinect1", width=size[0], height=size[1],
                      distance=person["distance_m"], frames=args.frames, out_dir=d, seed=args.seed, model=model,
                      sampler=sampler)
        if turn and not args.no_centre:
            # a turned clip crosses the view: place it as synth_sequence_command does, then shift the
            # root sideways (model X = the camera's x axis) so the crossing is centred on the camera
            _, verts = sampler.heldout(key)
            rest = np.asarray(verts[: model.n_vertices], dtype=np.float64)
            motion, info = _retarget_bvh(bvh, model, model.project(rest), 30.0, args.frames)
            motion, _ = place_motion(model, rest, motion, turn)
            x = motion[:, 0]
            row["centre_shift_m"] = -0.5 * float(x.min() + x.max())
            motion[:, 0] += row["centre_shift_m"]
            summary = synth_sequence_command(poses=motion, poses_fps=30.0, place=False, **common)
            row["skipped_tpose"] = bool(info.get("skipped_tpose"))
        else:
            summary = synth_sequence_command(bvh=bvh, turn=turn, **common)
            row["skipped_tpose"] = bool(summary["motion"].get("skipped_tpose"))
        row["render_s"] = time.perf_counter() - t
        row["rendered_frames"] = summary["frames"]
        row["frames_at_border"] = summary.get("frames_body_at_border", 0)
        row["frames_body_missing"] = summary.get("frames_body_missing", 0)
        seq = read_sequence(d)
        truth = read_truth(d)
        # read_truth gives joints (F, B, 3) in the file's bone order, which is the model's
        assert truth["bone_names"] == list(model.bone_names), "truth.json bone order differs from the model's"
        tj, tp = truth["joints"], truth["poses"]
        a, b = in_view_window(tj, seq.camera, args.in_view)
        row["window"] = [a, b]
        seq, tj, tp = subsequence(seq, a, b), tj[a:b], tp[a:b]
        pixel = start_pixel(seq, tj[0, model.bone_index("Spine1")])
        row["start_pixel"] = list(pixel)
        root = tj[:, model.bone_index("Hips")]
        row["root_depth_m"] = [float(root[:, 2].min()), float(root[:, 2].max())]
        row["root_x_range_m"] = float(np.ptp(root[:, 0]))
        row["shape_floor_mm"] = shape_floor(model, person["shape"], truth, tj, tp)
        for label, db, options in (("baseline", None, {}), ("tracker", posedb, {}),
                                   ("dbonly", posedb, {"database_only": True})):
            if label == "dbonly" and args.no_dbonly:
                continue
            try:
                row[label] = run_tracker(model, person["shape"], seq, db, tj, args.lost_mm,
                                         f"{clip} body {key} {row['size']} {label}", pixel,
                                         seeds=args.track_seeds, **tracker_options(args), **options)
            except Exception as e:
                row[label] = {"error": f"{type(e).__name__}: {e}"}
                if args.verbose:
                    traceback.print_exc()
        if args.jump and size == (320, 240):
            row["jump"] = forced_jump(model, person["shape"], seq, tj, posedb, pixel, args)
    except Exception as e:
        row["error"] = f"{type(e).__name__}: {e}"
        if args.verbose:
            traceback.print_exc()
    if not args.keep_data:
        import shutil

        shutil.rmtree(d, ignore_errors=True)
    return row


# --- report ------------------------------------------------------------------------------------

def ok(r, label="tracker") -> bool:
    return "error" not in r and label in r and "error" not in r[label]


def hyp_text(h: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(h.items(), key=lambda kv: -kv[1]))


def report(rows: list[dict], args) -> dict:
    print("## Per clip / body / size\n")
    print(f"Joint error = mean over the 31 joints of |tracked - true| (mm, camera coordinates), then mean / "
          f"median over frames; 'after 10' = mean over frames {SKIP_FRAMES}.. ; fps = frames / wall time of "
          f"`track_sequence` (one core); shape floor = the personalized shape in the true poses. "
          f"Tracker = with the shipped pose database; baseline = `posedb=None` (local only); database-only = "
          f"`database_only=True` (no previous pose); ratios are tracker / baseline "
          f"(error < 1: the database helps; speed < 1: it costs).\n")
    hdr = ["clip", "body", "size", "dist (m)", "frames", "shape floor (mm)",
           "tracker mean / median (mm)", "tracker after 10 (mm)", "tracker fps",
           "baseline mean / median (mm)", "baseline after 10 (mm)", "baseline fps",
           "error ratio (mean, after 10)", "speed ratio", "database-only mean (mm) / fps",
           "winning hypothesis (tracker)", "mean per seed (mm): tracker; baseline"]
    out = []
    for r in rows:
        head = [f"{r['clip']} ({CLIP_LABEL.get(r['clip'], '?')}{', turn %g' % r['turn_deg'] if r['turn_deg'] else ''})",
                r["body"], r["size"], f1(r.get("distance_m"), 2)]
        if "error" in r:
            out.append(head + [f"**failed: {r['error']}**"] + ["-"] * (len(hdr) - 5))
            continue
        t, b = r.get("tracker", {}), r.get("baseline", {})
        x0 = t if "frames" in t else b
        cells = [str(x0["frames"] // x0["seeds"]) if "frames" in x0 else "-", f1(r["shape_floor_mm"])]
        for x in (t, b):
            if "error" in x:
                cells += [f"**failed: {x['error']}**", "-", "-"]
            else:
                cells += [f"{f1(x['mean_mm'])} / {f1(x['median_mm'])}", f1(x["after10_mean_mm"]), f1(x["fps"], 2)]
        o = r.get("dbonly", {})
        dbo = f"{f1(o['mean_mm'])} / {f1(o['fps'], 2)}" if ok(r, "dbonly") else (
            f"failed: {o['error']}" if "error" in o else "-")
        if ok(r) and ok(r, "baseline"):
            cells += [f"{t['mean_mm'] / b['mean_mm']:.2f}, {t['after10_mean_mm'] / b['after10_mean_mm']:.2f}",
                      f"{t['fps'] / b['fps']:.2f}", dbo, hyp_text(t["hypotheses"])]
        else:
            cells += ["-", "-", dbo, hyp_text(t.get("hypotheses", {})) or "-"]
        cells.append("; ".join(" ".join(f1(m) for m in x.get("seed_means_mm", [])) or "-" for x in (t, b)))
        out.append(head + cells)
    print(table(hdr, out) + "\n")

    jumps = [r for r in rows if r.get("jump") and "removed" in r["jump"]]
    if jumps:
        a, b = (int(x) for x in args.jump.split(":"))
        print(f"## Forced jump (frames {a}..{b - 1} removed, 320x240)\n")     # --jump A:B drops A..B-1
        print(f"Recovered = the first frame after the jump (0 = the first one) whose mean joint error is "
              f"within max({args.recovered_mm:g} mm, 1.5 x the tracker's median error before the jump); "
              f"'lost' = never; one entry per tracker seed. Mean errors (mm) over the first 5 frames after the "
              f"jump and over all of them, and the limits, averaged over the seeds.\n")
        hdr = ["clip", "body", "baseline: before / limit", "baseline recovered", "baseline after (5 / all)",
               "tracker: before / limit", "tracker recovered", "tracker after (5 / all)"]
        out = []
        for r in jumps:
            cells = [r["clip"], r["body"]]
            for label in ("baseline", "tracker"):
                x = r["jump"].get(label, {})
                if "error" in x or not x:
                    cells += [f"failed: {x.get('error')}", "-", "-"]
                    continue
                cells += [f"{f1(x['before_median_mm'])} / {f1(x['limit_mm'])}",
                          ", ".join("lost" if k is None else f"after {k}" for k in x["recovered_after"]),
                          f"{f1(x['after5_mean_mm'])} / {f1(x['after_mean_mm'])}"]
            out.append(cells)
        print(table(hdr, out) + "\n")

    print("## Where it fails: joint groups and lost limbs\n")
    print(f"Mean error per joint group (mm) and the number of frames in which a hand (LeftHand / RightHand "
          f"joint) or a foot (LeftFoot / RightFoot) is more than {args.lost_mm:g} mm from the truth "
          f"(L hand / R hand / L foot / R foot; 'any' = frames with at least one; 'first' = first such frame). "
          f"Worst = the frame with the largest mean joint error.\n")
    hdr = ["clip", "body", "size", "run", "torso", "arms", "legs", "lost L/R hand, L/R foot", "any (first)",
           "worst frame (mm)", "db entries used"]
    out = []
    for r in rows:
        if "error" in r:
            continue
        for label in ("tracker", "baseline"):
            x = r.get(label, {})
            if "error" in x or not x:
                continue
            lf = x["lost_frames"]
            out.append([r["clip"], r["body"], r["size"], label, f1(x["groups_mm"]["torso"]), f1(x["groups_mm"]["arms"]),
                        f1(x["groups_mm"]["legs"]),
                        f"{lf['left hand']} / {lf['right hand']}, {lf['left foot']} / {lf['right foot']}",
                        f"{x['frames_any_limb_lost']}/{x['frames']} ({x['first_lost_frame'] if x['first_lost_frame'] is not None else '-'})",
                        f"{x['worst_frame']} ({f1(x['max_frame_mm'])})", x["db_entries_used"]])
    print(table(hdr, out) + "\n")

    print("## Sequences\n")
    print("Frames tracked = the longest run of frames in which the body is mostly in view (--in-view); "
          "'broke at' = the frame where `track_sequence` raised (then the frames before it were tracked "
          "again and scored).\n")
    hdr = ["clip", "body", "size", "T-pose skipped", "rendered", "tracked window", "centre shift (m)",
           "root depth range (m)", "root sideways travel (m)", "frames at the border / body missing",
           "broke at (tracker / baseline)", "render (s)"]
    out = []
    for r in rows:
        if "root_depth_m" not in r:
            continue
        brk = []
        for label in ("tracker", "baseline"):
            x = r.get(label, {})
            brk.append(str(x["broke"]["frame"]) if x.get("broke") else ("error" if "error" in x else "-"))
        out.append([r["clip"], r["body"], r["size"], r["skipped_tpose"], r["rendered_frames"],
                    f"{r['window'][0]}..{r['window'][1] - 1}", f1(r.get("centre_shift_m"), 2),
                    f"{r['root_depth_m'][0]:.2f} - {r['root_depth_m'][1]:.2f}", f1(r["root_x_range_m"], 2),
                    f"{r['frames_at_border']} / {r['frames_body_missing']}", " / ".join(brk), f1(r["render_s"], 1)])
        for label in ("tracker", "baseline"):
            x = r.get(label, {})
            if x.get("broke"):
                print(f"- {r['clip']} body {r['body']} {r['size']} {label} broke at frame {x['broke']['frame']}: "
                      f"{x['broke']['error']}")
    print("\n" + table(hdr, out) + "\n")

    # summary in the framing: over all sequences, per size
    print("## Summary (issue framing)\n")
    print("Per image size, over the sequences that ran: the mean of the per-sequence values "
          "(errors in mm; fps = total frames / total tracking time).\n")
    summary = {}
    hdr = ["size", "sequences", "frames", "run", "mean joint error", "median joint error",
           "error after 10 frames", "frames all joints <= 100 mm",
           "frames all 23 joints but fingers, thumbs, toes <= 100 mm", "shape floor", "frames/s (wall)",
           "frames/s, forward pass alone (wall)", "frames/s (CPU)", "first frame step (ms, median)",
           "later frames: step frames/s (wall)",
           "look-ups / searches per 100 frames", "hypotheses won", "mean joint error per tracker seed"]
    out = []
    sizes = sorted({r["size"] for r in rows}, key=lambda s: parse_size(s)[0])
    for size in sizes:
        grp = [r for r in rows if r["size"] == size and ok(r) and ok(r, "baseline")]
        failed = sum(1 for r in rows if r["size"] == size) - len(grp)
        s = {"sequences": len(grp), "failed": failed}
        for label in ("tracker", "baseline", "dbonly"):
            xs = [r[label] for r in grp if ok(r, label)]
            if not xs:
                continue
            frames = sum(x["frames"] for x in xs)
            secs = sum(x["seconds"] for x in xs)
            cpu = sum(x.get("cpu_seconds", np.nan) for x in xs)
            within = sum(x["within100_share"] * x["frames"] for x in xs) / frames
            within_body = sum(x["within100_body_share"] * x["frames"] for x in xs) / frames
            hyp = Counter()
            for x in xs:
                hyp.update(x["hypotheses"])
            s[label] = {"mean_mm": float(np.mean([x["mean_mm"] for x in xs])),
                        "median_mm": float(np.mean([x["median_mm"] for x in xs])),
                        "after10_mean_mm": float(np.mean([x["after10_mean_mm"] for x in xs if np.isfinite(x["after10_mean_mm"])]
                                                         or [np.nan])),
                        "fps": frames / secs, "cpu_fps": frames / cpu, "within100_share": within,
                        "within100_body_share": within_body,
                        "forward_fps": frames / (secs - sum(x.get("backward_seconds", 0.0) for x in xs)),
                        "revised_share": sum(x.get("revised", 0) for x in xs) / frames,
                        "first_step_ms": float(np.median([x.get("first_step_ms", np.nan) for x in xs])),
                        "later_step_fps": sum(x["frames"] - x["seeds"] for x in xs)
                        / max(1e-9, sum(x.get("later_step_seconds", np.nan) for x in xs)),
                        "lookups_per_100": 100 * sum(x.get("lookups", 0) for x in xs) / frames,
                        "relocalizations_per_100": 100 * sum(x.get("relocalizations", 0) for x in xs) / frames,
                        "frames": frames, "hypotheses": dict(hyp),
                        # per seed: the mean over sequences of that run's mean error
                        "seed_means_mm": [float(np.mean(m)) for m in zip(*[x["seed_means_mm"] for x in xs])]}
            out.append([size, f"{len(grp)}" + (f" ({failed} failed)" if failed else ""), frames, label,
                        f1(s[label]["mean_mm"]), f1(s[label]["median_mm"]), f1(s[label]["after10_mean_mm"]),
                        f"{100 * within:.0f} %", f"{100 * within_body:.0f} %",
                        f1(float(np.mean([r["shape_floor_mm"] for r in grp]))),
                        f1(s[label]["fps"], 2), f1(s[label]["forward_fps"], 2), f1(s[label]["cpu_fps"], 2),
                        f1(s[label]["first_step_ms"], 0),
                        f1(s[label]["later_step_fps"], 1), f"{f1(s[label]['lookups_per_100'], 1)} / {f1(s[label]['relocalizations_per_100'], 1)}", hyp_text(dict(hyp)),
                        " ".join(f1(m) for m in s[label]["seed_means_mm"])])
        # the tracker against each baseline: error ratios < 1, the tracker is better; speed < 1, slower
        for other, key, title in (("baseline", "", "tracker / baseline"), ("dbonly", "dbonly_", "tracker / database-only")):
            if "tracker" not in s or other not in s:
                continue
            t, o = s["tracker"], s[other]
            s[key + "error_ratio"] = t["mean_mm"] / o["mean_mm"]
            s[key + "after10_ratio"] = t["after10_mean_mm"] / o["after10_mean_mm"]
            s[key + "speed_ratio"] = t["fps"] / o["fps"]
            s[key + "cpu_speed_ratio"] = t["cpu_fps"] / o["cpu_fps"]
            s[key + "forward_speed_ratio"] = t["forward_fps"] / o["forward_fps"]
            out.append([size, "", "", f"**{title}**", f"{s[key + 'error_ratio']:.2f}",
                        f"{t['median_mm'] / o['median_mm']:.2f}", f"{s[key + 'after10_ratio']:.2f}",
                        "", "", "", f"{s[key + 'speed_ratio']:.2f}", f"{s[key + 'forward_speed_ratio']:.2f}",
                        f"{s[key + 'cpu_speed_ratio']:.2f}", "", "", "", "", ""])
        summary[size] = s
    print(table(hdr, out) + "\n")
    return summary


# --- main --------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Prints Markdown tables; writes results.json to --out.")
    ap.add_argument("--frames", type=int, default=60, help="at most this many frames per sequence (default 60)")
    ap.add_argument("--clips", nargs="+", default=list(DEFAULT_CLIPS),
                    help="CMU clips NAME or NAME:TURN (default 131_01 09_01:90 75_17)")
    ap.add_argument("--bodies", type=int, nargs="+", default=[200, 201], help="held-out body keys (default 200 201)")
    ap.add_argument("--sizes", nargs="+", default=["320x240", "640x480"], help="image sizes (default 320x240 640x480)")
    ap.add_argument("--big-clips", nargs="*", default=["131_01"],
                    help="clips that also run at sizes above 320x240 (default 131_01; 'all' for every clip)")
    ap.add_argument("--min-distance", type=float, default=2.0, help="m (default 2.0)")
    ap.add_argument("--max-distance", type=float, default=3.0, help="m (default 3.0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of distances and noise (default 0)")
    ap.add_argument("--in-view", type=float, default=0.8,
                    help="track the longest run of frames in which at least this share of the true joints project "
                         "inside the image (default 0.8: a runner entering or leaving the view is cut off)")
    ap.add_argument("--no-centre", action="store_true",
                    help="do not centre a turned clip's sideways travel on the camera")
    ap.add_argument("--lost-mm", type=float, default=200.0, help="a hand/foot this far off counts as lost (default 200)")
    ap.add_argument("--jump", default="10:25",
                    help="A:B: also track each 320x240 sequence with frames A..B-1 removed and report how fast each "
                         "tracker recovers ('' to skip; default 10:25)")
    ap.add_argument("--recovered-mm", type=float, default=80.0,
                    help="error under which a tracker counts as recovered after the jump (default 80)")
    ap.add_argument("--cmu", default=str(DEFAULT_CMU), help="folder of the CMU BVH clips")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="folder for results.json (default out/bench_track)")
    ap.add_argument("--keep-data", action="store_true", help="keep the rendered sequences in OUT/data")
    ap.add_argument("--posedb", metavar="FILE", help="pose database (default: the shipped one)")
    ap.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                    help="a Tracker setting for the tracker and both baselines (repeatable), e.g. follow_centroid=0")
    ap.add_argument("--no-dbonly", action="store_true", help="skip the database-only baseline")
    ap.add_argument("--track-seeds", type=int, nargs="+", default=[0], metavar="K",
                    help="tracker seeds (its point sampling): each sequence is tracked once per seed and the frames "
                         "of all runs are scored together (default 0)")
    ap.add_argument("--verbose", action="store_true", help="tracebacks of failures")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    clips = [parse_clip(c) for c in args.clips]
    sizes = [parse_size(s) for s in args.sizes]

    t_start = time.perf_counter()
    affinity = pin_one_cpu()
    print("# Tracking benchmark\n")
    print(f"Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs; OMP/OPENBLAS/MKL_NUM_THREADS=1, {affinity}.\n")
    t = time.perf_counter()
    model = load_model()
    from core.body.makehuman import BodySampler

    sampler = BodySampler()
    posedb = load_posedb(args.posedb, model=model)
    print(f"Model: {model.n_vertices} vertices, {len(model.bone_names)} joints; pose database: {len(posedb)} "
          f"entries; loaded in {time.perf_counter() - t:.1f} s. Clips: "
          + ", ".join(f"{c}{':' + format(tu, 'g') if tu else ''}" for c, tu in clips)
          + f"; bodies {args.bodies}; sizes {args.sizes} (above 320x240 only for "
          f"{'every clip' if 'all' in args.big_clips else ', '.join(args.big_clips) or 'no clip'}); "
          f"at most {args.frames} frames at 30 fps; Kinect v1 noise; seed {args.seed}.\n")

    from core.track import kernels_numba as track_jit

    warm = track_jit.warm_up()          # compiled before any timed run (none without numba)
    if track_jit.AVAILABLE:
        print(f"Tracker kernels: compiled (numba {track_jit.numba.__version__}), ready in {warm:.1f} s.\n")
    else:
        print("Tracker kernels: numpy (numba is not installed).\n")

    distances = np.random.default_rng([args.seed, 7]).uniform(args.min_distance, args.max_distance, len(args.bodies))
    tmp = tempfile.TemporaryDirectory(prefix="bench_track_")
    work = out / "data" if args.keep_data else Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    persons, rows = {}, []
    try:
        prow = []
        for key, dist in zip(args.bodies, distances):
            try:
                persons[key] = personalize_body(model, sampler, key, dist, args, work)
                p = persons[key]
                prow.append([key, f1(dist, 2), f1(p["true_height_m"], 3), f1(p["vertex_mean_mm"]),
                             f"{p['height_error_mm']:+.1f}", f1(p["seconds"], 2)])
            except Exception as e:
                persons[key] = {"error": f"{type(e).__name__}: {e}", "distance_m": float(dist)}
                prow.append([key, f1(dist, 2), "-", "-", "-", f"failed: {persons[key]['error']}"])
                if args.verbose:
                    traceback.print_exc()
            print(f"  personalized body {key}", file=sys.stderr, flush=True)
        print("## Personalization (front/back pair, Kinect v1 640x480, same distance as the sequences)\n")
        print(table(["body", "dist (m)", "true height (m)", "vertex error, aligned (mm)", "height error (mm)",
                     "personalize_depth (s)"], prow) + "\n")
        for clip, turn in clips:
            for key in args.bodies:
                for size in sizes:
                    if size != (320, 240) and size[0] > 320 and "all" not in args.big_clips \
                            and clip not in args.big_clips:
                        continue
                    print(f"  {clip} body {key} {size[0]}x{size[1]} ...", file=sys.stderr, flush=True)
                    rows.append(run_one(model, sampler, posedb, persons[key], key, clip, turn, size, args, work))
                    r = rows[-1]
                    if "error" in r:
                        print(f"    failed: {r['error']}", file=sys.stderr, flush=True)
    finally:
        tmp.cleanup()

    summary = report(rows, args)
    total = time.perf_counter() - t_start
    results = {"args": vars(args), "affinity": affinity, "posedb_entries": len(posedb),
               "persons": {str(k): {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv) for kk, vv in p.items()}
                           for k, p in persons.items()},
               "rows": rows, "summary": summary, "total_s": total}
    (out / "results.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(f"Total benchmark time {total:.0f} s. Results: `{out / 'results.json'}`.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
