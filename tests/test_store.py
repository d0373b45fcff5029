"""The results store: git keeps each harness run's small files, and a fresh clone knows its finished runs from them
(docs/results-store.md)."""

import json
import logging
import os
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from conftest import ROOT, harness, limit, read_json, smoke_suite

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import run as harness_module  # noqa: E402
import store  # noqa: E402
import update_stats  # noqa: E402

STORED = ("evaluations.csv", "config.json", "run.json", "run_summary.json")


def test_git_keeps_the_small_files_of_a_run_and_nothing_else():
    run_dir = "benchmark/results/some-suite/Hopper-v4/ppo/seed1"
    names = (*STORED, "scalars.csv", "model.pt", "checkpoint.pt", "checkpoint.json", "events.out.tfevents.1.vm.2.0",
             "log.txt", "videos/step5.mp4")
    proc = subprocess.run(["git", "check-ignore", "--no-index", "--stdin"], cwd=ROOT, capture_output=True, text=True,
                          input="\n".join(f"{run_dir}/{n}" for n in names) + "\n")
    ignored = {os.path.relpath(p, run_dir) for p in proc.stdout.split()}
    assert ignored == {"model.pt", "checkpoint.pt", "checkpoint.json", "events.out.tfevents.1.vm.2.0", "log.txt",
                       "videos/step5.mp4"}
    # benchmark/sb3_check.py's finished runs: each marked by its summary.json
    sb3 = ["benchmark/results/sb3_check/runs/OFESAC__seed1/summary.json",
           "benchmark/results/sb3_check/runs/OFESAC__seed1/evaluations.csv"]
    proc = subprocess.run(["git", "check-ignore", "--no-index", *sb3], cwd=ROOT, capture_output=True, text=True)
    assert proc.stdout.split() == []
    # the report's outputs are made again from the runs: not stored either
    suite_files = ["benchmark/results/some-suite/report.md", "benchmark/results/some-suite/curves.png"]
    proc = subprocess.run(["git", "check-ignore", "--no-index", *suite_files], cwd=ROOT, capture_output=True, text=True)
    assert proc.stdout.split() == suite_files


@pytest.mark.slow
def test_a_fresh_clone_knows_its_finished_runs_from_the_stored_files(tmp_path, shared):
    flags = ("--suite", "smoke", "--methods", "ppo-ofe", "--seeds", 1)
    done, _ = smoke_suite(shared)  # the harness's smoke suite (tests/test_benchmark.py's end-to-end test's)
    run_dir = done / "Hopper-v4" / "ppo-ofe" / "seed1"
    summary = read_json(run_dir / "run_summary.json")
    assert summary["seconds"] > 0 and summary["steps"] == 400
    kl = summary["scalars"]["losses/approx_kl"]
    # one point per rollout of 100 steps after the random phase of 200
    assert kl["last_step"] == 400 and kl["points"] == 2 and kl["mean"] > 0

    # what a clone of the repository holds: the stored files alone, elsewhere on disk
    clone = tmp_path / "clone"
    (clone / "Hopper-v4" / "ppo-ofe" / "seed1").mkdir(parents=True)
    # a run that finished without a run_summary.json (a harness of before) gets one from store.py
    (run_dir / "run_summary.json").rename(tmp_path / "by_harness.json")
    store.main(store.Args((str(done),)))
    by_store, by_harness = read_json(run_dir / "run_summary.json"), read_json(tmp_path / "by_harness.json")
    assert by_store["scalars"] == by_harness["scalars"] and 0 < by_store["seconds"] <= by_harness["seconds"]
    assert by_harness["peak_rss_mib"] > 100 and by_store["peak_rss_mib"] is None  # measured by the launcher alone
    for name in STORED:
        shutil.copy(run_dir / name, clone / "Hopper-v4" / "ppo-ofe" / "seed1" / name)
    again = harness(*flags, "--results-dir", clone)
    assert "1 finished already, 0 to run" in again.stdout and "start:" not in again.stdout
    assert len(pd.read_csv(clone / "report.csv")) == 1
    # the update statistics come from run_summary.json where the events are not kept
    stats = update_stats.main(update_stats.Args(str(clone), out=str(tmp_path / "stats.csv"), window=200))
    assert stats[0]["approx_kl_mean"] == kl["mean"]
    curve = pd.read_csv(run_dir / "evaluations.csv")  # the score: the mean step score past step 400 - 200
    assert stats[0]["score"] == curve["return_mean"].iloc[1:].mean() and stats[0]["last_step"] == 400

    # a suite whose command for the run has changed keeps it, names the flag, and runs it again only if asked
    meta = read_json(clone / "Hopper-v4" / "ppo-ofe" / "seed1" / "run.json")
    meta["command"] = [*meta["command"], "--gamma", "0.9"]
    (clone / "Hopper-v4" / "ppo-ofe" / "seed1" / "run.json").write_text(json.dumps(meta))
    plan = harness(*flags, "--results-dir", clone, "--dry-run")
    assert "0 finished already, 1 changed" in plan.stdout and ", 0 to run" in plan.stdout
    assert "# Hopper-v4/ppo-ofe/seed1: changed; made with --gamma 0.9" in plan.stdout
    plan = harness(*flags, "--results-dir", clone, "--dry-run", "--overwrite")
    assert "0 finished already, 1 to run" in plan.stdout


