"""Where the personalization's vertex error comes from, on the bench's held-out synthetic pairs.

Renders bench_personalize.py's depth pairs once into --cache (same keys, distances and seeds as
its defaults; a second --noise gets its own folder), then fits each pair in the ways --modes names
and prints, per way, the mean vertex error (centroid aligned, as the bench) split by body region
(the dominant skin bone of each vertex: head, hands, feet, arms, legs, trunk), with each region's
share of the mean, beside the oracle's (the true rest mesh projected onto the shape space):

- ``fit``: `personalize_depth` as shipped (with --option overrides);
- ``true-pose``: the views in the true model frame (truth.json's camera_from_model), the fit
  started from the true poses and the *mean* shape (no stature start: compare with care);
- ``true-pose-fixed``: the shape stages from the mean shape with the poses held at the truth;
- ``true-shape``: started from the in-span truth (`model.project`) and the true poses, the
  default schedule after its pose-only stage, everything free: where the energy's minimum is;
- ``true-shape-fixed``: the same with the poses held at the truth (shape only).

The true-* modes also print the posed error per region in the true frame ("POSED" rows) and the
root's fitted translation and angles against the truth. Every mode prints the fitted shape minus
the oracle in prior sd per component (a bias shared by the bodies shows as a mean far from 0), also
against the oracle with a free translation (`projection_with_translation`), and how far the data's
crotch (the top of the gap between the legs, `core.fit.crotch`) lies above the fitted model's.
--hold BONES holds those bones at each view's true angles (fit and true-pose modes); --pairs
m2d|d2m keeps one direction of surface pairs; --m2d-min-ray-cos drops the model -> data pairs of
vertices seen at grazing angles.
--option NAME=EXPR passes a keyword to `personalize` (EXPR a Python expression with np, P =
core.fit.personalize and model in scope): a developer's tool, e.g.
``--option floor_band=0.0 --option "pose_sigma=P.scan_pose_sigma(model)"`` (the settings before
session 15).

Usage::

    PYTHONPATH=. .venv/bin/python bench/diag_personalize.py --bodies 20 --modes fit true-shape true-shape-fixed
"""
from __future__ import annotations

from common import f1, pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse
import contextlib  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from core.body.model import load_model  # noqa: E402
from core.io.camera import Camera  # noqa: E402
from core.io.mesh import read_mesh  # noqa: E402
from core.fit import personalize as P  # noqa: E402
from core.fit.crotch import crotch_offset  # noqa: E402
from core.synth.pair import synth_command  # noqa: E402

REGIONS = ("head", "hands", "feet", "arms", "legs", "trunk")


def vertex_regions(model) -> np.ndarray:
    """Region index (into REGIONS) of each vertex, from its dominant skin bone."""
    names = model.bone_names
    def region(n):
        if n in ("Neck", "Neck1", "Head"):
            return 0
        if any(k in n for k in ("Hand", "Thumb", "Finger")):
            return 1
        if "Foot" in n or "Toe" in n:
            return 2
        if "Arm" in n and "UpLeg" not in n:
            return 3
        if "Leg" in n:
            return 4
        return 5
    bone_region = np.array([region(n) for n in names])
    return bone_region[np.asarray(model.weights.argmax(axis=1)).ravel()]


def aligned_offsets(fit_rest, true_rest) -> np.ndarray:
    """Fit minus truth per vertex (V, 3), mm, rest frame (x across, y depth, z up), centroids aligned."""
    return 1000 * (fit_rest + (true_rest.mean(0) - fit_rest.mean(0)) - true_rest)


def aligned_errors(fit_rest, true_rest) -> np.ndarray:
    return np.linalg.norm(aligned_offsets(fit_rest, true_rest), axis=1)


def ensure_pairs(model, keys, distances, cache: Path, seed=0, noise="kinect1"):
    from core.body.makehuman import BodySampler

    sampler = None
    for key, dist in zip(keys, distances):
        d = cache / f"depth_{key}"
        if (d / "truth.json").exists():
            continue
        sampler = sampler or BodySampler()
        synth_command(key, "both", "scan", "kinect1", float(dist), noise, d, seed, 1.0,
                      model=model, sampler=sampler)


