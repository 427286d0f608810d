"""The visual report of a run: out_dir/report.html with its PNG pictures and report.json with the
numbers, readable offline (no scripts, no outside resources), drawn with matplotlib (Agg).

What it shows, from what the pipeline wrote (everything but person.json is optional):
- fit_<view>.png, for each depth view of the personalization (front, back): left, the person's
  depth points (subsampled) over the fitted body as the camera sees it (the posed fitted mesh
  rendered with the view's camera_from_model, shaded by its normals, its outline in orange),
  each point coloured by how far in front of or behind the mesh it lies along its ray (mm);
  right, each depth point's distance to the fitted surface (mm) as a colour map with its scale.
- body.png: the personalized body beside the model's mean body, front and side, to the same
  scale, with the chest, waist and hip girths drawn where `core.fit.measure` took them; the HTML
  table lists height and the measurements in cm (and the truth's, for synthetic inputs).
- tracking.png: joint error against the truth over time (mm; the mean over the bones and per body
  part) when the sequence has a truth.json, else the tracker's fit score; and the time per frame.
- tracking_strip.png: a few frames of the depth sequence with the tracked skeleton (bones from
  each joint to its parent, projected with the sequence's intrinsics) and the true one.
- The numbers: fit time, residuals, tracking speed and error; for synthetic inputs, the shape
  error against truth_rest.obj (vertex error with the constant offset removed, which depth cannot
  observe, as in bench/bench_personalize.py), the height error and the per-view joint error.
"""
from __future__ import annotations

import html
import json
import math
import time
from pathlib import Path

import numpy as np

from ..io.camera import Camera, transform
from ..io.views import camera_record, recorded_view_cameras
from ..errors import InputError
from ..io.files import atomic_path, read_json, write_text_atomic
from ..track.trackfile import TrackFile, read_track

DPI = 100
FIT_SIZE = (10.0, 6.0)          # inches at DPI: fit_<view>.png is 1000 x 600 pixels
BODY_SIZE = (12.0, 6.0)         # body.png 1200 x 600
TRACK_SIZE = (12.0, 4.0)        # tracking.png 1200 x 400
STRIP_SIZE = (12.0, 4.0)        # tracking_strip.png 1200 x 400
POINT_SAMPLES = 4000            # depth points drawn over the fitted mesh
RESIDUAL_CAP_MM = 40.0          # the residual colour scale ends here (or at the 98th percentile if less)
PARTS = {
    "trunk": ("Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head"),
    "arms": ("LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand"),
    "legs": ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"),
}


# --------------------------------------------------------------------------------------------
# helpers


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")          # no display: the report is written from scripts and CI
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=DPI, format="png")
    _pyplot().close(fig)
    return path


def _shaded(vertices_cam: np.ndarray, triangles: np.ndarray, camera: Camera):
    """Render a mesh (camera frame) with `core.synth.raster.render_depth`: (depth (H, W) m, 0 = none; shade
    (H, W) in (0, 1], the cosine between the viewing ray and the visible face's normal, 0 = none)."""
    from ..synth.raster import face_normals, ray_directions, render_depth

    depth, face = render_depth(vertices_cam, triangles, camera)
    hit = face >= 0
    shade = np.zeros(depth.shape)
    n = face_normals(vertices_cam, triangles)
    rays = ray_directions(camera)
    # kept above 0 so that "shade > 0" is the mesh's footprint even at grazing pixels
    shade[hit] = np.clip(-np.einsum("ij,ij->i", n[face[hit]], rays[hit]), 1e-3, 1.0)
    return depth, shade


def _rgba(shade: np.ndarray, colour, ambient: float = 0.25) -> np.ndarray:
    """An RGBA image (H, W, 4) of a shaded surface in `colour` (RGB in [0, 1]); transparent off it."""
    img = np.zeros(shade.shape + (4,))
    hit = shade > 0
    light = ambient + (1 - ambient) * shade[hit]
    img[hit, :3] = np.asarray(colour)[None, :] * light[:, None]
    img[hit, 3] = 1.0
    return img


def _crop(masks, margin: int, shape) -> tuple[slice, slice]:
    """Rows and columns around every True pixel of the masks (H, W), with a margin."""
    m = np.zeros(shape, bool)
    for k in masks:
        m |= k
    if not m.any():
        return slice(0, shape[0]), slice(0, shape[1])
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    return (slice(max(rows[0] - margin, 0), min(rows[-1] + margin + 1, shape[0])),
            slice(max(cols[0] - margin, 0), min(cols[-1] + margin + 1, shape[1])))


