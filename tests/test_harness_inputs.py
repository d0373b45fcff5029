"""Inputs to the harness and the scripts' run directory that once tripped (issue 41, item 6): each in-process, the
plan called as run.py calls it."""

import json
import os
import re
import sys

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
import tyro
from conftest import ROOT, TINY_ARGS, load_script

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import report  # noqa: E402
import run as harness_module  # noqa: E402
import suites  # noqa: E402


def plan_of(*argv):
    return harness_module.plan(harness_module.parse([str(a) for a in argv]))


def test_a_seed_method_or_task_given_twice_is_planned_once(tmp_path):
    # `--seeds 1 1` planned two runs into one directory, and the launcher's ledger failed on the second (KeyError)
    runs = plan_of("--suite", "smoke", "--envs", "Hopper-v4", "Hopper-v4", "--methods", "sac", "td3", "sac",
                   "--seeds", 2, 1, 2, "--results-dir", tmp_path)
    assert [run["key"] for run in runs] == ["Hopper-v4/sac/seed2", "Hopper-v4/sac/seed1", "Hopper-v4/td3/seed2",
                                            "Hopper-v4/td3/seed1"]


class ImageTask(gym.Env):
    """A task with a Box action space and image observations, which the scripts refuse."""
    observation_space = gym.spaces.Box(0, 255, (16, 16, 3), np.uint8)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


class DictTask(ImageTask):
    observation_space = gym.spaces.Dict({"position": gym.spaces.Box(-1.0, 1.0, (3,), np.float32)})


gym.register("HarnessImageTask-v0", entry_point=ImageTask)
gym.register("HarnessDictTask-v0", entry_point=DictTask)


@pytest.mark.parametrize("env_id,expected", [
    ("CartPole-v1", "CartPole-v1 in --envs has a Discrete action space; the scripts need a continuous (Box) one"),
    ("HarnessImageTask-v0", "HarnessImageTask-v0 in --envs has observations of shape (16, 16, 3); the scripts need "
                            "flat (1-d) Box observations"),
    ("HarnessDictTask-v0", "HarnessDictTask-v0 in --envs has a Dict observation space; the scripts need flat (1-d)")])
@pytest.mark.parametrize("dry_run", [True, False])
def test_a_task_the_scripts_refuse_is_refused_when_the_suite_is_planned(tmp_path, capsys, env_id, expected, dry_run):
    # once planned, every seed's run of it started and failed in the script (Discrete), or was planned at all
    args = harness_module.parse(["--suite", "smoke", "--methods", "sac", "--envs", "Hopper-v4", env_id,
                                 "--results-dir", str(tmp_path / "results")] + ["--dry-run"] * dry_run)
    with pytest.raises(SystemExit) as refusal:
        harness_module.main(args)
    message = str(refusal.value)
    assert message.startswith("run.py: error: ") and expected in message and "\n" not in message, message
    assert capsys.readouterr().out == "" and os.listdir(tmp_path) == []


