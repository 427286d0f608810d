"""`batch`: many inputs personalized (or tracked) in parallel processes or on a Dask cluster, with
per-input logs, a summary CSV, resumption, bad inputs recorded without stopping the rest, Ctrl-C."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core.app.batch import (
    SUMMARY_COLUMNS,
    BatchSettings,
    add_batch_parser,
    cmd_batch,
    discover_inputs,
    previous_state,
    read_summary,
    run_batch,
)
from core.io.camera import load_intrinsics
from core.io.depth import read_depth, write_depth_png
from core.errors import InputError, ScanToRigError
from core.synth.pair import synth_command
from support import REPO

SAMPLE_SCAN = REPO / "sample_scans" / "scan"
SAMPLE_SEQUENCE = REPO / "sample_scans" / "sequence"


def _touch(path: Path, data: bytes = b"x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def _stack(path: Path, **arrays) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


# --- discovery (no model needed) -------------------------------------------------------------

def test_discovery_finds_pairs_and_scans_and_ignores_truth_outputs_and_hidden(tmp_path):
    root = tmp_path / "in"
    _touch(root / "alice" / "front.png")
    _touch(root / "alice" / "back.npy")
    _touch(root / "alice" / "intrinsics.json", b"{}")
    _touch(root / "alice" / "extra" / "inside_a_pair.ply")          # below a pair folder: not an input
    _touch(root / "bob" / "front.npz")                                # no back, no intrinsics
    _touch(root / "twice" / "front.png")
    _touch(root / "twice" / "front.npy")
    _touch(root / "scans" / "carol.ply")
    _touch(root / "scans" / "dave.OBJ")
    _touch(root / "scans" / "truth_rest.obj")                         # synth ground truth
    _touch(root / "scans" / ".hidden.ply")
    _touch(root / "scans" / "notes.txt")
    _touch(root / ".cache" / "eve.ply")
    _touch(root / "out" / "carol.ply" / "rest.obj")                   # outputs of an earlier batch
    found = {b.id: b for b in discover_inputs(root, root / "out")}
    assert sorted(found) == ["alice", "bob", "scans/carol.ply", "scans/dave.OBJ", "twice"]
    alice = found["alice"]
    assert alice.kind == "pair" and alice.problem is None
    assert alice.files == {"front": str(root / "alice" / "front.png"), "back": str(root / "alice" / "back.npy"),
                           "intrinsics": str(root / "alice" / "intrinsics.json")}
    assert alice.out == str((root / "out" / "alice").resolve())
    assert set(found["bob"].files) == {"front"}                      # the --camera preset then
    assert found["scans/carol.ply"].kind == "scan"
    assert "2 front images" in found["twice"].problem and "front.npy" in found["twice"].problem
    with pytest.raises(InputError, match="not found"):
        discover_inputs(tmp_path / "nope", tmp_path / "out")


def test_discovery_takes_a_folder_of_point_cloud_views_for_a_pair(tmp_path):
    """front.ply / back.pcd are a pair's views, not two scans; a lone front.xyz is a pair too."""
    root = tmp_path / "in"
    _touch(root / "clouds" / "front.ply")
    _touch(root / "clouds" / "back.pcd")
    _touch(root / "one" / "front.XYZ")
    _touch(root / "mixed" / "front.png")
    _touch(root / "mixed" / "front.ply")
    _touch(root / "scans" / "frontal.ply")                            # not named front: a scan
    found = {b.id: b for b in discover_inputs(root, tmp_path / "out")}
    assert sorted(found) == ["clouds", "mixed", "one", "scans/frontal.ply"]
    assert found["clouds"].kind == "pair" and found["clouds"].problem is None
    assert found["clouds"].files == {"front": str(root / "clouds" / "front.ply"),
                                     "back": str(root / "clouds" / "back.pcd")}
    assert found["one"].kind == "pair" and found["one"].files == {"front": str(root / "one" / "front.XYZ")}
    assert "2 front images" in found["mixed"].problem and "front.ply" in found["mixed"].problem
    assert found["scans/frontal.ply"].kind == "scan"
    # nothing is tracked from a pair folder of clouds
    assert discover_inputs(root, tmp_path / "out", kind="track") == []