def _resolve(path, *bases) -> Path | None:
    """An existing file for a path stored in a document (core.io.views.find_input)."""
    from ..io.views import find_input

    return find_input(path, *bases)


def _fmt(x, digits: int = 1, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}{unit}"


def _stats(a) -> dict:
    a = np.asarray(a, dtype=np.float64)
    if a.size == 0:
        return {"mean": None, "median": None, "max": None}
    return {"mean": round(float(a.mean()), 2), "median": round(float(np.median(a)), 2),
            "max": round(float(a.max()), 2)}


# --------------------------------------------------------------------------------------------
# personalization: depth points over the fitted mesh, residuals


def fit_view(model, shape, pose, cam_from_model, camera: Camera, depth_path,
             cloud_camera: Camera | None = None) -> dict:
    """One depth view against the fitted body: the person's points (segmented as personalize does,
    at the pixel where the fitted pelvis projects), their residuals and the rendered fitted mesh.

    Returns {"points" (N, 3) camera frame m, "pixels" (N, 2) int (u, v), "residual_mm" (N,),
    "depth" (H, W) m of the rendered fitted mesh, "shade" (H, W), "joints" (B, 3) camera frame,
    "image" (H, W) m the depth image, "camera" the view's camera (a point cloud's own)}."""
    import igl

    from ..io.depth import normals_from_depth
    from ..io.views import read_view
    from ..fit.segment import segment_person

    # the view as personalize read it: a depth image, or a point cloud with its own camera
    view = read_view(depth_path, camera, cloud_camera)
    camera, points, valid = view.camera, view.points, view.valid
    depth = np.where(valid, points[..., 2], 0.0)
    posed = model.pose(shape, pose)
    verts = transform(cam_from_model, posed.vertices)
    joints = transform(cam_from_model, model.posed_joints(shape, pose))
    u, v = camera.project(joints[:1])[0]
    pixel = (int(round(u)), int(round(v)))
    normals = normals_from_depth(points, valid)
    try:
        seg = segment_person(points, valid, camera, pixel=pixel, source=depth_path, normals=normals)
    except InputError:
        seg = segment_person(points, valid, camera, source=depth_path, normals=normals)
    d2, _, _ = igl.point_mesh_squared_distance(seg.points, verts, np.asarray(model.triangles, np.int64))
    mdepth, shade = _shaded(verts, model.triangles, camera)
    return {"points": seg.points, "pixels": seg.pixels, "residual_mm": 1000 * np.sqrt(d2),
            "depth": mdepth, "shade": shade, "joints": joints, "image": depth, "camera": camera}


