"""Writing files so that a failed or interrupted run leaves the old file or the new one, never half.

Everything is written to a temporary file in the destination folder and renamed into place
(`os.replace` is atomic on one file system).
"""
from __future__ import annotations

import contextlib
import math
import os
import struct
import tempfile
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Callable, Iterator

from ..errors import InputError

# What numpy's .npy/.npz readers raise on a damaged or foreign file, besides our own checks: the
# header is parsed with tokenize/ast (SyntaxError, TokenError), members come through zipfile and
# zlib, and a header may declare an array larger than memory. Readers catch exactly these and
# turn them into InputError naming the file (found by bench/fuzz_readers.py).
NUMPY_FILE_ERRORS = (ValueError, OSError, EOFError, SyntaxError, TypeError, KeyError, IndexError,
                     OverflowError, MemoryError, NotImplementedError, RuntimeError, struct.error,
                     zlib.error, zipfile.BadZipFile, tokenize.TokenError)


def file_kind(path: str | Path) -> str:
    """What a file looks like from its first bytes, for error messages ("a JPEG image", ...)."""
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as e:
        return f"unreadable ({e.strerror or e})"
    if head.startswith(b"\x89PNG"):
        return "a PNG image"
    if head.startswith(b"\xff\xd8\xff"):
        return "a JPEG image"
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return "a TIFF image"
    if head.startswith(b"\x93NUMPY"):
        return "a NumPy .npy array"
    if head.startswith(b"PK"):
        return "a zip archive (.npz?)"
    if head.startswith(b"glTF"):
        return "a binary glTF (.glb)"
    if not head:
        return "an empty file"
    try:
        head.decode("utf-8")
        return "a text file"
    except UnicodeDecodeError:
        return "binary data of an unknown kind"


def _blocking_file(folder: Path) -> Path | None:
    """The nearest existing ancestor of `folder` (or itself) when it is not a folder, else None."""
    for p in (folder, *folder.parents):
        if p.exists():
            return None if p.is_dir() else p
    return None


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
        blocker = _blocking_file(folder)
        if blocker is not None:     # mkdir says "File exists" or "Not a directory": say which file
            raise InputError(path, f"cannot write here: {blocker} is a file, not a folder") from e
        raise InputError(path, f"cannot write here: {e.strerror or e}") from e
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def check_writable_folder(folder: str | Path) -> Path:
    """Make sure outputs can be written into `folder` before any long work: create it (and its
    parents) and write and remove a probe file. Raises InputError naming the folder and why
    (a parent that is a regular file, a read-only or virtual file system such as /proc, no
    permission). On success the folder exists (possibly empty, if the work fails later)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write_probe.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        blocker = _blocking_file(folder)
        if blocker is not None:
            raise InputError(folder, f"cannot write here: {blocker} is a file, not a folder") from e
        raise InputError(folder, f"cannot write here: {e.strerror or e}") from e
    return folder


def write_atomic(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call write(tmp_path) and move the result to `path` atomically; return `path`."""
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def data_lines(path: Path, what: str) -> list[tuple[int, str]]:
    """The lines of a text file that hold data: (line number from 1, stripped text), leaving out
    blank lines and comments (lines starting with '#'). An unreadable file is an InputError:
    "cannot read the `what`"."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read the {what}: {e}") from e
    return [(k, s) for k, s in ((k, line.strip()) for k, line in enumerate(text.splitlines(), start=1))
            if s and not s.startswith("#")]


def parse_time(path: Path, k: int, text: str, hint: str = "") -> float:
    """`text` on line `k` of `path` as a finite time in seconds; else an InputError (`hint`
    appended to the message that it is not a time)."""
    try:
        t = float(text)
    except ValueError:
        raise InputError(path, f"line {k}: {text[:40]!r} is not a time in seconds{hint}") from None
    if not math.isfinite(t):
        raise InputError(path, f"line {k}: time {text!r} is not finite")
    return t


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
