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


# the fast loop runs SAC's and PPO's, the off-policy loop and the on-policy one (TD3's main is SAC's; ML-SAC's calls
# the same Run.pretrain)
FAST = ("sac_ofe.py", "ppo_ofe.py")


@pytest.mark.parametrize("script", [s if s in FAST else pytest.param(s, marks=pytest.mark.slow) for s in SCRIPTS])
def test_pretraining_prints_each_tenth_and_the_run_ends_with_its_model_and_evaluate_command(script, tmp_path, capsys):
    run_dir, lines = train(script, tmp_path, capsys, PRETRAIN.get(script, "--ofe-pretrain-steps"), "40")
    progress = [int(m.group(1)) for line in lines if (m := re.match(r"pre-training .*: (\d+)/40 updates", line))]
    assert progress == [4, 8, 12, 16, 20, 24, 28, 32, 36]  # the last tenth is the "pre-trained" line itself
    assert any(line.startswith("pre-trained ") and " 40 updates" in line for line in lines)
    assert lines[-1] == f"done: {run_dir}/model.pt; score it again with: python evaluate.py {run_dir}"


@pytest.mark.parametrize("script", ["sac_ofe.py", pytest.param("ppo_ofe.py", marks=pytest.mark.slow)])
def test_learning_prints_a_line_when_none_came_for_progress_s(script, tmp_path, capsys, monkeypatch):
    # evaluations only at the end: without the heartbeat nothing would be printed between pre-training and the end
    flags = ["--eval-frequency", "300"]
    monkeypatch.setattr(ru, "PROGRESS_S", 0.0)  # every step is "30 s after the last line"
    _, lines = train(script, tmp_path, capsys, *flags)
    beats = [int(m.group(1)) for line in lines if (m := re.match(r"step (\d+)/300 \| \d+ SPS \| ETA ", line))]
    assert len(beats) > 50 and beats == sorted(beats) and beats[-1] >= 290


def test_no_heartbeat_while_lines_come_often(shared):
    _, proc = shared.run(*tiny_run("sac_ofe.py"))  # tests/test_smoke.py's run
    assert not [line for line in proc.stdout.splitlines() if re.match(r"step \d+/300 \| \d+ SPS \| ETA ", line)]