def truth_views(model, d: Path, camera):
    """The two views in the true model frame, and the true poses."""
    from core.io.views import read_view
    from core.fit.segment import segment_person

    truth = json.loads((d / "truth.json").read_text())
    views, poses = [], []
    for name in ("front", "back"):
        t = truth["views"][name]
        frame = np.asarray(t["camera_from_model"])
        grid = read_view(d / f"{name}.png", camera, None)
        seg = segment_person(grid.points, grid.valid, grid.camera, source=d)
        v, _ = P.view_from_segmentation(model, seg, grid.camera, name, np.asarray(t["pose"]), frame=frame)
        views.append(v)
        poses.append(np.asarray(t["pose"]))
    return views, poses, np.asarray(truth["shape"])


def projection_with_translation(model, rest: np.ndarray) -> np.ndarray:
    """The shape (R,) whose rest mesh plus a free translation is nearest (least squares over the
    vertices) to `rest` (P, 3): `model.project` fixes the frame, and a few mm of vertical offset
    in the true rest mesh go into components 0 and 2; the fit (a free root) and the bench's error
    (centroid aligned) do not see that offset."""
    R = model.n_components
    A = np.hstack([model.basis[:R].reshape(R, -1).T, np.tile(np.eye(3), (model.n_vertices, 1))])
    return np.linalg.lstsq(A, (np.asarray(rest) - model.mean).ravel(), rcond=None)[0][:R]


def filtered_pairs(pairs: str, min_ray_cos: float | None):
    """A copy of `core.fit.personalize.correspondences` that keeps one direction of its surface
    pairs (pairs "m2d": model -> data only, "d2m": data -> model only, "both") and, with
    min_ray_cos, the model -> data pairs only of vertices whose normal makes a cosine above it
    with the ray to the camera (the sensor loses pixels at grazing incidence)."""
    from scipy.spatial import cKDTree
    from core.fit.problem import Correspondences

    def correspondences(vertices, normals, visible, view, samples, gate, rng, min_cos=0.2, floor_band=0.0):
        src = visible
        if floor_band > 0 and view.floor is not None:
            src = visible[vertices[visible] @ view.floor[:3] + view.floor[3] >= floor_band]
        if min_ray_cos is not None and view.camera is not None:
            ray = view.camera_centre - vertices[src]
            src = src[np.einsum("ij,ij->i", normals[src], ray) / np.linalg.norm(ray, axis=1) > min_ray_cos]
        if pairs == "d2m":
            src = src[:0]
        vis = src if len(src) <= samples else rng.choice(src, samples, replace=False)
        d1, j1 = view.tree.query(vertices[vis], distance_upper_bound=gate)
        ok1 = np.isfinite(d1)
        pv, pt = [vis[ok1]], [view.points[j1[ok1]]]
        dn = [view.normals[j1[ok1]]] if view.normals is not None else None
        n_data = len(view.points)
        di = np.arange(n_data) if n_data <= samples else rng.choice(n_data, samples, replace=False)
        if pairs == "m2d":
            di = di[:0]
        d2, j2 = cKDTree(vertices[visible]).query(view.points[di], distance_upper_bound=gate)
        ok2 = np.isfinite(d2)
        pv.append(visible[j2[ok2]])
        pt.append(view.points[di[ok2]])
        if dn is not None:
            dn.append(view.normals[di[ok2]])
        vertex, target = np.concatenate(pv), np.concatenate(pt)
        normal = normals[vertex]
        keep = np.ones(len(vertex), bool) if dn is None else np.einsum("ij,ij->i", normal, np.concatenate(dn)) > min_cos
        return Correspondences(vertex=vertex[keep], target=target[keep], normal=normal[keep])
    return correspondences


