"""Writing files so that a failed or interrupted run leaves the old file or the new one, never half.

Everything is written to a temporary file in the destination folder and renamed into place
(`os.replace` is atomic on one file system).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from .errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it replaces `path`, on error it is removed.

    `suffix` defaults to the destination's own, since some writers (numpy's savez) add or expect one.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp",
                                   dir=folder)
        os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())       # mkstemp makes 0600; give the file normal permissions
    except OSError as e:
        raise InputError(path, f"cannot write here: {e.strerror or e}") from e
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_atomic(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call write(tmp_path) and move the result to `path` atomically; return `path`."""
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def read_json(path: str | Path, what: str):
    """Parse a JSON file; a missing or unparsable file is an InputError naming it and `what` it
    should have been (e.g. "intrinsics file")."""
    import json

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as e:
        raise InputError(path, f"{what} not found") from e
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise InputError(path, f"not a JSON {what} ({e})") from e


def read_document(path: str | Path, what: str, format_name: str, version: int,
                  version_key: str = "format_version") -> dict:
    """A JSON document of our own formats: checks its `format` and version, naming the file."""
    path = Path(path)
    doc = read_json(path, what)
    if not isinstance(doc, dict) or doc.get("format") != format_name:
        raise InputError(path, f"not a {format_name} file")
    if doc.get(version_key) != version:
        raise InputError(path, f"format version {doc.get(version_key)}, this program reads {version}")
    return doc


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file atomically (UTF-8)."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
