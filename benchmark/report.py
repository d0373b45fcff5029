"""Seeds -> the paper's measures, tables and plots, for any folder of runs.

    python benchmark/report.py runs/ --window 50000                # runs made by hand: the files go to runs/report/
    python benchmark/report.py benchmark/results/quick --output-dir benchmark/results/quick   # as run.py writes it

For each (task, method): the step-score curve (mean and std over seeds at the evaluation steps all
seeds reached); the actual score (each seed's mean step score over its last `window` steps, then the
mean over seeds, with a 95% Student's t interval of that mean, n seeds beside it); and Table 1's
measure (the highest, over evaluation steps, of the mean step score across seeds). Across tasks, as
Agarwal et al. (NeurIPS 2021) recommend: the interquartile mean of normalised scores and the
probability of improvement P(OFE > raw), with stratified-bootstrap intervals, and a performance
profile. Every evaluation of every seed is also written in long format. A missing or corrupt
evaluations.csv is reported and skipped, never fatal. A seed run more than once is one sample: the run
that reached the most steps is kept (then the newest), and one line names the others.
"""

import functools
import json
import math
import os
import sys
from dataclasses import dataclass
from typing import Annotated

import numpy as np
import pandas as pd
import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import paper  # noqa: E402
import suites  # noqa: E402

COLUMNS = ("global_step", "return_mean", "return_std", "length_mean", "aux_loss", "sps", "wall_time_s")
LONG_COLUMNS = ["task", "method", "seed", "global_step", "return_mean"]
NAMED = 5  # repeated runs named in the line that reports them
# The OFENet every script builds by default: a run by hand differing from it (and from the paper's depth
# for its task) is a variant, not the method of the paper's tables.
OFE_DEFAULTS = (("ofe_units", 240), ("ofe_activation", "swish"), ("ofe_block", "densenet"))


@dataclass
class Run:
    path: str
    env_id: str
    label: str  # the method's name in tables
    algo: str  # SAC, TD3 or PPO
    role: str  # "ofe", "raw" or ""
    seed: int
    curve: pd.DataFrame  # global_step, return_mean
    random_steps: int = 0  # its random phase (--learning-starts): no evaluation at or before it is in a window


def describe(config: dict) -> tuple:
    """(label, algo, role) of a run made by hand, from its config.json."""
    args, command = config["args"], " ".join(config.get("command", []))
    script = next((s for s in ("sac_ofe", "td3_ofe", "ppo_ofe", "ml_sac") if s in command), None)
    if script == "ml_sac" or "ml_size" in args:
        size = {"third": "1/3", "ofe-like": "OFE like"}.get(args["ml_size"], args["ml_size"])
        return f"ML-SAC ({size})", "SAC", ""
    algo = {"sac_ofe": "SAC", "td3_ofe": "TD3", "ppo_ofe": "PPO"}.get(script) or \
        ("PPO" if "horizon" in args else "TD3" if "policy_delay" in args else "SAC")
    if args.get("no_ofe"):
        return algo, algo, "raw"
    if args.get("same_params"):
        return f"{algo} same-params", algo, ""
    ablation = [name.replace("_", "-") for name in ("no_aux", "no_bn", "freeze_ofe") if args.get(name)]
    # The paper's depth for the task is the paper's method (8 layers on HalfCheetah), whatever the script's default.
    depth = suites.OFE_DEPTH.get(str(args.get("env_id", "")).split("-")[0], 6)
    arch = [f"{k}={args[k]}" for k, default in (("ofe_layers", depth),) + OFE_DEFAULTS
            if args.get(k, default) != default]
    suffix = " ".join(ablation + arch)
    return f"{algo} (OFE)" + (f" {suffix}" if suffix else ""), algo, "" if suffix else "ofe"


def random_phase(config: dict | None, meta: dict | None) -> int:
    """The steps of uniformly random actions a run began with: its --learning-starts (config.json's, else the
    harness's command line in run.json), none for PPO without an OFENet to pre-train; 0 where neither says."""
    if config is not None and isinstance(config.get("args"), dict):
        args = config["args"]
        if "horizon" in args and any(args.get(f) for f in ("no_ofe", "same_params", "no_aux")):
            return 0
        return int(args.get("learning_starts", 0) or 0)
    if meta is not None and "script" in meta and isinstance(meta.get("command"), list):
        return suites.random_steps(meta["script"], [str(c) for c in meta["command"]])
    return 0


