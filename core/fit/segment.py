"""Find the person in a depth frame: depth band, floor removal, connected components, a
person-sized choice.

Input is in camera coordinates (OpenCV: x right, y down, z forward, metres): an organized grid
(H, W, 3) from `core.io.depth.unproject` or an organized PCD, or an unorganized cloud (N, 3).

Steps and rules (defaults in the signature of `segment_person`):
1. Depth band: keep readings with near <= z <= far.
2. Floor: RANSAC (seeded; all hypotheses scored at once on a subsample) for the plane with the
   most points within `floor_tol`, minus the points below it, whose upward normal lies within
   `floor_max_tilt_deg` of the camera's up (-y: the camera is roughly level) and that has the
   camera above it. It counts only if large: >= `floor_min_fraction` of the band, spread over
   >= ~0.5 m both ways in the plane, with < 5 % of the band below it. Points within `floor_tol` of
   it, or below it, are removed.
3. Components: grid neighbours (4- or 8-connected) join when |dz| < max(join_abs, join_rel * z);
   cloud points join when closer than `radius` (cKDTree radius graph). Both via csgraph.
   A component wider than `split_width` whose top profile (across the line of sight) has two or
   more heads (a peak with shoulders 0.12-0.6 m lower on both sides, peaks >= 0.3 m apart; a
   raised hand has spread legs or nothing beside it, so it is no head) is split
   between the heads (nearest head on the floor plane) when >= 2 of the parts are person-sized:
   people standing side by side at one depth touch in the image. Conversely, two components
   that are not person-sized alone but are together, with overlapping pixel columns, at most a
   few pixels apart vertically and at a similar depth, are joined (`merge_fragments`): a walker
   cut into legs and a "floating" upper body. A segment inside a nearer person's pixel box and
   at least 0.5 m behind them is background seen through a gap (`seen_through`): the wall
   between the legs, cut off from the rest of the wall by the person.
4. Person-sized: >= min_points points (for grids scaled by the image area relative to 640x480);
   robust extents (0.5-99.5 % along up, 1-99 % across) with up = the floor normal (else -y):
   height <= max_height; width <= max(max_width, 1.1 * height) (arms out: a T-pose spans about
   the body's height) and >= 0.1 m (no slivers); depth along the view <= max_width; height >=
   min_height, except for a person cut by the top or bottom of the view, who needs only
   `min_visible_height` visible (a close person whose feet or head are out of view). With a floor,
   the lowest point must be within `max_floor_gap` of it unless the bottom is cut (people stand
   on the floor).
   Cut by the view ("truncated", a graceful result): the component reaches an image side, or the
   strip between it and that side is the sensor's blank rim (<= 8 % of the image size and < 5 %
   readings; Kinect's registered depth has such a rim). Clouds are projected with the camera and
   judged the same way (a cloud much sparser than one point per pixel may look cut; without a
   camera a cloud is never truncated).
5. Choice: the person-sized segment containing `pixel` (u, v) (or the majority one within 3 px
   when the pixel has no reading or hits a small fragment); else the one covering most of a small
   window (2 % of the image size) at the image centre; else the only person-sized one. Several
   and none at the centre, or nobody: InputError naming `source`, listing what was found.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..io.camera import Camera
from ..errors import InputError

UP_CAMERA = np.array([0.0, -1.0, 0.0])   # a level camera's up in the OpenCV frame
REF_PIXELS = 640 * 480
MIN_WIDTH = 0.1     # m: narrower segments are slivers (grazing sides of boxes, mixed pixels)


@dataclass
class Segmentation:
    """The person found in a frame (camera coordinates, metres).

    points (M, 3); normals (M, 3) unit, facing the camera (0 where the grid gives none); pixels
    (M, 2) int (u, v), or None for a cloud without camera; mask (H, W) bool or None (clouds);
    indices (M,) rows of the input (row-major pixel index v * W + u for grids); floor (a, b, c, d)
    with a x + b y + c z + d = 0, (a, b, c) the unit up normal, d the camera's height above it, or
    None. candidates: every person-sized segment, nearest first, as dicts with pixel (u, v) (a
    pixel inside it, to pass back as `pixel`), distance_m (median z), points, height_m (visible
    extent along up), width_m, truncated, cut_sides; chosen: index of the person in candidates.
    person_pixel_bbox (u0, v0, u1, v1) inclusive, or None; truncated: partly out of view, through
    the image sides in cut_sides ('left', 'right', 'top', 'bottom'). top_above_floor_m: height of
    the top of the person above the floor (its stature when the head is in view), or None.
    depth: the whole frame's depth image (H, W) m the person was found in, when the caller keeps
    it (a tracked sequence: what the camera sees past the person), else None. feet_points (n, 3):
    the feet's points next to the floor (`core.fit.toes.low_foot_points`) when the caller asked
    for them, else None.
    """

    points: np.ndarray
    normals: np.ndarray
    pixels: np.ndarray | None
    mask: np.ndarray | None
    floor: tuple[float, float, float, float] | None
    candidates: list[dict]
    chosen: int
    indices: np.ndarray
    person_pixel_bbox: tuple[int, int, int, int] | None
    truncated: bool
    cut_sides: tuple[str, ...] = ()
    height_m: float = 0.0
    width_m: float = 0.0
    distance_m: float = 0.0
    top_above_floor_m: float | None = None
    stats: dict = field(default_factory=dict)
    depth: np.ndarray | None = None
    feet_points: np.ndarray | None = None


def segment_person(points: np.ndarray, valid: np.ndarray | None = None, camera: Camera | None = None,
                   pixel: tuple[int, int] | None = None, near: float = 0.5, far: float = 6.0, *,
                   source=None, normals: np.ndarray | None = None, remove_floor: bool = True,
                   floor_tol: float = 0.025, floor_max_tilt_deg: float = 30.0,
                   floor_min_fraction: float = 0.02, join_abs: float = 0.04, join_rel: float = 0.02,
                   connectivity: int = 4, radius: float = 0.05, min_points: int = 500,
                   min_height: float = 0.8, max_height: float = 2.3, max_width: float = 1.5,
                   min_visible_height: float = 0.5, max_floor_gap: float | None = 0.5,
                   split_width: float = 0.6, seed: int = 0) -> Segmentation:
    """Segment the person in an organized grid (H, W, 3) (`valid` (H, W) optional; always also
    finite and z > 0) or an unorganized cloud (N, 3) (`normals` (N, 3) optional, else estimated;
    `camera` needed for `pixel` and for truncation). `source` names the input in errors. See the
    module docstring for the rules."""
    P = np.asarray(points, dtype=np.float64)
    rules = dict(min_height=min_height, max_height=max_height, max_width=max_width,
                 min_visible_height=min_visible_height, max_floor_gap=max_floor_gap)
    opts = dict(source=source, near=near, far=far, remove_floor=remove_floor, floor_tol=floor_tol,
                floor_max_tilt_deg=floor_max_tilt_deg, floor_min_fraction=floor_min_fraction,
                split_width=split_width, seed=seed, rules=rules)
    if P.ndim == 3 and P.shape[2] == 3:
        H, W = P.shape[:2]
        rules["min_points"] = max(20, int(round(min_points * H * W / REF_PIXELS)))
        return _segment_grid(P, valid, camera, pixel, join_abs=join_abs, join_rel=join_rel,
                             connectivity=connectivity, **opts)
    if P.ndim == 2 and P.shape[1] == 3:
        rules["min_points"] = min_points
        return _segment_cloud(P, normals, camera, pixel, radius=radius, **opts)
    raise ValueError(f"points must be (H, W, 3) or (N, 3), got {P.shape}")


# --- floor -----------------------------------------------------------------------------------

def fit_floor(points: np.ndarray, tol: float = 0.025, max_tilt_deg: float = 30.0,
              min_fraction: float = 0.02, n_hypotheses: int = 400, max_sample: int = 6000,
              seed: int = 0) -> np.ndarray | None:
    """The floor plane (a, b, c, d) of points (N, 3) in camera coordinates, or None.

    (a, b, c) is the unit normal pointing up (within max_tilt_deg of -y), d > 0 the camera height.
    RANSAC: n_hypotheses 3-point planes scored together on a subsample by inliers (|dist| < tol)
    minus points below; the best is refined by least squares on its inliers.
    """
    N = len(points)
    if N < 50:
        return None
    rng = np.random.default_rng(seed)
    S = points if N <= max_sample else points[rng.choice(N, max_sample, replace=False)]
    idx = rng.integers(0, len(S), size=(n_hypotheses, 3))
    p0, p1, p2 = S[idx[:, 0]], S[idx[:, 1]], S[idx[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    p0 = p0[ok]
    n *= np.where(n @ UP_CAMERA < 0, -1.0, 1.0)[:, None]     # orient up
    d = -np.einsum("kj,kj->k", n, p0)
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    ok = (n @ UP_CAMERA >= cos_tilt) & (d > 0.05)              # level-ish, camera above it
    if not ok.any():
        return None
    n, d = n[ok], d[ok]
    dist = S @ n.T + d                                          # (S, K)
    # a horizontal slice through walls and people has many points below it; the floor has none
    score = (np.abs(dist) < tol).sum(axis=0) - (dist < -tol).sum(axis=0)
    best = int(np.argmax(score))
    plane = np.r_[n[best], d[best]]
    for _ in range(3):                                          # least-squares refinement
        inl = np.abs(points @ plane[:3] + plane[3]) < tol
        if inl.sum() < 3:
            return None
        Q = points[inl]
        c = Q.mean(axis=0)
        nn = np.linalg.svd(Q - c, full_matrices=False)[2][2]
        nn = -nn if nn @ UP_CAMERA < 0 else nn
        plane = np.r_[nn, -nn @ c]
    dist = points @ plane[:3] + plane[3]
    inl = np.abs(dist) < tol
    if (plane[:3] @ UP_CAMERA < cos_tilt or plane[3] <= 0.05 or inl.sum() < max(50, min_fraction * N)
            or (dist < -3 * tol).sum() > 0.05 * N):
        return None
    # a floor is an area, not a line: it spreads both ways in the plane (std 0.15 m ~ 0.5 m wide)
    Q = points[inl][:: max(1, int(inl.sum()) // 5000)]
    Q = Q - Q.mean(axis=0)
    Q = Q - np.outer(Q @ plane[:3], plane[:3])
    s = np.linalg.svd(Q, full_matrices=False, compute_uv=False) / math.sqrt(len(Q))
    if s[1] < 0.15:
        return None
    return plane


# --- segment statistics and rules ------------------------------------------------------

def _frame(up: np.ndarray, centroid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal unit axes: across the line of sight (width, to the right) and along it (depth)."""
    view = centroid - (centroid @ up) * up
    view = view / np.linalg.norm(view) if np.linalg.norm(view) > 1e-9 else np.array([0.0, 0, 1])
    across = np.cross(view, up)
    return across / np.linalg.norm(across), view


