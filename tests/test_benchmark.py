"""benchmark/: the smoke suite end to end (local and Ray), resume, failures, the plan (tests/test_report.py: the
report)."""

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import gymnasium as gym
import pandas as pd
import pytest
import torch
import tyro
from conftest import (
    ROOT,
    TINY_ARGS,
    harness,
    limit,
    load_script,
    read_csv,
    read_json,
    run_script,
    signal_at,
    smoke_suite,
    tensorboard_tags,
    tiny_run,
)

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import report  # noqa: E402
import run as harness_module  # noqa: E402
import suites  # noqa: E402


def run_py(capfd, *args, check=True):
    """benchmark/run.py's main on these flags in this process, as harness() gives back its process: for the plan
    (a dry run, or a refusal before any run starts), which needs no process of its own (test_a_plan_piped_into_head
    runs it as a person does)."""
    capfd.readouterr()
    try:
        code = harness_module.main(harness_module.parse(list(map(str, args))))
    except SystemExit as e:
        code = e.code
    out, err = capfd.readouterr()
    if isinstance(code, str):  # as Python prints a SystemExit's message, and exits 1
        err, code = err + code + "\n", 1
    if check and code:
        raise AssertionError(f"run.py exited {code}:\n{out[-2000:]}\n{err[-3000:]}")
    return SimpleNamespace(returncode=code or 0, stdout=out, stderr=err)


def check_smoke_results(results, methods=suites.SUITES["smoke"].methods, kept=False, seeds=(1, 2)):
    plan = [(m, s) for m in methods for s in seeds]
    for method, seed in plan:
        run_dir = results / "Hopper-v4" / method / f"seed{seed}"
        rows = read_csv(run_dir / "evaluations.csv")
        assert [int(r["global_step"]) for r in rows] == [200, 400], (method, seed)
        assert read_json(run_dir / "config.json")["args"]["exp_name"] == method.replace("-", "_")
        # every run writes one (at its first episode or rollout end from step 250 on); a finished run removes it
        assert (run_dir / "checkpoint.pt").exists() == kept, (method, seed)
        # the launcher's measure of the run's peak memory (a script with torch and MuJoCo: a few hundred MiB)
        assert 100 < read_json(run_dir / "run_summary.json")["peak_rss_mib"] < 4096, (method, seed)
    summary = pd.read_csv(results / "report.csv")
    assert len(summary) == len(methods) and set(summary["seeds"]) == {len(seeds)}
    label = suites.METHODS[methods[0]].label
    assert f"| Hopper-v4 | {label} | {len(seeds)} | 400 |" in (results / "report.md").read_text()
    assert (results / "curves.png").stat().st_size > 10_000
    long = pd.read_csv(results / "evaluations_long.csv")
    assert len(long) == 2 * len(plan) and set(long["method"]) == {suites.METHODS[m].label for m in methods}
    iqm = pd.read_csv(results / "aggregates.csv").query("measure == 'IQM'")
    assert set(iqm["method"]) == set(long["method"]) and (results / "profile.png").exists()


@pytest.mark.slow
def test_smoke_suite_end_to_end_and_a_second_time_does_no_work(shared):
    results, stdout = smoke_suite(shared)  # a copy of the suite's folder, elsewhere on disk than where it ran
    assert "12 to run" in stdout and "ETA" in stdout
    check_smoke_results(results)
    assert read_json(results / "summary.json")["failed"] == 0
    # their checkpoints removed, the finished runs still count as finished
    again = harness("--suite", "smoke", "--results-dir", results)
    assert "12 finished already, 0 to run" in again.stdout and "start:" not in again.stdout


@pytest.mark.slow
def test_smoke_suite_through_a_local_ray_instance(tmp_path):
    # Two of the smoke suite's methods (an off-policy and the on-policy script), one seed each: the local test above
    # runs them all, on both seeds
    results, methods = tmp_path / "smoke", ("sac-ofe", "ppo-ofe")
    proc = harness("--suite", "smoke", "--methods", *methods, "--seeds", 1, "--results-dir", results, "--launcher",
                   "ray", "--keep-checkpoints")
    assert "2 to run" in proc.stdout and "submitted" in proc.stdout
    check_smoke_results(results, methods, kept=True, seeds=(1,))


@pytest.mark.slow
def test_a_killed_harness_resumes_the_suite(tmp_path):
    results = tmp_path / "quick"
    # small networks (what is killed and resumed is the harness's bookkeeping: any network goes through it)
    small = ["--", "--ofe-layers", "2", "--ofe-units", "16", "--hidden-dim", "32"]
    cmd = [sys.executable, os.path.join(ROOT, "benchmark", "run.py"), "--suite", "smoke", "--methods", "sac-ofe",
           "--total-timesteps", "700", "--workers", "1", "--results-dir", str(results), *small]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    second = results / "Hopper-v4" / "sac-ofe" / "seed2"
    log = second / "log.txt"
    deadline = time.time() + 400
    # the evaluation of step 400 is past the first checkpoint (250-odd, at an episode's end) and before the second
    while not (log.exists() and "step 400/700" in log.read_text()) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # the harness; its run dies with it
    proc.wait()
    checkpoint = torch.load(second / "checkpoint.pt", weights_only=False)["step"]
    rows = read_csv(second / "evaluations.csv")
    assert 250 <= checkpoint < 400 and [r["global_step"] for r in rows] == ["200", "400"]
    assert read_json(second / "checkpoint.json") == {"step": checkpoint}  # the plan's step, beside the checkpoint

    again = harness("--suite", "smoke", "--methods", "sac-ofe", "--total-timesteps", 700, "--workers", 1,
                    "--results-dir", results, *small)
    assert "1 finished already, 1 to run" in again.stdout and "resume: Hopper-v4/sac-ofe/seed2" in again.stdout
    steps = [int(r["global_step"]) for r in read_csv(second / "evaluations.csv")]
    # each once: the row and the TensorBoard scalars the killed run wrote past its checkpoint are gone
    assert steps == [200, 400, 600, 700]  # the last off the grid: the final evaluation
    # its time is the run's own over both invocations (the harness saw the second's only: 400-odd of its 700 steps)
    summary = read_json(second / "run_summary.json")
    assert summary["seconds"] == round(float(read_csv(second / "evaluations.csv")[-1]["wall_time_s"]), 1)
    assert summary["peak_rss_mib"] > 100  # the invocation's that finished it
    assert [s for s, _ in tensorboard_tags(str(second))["charts/step_score"]] == steps
    assert not (second / "checkpoint.pt").exists()  # resumed from it, finished, removed
    assert not (second / "checkpoint.json").exists()


