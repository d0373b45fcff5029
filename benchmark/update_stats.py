"""Per-run means of TensorBoard scalars (PPO's approx_kl and clipfrac, by default), for a folder of runs.

    python benchmark/update_stats.py benchmark/results/ppo --out docs/ppo-update-stats.csv

For each run (a folder with evaluations.csv and TensorBoard events) and each tag: the mean over the whole run, and
over its first and second halves of steps. Prints a markdown table and writes the CSV.
"""

import csv
import json
import os
import sys
from dataclasses import dataclass
from typing import Annotated

import tyro


@dataclass
class Args:
    results_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RESULTS_DIR")]
    """a folder of runs (searched recursively)"""
    tags: tuple[str, ...] = ("losses/approx_kl", "losses/clipfrac", "losses/entropy")
    """the TensorBoard scalars to average"""
    out: str | None = None
    """the CSV to write (None: <results_dir>/update_stats.csv)"""


def scalars(run_dir: str, tags: tuple) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    have = set(acc.Tags()["scalars"])
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in tags if tag in have}


def main(args: Args) -> list:
    if not os.path.isdir(args.results_dir):
        raise SystemExit(f"update_stats.py: error: no folder {args.results_dir}")
    rows = []
    for root, dirs, files in sorted(os.walk(args.results_dir)):
        dirs.sort()
        if "evaluations.csv" not in files or not any(f.startswith("events.out") for f in files):
            continue
        meta = {}
        for name in ("run.json", "config.json"):
            if name in files:
                with open(os.path.join(root, name)) as f:
                    meta = json.load(f)
                break
        row = {"run": os.path.relpath(root, args.results_dir), "label": meta.get("label", "")}
        for tag, points in scalars(root, args.tags).items():
            if not points:
                continue
            half = points[-1][0] / 2
            mean = lambda pts: sum(v for _, v in pts) / len(pts) if pts else float("nan")
            short = tag.split("/")[-1]
            row[f"{short}_mean"] = mean(points)
            row[f"{short}_first_half"] = mean([p for p in points if p[0] <= half])
            row[f"{short}_second_half"] = mean([p for p in points if p[0] > half])
        rows.append(row)
    if not rows:
        raise SystemExit(f"update_stats.py: error: no run with TensorBoard events under {args.results_dir}")
    fields = list(dict.fromkeys(k for r in rows for k in r))
    out = args.out or os.path.join(args.results_dir, "update_stats.csv")
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)
    print("| " + " | ".join(fields) + " |\n|" + " --- |" * len(fields))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.4g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in fields)
              + " |")
    print(f"-> {out}", file=sys.stderr)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
