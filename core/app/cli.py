"""Command line: `python -m core COMMAND [options]`; `python -m core COMMAND --help` for each.

Expected failures (bad input, missing assets) print one line `error: FILE: problem` on stderr and
exit with status 2; progress goes to stderr, results (JSON) to stdout.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError, ScanToRigError
from .argtypes import camera_presets, non_negative, positive_int, setting


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def cmd_build_model(args) -> int:
    from ..body.build import build_from_makehuman, build_from_meshes
    from ..body.model import save_model

    if args.meshes:
        model = build_from_meshes(args.meshes, args.components, args.explained, args.max_components, log=_log)
    else:
        model = build_from_makehuman(args.samples, args.seed, args.components, args.explained,
                                     args.max_components, log=_log)
    save_model(model, args.out)
    _log(f"wrote {args.out} ({Path(args.out).stat().st_size / 1e6:.1f} MB): "
         f"{model.n_vertices} vertices, {model.n_components} components "
         f"({100 * model.explained[model.n_components - 1]:.2f}% variance), {model.n_bones} bones, "
         f"{model.dofs.size} pose parameters")
    return 0


def cmd_build_rigs(args) -> int:
    from ..body.rigs import RIG_NAMES, build_rigs, save_rigs

    rigs = build_rigs(args.samples, args.seed, names=RIG_NAMES[1:], log=_log)
    provenance = {"source": "makehuman", "assets": "anny==0.6.2 anny/data/mpfb2 (MakeHuman, CC0)",
                  "samples": args.samples, "seed": args.seed, "rigs": list(rigs)}
    save_rigs(rigs, args.out, provenance)
    _log(f"wrote {args.out} ({Path(args.out).stat().st_size / 1e6:.1f} MB): "
         + ", ".join(f"{n} {r.n_bones} bones" for n, r in rigs.items()))
    return 0


def cmd_info(args) -> int:
    from ..body.model import load_model

    print(json.dumps(load_model(args.model).summary(), indent=2))
    return 0


def cmd_main(args) -> int:
    """The main job: personalize the pair, track the sequence, build the Blender scene and its
    exports, write the report (core/app/mainjob.py). Defaults: the inputs in sample_scans/."""
    from .mainjob import MainInputs, run_main, sample_inputs
    from ..body.model import DEFAULT_MODEL, save_model
    from ..body.rigs import check_rig_name

    check_rig_name(args.rig)        # before any work: a wrong name fails at once

    if args.model is None and not DEFAULT_MODEL.exists():
        from ..body.build import build_from_makehuman

        _log(f"{DEFAULT_MODEL} is missing: building the default model")
        save_model(build_from_makehuman(log=_log), DEFAULT_MODEL)
    out = Path(args.out)
    if args.front:
        inp = MainInputs(front=Path(args.front), back=Path(args.back) if args.back else None,
                         intrinsics=Path(args.intrinsics) if args.intrinsics else None, camera=args.camera,
                         sequence=Path(args.sequence) if args.sequence else None,
                         truth=Path(args.truth) if args.truth else None, out=out)
    else:
        inp = sample_inputs(out, args.pair, args.sequence)
        if args.truth:
            inp.truth = Path(args.truth)
    if args.no_track:
        inp.sequence = None
    inp.model = Path(args.model) if args.model else None
    inp.posedb = Path(args.posedb) if args.posedb else None
    inp.blender = not args.no_blender
    inp.rig = check_rig_name(args.rig)
    inp.log = _log
    summary = run_main(inp, progress_factory=_progress_bar)
    _log("")
    _log(f"main job done in {summary['seconds']:.0f} s; everything is in {out}/:")
    for step in ("personalize", "track", "blender", "report"):
        for key, value in summary.get(step, {}).items():
            if isinstance(value, str) and (key != "skipped"):
                _log(f"  {step:11s} {key:9s} {value}")
    h = summary["headline"]
    line = [f"height {100 * h['height_m']:.1f} cm", f"fit {h['fit_seconds']:.1f} s",
            f"residual median {h['fit_residual_median_mm']:.1f} mm"]
    if h.get("shape_error_mm") is not None:
        line.append(f"shape error vs truth {h['shape_error_mm']:.1f} mm")
    if h.get("tracking_frames_per_second") is not None:
        back = h.get("tracking_backward_seconds")
        line.append(f"tracking {h['tracking_frames_per_second']:.1f} frames/s"
                    + (f" (forward pass; backward pass {back:.1f} s)" if back else ""))
    if h.get("tracking_joint_error_mm") is not None:
        line.append(f"joint error vs truth {h['tracking_joint_error_mm']:.0f} mm")
    _log("  " + ", ".join(line))
    print(json.dumps(summary, indent=2))
    return 0


def cmd_report(args) -> int:
    from ..body.model import DEFAULT_MODEL, load_model
    from .report import write_report

    model = load_model(Path(args.model) if args.model else DEFAULT_MODEL)
    depth = {k: v for k, v in (("front", args.front), ("back", args.back)) if v} or None
    result = write_report(args.out, args.person, model=model, depth=depth, camera=args.intrinsics,
                          truth=args.truth, track=args.track, sequence=args.sequence,
                          sequence_truth=args.sequence_truth)
    _log(f"wrote {result['html']} with {len(result['pictures'])} pictures in {result['seconds']:.1f} s")
    print(json.dumps({"report": str(result["html"]), "numbers": str(result["json"]),
                      "pictures": sorted(p.name for p in result["pictures"].values())}))
    return 0


def _motion_names() -> list[str]:
    from ..body.motions import MOTIONS

    return list(MOTIONS)


def cmd_motion(args) -> int:
    from ..body.model import DEFAULT_MODEL, load_model
    from ..body.motions import MOTIONS, write_motion_bvh

    if not (math.isfinite(args.fps) and 0 < args.fps <= 1000):
        raise InputError(None, f"--fps must be within (0, 1000], got {args.fps:g}")
    model = load_model(Path(args.model) if args.model else DEFAULT_MODEL)
    poses = MOTIONS[args.name](model, args.fps)
    path = write_motion_bvh(args.out, model, poses, args.fps)
    _log(f"wrote {path}: {args.name}, {len(poses)} frames at {args.fps:g} fps ({(len(poses) - 1) / args.fps:.2f} s)")
    print(json.dumps({"bvh": str(path), "motion": args.name, "frames": len(poses), "fps": args.fps}))
    return 0


def cmd_synth(args) -> int:
    from ..synth.pair import synth_command

    summary = synth_command(args.shape_seed, args.view, args.pose, args.camera, args.distance,
                            args.noise, args.out, seed=args.seed)
    print(json.dumps(summary, indent=2))
    return 0


def _progress_bar(desc: str):
    """A tqdm bar on stderr driven by progress(fraction, message) callbacks."""
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=desc, file=sys.stderr, bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}")

    def progress(fraction: float, message: str) -> bool:
        bar.n = int(1000 * fraction)
        bar.set_postfix_str(message)
        bar.refresh()
        return False

    return bar, progress


class _TrackBars:
    """tqdm bars on stderr for `track`, one per pass: frames done / total, frames per second and
    the time left, from the tracker's `FrameProgress` messages (a resumed run's bar starts at the
    checkpoint's frame, and its speed counts this run's frames only)."""

    FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} frames [{elapsed}<{remaining}, {rate_fmt}]"

    def __init__(self, file=None):
        self.file, self.bar, self.stage = file or sys.stderr, None, None

    def __call__(self, fraction: float, message: str) -> bool:
        from tqdm import tqdm

        stage, done, total = (getattr(message, k, None) for k in ("stage", "done", "total"))
        if stage is None:                          # not a frame of a pass: nothing to count
            return False
        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = tqdm(total=total, initial=max(0, done - 1), desc=f"track ({stage} pass)", unit="frame",
                            file=self.file, bar_format=self.FORMAT, smoothing=0.05)
        self.bar.update(done - self.bar.n)
        return False

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _track_progress():
    """(closable, progress) for `track` (see `_TrackBars`)."""
    bars = _TrackBars()
    return bars, bars


def request_from_args(cls, args):
    """A pipeline request (core/app/pipeline.py) from parsed arguments: each field from the option
    of its name, or the negated flag of NEGATED_FLAGS (`--no-posedb` -> use_posedb=False); options
    not given leave the field's default."""
    from dataclasses import fields

    from .pipeline import NEGATED_FLAGS

    given = vars(args)
    negated = {field_name: flag for flag, field_name in NEGATED_FLAGS.items()}
    kw = {}
    for f in fields(cls):
        if f.name in negated and negated[f.name] in given:
            kw[f.name] = not given[negated[f.name]]
        elif given.get(f.name) is not None:
            value = given[f.name]
            kw[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**kw)


