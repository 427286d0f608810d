"""Held-out tracking evaluation: the tracker on depth sequences that its own model did not make.

For every clip (``--clips``, default: the held-out clips of bench/heldout/README.md):

1. ``bench.heldout.render.render_clip`` renders it with Blender (the full MakeHuman mesh, Blender's
   BVH import and armature deformation, ray-cast depth, a seeded scene and body, see
   bench/heldout/render.py) into ``--cache`` (reused when its settings match), one sequence per
   sensor model (``--sensors``: kinect1, tof) and a Kinect v1 front/back pair of the same body.
2. The person is personalized from that pair with ``core.fit.personalize.personalize_depth`` (what
   ``python -m core personalize`` runs); the tracker never sees the true shape.
3. Each sequence is tracked with the shipped defaults, ``track_sequence(model, shape, seq,
   posedb=load_posedb())``, and in the same run by a baseline (``--baseline``): ``today``, the
   tracker as it was at the start of session 17 (``TODAY``: the defaults changed since, set
   back), or ``local``
   (``posedb=None``: frame-to-frame refinement from the previous pose, no pose database). The first frame's
   person pixel is given (the depth pixel nearest the projected true Spine1 joint), as in
   bench_track.py. Only the longest run of frames with 90 % of the true joints in view is
   tracked: every frame, unless the clip's path is too long for any camera of the scene
   distribution (bench/heldout/scene.py).
4. Beside it, the project's own renderer on the same clip: ``synth_sequence_command`` (the
   ``synth-sequence`` command: its defaults, facing the camera at 2.5 m, Kinect v1 noise; 09_01
   turned 90 deg to cross the view as bench_track.py does, since running at the camera leaves the
   view) on held-out MakeHuman body ``--project-body``, personalized from its own ``synth`` pair,
   tracked over the longest run of frames with 90 % of the true joints in view.

Scores, over the 21 body joints (``BODY21``: the 31 ``cmu_mb`` joints without the fingers, thumbs,
toes and the pelvis's hip-joint helpers LHipJoint / RHipJoint): mean joint error (mm, over all
frames and joints), the share of frames with all 21 within 100 mm, the share of joint instances
within 100 mm, the worst joint (highest mean error), and per-joint means. A frame the tracker
skipped counts as a frame not within 100 mm (and is left out of the means; the table says how
many).

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_heldout.py [--clips 23_15 09_01] [--sensors kinect1 tof]
        [--frames 150] [--track-frames N] [--baseline today|local|none] [--cache /tmp/heldout-cache]
        [--seed 0] [--no-project] [--json FILE] [--speed N] [--scenes default|wide] [--drop N]

``--scenes wide`` renders the wide scene set instead (bench/heldout/scene.py: any heading, turning
during the clip, sometimes a second person, time-of-flight multipath near the floor; cached apart,
default cache /tmp/heldout-cache-wide): a cache folder holding the other set is refused, never
overwritten.

``--drop N`` also measures recovery after dropped frames ("back within 5 frames after 15 dropped
frames"): in every tracked sequence, at N seeded places (the same for both trackers), DROP_FRAMES
consecutive frames are removed (the tracker sees the time jump), the rest is tracked forward
only (the real-time question; seed 0), and a drop counts as recovered when the mean error over
the 21 joints is back within max(DROP_MM, 1.5 x the median before the drop) within
DROP_WITHIN frames after it (`common.recovery`, bench_track.py --jump's definition). A run that
raises counts as not recovered.

``--speed N`` measures the forward pass instead (frames/s of CPU time, both kernel backends, the
shipped tracker against the baseline, median of N runs) on the cached renders of ``--clips``.
"""
from __future__ import annotations

from common import REPO, f1, pin_one_cpu, table  # first: pins BLAS threads before numpy loads
from common import drop_frames, recovery  # noqa: E402
from bench_track import in_view_window, start_pixel, subsequence  # noqa: E402  as the own bench

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from bench.heldout.joints import BODY21, HELDOUT, TRAINING, TRAINING_EXTRA  # noqa: E402
from core.body.model import load_model  # noqa: E402
from core.fit.personalize import personalize_depth  # noqa: E402
from core.io.camera import Camera, load_intrinsics  # noqa: E402
from core.io.sequence import read_sequence, read_truth  # noqa: E402
from core.track.posedb import load_posedb  # noqa: E402
from core.track.tracker import track_sequence  # noqa: E402

