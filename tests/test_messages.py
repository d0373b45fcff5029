"""What the scripts tell a person: the resume line, evaluate.py's summary, the help of every flag, a usage error."""

import contextlib
import io
import os
import re
import runpy
import sys
from unittest import mock

import pytest
from conftest import ROOT

import run_utils as ru

# The resume line ("resuming from step N (the checkpoint's) to M"): tests/test_reliability.py's resume of each script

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


@pytest.mark.parametrize("script", HELP_SCRIPTS)
def test_a_no_flag_shows_no_default_false(script):
    # "--no-ofe ... (default: False)" read as "the OFENet is off by default" (issue 41, item 7): a flag that is off
    # unless given needs no default, and --no-autotune's "(default: False)" meant autotune on
    usage, arguments = help_of(script)
    shown = [text for text in arguments if text.startswith("--no-") and "(default: False)" in text]
    assert shown == [], f"{script}: {shown}"


def test_ppos_no_aux_names_its_one_critic():
    (no_aux,) = [text for text in help_of("ppo_ofe.py")[1] if text.startswith("--no-aux ")]
    assert "the critic's loss trains the OFENet" in no_aux


def test_positional_arguments_are_named_for_what_they_are():
    assert help_of("evaluate.py")[0].endswith("[OPTIONS] RUN_DIR")
    assert help_of("benchmark/report.py")[0].endswith("[OPTIONS] RESULTS_DIR")  # its many options folded by tyro


class AsciiOut(io.StringIO):
    encoding = "ascii"  # tyro draws ASCII boxes then


class TerminalOut(Utf8Out):
    def isatty(self):  # tyro colours its boxes on a terminal
        return True


def usage_error(script, *argv, out=Utf8Out, columns="80"):
    """What the script prints on stderr, and its exit status, for a command line tyro refuses (in-process, as
    help_of)."""
    err = io.StringIO()
    with mock.patch.object(sys, "argv", [script, *argv]), mock.patch.dict(os.environ, COLUMNS=columns, TERM="xterm"), \
            contextlib.redirect_stdout(out()), contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exit_:
        runpy.run_path(os.path.join(ROOT, script), run_name="__main__")
    return err.getvalue(), exit_.value.code


@pytest.mark.parametrize("out", [Utf8Out, AsciiOut, TerminalOut])
@pytest.mark.parametrize("columns", ["40", "300"])
def test_a_usage_error_is_one_line_in_any_box(out, columns):
    """tyro's box, UTF-8 or ASCII, coloured or not, wrapped at 40 columns or not: the same one line, status 2."""
    assert usage_error("ppo_ofe.py", "--actor-input", "foo", out=out, columns=columns) == (
        "ppo_ofe.py: error: invalid choice 'foo' for argument '--actor-input'. Expected one of ('z_o', 'obs'); "
        "see ppo_ofe.py --help\n", 2)


@pytest.mark.parametrize("script, argv, line", [
    ("sac_ofe.py", ["--ofe-layer", "6"], "Unrecognized options: --ofe-layer, 6 (perhaps you meant --ofe-layers or "
                                         "--ofe-lr)"),
    ("td3_ofe.py", ["--total-timesteps", "1e3"],
     "Error parsing --total-timesteps: invalid literal for int() with base 10: '1e3'"),
    ("ml_sac.py", ["--env-id"], "Missing value for argument '--env-id'. Expected 1 values"),
    ("arch_search.py", ["--nope"], "Unrecognized options: --nope"),
    ("evaluate.py", [], "Missing from {path}: RUN_DIR"),  # tyro names the script as it was called
    ("benchmark/run.py", ["--suite", "quick", "--worker", "2"],
     "Unrecognized options: --worker, 2 (perhaps you meant --workers)"),
    ("benchmark/report.py", [], "Missing from {path}: RESULTS_DIR"),
    ("benchmark/update_stats.py", ["runs", "--tag", "x"], "Unrecognized options: --tag, x (perhaps you meant --tags)"),
    ("benchmark/throughput.py", ["--bogus"], "Unrecognized options: --bogus"),
    ("benchmark/store.py", ["--git-ad"], "Unrecognized options: --git-ad (perhaps you meant --git-add)"),
])
def test_each_kind_of_usage_error_is_one_line(script, argv, line):
    """The scripts' and the harness tools' alike (sb3_check.py's is report.cli too, with SB3 to import)."""
    line, prog = line.replace("{path}", os.path.join(ROOT, script)), os.path.basename(script)  # runpy: by its path
    assert usage_error(script, *argv) == (f"{prog}: error: {line}; see {prog} --help\n", 2)


def test_text_that_is_not_a_box_comes_back_in_one_line():
    assert ru.usage_error_line("something\n  went wrong\n") == "something went wrong"
