"""The main job: from a front/back depth pair and a depth sequence to an animated personalized rig
in Blender, its glTF/FBX exports and a visual report (what `python3 dev.py main` runs).

Steps, each writing under the output folder (default `out/`):
1. personalize the pair            -> person/person.json, person/rest.obj
2. track the sequence              -> track/track.json, track/track.bvh
3. build the Blender scene         -> person.blend, person.glb, person.fbx
   (in a child process, `python -m addon.batch build`, with the bpy module: the core never
   imports bpy)
4. the report                      -> report.html with its PNG pictures, report.json
The defaults are the inputs in sample_scans/ (made by the project itself, see its README); any of
them can be replaced by the user's own.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError, ScanToRigError

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "sample_scans"
BATCH_MODULE = "addon.batch"        # run in the child as `python -m addon.batch` from REPO


@dataclass
class MainInputs:
    """Where the main job reads from and writes to. front/back: depth images; intrinsics: their
    JSON (None: `camera` preset); sequence: a depth-sequence folder or None (no tracking);
    truth: the pair's truth.json for the report (synthetic inputs only) or None."""

    front: Path
    back: Path | None
    intrinsics: Path | None
    camera: str
    sequence: Path | None
    truth: Path | None
    out: Path
    model: Path | None = None
    posedb: Path | None = None
    blender: bool = True
    rig: str = "cmu_mb"       # core/body/rigs.py RIG_NAMES: the rig of the Blender scene
    log: object = field(default=None, repr=False)


def sample_inputs(out: Path, pair: Path | None = None, sequence: Path | None = None) -> MainInputs:
    """The main job's inputs from a pair folder (front.png, back.png, intrinsics.json, optional
    truth.json; default sample_scans/pair) and a sequence folder (default sample_scans/sequence)."""
    pair = Path(pair) if pair else SAMPLES / "pair"
    seq = Path(sequence) if sequence else SAMPLES / "sequence"
    for f in ("front.png", "back.png", "intrinsics.json"):
        if not (pair / f).is_file():
            raise InputError(pair, f"has no {f} (a pair folder holds front.png, back.png and intrinsics.json)")
    truth = pair / "truth.json"
    return MainInputs(front=pair / "front.png", back=pair / "back.png", intrinsics=pair / "intrinsics.json",
                      camera="kinect1", sequence=seq, truth=truth if truth.is_file() else None, out=Path(out))


def blender_available() -> bool:
    """True when the bpy module can be imported by this Python (checked without importing it)."""
    return importlib.util.find_spec("bpy") is not None


def _step(progress_factory, desc: str, job, *args):
    """Run job(*args, progress=...) with the progress bar of `progress_factory(desc)`, if any."""
    bar, progress = progress_factory(desc) if progress_factory else (None, None)
    try:
        return job(*args, progress=progress)
    finally:
        if bar is not None:
            bar.close()


