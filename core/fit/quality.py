"""The quality verdict of a fit: how much of each view the fitted body explains, by body part.

Per view, every data point (or a fixed random subset of `max_points`) gets its distance to the
fitted, posed surface (libigl's point_mesh_squared_distance) and the body part of the nearest
surface point; a point farther than `OFF_MODEL_MM` is "off the model". Per part and for the whole
view: the share of points off the model, the residual median and 90th percentile (mm); and the
other way, the share of the part's visible vertices with no data point within `OFF_MODEL_MM`
(a limb fitted where there is nothing). Parts come from the cmu_mb skin weights' dominant bone:
head (Neck, Neck1, Head), arms (upper arms, forearms, hands, fingers), legs (thighs, shins, feet,
toes) and torso (everything else: pelvis, spine, collarbones).

The verdict is "poor" when any of the thresholds below is passed, each with a warning a user can
act on, e.g. "front, arms: 30 % of points off the model; check the pose". The thresholds come
from good fits of synthetic pairs beside deliberately bad ones (docs/experiments.md, "Fit quality
verdict (session 14)").
"""
from __future__ import annotations

import numpy as np

PARTS = ("head", "torso", "arms", "legs")
_HEAD = {"Neck", "Neck1", "Head"}
_ARM = ("Arm", "ForeArm", "Hand", "Thumb", "FingerBase", "HandFinger1")
_LEG = ("UpLeg", "Leg", "Foot", "ToeBase")

# A point this far from the fitted surface is not explained by it. Kinect v1's axial noise is
# sigma = 1.2 mm + 1.9 mm (z - 0.4 m)^2, 11 mm at 2.7 m, so 3 sigma is 33 mm at the far end of
# the usual capture distances; on good synthetic fits 1-3 % of the points lie farther than 40 mm
# (flying pixels at the silhouette, the hands), on an arm fitted along the body while the data
# holds it 45 deg out, 40-60 % of the arm's points do.
OFF_MODEL_MM = 40.0

# The verdict's thresholds (the measurements behind them: docs/experiments.md). Good synthetic
# fits leave <= 0.1 % of any part's points off the model, the real Kinect v1 frame
# (five_people.pcd, the nearest person, a plausible fit) 9 % of its legs' (mixed pixels at the
# feet) and 4 % of the view's; an arm fitted along the body while the person holds it 45 deg out
# leaves 53-67 % of the arms' points off, the issue's real pair 30 % of the whole view's.
POOR_PART_OFF_SHARE = 0.15      # a part with more of its points off the model
POOR_VIEW_OFF_SHARE = 0.10      # a view with more of all its points off the model
POOR_MEDIAN_MM = 15.0           # a view's residual median above this
POOR_MODEL_OFF_SHARE = 0.30     # a part with more of its visible vertices over no data
MIN_PART_POINTS = 150           # parts with fewer points (a hand, a cut-off head) are not judged

_PART_CACHE: dict = {}

ADVICE = {"arms": "check the pose (arms 20-45 deg out, away from the trunk)",
          "legs": "check that the feet stand apart on the floor",
          "head": "check that the head is in view and the hair close to it",
          "torso": "check the segmentation: another object may be part of the person"}


def vertex_parts(model) -> np.ndarray:
    """Body part (index into PARTS) of every model vertex (P,) int: its dominant skin bone's part."""
    key = id(model.weights)
    hit = _PART_CACHE.get(key)
    if hit is not None and hit[0] is model.weights:
        return hit[1]
    names = model.bone_names
    bone_part = np.array([0 if n in _HEAD else
                          2 if any(n.endswith(s) for s in _ARM) and "UpLeg" not in n else
                          3 if any(n.endswith(s) for s in _LEG) else 1 for n in names])
    dominant = np.asarray(model.weights.argmax(axis=1)).ravel()
    parts = bone_part[dominant]
    _PART_CACHE[key] = (model.weights, parts)
    return parts


def _summary(d: np.ndarray) -> dict:
    if len(d) == 0:
        return {"points": 0}
    return {"points": int(len(d)), "off_model_share": round(float(np.mean(d > OFF_MODEL_MM)), 4),
            "residual_median_mm": round(float(np.median(d)), 2),
            "residual_p90_mm": round(float(np.percentile(d, 90)), 2)}