@contextlib.contextmanager
def held_at_truth(model, d: Path, bones: list[str]):
    """Within: `personalize`'s stages hold the DOFs of `bones` at each view's true angles (the
    pose prior's mean per view at the truth, sigma 0.01 rad); the other DOFs as shipped. Joint
    angles are local, so the fit's frame does not matter, except for the root ("Hips"): hold it
    in the true-pose mode only (the views in the true frame). The root translation has no prior
    to hold it by (the true-pose-fixed mode holds every pose, translation included)."""
    if not bones:
        yield
        return
    unknown = set(bones) - set(model.bone_names)
    if unknown:
        raise SystemExit(f"unknown bones {sorted(unknown)}")
    truth = json.loads((d / "truth.json").read_text())
    true = np.array([np.asarray(truth["views"][n]["pose"])[3:] for n in ("front", "back")])
    held = np.isin(np.asarray(model.bone_names)[model.dofs.bone], bones)
    original = P._run_stages

    def run(model_, views, poses0, stages, *a, pose_mean=None, pose_sigma=None, **k):
        D = len(model.dofs.bone)
        mean = np.tile(np.zeros(D) if pose_mean is None else pose_mean, (len(views), 1))
        mean[:, held] = true[: len(views), held]
        sigma = np.array(P.scan_pose_sigma(model) if pose_sigma is None else pose_sigma, float)
        sigma[held] = 0.01
        return original(model_, views, poses0, stages, *a, pose_mean=mean, pose_sigma=sigma, **k)

    P._run_stages = run
    try:
        yield
    finally:
        P._run_stages = original


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--bodies", type=int, default=20)
    ap.add_argument("--first-key", type=int, default=100)
    ap.add_argument("--cache", default="/tmp/fitacc/pairs")
    ap.add_argument("--modes", nargs="+", default=["fit"])
    ap.add_argument("--option", action="append", default=[], help="personalize kwarg NAME=VALUE (python literal)")
    ap.add_argument("--pairs", choices=("both", "m2d", "d2m"), default="both",
                    help="keep only the model -> data (m2d) or the data -> model (d2m) surface pairs")
    ap.add_argument("--m2d-min-ray-cos", type=float, default=None,
                    help="model -> data pairs only for vertices whose normal faces the camera this much")
    ap.add_argument("--json", default=None)
    ap.add_argument("--noise", default="kinect1")
    ap.add_argument("--hold", default="", help="fit and true-pose modes: comma-separated bones whose DOFs are held at each "
                                               "view's true angles (a 0.01 rad prior), e.g. LowerBack,Spine,Spine1")
    args = ap.parse_args(argv)
    pin_one_cpu()
    model = load_model()
    keys = list(range(args.first_key, args.first_key + args.bodies))
    distances = np.random.default_rng([0, 0]).uniform(2.0, 3.0, 100)[: len(keys)]
    cache = Path(args.cache) if args.noise == "kinect1" else Path(args.cache + "_" + args.noise)
    ensure_pairs(model, keys, distances, cache, noise=args.noise)
    camera = Camera.preset("kinect1")
    kw = {}
    for o in args.option:
        k, v = o.split("=", 1)
        kw[k] = eval(v, {"np": np, "P": P, "model": model})
    if args.pairs != "both" or args.m2d_min_ray_cos is not None:
        P.correspondences = filtered_pairs(args.pairs, args.m2d_min_ray_cos)
    reg = vertex_regions(model)
    out = {m: [] for m in args.modes}
    for key in keys:
        d = cache / f"depth_{key}"
        true_rest, _ = read_mesh(d / "truth_rest.obj")
        oracle_shape = model.project(true_rest)
        oracle_free = projection_with_translation(model, true_rest)
        for mode in args.modes:
            t = time.process_time()
            if mode == "fit":
                with held_at_truth(model, d, args.hold.split(",") if args.hold else []):
                    fit = P.personalize_depth(model, d / "front.png", d / "back.png", camera, **kw)
            else:
                views, poses, _ = truth_views(model, d, camera)
                if mode == "true-pose":
                    with held_at_truth(model, d, args.hold.split(",") if args.hold else []):
                        fit = P.personalize(model, views, poses, arm_candidates=None, **kw)
                elif mode == "true-pose-fixed":
                    fit = _shape_only(model, views, poses, None, kw)
                elif mode == "true-shape-fixed":
                    fit = _shape_only(model, views, poses, oracle_shape, kw)
                elif mode == "true-shape":
                    rest = {k: v for k, v in kw.items() if k != "stages"}
                    fit = P.personalize(model, views, poses, arm_candidates=None, shape0=oracle_shape,
                                        stages=tuple(kw.get("stages", P.DEFAULT_STAGES))[1:], **rest)
                else:
                    raise SystemExit(f"unknown mode {mode}")
            cpu = time.process_time() - t
            off = aligned_offsets(model.rest_vertices(fit.shape), true_rest)
            e = np.linalg.norm(off, axis=1)
            o = aligned_errors(model.rest_vertices(oracle_shape), true_rest)
            row = {"key": key, "mean": float(e.mean()), "oracle": float(o.mean()), "cpu": cpu,
                   "height_err": 1000 * (model.height(fit.shape) - float(np.ptp(true_rest[:, 2]))),
                   "dshape": (np.asarray(fit.shape) - oracle_shape).tolist(),
                   "dshape_free": (np.asarray(fit.shape) - oracle_free).tolist()}
            # the data's crotch (top of the gap between the legs) above the fitted model's, per view
            offs = [crotch_offset(model, model.pose(fit.shape, q).vertices, v) for v, q in zip(fit.views, fit.poses)]
            row["crotch"] = [None if o is None else 1000 * o[0] for o in offs]
            for i, r in enumerate(REGIONS):
                row[r] = float(e[reg == i].mean())
                row["o_" + r] = float(o[reg == i].mean())
                row["s_" + r] = float(e[reg == i].sum() / len(e))     # share of the mean
                row["ax_" + r] = np.abs(off[reg == i]).mean(0).tolist()  # mean |across|, |depth|, |up|
                row["sg_" + r] = off[reg == i].mean(0).tolist()          # signed mean per axis
            row["ax_all"] = np.abs(off).mean(0).tolist()
            if mode != "fit":      # posed error in the true frame, per region, both views
                truth = json.loads((d / "truth.json").read_text())
                ep = []
                for k, name in enumerate(("front", "back")):
                    Vt = model.pose_mesh(true_rest, np.asarray(truth["views"][name]["pose"])).vertices
                    Vf = model.pose(fit.shape, fit.poses[k]).vertices
                    ep.append(1000 * np.linalg.norm(Vf - Vt, axis=1))
                ep = np.mean(ep, axis=0)
                for i, r in enumerate(REGIONS):
                    row["p_" + r] = float(ep[reg == i].mean())
                root = np.r_[0, 1, 2, 3 + np.flatnonzero(model.dofs.bone == 0)]   # translation, Hips DOFs
                row["droot"] = [(np.asarray(fit.poses[k])[root]
                                 - np.asarray(truth["views"][n]["pose"])[root]).tolist()
                                for k, n in enumerate(("front", "back"))]
            out[mode].append(row)
            print(f"{key} {mode}: {row['mean']:.2f} (oracle {row['oracle']:.2f}) "
                  + " ".join(f"{r} {row[r]:.1f}" for r in REGIONS) + f" h {row['height_err']:+.1f} cpu {cpu:.2f}",
                  file=sys.stderr, flush=True)
    sd = np.sqrt(model.variances)
    for mode, rs in out.items():     # the shape's error in prior standard deviations: a shared bias?
        for k, label in (("dshape", "oracle"), ("dshape_free", "oracle with a free translation")):
            z = np.array([np.asarray(r[k]) / sd for r in rs])
            print(f"{mode}: fit - {label}, shape, mean (sd over bodies) in prior sd, components 0-7: "
                  + ", ".join(f"{m:+.2f} ({s_:.2f})" for m, s_ in zip(z.mean(0)[:8], z.std(0)[:8])))
        cr = [c for r in rs for c in r["crotch"] if c is not None]
        print(f"{mode}: crotch, data above model (mm; one pixel is about 4 mm): mean {np.mean(cr):+.1f} "
              f"(sd {np.std(cr):.1f}) over {len(cr)} of {2 * len(rs)} views" if cr else f"{mode}: crotch: no gap found")
        if "droot" in rs[0]:
            dr = np.array([r["droot"] for r in rs])     # (bodies, views, 3 + Hips DOFs)
            for k, n in enumerate(("front", "back")):
                print(f"{mode}: root fit - truth, {n}: translation (mm) "
                      + ", ".join(f"{1000 * x:+.1f}" for x in dr[:, k, :3].mean(0))
                      + "; Hips DOFs (deg) " + ", ".join(f"{np.degrees(x):+.2f}" for x in dr[:, k, 3:].mean(0))
                      + " (sd " + ", ".join(f"{np.degrees(x):.2f}" for x in dr[:, k, 3:].std(0)) + ")")
    counts = [int((reg == i).sum()) for i in range(len(REGIONS))]
    print("vertices per region: " + ", ".join(f"{r} {c}" for r, c in zip(REGIONS, counts)) + "\n")
    hdr = ["mode", "mean (mm)", "oracle"] + [f"{r} (share)" for r in REGIONS] + ["|height err|", "median CPU s"]
    rows = []
    for mode, rs in out.items():
        rows.append([mode, f1(np.mean([r["mean"] for r in rs]), 2), f1(np.mean([r["oracle"] for r in rs]), 2)]
                    + [f"{np.mean([r[x] for r in rs]):.1f} ({np.mean([r['s_' + x] for r in rs]):.2f})" for x in REGIONS]
                    + [f1(np.mean([abs(r['height_err']) for r in rs]), 1), f1(np.median([r['cpu'] for r in rs]), 2)])
    for mode, rs in out.items():
        if "p_head" in rs[0]:
            rows.append([mode + " POSED", "", ""] + [f"{np.mean([r['p_' + x] for r in rs]):.1f}" for x in REGIONS] + ["", ""])
    rows.append(["oracle", "", ""] + [f"{np.mean([r['o_' + x] for r in rs]):.1f}" for x in REGIONS] + ["", ""])
    print(table(hdr, rows))
    # by axis (rest frame: x across, y depth, z up): mean |offset| per region, signed mean beside
    hdr = ["mode", "axis", "all"] + list(REGIONS)
    rows = []
    for mode, rs in out.items():
        for a, name in enumerate(("across", "depth", "up")):
            rows.append([mode, name, f1(np.mean([r["ax_all"][a] for r in rs]), 2)]
                        + [f"{np.mean([r['ax_' + x][a] for r in rs]):.1f} ({np.mean([r['sg_' + x][a] for r in rs]):+.1f})"
                           for x in REGIONS])
    print("\nmean |fit - truth| per axis (mm), signed mean in brackets:\n")
    print(table(hdr, rows))
    if args.json:
        Path(args.json).write_text(json.dumps(out))


