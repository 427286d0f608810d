"""Why arms are lost: per frame and arm of a tracked Blender-rendered training sequence, the
wrist / elbow / shoulder errors of the forward pass and of the final (backward + smoothed) poses,
and a cause for every frame whose wrist is more than 100 mm off.

Causes, checked in this order (the first that holds names the frame):

- ``swap``: the tracked wrist lies within 100 mm of the OTHER arm's true wrist (left and right
  confused);
- ``chain``: the shoulder joint (the upper arm's head, "RightArm") is more than 60 mm off: the arm
  starts wrong (clavicle or trunk);
- ``neutral``: the tracked wrist is within 60 mm of where the relaxed arm's wrist would be on the
  tracked trunk, while the true wrist is not (the arm was not followed);
- ``hidden``: the true wrist is behind the observed depth at its pixel by more than 6 cm (the
  camera cannot see it);
- ``free``: the tracked wrist projects onto background or in front of the person's depth (the
  camera sees through it);
- ``surface``: the tracked wrist lies on the person's depth but in the wrong place (a forearm slid
  onto the trunk or a leg).

Per sequence it prints a table of the causes (frames, mean wrist error), the lost frames of the
forward pass and the final ones, the stretches of lost frames, the clavicle's and the upper arm's
angle to the truth, and the points whose nearest fitted vertex is on each arm.

    PYTHONPATH=. .venv/bin/python bench/diag_arms.py --cache /work/heldout-cache --clips 131_01 75_17
"""
from __future__ import annotations

from common import pin_one_cpu, table  # first: pins BLAS threads before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from bench_heldout import _option, blender_sequence, personalize, tracked_window  # noqa: E402
from core.body.model import load_model  # noqa: E402
from core.io.camera import load_intrinsics, transform  # noqa: E402
from core.track import frame_tracker as ft  # noqa: E402
from core.track.posedb import load_posedb  # noqa: E402
from core.track.tracker import track_sequence  # noqa: E402

LOST_MM = 100.0
CHAIN_MM = 60.0
NEUTRAL_MM = 60.0
HIDDEN_M = 0.06
CAUSES = ("swap", "chain", "neutral", "hidden", "free", "surface")
SIDES = ("Left", "Right")


class Recorder:
    """Wraps a Tracker's frame_data and step to keep, per frame index, the frame's data (last
    made: the backward pass's when it ran) and the forward pass's pose and hypothesis."""

    def __init__(self):
        self.data, self.forward, self.names, self.tracker = {}, {}, {}, None
        orig_init, orig_fd, orig_step = ft.Tracker.__init__, ft.Tracker.frame_data, ft.Tracker.step
        rec = self

        def init(tr, *a, **k):
            orig_init(tr, *a, **k)
            rec.tracker = tr

        def frame_data(tr, seg):
            d = orig_fd(tr, seg)
            rec._last = d
            return d

        def step(tr, index, t, seg):
            f = orig_step(tr, index, t, seg)
            rec.forward[index] = f
            return f

        def revisit(tr, frame, seg, later, before):
            out = orig_rev(tr, frame, seg, later, before)
            rec.data[frame.index] = rec._last
            rec.names[frame.index] = None if out is None else out.hypothesis
            return out

        orig_rev = ft.Tracker.revisit
        ft.Tracker.__init__, ft.Tracker.frame_data, ft.Tracker.step, ft.Tracker.revisit = init, frame_data, step, revisit
        self._orig = orig_init, orig_fd, orig_step, orig_rev

    def fd_after_step(self, index):
        return self.data.get(index)

    def close(self):
        ft.Tracker.__init__, ft.Tracker.frame_data, ft.Tracker.step, ft.Tracker.revisit = self._orig


def arm_points(tracker, pose, data) -> dict:
    """Per arm: (points whose nearest fitted vertex is the arm's, share of its vertices seen)."""
    from scipy.spatial import cKDTree

    V, N = tracker.kernel.skin(tracker.kernel.fk(pose))
    seen = tracker.visible(V, N, data)[0]
    j = cKDTree(V).query(data.points, distance_upper_bound=0.06)[1]
    ok = j < len(V)
    out = {}
    for side, row in zip(SIDES, ft.ARM_ROWS):
        m = tracker.limb_masks[row]
        out[side] = (int(np.count_nonzero(m[j[ok]])), float(np.count_nonzero(seen & m) / max(1, m.sum())))
    return out