def test_the_same_run_wherever_the_repository_lies():
    a = ["/usr/bin/python3", "/work/main/ppo_ofe.py", "--env-id", "Hopper-v4", "--exp-name", "ppo", "--output-dir",
         "/work/main/benchmark/results/x", "--overwrite"]
    b = ["/venv/bin/python", "/tmp/clone/ppo_ofe.py", "--env-id", "Hopper-v4", "--exp-name", "ppo_ofe",
         "--output-dir", "/tmp/clone/benchmark/results/x", "--resume"]
    assert harness_module.same_run(a, b)
    assert not harness_module.same_run(a, [*b[:3], "Walker2d-v4", *b[4:]])
    assert not harness_module.same_run(a, [b[0], "/tmp/clone/sac_ofe.py", *b[2:]])


def test_a_runs_scalar_means_over_the_run_and_each_half_of_its_steps(tmp_path):
    # what docs/*-update-stats.csv's first and second halves are: points up to half the last step, and past it
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(tmp_path))
    for step, kl in ((100, 1.0), (200, 2.0), (300, 4.0), (400, 8.0), (500, 16.0), (600, 32.0)):
        writer.add_scalar("losses/approx_kl", kl, step)
    writer.add_scalar("losses/other", 5.0, 600)
    writer.close()
    stats = update_stats.run_scalars(str(tmp_path))
    assert set(stats) == {"losses/approx_kl", "losses/other"}
    kl = stats["losses/approx_kl"]
    assert kl == {"mean": 63 / 6, "first_half": 7 / 3, "second_half": 56 / 3, "last_step": 600, "points": 6}
    assert stats["losses/other"]["first_half"] is None and stats["losses/other"]["second_half"] == 5.0


def test_the_store_keeps_the_diagnostics_point_by_point_where_the_events_are_at_hand(tmp_path):
    """scalars.csv (issue 57's freeze-ofe: its held-out aux loss rising over training) holds every logged point of
    store.SERIES and no other scalar, written by store.py for a finished run that lacks one; a run without events
    gets none, and --git-add stages what each run has."""
    from torch.utils.tensorboard import SummaryWriter

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    runs = [tmp_path / "Ant-v4" / "sac-freeze-ofe" / f"seed{seed}" for seed in (1, 2)]
    for run_dir in runs:
        run_dir.mkdir(parents=True)
        (run_dir / "evaluations.csv").write_text(",".join(store.report.COLUMNS) + "\n200,1.5,0,10,,50,4.0\n")
        (run_dir / "run.json").write_text(json.dumps({"steps": 200}))
        (run_dir / "config.json").write_text("{}")
        (run_dir / "run_summary.json").write_text(json.dumps({"seconds": 4.0, "steps": 200}))
    writer = SummaryWriter(str(runs[0]))
    for step, loss in ((100, 0.25), (200, 0.5)):
        writer.add_scalar("diagnostics/heldout_aux_loss", loss, step)
        writer.add_scalar("losses/alpha", 0.1 / step, step)
        writer.add_scalar("charts/SPS", 50.0, step)  # not a diagnostic: left to run_summary.json's means
    writer.close()
    cwd = os.getcwd()
    os.chdir(tmp_path)  # git add, as a user runs it, in the repository
    try:
        store.main(store.Args((str(tmp_path),), git_add=True))
    finally:
        os.chdir(cwd)
    kept = pd.read_csv(runs[0] / "scalars.csv")
    assert kept.values.tolist() == [["diagnostics/heldout_aux_loss", 100, 0.25],
                                    ["diagnostics/heldout_aux_loss", 200, 0.5],
                                    ["losses/alpha", 100, 0.001], ["losses/alpha", 200, 0.0005]]
    assert not (runs[1] / "scalars.csv").exists()
    staged = subprocess.run(["git", "diff", "--cached", "--name-only"], cwd=tmp_path, capture_output=True, text=True,
                            check=True).stdout.split()
    assert sorted(staged) == sorted([f"Ant-v4/sac-freeze-ofe/seed{s}/{n}" for s in (1, 2) for n in STORED] +
                                    ["Ant-v4/sac-freeze-ofe/seed1/scalars.csv"])