def _shape_only(model, views, poses, shape0, kw):
    """The default schedule's shape stages with the poses held fixed."""
    from core.fit.problem import Priors, View, fit as lm_fit
    from core.fit.solver import SolverOptions
    from core.body.poses import sole_vertices

    rng = np.random.default_rng(0)
    shape = np.zeros(model.n_components) if shape0 is None else shape0
    soles = sole_vertices(model)
    feet = np.sign(model.mean[soles, 0])
    for stage in P.DEFAULT_STAGES[1:]:
        for _ in range(stage.iterations):
            fv = []
            for k, (view, pose) in enumerate(zip(views, poses)):
                posed = model.pose(shape, pose)
                nrm = P.mesh_normals(model, posed.vertices)
                vis = P.visible_vertices(model, posed.vertices, nrm, view)
                corr = P.correspondences(posed.vertices, nrm, vis, view, stage.samples, stage.gate, rng)
                fv.append(View(corr, point_weight=0.2, normal_weight=3.0, pose_of=k))
                if view.floor is not None:
                    fc = P.floor_contacts(soles, posed.vertices[soles], view.floor, feet)
                    fv.append(View(fc, point_weight=0.0, normal_weight=5.0, pose_of=k, robust=False))
            priors = Priors(shape=np.full(model.n_components, stage.shape_prior))
            opts = SolverOptions(max_iterations=stage.lm_steps, rel_tol=1e-6, robust="geman-mcclure",
                                 robust_scale=stage.robust)
            shape, _, _ = lm_fit(model, fv, shape, poses, fit_shape=True, fit_pose=False, priors=priors, options=opts)
    return P.PersonFit(shape=shape, poses=poses, views=views, stats={})


if __name__ == "__main__":
    main()
