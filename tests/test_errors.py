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
    refused_in_one_line_before_anything(tmp_path, script, *SCRIPT_BAD[script][case])


def refused_in_one_line_before_anything(tmp_path, script, flags, expected):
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


# MuJoCo reads MUJOCO_GL once, at import: a fresh interpreter each, so the whole suite's (-m "not slow" leaves them out)
@pytest.mark.slow
@pytest.mark.parametrize("script", ["sac_ofe.py", "ppo_ofe.py"])
def test_an_unknown_mujoco_gl_is_named_in_one_line(tmp_path, monkeypatch, script):
    monkeypatch.setenv("MUJOCO_GL", "bogus")  # MuJoCo reads it once, at import: a fresh process each
    proc = run_script(script, "--output-dir", tmp_path / "run", *TINY_ARGS[script], check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if "error:" in line] == [f"{script}: {MUJOCO_GL_ERROR}"]
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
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


# the terminal's view of a refusal in a fresh interpreter (~4 s each): the fast loop holds it once, in
# test_the_command_line_shows_the_line_and_exits_non_zero, and these refusals in-process, below
@pytest.mark.slow
@pytest.mark.parametrize("script", ["arch_search.py", "benchmark/throughput.py"])
def test_negative_threads_in_the_other_scripts_are_one_line(tmp_path, script):
    proc = run_script(script, "--threads", "-1", "--output-dir" if script == "arch_search.py" else "--output",
                      tmp_path / "out", check=False)
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert errors == [f"{os.path.basename(script)}: error: --threads must be positive, not -1"]


# Issue 41: numbers outside the range where they mean anything; before, each trained on NaN (and exited 0) or
# ended in a traceback (torch's "Invalid learning rate", math.log's "math domain error", numpy's seed range,
# BatchNorm's "Expected more than 1 value per channel", a glfw abort, a TypeError at the first step).
NUMBERS_BAD = {
    "sac_ofe.py": [(["--policy-lr", "inf"], "--policy-lr must be positive and finite, not inf"),
                   (["--q-lr", "-0.001"], "--q-lr must be positive and finite, not -0.001"),
                   (["--ofe-lr", "0"], "--ofe-lr must be positive and finite, not 0.0"),
                   (["--alpha", "0"], "--alpha must be positive and finite, not 0.0"),
                   (["--alpha", "-1"], "--alpha must be positive and finite, not -1.0"),
                   (["--alpha", "nan"], "--alpha must be positive and finite, not nan"),
                   (["--seed", "4294967296"], "--seed must lie in [0, 2**32 - 1] (numpy's seeds), not 4294967296"),
                   (["--ofe-batch-size", "1"], "--ofe-batch-size must be at least 2, not 1: the OFENet's BatchNorm"),
                   (["--no-aux", "--batch-size", "1"],
                    "--batch-size must be at least 2, not 1: the OFENet's BatchNorm"),
                   (["--env-kwargs", '{"ctrl_cost_weight": NaN}'],
                    "--env-kwargs holds a non-finite number (ctrl_cost_weight: nan)"),
                   (["--env-kwargs", '{"healthy_z_range": [0.7, Infinity]}'],
                    "--env-kwargs holds a non-finite number (healthy_z_range: inf)"),
                   (["--env-kwargs", '{"render_mode": "human"}'], "--env-kwargs may not set render_mode ('human')"),
                   (["--env-kwargs", '{"ctrl_cost_weight": "abc"}'],
                    "bad --env-kwargs for Hopper-v4: its first step fails (TypeError: "),
                   (["--env-id", "Hopper-v2"], "cannot make 'Hopper-v2': The mujoco v2 and v3 based environments "
                                               "have been moved to the gymnasium-robotics project")],
    "td3_ofe.py": [(["--learning-rate", "-1"], "--learning-rate must be positive and finite, not -1.0"),
                   (["--ofe-lr", "nan"], "--ofe-lr must be positive and finite, not nan"),
                   (["--exploration-noise", "-0.1"], "--exploration-noise must be a finite number >= 0, not -0.1"),
                   (["--policy-noise", "nan"], "--policy-noise must be a finite number >= 0, not nan"),
                   (["--noise-clip", "-0.5"], "--noise-clip must be a finite number >= 0, not -0.5"),
                   (["--ofe-batch-size", "1"], "--ofe-batch-size must be at least 2, not 1")],
    "ppo_ofe.py": [(["--learning-rate", "-0.1"], "--learning-rate must be positive and finite, not -0.1"),
                   (["--ofe-lr", "-1"], "--ofe-lr must be positive and finite, not -1.0"),
                   (["--obs-clip", "0"], "--obs-clip must be positive, not 0.0"),
                   (["--log-std-init", "nan"], "--log-std-init must be a finite number, not nan"),
                   (["--log-std-init", "inf"], "--log-std-init must be a finite number, not inf"),
                   (["--ofe-batch-size", "1"], "--ofe-batch-size must be at least 2, not 1"),
                   (["--ofe-pretrain-batch-size", "1"], "--ofe-pretrain-batch-size must be at least 2, not 1")],
    "ml_sac.py": [(["--ml-lr", "-1"], "--ml-lr must be positive and finite, not -1.0"),
                  (["--alpha", "0"], "--alpha must be positive and finite, not 0.0"),
                  (["--lambda-m", "nan"], "--lambda-m must be a finite number >= 0, not nan"),
                  (["--lambda-m", "-1"], "--lambda-m must be a finite number >= 0, not -1.0"),
                  (["--seed", "4294967296"], "--seed must lie in [0, 2**32 - 1]")],
}


