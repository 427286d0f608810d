"""The pipeline (core/app/pipeline.py): one request per job whose fields are the command line's
options (and batch's), every option documented, one model cache, nothing half-written or left
empty when a job fails or is stopped."""
from __future__ import annotations

import argparse
import json
import os
import shutil

import numpy as np
import pytest

from core.app import batch, cli
from core.app.pipeline import (NEGATED_FLAGS, Cancelled, PersonalizeRequest, TrackRequest, load_model_cached,
                               personalize_job, read_track_result, request_fields, track_job)
from core.errors import InputError, ScanToRigError
from core.io.camera import PRESETS
from support import REPO

SAMPLES = REPO / "sample_scans"
PAIR = SAMPLES / "pair"
SEQUENCE = SAMPLES / "sequence"

# Request fields no command line option can set: arrays the add-on hands over in memory.
API_ONLY = {PersonalizeRequest: {"scan_points", "scan_faces", "scan_label"}, TrackRequest: {"shape"}}


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in parser._actions if not isinstance(a, argparse._HelpAction)}


def _field_of(dest: str) -> str:
    return NEGATED_FLAGS.get(dest, dest)


@pytest.mark.parametrize("command, cls", [("personalize", PersonalizeRequest), ("track", TrackRequest)])
def test_request_fields_and_cli_options_agree(command, cls):
    """Every option of the command is a field of its request (or a negated flag of one), and every
    field but the in-memory ones is an option."""
    options = set(_options(_subparsers(cli.build_parser())[command]))
    fields = set(request_fields(cls))
    assert {_field_of(d) for d in options} - fields == set(), "options without a request field"
    assert fields - API_ONLY[cls] - {_field_of(d) for d in options} == set(), "request fields without an option"


def test_batch_options_and_request_fields_agree():
    """Batch sets every request field: by its own option, or per input (discovery, OUT/<id>/),
    except the pixels (one pixel cannot name the person in many inputs); each of its options is a
    request field or one of batch's own."""
    parser = argparse.ArgumentParser()
    batch.add_batch_parser(parser.add_subparsers(dest="command"))
    options = set(_options(_subparsers(parser)["batch"]))
    own = {"inputs", "kind", "workers", "scheduler", "retry_failed", "no_progress"}   # --out: OUT/<id>/ per input
    fields = {kind: set(request_fields(cls)) - API_ONLY[cls]
              for kind, cls in (("personalize", PersonalizeRequest), ("track", TrackRequest))}
    set_by_batch = {_field_of(d) for d in options} | set(batch.NOT_IN_BATCH)
    for kind, names in fields.items():
        assert names - set_by_batch - set(batch.PER_INPUT_FIELDS[kind]) == set(), kind
    assert {d for d in options if _field_of(d) not in fields["personalize"] | fields["track"]} == own
    settings = set(request_fields(batch.BatchSettings)) - {"kind"}
    assert settings <= options, "BatchSettings fields without a batch option"


def test_cli_options_reach_the_requests():
    args = cli.build_parser().parse_args(
        ["track", "--sequence", "s", "--person", "p.json", "--posedb", "db.npz", "--no-posedb", "--intrinsics", "i.json",
         "--camera", "kinect2", "--pixel", "3", "4", "--no-backward", "--backward-iterations", "2", "--smooth", "0",
         "--model", "m.npz", "--out", "o", "--set", "parts=True", "--set", "arm_history=(3, 9)"])
    assert cli.request_from_args(TrackRequest, args) == TrackRequest(
        sequence="s", person="p.json", posedb="db.npz", use_posedb=False, intrinsics="i.json", camera="kinect2",
        pixel=(3, 4), backward=False, backward_iterations=2, smooth=0.0, model="m.npz", out="o",
        settings=(("parts", True), ("arm_history", (3, 9))))
    defaults = cli.request_from_args(TrackRequest, cli.build_parser().parse_args(
        ["track", "--sequence", "s", "--person", "p.json", "--out", "o"]))
    assert defaults == TrackRequest(sequence="s", person="p.json", out="o")
    args = cli.build_parser().parse_args(
        ["personalize", "--front", "f.png", "--back", "b.png", "--camera", "azure", "--front-pixel", "1", "2",
         "--back-pixel", "5", "6", "--model", "m.npz", "--out", "o"])
    assert cli.request_from_args(PersonalizeRequest, args) == PersonalizeRequest(
        front="f.png", back="b.png", camera="azure", front_pixel=(1, 2), back_pixel=(5, 6), model="m.npz", out="o")


