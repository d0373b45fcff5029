"""Bad input: one clear line on stderr, a non-zero exit, no traceback, and nothing earlier lost."""

import pytest
from conftest import TINY_ARGS, run_script

BAD = {
    "unknown env": (["--env-id", "Hoper-v4"], "Did you mean: `Hopper`"),
    "unknown version": (["--env-id", "Hopper-v9"], "v9"),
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


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("script", sorted(TINY_ARGS))
def test_bad_input_gives_one_clear_line(tmp_path, script, case):
    flags, expected = BAD[case]
    proc = run_script(script, "--output-dir", tmp_path / "run", *TINY_ARGS[script], *flags, check=False)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    # Gymnasium's own deprecation warning for v4 tasks may precede it; the error itself is one line.
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not is_gym_warning(line)]
    assert len(lines) == 1 and "error:" in lines[0] and expected in lines[0], proc.stderr


def is_gym_warning(line):
    return "DeprecationWarning" in line or line.strip() == "logger.deprecation("
