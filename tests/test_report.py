"""benchmark/report.py: its arithmetic on hand-made runs, its intervals' coverage, the aggregates across tasks,
the long CSV, the labels of runs made by hand, the plots' colours and its command line."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, limit

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import report  # noqa: E402

# pandas' deprecations (FutureWarning, and Pandas4Warning, a DeprecationWarning) fail these tests, so the report
# keeps working on the pandas versions pyproject allows.
pytestmark = pytest.mark.filterwarnings("error::FutureWarning", "error::DeprecationWarning")


def write_run(path, env_id, label, algo, role, seed, returns, steps=None, meta=True):
    os.makedirs(path)
    steps = steps or [10_000 * (i + 1) for i in range(len(returns))]
    pd.DataFrame({"global_step": steps, "return_mean": returns, "return_std": 0.0, "length_mean": 1000.0,
                  "aux_loss": 0.1, "sps": 50.0, "wall_time_s": 1.0}).to_csv(path / "evaluations.csv", index=False)
    if meta:
        (path / "run.json").write_text(json.dumps({"env_id": env_id, "label": label, "algo": algo, "role": role,
                                                   "seed": seed}))


def write_config(path, script, returns, **args):
    """A run made by hand: an evaluations.csv and the script's config.json, no run.json."""
    write_run(path, None, None, None, None, None, returns, meta=False)
    (path / "config.json").write_text(json.dumps({"command": [script], "args": args}))


def report_cli(*args):
    return subprocess.run([sys.executable, "-W", "error::FutureWarning", os.path.join(ROOT, "benchmark", "report.py"),
                           *map(str, args)], capture_output=True, text=True, timeout=limit(300))


def test_report_on_hand_made_csvs_with_known_answers(tmp_path):
    # SAC (OFE): seed 1 scores 0, 10, 20, 30, 40; seed 2 scores 0, 30, 10, 50, 40 (evaluations every 10k steps)
    write_run(tmp_path / "a", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 1, [0, 10, 20, 30, 40])
    write_run(tmp_path / "b", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 2, [0, 30, 10, 50, 40])
    write_run(tmp_path / "c", "Hopper-v4", "SAC", "SAC", "raw", 1, [0, 5, 10, 15, 20])
    write_run(tmp_path / "d", "Hopper-v4", "SAC", "SAC", "raw", 2, [0, 5, 10, 15, 20])
    out = report.report(str(tmp_path), window=20_000)
    s = out["summary"].set_index("method")
    ofe = s.loc["SAC (OFE)"]
    # Table 1: the highest mean over seeds: means 0, 20, 15, 40, 40 -> 40, first reached at 40k
    assert (ofe["table1"], ofe["table1_step"]) == (40, 40_000)
    # actual score over the last 20k steps (steps 40k and 50k): seed 1 35, seed 2 45 -> 40 +- 5
    assert (ofe["actual_mean"], ofe["actual_std"]) == (40, 5)
    # t interval of two seeds: 40 +- t(0.975, 1 df) 12.7062 x sample std 7.0711 / sqrt(2) = 40 +- 63.53
    assert ofe["actual_ci_low"] == pytest.approx(40 - 63.531, abs=1e-3)
    assert ofe["actual_ci_high"] == pytest.approx(40 + 63.531, abs=1e-3)
    assert ofe["paper_table1"] == 3511.6 and s.loc["SAC", "actual_mean"] == 17.5
    ratio = out["ratios"].iloc[0]
    assert (ratio["table1_ratio"], ratio["actual_ratio"]) == (2.0, 40 / 17.5)
    assert abs(ratio["paper_table1_ratio"] - 3511.6 / 3316.6) < 1e-9
    assert "| Hopper-v4 | SAC (OFE) | 2 | 50,000 | 40.0 (40,000) | 3511.6 | 40.0 ± 5.0 | [-23.5, 103.5], n=2 |" in \
        (tmp_path / "report.md").read_text()


def test_report_skips_corrupt_and_missing_results_and_reads_runs_made_by_hand(tmp_path):
    write_run(tmp_path / "good", "Walker2d-v4", "TD3 (OFE)", "TD3", "ofe", 1, [1.0, 2.0])
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / "run.json").write_text(json.dumps({"env_id": "Walker2d-v4", "label": "TD3", "algo": "TD3",
                                                               "role": "raw", "seed": 1}))
    (tmp_path / "corrupt" / "evaluations.csv").write_text("global_step,return_mean\n10,oops\n")
    (tmp_path / "missing").mkdir()
    (tmp_path / "missing" / "config.json").write_text("{}")
    (tmp_path / "planned").mkdir()  # the harness's plan of a run not yet started
    (tmp_path / "planned" / "run.json").write_text(json.dumps({"env_id": "Walker2d-v4", "seed": 2}))
    (tmp_path / "started").mkdir()  # a run under way, before its first evaluation: evaluations.csv's header only
    (tmp_path / "started" / "run.json").write_text(json.dumps({"env_id": "Walker2d-v4", "label": "TD3",
                                                               "algo": "TD3", "role": "raw", "seed": 3}))
    (tmp_path / "started" / "evaluations.csv").write_text(",".join(report.COLUMNS) + "\n")
    write_config(tmp_path / "by_hand", "ppo_ofe.py", [3.0, 4.0], env_id="Hopper-v5", seed=3, no_ofe=True,
                 horizon=2048)
    out = report.report(str(tmp_path), window=100_000)
    assert out["runs"] == 2
    started = f"{tmp_path / 'started'}: "
    assert [p for p in out["problems"] if p.startswith(started)] == [
        started + "no evaluation yet (the run has started, or was stopped before its first)"]
    assert any("corrupt" in p and "skipped" in p for p in out["problems"])
    assert any("missing" in p and "no evaluations.csv" in p for p in out["problems"])
    assert any("planned" in p and "not started" in p for p in out["problems"])
    methods = dict(zip(out["summary"]["method"], out["summary"]["env_id"]))
    assert methods == {"TD3 (OFE)": "Walker2d-v4", "PPO": "Hopper-v5"}
    text = (tmp_path / "report.md").read_text()
    assert "Skipped:" in text
    # one seed each: no interval, and no std of 0 that would pass for one
    assert "n=1, no interval" in text and "± 0.0" not in text


