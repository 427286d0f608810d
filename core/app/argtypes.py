"""Argument types shared by the command lines (core/app/cli.py, core/app/batch.py, addon/batch.py):
each turns a string into a checked value or raises argparse.ArgumentTypeError."""
from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def setting(text: str) -> tuple[str, object]:
    """NAME=VALUE: a (name, value) pair, the value a Python literal where it reads as one
    (5, 0.1, True, None, (5, 15)), else the text itself."""
    import ast

    name, eq, value = text.partition("=")
    if not eq or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def camera_presets() -> str:
    """The camera preset names (core.io.camera.PRESETS), for help texts."""
    from ..io.camera import PRESETS

    return ", ".join(PRESETS)
