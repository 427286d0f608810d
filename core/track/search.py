"""The tracker's hypotheses: the pose-database look-up and the searches from scratch (Baak et al.
2011, as in Helten et al. 2013, sect. 4).

A look-up (`recover`) is asked when the local fit looks wrong: the database poses nearest to the
frame's geodesic extrema become whole-body hypotheses (placed on the person's points with the
current heading) and per-limb resets (the current pose with only the failing limb's angles from
a database pose, or the limb turned onto a free extremum: `ik_hypotheses`). Each is refined the
same way as the local fit and the one whose surface best explains the depth wins, measured both
ways (`Tracker.stats`). Hypotheses are screened (`screen`): a few ICP iterations on the coarse
level each, and only the best go on to the end on the full level.

The first frame has no previous pose (`first_frame`): it starts from standing named poses at four
headings and from the database, screened the same way with a longer coarse-to-fine fit; the winner
is also tried with its arms (legs) swapped for their mirror images (`swaps`: a forearm held in
front of the trunk looks the same to the depth whichever arm it is). A later frame whose fit is
poor in absolute terms is searched the same way, with a seated and a crouched pose among the
hypotheses.

Every function takes the `core.track.frame_tracker.Tracker` it works for and a frame's
`FrameData`; poses are (3 + D,), positions in the model frame (m)."""
from __future__ import annotations

import os
import weakref
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from ..body.model import BodyModel
from ..body.poses import root_yaw
from ..io.camera import transform
from . import proposals
from .settings import INIT_SCHEDULE, RESET_SCHEDULE

if TYPE_CHECKING:        # annotations only: frame_tracker imports this module
    from .frame_tracker import FrameData, Tracker

_DEBUG = bool(os.environ.get("SCAN_TO_RIG_TRACK_DEBUG"))
LIMBS = {"left arm": ("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"),
         "right arm": ("RightShoulder", "RightArm", "RightForeArm", "RightHand"),
         "left leg": ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"),
         "right leg": ("RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")}


_HYPOTHESIS_POSES: dict[int, tuple] = {}
# the first frame's grid of headings (rad), in the order a shorter grid keeps them
HEADINGS = (0.0, np.pi / 2, -np.pi / 2, np.pi)


def hypothesis_poses(model: BodyModel) -> dict[str, np.ndarray]:
    """The first frame's and the searches' whole-body hypotheses (3 + D,) each, read-only: the
    named standing poses (rest, relaxed, walk) and the seated and crouched ones; and the poses
    whose arms are the arm check's fixed alternatives (raised, out, forward:
    `core.body.motions.arm_poses`). They depend on the model's skeleton alone, not on the
    person's shape, so they are made once per model and shared by every tracker of it."""
    hit = _HYPOTHESIS_POSES.get(id(model))
    if hit is not None and hit[0]() is model:
        return hit[1]
    from ..body.motions import arm_poses, crouched, seated
    from ..body.poses import named_pose

    poses = {name: named_pose(model, name) for name in ("rest", "relaxed", "walk")}
    poses |= {"seated": seated(model), "crouched": crouched(model)} | arm_poses(model)
    for p in poses.values():
        p.setflags(write=False)
    _HYPOTHESIS_POSES[id(model)] = (weakref.ref(model), poses)
    return poses


def extrema(tracker: "Tracker", data: FrameData) -> np.ndarray | None:
    """The frame's five geodesic extrema (5, 3) in the model frame (computed once per frame),
    or None when the segmentation has no pixels or too few points."""
    if data.extrema is None and data.seg is not None and data.seg.pixels is not None:
        try:
            ext = tracker.kernels.geodesic_extrema(data.seg.points, data.seg.pixels)
        except ValueError:
            ext = np.zeros((0, 3))
        data.extrema = ext @ tracker.state.model_from_cam[:3, :3].T + tracker.state.model_from_cam[:3, 3]
    return data.extrema if data.extrema is not None and len(data.extrema) else None


def limb_ik(tracker: "Tracker", pose: np.ndarray, limb: str, target: np.ndarray, iterations: int = 8) -> np.ndarray:
    """The pose with only `limb`'s angles changed so that its tip reaches `target` (3,)
    (model frame, m) as closely as the joint limits allow (damped Gauss-Newton)."""
    k = tracker.tip_kernel
    row = list(LIMBS).index(limb)
    dofs = tracker.limb_dofs[limb]
    pose = np.array(pose, dtype=np.float64)
    lo, hi = k.lower[dofs - 3], k.upper[dofs - 3]
    for _ in range(iterations):
        fk = k.fk(pose)
        V, _ = k.skin(fk)
        r = V[row] - target
        if r @ r < 1e-6:
            break
        J = k.jacobian(fk, np.array([row]))[0][:, dofs]
        dx = -np.linalg.solve(J.T @ J + 1e-3 * np.eye(len(dofs)), J.T @ r)
        pose[dofs] = np.clip(pose[dofs] + dx / max(1.0, np.abs(dx).max() / 0.5), lo, hi)
    return pose