def _extents(Q: np.ndarray, up: np.ndarray, floor: np.ndarray | None) -> dict:
    across, view = _frame(up, np.median(Q, axis=0))
    lo, hi = np.percentile(Q @ up, [0.5, 99.5])
    w = np.percentile(Q @ across, [1, 99])
    dp = np.percentile(Q @ view, [1, 99])
    out = dict(height_m=float(hi - lo), width_m=float(w[1] - w[0]), depth_m=float(dp[1] - dp[0]),
               distance_m=float(np.median(Q[:, 2])), points=int(len(Q)),
               bottom_above_floor_m=None, top_above_floor_m=None)
    if floor is not None:
        out["bottom_above_floor_m"] = float(lo + floor[3])
        out["top_above_floor_m"] = float(hi + floor[3])
    return out


def _judge(st: dict, min_points, min_height, max_height, max_width, min_visible_height,
           max_floor_gap) -> str:
    """Why a segment is not person-sized ('' when it is)."""
    cut = st["cut_sides"]
    if st["points"] < min_points:
        return f"only {st['points']} points (< {min_points})"
    if st["height_m"] > max_height:
        return f"{st['height_m']:.2f} m tall (> {max_height} m)"
    wmax = max(max_width, 1.1 * st["height_m"])
    if st["width_m"] > wmax:
        return f"{st['width_m']:.2f} m wide (> {wmax:.2f} m)"
    if st["width_m"] < MIN_WIDTH:
        return f"{st['width_m']:.2f} m wide: a sliver (< {MIN_WIDTH} m)"
    if st["depth_m"] > max_width:
        return f"{st['depth_m']:.2f} m deep along the view (> {max_width} m)"
    vert_cut = "top" in cut or "bottom" in cut
    need = min_visible_height if vert_cut else min_height
    if st["height_m"] < need:
        return f"{st['height_m']:.2f} m tall (< {need} m{' visible' if vert_cut else ''})"
    gap = st["bottom_above_floor_m"]
    if max_floor_gap is not None and gap is not None and "bottom" not in cut and gap > max_floor_gap:
        return f"floats {gap:.2f} m above the floor (> {max_floor_gap} m)"
    return ""