def plot_fit_view(view_name: str, fv: dict, camera: Camera, path: Path) -> Path:
    """fit_<view>.png (FIT_SIZE). Left: the fitted mesh as the camera sees it (grey, its outline
    orange) with the depth points over it (a subsample), coloured by how far each lies in front of
    (blue) or behind (red) the mesh along its ray, in mm; points where the mesh does not reach are
    drawn in black. Right: every depth point's distance to the fitted surface (mm)."""
    plt = _pyplot()
    H, W = camera.height, camera.width
    person = np.zeros((H, W), bool)
    px = fv["pixels"]
    person[px[:, 1], px[:, 0]] = True
    on_mesh = fv["shade"] > 0
    rows, cols = _crop([person, on_mesh], 12, (H, W))
    extent = (cols.start - 0.5, cols.stop - 0.5, rows.stop - 0.5, rows.start - 0.5)
    fig, (a, b) = plt.subplots(1, 2, figsize=FIT_SIZE)
    fig.suptitle(f"{view_name} view: the depth points against the fitted body", fontsize=13)
    for ax, background in ((a, "#202024"), (b, "white")):
        ax.set_facecolor(background)
        if ax is a:
            ax.imshow(_rgba(fv["shade"], (0.85, 0.85, 0.87))[rows, cols], extent=extent, interpolation="nearest")
        ax.contour(np.arange(cols.start, cols.stop), np.arange(rows.start, rows.stop),
                   on_mesh[rows, cols].astype(float), levels=[0.5], colors="#ff9f1c", linewidths=0.8)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xticks([])
        ax.set_yticks([])
    rng = np.random.default_rng(0)
    pick = rng.choice(len(px), min(POINT_SAMPLES, len(px)), replace=False)
    u, v = px[pick, 0], px[pick, 1]
    mesh_z = fv["depth"][v, u]
    hit = mesh_z > 0
    ahead = 1000 * (fv["points"][pick, 2] - mesh_z)          # mm along z: < 0 in front of the mesh
    sc = a.scatter(u[hit], v[hit], c=ahead[hit], s=3.0, cmap="coolwarm", vmin=-30, vmax=30, linewidths=0)
    a.scatter(u[~hit], v[~hit], c="black", s=3.0, linewidths=0)
    a.set_title(f"depth points over the fitted mesh; black: outside it ({100 * np.mean(~hit):.1f} %)", fontsize=9)
    cb = fig.colorbar(sc, ax=a, fraction=0.05, pad=0.02, extend="both")
    cb.set_label("point depth minus mesh depth (mm)")
    res = np.full((H, W), np.nan)
    res[px[:, 1], px[:, 0]] = fv["residual_mm"]
    top = float(min(RESIDUAL_CAP_MM, max(np.percentile(fv["residual_mm"], 98), 5.0)))
    im = b.imshow(res[rows, cols], extent=extent, cmap="inferno", vmin=0.0, vmax=top, interpolation="nearest")
    b.set_title(f"distance of each depth point to the fitted surface (median "
                f"{np.median(fv['residual_mm']):.1f} mm)", fontsize=9)
    cb = fig.colorbar(im, ax=b, fraction=0.05, pad=0.02, extend="max")
    cb.set_label("residual (mm)")
    fig.subplots_adjust(left=0.02, right=0.93, top=0.88, bottom=0.03, wspace=0.2)
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# the body beside the mean body


def _body_camera(yaw: float, distance: float = 5.0):
    """A virtual camera for the body pictures and its cam_from_model: level at the model origin
    (the pelvis), `distance` m away, turned by `yaw` (0: from the front)."""
    from ..io.camera import camera_from_model

    cam = Camera(360, 600, 1350.0, 1350.0, 179.5, 299.5)
    return cam, camera_from_model(distance, 0.0, yaw)


def plot_bodies(model, shape, measurements: dict, path: Path) -> Path:
    """body.png (BODY_SIZE): the mean body and the personalized one, from the front and the side,
    to one scale; the personalized body's chest, waist and hip girths drawn where they were taken."""
    from ..fit.measure import hull_ring, section_points, trunk_edges

    plt = _pyplot()
    fig, axes = plt.subplots(1, 4, figsize=BODY_SIZE)
    bodies = [("mean body", model.rest_vertices(None), (0.62, 0.64, 0.70)),
              ("personalized", model.rest_vertices(shape), (0.93, 0.62, 0.42))]
    edges = trunk_edges(model)
    panels = [(0, 0.0, "front"), (1, 0.0, "front"), (0, math.pi / 2, "side"), (1, math.pi / 2, "side")]
    for ax, (which, yaw, side) in zip(axes, panels):
        name, verts, colour = bodies[which]
        cam, T = _body_camera(yaw)
        _, shade = _shaded(transform(T, verts), model.triangles, cam)
        ax.set_facecolor("white")
        ax.imshow(_rgba(shade, colour), interpolation="bilinear")
        h = float(np.ptp(verts[:, 2]))
        ax.set_title(f"{name}, {side}\nheight {100 * h:.1f} cm", fontsize=10)
        if which == 1:
            levels = measurements["levels"]
            for key, colour_line in (("chest", "#1b9e77"), ("waist", "#d95f02"), ("hip", "#7570b3")):
                z = levels[key]
                ring = hull_ring(section_points(verts, edges, z))
                if len(ring) == 0:
                    continue
                ring3 = np.column_stack([ring, np.full(len(ring), z)])
                ring3 = np.vstack([ring3, ring3[:1]])
                uv = cam.project(transform(T, ring3))
                ax.plot(uv[:, 0], uv[:, 1], color=colour_line, lw=1.5,
                        label=f"{key} {100 * measurements[key]:.1f} cm")
            if side == "front":
                ax.legend(loc="lower center", fontsize=8, frameon=False)
        ax.set_xlim(-0.5, cam.width - 0.5)
        ax.set_ylim(cam.height - 0.5, -0.5)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.subplots_adjust(left=0.01, right=0.99, top=0.90, bottom=0.01, wspace=0.02)
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# tracking


