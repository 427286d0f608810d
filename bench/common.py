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
