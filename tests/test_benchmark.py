"""benchmark/: the smoke suite end to end (local and Ray), resume, failures, and the report's arithmetic."""

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
from conftest import ROOT, read_csv, read_json

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import report  # noqa: E402
import suites  # noqa: E402


def harness(*args, check=True, timeout=900):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "run.py"), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, PYTHONWARNINGS="ignore"))
    if check and proc.returncode != 0:
        raise AssertionError(f"run.py exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return proc


def check_smoke_results(results, methods=suites.SUITES["smoke"].methods):
    plan = [(m, s) for m in methods for s in (1, 2)]
    for method, seed in plan:
        rows = read_csv(results / "Hopper-v4" / method / f"seed{seed}" / "evaluations.csv")
        assert [int(r["global_step"]) for r in rows] == [200, 400, 600], (method, seed)
    summary = pd.read_csv(results / "report.csv")
    assert len(summary) == len(methods) and set(summary["seeds"]) == {2}
    label = suites.METHODS[methods[0]].label
    assert f"| Hopper-v4 | {label} | 2 | 600 |" in (results / "report.md").read_text()
    assert (results / "curves.png").stat().st_size > 10_000


def test_smoke_suite_end_to_end_and_a_second_time_does_no_work(tmp_path):
    results = tmp_path / "smoke"
    proc = harness("--suite", "smoke", "--results-dir", results, "--workers", 2)
    assert "12 to run" in proc.stdout and "ETA" in proc.stdout
    check_smoke_results(results)
    assert read_json(results / "summary.json")["failed"] == 0
    again = harness("--suite", "smoke", "--results-dir", results)
    assert "12 finished already, 0 to run" in again.stdout and "start:" not in again.stdout


def test_smoke_suite_through_a_local_ray_instance(tmp_path):
    # Two of the smoke suite's methods (an off-policy and the on-policy script): the local test above runs them all.
    results, methods = tmp_path / "smoke", ("sac-ofe", "ppo-ofe")
    proc = harness("--suite", "smoke", "--methods", *methods, "--results-dir", results, "--launcher", "ray")
    assert "4 to run" in proc.stdout and "submitted" in proc.stdout
    check_smoke_results(results, methods)


def test_a_killed_harness_resumes_the_suite(tmp_path):
    results = tmp_path / "quick"
    cmd = [sys.executable, os.path.join(ROOT, "benchmark", "run.py"), "--suite", "smoke", "--methods", "sac-ofe",
           "--total-timesteps", "1500", "--workers", "1", "--results-dir", str(results)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    second = results / "Hopper-v4" / "sac-ofe" / "seed2"
    deadline = time.time() + 400
    while not (second / "checkpoint.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # the harness; its run dies with it
    proc.wait()
    assert (second / "checkpoint.pt").exists() and len(read_csv(second / "evaluations.csv")) < 7

    again = harness("--suite", "smoke", "--methods", "sac-ofe", "--total-timesteps", 1500, "--workers", 1,
                    "--results-dir", results)
    assert "1 finished already, 1 to run" in again.stdout and "resume: Hopper-v4/sac-ofe/seed2" in again.stdout
    steps = [int(r["global_step"]) for r in read_csv(second / "evaluations.csv")]
    assert steps == [200, 400, 600, 800, 1000, 1200, 1400, 1500]


def test_a_failing_run_is_reported_and_the_others_go_on(tmp_path):
    results = tmp_path / "mixed"
    proc = harness("--suite", "smoke", "--methods", "sac", "--seeds", 1, "--envs", "Hopper-v4", "Hoper-v4",
                   "--results-dir", results, check=False)
    assert proc.returncode == 1
    assert "1 of 2 runs failed" in proc.stderr and "Did you mean: `Hopper`" in proc.stderr
    assert len(read_csv(results / "Hopper-v4" / "sac" / "seed1" / "evaluations.csv")) == 3
    failures = read_json(results / "summary.json")["failures"]
    assert list(failures) == ["Hoper-v4/sac/seed1"] and "Hoper" in failures["Hoper-v4/sac/seed1"]["log_tail"]


def test_dry_run_prints_every_command_and_the_cost(tmp_path):
    proc = harness("--suite", "paper", "--dry-run", "--results-dir", tmp_path)
    assert "200 runs" in proc.stdout and "CPU-hours" in proc.stdout
    lines = [line for line in proc.stdout.splitlines() if line.startswith("[new]")]
    assert len(lines) == 200
    ant = [line for line in lines if "Ant-v4" in line and "sac_ofe.py" in line and "--no-ofe" not in line]
    assert ant and all('{"use_contact_forces": true}' in line and "--ofe-layers 6" in line for line in ant)
    assert all("--ofe-layers 8" in line for line in lines if "Humanoid" in line and "ppo_ofe.py" in line
               and "--no-ofe" not in line)
    bad = harness("--suite", "paper", "--methods", "sac-oof", "--dry-run", check=False)
    assert bad.returncode != 0 and "unknown method 'sac-oof'" in bad.stderr and "Traceback" not in bad.stderr


def write_run(path, env_id, label, algo, role, seed, returns, steps=None, meta=True):
    os.makedirs(path)
    steps = steps or [10_000 * (i + 1) for i in range(len(returns))]
    pd.DataFrame({"global_step": steps, "return_mean": returns, "return_std": 0.0, "length_mean": 1000.0,
                  "aux_loss": 0.1, "sps": 50.0, "wall_time_s": 1.0}).to_csv(path / "evaluations.csv", index=False)
    if meta:
        (path / "run.json").write_text(json.dumps({"env_id": env_id, "label": label, "algo": algo, "role": role,
                                                   "seed": seed}))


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
    assert (ofe["actual_ci_low"], ofe["actual_ci_high"]) == (35, 45)  # bootstrap of two seeds: their extremes
    assert ofe["paper_table1"] == 3511.6 and s.loc["SAC", "actual_mean"] == 17.5
    ratio = out["ratios"].iloc[0]
    assert (ratio["table1_ratio"], ratio["actual_ratio"]) == (2.0, 40 / 17.5)
    assert abs(ratio["paper_table1_ratio"] - 3511.6 / 3316.6) < 1e-9
    assert "| Hopper-v4 | SAC (OFE) | 2 | 50,000 | 40.0 (40,000) | 3511.6 | 40.0 ± 5.0 | [35.0, 45.0] |" in \
        (tmp_path / "report.md").read_text()


def test_report_skips_corrupt_and_missing_results_and_reads_runs_made_by_hand(tmp_path):
    write_run(tmp_path / "good", "Walker2d-v4", "TD3 (OFE)", "TD3", "ofe", 1, [1.0, 2.0])
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / "run.json").write_text(json.dumps({"env_id": "Walker2d-v4", "label": "TD3", "algo": "TD3",
                                                               "role": "raw", "seed": 1}))
    (tmp_path / "corrupt" / "evaluations.csv").write_text("global_step,return_mean\n10,oops\n")
    (tmp_path / "missing").mkdir()
    (tmp_path / "missing" / "config.json").write_text("{}")
    by_hand = tmp_path / "by_hand"
    write_run(by_hand, None, None, None, None, None, [3.0, 4.0], meta=False)
    (by_hand / "config.json").write_text(json.dumps({"command": ["ppo_ofe.py", "--no-ofe"], "args": {
        "env_id": "Hopper-v5", "seed": 3, "no_ofe": True, "horizon": 2048}}))
    out = report.report(str(tmp_path), window=100_000)
    assert out["runs"] == 2
    assert any("corrupt" in p and "skipped" in p for p in out["problems"])
    assert any("missing" in p and "no evaluations.csv" in p for p in out["problems"])
    methods = dict(zip(out["summary"]["method"], out["summary"]["env_id"]))
    assert methods == {"TD3 (OFE)": "Walker2d-v4", "PPO": "Hopper-v5"}
    assert "Skipped:" in (tmp_path / "report.md").read_text()


def test_report_command_refuses_a_missing_folder(tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "report.py"), str(tmp_path / "nope")],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "no such folder" in proc.stderr and "Traceback" not in proc.stderr


def test_throughput_quick_mode_times_every_script(tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "throughput.py"), "--quick", "--output",
                           str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    results = read_json(tmp_path / "throughput.json")["results"]
    assert set(results) == {"sac_ofe.py OFE", "sac_ofe.py raw", "td3_ofe.py OFE", "td3_ofe.py raw", "ppo_ofe.py OFE",
                            "ppo_ofe.py raw", "ml_sac.py model net 1/3"}
    assert all(r["sps_median"] > 0 and r["peak_mib"][0] > 100 for r in results.values())
    assert "| sac_ofe.py OFE |" in (tmp_path / "throughput.md").read_text()