def cmd_personalize(args) -> int:
    from .pipeline import PersonalizeRequest, personalize_job

    if not args.scan and not args.front:
        raise ScanToRigError("give --front (and --back) depth images or point clouds, or --scan FILE")
    request = request_from_args(PersonalizeRequest, args)
    bar, progress = _progress_bar("personalize")
    try:
        result = personalize_job(request, progress=progress)
    finally:
        bar.close()
    for name in result.truncated:
        _log(f"warning: {result.inputs.get(name)}: the person is cut by the image border; fitted from the visible part")
    for message in (result.person.quality or {}).get("warnings", []):
        _log(f"warning: {message}")
    _log(f"wrote {result.person_json} and {result.rest_obj}: height {result.height_m:.3f} m, residual median "
         f"{result.residual_median_mm:.1f} mm, {result.seconds:.1f} s")
    print(json.dumps({"person": str(result.person_json), "rest_mesh": str(result.rest_obj),
                      "height_m": result.height_m,
                      "fit": {k: v for k, v in result.stats.items() if not isinstance(v, dict)},
                      "verdict": (result.person.quality or {}).get("verdict")}, indent=2))
    return 0


def cmd_synth_sequence(args) -> int:
    from ..synth.sequence import parse_size, synth_sequence_command

    width, height = parse_size(args.size) if args.size else (None, None)
    bar, progress = _progress_bar("synth-sequence")
    try:
        summary = synth_sequence_command(bvh=args.bvh, shape_seed=args.shape_seed, person=args.person,
                                         fps=args.fps, noise=args.noise, camera=args.camera, width=width,
                                         height=height, distance=args.distance, frames=args.frames,
                                         out_dir=args.out, seed=args.seed, turn=args.turn, progress=progress)
    finally:
        bar.close()
    print(json.dumps(summary, indent=2, default=str))
    return 0