@pytest.mark.slow
def test_ctrl_c_stops_the_harness_and_its_runs_in_one_line(tmp_path):
    cmd = [sys.executable, os.path.join(ROOT, "benchmark", "run.py"), "--suite", "smoke", "--methods", "sac",
           "--seeds", "1", "--results-dir", str(tmp_path)]
    code, err, _ = signal_at(cmd, "start: Hopper-v4/sac/seed1")
    assert code == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("run.py: interrupted; ") and "same command" in err


# A stand-in for a training: on Ctrl-C it takes a second (closing its files) before its own line, as a script does
STAND_IN = """import sys, time
print("ready", flush=True)
try:
    time.sleep(120)
except KeyboardInterrupt:
    time.sleep(1)
    print("stand-in: interrupted; its checkpoint is kept", flush=True)
    sys.exit(130)
"""
# The local launcher running two stand-ins; it says when both are ready
TWO_RUNS = """import os, sys, time
sys.path.insert(0, "benchmark")
import launch
def progress(event, run, *_):
    log = os.path.join(run["run_dir"], "log.txt")
    while event == "start" and "ready" not in open(log).read():  # noqa: SIM115 (a poll: CPython closes it at once)
        time.sleep(0.05)
    print(event, run["key"], flush=True)
runs = [{"key": k, "run_dir": d, "command": [sys.executable, "-c", sys.argv[1]]} for k, d in enumerate(sys.argv[2:])]
try:
    launch.run_local(runs, 2, progress)
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_the_local_launcher_gives_each_runs_code_and_peak_memory(tmp_path):
    """Issue 58's peak memory of a run: each child's own (its VmHWM, read while it runs), not the largest child's
    so far."""
    import launch

    # the first writes 300 MiB and frees them: its peak, not what it holds at the end; each lives a second past it,
    # as a training lives past its peak (read every 0.2 s)
    commands = {"big": "import time; b = b'x' * (300 * 2**20); del b; time.sleep(1)",
                "small": "import sys, time; time.sleep(1); sys.exit(3)"}
    runs = []
    for key, code in commands.items():
        (tmp_path / key).mkdir()
        runs.append({"key": key, "run_dir": str(tmp_path / key), "command": [sys.executable, "-c", code]})
    ended = []
    results = launch.run_local(runs, 1, lambda event, run, *a: ended.append((event, run["key"], *a)))
    (big_code, big_s, _, big_peak), (small_code, _, _, small_peak) = results["big"], results["small"]
    assert (big_code, small_code) == (0, 3)
    assert 300 < big_peak < 600 and small_peak < 100  # the second ran after the first: its peak is its own
    assert ("end", "big", 0, big_s, big_peak) in ended


# the fast loop sends the terminal's Ctrl-C; the whole suite also a SIGINT to the harness alone (~4 s: its runs wait out
# their own line's grace)
@pytest.mark.parametrize("group", [True, pytest.param(False, marks=pytest.mark.slow)],
                         ids=["terminal's Ctrl-C", "SIGINT to the harness alone"])
def test_ctrl_c_lets_each_run_end_in_its_own_line(tmp_path, group):
    dirs = [tmp_path / "a", tmp_path / "b"]
    for d in dirs:
        d.mkdir()
    cmd = [sys.executable, "-c", TWO_RUNS, STAND_IN, *map(str, dirs)]
    code, err, _ = signal_at(cmd, "start 1", group=group, timeout=60)
    assert code == 130, err
    for d in dirs:  # a SIGTERM on the Ctrl-C's heels cut the stand-in before its line
        assert (d / "log.txt").read_text().splitlines()[-1] == "stand-in: interrupted; its checkpoint is kept"


# A stand-in that says each signal it gets: SIGINT it notes and goes on, SIGTERM it notes and ends on
SAYS_SIGNALS = """import signal, sys, time
signal.signal(signal.SIGINT, lambda *_: print("SIGINT", flush=True))
signal.signal(signal.SIGTERM, lambda *_: (print("SIGTERM", flush=True), sys.exit(143)))
print("ready", flush=True)
time.sleep(60)
"""


def test_a_sigterm_to_the_harness_reaches_its_runs_as_sigterm_once():
    """Stopped by a SIGTERM, the launcher passes SIGTERM on (a run that ignores Ctrl-C, as a script's background
    job does, must not wait out a Ctrl-C's grace), and sends it once: a second would cut the run's own line."""
    import launch

    proc = subprocess.Popen([sys.executable, "-c", SAYS_SIGNALS], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "ready\n"
        launch.stop([proc], signal.SIGTERM, own_line_s=0.1, grace_s=30, term_s=30)
        assert proc.returncode == 143
        assert proc.stdout.read().splitlines() == ["SIGTERM"]
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


@pytest.mark.slow
def test_a_sigterm_stops_a_background_harness_and_its_runs_in_their_lines(tmp_path):
    """A harness started as a script's background job (SIGINT ignored, inherited by its runs) and stopped with
    `kill`: each run ends in its own line, the harness in its own, with SIGTERM's status."""
    # a run long enough to outlast the harness's wait for its own line (launch.stop's own_line_s)
    cmd = [sys.executable, os.path.join(ROOT, "benchmark", "run.py"), "--suite", "smoke", "--methods", "sac",
           "--seeds", "1", "--results-dir", str(tmp_path), "--", "--total-timesteps", "100000"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: (os.setpgrp(), signal.signal(signal.SIGINT, signal.SIG_IGN)))
    try:
        for line in proc.stdout:
            if "start: Hopper-v4/sac/seed1" in line:
                break
        log = tmp_path / "Hopper-v4" / "sac" / "seed1" / "log.txt"
        # the run's handlers are set by its first progress line (a harness that ended first fails below, not hangs)
        while "step " not in log.read_text() and proc.poll() is None:
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGTERM)  # the harness alone, as `kill <pid>` does
        _, err = proc.communicate(timeout=limit(120))
    finally:
        proc.kill()
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("run.py: terminated; ")
    assert log.read_text().strip().splitlines()[-1].startswith("sac_ofe.py: terminated; ")


@pytest.mark.parametrize("ignores", [("SIGINT",), ("SIGINT", "SIGTERM")])
def test_a_run_that_ignores_ctrl_c_is_terminated_and_then_killed(ignores):
    import launch

    code = "; ".join(f"signal.signal(signal.{name}, signal.SIG_IGN)" for name in ignores)
    proc = subprocess.Popen([sys.executable, "-c", f"import signal, time; {code}; print('ready', flush=True); "
                             "time.sleep(60)"], stdout=subprocess.PIPE)
    sentinel = lambda signum, frame: None  # noqa: E731
    previous = signal.signal(signal.SIGINT, sentinel)
    try:
        proc.stdout.readline()
        launch.stop([proc], own_line_s=0.1, grace_s=0.5, term_s=0.5)
        assert proc.returncode == (-signal.SIGKILL if "SIGTERM" in ignores else -signal.SIGTERM)
        assert signal.getsignal(signal.SIGINT) is sentinel  # the caller's Ctrl-C handler is its own again
    finally:
        signal.signal(signal.SIGINT, previous)
        proc.kill()
        proc.wait()
        proc.stdout.close()


