"""Headless batch runs: a personalized, animated rig saved as a .blend (and exported), no UI.

    blender -b --factory-startup --python addon/batch.py -- COMMAND [options]
    python addon/batch.py COMMAND [options]          (where the bpy module is installed)
    python -m addon.batch COMMAND [options]          (the same, from the repository's folder)

Commands:
  personalize --front F [--back B] [--intrinsics J | --camera PRESET] [--front-pixel U V]
              [--back-pixel U V] | --scan FILE
              [--model M] [--rig NAME] [--name NAME] [--no-points] [--person-out DIR]
              [--track SEQ [--posedb FILE | --no-posedb] [--no-backward] [--backward-iterations N]
               [--smooth FRAMES] [--track-out DIR]
               [--frame-start N]]
              --out OUT.blend [--export OUT.glb|OUT.fbx ...] [--engine UNITY|UNREAL|GLTF_WEB [--tpose]]
      runs the add-on's operators synchronously: Personalize (person.json and rest.obj into
      --person-out when given), then Track Sequence on the new rig (track.json and track.bvh
      into --track-out), then Export for each --export.
  build --person person.json [--model M] [--view NAME] [--points-view NAME]
        [--track-json track.json | --bvh FILE] [--frame-start N] [--rig NAME [--follow-joints]]
        [--name NAME]
        --out OUT.blend [--export OUT.glb|OUT.fbx ...] [--engine PRESET [--tpose]]
      builds the scene from results the core already computed (no second fit): the rig of the
      person's shape, posed as in --view (default: the first view, 'front'; 'rest' for the rest
      pose), that view's depth points with --points-view (read again from the depth image named
      in person.json and segmented, no fit), the tracked motion of track.json (or a BVH file's
      motion, retargeted onto the person) as keyframes.

--rig NAME picks the armature (core/body/rigs.py: cmu_mb, game_engine, mixamo, default, rigify;
default cmu_mb, the tracker's skeleton): the tracked motion is retargeted onto any other, and
--export writes that rig. An unknown name is an error listing the choices.

Outputs are written atomically (a temporary file in the same folder, then os.replace): a failed
run leaves no .blend (or export) behind, or the previous one. A bad input prints one line
`error: FILE: problem` on stderr and exits with status 2 (1 for an unexpected failure); a
summary (JSON) goes to stdout.

The script makes the repository importable as the package `scan_to_rig` (the add-on's imports
are relative, as in the installed extension), starts from an empty scene and registers the
add-on; when the Scan to Rig extension is already enabled in this Blender, its registered
operators are used.
"""
from __future__ import annotations

import argparse
import json
import sys
import traceback
from pathlib import Path

PACKAGE = "scan_to_rig"


