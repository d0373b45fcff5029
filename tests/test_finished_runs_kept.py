"""Nothing finished is redone or overwritten unasked (issue 60, item 1), and a suite borrows another suite's finished
runs of the same command (issue 57, item 1): the plan called in-process as run.py calls it.

Each test was seen red on the mutant its docstring names (the commit message lists them)."""

import json
import os
import sys

import pytest
from conftest import ROOT
from test_harness_inputs import ended_run

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import report  # noqa: E402
import run as harness_module  # noqa: E402
import suites  # noqa: E402

FLAGS = ["--suite", "smoke", "--methods", "sac", "--seeds", "1"]


def finished_with(results, command_of):
    """The smoke suite's Hopper-v4 SAC seed 1 as a finished run whose run.json holds command_of(the plan's)."""
    (run,) = harness_module.plan(harness_module.parse(FLAGS + ["--results-dir", str(results)]))
    run_dir = ended_run(results / "Hopper-v4" / "sac" / "seed1", [200, 400], summary_steps=400)
    (run_dir / "run.json").write_text(json.dumps({"command": command_of(run["command"])}))
    return run, run_dir


def resumed_on_two_threads(command):
    """As `medium`'s Walker2d-v4 SAC (OFE) seed 3 and Ant-v4 SAC (OFE) seed 1 were: resumed with --threads 2 after
    the harness's --threads 1, from a worktree of another path."""
    at = command.index("--output-dir")
    return [command[0], "/work/wt/frozen3/sac_ofe.py", *command[2:at], "--threads", "2", *command[at:]]


def test_a_run_resumed_on_more_threads_is_the_same_finished_run(tmp_path, capsys):
    """Mutant: --threads left in a run's identity (out of SPEED_ONLY): the plan called it changed and would replace
    it. The dry run plans 0 runs, as `run.py --suite medium --dry-run` must on a fresh clone."""
    run, _ = finished_with(tmp_path / "smoke", resumed_on_two_threads)
    assert harness_module.status(run) == "finished"
    assert harness_module.main(harness_module.parse(FLAGS + ["--results-dir", str(tmp_path / "smoke"),
                                                             "--dry-run"])) == 0
    out = capsys.readouterr().out.splitlines()
    assert "1 finished already, 0 to run" in out[0] and out[1] == "# Hopper-v4/sac/seed1: finished"


@pytest.mark.parametrize("flag,words", [("--log-frequency", ["500"]), ("--checkpoint-frequency", ["0"]),
                                        ("--track", []), ("--capture-video", [])])
def test_the_other_speed_only_flags_leave_a_run_as_it_is(flag, words):
    a = ["python", "sac_ofe.py", "--env-id", "Hopper-v4", "--seed", "1", "--output-dir", "x"]
    assert harness_module.same_run(a, [*a[:-2], flag, *words, *a[-2:]])
    assert not harness_module.same_run(a, [*a[:-2], "--gamma", "0.9", *a[-2:]])
    # a thread count is a run's speed: the cost's key keeps it
    assert harness_module.command_key([*a, "--threads", "2"], harness_module.COST_NEUTRAL) != \
        harness_module.command_key(a, harness_module.COST_NEUTRAL)


def test_a_run_finished_by_another_command_is_kept_and_named_until_overwrite(tmp_path, capsys, monkeypatch):
    """Mutant: a changed run planned to run again without --overwrite (KEPT without "changed"): the documented
    command would delete a finished run because the suite's command moved."""
    results = tmp_path / "smoke"
    args = FLAGS + ["--results-dir", str(results)]
    run, run_dir = finished_with(results, lambda c: [*c[:-2], "--gamma", "0.9", *c[-2:]])
    assert harness_module.status(run) == "changed"
    assert harness_module.main(harness_module.parse(args + ["--dry-run"])) == 0
    out = capsys.readouterr().out.splitlines()
    assert "0 finished already, 1 changed (finished by another command: left as they are; --overwrite runs them " \
           "again), 0 to run" in out[0]
    assert out[1] == "# Hopper-v4/sac/seed1: changed; made with --gamma 0.9, the suite gives no --gamma"
    assert not out[2].endswith("--overwrite")

    launched = []
    monkeypatch.setattr(harness_module.launch, "run_local", lambda todo, *a: launched.extend(todo) or {})
    before = {name: (run_dir / name).read_bytes() for name in os.listdir(run_dir)}
    assert harness_module.main(harness_module.parse(args)) == 1  # it says so, and exits non-zero
    err = capsys.readouterr().err
    assert "1 changed run left as they are: Hopper-v4/sac/seed1 (made with --gamma 0.9, the suite gives no " \
           "--gamma). Pass --overwrite" in err
    assert launched == [] and all((run_dir / n).read_bytes() == b for n, b in before.items() if n != "report.md")

    assert harness_module.main(harness_module.parse(args + ["--overwrite", "--dry-run"])) == 0
    out = capsys.readouterr().out.splitlines()
    assert "0 finished already, 1 to run" in out[0] and out[2].endswith(" --overwrite")


def test_changed_text_names_each_flag_that_differs():
    key = lambda *w: ["python", "sac_ofe.py", *w]
    assert harness_module.changed_text(key("--gamma", "0.9", "--tau", "0.01"), key("--tau", "0.005", "--no-ofe")) \
        == "made with --gamma 0.9, the suite gives no --gamma; made with --tau 0.01, the suite gives --tau 0.005; " \
           "made without --no-ofe, the suite gives --no-ofe"
    assert harness_module.changed_text(key("--a", "--b"), key("--b", "--a")) == "the same flags in another order"
    assert harness_module.changed_text(["python", "td3_ofe.py"], key()) == "made by td3_ofe.py, the suite gives " \
                                                                             "sac_ofe.py"