def tracking_errors(track: TrackFile, truth: dict, bone_names) -> dict:
    """Per tracked frame joint errors (mm) against a sequence truth (`sequence.read_truth`):
    {"per_joint" (F, B), "mean" (F,), part: (F,) for PARTS}, matched by frame index."""
    idx = track.index
    if idx.max() >= len(truth["joints"]):
        raise InputError(None, "the track has frames beyond the sequence truth")
    tb = list(truth["bone_names"])
    cols = [tb.index(b) for b in bone_names]
    err = 1000 * np.linalg.norm(track.joints - truth["joints"][idx][:, cols], axis=2)
    out = {"per_joint": err, "mean": err.mean(axis=1)}
    for part, names in PARTS.items():
        k = [bone_names.index(n) for n in names if n in bone_names]
        if k:
            out[part] = err[:, k].mean(axis=1)
    return out


def plot_tracking(track: TrackFile, errors: dict | None, path: Path) -> Path:
    """tracking.png (TRACK_SIZE): joint error over time (or the fit score without a truth) and
    the time each frame took."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=TRACK_SIZE, gridspec_kw={"width_ratios": [2.2, 1]})
    t = track.time
    if errors is not None:
        a.plot(t, errors["mean"], color="black", lw=2, label=f"all joints (mean {errors['mean'].mean():.0f} mm)")
        for part, colour in (("trunk", "#1b9e77"), ("arms", "#d95f02"), ("legs", "#7570b3")):
            if part in errors:
                a.plot(t, errors[part], color=colour, lw=1.2, label=f"{part} ({errors[part].mean():.0f} mm)")
        a.set_ylabel("joint error (mm)")
        a.set_title("tracked joints against the truth", fontsize=10)
        a.set_ylim(bottom=0)
        a.legend(fontsize=8, loc="upper left")
    else:
        a.plot(t, 1000 * track.score, color="black", lw=1.5)
        a.set_ylabel("fit score (mm, two-way mean distance)")
        a.set_title("tracker fit score (no truth for this sequence)", fontsize=10)
        a.set_ylim(bottom=0)
    a.set_xlabel("time (s)")
    a.grid(alpha=0.3)
    sec = track.seconds
    b.plot(t, 1000 * sec, color="#444", lw=1)
    b.axhline(1000 * sec.mean(), color="#d62728", lw=1, ls="--",
              label=f"mean {1000 * sec.mean():.0f} ms = {1 / max(sec.mean(), 1e-9):.1f} frames/s")
    b.set_xlabel("time (s)")
    b.set_ylabel("time per frame (ms)")
    # the per-frame times are the forward pass's (what would run live); the offline backward
    # pass has one total, given in the title
    back = (track.backward_pass or {}).get("seconds") or 0.0
    b.set_title("tracking speed, forward pass" + (f"\n(then the backward pass: {back:.1f} s)" if back else ""),
                fontsize=10)
    b.set_ylim(bottom=0)
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.9, bottom=0.14, wspace=0.25)
    return _save(fig, path)


def plot_strip(track: TrackFile, sequence, parents, truth: dict | None, path: Path, n: int = 6,
               errors: dict | None = None) -> Path:
    """tracking_strip.png (STRIP_SIZE): n frames spread over the track, depth in grey with the
    tracked skeleton (red) and the true one (green, thin) drawn over it. With `errors`
    (`tracking_errors`), the frame of the largest mean joint error replaces the nearest pick."""
    plt = _pyplot()
    cam: Camera = sequence.camera
    F = len(track.index)
    picks = np.unique(np.linspace(0, F - 1, min(n, F)).round().astype(int))
    worst = None
    if errors is not None:
        worst = int(np.argmax(errors["mean"]))
        picks[int(np.argmin(np.abs(picks - worst)))] = worst
        picks = np.unique(picks)
    joints_px = [cam.project(track.joints[k]) for k in picks]
    true_px = None
    if truth is not None:
        true_px = [cam.project(truth["joints"][track.index[k]]) for k in picks]
    # one crop for the whole strip: around every drawn joint, with room for the limbs' ends
    allpx = np.concatenate(joints_px + (true_px or []))
    allpx = allpx[np.all(np.isfinite(allpx), axis=1)]
    u0, v0 = np.clip(allpx.min(0) - 30, 0, [cam.width - 1, cam.height - 1]).astype(int)
    u1, v1 = np.clip(allpx.max(0) + 30, 0, [cam.width - 1, cam.height - 1]).astype(int)
    fig, axes = plt.subplots(1, len(picks), figsize=STRIP_SIZE, squeeze=False)
    axes = axes[0]
    for ax, k, jp, m in zip(axes, picks, joints_px, range(len(picks))):
        depth = sequence.frame(int(track.index[k]))
        crop = depth[v0:v1 + 1, u0:u1 + 1]
        on = crop > 0
        img = np.full(crop.shape, np.nan)
        img[on] = crop[on]
        lo, hi = (np.percentile(crop[on], [2, 60]) if on.any() else (0.0, 1.0))
        ax.set_facecolor("black")
        ax.imshow(img, cmap="gray_r", vmin=lo - 0.3, vmax=hi + 0.5, extent=(u0 - 0.5, u1 + 0.5, v1 + 0.5, v0 - 0.5),
                  interpolation="nearest")
        for pts, colour, lw in (((true_px[m] if true_px is not None else None), "#2ca02c", 1.2), (jp, "#e41a1c", 2.0)):
            if pts is None:
                continue
            for b, p in enumerate(parents):
                if p >= 0:
                    ax.plot([pts[p, 0], pts[b, 0]], [pts[p, 1], pts[b, 1]], color=colour, lw=lw)
            ax.plot(pts[:, 0], pts[:, 1], "o", color=colour, ms=2.0)
        ax.set_xlim(u0 - 0.5, u1 + 0.5)
        ax.set_ylim(v1 + 0.5, v0 - 0.5)
        label = f"t = {track.time[k]:.2f} s"
        if errors is not None:
            label += f", {errors['mean'][k]:.0f} mm" + (" (worst)" if k == worst else "")
        ax.set_title(label, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("depth frames with the tracked skeleton (red)" +
                 (" and the true one (green)" if truth is not None else ""), fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.86, bottom=0.02, wspace=0.04)
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# truth


def _read_truth(path) -> dict:
    """A synthetic truth: `synth` truth.json (views with joints in the camera frame) or the
    sample scan's truth.json (joints in the scan frame, as the view "scan"), with its
    truth_rest.obj beside it read as 'rest' (P, 3) when there."""
    from ..io.mesh import read_mesh

    path = Path(path)
    doc = read_json(path, "truth file")
    if not isinstance(doc, dict):
        raise InputError(path, "not a truth file")
    views = {}
    if isinstance(doc.get("views"), dict):
        views = {k: v.get("joints") for k, v in doc["views"].items()}
    elif isinstance(doc.get("joints"), dict):
        views = {"scan": doc["joints"]}
    rest = None
    obj = path.parent / "truth_rest.obj"
    if obj.exists():
        rest, _ = read_mesh(obj)
    return {"doc": doc, "joints": views, "rest": rest, "path": path}


def shape_errors(model, shape, true_rest: np.ndarray) -> dict:
    """Fitted rest mesh against the true one (mm): vertex error with the constant offset removed
    (mean, median), raw mean, height error, and the oracle (the truth projected on the shape space)."""
    fit = model.rest_vertices(shape)
    offset = true_rest.mean(0) - fit.mean(0)
    aligned = 1000 * np.linalg.norm(fit + offset - true_rest, axis=1)
    raw = 1000 * np.linalg.norm(fit - true_rest, axis=1)
    oracle = model.rest_vertices(model.project(true_rest))
    o = 1000 * np.linalg.norm(oracle + (true_rest.mean(0) - oracle.mean(0)) - true_rest, axis=1)
    return {"vertex_mean_mm": round(float(aligned.mean()), 2), "vertex_median_mm": round(float(np.median(aligned)), 2),
            "vertex_raw_mean_mm": round(float(raw.mean()), 2), "oracle_mean_mm": round(float(o.mean()), 2),
            "height_error_mm": round(1000 * (model.height(shape) - float(np.ptp(true_rest[:, 2]))), 2)}


# --------------------------------------------------------------------------------------------
# the report


def write_report(out_dir, person, *, model=None, depth: dict | None = None, camera=None, truth=None,
                 track=None, sequence=None, sequence_truth=None, title: str = "Scan to Rig report",
                 strip_frames: int = 6) -> dict:
    """Write out_dir/report.html, its pictures and out_dir/report.json.

    person: person.json (`core.body.person`). model: the BodyModel (default: the file person.json names,
    else the shipped model). depth: {view name: depth image path} for the person's views (default:
    the front/back inputs person.json records, where those files exist). camera: a Camera or an
    intrinsics JSON path (default: the one person.json records). truth: a synthetic truth.json
    of the personalization input (`synth`, or a sample scan's), with truth_rest.obj beside it.
    track: track.json; sequence: its depth sequence folder (default: the one track.json records);
    sequence_truth: the sequence's truth.json (default: <sequence>/truth.json when present).

    Every input is read and checked before anything is drawn: a bad one raises InputError naming
    the file, and leaves no report. Returns {"html", "json": paths, "pictures": {name: path},
    "numbers": the report.json content, "seconds"}.
    """
    from ..fit.measure import MEASUREMENTS, measure_body
    from ..body.person import load_person

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    person_path = Path(person)

    # --- read and check every input first
    if model is None:
        from ..body.model import DEFAULT_MODEL, load_model

        doc = read_json(person_path, "person file")
        stored = _resolve((doc.get("model") or {}).get("path") if isinstance(doc, dict) else None)
        model = load_model(stored or DEFAULT_MODEL)
    p = load_person(person_path, model)
    inputs = p.extra.get("inputs") or {}
    base = [person_path.parent, Path.cwd()]
    tr = _read_truth(truth) if truth is not None else None
    if depth is None:
        depth = {name: _resolve(inputs.get(name), *base) for name in ("front", "back")}
        depth = {k: v for k, v in depth.items() if v is not None}
    # each view is read with the camera personalize read it with (person.json records it)
    cams = {}
    for name, path in depth.items():
        if name not in p.views:
            raise InputError(person_path, f"has no view {name!r} for the depth image {path}")
        cams[name] = recorded_view_cameras(inputs, name, base, camera)
        if cams[name] is None:
            raise InputError(path, "no camera intrinsics for this depth image (pass camera=)")
    tk = seq = st = errors = None
    if track is not None:
        from ..io.sequence import read_sequence, read_truth

        tk = read_track(track)
        seq_path = sequence if sequence is not None else _resolve(tk.inputs.get("sequence"),
                                                                  Path(track).parent, Path.cwd())
        seq = read_sequence(seq_path) if seq_path is not None else None
        st_path = sequence_truth
        if st_path is None and seq is not None and (Path(seq_path) / "truth.json").exists():
            st_path = Path(seq_path) / "truth.json"
        if st_path is not None:
            st = read_truth(st_path)
            try:
                errors = tracking_errors(tk, st, tk.bone_names)
            except (InputError, ValueError) as e:
                raise InputError(track, f"does not match the sequence truth {st_path}: "
                                        f"{getattr(e, 'problem', e)}") from e
    out_dir.mkdir(parents=True, exist_ok=True)

    numbers: dict = {"person": str(person_path), "height_m": round(model.height(p.shape), 4),
                     "fit": {k: v for k, v in (p.extra.get("fit") or {}).items() if not isinstance(v, (dict, list))}}
    if p.quality:                      # the fit's verdict, as personalize wrote it (core.fit.quality)
        numbers["quality"] = p.quality
    pictures: dict[str, Path] = {}

    # --- body and measurements
    meas = measure_body(model, model.rest_vertices(p.shape))
    mean_meas = measure_body(model, model.rest_vertices(None))
    true_meas = measure_body(model, tr["rest"]) if tr is not None and tr["rest"] is not None \
        and tr["rest"].shape == (model.n_vertices, 3) else None
    numbers["measurements_cm"] = {k: round(100 * meas[k], 1) for k in MEASUREMENTS}
    if true_meas is not None:
        numbers["truth_measurements_cm"] = {k: round(100 * true_meas[k], 1) for k in MEASUREMENTS}
    pictures["body"] = plot_bodies(model, p.shape, meas, out_dir / "body.png")

    # --- depth views
    fit_numbers = {}
    for name, path in depth.items():
        v = p.views[name]
        fv = fit_view(model, p.shape, v["pose"], v["camera_from_model"], cams[name].depth, path, cams[name].cloud)
        pictures[f"fit_{name}"] = plot_fit_view(name, fv, fv["camera"], out_dir / f"fit_{name}.png")
        fit_numbers[name] = {"points": int(len(fv["residual_mm"])), "residual_mm": _stats(fv["residual_mm"]),
                             "file": str(path), "camera": camera_record(fv["camera"], cams[name].source(fv["camera"]))}
        if tr is not None and tr["joints"].get(name):
            want = np.array([tr["joints"][name][b] for b in model.bone_names])
            fit_numbers[name]["joint_error_mm"] = _stats(1000 * np.linalg.norm(fv["joints"] - want, axis=1))
    for name, v in p.views.items():          # views without a depth image (a scan): joints only
        if name in fit_numbers or tr is None or not tr["joints"].get(name):
            continue
        got = transform(v["camera_from_model"], model.posed_joints(p.shape, v["pose"]))
        want = np.array([tr["joints"][name][b] for b in model.bone_names])
        fit_numbers[name] = {"joint_error_mm": _stats(1000 * np.linalg.norm(got - want, axis=1))}
    numbers["views"] = fit_numbers
    if tr is not None and tr["rest"] is not None:
        numbers["shape_vs_truth"] = shape_errors(model, p.shape, tr["rest"])

    # --- tracking
    if tk is not None:
        secs = tk.seconds
        tn = {"file": str(track), "frames": int(len(secs)), "skipped_frames": len(tk.skipped),
              "frames_per_second": round(len(secs) / float(secs.sum()), 2) if secs.sum() > 0 else None,
              "seconds": round(float(secs.sum()), 2), "fit_score_mm": _stats(1000 * tk.score),
              # frames_per_second and seconds are the forward pass's; this is the offline pass after it
              "backward_pass": tk.backward_pass or None}
        if errors is not None:
            tn["joint_error_mm"] = _stats(errors["per_joint"])
            tn["joint_error_mm_by_part"] = {k: round(float(errors[k].mean()), 1) for k in PARTS if k in errors}
        numbers["tracking"] = tn
        pictures["tracking"] = plot_tracking(tk, errors, out_dir / "tracking.png")
        if seq is not None:
            pictures["tracking_strip"] = plot_strip(tk, seq, model.parents, st, out_dir / "tracking_strip.png",
                                                    strip_frames, errors)

    numbers["report_seconds"] = round(time.perf_counter() - t_start, 2)
    js = write_text_atomic(out_dir / "report.json", json.dumps(numbers, indent=1) + "\n")
    page = _html(title, numbers, meas, mean_meas, true_meas, pictures, out_dir, tr is not None)
    out = write_text_atomic(out_dir / "report.html", page)
    return {"html": out, "json": js, "pictures": pictures, "numbers": numbers,
            "seconds": time.perf_counter() - t_start}


def _quality_html(q: dict | None, e, table) -> list[str]:
    """The fit's quality verdict (core.fit.quality) as HTML: the warnings, then per view and body
    part the share of points off the model and the residual median / 90th percentile."""
    if not q:
        return []
    out = [f"<h2>Fit quality: {e(q.get('verdict', '?'))}</h2>"]
    if q.get("warnings"):
        out.append("<ul>" + "".join(f"<li>{e(w)}</li>" for w in q["warnings"]) + "</ul>")
    off = q.get("off_model_mm")
    rows = []
    for name, v in (q.get("views") or {}).items():
        for part, r in [("all", v)] + list((v.get("parts") or {}).items()):
            if not r.get("points"):
                continue
            rows.append([name, part, r["points"], f"{100 * r['off_model_share']:.1f} %",
                         f"{_fmt(r['residual_median_mm'])} / {_fmt(r['residual_p90_mm'])} mm",
                         f"{100 * r['model_off_share']:.1f} %" if "model_off_share" in r else "-"])
    out.append(table(["view", "body part", "points", f"points off the model (> {_fmt(off, 0)} mm)",
                      "residual median / 90th percentile", "visible model surface over no data"], rows))
    return out


def _html(title, numbers, meas, mean_meas, true_meas, pictures, out_dir: Path, has_truth: bool) -> str:
    from ..fit.measure import MEASUREMENTS

    e = html.escape

    def img(name, alt):
        if name not in pictures:
            return ""
        return f'<p><img src="{e(pictures[name].name)}" alt="{e(alt)}"></p>'

    def table(head, rows):
        h = "".join(f"<th>{e(str(c))}</th>" for c in head)
        body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows)
        return f"<table><tr>{h}</tr>{body}</table>"

    fit = numbers.get("fit", {})
    parts = [f"<h1>{e(title)}</h1>",
             f"<p>Person: <code>{e(numbers['person'])}</code>. Height {100 * numbers['height_m']:.1f} cm.</p>"]
    rows = [["fit time", _fmt(fit.get("seconds"), 2, " s")],
            ["fit residual, mean / median (all views)",
             f"{_fmt(fit.get('residual_mean_mm'), 1)} / {_fmt(fit.get('residual_median_mm'), 1)} mm"]]
    for name, v in numbers.get("views", {}).items():
        if "residual_mm" in v:
            r = v["residual_mm"]
            rows.append([f"{name}: depth points to the fitted surface, mean / median",
                         f"{_fmt(r['mean'])} / {_fmt(r['median'])} mm ({v['points']} points)"])
        if "joint_error_mm" in v:
            j = v["joint_error_mm"]
            rows.append([f"{name}: joints against the truth, mean / max", f"{_fmt(j['mean'])} / {_fmt(j['max'])} mm"])
    s = numbers.get("shape_vs_truth")
    if s:
        rows += [["shape against the truth: vertex error, mean / median (offset removed)",
                  f"{_fmt(s['vertex_mean_mm'])} / {_fmt(s['vertex_median_mm'])} mm"],
                 ["best the shape space can do (oracle), mean", f"{_fmt(s['oracle_mean_mm'])} mm"],
                 ["height error", f"{s['height_error_mm']:+.1f} mm"]]
    t = numbers.get("tracking")
    if t:
        rows += [["tracking", f"{t['frames']} frames, {_fmt(t['frames_per_second'], 2)} frames/s"
                  + (f", {t['skipped_frames']} skipped" if t["skipped_frames"] else "")]]
        if "joint_error_mm" in t:
            j = t["joint_error_mm"]
            rows.append(["tracking: joints against the truth, mean / median",
                         f"{_fmt(j['mean'])} / {_fmt(j['median'])} mm"])
            rows.append(["tracking: mean joint error by body part",
                         ", ".join(f"{k} {v:.0f} mm" for k, v in t["joint_error_mm_by_part"].items())])
        rows.append(["tracking: fit score (two-way mean distance), median", f"{_fmt(t['fit_score_mm']['median'])} mm"])
    rows.append(["report written in", f"{numbers['report_seconds']:.1f} s"])
    parts += ["<h2>The numbers</h2>", table(["quantity", "value"], rows)]
    parts += _quality_html(numbers.get("quality"), e, table)

    parts.append("<h2>The body</h2>")
    head = ["measurement", "personalized", "mean body"] + (["truth"] if true_meas is not None else [])
    mrows = []
    for k, label in MEASUREMENTS.items():
        r = [label, f"{100 * meas[k]:.1f} cm", f"{100 * mean_meas[k]:.1f} cm"]
        if true_meas is not None:
            r.append(f"{100 * true_meas[k]:.1f} cm")
        mrows.append(r)
    parts.append(table(head, mrows))
    parts.append("<p class=note>Girths are tape-measure-like: the convex hull of the trunk's cross section "
                 "(arms left out), chest below the armpits, waist at the narrowest, hips at the fullest "
                 "point above the crotch; inseam from the crotch to the floor.</p>")
    parts.append(img("body", "the personalized body beside the mean body"))
    fits = [k for k in pictures if k.startswith("fit_")]
    if fits:
        parts.append("<h2>Personalization: the depth against the fitted body</h2>")
        for k in fits:
            parts.append(img(k, f"{k[4:]} view"))
    if "tracking" in pictures:
        parts.append("<h2>Tracking</h2>")
        parts.append(img("tracking", "joint error and speed over time"))
        parts.append(img("tracking_strip", "depth frames with the tracked skeleton"))
    if not has_truth:
        parts.append("<p class=note>No truth was given for the personalization input: errors against the "
                     "truth are not shown.</p>")
    style = ("body{font-family:sans-serif;max-width:1250px;margin:1em auto;color:#222}"
             "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
             "text-align:left}img{max-width:100%}.note{color:#666;font-size:90%}")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>" + e(title) + "</title><style>"
            + style + "</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")
