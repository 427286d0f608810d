"""Aggregate `bench_heldout.py --json` files (one per tracker seed) into one markdown table: per
clip and sensor, and over all runs, the tracked variant against the run's baseline (the second
variant of each sequence): mean joint error (mm, 21 body joints), frames with all 21 within
100 mm (%), joint instances within 100 mm (%), the mean of the two "Hand" joints (the wrists,
mm) and of the two forearms (mm), and with `--drop`, drops back within 5 frames (back / drops).

    PYTHONPATH=. .venv/bin/python bench/agg_heldout.py run_s0.json run_s1.json run_s2.json
"""
from __future__ import annotations

import json
import statistics
import sys

HANDS = ("LeftHand", "RightHand")
FOREARMS = ("LeftForeArm", "RightForeArm")
SENSORS = ("kinect1", "tof")


def _numbers(sequence: dict, variant: str) -> list[float]:
    t = sequence[variant]
    pj = t["per_joint_mm"]
    back = [d["back"] for d in sequence.get("drops", {}).get(variant, [])]
    return [t["mean_mm"], 100 * t["frames_within"], 100 * t["instances_within"],
            statistics.mean(pj[j] for j in HANDS), statistics.mean(pj[j] for j in FOREARMS),
            sum(back), len(back)]


def table(paths: list[str]) -> str:
    """The markdown table of the runs saved in `paths`."""
    rows: dict[tuple, list] = {}
    for path in paths:
        with open(path) as f:
            runs = json.load(f)
        for r in runs:
            for sensor in SENSORS:
                if sensor not in r:
                    continue
                seq = r[sensor]
                base = [k for k in seq if k not in ("tracker", "window", "drops")][0]
                rows.setdefault((r["clip"], sensor), []).append((_numbers(seq, "tracker"), _numbers(seq, base)))

    def cells(v: list) -> str:
        m = lambda i, a: statistics.mean(x[a][i] for x in v)     # noqa: E731
        n = lambda i, a: sum(x[a][i] for x in v)                  # noqa: E731
        return (f"{m(0, 0):.1f} / {m(0, 1):.1f} | {m(1, 0):.1f} / {m(1, 1):.1f} | {m(2, 0):.1f} / {m(2, 1):.1f} | "
                f"{m(3, 0):.0f} / {m(3, 1):.0f} | {m(4, 0):.0f} / {m(4, 1):.0f} | "
                f"{n(5, 0)}/{n(6, 0)} / {n(5, 1)}/{n(6, 1)} |")

    out = ["| clip | sensor | runs | mean mm: new / base (per run) | all 21 %: new / base | instances %: new / base "
           "| hands mm: new / base | forearms mm: new / base | back in 5: new / base |",
           "|---|---|---|---|---|---|---|---|---|"]
    every = []
    for (clip, sensor), v in rows.items():
        every += v
        per = " ".join(f"{x[0][0]:.0f}" for x in v)
        c = cells(v).split(" | ", 1)
        out.append(f"| {clip} | {sensor} | {len(v)} | {c[0]} ({per}) | {c[1]}")
    out.append(f"| all | both | {len(every)} | {cells(every)}")
    return "\n".join(out)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: agg_heldout.py RUN.json [RUN.json ...]")
    print(table(sys.argv[1:]))
