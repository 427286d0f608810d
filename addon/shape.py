"""Services: the person's shape coefficients on a rig, and moving the mesh and bones with them.

Sliders. An armature built by rig.build_person_rig carries `Object.scan_to_rig_shape` (registered
by addon/props.py): one item per shape component whose `value` is that coefficient in standard
deviations of the model's shape distribution (phi_i / sqrt(variance_i)), so every slider has the
same useful range (about -3..3). Moving one calls `apply_shape`: the rest mesh mean + Phi phi goes
into the mesh with one foreach_set, and the bones move to the new joints in one Edit-mode round
trip. The pose channels are kept, so a posed rig stays posed (the same pose on the new body).

The current coefficients are also in the armature's `scan_to_rig` property ("shape"), the fitted
ones in "fitted_shape".
"""
from __future__ import annotations

import numpy as np

from . import posing
from .jobs import cached_model
from .rig import INFO_KEY, SLIDERS, edit_bones_of, init_sliders, rig_body, sigmas, write_rest_bones
from ..core.errors import InputError

__all__ = ["SLIDERS", "apply_shape", "get_shape", "init_sliders", "model_for_rig", "on_slider_changed",
           "reset_shape", "set_shape", "sigmas", "slider_shape"]


def model_for_rig(arm_obj):
    """The body model a rig was built with (its `model_path`; '' = the shipped model), cached."""
    info = arm_obj[INFO_KEY]
    path = info.get("model_path", "") or None
    model = cached_model(path)
    if model.n_components != len(info["shape"]):
        raise InputError(path, f"the model has {model.n_components} shape components, "
                               f"the rig {arm_obj.name!r} has {len(info['shape'])}")
    return model


def get_shape(arm_obj) -> np.ndarray:
    """The rig's current shape coefficients (R,)."""
    return np.asarray(arm_obj[INFO_KEY]["shape"], dtype=np.float64)


def slider_shape(arm_obj, model) -> np.ndarray:
    """The coefficients (R,) the rig's sliders show."""
    items = getattr(arm_obj, SLIDERS)
    values = np.zeros(len(items))
    items.foreach_get("value", values)
    if len(values) != model.n_components:
        raise InputError(None, f"rig {arm_obj.name!r} has {len(values)} shape sliders, "
                               f"the model {model.n_components} components")
    return values * sigmas(model)


def apply_shape(arm_obj, shape, model=None, context=None, bones: bool = True) -> None:
    """Give the rig the body of coefficients `shape` (R,): rest mesh vertices (one foreach_set)
    and, with bones=True, the bone heads, tails and rolls (one Edit-mode round trip)."""
    model = model or model_for_rig(arm_obj)
    shape = posing.coefficients(model, shape)
    body = rig_body(arm_obj)
    if body is None:
        raise InputError(None, f"rig {arm_obj.name!r} has no body mesh")
    if body.mode == "EDIT":
        raise InputError(None, f"{body.name!r} is in Edit mode: leave it to change the shape")
    rest = model.rest_vertices(shape)
    me = body.data
    me.vertices.foreach_set("co", rest.astype(np.float32).ravel())
    me.update()
    if bones:
        with edit_bones_of(arm_obj, context) as ebs:
            write_rest_bones(ebs, posing.rest_bones(model, shape))
    arm_obj[INFO_KEY]["shape"] = [float(x) for x in shape]


def set_shape(arm_obj, shape, model=None, context=None) -> None:
    """Set the sliders to `shape` (R,) and apply it once (not once per slider)."""
    model = model or model_for_rig(arm_obj)
    init_sliders(arm_obj, model, posing.coefficients(model, shape))
    apply_shape(arm_obj, shape, model, context)


def reset_shape(arm_obj, context=None) -> None:
    """Back to the fitted coefficients."""
    set_shape(arm_obj, np.asarray(arm_obj[INFO_KEY]["fitted_shape"], float), context=context)


def on_slider_changed(arm_obj, context) -> None:
    """Update callback of a slider: apply what all sliders now show."""
    model = model_for_rig(arm_obj)
    apply_shape(arm_obj, slider_shape(arm_obj, model), model, context)