def test_t_quantile_matches_the_tables():
    # Student's t, two-sided 95%: the values printed in every table (df 1, 2, 4, 9, 30)
    for df, t in ((1, 12.7062), (2, 4.3027), (4, 2.7764), (9, 2.2622), (30, 2.0423)):
        assert report.t_quantile(0.95, df) == pytest.approx(t, abs=1e-4)
    assert report.t_quantile(0.90, 4) == pytest.approx(2.1318, abs=1e-4)
    assert all(math.isnan(x) for x in report.t_interval([7.0]))


def coverage(draw, true_mean, n, reps=20_000):
    rng = np.random.default_rng(n)
    hits = [low <= true_mean <= high for low, high in (report.t_interval(draw(rng, n)) for _ in range(reps))]
    return float(np.mean(hits))


@pytest.mark.slow
def test_the_interval_holds_its_level_at_3_5_and_10_seeds():
    # The report's own function on known distributions, 20,000 samples each (Monte Carlo error about 0.15 points).
    # The old percentile bootstrap covered 76%, 84% and 90% of normal samples here.
    normal = [coverage(lambda rng, n: rng.normal(5.0, 2.0, n), 5.0, n) for n in (3, 5, 10)]
    assert all(abs(c - 0.95) < 0.015 for c in normal), normal  # exact for normal data
    # Gamma with shape 4 (skewness 1, mean 4): the t interval undercovers skewed data a little (about 93.5% here);
    # within 3 points of 95% is what it holds, and what a percentile bootstrap (74% at n=3) does not.
    skewed = [coverage(lambda rng, n: rng.gamma(4.0, 1.0, n), 4.0, n) for n in (3, 5, 10)]
    assert all(abs(c - 0.95) < 0.03 for c in skewed), skewed


def test_iqm_and_probability_of_improvement_by_hand():
    assert report.iqm([1, 2, 3, 100]) == 2.5  # one cut from each end
    assert report.iqm(list(range(1, 9))) == 4.5  # 3, 4, 5, 6
    assert report.iqm([5, 1, 9, 3, 7]) == 5  # int(5/4) = 1 cut each end: 3, 5, 7
    assert report.iqm([2.0]) == 2.0
    # Task 1: (3 vs 1) 1, (3 vs 5) 0, (5 vs 1) 1, (5 vs 5) 1/2 -> 2.5 / 4; task 2: 0 -> mean over tasks 0.3125
    assert report.improvement([[3, 5], [0]], [[1, 5], [1]]) == 0.3125
    # Stratified: each task keeps its runs, so IQM(0, 0, 10, 10) = 5 in every resample (a pooled bootstrap varies)
    assert report.iqm_interval([[0.0, 0.0], [10.0, 10.0]]) == (5.0, 5.0)
    low, high = report.iqm_interval([[0.0, 1.0, 2.0], [10.0, 11.0, 12.0]])
    assert 0 < low < report.iqm([0, 1, 2, 10, 11, 12]) < high < 12
    assert report.improvement_interval([[2.0, 3.0]], [[0.0, 1.0]]) == (1.0, 1.0)
    assert all(math.isnan(x) for x in report.improvement_interval([[2.0]], [[0.0, 1.0]]))  # a task of one run


