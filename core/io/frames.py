"""The frame-source interface: what a tracker reads a depth sequence through, whatever wrote it.

A frame source (`FrameSource`) has
- `camera`: the intrinsics (`core.io.camera.Camera`; `depth_scale` metres per stored unit),
- `timestamps`: (F,) float64 seconds, increasing, one per frame (the reader's own clock:
  a file's times, a recording's track or message times),
- `fps` (1 / the median frame interval), `notes` (what was assumed while reading), `path`,
- `len(source)`, `frame(i)`: frame i as (H, W) float64 metres (0 = no reading), decoded when
  asked, and `iter_frames(start, stop)`: (i, time, depth) one frame at a time.
Nothing holds the whole sequence: a 10-minute recording is an index of where its frames are.
`core.io.sequence.Sequence` implements it for every format on disk; a live camera would be one
more implementation (its frames arriving, its timestamps growing).

A recording reader (`core.io.mkv`, `core.io.bag`, `core.io.tum`) returns a `Recording`: the
camera, the timestamps and either the frame files (PNGs) or a `FrameReader` that decodes one
frame from the recording in stored units; `core.io.sequence.read_sequence` checks the times and
wraps it in a `Sequence`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol, runtime_checkable

import numpy as np

from .camera import Camera


@runtime_checkable
class FrameSource(Protocol):
    """Depth frames with their camera and times (see the module docstring)."""

    camera: Camera
    timestamps: np.ndarray
    fps: float
    notes: list[str]
    path: Path | None

    def __len__(self) -> int: ...

    def frame(self, i: int) -> np.ndarray: ...

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]: ...


class FrameReader(Protocol):
    """One recording's frames, decoded one at a time. `raw(i)`: frame i (H, W) in stored units
    (unsigned integers: depth units of the camera's depth_scale; floats: metres); an unreadable
    frame raises InputError naming the file and the frame. `close()` releases the file."""

    def raw(self, i: int) -> np.ndarray: ...

    def close(self) -> None: ...


@dataclass
class Recording:
    """What a recording reader found: camera, timestamps (F,) s, notes, and the frames either as
    PNG files (`frames`) or behind a `reader`."""

    camera: Camera
    timestamps: np.ndarray
    notes: list[str] = field(default_factory=list)
    frames: list[Path] | None = None
    reader: FrameReader | None = None


def stack_frame(stack: np.ndarray, i: int) -> np.ndarray:
    """Frame i (H, W) of a (F, H, W) stack, a copy. Of a memory map (an uncompressed .npz read
    lazily) it is read from the file at the frame's offset rather than through the map: the
    pages of a map stay resident once read, so going through a 10-minute 640x576 stack twice
    (the forward and the backward pass) would count its 13 GB against the process (measured by
    bench/bench_memory.py, part 3). A frame the file no longer holds raises ValueError."""
    if isinstance(stack, np.memmap) and stack.filename is not None and stack.ndim == 3 \
            and stack.flags.c_contiguous:
        _, H, W = stack.shape
        offset = stack.offset + int(i) * H * W * stack.dtype.itemsize
        raw = np.fromfile(stack.filename, dtype=stack.dtype, count=H * W, offset=offset)
        if raw.size != H * W:
            raise ValueError(f"the file ends inside frame {i}")
        return raw.reshape(H, W)
    return np.array(stack[i])