CLIP_LABEL = {"131_01": "walk", "09_01": "run", "75_17": "sit", "131_03": "hop", "23_15": "jumping jacks",
              "74_06": "kick", "115_06": "pick-up", "22_16": "jumping jacks", "16_37": "run"}
PROJECT_TURN = {"09_01": 90.0}
# the tracker at the start of session 16 (2480355): no pairing by body part. (The session-15
# start, c6be09b, was this and no per-arm re-initialization: arm_every=0, arm_first=False,
# arm_backward=0; give them with --option against `--baseline shipped` to reach it.)
TODAY: dict = {}
WITHIN_MM = 100.0
IN_VIEW = 0.9
DEFAULT_CACHE = Path("/tmp/heldout-cache")
DEFAULT_CACHE_WIDE = Path("/tmp/heldout-cache-wide")
DROP_FRAMES = 15             # frames removed per drop
DROP_WITHIN = 5              # frames after the drop to be back in
DROP_MM = 100.0              # error floor of "back" (mm, mean over the 21 joints)
DROP_MARGIN = (10, 5)        # tracked frames kept before the first / after the last dropped one


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def score(model, frames, true_joints: np.ndarray, n_frames: int) -> dict:
    """Scores over BODY21 of tracked frames against (F, B, 3) true joints in the model's bone order."""
    body = [model.bone_index(n) for n in BODY21]
    idx = [f.index for f in frames]
    tracked = np.array([f.joints for f in frames])[:, body]
    err = 1000 * np.linalg.norm(tracked - true_joints[idx][:, body], axis=2)          # (F', 21) mm
    per_joint = err.mean(axis=0)
    worst = int(np.argmax(per_joint))
    return {"frames": n_frames, "tracked": len(frames), "mean_mm": float(err.mean()),
            "frames_within": float(np.sum(err.max(axis=1) <= WITHIN_MM) / n_frames),
            "instances_within": float(np.sum(err <= WITHIN_MM) / (n_frames * len(body))),
            "worst_joint": BODY21[worst], "worst_mm": float(per_joint[worst]),
            "per_joint_mm": {n: float(e) for n, e in zip(BODY21, per_joint)}}


def track_and_score(model, shape, seq, true_joints, posedb, pixel, label: str, options=None) -> dict:
    """Track with the shipped defaults (posedb given or None; `options`: TrackerSettings fields
    changed), score; a run that raises at frame N is scored on frames 0..N-1 tracked again (the
    row says where it broke)."""
    def progress(frac, msg):
        print(f"\r    {label}: {msg}   ", end="", file=sys.stderr, flush=True)
        return False

    run, broke = seq, None
    t = time.perf_counter()
    while True:
        try:
            frames, tracker = track_sequence(model, shape, run, posedb=posedb, pixel=pixel, progress=progress,
                                             **(options or {}))
            break
        except Exception as e:
            print(file=sys.stderr)
            m = re.search(r"\(frame (\d+)\)", str(e))
            n = int(m.group(1)) if m else 0
            if n <= 0 or broke is not None:
                return {"error": f"{type(e).__name__}: {e}"}
            broke = {"frame": n, "error": f"{type(e).__name__}: {e}"}
            run = subsequence(seq, 0, n)
    print(file=sys.stderr)
    if not frames:
        return {"error": "no frame tracked"}
    res = score(model, frames, true_joints, len(seq))
    res["seconds"] = time.perf_counter() - t
    res["broke"] = broke
    return res


def personalize(model, folder: Path, camera: Camera) -> tuple[np.ndarray, float]:
    """(shape, seconds) from folder/front.png and back.png."""
    t = time.perf_counter()
    fit = personalize_depth(model, folder / "front.png", folder / "back.png", camera)
    return fit.shape, time.perf_counter() - t