def test_aggregates_long_csv_and_profile_on_hand_made_runs(tmp_path):
    # Hopper (paper: SAC 3316.6): OFE seeds score 35 and 45, SAC 17.5 and 17.5 (last 20k steps)
    write_run(tmp_path / "h1", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 1, [0, 10, 20, 30, 40])
    write_run(tmp_path / "h2", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 2, [0, 30, 10, 50, 40])
    write_run(tmp_path / "h3", "Hopper-v4", "SAC", "SAC", "raw", 1, [0, 5, 10, 15, 20])
    write_run(tmp_path / "h4", "Hopper-v4", "SAC", "SAC", "raw", 2, [0, 5, 10, 15, 20])
    # Swimmer: no paper value, so our SAC's mean (20) is 1.0; OFE 20 and 40 against SAC 10 and 30
    for seed, (ofe, raw) in enumerate(((20, 10), (40, 30)), 1):
        write_run(tmp_path / f"s{seed}o", "Swimmer-v4", "SAC (OFE)", "SAC", "ofe", seed, [ofe, ofe])
        write_run(tmp_path / f"s{seed}r", "Swimmer-v4", "SAC", "SAC", "raw", seed, [raw, raw])
    # Pusher: TD3 (OFE) alone, no paper value and no TD3 run: nothing to normalise by
    write_run(tmp_path / "p1", "Pusher-v4", "TD3 (OFE)", "TD3", "ofe", 1, [-50.0])
    out = report.report(str(tmp_path), window=20_000)

    norm = out["normalisers"].set_index(["env_id", "algo"])
    assert norm.loc[("Hopper-v4", "SAC"), "normaliser"] == 3316.6
    swimmer, pusher = norm.loc[("Swimmer-v4", "SAC")], norm.loc[("Pusher-v4", "TD3")]
    assert swimmer["normaliser"] == 20 and "our SAC" in swimmer["source"]
    assert math.isnan(pusher["normaliser"]) and "none" in pusher["source"]

    agg = out["aggregates"].set_index(["measure", "method"])
    ofe = agg.loc[("IQM", "SAC (OFE)")]
    # normalised 35/3316.6, 45/3316.6, 1.0, 2.0: the middle two
    assert ofe["value"] == pytest.approx((45 / 3316.6 + 1.0) / 2) and (ofe["tasks"], ofe["runs"]) == (2, 4)
    assert ofe["ci_low"] <= ofe["value"] <= ofe["ci_high"]
    assert ("IQM", "TD3 (OFE)") not in agg.index
    p = agg.loc[("P(OFE > raw)", "SAC (OFE)")]
    # Hopper 1.0; Swimmer (20 vs 10) 1, (20 vs 30) 0, (40 vs 10) 1, (40 vs 30) 1 -> 0.75; mean 0.875
    assert p["value"] == 0.875 and p["against"] == "SAC" and p["tasks"] == 2
    assert len(out["aggregates"]) == 3  # IQM of SAC (OFE) and SAC, one P: TD3 has no raw run

    text = (tmp_path / "report.md").read_text()
    assert "paper's Table 1 SAC" in text and "our SAC (no paper value)" in text
    assert "| SAC (OFE) | 2 | 0.507 | [" in text and "n=4 runs |" in text
    assert "| SAC (OFE) > SAC | 0.88 | [" in text

    long = pd.read_csv(tmp_path / "evaluations_long.csv")
    assert list(long.columns) == ["task", "method", "seed", "global_step", "return_mean"]
    assert len(long) == 4 * 5 + 4 * 2 + 1
    seed2 = long[(long["task"] == "Hopper-v4") & (long["method"] == "SAC (OFE)") & (long["seed"] == 2)]
    assert seed2["return_mean"].tolist() == [0, 30, 10, 50, 40] and seed2["global_step"].iloc[-1] == 50_000
    saved = pd.read_csv(tmp_path / "aggregates.csv")
    assert set(saved["measure"]) == {"IQM", "P(OFE > raw)"}

    profile = out["profile"]
    sac = profile[profile["method"] == "SAC (OFE)"]
    # at tau = 0 every run scores above it; above 2.0 (the best, normalised) none does
    assert sac["fraction"].iloc[0] == 1.0 and sac.loc[sac["tau"] >= 2.0, "fraction"].eq(0).all()
    # at tau = 0.5: Hopper 0 of 2, Swimmer 2 of 2 -> 0.5, each task weighted alike
    assert sac.loc[(sac["tau"] - 0.5).abs().idxmin(), "fraction"] == 0.5
    assert (tmp_path / "profile.png").stat().st_size > 5_000


def test_a_run_by_hand_with_the_papers_depth_is_the_papers_method(tmp_path):
    assert report.describe({"command": ["sac_ofe.py"], "args": {"env_id": "HalfCheetah-v4", "ofe_layers": 8}}) == \
        ("SAC (OFE)", "SAC", "ofe")
    # the script's default depth is not the paper's on HalfCheetah: a variant, beside no paper value
    assert report.describe({"command": ["sac_ofe.py"], "args": {"env_id": "HalfCheetah-v4", "ofe_layers": 6}}) == \
        ("SAC (OFE) ofe_layers=6", "SAC", "")
    assert report.describe({"command": ["td3_ofe.py"], "args": {"env_id": "Hopper-v4", "ofe_layers": 6}})[2] == "ofe"
    assert report.describe({"command": ["sac_ofe.py"], "args": {"env_id": "Hopper-v4", "ofe_layers": 8}})[0] == \
        "SAC (OFE) ofe_layers=8"
    # the README's command, `python sac_ofe.py --env-id HalfCheetah-v4 --ofe-layers 8`, beside a --no-ofe run
    for seed in (1, 2):
        write_config(tmp_path / f"ofe{seed}", "sac_ofe.py", [100.0 * seed, 200.0 * seed], env_id="HalfCheetah-v4",
                     seed=seed, ofe_layers=8, ofe_units=240, ofe_activation="swish", ofe_block="densenet")
        write_config(tmp_path / f"raw{seed}", "sac_ofe.py", [50.0 * seed, 100.0 * seed], env_id="HalfCheetah-v4",
                     seed=seed, no_ofe=True, ofe_layers=6)
    out = report.report(str(tmp_path), window=100_000)
    assert out["summary"].set_index("method").loc["SAC (OFE)", "paper_table1"] == 16964.1
    ratio = pd.read_csv(tmp_path / "ratios.csv")
    assert len(ratio) == 1 and ratio["actual_ratio"].iloc[0] == 2.0
    assert ratio["paper_table1_ratio"].iloc[0] == pytest.approx(16964.1 / 14116.1)


def test_each_method_keeps_its_colour_in_every_panel(tmp_path):
    rows = [{"env_id": env, "method": m, "global_step": s, "mean": 1.0, "std": 0.1}
            for env, methods in (("Ant-v4", ("SAC (OFE)", "SAC")), ("Hopper-v4", ("SAC",)),
                                 ("Walker2d-v4", ("TD3", "SAC (OFE)"))) for m in methods for s in (1, 2)]
    drawn = report.plot_curves(str(tmp_path / "curves.png"), pd.DataFrame(rows))
    # by default the panel of SAC alone would draw it in the first colour, SAC (OFE)'s elsewhere
    assert drawn["Hopper-v4"]["SAC"] == drawn["Ant-v4"]["SAC"]
    assert drawn["Walker2d-v4"]["SAC (OFE)"] == drawn["Ant-v4"]["SAC (OFE)"]
    assert len({drawn["Ant-v4"]["SAC (OFE)"], drawn["Ant-v4"]["SAC"], drawn["Walker2d-v4"]["TD3"]}) == 3