@pytest.fixture
def borrowing_suite(monkeypatch):
    """The smoke suite's SAC, under a name the harness's --suite takes, as a suite that borrows the smoke suite's
    finished runs."""
    monkeypatch.setitem(suites.SUITES, "medium-ablation", suites.Suite(
        "borrows smoke's runs", ("Hopper-v4",), ("sac", "sac-ofe"), 2, 400, window=200,
        script_flags=suites.SMOKE_FLAGS, checkpoint_frequency=250, borrow=("smoke",)))


def test_a_suite_borrows_another_suites_finished_run_of_the_same_command(tmp_path, capsys, borrowing_suite,
                                                                           monkeypatch):
    """Mutant: borrowed_run finding nothing: the borrowing suite would train `medium`'s runs again."""
    results = tmp_path / "results"
    finished_with(results / "smoke", resumed_on_two_threads)  # seed 1 of smoke's SAC, threads aside the same
    other = ended_run(results / "smoke" / "Hopper-v4" / "sac" / "seed2", [200, 400], summary_steps=400)
    (other / "run.json").write_text(json.dumps({"command": ["python", "sac_ofe.py", "--gamma", "0.9"]}))
    args = ["--suite", "medium-ablation", "--results-dir", str(results / "medium-ablation")]
    assert harness_module.main(harness_module.parse(args + ["--dry-run"])) == 0
    out = capsys.readouterr().out.splitlines()
    assert "1 finished already (1 of them in smoke, the same commands), 3 to run" in out[0]
    assert out[1] == "# Hopper-v4/sac/seed1: finished in smoke/Hopper-v4/sac/seed1"
    assert out[3] == "# Hopper-v4/sac/seed2: new"  # smoke's seed 2 was made by another command

    reported = {}
    monkeypatch.setattr(harness_module.launch, "run_local", lambda todo, *a: {})
    monkeypatch.setattr(harness_module.report, "report", lambda *a, **k: reported.update(k))
    harness_module.main(harness_module.parse(args))
    assert reported["also"] == (str(results / "smoke" / "Hopper-v4" / "sac" / "seed1"),)


def test_the_report_takes_another_suites_runs_beside_its_own(tmp_path):
    """Mutant: report() ignoring `also`: the borrowed runs missing from the suite's table and figure."""
    def stored(folder, label, role, seed):
        ended_run(folder, [100, 200], summary_steps=200)
        (folder / "evaluations.csv").write_text(",".join(report.COLUMNS) + "\n" + "".join(
            f"{s},{s / 10 + seed},0,1,,1,1\n" for s in (100, 200)))
        (folder / "run.json").write_text(json.dumps({"env_id": "Hopper-v4", "label": label, "algo": "SAC",
                                                     "role": role, "seed": seed, "steps": 200}))
    for seed in (1, 2):
        stored(tmp_path / "mine" / "Hopper-v4" / "sac-no-bn" / f"seed{seed}", "SAC no-bn", "", seed)
        stored(tmp_path / "theirs" / "Hopper-v4" / "sac" / f"seed{seed}", "SAC", "raw", seed)
    out = report.report(str(tmp_path / "mine"), window=100, output_dir=str(tmp_path / "out"),
                        also=(str(tmp_path / "theirs" / "Hopper-v4"),))
    assert out["runs"] == 4 and set(out["summary"]["method"]) == {"SAC no-bn", "SAC"}
    assert report.main(report.Args(str(tmp_path / "mine"), window=100, output_dir=str(tmp_path / "cli"),
                                   also=(str(tmp_path / "theirs"),))) == 0
    assert "SAC no-bn" in (tmp_path / "cli" / "report.md").read_text()
    with pytest.raises(SystemExit, match="no such folder: .*nowhere"):
        report.main(report.Args(str(tmp_path / "mine"), also=(str(tmp_path / "nowhere"),)))


def test_the_report_writes_a_suites_page_files_into_its_docs_folder_in_one_scheme(tmp_path, monkeypatch):
    """report.py --docs: report.md, curves.png and the per-seed CSV land in docs/results/<suite>/ under the same
    names for every suite (issue 59), beside the page that links them."""
    run_dir = tmp_path / "results" / "my-suite" / "Hopper-v4" / "sac" / "seed1"
    ended_run(run_dir, [100, 200], summary_steps=200)
    (run_dir / "evaluations.csv").write_text(",".join(report.COLUMNS) + "\n100,1,0,1,,1,1\n200,2,0,1,,1,1\n")
    (run_dir / "run.json").write_text(json.dumps({"env_id": "Hopper-v4", "label": "SAC", "algo": "SAC", "role": "raw",
                                                  "seed": 1, "steps": 200}))
    monkeypatch.setattr(report, "DOCS", str(tmp_path / "docs" / "results"))
    assert report.main(report.Args(str(tmp_path / "results" / "my-suite"), window=100, docs=True)) == 0
    folder = tmp_path / "docs" / "results" / "my-suite"
    assert sorted(os.listdir(folder)) == sorted(report.DOCS_FILES)
    made = tmp_path / "results" / "my-suite" / "report"
    assert (folder / "report.md").read_text() == (made / "report.md").read_text()