def test_discovery_of_sequences_and_their_person(tmp_path):
    root = tmp_path / "in"
    _touch(root / "person.json", b"{}")
    _touch(root / "walk" / "frame_0001.png")                          # person from the parent folder
    _touch(root / "walk" / "intrinsics.json", b"{}")
    _touch(root / "alice" / "person.json", b"{}")
    _touch(root / "alice" / "run" / "frame_7.png")                    # person from alice/
    _touch(root / "alice" / "run" / "person.json", b"{}")             # ... no: its own folder wins
    _stack(root / "alice" / "jump.npz", depth=np.zeros((2, 4, 4), np.uint16))
    _stack(root / "alice" / "not_a_stack.npz", poses=np.zeros(3))
    _touch(root / "pair" / "front.png")                               # a pair folder: not a sequence
    _touch(root / "pair" / "back.png")
    _touch(root / "deep" / "deeper" / "seq" / "frame_1.png")          # no person.json near it
    found = {b.id: b for b in discover_inputs(root, tmp_path / "out", kind="track")}
    assert sorted(found) == ["alice/jump.npz", "alice/run", "deep/deeper/seq", "walk"]
    assert found["walk"].files["person"] == str(root / "person.json")
    assert found["alice/run"].files["person"] == str(root / "alice" / "run" / "person.json")
    assert found["alice/jump.npz"].files["person"] == str(root / "alice" / "person.json")
    assert "no person.json" in found["deep/deeper/seq"].problem
    # --person fills in where nothing is near
    other = _touch(tmp_path / "someone.json", b"{}")
    deep = {b.id: b for b in discover_inputs(root, tmp_path / "out", "track", person=other)}["deep/deeper/seq"]
    assert deep.problem is None and deep.files["person"] == str(other.resolve())


def test_batch_subcommand_parses_into_cmd_batch():
    parser = argparse.ArgumentParser()
    add_batch_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["batch", "--inputs", "a", "--out", "b", "--workers", "3", "--kind", "track",
                              "--person", "p.json", "--retry-failed", "--scheduler", "tcp://h:8786"])
    assert args.func is cmd_batch and args.workers == 3 and args.kind == "track" and args.retry_failed
    assert args.scheduler == "tcp://h:8786" and args.person == "p.json" and args.camera is None
    with pytest.raises(SystemExit):
        parser.parse_args(["batch", "--inputs", "a", "--out", "b", "--kind", "dance"])


def test_an_output_folder_that_cannot_be_written_is_refused_first(tmp_path):
    _touch(tmp_path / "in" / "a.ply")
    blocker = _touch(tmp_path / "a_file")
    with pytest.raises(InputError, match="is a file, not a folder") as e:
        run_batch(tmp_path / "in", blocker / "out", progress_bar=False)
    assert str(blocker) in str(e.value)


def test_an_empty_inputs_folder_is_one_clear_error(tmp_path):
    (tmp_path / "in").mkdir()
    with pytest.raises(InputError, match="no inputs found") as e:
        run_batch(tmp_path / "in", tmp_path / "out", progress_bar=False)
    assert str(tmp_path / "in") in str(e.value)


# --- personalizing a small tree ----------------------------------------------------------------

@pytest.fixture(scope="module")
def tree(model, sampler, tmp_path_factory):
    """2 good pairs, a corrupt PNG, a depth image with nobody in it (the floor only), 1 scan."""
    root = tmp_path_factory.mktemp("batch_inputs")
    people = root / "people"
    synth_command(7, "both", "scan", "kinect1", 2.8, "kinect1", people / "p7", seed=0, model=model, sampler=sampler)
    synth_command(8, "both", "scan", "kinect1", 2.5, "kinect1", people / "p8", seed=0, model=model, sampler=sampler)
    intr = people / "p7" / "intrinsics.json"
    corrupt = root / "bad" / "corrupt"
    corrupt.mkdir(parents=True)
    shutil.copy(intr, corrupt)
    (corrupt / "front.png").write_bytes((people / "p7" / "front.png").read_bytes()[:300])
    nobody = root / "bad" / "nobody"
    nobody.mkdir()
    shutil.copy(intr, nobody)
    depth = read_depth(people / "p7" / "front.png", load_intrinsics(intr))
    write_depth_png(nobody / "front.png", np.where(depth > 3.2, depth, 0.0))   # floor and nothing else
    if not (SAMPLE_SCAN / "scan.ply").exists():
        pytest.skip(f"{SAMPLE_SCAN}/scan.ply is missing (scripts/make_sample_scans.py makes it)")
    (root / "scans").mkdir()
    shutil.copy(SAMPLE_SCAN / "scan.ply", root / "scans" / "s8.ply")
    shutil.copy(SAMPLE_SCAN / "truth_rest.obj", root / "scans" / "truth_rest.obj")    # must not be an input
    truth = {"people/p7": json.loads((people / "p7" / "truth.json").read_text())["height_m"],
             "people/p8": json.loads((people / "p8" / "truth.json").read_text())["height_m"],
             "scans/s8.ply": json.loads((SAMPLE_SCAN / "truth.json").read_text())["height_m"]}
    return root, truth