def _describe(st: dict) -> str:
    px = f"pixel {tuple(st['pixel'])}, " if st.get("pixel") is not None else ""
    cut = f", cut at the {'/'.join(st['cut_sides'])}" if st.get("cut_sides") else ""
    return (f"{px}{st['distance_m']:.2f} m away, {st['points']} points, {st['height_m']:.2f} m tall, "
            f"{st['width_m']:.2f} m wide{cut}")


def _listing(people: list[dict]) -> str:
    return "; ".join(f"#{i + 1}: {_describe(s)}" for i, s in enumerate(people))


def _candidate(st: dict) -> dict:
    keys = ("pixel", "distance_m", "points", "height_m", "width_m", "truncated", "cut_sides")
    return {k: st[k] for k in keys}


def head_split(Q: np.ndarray, up: np.ndarray, bin_m: float = 0.05, min_sep: float = 0.3,
               min_dip: float = 0.12, max_drop: float = 0.6) -> list[np.ndarray] | None:
    """Split a segment's points (M, 3) between two or more heads, or None when it has one head.

    The top profile is the 98th-percentile height per `bin_m` bin across the line of sight. A
    head is a profile maximum within +-0.15 m, with shoulders at least `min_dip` and at most
    `max_drop` lower on both sides within 0.35 m (a raised hand has the spread legs, or nothing,
    on its outer side), and >= `min_sep` from a higher head. Points go to the nearest head on the
    floor plane. Returns index arrays, one per head.
    """
    across, view = _frame(up, np.median(Q, axis=0))
    a, h, dv = Q @ across, Q @ up, Q @ view
    b = np.floor((a - a.min()) / bin_m).astype(np.int64)
    nb = int(b.max()) + 1
    if nb < 6:
        return None
    order = np.lexsort((h, b))
    cnt = np.bincount(b, minlength=nb)
    start = np.r_[0, np.cumsum(cnt)[:-1]]
    top = np.full(nb, -np.inf)
    has = cnt >= 3
    top[has] = h[order[start[has] + np.floor(0.98 * (cnt[has] - 1)).astype(np.int64)]]
    r = int(round(0.15 / bin_m))
    s = int(round(0.35 / bin_m))
    pad = np.r_[np.full(s, -np.inf), top, np.full(s, -np.inf)]
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * s + 1)            # (nb, 2s+1)
    is_max = has & (top >= win[:, s - r:s + r + 1].max(axis=1))
    left = win[:, :s - 1]            # bins 0.35 m .. 0.1 m to the left
    right = win[:, s + 2:]           # 0.1 m .. 0.35 m to the right
    fin = np.where(np.isfinite(left), left, np.inf).min(axis=1)
    fin_r = np.where(np.isfinite(right), right, np.inf).min(axis=1)
    # a raised hand is a profile maximum too, but beside it (away from the body) the profile falls
    # far: to spread legs, or nothing at all. Beside a head, the shoulders are a few dm lower
    heads = np.flatnonzero(is_max & (fin <= top - min_dip) & (fin_r <= top - min_dip)
                           & (fin >= top - max_drop) & (fin_r >= top - max_drop))
    chosen: list[int] = []
    for k in heads[np.argsort(-top[heads])]:
        if all(abs(k - j) * bin_m >= min_sep for j in chosen):
            chosen.append(int(k))
    if len(chosen) < 2:
        return None
    centres = []
    for k in chosen:
        near_top = (np.abs(b - k) <= 1) & (h >= top[k] - 0.2)
        centres.append((np.median(a[near_top]), np.median(dv[near_top])))
    C = np.array(centres)
    d2 = (a[:, None] - C[None, :, 0]) ** 2 + (dv[:, None] - C[None, :, 1]) ** 2
    owner = np.argmin(d2, axis=1)
    return [np.flatnonzero(owner == i) for i in range(len(chosen))]


def merge_fragments(segs: list[dict], stats_of, rules, max_gap_px: int = 6, max_dz: float = 0.35) -> list[dict]:
    """Join segments that are not person-sized alone but are as one: a walker whose legs a depth
    step (a knee forward, noise) or the floor band cut from the upper body gives a too-short
    pair of legs and an upper body floating above the floor. Two such fragments join when their
    pixel boxes overlap across and are at most `max_gap_px` apart up and down, their median
    depths differ by < `max_dz` m, and the union passes the person-size rules. Repeats until
    nothing more joins; segments without a pixel box (clouds without camera) are left alone."""
    segs = list(segs)
    changed = True
    while changed:
        changed = False
        bad = [i for i, st in enumerate(segs) if st["reason"] and st.get("bbox") is not None]
        for ia in bad:
            for ib in bad:
                if ib <= ia:
                    continue
                A, B = segs[ia]["bbox"], segs[ib]["bbox"]
                across = min(A[2], B[2]) - max(A[0], B[0]) >= 0
                gap = max(A[1], B[1]) - min(A[3], B[3])
                if not across or gap > max_gap_px or abs(segs[ia]["distance_m"] - segs[ib]["distance_m"]) >= max_dz:
                    continue
                st = stats_of(np.concatenate([segs[ia]["idx"], segs[ib]["idx"]]))
                st["reason"] = _judge(st, **rules)
                if not st["reason"]:
                    st["merged_from"] = 2
                    segs[ia] = st
                    del segs[ib]
                    changed = True
                    break
            if changed:
                break
    return segs


def _segments(members_of, stats_of, points_of, up, rules, split_width) -> list[dict]:
    """Segment dicts (stats + 'reason' + 'idx') of components, splitting merged people by heads
    and joining a person's fragments (`merge_fragments`)."""
    out = []
    for idx in members_of:
        st = stats_of(idx)
        st["reason"] = _judge(st, **rules)
        if st["width_m"] > split_width and st["points"] >= 2 * rules["min_points"]:
            parts = head_split(points_of(idx), up)
            if parts:
                sts = [stats_of(idx[p]) for p in parts]
                for s in sts:
                    s["reason"] = _judge(s, **rules)
                if sum(not s["reason"] for s in sts) >= 2:
                    for s in sts:
                        s["split_from_width_m"] = st["width_m"]
                    out.extend(sts)
                    continue
        out.append(st)
    return seen_through(merge_fragments(out, stats_of, rules))


