"""A run says what it is doing: pre-training in tenths, a line at least every PROGRESS_S seconds while learning, and
a last line that says where model.pt is and how to score it (issue 41, item 2)."""

import re

import pytest
import tyro
from conftest import TINY_ARGS, load_script, tiny_run

import run_utils as ru

SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py"]
PRETRAIN = {"ml_sac.py": "--ml-pretrain-steps"}


def train(script, tmp_path, capsys, *flags):
    m = load_script(script)
    args = tyro.cli(m.Args, args=[*TINY_ARGS[script], "--output-dir", str(tmp_path / "run"), *flags],
                    config=(tyro.conf.FlagCreatePairsOff,))
    capsys.readouterr()
    run_dir = m.main(args)
    return run_dir, capsys.readouterr().out.splitlines()


# Each script's tiny run as tests/test_smoke.py and tests/test_ml_sac.py train it (once a session, a process each):
# its stdout is what a person sees. The fast loop reads SAC's and PPO's, the off-policy loop and the on-policy one
# (TD3's main is SAC's; ML-SAC's calls the same Run.pretrain)
TINY_RUNS = {"sac_ofe.py": tiny_run("sac_ofe.py"), "td3_ofe.py": tiny_run("td3_ofe.py"),
             "ppo_ofe.py": tiny_run("ppo_ofe.py"),
             "ml_sac.py": tiny_run("ml_sac.py", "Walker2d-v4", "--ml-size", "third")}
FAST = ("sac_ofe.py", "ppo_ofe.py")


@pytest.mark.parametrize("script", [s if s in FAST else pytest.param(s, marks=pytest.mark.slow) for s in SCRIPTS])
def test_pretraining_prints_each_tenth_and_the_run_ends_with_its_model_and_evaluate_command(script, shared):
    run_dir, proc = shared.run(*TINY_RUNS[script])
    updates = int(TINY_ARGS[script][TINY_ARGS[script].index(PRETRAIN.get(script, "--ofe-pretrain-steps")) + 1])
    lines = proc.stdout.splitlines()
    progress = [int(m.group(1)) for line in lines
                if (m := re.match(rf"pre-training .*: (\d+)/{updates} updates", line))]
    # the last tenth is the "pre-trained" line itself
    assert updates == 20 and progress == [2, 4, 6, 8, 10, 12, 14, 16, 18]
    assert any(line.startswith("pre-trained ") and f" {updates} updates" in line for line in lines)
    # the run trained in the shared cache's folder (run_dir is a copy of it): the line names that folder
    assert lines[-1] == f"done: {proc.made_in}/model.pt; score it again with: python evaluate.py {proc.made_in}"
    assert (run_dir / "model.pt").exists()


@pytest.mark.parametrize("script", ["sac_ofe.py", pytest.param("ppo_ofe.py", marks=pytest.mark.slow)])
def test_learning_prints_a_line_when_none_came_for_progress_s(script, tmp_path, capsys, monkeypatch):
    # evaluations only at the end: without the heartbeat nothing would be printed between pre-training and the end
    flags = ["--eval-frequency", "300"]
    monkeypatch.setattr(ru, "PROGRESS_S", 0.0)  # every step is "30 s after the last line"
    _, lines = train(script, tmp_path, capsys, *flags)
    beats = [int(m.group(1)) for line in lines if (m := re.match(r"step (\d+)/300 \| \d+ SPS \| ETA ", line))]
    assert len(beats) > 50 and beats == sorted(beats) and beats[-1] >= 290


def test_no_heartbeat_while_lines_come_often(shared):
    _, proc = shared.run(*TINY_RUNS["sac_ofe.py"])
    assert not [line for line in proc.stdout.splitlines() if re.match(r"step \d+/300 \| \d+ SPS \| ETA ", line)]