def variants(posedb, args) -> list[tuple[str, object, dict]]:
    """(label, pose database, settings changed) of each tracker run per sequence: the shipped
    tracker, then the baseline of `--baseline` (today: the tracker before session 16's changes,
    `TODAY`; local: `posedb=None`), every one with the tracker seed `--track-seed`."""
    seed = {"seed": getattr(args, "track_seed", 0)}
    out = [("tracker", posedb, seed | dict(getattr(args, "option", None) or []))]
    if args.baseline == "shipped":
        out.append(("shipped", posedb, seed))
    if args.baseline == "today":
        out.append(("today", posedb, seed | TODAY))
    elif args.baseline == "local":
        out.append(("local", None, seed))
    return out


def blender_sequence(model, folder: Path):
    """(sequence, true joints (F, B, 3) in the model's bone order) of a Blender-rendered folder."""
    seq = read_sequence(folder)
    truth = read_truth(folder)
    order = [truth["bone_names"].index(n) for n in model.bone_names]
    return seq, truth["joints"][:, order]


def tracked_window(model, seq, tj, args):
    """The frames tracked: the longest run with IN_VIEW of the true joints in view, at most
    --track-frames of it. Returns (sequence, true joints, first-frame person pixel, [a, b])."""
    a, b = in_view_window(tj, seq.camera, IN_VIEW)
    b = b if args.track_frames is None else min(b, a + args.track_frames)
    seq, tj = subsequence(seq, a, b), tj[a:b]
    return seq, tj, start_pixel(seq, tj[0, model.bone_index("Spine1")]), [a, b]


def tracked_sensors(args) -> list[str]:
    """The sensor models tracked: --track-sensors (a subset of the rendered --sensors), else all."""
    return [x for x in args.sensors if args.track_sensors is None or x in args.track_sensors]


def check_cache(cache: Path, clip: str, scene_set: str) -> None:
    """Refuse a cache folder whose render is of another scene set (render_clip would replace it)."""
    done = Path(cache) / clip / "render.json"
    if done.is_file():
        have = json.loads(done.read_text()).get("settings", {}).get("scenes", "default")
        if have != scene_set:
            raise SystemExit(f"{done}: a render of the {have!r} scene set; --scenes {scene_set} needs another --cache")


def drop_places(n: int, count: int, clip: str, sensor: str, seed: int) -> list[int]:
    """Up to `count` first dropped frames a (sorted) for a sequence of n frames, seeded by the
    clip, the sensor and --seed: DROP_MARGIN[0] <= a and a + DROP_FRAMES + DROP_MARGIN[1] <= n."""
    import zlib

    lo, hi = DROP_MARGIN[0], n - DROP_FRAMES - DROP_MARGIN[1]
    if hi < lo:
        return []
    rng = np.random.default_rng([int(seed), zlib.crc32(clip.encode()), zlib.crc32(sensor.encode())])
    pool = np.arange(lo, hi + 1)
    return sorted(int(a) for a in rng.choice(pool, size=min(count, len(pool)), replace=False))


def drop_runs(model, shape, seq, tj, posedb, pixel, places, options) -> list[dict]:
    """One forward-only run per dropped place (frames a..a+DROP_FRAMES-1 removed), seed 0:
    `common.recovery` of the mean error over BODY21, plus `back` (within DROP_WITHIN frames)."""
    body = [model.bone_index(n) for n in BODY21]
    out = []
    for a in places:
        cut, keep = drop_frames(seq, a, a + DROP_FRAMES)
        try:
            frames, _ = track_sequence(model, shape, cut, posedb=posedb, pixel=pixel,
                                       **{**(options or {}), "backward": False})
        except Exception as e:
            out.append({"drop": a, "error": f"{type(e).__name__}: {e}", "recovered_after": None, "back": False})
            continue
        t = tj[keep]
        err = {f.index: 1000 * float(np.linalg.norm(f.joints[body] - t[f.index][body], axis=1).mean())
               for f in frames}
        r = recovery(err, a, len(keep), DROP_MM)
        k = r["recovered_after"]
        out.append({"drop": a, **r, "back": k is not None and k < DROP_WITHIN})
    return out