def seen_through(segs: list[dict], min_behind: float = 0.5) -> list[dict]:
    """Mark as not person-sized the segments seen through a gap in a nearer person: a
    person-sized segment whose pixel box lies inside a nearer person-sized segment's box and whose
    median depth is at least `min_behind` m farther. The wall between a person's legs (or between
    an arm and the trunk) is cut from the rest of the wall by the person and the floor removal,
    and can be person-sized; when the image centre falls in that gap it was taken for the person
    (a tall person 2 m from the camera before a wall 4.7 m away). Segments without a pixel box
    (clouds without camera) are left alone."""
    people = [s for s in segs if not s["reason"] and s.get("bbox") is not None]
    for s in people:
        u0, v0, u1, v1 = s["bbox"]
        for t in people:
            if t is s or t["reason"] or t["distance_m"] > s["distance_m"] - min_behind:
                continue
            a0, b0, a1, b1 = t["bbox"]
            if a0 <= u0 and b0 <= v0 and u1 <= a1 and v1 <= b1:
                s["reason"] = (f"seen through a gap in a nearer person ({t['distance_m']:.2f} m away): "
                               f"background, not a person")
                break
    return segs


# --- organized grids ---------------------------------------------------------------------

def grid_components(P: np.ndarray, keep: np.ndarray, join_abs: float = 0.04, join_rel: float = 0.02,
                    connectivity: int = 4) -> np.ndarray:
    """Labels (H, W) int (-1 where not kept, else 0..C-1) of grid components: neighbours join when
    both are kept and |dz| < max(join_abs, join_rel * z)."""
    H, W = keep.shape
    z = P[..., 2]
    ids = np.arange(H * W).reshape(H, W)
    offsets = [(0, 1), (1, 0)] + ([(1, 1), (1, -1)] if connectivity == 8 else [])
    rows, cols = [], []
    for dv, du in offsets:
        a = (slice(0, H - dv), slice(max(0, -du), W - max(0, du)))
        b = (slice(dv, H), slice(max(0, du), W - max(0, -du)))
        za, zb = z[a], z[b]
        ok = keep[a] & keep[b] & (np.abs(za - zb) < np.maximum(join_abs, join_rel * np.minimum(za, zb)))
        rows.append(ids[a][ok])
        cols.append(ids[b][ok])
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = sparse.csr_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(H * W, H * W))
    _, lab = connected_components(g, directed=False)
    out = np.full(H * W, -1, dtype=np.int64)
    kept = keep.ravel()
    _, inv = np.unique(lab[kept], return_inverse=True)
    out[kept] = inv.ravel()
    return out.reshape(H, W)


def _cut_sides_grid(bbox, raw_valid: np.ndarray, rim_frac=0.08, rim_valid=0.05) -> tuple[str, ...]:
    """Image sides a segment with pixel bbox (u0, v0, u1, v1) is cut by (see module docstring)."""
    u0, v0, u1, v1 = bbox
    H, W = raw_valid.shape
    strips = (("left", raw_valid[v0:v1 + 1, :u0], u0, W), ("right", raw_valid[v0:v1 + 1, u1 + 1:], W - 1 - u1, W),
              ("top", raw_valid[:v0, u0:u1 + 1], v0, H), ("bottom", raw_valid[v1 + 1:, u0:u1 + 1], H - 1 - v1, H))
    return tuple(side for side, strip, gap, size in strips
                 if gap == 0 or (gap <= rim_frac * size and strip.mean() < rim_valid))


