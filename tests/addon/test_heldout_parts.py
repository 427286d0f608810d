"""The held-out renderer's true body parts (bench/heldout/render.py --parts) and the shipped part
forest on them: every body pixel has a part, the left and right parts lie on the person's left and
right (nearer their own side's joint), and the forest labels these frames, which neither its
training nor the project's renderer made, above a measured bound.

Two frames of the held-out side-on jumping jacks (23_15) at 320x240, Kinect v1 noise, rendered
once for the module.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy", reason="the held-out renderer needs the bpy module (Blender 5.0 as a Python module)")

REPO = Path(__file__).resolve().parents[2]
CMU = REPO.parent / "shared" / "data" / "cmu"
if not (CMU / "23_15.bvh").is_file():
    pytest.skip(f"the CMU clips are not at {CMU} (../shared/data/cmu)", allow_module_level=True)

from core.io.camera import load_intrinsics  # noqa: E402
from core.io.depth import read_depth  # noqa: E402
from core.track import parts as P  # noqa: E402

# Measured on these two frames with the shipped forest: per-pixel accuracy 0.412 (0.44, 0.39; a
# person side-on, arms and legs crossing); always the commonest part (thigh_left, 11.9 % of the
# training pixels) would give about 0.12.
PIXEL_ACCURACY = 0.34


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from bench.heldout.render import render_clip

    out = tmp_path_factory.mktemp("heldout_parts")
    doc = render_clip("23_15", out, seed=0, size=(320, 240), sensors=("kinect1",), max_frames=2, step=60,
                      pair=False, parts=True)
    return out / "23_15", doc


def test_parts_cover_the_body_and_sides_are_right(rendered):
    folder, doc = rendered
    assert doc["settings"]["parts"] is True
    with np.load(folder / "clean.npz", allow_pickle=False) as z:
        body = z["labels"] == 1
    with np.load(folder / "parts.npz", allow_pickle=False) as z:
        parts, names = z["parts"], tuple(str(s) for s in z["part_names"])
    assert names == P.PART_NAMES
    assert body.sum() > 1000
    assert np.all(parts[body] >= 0) and np.all(parts[~body] == -1)
    truth = json.loads((folder / "kinect1" / "truth.json").read_text())
    cam = load_intrinsics(folder / "kinect1" / "intrinsics.json")
    depth = np.load(folder / "clean.npz", allow_pickle=False)["depth_mm"] / 1000.0
    for f, fr in enumerate(truth["frames"]):
        J = {k: np.asarray(v) for k, v in fr["joints"].items()}
        for part, own, other in (("hand_left", "LeftHand", "RightHand"), ("hand_right", "RightHand", "LeftHand"),
                                 ("foot_left", "LeftFoot", "RightFoot"), ("foot_right", "RightFoot", "LeftFoot")):
            r, c = np.nonzero(parts[f] == P.PART_NAMES.index(part))
            if len(r) < 5:
                continue
            z = depth[f][r, c]
            pts = np.stack([(c - cam.cx) / cam.fx * z, (r - cam.cy) / cam.fy * z, z], 1)
            assert np.median(np.linalg.norm(pts - J[own], axis=1)) < np.median(np.linalg.norm(pts - J[other], axis=1))


def test_forest_labels_heldout_frames(rendered):
    folder, _ = rendered
    forest = P.load_forest()
    cam = load_intrinsics(folder / "kinect1" / "intrinsics.json")
    with np.load(folder / "clean.npz", allow_pickle=False) as z:
        body = z["labels"] == 1
    with np.load(folder / "parts.npz", allow_pickle=False) as z:
        parts = z["parts"].astype(np.int16)
    hit = total = 0
    for f, png in enumerate(sorted((folder / "kinect1").glob("frame_*.png"))):
        depth = read_depth(png, cam)
        mask = body[f] & (depth > 0)
        pred = P.predict_parts(forest, depth, mask, cam)
        hit += int((pred.labels[mask] == parts[f][mask]).sum())
        total += int(mask.sum())
    assert total > 1000
    assert hit / total >= PIXEL_ACCURACY