def test_batch_options_reach_each_inputs_request(tmp_path):
    parser = argparse.ArgumentParser()
    batch.add_batch_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["batch", "--inputs", "in", "--out", "out", "--kind", "track", "--camera", "kinect2",
                              "--no-posedb", "--no-backward", "--backward-iterations", "3", "--smooth", "1.5",
                              "--model", str(tmp_path / "m.npz"), "--set", "arm_backward=0"])
    settings = batch.settings_from_args(args)
    seq = batch.BatchInput("a/seq", "sequence", {"sequence": "/in/a/seq", "person": "/in/a/person.json"}, "/out/a/seq")
    assert batch.track_request(seq, settings) == TrackRequest(
        sequence="/in/a/seq", person="/in/a/person.json", camera="kinect2", use_posedb=False, backward=False,
        backward_iterations=3, smooth=1.5, model=str(tmp_path / "m.npz"), out="/out/a/seq",
        settings={"arm_backward": 0})
    pair = batch.BatchInput("p", "pair", {"front": "/in/p/front.png"}, "/out/p")
    assert batch.personalize_request(pair, settings) == PersonalizeRequest(
        front="/in/p/front.png", camera="kinect2", model=str(tmp_path / "m.npz"), out="/out/p")
    assert batch.personalize_request(pair, batch.BatchSettings()).camera is None    # kinect1 for images


def _all_parsers():
    from repo_package import repo_module

    for name, sub in _subparsers(cli.build_parser()).items():
        yield f"core {name}", sub
    for name, sub in _subparsers(repo_module("addon.batch")._parser()).items():
        yield f"addon/batch.py {name}", sub


def test_every_option_of_every_command_is_documented():
    for where, parser in _all_parsers():
        for dest, action in _options(parser).items():
            assert action.help and action.help != argparse.SUPPRESS, f"{where}: {action.option_strings or dest}"
            if dest == "camera":
                assert all(name in action.help for name in PRESETS), f"{where}: --camera lists the presets"
    assert "work in progress" not in _subparsers(cli.build_parser())["track"].format_help().lower()


# --- the cache and the jobs ----------------------------------------------------------------------

