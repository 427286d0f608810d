"""Blender side: building the personalized rig (goal < 1.5 s), one shape-slider update on the full
mesh (goal < 30 ms), writing a 3000-frame x 31-bone motion as keyframes (goal < 0.5 s) and
exporting the animated rig as GLB / FBX (with the re-imported joints checked), with baselines
measured in the same process; and the add-on's tracking speed on the sample sequence with the
compiled (numba) and the numpy kernels (`--only tracking`). Needs the `bpy` module.

    PYTHONPATH=. .venv/bin/python bench/bench_blender.py [--runs 7] [--only tracking]
                                                         [--baseline-rev REV]

`--baseline-rev` adds the numpy kernels of an earlier commit (core/track/kernels_numpy.py at REV)
to the tracking table, run in the same process.

Prints Markdown tables of medians (and min/max) over the runs. Timings are wall-clock on one
pinned CPU; on a shared machine compare rows with each other, not across runs.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import statistics
import sys
import time
from pathlib import Path

from common import REPO, f1, pin_one_cpu, table, yes

import numpy as np  # noqa: E402  (after common: thread pinning)


def repo_module(name: str):
    """`scan_to_rig.<name>`: the repository imported as the package Blender installs, so the add-on's
    relative imports resolve as in the extension."""
    if "scan_to_rig" not in sys.modules:
        spec = importlib.util.spec_from_file_location("scan_to_rig", REPO / "__init__.py",
                                                      submodule_search_locations=[str(REPO)])
        pkg = importlib.util.module_from_spec(spec)
        sys.modules["scan_to_rig"] = pkg
        spec.loader.exec_module(pkg)
    return importlib.import_module(f"scan_to_rig.{name}")


def timed(fn, runs: int, setup=None) -> list[float]:
    """Wall-clock seconds of fn() over `runs` runs (setup() before each, not timed)."""
    out = []
    for _ in range(runs):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def row(label, secs, goal_ms=None, note=""):
    ms = [1000 * s for s in secs]
    med = statistics.median(ms)
    return [label, f1(med, 2), f1(min(ms), 2), f1(max(ms), 2),
            "-" if goal_ms is None else f"{goal_ms:g} ms: {yes(med < goal_ms)}", note]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--only", choices=["tracking"], help="only this section")
    ap.add_argument("--baseline-rev", metavar="REV", help="also the numpy kernels of this git commit (tracking)")
    args = ap.parse_args(argv)
    pinned = pin_one_cpu()
    if args.only == "tracking":
        print(f"# Blender benchmark, tracking only: {pinned}; {args.runs} runs\n")
        tracking(args)
        return 0

    import bpy

    addon = repo_module("addon")
    rig = repo_module("addon.rig")
    shape = repo_module("addon.shape")
    posing = repo_module("addon.posing")
    model = repo_module("addon.jobs").cached_model()
    addon.register()
    rng = np.random.default_rng(0)
    sigma = np.sqrt(model.variances)
    phi = rng.normal(0, 1, model.n_components) * sigma
    pose = model.zero_pose()
    pose[3:] = np.clip(rng.normal(0, 0.3, len(pose) - 3), model.dofs.lower, model.dofs.upper)
    points = rng.normal(size=(40000, 3))
    print(f"# Blender benchmark: bpy {bpy.app.version_string}, {model.n_vertices} vertices, "
          f"{model.n_bones} bones, {model.n_components} shape components; {pinned}; {args.runs} runs\n")

    def fresh():
        bpy.ops.wm.read_factory_settings(use_empty=True)

    # --- building -----------------------------------------------------------------------------
    build = timed(lambda: rig.build_person_rig(model, phi, pose, name="Bench", points=points), args.runs, fresh)
    fresh()
    body_obj = rig.build_person_rig(model, phi, pose, name="Bench").mesh

    def groups_per_entry():
        body_obj.vertex_groups.clear()
        rig.skin_vertex_groups(body_obj, model)

    def groups_by_weight():
        # the alternative: one VertexGroup.add per distinct weight of a bone
        body_obj.vertex_groups.clear()
        W = model.weights.tocsc()
        for b, name in enumerate(model.bone_names):
            g = body_obj.vertex_groups.new(name=name)
            rows = W.indices[W.indptr[b]:W.indptr[b + 1]]
            vals = W.data[W.indptr[b]:W.indptr[b + 1]].astype(np.float32)
            u, inv = np.unique(vals, return_inverse=True)
            order = np.argsort(inv, kind="stable")
            bounds = np.searchsorted(inv[order], np.arange(len(u) + 1))
            for j in range(len(u)):
                g.add(rows[order[bounds[j]:bounds[j + 1]]].tolist(), float(u[j]), "REPLACE")

    vg_entry = timed(groups_per_entry, args.runs)
    vg_weight = timed(groups_by_weight, args.runs)
    mesh_only = timed(lambda: rig.body_mesh(model, phi, "m"), args.runs)
    print("## Building the rig\n")
    print(table(["step", "median ms", "min", "max", "goal", "note"], [
        row("build_person_rig (armature, mesh, 31 groups, 40k points, pose)", build, 1500),
        row("  of which: body mesh (verts, quads, UVs, smooth)", mesh_only),
        row("  of which: vertex groups, one add() per weight entry (used)", vg_entry),
        row("  alternative: vertex groups, one add() per distinct weight", vg_weight),
    ]))

    # --- shape sliders --------------------------------------------------------------------------
    fresh()
    built = rig.build_person_rig(model, phi, pose, name="Bench")
    arm, body = built.armature, built.mesh
    sliders = arm.scan_to_rig_shape
    deps = bpy.context.evaluated_depsgraph_get()
    k = [0]

    def move_slider():
        k[0] += 1
        sliders[k[0] % model.n_components].value = float(rng.normal())

    def move_slider_and_evaluate():
        move_slider()
        deps.update()          # what the viewport does next: evaluate the Armature modifier

    def apply_mesh_only():
        shape.apply_shape(arm, phi + rng.normal(0, 0.3, len(phi)) * sigma, model, bones=False)

    def bones_only():
        with rig.edit_bones_of(arm) as ebs:
            rig.write_rest_bones(ebs, posing.rest_bones(model, phi))

    me = body.data

    def per_vertex_loop():
        # baseline: the same mesh update written vertex by vertex from Python
        rest = model.rest_vertices(phi + rng.normal(0, 0.3, len(phi)) * sigma)
        verts = me.vertices
        for i, p in enumerate(rest.tolist()):
            verts[i].co = p
        me.update()

    def rebuild():
        # baseline: throw the rig away and build it again with the new shape
        nonlocal built
        rig.remove_ids([built.collection, built.armature, built.armature.data, built.mesh, built.mesh.data])
        built = rig.build_person_rig(model, phi + rng.normal(0, 0.3, len(phi)) * sigma, pose, name="Bench")

    slider = timed(move_slider, args.runs * 3)
    slider_eval = timed(move_slider_and_evaluate, args.runs * 3)
    # the timed updates did the right thing: Blender's posed mesh is the core's for the new shape
    ev = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    em = ev.to_mesh()
    co = np.empty(3 * len(em.vertices), np.float32)
    em.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    check_mm = 1000 * np.abs(co.reshape(-1, 3) - model.pose(shape.get_shape(arm), pose).vertices).max()
    mesh_upd = timed(apply_mesh_only, args.runs * 3)
    bones_upd = timed(bones_only, args.runs * 3)
    loop = timed(per_vertex_loop, max(3, args.runs // 2))
    rebuilt = timed(rebuild, max(3, args.runs // 2))
    print("\n## One shape-slider update (full mesh)\n")
    print(table(["update", "median ms", "min", "max", "goal", "note"], [
        row("slider set -> callback (mesh + bones)", slider, 30, "what a user's drag step costs in Python"),
        row("slider set + depsgraph evaluation", slider_eval, 30, "incl. the posed mesh (Armature modifier)"),
        row("  mesh vertices only (foreach_set + update)", mesh_upd),
        row("  bones only (Edit-mode round trip)", bones_upd),
        row("baseline: per-vertex Python loop (mesh only)", loop),
        row("baseline: rebuild the rig from scratch", rebuilt),
    ]))
    print(f"\nAfter the slider updates, Blender's posed mesh vs the core's: max {check_mm:.4f} mm")

    # --- posing conversion for the keyframe writer --------------------------------------------------
    poses = np.tile(pose, (3000, 1))
    poses[:, 3:] += rng.normal(0, 0.05, poses[:, 3:].shape)
    conv = timed(lambda: posing.pose_channels(model, poses), args.runs)
    print("\n## Pose conversion (numpy)\n")
    print(table(["step", "median ms", "min", "max", "goal", "note"], [
        row("pose_channels, 3000 poses x 31 bones", conv),
    ]))
    keyframes_and_export(args, model, phi, rng, rig, posing)
    addon.unregister()
    tracking(args)
    return 0


def baseline_kernels(rev: str):
    """`NumpyKernels` of core/track/kernels_numpy.py at git commit `rev`, imported as a sibling of
    today's module (its relative imports resolve the same way)."""
    import subprocess
    import tempfile

    text = subprocess.run(["git", "show", f"{rev}:core/track/kernels_numpy.py"], cwd=REPO, check=True,
                          capture_output=True, text=True).stdout
    repo_module("core.track.kernels_numpy")
    path = Path(tempfile.mkdtemp()) / "kernels_numpy_baseline.py"
    path.write_text(text)
    name = "scan_to_rig.core.track.kernels_numpy_baseline"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod.NumpyKernels