def run_heldout(model, posedb, clip: str, args, sampler) -> dict:
    from bench.heldout.render import render_clip

    w, h = (int(x) for x in args.size.lower().split("x"))
    check_cache(args.cache, clip, args.scenes)
    doc = render_clip(clip, args.cache, args.seed, (w, h), args.sensors, args.frames, sampler=sampler,
                      cmu=args.cmu, scene_set=args.scenes)
    out = Path(args.cache) / clip
    row = {"clip": clip, "render": doc}
    shape, secs = personalize(model, out / "pair", load_intrinsics(out / "pair" / "intrinsics.json"))
    row["person"] = {"seconds": secs, "height_m": float(model.height(shape)),
                     "true_height_m": doc["body"]["height_m"]}
    for sensor in tracked_sensors(args):
        seq, tj, pixel, window = tracked_window(model, *blender_sequence(model, out / sensor), args)
        row[sensor] = {label: track_and_score(model, shape, seq, tj, db, pixel, f"{clip} {sensor} {label}", opts)
                       for label, db, opts in variants(posedb, args)}
        row[sensor]["window"] = window
        if args.drop:
            places = drop_places(len(seq), args.drop, clip, sensor, args.seed)
            row[sensor]["drops"] = {label: drop_runs(model, shape, seq, tj, db, pixel, places, opts)
                                    for label, db, opts in variants(posedb, args)}
            _log(f"    {clip} {sensor}: drops at {places}")
    return row


def run_project(model, posedb, clip: str, args, sampler) -> dict:
    """The project's own renderer on the same clip (step 4 of the module docstring)."""
    from bench.heldout.render import clip_path
    from core.synth.pair import synth_command
    from core.synth.sequence import synth_sequence_command

    w, h = (int(x) for x in args.size.lower().split("x"))
    base = Path(args.cache) / "project" / clip
    key = int(args.project_body)
    synth_command(key, "both", "scan", "kinect1", 2.5, "kinect1", base / "pair", args.seed, model=model,
                  sampler=sampler)
    shape, secs = personalize(model, base / "pair", Camera.preset("kinect1"))
    seq_dir = base / "sequence"
    synth_sequence_command(bvh=clip_path(clip, args.cmu), shape_seed=key, fps=30, noise="kinect1",
                           camera="kinect1", width=w, height=h, frames=args.frames, out_dir=seq_dir,
                           seed=args.seed, model=model, sampler=sampler, turn=PROJECT_TURN.get(clip, 0.0))
    seq = read_sequence(seq_dir)
    seq, tj, pixel, window = tracked_window(model, seq, read_truth(seq_dir)["joints"], args)
    row = {"body": key, "window": window, "person_seconds": secs, "turn_deg": PROJECT_TURN.get(clip, 0.0)}
    for label, db, opts in variants(posedb, args):
        row[label] = track_and_score(model, shape, seq, tj, db, pixel, f"{clip} project {label}", opts)
    return row


def run_speed(model, posedb, clip: str, args) -> list[list]:
    """Forward-pass speed (`--speed N`): each tracked sensor's sequence of `clip` (from the cache,
    rendered as it is) tracked forward only, N times per variant, interleaved; frames per second
    of this process's CPU time (other jobs on the machine slow the wall clock, not this), median of
    the N runs, and the ratio against the baseline's. Table rows."""
    from core.track import kernels_numba

    kernels_numba.warm_up()
    out = Path(args.cache) / clip
    shape, _ = personalize(model, out / "pair", load_intrinsics(out / "pair" / "intrinsics.json"))
    rows = []
    for sensor in tracked_sensors(args):
        seq, tj, pixel, _ = tracked_window(model, *blender_sequence(model, out / sensor), args)
        fps = {}
        for _ in range(args.speed):
            for label, db, opts in variants(posedb, args):
                for backend in ("numba", "numpy"):
                    t = time.process_time()
                    frames, _ = track_sequence(model, shape, seq, posedb=db, pixel=pixel, backward=False,
                                               backend=backend, **opts)
                    fps.setdefault((label, backend), []).append(len(frames) / (time.process_time() - t))
        for backend in ("numba", "numpy"):
            med = {label: float(np.median(fps[(label, backend)])) for label, _, _ in variants(posedb, args)}
            base = [v for k, v in med.items() if k != "tracker"]
            rows.append([clip, sensor, backend, len(seq), f1(med["tracker"], 1),
                         f1(base[0], 1) if base else "-", f"{med['tracker'] / base[0]:.2f}" if base else "-"])
    return rows


