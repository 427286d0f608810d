"""UI: operators. `ScanToRigOperator` is the base mixin: it runs the operator's work, turns any
exception into an error report and removes every datablock the failed run created, so a failure
leaves the scene as it was. The work itself is in the services (rig.py, shape.py, jobs.py)."""
from __future__ import annotations

import os
import sys
import traceback

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, IntVectorProperty, StringProperty

from . import animation, engines, export, rig, shape, tracker_kernels
from .jobs import (BackgroundJob, Cancelled, PersonalizeRequest, TrackRequest, prepare_track, run_personalize,
                   run_track)
from .props import CAMERA_ITEMS, EXPORT_ITEMS, SOURCE_ITEMS
from ..core.errors import InputError, ScanToRigError
from ..core.body.model import DEFAULT_MODEL

# The interactive fit running in a worker thread (at most one at a time).
_RUNNING: list = []

# Datablock kinds an operator of ours may create; on failure the new ones are removed.
_WATCHED = ("objects", "meshes", "armatures", "collections", "actions", "materials", "images")


def _snapshot() -> dict:
    return {kind: {i.as_pointer() for i in getattr(bpy.data, kind)} for kind in _WATCHED}


def _remove_new(before: dict) -> None:
    new = [i for kind in _WATCHED for i in getattr(bpy.data, kind) if i.as_pointer() not in before[kind]]
    if new:
        bpy.data.batch_remove(new)


class ScanToRigOperator:
    """Mixin for our operators: subclasses implement `run(context)` returning a set like
    {'FINISHED'}; `execute` calls it through `guarded`."""

    def guarded(self, context, fn, *args):
        before = _snapshot()
        try:
            return fn(context, *args)
        except (Cancelled, KeyboardInterrupt):
            _remove_new(before)
            self.report({"WARNING"}, f"{self.bl_label}: cancelled")
            return {"CANCELLED"}
        except ScanToRigError as e:
            _remove_new(before)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        except Exception as e:                   # a bug or an unexpected state: say what, keep going
            _remove_new(before)
            traceback.print_exc()
            self.report({"ERROR"}, f"{self.bl_label} failed: {type(e).__name__}: {e}")
            return {"CANCELLED"}

    def execute(self, context):
        return self.guarded(context, self.run)


def _abspath(p: str) -> str:
    return os.path.normpath(bpy.path.abspath(p)) if p else ""


