"""Aggregate `bench_heldout.py --json` files (one per tracker seed) into one markdown table: per
clip and sensor, and over all runs, the tracked variant against the run's baseline (the second
variant of each sequence): mean joint error (mm, 21 body joints), frames with all 21 within
100 mm (%), joint instances within 100 mm (%), the mean of the two "Hand" joints (the wrists,
mm) and of the two forearms (mm), and with `--drop`, drops back within 5 frames (back / drops).

    PYTHONPATH=. .venv/bin/python bench/agg_heldout.py run_s0.json run_s1.json run_s2.json

With ``--base OLD_s0.json OLD_s1.json ...`` (one per run, same seeds) the baseline is the tracked
variant of those earlier runs instead (e.g. runs made with ``--baseline none`` against an earlier
session's runs).
"""
from __future__ import annotations

import argparse
import json
import statistics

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


def _load(path: str) -> list[dict]:
    with open(path) as f:
        return json.load(f)


def table(paths: list[str], base_paths: list[str] | None = None) -> str:
    """The markdown table of the runs saved in `paths`; the baseline is each sequence's second
    variant, or with `base_paths` (one per path) the tracked variant of the same clip and sensor
    there."""
    if base_paths is not None and len(base_paths) != len(paths):
        raise SystemExit(f"--base needs one file per run: {len(paths)} runs, {len(base_paths)} bases")
    rows: dict[tuple, list] = {}
    for i, path in enumerate(paths):
        other = None if base_paths is None else {r["clip"]: r for r in _load(base_paths[i])}
        for r in _load(path):
            for sensor in SENSORS:
                if sensor not in r:
                    continue
                seq = r[sensor]
                if other is not None:
                    if r["clip"] not in other or sensor not in other[r["clip"]]:
                        raise SystemExit(f"{base_paths[i]}: no {r['clip']} {sensor} to compare with")
                    base = _numbers(other[r["clip"]][sensor], "tracker")
                else:
                    names = [k for k in seq if k not in ("tracker", "window", "drops")]
                    if not names:
                        raise SystemExit(f"{path}: {r['clip']} {sensor} has no baseline run; give --base")
                    base = _numbers(seq, names[0])
                rows.setdefault((r["clip"], sensor), []).append((_numbers(seq, "tracker"), base))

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
    if len(every) > 1:
        # the seeds' spread: is the difference larger than the tracker's own run-to-run noise?
        d = [x[0][0] - x[1][0] for x in every]
        sd = statistics.stdev(d)
        out.append(f"\nPer run, new - base mean joint error: mean {statistics.mean(d):+.1f} mm, sd {sd:.1f} "
                   f"(standard error {sd / len(d) ** 0.5:.1f}); {sum(x < 0 for x in d)} of {len(d)} runs better")
    return "\n".join(out)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="bench_heldout.py --json files, one per tracker seed")
    ap.add_argument("--base", nargs="+", help="earlier runs to compare with, one per run")
    a = ap.parse_args()
    print(table(a.runs, a.base))