def angle(a, b) -> np.ndarray:
    """Degrees between rows of a and b (n, 3)."""
    c = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def diagnose(model, shape, seq, tj, posedb, pixel, seed: int, options=None) -> dict:
    """Per frame and arm of `seq` tracked with the shipped defaults and `options`
    (TrackerSettings fields): the errors (mm), angles (deg) and cause of the module docstring."""
    rec = Recorder()
    try:
        frames, tracker = track_sequence(model, shape, seq, posedb=posedb, pixel=pixel, seed=seed,
                                         **(options or {}))
    finally:
        rec.close()
    cam = seq.camera
    relaxed = tracker.named_poses["relaxed"]
    bi = model.bone_index
    out = {"frames": [], "n": len(frames)}
    for f in frames:
        i = f.index
        fw = rec.forward[i]
        data = rec.data.get(i)
        t = tj[i]
        row = {"i": i, "name": f.hypothesis, "fwname": fw.hypothesis}
        pts = arm_points(tracker, f.pose, data) if data is not None else {}
        for side in SIDES:
            other = "Right" if side == "Left" else "Left"
            limb = f"{side.lower()} arm"
            jw, je, js, jc = bi(f"{side}Hand"), bi(f"{side}ForeArm"), bi(f"{side}Arm"), bi(f"{side}Shoulder")
            e = lambda J, k: 1000 * float(np.linalg.norm(J[k] - t[k]))  # noqa: E731
            r = {"wrist": e(f.joints, jw), "elbow": e(f.joints, je), "shoulder": e(f.joints, js),
                 "fw_wrist": e(fw.joints, jw), "fw_elbow": e(fw.joints, je),
                 "swap_mm": 1000 * float(np.linalg.norm(f.joints[jw] - t[bi(f"{other}Hand")])),
                 "clav_deg": float(angle(f.joints[js] - f.joints[jc], t[js] - t[jc])),
                 "upper_deg": float(angle(f.joints[je] - f.joints[js], t[je] - t[js])),
                 "fore_deg": float(angle(f.joints[jw] - f.joints[je], t[jw] - t[je]))}
            cd = 3 + np.flatnonzero(model.dofs.bone == jc)
            r["clav_dofs_deg"] = np.degrees(f.pose[cd]).tolist()
            for key, J in (("trk", f.joints), ("true", t)):
                up = J[bi("Neck")] - J[bi("Spine1")]
                lat = J[bi("LeftUpLeg")] - J[bi("RightUpLeg")]
                up /= np.linalg.norm(up)
                lat -= up * (lat @ up)
                lat /= np.linalg.norm(lat)
                fwd = np.cross(lat, up)            # the person's front (left x up)
                c = J[js] - J[jc]
                c /= np.linalg.norm(c)
                r[f"clav_elev_{key}"] = float(np.degrees(np.arcsin(np.clip(c @ up, -1, 1))))
                r[f"clav_fwd_{key}"] = float(np.degrees(np.arcsin(np.clip(c @ fwd, -1, 1))))
            q = f.pose.copy()
            q[tracker.limb_dofs[limb]] = relaxed[tracker.limb_dofs[limb]]
            rw = transform(tracker.cam_from_model, tracker.kernel.joints(q))[jw]
            r["neutral_mm"] = 1000 * float(np.linalg.norm(f.joints[jw] - rw))
            r["true_neutral_mm"] = 1000 * float(np.linalg.norm(t[jw] - rw))
            if data is not None:
                z = data.zimg
                for key, P in (("true", t[jw]), ("trk", f.joints[jw])):
                    u, v = np.round(cam.project(P[None])[0]).astype(int)
                    inside = 0 <= u < z.shape[1] and 0 <= v < z.shape[0]
                    obs = float(z[v, u]) if inside else 0.0
                    r[f"{key}_gap"] = (P[2] - obs) if obs > 0 else np.inf      # > 0: behind the depth
                r["points"], r["seen"] = pts[side]
            cause = None
            if r["wrist"] > LOST_MM:
                if r["swap_mm"] < LOST_MM and r["swap_mm"] < r["wrist"]:
                    cause = "swap"
                elif r["shoulder"] > CHAIN_MM:
                    cause = "chain"
                elif r["neutral_mm"] < NEUTRAL_MM and r["true_neutral_mm"] > LOST_MM:
                    cause = "neutral"
                elif data is not None and np.isfinite(r["true_gap"]) and r["true_gap"] > HIDDEN_M:
                    cause = "hidden"
                elif data is not None and (not np.isfinite(r["trk_gap"]) or r["trk_gap"] < -HIDDEN_M):
                    cause = "free"
                else:
                    cause = "surface"
            r["cause"] = cause
            row[side] = r
        out["frames"].append(row)
    return out