def view_quality(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, parts: np.ndarray,
                 visible: np.ndarray | None = None, tree=None, max_points: int = 10000, seed: int = 0,
                 nearest: tuple | None = None) -> dict:
    """The quality of one view: points (N, 3) and the posed vertices (V, 3) in one frame (m),
    triangles (F, 3), parts (V,) from `vertex_parts`, visible: indices of the vertices the camera
    sees (None: no model -> data check), tree: a cKDTree of the points (built when None).
    Returns {"points", "off_model_share", "residual_median_mm", "residual_p90_mm",
    "parts": {part: same keys + "model_off_share"}}; distances in mm. nearest: (the points measured
    (n, 3), their point_mesh_squared_distance result (d2, faces, closest)) when the caller has them
    (`core.fit.personalize.fit_statistics` measures the same points), else computed here."""
    import igl

    tri = np.asarray(triangles, dtype=np.int64)
    if nearest is not None:
        pts, (d2, face, closest) = nearest
    else:
        pts = np.asarray(points, dtype=np.float64)
        if len(pts) > max_points:
            pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
        d2, face, closest = igl.point_mesh_squared_distance(pts, vertices, tri)
    d = 1000 * np.sqrt(d2)
    corners = tri[face]                                              # (n, 3) the nearest face's vertices
    gap = np.linalg.norm(vertices[corners] - closest[:, None, :], axis=2)
    part = parts[corners[np.arange(len(pts)), np.argmin(gap, axis=1)]]
    out = {**_summary(d), "points": int(len(points)), "parts": {}}
    model_off = None
    if visible is not None and len(visible):
        if tree is None:
            from scipy.spatial import cKDTree

            tree = cKDTree(points)
        dm = 1000 * tree.query(vertices[visible], distance_upper_bound=OFF_MODEL_MM / 1000)[0]
        model_off = (parts[visible], ~np.isfinite(dm))
    for k, name in enumerate(PARTS):
        entry = _summary(d[part == k])
        if model_off is not None:
            sel = model_off[0] == k
            entry["visible_vertices"] = int(sel.sum())
            if sel.any():
                entry["model_off_share"] = round(float(model_off[1][sel].mean()), 4)
        out["parts"][name] = entry
    return out


def verdict(views: dict, notes: list[str] | None = None) -> dict:
    """The quality object of a fit: {"off_model_mm", "verdict": "good" | "poor", "warnings": [...],
    "views": views} from per-view `view_quality` results {name: ...}; `notes`: warnings found
    elsewhere (e.g. the segmentation's), which also make the verdict poor."""
    warnings = list(notes or [])
    for name, q in views.items():
        if q.get("residual_median_mm", 0.0) > POOR_MEDIAN_MM:
            warnings.append(f"{name}: residual median {q['residual_median_mm']:.0f} mm (a good fit leaves "
                            f"under {POOR_MEDIAN_MM:.0f}); the body does not match the points: check that "
                            f"the person was found (not a wall or an object) and stands upright")
            continue                          # nothing matches: the parts would only repeat it
        elif q.get("off_model_share", 0.0) > POOR_VIEW_OFF_SHARE:
            warnings.append(f"{name}: {100 * q['off_model_share']:.0f} % of the points off the model; "
                            f"check the pose and the segmentation")
        for part, p in q.get("parts", {}).items():
            if p.get("points", 0) >= MIN_PART_POINTS and p["off_model_share"] > POOR_PART_OFF_SHARE:
                warnings.append(f"{name}, {part}: {100 * p['off_model_share']:.0f} % of points off the model; "
                                f"{ADVICE[part]}")
            elif p.get("visible_vertices", 0) >= MIN_PART_POINTS and p.get("model_off_share", 0.0) > POOR_MODEL_OFF_SHARE:
                warnings.append(f"{name}, {part}: {100 * p['model_off_share']:.0f} % of the model's visible "
                                f"surface over no data; {ADVICE[part]}")
    return {"off_model_mm": OFF_MODEL_MM, "verdict": "poor" if warnings else "good", "warnings": warnings,
            "views": views}
