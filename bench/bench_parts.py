"""Benchmark of the body-part forest (core/track/parts.py): per-part and per-pixel accuracy on
held-out frames rendered by Blender (bench/heldout/render.py --parts), beside the same clips
rendered by the project's own renderer, the per-part 3D proposals' distance to the truth joints,
and the inference time per frame (numba kernel vs numpy path, median of several runs, one core).

Held-out data: the held-out CMU clips only (bench/heldout/joints.py HELDOUT, never trained on),
rendered into --cache (one sub-folder per seed: a different MakeHuman body and scene each) with
true part labels per pixel; each sensor model (kinect1, tof) is scored. The person's pixels are
the renderer's own body pixels with a reading (what a segmentation gives the forest).

The project's renderer: the same clips retargeted by core.body.retarget onto bodies of the
model's shape space (`parts_train.render_frame`: random heading, camera 1.8-4.0 m, 0.4-2.0 m
high, both of the project's sensor models), seeds that training never uses.

Accuracy of part p: the share of pixels whose true part is p that get p (Shotton et al.'s
per-class accuracy); "mean over parts" averages that over the parts; "per pixel" is the share of
all person pixels labelled right.

Proposals: the mode of each part's mean shift (`parts.part_proposals`) against the true joint
`parts.PART_JOINT` names (a surface mode pushed 39 mm into the body; a proxy, not a joint
estimate), in mm, over the frames where the part has a proposal.

    .venv/bin/python bench/bench_parts.py [--forest core/data/parts_forest.npz]
        [--cache /work/parts-cache/heldout] [--seeds 0 1 2 3] [--frames 8] [--repeats 7]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import common  # noqa: F401  (one BLAS thread, repo on sys.path)
from common import f1, pin_one_cpu, table

import numpy as np

from bench.heldout.joints import HELDOUT
from core.track import parts as P

SENSORS = ("kinect1", "tof")


def heldout_frames(cache: Path, seeds, frames: int, step: int, render: bool, clips=HELDOUT):
    """Yield (label, sensor, depth (H, W) m, mask, truth parts (H, W), truth joints {bone: (3,)},
    camera) for every held-out frame in the cache, rendering missing clips first (needs bpy)."""
    from core.io.camera import Camera
    from core.io.depth import read_depth
    from bench.heldout import scene as scenes

    for seed in seeds:
        root = cache / f"seed{seed}"
        for clip in clips:
            folder = root / clip
            if not (folder / "render.json").is_file() or not (folder / "parts.npz").is_file():
                if not render:
                    continue
                from bench.heldout.render import render_clip

                render_clip(clip, root, seed=seed, max_frames=frames, step=step, pair=False, parts=True)
            with np.load(folder / "clean.npz", allow_pickle=False) as z:
                body = z["labels"] == scenes.LABEL_BODY
            with np.load(folder / "parts.npz", allow_pickle=False) as z:
                truth = z["parts"].astype(np.int16)
            for sensor in SENSORS:
                doc = json.loads((folder / sensor / "truth.json").read_text())
                camera = Camera(**{k: doc["camera"][k] for k in ("width", "height", "fx", "fy", "cx", "cy",
                                                                 "depth_scale")})
                for i, fr in enumerate(doc["frames"]):
                    depth = read_depth(folder / sensor / fr["file"], camera)
                    mask = body[i] & (depth > 0) & (truth[i] >= 0)
                    joints = {k: np.asarray(v) for k, v in fr["joints"].items()}
                    yield f"{clip}/s{seed}", sensor, depth, mask, truth[i], joints, camera


def own_frames(n: int, seed: int, clips=HELDOUT):
    """Yield the same kind of tuples from the project's own renderer on the clips (held-out ones by default)."""
    from core.body.model import load_model
    from core.io.camera import Camera
    from core.synth.sequence import _retarget_bvh
    from core.synth.pair import posed_heads
    from core.io.camera import transform
    from core.track.parts_train import render_frame
    from bench.heldout.render import CMU, clip_path

    model = load_model()
    cam = Camera.preset("kinect1", 320, 240)
    rng = np.random.default_rng([seed, 77])
    tri_parts = P.model_triangle_parts(model)
    poses = np.concatenate([_retarget_bvh(clip_path(c, CMU), model, None, 3.0, None)[0] for c in clips])
    sd = np.sqrt(model.variances) * 1.2
    for k in range(n):
        rest = model.rest_vertices(np.clip(rng.standard_normal(len(sd)), -2.5, 2.5) * sd)
        pose = poses[rng.integers(len(poses))]
        sensor = ("kinect1", "kinect2")[k % 2]
        depth, mask, labels, info = render_frame(model, rest, pose, cam, rng, tri_parts, sensor)
        heads = posed_heads(model, model.pose_mesh(rest, pose))
        joints = dict(zip(model.bone_names, transform(info["camera_from_pose"], heads)))
        yield "own", sensor, depth, mask, labels, joints, cam


