"""measurements.json and measurements.csv: a personalized body's measurements (core.fit.measure)
written beside its person.json by every personalization (core.app.pipeline.personalize_job).

measurements.json: {"format": "scan_to_rig.measurements", "format_version": 1, "units": "m",
"person": the person file's name ("person.json"), "values": {name: metres}, "definitions":
{name: one line}}, the names and their order those of `core.fit.measure.MEASUREMENTS`.
measurements.csv: the header `name,metres,definition` and one row per measurement, same order.
Values are rounded to 1e-6 m (a micrometre, like person.json's joints); both files say the same.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from ..errors import InputError
from ..io.files import read_document, write_text_atomic
from .measure import DEFINITIONS, MEASUREMENTS

FORMAT_NAME = "scan_to_rig.measurements"
FORMAT_VERSION = 1
JSON_NAME = "measurements.json"
CSV_NAME = "measurements.csv"
CSV_HEADER = ("name", "metres", "definition")
DIGITS = 6                     # decimals of a metre kept in the files


def measurements_document(values: dict, person: str = "person.json") -> dict:
    """The measurements.json document of `values` (measure_body's dict, metres; its "levels" are
    not written) for the person file named `person`."""
    missing = [k for k in MEASUREMENTS if k not in values]
    if missing:
        raise ValueError(f"measurements missing: {', '.join(missing)}")
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "units": "m",
        "person": person,
        "values": {k: round(float(values[k]), DIGITS) for k in MEASUREMENTS},
        "definitions": {k: DEFINITIONS[k] for k in MEASUREMENTS},
    }


def measurements_csv(doc: dict) -> str:
    """The measurements.csv text of a measurements_document."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_HEADER)
    for k, v in doc["values"].items():
        w.writerow((k, repr(float(v)), doc["definitions"][k]))
    return buf.getvalue()


def write_measurements(out_dir: str | Path, values: dict, person: str = "person.json") -> tuple[Path, Path]:
    """Write out_dir/measurements.json and out_dir/measurements.csv (each atomically) of
    measure_body's `values` (metres); returns their paths."""
    out_dir = Path(out_dir)
    doc = measurements_document(values, person)
    js = write_text_atomic(out_dir / JSON_NAME, json.dumps(doc, indent=1))
    cs = write_text_atomic(out_dir / CSV_NAME, measurements_csv(doc))
    return js, cs


def read_measurements(path: str | Path) -> dict:
    """{name: metres} of a measurements.json (an InputError naming the file if it is not one)."""
    doc = read_document(path, "measurements file", FORMAT_NAME, FORMAT_VERSION)
    values = doc.get("values")
    if not isinstance(values, dict) or any(not isinstance(v, (int, float)) for v in values.values()):
        raise InputError(path, "the measurements file has no numeric values")
    return {k: float(v) for k, v in values.items()}


def read_measurements_csv(path: str | Path) -> dict:
    """{name: metres} of a measurements.csv (an InputError naming the file if it is not one)."""
    path = Path(path)
    try:
        rows = list(csv.reader(path.read_text(encoding="utf-8").splitlines()))
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"measurements file not readable ({e})") from e
    if not rows or tuple(rows[0]) != CSV_HEADER:
        raise InputError(path, f"not a measurements CSV (the header must be {','.join(CSV_HEADER)})")
    try:
        return {r[0]: float(r[1]) for r in rows[1:]}
    except (IndexError, ValueError) as e:
        raise InputError(path, f"a row of the measurements CSV is not name,metres,definition ({e})") from e
