"""Per-run means of TensorBoard scalars (PPO's approx_kl and clipfrac, by default), for a folder of runs.

    python benchmark/update_stats.py benchmark/results/ppo --out docs/results/ppo/update-stats.csv

For each run (a folder with evaluations.csv and TensorBoard events, or the run_summary.json that the harness writes
for the results store) and each tag: the mean over the whole run, and over its first and second halves of steps.
Prints a markdown table of the means and writes the CSV (with the halves).
"""

import csv
import json
import logging
import os
import sys
from dataclasses import dataclass
from typing import Annotated

import pandas as pd
import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import report  # noqa: E402


@dataclass
class Args:
    results_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RESULTS_DIR")]
    """a folder of runs (searched recursively)"""
    tags: tuple[str, ...] = ("losses/approx_kl", "losses/clipfrac", "losses/entropy")
    """the TensorBoard scalars to average"""
    out: str | None = None
    """the CSV to write (None: <results_dir>/update_stats.csv)"""
    window: int | None = None
    """also each run's score: its mean step score over its last `window` steps, as the report's actual score
    (None: no score)"""


def not_the_purge_warning(record: logging.LogRecord) -> bool:
    return not record.getMessage().startswith("Detected out of order event.step")


def scalars(run_dir: str, tags: tuple) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    # A resumed run's events purge what it logged past its checkpoint (as meant), and TensorBoard warns of "out of
    # order" steps "likely caused by a TensorFlow restart" each time: not news to a reader of these scalars. Its
    # other warnings still show.
    logger = logging.getLogger("tensorboard")
    logger.addFilter(not_the_purge_warning)
    try:
        acc.Reload()
    finally:
        logger.removeFilter(not_the_purge_warning)
    have = acc.Tags()["scalars"]
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in have if tags is None or tag in tags}


def run_scalars(run_dir: str, points_by_tag: dict | None = None) -> dict:
    """Every TensorBoard scalar of one run (`points_by_tag`: scalars(run_dir, None) where it has been read already):
    its mean over the run and over each half of its steps, its last step and its number of points."""
    out = {}
    for tag, points in (scalars(run_dir, None) if points_by_tag is None else points_by_tag).items():
        if not points:
            continue
        half, last = points[-1][0] / 2, points[-1][0]
        mean = lambda pts: sum(v for _, v in pts) / len(pts) if pts else None
        out[tag] = {"mean": mean(points), "first_half": mean([p for p in points if p[0] <= half]),
                    "second_half": mean([p for p in points if p[0] > half]), "last_step": last, "points": len(points)}
    return out


def main(args: Args) -> list:
    if args.window is not None and args.window < 1:
        raise SystemExit("update_stats.py: error: --window must be positive")
    if not os.path.isdir(args.results_dir):
        raise SystemExit(f"update_stats.py: error: no folder {args.results_dir}")
    rows = []
    for root, dirs, files in sorted(os.walk(args.results_dir)):
        dirs.sort()
        if "evaluations.csv" not in files:
            continue
        if any(f.startswith("events.out") for f in files):
            stats = run_scalars(root)
        elif "run_summary.json" in files:  # the results store keeps the means, not the events
            with open(os.path.join(root, "run_summary.json")) as f:
                stats = json.load(f).get("scalars", {})
        else:
            continue
        meta = {}
        for name in ("run.json", "config.json"):
            if name in files:
                with open(os.path.join(root, name)) as f:
                    meta = json.load(f)
                break
        if "steps" in meta and (report.last_step(root) or 0) < int(meta["steps"]):  # only run.json has "steps"
            print(f"{root}: left out, unfinished", file=sys.stderr)  # a harness run under way: its means mislead
            continue
        row = {"run": os.path.relpath(root, args.results_dir), "label": meta.get("label", "")}
        if args.window:
            curve = pd.read_csv(os.path.join(root, "evaluations.csv"))
            if curve.empty:  # a run that has not evaluated yet
                continue
            config, run_json = (report.read_json(os.path.join(root, name)) if name in files else None
                                for name in ("config.json", "run.json"))
            row["score"] = report.actual_score(curve, args.window, report.random_phase(config, run_json))
            row["last_step"] = int(curve["global_step"].iloc[-1])
        for tag in args.tags:
            if isinstance(stats.get(tag), dict):
                short = tag.split("/")[-1]
                for part in ("mean", "first_half", "second_half"):
                    row[f"{short}_{part}"] = float("nan") if stats[tag][part] is None else stats[tag][part]
        rows.append(row)
    if not rows:
        raise SystemExit(f"update_stats.py: error: no run with TensorBoard events or run_summary.json under "
                         f"{args.results_dir}")
    fields = list(dict.fromkeys(k for r in rows for k in r))
    out = args.out or os.path.join(args.results_dir, "update_stats.csv")
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)
    shown = [k for k in fields if not k.endswith(("_first_half", "_second_half"))]  # the CSV has the halves too
    print("| " + " | ".join(shown) + " |\n|" + " --- |" * len(shown))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.4g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in shown)
              + " |")
    print(f"-> {out}", file=sys.stderr)
    return rows


if __name__ == "__main__":
    main(report.cli(Args, config=()))  # tyro's own flag pairs, as before