class Score:
    """Per-part confusion counts and proposal errors of one group of frames."""

    def __init__(self):
        self.hit = np.zeros(P.N_PARTS)
        self.total = np.zeros(P.N_PARTS)
        self.err = [[] for _ in range(P.N_PARTS)]
        self.err_truth = [[] for _ in range(P.N_PARTS)]     # proposals from the true labels
        self.frames = 0

    def add(self, pred: P.PartLabels, truth: np.ndarray, mask: np.ndarray, joints: dict, camera) -> None:
        t = truth[mask]
        p = pred.labels[mask]
        self.total += np.bincount(t, minlength=P.N_PARTS)
        self.hit += np.bincount(t[p == t], minlength=P.N_PARTS)
        depth = np.zeros(truth.shape)
        depth[pred.rows, pred.cols] = pred.z
        for errs, labels in ((self.err, pred), (self.err_truth, P.labels_to_parts(np.where(mask, truth, -1), depth))):
            prop, _conf = P.part_proposals(labels, camera)
            for k, name in enumerate(P.PART_NAMES):
                j = joints.get(P.PART_JOINT[name])
                if j is not None and np.all(np.isfinite(prop[k])):
                    errs[k].append(1000 * float(np.linalg.norm(prop[k] - j)))
        self.frames += 1

    def acc(self, k):
        return 100 * self.hit[k] / self.total[k] if self.total[k] else float("nan")

    def mean_acc(self):
        a = [self.acc(k) for k in range(P.N_PARTS) if self.total[k]]
        return float(np.mean(a)) if a else float("nan")

    def pixel_acc(self):
        return 100 * self.hit.sum() / max(self.total.sum(), 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--forest", default=str(P.DEFAULT_FOREST))
    ap.add_argument("--cache", default="/work/parts-cache/heldout",
                    help="folder of the labelled held-out renders (rendered when missing; needs bpy)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--frames", type=int, default=8, help="frames per held-out clip and seed")
    ap.add_argument("--step", type=int, default=30, help="BVH frames between held-out frames")
    ap.add_argument("--own", type=int, default=64, help="frames of the project's own renderer")
    ap.add_argument("--repeats", type=int, default=7, help="timing runs per frame (median)")
    ap.add_argument("--no-render", action="store_true", help="only use renders already in --cache")
    ap.add_argument("--sample", type=int, default=800,
                    help="pixels of the sampled timing rows (the tracker's n_points)")
    ap.add_argument("--own-seed", type=int, default=1000, help="seed of the project renderer's frames")
    ap.add_argument("--clips", nargs="+", default=list(HELDOUT),
                    help="Blender-rendered clips (default: the held-out ones; tuning used the training clips "
                         "131_01 75_17 74_06 in a cache of their own)")
    args = ap.parse_args(argv)
    print(pin_one_cpu())
    forest = P.load_forest(args.forest)
    size = Path(args.forest).stat().st_size
    print(f"forest {args.forest}: {forest.n_trees} trees, depth {forest.depth()}, {len(forest.left)} nodes, "
          f"{size / 1e6:.2f} MB; trained in {forest.provenance.get('seconds')} s on "
          f"{forest.provenance.get('samples')} pixels")

    groups: dict[str, Score] = {}
    timing_frames = []
    for src in (heldout_frames(Path(args.cache), args.seeds, args.frames, args.step, not args.no_render, args.clips),
                own_frames(args.own, seed=args.own_seed, clips=args.clips)):
        for label, sensor, depth, mask, truth, joints, camera in src:
            key = ("blender " if label != "own" else "own ") + sensor
            pred = P.predict_parts(forest, depth, mask, camera)
            groups.setdefault(key, Score()).add(pred, truth, mask, joints, camera)
            if label != "own" and len(timing_frames) < 12 and sensor == "kinect1":
                timing_frames.append((depth, mask, camera))
    keys = [k for k in ("blender kinect1", "blender tof", "own kinect1", "own kinect2") if k in groups]
    print("\n## Per-part accuracy (% of each part's pixels labelled right)\n")
    rows = [[name] + [f1(groups[k].acc(i)) for k in keys] for i, name in enumerate(P.PART_NAMES)]
    rows.append(["**mean over parts**"] + [f1(groups[k].mean_acc()) for k in keys])
    rows.append(["**per pixel**"] + [f1(groups[k].pixel_acc()) for k in keys])
    rows.append(["frames"] + [str(groups[k].frames) for k in keys])
    print(table(["part"] + keys, rows))

    print("\n## Per-part proposal to its joint (mm, median over frames with a proposal; "
          "in brackets the same from the true labels)\n")
    rows = []

    def med(e):
        return f1(float(np.median(e)), 0) if e else "-"

    for i, name in enumerate(P.PART_NAMES):
        rows.append([name, P.PART_JOINT[name]] + [f"{med(groups[k].err[i])} ({med(groups[k].err_truth[i])})"
                                                   for k in keys])
    print(table(["part", "joint"] + keys, rows))

    print("\n## Inference time per 320x240 frame (ms, one core; median of "
          f"{args.repeats} runs per frame, then median over {len(timing_frames)} held-out frames)\n")
    from core.track import parts_numba

    backends = ["numpy"] + (["numba"] if parts_numba.AVAILABLE else [])
    # "sample": only the tracker's sample of the person (TrackerSettings.n_points pixels, as
    # core.track.part_pairs.sample_labels labels them), the person depth made as it does
    runs = [(b, False) for b in backends] + [(b, True) for b in backends]
    res = {r: [] for r in runs}
    best = {r: [] for r in runs}
    npx = []
    rng = np.random.default_rng(3)
    for depth, mask, camera in timing_frames:
        npx.append(int(mask.sum()))
        r, c = np.nonzero(mask)
        pick = rng.choice(len(r), min(args.sample, len(r)), replace=False)
        for b, sample in runs:
            def once():
                if sample:
                    P.predict_pixels(forest, P.person_depth(depth, mask), r[pick], c[pick], camera, backend=b)
                else:
                    P.predict_parts(forest, depth, mask, camera, backend=b)
            once()                                                          # compile / warm up
            ts = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                once()
                ts.append(time.perf_counter() - t0)
            res[(b, sample)].append(1000 * float(np.median(ts)))
            best[(b, sample)].append(1000 * float(np.min(ts)))
    base = float(np.median(res[("numpy", False)])) if res[("numpy", False)] else float("nan")
    rows = [[b + (f", {args.sample} sampled pixels" if sample else ", every person pixel"),
             f1(float(np.median(res[(b, sample)])), 2), f1(float(np.median(best[(b, sample)])), 2),
             f1(1000 / float(np.median(res[(b, sample)])), 0), f1(base / float(np.median(res[(b, sample)])), 2)]
            for b, sample in runs]
    print(table(["backend", "ms per frame (median)", "ms (fastest run)", "frames/s", "speed-up vs numpy"], rows))
    print(f"\nperson pixels per timed frame: median {int(np.median(npx)) if npx else 0}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: the machine is shared, so times are "
          "upper bounds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