def runs(flags) -> list[int]:
    """Lengths of the runs of True in a bool sequence."""
    out, n = [], 0
    for x in list(flags) + [False]:
        if x:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out


def summarise(label: str, d: dict) -> list[list]:
    rows = []
    for side in SIDES:
        R = [f[side] for f in d["frames"]]
        lost = [r["cause"] is not None for r in R]
        fw_lost = [r["fw_wrist"] > LOST_MM for r in R]
        c = Counter(r["cause"] for r in R if r["cause"])
        st = runs(lost)
        med = lambda key, sel: float(np.median([r[key] for r, s in zip(R, sel) if s and key in r])) if any(s and key in r for r, s in zip(R, sel)) else float("nan")  # noqa: E731
        ok = [not x for x in lost]
        rows.append([label, side, len(R), f"{np.mean([r['wrist'] for r in R]):.0f}",
                     f"{np.mean([r['elbow'] for r in R]):.0f}", f"{np.mean([r['shoulder'] for r in R]):.0f}",
                     sum(fw_lost), sum(lost), sum(a and not b for a, b in zip(lost, fw_lost)),
                     sum(b and not a for a, b in zip(lost, fw_lost)),
                     " ".join(f"{k}:{c[k]}" for k in CAUSES if c[k]) or "-",
                     f"{len(st)} / {max(st) if st else 0}",
                     f"{med('clav_deg', lost):.0f} / {med('clav_deg', ok):.0f}",
                     f"{med('upper_deg', lost):.0f} / {med('upper_deg', ok):.0f}",
                     f"{med('points', lost):.0f} / {med('points', ok):.0f}",
                     f"{med('seen', lost):.2f} / {med('seen', ok):.2f}"])
    return rows


HEAD = ["sequence", "arm", "frames", "wrist mm", "elbow mm", "shoulder mm", "lost fw", "lost final",
        "lost by bw", "mended by bw", "causes (final)", "stretches / longest", "clavicle deg lost/ok",
        "upper arm deg lost/ok", "arm points lost/ok", "seen share lost/ok"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", default="/work/heldout-cache")
    ap.add_argument("--clips", nargs="+", default=["131_01", "75_17", "74_06"])
    ap.add_argument("--sensors", nargs="+", default=["kinect1", "tof"])
    ap.add_argument("--track-seed", type=int, default=0)
    ap.add_argument("--track-frames", type=int, default=None)
    ap.add_argument("--json", help="per-frame rows to this file")
    ap.add_argument("--option", action="append", type=_option, metavar="NAME=VALUE",
                    help="a TrackerSettings field of the tracker (true/false, numbers, none), repeatable")
    args = ap.parse_args(argv)
    print(f"# diag_arms: {' '.join(sys.argv)}\n\n{pin_one_cpu()}\n")
    model, posedb = load_model(), load_posedb()
    rows, dump = [], {}
    for clip in args.clips:
        folder = Path(args.cache) / clip
        shape, _ = personalize(model, folder / "pair", load_intrinsics(folder / "pair" / "intrinsics.json"))
        for sensor in args.sensors:
            seq, tj, pixel, _ = tracked_window(model, *blender_sequence(model, folder / sensor), args)
            d = diagnose(model, shape, seq, tj, posedb, pixel, args.track_seed, dict(args.option or []))
            rows += summarise(f"{clip} {sensor}", d)
            dump[f"{clip} {sensor}"] = d
            print(f"{clip} {sensor} done", file=sys.stderr, flush=True)
    print(table(HEAD, rows))
    if args.json:
        Path(args.json).write_text(json.dumps(dump, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