def test_every_seed_is_drawn_beside_the_mean_in_its_methods_colour(tmp_path, monkeypatch):
    rows = [{"env_id": "Ant-v4", "method": m, "global_step": s, "mean": 1.0, "std": 0.1}
            for m in ("SAC (OFE)", "SAC") for s in (1, 2)]
    seeds = pd.DataFrame([{"task": "Ant-v4", "method": m, "seed": seed, "global_step": s, "return_mean": seed * s}
                          for m, n in (("SAC (OFE)", 3), ("SAC", 2)) for seed in range(1, n + 1) for s in (1, 2)])
    figures = []
    monkeypatch.setattr(report, "save", lambda fig, path: figures.append(fig))
    drawn = report.plot_curves(str(tmp_path / "curves.png"), pd.DataFrame(rows), seeds)
    (ax,) = [a for a in figures[0].axes if a.get_lines()]
    own = [line for line in ax.get_lines() if line.get_label() == "_seed"]
    assert sorted(tuple(line.get_ydata()) for line in own) == [(1, 2), (1, 2), (2, 4), (2, 4), (3, 6)]
    by_colour = {}
    for line in own:
        by_colour.setdefault(line.get_color(), []).append(line)
    assert sorted(len(v) for v in by_colour.values()) == [2, 3]
    assert {c for c in by_colour} == set(drawn["Ant-v4"].values()) and len(drawn["Ant-v4"]) == 2  # no seed in it


def test_separation_is_the_step_from_which_a_curve_stays_on_one_side():
    steps = [10, 20, 30, 40, 50]
    arm, ref = pd.Series([1.0, 5, 2, 6, 7], steps), pd.Series([2.0, 2, 3, 3, 3], steps)
    assert report.separation(arm, ref) == (40, "above")
    assert report.separation(ref, arm) == (40, "below")
    assert report.separation(arm + 10, ref) == (10, "above")
    level = pd.Series([1.0, 2, 3], [10, 20, 30]), pd.Series([0.0, 1, 3], [10, 20, 30])
    assert report.separation(*level) == (None, "level")
    assert report.separation(arm, pd.Series([1.0], [60])) == (None, "")
    # only the steps both reached: the reference stopped at 20, where the arm was above it
    assert report.separation(arm, ref.loc[:20]) == (20, "above")


def test_each_arm_is_set_against_its_algorithms_ofe_and_raw_methods():
    """Figure 4's reading (issue 57): an arm's actual score over full's and original's, and from which step its mean
    curve stays below or above each, its random phase left out; other algorithms' methods and the pair themselves
    are no arms."""
    summary = pd.DataFrame([
        {"env_id": "Ant-v4", "method": m, "algo": algo, "role": role, "seeds": 3, "actual_mean": score}
        for m, algo, role, score in (("SAC (OFE)", "SAC", "ofe", 4000.0), ("SAC", "SAC", "raw", 1000.0),
                                     ("SAC no-bn", "SAC", "", 2000.0), ("TD3 no-bn", "TD3", "", 10.0))])
    means = {"SAC (OFE)": [0, 1000, 3000, 4000], "SAC": [0, 500, 800, 1000], "SAC no-bn": [-5, 400, 1500, 2000],
             "TD3 no-bn": [1, 1, 1, 1]}
    curves = pd.DataFrame([{"env_id": "Ant-v4", "method": m, "global_step": step, "mean": float(v), "std": 0.0}
                           for m, values in means.items() for step, v in zip((10, 20, 30, 40), values)])
    arm = report.arms(summary, curves, {("Ant-v4", "SAC no-bn"): 10})
    assert list(arm["method"]) == ["SAC no-bn"]
    r = arm.iloc[0]
    assert (r["to_ofe"], r["to_raw"]) == (0.5, 2.0)
    assert (r["ofe_side"], r["ofe_from"]) == ("below", 20)  # step 10, below OFE's too, is its random phase
    assert (r["raw_side"], r["raw_from"]) == ("above", 30)  # below raw at 20
    assert report.arms(summary[summary["role"] != "raw"], curves, {}).empty  # no raw method: nothing to set against


def test_the_report_writes_each_arms_row_from_its_runs(tmp_path):
    write_run(tmp_path / "a", "Ant-v4", "SAC (OFE)", "SAC", "ofe", 1, [0, 40, 60, 80])
    write_run(tmp_path / "b", "Ant-v4", "SAC", "SAC", "raw", 1, [0, 10, 20, 20])
    write_run(tmp_path / "c", "Ant-v4", "SAC no-aux", "SAC", "", 1, [0, 5, 30, 40])
    report.report(str(tmp_path), window=20_000, output_dir=str(tmp_path / "out"))
    arm = pd.read_csv(tmp_path / "out" / "arms.csv")
    assert list(arm["method"]) == ["SAC no-aux"]
    assert (arm["to_ofe"].iloc[0], arm["to_raw"].iloc[0]) == (35 / 70, 35 / 20)  # the last 20k: 30k and 40k
    row = "| Ant-v4 | SAC no-aux | 1 | 35.0 | 0.50 | below from 20,000 | 1.75 | above from 30,000 |"
    assert row in (tmp_path / "out" / "report.md").read_text().splitlines()