def test_the_report_leaves_out_an_unfinished_harness_run(tmp_path):
    import report

    for seed, last in ((1, 600), (2, 400)):
        run_dir = tmp_path / "Hopper-v4" / "ppo" / f"seed{seed}"
        run_dir.mkdir(parents=True)
        rows = [f"{s},{s / 10},0,10,,50,1" for s in range(200, last + 1, 200)]
        (run_dir / "evaluations.csv").write_text(",".join(report.COLUMNS) + "\n" + "\n".join(rows) + "\n")
        (run_dir / "run.json").write_text(json.dumps({"env_id": "Hopper-v4", "label": "PPO", "algo": "PPO",
                                                      "role": "raw", "seed": seed, "steps": 600}))
    runs, problems = report.load_runs(str(tmp_path))
    assert [r.seed for r in runs] == [1]
    for seed in (1, 2):  # update_stats.py too, from the runs' summaries
        (tmp_path / "Hopper-v4" / "ppo" / f"seed{seed}" / "run_summary.json").write_text(json.dumps(
            {"scalars": {"losses/approx_kl": {"mean": 0.01, "first_half": 0.01, "second_half": 0.01}}}))
    stats = update_stats.main(update_stats.Args(str(tmp_path), out=str(tmp_path / "stats.csv")))
    assert [row["run"] for row in stats] == ["Hopper-v4/ppo/seed1"]
    assert len(problems) == 1 and "seed2: left out, unfinished (evaluated up to step 400 of 600)" in problems[0]


def test_a_resumed_runs_scalars_are_read_without_tensorboards_restart_warning(tmp_path, caplog):
    from torch.utils.tensorboard import SummaryWriter

    first = SummaryWriter(str(tmp_path))  # a run killed at step 30, past its checkpoint at step 20
    for step in (10, 20, 30):
        first.add_scalar("charts/step_score", step, step)
    first.close()
    (name,) = os.listdir(tmp_path)
    os.rename(tmp_path / name, tmp_path / "events.out.tfevents.1797900000.host.101.0")
    resumed = SummaryWriter(str(tmp_path), purge_step=21)  # resumed from the checkpoint, as the scripts do
    for step in (30, 40):
        resumed.add_scalar("charts/step_score", step + 1, step)
    resumed.close()
    # TensorBoard reads a folder's event files in the order of their names: <time>.<host>.<pid>.<writer count>. Two
    # processes' files sort as they were written; two writers in one process (this test's) need not, once earlier
    # tests' writers brought the count from 9 to 10: named here as a resume in a process of its own names its file
    (name,) = set(os.listdir(tmp_path)) - {"events.out.tfevents.1797900000.host.101.0"}
    os.rename(tmp_path / name, tmp_path / "events.out.tfevents.1797903600.host.202.0")
    logger = logging.getLogger("tensorboard")
    filters = list(logger.filters)
    with caplog.at_level(logging.WARNING):
        points = update_stats.scalars(str(tmp_path), ("charts/step_score",))["charts/step_score"]
    assert points == [(10, 10.0), (20, 20.0), (30, 31.0), (40, 41.0)]  # the killed run's step 30 purged
    assert not [r for r in caplog.records if r.name == "tensorboard"], caplog.text
    assert logger.filters == filters
    # TensorBoard's other warnings still show
    assert update_stats.not_the_purge_warning(logging.makeLogRecord({"msg": "File %s shrank", "args": ("x",)}))


@pytest.mark.slow  # a fresh interpreter and a git repository (~3 s)
def test_a_list_piped_into_head_stages_every_finished_run_and_ends_without_a_traceback(tmp_path):
    import report

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    seeds = range(1, 121)  # a list longer than Python's 8 KiB buffer: its print meets the closed pipe, as a long one
    runs = [tmp_path / "Ant-v4" / "sac" / f"seed{seed}" for seed in seeds]
    for run_dir in runs:
        run_dir.mkdir(parents=True)
        (run_dir / "evaluations.csv").write_text(",".join(report.COLUMNS) + "\n200,1.5,0,10,,50,4.0\n")
        (run_dir / "run.json").write_text(json.dumps({"steps": 200}))
        (run_dir / "config.json").write_text("{}")
        (run_dir / "run_summary.json").write_text(json.dumps({"seconds": 4.0, "steps": 200}))
    proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "benchmark", "store.py"), str(tmp_path), "--git-add"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONWARNINGS="ignore"))
    proc.stdout.close()  # as `| head -1` does once it has its line; here before the first, so that the pipe is closed
    err = proc.stderr.read()
    assert proc.wait(timeout=limit(120)) == 1, err[-2000:]
    assert "Traceback" not in err and "BrokenPipeError" not in err, err[-2000:]
    staged = subprocess.run(["git", "diff", "--cached", "--name-only"], cwd=tmp_path, capture_output=True, text=True,
                            check=True).stdout.split()
    assert sorted(staged) == sorted(f"Ant-v4/sac/seed{s}/{name}" for s in seeds for name in STORED)