GOOD = ("people/p7", "people/p8", "scans/s8.ply")
BAD = {"bad/corrupt": "corrupt/front.png", "bad/nobody": "nobody/front.png"}


@pytest.fixture(scope="module")
def pool_run(tree, tmp_path_factory):
    root, _ = tree
    out = tmp_path_factory.mktemp("batch_out")
    t0 = time.perf_counter()
    result = run_batch(root, out, workers=2, progress_bar=False)
    print(f"batch of 5 inputs with 2 workers: {time.perf_counter() - t0:.1f} s")
    return out, result


def _rows(out: Path) -> dict[str, dict]:
    rows = read_summary(out / "summary.csv")
    assert list(rows[0]) == list(SUMMARY_COLUMNS)
    return {r["id"]: r for r in rows}


def _check_first_run(out: Path, truth: dict, worker_prefix: str = "") -> dict:
    rows = _rows(out)
    assert sorted(rows) == sorted([*GOOD, *BAD])                     # truth_rest.obj is not an input
    for id_ in GOOD:
        r = rows[id_]
        assert r["status"] == "done", r
        assert r["kind"] == ("scan" if id_.startswith("scans") else "pair") and r["error"] == ""
        doc = json.loads((out / id_ / "person.json").read_text())
        assert (out / id_ / "rest.obj").is_file() and not (out / id_ / "error.txt").exists()
        assert float(r["height_m"]) == pytest.approx(doc["height_m"], abs=1e-4)
        assert float(r["residual_median_mm"]) == pytest.approx(doc["fit"]["residual_median_mm"], abs=1e-3)
        assert abs(float(r["height_m"]) - truth[id_]) < 0.04, (id_, r["height_m"], truth[id_])
        assert float(r["seconds"]) > 0 and float(r["cpu_seconds"]) > 0 and float(r["peak_rss_mb"]) > 50
        assert r["worker"].startswith(worker_prefix) and r["worker"]
        log = (out / id_ / "log.txt").read_text()
        assert "wrote" in log and "done in" in log
    for id_, names in BAD.items():
        r = rows[id_]
        assert r["status"] == "failed" and names in r["error"], r
        assert not (out / id_ / "person.json").exists()
        assert names in (out / id_ / "log.txt").read_text()
        assert names in (out / id_ / "error.txt").read_text()
    assert "nobody in view" in rows["bad/nobody"]["error"] and "truncated" in rows["bad/corrupt"]["error"]
    return rows


def test_batch_personalizes_the_good_ones_and_records_the_bad(pool_run, tree):
    out, result = pool_run
    _, truth = tree
    assert result.counts == {"done": 3, "skipped": 0, "failed": 2, "interrupted": 0}
    assert not result.interrupted
    _check_first_run(out, truth)


def test_a_second_run_skips_what_is_done_and_does_not_retry_failures(pool_run, tree):
    root, _ = tree
    out, _ = pool_run
    before = {id_: (out / id_ / "person.json").stat().st_mtime_ns for id_ in GOOD}
    logs = {id_: (out / id_ / "log.txt").read_text() for id_ in [*GOOD, *BAD]}
    first = _rows(out)
    result = run_batch(root, out, workers=2, progress_bar=False)
    assert result.counts == {"done": 0, "skipped": 3, "failed": 2, "interrupted": 0}
    rows = _rows(out)
    for id_ in GOOD:
        assert rows[id_]["status"] == "skipped"
        assert rows[id_]["height_m"] == first[id_]["height_m"]        # read back from person.json
        assert (out / id_ / "person.json").stat().st_mtime_ns == before[id_]
    for id_ in BAD:
        assert rows[id_]["status"] == "failed" and "earlier run" in rows[id_]["error"]
        assert BAD[id_] in rows[id_]["error"]
    assert {id_: (out / id_ / "log.txt").read_text() for id_ in logs} == logs       # nothing ran


