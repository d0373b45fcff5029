"""What the scripts tell a person: the resume line, evaluate.py's summary, the help of every flag."""

import contextlib
import io
import os
import re
import runpy
import sys
from unittest import mock

import pytest
from conftest import ROOT, TINY_ARGS, run_script


@pytest.mark.slow
def test_resume_says_from_which_step(tmp_path):
    run_dir = tmp_path / "run"
    flags = [*TINY_ARGS["ppo_ofe.py"], "--checkpoint-frequency", "100"]
    first = run_script("ppo_ofe.py", "--output-dir", run_dir, *flags)
    assert "resuming" not in first.stdout
    # PPO checkpoints at rollout ends (--horizon 100): the last before step 300 is at 200
    proc = run_script("ppo_ofe.py", "--output-dir", run_dir, *flags, "--total-timesteps", "400", "--resume")
    assert "resuming from step 200 (the checkpoint's) to 400" in proc.stdout.splitlines()


HELP_SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py", "arch_search.py", "evaluate.py",
                "benchmark/run.py", "benchmark/report.py", "benchmark/throughput.py", "benchmark/update_stats.py"]


class Utf8Out(io.StringIO):
    encoding = "utf-8"  # as a UTF-8 terminal or pipe: tyro draws its boxes in UTF-8 only then


def help_of(script):
    """The usage line, and each argument's help as one string (tyro's boxes, wide enough not to wrap the names).

    In-process: the script's own `__main__` block runs with `--help` (its own tyro config), without the ~3 s of a
    fresh interpreter importing torch for each script."""
    out = Utf8Out()
    with mock.patch.object(sys, "argv", [script, "--help"]), mock.patch.dict(os.environ, COLUMNS="300"), \
            contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        runpy.run_path(os.path.join(ROOT, script), run_name="__main__")
    assert exit_.value.code in (0, None), f"{script} --help exited {exit_.value.code}"
    lines = out.getvalue().splitlines()
    arguments = []
    for line in lines:
        if line.startswith("│ ") and line.rstrip().endswith("│"):
            content = line[2:].rstrip()[:-1].rstrip()
            if not content.startswith(" "):
                arguments.append(content)
            elif arguments:
                arguments[-1] += " " + content.strip()
    return lines[0], arguments


@pytest.mark.parametrize("script", HELP_SCRIPTS)
def test_every_flag_shows_one_default_and_a_no_flag_not_its_fields(script):
    usage, arguments = help_of(script)
    assert arguments
    for text in arguments:
        assert text.count("(default") <= 1, f"{script}: two defaults in {text!r}"
        # tyro would print the field's True beside the flag that sets it to False
        assert not (text.startswith("--no-") and "(default: True)" in text), f"{script}: {text!r}"
    assert not re.search(r"\] STR\b", usage), f"{script}: a positional argument shown as STR: {usage!r}"


def test_ppos_no_aux_names_its_one_critic():
    (no_aux,) = [text for text in help_of("ppo_ofe.py")[1] if text.startswith("--no-aux ")]
    assert "the critic's loss trains the OFENet" in no_aux


def test_positional_arguments_are_named_for_what_they_are():
    assert help_of("evaluate.py")[0].endswith("[OPTIONS] RUN_DIR")
    assert "[-h] RESULTS_DIR " in help_of("benchmark/report.py")[0]