def test_the_ofe_mean_and_each_seed_are_set_against_the_raw_mean_curve(tmp_path):
    """Humanoid's reading (issue 58): from which step SAC (OFE)'s mean curve and each of its seeds stays above or
    below SAC's mean curve, and at how many steps it is above; its random phase left out; no row where the task has
    no raw method of the algorithm."""
    write_run(tmp_path / "o1", "Ant-v4", "SAC (OFE)", "SAC", "ofe", 1, [0, 40, 60, 80])
    write_run(tmp_path / "o2", "Ant-v4", "SAC (OFE)", "SAC", "ofe", 2, [0, 5, 30, 40])
    write_run(tmp_path / "o3", "Ant-v4", "SAC (OFE)", "SAC", "ofe", 3, [0, 20, 10, 10])
    write_run(tmp_path / "r1", "Ant-v4", "SAC", "SAC", "raw", 1, [0, 5, 20, 10])
    write_run(tmp_path / "r2", "Ant-v4", "SAC", "SAC", "raw", 2, [0, 15, 20, 30])  # raw's mean: 0, 10, 20, 20
    write_run(tmp_path / "t1", "Ant-v4", "TD3 (OFE)", "TD3", "ofe", 1, [0, 1, 2, 3])
    runs, _ = report.load_runs(str(tmp_path))
    summary, curves, _ = report.summarize(runs, 20_000)
    lead = report.leads(summary, report.long_format(runs), curves, {})
    got = {r.curve: (r.side, r.from_step, r.above, r.steps) for r in lead.itertuples()}
    # OFE's mean is 0, 21.7, 33.3, 43.3: level at 10k, above from 20k
    assert got == {"mean": ("above", 20_000, 3, 4), "seed 1": ("above", 20_000, 3, 4),
                   "seed 2": ("above", 30_000, 2, 4), "seed 3": ("below", 30_000, 1, 4)}
    assert set(lead["against"]) == {"SAC"} and set(lead["method"]) == {"SAC (OFE)"}
    # seed 2 below the raw mean at 20k only: with the first 20k its random phase, it is above at every step left
    late = report.leads(summary, report.long_format(runs), curves, {("Ant-v4", "SAC (OFE)"): 20_000})
    assert late.set_index("curve").loc["seed 2", ["side", "from_step", "above", "steps"]].tolist() == \
        ["above", 30_000, 2, 2]
    report.report(str(tmp_path), window=20_000, output_dir=str(tmp_path / "out"))
    assert len(pd.read_csv(tmp_path / "out" / "leads.csv")) == 4
    assert "| Ant-v4 | SAC (OFE) against SAC | seed 3 | below from 30,000 | 1 of 4 steps |" in \
        (tmp_path / "out" / "report.md").read_text().splitlines()


def test_the_context_on_another_observation_is_dashed_and_the_arms_solid(tmp_path, monkeypatch):
    """Figure 4's context (SAC on Ant-v4's default 27-d observation, issue 57) dashed, mean and seeds; the arms on
    the paper's 111-d solid; on a task with one observation nothing is dashed."""
    arms = ("SAC (OFE)", "SAC same-params", "SAC 27-d obs", "SAC (OFE) 27-d obs")
    rows = [{"env_id": env, "method": m, "global_step": s, "mean": 1.0, "std": 0.1}
            for env, methods in (("Ant-v4", arms), ("Hopper-v4", ("SAC 27-d obs",))) for m in methods for s in (1, 2)]
    seeds = pd.DataFrame([{"task": "Ant-v4", "method": m, "seed": 1, "global_step": s, "return_mean": s}
                          for m in arms for s in (1, 2)])
    figures = []
    monkeypatch.setattr(report, "save", lambda fig, path: figures.append(fig))
    report.plot_curves(str(tmp_path / "curves.png"), pd.DataFrame(rows), seeds)
    ant, hopper = [a for a in figures[0].axes if a.get_lines()]
    styles = {(line.get_label(), line.get_color()): line.get_linestyle() for line in ant.get_lines()}
    colour = {line.get_label(): line.get_color() for line in ant.get_lines() if line.get_label() != "_seed"}
    for m in arms:
        want = "--" if "27-d" in m else "-"
        assert styles[(m, colour[m])] == want and styles[("_seed", colour[m])] == want, m
    assert {line.get_linestyle() for line in hopper.get_lines()} == {"-"}


@pytest.mark.slow
def test_report_command_writes_the_report_and_refuses_bad_input(tmp_path, capsys):
    write_run(tmp_path / "runs" / "a", "Hopper-v4", "SAC", "SAC", "raw", 1, [1.0, 2.0])
    write_run(tmp_path / "runs" / "b", "Hopper-v4", "SAC", "SAC", "raw", 2, [3.0, 4.0])
    proc = report_cli(tmp_path / "runs", "--window", 10_000, "--title", "by hand")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "runs" / "report" / "report.md").read_text().startswith("# by hand")  # beside the runs
    for name in ("report.csv", "ratios.csv", "curves.csv", "scores.csv", "evaluations_long.csv", "aggregates.csv",
                 "profile.csv", "curves.png", "profile.png"):
        assert (tmp_path / "runs" / "report" / name).exists(), name
    assert "Warning" not in proc.stderr
    # a refusal from a process of its own, as a person sees it; the others in-process (one line: a SystemExit's text)
    proc = report_cli(tmp_path / "runs", "--windw", 5)
    assert proc.returncode != 0 and "windw" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    parse = lambda *args: report.cli(report.Args, args=list(map(str, args)))
    for args, message in (((tmp_path / "nope",), "no such folder"), ((tmp_path / "runs", "--window", 0),
                                                                    "--window must be positive")):
        with pytest.raises(SystemExit, match=f"^report.py: error: [^\n]*{message}[^\n]*$"):
            report.main(parse(*args))
    (tmp_path / "empty").mkdir()
    capsys.readouterr()
    assert report.main(parse(tmp_path / "empty")) == 1
    assert capsys.readouterr().err == f"report: no readable runs under {tmp_path / 'empty'}\n"
    assert "--window" in report_cli("--help").stdout