def test_failed_inputs_run_again_when_asked_or_when_their_files_change(pool_run, tree):
    root, _ = tree
    out, _ = pool_run
    result = run_batch(root, out, workers=2, retry_failed=True, progress_bar=False)
    assert result.counts == {"done": 0, "skipped": 3, "failed": 2, "interrupted": 0}
    rows = _rows(out)
    for id_ in BAD:
        assert "earlier run" not in rows[id_]["error"] and BAD[id_] in rows[id_]["error"]
        assert (out / id_ / "log.txt").read_text().count("--- personalize") == 2     # two attempts
    # a fixed input (newer than its error.txt) is due again without --retry-failed
    inp = {b.id: b for b in discover_inputs(root, out)}["bad/corrupt"]
    settings = BatchSettings()
    assert previous_state(inp, settings, None)["status"] == "failed"
    later = (out / "bad/corrupt" / "error.txt").stat().st_mtime + 5
    os.utime(root / "bad/corrupt/front.png", (later, later))
    assert previous_state(inp, settings, None) is None


def test_outputs_of_another_model_are_redone(pool_run, tree):
    root, _ = tree
    out, _ = pool_run
    inp = {b.id: b for b in discover_inputs(root, out)}["people/p7"]
    doc = json.loads((out / "people/p7/person.json").read_text())
    assert previous_state(inp, BatchSettings(), doc["model"]["sha256"])["status"] == "skipped"
    assert previous_state(inp, BatchSettings(), "0" * 64) is None


@pytest.mark.slow
def test_the_same_batch_on_a_local_dask_cluster(tree, pool_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    root, truth = tree
    pool_rows = _rows(pool_run[0])
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                                  silence_logs=40) as cluster:
        result = run_batch(root, out, scheduler=cluster.scheduler_address, progress_bar=False)
        assert result.counts == {"done": 3, "skipped": 0, "failed": 2, "interrupted": 0}
        rows = _check_first_run(out, truth, worker_prefix="tcp://")
        for id_ in GOOD:        # the same deterministic fit (one BLAS thread everywhere)
            assert rows[id_]["height_m"] == pool_rows[id_]["height_m"]
            assert rows[id_]["residual_median_mm"] == pool_rows[id_]["residual_median_mm"]
        # and it resumes like the process pool
        again = run_batch(root, out, scheduler=cluster.scheduler_address, progress_bar=False)
    assert again.counts == {"done": 0, "skipped": 3, "failed": 2, "interrupted": 0}


def test_an_unreachable_scheduler_is_one_clear_error(tree, tmp_path):
    pytest.importorskip("distributed")
    import dask

    root, _ = tree
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        with pytest.raises(ScanToRigError, match="Dask scheduler at tcp://127.0.0.1:9"):
            run_batch(root, tmp_path / "out", scheduler="tcp://127.0.0.1:9", progress_bar=False)


# --- tracking many sequences ------------------------------------------------------------------

