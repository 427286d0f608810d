"""Nothing half-written: killing `track` mid-sequence leaves the old track.json (or none), never a
partial one; a run that finishes replaces it with a valid one."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from support import REPO

SEQUENCE = REPO / "sample_scans" / "sequence"
PAIR = REPO / "sample_scans" / "pair"


@pytest.fixture(scope="module")
def person(tmp_path_factory):
    """person.json with the sample person's true shape (the tracker only needs the shape)."""
    from core.body.model import DEFAULT_MODEL, load_model
    from core.body.person import write_person

    if not (SEQUENCE / "frame_00000.png").exists():
        pytest.skip("sample_scans/sequence is missing")
    model = load_model()
    shape = np.asarray(json.loads((PAIR / "truth.json").read_text())["shape"], float)
    path, _ = write_person(tmp_path_factory.mktemp("person"), model, DEFAULT_MODEL, shape, {}, {}, {})
    return path


FRAMES = 40         # of the sample sequence: killed after 10, then tracked whole


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """The first FRAMES frames of the sample sequence, with its intrinsics and timestamps."""
    out = tmp_path_factory.mktemp("sequence")
    for i in range(FRAMES):
        (out / f"frame_{i:05d}.png").write_bytes((SEQUENCE / f"frame_{i:05d}.png").read_bytes())
    (out / "intrinsics.json").write_bytes((SEQUENCE / "intrinsics.json").read_bytes())
    stamps = (SEQUENCE / "timestamps.txt").read_text().splitlines()[:FRAMES]
    (out / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return out


def _track(person, out, sequence):
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "core", "track", "--sequence", str(sequence), "--person",
                             str(person), "--out", str(out)], cwd=REPO, env=env, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True, bufsize=1)


@pytest.mark.slow
def test_killing_track_mid_sequence_leaves_the_old_file(person, sequence, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    old = out / "track.json"
    old.write_text('{"old": true}')
    proc = _track(person, out, sequence)
    t0 = time.perf_counter()
    seen = ""
    # wait until it has tracked some frames (tqdm redraws with "\r"), then kill it outright
    while not any(int(k) >= 10 for k in re.findall(rf" (\d+)/{FRAMES} frames", seen)):
        assert proc.poll() is None, "track ended before it could be killed"
        assert time.perf_counter() - t0 < 300
        seen += proc.stderr.read(64)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert old.read_text() == '{"old": true}'
    assert not (out / "track.bvh").exists()
    assert sorted(p.name for p in out.iterdir()) == ["track.json"]      # no temporary file left

    proc = _track(person, out, sequence)
    assert proc.wait(600) == 0, proc.stderr.read()[-2000:]
    doc = json.loads(old.read_text())
    assert doc["format"] == "scan_to_rig.track" and len(doc["frames"]) == FRAMES
    assert (out / "track.bvh").stat().st_size > 0
