"""measurements.json and measurements.csv beside person.json: written by every personalization
(the command line's here), equal to core.fit.measure on the fitted body, agreeing with each other
and with person.json's height, and never written by a personalization that fails."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from core.app import pipeline
from core.app.pipeline import PersonalizeRequest, personalize_job
from core.body.person import load_person
from core.errors import InputError
from core.fit.measure import DEFINITIONS, MEASUREMENTS, measure_body
from core.fit.measure_files import (CSV_HEADER, FORMAT_NAME, measurements_csv, measurements_document,
                                    read_measurements, read_measurements_csv)
from support import REPO

PAIR = REPO / "sample_scans" / "pair"
needs_pair = pytest.mark.skipif(not (PAIR / "front.png").exists(),
                                reason="sample_scans/pair is missing (scripts/make_sample_scans.py makes it)")


def _personalize_cli(out, front=PAIR / "front.png"):
    return subprocess.run([sys.executable, "-m", "core", "personalize", "--front", str(front),
                           "--back", str(PAIR / "back.png"), "--intrinsics", str(PAIR / "intrinsics.json"),
                           "--out", str(out)], cwd=REPO, capture_output=True, text=True)


@pytest.fixture(scope="module")
def personalized(tmp_path_factory):
    """The sample pair personalized by `python -m core personalize` (one run for the checks)."""
    if not (PAIR / "front.png").exists():
        pytest.skip("sample_scans/pair is missing (scripts/make_sample_scans.py makes it)")
    out = tmp_path_factory.mktemp("person")
    r = _personalize_cli(out)
    assert r.returncode == 0, r.stderr
    return out


def test_cli_personalize_writes_both_files_beside_person_json(personalized):
    assert {p.name for p in personalized.iterdir()} >= {"person.json", "rest.obj", "measurements.json",
                                                         "measurements.csv"}
    doc = json.loads((personalized / "measurements.json").read_text())
    assert doc["format"] == FORMAT_NAME and doc["format_version"] == 1 and doc["units"] == "m"
    assert doc["person"] == "person.json"
    assert list(doc["values"]) == list(MEASUREMENTS) and list(doc["definitions"]) == list(MEASUREMENTS)
    assert doc["definitions"] == DEFINITIONS
    assert all("\n" not in d and d for d in doc["definitions"].values())


def test_values_are_measure_body_of_the_fitted_body(personalized, model):
    person = load_person(personalized / "person.json", model)
    want = measure_body(model, model.rest_vertices(person.shape))
    got = read_measurements(personalized / "measurements.json")
    assert set(got) == set(MEASUREMENTS)
    for k in MEASUREMENTS:
        assert got[k] == pytest.approx(want[k], abs=5e-7), k          # the files keep 1e-6 m
    # a plausible adult: the numbers are lengths in metres, not centimetres or garbage
    assert 1.4 < got["height"] < 2.1 and 0.5 < got["waist"] < got["chest"] + 0.2 < 1.6


def test_height_matches_person_json(personalized):
    doc = json.loads((personalized / "person.json").read_text())
    got = read_measurements(personalized / "measurements.json")
    assert abs(got["height"] - doc["height_m"]) <= 5e-5 + 5e-7        # person.json rounds to 1e-4 m


def test_csv_and_json_agree(personalized):
    doc = json.loads((personalized / "measurements.json").read_text())
    rows = list(csv.reader((personalized / "measurements.csv").read_text().splitlines()))
    assert tuple(rows[0]) == CSV_HEADER and len(rows) == 1 + len(MEASUREMENTS)
    assert [r[0] for r in rows[1:]] == list(MEASUREMENTS)
    for name, metres, definition in rows[1:]:
        assert float(metres) == doc["values"][name] and definition == doc["definitions"][name]
    assert read_measurements_csv(personalized / "measurements.csv") == read_measurements(
        personalized / "measurements.json")


def test_csv_quotes_definitions_with_commas():
    values = {k: 0.5 + i / 10 for i, k in enumerate(MEASUREMENTS)}
    doc = measurements_document(values)
    text = measurements_csv(doc)
    assert any("," in d for d in DEFINITIONS.values())                # the case this checks occurs
    rows = list(csv.reader(text.splitlines()))
    assert all(len(r) == 3 for r in rows)
    assert {r[0]: float(r[1]) for r in rows[1:]} == doc["values"]


def test_document_needs_every_measurement():
    values = {k: 1.0 for k in MEASUREMENTS if k != "hip"}
    with pytest.raises(ValueError, match="hip"):
        measurements_document(values)


def test_readers_name_a_foreign_file(tmp_path):
    (tmp_path / "m.json").write_text(json.dumps({"format": "scan_to_rig.person", "format_version": 1}))
    with pytest.raises(InputError, match="m.json"):
        read_measurements(tmp_path / "m.json")
    (tmp_path / "m.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match="header"):
        read_measurements_csv(tmp_path / "m.csv")


@needs_pair
def test_a_failed_personalize_writes_neither(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes((PAIR / "front.png").read_bytes()[:300])
    out = tmp_path / "out"
    out.mkdir()
    r = _personalize_cli(out, front=bad)
    assert r.returncode != 0 and "bad.png" in r.stderr
    assert not any(out.iterdir())


@needs_pair
def test_measurements_go_when_person_json_cannot_be_written(model, tmp_path, monkeypatch):
    """person.json is written last: when writing it fails, the measurements written just before
    are removed, so a folder never has measurements without their person."""
    import core.body.person as person_module

    def fail(*a, **k):
        raise InputError(tmp_path / "out" / "person.json", "cannot write here: disk full")

    monkeypatch.setattr(person_module, "write_document", fail)
    out = tmp_path / "out"
    with pytest.raises(InputError, match="disk full"):
        personalize_job(PersonalizeRequest(front=PAIR / "front.png", back=PAIR / "back.png",
                                           intrinsics=PAIR / "intrinsics.json", out=out))
    assert not out.exists() or not any(out.iterdir())


@needs_pair
def test_the_result_names_the_files(model, tmp_path):
    result = personalize_job(PersonalizeRequest(front=PAIR / "front.png", intrinsics=PAIR / "intrinsics.json",
                                                out=tmp_path))
    assert result.measurements_json == tmp_path / "measurements.json" and result.measurements_json.exists()
    assert result.measurements_csv == tmp_path / "measurements.csv" and result.measurements_csv.exists()
    assert set(result.written) == {result.person_json, result.rest_obj, result.measurements_json,
                                   result.measurements_csv}
    assert pipeline.personalize_job(PersonalizeRequest(front=PAIR / "front.png",
                                                       intrinsics=PAIR / "intrinsics.json")).measurements_json is None
    np.testing.assert_allclose(read_measurements(result.measurements_json)["height"], result.height_m, atol=6e-5)
