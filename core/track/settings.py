"""The tracker's tunables (`TrackerSettings`) and its fixed ICP schedules.

Everything here is chosen before a run and never changes during it; what changes is in
`core.track.state.TrackerState`. The numbers behind the defaults are in docs/experiments.md
("Tracker")."""
from __future__ import annotations

from dataclasses import dataclass, fields

# (gate m, robust scale m) per ICP iteration: the local fit, a look-up's hypotheses, and the first
# frame's (and a search's) coarse-to-fine fit, which ends at the local fit's finest gate
TRACK_SCHEDULE = ((0.15, 0.05), (0.10, 0.03), (0.07, 0.02), (0.05, 0.015))
RESET_SCHEDULE = ((0.2, 0.06), (0.12, 0.04), (0.07, 0.02), (0.05, 0.015))
INIT_SCHEDULE = ((0.35, 0.12),) * 3 + ((0.2, 0.07),) * 3 + ((0.12, 0.04),) * 3 + ((0.07, 0.02),) * 3 \
    + ((0.05, 0.015),) * 4

BACKENDS = ("auto", "numpy", "numba")

def local_schedule(n: int) -> tuple:
    """n ICP iterations of the local fit: TRACK_SCHEDULE, its finest gate repeated beyond it."""
    return TRACK_SCHEDULE[:n] + TRACK_SCHEDULE[-1:] * max(0, n - len(TRACK_SCHEDULE))