def _parser() -> argparse.ArgumentParser:
    from ..core.body.rigs import RIG_NAMES

    from ..core.app.argtypes import camera_presets, non_negative, positive_int

    ap = argparse.ArgumentParser(prog="batch.py", description="Scan to Rig headless runs (see the module docstring)")
    sub = ap.add_subparsers(dest="command", required=True)

    def engine_options(p):
        from .engines import PRESETS

        p.add_argument("--engine", default="NONE", type=str.upper, choices=["NONE", *PRESETS],
                       help="engine preset of the exports: " + "; ".join(f"{k}: {v.description}"
                                                                        for k, v in PRESETS.items()))
        p.add_argument("--tpose", action="store_true", help="with --engine UNITY: the T-pose as the rest pose")

    def outputs(p):
        p.add_argument("--out", required=True, help="the .blend file to write")
        p.add_argument("--export", action="append", default=[], metavar="FILE",
                       help="also export the rig to FILE (.glb or .fbx); may be repeated")
        engine_options(p)
        p.add_argument("--name", default="Person", help="name of the rig's collection and objects")
        p.add_argument("--model", default="", help="body model file (default: the shipped one)")
        p.add_argument("--rig", default="cmu_mb", metavar="NAME",
                       help=f"the rig to build: {', '.join(RIG_NAMES)} (default cmu_mb, the tracker's skeleton; "
                            f"the motion is retargeted onto any other)")

    p = sub.add_parser("personalize", help="fit a person and build the rig (optionally track and export)")
    p.add_argument("--front", default="", help="front depth image (16-bit PNG in mm, .npy, .npz)")
    p.add_argument("--back", default="", help="back depth image")
    p.add_argument("--scan", default="", help="a full-body scan file instead of depth images")
    p.add_argument("--intrinsics", default="", help="camera intrinsics JSON")
    p.add_argument("--camera", default="kinect1",
                   help=f"camera preset when no intrinsics are given: {camera_presets()} (default kinect1)")
    p.add_argument("--front-pixel", type=int, nargs=2, metavar=("U", "V"), default=(-1, -1),
                   help="a pixel on the person in the front image")
    p.add_argument("--back-pixel", type=int, nargs=2, metavar=("U", "V"), default=(-1, -1),
                   help="a pixel on the person in the back image")
    p.add_argument("--no-points", action="store_true", help="do not add the depth points")
    p.add_argument("--person-out", default="", help="folder for person.json and rest.obj")
    p.add_argument("--track", default="", metavar="SEQ", help="a depth sequence to track onto the rig")
    p.add_argument("--posedb", default="", help="pose database file (default: the shipped one)")
    p.add_argument("--no-posedb", action="store_true", help="track without the pose database")
    p.add_argument("--no-backward", action="store_true",
                   help="the forward pass alone, as in real time: no backward pass from the later frames")
    p.add_argument("--backward-iterations", type=positive_int, metavar="N",
                   help="ICP iterations per frame of each of the backward pass's two fits (default: the "
                        "panel's Backward Iterations; the forward pass runs 5)")
    p.add_argument("--smooth", type=non_negative, metavar="FRAMES",
                   help="sigma in frames of the temporal smoothing after the backward pass (default: the "
                        "tracker's; 0: not)")
    p.add_argument("--track-out", default="", help="folder for track.json and track.bvh")
    p.add_argument("--frame-start", type=int, default=1, help="frame number of the sequence's first frame")
    outputs(p)

    b = sub.add_parser("build", help="build the rig from person.json (and track.json): no fit")
    b.add_argument("--person", required=True, help="person.json written by personalize")
    b.add_argument("--view", default="", help="the view whose pose the rig takes (default: the first; 'rest')")
    b.add_argument("--points-view", default="", help="add this view's depth points (e.g. front)")
    b.add_argument("--track-json", default="", help="track.json whose motion becomes keyframes")
    b.add_argument("--frame-start", type=int, default=1, help="frame number of the track's first frame")
    b.add_argument("--bvh", default="", metavar="FILE",
                   help="a BVH motion (e.g. CMU motion capture) retargeted onto the rig instead of --track-json")
    b.add_argument("--follow-joints", action="store_true",
                   help="with --rig other than cmu_mb: key bone locations too, so every joint follows the "
                        "tracked skeleton exactly (default: rotations only, as engines retarget)")
    outputs(b)

    e = sub.add_parser("export", help="export the rig of a saved .blend (e.g. for an engine)")
    e.add_argument("--blend", required=True, help="the .blend file holding the rig")
    e.add_argument("--rig", default="", help="the rig's armature (default: the file's only rig)")
    e.add_argument("--export", action="append", required=True, metavar="FILE",
                   help="the file to write (.glb or .fbx); may be repeated")
    engine_options(e)
    return ap


def _op_error(e: RuntimeError) -> str:
    """The message of an operator's ERROR report, as bpy.ops raises it ('Error: ...')."""
    text = str(e).strip()
    return text[len("Error:"):].strip() if text.startswith("Error:") else text


def _check_outputs(args) -> list:
    from ..core.errors import InputError

    if Path(args.out).suffix.lower() != ".blend":
        raise InputError(args.out, "the output file must end in .blend")
    if Path(args.out).is_dir():
        raise InputError(args.out, "is a folder, not a file name")
    return _check_exports(args)


def _check_exports(args) -> list:
    """[(path, format)] of the --export files, checked against the file names and --engine."""
    from .engines import PRESETS
    from .export import export_format
    from ..core.errors import InputError

    engine = PRESETS.get(args.engine)
    if args.tpose and (engine is None or not engine.tpose):
        raise InputError(None, "--tpose is an option of --engine UNITY")
    return [(path, export_format(path, engine.fmt if engine else None)) for path in args.export]


def _fresh_scene():
    """An empty scene with the add-on registered; returns whether we registered it."""
    import bpy

    from .. import addon

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if hasattr(bpy.types, "SCAN_TO_RIG_OT_personalize"):
        return False                         # the installed extension is enabled: use its operators
    addon.register()
    return True


def _run_op(op, **kw) -> None:
    """Run one of our operators; an ERROR report becomes the InputError it describes."""
    from ..core.errors import ScanToRigError

    try:
        result = op(**kw)
    except RuntimeError as e:
        raise ScanToRigError(_op_error(e)) from e
    if result != {"FINISHED"}:
        raise ScanToRigError(f"{op.idname_py()} did not finish ({', '.join(sorted(result))})")


def save_blend(path) -> Path:
    """Save the open file as `path` atomically (a temporary .blend beside it, then os.replace)."""
    import bpy

    from ..core.errors import InputError
    from ..core.io.files import atomic_path

    path = Path(path).resolve()
    with atomic_path(path, suffix=".blend") as tmp:
        tmp.unlink()                         # Blender would keep the empty placeholder as tmp.blend1
        result = bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, copy=True)
        if result != {"FINISHED"} or not tmp.exists():
            raise InputError(path, f"could not save the .blend file ({result})")
    return path