def cmd_track(args) -> int:
    from .pipeline import TrackRequest, track_job

    request = request_from_args(TrackRequest, args)
    bar, progress = _track_progress()
    try:
        result = track_job(request, progress=progress)
    finally:
        bar.close()
    for note in result.sequence.notes if result.sequence is not None else ():
        _log(f"note: {request.sequence}: {note}")       # what the reader assumed (fps, lens, units)
    _log(f"wrote {result.track_json} and {result.track_bvh}: {len(result.frames)} frames, "
         f"{result.frames_per_second:.1f} frames/s (forward pass; the backward pass revised "
         f"{result.frames_revised} in {result.backward_seconds:.1f} s)")
    print(json.dumps({"track": str(result.track_json), "bvh": str(result.track_bvh), "frames": len(result.frames),
                      "frames_per_second": result.frames_per_second, "frames_revised": result.frames_revised,
                      "backward_seconds": round(result.backward_seconds, 3)}))
    return 0


def cmd_train_parts(args) -> int:
    from dataclasses import replace

    from ..track.parts_train import TINY, TrainConfig, train_parts_command

    config = TrainConfig(**TINY) if args.tiny else TrainConfig()
    changes = {k: getattr(args, k) for k in ("frames", "trees", "depth", "seed", "pixels") if getattr(args, k) is not None}
    config = replace(config, **changes)
    cmu = None
    if not args.tiny:                       # the tiny forest uses the project's own motions only
        cmu = Path(args.cmu) if args.cmu else Path(__file__).resolve().parents[2].parent / "shared" / "data" / "cmu"
        missing = [c for c in config.clips if not (cmu / f"{c}.bvh").is_file()]
        if missing:
            raise InputError(cmu, f"the training CMU clips {', '.join(missing)} (.bvh) are not in this folder; "
                                  "give it with --cmu DIR")
    model = None
    if args.model:
        from ..body.model import load_model

        model = load_model(args.model)
    bar, progress = _progress_bar("train-parts")
    try:
        summary = train_parts_command(args.out, config, model=model, cmu_dir=cmu, progress=progress,
                                      cache=args.cache)
    finally:
        bar.close()
    print(json.dumps(summary, indent=2))
    return 0


