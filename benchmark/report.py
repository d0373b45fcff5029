"""Seeds -> the paper's measures, tables and plots, for any folder of runs.

    python benchmark/report.py benchmark/results/quick             # also run at the end of run.py
    python benchmark/report.py runs/ --window 50000                # runs made by hand with --output-dir

For each (task, method): the step-score curve (mean and std over seeds at the evaluation steps all
seeds reached); the actual score (each seed's mean step score over its last `window` steps, then the
mean over seeds, with a 95% bootstrap interval over seeds); and Table 1's measure (the highest, over
evaluation steps, of the mean step score across seeds). A missing or corrupt evaluations.csv is
reported and skipped, never fatal.
"""

import json
import os
import sys
from dataclasses import dataclass

import numpy as np
import pandas as pd

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import paper  # noqa: E402

COLUMNS = ("global_step", "return_mean", "return_std", "length_mean", "aux_loss", "sps", "wall_time_s")


@dataclass
class Run:
    path: str
    env_id: str
    label: str  # the method's name in tables
    algo: str  # SAC, TD3 or PPO
    role: str  # "ofe", "raw" or ""
    seed: int
    curve: pd.DataFrame  # global_step, return_mean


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
    arch = [f"{k}={args[k]}" for k, default in (("ofe_layers", 6), ("ofe_units", 240), ("ofe_activation", "swish"),
                                                 ("ofe_block", "densenet")) if args.get(k, default) != default]
    suffix = " ".join(ablation + arch)
    return f"{algo} (OFE)" + (f" {suffix}" if suffix else ""), algo, "" if suffix else "ofe"


