"""Per-limb re-initialization of the arms (`arm_check`): a forearm slid onto the trunk, or an arm
hidden behind the body and left hanging while the real one is raised, is not seen as lost by the
free-space share (the trunk's points explain it) and the whole-body hypotheses of a look-up move
every limb at once. Here each arm in turn gets a few alternatives with the rest of the body held
(`Tracker.icp`'s `hold`): the other arm's angles mirrored (both arms of a jumping jack, a
person carrying something), a relaxed hanging arm, the arm of the database poses nearest to the
frame's geodesic extrema, the arm reset onto a free extremum, and the arm of a few frames ago
(before it drifted). Each is fitted a few iterations on the screening level with only its own
DOFs free; the best is scored on the full level against the current pose, and replaces it when
its score is lower by `TrackerSettings.arm_margin` and it leaves arm_gain more of the depth
explained (or by arm_margin_explained and arm_gain_explained).

Every function takes the `core.track.frame_tracker.Tracker` it works for and a frame's
`FrameData`; poses are (3 + D,)."""
from __future__ import annotations

import os
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from ..body.poses import root_yaw
from .search import database_poses, ik_hypotheses
from .settings import RESET_SCHEDULE

if TYPE_CHECKING:        # annotations only: frame_tracker imports this module
    from .frame_tracker import FrameData, Tracker

_DEBUG = bool(os.environ.get("SCAN_TO_RIG_TRACK_DEBUG"))
ARMS = ("left arm", "right arm")
# the limb-only fit: a reset's coarse gates (an arm starts up to its length off), three iterations
ARM_SCHEDULE = RESET_SCHEDULE[:3]


def arm_hypotheses(tracker: "Tracker", pose: np.ndarray, data: "FrameData", limb: str, db: list,
                   history: list) -> list[tuple[str, np.ndarray]]:
    """(name, pose) alternatives for one arm of `pose`, the rest of the body unchanged: the
    other arm mirrored, the relaxed arm, each database pose's arm (`db`: (entry, pose)), the
    arm reset onto a free geodesic extremum, and the arm of each pose in `history`. An
    alternative within 0.1 rad of the current arm on every DOF is left out."""
    from ..body.motions import mirror_poses

    dofs = tracker.limb_dofs[limb]
    tag = limb.replace(" ", "-")
    cands = [(f"mirror:{tag}", mirror_poses(tracker.model, pose)[dofs]),
             (f"relaxed:{tag}", tracker.named_poses["relaxed"][dofs])]
    cands += [(f"db:{i}:{tag}", p[dofs]) for i, p in db]
    cands += [(f"past:{k}:{tag}", p[dofs]) for k, p in history]
    out = [(name, q) for name, q in ik_hypotheses(tracker, pose, data, [limb])[:1]]
    for name, angles in cands:
        if np.abs(angles - pose[dofs]).max() < 0.1:
            continue
        q = pose.copy()
        q[dofs] = angles
        out.append((name, q))
    return out


def arm_check(tracker: "Tracker", pose: np.ndarray, data: "FrameData") -> tuple[float, str | None, np.ndarray]:
    """Each arm of `pose` re-initialized in turn (see the module docstring), the other arm's
    result kept. Returns (full-level score of the result (m), the winning alternatives' names
    joined by '+' or None when the pose is kept, the pose)."""
    s, st = tracker.settings, tracker.state
    cur = np.array(pose, dtype=np.float64)
    cur_score, _, cur_un = tracker.evaluate(cur, data)
    db = database_poses(tracker, data, root_yaw(tracker.model, cur), s.candidates)
    history = [(k, st.history[-k]) for k in s.arm_history if len(st.history) >= k]
    names = []
    if not s.parts_arm_check and data.labels is not None:
        # the limb refits pair without the part labels: the far arm of a person seen side-on has
        # few points of its own, and the near arm's points the forest calls the far arm's drag it
        # there (docs/experiments.md, "Body parts on, with the arm check (session 16)")
        data = replace(data, labels=None, coarse=None)
    for limb in ARMS:
        dofs = tracker.limb_dofs[limb]
        hold = np.ones(len(cur), bool)
        hold[dofs] = False
        ranked = []
        for name, h in arm_hypotheses(tracker, cur, data, limb, db, history):
            q, (sc, _, _) = tracker.icp(h, data, ARM_SCHEDULE, ref=h, coarse=True, hold=hold)
            ranked.append((sc, name, q))
        if not ranked:
            continue
        ranked.sort(key=lambda x: x[0])
        for _, name, q in ranked[:s.arm_keep]:
            sc, _, un = tracker.evaluate(q, data)
            if _DEBUG:
                print(f"     {name}: {sc * 1000:.1f} un {un:.3f} against {cur_score * 1000:.1f} un {cur_un:.3f}")
            # an arm moved where the camera cannot see it drops its residuals from the score:
            # the alternative must also explain more of the depth; one that explains much more
            # (an arm raised behind the near one) needs a smaller gain in the score
            if (sc < cur_score * s.arm_margin and un < cur_un - s.arm_gain) or \
                    (sc < cur_score * s.arm_margin_explained and un < cur_un - s.arm_gain_explained):
                cur, cur_score, cur_un = q, sc, un
                names.append(name)
                break
    return cur_score, "+".join(names) if names else None, cur