@pytest.mark.parametrize("script,case", [(s, i) for s, cases in NUMBERS_BAD.items() for i in range(len(cases))])
def test_numbers_outside_their_range_are_one_line_before_anything_is_written(tmp_path, script, case):
    refused_in_one_line_before_anything(tmp_path, script, *NUMBERS_BAD[script][case])


def test_a_seed_at_numpys_bound_is_taken(tmp_path):
    _, args = parse("sac_ofe.py", ["--seed", str(2**32 - 1)], tmp_path)
    assert load_script("sac_ofe.py").check_args(args) == {}


# The two in-process runs that end non-finite, and the failed start's rerun, learn for 20 steps (201 to 220), not the
# tiny run's 100: an update is most of their time
SHORT = ["--total-timesteps", "220"]
# (the flag, where the NaN is put in, what the line names); --log-frequency 1000 is past the run's 220 steps: the
# checks at the logs never run, so the checkpoint's and model.pt's own checks are the ones that refuse
NAN_AT = {"weights": ("actor", "non-finite actor weights (fc1.weight) at step 220; no checkpoint was written"),
          "loss": ("qf_loss", "non-finite qf_loss (nan) by step 220; no checkpoint was written")}


@pytest.mark.parametrize("where", sorted(NAN_AT))
def test_a_run_that_ends_non_finite_writes_no_model(tmp_path, monkeypatch, where):
    import torch

    m, args = parse("sac_ofe.py", ["--log-frequency", "1000", *SHORT], tmp_path)
    update, (name, expected), updates = m.Agent.update, NAN_AT[where], []

    def poisoned(agent, batch):  # the last update (of 20: steps 201 to 220) turns NaN
        out = update(agent, batch)
        updates.append(1)
        if len(updates) == 20:
            if where == "weights":
                with torch.no_grad():
                    agent.actor.fc1.weight[0, 0] = float("nan")
            else:
                out[name] = torch.tensor(float("nan"))
        return out

    monkeypatch.setattr(m.Agent, "update", poisoned)
    with pytest.raises(SystemExit) as exit_info:
        m.main(args)
    assert str(exit_info.value) == f"sac_ofe.py: error: {expected}"
    assert not (tmp_path / "run" / "model.pt").exists()


