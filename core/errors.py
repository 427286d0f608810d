"""Errors the user sees. Every message names the file (or input) and says what is wrong."""
from __future__ import annotations

from pathlib import Path


class ScanToRigError(Exception):
    """Base class of the project's expected failures (bad input, missing assets)."""


class InputError(ScanToRigError):
    """A user-supplied file or value is unusable: `path` names it, `problem` says why."""

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)