def _exports(arm_name: str, exports: list, args=None) -> list:
    import bpy

    engine = dict(preset=args.engine, tpose=args.tpose) if args is not None else {}
    for path, fmt in exports:
        _run_op(bpy.ops.scan_to_rig.export, filepath=str(Path(path).resolve()), format=fmt, rig=arm_name, **engine)
    return [str(Path(p).resolve()) for p, _ in exports]


def _summary(arm) -> dict:
    from .rig import rig_info

    info = rig_info(arm)
    motion = info.get("motion", {})
    return {"rig": arm.name, "rig_type": info.get("rig", "cmu_mb"),
            "collection": arm.users_collection[0].name, "bones": len(arm.data.bones),
            "motion_frames": int(motion.get("frames", 0)), "action": motion.get("action", "")}


def cmd_personalize(args) -> dict:
    import bpy

    from ..core.errors import InputError

    from ..core.body.rigs import check_rig_name

    check_rig_name(args.rig)
    exports = _check_outputs(args)
    if bool(args.scan) == bool(args.front):
        raise InputError(None, "give --front (and --back) depth images, or --scan FILE")
    before = set(bpy.data.objects.keys())
    kw = dict(name=args.name, model=args.model, output_dir=args.person_out, add_points=not args.no_points)
    if args.scan:
        kw.update(source="SCAN", scan=args.scan)
    else:
        kw.update(source="DEPTH", front=args.front, back=args.back, intrinsics=args.intrinsics,
                  camera=args.camera, front_pixel=tuple(args.front_pixel), back_pixel=tuple(args.back_pixel))
    bpy.context.scene.scan_to_rig.rig = args.rig           # the Rig the operator builds
    _run_op(bpy.ops.scan_to_rig.personalize, **{k: v for k, v in kw.items()})
    from .rig import find_rigs

    arm = next(o for o in find_rigs(bpy.context.scene) if o.name not in before)
    if args.track:
        _run_op(bpy.ops.scan_to_rig.track, sequence=args.track, posedb=args.posedb, use_posedb=not args.no_posedb,
                output_dir=args.track_out, frame_start=args.frame_start, backward=not args.no_backward,
                rig=arm.name, **({} if args.backward_iterations is None
                                 else {"backward_iterations": args.backward_iterations}),
                **({} if args.smooth is None else {"smooth": args.smooth}))
    written = _exports(arm.name, exports, args)
    blend = save_blend(args.out)
    return {"blend": str(blend), "exports": written, **_summary(arm)}


def _view_points(person, person_path: Path, view: str, model_from_cam):
    """The person's depth points of `view` (N, 3) in the model frame: the depth image or point
    cloud named in person.json, segmented again (no fit)."""
    from ..core.io.camera import transform
    from ..core.errors import InputError
    from ..core.fit.segment import segment_person
    from ..core.io.views import find_input, read_view, recorded_view_cameras

    inputs = person.extra.get("inputs", {}) or {}
    if not inputs.get(view):
        raise InputError(person_path, f"names no depth image for the {view!r} view")
    # paths in person.json are as given to personalize: relative ones to its working folder,
    # which is often the person.json's own
    base = [person_path.parent]
    image = str(find_input(inputs[view], *base) or inputs[view])
    cams = recorded_view_cameras(inputs, view, base)
    if cams is None:
        raise InputError(person_path, f"the intrinsics file {inputs.get('intrinsics')} it names is missing")
    # as personalize read it: a depth image, or a point cloud (with the camera it was read with)
    view = read_view(image, cams.depth, cams.cloud)
    seg = segment_person(view.points, view.valid, view.camera, source=image)
    return transform(model_from_cam, seg.points)