def test_a_seed_run_again_is_one_sample_the_longest_run(tmp_path, capsys):
    # Four runs of seed 1 (1500, 1500, 2000 and 2500 steps) and one of seed 2: two samples, not five.
    for name, returns in (("a", [1.0, 2.0, 3.0]), ("b", [1.0, 2.0, 4.0]), ("c", [0.0, 1.0, 2.0, 3.0]),
                          ("d", [5.0, 6.0, 7.0, 8.0, 9.0])):
        write_run(tmp_path / name, "Hopper-v4", "SAC", "SAC", "raw", 1, returns,
                  steps=[500 * (i + 1) for i in range(len(returns))])
    write_run(tmp_path / "e", "Hopper-v4", "SAC", "SAC", "raw", 2, [1.0, 3.0, 5.0, 7.0, 9.0],
              steps=[500, 1000, 1500, 2000, 2500])
    os.utime(tmp_path / "d" / "evaluations.csv", (1_000_000_000, 1_000_000_000))  # the longest is not the newest
    out = report.report(str(tmp_path), window=1000)
    row = out["summary"].iloc[0]
    assert row["seeds"] == 2 and row["final_step"] == 2500
    # seed 1 is run d: steps 2000 and 2500 (the last 1000) score 8 and 9; seed 2's 7 and 9
    assert row["actual_mean"] == pytest.approx((8.5 + 8.0) / 2)
    assert sorted(out["scores"]["seed"]) == [1, 2]
    (line,) = [p for p in out["problems"] if "repeated" in p]
    assert line.startswith("3 repeated run(s) of a seed left out") and "kept d, 2500" in line
    assert all(f"{name} (" in line for name in "abc") and "d (" not in line
    assert f"report: {line}" in capsys.readouterr().err.splitlines()
    assert line in (tmp_path / "report.md").read_text()


def test_many_repeated_runs_are_counted_and_only_the_first_few_named(tmp_path):
    # a folder of many leftovers (pytest's under /tmp) must not print a page: nine runs of one seed, eight left out
    for i in range(9):
        write_run(tmp_path / f"r{i}", "Hopper-v4", "SAC", "SAC", "raw", 1, [1.0, 2.0],
                  steps=[500, 1000 + 500 * i])
    (line,) = [p for p in report.report(str(tmp_path), window=1000)["problems"] if "repeated" in p]
    assert line.startswith("8 repeated run(s) of a seed left out") and line.endswith("; and 3 more")
    assert line.count("kept r8") == report.NAMED == 5


@pytest.mark.parametrize("old,new", [("a-old", "b-new"), ("b-old", "a-new")])
def test_of_two_runs_of_a_seed_as_long_the_newest_is_kept(tmp_path, old, new):
    # both orders of the folders' names: the walk's order (sorted) must not decide the tie
    for name, returns in ((old, [1.0, 2.0]), (new, [3.0, 4.0])):
        write_run(tmp_path / name, "Hopper-v4", "SAC", "SAC", "raw", 1, returns)
    os.utime(tmp_path / old / "evaluations.csv", (1_000_000_000, 1_000_000_000))
    out = report.report(str(tmp_path), window=100_000)
    assert out["summary"].iloc[0]["seeds"] == 1 and out["summary"].iloc[0]["actual_mean"] == 3.5
    assert f"{old} (20000 steps; kept {new}, 20000)" in " ".join(out["problems"])



def test_ofe_over_raw_by_range_of_steps_by_hand(tmp_path):
    # evaluations every 10k steps; ranges of 20k: (0, 20k], (20k, 40k], (40k, 60k]
    write_run(tmp_path / "a", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 1, [0, 10, 20, 30, 40, 50])
    write_run(tmp_path / "b", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 2, [0, 30, 10, 50, 40, 60])
    write_run(tmp_path / "c", "Hopper-v4", "SAC", "SAC", "raw", 1, [5, 5, 10, 10, 20, 20])
    write_run(tmp_path / "d", "Hopper-v4", "SAC", "SAC", "raw", 2, [5, 15, 30, 10])  # stopped at 40k
    runs, _ = report.load_runs(str(tmp_path))
    ranges = report.by_range(runs, 20_000).set_index(["method", "seed", "range_start"])["mean"]
    # the step at a range's end belongs to it: seed 1's (0, 20k] holds the evaluations at 10k and 20k
    assert (ranges["SAC (OFE)", 1, 0], ranges["SAC (OFE)", 1, 20_000], ranges["SAC (OFE)", 2, 40_000]) == (5, 25, 50)
    assert len(ranges) == 11 and ("SAC", 2, 40_000) not in ranges.index
    ratio = report.range_ratios(report.by_range(runs, 20_000)).set_index("range_start")
    # (0, 20k]: OFE seeds 5 and 15 (mean 10) over raw 5 and 10 (7.5); (20k, 40k]: 25 and 30 over 10 and 20;
    # (40k, 60k]: 45 and 50 over raw seed 1's 20, the one raw seed there
    assert ratio.loc[0, "ofe_seeds"] == {1: 5, 2: 15} and ratio.loc[0, "raw_seeds"] == {1: 5, 2: 10}
    assert ratio.loc[40_000, "raw_seeds"] == {1: 20}  # seed 2 stopped at 40k: named by what is there
    assert report.seed_means(ratio.loc[40_000, "ofe_seeds"]) == "1: 45.0, 2: 50.0"
    assert ratio["ratio"].tolist() == pytest.approx([10 / 7.5, 27.5 / 15, 47.5 / 20])
    # a random phase of 10k: the evaluation at 10k is left out of the first range, the one at 20k stays
    for r in runs:
        r.random_steps = 10_000
    learnt = report.by_range(runs, 20_000).set_index(["method", "seed", "range_start"])["mean"]
    assert (learnt["SAC (OFE)", 1, 0], learnt["SAC", 2, 0], learnt["SAC (OFE)", 1, 20_000]) == (10, 15, 25)
    out = report.report(str(tmp_path), window=20_000, output_dir=str(tmp_path / "out"))
    assert len(out["range_ratios"]) == 3 and len(pd.read_csv(tmp_path / "out" / "ranges.csv")) == 11
    assert "| Hopper-v4 | SAC | 20,000-40,000 | 1: 25.0, 2: 30.0 | 1: 10.0, 2: 20.0 | 1.83 |" in \
        (tmp_path / "out" / "report.md").read_text()


