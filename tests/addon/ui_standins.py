"""Stand-ins for what an operator's modal path touches of the window manager and workspace. The
bpy module has no window, so the UI's events are simulated; every call is recorded in `log`."""
from __future__ import annotations

import types

import bpy

from repo_package import repo_module

TIMER = type("Event", (), {"type": "TIMER", "value": "NOTHING"})()
ESC = type("Event", (), {"type": "ESC", "value": "PRESS"})()


class StandIns:
    def __init__(self):
        self.log = []
        test = self

        class WM:
            def progress_update(self, v):
                test.log.append(("progress", v))

            def progress_end(self):
                test.log.append(("progress_end",))

            def event_timer_remove(self, timer):
                test.log.append(("timer_removed",))

        class WS:
            def status_text_set(self, text):
                test.log.append(("status", text))

        class Ctx:
            window_manager, workspace = WM(), WS()

            def __getattr__(self, key):
                return getattr(bpy.context, key)

        self.context = Ctx()

    def bind(self, op_class: str, job, methods: tuple[str, ...], **attrs):
        """The modal methods of addon.ops.<op_class> bound to a stand-in instance running `job`."""
        Op = getattr(repo_module("addon.ops"), op_class)
        props = types.SimpleNamespace(is_property_set=lambda name: False)
        op = types.SimpleNamespace(bl_label=Op.bl_label, SETTINGS_PREFIX=Op.SETTINGS_PREFIX, _timer="timer",
                                   _area=None, _job=job, properties=props,
                                   report=lambda kind, msg: self.log.append((set(kind).pop(), msg)), **attrs)
        for name in ("_status", "_end", "modal", "_on_timer", "_finish_job", "_complete", "guarded", "_value",
                     "cancel") + methods:
            setattr(op, name, getattr(Op, name).__get__(op))
        return op


def evaluated_vertices(obj, world: bool = True):
    """Vertex positions (N, 3) of a mesh object after its modifiers (Blender's depsgraph), in the
    world frame (world=False: the object's own frame)."""
    import numpy as np

    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    me = ev.to_mesh()
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    co = co.reshape(-1, 3)
    if not world:
        return co
    M = np.array(obj.matrix_world)
    return co @ M[:3, :3].T + M[:3, 3]
