"""Resuming a tracking run (core/track/checkpoint.py through core/app/pipeline.track_job): a run
stopped part way (cancelled through its progress callback, or killed with SIGKILL) leaves its
checkpoint in the output folder, and the same request run again goes on from it to the same track
as a run never stopped; a run that completes leaves no checkpoint; a checkpoint of another run, or
a damaged one, is ignored with a warning."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import warnings

import numpy as np
import pytest

from core.app.pipeline import Cancelled, TrackRequest, track_job
from core.track.checkpoint import CHECKPOINT_NAME, CheckpointWarning
from support import REPO

N_FRAMES = 24            # of the sample sequence (320x240): ~1 s to track both passes here
EVERY = 5                # frames between checkpoints


@pytest.fixture(scope="module")
def inputs(model, tmp_path_factory):
    """The first N_FRAMES frames of sample_scans/sequence (held-out body 7) and a person.json with
    that body's shape (these tests are about resuming, not personalization)."""
    from core.body.model import DEFAULT_MODEL
    from core.body.person import write_person

    root = tmp_path_factory.mktemp("resume")
    src = REPO / "sample_scans" / "sequence"
    seq = root / "seq"
    seq.mkdir()
    for name in sorted(p.name for p in src.glob("frame_*.png"))[:N_FRAMES] + ["intrinsics.json"]:
        shutil.copy(src / name, seq / name)
    shape = np.array(json.loads((REPO / "sample_scans" / "pair" / "truth.json").read_text())["shape"])
    write_person(root / "person", model, DEFAULT_MODEL, shape, {}, {}, {})
    return seq, root / "person" / "person.json"


def _request(inputs, out, **kw) -> TrackRequest:
    seq, person = inputs
    return TrackRequest(sequence=seq, person=person, out=out, **kw)


class _Recorder:
    """A progress callback that keeps the (stage, done) of each report and asks to stop at
    `stop` = (stage, done)."""

    def __init__(self, stop=None):
        self.stop, self.seen = stop, []

    def __call__(self, fraction, message):
        self.seen.append((message.stage, message.done))
        return (message.stage, message.done) == self.stop