@dataclass(frozen=True)
class TrackerSettings:
    """Every tunable of the tracker, grouped below; the defaults are the shipped tracker.

    Budgets (counts). n_vertices: model vertices fitted (an area-uniform subset); n_points: depth
    points sampled per frame; n_soles: sole vertices kept above the floor (None: all ~600);
    n_coarse: vertices and points of the screening level (`search.screen`; None: the full
    budgets); candidates: database poses per look-up; seed: of the vertex subsets and the point
    sampling.

    The local fit (`Tracker.icp`). local_iterations: ICP iterations per frame, the last ones at
    TRACK_SCHEDULE's finest gate. Data residuals are normalised by the number of
    correspondences, so temporal (the pull towards the prediction, per (angle / 0.5 rad)^2 and
    (translation / 0.1 m)^2), weak_prior (hands and toes towards neutral, per rad^2) and the
    sole/floor weight are relative to the mean squared residual. point_weight: the point-to-point
    share next to point-to-plane (1); velocity: the damping of the constant-velocity prediction
    (0..1); damping: Levenberg-Marquardt's share of the diagonal; refresh: the pose Jacobian is
    recomputed every `refresh` iterations (in between the stale one still gives a descent
    direction); follow_centroid: the root's prediction follows the person's points.
    noise_scale: every ICP iteration's robust (Geman-McClure) scale is at least this times the
    frame's depth noise, measured on the person's pixels (`core.track.noise.depth_noise`; 0:
    the schedule's scales alone). A scale below the noise weighs down right pairs as if they were
    outliers; a time-of-flight sensor's few millimetres stay below the schedule's scales, a far
    structured-light person's 1-3 cm do not (docs/experiments.md, "What Kinect v1 noise costs
    the tracker (session 20)"). thin_weight: the depth points are sampled with probabilities
    proportional to (person pixels in the (2 thin_radius + 1)^2 window around each)^-thin_weight
    (0: uniformly), so that a limb a few pixels wide (an arm raised at 4 m) gets more of the
    n_points than its share of the pixels and the trunk's inside fewer
    (`core.track.sampling.point_sample`; docs/experiments.md, "Thin limbs in the point sample
    (session 21)").

    Holes (`Tracker.over_holes`). hole_neutral: in the fit statistics (the scores every
    hypothesis, arm check and search is judged by), a visible vertex over a hole in the depth
    is left out instead of counted as over background: a pixel without a reading inside a
    region of such pixels no larger than the person (a structured-light shadow, a thin forearm
    or a hand the sensor lost at 4 m), in a frame with at most hole_neutral times the person's
    pixel count of them (0: off). A frame with more (a time-of-flight sensor that reads nothing
    beyond its range, the background included) has none: its zeros are free space. Without it
    an arm raised over lost readings scores worse than the same arm lowered onto the trunk
    (tests/test_holes.py; docs/experiments.md, "Holes in the score (session 23)"). On since
    session 23, with arm_margin_tie (the same section).

    Look-ups (`search.recover`). A limb is lost when more than lost_share of its visible
    vertices sit in free space or over background by more than lost_m (m), two frames running;
    the fit is bad when its score exceeds bad_ratio times the median of the last 30 frames.
    Either asks the database, at most once per `cooldown` frames unless bad; with `backoff` the
    wait doubles after each look-up that changed nothing, up to max_cooldown frames, and a bad
    fit skips the wait only while look-ups for it help. A hypothesis replaces a good local fit
    only when its score is below switch_margin times the fit's.

    Extremum anchors (`search.anchors`, used with a database only). anchor_weight: the pull of a
    limb tip onto a free geodesic extremum (per m^2) in the first anchor_iterations iterations;
    an extremum is free when no vertex is within anchor_explained (m) and no tip, elbow, knee or
    head within anchor_min (m); it goes to the tip beyond anchor_mid x the limb's reach, else to
    the elbow (knee); anchor_gate: anchors only after a suspect frame (more than this share of
    the depth unexplained, a limb lost, or a bad fit; None: every frame).

    Searches (`search.first_frame`). first_coarse: coarse iterations over all of the first
    frame's hypotheses; first_keep: how many are then fitted to the end; first_halve /
    search_halve: successive halving of those in the first frame / a later search (None: all
    go to the end); first_swaps: the winner is also tried with its arms, and its legs, swapped.
    relocalize (m): a later frame whose local fit scores above this is searched like the first,
    at most once every relocalize_every frames (None: never; needs a database), and after each
    such search that found nothing better twice as long, up to relocalize_max_every frames (back
    to relocalize_every when one wins; off by default, relocalize_max_every equal to
    relocalize_every: with the backoff, trackers lost on held-out clips stayed lost;
    docs/experiments.md, "Search backoff (session 15)"); relocalize_noise: the mark is at least
    this times the frame's measured depth noise (`core.track.noise.depth_noise`; 0: the fixed
    mark): a right fit's score grows with the noise, so a far structured-light person would be
    searched in most frames for nothing; below 2 cm of noise (time of flight, Kinect v1 within
    3.5 m) the fixed mark decides. Off by default: faster on a far Kinect v1 person, but a
    tracker lost there then stays lost longer (docs/experiments.md, "What Kinect v1 noise
    costs the tracker (session 20)"); search_low: those searches also try a seated and a crouched pose.
    relocalize_ratio: the mark follows the fit's own reference (None:
    the fixed `relocalize` alone): after a search that found nothing better, the score it failed
    to beat is what a right fit scores at this distance and sensor (it grows with the distance
    and the sensor's noise), and the next search waits for a score above relocalize_ratio times
    it (and above `relocalize`), though never above relocalize_cap (m); a search that wins puts
    the fixed mark back. search_parts: the first frame's and the searches' hypotheses also come
    from the part forest's proposals (`core.track.proposals`: the named poses and the nearest
    database poses at the heading the left and right parts give); with search_headings (1-4), a
    later search tries its named and database poses only at that many headings from the parts'
    one (itself, then +-90 deg, then the opposite) instead of the first frame's four.
    search_parts_pixels: person pixels the forest labels per search (a deterministic stride over
    them). All three off by default: search_parts with relocalize_ratio tracked the training
    clips better and a far Kinect v1 person faster, but a time-of-flight one slower, and made the
    project's bench worse (its side-on runner: the forest does not tell a side-on person's sides
    apart); relocalize_ratio alone was faster but less accurate (docs/experiments.md, "Searches
    and part proposals (session 16)").

    The backward pass (`core.track.backward`). revisit_iterations: ICP iterations of each of its
    local fits (None: local_iterations); revisit_refine: the frame's own forward pose is refined
    too and the better fit kept.

    Segmentation of a sequence (`core.track.tracker.track_sequence`). reject_mixed: depth
    readings that agree with too few of their neighbours (`core.fit.segment.mixed_pixels`: a
    time-of-flight sensor's flying pixels between the person and the wall) are dropped before the
    person is found and followed; None (the default): only when those round the first person
    found number over 5 % of its pixels (`core.track.tracker.MIXED_SHARE`), so a
    structured-light sequence is tracked as before: there the rejection only changes which points
    are sampled, and always on it made the synthetic walk of tests/test_track.py worse
    (docs/experiments.md, "Held-out tracking (session 14)"). follow_join_depth: the person
    followed from frame to frame is the regions whose neighbouring depths agree
    (`core.fit.segment.follow_person`'s join_depth), not every pixel of the depth range that
    touches it: a wall within the depth range then joins only through pixels that agree in depth
    with both, which flying pixels the rejection missed rarely do. Off by default: on the
    training renders the rejection alone held the person, and the joining lost hands held
    against the thighs in Kinect v1 frames (the same section). follow_attach_px (0: off): a
    region of the followed frame that does not overlap the previous person is kept when it lies
    within this many pixels of the person at the person's depth there (`follow_person`'s
    attach_px): a hand a few pixels wide, parted from its forearm by missing or rejected edge
    readings, that has moved further than its width since the frame before. Off by default: it
    keeps most of such a hand's readings, but did not change the error on the training clips
    with the forest's labels (docs/experiments.md, "Segmentation and labels of thin arms
    (session 22)").

    Free space (`Tracker.icp`). free_space: the weight of the pull on a visible vertex the
    camera sees through, relative to a data correspondence's (0: off): in front of the person's
    depth by more than free_space_ahead (m) it goes back along its ray, over pixels
    free_space_px (px) or more off the person's silhouette towards the nearest person pixel. Off
    by default: on the held-out training renders it made the error worse (docs/experiments.md,
    "Held-out tracking (session 14)").

    Arm re-initialization (`core.track.limbs.arm_check`, with a database only): each arm in turn
    is tried as the other arm mirrored, a relaxed arm, the database poses' arms, a reset onto a
    free extremum and the arm of arm_history frames ago, fitted with the rest of the body held;
    one replaces the arm when its score is below arm_margin times the current one's and it leaves
    at least arm_gain (a share of the sampled points) less of the depth unexplained (an arm moved
    where the camera cannot see it drops its residuals from the score, so the score alone would
    hide arms). The best arm_keep after the screening are scored. It runs every arm_every frames
    of the forward pass (0: never; each check costs several local fits), on every suspect
    frame with arm_suspect (most frames of a far-away person: too slow), after the first frame's
    and a later search with arm_first, and on every arm_backward-th frame of the backward pass
    (0: never). The defaults keep the forward pass near its speed and put the per-frame checks in
    the offline backward pass (docs/experiments.md, "Arms and hands (session 15)").
    arm_margin_tie (None: off; on since session 23): an alternative also replaces the arm when it scores below
    arm_margin_tie times the current one and leaves arm_gain_tie less of the depth unexplained:
    a far Kinect v1 person's arm laid in front of the trunk and the arm swung back beside it
    score within a few per cent of each other, and the one beside the trunk explains its outline
    (docs/experiments.md, "A runner's far arm under Kinect v1 noise (session 23)").
    arm_canonical: names of fixed arms the arm check also tries (`core.body.motions.arm_poses`:
    "raised", "out", "forward"; () none). arm_own (m, 0: off): the alternatives named in
    arm_own_starts (their names' first part: "raised", "mirror", "ik", ...) are first fitted,
    with wide gates and the rest of the body held, onto the frame's points that no seen vertex
    outside the arms lies within arm_own of and that lie within the arm's reach
    (`core.track.limbs.own_points`). An arm the fit holds folded at its joint limits while the
    real one is raised is far from every alternative made from the current pose (the mirror of
    a folded arm is folded too), and from a fixed raised arm the gated pairs on all the points
    hold it on the trunk. On since session 24 (docs/experiments.md, "Arms folded at the limits
    (session 24)").

    Body parts (`core.track.part_pairs`). parts: label the frame's sampled points with the part
    forest (`core.track.parts`) and pair each fitted vertex, in the Gauss-Newton terms, only with
    points of its own part or a neighbouring one; parts_min_prob: points whose most probable part
    is less likely than this pair with any vertex; parts_arms_only: restrict only the vertices of
    the upper arms, forearms and hands (the trunk and legs pair as without parts);
    parts_arm_check: the arm check's limb refits (`core.track.limbs`) pair with the restriction
    too (False: without it; with it a far arm seen side-on, with few points of its own, is
    dragged onto the near arm's points the forest calls the far arm's); parts_fallback: a vertex
    or point without a compatible pair within the gate takes its unrestricted nearest one;
    parts_smooth (px, 0: off): every person pixel is labelled and each sampled point takes the
    forest's probabilities averaged over the person pixels of its (2 parts_smooth + 1)^2 window
    (`core.track.part_pairs.smooth_probs`): Kinect v1 noise on a far person scatters single
    wrong labels, arm parts among them, over the trunk (docs/experiments.md, "A runner's far arm
    under Kinect v1 noise (session 23)"). (docs/parts.md.)

    Hidden arms (`Tracker.hidden_limbs`). An arm is hidden in a pose when fewer than hidden_share
    of its fitted vertices are seen against the frame's depth (behind the trunk, seen side-on).
    hidden_prior: in the local fits (forward and backward) a hidden arm's DOFs are pulled towards
    the prediction by this much more (per rad^2; 0: off; `Tracker.hidden_arms`).
    parts_hidden_off: a frame whose prediction has an arm hidden is fitted without the part
    labels (the forest labels a side-on person's sides alike; `Tracker.side_on_labels`).
    free_space_arms: the free-space term (`free_space` > 0) acts on the arms' vertices only.
    arm_swap: the arm check first tries both arms swapped for each other's mirror images
    (`core.track.limbs.arm_swap`) when neither arm is hidden and the part labels near the arms
    say the other side by arm_swap_votes (a share of the voting points) or more; the swap is
    kept when it scores below arm_swap_margin times the current pose and the labels agree with
    it better. All off: none made the training clips' hands better (whether an arm is hidden
    depends on the tracker's own, possibly wrong, pose; docs/experiments.md, "Hands and hidden
    arms (session 17)").

    Clavicles (`Tracker._clavicle_limits`). clavicle_drop (deg): how far each clavicle may turn
    down from the model's level rest in the tracker's fits (its kernels' limit on the lowering
    DOF, the model's own limits unchanged; None: the model's 30 deg); people hardly lower theirs,
    and a fit that does drops the whole arm chain (docs/experiments.md, "Why arms are lost
    (session 18)"). clavicle_prior: an extra pull of the clavicles' DOFs towards the prediction
    in every local fit (per rad^2; 0: off); arm_keep_clavicle: the arm check's database and
    relaxed-arm hypotheses keep the current clavicles. Both off: clavicle_prior made the
    training clips worse, arm_keep_clavicle changed little (the same section).

    database_only: no local tracking, every frame from the database alone (the benchmark's
    second baseline). backend: the kernels, "numba" (compiled), "numpy" (the reference, the same
    results to rounding) or "auto" (numba when it can be imported).

    search_abort: a later search (`search.first_frame` with low) stops after its screening when
    no screened hypothesis scores below search_abort times the current fit's score on the same
    coarse level (`Tracker.evaluate` with coarse): a search whose hypotheses cannot beat the fit is not
    fitted to the end (None: every search runs to the end). Off by default: it makes a far
    person's forward pass faster, but fewer dropped frames were recovered on the wide scene set
    and the project's side-on runner was lost (docs/experiments.md, "Forward-pass speed (session
    17)")."""

    n_vertices: int = 800
    n_points: int = 800
    n_soles: int | None = None
    n_coarse: int | None = 300
    local_iterations: int = 5
    revisit_iterations: int | None = 12
    revisit_refine: bool = True
    candidates: int = 2
    seed: int = 0
    temporal: float = 3e-6
    velocity: float = 0.5
    lost_m: float = 0.06
    lost_share: float = 0.35
    hole_neutral: float = 4.0
    damping: float = 0.0
    refresh: int = 4
    first_keep: int = 4
    first_coarse: int = 4
    first_halve: int | None = None
    search_halve: int | None = 4
    first_swaps: bool = True
    cooldown: int = 10
    max_cooldown: int = 20
    backoff: bool = False
    switch_margin: float = 0.85
    bad_ratio: float = 1.5
    point_weight: float = 0.2
    weak_prior: float = 1e-4
    database_only: bool = False
    follow_centroid: bool = True
    anchor_weight: float = 0.1
    anchor_explained: float = 0.16
    anchor_iterations: int = 4
    anchor_min: float = 0.15
    anchor_mid: float = 0.65
    anchor_gate: float | None = 0.10
    relocalize: float | None = 0.10
    relocalize_every: int = 3
    relocalize_max_every: int = 3
    search_low: bool = True
    backend: str = "auto"
    reject_mixed: bool | None = None
    free_space: float = 0.0
    free_space_px: float = 2.0
    free_space_ahead: float = 0.05
    follow_join_depth: bool = False
    follow_attach_px: int = 0
    arm_every: int = 10
    arm_suspect: bool = False
    arm_first: bool = True
    arm_backward: int = 1
    arm_margin: float = 0.95
    arm_keep: int = 1
    arm_gain: float = 0.01
    arm_margin_explained: float = 0.99
    arm_gain_explained: float = 0.03
    arm_history: tuple = (5, 15)
    arm_margin_tie: float | None = 1.02
    arm_gain_tie: float = 0.015
    arm_canonical: tuple = ("raised",)
    arm_own: float = 0.05
    arm_own_starts: tuple = ("raised", "mirror")
    parts: bool = True
    parts_min_prob: float = 0.0
    parts_arms_only: bool = True
    parts_arm_check: bool = False
    parts_fallback: bool = False
    parts_smooth: int = 0
    relocalize_ratio: float | None = None
    relocalize_cap: float = 0.15
    search_parts: bool = False
    search_headings: int | None = None
    search_parts_pixels: int = 1500
    search_abort: float | None = None
    hidden_prior: float = 0.0
    hidden_share: float = 0.15
    free_space_arms: bool = False
    arm_swap: bool = False
    arm_swap_votes: float = 0.2
    arm_swap_margin: float = 1.0
    parts_hidden_off: bool = False
    arm_keep_clavicle: bool = False
    clavicle_prior: float = 0.0
    clavicle_drop: float | None = 10.0
    noise_scale: float = 1.5
    relocalize_noise: float = 0.0
    thin_weight: float = 2.5
    thin_radius: int = 3

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        for name in ("arm_canonical", "arm_own_starts"):
            value = getattr(self, name)
            if isinstance(value, str):                    # "raised,out" from the command line
                object.__setattr__(self, name, tuple(n for n in value.split(",") if n))
        unknown = set(self.arm_canonical) - {"raised", "out", "forward"}
        if unknown:
            raise ValueError(f"arm_canonical takes raised, out and forward, got {sorted(unknown)}")

    @property
    def schedule(self) -> tuple:
        """The local fit's (gate, scale) schedule, forward."""
        return local_schedule(self.local_iterations)

    @property
    def revisit_schedule(self) -> tuple:
        """The backward pass's local fit schedule."""
        return local_schedule(self.revisit_iterations or self.local_iterations)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The settings' names (the keyword arguments of `Tracker` and `track_sequence`)."""
        return tuple(f.name for f in fields(cls))