def test_the_eta_counts_the_runs_under_way_and_the_pace_of_the_finished_ones():
    now = 1000.0
    # before any run ends: the plan's estimates; the running one has 50 s left, so the second pending one starts
    # then, on that worker, and ends at 150 s
    assert harness_module.eta_s([], [(100, now - 50, False)], [(100, False), (100, False)], 2, now) == 150
    # a short run ended on time while a long one ran beside it: the long one has 200 s left, the next one 300 s on
    # the free worker (the ETA once divided the time so far by the finished runs' estimates alone: 600 s here)
    assert harness_module.eta_s([(100, 100, False)], [(300, now - 100, False)], [(300, False)], 2, now) == 300
    # the finished runs took twice their estimates: so will the rest
    assert harness_module.eta_s([(100, 200, False)], [], [(100, False)], 1, now) == 200
    assert harness_module.eta_s([(100, 200, False)], [(100, now - 500, False)], [], 1, now) == 0  # overdue
    # one run is not shared among workers: one of 400 s left on 4 workers is 400 s, not 100
    assert harness_module.eta_s([], [], [(400, False)], 4, now) == 400
    assert harness_module.hms(30 * 3600 + 61) == "30:01:01"  # past a day, as it is


def test_the_eta_scales_a_measured_estimate_only_by_the_measured_runs_pace():
    now = 1000.0
    # a table-estimated run took twice its estimate; a run whose estimate is this machine's own speed (finished
    # runs on this CPU, or its own evaluations) is not slowed again by it (it once was: 400 s here)
    assert harness_module.eta_s([(100, 200, False)], [], [(200, True)], 1, now) == 200
    assert harness_module.eta_s([(100, 200, False)], [(200, now - 50, True)], [], 1, now) == 150
    # the table's runs still take the table's pace, and measured runs the measured runs' pace
    assert harness_module.eta_s([(100, 200, False)], [], [(100, False)], 1, now) == 200
    assert harness_module.eta_s([(100, 150, True)], [], [(100, True), (100, False)], 1, now) == 250


