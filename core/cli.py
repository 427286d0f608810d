"""Command line: `python -m core COMMAND [options]`; `python -m core COMMAND --help` for each.

Expected failures (bad input, missing assets) print one line `error: FILE: problem` on stderr and
exit with status 2; progress goes to stderr, results (JSON) to stdout.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .errors import ScanToRigError


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def cmd_build_model(args) -> int:
    from .build_model import build_from_makehuman, build_from_meshes
    from .model import save_model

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


def cmd_info(args) -> int:
    from .model import load_model

    print(json.dumps(load_model(args.model).summary(), indent=2))
    return 0


def cmd_main(args) -> int:
    """The main job. For now: load the shipped body model (building it if absent) and summarise it."""
    from .model import DEFAULT_MODEL, load_model, save_model

    path = Path(args.model) if args.model else DEFAULT_MODEL
    if not path.exists() and args.model is None:
        from .build_model import build_from_makehuman

        _log(f"{path} is missing: building the default model")
        save_model(build_from_makehuman(log=_log), path)
    model = load_model(path)
    s = model.summary()
    _log(f"body model {path}: {s['vertices']} vertices, {s['faces']} faces, {s['components']} shape "
         f"components ({100 * s['explained_variance'][-1]:.2f}% of the corpus variance), "
         f"{len(s['joints'])} bones, {s['dofs']} pose parameters, mean height {s['mean_height_m']:.3f} m")
    print(json.dumps({k: v for k, v in s.items() if k != "dof_layout"}, indent=2))
    return 0


def cmd_synth(args) -> int:
    from .synth import synth_command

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


def _camera(args):
    from .camera import Camera, load_intrinsics

    if args.intrinsics:
        return load_intrinsics(args.intrinsics)
    return Camera.preset(args.camera)


def cmd_personalize(args) -> int:
    from .model import DEFAULT_MODEL, load_model
    from .person import write_person
    from .personalize import personalize_depth, personalize_scan

    model_path = Path(args.model) if args.model else DEFAULT_MODEL
    model = load_model(model_path)
    if not args.scan and not args.front:
        raise ScanToRigError("give --front (and --back) depth images, or --scan FILE")
    bar, progress = _progress_bar("personalize")
    try:
        if args.scan:
            result = personalize_scan(model, args.scan, progress=progress)
            inputs = {"scan": str(args.scan)}
        else:
            camera = _camera(args)
            pixels = (tuple(args.front_pixel) if args.front_pixel else None,
                      tuple(args.back_pixel) if args.back_pixel else None)
            result = personalize_depth(model, args.front, args.back, camera, pixels, progress=progress)
            inputs = {"front": str(args.front), "back": str(args.back) if args.back else None,
                      "intrinsics": str(args.intrinsics) if args.intrinsics else f"preset:{args.camera}"}
    finally:
        bar.close()
    views = {}
    for view, pose in zip(result.views, result.poses):
        views[view.name] = {"pose": pose, "camera_from_model": view.cam_from_model,
                            **{k: v for k, v in result.stats.get(view.name, {}).items()}}
    person, obj = write_person(args.out, model, model_path, result.shape, views, result.stats, inputs)
    _log(f"wrote {person} and {obj}: height {model.height(result.shape):.3f} m, residual median "
         f"{result.stats['residual_median_mm']:.1f} mm, {result.stats['seconds']:.1f} s")
    print(json.dumps({"person": str(person), "rest_mesh": str(obj), "height_m": round(model.height(result.shape), 4),
                      "fit": {k: v for k, v in result.stats.items() if not isinstance(v, dict)}}, indent=2))
    return 0


def cmd_synth_sequence(args) -> int:
    from .sequence import parse_size, synth_sequence_command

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
    from .model import DEFAULT_MODEL, load_model
    from .person import load_person
    from .posedb import load_posedb
    from .sequence import read_sequence
    from .track import track_sequence, write_track

    model_path = Path(args.model) if args.model else DEFAULT_MODEL
    model = load_model(model_path)
    person = load_person(args.person, model, model_path)
    camera = _camera(args) if args.intrinsics else None
    sequence = read_sequence(args.sequence, camera)
    posedb = None if args.no_posedb else load_posedb(args.posedb, model)
    bar, progress = _progress_bar("track")
    try:
        frames, tracker = track_sequence(model, person.shape, sequence, posedb,
                                         tuple(args.pixel) if args.pixel else None, progress)
    finally:
        bar.close()
    if not frames:
        raise ScanToRigError(f"{args.sequence}: no frame could be tracked")
    js, bvh = write_track(args.out, model, person.shape, frames, tracker, sequence.fps,
                          {"sequence": str(args.sequence), "person": str(args.person)})
    secs = sum(f.seconds for f in frames)
    _log(f"wrote {js} and {bvh}: {len(frames)} frames, {len(frames) / secs:.1f} frames/s")
    print(json.dumps({"track": str(js), "bvh": str(bvh), "frames": len(frames),
                      "frames_per_second": round(len(frames) / secs, 2)}))
    return 0


def cmd_build_posedb(args) -> int:
    from .model import load_model
    from .posedb import build_posedb, default_poses, save_posedb

    model = load_model(args.model)
    if not args.bvh:
        db = build_posedb(model, default_poses(model, args.samples, args.seed),
                          {"source": "project", "samples": args.samples, "seed": args.seed})
    else:
        from .bvh import read_bvh
        from .retarget import retarget

        files = []
        for item in args.bvh:
            p = Path(item)
            files += sorted(p.glob("*.bvh")) if p.is_dir() else [p]
        if not files:
            raise ScanToRigError(f"no .bvh files in {', '.join(args.bvh)}")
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

    i = sub.add_parser("info", help="print a model's summary as JSON",
                       description="Print one JSON object describing a model file (default: the shipped model).")
    i.add_argument("model", nargs="?", metavar="MODEL.npz", help="model file (default: the shipped model)")
    i.set_defaults(func=cmd_info)

    sy = sub.add_parser("synth", help="render Kinect-like depth of a held-out synthetic person, with truth",
                        description="Render front/back depth images (16-bit PNG, mm) of a held-out MakeHuman "
                                    "body (never in the model's corpus) with a Kinect-like noise model; "
                                    "writes front.png, back.png, intrinsics.json, truth.json, truth_rest.obj.")
    sy.add_argument("--shape-seed", type=int, required=True, metavar="K", help="held-out body number")
    sy.add_argument("--view", choices=("front", "back", "both"), default="both")
    sy.add_argument("--pose", default="scan", metavar="NAME", help="rest, scan, relaxed or walk (default scan)")
    sy.add_argument("--camera", default="kinect1", help="camera preset: kinect1, kinect2, azure")
    sy.add_argument("--distance", type=float, default=2.5, metavar="M", help="camera distance in metres (default 2.5)")
    sy.add_argument("--noise", default="kinect1", help="kinect1, kinect2 or none (default kinect1)")
    sy.add_argument("--seed", type=int, default=0, help="noise and pose-perturbation seed")
    sy.add_argument("--out", required=True, metavar="DIR")
    sy.set_defaults(func=cmd_synth)

    pe = sub.add_parser("personalize", help="fit a personal body to two depth images or a full scan",
                        description="Estimate the person's shape (and a pose per view) from a front and a back "
                                    "depth image, one view, or a full scan; writes DIR/person.json and DIR/rest.obj.")
    pe.add_argument("--front", metavar="F", help="front depth image (16-bit PNG in mm, .npy or .npz)")
    pe.add_argument("--back", metavar="B", help="back depth image (the person turned around)")
    pe.add_argument("--scan", metavar="FILE", help="full scan instead: mesh (OBJ/PLY/glTF) or point cloud (PLY/PCD/OBJ)")
    pe.add_argument("--intrinsics", metavar="J", help="intrinsics JSON (default: the --camera preset)")
    pe.add_argument("--camera", default="kinect1", help="camera preset when there is no --intrinsics (default kinect1)")
    pe.add_argument("--front-pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the person in the front image")
    pe.add_argument("--back-pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the person in the back image")
    pe.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    pe.add_argument("--out", required=True, metavar="DIR")
    pe.set_defaults(func=cmd_personalize)

    ss = sub.add_parser("synth-sequence", help="render a depth sequence of a person moving as a BVH clip, with truth",
                        description="Retarget a BVH clip onto a held-out body (or a personalized person) and render "
                                    "16-bit PNG depth frames with Kinect-like noise; writes frame_NNNNN.png, "
                                    "intrinsics.json, timestamps.txt and truth.json (joints per frame, camera frame).")
    ss.add_argument("--bvh", required=True, metavar="FILE")
    who = ss.add_mutually_exclusive_group()
    who.add_argument("--shape-seed", type=int, metavar="K", help="held-out body K (default 0)")
    who.add_argument("--person", metavar="person.json", help="a personalized person instead")
    ss.add_argument("--fps", type=float, default=30.0)
    ss.add_argument("--noise", default="kinect1", help="kinect1, kinect2 or none")
    ss.add_argument("--camera", default="kinect1", help="camera preset")
    ss.add_argument("--size", metavar="WxH", help="resample the camera, e.g. 320x240")
    ss.add_argument("--frames", type=int, metavar="N", help="render at most N frames")
    ss.add_argument("--distance", type=float, default=2.8, metavar="M", help="camera distance (default 2.8 m)")
    ss.add_argument("--turn", type=float, default=0.0, metavar="DEG", help="turn the motion's heading (e.g. 90: across the view)")
    ss.add_argument("--seed", type=int, default=0)
    ss.add_argument("--out", required=True, metavar="DIR")
    ss.set_defaults(func=cmd_synth_sequence)

    tr = sub.add_parser("track", help="track a person through a depth sequence (work in progress)",
                        description="Track the personalized person through a depth sequence (folder of 16-bit PNG "
                                    "frames with intrinsics.json, or an .npz stack); writes DIR/track.json and "
                                    "DIR/track.bvh. Work in progress: see the README's status.")
    tr.add_argument("--sequence", required=True, metavar="DIR")
    tr.add_argument("--person", required=True, metavar="person.json")
    tr.add_argument("--posedb", metavar="FILE.npz", help="pose database (default: the shipped one)")
    tr.add_argument("--no-posedb", action="store_true", help="local optimisation only")
    tr.add_argument("--intrinsics", metavar="J", help="intrinsics JSON overriding the sequence's")
    tr.add_argument("--camera", default="kinect1", help=argparse.SUPPRESS)
    tr.add_argument("--pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the person in the first frame")
    tr.add_argument("--model", metavar="M")
    tr.add_argument("--out", required=True, metavar="DIR")
    tr.set_defaults(func=cmd_track)

    pd = sub.add_parser("build-posedb", help="build the tracker's pose database from BVH motion (or the project's own poses)",
                        description="Retarget BVH clips onto the model's skeleton and store their poses with "
                                    "end-effector features; without --bvh, poses the project makes itself.")
    pd.add_argument("--bvh", nargs="*", metavar="DIR_OR_FILE", help="BVH files or folders of them")
    pd.add_argument("--fps", type=float, default=30.0, help="keep poses at about this rate (default 30)")
    pd.add_argument("--samples", type=int, default=3000, help="poses to generate without --bvh (default 3000)")
    pd.add_argument("--seed", type=int, default=0)
    pd.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    pd.add_argument("--out", required=True, metavar="FILE.npz")
    pd.set_defaults(func=cmd_build_posedb)

    m = sub.add_parser("main", help="the main job (what the README's first command runs)",
                       description="Run the main job: load the body model (building it if absent) and summarise it.")
    m.add_argument("--model", metavar="MODEL.npz", help="model file (default: the shipped model)")
    m.set_defaults(func=cmd_main)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScanToRigError as e:
        _log(f"error: {e}")
        return 2
    except KeyboardInterrupt:
        _log("interrupted")
        return 130
