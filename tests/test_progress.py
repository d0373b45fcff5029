"""A run says what it is doing: pre-training in tenths, a line at least every PROGRESS_S seconds while learning, and
a last line that says where model.pt is and how to score it (issue 41, item 2)."""

import re
import time
from types import SimpleNamespace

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


class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def time(self):
        return self.now


class NullWriter:
    def add_scalar(self, *a):
        pass

    def flush(self):
        pass


def test_heartbeat_fires_only_progress_s_after_the_last_line(monkeypatch, capsys):
    # A fake clock, not a real run's stdout: a starved machine can take 30 s between a tiny run's lines
    clock = FakeClock()
    # run_utils's own clock only (its name `time`): patching time.time itself changed every caller's clock,
    # pytest's and torch's included, for the whole test
    monkeypatch.setattr(ru, "time", SimpleNamespace(time=clock.time, strftime=time.strftime, gmtime=time.gmtime))
    run = object.__new__(ru.Run)
    run.args, run.writer = {"total_timesteps": 1000, "seed": 1}, NullWriter()
    run.t_line, run.step_line = clock.now, 100

    def beats():
        return [line for line in capsys.readouterr().out.splitlines() if line.startswith("step ")]

    clock.now += ru.PROGRESS_S - 0.5
    run.heartbeat(130)
    assert beats() == []
    clock.now += 0.5  # exactly PROGRESS_S since the last line: 60 steps in 30 s
    run.heartbeat(160)
    assert beats() == ["step 160/1000 | 2 SPS | ETA 00:07:00"]
    clock.now += 1.0  # the line it printed is the last line now
    run.heartbeat(161)
    assert beats() == []
    # pre-training's lines count as lines: no heartbeat right after it, however long it took
    def slow_update():
        clock.now += 100.0
        return ru.torch.tensor(0.5)

    run.pretrain(161, 3, slow_update)
    assert [line for line in capsys.readouterr().out.splitlines() if line.startswith("pre-trained ")]
    run.heartbeat(162)
    assert beats() == []
    # and so do an evaluation's
    monkeypatch.setattr(ru, "evaluate", lambda *a: (ru.np.zeros(2), ru.np.ones(2)))
    run.evaluations, run.video_off = [], None
    run.t_interval, run.step_interval, run.t_start, run.learning_starts = clock.now, 162, clock.now, 0
    clock.now += 100.0
    run.evaluate(200, None, [None, None])
    assert len(run.evaluations) == 1 and [line for line in capsys.readouterr().out.splitlines()
                                          if line.startswith("step 200/1000 | 0 SPS | step score 0.0")]
    clock.now += ru.PROGRESS_S - 0.5
    run.heartbeat(230)
    assert beats() == []