def test_a_resumable_run_counts_in_the_plan_for_the_steps_it_has_left(tmp_path, capfd):
    steps = 1_000_000  # hours enough to read in the plan's one decimal
    flags = ["--suite", "short", "--envs", "Hopper-v4", "--methods", "sac", "--seeds", "1", "--total-timesteps",
             str(steps), "--results-dir", str(tmp_path), "--dry-run"]
    whole = float(re.search(r"about ([0-9.]+) CPU-hours", run_py(capfd, *flags).stdout)[1])
    run_dir = tmp_path / "Hopper-v4" / "sac" / "seed1"
    run_dir.mkdir(parents=True)
    (run_dir / "checkpoint.pt").write_bytes(b"")
    (run_dir / "evaluations.csv").write_text(f"global_step,return_mean\n{steps // 2},1.0\n")
    out = run_py(capfd, *flags).stdout
    assert "# Hopper-v4/sac/seed1: resumable" in out
    assert float(re.search(r"about ([0-9.]+) CPU-hours", out)[1]) == pytest.approx(whole / 2, abs=0.051)
    # the checkpoint's own step, where the scripts wrote it beside checkpoint.pt, comes before the last evaluation's
    (run_dir / "checkpoint.json").write_text(json.dumps({"step": steps // 4}))
    out = run_py(capfd, *flags).stdout
    assert float(re.search(r"about ([0-9.]+) CPU-hours", out)[1]) == pytest.approx(whole * 3 / 4, abs=0.051)
    for bad in ("{not json", '{"step": "half"}', "[]", '{"step": -5}'):  # else the last evaluation's, as before
        (run_dir / "checkpoint.json").write_text(bad)
        out = run_py(capfd, *flags).stdout
        assert float(re.search(r"about ([0-9.]+) CPU-hours", out)[1]) == pytest.approx(whole / 2, abs=0.051), bad


def test_a_resumed_run_that_has_learnt_a_while_counts_at_its_own_speed(tmp_path, capfd):
    # a CPU model's table figure can be off twice over: a run with evaluations past its random phase (10k steps)
    # has measured its own speed; the pre-training (between 10k and its first row past it) is behind it
    flags = ["--suite", "short", "--envs", "Hopper-v4", "--methods", "sac", "--seeds", "1", "--total-timesteps",
             "1000000", "--results-dir", str(tmp_path), "--dry-run"]
    run_dir = tmp_path / "Hopper-v4" / "sac" / "seed1"
    run_dir.mkdir(parents=True)
    (run_dir / "checkpoint.pt").write_bytes(b"")
    (run_dir / "evaluations.csv").write_text("global_step,return_mean,wall_time_s\n5000,1,10\n10000,1,900\n"
                                             "20000,2,1100\n40000,3,2100\n")
    assert harness_module.own_sps(str(run_dir), 10_000) == 20.0  # 20k steps in 1,000 s
    out = run_py(capfd, *flags).stdout
    hours = (1_000_000 - 40_000) / 20.0 / 3600  # 13.3
    assert f"about {hours:.1f} CPU-hours" in out and "; 1 resumed at the speed of its own evaluations so far" in out
    # one row past the random phase is no speed: the table's figure stands
    (run_dir / "evaluations.csv").write_text("global_step,return_mean,wall_time_s\n10000,1,900\n20000,2,1100\n")
    assert harness_module.own_sps(str(run_dir), 10_000) is None
    assert "resumed at the speed" not in run_py(capfd, *flags).stdout


def test_a_run_whose_checkpoint_is_gone_says_it_starts_again_from_step_0(tmp_path, capfd, monkeypatch):
    # a replaced machine leaves a checkout the small files (evaluations.csv, run.json) and no checkpoint.pt: the plan
    # and the start line say what starting anew throws away
    flags = ["--suite", "short", "--envs", "Hopper-v4", "--methods", "sac", "--seeds", "1", "2", "--total-timesteps",
             "50000", "--results-dir", str(tmp_path)]
    run_dir = tmp_path / "Hopper-v4" / "sac" / "seed1"
    run_dir.mkdir(parents=True)
    (run_dir / "evaluations.csv").write_text("global_step,return_mean\n5000,1.0\n20000,2.0\n")
    said = "(its evaluations reach step 20,000, but no checkpoint is left: it starts again from step 0)"
    out = run_py(capfd, *flags, "--dry-run").stdout.splitlines()
    assert f"# Hopper-v4/sac/seed1: new {said}" in out and "# Hopper-v4/sac/seed2: new" in out  # seed 2 never ran
    started = []

    def launcher(runs, workers, progress, still_to_run):  # starts nothing: each run "fails" at once
        for run in runs:
            started.append(run["command"])
            progress("start", run)
            progress("end", run, 1, 0.0)
        return {run["key"]: (1, 0.0, "", None) for run in runs}

    monkeypatch.setattr(harness_module.launch, "run_local", launcher)
    out = run_py(capfd, *flags, check=False).stdout
    assert f"start {said}: Hopper-v4/sac/seed1" in out and "] start: Hopper-v4/sac/seed2" in out
    assert all("--overwrite" in command for command in started)


def test_the_plan_gives_a_lone_run_its_whole_time_on_any_number_of_workers(tmp_path, capfd):
    # one run of about 3 CPU-hours on 4 workers takes about 3 h, not 3/4 h: a run is not split over workers
    out = run_py(capfd, "--suite", "short", "--envs", "Hopper-v4", "--methods", "sac", "--seeds", "1",
                 "--total-timesteps", 1_000_000, "--results-dir", tmp_path, "--workers", 4, "--dry-run").stdout
    plan = re.search(r"suite short: 1 run, 0 finished already, 1 to run \(about ([0-9.]+) CPU-hours, ([0-9.]+) h on "
                     r"4 workers", out)
    assert plan, out.splitlines()[0]
    assert float(plan[1]) > 1 and plan[1] == plan[2]


@pytest.mark.slow
def test_a_failing_run_is_reported_and_the_others_go_on(tmp_path):
    results = tmp_path / "mixed"
    # a flag every run gets that Walker2d-v4 (17-d) takes and the script refuses on Hopper-v4 (11-d) when its run
    # starts: the plan refuses what no run of a task could take (a discrete action space), not this. 300 steps (the
    # suite's 400 less 100 learning steps): evaluations at 200 and at the end
    proc = harness("--suite", "smoke", "--methods", "sac", "--seeds", 1, "--envs", "Walker2d-v4", "Hopper-v4",
                   "--total-timesteps", 300, "--results-dir", results, "--", "--ofe-target-dim", "12", check=False)
    assert proc.returncode == 1
    assert "1 of 2 runs failed" in proc.stderr and "--ofe-target-dim must lie in [1, 11]" in proc.stderr
    assert len(read_csv(results / "Walker2d-v4" / "sac" / "seed1" / "evaluations.csv")) == 2
    failures = read_json(results / "summary.json")["failures"]
    assert list(failures) == ["Hopper-v4/sac/seed1"] and "[1, 11]" in failures["Hopper-v4/sac/seed1"]["log_tail"]
    # a later invocation that runs something else keeps the failure on record beside its own (empty) list
    harness("--suite", "smoke", "--methods", "sac", "--seeds", 2, "--envs", "Walker2d-v4", "--total-timesteps", 300,
            "--results-dir", results, "--", "--ofe-target-dim", "12")
    summary = read_json(results / "summary.json")
    assert summary["failures"] == {} and list(summary["failures_so_far"]) == ["Hopper-v4/sac/seed1"]
    assert set(summary["durations_s"]) == {"Walker2d-v4/sac/seed1", "Hopper-v4/sac/seed1", "Walker2d-v4/sac/seed2"}


def planned(stdout):
    """The dry run's commands, each split as a POSIX shell splits the line pasted: after the plan's summary, each
    run is a comment line with its state and a line with its command, whole."""
    lines = stdout.splitlines()[1:]
    assert len(lines) % 2 == 0 and all(line.startswith("# ") for line in lines[::2]), lines[:4]
    return [shlex.split(line) for line in lines[1::2]]


@pytest.mark.slow  # a fresh interpreter and a pipe (~4 s): the whole suite's
def test_a_plan_piped_into_head_ends_without_a_traceback():
    proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "benchmark", "run.py"), "--suite", "paper",
                             "--dry-run"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert proc.stdout.readline().startswith("suite paper: 200 runs")
    proc.stdout.close()  # as `| head -1` does, with some 400 lines still to print
    err = proc.stderr.read()
    proc.wait(timeout=limit(120))
    assert "Traceback" not in err and "BrokenPipeError" not in err, err[-2000:]
    # the plan builds HalfCheetah for its sizes: MuJoCo's note on its XML is not a new user's first line
    assert "WARNING" not in err, err[:300]


def test_the_estimate_uses_this_cpus_speeds_and_names_the_cpu_they_come_from_on_another_machine(tmp_path):
    assert harness_module.speed_note(suites.EST_CPU) == "" and harness_module.speed_note("AMD EPYC") == ""
    note = harness_module.speed_note("Zen 9 Engineering Sample")
    assert suites.EST_CPU in note and "Zen 9 Engineering Sample" in note
    ppo, sac = suites.METHODS["ppo-ofe"], suites.METHODS["sac"]
    assert suites.estimated_sps(ppo, "AMD EPYC") == 145 and suites.estimated_sps(ppo) == 200
    assert suites.estimated_sps(sac, "AMD EPYC") == 61 and suites.estimated_sps(sac, "Zen 9 Engineering Sample") == 90
    # the plan's costs are this machine's: 150k steps of PPO (OFE) at its CPU's speed (a folder of no runs)
    runs = harness_module.plan(harness_module.parse(["--suite", "ppo-arms", "--methods", "ppo-ofe", "--seeds", "1",
                                                     "--results-dir", str(tmp_path)]))
    assert runs[0]["cost_s"] == pytest.approx(150_000 / suites.estimated_sps(ppo, report.cpu_name()))



def test_humanoids_estimate_is_its_measured_share_of_the_tables(tmp_path):
    """Humanoid-v4's 376-d observation and 8-layer OFENet run at two thirds of the small tasks' speed (issue 58): the
    plan of a suite that names it counts its runs' hours at its own speed, the other tasks' at the table's."""
    ofe, raw = suites.METHODS["sac-ofe"], suites.METHODS["sac"]
    assert suites.estimated_sps(ofe, "AMD EPYC", "Humanoid-v4") == pytest.approx(13.9)
    assert suites.estimated_sps(raw, "AMD EPYC", "Humanoid-v4") == pytest.approx(40.6)
    assert suites.estimated_sps(ofe, "AMD EPYC", "Hopper-v4") == 21
    runs = harness_module.plan(harness_module.parse(["--suite", "humanoid", "--seeds", "1", "--results-dir",
                                                     str(tmp_path)]))
    cost = {run["method"]: run["cost_s"] for run in runs}
    cpu = report.cpu_name()
    assert cost == pytest.approx({m: 300_000 / suites.estimated_sps(suites.METHODS[m], cpu, "Humanoid-v4")
                                  for m in ("sac-ofe", "sac")})
    assert cost["sac-ofe"] > 300_000 / suites.estimated_sps(ofe, cpu) * 1.5
    command = {run["method"]: run["command"] for run in runs}  # the paper's depth for Humanoid
    assert command["sac-ofe"][command["sac-ofe"].index("--ofe-layers") + 1] == "8"
    assert "--ofe-layers" not in command["sac"] and "--no-ofe" in command["sac"]


def test_the_estimate_takes_the_suites_finished_runs_speed_on_this_cpu(tmp_path):
    """A CPU model's table figure can be off twice over (the AMD EPYC ran at two speeds): a task and method's
    finished runs in the suite's folder, on this CPU model, give their median SPS instead."""
    def summary(env_id, seed, text):
        path = tmp_path / env_id / "ppo-ofe" / f"seed{seed}" / "run_summary.json"
        path.parent.mkdir(parents=True)
        path.write_text(text)

    cpu = report.cpu_name()
    summary("Hopper-v4", 7, json.dumps({"sps": 300.0, "cpu": cpu}))
    summary("Hopper-v4", 8, json.dumps({"sps": 800.0, "cpu": cpu}))  # the median, not the mean (500)
    summary("Hopper-v4", 9, json.dumps({"sps": 400.0, "cpu": cpu}))
    summary("Hopper-v4", 10, json.dumps({"sps": 1.0, "cpu": "another CPU"}))  # not this machine's
    summary("Walker2d-v4", 7, "{not json")  # no measurement: the table's figure stands
    runs = harness_module.plan(harness_module.parse(["--suite", "ppo-arms", "--methods", "ppo-ofe", "--seeds", "1",
                                                     "--results-dir", str(tmp_path)]))
    cost = {run["env_id"]: run["cost_s"] for run in runs}
    table = suites.estimated_sps(suites.METHODS["ppo-ofe"], cpu)
    assert cost == pytest.approx({"Hopper-v4": 150_000 / 400.0, "Walker2d-v4": 150_000 / table})
    assert harness_module.measured_note(runs) == (
        "; 1 of them at the speed of the same task and method's finished runs on this CPU")
    assert harness_module.measured_note([run for run in runs if run["env_id"] == "Walker2d-v4"]) == ""

def test_the_estimate_takes_other_suites_finished_runs_of_the_same_command_bar_seed_and_temperature(tmp_path):
    """medium-alpha's methods had no finished run of their own, so its plan took the table's figure, half what
    medium's runs of the same commands (alpha tuned) made: a finished run in a folder beside the suite's, on this
    CPU model, whose command differs only in the seed, names, folder and temperature, gives its speed."""
    cpu = report.cpu_name()

    def plan(suite, method, *more):
        return harness_module.plan(harness_module.parse(
            ["--suite", suite, "--methods", method, "--envs", "Walker2d-v4", "--seeds", "1",
             "--results-dir", str(tmp_path / suite), *more]))

    def finished(suite, method, seed, sps, on=cpu, *more):
        run = dict(plan(suite, method, "--seeds", str(seed), *more)[0])
        folder = tmp_path / suite / "Walker2d-v4" / method / f"seed{seed}"
        folder.mkdir(parents=True)
        (folder / "run.json").write_text(json.dumps({"command": run["command"] + ["--resume"]}))
        (folder / "run_summary.json").write_text(json.dumps({"sps": sps, "cpu": on}))

    finished("medium", "sac", 1, 60.0)
    finished("medium", "sac", 2, 70.0)
    finished("medium", "sac", 3, 1.0, "another CPU")  # not this machine's
    finished("short", "sac", 1, 500.0)  # 50k steps, not 300k: another command
    finished("medium", "sac-ofe", 1, 20.0)
    runs = plan("medium-alpha", "sac-alpha0.2")
    assert runs[0]["cost_s"] == pytest.approx(300_000 / 65.0) and runs[0]["speed_from"] == "alike"
    assert harness_module.measured_note(runs) == ("; 1 at the speed of other suites' finished runs of the same "
                                                  "command bar the seed and temperature on this CPU")
    ofe = plan("medium-alpha", "sac-ofe-alpha0.2")[0]
    assert ofe["cost_s"] == pytest.approx(300_000 / 20.0)
    # another depth is another command: the table's figure
    deeper = plan("medium-alpha", "sac-ofe-alpha0.2", "--", "--ofe-layers", "8")[0]
    assert deeper["speed_from"] == "table"
    # the suite's own finished runs of the task and method come first
    finished("medium-alpha", "sac-alpha0.2", 2, 30.0)
    own = plan("medium-alpha", "sac-alpha0.2")[0]
    assert own["cost_s"] == pytest.approx(300_000 / 30.0) and own["speed_from"] == "finished"


def test_dry_run_prints_every_command_quoted_with_its_interpreter_and_the_cost(tmp_path, capfd):
    proc = run_py(capfd, "--suite", "paper", "--dry-run", "--results-dir", tmp_path)
    assert "200 runs" in proc.stdout and "CPU-hours" in proc.stdout and "GiB with --keep-checkpoints" in proc.stdout
    assert proc.stdout.startswith("suite paper:")  # MuJoCo quiet on stderr: test_a_plan_piped_into_head (a process)
    assert sum(line.startswith("# ") and line.endswith(": new") for line in proc.stdout.splitlines()) == 200
    lines = [line for line in proc.stdout.splitlines() if line.startswith(shlex.quote(sys.executable) + " ")]
    assert len(lines) == 200
    commands = planned(proc.stdout)
    assert all(c[0] == sys.executable and c[-1] == "--overwrite" for c in commands)
    ant = [c for c in commands if "Ant-v4" in c and c[1].endswith("sac_ofe.py") and "--no-ofe" not in c]
    assert ant and all(c[c.index("--env-kwargs") + 1] == '{"use_contact_forces": true}' and
                       c[c.index("--ofe-layers") + 1] == "6" for c in ant)
    assert all(c[c.index("--ofe-layers") + 1] == "8" for c in commands if "Humanoid-v4" in c
               and c[1].endswith("ppo_ofe.py") and "--no-ofe" not in c)
    # pasted into bash, the line gives the same words: the JSON stays one argument
    line = next(line for line in lines if "Ant-v4" in line)
    words = subprocess.run(["bash", "-c", f"printf '%s\\n' {line}"], capture_output=True, text=True).stdout
    assert '{"use_contact_forces": true}' in words.splitlines()
    # one exp_name per method, as CleanRL names its runs
    names = {(c[1].rsplit("/", 1)[1], "--no-ofe" in c): c[c.index("--exp-name") + 1] for c in commands
             if "--ml-size" not in c}
    assert names == {("sac_ofe.py", False): "sac_ofe", ("sac_ofe.py", True): "sac", ("td3_ofe.py", False): "td3_ofe",
                     ("td3_ofe.py", True): "td3", ("ppo_ofe.py", False): "ppo_ofe", ("ppo_ofe.py", True): "ppo"}
    bad = run_py(capfd, "--suite", "paper", "--methods", "sac-oof", "--dry-run", check=False)
    assert bad.returncode != 0 and "unknown method 'sac-oof'" in bad.stderr and "Traceback" not in bad.stderr
    for flags in (("--suite", "papr"), ("--suite=papr",)):
        bad = run_py(capfd, *flags, "--dry-run", check=False)
        assert bad.returncode != 0 and bad.stderr.splitlines() == [
            f"run.py: error: unknown suite 'papr'; the suites are: {', '.join(suites.SUITES)}"], bad.stderr


def test_dry_run_forwards_the_flags_after_the_double_dash_and_estimates_the_disk(tmp_path, capfd):
    base = ("--suite", "paper", "--envs", "Humanoid-v4", "--methods", "sac", "td3", "--seeds", 1, "--workers", 1,
            "--dry-run", "--results-dir", tmp_path)
    # SAC and TD3 on Humanoid (376-d observation, 17-d action), 1M transitions: each
    # 1e6 x (2 x 376 + 17 + 2) x 4 bytes + 64 MiB = 2.94 GiB; one worker holds one at a time
    proc = run_py(capfd, *base)
    assert "at most 2.9 GiB of checkpoints at once" in proc.stdout
    assert "(5.9 GiB with --keep-checkpoints)" in proc.stdout
    assert "at most 5.9 GiB of checkpoints, all kept" in run_py(capfd, *base, "--keep-checkpoints").stdout
    proc = run_py(capfd, *base, "--", "--cuda", "--buffer-size", 100_000)
    commands = planned(proc.stdout)
    assert len(commands) == 2 and all(c[-6:-3] == ["--cuda", "--buffer-size", "100000"] for c in commands)
    assert "at most 0.3 GiB" in proc.stdout and "(0.7 GiB with" in proc.stdout  # 1e5 transitions: 0.29 + 0.06 GiB


def test_the_plans_checkpoint_sizes_are_the_scripts_own():
    for script, flags in (("sac_ofe.py", []), ("sac_ofe.py", ["--buffer-size", "5000"]), ("td3_ofe.py", ["--no-ofe"]),
                          ("ml_sac.py", ["--ml-size", "third"]), ("ppo_ofe.py", []), ("ppo_ofe.py", ["--no-ofe"]),
                          ("ppo_ofe.py", ["--ofe-buffer-size", "7000"])):
        module = load_script(script)
        args = tyro.cli(module.Args, args=["--total-timesteps", "20000", *flags],
                        config=(tyro.conf.FlagCreatePairsOff,))
        assert suites.checkpoint_bytes(script, flags, 20_000, 17, 6) == module.checkpoint_bytes(args, 17, 6), script


@pytest.mark.slow
@pytest.mark.parametrize("script", ["sac_ofe.py", "ppo_ofe.py"])
def test_a_real_checkpoint_is_its_replay_and_fits_the_estimate(shared, script):
    out, _ = shared.run(*tiny_run(script, "Hopper-v4", "--checkpoint-frequency", "100"))  # PPO's: test_evaluate.py's
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    replay = state["replay"]["data"]
    stored = replay.numel() * replay.element_size()
    module = load_script(script)
    args = module.Args(**{**state["args"], "total_timesteps": len(replay)})  # a replay of that many, full
    assert replay.shape[1] == 2 * 11 + 3 + 2 and module.checkpoint_bytes(args, 11, 3) - 64 * 2**20 == stored
    size = (out / "checkpoint.pt").stat().st_size
    assert stored < size < stored + 16 * 2**20  # the networks and optimisers: a few MB beside the replay


def test_the_documented_checkpoint_sizes_are_the_scripts_estimates():
    """"108 MB for Hopper, ..., 3.1 GB for Humanoid at 1M steps": each script's estimate at its defaults (1M steps,
    a replay of 1M), less the 64 MiB it allows for the networks and optimisers."""
    text = " ".join(open(os.path.join(ROOT, "docs", "reference.md")).read().split())  # what a checkpoint holds
    sizes = re.search(r"so (\d.*?) at 1M steps", text).group(1).split(", ")
    tasks = {"Hopper": [("Hopper-v4", {})], "HalfCheetah and Walker2d": [("HalfCheetah-v4", {}), ("Walker2d-v4", {})],
             "Ant (111-d)": [("Ant-v4", {"use_contact_forces": True})], "Humanoid": [("Humanoid-v4", {})]}
    assert [size.split(" for ", 1)[1] for size in sizes] == list(tasks)
    for size in sizes:
        number, unit = size.split(" for ")[0].split()
        for env_id, kwargs in tasks[size.split(" for ", 1)[1]]:
            env = gym.make(env_id, **kwargs)
            dims = env.observation_space.shape[0], env.action_space.shape[0]
            for script in ("sac_ofe.py", "td3_ofe.py", "ml_sac.py", "ppo_ofe.py"):
                module = load_script(script)
                replay = module.checkpoint_bytes(module.Args(), *dims) - 64 * 2**20
                decimals = len(number.partition(".")[2])
                assert f"{replay / {'MB': 1e6, 'GB': 1e9}[unit]:.{decimals}f}" == number, (script, env_id, replay)


def test_a_finished_run_stays_finished_without_its_checkpoint_and_an_old_run_resumes_with_its_name(tmp_path, capfd):
    run = {"run_dir": str(tmp_path), "steps": 600}
    (tmp_path / "evaluations.csv").write_text("global_step,return_mean\n200,1.0\n400,2.0\n")
    (tmp_path / "checkpoint.pt").write_bytes(b"x")
    assert harness_module.status(run) == "resumable"
    harness_module.remove_checkpoint(run)  # not finished: its checkpoint is kept to resume from
    assert (tmp_path / "checkpoint.pt").exists()
    with open(tmp_path / "evaluations.csv", "a") as f:
        f.write("600,3.0\n")
    # the last row is written before model.pt: a run killed between the two has not finished
    assert harness_module.status(run) == "resumable"
    (tmp_path / "model.pt").write_bytes(b"x")
    harness_module.remove_checkpoint(run)
    assert not (tmp_path / "checkpoint.pt").exists() and harness_module.status(run) == "finished"
    # a run begun by the harness of before (exp_name sac_ofe for SAC too) resumes under that name, as --resume needs
    old = tmp_path / "suite" / "Hopper-v4" / "sac" / "seed1"
    old.mkdir(parents=True)
    (old / "checkpoint.pt").write_bytes(b"x")
    (old / "config.json").write_text(json.dumps({"args": {"exp_name": "sac_ofe"}}))
    proc = run_py(capfd, "--suite", "quick", "--envs", "Hopper-v4", "--seeds", 1, "--dry-run", "--results-dir",
                   tmp_path / "suite")
    commands = {c[c.index("--output-dir") + 1].split("/")[-2]: c for c in planned(proc.stdout)}
    assert commands["sac"][commands["sac"].index("--exp-name") + 1] == "sac_ofe" and commands["sac"][-1] == "--resume"
    assert commands["sac-ofe"][-1] == "--overwrite"


def test_a_run_that_another_process_is_training_is_left_to_it(tmp_path, capfd):
    import run_utils as ru

    run_dir = tmp_path / "suite" / "Hopper-v4" / "sac-ofe" / "seed1"
    run_dir.mkdir(parents=True)
    (run_dir / "checkpoint.pt").write_bytes(b"x")  # resumable, were nobody training it
    run = {"run_dir": str(run_dir), "steps": 600}
    ru.hold_run_lock(str(run_dir))  # this test's process is the training that writes it
    try:
        assert harness_module.status(run) == "running"
        proc = run_py(capfd, "--suite", "quick", "--envs", "Hopper-v4", "--seeds", 1, "--dry-run", "--results-dir",
                       tmp_path / "suite")
        assert "# Hopper-v4/sac-ofe/seed1: running" in proc.stdout
        assert "0 finished already, 1 running in another process (left to it), 1 to run" in proc.stdout
    finally:
        ru.release_run_lock(str(run_dir))
    assert harness_module.status(run) == "resumable"

    @ru.one_line_errors
    def refused_main():  # a training that takes its directory and then refuses: the directory is free again
        ru.hold_run_lock(str(run_dir))
        assert harness_module.running_elsewhere(str(run_dir))
        ru.fail("refused")
    with pytest.raises(SystemExit):
        refused_main()
    assert not harness_module.running_elsewhere(str(run_dir)) and not ru._held_locks


@pytest.mark.slow  # a training of its own (~4 s): the whole suite's
def test_a_second_training_into_a_directory_being_written_is_refused_in_one_line(tmp_path):
    import run_utils as ru

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes(b"x")
    ru.hold_run_lock(str(run_dir))  # this test's process is the training that writes it
    try:  # a second training into it, as a harness would start it: one line, and nothing of the first replaced
        proc = run_script("sac_ofe.py", "--env-id", "Hopper-v4", *TINY_ARGS["sac_ofe.py"], "--output-dir", run_dir,
                          "--overwrite", check=False)
        assert proc.returncode == 1 and "Traceback" not in proc.stderr
        assert f"{run_dir} is being written by another training: let it finish" in proc.stderr
        assert (run_dir / "checkpoint.pt").read_bytes() == b"x"
    finally:
        ru.release_run_lock(str(run_dir))


def test_a_run_that_another_process_takes_up_after_the_plan_is_skipped_when_its_turn_comes(tmp_path, capsys):
    import run_utils as ru

    args = harness_module.parse(["--suite", "smoke", "--methods", "sac-ofe", "--seeds", "1", "--workers", "1",
                                 "--results-dir", str(tmp_path)])
    runs = harness_module.plan(args)
    states = {run["key"]: harness_module.status(run) for run in runs}
    assert list(states.values()) == ["new"]
    os.makedirs(runs[0]["run_dir"])
    ru.hold_run_lock(runs[0]["run_dir"])  # a second harness starts it between this one's plan and its launch
    try:
        failures = harness_module.launch_and_summarize(args, runs, runs, states, 1)
    finally:
        ru.release_run_lock(runs[0]["run_dir"])
    assert failures == {}
    assert "1 skipped" in capsys.readouterr().out and not os.path.exists(os.path.join(runs[0]["run_dir"], "log.txt"))
    assert read_json(tmp_path / "summary.json")["durations_s"] == {}


@pytest.mark.slow
def test_throughput_quick_mode_times_every_script(tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "throughput.py"), "--quick", "--output",
                           str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=limit(900))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    results = read_json(tmp_path / "throughput.json")["results"]
    assert set(results) == {"sac_ofe.py OFE", "sac_ofe.py raw", "td3_ofe.py OFE", "td3_ofe.py raw", "ppo_ofe.py OFE",
                            "ppo_ofe.py raw", "ml_sac.py model net 1/3"}
    assert all(r["sps_median"] > 0 and r["peak_mib"][0] > 100 for r in results.values())
    assert "| sac_ofe.py OFE |" in (tmp_path / "throughput.md").read_text()


def test_throughputs_main_table_times_the_ofenet_and_observation_a_suite_runs_on_the_task():
    """Humanoid's timing (issue 58) is of the paper's 8-layer OFENet, Ant's of the 111-d observation, each alone and
    beside --beside runs; Hopper's main table keeps its names (6 layers: the script's default)."""
    import throughput

    names = lambda configs: [(c["name"], c["flags"], c["beside"]) for c in configs]
    humanoid = throughput.Args(env_id="Humanoid-v4", scripts=("sac_ofe.py",), compile=False, beside=(0, 1))
    assert names(throughput.main_configs(humanoid)) == [
        ("sac_ofe.py OFE, no load started", ["--ofe-layers", "8"], 0),
        ("sac_ofe.py raw, no load started", ["--no-ofe"], 0),
        ("sac_ofe.py OFE, beside 1 run", ["--ofe-layers", "8"], 1), ("sac_ofe.py raw, beside 1 run", ["--no-ofe"], 1)]
    ant = throughput.Args(env_id="Ant-v4", scripts=("sac_ofe.py",), compile=False, beside=(0,))
    assert names(throughput.main_configs(ant))[0] == (
        "sac_ofe.py OFE", ["--env-kwargs", '{"use_contact_forces": true}', "--ofe-layers", "6"], 0)
    hopper = throughput.Args(scripts=("sac_ofe.py",), beside=(0,))
    assert [c["name"] for c in throughput.main_configs(hopper)] == [
        "sac_ofe.py OFE", "sac_ofe.py OFE compiled", "sac_ofe.py raw", "sac_ofe.py raw compiled"]


# CleanRL's sac_continuous_action.py as throughput.py reads it: "SPS: int(global_step / elapsed)" every 100 steps
# once learning has started; this one takes 1 ms a random step and 20 ms a learning step (50 SPS while learning)
FAKE_CLEANRL = """
import sys
total, start = (int(sys.argv[sys.argv.index(flag) + 1]) for flag in ("--total-timesteps", "--learning-starts"))
for step in range(start + 100, total, 100):
    print(f"SPS: {int(step / (start * 0.001 + (step - start) * 0.02))}")
"""


@pytest.mark.parametrize("quick", [False, True])
def test_cleanrls_learning_sps_comes_from_its_prints(tmp_path, quick):
    import throughput
    (tmp_path / "cleanrl").mkdir()
    (tmp_path / "cleanrl" / "sac_continuous_action.py").write_text(FAKE_CLEANRL)
    args = throughput.Args(cleanrl_dir=str(tmp_path), quick=quick)
    steps = 64 if quick else args.steps  # what --quick sets
    sps, _ = throughput.measure_cleanrl({"env_id": "Hopper-v4", "steps": steps}, args)
    assert sps == pytest.approx(50, rel=0.01)


# in the fast loop: in-process, it takes a second or two
def test_the_plan_refuses_what_cannot_run(tmp_path, capfd):
    """Bad input to the harness: one line and a non-zero exit, before any run is planned or started."""
    (tmp_path / "a-file").write_text("")
    results = ("--results-dir", tmp_path / "results")
    for args, message in (
            (("--workers", -1, *results), "--workers must not be negative (0: one per core), not -1"),
            (("--results-dir", tmp_path / "a-file"), f"{tmp_path / 'a-file'}: {tmp_path / 'a-file'} is a file"),
            (("--results-dir", tmp_path / "a-file" / "smoke"), f": {tmp_path / 'a-file'} is a file"),
            (("--envs", "Hopper-v4", "Foo-v0", *results),
             "unknown task 'Foo-v0' in --envs: Environment `Foo` doesn't exist."),
            (("--envs", "Hopper-v9", *results), "unknown task 'Hopper-v9' in --envs: Environment version `v9`")):
        for dry_run in (("--dry-run",), ()):  # the dry run first: without the refusal, the real run would start
            proc = run_py(capfd, "--suite", "smoke", *args, *dry_run, check=False)
            errors = [line for line in proc.stderr.splitlines() if "error:" in line]
            assert proc.returncode != 0 and "Traceback" not in proc.stderr and len(errors) == 1, (args, proc.stderr)
            assert errors[0].startswith("run.py: error: ") and message in errors[0], (args, errors)
            assert proc.stdout == ""
    assert os.listdir(tmp_path) == ["a-file"]


# in-process in the fast loop; the whole suite also as a person runs it (the one refusal of run.py's own process)
@pytest.mark.parametrize("process", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["in-process", "process"])
def test_a_results_dir_that_cannot_be_made_is_one_line_before_any_run(capfd, process):
    flags = ("--suite", "smoke", "--results-dir", "/proc/ofenet-no-such/results")
    proc = harness(*flags, check=False) if process else run_py(capfd, *flags, check=False)
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert errors == ["run.py: error: cannot create --results-dir /proc/ofenet-no-such/results: No such file or "
                      "directory"] and proc.stdout == ""


# in the fast loop: in-process, it takes a second or two
def test_a_budget_within_the_random_phase_is_refused_with_the_flags_that_fix_it(tmp_path, capfd):
    proc = run_py(capfd, "--suite", "quick", "--total-timesteps", 1500, "--dry-run", "--results-dir", tmp_path,
                  check=False)
    assert proc.returncode != 0 and proc.stdout == ""
    assert proc.stderr.strip().splitlines()[-1] == (
        "run.py: error: --total-timesteps 1500 is not above the random phase (--learning-starts) of 12 of the 12 "
        "runs, up to 5000 steps (e.g. HalfCheetah-v4/sac-ofe/seed1): pass a --total-timesteps above 5000, or give "
        "every run a shorter one after --, e.g. -- --learning-starts 300")
    # the fix it names plans runs that learn
    commands = planned(run_py(capfd, "--suite", "quick", "--total-timesteps", 1500, "--dry-run", "--results-dir",
                              tmp_path, "--", "--learning-starts", 300).stdout)
    assert len(commands) == 12 and all(c[-5:-3] == ["--learning-starts", "300"] for c in commands)
    # PPO without an OFENet has no random phase; with one, the scripts' default random phase counts
    ppo = run_py(capfd, "--suite", "ppo", "--methods", "ppo", "--total-timesteps", 5000, "--dry-run", check=False)
    assert ppo.returncode == 0
    ofe = run_py(capfd, "--suite", "ppo", "--methods", "ppo-ofe", "--total-timesteps", 5000, "--dry-run", check=False)
    assert "up to 10000 steps" in ofe.stderr
    assert all(load_script(s).Args().learning_starts == suites.LEARNING_STARTS
               for s in ("sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py"))


@pytest.mark.parametrize("flags", [dict(scaling=True, steps=20), dict(steps=100)])
def test_throughput_refuses_a_random_phase_too_short_to_pre_train_before_any_run(flags, tmp_path, monkeypatch):
    """Before issue 41, --scaling --steps 20 started a child that refused --learning-starts 20: a traceback."""
    import throughput

    monkeypatch.setattr(throughput, "run_child", lambda *a: pytest.fail("a run was started"))
    with pytest.raises(SystemExit) as exit_info:
        throughput.main(throughput.Args(output=str(tmp_path / "out"), **flags))
    assert str(exit_info.value).startswith(f"throughput.py: error: --steps must be at least 256, not {flags['steps']}")
    assert not (tmp_path / "out").exists()


def test_ray_address_auto_without_a_cluster_says_how_to_start_one(monkeypatch):
    """The README's `--launcher ray --ray-address auto` where no cluster runs: Ray's ConnectionError, before."""
    import launch
    import ray

    def no_cluster(**kwargs):
        raise ConnectionError("Could not find any running Ray instance. Please specify the one to connect to by "
                              "setting `--address` flag or `RAY_ADDRESS` environment variable.")

    monkeypatch.setattr(ray, "init", no_cluster)  # what ray.init(address="auto") raises here (2.61), at once
    with pytest.raises(SystemExit) as exit_info:
        launch.run_ray([], "auto", lambda *a: None)
    message = str(exit_info.value)
    assert message.startswith("run.py: error: --ray-address auto: no Ray cluster to connect to (Could not find any "
                              "running Ray instance.") and "ray start --head" in message and "\n" not in message
