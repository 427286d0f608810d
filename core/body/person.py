"""The personalized person: `Person` in memory, `person.json` (and `rest.obj`) on disk. Written by
personalize (core.app.pipeline), read by the tracker, the report and the Blender add-on. `Person` is
the one type of a person everywhere; `core.fit.personalize.PersonFit` is only the solver's output,
made into a Person's document by `fit_document`.

person.json holds: format name and version; the model file and its sha256 (a person is only
meaningful with the model it was fitted with); `shape` (R coefficients); `height_m`;
`joints_rest` {bone: [x, y, z]} (bone heads of the rest pose, model frame, metres); per view the
pose vector and the 4x4 camera_from_model transform with its point count and residuals; the fit
statistics (iterations, seconds, residual mean/median in mm), the inputs, and the fit's quality
verdict (`quality`: see core.fit.quality; absent from files written before it, read as {}).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import read_document, write_text_atomic
from ..io.mesh import write_obj
from .model import BodyModel

FORMAT_NAME = "scan_to_rig.person"
FORMAT_VERSION = 1


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class Person:
    """shape (R,); views: name -> {"pose": (3 + D,), "camera_from_model": (4, 4), ...};
    model_path / model_sha256: the model it belongs to; extra: everything else in the file
    (height_m, joints_rest, fit, inputs, ...); quality: the fit's verdict {"verdict": "good" |
    "poor", "warnings": [...], "off_model_mm", "views": {...}} (core.fit.quality), {} if none."""

    shape: np.ndarray
    views: dict
    model_path: str
    model_sha256: str
    extra: dict = field(default_factory=dict)
    quality: dict = field(default_factory=dict)

    @property
    def stats(self) -> dict:
        """The fit's statistics (person.json "fit")."""
        return self.extra.get("fit") or {}

    @property
    def inputs(self) -> dict:
        """What it was fitted from (person.json "inputs")."""
        return self.extra.get("inputs") or {}


def person_document(model: BodyModel, model_path: Path, shape, views: dict, stats: dict, inputs: dict,
                    quality: dict | None = None) -> dict:
    """The JSON document of a fitted person. views: name -> dict(pose, camera_from_model, ...);
    quality: the fit's verdict (core.fit.quality; None: {})."""
    heads, _ = model.joints(shape)
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "model": {"path": str(model_path), "sha256": sha256(model_path),
                  "components": model.n_components, "dofs": model.dofs.size},
        "shape": [float(x) for x in shape],
        "height_m": round(model.height(shape), 4),
        "joints_rest": {n: [round(float(c), 6) for c in heads[i]] for i, n in enumerate(model.bone_names)},
        "views": {name: {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}
                  for name, d in views.items()},
        "fit": stats,
        "inputs": inputs,
        "quality": dict(quality or {}),
    }


def fit_document(model: BodyModel, model_path: Path, fit, inputs: dict) -> dict:
    """person_document of a `core.fit.personalize.PersonFit`: per view its pose, camera_from_model
    and that view's fit statistics."""
    views = {view.name: {"pose": pose, "camera_from_model": view.cam_from_model, **fit.stats.get(view.name, {})}
             for view, pose in zip(fit.views, fit.poses)}
    return person_document(model, model_path, fit.shape, views, fit.stats, inputs, getattr(fit, "quality", None))


def write_document(out_dir: str | Path, model: BodyModel, doc: dict) -> tuple[Path, Path]:
    """Write out_dir/rest.obj and then out_dir/person.json (each atomically; person.json last, so
    it exists only once both are complete) of a person_document."""
    out_dir = Path(out_dir)
    shape = np.asarray(doc["shape"], dtype=np.float64)
    obj = write_obj(out_dir / "rest.obj", model.rest_vertices(shape), model.quads,
                    header=f"Scan to Rig personalized rest mesh (model frame, metres), height {doc['height_m']} m")
    js = write_text_atomic(out_dir / "person.json", json.dumps(doc, indent=1))
    return js, obj


def write_person(out_dir: str | Path, model: BodyModel, model_path: Path, shape, views: dict,
                 stats: dict, inputs: dict) -> tuple[Path, Path]:
    """Write out_dir/person.json and out_dir/rest.obj (each atomically)."""
    return write_document(out_dir, model, person_document(model, model_path, shape, views, stats, inputs))


def write_fit(out_dir: str | Path, model: BodyModel, model_path: Path, fit, inputs: dict) -> tuple[Path, Path]:
    """write_person for a `core.fit.personalize.PersonFit` (see fit_document)."""
    return write_document(out_dir, model, fit_document(model, model_path, fit, inputs))


def load_person(path: str | Path, model: BodyModel | None = None, model_path: Path | None = None) -> Person:
    """Read person.json; with a model, check it has the same number of components and, when the
    model file is given, the same sha256."""
    path = Path(path)
    doc = read_document(path, "person file", FORMAT_NAME, FORMAT_VERSION)
    person = person_from_document(doc, path)
    if model is not None and len(person.shape) != model.n_components:
        raise InputError(path, f"has {len(person.shape)} shape coefficients, the model has {model.n_components}")
    if (model_path is not None and person.model_sha256 and Path(model_path).exists()
            and sha256(model_path) != person.model_sha256):
        raise InputError(path, f"was fitted with another model file ({person.model_path}); "
                               f"pass --model with that file")
    return person


def person_from_document(doc: dict, path: str | Path | None = None) -> Person:
    """The Person of a person.json document (`path` names it in errors)."""
    m, views_doc = doc.get("model"), doc.get("views", {})
    if not isinstance(m, dict):
        raise InputError(path, "'model' must be an object with the model file's path and sha256")
    if not isinstance(views_doc, dict) or not all(isinstance(v, dict) for v in views_doc.values()):
        raise InputError(path, "'views' must be an object {view name: {pose, camera_from_model, ...}}")
    try:
        shape = np.asarray(doc["shape"], dtype=np.float64)
        views = {name: {**v, "pose": np.asarray(v["pose"], float),
                        "camera_from_model": np.asarray(v["camera_from_model"], float)}
                 for name, v in views_doc.items()}
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(path, f"incomplete person file ({e})") from e
    if shape.ndim != 1 or not np.all(np.isfinite(shape)):
        raise InputError(path, "'shape' must be a list of finite numbers")
    quality = doc.get("quality") or {}
    if not isinstance(quality, dict):
        raise InputError(path, "'quality' must be an object (the fit's verdict)")
    return Person(shape=shape, views=views, model_path=str(m.get("path")),
                  model_sha256=str(m.get("sha256")) if m.get("sha256") else "",
                  extra={k: v for k, v in doc.items() if k not in ("shape", "views", "model", "quality")},
                  quality=quality)