def test_a_checkpoint_is_not_written_over_a_non_finite_loss(tmp_path, monkeypatch):
    import torch

    # the first checkpoint falls due at an episode's end from step 250 on, after learning began (at 200)
    m, args = parse("sac_ofe.py", ["--log-frequency", "1000", "--checkpoint-frequency", "250"], tmp_path)
    update = m.Agent.update
    monkeypatch.setattr(m.Agent, "update", lambda agent, batch: {**update(agent, batch),
                                                                 "actor_loss": torch.tensor(float("inf"))})
    with pytest.raises(SystemExit) as exit_info:
        m.main(args)
    message = str(exit_info.value)
    step = int(re.search(r"by step (\d+);", message).group(1))
    assert message.startswith("sac_ofe.py: error: non-finite actor_loss (inf) by step ") and 250 <= step < 300
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_a_start_that_failed_leaves_nothing_that_blocks_the_same_folder(tmp_path, monkeypatch):
    """A crash after config.json was written, before the first step (an eval env that fails to build): the corrected
    command runs in the same --output-dir without --overwrite."""
    import run_utils as ru

    m, args = parse("sac_ofe.py", SHORT, tmp_path)
    make_env, calls = ru.make_env, []

    def second_fails(*a, **k):
        calls.append(a)
        if len(calls) == 2:  # the first eval env: after Run.start
            raise RuntimeError("a crash before the first step")
        return make_env(*a, **k)

    monkeypatch.setattr(ru, "make_env", second_fails)
    with pytest.raises(RuntimeError):
        m.main(args)
    assert (tmp_path / "run" / "config.json").exists()  # the stub that blocked the rerun
    monkeypatch.setattr(ru, "make_env", make_env)
    assert m.main(args) == str(tmp_path / "run")
    assert (tmp_path / "run" / "model.pt").exists()
    assert len([n for n in os.listdir(tmp_path / "run") if n.startswith("events.out")]) == 1  # the stub's went
    with pytest.raises(SystemExit, match="holds another run's results"):  # a run that trained is kept
        m.main(args)



# the command line's own promise, in a fresh interpreter: one line, status 1, no traceback (before: math.log's
# "math domain error" and torch's "Invalid learning rate" in a worker, each a traceback); in-process below
@pytest.mark.slow
@pytest.mark.parametrize("script,flags,line", [
    ("sac_ofe.py", [*TINY_ARGS["sac_ofe.py"], "--alpha", "0"], "--alpha must be positive and finite, not 0.0"),
    ("arch_search.py", ["--learning-rate", "-1", "--train-transitions", "300", "--test-transitions", "100"],
     "--learning-rate must be positive and finite, not -1.0")])
def test_numbers_that_gave_tracebacks_are_one_line_on_the_command_line(tmp_path, script, flags, line):
    proc = run_script(script, "--output-dir", tmp_path / "run", *flags, check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert [e for e in proc.stderr.splitlines() if "error:" in e] == [f"{script}: error: {line}"]
    assert not (tmp_path / "run").exists()


# The refusals of the other scripts' fresh interpreters above, made in this worker: the message and that nothing
# was written (-m "not slow" runs these; the whole suite both)
@pytest.mark.parametrize("script,flags,line", [
    ("arch_search.py", ["--threads", "-1"], "--threads must be positive, not -1"),
    ("arch_search.py", ["--learning-rate", "-1", "--train-transitions", "300", "--test-transitions", "100"],
     "--learning-rate must be positive and finite, not -1.0"),
    ("benchmark/throughput.py", ["--threads", "-1"], "--threads must be positive, not -1")])
def test_the_other_scripts_refuse_bad_numbers_in_one_line(tmp_path, script, flags, line):
    import run_utils as ru

    m = load_script(script)
    out = ["--output-dir" if script == "arch_search.py" else "--output", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as exit_info:
        m.main(ru.cli(m.Args, args=[*flags, *out]))
    assert str(exit_info.value) == f"{os.path.basename(script)}: error: {line}"
    assert not (tmp_path / "out").exists()
