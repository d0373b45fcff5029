"""Bad input: one clear line, a non-zero exit, no traceback, and nothing built or lost before it."""

import os
import re

import pytest
import tyro
from conftest import TINY_ARGS, load_script, run_script

BAD = {
    "unknown env": (["--env-id", "Hoper-v4"], "Did you mean: `Hopper`"),
    "unknown version": (["--env-id", "Hopper-v9"], "version `v9` for environment `Hopper` doesn't exist"),
    "discrete actions": (["--env-id", "CartPole-v1"], "Box"),
    "malformed env kwargs": (["--env-kwargs", "{use_contact_forces: true}"], "not valid JSON"),
    "env kwargs not an object": (["--env-kwargs", "[1, 2]"], "JSON object"),
    "unknown env kwarg": (["--env-kwargs", '{"no_such_option": 1}'], "no_such_option"),
    "units do not divide": (["--ofe-units", "100", "--ofe-layers", "6"], "divisible"),
    "odd resnet": (["--ofe-block", "resnet", "--ofe-layers", "3"], "even"),
    "target too large": (["--ofe-target-dim", "12"], "--ofe-target-dim"),
    "raw with ablation": (["--no-ofe", "--no-bn"], "--no-ofe"),
    "same-params with ablation": (["--same-params", "--freeze-ofe"], "--same-params"),
    "no-aux with freeze": (["--no-aux", "--freeze-ofe"], "--freeze-ofe"),
    "resume and overwrite": (["--resume", "--overwrite"], "choose one"),
    "zero layers": (["--ofe-layers", "0"], "positive"),
    # a negative size is refused as negative, not as one that does not divide (-3 by 6) or is odd (-1)
    "negative units": (["--ofe-units", "-3"], "--ofe-units must be positive, not -3"),
    "negative resnet layers": (["--ofe-block", "resnet", "--ofe-layers", "-1"], "--ofe-layers must be positive"),
}
SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py"]