def load_runs(results_dir: str) -> tuple:
    """Every run under results_dir with a readable evaluations.csv, and a line for each one that has none."""
    runs, problems = [], []
    for root, dirs, files in os.walk(results_dir):
        dirs.sort()
        if "evaluations.csv" not in files:
            if "config.json" in files:  # written by the script as it starts
                problems.append(f"{root}: no evaluations.csv (the run has not evaluated yet, or it was deleted)")
            elif "run.json" in files:  # written by the harness as it plans the run
                problems.append(f"{root}: not started (planned by the harness: run.json only)")
            continue
        try:
            meta = read_json(os.path.join(root, "run.json")) if "run.json" in files else None
            config = read_json(os.path.join(root, "config.json")) if "config.json" in files else None
            if meta is None and config is None:
                raise ValueError("neither run.json nor config.json says what the run is")
            if meta is not None:
                env_id, label, algo, role, seed = (meta[k] for k in ("env_id", "label", "algo", "role", "seed"))
            else:
                (label, algo, role), env_id, seed = describe(config), config["args"]["env_id"], config["args"]["seed"]
            curve = pd.read_csv(os.path.join(root, "evaluations.csv"))
            if list(curve.columns) != list(COLUMNS):
                raise ValueError(f"columns {list(curve.columns)}, not {list(COLUMNS)}")
            curve = curve[["global_step", "return_mean"]].astype({"global_step": int, "return_mean": float})
            if curve.empty:  # the script writes the header as it starts, each row as it evaluates
                problems.append(f"{root}: no evaluation yet (the run has started, or was stopped before its first)")
                continue
            if curve["return_mean"].isna().any() or not curve["global_step"].is_monotonic_increasing:
                raise ValueError("a missing value, or steps out of order")
            # A harness run still under way (or killed) would be scored on a shorter run than its seeds: left out.
            if meta is not None and "steps" in meta and curve["global_step"].iloc[-1] < int(meta["steps"]):
                problems.append(f"{root}: left out, unfinished (evaluated up to step {curve['global_step'].iloc[-1]}"
                                f" of {int(meta['steps'])})")
                continue
        except (OSError, ValueError, KeyError, TypeError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
            problems.append(f"{root}: skipped, unreadable ({type(e).__name__}: {e})")
            continue
        runs.append(Run(root, env_id, label, algo, role, int(seed), curve, random_phase(config, meta)))
    return runs, problems


def one_run_per_seed(runs: list, results_dir: str) -> tuple:
    """One run per (task, method, seed), and a line naming the others (None if none). A seed run again is still
    one sample: counted twice it would shrink the interval with no new information. Kept: the run that reached the
    most steps, the fullest measure of that seed (its actual score covers the window the others stop short of);
    between runs as long, the newest (its evaluations.csv written last), as a rerun usually replaces a run."""
    groups = {}
    for run in runs:
        groups.setdefault((run.env_id, run.label, run.seed), []).append(run)
    last_step = lambda r: int(r.curve["global_step"].iloc[-1])
    newest = lambda r: os.path.getmtime(os.path.join(r.path, "evaluations.csv"))
    dropped = []
    for group in groups.values():
        group.sort(key=lambda r: (last_step(r), newest(r), r.path), reverse=True)
        dropped += [(r, group[0]) for r in group[1:]]
    if not dropped:
        return runs, None
    gone = {id(r) for r, _ in dropped}
    where = lambda r: os.path.relpath(r.path, results_dir)
    named = [f"{where(r)} ({last_step(r)} steps; kept {where(k)}, {last_step(k)})" for r, k in dropped[:NAMED]]
    # A folder holding many suites' leftovers (pytest's under /tmp) would print a page: the first few are named.
    more = f"; and {len(dropped) - NAMED} more" if len(dropped) > NAMED else ""
    line = (f"{len(dropped)} repeated run(s) of a seed left out, one run per (task, method, seed) kept, the one that "
            "reached the most steps (then the newest): " + "; ".join(named) + more)
    return [r for r in runs if id(r) not in gone], line


def cpu_name() -> str:
    """The CPU's model name, for the machine line of a timing table."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def read_json(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def cli(args_class, **tyro_kwargs):
    """A harness tool's flags, parsed as the scripts' are: tyro's usage errors in one line (run_utils.cli, imported
    only here: it brings torch, which the harness's own work does not need)."""
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    import run_utils

    return run_utils.cli(args_class, **tyro_kwargs)


@functools.cache
def t_quantile(level: float, df: int) -> float:
    """The t with P(|T| < t) = level for Student's t with `df` degrees of freedom (a whole number).

    From the exact CDF for whole df (Abramowitz and Stegun 26.7.3-4), inverted by bisection on
    theta = atan(t / sqrt(df)): no scipy needed.
    """
    if df < 1 or not 0 < level < 1:
        raise ValueError(f"t_quantile needs df >= 1 and 0 < level < 1, not df={df}, level={level}")

    def two_sided(theta):  # P(|T| < sqrt(df) tan(theta))
        c2, term, total = math.cos(theta) ** 2, 1.0, 1.0
        if df % 2:  # odd df: 2/pi (theta + sin cos (1 + 2/3 cos^2 + 2.4/3.5 cos^4 + ...))
            for j in range(1, (df - 1) // 2):
                term *= c2 * 2 * j / (2 * j + 1)
                total += term
            return 2 / math.pi * (theta + (math.sin(theta) * math.cos(theta) * total if df > 1 else 0.0))
        for j in range(1, df // 2):  # even df: sin (1 + 1/2 cos^2 + 1.3/2.4 cos^4 + ...)
            term *= c2 * (2 * j - 1) / (2 * j)
            total += term
        return math.sin(theta) * total

    low, high = 0.0, math.pi / 2
    for _ in range(100):
        mid = (low + high) / 2
        low, high = (mid, high) if two_sided(mid) < level else (low, mid)
    return math.sqrt(df) * math.tan((low + high) / 2)


def t_interval(values, level: float = 0.95) -> tuple:
    """Student's t interval of the mean over seeds; (nan, nan) for fewer than two seeds: one seed has no interval."""
    values = np.asarray(values, dtype=float)
    n = len(values)
    if n < 2:
        return float("nan"), float("nan")
    half = t_quantile(level, n - 1) * values.std(ddof=1) / math.sqrt(n)
    return float(values.mean() - half), float(values.mean() + half)


def last_step(run_dir: str):
    """The step of a run's last evaluation (evaluations.csv's last row); None without a readable one."""
    try:
        with open(os.path.join(run_dir, "evaluations.csv")) as f:
            return int(f.read().strip().splitlines()[-1].split(",")[0])
    except (OSError, IndexError, ValueError):
        return None


def actual_score(curve: pd.DataFrame, window: int, random_steps: int = 0) -> float:
    """Mean step score over the run's last `window` steps (its whole run, if shorter), less the evaluations at or
    before the end of its random phase (`random_steps`): those score a policy that has not learnt. A run evaluated
    only there is scored by its last evaluation."""
    last = curve["global_step"].iloc[-1]
    start = max(last - window, random_steps)
    scored = curve.loc[curve["global_step"] > start, "return_mean"]
    return float(scored.mean() if len(scored) else curve["return_mean"].iloc[-1])


def long_format(runs: list) -> pd.DataFrame:
    """Every evaluation of every seed, one row each (the layout pandas and openrlbenchmark users plot from)."""
    frames = [r.curve.assign(task=r.env_id, method=r.label, seed=r.seed) for r in runs]
    if not frames:
        return pd.DataFrame(columns=LONG_COLUMNS)
    return pd.concat(frames, ignore_index=True)[LONG_COLUMNS].sort_values(
        ["task", "method", "seed", "global_step"], kind="stable", ignore_index=True)


def summarize(runs: list, window: int) -> tuple:
    """Per (task, method): seeds, Table 1's measure, actual score with std and interval; the mean curves; and
    each seed's actual score."""
    rows, curves, scores = [], [], []
    groups = {}
    for run in runs:
        groups.setdefault((run.env_id, run.label), []).append(run)
    for (env_id, label), group in sorted(groups.items()):
        group = sorted(group, key=lambda r: r.seed)
        wide = pd.concat([r.curve.set_index("global_step")["return_mean"].rename(r.seed) for r in group], axis=1)
        common = wide.dropna()  # the evaluation steps every seed reached
        mean, std = common.mean(axis=1), common.std(axis=1, ddof=0)
        actual = [actual_score(r.curve, window, r.random_steps) for r in group]
        low, high = t_interval(actual)
        rows.append({"env_id": env_id, "method": label, "algo": group[0].algo, "role": group[0].role,
                     "seeds": len(group), "final_step": int(common.index.max()) if len(common) else 0,
                     "table1": float(mean.max()) if len(common) else float("nan"),
                     "table1_step": int(mean.idxmax()) if len(common) else 0,
                     "actual_mean": float(np.mean(actual)), "actual_std": float(np.std(actual)),
                     "actual_ci_low": low, "actual_ci_high": high, "paper_table1": paper.table1(env_id, label)})
        curves += [{"env_id": env_id, "method": label, "global_step": int(s), "mean": float(m), "std": float(d)}
                   for s, m, d in zip(common.index, mean, std)]
        scores += [{"env_id": env_id, "method": label, "algo": r.algo, "role": r.role, "seed": r.seed, "actual": a}
                   for r, a in zip(group, actual)]
    return pd.DataFrame(rows), pd.DataFrame(curves), pd.DataFrame(scores)


def ratios(summary: pd.DataFrame) -> pd.DataFrame:
    """OFE/raw per algorithm and task, for Table 1's measure and the actual score, beside the paper's."""
    rows = []
    for (env_id, algo), group in summary.groupby(["env_id", "algo"]):
        ofe, raw = group[group["role"] == "ofe"], group[group["role"] == "raw"]
        if len(ofe) == 1 and len(raw) == 1:
            o, r = ofe.iloc[0], raw.iloc[0]
            rows.append({"env_id": env_id, "algo": algo, "table1_ratio": o["table1"] / r["table1"],
                         "actual_ratio": o["actual_mean"] / r["actual_mean"],
                         "paper_table1_ratio": paper.table1_ratio(env_id, algo)})
    return pd.DataFrame(rows, columns=["env_id", "algo", "table1_ratio", "actual_ratio", "paper_table1_ratio"])


RANGE_COLUMNS = ["env_id", "method", "algo", "role", "seed", "range_start", "range_end", "mean"]


def by_range(runs: list, window: int) -> pd.DataFrame:
    """Each seed's mean step score in each `window`-wide range of steps ((0, window], (window, 2 window], ...),
    less the evaluations of its random phase: where in training one method gains on the other or falls behind."""
    rows = []
    for r in runs:
        learnt = r.curve[r.curve["global_step"] > r.random_steps]
        for k, group in learnt.groupby((learnt["global_step"] - 1) // window):
            rows.append({"env_id": r.env_id, "method": r.label, "algo": r.algo, "role": r.role, "seed": r.seed,
                         "range_start": int(k) * window, "range_end": (int(k) + 1) * window,
                         "mean": float(group["return_mean"].mean())})
    return pd.DataFrame(rows, columns=RANGE_COLUMNS).sort_values(
        ["env_id", "method", "range_start", "seed"], kind="stable", ignore_index=True)


def seed_means(means: dict) -> str:
    """{1: 248.0, 3: 301.25} as '1: 248.0, 3: 301.2': which seed each mean is (one may be missing)."""
    return ", ".join(f"{int(seed)}: {fmt(mean)}" for seed, mean in means.items())


def range_ratios(ranges: pd.DataFrame) -> pd.DataFrame:
    """OFE/raw per algorithm, task and range of steps: the mean over seeds of each seed's mean in the range, where
    a task has one OFE method and one raw method of the algorithm (as ratios()), and both have seeds in the range;
    ofe_seeds and raw_seeds: {seed: its mean} (a seed that stopped early is missing from the later ranges)."""
    rows = []
    for (env_id, algo), group in ranges.groupby(["env_id", "algo"], sort=True):
        ofe, raw = group[group["role"] == "ofe"], group[group["role"] == "raw"]
        if ofe["method"].nunique() != 1 or raw["method"].nunique() != 1:
            continue
        for start in sorted(set(ofe["range_start"]) & set(raw["range_start"])):
            o, r = ofe[ofe["range_start"] == start], raw[raw["range_start"] == start]
            rows.append({"env_id": env_id, "algo": algo, "range_start": int(start),
                         "range_end": int(o["range_end"].iloc[0]), "ofe_seeds": dict(zip(o["seed"], o["mean"])),
                         "raw_seeds": dict(zip(r["seed"], r["mean"])), "ratio": o["mean"].mean() / r["mean"].mean()})
    return pd.DataFrame(rows, columns=["env_id", "algo", "range_start", "range_end", "ofe_seeds", "raw_seeds",
                                       "ratio"])


def separation(arm: pd.Series, ref: pd.Series) -> tuple:
    """From which evaluation step on the mean curve `arm` stays on one side of `ref` at every later step both
    reached (both indexed by global_step): (step, "above" or "below"); (None, "level") where they meet at the last,
    (None, "") where they share no step."""
    d = (arm - ref).dropna()
    if not len(d) or d.iloc[-1] == 0:
        return None, "level" if len(d) else ""
    side = d > 0 if d.iloc[-1] > 0 else d < 0
    other = side.index[~side.to_numpy()]
    start = side.index[0] if not len(other) else side.index[side.index > other[-1]][0]
    return int(start), "above" if d.iloc[-1] > 0 else "below"


LEAD_COLUMNS = ["env_id", "algo", "method", "against", "curve", "side", "from_step", "above", "steps"]


def leads(summary: pd.DataFrame, long: pd.DataFrame, curves: pd.DataFrame, random_steps: dict) -> pd.DataFrame:
    """Where a task has one OFE and one raw method of an algorithm: from which evaluation step the OFE method's mean
    curve, and each of its seeds' curves, stays above or below the raw method's mean curve (separation; the random
    phases left out), and at how many of the steps both reached it is above."""
    rows = []
    for (env_id, algo), group in summary.groupby(["env_id", "algo"]):
        ofe, raw = group[group["role"] == "ofe"], group[group["role"] == "raw"]
        if len(ofe) != 1 or len(raw) != 1:
            continue
        mine, theirs = ofe["method"].iloc[0], raw["method"].iloc[0]
        task = curves[curves["env_id"] == env_id].set_index("global_step")
        ref = task[task["method"] == theirs]["mean"]
        after = max(random_steps.get((env_id, mine), 0), random_steps.get((env_id, theirs), 0))
        seeds = long[(long["task"] == env_id) & (long["method"] == mine)]
        own = [("mean", task[task["method"] == mine]["mean"])]
        own += [(f"seed {s}", c.set_index("global_step")["return_mean"]) for s, c in seeds.groupby("seed")]
        for name, curve in own:
            curve = curve[curve.index > after]
            step, side = separation(curve, ref)
            d = (curve - ref).dropna()
            rows.append({"env_id": env_id, "algo": algo, "method": mine, "against": theirs, "curve": name,
                         "side": side, "from_step": step, "above": int((d > 0).sum()), "steps": len(d)})
    return pd.DataFrame(rows, columns=LEAD_COLUMNS)


ARM_COLUMNS = ["env_id", "algo", "method", "seeds", "actual_mean", "to_ofe", "ofe_side", "ofe_from", "to_raw",
               "raw_side", "raw_from"]


def arms(summary: pd.DataFrame, curves: pd.DataFrame, random_steps: dict) -> pd.DataFrame:
    """Each method that is neither its algorithm's OFE method nor its raw one (an ablation's arm, a context) against
    both, on a task that has one of each (Figure 4's reading): its actual score over theirs, and from which step its
    mean curve stays above or below theirs (separation; the random phases left out: `random_steps` per (task,
    method))."""
    rows = []
    for (env_id, algo), group in summary.groupby(["env_id", "algo"]):
        ofe, raw = group[group["role"] == "ofe"], group[group["role"] == "raw"]
        if len(ofe) != 1 or len(raw) != 1:
            continue

        def curve(method, env_id=env_id):
            return curves[(curves["env_id"] == env_id) & (curves["method"] == method)].set_index("global_step")["mean"]

        for _, arm in group[~group["role"].isin(["ofe", "raw"])].iterrows():
            row = {"env_id": env_id, "algo": algo, "method": arm["method"], "seeds": int(arm["seeds"]),
                   "actual_mean": arm["actual_mean"]}
            mine = curve(arm["method"])
            for role, ref in (("ofe", ofe.iloc[0]), ("raw", raw.iloc[0])):
                after = max(random_steps.get((env_id, arm["method"]), 0), random_steps.get((env_id, ref["method"]), 0))
                step, side = separation(mine[mine.index > after], curve(ref["method"]))
                row |= {f"to_{role}": arm["actual_mean"] / ref["actual_mean"], f"{role}_side": side,
                        f"{role}_from": step}
            rows.append(row)
    return pd.DataFrame(rows, columns=ARM_COLUMNS)


# ---------------- what explains the curves, and Figure 4's claims ----------------
# The scalars a run logs that tell curves apart (TensorBoard's tag: its name here), averaged per half of its steps
# in the run_summary.json the harness writes as a run ends and the results store keeps.
DIAGNOSTICS = {"diagnostics/heldout_aux_loss": "held-out aux loss", "diagnostics/q_eval": "mean Q",
               "diagnostics/return_eval": "discounted return", "losses/alpha": "alpha", "losses/entropy": "entropy"}
DIAGNOSTIC_COLUMNS = ["env_id", "method", "diagnostic", "seeds", "first_half", "second_half"]


def diagnostic_means(runs: list) -> tuple:
    """Per (task, method, diagnostic): over the seeds whose run_summary.json has it (a run made by hand has none),
    the mean of each seed's mean over the first and over the second half of its steps; and a line for each
    unreadable run_summary.json."""
    seeds, problems = {}, []
    for r in runs:
        path = os.path.join(r.path, "run_summary.json")
        if not os.path.exists(path):
            continue
        try:
            scalars = read_json(path)["scalars"]
            halves = {name: (float(s["first_half"]), float(s["second_half"])) for tag, name in DIAGNOSTICS.items()
                      if isinstance(s := scalars.get(tag), dict)}
        except (OSError, ValueError, KeyError, TypeError) as e:
            problems.append(f"{r.path}: run_summary.json unreadable, its diagnostics left out "
                            f"({type(e).__name__}: {e})")
            continue
        for name, pair in halves.items():
            seeds.setdefault((r.env_id, r.label, name), []).append(pair)
    rows = [{"env_id": e, "method": m, "diagnostic": d, "seeds": len(v),
             "first_half": float(np.mean([a for a, _ in v])), "second_half": float(np.mean([b for _, b in v]))}
            for (e, m, d), v in sorted(seeds.items())]
    return pd.DataFrame(rows, columns=DIAGNOSTIC_COLUMNS), problems


SERIES_COLUMNS = ["task", "method", "seed", "tag", "step", "value"]


def load_series(runs: list) -> tuple:
    """Every point of the diagnostics each run's scalars.csv holds (the results store's copy of its TensorBoard
    events' SERIES), as rows of SERIES_COLUMNS; and a line for each unreadable scalars.csv."""
    frames, problems = [], []
    for r in runs:
        path = os.path.join(r.path, "scalars.csv")
        if not os.path.exists(path):
            continue
        try:
            f = pd.read_csv(path)
            if list(f.columns) != ["tag", "step", "value"]:
                raise ValueError(f"columns {list(f.columns)}, not ['tag', 'step', 'value']")
            frames.append(f.astype({"step": int, "value": float}).assign(task=r.env_id, method=r.label, seed=r.seed))
        except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
            problems.append(f"{r.path}: scalars.csv unreadable, its curves left out ({type(e).__name__}: {e})")
    if not frames:
        return pd.DataFrame(columns=SERIES_COLUMNS), problems
    return pd.concat(frames, ignore_index=True)[SERIES_COLUMNS], problems


CLAIM_SEEDS = 3  # a claim is marked once every method it reads has this many seeds (the suites' 3)
CLAIM_COLUMNS = ["env_id", "claim", "rule", "measured", "verdict"]


def claims(summary: pd.DataFrame, scores: pd.DataFrame, curves: pd.DataFrame, diag: pd.DataFrame,
           random_steps: dict) -> pd.DataFrame:
    """Figure 4's four claims (the paper's Section 5.3, SAC on Ant) on each task where SAC's OFE and raw methods
    (full and original) ran beside at least one arm (a method named ... no-bn, no-aux, same-params or freeze-ofe):
    each by the rule stated beside it, "held" or "not held", or "open" while a method it reads has fewer than
    CLAIM_SEEDS seeds or no run."""
    rows = []
    for env_id, group in summary[summary["algo"] == "SAC"].groupby("env_id"):
        ofe, raw = group[group["role"] == "ofe"], group[group["role"] == "raw"]
        arm = {m.split()[-1]: r.rename(m) for m, r in group[group["role"] == ""].set_index("method").iterrows()}
        if len(ofe) == 1 and len(raw) == 1 and {"no-bn", "no-aux", "same-params", "freeze-ofe"} & set(arm):
            mine = lambda frame, env_id=env_id: frame[frame["env_id"] == env_id]
            rows += task_claims(ofe.iloc[0].rename(ofe.iloc[0]["method"]), raw.iloc[0].rename(raw.iloc[0]["method"]),
                                arm, mine(scores), mine(curves), mine(diag),
                                {m: s for (e, m), s in random_steps.items() if e == env_id})
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def task_claims(full: pd.Series, original: pd.Series, arm: dict, scores: pd.DataFrame, curves: pd.DataFrame,
                diag: pd.DataFrame, random_steps: dict) -> list:
    """claims()'s rows for one task: full, original and arm[name] are summary rows named by their method."""
    seed_scores = lambda m: scores[scores["method"] == m.name]["actual"]

    def band(m):  # the mean width of its curve's std band over seeds, past the random phase
        c = curves[curves["method"] == m.name]
        return float(c[c["global_step"] > random_steps.get(m.name, 0)]["std"].mean())

    def aux(m):  # its held-out aux loss over the first and the second half of its steps (None: not logged)
        d = diag[(diag["method"] == m.name) & (diag["diagnostic"] == "held-out aux loss")]
        return (None, None) if d.empty else (d["first_half"].iloc[0], d["second_half"].iloc[0])

    nobn, noaux, same, frozen = (arm.get(a) for a in ("no-bn", "no-aux", "same-params", "freeze-ofe"))

    def spread():
        return f"{fmt(band(nobn))} against {fmt(band(full))}", band(nobn) > band(full)

    def much_lower():
        best, lowest = seed_scores(noaux).max(), seed_scores(full).min()
        return (f"best seed {fmt(best)} against full's lowest {fmt(lowest)}; "
                f"{fmt(noaux['actual_mean'] / full['actual_mean'], 2)} of full's mean"), best < lowest

    def between():
        return (f"{fmt(same['actual_mean'])} against {fmt(original['actual_mean'])} and {fmt(full['actual_mean'])}",
                original["actual_mean"] < same["actual_mean"] < full["actual_mean"])

    def degrades():
        (first, second), (full_first, full_second) = aux(frozen), aux(full)
        loss = "not logged" if first is None else f"{fmt(first, 3)} -> {fmt(second, 3)}" + (
            f" (full's {fmt(full_first, 3)} -> {fmt(full_second, 3)})" if full_first is not None else "")
        return (f"{fmt(frozen['actual_mean'])} against {fmt(full['actual_mean'])}; held-out aux loss {loss}",
                first is not None and frozen["actual_mean"] < full["actual_mean"] and second > first)

    rules = [
        ("no-bn has the larger spread", "its curve's std over seeds, averaged over the evaluations after the random "
         "phase, above full's", [nobn, full], spread),
        ("no-aux scores much lower", "every no-aux seed's actual score below every full seed's", [noaux, full],
         much_lower),
        ("same-params beats original but not full", "its mean actual score above original's and below full's",
         [same, original, full], between),
        ("freeze-ofe falls behind as its prediction degrades", "its mean actual score below full's, and its held-out "
         "aux loss higher over the second half of the steps than over the first (means over seeds)", [frozen, full],
         degrades)]
    rows = []
    for claim, rule, needs, measure in rules:
        row = {"env_id": full["env_id"], "claim": claim, "rule": rule, "measured": "no run", "verdict": "open"}
        if all(m is not None for m in needs):
            row["measured"], held = measure()
            short = [f"{m.name} n={m['seeds']}" for m in needs if m["seeds"] < CLAIM_SEEDS]
            row["verdict"] = f"open ({', '.join(short)})" if short else "held" if held else "not held"
        rows.append(row)
    return rows


# ---------------- across tasks: Agarwal et al., "Deep RL at the edge of the statistical precipice" ----------------
def iqm(x):
    """Interquartile mean along the last axis: the mean of the middle half, int(n/4) values cut from each end
    (scipy's trim_mean(x, 0.25), as rliable computes it)."""
    x = np.sort(np.asarray(x, dtype=float), axis=-1)
    n = x.shape[-1]
    cut = int(0.25 * n)
    return x[..., cut:n - cut].mean(axis=-1)


def stratified_resamples(strata: list, reps: int, rng) -> list:
    """Each stratum (one task's runs) resampled with replacement within itself: a (reps, n) array per stratum."""
    return [s[rng.integers(0, len(s), (reps, len(s)))] for s in map(np.asarray, strata)]


def improvement(x: list, y: list) -> float:
    """P(X > Y): over tasks, the mean probability that a run of X beats a run of Y on it (ties count half)."""
    return float(np.mean([((a[:, None] > b[None]) + 0.5 * (a[:, None] == b[None])).mean()
                          for a, b in zip(map(np.asarray, x), map(np.asarray, y))]))


def percentile_interval(samples, level: float = 0.95) -> tuple:
    return float(np.quantile(samples, (1 - level) / 2)), float(np.quantile(samples, (1 + level) / 2))


def iqm_interval(strata: list, reps: int = 5000, seed: int = 0) -> tuple:
    """Stratified-bootstrap percentile interval of the IQM of all runs; (nan, nan) if a task has one run only."""
    if min(map(len, strata)) < 2:
        return float("nan"), float("nan")
    samples = iqm(np.concatenate(stratified_resamples(strata, reps, np.random.default_rng(seed)), axis=1))
    return percentile_interval(samples)


def improvement_interval(x: list, y: list, reps: int = 5000, seed: int = 0) -> tuple:
    """Stratified-bootstrap percentile interval of P(X > Y), X's and Y's runs resampled independently per task."""
    if min(map(len, x + y)) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    xs, ys = stratified_resamples(x, reps, rng), stratified_resamples(y, reps, rng)
    per_task = [((a[:, :, None] > b[:, None]) + 0.5 * (a[:, :, None] == b[:, None])).mean(axis=(1, 2))
                for a, b in zip(xs, ys)]
    return percentile_interval(np.mean(per_task, axis=0))


def normalisers(summary: pd.DataFrame) -> pd.DataFrame:
    """Per (task, algorithm): the score that counts as 1.0, and where it comes from.

    The paper's Table 1 score of the algorithm's raw method (SAC, TD3 or PPO) on the task; for a task the
    paper did not run, the mean actual score of our own raw method there, if positive; else none (the task
    is left out of that algorithm's IQM and profile).
    """
    rows = []
    for (env_id, algo), group in summary.groupby(["env_id", "algo"]):
        value, source = paper.table1(env_id, algo), f"paper's Table 1 {algo}"
        if value is None:
            raw = group[group["role"] == "raw"]
            value = float(raw["actual_mean"].iloc[0]) if len(raw) and raw["actual_mean"].iloc[0] > 0 else None
            source = f"our {algo} (no paper value)" if value else f"none: no paper value and no positive {algo} run"
        rows.append({"env_id": env_id, "algo": algo, "normaliser": value, "source": source})
    return pd.DataFrame(rows, columns=["env_id", "algo", "normaliser", "source"])


def aggregates(scores: pd.DataFrame, summary: pd.DataFrame) -> tuple:
    """IQM of normalised actual scores per method, P(OFE > raw) per algorithm (both with stratified-bootstrap
    intervals, one stratum per task), and the normalised per-seed scores."""
    norm = normalisers(summary)
    scored = scores.merge(norm, on=["env_id", "algo"], how="left")
    scored["normalised"] = scored["actual"] / scored["normaliser"]
    rows = []
    for method, group in scored.dropna(subset=["normalised"]).groupby("method", sort=False):
        strata = [g["normalised"].to_numpy() for _, g in group.groupby("env_id")]
        low, high = iqm_interval(strata)
        rows.append({"measure": "IQM", "method": method, "against": "", "algo": group["algo"].iloc[0],
                     "tasks": len(strata), "runs": len(group), "value": float(iqm(group["normalised"].to_numpy())),
                     "ci_low": low, "ci_high": high})
    for algo, group in scores.groupby("algo"):
        ofe, raw = group[group["role"] == "ofe"], group[group["role"] == "raw"]
        tasks = sorted(set(ofe["env_id"]) & set(raw["env_id"]))
        if not tasks:
            continue
        # Raw scores: a positive per-task scale changes no comparison within a task.
        x = [ofe.loc[ofe["env_id"] == t, "actual"].to_numpy() for t in tasks]
        y = [raw.loc[raw["env_id"] == t, "actual"].to_numpy() for t in tasks]
        low, high = improvement_interval(x, y)
        rows.append({"measure": "P(OFE > raw)", "method": ofe["method"].iloc[0], "against": raw["method"].iloc[0],
                     "algo": algo, "tasks": len(tasks), "runs": sum(map(len, x + y)), "value": improvement(x, y),
                     "ci_low": low, "ci_high": high})
    columns = ["measure", "method", "against", "algo", "tasks", "runs", "value", "ci_low", "ci_high"]
    return pd.DataFrame(rows, columns=columns), norm, scored


def performance_profile(scored: pd.DataFrame, points: int = 101, reps: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per method, the fraction of runs whose normalised score exceeds tau (each task weighted alike), with a
    stratified-bootstrap 95% band where every task has two runs or more."""
    scored = scored.dropna(subset=["normalised"])
    if scored.empty:
        return pd.DataFrame(columns=["method", "tau", "fraction", "low", "high"])
    top = float(scored["normalised"].max())  # the data's range: short runs' scores are a small fraction of 1.0
    taus = np.linspace(min(0.0, float(scored["normalised"].min())), 1.05 * top if top > 0 else 1.0, points)
    frames = []
    for method, group in scored.groupby("method", sort=False):
        strata = [g["normalised"].to_numpy() for _, g in group.groupby("env_id")]
        fraction = np.mean([(s[:, None] > taus).mean(axis=0) for s in strata], axis=0)
        low = high = np.full(points, np.nan)
        if min(map(len, strata)) >= 2:
            samples = stratified_resamples(strata, reps, np.random.default_rng(seed))
            boot = np.mean([(s[:, :, None] > taus).mean(axis=1) for s in samples], axis=0)  # (reps, points)
            low, high = np.quantile(boot, 0.025, axis=0), np.quantile(boot, 0.975, axis=0)
        frames.append(pd.DataFrame({"method": method, "tau": taus, "fraction": fraction, "low": low, "high": high}))
    return pd.concat(frames, ignore_index=True)


def fmt(x, digits=1):
    return "" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{digits}f}"


def interval_text(low, high, n, digits=1, what="", why="") -> str:
    """An interval with its n beside it; where there is none (one seed), that says so instead of a width of 0."""
    if low is None or np.isnan(low):
        return f"n={n}{what}, no interval{why}"
    return f"[{fmt(low, digits)}, {fmt(high, digits)}], n={n}{what}"


def side_text(side: str, step) -> str:
    """A separation as the report reads it: "above from 120,000", "level at the last step", "no step in common"."""
    if pd.notna(step):
        return f"{side} from {int(step):,}"
    return "level at the last step" if side == "level" else "no step in common"


def markdown(summary: pd.DataFrame, ratio: pd.DataFrame, agg: pd.DataFrame, norm: pd.DataFrame, window: int,
             problems: list, title: str, by_steps: pd.DataFrame, arm: pd.DataFrame | None = None,
             diag: pd.DataFrame | None = None, claim: pd.DataFrame | None = None,
             lead: pd.DataFrame | None = None) -> str:
    lines = [f"# {title}", "",
             f"Actual score: each seed's mean step score over its last {window:,} steps (less any evaluation at or "
             "before its --learning-starts: the random phase), mean ± std over seeds, "
             "with a 95% Student's t interval of the mean (n seeds, n - 1 degrees of freedom; one seed has none). "
             "Table 1: the highest mean-over-seeds step score, at the step given. The paper's values are its "
             "Table 1 (v2 tasks, 5 seeds, 1M steps).", "",
             "| task | method | seeds | steps | Table 1 measure (step) | paper | actual score | 95% interval |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for _, r in summary.iterrows():
        actual = fmt(r.actual_mean) + (f" ± {fmt(r.actual_std)}" if r.seeds > 1 else "")
        lines.append(f"| {r.env_id} | {r.method} | {r.seeds} | {r.final_step:,} | {fmt(r.table1)} "
                     f"({r.table1_step:,}) | {fmt(r.paper_table1)} | {actual} | "
                     f"{interval_text(r.actual_ci_low, r.actual_ci_high, r.seeds)} |")
    if len(ratio):
        lines += ["", "OFE / raw, per algorithm:", "",
                  "| task | algorithm | Table 1 measure | actual score | paper (Table 1) |",
                  "| --- | --- | ---: | ---: | ---: |"]
        lines += [f"| {r.env_id} | {r.algo} | {fmt(r.table1_ratio, 2)} | {fmt(r.actual_ratio, 2)} | "
                  f"{fmt(r.paper_table1_ratio, 2)} |" for _, r in ratio.iterrows()]
    if len(by_steps):
        lines += ["", f"OFE / raw by steps: each seed's mean step score in each {window:,}-step range (the random "
                  "phase left out), as seed: mean; the ratio divides the means over seeds.", "",
                  "| task | algorithm | steps | OFE seeds | raw seeds | OFE / raw |",
                  "| --- | --- | --- | --- | --- | ---: |"]
        lines += [f"| {r.env_id} | {r.algo} | {r.range_start:,}-{r.range_end:,} | "
                  f"{seed_means(r.ofe_seeds)} | {seed_means(r.raw_seeds)} | "
                  f"{fmt(r.ratio, 2)} |" for _, r in by_steps.iterrows()]
    if lead is not None and len(lead):
        lines += ["", "The OFE method against its raw method's mean curve: from which evaluation step its mean curve, "
                  "and each of its seeds, stays above or below it to the last step both reached, and at how many of "
                  "the evaluation steps both reached it is above (random phases left out).", "",
                  "| task | methods | OFE curve | against the raw mean | above it at |",
                  "| --- | --- | --- | --- | --- |"]
        lines += [f"| {r.env_id} | {r.method} against {r.against} | {r.curve} | {side_text(r.side, r.from_step)} | "
                  f"{r.above} of {r.steps} steps |" for _, r in lead.iterrows()]
    if arm is not None and len(arm):
        lines += ["", "Arms against their algorithm's OFE and raw methods (Figure 4): each arm's actual score over "
                  "theirs, and from which evaluation step its mean curve stays above or below theirs to the last "
                  "step both reached (random phases left out).", "",
                  "| task | method | seeds | actual score | / OFE | against OFE | / raw | against raw |",
                  "| --- | --- | ---: | ---: | ---: | --- | ---: | --- |"]
        lines += [f"| {r.env_id} | {r.method} | {r.seeds} | {fmt(r.actual_mean)} | {fmt(r.to_ofe, 2)} | "
                  f"{side_text(r.ofe_side, r.ofe_from)} | {fmt(r.to_raw, 2)} | {side_text(r.raw_side, r.raw_from)} |"
                  for _, r in arm.iterrows()]
    if claim is not None and len(claim):
        lines += ["", f"The paper's claims of its ablation (Figure 4), each by the rule beside it; open while a method "
                  f"it reads has fewer than {CLAIM_SEEDS} seeds.", "",
                  "| task | claim | rule | measured | verdict |", "| --- | --- | --- | --- | --- |"]
        lines += [f"| {r.env_id} | {r.claim} | {r.rule} | {r.measured} | {r.verdict} |" for _, r in claim.iterrows()]
    if diag is not None and len(diag):
        wide = diag.pivot_table(index=["env_id", "method"], columns="diagnostic", values=["first_half", "second_half"],
                                aggfunc="first")
        n = diag.groupby(["env_id", "method"])["seeds"].max()
        cell = lambda key, name, half, digits: fmt(wide[(half, name)].get(key, np.nan), digits) \
            if (half, name) in wide.columns else ""
        lines += ["", "What explains the curves (each run's run_summary.json: a scalar's mean over the first and the "
                  "second half of the run's steps, then the mean over seeds): the auxiliary loss on each evaluation's "
                  "episodes, which no update has seen; the critics' mean Q on the evaluated state-action pairs beside "
                  "the discounted return that followed; the temperature alpha and the policy's entropy. Point by "
                  "point, where the runs' scalars.csv are at hand: diagnostics.png.", "",
                  "| task | method | seeds | held-out aux loss, 1st half -> 2nd | mean Q, 2nd half | discounted "
                  "return, 2nd half | alpha, 2nd half | entropy, 2nd half |",
                  "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: |"]
        for key in wide.index:
            aux = cell(key, "held-out aux loss", "first_half", 3)
            aux = f"{aux} -> {cell(key, 'held-out aux loss', 'second_half', 3)}" if aux else ""
            lines.append(f"| {key[0]} | {key[1]} | {n[key]} | {aux} | {cell(key, 'mean Q', 'second_half', 1)} | "
                         f"{cell(key, 'discounted return', 'second_half', 1)} | "
                         f"{cell(key, 'alpha', 'second_half', 3)} | {cell(key, 'entropy', 'second_half', 2)} |")
    lines += ["", "## Across tasks (Agarwal et al., NeurIPS 2021)", "",
              "Normalised score: a seed's actual score divided by the paper's Table 1 score of its algorithm's raw "
              "method (SAC, TD3 or PPO) on that task, so 1.0 is what the paper's raw method reached within 1M steps; "
              "where the paper has no value for a task, our own raw method's mean actual score there (listed below). "
              "IQM: the mean of the middle half of a method's normalised scores over all its (task, seed) runs. "
              "P(OFE > raw): the probability that a seed of the OFE method scores above a seed of the raw method on "
              "the same task (ties count half), averaged over the tasks both ran; it compares unnormalised scores, "
              "which a per-task scale does not change. Intervals: 95% stratified bootstrap (runs resampled within "
              "each task, 5,000 times, percentile), as rliable computes them; like any bootstrap over a few seeds "
              "they are too narrow at 3 to 5 seeds per task, and absent where a task has one seed. IQMs of methods "
              "run on different tasks are not comparable. Performance profile: profile.png (profile.csv).", "",
              "| task | algorithm | 1.0 is | score |", "| --- | --- | --- | ---: |"]
    lines += [f"| {r.env_id} | {r.algo} | {r.source} | {fmt(r.normaliser)} |" for _, r in norm.iterrows()]
    iqms, pairs = agg[agg["measure"] == "IQM"], agg[agg["measure"] != "IQM"]
    if len(iqms):
        lines += ["", "| method | tasks | IQM of normalised scores | 95% interval |", "| --- | ---: | ---: | --- |"]
        lines += [f"| {r.method} | {r.tasks} | {fmt(r.value, 3)} | "
                  f"{interval_text(r.ci_low, r.ci_high, r.runs, 3, ' runs', ' (a task with one seed)')} |"
                  for _, r in iqms.iterrows()]
    if len(pairs):
        lines += ["", "| algorithm | P(OFE > raw) | 95% interval | tasks |", "| --- | ---: | --- | ---: |"]
        lines += [f"| {r.method} > {r.against} | {fmt(r.value, 2)} | "
                  f"{interval_text(r.ci_low, r.ci_high, r.runs, 2, ' runs', ' (a task with one seed)')} | {r.tasks} |"
                  for _, r in pairs.iterrows()]
    else:
        lines += ["", "P(OFE > raw): no task has both an OFE method and its raw method."]
    if problems:
        lines += ["", "Skipped:", ""] + [f"- {p}" for p in problems]
    return "\n".join(lines) + "\n"


def pyplot():
    """matplotlib's pyplot on a backend that needs no display (imported only when a plot is drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def method_colors(methods) -> dict:
    """One colour per method for every panel and plot of a report: the suites' order first, then by name."""
    known = [m.label for m in suites.METHODS.values()]
    ordered = sorted(set(methods), key=lambda m: (known.index(m), "") if m in known else (len(known), m))
    cmap = pyplot().get_cmap("tab10" if len(ordered) <= 10 else "tab20")
    return {m: cmap(i % cmap.N) for i, m in enumerate(ordered)}


def context_style(env_id: str, method: str) -> str:
    """A method that reads another observation than the paper's for its task (Ant-v4's default 27-d beside the
    111-d with contact forces, issue 57) is context, not an arm: dashed, as Figure 4's reader needs to tell it."""
    other_obs = {m.label for m in suites.METHODS.values() if not m.task_flags}
    return "--" if env_id in suites.ENV_FLAGS and method in other_obs else "-"


def plot_curves(path: str, curves: pd.DataFrame, seeds: pd.DataFrame | None = None) -> dict:
    """Step-score curves per task, mean over seeds with the std shaded (the paper's Figure 2), and each seed's own
    curve as a thin line (`seeds`: long_format's rows; at 3 seeds a mean can hide one seed that carries it), context
    methods dashed; returns each panel's colour per method."""
    plt = pyplot()
    colors = method_colors(curves["method"])
    envs = list(dict.fromkeys(curves["env_id"]))
    cols = min(3, len(envs))
    rows = -(-len(envs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    drawn = {}
    for ax, env_id in zip(axes.flat, envs):
        for method, c in curves[curves["env_id"] == env_id].groupby("method", sort=False):
            style = context_style(env_id, method)
            ax.plot(c["global_step"], c["mean"], label=method, color=colors[method], linestyle=style)
            ax.fill_between(c["global_step"], c["mean"] - c["std"], c["mean"] + c["std"], alpha=0.2,
                            color=colors[method])
            own = seeds[(seeds["task"] == env_id) & (seeds["method"] == method)] if seeds is not None else seeds
            for _, seed in (own.groupby("seed") if own is not None else ()):
                ax.plot(seed["global_step"], seed["return_mean"], color=colors[method], linewidth=0.7, alpha=0.45,
                        linestyle=style, label="_seed")  # "_": left out of the legend
        drawn[env_id] = {line.get_label(): line.get_color() for line in ax.get_lines() if line.get_label() != "_seed"}
        ax.set_title(env_id)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("step score")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    fig.tight_layout()
    save(fig, path)
    return drawn


PANELS = (("held-out aux loss", ("diagnostics/heldout_aux_loss",)),
          ("mean Q (solid), discounted return (dotted)", ("diagnostics/q_eval", "diagnostics/return_eval")),
          ("alpha", ("losses/alpha",)))


def plot_diagnostics(path: str, series: pd.DataFrame, colors: dict):
    """What tells the curves apart, per task a row: the held-out auxiliary loss, the critics' mean Q beside the
    discounted return that followed, and alpha (log scale), each seed a line in its method's colour."""
    plt = pyplot()
    envs = list(dict.fromkeys(series["task"]))
    fig, axes = plt.subplots(len(envs), len(PANELS), figsize=(5 * len(PANELS), 3.4 * len(envs)), squeeze=False)
    for row, env_id in zip(axes, envs):
        mine = series[series["task"] == env_id]
        for ax, (title, tags) in zip(row, PANELS):
            for (method, seed), s in mine[mine["tag"].isin(tags)].groupby(["method", "seed"], sort=False):
                for tag, style in zip(tags, ("-", ":")):
                    t = s[s["tag"] == tag]
                    ax.plot(t["step"], t["value"], color=colors[method], linestyle=style, linewidth=0.9,
                            label=method if seed == mine[mine["method"] == method]["seed"].min() and style == "-"
                            else "_seed")
            if title == "alpha" and len(mine[mine["tag"].isin(tags)]):
                ax.set_yscale("log")
            ax.set_title(f"{env_id}: {title}", fontsize=9)
            ax.set_xlabel("environment steps")
            if ax.get_lines():
                ax.legend(fontsize=7)
            else:  # e.g. the held-out aux loss where no run with an OFENet has its scalars.csv
                ax.text(0.5, 0.5, "no run has these points", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    save(fig, path)


def plot_bars(path: str, summary: pd.DataFrame, title: str):
    """Actual score per method with its std (the paper's Figures 4 and 5)."""
    plt = pyplot()
    colors = method_colors(summary["method"])
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(summary)), 3.8))
    ax.bar(range(len(summary)), summary["actual_mean"], yerr=summary["actual_std"], capsize=3,
           color=[colors[m] for m in summary["method"]])
    ax.set_xticks(range(len(summary)), [f"{m}\n{e}" for m, e in zip(summary["method"], summary["env_id"])], fontsize=8)
    ax.set_ylabel("actual score")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save(fig, path)


def plot_profile(path: str, profile: pd.DataFrame, colors: dict):
    """Performance profile (Agarwal et al.'s Figure 5 style): the fraction of runs above each normalised score."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for method, p in profile.groupby("method", sort=False):
        ax.plot(p["tau"], p["fraction"], label=method, color=colors[method])
        if p["low"].notna().all():
            ax.fill_between(p["tau"], p["low"], p["high"], alpha=0.2, color=colors[method])
    if profile["tau"].max() >= 1.0:
        ax.axvline(1.0, color="grey", linewidth=0.8, linestyle=":")
    ax.set_xlabel("normalised score τ (1.0: the paper's raw method)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)


def save(fig, path: str):
    fig.savefig(path + ".tmp.png", dpi=110)
    os.replace(path + ".tmp.png", path)
    pyplot().close(fig)


def exit_on_a_closed_pipe():
    """A listing piped into `head`: what it printed is what was asked for; exit 1 without the traceback the
    interpreter's own last flush would print."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    sys.exit(1)


def atomic_text(path: str, text: str):
    with open(path + ".tmp", "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(path + ".tmp", path)


def report(results_dir: str, window: int = 100_000, bars: bool = False, title: str = "",
           output_dir: str | None = None, also: tuple = ()) -> dict:
    """Write report.md, report.csv, ratios.csv, ranges.csv, arms.csv, leads.csv, diagnostics.csv, claims.csv,
    curves.csv, scores.csv, evaluations_long.csv, aggregates.csv, profile.csv and plots into output_dir (None:
    results_dir, as the harness keeps a suite's report at its folder's top), of the runs under results_dir and under
    each folder of `also` (another suite's runs that this one borrows); returns what it found."""
    runs, problems = load_runs(results_dir)
    for folder in also:
        more, more_problems = load_runs(folder)
        runs, problems = runs + more, problems + more_problems
    runs, repeated = one_run_per_seed(runs, results_dir)
    problems += [repeated] if repeated else []
    diag, unreadable_summaries = diagnostic_means(runs)
    series, unreadable_series = load_series(runs)
    problems += unreadable_summaries + unreadable_series
    for p in problems:
        print(f"report: {p}", file=sys.stderr)
    if not runs:
        print(f"report: no readable runs under {results_dir}", file=sys.stderr)
        return {"runs": 0, "problems": problems}
    summary, curves, scores = summarize(runs, window)
    ratio = ratios(summary)
    ranges = by_range(runs, window)
    by_steps = range_ratios(ranges)
    random_steps = {(r.env_id, r.label): r.random_steps for r in runs}
    arm = arms(summary, curves, random_steps)
    long = long_format(runs)
    lead = leads(summary, long, curves, random_steps)
    claim = claims(summary, scores, curves, diag, random_steps)
    agg, norm, scored = aggregates(scores, summary)
    profile = performance_profile(scored)
    title = title or f"Results in {results_dir}"

    os.makedirs(output_dir or results_dir, exist_ok=True)

    def out(name):
        return os.path.join(output_dir or results_dir, name)

    atomic_text(out("report.md"), markdown(summary, ratio, agg, norm, window, problems, title, by_steps, arm, diag,
                                           claim, lead))
    atomic_text(out("report.csv"), summary.to_csv(index=False))
    atomic_text(out("ratios.csv"), ratio.to_csv(index=False))
    atomic_text(out("ranges.csv"), ranges.to_csv(index=False))
    atomic_text(out("arms.csv"), arm.to_csv(index=False))
    atomic_text(out("leads.csv"), lead.to_csv(index=False))
    atomic_text(out("diagnostics.csv"), diag.to_csv(index=False))
    atomic_text(out("claims.csv"), claim.to_csv(index=False))
    atomic_text(out("curves.csv"), curves.to_csv(index=False))
    atomic_text(out("scores.csv"), scored.to_csv(index=False))
    atomic_text(out("evaluations_long.csv"), long.to_csv(index=False))
    atomic_text(out("aggregates.csv"), agg.to_csv(index=False))
    atomic_text(out("profile.csv"), profile.to_csv(index=False))
    plot_curves(out("curves.png"), curves, long)
    if len(profile):
        plot_profile(out("profile.png"), profile, method_colors(summary["method"]))
    if len(series):
        plot_diagnostics(out("diagnostics.png"), series, method_colors(summary["method"]))
    elif os.path.exists(out("diagnostics.png")):  # an earlier report's, of runs no longer there
        os.remove(out("diagnostics.png"))
    if bars:
        plot_bars(out("scores.png"), summary, title)
    print(f"report: {len(runs)} runs -> {out('report.md')}")
    return {"runs": len(runs), "problems": problems, "summary": summary, "ratios": ratio, "aggregates": agg,
            "normalisers": norm, "scores": scored, "profile": profile, "ranges": ranges,
            "range_ratios": by_steps, "arms": arm, "leads": lead, "diagnostics": diag, "claims": claim}


@dataclass
class Args:
    results_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RESULTS_DIR")]
    """a folder of runs (searched recursively for evaluations.csv)"""
    window: int = 100_000
    """steps of the actual score: each seed's mean step score over its last `window` steps"""
    bars: bool = False
    """also a bar chart of actual scores (scores.png)"""
    title: str = ""
    """the report's title (empty: the folder's name)"""
    output_dir: str | None = None
    """where the report's files go (None: RESULTS_DIR/report, a folder of its own beside the runs)"""
    also: tuple[str, ...] = ()
    """more folders of runs reported with RESULTS_DIR's, e.g. another suite's task folder whose runs this suite
    borrows (benchmark/results/medium/Ant-v4 beside medium-ablation)"""
    docs: bool = False
    """also write what a results page shows (report.md, curves.png, evaluations_long.csv: the per-seed CSV) into
    docs/results/<RESULTS_DIR's folder name>/, where the suite's page (README.md there) links them"""


# What a suite's results page shows of its report, copied into docs/results/<suite>/ (--docs): one scheme for all
DOCS_FILES = ("report.md", "curves.png", "evaluations_long.csv")
DOCS_IF_MADE = ("diagnostics.png",)  # drawn where the runs' scalars.csv are at hand
DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "results")


def publish(output_dir: str, suite: str) -> tuple:
    """Copy the report's DOCS_FILES (and those of DOCS_IF_MADE it drew) from output_dir into docs/results/<suite>/
    (each replaced whole); its folder and the names copied."""
    import run_utils

    folder = os.path.join(DOCS, suite)
    os.makedirs(folder, exist_ok=True)
    names = DOCS_FILES + tuple(n for n in DOCS_IF_MADE if os.path.exists(os.path.join(output_dir, n)))
    for name in names:
        with open(os.path.join(output_dir, name), "rb") as f:
            data = f.read()
        run_utils.atomic_write(os.path.join(folder, name), lambda out: out.write(data))  # noqa: B023 (called here)
    return folder, names


def main(args: Args) -> int:
    for folder in (args.results_dir, *args.also):
        if not os.path.isdir(folder):
            raise SystemExit(f"report.py: error: no such folder: {folder}")
    if args.window < 1:
        raise SystemExit("report.py: error: --window must be positive")
    output_dir = args.output_dir or os.path.join(args.results_dir, "report")
    existing = os.path.abspath(output_dir)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise SystemExit(f"report.py: error: --output-dir {output_dir}: {existing} is a file")
    if not report(args.results_dir, args.window, args.bars, args.title, output_dir, args.also)["runs"]:
        return 1
    if args.docs:
        folder, names = publish(output_dir, os.path.basename(os.path.abspath(args.results_dir)))
        print(f"report: {', '.join(names)} -> {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main(cli(Args, description=__doc__.split("\n\n")[0])))