def tracking(args) -> None:
    """Forward pass over sample_scans/sequence (121 frames, 320x240) through the add-on's job
    (addon/jobs.py run_track, what the Track operator runs), once per backend per round, the
    backends alternating so that a change in the machine's load hits them alike: the compiled
    kernels (numba, as bundled in the extension), the numpy kernels (the fallback when numba
    cannot be imported) and, with --baseline-rev, an earlier commit's numpy kernels. The person is
    the sample's true shape (sample_scans/pair/truth.json). Also the largest joint difference of
    each backend's poses from the compiled kernels' (mm)."""
    import json

    import bpy  # noqa: F401  (the add-on's job runs where Blender's module is loaded)

    jobs = repo_module("addon.jobs")
    pipeline = repo_module("core.app.pipeline")
    knb = repo_module("core.track.kernels_numba")
    ft = repo_module("core.track.frame_tracker")
    model = jobs.cached_model()
    shape = np.array(json.loads((REPO / "sample_scans" / "pair" / "truth.json").read_text())["shape"])
    request = jobs.TrackRequest(sequence=REPO / "sample_scans" / "sequence", backward=False)
    prepared = jobs.prepare_track(request, model, shape)
    # name -> None (today's kernels) or an earlier commit's NumpyKernels; "command line": the
    # compiled kernels through core.app.pipeline.track_job, what `python -m core track` runs
    backends = {"numba": None, "command line": None, "numpy": None}
    if args.baseline_rev:
        backends[f"baseline {args.baseline_rev}"] = baseline_kernels(args.baseline_rev)
    if not knb.AVAILABLE:
        del backends["numba"], backends["command line"]
    available, select = knb.AVAILABLE, ft.select_kernels

    def run(name):
        knb.AVAILABLE = available and name in ("numba", "command line")
        cls = backends[name]
        ft.select_kernels = select if cls is None else (lambda backend="auto": cls())
        try:
            return pipeline.track_job(prepared) if name == "command line" else jobs.run_track(prepared)
        finally:
            knb.AVAILABLE, ft.select_kernels = available, select

    for name in backends:               # numba's compilation (or cache load), the first look-ups
        run(name)
    fps = {name: [] for name in backends}
    poses = {}
    for _ in range(args.runs):
        for name in backends:
            result = run(name)
            fps[name].append(result.frames_per_second)
            poses[name] = result.poses
    ref = poses.get("numba", poses["numpy"])
    joints = lambda p: np.array([model.posed_joints(shape, q) for q in p])  # noqa: E731
    ref_j = joints(ref)
    rows = []
    labels = {"numba": "add-on, numba kernels", "command line": "command line's job, numba kernels",
              "numpy": "add-on, numpy kernels (the fallback)"}
    goals = {"numba": "≥ 60 (issue 21); ≥ 0.8x the command line (issue 23)", "numpy": "≥ 30 (issue 21)"}
    for name in backends:
        med = statistics.median(fps[name])
        dmm = 1000 * float(np.linalg.norm(joints(poses[name]) - ref_j, axis=-1).max())
        # each round's ratio, then their median: the load changes between rounds, less within one
        paired = statistics.median(a / b for a, b in zip(fps[name], fps["numpy"]))
        rows.append([labels.get(name, f"add-on, numpy kernels of {name.split()[-1]}"), f1(med),
                     f1(min(fps[name])), f1(max(fps[name])), f"{paired:.2f}", goals.get(name, "-"),
                     f"{dmm:.2e}"])
    print("\n## Tracking the sample sequence in the add-on (forward pass, 121 frames, 320x240)\n")
    print(table(["run", "median frames/s", "min", "max", "vs numpy, paired median", "goal",
                 "joints vs numba, max mm"], rows))
    if "command line" in fps:
        ratio = statistics.median(a / b for a, b in zip(fps["numba"], fps["command line"]))
        print(f"\nThe add-on's speed over the command line's (numba, paired median): {ratio:.2f} "
              f"(goal >= 0.8, issue 23)")


