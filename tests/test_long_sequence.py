"""Long recordings: the tracker keeps no frame (the backward pass reads each frame again from the
source), its progress reports say which pass and how many of its frames are done, and the
command line turns them into a bar per pass with frames per second and the time left. The memory
itself is measured by bench/bench_memory.py (a 640x576 recording of any length), not here."""
from __future__ import annotations

import io
import json
import pickle
import weakref

import numpy as np
import pytest

from core.io.frames import FrameSource
from support import REPO

N_FRAMES = 16


class _WatchedSource:
    """The first N_FRAMES frames of sample_scans/sequence as a FrameSource that counts the reads
    of each frame and keeps a weak reference to every depth array it hands out, so a test can
    see how many of them are still alive (held by the tracker) when the next is read."""

    def __init__(self, base, n: int):
        self.base, self.n = base, n
        self.camera, self.fps, self.notes, self.path = base.camera, base.fps, [], base.path
        self.timestamps = np.asarray(base.timestamps[:n])
        self.reads = [0] * n
        self.handed: list[weakref.ref] = []
        self.most_alive = 0                       # most earlier frames alive at a read

    def __len__(self) -> int:
        return self.n

    def frame(self, i: int) -> np.ndarray:
        alive = sum(r() is not None for r in self.handed)
        self.most_alive = max(self.most_alive, alive)
        self.reads[i] += 1
        depth = self.base.frame(i)
        self.handed.append(weakref.ref(depth))
        return depth

    def iter_frames(self, start: int = 0, stop: int | None = None):
        for i in range(start, self.n if stop is None else min(stop, self.n)):
            yield i, float(self.timestamps[i]), self.frame(i)


@pytest.fixture(scope="module")
def tracked(model):
    from core.app.pipeline import load_posedb_cached
    from core.io.sequence import read_sequence
    from core.track.tracker import track_sequence

    source = _WatchedSource(read_sequence(REPO / "sample_scans" / "sequence"), N_FRAMES)
    shape = np.array(json.loads((REPO / "sample_scans" / "pair" / "truth.json").read_text())["shape"])
    reports = []

    def progress(fraction, message):
        reports.append((fraction, message))
        return False

    frames, tracker = track_sequence(model, shape, source, load_posedb_cached(None, model), progress=progress)
    return source, frames, tracker, reports


def test_the_tracker_keeps_no_frame_and_the_backward_pass_reads_them_again(tracked):
    """Each frame is read once per pass (the backward pass revisits all but the last), and when
    a frame is read at most the one before it is alive (the loop's variable until the read
    returns; measured: 1): nothing grows with the recording but the results."""
    source, frames, tracker, _ = tracked
    assert isinstance(source, FrameSource)
    assert len(frames) == N_FRAMES and tracker.backward_iterations > 0
    assert source.reads == [2] * (N_FRAMES - 1) + [1]
    assert source.most_alive <= 1
    assert all(r() is None for r in source.handed)


def test_progress_reports_say_the_pass_and_its_frames(tracked):
    """Forward reports count 1..N of N frames, then backward ones 1..N-1 of N-1; the fraction of
    the whole run grows steadily to 1; the text is what a log or the add-on shows."""
    *_, reports = tracked
    stages = [(m.stage, m.done, m.total) for _, m in reports]
    assert stages == [("forward", k, N_FRAMES) for k in range(1, N_FRAMES + 1)] + \
                     [("backward", k, N_FRAMES - 1) for k in range(1, N_FRAMES)]
    fractions = [f for f, _ in reports]
    assert np.all(np.diff(fractions) > 0) and fractions[-1] == pytest.approx(1.0)
    assert reports[0][1].startswith(f"frame 1/{N_FRAMES}, ") and "frames/s" in reports[0][1]
    assert reports[-1][1] == f"backward pass: frame {N_FRAMES - 1}/{N_FRAMES - 1}"
    # a message survives being sent to another process (batch workers, a log handler)
    again = pickle.loads(pickle.dumps(reports[-1][1]))
    assert (again, again.stage, again.done, again.total) == (reports[-1][1], "backward", N_FRAMES - 1, N_FRAMES - 1)