def test_no_range_ratio_without_one_ofe_and_one_raw_method(tmp_path):
    write_run(tmp_path / "a", "Hopper-v4", "SAC (OFE)", "SAC", "ofe", 1, [0, 10, 20, 30])
    write_run(tmp_path / "b", "Hopper-v4", "SAC (OFE, 2 layers)", "SAC", "ofe", 1, [0, 10, 20, 30])
    write_run(tmp_path / "c", "Hopper-v4", "SAC", "SAC", "raw", 1, [0, 5, 10, 15])
    out = report.report(str(tmp_path), window=20_000, output_dir=str(tmp_path / "out"))
    assert out["range_ratios"].empty and len(out["ranges"]) == 6
    assert "OFE / raw by steps" not in (tmp_path / "out" / "report.md").read_text()


def write_summary(path, **halves):
    """A run_summary.json as the harness writes it: {tag: {"first_half", "second_half", ...}} under "scalars"."""
    tags = {"aux": "diagnostics/heldout_aux_loss", "q": "diagnostics/q_eval", "alpha": "losses/alpha"}
    (path / "run_summary.json").write_text(json.dumps({"seconds": 1.0, "steps": 40_000, "scalars": {
        tags[k]: {"mean": sum(v) / 2, "first_half": v[0], "second_half": v[1], "last_step": 40_000, "points": 4}
        for k, v in halves.items()}}))


ABLATION = {  # method: (its returns per seed at 10k..40k, its held-out aux loss over each half of its steps)
    "SAC (OFE)": ([[0, 40, 60, 80], [0, 42, 62, 82], [0, 38, 58, 78]], (0.1, 0.03)),
    "SAC": ([[0, 10, 20, 20], [0, 12, 22, 22], [0, 8, 18, 18]], None),
    "SAC no-bn": ([[0, 10, 30, 50], [0, 60, 90, 110], [0, 30, 60, 80]], (0.1, 0.04)),
    "SAC no-aux": ([[0, 5, 10, 10], [0, 5, 12, 14], [0, 5, 8, 6]], None),
    "SAC same-params": ([[0, 20, 30, 40], [0, 22, 32, 42], [0, 18, 28, 38]], None),
    "SAC freeze-ofe": ([[0, 30, 40, 50], [0, 32, 42, 52], [0, 28, 38, 48]], (0.1, 0.2)),
}


def write_ablation(root, methods=ABLATION):
    for i, (method, (seeds, aux)) in enumerate(methods.items()):
        role = {"SAC (OFE)": "ofe", "SAC": "raw"}.get(method, "")
        for seed, returns in enumerate(seeds, 1):
            path = root / f"m{i}" / f"seed{seed}"
            write_run(path, "Ant-v4", method, "SAC", role, seed, returns)
            write_summary(path, q=(1.0, 2.0 * seed), alpha=(0.5, 0.01), **({"aux": aux} if aux else {}))


def test_diagnostics_are_each_methods_means_per_half_and_a_corrupt_summary_is_named(tmp_path):
    write_ablation(tmp_path)
    (tmp_path / "m1" / "seed3" / "run_summary.json").write_text("{not json")
    found = report.report(str(tmp_path), window=20_000, output_dir=str(tmp_path / "out"))
    diag = pd.read_csv(tmp_path / "out" / "diagnostics.csv").set_index(["method", "diagnostic"])
    assert diag.loc[("SAC (OFE)", "mean Q"), "second_half"] == pytest.approx(4.0)  # (2 + 4 + 6) / 3
    assert diag.loc[("SAC", "mean Q"), ["seeds", "second_half"]].tolist() == [2, 3.0]  # seed 3's unreadable
    assert diag.loc[("SAC freeze-ofe", "held-out aux loss"), ["first_half", "second_half"]].tolist() == \
        pytest.approx([0.1, 0.2])
    assert ("SAC", "held-out aux loss") not in diag.index  # raw SAC has no OFENet: none logged, none made up
    assert any("m1/seed3: run_summary.json unreadable" in p for p in found["problems"])
    md = (tmp_path / "out" / "report.md").read_text().splitlines()
    assert "| Ant-v4 | SAC freeze-ofe | 3 | 0.100 -> 0.200 | 4.0 |  | 0.010 |  |" in md


def verdicts(root, methods=ABLATION):
    """claims()'s verdicts on hand-made runs of `methods` (the report's steps up to them, without its plots)."""
    write_ablation(root, methods)
    runs, _ = report.load_runs(str(root))
    summary, curves, scores = report.summarize(runs, 20_000)
    claim = report.claims(summary, scores, curves, report.diagnostic_means(runs)[0], {})
    return claim.set_index("claim")