# --- report ------------------------------------------------------------------------------------

def _cells(r: dict | None) -> list[str]:
    if not r:
        return ["-"] * 4                      # not run (`--baseline none`)
    if "error" in r:
        return ["error"] * 4
    skipped = r["frames"] - r["tracked"]
    note = f" ({skipped} skipped)" if skipped else ""
    if r.get("broke"):
        note += f" (broke at {r['broke']['frame']})"
    return [f1(r["mean_mm"]) + note, f1(100 * r["frames_within"], 0) + " %",
            f1(100 * r["instances_within"], 0) + " %", f"{r['worst_joint']} {r['worst_mm']:.0f}"]


def _lost_before(r: dict) -> bool:
    """A drop run whose tracker was lost before the drop (median error over DROP_MM)."""
    return r.get("before_median_mm") is not None and r["before_median_mm"] > DROP_MM


def _share(k: int, n: int) -> str:
    return f"{k} / {n} ({100 * k / n:.0f} %)" if n else "-"


def report(rows: list[dict], args) -> None:
    print("## Held-out evaluation (Blender renders) and the project's renderer\n")
    B = args.baseline
    what = {"today": "today = the tracker at the start of session 17 (`TODAY`: " + (" ".join(
                         f"{k}={v}" for k, v in TODAY.items()) or "the same defaults") + "), "
                     "same database and personalized shape",
            "local": "local = `posedb=None`", "none": "no baseline",
            "shipped": "shipped = the shipped defaults; tracker = with --option " + " ".join(
                f"{k}={v}" for k, v in (args.option or []))}[B]
    print(f"Scores over the 21 body joints ({', '.join(BODY21)}); within = 100 mm. tracker = the "
          f"shipped defaults with the shipped pose database; {what}. Size {args.size}, at most "
          f"{args.frames} frames at 30 fps{'' if args.track_frames is None else f' (tracked: at most {args.track_frames})'}"
          f", render seed {args.seed}, tracker seed {getattr(args, 'track_seed', 0)}, scene set {args.scenes}.\n")
    head = ["clip", "data", "frames", "mean mm: tracker", B, "all 21 within: tracker", B,
            "instances within: tracker", B, "worst joint (mean mm): tracker", B]
    body = []
    for row in rows:
        clip = row["clip"]
        name = f"{clip} {CLIP_LABEL.get(clip, '')}".strip()
        if "error" in row:
            body.append([name, "error: " + row["error"]] + [""] * (len(head) - 2))
            continue
        for sensor in tracked_sensors(args):
            r = row[sensor]
            t, b = _cells(r["tracker"]), _cells(r.get(B))
            n = r["tracker"].get("frames", "-")
            body.append([name, f"Blender, {sensor}", n, t[0], b[0], t[1], b[1], t[2], b[2], t[3], b[3]])
        p = row.get("project")
        if p is not None:
            if "error" in p:
                body.append([name, "core synth-sequence, kinect1", "error: " + p["error"]] + [""] * (len(head) - 3))
            else:
                t, b = _cells(p["tracker"]), _cells(p.get(B))
                n = p["tracker"].get("frames", "-")
                body.append([name, "core synth-sequence, kinect1", n, t[0], b[0], t[1], b[1], t[2], b[2], t[3], b[3]])
    print(table(head, body))
    print()
    print("### Bodies, scenes and personalization\n")
    srows = []
    for row in rows:
        if "error" in row:
            continue
        d = row["render"]
        s = d["scene"]
        srows.append([row["clip"], f"{d['body']['sex']} {d['body']['height_m']:.2f} m",
                      f"{row['person']['height_m']:.2f} m", f"{s['distance']:.2f}", f"{s['height']:.2f}",
                      f"{s['pitch']:+.0f}", f"{s['yaw']:+.0f}", "yes" if s["box"] else "no", s["draws"],
                      d["frames"], f"{d['seconds']['render'] / max(d['frames'], 1) * 1000:.0f}"])
    print(table(["clip", "body (true)", "personalized height", "camera distance m", "camera height m",
                 "pitch deg", "yaw deg", "box", "scene draws", "frames", "render ms/frame"], srows))
    print()
    wide = [row for row in rows if "error" not in row and "wide" in row["render"]]
    if wide:
        print("### Wide scene set: heading, turn, second person\n")
        wrows = []
        for row in wide:
            x = row["render"]["wide"]
            o = x.get("other_placed")
            wrows.append([row["clip"], f"{x['heading']:.0f}", f"{x['turn']:+.0f}",
                          "-" if o is None else f"{o['place']}: {o['sex']} {o['height_m']:.2f} m, {o['clip']} "
                          f"frame {o['frame']}, {o['pixels']} px", "yes" if x["multipath"] else "no"])
        print(table(["clip", "heading deg", "turn over the clip deg", "second person (static)",
                     "ToF multipath"], wrows))
        print()
    dropped = [row for row in rows if "error" not in row
               and any("drops" in row.get(s, {}) for s in tracked_sensors(args))]
    if dropped:
        print(f"### Recovery: {DROP_FRAMES} frames dropped, back within {DROP_WITHIN} frames\n")
        print(f"Per place: the frames after the drop until the mean error over the 21 joints is within "
              f"max({DROP_MM:g} mm, 1.5 x its median before the drop) (0 = the first frame after it; "
              f"lost = never); forward pass only, tracker seed 0. Back = within {DROP_WITHIN} frames. "
              f"A * marks a drop before which the tracker was already lost (median error before it over "
              f"{DROP_MM:g} mm): its limit is then loose, and 'back' says little; the last columns leave "
              f"those out.\n")
        labels = ("tracker",) if B == "none" else ("tracker", B)
        drows, tot, kept = [], {label: [0, 0] for label in labels}, {label: [0, 0] for label in labels}
        for row in dropped:
            for sensor in tracked_sensors(args):
                d = row[sensor].get("drops")
                if d is None:
                    continue
                places = [r["drop"] for r in d["tracker"]]
                cells = []
                for label in labels:
                    runs = d[label]
                    back = sum(r["back"] for r in runs)
                    good = [r for r in runs if not _lost_before(r)]
                    tot[label][0] += back
                    tot[label][1] += len(runs)
                    kept[label][0] += sum(r["back"] for r in good)
                    kept[label][1] += len(good)
                    cells += [_share(back, len(runs)),
                              ", ".join(("error" if "error" in r else "lost" if r["recovered_after"] is None
                                         else str(r["recovered_after"])) + ("*" if _lost_before(r) else "")
                                        for r in runs)]
                drows.append([row["clip"], sensor, ", ".join(map(str, places)) or "too short"] + cells)
        drows.append(["all", "", ""] + sum([[_share(*tot[lb]), ""] for lb in labels], []))
        drows.append(["all, tracked before (no *)", "", ""] + sum([[_share(*kept[lb]), ""] for lb in labels], []))
        print(table(["clip", "sensor", "dropped from frame"] + sum([[f"back: {lb}", f"frames after: {lb}"]
                                                                    for lb in labels], []), drows))
        print()
    print("### Per joint (mean mm)\n")
    for row in rows:
        if "error" in row:
            continue
        cols, data = [], []
        labels = ("tracker",) if B == "none" else ("tracker", B)
        for sensor in tracked_sensors(args):
            for label in labels:
                cols.append(f"{sensor} {label}")
                data.append(row[sensor][label])
        p = row.get("project")
        if p is not None and "error" not in p:
            for label in labels:
                cols.append(f"core synth {label}")
                data.append(p[label])
        print(f"{row['clip']} {CLIP_LABEL.get(row['clip'], '')}\n")
        jr = [[j] + [f1(d["per_joint_mm"][j]) if "per_joint_mm" in d else "-" for d in data] for j in BODY21]
        print(table(["joint"] + cols, jr))
        print()