def test_batch_tracks_sequences_with_the_person_beside_them(pool_run, tmp_path):
    if not (SAMPLE_SEQUENCE / "intrinsics.json").exists():
        pytest.skip(f"{SAMPLE_SEQUENCE} is missing (scripts/make_sample_scans.py makes it)")
    out_people, _ = pool_run
    root = tmp_path / "seqs"
    frames = sorted(SAMPLE_SEQUENCE.glob("frame_*.png"))[:3]
    for name in ("seq", "broken"):
        (root / "alice" / name).mkdir(parents=True)
        for f in [*frames, SAMPLE_SEQUENCE / "intrinsics.json"]:
            shutil.copy(f, root / "alice" / name)
    # the sample sequence shows held-out body 7: the person of pair p7
    shutil.copy(out_people / "people/p7/person.json", root / "alice" / "person.json")
    cut = root / "alice" / "broken" / frames[1].name
    cut.write_bytes(cut.read_bytes()[:400])
    shutil.copytree(root / "alice" / "seq", root / "nobody" / "seq")   # no person.json near it
    out = tmp_path / "out"
    result = run_batch(root, out, BatchSettings(kind="track"), workers=2, progress_bar=False)
    assert result.counts == {"done": 1, "skipped": 0, "failed": 2, "interrupted": 0}
    rows = _rows(out)
    done = rows["alice/seq"]
    assert done["status"] == "done" and done["kind"] == "sequence" and int(done["frames"]) == 3
    assert float(done["frames_per_second"]) > 0
    doc = json.loads((out / "alice/seq/track.json").read_text())
    assert len(doc["frames"]) == 3 and (out / "alice/seq/track.bvh").is_file()
    assert rows["alice/broken"]["status"] == "failed" and f"broken/{frames[1].name}" in rows["alice/broken"]["error"]
    assert not (out / "alice/broken/track.json").exists()
    assert rows["nobody/seq"]["status"] == "failed" and "no person.json" in rows["nobody/seq"]["error"]
    again = run_batch(root, out, BatchSettings(kind="track"), workers=2, progress_bar=False)
    assert again.counts == {"done": 0, "skipped": 1, "failed": 2, "interrupted": 0}
    assert _rows(out)["alice/seq"]["frames"] == "3"


# --- Ctrl-C -------------------------------------------------------------------------------------

# A terminal's Ctrl-C: the handler Python installs at start-up, which it leaves out when the
# process is started with SIGINT ignored (a background job of a non-interactive shell, as CI may
# run this suite), so the child puts it back itself
CLI = ("import argparse, signal, sys\n"
       "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
       "from core.app.batch import add_batch_parser\n"
       "p = argparse.ArgumentParser()\n"
       "add_batch_parser(p.add_subparsers(dest='command', required=True))\n"
       "a = p.parse_args(sys.argv[1:])\n"
       "sys.exit(a.func(a))\n")


@pytest.mark.slow
def test_ctrl_c_keeps_what_is_done_and_writes_the_summary(tree, tmp_path):
    root, _ = tree
    inputs = tmp_path / "in"
    for k in range(3):                      # three copies of one good pair, run one at a time
        shutil.copytree(root / "people" / "p7", inputs / f"copy{k}")
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", CLI, "batch", "--inputs", str(inputs), "--out", str(out),
                             "--workers", "1"], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "copy0" / "person.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        time.sleep(0.5)                      # the next input is under way
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr, stderr
    rows = _rows(out)
    assert rows["copy0"]["status"] == "done"
    assert [rows[f"copy{k}"]["status"] for k in (1, 2)] == ["interrupted", "interrupted"], rows
    assert not (out / "copy1" / "person.json").exists() and not (out / "copy2" / "person.json").exists()
    assert not (out / "copy1" / "error.txt").exists()                # interrupted is not failed: runs next time
    assert json.loads(stdout)["interrupted"] == 2


@pytest.mark.slow
def test_a_worker_that_dies_fails_its_input_and_the_rest_go_on(tree, tmp_path):
    root, _ = tree
    inputs = tmp_path / "in"
    for k in range(2):
        shutil.copytree(root / "people" / "p7", inputs / f"copy{k}")
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", CLI, "batch", "--inputs", str(inputs), "--out", str(out),
                             "--workers", "1", "--no-progress"], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        log = out / "copy0" / "log.txt"
        deadline = time.monotonic() + 120
        while not (log.exists() and "--- personalize" in log.read_text()):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        first = log.read_text().splitlines()[0]
        os.kill(int(first.rsplit(":", 1)[1]), signal.SIGKILL)       # "... on host:PID": as the OOM killer would
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1 and "Traceback" not in stderr, stderr
    rows = _rows(out)
    assert rows["copy0"]["status"] == "failed" and "worker process died" in rows["copy0"]["error"]
    assert "copy0/front.png" in rows["copy0"]["error"] and (out / "copy0" / "error.txt").is_file()
    assert rows["copy1"]["status"] == "done" and (out / "copy1" / "person.json").is_file()
