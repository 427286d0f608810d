"""BVH motion files (Biovision hierarchy): a reader, a writer and forward kinematics over frames.

A BVH file is a joint hierarchy (ROOT/JOINT blocks with an OFFSET, CHANNELS and optional End Site)
followed by a MOTION section: `Frames: N`, `Frame Time: dt` and N lines of channel values, one
value per channel of every joint in the order the joints appear in the file.

Conventions, as every common BVH player reads them:
- A joint's world position is its parent's world position plus the parent's world rotation
  applied to (OFFSET + the joint's position channels, if it has any).
- Rotation channels are degrees; a joint's local rotation is the product of the per-axis
  rotations in the order of its channels, R = R_c1 @ R_c2 @ R_c3 (intrinsic rotations), with the
  usual right-handed R_x, R_y, R_z. World rotation = parent world rotation @ local rotation.
- Lengths are in whatever unit the file uses (CMU files: CMU skeleton units, not metres).

This is a small parser of our own rather than a dependency such as `bvhio`: bvhio would bring
dependencies of its own (spatial-transform, and through it the compiled PyGLM) that the project
does not pin, test on numpy 1.26 and 2, or bundle in the Blender extension; the format is simple;
and we want every bad file refused with an InputError that names it and the problem. Everything
here is numpy only and vectorised over frames (loops run over joints, never over frames).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .files import write_atomic

# Largest magnitude accepted for a motion value or OFFSET (file units or degrees): 10 km in mm, or
# thousands of turns. Larger values are damage, and would overflow forward kinematics.
MAX_VALUE = 1e7

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {c.lower(): c for c in CHANNEL_NAMES}


@dataclass(frozen=True)
class Motion:
    """A parsed BVH file (J joints, F frames, C channels in all).

    names (J,) joint names in file order (depth-first, parents before children); parents (J,) int,
    -1 for a root; offsets (J, 3) in file units; channels (J,) tuples of channel names in file
    order; end_sites (J,) the End Site offset (3,) of a joint, or None; frame_time seconds;
    motion (F, C) float64 raw channel values (positions in file units, rotations in degrees);
    source the file it came from (for error messages), if any.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[np.ndarray | None, ...]
    frame_time: float
    motion: np.ndarray
    source: str | None = None
    column: np.ndarray = field(init=False, repr=False)   # (J,) first motion column of each joint

    def __post_init__(self):
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        object.__setattr__(self, "column", np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64))

    # --- sizes ------------------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    @property
    def n_channels(self) -> int:
        return self.motion.shape[1]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return self.names.index(name)

    def rest_positions(self) -> np.ndarray:
        """Joint positions (J, 3) of the rest pose (all channels zero), file units."""
        pos = np.zeros((self.n_joints, 3))
        for j, p in enumerate(self.parents):
            pos[j] = self.offsets[j] + (pos[p] if p >= 0 else 0.0)
        return pos

    # --- per-frame values -------------------------------------------------------------------
    def _rows(self, frames) -> np.ndarray:
        return self.motion if frames is None else self.motion[frames]

    def local_rotations(self, frames=None) -> np.ndarray:
        """Local joint rotations (F, J, 3, 3) from the Euler channels, R = R_c1 R_c2 R_c3."""
        rows = np.atleast_2d(self._rows(frames))
        F = rows.shape[0]
        out = np.empty((F, self.n_joints, 3, 3))
        for j, chans in enumerate(self.channels):
            R = None
            for c, name in enumerate(chans):
                if name.endswith("rotation"):
                    r = axis_rotation("XYZ".index(name[0]), np.radians(rows[:, self.column[j] + c]))
                    R = r if R is None else R @ r
            out[:, j] = np.eye(3) if R is None else R
        return out

    def local_translations(self, frames=None) -> np.ndarray:
        """Local joint translations (F, J, 3): OFFSET plus the joint's position channels."""
        rows = np.atleast_2d(self._rows(frames))
        out = np.broadcast_to(self.offsets, (rows.shape[0],) + self.offsets.shape).copy()
        for j, chans in enumerate(self.channels):
            for c, name in enumerate(chans):
                if name.endswith("position"):
                    out[:, j, "XYZ".index(name[0])] += rows[:, self.column[j] + c]
        return out

    def root_positions(self, frames=None) -> np.ndarray:
        """World position (F, 3) of the (first) root joint: its OFFSET plus its position channels."""
        return self.local_translations(frames)[:, 0]

    def world(self, frames=None) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: world rotations (F, J, 3, 3) and joint positions (F, J, 3), file
        units. `frames` selects frames (index, slice or index array), default all."""
        L = self.local_rotations(frames)
        T = self.local_translations(frames)
        G = np.empty_like(L)
        P = np.empty_like(T)
        for j, p in enumerate(self.parents):
            if p < 0:
                G[:, j], P[:, j] = L[:, j], T[:, j]
            else:
                G[:, j] = G[:, p] @ L[:, j]
                P[:, j] = P[:, p] + np.einsum("fik,fk->fi", G[:, p], T[:, j])
        return G, P


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Right-handed rotations (..., 3, 3) about coordinate axis 0/1/2 by `angle` (radians)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def euler_from_matrix(R: np.ndarray, order) -> np.ndarray:
    """Angles (..., 3) radians with R = R_a(t0) R_b(t1) R_c(t2) for the axis order (a, b, c)
    (indices 0..2 or a string like "ZXY"); the middle angle is in [-pi/2, pi/2]."""
    if isinstance(order, str):
        order = ["XYZ".index(ch) for ch in order.upper()]
    i, j, k = order
    e = 1.0 if (j - i) % 3 == 1 else -1.0          # cyclic (xyz, yzx, zxy) or not
    R = np.asarray(R, dtype=np.float64)
    mid = np.arcsin(np.clip(e * R[..., i, k], -1.0, 1.0))
    first = np.arctan2(-e * R[..., j, k], R[..., k, k])
    last = np.arctan2(-e * R[..., i, j], R[..., i, i])
    # gimbal lock: the first and last axes coincide; put everything into the first angle
    lock = np.abs(e * R[..., i, k]) > 1.0 - 1e-12
    if np.any(lock):
        alt = np.arctan2(e * R[..., k, j], R[..., j, j])
        first = np.where(lock, alt, first)
        last = np.where(lock, 0.0, last)
    return np.stack([first, mid, last], axis=-1)


# --- reading ------------------------------------------------------------------------------

class _Tokens:
    """Whitespace tokens of the hierarchy with their 1-based line numbers, read lazily."""

    def __init__(self, lines: list[str], path):
        self.lines, self.path = lines, path
        self.line = 0            # index of the next line to split
        self.buf: list[str] = []
        self.buf_line = 0

    def _fill(self) -> bool:
        while not self.buf:
            if self.line >= len(self.lines):
                return False
            self.buf = self.lines[self.line].split()
            self.buf_line = self.line + 1
            self.line += 1
        return True

    def peek(self) -> str | None:
        return self.buf[0] if self._fill() else None

    def next(self, what: str) -> str:
        if not self._fill():
            raise InputError(self.path, f"truncated BVH file: it ends in the hierarchy, expected {what}")
        return self.buf.pop(0)

    def rest_of_line(self) -> list[str]:
        out, self.buf = self.buf, []
        return out

    def where(self) -> str:
        return f"line {self.buf_line}"

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            v = float(tok)
        except ValueError:
            raise InputError(self.path, f"{what} must be a number, found {tok!r} ({self.where()})") from None
        if not np.isfinite(v):
            raise InputError(self.path, f"{what} is not finite ({tok!r}, {self.where()})")
        return v

    def expect(self, word: str, context: str) -> None:
        tok = self.next(f"'{word}' {context}")
        if tok != word:
            raise InputError(self.path, f"expected '{word}' {context}, found {tok!r} ({self.where()})")


def _parse_joint(tok: _Tokens, parent: int, out: dict, path) -> None:
    name = " ".join(tok.rest_of_line())
    if name.endswith("{"):
        name = name[:-1].rstrip()
        brace = True
    else:
        brace = False
    where = tok.where()
    if not name:
        raise InputError(path, f"joint without a name ({where})")
    if name in out["index"]:
        raise InputError(path, f"joint name {name!r} appears twice ({where})")
    if not brace:
        tok.expect("{", f"after joint {name!r}")
    j = len(out["names"])
    out["index"][name] = j
    out["names"].append(name)
    out["parents"].append(parent)
    out["offsets"].append(None)
    out["channels"].append(())
    out["end_sites"].append(None)
    while True:
        word = tok.next(f"'}}' closing joint {name!r}")
        if word == "OFFSET":
            out["offsets"][j] = [tok.number(f"OFFSET of joint {name!r}") for _ in range(3)]
        elif word == "CHANNELS":
            n_tok = tok.next(f"channel count of joint {name!r}")
            if not n_tok.isdigit():
                raise InputError(path, f"CHANNELS of joint {name!r} must start with a count, "
                                       f"found {n_tok!r} ({tok.where()})")
            chans = []
            for _ in range(int(n_tok)):
                c = tok.next(f"channel names of joint {name!r}")
                if c.lower() not in _CANONICAL:
                    raise InputError(path, f"unknown channel {c!r} of joint {name!r} ({tok.where()}); "
                                           f"known: {', '.join(CHANNEL_NAMES)}")
                chans.append(_CANONICAL[c.lower()])
            if len(set(chans)) != len(chans):
                raise InputError(path, f"joint {name!r} lists a channel twice ({tok.where()})")
            out["channels"][j] = tuple(chans)
        elif word == "JOINT":
            _parse_joint(tok, j, out, path)
        elif word == "End":
            tok.expect("Site", f"after 'End' in joint {name!r}")
            tok.expect("{", f"after 'End Site' of joint {name!r}")
            tok.expect("OFFSET", f"in the End Site of joint {name!r}")
            end = [tok.number(f"End Site OFFSET of joint {name!r}") for _ in range(3)]
            tok.expect("}", f"closing the End Site of joint {name!r}")
            if out["end_sites"][j] is not None:
                raise InputError(path, f"joint {name!r} has two End Sites ({tok.where()})")
            out["end_sites"][j] = np.array(end)
        elif word == "}":
            break
        elif word == "MOTION":
            raise InputError(path, f"the hierarchy is not closed: MOTION inside joint {name!r} "
                                   f"({tok.where()}; a '}}' is missing)")
        else:
            raise InputError(path, f"unexpected {word!r} in joint {name!r} ({tok.where()})")
    if out["offsets"][j] is None:
        raise InputError(path, f"joint {name!r} has no OFFSET")


def _header_value(lines: list[str], i: int, pattern: str, what: str, path) -> tuple[str, int]:
    """The value after `pattern` on the next non-blank line from i, and the line after it."""
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise InputError(path, f"truncated BVH file: the MOTION section has no '{what}' line")
    m = re.match(pattern, lines[i])
    if not m:
        raise InputError(path, f"expected '{what} ...' (line {i + 1}), found {lines[i].strip()[:60]!r}")
    return m.group(1), i + 1


def read_bvh(path: str | Path) -> Motion:
    """Read a BVH file. Bad or truncated files raise InputError(path, problem)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "BVH file not found") from None
    except OSError as e:
        raise InputError(path, f"cannot read it: {e.strerror or e}") from e
    if not raw.strip():
        raise InputError(path, "empty file, expected a BVH motion file")
    if b"\x00" in raw[:4096]:
        raise InputError(path, "not a BVH file (binary data; a BVH file is text starting with HIERARCHY)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    lines = text.splitlines()          # \r\n, \r and \n alike

    tok = _Tokens(lines, path)
    first = tok.next("HIERARCHY")
    if first != "HIERARCHY":
        raise InputError(path, f"not a BVH file: it starts with {first[:40]!r}, expected HIERARCHY")
    out = {"names": [], "parents": [], "offsets": [], "channels": [], "end_sites": [], "index": {}}
    while tok.peek() == "ROOT":
        tok.next("ROOT")
        _parse_joint(tok, -1, out, path)
    if not out["names"]:
        found = tok.peek()
        raise InputError(path, "HIERARCHY has no ROOT joint" + (f" (found {found!r})" if found else ""))
    word = tok.peek()
    if word is None:
        raise InputError(path, "truncated BVH file: no MOTION section after the hierarchy")
    if word != "MOTION":
        raise InputError(path, f"expected MOTION after the hierarchy, found {word!r} ({tok.where()})")
    tok.next("MOTION")
    rest = tok.rest_of_line()
    if rest:
        raise InputError(path, f"unexpected {rest[0]!r} after MOTION ({tok.where()})")

    i = tok.line
    n_txt, i = _header_value(lines, i, r"\s*Frames\s*:\s*(\S+)\s*$", "Frames:", path)
    if not n_txt.isdigit():
        raise InputError(path, f"'Frames:' must be a whole number, found {n_txt!r} (line {i})")
    n_frames = int(n_txt)
    if n_frames == 0:
        raise InputError(path, f"'Frames: 0' (line {i}): the file has a skeleton but no motion")
    dt_txt, i = _header_value(lines, i, r"\s*Frame\s+Time\s*:\s*(\S+)\s*$", "Frame Time:", path)
    try:
        frame_time = float(dt_txt)
    except ValueError:
        raise InputError(path, f"'Frame Time:' must be a number, found {dt_txt!r} (line {i})") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise InputError(path, f"'Frame Time:' must be positive, found {dt_txt!r} (line {i})")

    n_channels = sum(len(c) for c in out["channels"])
    first_data = i
    rows = [(k, ln.split()) for k, ln in enumerate(lines[first_data:], start=first_data + 1) if ln.strip()]
    if len(rows) != n_frames:
        if len(rows) < n_frames:
            raise InputError(path, f"truncated BVH file: 'Frames: {n_frames}' but only {len(rows)} motion lines")
        raise InputError(path, f"'Frames: {n_frames}' but the file has {len(rows)} motion lines")
    counts = np.fromiter((len(r) for _, r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        k = int(bad[0])
        hint = " (truncated file?)" if k == len(rows) - 1 and counts[k] < n_channels else ""
        raise InputError(path, f"motion line {k + 1} (line {rows[k][0]}) has {counts[k]} values, the "
                               f"hierarchy declares {n_channels} channels{hint}")
    flat = [t for _, r in rows for t in r]
    try:
        values = np.array(flat, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        for k, (ln, r) in enumerate(rows):
            for t in r:
                try:
                    float(t)
                except ValueError:
                    raise InputError(path, f"motion line {k + 1} (line {ln}) has a non-numeric value "
                                           f"{t[:30]!r}") from None
        raise
    if not np.all(np.isfinite(values)):
        k = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise InputError(path, f"motion line {k + 1} (line {rows[k][0]}) has a NaN or infinite value")
    absurd = np.abs(values) > MAX_VALUE
    if absurd.any():
        k = int(np.flatnonzero(absurd.any(axis=1))[0])
        raise InputError(path, f"motion line {k + 1} (line {rows[k][0]}) has the value "
                               f"{values[k][absurd[k]][0]:.4g}: beyond {MAX_VALUE:g}, not a position or angle")
    offsets = np.array(out["offsets"], dtype=np.float64).reshape(-1, 3)
    if np.any(np.abs(offsets) > MAX_VALUE):
        j = int(np.flatnonzero(np.any(np.abs(offsets) > MAX_VALUE, axis=1))[0])
        raise InputError(path, f"OFFSET of joint {out['names'][j]!r} is beyond {MAX_VALUE:g} file units")
    return Motion(
        names=tuple(out["names"]), parents=np.array(out["parents"], dtype=np.int64),
        offsets=offsets, channels=tuple(out["channels"]), end_sites=tuple(out["end_sites"]),
        frame_time=frame_time, motion=values, source=str(path))


# --- writing ------------------------------------------------------------------------------

def _fmt(v) -> str:
    s = f"{float(v):.6f}"
    return "0.000000" if s == "-0.000000" else s


def write_bvh(path: str | Path, names, parents, offsets, channels, motion, frame_time: float,
              end_sites=None) -> Path:
    """Write a BVH file atomically.

    names (J,), parents (J,) (-1 for roots, parents before children), offsets (J, 3), channels (J,)
    channel-name sequences, motion (F, C) with the joints' channels in the order of `names`,
    frame_time seconds, end_sites (J,) End Site offsets or None per joint (a joint without children
    and without a given end site gets a zero-length End Site, as BVH requires a leaf to have one).
    Joints are written depth-first with children in index order; if `names` is not in that order,
    the motion columns are reordered to match, so reading the file back lists the joints in it.
    """
    names = [str(n) for n in names]
    J = len(names)
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    motion = np.asarray(motion, dtype=np.float64)
    if motion.ndim == 1:
        motion = motion[None]
    channels = [tuple(_CANONICAL.get(str(c).lower(), str(c)) for c in ch) for ch in channels]
    if not (len(parents) == len(offsets) == len(channels) == J):
        raise ValueError("names, parents, offsets and channels must have one entry per joint")
    if len(set(names)) != J or any(not n.strip() or "{" in n or "}" in n or "\n" in n for n in names):
        raise ValueError("joint names must be unique, non-empty, and without braces or newlines")
    for ch in channels:
        if any(c not in CHANNEL_NAMES for c in ch) or len(set(ch)) != len(ch):
            raise ValueError(f"bad channel list {ch}; channels are {CHANNEL_NAMES}")
    if np.any(parents >= np.arange(J)) or np.any(parents < -1):
        raise ValueError("parents must come before their children (-1 for a root)")
    counts = [len(c) for c in channels]
    if sum(counts) == 0:
        raise ValueError("no channels: a BVH motion needs at least one channel")
    if motion.ndim != 2 or motion.shape[1] != sum(counts):
        raise ValueError(f"motion has shape {motion.shape}, expected (F, {sum(counts)})")
    if not (np.all(np.isfinite(motion)) and np.all(np.isfinite(offsets))):
        raise ValueError("motion and offsets must be finite")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise ValueError("frame_time must be positive")
    if end_sites is None:
        end_sites = [None] * J
    children = [[] for _ in range(J)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)

    order: list[int] = []
    text: list[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        order.append(j)
        ind = "\t" * depth
        text.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        text.append(ind + "{")
        text.append(f"{ind}\tOFFSET {' '.join(_fmt(v) for v in offsets[j])}")
        text.append(f"{ind}\tCHANNELS {len(channels[j])}" + "".join(" " + c for c in channels[j]))
        for c in children[j]:
            emit(c, depth + 1)
        end = end_sites[j]
        if end is None and not children[j]:
            end = np.zeros(3)
        if end is not None:
            text.append(f"{ind}\tEnd Site")
            text.append(f"{ind}\t{{")
            text.append(f"{ind}\t\tOFFSET {' '.join(_fmt(v) for v in np.asarray(end, float).reshape(3))}")
            text.append(f"{ind}\t}}")
        text.append(ind + "}")

    for j in range(J):
        if parents[j] < 0:
            emit(j, 0)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
    cols = np.concatenate([np.arange(start[j], start[j] + counts[j]) for j in order]).astype(int) \
        if sum(counts) else np.zeros(0, int)
    data = motion[:, cols]
    text += ["MOTION", f"Frames: {len(data)}", f"Frame Time: {frame_time:.10g}"]
    row = " ".join(["%.6f"] * data.shape[1])

    def write(tmp: Path) -> None:
        # the motion a row at a time (a 10-minute track's text is ~15 MB, several times that as
        # Python strings); "-0.000000" never spans a line, so replacing it per line is the same
        with open(tmp, "w", encoding="utf-8") as f:
            f.write("\n".join(text).replace("-0.000000", "0.000000") + "\n")
            for r in data:
                f.write((row % tuple(r)).replace("-0.000000", "0.000000") + "\n")

    return write_atomic(path, write)


def write_motion(path: str | Path, motion: Motion) -> Path:
    """Write a `Motion` (e.g. from `read_bvh` or `retarget.pose_to_bvh_motion`) with `write_bvh`."""
    return write_bvh(path, motion.names, motion.parents, motion.offsets, motion.channels,
                     motion.motion, motion.frame_time, end_sites=motion.end_sites)