def test_more_workers_than_cores_warns(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    flags = ["--suite", "smoke", "--methods", "sac", "--seeds", "1", "--results-dir", str(tmp_path), "--dry-run"]
    for workers, warned in (("3", True), ("2", False), ("0", False)):
        assert harness_module.main(harness_module.parse(flags + ["--workers", workers])) == 0
        out, err = capsys.readouterr()
        warnings = [line for line in err.splitlines() if "warning" in line]
        if warned:
            assert warnings == [f"run.py: warning: --workers {workers} is more than this machine's 2 cores: the runs "
                                "share them, each runs slower, and the plan's hours (one core a run) are too low"]
        else:
            assert warnings == [], err
        assert f"on {workers if workers != '0' else 2} workers" in out.splitlines()[0]


def ended_run(run_dir, rows, model_steps=None, summary_steps=None):
    """A run directory as a finished run leaves it, with `rows` evaluations (the steps of each)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "evaluations.csv").write_text("global_step,return_mean,wall_time_s\n"
                                             + "".join(f"{s},1.0,{s / 100}\n" for s in rows))
    if model_steps is not None:
        torch.save({"args": {"total_timesteps": model_steps}, "agent": {}}, run_dir / "model.pt")
    if summary_steps is not None:
        (run_dir / "run_summary.json").write_text(f'{{"steps": {summary_steps}, "seconds": 4.0}}')
    return run_dir


def test_a_run_whose_evaluations_lost_rows_after_it_ended_is_damaged_and_kept(tmp_path, capsys):
    results = tmp_path / "smoke"
    flags = ["--suite", "smoke", "--methods", "sac", "--results-dir", str(results)]
    base = results / "Hopper-v4" / "sac"
    damaged = ended_run(base / "seed1", [200], model_steps=400)  # its last row (400) lost after model.pt
    stored = ended_run(base / "seed2", [200], summary_steps=400)  # a stored run (no model.pt), likewise
    model = (damaged / "model.pt").read_bytes()
    states = {run["key"]: harness_module.status(run) for run in harness_module.plan(harness_module.parse(flags))}
    assert states == {"Hopper-v4/sac/seed1": "damaged", "Hopper-v4/sac/seed2": "damaged"}

    assert harness_module.main(harness_module.parse(flags + ["--dry-run"])) == 0
    out = capsys.readouterr().out.splitlines()
    assert "0 finished already, 2 damaged (left as they are; --overwrite runs them again), 0 to run" in out[0]
    assert out[1] == "# Hopper-v4/sac/seed1: damaged"
    assert "--overwrite" not in out[2] and "--resume" not in out[2]  # pasted, the script refuses to replace it

    # the real run leaves them as they are, says why in its last lines and exits non-zero
    assert harness_module.main(harness_module.parse(flags)) == 1
    err = capsys.readouterr().err
    assert ("2 damaged runs left as they are: Hopper-v4/sac/seed1 evaluations.csv ends at step 200, its model.pt "
            "says 400; Hopper-v4/sac/seed2 evaluations.csv ends at step 200, its run_summary.json says 400. Restore "
            "their evaluations.csv, or pass --overwrite to run them again from nothing") in err
    assert (damaged / "model.pt").read_bytes() == model and not (damaged / "log.txt").exists()
    assert not (stored / "log.txt").exists()

    # --overwrite runs them again from nothing
    assert harness_module.main(harness_module.parse(flags + ["--overwrite", "--dry-run"])) == 0
    out = capsys.readouterr().out.splitlines()
    assert "0 finished already, 2 to run" in out[0] and out[2].endswith(" --overwrite")


def test_a_run_whose_command_changed_stays_changed_when_its_turn_never_comes(tmp_path, monkeypatch):
    """run.json names the command that made a run's evaluations. The harness wrote the new command into it before
    launching anything, so a run whose turn never came (here: no Ray cluster to connect to) kept an older
    command's evaluations under the new command's name, and the next plan took it as finished."""
    import ray

    results = tmp_path / "smoke"
    flags = ["--suite", "smoke", "--methods", "sac", "--seeds", "1", "--results-dir", str(results)]
    (run,) = harness_module.plan(harness_module.parse(flags))
    old = ended_run(results / "Hopper-v4" / "sac" / "seed1", [200, 400], model_steps=400)
    made_by = {"command": [*run["command"][:-2], "--gamma", "0.9", *run["command"][-2:]]}  # another suite's flag
    (old / "run.json").write_text(json.dumps(made_by))
    assert harness_module.status(run) == "changed"

    def no_cluster(**kwargs):
        raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(ray, "init", no_cluster)
    with pytest.raises(SystemExit, match="no Ray cluster to connect to"):
        harness_module.main(harness_module.parse(flags + ["--launcher", "ray", "--ray-address", "auto", "--overwrite"]))
    assert json.loads((old / "run.json").read_text()) == made_by
    assert harness_module.status(run) == "changed"  # still to run again, not taken as the new command's


def test_a_run_that_ended_as_its_model_says_is_not_damaged(tmp_path):
    results = tmp_path / "smoke"
    base = results / "Hopper-v4" / "sac"
    ended_run(base / "seed1", [200, 400], model_steps=400)  # finished
    ended_run(base / "seed2", [200], model_steps=200)  # finished with a smaller budget: run again for this one
    runs = plan_of("--suite", "smoke", "--methods", "sac", "--seeds", 1, 2, 3, "--results-dir", results)
    killed = ended_run(base / "seed3", [200, 400])  # killed between its last row and model.pt
    (killed / "checkpoint.pt").write_bytes(b"x")
    assert [harness_module.status(run) for run in runs] == ["finished", "new", "resumable"]


@pytest.mark.parametrize("script", ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py"])
@pytest.mark.parametrize("name", ["../../x", "a/b"])
def test_an_exp_name_that_is_a_path_is_refused(tmp_path, monkeypatch, script, name):
    # the run directory runs/{env_id}__{exp_name}__{seed}__{time}: "../../x" put it outside runs/
    monkeypatch.chdir(tmp_path)
    m = load_script(script)
    args = tyro.cli(m.Args, args=[*TINY_ARGS[script], "--exp-name", name], config=(tyro.conf.FlagCreatePairsOff,))
    with pytest.raises(SystemExit) as refusal:
        m.main(args)
    assert str(refusal.value) == (f"{script}: error: --exp-name must be a name, not a path: {name!r}; the run goes to "
                                  "runs/{env_id}__{exp_name}__{seed}__{time} (--output-dir chooses the directory "
                                  "itself)")
    assert os.listdir(tmp_path) == []


def hand_run(path, returns, steps, **args):
    """A run made by hand (config.json and evaluations.csv, no run.json), evaluated at `steps`."""
    path.mkdir(parents=True)
    pd.DataFrame({"global_step": steps, "return_mean": returns, "return_std": 0.0, "length_mean": 1000.0,
                  "aux_loss": 0.1, "sps": 50.0, "wall_time_s": 1.0}).to_csv(path / "evaluations.csv", index=False)
    (path / "config.json").write_text(json.dumps({"command": [args.pop("script", "sac_ofe.py")],
                                                 "args": {"env_id": "Hopper-v4", **args}}))


def test_the_report_of_a_folder_of_runs_goes_to_a_folder_of_its_own(tmp_path):
    runs = tmp_path / "runs"
    for seed in (1, 2):
        hand_run(runs / f"Hopper-v4__sac_ofe__{seed}__1", [1.0, 2.0], [10_000, 20_000], seed=seed, no_ofe=True)
    before = sorted(os.listdir(runs))
    assert report.main(report.Args(results_dir=str(runs), window=10_000)) == 0
    assert sorted(os.listdir(runs)) == sorted(before + ["report"])  # nothing among the runs
    assert {"report.md", "report.csv", "evaluations_long.csv", "curves.png"} <= set(os.listdir(runs / "report"))
    # run again, the report folder is not taken for a run, and --output-dir chooses another place
    assert report.main(report.Args(results_dir=str(runs), output_dir=str(tmp_path / "elsewhere"))) == 0
    assert "| Hopper-v4 | SAC | 2 |" in (tmp_path / "elsewhere" / "report.md").read_text()
    (tmp_path / "a-file").write_text("")
    with pytest.raises(SystemExit, match="report.py: error: --output-dir .*a-file is a file"):
        report.main(report.Args(results_dir=str(runs), output_dir=str(tmp_path / "a-file" / "report")))


def test_the_actual_score_leaves_out_the_random_phase(tmp_path):
    # a 20k run (10k random steps, evaluations every 5k) scored over a 100k window: the evaluations at 5k and 10k
    # scored a policy that had not learnt (the 199.6 included them)
    steps, returns = [5_000, 10_000, 15_000, 20_000], [100.0, 300.0, 500.0, 700.0]
    hand_run(tmp_path / "sac", returns, steps, seed=1, learning_starts=10_000)
    # PPO without an OFENet has no random phase: every evaluation in the window counts
    hand_run(tmp_path / "ppo", returns, steps, seed=1, learning_starts=10_000, horizon=2048, no_ofe=True,
             script="ppo_ofe.py")
    # a harness run (run.json's command line, --learning-starts 5000), its config.json gone
    harness_run = tmp_path / "harness"
    harness_run.mkdir()
    (harness_run / "evaluations.csv").write_text((tmp_path / "sac" / "evaluations.csv").read_text())
    (harness_run / "run.json").write_text('{"env_id": "Walker2d-v4", "label": "SAC", "algo": "SAC", "role": "raw", '
                                          '"seed": 1, "script": "sac_ofe.py", "command": ["python", "sac_ofe.py", '
                                          '"--learning-starts", "5000", "--no-ofe"]}')
    summary = report.report(str(tmp_path), window=100_000)["summary"]
    scores = {(r.env_id, r.method): r.actual_mean for r in summary.itertuples()}
    assert scores == {("Hopper-v4", "SAC (OFE)"): 600.0, ("Hopper-v4", "PPO"): 400.0, ("Walker2d-v4", "SAC"): 500.0}
    assert "less any evaluation at or before its --learning-starts" in (tmp_path / "report.md").read_text()
    # a window shorter than the run after its random phase is as before: the last 5k steps, 700
    curve = pd.DataFrame({"global_step": steps, "return_mean": returns})
    assert report.actual_score(curve, 5_000, 10_000) == 700.0


def test_the_quick_suites_hours_are_its_own_plans(tmp_path, capsys, monkeypatch):
    # its description said "about an hour on 2 cores" while its plan said 3.0 h on 2 workers (issue 41, item 7)
    said = re.findall(r"([0-9.]+) h (?:on 2 workers )?of the (Intel Xeon|AMD EPYC)", suites.SUITES["quick"].description)
    assert len(said) == 2, suites.SUITES["quick"].description
    cpus = {"Intel Xeon": "Intel(R) Xeon(R) Processor", "AMD EPYC": "AMD EPYC"}
    for hours, cpu in said:
        monkeypatch.setattr(harness_module.report, "cpu_name", lambda name=cpus[cpu]: name)
        args = harness_module.parse(["--suite", "quick", "--workers", "2", "--results-dir", str(tmp_path), "--dry-run"])
        assert harness_module.main(args) == 0
        assert f", {hours} h on 2 workers)" in capsys.readouterr().out.splitlines()[0], (cpu, hours)