@pytest.fixture(scope="module")
def unbroken(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("unbroken") / "track"
    result = track_job(_request(inputs, out), checkpoint_every=EVERY)
    return result, json.loads((out / "track.json").read_text()), out


def _same_track(result, doc, reference) -> None:
    ref_result, ref_doc, _ = reference
    assert [f.index for f in result.frames] == [f.index for f in ref_result.frames]
    assert [f.hypothesis for f in result.frames] == [f.hypothesis for f in ref_result.frames]
    np.testing.assert_allclose(result.poses, ref_result.poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose([f.joints for f in result.frames], [f.joints for f in ref_result.frames],
                               rtol=0, atol=1e-9)
    # track.json: the same poses; every field but the timings the same
    np.testing.assert_allclose([f["pose"] for f in doc["frames"]], [f["pose"] for f in ref_doc["frames"]],
                               rtol=0, atol=1e-9)
    strip = lambda d: {k: v for k, v in d.items() if k not in ("frames", "backward_pass", "inputs")}  # noqa: E731
    assert strip(doc) == strip(ref_doc)
    assert doc["backward_pass"]["frames_revised"] == ref_doc["backward_pass"]["frames_revised"]


def test_a_completed_run_leaves_no_checkpoint(unbroken):
    result, doc, out = unbroken
    assert len(result.frames) == N_FRAMES and doc["backward_pass"]["frames_revised"] > 0
    assert sorted(p.name for p in out.iterdir()) == ["track.bvh", "track.json"]


@pytest.mark.parametrize("stop, resumed_at", [(("forward", 13), ("forward", 11)),
                                              (("backward", 12), ("backward", 11))])
def test_a_stopped_run_resumes_to_the_unbroken_track(inputs, unbroken, tmp_path, stop, resumed_at):
    """Stopped at forward frame 13 (the checkpoint before frame 10 is the last) or at backward
    frame 12 of 23 (checkpoint after 10): nothing but the checkpoint is written; the same request
    again goes on from the checkpoint (its first report is the frame after it) and its track
    equals the unbroken run's."""
    out = tmp_path / "track"
    with pytest.raises(Cancelled):
        track_job(_request(inputs, out), progress=_Recorder(stop), checkpoint_every=EVERY)
    assert sorted(p.name for p in out.iterdir()) == [CHECKPOINT_NAME]
    again = _Recorder()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = track_job(_request(inputs, out), progress=again, checkpoint_every=EVERY)
    notes = [str(w.message) for w in caught if issubclass(w.category, CheckpointWarning)]
    assert len(notes) == 1 and notes[0].startswith("resuming from the checkpoint"), notes
    assert again.seen[0] == resumed_at
    _same_track(result, json.loads((out / "track.json").read_text()), unbroken)
    assert not (out / CHECKPOINT_NAME).exists()


def test_a_checkpoint_of_another_run_or_a_damaged_one_is_ignored(inputs, unbroken, tmp_path):
    """A checkpoint left by a run with other settings (no smoothing) is not used by the default
    run, which says so and tracks from the first frame to the unbroken track; nor is a checkpoint
    cut short; a left-over temporary checkpoint file is removed."""
    out = tmp_path / "track"
    with pytest.raises(Cancelled):
        track_job(_request(inputs, out, smooth=0.0), progress=_Recorder(("forward", 8)), checkpoint_every=EVERY)
    assert (out / CHECKPOINT_NAME).exists()
    fresh = _Recorder()
    with pytest.warns(CheckpointWarning, match=r"it is of another run \(other smooth\)"):
        result = track_job(_request(inputs, out), progress=fresh, checkpoint_every=EVERY)
    assert fresh.seen[0] == ("forward", 1)
    _same_track(result, json.loads((out / "track.json").read_text()), unbroken)

    with pytest.raises(Cancelled):
        track_job(_request(inputs, out), progress=_Recorder(("forward", 8)), checkpoint_every=EVERY)
    data = (out / CHECKPOINT_NAME).read_bytes()
    (out / CHECKPOINT_NAME).write_bytes(data[: len(data) // 2])
    # and the temporary file of a checkpoint whose writing was killed goes
    stale = out / f".{CHECKPOINT_NAME}.k1ll3d.npz"
    stale.write_bytes(data[:100])
    fresh = _Recorder(("forward", 3))
    with pytest.warns(CheckpointWarning, match="cannot be read"), pytest.raises(Cancelled):
        track_job(_request(inputs, out), progress=fresh, checkpoint_every=EVERY)
    assert fresh.seen[0] == ("forward", 1)
    assert not stale.exists() and (out / CHECKPOINT_NAME).exists()


def test_a_checkpoint_of_another_program_version_is_not_resumed(inputs, unbroken, tmp_path, monkeypatch):
    """A checkpoint records the program version that wrote it (release and a digest of the core's
    sources); the same command run by another version says so and starts over, to the unbroken
    track. The run's parts are recorded too, so the version is what it names."""
    from core.track import checkpoint

    out = tmp_path / "track"
    with pytest.raises(Cancelled):
        track_job(_request(inputs, out), progress=_Recorder(("forward", 8)), checkpoint_every=EVERY)
    with np.load(out / CHECKPOINT_NAME) as z:
        made = json.loads(str(z["meta"]))["made_with"]
    assert made["program"] == checkpoint.program_version() and made["program"].startswith("0.")
    assert made["run"]["smooth"] == _request(inputs, out).smooth and "settings" in made
    monkeypatch.setattr(checkpoint, "program_version", lambda: "9.9.9+0123456789ab")
    fresh = _Recorder()
    with pytest.warns(CheckpointWarning, match=rf"made by version {re.escape(made['program'])} of the program, "
                                               r"this is version 9\.9\.9\+0123456789ab.*starts over"):
        result = track_job(_request(inputs, out), progress=fresh, checkpoint_every=EVERY)
    assert fresh.seen[0] == ("forward", 1)
    _same_track(result, json.loads((out / "track.json").read_text()), unbroken)
    assert not (out / CHECKPOINT_NAME).exists()


def test_the_program_version_follows_the_core_sources(tmp_path, monkeypatch):
    from core.track import checkpoint

    core = tmp_path / "core"
    (core / "track").mkdir(parents=True)
    (tmp_path / "blender_manifest.toml").write_text('schema_version = "1.0.0"\nversion = "2.3.4"\n')
    (core / "track" / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(checkpoint, "CORE", core)
    checkpoint.program_version.cache_clear()
    try:
        first = checkpoint.program_version()
        assert first.startswith("2.3.4+") and len(first) == len("2.3.4+") + 12
        (core / "track" / "a.py").write_text("x = 2\n")
        checkpoint.program_version.cache_clear()
        assert checkpoint.program_version() != first
    finally:
        checkpoint.program_version.cache_clear()


_CHILD = """
import sys, time
from pathlib import Path
from core.app.pipeline import TrackRequest, track_job
seq, person, out = sys.argv[1:4]
checkpoint = Path(out) / "track-checkpoint.npz"
def progress(fraction, message):
    if checkpoint.exists():          # hold here until the parent kills this process
        print("checkpoint written", flush=True)
        time.sleep(300)
track_job(TrackRequest(sequence=seq, person=person, out=out), progress=progress, checkpoint_every=8)
"""


@pytest.mark.slow
def test_a_killed_process_resumes_to_the_unbroken_track(inputs, unbroken, tmp_path):
    """A real `kill -9` of a tracking process after its first checkpoint (frame 8): the same
    request run again resumes and gives the unbroken track."""
    seq, person = inputs
    out = tmp_path / "track"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(seq), str(person), str(out)], cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        line = child.stdout.readline()                   # blocks until the child reports
        assert line.strip() == "checkpoint written", child.stderr.read()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL
    assert sorted(p.name for p in out.iterdir()) == [CHECKPOINT_NAME]
    again = _Recorder()
    with pytest.warns(CheckpointWarning, match="resuming"):
        result = track_job(_request(inputs, out), progress=again, checkpoint_every=8)
    assert again.seen[0] == ("forward", 9)
    _same_track(result, json.loads((out / "track.json").read_text()), unbroken)


def test_a_run_that_finds_nobody_leaves_no_checkpoint_behind(inputs, tmp_path):
    """Six frames without a reading (checkpoints every 2 frames are written on the way): the run
    fails with 'no frame could be tracked' and its output folder, checkpoint and all, is gone."""
    from core.errors import InputError
    from core.io.depth import write_depth_png

    seq = tmp_path / "empty"
    seq.mkdir()
    shutil.copy(inputs[0] / "intrinsics.json", seq / "intrinsics.json")
    for i in range(6):
        write_depth_png(seq / f"frame_{i:05d}.png", np.zeros((240, 320)))
    out = tmp_path / "track"
    with pytest.warns(UserWarning, match="no depth readings"), \
            pytest.raises(InputError, match="no frame could be tracked"):
        track_job(TrackRequest(sequence=seq, person=inputs[1], out=out), checkpoint_every=2)
    assert not out.exists()


def test_the_flying_pixel_decision_comes_back_with_the_checkpoint(tmp_path):
    """`reject_mixed` left to the data (None) is decided on the first person found; a resumed run
    must go on with that decision, not decide again on a later frame."""
    import dataclasses
    from types import SimpleNamespace

    from core.track.checkpoint import Checkpoint

    @dataclasses.dataclass
    class State:
        pose: np.ndarray

    def run(reject_mixed):
        tracker = SimpleNamespace(state=State(np.zeros(3)), settings="settings", kernels=SimpleNamespace(name="numpy"))
        people = SimpleNamespace(seg=None, pixel=None, reject_mixed=reject_mixed)
        return tracker, people

    path = tmp_path / CHECKPOINT_NAME
    cp = Checkpoint(path, {"run": 1}, every=1)
    tracker, people = run(None)
    assert cp.start(tracker, people) is None
    people.reject_mixed = True                       # decided on the first frame
    cp.forward(tracker, people, 1, [])
    tracker2, people2 = run(None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CheckpointWarning)
        resume = Checkpoint(path, {"run": 1}, every=1).start(tracker2, people2)
    assert resume is not None and resume.at == 1 and people2.reject_mixed is True
