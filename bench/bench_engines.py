"""Engine presets and retargeting onto another armature: export time of each preset beside the
generic GLB / FBX exports with the re-imported joints checked, and retargeting a 3000-frame motion
onto a Mixamo-named armature (addon/retarget_user.py, bulk) against the per-frame way (frame_set,
pose bone matrices, keyframe_insert per bone) on 60 frames, in the same process. Needs `bpy`.

    PYTHONPATH=. .venv/bin/python bench/bench_engines.py [--runs 3]

Prints Markdown tables of medians (and min/max) over the runs. Wall-clock on one pinned CPU; on
a shared machine the times are upper bounds: compare rows with each other, not across runs.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from bench_blender import repo_module, smooth_motion, timed
from common import f1, pin_one_cpu, table

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    pinned = pin_one_cpu()

    import bpy

    addon = repo_module("addon")
    rig = repo_module("addon.rig")
    animation = repo_module("addon.animation")
    export = repo_module("addon.export")
    engines = repo_module("addon.engines")
    retarget_user = repo_module("addon.retarget_user")
    bonemap = repo_module("core.body.bonemap")
    model = repo_module("addon.jobs").cached_model()
    addon.register()
    rng = np.random.default_rng(0)
    phi = rng.normal(0, 1, model.n_components) * np.sqrt(model.variances)
    print(f"# Engines benchmark: bpy {bpy.app.version_string}; {pinned}; {args.runs} runs\n")

    def scene(n):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        built = rig.build_person_rig(model, phi, None, name="Bench")
        poses = smooth_motion(model, rng, n)
        animation.apply_motion(built.armature, model, poses, np.arange(n) / 30.0, 30.0)
        return built.armature, poses

    # --- exports ---------------------------------------------------------------------------------
    n = 120
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for key, suffix, tpose in [(None, ".glb", False), (None, ".fbx", False), ("GLTF_WEB", ".glb", False),
                                   ("UNITY", ".fbx", False), ("UNITY", ".fbx", True), ("UNREAL", ".fbx", False)]:
            arm, poses = scene(n)
            path = Path(d) / f"{key or 'generic'}{suffix}"
            secs = timed(lambda: export.export_rig(arm, path, None, bpy.context, key, tpose), args.runs)
            size = path.stat().st_size / 1e6
            bpy.ops.wm.read_factory_settings(use_empty=True)
            bpy.context.scene.render.fps = 30        # glTF keeps seconds: import at the motion's rate
            if suffix == ".glb":
                bpy.ops.import_scene.gltf(filepath=str(path))
            else:
                bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0)
            imported = next(o for o in bpy.data.objects if o.type == "ARMATURE")
            err = 0.0
            for f in (1, n // 2, n):
                bpy.context.scene.frame_set(f)
                M = np.array(imported.matrix_world)
                heads = np.array([imported.pose.bones[b].head for b in model.bone_names]) @ M[:3, :3].T + M[:3, 3]
                err = max(err, 1000 * np.abs(heads - model.posed_joints(phi, poses[f - 1])).max())
            ms = [1000 * s for s in secs]
            label = (engines.PRESETS[key].label + (", T-pose rest" if tpose else "")) if key else \
                f"generic {suffix[1:].upper()}"
            rows.append([label, f1(statistics.median(ms)), f1(min(ms)), f1(max(ms)), f"{size:.2f}", f"{err:.4f}"])
    print(f"## Export of the rig with a {n}-frame motion\n")
    print(table(["export", "median ms", "min", "max", "MB", "re-imported joints, max mm"], rows))

    # --- retargeting -------------------------------------------------------------------------------
    def mixamo_copy(arm):
        """A copy of our armature with its bones renamed as Mixamo's (the unmatched ones keep ours)."""
        names = {o: f"mixamorig:{t}" for o, t in bonemap.native_names("mixamo").items()}
        obj = bpy.data.objects.new("Mixamo", arm.data.copy())
        bpy.context.scene.collection.objects.link(obj)
        for b in obj.data.bones:
            b.name = names.get(b.name, b.name)
        bpy.context.view_layer.update()              # the new object's pose bones
        return obj

    F = 3000
    arm, _ = scene(F)
    target = mixamo_copy(arm)
    _, pairs = retarget_user.detect_map(arm, target)
    bulk = timed(lambda: retarget_user.retarget_onto(arm, target, pairs), args.runs)

    def per_frame(frames=60):
        # baseline: the usual script: for each frame, evaluate our rig, copy each mapped bone's
        # world matrix onto theirs, key it
        sc = bpy.context.scene
        for f in range(1, frames + 1):
            sc.frame_set(f)
            for ours, theirs in pairs.items():
                pb = target.pose.bones[theirs]
                pb.matrix = arm.pose.bones[ours].matrix
                bpy.context.view_layer.update()
                pb.keyframe_insert("rotation_quaternion", frame=f)
            target.pose.bones[pairs["Hips"]].keyframe_insert("location", frame=f)

    base = timed(per_frame, max(1, args.runs // 2))
    b_ms = statistics.median(bulk) * 1000 / F
    p_ms = statistics.median(base) * 1000 / 60
    print(f"\n## Retargeting onto a Mixamo-named armature ({len(pairs)} bones mapped)\n")
    print(table(["method", "frames", "median s", "ms per frame", "ratio"], [
        ["retarget_onto (bulk, numpy)", F, f1(statistics.median(bulk), 3), f"{b_ms:.3f}", "1"],
        ["baseline: per frame, matrix + keyframe_insert", 60, f1(statistics.median(base), 3), f"{p_ms:.3f}",
         f"{p_ms / b_ms:.0f}x slower"],
    ]))
    addon.unregister()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