def _mesh_points(obj, context) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) and triangles (F, 3) of a mesh object, modifiers applied."""
    deps = context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    me = ev.to_mesh()
    try:
        co = np.empty(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", co)
        me.calc_loop_triangles()
        tris = np.empty(3 * len(me.loop_triangles), np.int32)
        me.loop_triangles.foreach_get("vertices", tris)
    finally:
        ev.to_mesh_clear()
    M = np.array(obj.matrix_world, dtype=np.float64)
    pts = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    return pts, tris.reshape(-1, 3)


def _pixel(value):
    """(u, v) of an IntVectorProperty, or None for the (-1, -1) "not given"."""
    u, v = (int(x) for x in value)
    return None if u < 0 or v < 0 else (u, v)


def _console(label: str):
    """A progress callback printing `label: NN% message` lines on stderr (background mode)."""

    def progress(fraction: float, message: str) -> bool:
        print(f"{label}: {100 * fraction:3.0f}% {message}", file=sys.stderr, flush=True)
        return False

    return progress


_console_progress = _console("personalize")


def active_rig(context, name: str = ""):
    """The personalized rig to work on: the object `name` (any of the rig's objects) when given,
    else the active object's rig, else the scene's only rig; InputError otherwise."""
    if name:
        obj = bpy.data.objects.get(name)
        arm = rig.rig_armature(obj) if obj is not None else None
        if arm is None:
            raise InputError(None, f"no personalized rig named {name!r}")
        return arm
    arm = rig.rig_armature(context.active_object)
    if arm is not None:
        return arm
    rigs = rig.find_rigs(context.scene)
    if len(rigs) == 1:
        return rigs[0]
    if not rigs:
        raise InputError(None, "no personalized rig in the scene: run Personalize first (or select a rig)")
    raise InputError(None, f"select a personalized rig: the scene has {len(rigs)} "
                           f"({', '.join(sorted(o.name for o in rigs))})")


class JobProgressUI:
    """The modal side of a job in a worker thread: progress bar, status-bar and header text, the
    timer. `_begin` starts it for a started BackgroundJob; `_on_timer` follows it and hands its
    result to the operator's `_complete(context, outcome)`; `_end` takes it down."""

    SETTINGS_PREFIX = ""
    _job = None
    _timer = None
    _area = None

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT"

    def _value(self, context, name):
        """The operator's property when a script set it, else the panel's setting of that name."""
        settings = getattr(context.scene, "scan_to_rig", None)
        key = self.SETTINGS_PREFIX + name
        if settings is None or self.properties.is_property_set(name) or not hasattr(settings, key):
            return getattr(self, name)
        return getattr(settings, key)

    def invoke(self, context, event):
        """From the UI: `_start` the job in a worker thread (in background mode: run it now)."""
        if bpy.app.background:
            return self.execute(context)
        return self.guarded(context, self._start)

    def _begin(self, context, job):
        self._job = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        self._area = context.area
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        self._status(context)
        return {"RUNNING_MODAL"}

    def _status(self, context, note: str = "Esc to cancel"):
        job = self._job
        text = f"{self.bl_label}: {100 * job.fraction:.0f}% {job.message} ({note})"
        context.window_manager.progress_update(int(100 * job.fraction))
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        if self._area is not None:
            self._area.header_text_set(text)

    def _on_timer(self, context, note: str = "Esc to cancel"):
        """A TIMER event: show the progress; once the job is done, take the UI down and apply
        its result (`_complete`; a failure of the job is raised inside `guarded`)."""
        self._status(context, note)
        if not self._job.done:
            return {"RUNNING_MODAL"}
        self._end(context)
        return self.guarded(context, self._finish_job)

    def _finish_job(self, context):
        if self._job.error is not None:
            raise self._job.error
        return self._complete(context, self._job.result)

    def _end(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        if self._area is not None:
            self._area.header_text_set(None)

    def cancel(self, context):
        """Blender ends the modal operator (e.g. the file is closed): stop the worker, tidy up."""
        if self._job is not None:
            self._job.cancel()
        self._end(context)


class SCAN_TO_RIG_OT_personalize(ScanToRigOperator, JobProgressUI, bpy.types.Operator):
    """Fit the body model to the depth images (or scan) and build the person's rig"""

    bl_idname = "scan_to_rig.personalize"
    bl_label = "Personalize"
    bl_options = {"REGISTER", "UNDO"}

    # Unset properties come from the panel's settings (Scene.scan_to_rig); scripts set them here.
    source: EnumProperty(name="Input", items=SOURCE_ITEMS, options={"SKIP_SAVE"})
    front: StringProperty(name="Front", subtype="FILE_PATH", options={"SKIP_SAVE"})
    back: StringProperty(name="Back", subtype="FILE_PATH", options={"SKIP_SAVE"})
    front_pixel: IntVectorProperty(name="Front Pixel", size=2, default=(-1, -1), min=-1, options={"SKIP_SAVE"})
    back_pixel: IntVectorProperty(name="Back Pixel", size=2, default=(-1, -1), min=-1, options={"SKIP_SAVE"})
    scan: StringProperty(name="Scan", subtype="FILE_PATH", options={"SKIP_SAVE"})
    scan_object: StringProperty(name="Scan Object", description="Name of a mesh object", options={"SKIP_SAVE"})
    intrinsics: StringProperty(name="Intrinsics", subtype="FILE_PATH", options={"SKIP_SAVE"})
    camera: EnumProperty(name="Camera", items=CAMERA_ITEMS, options={"SKIP_SAVE"})
    model: StringProperty(name="Body Model", subtype="FILE_PATH", options={"SKIP_SAVE"})
    output_dir: StringProperty(name="Output Folder", subtype="DIR_PATH", options={"SKIP_SAVE"})
    name: StringProperty(name="Name", default="Person", options={"SKIP_SAVE"})
    add_points: BoolProperty(name="Add Points", default=True, options={"SKIP_SAVE"})

    SETTINGS_PREFIX = ""        # its panel settings are Scene.scan_to_rig.<prefix><property>

    # --- inputs ---------------------------------------------------------------------------------

    def _inputs(self, context) -> PersonalizeRequest:
        v = lambda n: self._value(context, n)  # noqa: E731
        source = v("source")
        request = PersonalizeRequest(model=_abspath(v("model")) or None, out=_abspath(v("output_dir")) or None)
        if source == "DEPTH":
            request.front, request.back = _abspath(v("front")) or None, _abspath(v("back")) or None
            camera = v("camera")
            request.intrinsics, request.camera = _abspath(v("intrinsics")) or None, None if camera == "AUTO" else camera
            request.front_pixel, request.back_pixel = (_pixel(v(n)) for n in ("front_pixel", "back_pixel"))
            if not request.front:
                raise InputError(None, "no front depth image given")
        elif source == "SCAN":
            request.scan = _abspath(v("scan")) or None
            if not request.scan:
                raise InputError(None, "no scan file given")
        elif source == "OBJECT":
            obj = self._scan_object(context)
            request.scan_points, request.scan_faces = _mesh_points(obj, context)
            request.scan_label = f"blender object {obj.name}"
        else:
            raise InputError(None, f"unknown input source {source!r}")
        request.check()
        return request

    def _scan_object(self, context):
        if self.properties.is_property_set("scan_object"):
            obj = bpy.data.objects.get(self.scan_object)
            if obj is None:
                raise InputError(None, f"no object named {self.scan_object!r}")
        else:
            settings = getattr(context.scene, "scan_to_rig", None)
            obj = (settings.scan_object if settings is not None else None) or context.active_object
        if obj is None or obj.type != "MESH":
            raise InputError(None, "select a mesh object to use as the scan")
        if rig.rig_armature(obj) is not None:
            raise InputError(None, f"{obj.name!r} is part of a personalized rig, not a scan")
        return obj

    # --- synchronous: background mode and scripts --------------------------------------------------
    def run(self, context):
        inputs = self._inputs(context)
        outcome = run_personalize(inputs, progress=_console_progress if bpy.app.background else None)
        return self._build(context, outcome)

    def _build(self, context, outcome):
        result = outcome.result
        model, person = result.model, result.person
        shipped = result.model_path.resolve() == DEFAULT_MODEL.resolve()
        info = {"model_path": "" if shipped else str(result.model_path),
                "model_sha256": person.model_sha256, "view": result.view, "inputs": result.inputs,
                "person_json": str(result.person_json) if result.person_json else "",
                "fit": {k: v for k, v in result.stats.items() if isinstance(v, (int, float, str))}}
        name = self._value(context, "name") or "Person"
        points = result.points if self._value(context, "add_points") else None
        world = None if np.allclose(outcome.world_from_model, np.eye(4)) else outcome.world_from_model
        built = rig.build_person_rig(model, person.shape, result.pose, name=name, points=points, info=info,
                                     matrix_world=world, context=context)
        self.report({"INFO"}, f"Personalized {built.collection.name!r}: height {model.height(person.shape):.3f} m, "
                              f"residual median {result.stats.get('residual_median_mm', float('nan')):.1f} mm")
        for message in (person.quality or {}).get("warnings", []):    # the fit's verdict, as the CLI prints it
            self.report({"WARNING"}, f"Personalize: {message}")
        return {"FINISHED"}

    # --- interactive: the fit in a worker thread, a modal timer for progress and Esc ------------
    def _start(self, context):
        if any(not job.done for job in _RUNNING):
            raise InputError(None, "a Personalize run is already in progress (Esc cancels it)")
        inputs = self._inputs(context)
        _RUNNING[:] = [BackgroundJob(run_personalize, inputs).start()]
        return self._begin(context, _RUNNING[0])

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            # the worker stops at its next progress call; its result is dropped
            self._job.cancel()
            self._end(context)
            self.report({"WARNING"}, "Personalize: cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        return self._on_timer(context)

    def _complete(self, context, outcome):
        return self._build(context, outcome)


class SCAN_TO_RIG_OT_reset_shape(ScanToRigOperator, bpy.types.Operator):
    """Set the shape sliders back to the fitted coefficients"""

    bl_idname = "scan_to_rig.reset_shape"
    bl_label = "Reset Shape"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return rig.rig_armature(context.active_object) is not None

    def run(self, context):
        shape.reset_shape(rig.rig_armature(context.active_object), context)
        return {"FINISHED"}


# The interactive tracking run in a worker thread (at most one at a time).
_TRACKING: list = []


class SCAN_TO_RIG_OT_track(ScanToRigOperator, JobProgressUI, bpy.types.Operator):
    """Track the person through a depth sequence and write the motion as keyframes on the rig
    (one Action, one key per tracked frame). Esc stops tracking and keeps the frames done"""

    bl_idname = "scan_to_rig.track"
    bl_label = "Track Sequence"
    bl_options = {"REGISTER", "UNDO"}

    # Unset properties come from the panel's settings (Scene.scan_to_rig.track_*).
    sequence: StringProperty(name="Sequence", description="Depth sequence: a folder of 16-bit depth PNGs (with "
                             "intrinsics.json), an .npz stack, an Azure Kinect .mkv, a RealSense .bag or a TUM folder", subtype="FILE_PATH", options={"SKIP_SAVE"})
    posedb: StringProperty(name="Pose Database", description="Pose database file (.npz); empty: the shipped one",
                           subtype="FILE_PATH", options={"SKIP_SAVE"})
    use_posedb: BoolProperty(name="Use Pose Database", default=True, options={"SKIP_SAVE"})
    intrinsics: StringProperty(name="Intrinsics", description="Camera intrinsics JSON overriding the sequence's "
                               "own (empty: the sequence's)", subtype="FILE_PATH", options={"SKIP_SAVE"})
    pixel: IntVectorProperty(name="Pixel", size=2, default=(-1, -1), min=-1, options={"SKIP_SAVE"},
                             description="A pixel (column, row) on the person in the first frame (-1: find them)")
    output_dir: StringProperty(name="Output Folder", description="Where track.json and track.bvh are written "
                               "(empty: not written)", subtype="DIR_PATH", options={"SKIP_SAVE"})
    backward: BoolProperty(name="Backward Pass", default=True, options={"SKIP_SAVE"},
                           description="After the forward pass, track the frames again from the last to the "
                           "first and keep the better fit of each, then smooth the motion (off: the forward "
                           "pass alone, as in real time)")
    backward_iterations: IntProperty(name="Backward Iterations", default=12, min=1, max=100, options={"SKIP_SAVE"},
                                     description="ICP iterations per frame of each of the backward pass's "
                                     "two fits (the forward pass runs 5): fewer is faster, more follows "
                                     "the depth more closely")
    smooth: FloatProperty(name="Smoothing", default=0.7, min=0.0, options={"SKIP_SAVE"},
                          description="Sigma in frames of the temporal smoothing after the backward pass (0: "
                          "none; unset: the tracker's default)")
    add_points: BoolProperty(name="Add Points", default=True, options={"SKIP_SAVE"},
                             description="Also add the first tracked frame's depth points beside the rig")
    frame_start: IntProperty(name="Start Frame", default=1, options={"SKIP_SAVE"},
                             description="Frame number of the first frame of the sequence")
    rig: StringProperty(name="Rig", description="Name of the rig's armature (empty: the active rig)",
                        options={"SKIP_SAVE"})

    SETTINGS_PREFIX = "track_"
    _arm_name = ""
    _model = None

    def _prepare(self, context):
        """The rig, its model and shape, and the sequence's metadata: every input problem here,
        before anything runs or changes."""
        v = lambda n: self._value(context, n)  # noqa: E731
        arm = active_rig(context, self.rig)
        model = shape.model_for_rig(arm)
        request = TrackRequest(sequence=_abspath(v("sequence")), posedb=_abspath(v("posedb")) or None,
                               use_posedb=bool(v("use_posedb")), intrinsics=_abspath(v("intrinsics")) or None,
                               pixel=_pixel(v("pixel")), out=_abspath(v("output_dir")) or None,
                               backward=bool(v("backward")), backward_iterations=int(v("backward_iterations")),
                               # unset: the tracker's own smoothing (a property cannot say "default")
                               smooth=float(self.smooth) if self.properties.is_property_set("smooth") else None)
        tracker_kernels()                  # says once on the console which kernels track, and why
        return arm, prepare_track(request, model, shape.get_shape(arm))

    def _apply(self, context, arm_name, model, outcome):
        arm = bpy.data.objects.get(arm_name)
        if arm is None or rig.rig_armature(arm) is not arm:
            raise InputError(None, f"the rig {arm_name!r} is gone: the tracked motion has nowhere to go")
        # a rig other than the tracker's cmu_mb gets the motion retargeted (addon/rig.py)
        apply = animation.apply_track if rig.rig_of(arm) == "cmu_mb" else rig.apply_rig_track
        apply(arm, model, outcome, context.scene, start=int(self._value(context, "frame_start")),
              add_points=bool(self._value(context, "add_points")))
        n, total = len(outcome.frames), outcome.n_frames
        secs = sum(f.seconds for f in outcome.frames)
        where = f"; wrote {outcome.written[0]}" if outcome.written else ""
        if outcome.cancelled:
            self.report({"WARNING"}, f"Track Sequence: cancelled; keyframes for the {n} of {total} frames "
                                     f"tracked so far{where}")
        elif outcome.skipped:
            first = outcome.skipped[0]
            self.report({"WARNING"}, f"Tracked {n} of {total} frames onto {arm.name!r}; {len(outcome.skipped)} "
                                     f"skipped (left as gaps), first frame {first.get('index')}: "
                                     f"{first.get('reason')}{where}")
        else:
            self.report({"INFO"}, f"Tracked {n} of {total} frames onto {arm.name!r} "
                                  f"({n / max(secs, 1e-9):.1f} frames/s, {tracker_kernels()} kernels){where}")
        return {"FINISHED"}

    # --- synchronous: background mode and scripts --------------------------------------------------
    def run(self, context):
        arm, prepared = self._prepare(context)
        outcome = run_track(prepared, progress=_console("track") if bpy.app.background else None)
        return self._apply(context, arm.name, prepared.model, outcome)

    # --- interactive: the tracker in a worker thread; Esc stops it and keeps the frames done ----
    def _start(self, context):
        if any(not job.done for job in _TRACKING):
            raise InputError(None, "a tracking run is already in progress (Esc stops it)")
        arm, prepared = self._prepare(context)
        self._arm_name, self._model = arm.name, prepared.model
        _TRACKING[:] = [BackgroundJob(run_track, prepared).start()]
        return self._begin(context, _TRACKING[0])

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            # the tracker stops after the frame it is on; those frames become the keyframes
            self._job.cancel()
            self._status(context, "stopping after this frame")
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        return self._on_timer(context, "stopping after this frame" if self._job.cancel_requested else "Esc to stop")

    def _complete(self, context, outcome):
        return self._apply(context, self._arm_name, self._model, outcome)


class SCAN_TO_RIG_OT_export(ScanToRigOperator, bpy.types.Operator):
    """Export the personalized rig (armature, skinned body, animation) as GLB or FBX for game engines"""

    bl_idname = "scan_to_rig.export"
    bl_label = "Export Rig"
    bl_options = {"REGISTER"}          # the scene is left as it was: nothing to undo

    format: EnumProperty(name="Format", items=EXPORT_ITEMS, options={"SKIP_SAVE"},
                         description="File format (unset: from the file name, else the panel's)")
    filepath: StringProperty(name="File", subtype="FILE_PATH", options={"SKIP_SAVE"})
    rig: StringProperty(name="Rig", description="Name of the rig's armature (empty: the active rig)",
                        options={"SKIP_SAVE"})
    preset: EnumProperty(name="Engine", items=engines.PRESET_ITEMS, options={"SKIP_SAVE"},
                         description="Engine preset (unset: the panel's; NONE: generic settings)")
    tpose: BoolProperty(name="T-Pose Rest", default=False, options={"SKIP_SAVE"},
                        description="Unity preset: the T-pose as the rest pose (unset: the panel's)")

    @classmethod
    def poll(cls, context):
        return context.mode in ("OBJECT", "POSE")

    def run(self, context):
        import time

        settings = getattr(context.scene, "scan_to_rig", None)
        path = self.filepath if self.properties.is_property_set("filepath") or settings is None \
            else settings.export_path
        path = _abspath(path)
        if not path:
            raise InputError(None, "no export file given")
        if self.properties.is_property_set("format"):
            fmt = self.format
        elif os.path.splitext(path)[1].lower() in export.FORMATS.values():
            fmt = None                                  # the file name says
        else:
            fmt = settings.export_format if settings is not None else self.format
        preset = self.preset if self.properties.is_property_set("preset") or settings is None \
            else settings.export_preset
        tpose = self.tpose if self.properties.is_property_set("tpose") or settings is None \
            else settings.export_tpose and preset in engines.PRESETS and engines.PRESETS[preset].tpose
        if preset != "NONE" and not self.properties.is_property_set("format"):
            fmt = None                                  # the preset says
        arm = active_rig(context, self.rig)
        t0 = time.perf_counter()
        out = export.export_rig(arm, path, fmt, context, preset=preset, tpose=bool(tpose))
        self.report({"INFO"}, f"Exported {arm.name!r} to {out} ({out.stat().st_size / 1e6:.1f} MB, "
                              f"{time.perf_counter() - t0:.1f} s)")
        return {"FINISHED"}


CLASSES = (SCAN_TO_RIG_OT_personalize, SCAN_TO_RIG_OT_reset_shape, SCAN_TO_RIG_OT_track, SCAN_TO_RIG_OT_export)
