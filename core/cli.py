"""Command line: `python -m core COMMAND [options]`; `python -m core COMMAND --help` for each.

Expected failures (bad input, missing assets) print one line `error: FILE: problem` on stderr and
exit with status 2; progress goes to stderr, results (JSON) to stdout.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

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