def smooth_motion(model, rng, n: int, every: int = 30) -> np.ndarray:
    """A motion (n, 3 + D): random key poses within the joint limits every `every` frames, linearly
    blended, the root wandering about."""
    lo, hi = model.dofs.lower, model.dofs.upper
    k = n // every + 2
    keys = np.clip(rng.normal(0, 0.3, (k, len(lo))), lo, hi)
    keys = np.concatenate([np.cumsum(rng.normal(0, 0.1, (k, 3)), axis=0), keys], axis=1)
    t = np.arange(n) / every
    i = np.floor(t).astype(int)
    w = (t - i)[:, None]
    return (1 - w) * keys[i] + w * keys[i + 1]


def keyframes_and_export(args, model, phi, rng, rig, posing):
    """Writing a motion as keyframes (3000 frames x 31 bones, goal < 0.5 s) against a keyframe_insert
    loop over fewer frames (extrapolated), and exporting the animated rig as GLB and FBX, with the
    re-imported joints checked against the core."""
    import tempfile
    from pathlib import Path

    import bpy

    animation = repo_module("addon.animation")
    export = repo_module("addon.export")
    F, fps = 3000, 30.0
    poses = smooth_motion(model, rng, F)
    times = np.arange(F) / fps

    def fresh_rig():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        return rig.build_person_rig(model, phi, None, name="Bench").armature

    arms = []
    bulk = timed(lambda: animation.apply_motion(arms[-1], model, poses, times, fps), args.runs,
                 lambda: arms.append(fresh_rig()))
    arm = arms[-1]
    sc = bpy.context.scene
    err = 0.0
    for f in (1, 1500, 3000):
        sc.frame_set(f)
        heads = np.array([pb.head for pb in arm.pose.bones])
        err = max(err, 1000 * np.abs(heads - model.posed_joints(phi, poses[f - 1])).max())
    conv = timed(lambda: animation.motion_curves(model, poses), args.runs)

    n_loop = 100
    root = posing.root_index(model)

    def insert_loop(a):
        # baseline: set the pose bones frame by frame and keyframe_insert every channel
        ch = posing.pose_channels(model, poses[:n_loop])
        pbs = a.pose.bones
        for i in range(n_loop):
            for b, pb in enumerate(pbs):
                if b == root:
                    pb.location = ch.location[i]
                    pb.rotation_quaternion = ch.quaternion[i]
                    pb.keyframe_insert("location", frame=i + 1)
                    pb.keyframe_insert("rotation_quaternion", frame=i + 1)
                else:
                    pb.rotation_euler = ch.euler[i, b]
                    pb.keyframe_insert("rotation_euler", frame=i + 1)

    loop = []
    for _ in range(max(2, args.runs // 3)):
        a = fresh_rig()
        t0 = time.perf_counter()
        insert_loop(a)
        loop.append(time.perf_counter() - t0)
    scale = F / n_loop
    print("\n## Keyframes: a motion of 3000 frames x 31 bones (97 F-curves)\n")
    print(table(["step", "median ms", "min", "max", "goal", "note"], [
        row("apply_motion: one Action, keyframe_points.add + foreach_set", bulk, 500,
            f"joints vs core after it: max {err:.4f} mm"),
        row("  of which: pose vectors -> curve values (numpy)", conv),
        row(f"baseline: keyframe_insert loop, {n_loop} frames x {scale:.0f} (extrapolated)",
            [t * scale for t in loop], None, f"measured {1000 * statistics.median(loop):.0f} ms for {n_loop} frames; "
            "a lower bound (inserting gets slower as curves grow)"),
    ]))

    # --- export -------------------------------------------------------------------------------
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (300, 3000):
            bpy.ops.wm.read_factory_settings(use_empty=True)
            a = rig.build_person_rig(model, phi, None, name="Bench").armature
            animation.apply_motion(a, model, poses[:n], times[:n], fps)
            for fmt in ("GLB", "FBX"):
                path = Path(tmp) / f"bench{n}.{fmt.lower()}"
                secs = timed(lambda: export.export_rig(a, path, fmt), 1 if n > 300 else max(1, args.runs // 3))
                rows.append((fmt, n, secs, path))
        out = []
        for fmt, n, secs, path in rows:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            bpy.context.scene.render.fps = int(fps)
            t0 = time.perf_counter()
            if fmt == "GLB":
                bpy.ops.import_scene.gltf(filepath=str(path), merge_vertices=True)
            else:
                bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0)
            t_import = time.perf_counter() - t0
            a = next(o for o in bpy.data.objects if o.type == "ARMATURE")
            e = 0.0
            for f in (1, n // 2, n):
                bpy.context.scene.frame_set(f)
                M = np.array(a.matrix_world)
                heads = np.array([a.pose.bones[b].head for b in model.bone_names]) @ M[:3, :3].T + M[:3, 3]
                e = max(e, 1000 * np.abs(heads - model.posed_joints(phi, poses[f - 1])).max())
            out.append(row(f"export {fmt}, {n} frames", secs, None,
                           f"{path.stat().st_size / 1e6:.1f} MB; re-import {t_import:.1f} s, joints max {e:.4f} mm"))
    print("\n## Export of the animated rig (armature + 13380-vertex skinned mesh)\n")
    print(table(["step", "median ms", "min", "max", "goal", "note"], out))


if __name__ == "__main__":
    sys.exit(main())
