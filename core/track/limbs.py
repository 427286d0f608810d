"""Per-limb re-initialization of the arms (`arm_check`): a forearm slid onto the trunk, or an arm
hidden behind the body and left hanging while the real one is raised, is not seen as lost by the
free-space share (the trunk's points explain it) and the whole-body hypotheses of a look-up move
every limb at once. Here each arm in turn gets a few alternatives with the rest of the body held
(`Tracker.icp`'s `hold`): the other arm's angles mirrored (both arms of a jumping jack, a
person carrying something), a relaxed hanging arm, the arm of the database poses nearest to the
frame's geodesic extrema, the arm reset onto a free extremum, and the arm of a few frames ago
(before it drifted), and a fixed arm raised over the head. The raised arm and the mirrored one
are first fitted, with wide gates, onto the arm's own points (`own_points`: those the rest of
the body leaves unexplained, within the arm's reach): an arm folded at its joint limits while the
real one is up is far from every alternative made from the current pose. Each is then fitted a
few iterations on the screening level with only its own DOFs free; the best is scored on the
full level against the current pose, and replaces it when its score is lower by
`TrackerSettings.arm_margin` and it leaves arm_gain more of the depth explained (or by
arm_margin_explained and arm_gain_explained, or arm_margin_tie and arm_gain_tie).

Every function takes the `core.track.frame_tracker.Tracker` it works for and a frame's
`FrameData`; poses are (3 + D,)."""
from __future__ import annotations

import os
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from ..body.poses import root_yaw
from .parts import PART_NAMES
from .search import LIMBS, database_poses, ik_hypotheses
from .settings import RESET_SCHEDULE

if TYPE_CHECKING:        # annotations only: frame_tracker imports this module
    from .frame_tracker import FrameData, Tracker

_DEBUG = bool(os.environ.get("SCAN_TO_RIG_TRACK_DEBUG"))
ARMS = ("left arm", "right arm")
ARM_ROWS = [list(LIMBS).index(limb) for limb in ARMS]      # the arms' rows of the tracker's limb masks
# the limb-only fit: a reset's coarse gates (an arm starts up to its length off), three iterations
ARM_SCHEDULE = RESET_SCHEDULE[:3]
# the fit on the arm's own points (`own_points`): wide gates first, an arm starts far off
OWN_SCHEDULE = ((0.35, 0.12),) * 3 + ((0.2, 0.07),) * 2 + ((0.12, 0.04), (0.07, 0.02))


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
    if tracker.settings.arm_keep_clavicle:
        # the database's and the relaxed arm's clavicles are the project's own rig's (level); a
        # person's own may sit well above or below it, and a hypothesis that moves it moves the
        # whole arm's start with it (docs/experiments.md, "Why arms are lost (session 18)"):
        # those keep the current clavicle, the mirror its mirror image
        clav = np.isin(dofs, tracker.clavicle_dofs)
        cands[1:] = [(name, np.where(clav, pose[dofs], angles)) for name, angles in cands[1:]]
    cands += [(f"past:{k}:{tag}", p[dofs]) for k, p in history]
    cands += [(f"{name}:{tag}", tracker.arm_poses[name][dofs]) for name in tracker.settings.arm_canonical]
    out = [(name, q) for name, q in ik_hypotheses(tracker, pose, data, [limb])[:1]]
    for name, angles in cands:
        if np.abs(angles - pose[dofs]).max() < 0.1:
            continue
        q = pose.copy()
        q[dofs] = angles
        out.append((name, q))
    return out


# the forest's arm parts of each side (the person's left, right), and how near (m) a labelled point
# must be to an arm's vertex to vote on which arm it is
_SIDE_PARTS = tuple(tuple(PART_NAMES.index(f"{p}_{side}") for p in ("upper_arm", "forearm", "hand"))
                    for side in ("left", "right"))
VOTE_M = 0.06


def side_votes(tracker: "Tracker", pose: np.ndarray, data: "FrameData") -> tuple[int, int]:
    """(agree, disagree): of the frame's sampled points labelled as an arm part (left or right)
    whose nearest fitted arm vertex of `pose` is within VOTE_M, those labelled as the side of
    that vertex's arm, and those labelled as the other side."""
    if data.labels is None:
        return 0, 0
    V = tracker.kernel.skin(tracker.kernel.fk(pose))[0]
    side = np.full(len(V), -1)
    for k, row in enumerate(ARM_ROWS):
        side[tracker.limb_masks[row]] = k
    arm_v = np.flatnonzero(side >= 0)
    lab_side = np.full(len(data.labels), -1)
    for k, parts in enumerate(_SIDE_PARTS):
        lab_side[np.isin(data.labels, parts)] = k
    pts = np.flatnonzero(lab_side >= 0)
    if len(arm_v) == 0 or len(pts) == 0:
        return 0, 0
    d, j = cKDTree(V[arm_v]).query(data.points[pts], distance_upper_bound=VOTE_M)
    near = np.isfinite(d)
    same = side[arm_v[j[near]]] == lab_side[pts[near]]
    return int(np.count_nonzero(same)), int(np.count_nonzero(~same))