def test_the_command_line_shows_a_bar_per_pass_with_speed_and_time_left():
    """The track command's bars: frames done / total, the rate and the time left, one bar per pass;
    a run resumed at forward frame 60 starts its bar there; other messages are ignored."""
    from core.app.cli import _TrackBars
    from core.track.tracker import FrameProgress

    out = io.StringIO()
    bars = _TrackBars(file=out)
    bars(0.0, "loading")
    for k in range(61, 101):
        assert bars(0.75 * k / 100, FrameProgress(f"frame {k}/100", "forward", k, 100)) is False
    for k in range(1, 100):
        bars(0.75 + 0.25 * k / 99, FrameProgress(f"backward pass: frame {k}/99", "backward", k, 99))
    bars.close()
    text = out.getvalue()
    cut = text.index("track (backward pass)")
    forward, backward = text[:cut], text[cut:]
    assert forward.startswith("\rtrack (forward pass):  60%") and " 60/100 frames [" in forward
    assert "100/100 frames" in forward and "track (forward pass)" not in backward
    last = backward.rstrip().split("\r")[-1]
    # "99/99 frames [elapsed<remaining, rate frame/s]"
    assert " 99/99 frames [00:" in last and "<00:00, " in last and last.endswith("frame/s]"), last


def test_an_uncompressed_npz_stack_is_read_frame_by_frame_from_its_file(tmp_path):
    """The frames of a memory-mapped .npz stack come from the file (not the map, whose pages would
    stay resident: bench_memory part 3 measured 1444 MB after reading 2000 640x576 frames through
    it), equal to what was saved; a stack cut short after it was opened is an error naming the frame,
    not zeros."""
    from core.errors import InputError
    from core.io.frames import stack_frame
    from core.io.sequence import read_sequence

    depth = np.arange(5 * 8 * 9, dtype=np.uint16).reshape(5, 8, 9) + 1000
    path = tmp_path / "stack.npz"
    np.savez(path, depth=depth, fx=9.0, fy=9.0, cx=4.0, cy=3.5, depth_scale=0.001)
    seq = read_sequence(path)
    assert isinstance(seq._stack, np.memmap)
    for i in range(5):
        np.testing.assert_array_equal(stack_frame(seq._stack, i), depth[i])
        np.testing.assert_array_equal(seq.frame(i), depth[i] * 0.001)
    # a copy read from the file, not a view of the map (whose pages would stay resident)
    assert not np.shares_memory(stack_frame(seq._stack, 2), seq._stack)
    # cut short after opening: through the map the missing bytes read as zeros (or SIGBUS)
    with open(path, "r+b") as f:
        f.truncate(seq._stack.offset + 3 * 8 * 9 * 2 + 10)
    with pytest.raises(InputError, match=r"frame 3 is unreadable \(the file ends inside frame 3\)"):
        seq.frame(3)


def test_track_json_is_written_frame_by_frame_with_the_same_bytes(tracked, model, tmp_path, monkeypatch):
    """write_track streams track.json into its temporary file: byte for byte the document the
    whole-text writer made (json.dumps of track_document), and a write that fails half-way leaves
    the previous track.json as it was and no temporary file behind."""
    import dataclasses

    from core.track import trackfile

    _, frames, tracker, _ = tracked
    shape = np.array(json.loads((REPO / "sample_scans" / "pair" / "truth.json").read_text())["shape"])
    # a frame without a score (NaN) and inputs that are not ASCII: json.dumps's spellings of both
    frames = frames[:5] + [dataclasses.replace(frames[5], score=float("nan"))] + frames[6:]
    inputs = {"sequence": "/tmp/séquence", "note": None, "list": [1, 2.5]}
    js, _ = trackfile.write_track(tmp_path, model, shape, frames, tracker, 30.0, inputs)
    expected = json.dumps(trackfile.track_document(model, frames, tracker, 30.0, inputs))
    assert js.read_bytes() == expected.encode("utf-8")
    assert len(trackfile.read_track(js, model).frames) == len(frames)

    before = js.read_bytes()
    calls = []

    def failing(model, f):
        calls.append(f.index)
        if len(calls) == 4:
            raise OSError("disk full")
        return record(model, f)

    record = trackfile._frame_record
    monkeypatch.setattr(trackfile, "_frame_record", failing)
    with pytest.raises(OSError, match="disk full"):
        trackfile.write_track(tmp_path, model, shape, frames, tracker, 30.0, {"run": 2})
    assert js.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["track.bvh", "track.json"]