def _segment_grid(P, valid, camera, pixel, *, source, near, far, remove_floor, floor_tol,
                  floor_max_tilt_deg, floor_min_fraction, join_abs, join_rel, connectivity,
                  split_width, seed, rules):
    H, W = P.shape[:2]
    if camera is not None and (W, H) != (camera.width, camera.height):
        raise InputError(source, f"the point grid is {W}x{H} but the intrinsics are "
                                 f"{camera.width}x{camera.height}")
    finite = np.isfinite(P).all(axis=2)
    raw = finite & (np.where(finite, P[..., 2], 0) > 0)
    if valid is not None:
        raw &= np.asarray(valid, dtype=bool)
    P = np.where(raw[..., None], P, 0.0)
    z = P[..., 2]
    band = raw & (z >= near) & (z <= far)
    stats = dict(valid=int(raw.sum()), in_band=int(band.sum()), floor=0)
    if not raw.any():
        raise InputError(source, "nobody in view: the frame has no depth readings")
    floor = None
    on_floor = np.zeros_like(band)
    if remove_floor and stats["in_band"] >= 50:
        floor = fit_floor(P[band], floor_tol, floor_max_tilt_deg, floor_min_fraction, seed=seed)
        if floor is not None:
            on_floor = band & (P @ floor[:3] + floor[3] < floor_tol)
    stats["floor"] = int(on_floor.sum())
    keep = band & ~on_floor
    up = floor[:3] if floor is not None else UP_CAMERA
    labels = grid_components(P, keep, join_abs, join_rel, connectivity)
    flatP = P.reshape(-1, 3)

    members = []
    nlab = int(labels.max()) + 1
    if nlab > 0:
        counts = np.bincount(labels[keep], minlength=nlab)
        big = np.flatnonzero(counts >= max(20, rules["min_points"] // 4))
        big = big[np.argsort(-counts[big])][:200]
        flat = np.flatnonzero(keep.ravel())
        lab = labels.ravel()[flat]
        order = np.argsort(lab, kind="stable")
        flat, lab = flat[order], lab[order]
        members = [flat[s:s + counts[k]] for k, s in zip(big, np.searchsorted(lab, big))]

    def stats_of(pix):
        v, u = np.divmod(pix, W)
        st = _extents(flatP[pix], up, floor)
        bbox = (int(u.min()), int(v.min()), int(u.max()), int(v.max()))
        cut = _cut_sides_grid(bbox, raw)
        j = int(np.argmin((u - u.mean()) ** 2 + (v - v.mean()) ** 2))
        st.update(pixel=(int(u[j]), int(v[j])), bbox=bbox, cut_sides=cut, truncated=bool(cut), idx=pix)
        return st

    segs = _segments(members, stats_of, lambda pix: flatP[pix], up, rules, split_width)
    seg_of = np.full(H * W, -1, dtype=np.int64)
    for i, s in enumerate(segs):
        seg_of[s["idx"]] = i
    seg_of = seg_of.reshape(H, W)
    people = sorted((i for i, s in enumerate(segs) if not s["reason"]), key=lambda i: segs[i]["distance_m"])
    listing = [segs[i] for i in people]

    if pixel is not None:
        u, v = int(round(pixel[0])), int(round(pixel[1]))
        if not (0 <= u < W and 0 <= v < H):
            raise InputError(source, f"pixel ({u}, {v}) is outside the {W}x{H} image")
        k = int(seg_of[v, u])
        if k not in people and (not raw[v, u] or (k < 0 and band[v, u] and not on_floor[v, u])):
            # a hole or a stray fragment (e.g. a mixed pixel on the silhouette): look around it
            k = _majority(_window(seg_of, u, v, 3), people)
        if k is None or k not in people:
            k0 = int(seg_of[v, u])
            if not raw[v, u]:
                hit = "no depth reading there"
            elif not band[v, u]:
                hit = f"depth {z[v, u]:.2f} m, outside the band [{near}, {far}] m"
            elif on_floor[v, u]:
                hit = "the floor"
            elif k0 >= 0:
                hit = f"a segment that is not person-sized ({segs[k0]['reason']}: {_describe(segs[k0])})"
            else:
                hit = "a small fragment (too few points)"
            found = (f"; person-sized segments: {_listing(listing)}" if people
                     else "; no person-sized segment in view")
            raise InputError(source, f"pixel ({u}, {v}) hits no person: {hit}{found}")
        chosen = k
    elif not people:
        raise InputError(source, "nobody in view: " + _nobody(segs, stats, z[raw], near, far, floor))
    else:
        r = max(2, int(round(0.02 * min(H, W))))
        chosen = _majority(_window(seg_of, (W - 1) // 2, (H - 1) // 2, r), people)
        if chosen is None:
            if len(people) > 1:
                raise InputError(source, _several(listing))
            chosen = people[0]

    st = segs[chosen]
    pix = np.sort(st["idx"])
    mask = np.zeros(H * W, dtype=bool)
    mask[pix] = True
    mask = mask.reshape(H, W)
    from ..io.depth import normals_from_depth
    u0, v0, u1, v1 = st["bbox"]
    sv, su = slice(max(0, v0 - 1), min(H, v1 + 2)), slice(max(0, u0 - 1), min(W, u1 + 2))
    N = np.zeros_like(P)
    N[sv, su] = normals_from_depth(P[sv, su], mask[sv, su])   # on the person's box only, for speed
    v, u = np.divmod(pix, W)
    return _result(st, flatP[pix].copy(), N.reshape(-1, 3)[pix], np.stack([u, v], axis=1).astype(np.int64),
                   mask, floor, listing, people.index(chosen), pix, stats)


def _result(st, points, normals, pixels, mask, floor, listing, chosen, indices, stats) -> Segmentation:
    stats = dict(stats, split=bool(st.get("split_from_width_m")))
    return Segmentation(points=points, normals=normals, pixels=pixels, mask=mask,
                        floor=None if floor is None else tuple(float(x) for x in floor),
                        candidates=[_candidate(s) for s in listing], chosen=chosen, indices=indices,
                        person_pixel_bbox=st.get("bbox"), truncated=st["truncated"],
                        cut_sides=st["cut_sides"], height_m=st["height_m"], width_m=st["width_m"],
                        distance_m=st["distance_m"], top_above_floor_m=st["top_above_floor_m"], stats=stats)


def _window(seg_of, u, v, r):
    H, W = seg_of.shape
    return seg_of[max(0, v - r):min(H, v + r + 1), max(0, u - r):min(W, u + r + 1)].ravel()


def _majority(vals: np.ndarray, allowed: list[int]) -> int | None:
    vals = vals[np.isin(vals, allowed)]
    if len(vals) == 0:
        return None
    k, c = np.unique(vals, return_counts=True)
    return int(k[np.argmax(c)])


def _several(listing: list[dict]) -> str:
    return (f"{len(listing)} people in view and none at the image centre; pass the pixel (u, v) of "
            f"the one to use: {_listing(listing)}")


def _nobody(segs, stats, zvalid, near, far, floor) -> str:
    if stats["in_band"] == 0:
        return (f"all {stats['valid']} readings are outside [{near}, {far}] m (they span "
                f"{zvalid.min():.2f} to {zvalid.max():.2f} m); adjust near/far or check the depth units")
    parts = [f"{stats['valid']} readings, {stats['in_band']} within [{near}, {far}] m"]
    if floor is not None:
        parts.append(f"{stats['floor']} of them on the floor (camera {floor[3]:.2f} m above it)")
    big = sorted(segs, key=lambda s: -s["points"])[:4]
    if big:
        parts.append("segments found, none person-sized: "
                     + "; ".join(f"{_describe(s)} ({s['reason']})" for s in big))
        if all(" m tall (>" in s["reason"] or " m wide (>" in s["reason"] or "deep" in s["reason"] for s in big):
            parts.append("only floor and wall-sized surfaces")
    else:
        parts.append("nothing but " + ("floor and " if floor is not None else "") + "scattered fragments remain")
    return ", ".join(parts)


# --- unorganized clouds ------------------------------------------------------------------

def estimate_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals (N, 3) of a cloud by PCA of the k nearest neighbours, facing the origin (camera)."""
    if len(points) < 3:
        return np.zeros_like(points)
    _, nb = cKDTree(points).query(points, k=min(k, len(points)))
    Q = points[nb] - points[nb].mean(axis=1, keepdims=True)
    n = np.linalg.eigh(np.einsum("nki,nkj->nij", Q, Q))[1][:, :, 0]
    n *= np.where(np.einsum("ni,ni->n", n, points) > 0, -1.0, 1.0)[:, None]
    return n


def cloud_components(points: np.ndarray, radius: float = 0.05, max_points: int = 60000,
                     seed: int = 0) -> np.ndarray:
    """Labels (N,) of the radius-graph components of a cloud (points closer than `radius` join).
    Beyond max_points, components are found on a random subset and the other points take their
    nearest subset point's label (-1 when none is within radius)."""
    N = len(points)
    rng = np.random.default_rng(seed)
    sub = np.arange(N) if N <= max_points else np.sort(rng.choice(N, max_points, replace=False))
    tree = cKDTree(points[sub])
    pairs = tree.query_pairs(radius, output_type="ndarray")
    g = sparse.csr_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])),
                          shape=(len(sub), len(sub)))
    _, lab_sub = connected_components(g, directed=False)
    if len(sub) == N:
        return lab_sub.astype(np.int64)
    dist, j = tree.query(points, distance_upper_bound=radius)
    lab = np.full(N, -1, dtype=np.int64)
    ok = np.isfinite(dist)
    lab[ok] = lab_sub[j[ok]]
    lab[sub] = lab_sub
    return lab