def ik_hypotheses(tracker: "Tracker", pose: np.ndarray, data: FrameData, lost: list[str]) -> list[tuple[str, np.ndarray]]:
    """Per lost limb, the pose with that limb reset onto each geodesic extremum that no
    `tip_kernel` point (limb tips, elbows, knees, top of the head) nor the head joint explains
    and that lies within the limb's reach (Baak et al.'s features used directly: an
    outstretched arm ends in an extremum)."""
    ext = extrema(tracker, data)
    if ext is None or not lost:
        return []
    fk = tracker.kernel.fk(pose)
    tips, _ = tracker.tip_kernel.skin(fk)
    joints = tracker.kernel.joints(pose, fk)
    head = joints[tracker.model.bone_index("Head")]
    known = np.vstack([tips, head[None]])
    free = ext[np.linalg.norm(ext[:, None] - known[None], axis=2).min(axis=1) > 0.12]
    out = []
    for limb in lost:
        root = joints[tracker.limb_root[limb]]
        reach = np.linalg.norm(free - root, axis=1) < 1.1 * tracker.limb_reach[limb]
        for e in free[reach][:2]:
            out.append((f"ik:{limb.replace(' ', '-')}", limb_ik(tracker, pose, limb, e)))
    return out


def anchors(tracker: "Tracker", pose: np.ndarray, data: FrameData) -> tuple[np.ndarray, np.ndarray]:
    """Extremum anchors for the local fit from `pose` (the prediction): (rows (k,) of
    `tip_kernel`, targets (k, 3) model frame, m).

    A geodesic extremum of the frame's depth is free when no posed subset vertex lies within
    anchor_explained of it (the model has nothing there: a raised arm the prediction left
    hanging), it is not at the image border (where the body leaves the image its cut end is
    an extremum) and no limb tip, elbow, knee nor the head is within anchor_min (near one it
    is that part's, the local fit's business). Each free extremum goes to the limb whose tip
    or middle joint is nearest and whose root is within 1.15 x its reach: to the limb's tip
    when it lies farther from the root than anchor_mid x the reach, else to the elbow (knee):
    a bent arm's extremum is its elbow. One anchor per limb, the nearest."""
    ext = extrema(tracker, data)
    if ext is None:
        return np.zeros(0, int), np.zeros((0, 3))
    fk = tracker.kernel.fk(pose)
    V, _ = tracker.kernel.skin(fk)
    d = cKDTree(V).query(ext)[0]
    # where the body leaves the image its cut end is an extremum, but no limb's end
    cam = tracker.camera
    u, v = cam.project(transform(tracker.state.cam_from_model, ext)).T
    m = 3.0 * cam.width / 320
    inside = (u > m) & (u < cam.width - 1 - m) & (v > m) & (v < cam.height - 1 - m)
    free = ext[(d > tracker.settings.anchor_explained) & inside]
    if not len(free):
        return np.zeros(0, int), np.zeros((0, 3))
    tips, _ = tracker.tip_kernel.skin(fk)
    joints = tracker.kernel.joints(pose, fk)
    known = np.vstack([tips, joints[tracker.model.bone_index("Head")][None]])
    # an extremum near a limb tip or the head is that tip's: the local fit's business
    free = free[np.linalg.norm(free[:, None] - known[None], axis=2).min(axis=1) > tracker.settings.anchor_min]
    n = len(LIMBS)
    best = {}
    for e in free:
        dist = np.minimum(np.linalg.norm(e - tips[:n], axis=1), np.linalg.norm(e - tips[n + 1:], axis=1))
        for row in np.argsort(dist):
            limb = list(LIMBS)[row]
            r = np.linalg.norm(e - joints[tracker.limb_root[limb]]) / tracker.limb_reach[limb]
            if r <= 1.15:
                # near the limb's root it is the elbow's (knee's) extremum, farther out the tip's
                target = row if r > tracker.settings.anchor_mid else n + 1 + row
                if row not in best or dist[row] < best[row][0]:
                    best[row] = (float(dist[row]), e, target)
                break
    rows = np.array([best[r][2] for r in sorted(best)], int)
    goal = np.array([best[r][1] for r in sorted(best)]).reshape(-1, 3)
    return rows, goal