def cmd_build_posedb(args) -> int:
    from ..body.model import load_model
    from ..track.posedb import build_posedb, default_poses, default_provenance, save_posedb

    model = load_model(args.model)
    if not args.bvh:
        if not 0.0 <= args.motion_share <= 1.0:
            raise InputError(None, f"--motion-share must be within 0..1, got {args.motion_share}")
        db = build_posedb(model, default_poses(model, args.samples, args.seed, args.motion_share),
                          default_provenance(args.samples, args.seed, args.motion_share))
    else:
        from ..io.bvh import read_bvh
        from ..body.retarget import retarget

        files = []
        for item in args.bvh:
            p = Path(item)
            found = sorted(p.glob("*.bvh")) if p.is_dir() else [p]
            if not found:
                raise InputError(p, "no .bvh files in this folder")
            files += found
        poses = []
        for f in files:
            motion = read_bvh(f)
            step = max(1, int(round(motion.fps / args.fps)))
            # the MotionBuilder conversion adds a T-pose as frame 0
            first = 1 if any(n.endswith("HandIndex1") for n in motion.names) else 0
            r = retarget(motion, model, frames=np.arange(first, motion.n_frames, step))
            poses.append(r.poses)
            _log(f"{f.name}: {motion.n_frames} frames at {motion.fps:g} fps, kept every {step}th; "
                 f"unmatched BVH bones: {', '.join(r.unmatched_bvh) or 'none'}")
        db = build_posedb(model, np.concatenate(poses), {"source": "bvh", "files": [f.name for f in files]})
    save_posedb(db, model, args.out)
    _log(f"wrote {args.out}: {len(db)} poses")
    print(json.dumps({"out": str(args.out), "entries": len(db), "provenance": db.provenance}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m core", description=(
        "Scan to Rig: personalized body rigs from depth images (Helten et al., 3DV 2013)."))
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    presets = camera_presets()

    b = sub.add_parser("build-model", help="build a body model (.npz) from the MakeHuman corpus or your meshes",
                       description="Build the shape eigenmatrix, joint regressor and rig into a model file. "
                                   "Without --meshes it samples S bodies from the MakeHuman assets.")
    b.add_argument("--meshes", metavar="DIR", help="folder of registered OBJ/PLY meshes in the MakeHuman body topology")
    b.add_argument("--samples", type=int, default=1000, metavar="S", help="bodies to sample (default 1000)")
    b.add_argument("--components", type=int, metavar="R", help="components to keep (default: by --explained)")
    b.add_argument("--explained", type=float, default=0.99, help="explained variance to reach (default 0.99)")
    b.add_argument("--max-components", type=int, default=40, help="cap on R when chosen by variance (default 40)")
    b.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    b.add_argument("--out", required=True, metavar="FILE.npz", help="model file to write")
    b.set_defaults(func=cmd_build_model)

    from ..body.rigs import DEFAULT_RIGS_FILE, RIG_NAMES

    br = sub.add_parser("build-rigs", help="build the output rigs' joint regressors and skin weights (.npz)",
                        description=f"Fit the joint regressors of the rigs {', '.join(RIG_NAMES[1:])} on S sampled "
                                    f"MakeHuman bodies and store them with the rigs' skin weights "
                                    f"(cmu_mb is the body model's own rig; see docs/rigs.md).")
    br.add_argument("--samples", type=int, default=1000, metavar="S", help="bodies to sample (default 1000)")
    br.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    br.add_argument("--out", default=str(DEFAULT_RIGS_FILE), metavar="FILE.npz",
                    help="rigs file to write (default: the shipped core/data/rigs.npz)")
    br.set_defaults(func=cmd_build_rigs)

    i = sub.add_parser("info", help="print a model's summary as JSON",
                       description="Print one JSON object describing a model file (default: the shipped model).")
    i.add_argument("model", nargs="?", metavar="MODEL.npz", help="model file (default: the shipped model)")
    i.set_defaults(func=cmd_info)

    sy = sub.add_parser("synth", help="render Kinect-like depth of a held-out synthetic person, with truth",
                        description="Render front/back depth images (16-bit PNG, mm) of a held-out MakeHuman "
                                    "body (never in the model's corpus) with a Kinect-like noise model; "
                                    "writes front.png, back.png, intrinsics.json, truth.json, truth_rest.obj.")
    sy.add_argument("--shape-seed", type=int, required=True, metavar="K", help="held-out body number")
    sy.add_argument("--view", choices=("front", "back", "both"), default="both",
                    help="which depth images to render (default both)")
    sy.add_argument("--pose", default="scan", metavar="NAME", help="rest, scan, relaxed or walk (default scan)")
    sy.add_argument("--camera", default="kinect1", help=f"camera preset: {presets} (default kinect1)")
    sy.add_argument("--distance", type=float, default=2.5, metavar="M", help="camera distance in metres (default 2.5)")
    sy.add_argument("--noise", default="kinect1", help="kinect1, kinect2 or none (default kinect1)")
    sy.add_argument("--seed", type=int, default=0, help="noise and pose-perturbation seed")
    sy.add_argument("--out", required=True, metavar="DIR", help="folder to write the images and the truth into")
    sy.set_defaults(func=cmd_synth)

    pe = sub.add_parser("personalize", help="fit a personal body to two depth images or a full scan",
                        description="Estimate the person's shape (and a pose per view) from a front and a back "
                                    "depth image, one view, or a full scan; writes DIR/person.json and DIR/rest.obj.")
    pe.add_argument("--front", metavar="F",
                    help="front view: a depth image (16-bit PNG in mm, .npy or .npz) or a point cloud in the "
                         "camera's frame (.ply, .pcd organized or not, .xyz; an unorganized one is rendered with "
                         "--intrinsics or --camera, else a camera chosen from the cloud)")
    pe.add_argument("--back", metavar="B", help="back view, as --front (the person turned around)")
    pe.add_argument("--scan", metavar="FILE", help="full scan instead: mesh (OBJ/PLY/glTF) or point cloud (PLY/PCD/OBJ)")
    pe.add_argument("--intrinsics", metavar="J", help="intrinsics JSON (default: the --camera preset)")
    pe.add_argument("--camera", default=None,
                    help=f"camera preset when there is no --intrinsics, for depth images and unorganized clouds: "
                         f"{presets} (default: kinect1 for depth images, a camera chosen from the cloud for clouds)")
    pe.add_argument("--front-pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the person in the front image")
    pe.add_argument("--back-pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the person in the back image")
    pe.add_argument("--front-point", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="instead of --front-pixel: a point on the person (camera frame, m), e.g. picked in a viewer")
    pe.add_argument("--back-point", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="instead of --back-pixel: a point on the person in the back view")
    pe.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    pe.add_argument("--out", required=True, metavar="DIR",
                    help="folder for person.json, rest.obj and measurements.json / .csv (created)")
    pe.set_defaults(func=cmd_personalize)

    ss = sub.add_parser("synth-sequence", help="render a depth sequence of a person moving as a BVH clip, with truth",
                        description="Retarget a BVH clip onto a held-out body (or a personalized person) and render "
                                    "16-bit PNG depth frames with Kinect-like noise; writes frame_NNNNN.png, "
                                    "intrinsics.json, timestamps.txt and truth.json (joints per frame, camera frame).")
    ss.add_argument("--bvh", required=True, metavar="FILE", help="the BVH motion clip to retarget and render")
    who = ss.add_mutually_exclusive_group()
    who.add_argument("--shape-seed", type=int, metavar="K", help="held-out body K (default 0)")
    who.add_argument("--person", metavar="person.json", help="a personalized person instead")
    ss.add_argument("--fps", type=float, default=30.0, help="frames per second to render (default 30)")
    ss.add_argument("--noise", default="kinect1", help="sensor noise model: kinect1, kinect2 or none (default kinect1)")
    ss.add_argument("--camera", default="kinect1", help=f"camera preset: {presets} (default kinect1)")
    ss.add_argument("--size", metavar="WxH", help="resample the camera, e.g. 320x240")
    ss.add_argument("--frames", type=int, metavar="N", help="render at most N frames")
    ss.add_argument("--distance", type=float, default=2.8, metavar="M", help="camera distance (default 2.8 m)")
    ss.add_argument("--turn", type=float, default=0.0, metavar="DEG", help="turn the motion's heading (e.g. 90: across the view)")
    ss.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    ss.add_argument("--out", required=True, metavar="DIR", help="folder for the frames, intrinsics and truth")
    ss.set_defaults(func=cmd_synth_sequence)

    tr = sub.add_parser("track", help="track a personalized person through a depth sequence",
                        description="Track the personalized person through a depth sequence (a folder of 16-bit PNG "
                                    "frames with intrinsics.json, an .npz stack, an Azure Kinect / Orbbec .mkv, "
                                    "a RealSense or ROS .bag, a ROS 2 bag folder or a TUM RGB-D folder): a forward pass frame by "
                                    "frame, then a backward pass over the recorded frames and temporal smoothing; "
                                    "writes DIR/track.json and DIR/track.bvh. Shows frames/s and the time left per "
                                    "pass. Checkpoints go into DIR as it runs (track-checkpoint.npz, removed at the "
                                    "end): run the same command again after a crash or kill and it resumes where "
                                    "the last checkpoint was, to the same track as an unbroken run.")
    tr.add_argument("--sequence", required=True, metavar="DIR",
                    help="the depth sequence: a folder of 16-bit depth PNGs (with intrinsics.json, optional "
                         "timestamps.txt), an .npz stack, an Azure Kinect / Orbbec .mkv, a RealSense or ROS "
                         ".bag, a ROS 2 bag folder or a TUM RGB-D folder (depth.txt)")
    tr.add_argument("--person", required=True, metavar="person.json", help="the person, as personalize wrote it")
    tr.add_argument("--posedb", metavar="FILE.npz", help="pose database (default: the shipped one)")
    tr.add_argument("--no-posedb", action="store_true",
                    help="frame-to-frame fitting alone: no database look-ups, no extremum anchors")
    tr.add_argument("--intrinsics", metavar="J", help="intrinsics JSON overriding the sequence's")
    tr.add_argument("--camera", metavar="PRESET",
                    help=f"camera preset for a sequence without intrinsics of its own: {presets} "
                         f"(default: the sequence's intrinsics.json)")
    tr.add_argument("--pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the person in the first frame")
    tr.add_argument("--no-backward", action="store_true",
                    help="the forward pass alone, as in real time: no backward pass from the later frames")
    tr.add_argument("--backward-iterations", type=positive_int, metavar="N",
                    help="ICP iterations per frame of each of the backward pass's two fits, from the later "
                         "frame and from the forward pass's pose (default: the tracker's, "
                         "TrackerSettings.revisit_iterations; the forward pass runs fewer): fewer is faster and "
                         "less accurate")
    tr.add_argument("--smooth", type=non_negative, metavar="FRAMES",
                    help="after the backward pass, smooth the poses over time by a Gaussian of this many "
                         "frames (default: the tracker's, core.track.tracker.SMOOTH_SIGMA; 0: not)")
    tr.add_argument("--set", dest="settings", type=setting, action="append", metavar="NAME=VALUE",
                    help="a tracker setting (a field of TrackerSettings, core/track/settings.py), repeatable: "
                         "e.g. --set parts=False (no pairing by body part: faster), --set arm_backward=0 (no per-arm "
                         "re-initialization in the backward pass: faster)")
    tr.add_argument("--model", metavar="M", help="body model file the person was fitted with (default: the shipped model)")
    tr.add_argument("--out", required=True, metavar="DIR", help="folder for track.json and track.bvh (created)")
    tr.set_defaults(func=cmd_track)

    pd = sub.add_parser("build-posedb", help="build the tracker's pose database from BVH motion (or the project's own poses)",
                        description="Retarget BVH clips onto the model's skeleton and store their poses with "
                                    "end-effector features; without --bvh, poses the project makes itself.")
    pd.add_argument("--bvh", nargs="*", metavar="DIR_OR_FILE", help="BVH files or folders of them")
    pd.add_argument("--fps", type=float, default=30.0, help="keep poses at about this rate (default 30)")
    pd.add_argument("--samples", type=int, default=3000, help="poses to generate without --bvh (default 3000)")
    pd.add_argument("--seed", type=int, default=0, help="sampling seed without --bvh (default 0)")
    pd.add_argument("--motion-share", type=float, default=0.0, metavar="S",
                    help="without --bvh: this share of the poses from the project's own motions (walk, run, sit down, "
                         "jumping jacks, kick, pick up, reach; core/body/motions.py), the rest named-pose "
                         "variations (default 0: the shipped database; see docs/experiments.md)")
    pd.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    pd.add_argument("--out", required=True, metavar="FILE.npz", help="pose database file to write")
    pd.set_defaults(func=cmd_build_posedb)

    tp = sub.add_parser("train-parts", help="train the per-pixel body-part forest on the project's own renders",
                        description="Render labelled synthetic frames (many bodies, poses of the project's motions "
                                    "and the training CMU clips, cameras, headings, both sensor models), grow a "
                                    "randomized decision forest over depth-difference features (needs the `train` "
                                    "extra: scikit-learn) and write it as a .npz (docs/parts.md). Seeded: the same "
                                    "options give the same forest.")
    tp.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "data" / "parts_forest.npz"),
                    metavar="FILE.npz", help="forest file to write (default: the shipped core/data/parts_forest.npz)")
    tp.add_argument("--cmu", metavar="DIR", help="folder with the training CMU clips 131_01, 75_17, 74_06 (.bvh) "
                                                 "(default ../shared/data/cmu beside the repository)")
    tp.add_argument("--frames", type=int, help="rendered frames (default 4000)")
    tp.add_argument("--trees", type=int, help="trees (default 3)")
    tp.add_argument("--depth", type=int, help="tree depth in levels (default 20)")
    tp.add_argument("--seed", type=int, help="seed of everything (default 0)")
    tp.add_argument("--pixels", type=int, help="person pixels sampled per frame")
    tp.add_argument("--cache", metavar="DIR", help="keep the rendered frames in this folder and reuse them on the "
                                                   "next run with the same scene settings")
    tp.add_argument("--tiny", action="store_true", help="a tiny forest in seconds (for tests)")
    tp.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    tp.set_defaults(func=cmd_train_parts)

    rp = sub.add_parser("report", help="write the visual report (HTML + PNG pictures) of a personalization and a track",
                        description="Write DIR/report.html, its PNG pictures and DIR/report.json: the depth against the "
                                    "fitted body, the body beside the mean body with its measurements, and the tracking "
                                    "(error against the truth, speed, frames with the skeleton). Only --person is required.")
    rp.add_argument("--person", required=True, metavar="person.json", help="the person, as personalize wrote it")
    rp.add_argument("--front", metavar="F", help="front depth image (default: the one person.json records)")
    rp.add_argument("--back", metavar="B", help="back depth image (default: the one person.json records)")
    rp.add_argument("--intrinsics", metavar="J", help="intrinsics of the depth images (default: person.json's)")
    rp.add_argument("--truth", metavar="truth.json", help="truth of a synthetic pair or scan (truth_rest.obj beside it)")
    rp.add_argument("--track", metavar="track.json", help="a track of the person, as track wrote it")
    rp.add_argument("--sequence", metavar="DIR", help="the tracked depth sequence (default: the one track.json records)")
    rp.add_argument("--sequence-truth", metavar="truth.json", help="default: DIR/truth.json of the sequence, if any")
    rp.add_argument("--model", metavar="M", help="body model file (default: the one person.json names, else the shipped model)")
    rp.add_argument("--out", required=True, metavar="DIR", help="folder for report.html, its pictures and report.json")
    rp.set_defaults(func=cmd_report)

    mo = sub.add_parser("motion", help="write one of the project's own motions (default wave-march-squat, 4 s) as BVH",
                        description="Write a motion core.body.motions makes from keyframes (no outside data) as a BVH "
                                    "file, to render with synth-sequence --bvh.")
    mo.add_argument("--name", default="wave-march-squat", choices=_motion_names(),
                    help="which motion (default wave-march-squat: the sample sequence's)")
    mo.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    mo.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    mo.add_argument("--out", required=True, metavar="FILE.bvh", help="BVH file to write")
    mo.set_defaults(func=cmd_motion)

    m = sub.add_parser("main", help="the main job: depth pair + sequence -> animated rig (.blend, .glb, .fbx) + report",
                       description="Personalize the person from a front/back depth pair, track them through a depth "
                                   "sequence, build the Blender scene (rig, skinned mesh, keyframes, depth points) and "
                                   "save OUT/person.blend, export OUT/person.glb and OUT/person.fbx, and write "
                                   "OUT/report.html. Without inputs it runs on sample_scans/.")
    m.add_argument("--pair", metavar="DIR", help="folder with front.png, back.png, intrinsics.json [truth.json] "
                                                 "(default sample_scans/pair)")
    m.add_argument("--front", metavar="F", help="front depth image instead of --pair")
    m.add_argument("--back", metavar="B", help="back depth image (with --front)")
    m.add_argument("--intrinsics", metavar="J", help="intrinsics JSON (with --front; default: the --camera preset)")
    m.add_argument("--camera", default=None, help=f"camera preset without --intrinsics: {presets} (default: kinect1 "
                                                  f"for depth images, a camera chosen from the cloud for clouds)")
    m.add_argument("--truth", metavar="truth.json", help="the pair's truth, for the report's error numbers")
    m.add_argument("--sequence", metavar="DIR", help="depth sequence to track (default sample_scans/sequence)")
    m.add_argument("--no-track", action="store_true", help="personalize only")
    m.add_argument("--posedb", metavar="FILE.npz", help="pose database (default: the shipped one)")
    m.add_argument("--no-blender", action="store_true", help="skip the Blender scene and the exports")
    m.add_argument("--model", metavar="MODEL.npz", help="model file (default: the shipped model)")
    m.add_argument("--rig", default="cmu_mb", metavar="NAME",
                   help=f"the rig of the Blender scene and its exports: {', '.join(RIG_NAMES)} (default cmu_mb; "
                        f"the motion is retargeted onto it)")
    m.add_argument("--out", default="out", metavar="DIR", help="output folder (default out/)")
    m.set_defaults(func=cmd_main)

    from .batch import add_batch_parser

    add_batch_parser(sub)
    return p


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings (a skipped frame, ...) as one line `warning: ...` on stderr, above any progress bar."""
    from tqdm import tqdm

    tqdm.write(f"warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    import warnings

    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():                 # restores the warning display afterwards
        warnings.showwarning = _show_warning
        try:
            return args.func(args)
        except ScanToRigError as e:
            _log(f"error: {e}")
            return 2
        except KeyboardInterrupt:
            _log("interrupted")
            return 130
