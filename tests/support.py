"""Helpers shared by the tests (not fixtures)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# The project's shared data (CMU clips, a real Kinect frame) beside the repository; the variable
# points the tests elsewhere, e.g. at an empty folder to check that the tests needing it skip.
SHARED_DATA = Path(os.environ.get("SCAN_TO_RIG_SHARED_DATA") or REPO.parent / "shared" / "data")


def random_pose(model, rng, scale=0.6):
    """A random pose within the joint limits, far from rest (angles up to `scale` of the range)."""
    lo, hi = model.dofs.lower, model.dofs.upper
    span = np.minimum(hi - lo, np.pi)
    centre = np.clip(0.0, lo, hi)
    # strictly inside the limits, so a joint-limit penalty is not evaluated on its kink
    angles = np.clip(centre + scale * span * (rng.random(len(lo)) - 0.5) * 2, lo + 1e-3, hi - 1e-3)
    return np.concatenate([rng.normal(0, 0.5, 3), angles])


class ProgressGate:
    """Holds a job's worker thread at a known progress report until the test lets it go on, so a
    test of cancelling or of progress display knows where the job is without sleeping or polling.

    `wrap(fn)` is fn with its `progress` callback passed through the gate: the first report for
    which `at(fraction, message)` is true is handed on (the job shows it), then the worker waits
    until `release()`, then the report is handed on again and that answer (stop or go on) is
    returned, so it counts whatever the test did while the worker was held (an Esc, a cancel)."""

    def __init__(self, at, timeout: float = 120.0):
        import threading

        self._at, self.timeout = at, timeout
        self._reached, self._go = threading.Event(), threading.Event()
        self.held = None              # the (fraction, message) the worker was held at
        self.missed = False           # fn ended without making that report

    def wrap(self, fn):
        def gated(*args, progress, **kw):
            def report(fraction, message):
                answer = progress(fraction, message)
                if not self._reached.is_set() and self._at(fraction, message):
                    self.held = (fraction, message)
                    self._reached.set()
                    if not self._go.wait(self.timeout):
                        raise TimeoutError(f"the test did not release the job held at {self.held}")
                    answer = progress(fraction, message)
                return answer

            try:
                return fn(*args, progress=report, **kw)
            finally:
                if not self._reached.is_set():     # wake a waiting test: the report never came
                    self.missed = True
                    self._reached.set()

        return gated

    def wait(self) -> tuple:
        """Wait until the worker is held at the gate; returns that report (fraction, message)."""
        if not self._reached.wait(self.timeout):
            raise AssertionError(f"the job did not reach its gate within {self.timeout} s")
        if self.missed:
            raise AssertionError("the job ended without making the report its gate waits for")
        return self.held

    def release(self) -> None:
        self._go.set()


class PanelLayout:
    """A stand-in for a Blender panel's `layout` that records what `draw` puts in it: ("prop",
    name), ("operator", idname), ("label", text), and with `containers` also ("box",) etc. for
    each column / row / box / split. `prop` checks that the property exists (a typo fails)."""

    def __init__(self, log: list, containers: bool = False):
        object.__setattr__(self, "log", log)
        object.__setattr__(self, "containers", containers)

    def __getattr__(self, name):
        if name in ("column", "row", "box", "split"):
            def make(*a, **k):
                if self.containers:
                    self.log.append((name,))
                return PanelLayout(self.log, self.containers)
            return make
        raise AttributeError(name)

    def __setattr__(self, name, value):      # panels set layout.use_property_split and the like
        object.__setattr__(self, name, value)

    def prop(self, data, name, **kw):
        assert hasattr(data, name), name
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        self.log.append(("operator", idname))

    def label(self, text="", **kw):
        self.log.append(("label", text))


def standing_frames(model, rest, cam, n: int, distance: float = 2.8):
    """[(view, segmentation)] * n: the body `rest` (V, 3) standing in the named walk pose
    `distance` m from `cam`, the same pose in every frame under fresh Kinect v1 noise (noise seed
    = the frame's index)."""
    from core.body.poses import named_pose
    from core.fit.segment import segment_person
    from core.io.depth import normals_from_depth
    from core.synth.pair import synthesize

    pose = named_pose(model, "walk")
    out = []
    for s in range(n):
        view = synthesize(model, rest, pose, None, cam, distance, 1.0, "kinect1",
                          np.random.default_rng(s))["views"]["front"]
        points, valid = cam.unproject(view["depth"]), view["depth"] > 0
        out.append((view, segment_person(points, valid, cam, normals=normals_from_depth(points, valid))))
    return out