def _segment_cloud(P, normals, camera, pixel, *, source, near, far, remove_floor, floor_tol,
                   floor_max_tilt_deg, floor_min_fraction, radius, split_width, seed, rules):
    if pixel is not None and camera is None:
        raise ValueError("choosing by pixel in an unorganized cloud needs the camera")
    finite = np.isfinite(P).all(axis=1)
    if not finite.any():
        raise InputError(source, "nobody in view: the cloud has no finite points")
    zf = np.where(finite, P[:, 2], 0.0)
    band = finite & (zf >= near) & (zf <= far)
    stats = dict(valid=int(finite.sum()), in_band=int(band.sum()), floor=0)
    if stats["in_band"] == 0:
        raise InputError(source, "nobody in view: " + _nobody([], stats, P[finite, 2], near, far, None))
    idx = np.flatnonzero(band)
    floor = None
    if remove_floor:
        floor = fit_floor(P[idx], floor_tol, floor_max_tilt_deg, floor_min_fraction, seed=seed)
        if floor is not None:
            off = P[idx] @ floor[:3] + floor[3] < floor_tol
            stats["floor"] = int(off.sum())
            idx = idx[~off]
    if len(idx) == 0:
        raise InputError(source, f"nobody in view: only floor within [{near}, {far}] m")
    up = floor[:3] if floor is not None else UP_CAMERA
    Q = P[idx]
    lab = cloud_components(Q, radius, seed=seed)
    if camera is not None:
        uv = camera.project(Q)
        centre = np.array([(camera.width - 1) / 2, (camera.height - 1) / 2])
        win = max(2.0, 0.02 * min(camera.width, camera.height))
        # which pixels saw anything: for the blank-rim test of truncation, as on a grid
        front = finite & (zf > 0)
        pix_all = np.rint(camera.project(P[front])).astype(np.int64)
        inside = ((pix_all >= 0) & (pix_all < [camera.width, camera.height])).all(axis=1)
        seen = np.zeros((camera.height, camera.width), dtype=bool)
        seen[pix_all[inside, 1], pix_all[inside, 0]] = True
    else:                           # normalised image coordinates: the centre is the optical axis
        uv = Q[:, :2] / Q[:, 2:3]
        centre, win = np.zeros(2), 0.02
    ok = lab >= 0
    counts = np.bincount(lab[ok]) if ok.any() else np.zeros(0, np.int64)
    big = np.flatnonzero(counts >= max(20, rules["min_points"] // 4))
    big = big[np.argsort(-counts[big])][:200]
    order = np.argsort(lab, kind="stable")
    srt = lab[order]
    members = [order[np.searchsorted(srt, k):np.searchsorted(srt, k, side="right")] for k in big]

    def stats_of(m):
        st = _extents(Q[m], up, floor)
        cut: tuple[str, ...] = ()
        pix = None
        if camera is not None:
            q = uv[m]
            u0, v0 = np.clip(np.rint(q.min(axis=0)).astype(int), 0, [camera.width - 1, camera.height - 1])
            u1, v1 = np.clip(np.rint(q.max(axis=0)).astype(int), 0, [camera.width - 1, camera.height - 1])
            st["bbox"] = (int(u0), int(v0), int(u1), int(v1))
            cut = _cut_sides_grid(st["bbox"], seen)
            j = int(np.argmin(((q - q.mean(axis=0)) ** 2).sum(axis=1)))
            pix = (int(round(q[j, 0])), int(round(q[j, 1])))
        st.update(pixel=pix, cut_sides=cut, truncated=bool(cut), idx=m)
        return st

    segs = _segments(members, stats_of, lambda m: Q[m], up, rules, split_width)
    seg_of = np.full(len(Q), -1, dtype=np.int64)
    for i, s in enumerate(segs):
        seg_of[s["idx"]] = i
    people = sorted((i for i, s in enumerate(segs) if not s["reason"]), key=lambda i: segs[i]["distance_m"])
    listing = [segs[i] for i in people]

    def at(target, tol):
        sel = ((uv - target) ** 2).sum(axis=1) <= tol * tol
        return _majority(seg_of[sel], people)

    if pixel is not None:
        chosen = at(np.asarray(pixel, dtype=float), 3.0)
        if chosen is None:
            found = (f"; person-sized segments: {_listing(listing)}" if people
                     else "; no person-sized segment in view")
            raise InputError(source, f"pixel ({pixel[0]}, {pixel[1]}) hits no person-sized segment{found}")
    elif not people:
        raise InputError(source, "nobody in view: " + _nobody(segs, stats, P[finite, 2], near, far, floor))
    else:
        chosen = at(centre, win)
        if chosen is None:
            if len(people) > 1:
                raise InputError(source, _several(listing))
            chosen = people[0]
    st = segs[chosen]
    m = np.sort(st["idx"])
    rows = idx[m]
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)[rows]
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        nrm *= np.where(np.einsum("ni,ni->n", nrm, P[rows]) > 0, -1.0, 1.0)[:, None]
    else:
        nrm = estimate_normals(P[rows])
    pixels = np.rint(uv[m]).astype(np.int64) if camera is not None else None
    return _result(st, P[rows].copy(), nrm, pixels, None, floor, listing, people.index(chosen), rows, stats)


# --- following the person from frame to frame (a static camera) --------------------------------

def grid_normals_fast(C: np.ndarray, mask: np.ndarray, jump: float = 0.05) -> np.ndarray:
    """Unit normals (3, h, w) of an organized grid given channels first, C (3, h, w) metres, from
    central differences between the pixel's mask neighbours, facing the camera; (0, 0, 0) where a
    neighbour is missing or lies across a depth jump > `jump` m. Cheaper than
    `core.io.depth.normals_from_depth` (no one-sided fallback), for the tracker's per-frame data."""
    h, w = mask.shape
    N = np.zeros_like(C)
    if h < 3 or w < 3:
        return N
    du = C[:, 1:-1, 2:] - C[:, 1:-1, :-2]
    dv = C[:, 2:, 1:-1] - C[:, :-2, 1:-1]
    ok = (mask[1:-1, 1:-1] & mask[1:-1, 2:] & mask[1:-1, :-2] & mask[2:, 1:-1] & mask[:-2, 1:-1]
          & (np.abs(du[2]) < 2 * jump) & (np.abs(dv[2]) < 2 * jump))
    n = np.stack([du[1] * dv[2] - du[2] * dv[1], du[2] * dv[0] - du[0] * dv[2], du[0] * dv[1] - du[1] * dv[0]])
    norm = np.sqrt((n * n).sum(axis=0))
    ok &= norm > 1e-12
    s = np.where(ok, 1.0 / np.where(ok, norm, 1.0), 0.0)
    s *= np.where((n * C[:, 1:-1, 1:-1]).sum(axis=0) > 0, -1.0, 1.0)
    N[:, 1:-1, 1:-1] = n * s
    return N


# A pixel joins a neighbour whose depth is within max(MIXED_ABS, MIXED_REL * z) m of its own; one
# that joins fewer than MIXED_MIN of its 8 neighbours is a mixed ("flying") pixel
MIXED_ABS = 0.04
MIXED_REL = 0.02
MIXED_MIN = 3


def mixed_pixels(depth: np.ndarray, min_agree: int = MIXED_MIN, join_abs: float = MIXED_ABS,
                 join_rel: float = MIXED_REL) -> np.ndarray:
    """(H, W) bool: the readings of a depth image (H, W) metres (0 = none) that agree with fewer
    than `min_agree` of their 8 neighbours and lie behind one of them, a neighbour agreeing when
    it has a reading within max(join_abs, join_rel * z) m (and lying behind when it is nearer than
    that). A time-of-flight pixel on a depth edge integrates both surfaces and reads a depth
    between them: it agrees with neither side and the nearer surface is beside it, while a true
    surface pixel, even on a silhouette or a 3-pixel-wide forearm, agrees with at least 3
    neighbours on its own surface, and a small blob in front (a hand a few pixels wide, with
    structured light's holes beside it) has nothing nearer beside it. The join rule is the segmentation's (`grid_components`), so Kinect v1's quantization
    steps (about 5 cm at 4 m) are no edge."""
    z = np.asarray(depth, dtype=np.float64)
    H, W = z.shape
    pad = np.zeros((H + 2, W + 2))
    pad[1:-1, 1:-1] = z
    tol = np.maximum(join_abs, join_rel * z)
    agree = np.zeros((H, W), dtype=np.int8)
    behind = np.zeros((H, W), dtype=bool)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            if dv or du:
                nb = pad[1 + dv:1 + dv + H, 1 + du:1 + du + W]
                agree += (nb > 0) & (np.abs(nb - z) < tol)
                behind |= (nb > 0) & (nb < z - tol)
    return (z > 0) & (agree < min_agree) & behind


def _depth_labels(D: np.ndarray, keep: np.ndarray, join_abs: float = MIXED_ABS,
                  join_rel: float = MIXED_REL) -> np.ndarray:
    """Labels (h, w) int (0 where not kept, else 1..C) of the regions of a depth crop D (h, w)
    metres over `keep` (h, w) bool whose 8-neighbours' depths agree (|dz| < max(join_abs,
    join_rel * z), the rule of `grid_components`). Cheaply: the pixels with a disagreeing kept
    neighbour (the regions' rims at depth edges) are left out, the rest labelled as an image, and
    each rim pixel then takes the label of a neighbour it agrees with; rim pixels without one are
    labelled among themselves. Two surfaces then join only through pixels that agree with both
    sides, which a depth edge has not."""
    from scipy import ndimage

    h, w = keep.shape
    z = np.where(keep, D, np.nan)
    pad = np.full((h + 2, w + 2), np.nan)
    pad[1:-1, 1:-1] = z
    tol = np.maximum(join_abs, join_rel * np.where(keep, D, 0.0))
    shifts = [(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1) if dv or du]
    agree = []
    rim = np.zeros((h, w), dtype=bool)
    for dv, du in shifts:
        nb = pad[1 + dv:1 + dv + h, 1 + du:1 + du + w]
        diff = np.abs(nb - z)                                # nan where either has no reading
        ok = diff < tol
        agree.append(ok)
        rim |= diff >= tol                                   # nan (no neighbour) compares False
    lab, _ = ndimage.label(keep & ~rim, structure=np.ones((3, 3), bool))
    lpad = np.zeros((h + 2, w + 2), dtype=lab.dtype)
    lpad[1:-1, 1:-1] = lab
    take = np.zeros_like(lab)
    for (dv, du), ok in zip(shifts, agree):
        take = np.maximum(take, np.where(ok, lpad[1 + dv:1 + dv + h, 1 + du:1 + du + w], 0))
    out = np.where(keep & rim, take, lab)
    # what is rim only (a hand or forearm 1-2 px wide in front of the thigh or trunk) forms
    # regions of its own, apart from every surface it does not agree with
    alone = keep & rim & (take == 0)
    lab2, _ = ndimage.label(alone, structure=np.ones((3, 3), bool))
    return np.where(alone & (lab2 > 0), lab2 + out.max(), out)


def attach_regions(D: np.ndarray, lab: np.ndarray, size: np.ndarray, keep: np.ndarray, px: int, dz: float,
                   share: float, rounds: int = 2) -> np.ndarray:
    """keep (n + 1,) bool over the regions `lab` (h, w) int (0: none) of depth D (h, w) m, with
    the regions added that lie within px pixels of a kept one at a depth within dz m of the kept
    depths in that window and hold at most `share` of the kept pixels (sizes `size` (n + 1,)); in
    `rounds` rounds, each from the person grown by the round before. A hand or forearm a few
    pixels wide parts from the arm where its edge readings are missing or were dropped as
    flying pixels, and when it moves faster than its own width a frame apart, it does not overlap
    the previous person at all: without this it is lost for good."""
    from scipy import ndimage

    keep = keep.copy()
    win = 2 * px + 1
    for _ in range(rounds):
        person = np.take(keep, lab)
        if not person.any():
            break
        near = ndimage.binary_dilation(person, np.ones((3, 3), bool), iterations=px) & ~person & (lab > 0)
        if not near.any():
            break
        lo = ndimage.minimum_filter(np.where(person, D, np.inf), size=win)
        hi = ndimage.maximum_filter(np.where(person, D, -np.inf), size=win)
        ok = near & (D > lo - dz) & (D < hi + dz)
        add = (np.bincount(lab[ok], minlength=len(keep)) > 0) & ~keep & (size <= share * size[keep].sum())
        add[0] = False
        if not add.any():
            break
        keep |= add
    return keep


def follow_person(depth: np.ndarray, camera: Camera, previous: Segmentation, *, margin_px: int = 12,
                  margin_frac: float = 0.25, depth_margin: float = 0.5, floor_tol: float = 0.025,
                  min_share: float = 0.3, min_overlap: float = 0.1, normals: bool = True,
                  reject_mixed: bool = False, join_depth: bool = False, attach_px: int = 0,
                  attach_dz: float = 0.15, attach_share: float = 0.1) -> Segmentation | None:
    """The person of `previous` (a grid segmentation of the frame before, same static camera) in
    the next depth image (H, W) metres, cheaply; None when it cannot be followed this way (the
    caller then segments the frame from scratch with `segment_person`).

    Rules: search the previous person's pixel box grown by max(margin_px, margin_frac * its size)
    on each side, within the previous person's depth range (1-99 %) +- depth_margin m; drop what
    lies within floor_tol of the previous frame's floor (the camera is static: the floor is
    reused, not fitted again); label the 8-connected regions of what remains and keep every
    region that overlaps the previous person's mask by >= min_overlap of its own pixels. Keeping
    all overlapping regions is what holds a walker together when noise or the floor band cuts the
    legs from the upper body. None when the kept pixels are fewer than min_share of the previous
    person's points (the person left the box or was occluded: look again from scratch).
    normals=False leaves the normals zero (a caller that needs them at a few pixels only computes
    those itself: see `pixel_normals`). reject_mixed: readings that agree with too few of their
    neighbours (`mixed_pixels`: a time-of-flight sensor's flying pixels) are dropped first; else
    they bridge the person and the wall behind, and the depth range followed grows onto it.
    join_depth: neighbours join a region only when their depths agree as in `grid_components`
    (else any two neighbours in the depth range join): a wall turned towards the camera enters
    the depth range beside the person, and touches it in the image. attach_px > 0: a region that
    does not overlap the previous person is kept too when it lies within attach_px pixels of the
    kept person at a depth within attach_dz m of the person's depths there, and has at most
    attach_share of the person's pixels (`attach_regions`)."""
    from scipy import ndimage

    if previous.mask is None or previous.person_pixel_bbox is None or not len(previous.points):
        return None
    H, W = depth.shape
    u0, v0, u1, v1 = previous.person_pixel_bbox
    mu = max(margin_px, int(margin_frac * (u1 - u0 + 1)))
    mv = max(margin_px, int(margin_frac * (v1 - v0 + 1)))
    a0, b0, a1, b1 = max(0, u0 - mu), max(0, v0 - mv), min(W, u1 + mu + 1), min(H, v1 + mv + 1)
    D = depth[b0:b1, a0:a1]
    if reject_mixed:
        D = np.where(mixed_pixels(D), 0.0, D)
    zlo, zhi = np.percentile(previous.points[::7, 2], [1, 99])      # a subsample is plenty
    band = (D >= max(1e-6, zlo - depth_margin)) & (D <= zhi + depth_margin)
    uu = (np.arange(a0, a1) - camera.cx) / camera.fx
    vv = (np.arange(b0, b1) - camera.cy) / camera.fy
    floor = previous.floor
    if floor is not None:
        # height above the floor, a x + b y + c z + d with (x, y) = (uu, vv) z: no point grid
        fa, fb, fc, fd = (float(x) for x in floor)
        band &= (fa * uu[None, :] + fb * vv[:, None] + fc) * D + fd >= floor_tol
    if join_depth:
        lab = _depth_labels(D, band)
        n = int(lab.max())
    else:
        lab, n = ndimage.label(band, structure=np.ones((3, 3), bool))
    if n == 0:
        return None
    size = np.bincount(lab.ravel(), minlength=n + 1)
    over = np.bincount(lab[previous.mask[b0:b1, a0:a1]], minlength=n + 1)
    keep = over >= np.maximum(5, min_overlap * size)
    keep[0] = False
    if attach_px > 0:
        keep = attach_regions(D, lab, size, keep, attach_px, attach_dz, attach_share)
    person = np.take(keep, lab)
    # (flatnonzero and divmod: the same pixels, in the same order, 4x faster than a 2-D nonzero)
    vs, us = np.divmod(np.flatnonzero(person), person.shape[1])
    if len(vs) < max(20, min_share * len(previous.points)):
        return None
    z = D[vs, us]
    points = np.stack([uu[us] * z, vv[vs] * z, z], axis=1)
    u, v = us + a0, vs + b0
    mask = np.zeros((H, W), dtype=bool)
    mask[b0:b1, a0:a1] = person
    bbox = (int(u.min()), int(v.min()), int(u.max()), int(v.max()))
    cut = _cut_sides_grid(bbox, depth > 0)
    if normals:
        C = np.stack([uu[None, :] * D, vv[:, None] * D, D])
        nrm = grid_normals_fast(C, person)[:, vs, us].T.copy()
    else:
        nrm = np.zeros_like(points)
    return Segmentation(points=points, normals=nrm,
                        pixels=np.stack([u, v], axis=1).astype(np.int64), mask=mask, floor=floor,
                        candidates=[], chosen=0, indices=v.astype(np.int64) * W + u, person_pixel_bbox=bbox,
                        truncated=bool(cut), cut_sides=cut, distance_m=float(np.median(points[:, 2])),
                        height_m=previous.height_m, width_m=previous.width_m,
                        top_above_floor_m=previous.top_above_floor_m,
                        stats={"followed": True, "regions": int(keep.sum())})


# the depth jump (m) across which a pixel's normal is not taken (`pixel_normals`, and its compiled
# twin `core.track.kernels_numba.pixel_normals`, which the tracker calls with it)
NORMAL_JUMP = 0.05


def pixel_normals(zimg: np.ndarray, camera: Camera, u: np.ndarray, v: np.ndarray,
                  jump: float = NORMAL_JUMP) -> np.ndarray:
    """Unit normals (n, 3), facing the camera, at pixels (u, v) (n,) of a depth image zimg (H, W)
    metres (0 = nothing), from central differences with the pixel's 4 neighbours; (0, 0, 0)
    where a neighbour is missing or across a depth jump > `jump` m."""
    H, W = zimg.shape
    ok = (u >= 1) & (u < W - 1) & (v >= 1) & (v < H - 1)
    uu, vv = np.clip(u, 1, W - 2), np.clip(v, 1, H - 2)

    def point(du, dv):
        z = zimg[vv + dv, uu + du]
        return np.stack([(uu + du - camera.cx) / camera.fx * z, (vv + dv - camera.cy) / camera.fy * z, z], 1)

    c = zimg[vv, uu]
    pr, pl, pd, pu = point(1, 0), point(-1, 0), point(0, 1), point(0, -1)
    for q in (pr, pl, pd, pu):
        ok &= (q[:, 2] > 0) & (np.abs(q[:, 2] - c) < jump)
    n = np.cross(pr - pl, pd - pu)
    norm = np.linalg.norm(n, axis=1)
    ok &= norm > 1e-12
    n = n / np.where(ok, norm, 1.0)[:, None] * ok[:, None]
    P = point(0, 0)
    n *= np.where(np.einsum("ij,ij->i", n, P) > 0, -1.0, 1.0)[:, None]
    return n
