"""The held-out evaluation's clip split (bench/heldout/joints.py) and its extra training clips
(bench/heldout/cmu_extra: 30 fps copies of two CMU trials kept in the repository).

The extra clips must stay training clips, read as the MotionBuilder conversion's 31-joint
skeleton, and render at the same 30 fps as the 120 fps clips of ../shared/data/cmu taken every
4th frame (`bvh_step`): a clip played 4x too fast would still track, only worse."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.heldout.joints import HELDOUT, TRAINING, TRAINING_EXTRA
from bench.heldout.render import CMU, CMU_EXTRA, bvh_step, clip_path
from core.io.bvh import read_bvh


def test_extra_clips_are_training_clips_of_other_subjects():
    assert not set(TRAINING_EXTRA) & set(HELDOUT + TRAINING)
    held_subjects = {c.split("_")[0] for c in HELDOUT}
    for clip in TRAINING_EXTRA:
        assert (CMU_EXTRA / f"{clip}.bvh").is_file()
        # a held-out clip's own subject doing the same trial again would leak into the split
        assert clip.split("_")[0] not in held_subjects


@pytest.mark.parametrize("clip", TRAINING_EXTRA)
def test_extra_clip_is_a_30fps_motionbuilder_skeleton(clip):
    m = read_bvh(CMU_EXTRA / f"{clip}.bvh")
    assert m.n_joints == 31 and m.motion.shape[1] == 96
    assert "LeftForeArm" in m.names and "RightHand" in m.names
    assert m.frame_time == pytest.approx(1 / 30, rel=1e-4)
    # after the added T-pose line, motion: no frame repeats the one before it (a copy that
    # doubled lines, or a clip that stands still, would)
    steps = np.abs(np.diff(m.motion[1:], axis=0)).max(axis=1)
    assert steps.min() > 0


def test_frame_step_keeps_30fps_whatever_the_file_rate():
    extra = CMU_EXTRA / f"{TRAINING_EXTRA[0]}.bvh"
    assert bvh_step(extra, 4) == (1, pytest.approx(30.0, rel=1e-4))
    assert bvh_step(extra, 8) == (2, pytest.approx(15.0, rel=1e-4))
    shared = CMU / f"{TRAINING[0]}.bvh"
    if not shared.is_file():
        pytest.skip(f"the CMU clips are not at {CMU} (../shared/data/cmu)")
    assert bvh_step(shared, 4) == (4, pytest.approx(30.0, rel=1e-4))


def test_clip_path_prefers_the_given_folder(tmp_path):
    clip = TRAINING_EXTRA[0]
    assert clip_path(clip, tmp_path) == CMU_EXTRA / f"{clip}.bvh"
    (tmp_path / f"{clip}.bvh").write_text("HIERARCHY\n")
    assert clip_path(clip, tmp_path) == Path(tmp_path) / f"{clip}.bvh"
    assert clip_path("99_99", tmp_path) == Path(tmp_path) / "99_99.bvh"     # missing: named as asked