def database_poses(tracker: "Tracker", data: FrameData, yaw: float, k: int) -> list[tuple[int, np.ndarray]]:
    """(entry, pose) of the k database poses nearest to the frame's geodesic extrema, turned
    to heading `yaw` (rad) and placed on the data (empty without a database)."""
    if tracker.posedb is None or extrema(tracker, data) is None:
        return []
    # the pelvis sits about where the points' centroid is, a little behind it (the camera sees
    # the front): one body-depth quarter back along the view
    pelvis = data.centroid + np.array([0.0, 0.05, 0.0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    idx, _ = tracker.posedb.query((data.extrema - pelvis) @ Rz.T / tracker.height, k,
                                  compiled=tracker.kernels.name == "numba")
    out = []
    for i in idx:
        p = tracker.posedb.poses[i].astype(np.float64).copy()
        p[tracker.k_yaw] = yaw
        out.append((int(i), tracker.place(p, data)))
    return out


def screen(tracker: "Tracker", hyps: list[tuple[str, np.ndarray]], data: FrameData, schedule, keep: int = 1,
           split: int = 2, halve: int | None = None,
           abort: float | None = None) -> list[tuple[float, str, np.ndarray]]:
    """Early rejection: every hypothesis (name, pose) gets the first `split` iterations of
    `schedule` (their last one scores it, at no extra cost: the correspondences are there),
    only the `keep` best get the rest (with `halve`, only the better half of those after
    `halve` more iterations). Returns (score, name, pose) of those, best first
    (scores of the last iteration's correspondences, m); empty when no hypothesis scores
    below `abort` (m) after the first iterations."""
    first = []
    for name, p in hyps:
        # the screening iterations are coarse: they rank far-apart hypotheses, which fewer
        # vertices and points tell apart as well (`n_coarse`: 300 of 800 each)
        q, (sc, _, _) = tracker.icp(p, data, schedule[:split], ref=p, coarse=len(schedule) > split)
        first.append((sc, name, q, p))
    first.sort(key=lambda x: x[0])
    if abort is not None and first and not first[0][0] < abort:
        return []
    kept, rest = first[:keep], schedule[split:]
    if halve is not None and len(kept) > 1 and 0 < halve < len(rest):
        # successive halving: after `halve` more iterations only the better half goes on
        mid = []
        for sc, name, q, p in kept:
            q, (sc, _, _) = tracker.icp(q, data, rest[:halve], ref=p)
            mid.append((sc, name, q, p))
        mid.sort(key=lambda x: x[0])
        kept, rest = mid[:(len(mid) + 1) // 2], rest[halve:]
    out = []
    for sc, name, q, p in kept:
        if rest:
            q, (sc, _, _) = tracker.icp(q, data, rest, ref=p)
        out.append((sc, name, q))
    out.sort(key=lambda x: x[0])
    return out


def limb_alternatives(tracker: "Tracker", pose: np.ndarray, data: FrameData, limb: str, db: list) -> list:
    """(name, pose) hypotheses for one limb of `pose`: reset onto a free geodesic extremum
    (`ik_hypotheses`), or its angles taken from each of the (entry, pose) database poses
    `db`."""
    dofs = tracker.limb_dofs[limb]
    tag = limb.replace(" ", "-")
    out = list(ik_hypotheses(tracker, pose, data, [limb])[:1])
    for i, p in db:
        if np.abs(p[dofs] - pose[dofs]).max() < 0.05:
            continue                              # the limb is already there
        q = pose.copy()
        q[dofs] = p[dofs]
        out.append((f"db:{i}:{tag}", q))
    return out


def first_frame(tracker: "Tracker", data: FrameData, low: bool = False,
                current: np.ndarray | None = None) -> tuple[float, str, np.ndarray]:
    """The first frame (and, with low, a later one searched again: `TrackerSettings.relocalize`): named
    poses (with low, `search_poses` too) at four headings and database poses, screened after
    a short coarse fit (`screen`: `first_coarse` iterations); the `first_keep` best are
    fitted on to the end of the coarse-to-fine schedule and the one that explains the depth
    best wins, unless the same with its arms or its legs swapped (`swaps`, first_swaps)
    explains it better. current: with low and search_abort, the current fit's pose (3 + D,): when
    no screened hypothesis beats search_abort times its coarse score the search stops there and
    returns (inf, "aborted", current)."""
    s = tracker.settings
    extra = tuple(tracker.search_poses) if low else ()
    yaw0 = proposals.frame_heading(tracker, data) if s.search_parts else None
    seeded = proposals.hypotheses(tracker, data, yaw0)
    if yaw0 is not None and low and s.search_headings is not None:
        # the part labels give the heading, roughly (docs/experiments.md, "Searches and part
        # proposals (session 16)"): a later search tries its named and database poses at
        # search_headings headings from it
        grid = tuple(yaw0 + d for d in HEADINGS[:s.search_headings])
        seeded = [h for h in seeded if h[0].startswith("parts:db")]      # the grid has the rest
    else:
        grid = HEADINGS
    hyps = list(seeded)
    for yaw in grid:
        for name in (("rest", "relaxed", "walk") if yaw == grid[0] else ("relaxed", "walk")) + extra:
            p = tracker.named_poses[name].copy()
            p[tracker.k_yaw] += yaw
            hyps.append((name if yaw == 0.0 else f"{name}@{np.degrees(yaw):.0f}", tracker.place(p, data)))
        hyps += [(f"db:{i}", p) for i, p in database_poses(tracker, data, yaw, 1)]
    abort = None
    if low and current is not None and s.search_abort is not None:
        # the screening ranks the hypotheses on the coarse level; one that cannot beat the
        # current fit there has never won in the end on the training clips
        abort = s.search_abort * tracker.evaluate(current, data, coarse=True)[0]
    fitted = screen(tracker, hyps, data, INIT_SCHEDULE, keep=s.first_keep, split=s.first_coarse,
                    halve=s.search_halve if low else s.first_halve, abort=abort)
    if not fitted:
        return np.inf, "aborted", np.array(current, dtype=np.float64)
    best = min(((tracker.evaluate(p, data)[0], name, p) for _, name, p in fitted), key=lambda x: x[0])
    if s.first_swaps:
        # a swapped limb starts up to a limb's length off the depth: the reset schedule's coarse
        # gates, and one more fine iteration; both swaps are fitted to the end
        schedule = RESET_SCHEDULE + RESET_SCHEDULE[-1:]
        for _, name, p in screen(tracker, swaps(tracker, best[2]), data, schedule, keep=len(tracker.swap_dofs)):
            sc = tracker.evaluate(p, data)[0]
            if sc < best[0]:
                best = (sc, f"{best[1]}+{name}", p)
    return best


def swaps(tracker: "Tracker", pose: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The pose with both arms' (legs') angles swapped for their mirror images: a forearm
    bent towards the camera in front of the trunk looks the same to the depth whichever arm
    it is, and the coarse fit settles on either."""
    from ..body.motions import mirror_poses

    mirrored = mirror_poses(tracker.model, pose)
    out = []
    for name, dofs in tracker.swap_dofs.items():
        q = pose.copy()
        q[dofs] = mirrored[dofs]
        out.append((name, q))
    return out


def database_only(tracker: "Tracker", data: FrameData) -> tuple[float, str, np.ndarray]:
    """The database-only baseline: every frame on its own, from the `candidates` database
    poses nearest to its geodesic extrema at each of four headings, screened and refined
    (`screen`); no previous pose, no local tracking (Baak et al.'s look-up alone)."""
    if tracker.posedb is None:
        raise ValueError("the database-only tracker needs a pose database")
    hyps = [(f"db:{i}", p) for yaw in (0.0, np.pi / 2, -np.pi / 2, np.pi)
            for i, p in database_poses(tracker, data, yaw, tracker.settings.candidates)]
    if not hyps:                       # no extrema: the frame's points are too few
        hyps = [("rest", tracker.place(tracker.model.zero_pose(), data))]
    return screen(tracker, hyps, data, RESET_SCHEDULE, keep=1)[0]


def recover(tracker: "Tracker", pose, score, data: FrameData, lost: list[str], bad: bool = False):
    """Hypotheses for a frame whose local fit looks wrong. In turn, each refined and kept
    when it explains the depth best: when the fit is `bad` (much worse than usual: a jump,
    dropped frames), the previous pose moved onto the person's points; the database poses
    nearest to the frame's features, whole, at the current heading; then, one lost limb
    after the other, starting from the best so far, that limb reset onto a free geodesic
    extremum (`ik_hypotheses`) or to a database pose's limb angles. Unless the local fit is
    bad, a hypothesis must beat it by a margin (`switch_margin`): the score is noisy, and an
    unneeded switch makes the motion jitter. Each group of hypotheses is screened
    (`screen`): all get two ICP iterations, only the best of the group is refined to the end."""
    best = [score, "previous", pose]

    def consider(hyps, margin):
        if not hyps:
            return
        sc, name, q = screen(tracker, hyps, data, RESET_SCHEDULE, keep=1)[0]
        if _DEBUG:
            print(f"   {name}: {sc * 1000:.0f}")
        if sc < best[0] * margin:
            best[:] = [sc, name, q]

    db = database_poses(tracker, data, root_yaw(tracker.model, pose), tracker.settings.candidates)
    if bad:
        consider([("placed", tracker.place(tracker.state.previous, data))] + [(f"db:{i}", p) for i, p in db], 1.0)
    for limb in lost:
        # a limb reset must always win clearly: limbs against the trunk are ambiguous
        consider(limb_alternatives(tracker, best[2], data, limb, db), tracker.settings.switch_margin)
    return tuple(best)