def run_main(inp: MainInputs, progress_factory=None) -> dict:
    """Run every step; returns a summary {step: paths and headline numbers}. progress_factory(desc)
    -> (bar, progress callback) gives each long step its progress bar (None: silent)."""
    from .pipeline import PersonalizeRequest, TrackRequest, personalize_job, track_job

    log = inp.log or (lambda msg: None)
    out = inp.out
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"out": str(out)}
    t_all = time.perf_counter()

    # 1. personalization
    fit = _step(progress_factory, "personalize", personalize_job,
                PersonalizeRequest(front=inp.front, back=inp.back, intrinsics=inp.intrinsics, camera=inp.camera,
                                   model=inp.model, out=out / "person"))
    person_json = fit.person_json
    summary["personalize"] = {"person": str(person_json), "rest_mesh": str(fit.rest_obj),
                              "height_m": fit.height_m, "seconds": round(fit.seconds, 2),
                              "residual_median_mm": round(fit.residual_median_mm, 2)}
    log(f"personalized: {person_json} (height {fit.height_m:.3f} m, {fit.seconds:.1f} s)")
    quality = fit.person.quality or {}
    summary["personalize"]["verdict"] = quality.get("verdict")
    for message in quality.get("warnings", []):
        log(f"warning: {message}")

    # 2. tracking
    track_json = None
    if inp.sequence is not None:
        tracked = _step(progress_factory, "track", track_job,
                        TrackRequest(sequence=inp.sequence, person=person_json, posedb=inp.posedb, model=inp.model,
                                     out=out / "track"))
        track_json = tracked.track_json
        n = len(tracked.frames)
        # frames_per_second is the forward pass's (what would run live); the backward pass is offline
        summary["track"] = {"track": str(track_json), "bvh": str(tracked.track_bvh), "frames": n,
                            "skipped": len(tracked.skipped), "frames_per_second": tracked.frames_per_second,
                            "frames_revised": tracked.frames_revised,
                            "backward_seconds": round(tracked.backward_seconds, 3)}
        log(f"tracked: {track_json} ({n} frames, {tracked.frames_per_second:.1f} frames/s in the forward pass; "
            f"the backward pass revised {tracked.frames_revised} in {tracked.backward_seconds:.1f} s)")

    # 3. Blender scene and exports
    if inp.blender:
        summary["blender"] = build_blender_scene(out, person_json, track_json, log, rig=inp.rig)
    else:
        summary["blender"] = {"skipped": "not asked for (--no-blender)"}

    # 4. report
    from .report import write_report

    rep = write_report(out, person_json, model=fit.model, truth=inp.truth, track=track_json,
                       sequence=inp.sequence if track_json else None)
    n = rep["numbers"]
    summary["report"] = {"html": str(rep["html"]), "numbers": str(rep["json"]), "seconds": round(rep["seconds"], 2)}
    headline = {"height_m": n.get("height_m"), "fit_seconds": n.get("fit", {}).get("seconds"),
                "fit_residual_median_mm": n.get("fit", {}).get("residual_median_mm")}
    if "shape_vs_truth" in n:
        headline["shape_error_mm"] = n["shape_vs_truth"].get("vertex_mean_mm")
    if "tracking" in n:
        headline["tracking_frames_per_second"] = n["tracking"].get("frames_per_second")
        headline["tracking_backward_seconds"] = (n["tracking"].get("backward_pass") or {}).get("seconds")
        if "joint_error_mm" in n["tracking"]:
            headline["tracking_joint_error_mm"] = n["tracking"]["joint_error_mm"].get("mean")
    summary["headline"] = headline
    summary["seconds"] = round(time.perf_counter() - t_all, 1)
    return summary


def build_blender_scene(out: Path, person_json: Path, track_json: Path | None, log,
                        rig: str = "cmu_mb") -> dict:
    """Run the add-on's headless `build` (`python -m addon.batch`) in a child Python that has the
    bpy module: person.blend with the rig `rig` (core/body/rigs.py), skinned mesh, depth points and
    keyframes, plus person.glb and person.fbx."""
    if not blender_available():
        raise ScanToRigError("the bpy module (Blender as a Python module) is not installed in this Python; "
                             "run the main job with the project's environment (python3 dev.py main), "
                             "or pass --no-blender")
    blend, glb, fbx = out / "person.blend", out / "person.glb", out / "person.fbx"
    cmd = [sys.executable, "-m", BATCH_MODULE, "build", "--person", str(person_json), "--out", str(blend),
           "--export", str(glb), "--export", str(fbx), "--points-view", "front", "--rig", rig]
    if track_json is not None:
        cmd += ["--track-json", str(track_json)]
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise ScanToRigError(f"{BATCH_MODULE}: building the Blender scene failed:\n  " + "\n  ".join(tail))
    log(f"Blender scene: {blend}, {glb}, {fbx} ({time.perf_counter() - t0:.1f} s)")
    return {"blend": str(blend), "glb": str(glb), "fbx": str(fbx), "seconds": round(time.perf_counter() - t0, 1)}