def test_one_model_cache_reloads_an_edited_file(model, tmp_path):
    from core.body.model import DEFAULT_MODEL

    copy = tmp_path / "model.npz"
    shutil.copy(DEFAULT_MODEL, copy)
    first = load_model_cached(copy)
    assert load_model_cached(copy) is first
    st = copy.stat()
    os.utime(copy, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    again = load_model_cached(copy)
    assert again is not first and again.n_vertices == first.n_vertices
    with pytest.raises(InputError, match="nope.npz: model file not found"):
        load_model_cached(tmp_path / "nope.npz")


needs_samples = pytest.mark.skipif(not (PAIR / "front.png").exists() or not (SEQUENCE / "intrinsics.json").exists(),
                                   reason="sample_scans/ is missing (scripts/make_sample_scans.py makes it)")


@needs_samples
def test_a_failed_job_leaves_no_output_folder(model, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes((PAIR / "front.png").read_bytes()[:300])
    out = tmp_path / "new" / "deeper" / "out"
    with pytest.raises(InputError, match="bad.png"):
        personalize_job(PersonalizeRequest(front=bad, intrinsics=PAIR / "intrinsics.json", out=out))
    assert not (tmp_path / "new").exists()
    existing = tmp_path / "existing"
    existing.mkdir()
    with pytest.raises(InputError, match="bad.png"):
        personalize_job(PersonalizeRequest(front=bad, intrinsics=PAIR / "intrinsics.json", out=existing))
    assert existing.is_dir() and not any(existing.iterdir())          # not ours to remove


@needs_samples
def test_a_stopped_personalization_writes_nothing(model, tmp_path):
    calls = []
    out = tmp_path / "out"
    with pytest.raises(Cancelled, match="stopped while fitting"):
        personalize_job(PersonalizeRequest(front=PAIR / "front.png", intrinsics=PAIR / "intrinsics.json", out=out),
                        progress=lambda f, m: calls.append(m), cancel=lambda: len(calls) >= 2)
    assert len(calls) == 2 and not out.exists()


@pytest.fixture(scope="module")
def person_json(model, tmp_path_factory):
    """person.json with the sample person's true shape (the tracker only needs the shape)."""
    from core.body.model import DEFAULT_MODEL
    from core.body.person import write_person

    if not (SEQUENCE / "frame_00000.png").exists():
        pytest.skip("sample_scans/sequence is missing")
    shape = np.asarray(json.loads((PAIR / "truth.json").read_text())["shape"], float)
    path, _ = write_person(tmp_path_factory.mktemp("person"), model, DEFAULT_MODEL, shape, {}, {}, {})
    return path


@pytest.fixture(scope="module")
def short_sequence(tmp_path_factory):
    d = tmp_path_factory.mktemp("short")
    for f in sorted(SEQUENCE.glob("frame_*.png"))[:4] + [SEQUENCE / "intrinsics.json"]:
        shutil.copy(f, d)
    return d


def test_tracker_settings_reach_the_track_and_a_wrong_one_is_refused(person_json, short_sequence, tmp_path):
    """`track --set NAME=VALUE` is recorded in track.json; an unknown name or a bad value stops the
    command before anything is read or written."""
    for settings, problem in (({"no_such": 1}, "no tracker setting 'no_such'"), ({"backend": "gpu"}, "backend")):
        with pytest.raises(ScanToRigError, match=problem):
            track_job(TrackRequest(sequence=short_sequence, person=person_json, out=tmp_path / "bad",
                                   settings=settings))
        assert not (tmp_path / "bad").exists()
    result = track_job(TrackRequest(sequence=short_sequence, person=person_json, use_posedb=False, backward=False,
                                    out=tmp_path / "ok", settings=(("n_points", 400), ("backend", "numpy"))))
    doc = json.loads(result.track_json.read_text())
    assert doc["inputs"]["settings"] == {"backend": "numpy", "n_points": 400}
    rc = cli.main(["track", "--sequence", str(short_sequence), "--person", str(person_json), "--out",
                   str(tmp_path / "cli"), "--set", "n_point=400"])
    assert rc == 2 and not (tmp_path / "cli").exists()


def test_a_stopped_track_writes_nothing_or_keeps_the_frames_done(person_json, short_sequence, tmp_path):
    """A stop asked for at once ends the tracker after the frame it is on: the first."""
    request = TrackRequest(sequence=short_sequence, person=person_json, use_posedb=False, out=tmp_path / "a")
    with pytest.raises(Cancelled, match="stopped after 1 of 4 frames"):
        track_job(request, cancel=lambda: True)
    assert not (tmp_path / "a").exists()
    request.out = tmp_path / "b"
    partial = track_job(request, progress=lambda fraction, message: True, keep_partial=True)
    assert partial.cancelled and len(partial.frames) == 1 and partial.n_frames == 4
    back = read_track_result(partial.track_json, load_model_cached())
    assert [f.index for f in back.frames] == [0] and back.inputs["sequence"] == str(short_sequence)
    np.testing.assert_allclose(back.poses, partial.poses, atol=1e-12)
    assert back.track_bvh == tmp_path / "b" / "track.bvh"
