"""Shared by the benchmarks: one-thread pinning and Markdown table helpers.

Import this before numpy: it sets the BLAS thread variables, which only take effect before numpy
loads. It also puts the repository root on sys.path so `core` imports from a plain checkout.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def table(headers, rows) -> str:
    """A Markdown table."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(out)


def f1(x, nd=1) -> str:
    """A number with nd decimals, or '-' for None / NaN / infinity."""
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def yes(ok) -> str:
    return "yes" if ok else "**no**"


def pin_one_cpu() -> str:
    """Bind this process to one CPU; returns a line saying what was done."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[0]})
        return f"bound to CPU {cpus[0]} (of {len(cpus)} available)"
    except (AttributeError, OSError) as e:       # pragma: no cover - non-Linux
        return f"not bound to one CPU ({e}); threads pinned to 1"


# --- recovery after dropped frames (bench_track.py --jump, bench_heldout.py --drop) ------------

RECOVERY_START = 3           # frames before a drop counted from here on (the start-up ones left out)
RECOVERY_RATIO = 1.5         # times the median error before the drop


def drop_frames(seq, a: int, b: int):
    """(sequence, kept indices (F',)): a folder sequence with frames a..b-1 removed; the tracker
    sees the time jump of the timestamps (frame indices restart at 0 and run on)."""
    from dataclasses import replace

    n = len(seq)
    keep = np.array(list(range(a)) + list(range(b, n)), dtype=np.int64)
    cut = replace(seq, frames=[seq.frames[i] for i in keep], timestamps=seq.timestamps[keep],
                  numbers=None if seq.numbers is None else seq.numbers[keep])
    return cut, keep


def recovery(err: dict, a: int, n: int, floor_mm: float) -> dict:
    """How soon a tracker is back after a drop at index a of a cut sequence of n frames, from
    its per-frame errors `err` {frame index: mean joint error mm} (a frame it skipped is
    missing): recovered k frames after the drop (k = 0: on the first frame after it) at the
    first frame whose error is within max(floor_mm, RECOVERY_RATIO x the median error of the
    frames RECOVERY_START..a-1); `recovered_after` None: never, within the sequence."""
    before = [err[i] for i in range(RECOVERY_START, a) if i in err]
    limit = max(floor_mm, RECOVERY_RATIO * float(np.median(before))) if before else floor_mm
    after = [err.get(i, np.inf) for i in range(a, n)]
    k = next((j for j, e in enumerate(after) if e <= limit), None)
    finite = [e for e in after if np.isfinite(e)]
    return {"before_median_mm": float(np.median(before)) if before else None, "limit_mm": limit,
            "recovered_after": k, "after_mean_mm": float(np.mean(finite)) if finite else float("nan"),
            "after5_mean_mm": float(np.mean(after[:5]))}