def _option(text: str) -> tuple[str, object]:
    """NAME=VALUE of --option: true/false, none, an int or a float, else the string."""
    name, _, value = text.partition("=")
    low = value.strip().lower()
    if low in ("true", "false"):
        return name, low == "true"
    if low == "none":
        return name, None
    for kind in (int, float):
        try:
            return name, kind(value)
        except ValueError:
            pass
    return name, value


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", nargs="+", default=list(HELDOUT))
    ap.add_argument("--sensors", nargs="+", default=["kinect1", "tof"])
    ap.add_argument("--frames", type=int, default=150, help="at most this many frames per clip (30 fps)")
    ap.add_argument("--track-frames", type=int, help="track at most this many of the rendered frames "
                    "(a shorter loop over the same cache; --frames changes the renders)")
    ap.add_argument("--track-sensors", nargs="+", help="track only these of the rendered --sensors "
                    "(a cache keeps its renders only when --sensors matches it)")
    ap.add_argument("--track-seed", type=int, default=0,
                    help="the tracker's seed (its vertex subsets and point samples) in every run")
    ap.add_argument("--baseline", choices=("today", "local", "none", "shipped"), default="today",
                    help="the second run per sequence: today's tracker (`TODAY`), local only, none, or the "
                         "shipped defaults (to compare --option against)")
    ap.add_argument("--option", action="append", type=_option, metavar="NAME=VALUE",
                    help="a TrackerSettings field of the tracked run (true/false, numbers, none), repeatable")
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--cache", help=f"rendered sequences, kept and reused (default {DEFAULT_CACHE}, "
                    f"{DEFAULT_CACHE_WIDE} with --scenes wide)")
    ap.add_argument("--scenes", default="default", choices=("default", "wide"),
                    help="scene set: default (the cached distribution) or wide (bench/heldout/scene.py)")
    ap.add_argument("--drop", type=int, default=0, metavar="N",
                    help=f"also: recovery after {DROP_FRAMES} dropped frames at N seeded places per sequence")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bodies, scenes and noise")
    ap.add_argument("--cmu", default=str(REPO.parent / "shared" / "data" / "cmu"))
    ap.add_argument("--project-body", type=int, default=300, help="held-out body of the project's renderer")
    ap.add_argument("--no-project", action="store_true", help="skip the project's renderer")
    ap.add_argument("--speed", type=int, default=0, metavar="N",
                    help="instead: the forward pass's speed, N runs per variant and backend (cached renders)")
    ap.add_argument("--json", help="write every number to this file")
    ap.add_argument("--from-json", help="print the report of a run saved with --json (same other options)")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    if args.cache is None:
        args.cache = str(DEFAULT_CACHE_WIDE if args.scenes == "wide" else DEFAULT_CACHE)
    training = [c for c in args.clips if c in TRAINING + TRAINING_EXTRA]
    if training:
        _log(f"note: {', '.join(training)} are training clips (bench/heldout/README.md): not for reported numbers")
    print(f"# bench_heldout: {' '.join(sys.argv)}\n\n{pin_one_cpu()}\n")
    if args.from_json:
        report(json.loads(Path(args.from_json).read_text()), args)
        return 0
    from core.body.makehuman import BodySampler

    model = load_model()
    posedb = load_posedb()
    sampler = BodySampler()
    if args.speed:
        srows = []
        for clip in args.clips:
            srows += run_speed(model, posedb, clip, args)
        print(f"## Forward pass speed: frames/s of CPU time, median of {args.speed} runs\n")
        print(table(["clip", "sensor", "backend", "frames", "tracker", args.baseline, "ratio"], srows))
        return 0
    rows = []
    for clip in args.clips:
        try:
            row = run_heldout(model, posedb, clip, args, sampler)
            if not args.no_project:
                try:
                    row["project"] = run_project(model, posedb, clip, args, sampler)
                except Exception as e:
                    row["project"] = {"error": f"{type(e).__name__}: {e}"}
                    if args.verbose:
                        traceback.print_exc()
        except Exception as e:
            row = {"clip": clip, "error": f"{type(e).__name__}: {e}"}
            if args.verbose:
                traceback.print_exc()
        rows.append(row)
    report(rows, args)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
