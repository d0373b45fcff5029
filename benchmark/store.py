"""The results store (docs/results-store.md): the small files of each finished harness run, for git.

    python benchmark/store.py benchmark/results/ppo-arms            # list finished and unfinished runs
    python benchmark/store.py benchmark/results/short --git-add      # and stage the finished runs' files

A run is finished when its evaluations.csv reached the target steps its run.json names and it ended (model.pt,
or the run_summary.json of a stored run). Each finished run gets
its run_summary.json (the harness writes it as the run ends; here it is written for runs that lack one, from
their TensorBoard events) and, where its events are at hand, its scalars.csv (SERIES, point by point); --git-add
stages its evaluations.csv, config.json, run.json, run_summary.json and scalars.csv.
"""

import json
import os
import subprocess
import sys
from dataclasses import dataclass

import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import report  # noqa: E402
import update_stats  # noqa: E402

STORED = ("evaluations.csv", "config.json", "run.json", "run_summary.json", "scalars.csv")
# The TensorBoard scalars a results page draws point by point (run_summary.json keeps their means only): what tells
# the curves apart, as the events that hold them stay out of git.
SERIES = tuple(report.DIAGNOSTICS)


@dataclass
class Args:
    results_dirs: tyro.conf.Positional[tuple[str, ...]]
    """folders of harness runs (searched recursively)"""
    git_add: bool = False
    """stage the finished runs' small files with git add"""


def write_run_summary(run_dir: str, steps: int, seconds: float | None = None, peak_mib: float | None = None):
    """A finished run's run_summary.json: how long it took (the harness's measure, else the run's own wall time: the
    last row's wall_time_s), its peak resident memory where the harness measured it (that of the invocation that
    finished it; null otherwise) and the means of its TensorBoard scalars, which the store keeps when the events are
    left out of git; and its scalars.csv (write_scalars)."""
    if seconds is None:
        seconds = float(open(os.path.join(run_dir, "evaluations.csv")).read().split()[-1].split(",")[-1])
    try:
        points = update_stats.scalars(run_dir, None)  # read once, for the means and for scalars.csv
        scalars = update_stats.run_scalars(run_dir, points)
    except Exception as e:  # no or unreadable events: the summary says so, the run stays finished
        points, scalars = None, {"error": f"{type(e).__name__}: {e}"}
    report.atomic_text(os.path.join(run_dir, "run_summary.json"), json.dumps({
        "seconds": round(seconds, 1), "steps": steps, "sps": round(steps / max(seconds, 1e-9), 1),
        "cpu": report.cpu_name(), "peak_rss_mib": None if peak_mib is None else round(peak_mib, 1),
        "scalars": scalars}, indent=2))
    if points is not None:
        write_scalars(run_dir, points)


def write_scalars(run_dir: str, points: dict | None = None) -> bool:
    """A finished run's scalars.csv: every logged point (tag, step, value) of the SERIES its TensorBoard events hold
    (`points`: update_stats.scalars' where read already); False, and no file, where it has no events or none of them
    (a run made before its script logged them)."""
    if points is None:
        try:
            points = update_stats.scalars(run_dir, SERIES)
        except Exception as e:  # unreadable events: said, the run stays finished
            print(f"store.py: {run_dir}: no scalars.csv, its events unreadable ({type(e).__name__}: {e})",
                  file=sys.stderr)
            return False
    rows = [f"{tag},{step},{value:.6g}" for tag in SERIES for step, value in points.get(tag, [])]
    if rows:
        report.atomic_text(os.path.join(run_dir, "scalars.csv"), "tag,step,value\n" + "\n".join(rows) + "\n")
    return bool(rows)


def finished_steps(run_dir: str) -> tuple:
    """(the last evaluated step, the target steps) of a harness run; (None, None) if it is not one."""
    try:
        steps = int(report.read_json(os.path.join(run_dir, "run.json"))["steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None, None
    last = report.last_step(run_dir)
    return (None, None) if last is None else (last, steps)


def main(args: Args) -> int:
    finished, unfinished = [], []
    for results_dir in args.results_dirs:
        if not os.path.isdir(results_dir):
            raise SystemExit(f"store.py: error: no folder {results_dir}")
        for root, dirs, files in sorted(os.walk(results_dir)):
            dirs.sort()
            if "run.json" not in files:
                continue
            last, steps = finished_steps(root)
            ended = "model.pt" in files or "run_summary.json" in files  # the last row comes before model.pt
            if last is None or last < steps or not ended:
                unfinished.append(f"{root} (step {last} of {steps})")
                continue
            if "run_summary.json" not in files:
                write_run_summary(root, steps)  # and its scalars.csv
            elif "scalars.csv" not in files and any(f.startswith("events.out") for f in files):
                write_scalars(root)
            finished.append(root)
    if not finished and not unfinished:  # a mistyped folder, as report.py refuses one
        raise SystemExit(f"store.py: error: no run under {' '.join(args.results_dirs)} (a harness run's folder "
                         "holds its run.json)")
    if args.git_add and finished:  # staged before the list is printed: a list piped into `head` stages them all
        paths = [p for r in finished for name in STORED if os.path.exists(p := os.path.join(r, name))]
        code = subprocess.run(["git", "add", "--", *paths]).returncode
        if code:
            raise SystemExit(f"store.py: error: git add exited {code}")
    print(f"{len(finished)} finished runs" + "".join(f"\n  {r}" for r in finished))
    print(f"{len(unfinished)} unfinished runs, left out" + "".join(f"\n  {r}" for r in unfinished))
    return 0


if __name__ == "__main__":
    try:
        code = main(report.cli(Args, config=()))  # tyro's own flag pairs, as before
        sys.stdout.flush()  # a closed pipe shows here, not in the exit's own flush past any handler
    except BrokenPipeError:  # the list piped into `head`
        report.exit_on_a_closed_pipe()
    sys.exit(code)
