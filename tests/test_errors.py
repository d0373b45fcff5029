"""Bad input: one clear line, a non-zero exit, no traceback, and nothing built or lost before it."""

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


@pytest.mark.parametrize("script", SCRIPTS + ["ml_sac.py"])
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
}


@pytest.mark.parametrize("case", sorted(MORE_BAD))
@pytest.mark.parametrize("script", SCRIPTS)
def test_more_bad_input_is_one_clear_line(tmp_path, script, case):
    flags, expected = MORE_BAD[case]
    m, args = parse(script, flags, tmp_path)
    with pytest.raises(SystemExit, match=expected):
        m.main(args)
    assert not (tmp_path / "run").exists()


def test_ppo_out_of_memory_names_its_own_flag(tmp_path):
    m, args = parse("ppo_ofe.py", ["--total-timesteps", str(10**11), "--ofe-buffer-size", str(10**11)], tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        m.main(args)
    assert "no memory" in str(exit_info.value) and "--ofe-buffer-size" in str(exit_info.value)
    assert "--buffer-size" not in str(exit_info.value).replace("--ofe-buffer-size", "")