def cmd_build(args) -> dict:
    import bpy
    import numpy as np

    from . import animation
    from .jobs import cached_model, read_track_json
    from .rig import build_person_rig
    from ..core.io.camera import invert
    from ..core.errors import InputError
    from ..core.body.model import DEFAULT_MODEL
    from ..core.body.person import load_person, sha256

    from ..core.body.rigs import check_rig_name
    from .rig import apply_rig_motion, apply_rig_track

    check_rig_name(args.rig)
    exports = _check_outputs(args)
    person_path = Path(args.person).resolve()
    if not person_path.is_file():
        raise InputError(person_path, "person file not found")
    recorded = load_person(person_path).model_path          # the model file it was fitted with
    if args.model:
        model_path = Path(args.model)
    elif recorded and Path(recorded).is_file():
        model_path = Path(recorded)
    else:
        model_path = DEFAULT_MODEL
    model = cached_model(model_path)
    person = load_person(person_path, model, model_path)
    views = person.views
    view = args.view or (next(iter(views)) if views else "rest")
    if view == "rest":
        pose = None
    elif view in views:
        pose = views[view]["pose"]
    else:
        raise InputError(person_path, f"has no view {view!r} (views: {', '.join(views) or 'none'}; or 'rest')")
    points = None
    if args.points_view:
        if args.points_view not in views:
            raise InputError(person_path, f"has no view {args.points_view!r} for the points")
        model_from_cam = invert(views[args.points_view]["camera_from_model"])
        points = _view_points(person, person_path, args.points_view, model_from_cam)
    track = read_track_json(Path(args.track_json).resolve(), model) if args.track_json else None
    if args.bvh and args.track_json:
        raise InputError(None, "give --track-json or --bvh, not both")
    bvh = None
    if args.bvh:
        from ..core.body.retarget import retarget
        from ..core.io.bvh import read_bvh

        bvh_path = Path(args.bvh).resolve()
        bvh = retarget(read_bvh(bvh_path), model, person.shape)      # onto the model (cmu_mb) first
    shipped = model_path.resolve() == DEFAULT_MODEL.resolve()
    fit = person.extra.get("fit", {}) or {}
    info = {"model_path": "" if shipped else str(model_path.resolve()), "model_sha256": sha256(model_path),
            "view": view, "inputs": person.extra.get("inputs", {}) or {}, "person_json": str(person_path),
            "fit": {k: v for k, v in fit.items() if isinstance(v, (int, float, str))}}
    built = build_person_rig(model, person.shape, None if pose is None else np.asarray(pose), name=args.name,
                             points=points, info=info, rig_name=args.rig)
    if track is not None:
        if args.rig == "cmu_mb":
            animation.apply_track(built.armature, model, track, bpy.context.scene, start=args.frame_start,
                                  add_points=False)
        else:
            apply_rig_track(built.armature, model, track, bpy.context.scene, start=args.frame_start,
                            add_points=False, follow_joints=args.follow_joints)
    if bvh is not None:
        apply_rig_motion(built.armature, model, bvh.poses, bvh.frame_index / bvh.fps, bvh.fps,
                         {"kind": "bvh", "bvh": str(bvh_path)}, bpy.context.scene, start=args.frame_start,
                         follow_joints=args.follow_joints)
    written = _exports(built.armature.name, exports, args)
    blend = save_blend(args.out)
    return {"blend": str(blend), "exports": written, **_summary(built.armature)}


def cmd_export(args) -> dict:
    import bpy

    from .rig import find_rigs
    from ..core.errors import InputError

    exports = _check_exports(args)
    blend = Path(args.blend).resolve()
    if not blend.is_file():
        raise InputError(blend, "file not found")
    try:
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    except RuntimeError as e:
        raise InputError(blend, f"cannot be opened: {_op_error(e)}") from e
    if not args.rig:
        rigs = find_rigs(bpy.context.scene)
        if len(rigs) != 1:
            raise InputError(blend, f"holds {len(rigs)} personalized rigs: name one with --rig")
    name = args.rig or rigs[0].name
    written = _exports(name, exports, args)
    return {"blend": str(blend), "exports": written, **_summary(bpy.data.objects[name])}


def main(argv=None) -> int:
    from ..core.errors import ScanToRigError

    args = _parser().parse_args(argv)
    registered = False
    try:
        registered = _fresh_scene()
        out = {"personalize": cmd_personalize, "build": cmd_build, "export": cmd_export}[args.command](args)
    except ScanToRigError as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return 2
    except Exception as e:                                  # a bug: say what, with the traceback
        traceback.print_exc()
        print(f"error: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return 1
    finally:
        if registered:
            from .. import addon

            addon.unregister()
    print(json.dumps(out, indent=2))
    return 0


def _bootstrap():
    """Run as a script: import the repository as the package `scan_to_rig` (relative imports as in
    the installed extension) and return this module as part of it."""
    import importlib
    import importlib.util

    here = Path(__file__).resolve()
    root = here.parents[1]
    if sys.path and Path(sys.path[0] or ".").resolve() == here.parent:
        sys.path.pop(0)                      # `python addon/batch.py` put addon/ first on the path
    # (`python -m addon.batch` imported addon/ as a top-level package: harmless, it imports nothing)
    if PACKAGE not in sys.modules:
        spec = importlib.util.spec_from_file_location(PACKAGE, root / "__init__.py",
                                                      submodule_search_locations=[str(root)])
        pkg = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = pkg
        spec.loader.exec_module(pkg)
    return importlib.import_module(f"{PACKAGE}.addon.batch")


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    status = _bootstrap().main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(status)