def load_runs(results_dir: str) -> tuple:
    """Every run under results_dir with a readable evaluations.csv, and a line for each one that has none."""
    runs, problems = [], []
    for root, dirs, files in os.walk(results_dir):
        dirs.sort()
        if "evaluations.csv" not in files:
            if "config.json" in files or "run.json" in files:
                problems.append(f"{root}: no evaluations.csv (the run has not evaluated yet, or it was deleted)")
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
            if curve.empty or curve["return_mean"].isna().any() or not curve["global_step"].is_monotonic_increasing:
                raise ValueError("no evaluation, a missing value, or steps out of order")
        except (OSError, ValueError, KeyError, TypeError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
            problems.append(f"{root}: skipped, unreadable ({type(e).__name__}: {e})")
            continue
        runs.append(Run(root, env_id, label, algo, role, int(seed), curve))
    return runs, problems


def read_json(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def bootstrap_ci(values, resamples: int = 10_000, level: float = 0.95, seed: int = 0) -> tuple:
    """Percentile bootstrap interval of the mean over seeds."""
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        return float(values.mean()), float(values.mean())
    means = np.random.default_rng(seed).choice(values, (resamples, len(values))).mean(1)
    return float(np.quantile(means, (1 - level) / 2)), float(np.quantile(means, (1 + level) / 2))


def actual_score(curve: pd.DataFrame, window: int) -> float:
    """Mean step score over the run's last `window` steps (its whole run, if shorter)."""
    last = curve["global_step"].iloc[-1]
    return float(curve.loc[curve["global_step"] > last - window, "return_mean"].mean())


def summarize(runs: list, window: int) -> tuple:
    """Per (task, method): seeds, Table 1's measure, actual score with std and interval; and the mean curves."""
    rows, curves = [], []
    groups = {}
    for run in runs:
        groups.setdefault((run.env_id, run.label), []).append(run)
    for (env_id, label), group in sorted(groups.items()):
        group = sorted(group, key=lambda r: r.seed)
        wide = pd.concat([r.curve.set_index("global_step")["return_mean"].rename(r.seed) for r in group], axis=1)
        common = wide.dropna()  # the evaluation steps every seed reached
        mean, std = common.mean(1), common.std(1, ddof=0)
        actual = [actual_score(r.curve, window) for r in group]
        low, high = bootstrap_ci(actual)
        rows.append({"env_id": env_id, "method": label, "algo": group[0].algo, "role": group[0].role,
                     "seeds": len(group), "final_step": int(common.index.max()) if len(common) else 0,
                     "table1": float(mean.max()) if len(common) else float("nan"),
                     "table1_step": int(mean.idxmax()) if len(common) else 0,
                     "actual_mean": float(np.mean(actual)), "actual_std": float(np.std(actual)),
                     "actual_ci_low": low, "actual_ci_high": high, "paper_table1": paper.table1(env_id, label)})
        curves += [{"env_id": env_id, "method": label, "global_step": int(s), "mean": float(m), "std": float(d)}
                   for s, m, d in zip(common.index, mean, std)]
    return pd.DataFrame(rows), pd.DataFrame(curves)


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


def fmt(x, digits=1):
    return "" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{digits}f}"


def markdown(summary: pd.DataFrame, ratio: pd.DataFrame, window: int, problems: list, title: str) -> str:
    lines = [f"# {title}", "",
             f"Actual score: each seed's mean step score over its last {window:,} steps, mean ± std over seeds, "
             "with a 95% bootstrap interval over seeds. Table 1: the highest mean-over-seeds step score, at the "
             "step given. The paper's values are its Table 1 (v2 tasks, 5 seeds, 1M steps).", "",
             "| task | method | seeds | steps | Table 1 measure (step) | paper | actual score | 95% interval |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for _, r in summary.iterrows():
        lines.append(f"| {r.env_id} | {r.method} | {r.seeds} | {r.final_step:,} | {fmt(r.table1)} "
                     f"({r.table1_step:,}) | {fmt(r.paper_table1)} | {fmt(r.actual_mean)} ± {fmt(r.actual_std)} | "
                     f"[{fmt(r.actual_ci_low)}, {fmt(r.actual_ci_high)}] |")
    if len(ratio):
        lines += ["", "OFE / raw, per algorithm:", "",
                  "| task | algorithm | Table 1 measure | actual score | paper (Table 1) |",
                  "| --- | --- | ---: | ---: | ---: |"]
        lines += [f"| {r.env_id} | {r.algo} | {fmt(r.table1_ratio, 2)} | {fmt(r.actual_ratio, 2)} | "
                  f"{fmt(r.paper_table1_ratio, 2)} |" for _, r in ratio.iterrows()]
    if problems:
        lines += ["", "Skipped:", ""] + [f"- {p}" for p in problems]
    return "\n".join(lines) + "\n"


def pyplot():
    """matplotlib's pyplot on a backend that needs no display (imported only when a plot is drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(path: str, curves: pd.DataFrame):
    """Step-score curves per task, mean over seeds with the std shaded (the paper's Figure 2)."""
    plt = pyplot()
    envs = list(dict.fromkeys(curves["env_id"]))
    cols = min(3, len(envs))
    rows = -(-len(envs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    for ax, env_id in zip(axes.flat, envs):
        for method, c in curves[curves["env_id"] == env_id].groupby("method", sort=False):
            ax.plot(c["global_step"], c["mean"], label=method)
            ax.fill_between(c["global_step"], c["mean"] - c["std"], c["mean"] + c["std"], alpha=0.2)
        ax.set_title(env_id)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("step score")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    fig.tight_layout()
    save(fig, path)


def plot_bars(path: str, summary: pd.DataFrame, title: str):
    """Actual score per method with its std (the paper's Figures 4 and 5)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(summary)), 3.8))
    ax.bar(range(len(summary)), summary["actual_mean"], yerr=summary["actual_std"], capsize=3)
    ax.set_xticks(range(len(summary)), [f"{m}\n{e}" for m, e in zip(summary["method"], summary["env_id"])], fontsize=8)
    ax.set_ylabel("actual score")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save(fig, path)


def save(fig, path: str):
    fig.savefig(path + ".tmp.png", dpi=110)
    os.replace(path + ".tmp.png", path)
    pyplot().close(fig)


def atomic_text(path: str, text: str):
    with open(path + ".tmp", "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(path + ".tmp", path)


def report(results_dir: str, window: int = 100_000, bars: bool = False, title: str = "") -> dict:
    """Write report.md, report.csv, ratios.csv, curves.csv and plots into results_dir; returns what it found."""
    runs, problems = load_runs(results_dir)
    for p in problems:
        print(f"report: {p}", file=sys.stderr)
    if not runs:
        print(f"report: no readable runs under {results_dir}", file=sys.stderr)
        return {"runs": 0, "problems": problems}
    summary, curves = summarize(runs, window)
    ratio = ratios(summary)
    title = title or f"Results in {results_dir}"
    atomic_text(os.path.join(results_dir, "report.md"), markdown(summary, ratio, window, problems, title))
    atomic_text(os.path.join(results_dir, "report.csv"), summary.to_csv(index=False))
    atomic_text(os.path.join(results_dir, "ratios.csv"), ratio.to_csv(index=False))
    atomic_text(os.path.join(results_dir, "curves.csv"), curves.to_csv(index=False))
    plot_curves(os.path.join(results_dir, "curves.png"), curves)
    if bars:
        plot_bars(os.path.join(results_dir, "scores.png"), summary, title)
    print(f"report: {len(runs)} runs -> {os.path.join(results_dir, 'report.md')}")
    return {"runs": len(runs), "problems": problems, "summary": summary, "ratios": ratio}


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results_dir", help="a folder of runs (searched recursively for evaluations.csv)")
    parser.add_argument("--window", type=int, default=100_000, help="steps of the actual score (default 100000)")
    parser.add_argument("--bars", action="store_true", help="also a bar chart of actual scores")
    a = parser.parse_args()
    if not os.path.isdir(a.results_dir):
        raise SystemExit(f"report.py: error: no such folder: {a.results_dir}")
    report(a.results_dir, a.window, a.bars)