def arm_swap(tracker: "Tracker", pose: np.ndarray, data: "FrameData", score: float
             ) -> tuple[float, np.ndarray] | None:
    """The arms of `pose` swapped for each other's mirror images and refitted with the rest of the
    body held, when both arms are seen (a person facing the camera: side-on the forest confuses
    the sides), the part labels near the arms say the other side (their votes for the swapped
    arms exceed the current arms' by `arm_swap_votes` of the voting points) and the refit scores
    below arm_swap_margin times `score`. Returns (score, pose) of the swap, or None."""
    from ..body.motions import mirror_poses

    s = tracker.settings
    if tracker.hidden_limbs(pose, data):
        return None
    agree, disagree = side_votes(tracker, pose, data)
    if _DEBUG:
        print(f"     arm votes {agree}/{disagree}")
    if disagree - agree < s.arm_swap_votes * (agree + disagree) or disagree < 10:
        return None
    dofs = np.concatenate([tracker.limb_dofs[limb] for limb in ARMS])
    q = pose.copy()
    q[dofs] = mirror_poses(tracker.model, pose)[dofs]
    hold = np.ones(len(q), bool)
    hold[dofs] = False
    q, _ = tracker.icp(q, data, RESET_SCHEDULE + RESET_SCHEDULE[-1:], ref=q, hold=hold)
    a2, d2 = side_votes(tracker, q, data)
    sc = tracker.evaluate(q, data)[0]
    if _DEBUG:
        print(f"     arm swap: votes {agree}/{disagree} -> {a2}/{d2}, score {score * 1000:.1f} -> {sc * 1000:.1f}")
    if a2 - d2 > agree - disagree and sc < score * s.arm_swap_margin:
        return sc, q
    return None


def own_points(tracker: "Tracker", pose: np.ndarray, data: "FrameData", near: float) -> dict:
    """Per arm ({limb: FrameData without labels, or None with fewer than 20 points}) the frame's
    points that no seen vertex of `pose` outside the arms lies within `near` m of (the arms' own
    points, and whatever else the trunk, legs and head leave unexplained) and that lie within
    1.1 times the arm's reach of its root joint (a leg the fit has wrong leaves its points
    unexplained too, out of the arm's reach but for the hands' zone)."""
    fk = tracker.kernel.fk(pose)
    V, N = tracker.kernel.skin(fk)
    seen = tracker.visible(V, N, data)[0] & ~tracker.limb_masks[ARM_ROWS].any(axis=0)
    out = dict.fromkeys(ARMS)
    if not seen.any():
        return out
    free = cKDTree(V[seen]).query(data.points, distance_upper_bound=near)[0] > near
    joints = tracker.kernel.joints(pose, fk)
    for limb in ARMS:
        reach = np.linalg.norm(data.points - joints[tracker.limb_root[limb]], axis=1) \
            < 1.1 * tracker.limb_reach[limb]
        own = free & reach
        if np.count_nonzero(own) >= 20:
            # the frame's data with these points only (the silhouette table, the person's, kept)
            out[limb] = replace(data, points=data.points[own], normals=data.normals[own], labels=None, coarse=None,
                                extrema=None, proposals=None, _tree=None, _zorder=None)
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
    if s.arm_swap:
        swapped = arm_swap(tracker, cur, data, cur_score)
        if swapped is not None:
            cur_score, cur = swapped
            cur_un = tracker.evaluate(cur, data)[2]
            names.append("swap:left-arm:right-arm")
    if not s.parts_arm_check and data.labels is not None:
        # the limb refits pair without the part labels: the far arm of a person seen side-on has
        # few points of its own, and the near arm's points the forest calls the far arm's drag it
        # there (docs/experiments.md, "Body parts on, with the arm check (session 16)")
        data = replace(data, labels=None, coarse=None)
    own = None                      # the arms' own points, made when an alternative first needs them
    for limb in ARMS:
        dofs = tracker.limb_dofs[limb]
        hold = np.ones(len(cur), bool)
        hold[dofs] = False
        ranked = []
        for name, h in arm_hypotheses(tracker, cur, data, limb, db, history):
            if s.arm_own > 0 and name.split(":")[0] in s.arm_own_starts:
                if own is None:
                    own = own_points(tracker, cur, data, s.arm_own)
                if own[limb] is not None:
                    # first onto the points the rest of the body leaves unexplained, with wide
                    # gates: from a fixed arm far off, the gated pairs on all points hold it on
                    # the trunk
                    h, _ = tracker.icp(h, own[limb], OWN_SCHEDULE, ref=h, hold=hold)
                    name = f"own+{name}"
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
                    (sc < cur_score * s.arm_margin_explained and un < cur_un - s.arm_gain_explained) or \
                    (s.arm_margin_tie is not None and sc < cur_score * s.arm_margin_tie
                     and un < cur_un - s.arm_gain_tie):
                cur, cur_score, cur_un = q, sc, un
                names.append(name)
                break
    return cur_score, "+".join(names) if names else None, cur