def test_figure_4s_claims_are_marked_by_their_rules(tmp_path):
    write_ablation(tmp_path)
    report.report(str(tmp_path), window=20_000, output_dir=str(tmp_path / "out"))
    claim = pd.read_csv(tmp_path / "out" / "claims.csv").set_index("claim")["verdict"]
    assert claim.to_dict() == {"no-bn has the larger spread": "held", "no-aux scores much lower": "held",
                               "same-params beats original but not full": "held",
                               "freeze-ofe falls behind as its prediction degrades": "held"}
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| Ant-v4 | same-params beats original but not full | its mean actual score above original's and below " \
           "full's | 35.0 against 20.0 and 70.0 | held |" in md

    # each claim fails on numbers that contradict it, and stays open below 3 seeds or without its arm
    changed = dict(ABLATION)
    changed["SAC no-bn"] = ([[0, 40, 60, 80], [0, 41, 61, 81], [0, 39, 59, 79]], (0.1, 0.04))  # narrower than full
    changed["SAC no-aux"] = ([[0, 5, 10, 10], [0, 5, 12, 14], [0, 70, 90, 90]], None)  # one seed above full's lowest
    changed["SAC same-params"] = ([[0, 20, 30, 40], [0, 22, 32, 42]], None)  # 2 seeds
    changed["SAC freeze-ofe"] = (ABLATION["SAC freeze-ofe"][0], (0.1, 0.05))  # its prediction improves
    assert verdicts(tmp_path / "changed", changed)["verdict"].to_dict() == {
        "no-bn has the larger spread": "not held", "no-aux scores much lower": "not held",
        "same-params beats original but not full": "open (SAC same-params n=2)",
        "freeze-ofe falls behind as its prediction degrades": "not held"}
    changed["SAC freeze-ofe"] = ([[0, 40, 60, 90], [0, 42, 62, 92], [0, 38, 58, 88]], (0.1, 0.2))  # above full
    changed["SAC same-params"] = ([[0, 20, 90, 90], [0, 22, 92, 92], [0, 18, 88, 88]], None)  # above full too
    del changed["SAC no-bn"]
    claim = verdicts(tmp_path / "fewer", changed)
    assert claim.loc["no-bn has the larger spread", ["measured", "verdict"]].tolist() == ["no run", "open"]
    assert claim.loc["same-params beats original but not full", "verdict"] == "not held"
    assert claim.loc["freeze-ofe falls behind as its prediction degrades", "verdict"] == "not held"


def test_the_diagnostics_are_drawn_point_by_point_each_seed_in_its_methods_colour(tmp_path, monkeypatch):
    """diagnostics.png from the runs' scalars.csv (the store's copy of their events): per task the held-out aux
    loss, mean Q beside the discounted return (dotted), alpha; a corrupt scalars.csv is named and left out, and a
    report of runs without any draws none (an earlier one's removed)."""
    points = (("diagnostics/heldout_aux_loss", ((10_000, 0.3), (20_000, 0.5))),
              ("diagnostics/q_eval", ((10_000, 1.0),)), ("diagnostics/return_eval", ((10_000, 2.0),)),
              ("losses/alpha", ((10_000, 0.2), (20_000, 0.1))))
    rows = "tag,step,value\n" + "".join(f"{tag},{step},{value}\n" for tag, pts in points for step, value in pts)
    for seed in (1, 2):
        write_run(tmp_path / "runs" / f"f{seed}", "Ant-v4", "SAC freeze-ofe", "SAC", "", seed, [0, 1])
        (tmp_path / "runs" / f"f{seed}" / "scalars.csv").write_text(rows)
    write_run(tmp_path / "runs" / "raw", "Ant-v4", "SAC", "SAC", "raw", 1, [0, 1])
    (tmp_path / "runs" / "raw" / "scalars.csv").write_text("not,a\nscalars file\n")
    found = report.report(str(tmp_path / "runs"), window=20_000, output_dir=str(tmp_path / "out"))
    assert (tmp_path / "out" / "diagnostics.png").exists()
    assert any("raw: scalars.csv unreadable" in p for p in found["problems"])

    series, _ = report.load_series(report.load_runs(str(tmp_path / "runs"))[0])
    figures = []
    monkeypatch.setattr(report, "save", lambda fig, path: figures.append(fig))
    colors = report.method_colors(["SAC", "SAC freeze-ofe"])
    report.plot_diagnostics("x.png", series, colors)
    aux, q, alpha = figures[0].axes
    assert [(list(line.get_ydata()), line.get_color()) for line in aux.get_lines()] == \
        [([0.3, 0.5], colors["SAC freeze-ofe"])] * 2  # each seed its own line
    assert [line.get_linestyle() for line in q.get_lines()] == ["-", ":"] * 2  # mean Q, then the return it predicts
    assert alpha.get_yscale() == "log" and [list(line.get_ydata()) for line in alpha.get_lines()] == [[0.2, 0.1]] * 2

    monkeypatch.undo()
    monkeypatch.setattr(report, "DOCS", str(tmp_path / "docs"))  # --docs: the page gets it beside the others
    folder, names = report.publish(str(tmp_path / "out"), "suite")
    assert sorted(os.listdir(folder)) == sorted(names) == sorted(report.DOCS_FILES + ("diagnostics.png",))
    for seed in (1, 2):
        os.remove(tmp_path / "runs" / f"f{seed}" / "scalars.csv")
    report.report(str(tmp_path / "runs"), window=20_000, output_dir=str(tmp_path / "out"))
    assert not (tmp_path / "out" / "diagnostics.png").exists()