def parse(script, flags, tmp_path):
    m = load_script(script)
    return m, tyro.cli(m.Args, args=[*TINY_ARGS[script], "--output-dir", str(tmp_path / "run"), *flags],
                       config=(tyro.conf.FlagCreatePairsOff,))


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("script", SCRIPTS)
def test_bad_input_is_one_clear_line(tmp_path, script, case):
    flags, expected = BAD[case]
    m, args = parse(script, flags, tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        m.main(args)
    message = str(exit_info.value)
    assert message.startswith(f"{script}: error: ") and expected in message and "\n" not in message
    assert not (tmp_path / "run").exists()  # refused before anything was built


# a fresh interpreter per script (~4 s each): the fast loop checks one, the whole suite all four
@pytest.mark.parametrize("script", [s if s == "sac_ofe.py" else pytest.param(s, marks=pytest.mark.slow)
                                    for s in SCRIPTS + ["ml_sac.py"]])
def test_the_command_line_shows_the_line_and_exits_non_zero(tmp_path, script):
    proc = run_script(script, "--output-dir", tmp_path / "run", *TINY_ARGS[script], "--env-id", "Hoper-v4",
                      check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    # Gymnasium's own deprecation warnings may precede it; the error itself is one line
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert errors == [f"{script}: error: cannot make 'Hoper-v4': Environment `Hoper` doesn't exist. "
                      "Did you mean: `Hopper`?"]


MORE_BAD = {
    "negative seed": (["--seed", "-1"], "--seed must not be negative"),
    "random phase as long as the run": (["--learning-starts", "300"], "must be below --total-timesteps"),
    "random phase below a pre-training minibatch": (["--learning-starts", "40"],
                                                    "--learning-starts (40) must be at least a pre-training minibatch"),
    "negative threads": (["--threads", "-1"], "--threads must not be negative, not -1"),
    "discount above 1": (["--gamma", "2.5"], "--gamma must lie in [0, 1], not 2.5"),
    "discount not a number": (["--gamma", "nan"], "--gamma must lie in [0, 1], not nan"),
}


@pytest.mark.parametrize("case", sorted(MORE_BAD))
@pytest.mark.parametrize("script", SCRIPTS)
def test_more_bad_input_is_one_clear_line(tmp_path, script, case):
    flags, expected = MORE_BAD[case]
    m, args = parse(script, flags, tmp_path)
    with pytest.raises(SystemExit, match=re.escape(expected)):
        m.main(args)
    assert not (tmp_path / "run").exists()


def test_ppo_out_of_memory_names_its_own_flag(tmp_path):
    m, args = parse("ppo_ofe.py", ["--total-timesteps", str(10**11), "--ofe-buffer-size", str(10**11)], tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        m.main(args)
    assert "no memory" in str(exit_info.value) and "--ofe-buffer-size" in str(exit_info.value)
    assert "--buffer-size" not in str(exit_info.value).replace("--ofe-buffer-size", "")


# Each script's own settings outside the range where they mean anything (issue 21: these trained on silently).
SCRIPT_BAD = {
    "sac_ofe.py": [(["--tau", "0"], "--tau must lie in (0, 1], not 0.0"),
                   (["--buffer-size", "10"], "--buffer-size (10) must hold at least a minibatch (--batch-size 64)")],
    "td3_ofe.py": [(["--tau", "1.5"], "--tau must lie in (0, 1], not 1.5"),
                   (["--buffer-size", "32", "--batch-size", "16"],
                    "--buffer-size (32) must hold at least a minibatch (--ofe-batch-size 64)")],
    "ml_sac.py": [(["--gamma", "-0.1"], "--gamma must lie in [0, 1], not -0.1"),
                  (["--learning-starts", "40"],
                   "--learning-starts (40) must be at least a pre-training minibatch (--ml-batch-size 64)"),
                  (["--buffer-size", "10"], "--buffer-size (10) must hold at least a minibatch (--batch-size 64)")],
    "ppo_ofe.py": [(["--gae-lambda", "1.2"], "--gae-lambda must lie in [0, 1], not 1.2"),
                   (["--clip-coef", "1.0"], "--clip-coef must lie in (0, 1), not 1.0"),
                   (["--ofe-buffer-size", "10"],
                    "--ofe-buffer-size (10) must hold at least a minibatch (--ofe-batch-size 64)"),
                   (["--minibatch-size", "100000"],
                    "--minibatch-size (100000) must divide a rollout, --horizon x --num-envs (100 x 1 = 100)"),
                   # a short last minibatch would take a full step on a few samples (33 x 3 = 99: one)
                   (["--minibatch-size", "33"],
                    "--minibatch-size (33) must divide a rollout, --horizon x --num-envs (100 x 1 = 100)"),
                   (["--num-envs", "3", "--minibatch-size", "40"],
                    "--minibatch-size (40) must divide a rollout, --horizon x --num-envs (100 x 3 = 300)")],
}


@pytest.mark.parametrize("script,case", [(s, i) for s, cases in SCRIPT_BAD.items() for i in range(len(cases))])
def test_settings_outside_their_range_are_refused_before_anything_is_built(tmp_path, script, case):
    flags, expected = SCRIPT_BAD[script][case]
    m, args = parse(script, flags, tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        m.main(args)
    message = str(exit_info.value)
    assert message.startswith(f"{script}: error: {expected}") and "\n" not in message
    assert not (tmp_path / "run").exists()


def test_a_raw_run_takes_a_replay_smaller_than_the_ofenets_minibatch(tmp_path):
    """The OFENet's minibatch size means nothing without an OFENet: only the agent's is compared."""
    m, args = parse("sac_ofe.py", ["--no-ofe", "--buffer-size", "100", "--ofe-batch-size", "256"], tmp_path)
    assert m.check_args(args) == {}


@pytest.mark.parametrize("script,flags", [("sac_ofe.py", ["--ofe-pretrain-steps", "0"]), ("sac_ofe.py", ["--no-ofe"]),
                                          ("td3_ofe.py", ["--no-aux"]), ("ppo_ofe.py", ["--ofe-pretrain-steps", "0"]),
                                          ("ppo_ofe.py", ["--no-ofe"]), ("ml_sac.py", ["--ml-pretrain-steps", "0"]),
                                          ("ppo_ofe.py", ["--learning-starts", "0"])])  # PPO: no random phase
def test_a_short_random_phase_is_taken_where_nothing_pre_trains_on_it(tmp_path, script, flags):
    m, args = parse(script, ["--learning-starts", "40", *flags], tmp_path)
    assert isinstance(m.check_args(args), dict)


MUJOCO_GL_ERROR = ("error: MUJOCO_GL='bogus' is not a MuJoCo rendering backend: set it to egl or osmesa (headless), "
                   "glfw (with a display), or unset it")


@pytest.mark.parametrize("script", ["sac_ofe.py", pytest.param("ppo_ofe.py", marks=pytest.mark.slow)])
def test_an_unknown_mujoco_gl_is_named_in_one_line(tmp_path, monkeypatch, script):
    monkeypatch.setenv("MUJOCO_GL", "bogus")  # MuJoCo reads it once, at import: a fresh process each
    proc = run_script(script, "--output-dir", tmp_path / "run", *TINY_ARGS[script], check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if "error:" in line] == [f"{script}: {MUJOCO_GL_ERROR}"]
    assert not (tmp_path / "run").exists()


def test_evaluate_blames_mujoco_gl_not_the_model(tmp_path, monkeypatch):
    import dataclasses

    import torch

    sac = load_script("sac_ofe.py")
    args = dataclasses.asdict(sac.Args(learning_starts=100, total_timesteps=300))
    torch.save({"args": args, "script": "sac_ofe.py", "obs_dim": 11, "act_dim": 3, "target_dim": 11},
               tmp_path / "model.pt")
    monkeypatch.setenv("MUJOCO_GL", "bogus")
    proc = run_script("evaluate.py", tmp_path, check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if "error:" in line] == [f"evaluate.py: {MUJOCO_GL_ERROR}"]


@pytest.mark.parametrize("script", ["arch_search.py", "benchmark/throughput.py"])
def test_negative_threads_in_the_other_scripts_are_one_line(tmp_path, script):
    proc = run_script(script, "--threads", "-1", "--output-dir" if script == "arch_search.py" else "--output",
                      tmp_path / "out", check=False)
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert errors == [f"{os.path.basename(script)}: error: --threads must be positive, not -1"]
