"""benchmark/: the smoke suite end to end (local and Ray), resume, failures, the plan (tests/test_report.py: the
report)."""

import os
import signal
import subprocess
import sys
import time

import pandas as pd
from conftest import ROOT, read_csv, read_json

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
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


def test_throughput_quick_mode_times_every_script(tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "throughput.py"), "--quick", "--output",
                           str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    results = read_json(tmp_path / "throughput.json")["results"]
    assert set(results) == {"sac_ofe.py OFE", "sac_ofe.py raw", "td3_ofe.py OFE", "td3_ofe.py raw", "ppo_ofe.py OFE",
                            "ppo_ofe.py raw", "ml_sac.py model net 1/3"}
    assert all(r["sps_median"] > 0 and r["peak_mib"][0] > 100 for r in results.values())
    assert "| sac_ofe.py OFE |" in (tmp_path / "throughput.md").read_text()
