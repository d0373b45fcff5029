"""arch_search.py: a tiny grid end to end, resuming after a kill, the transition cache, best.json."""

import os
import re
import shutil
import signal
import sys
import time

import pytest
import tyro
from conftest import ROOT, load_script, read_csv, read_json, run_script, signal_at, tiny_run

arch = load_script("arch_search.py")

# 2 blocks x 2 layer counts x 2 activations x 2 seeds = 16 runs of a few hundred updates on Hopper
TINY = ["--env-id", "Hopper-v4", "--train-transitions", "1500", "--test-transitions", "300", "--updates", "150",
        "--batch-size", "64", "--seeds", "2", "--blocks", "mlp", "densenet", "--layers", "2", "4",
        "--activations", "swish", "tanh"]


@pytest.fixture
def search(tmp_path):
    return lambda *flags, check=True: run_script("arch_search.py", *TINY, "--cache-dir", tmp_path / "cache",
                                                 "--output-dir", tmp_path / "out", *flags, check=check)


GRID = ("--seeds", "1", "--layers", "2", "--activations", "tanh")  # mlp and densenet, one run each


@pytest.fixture
def searched(tmp_path, shared, search):
    """`search` with the search of GRID done in tmp_path (its cache and scores): a copy of one made once a session,
    which three tests read."""
    make = lambda d: run_script("arch_search.py", *TINY, "--cache-dir", d / "cache", "--output-dir", d / "out",
                                *GRID) and None
    done, _ = shared.folder(["arch_search.py", *TINY, *GRID], make)
    for name in ("cache", "out"):
        shutil.copytree(done / name, tmp_path / name)
    return search


# one worker trains in the search's own process (the fast loop's); two, in a pool of fresh interpreters (~3 s each to
# start: the whole suite's)
@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_tiny_grid_end_to_end(tmp_path, search, workers):
    # the last of a flag counts: 8 runs of 40 updates (2 blocks x 2 activations x 2 seeds)
    proc = search("--workers", workers, "--updates", "40", "--layers", "2")
    out = tmp_path / "out"
    rows = read_csv(out / "scores.csv")
    assert len(rows) == 8 and list(rows[0]) == list(arch.FIELDS)
    assert {(r["block"], r["layers"], r["activation"], r["seed"]) for r in rows} == {
        (b, "2", a, str(s)) for b in ("mlp", "densenet") for a in ("swish", "tanh") for s in (1, 2)}
    assert all(float(r["test_loss"]) > 0 and int(r["parameters"]) > 0 for r in rows)
    ranking = read_csv(out / "ranking.csv")
    scores = [float(r["score_mean"]) for r in ranking]
    assert len(ranking) == 4 and scores == sorted(scores)
    best = read_json(out / "best.json")
    assert best["flags"] == ["--ofe-block", best["block"], "--ofe-layers", str(best["layers"]),
                             "--ofe-activation", best["activation"]]
    assert best["best_densenet"]["block"] == "densenet"
    assert (out / "scores.png").stat().st_size > 10_000 and "| 1 |" in (out / "ranking.md").read_text()
    assert "ETA" in proc.stdout


@pytest.mark.slow
def test_best_json_is_accepted_by_the_rl_scripts(tmp_path, shared, searched):
    best = read_json(tmp_path / "out" / "best.json")  # any grid's best.json: GRID's
    for script in ("sac_ofe.py", "td3_ofe.py"):
        # a tiny run cut to 20 learning steps and its final evaluation (GRID's best, densenet, is none of
        # tests/test_smoke.py's runs: nothing to share)
        run_dir, _ = shared.run(*tiny_run(script, "Hopper-v4", *best["flags"], "--learning-starts", "100",
                                          "--total-timesteps", "120"))
        config = read_json(run_dir / "config.json")["args"]
        assert (config["ofe_block"], config["ofe_layers"], config["ofe_activation"]) == \
            (best["block"], best["layers"], best["activation"])


@pytest.mark.slow
def test_an_interrupted_search_resumes_where_it_stopped(tmp_path):
    # 40 updates a run (the last of a flag counts): what is kept and redone is the same at TINY's 150
    flags = [*TINY, "--updates", "40", "--cache-dir", str(tmp_path / "cache"), "--output-dir", str(tmp_path / "out")]
    cmd = [sys.executable, os.path.join(ROOT, "arch_search.py"), *flags]
    scores = tmp_path / "out" / "scores.csv"
    # its progress line comes once a run's row is in scores.csv
    code, _, _ = signal_at(cmd, "[3/16]", signal.SIGKILL, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert code == -signal.SIGKILL, "the search ended before it could be killed"
    before = read_csv(scores)
    assert 3 <= len(before) < 16, "the search was not interrupted"

    rerun = run_script("arch_search.py", *flags)
    assert re.search(rf"(?<!\d){len(before)} already in", rerun.stdout) and "(cached)" in rerun.stdout
    after = read_csv(scores)
    keys = [(r["block"], r["layers"], r["activation"], r["seed"]) for r in after]
    assert len(after) == 16 and len(set(keys)) == 16  # each run once
    assert after[:len(before)] == before  # what was done is kept, not trained again


def process_state(pid):
    """The state letter of a process in /proc (R, S, Z, ...), None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return None


# Ctrl-C while the pool's workers import (a second after the data is in) and while they train
@pytest.mark.slow
@pytest.mark.parametrize("marker,delay,said", [
    ("transitions:", 1.0, "no run of the grid had ended"),
    ("[1/16]", 0.0, "the scores so far are kept in {scores}: the same command goes on from them")])
def test_ctrl_c_ends_a_search_and_its_workers_in_one_line(tmp_path, marker, delay, said):
    out = tmp_path / "out"
    cmd = [sys.executable, os.path.join(ROOT, "arch_search.py"), *TINY, "--workers", "2", "--cache-dir",
           str(tmp_path / "cache"), "--output-dir", str(out)]
    code, err, children = signal_at(cmd, marker, delay=delay)
    assert code == 130 and "Traceback" not in err, err
    said = said.format(scores=out / "scores.csv")
    assert [line for line in err.splitlines() if "interrupted" in line] == [f"arch_search.py: interrupted; {said}"]
    # the pool's two workers and multiprocessing's resource tracker, all ended within seconds (the tracker ends once
    # it sees its parent gone; a zombie waits for init to reap it)
    deadline = time.time() + 10
    while any(process_state(pid) not in (None, "Z") for pid in children) and time.time() < deadline:
        time.sleep(0.1)
    assert len(children) == 3 and all(process_state(pid) in (None, "Z") for pid in children)
    assert all(children.values())  # each ignored Ctrl-C from its start, leaving it to the main process


# Another value of each flag, valid on its own; those in SCORED change a run's score, the others only the grid or
# where and how fast it runs (their scores stay comparable)
OTHER_VALUE = {"env_id": "Hopper-v4", "env_kwargs": '{"terminate_when_unhealthy": false}', "seed": 2,
               "train_transitions": 999, "test_transitions": 99, "ofe_units": 242, "no_bn": True, "updates": 11,
               "batch_size": 32, "learning_rate": 1e-3, "blocks": ("mlp",), "layers": (4,),
               "activations": ("relu",), "seeds": 2, "workers": 2, "threads": 2, "cache_dir": "elsewhere"}
SCORED = {"env_id", "env_kwargs", "seed", "train_transitions", "test_transitions", "ofe_units", "no_bn", "updates",
          "batch_size", "learning_rate"}


def test_a_search_refuses_a_directory_made_with_any_setting_that_changes_a_score(tmp_path, monkeypatch):
    import dataclasses

    arch = load_script("arch_search.py")

    class Collecting(Exception):  # the settings passed: the search would collect its transitions now
        pass

    def stop(*_):
        raise Collecting

    monkeypatch.setattr(arch, "load_or_collect", stop)
    base = arch.Args(layers=(2,), activations=("tanh",), seeds=1, train_transitions=500, test_transitions=100,
                     updates=10, output_dir=str(tmp_path / "out"), cache_dir=str(tmp_path / "cache"))
    with pytest.raises(Collecting):
        arch.main(base)  # writes search.json
    # one architecture scored (a search that wrote nothing else is a start that failed: it does not block)
    arch.ru.append_csv_row(str(tmp_path / "out" / "scores.csv"), arch.FIELDS,
                           {"block": "mlp", "layers": 2, "activation": "tanh", "seed": 1, "test_loss": 0.1,
                            "train_loss": 0.1, "parameters": 1, "seconds": 1.0})
    assert set(OTHER_VALUE) == {f.name for f in dataclasses.fields(arch.Args)} - {"output_dir", "overwrite"}
    for name, value in OTHER_VALUE.items():
        other = dataclasses.replace(base, **{name: value})
        if name in SCORED:
            with pytest.raises(SystemExit, match="other settings"):
                arch.main(other)
        else:
            with pytest.raises(Collecting):
                arch.main(other)


@pytest.mark.slow
def test_other_settings_in_the_same_directory_are_refused(tmp_path, searched):
    search = searched  # GRID's search done there
    proc = search("--updates", "200", check=False)
    assert proc.returncode != 0 and "other settings" in proc.stderr and "Traceback" not in proc.stderr
    search("--updates", "200", "--seeds", "1", "--layers", "2", "--activations", "tanh", "--overwrite")
    assert len(read_csv(tmp_path / "out" / "scores.csv")) == 2


@pytest.mark.slow
def test_a_corrupt_cache_or_a_cut_scores_row_is_redone_and_ranked(tmp_path, searched):
    search, grid = searched, GRID  # GRID's search done there
    out = tmp_path / "out"
    ranking, best = (out / "ranking.csv").read_text(), read_json(out / "best.json")
    (cached,) = (tmp_path / "cache").iterdir()
    cached.write_bytes(b"garbage")
    scores = out / "scores.csv"
    header, first, second = scores.read_text().splitlines()
    scores.write_text(f"{header}\n{first}\n{second[:len(second) // 2]}")  # a kill cut the last row short
    proc = search(*grid)
    assert "unreadable" in proc.stdout and "collecting again" in proc.stdout and "1 already in" in proc.stdout
    # the redone row is a row of its own, not glued onto the cut one, and both architectures are ranked
    assert scores.read_text().splitlines()[:2] == [header, first] and len(read_csv(scores)) == 2
    assert (out / "ranking.csv").read_text() == ranking and read_json(out / "best.json") == best


@pytest.mark.parametrize("flags,expected", [(["--env-id", "CartPole-v1"], "Box"), (["--updates", "0"], "positive"),
                                            (["--blocks", "resnet", "--layers", "3"], "grid is empty"),
                                            (["--layers", "0"], "--layers must be positive, not 0"),
                                            (["--batch-size", "1501"], "must not exceed --train-transitions (1500)"),
                                            # issue 41: a traceback each, before (torch's "Invalid learning rate",
                                            # BatchNorm's "Expected more than 1 value per channel", a glfw abort)
                                            (["--learning-rate", "-1"],
                                             "--learning-rate must be positive and finite, not -1.0"),
                                            (["--learning-rate", "nan"],
                                             "--learning-rate must be positive and finite, not nan"),
                                            (["--batch-size", "1"],
                                             "--batch-size must be at least 2, not 1: BatchNorm"),
                                            (["--seed", "4294967296"], "--seed must lie in [0, 2**32 - 1]"),
                                            (["--env-kwargs", '{"render_mode": "human"}'],
                                             "--env-kwargs may not set render_mode ('human')"),
                                            (["--env-kwargs", '{"ctrl_cost_weight": "abc"}'],
                                             "bad --env-kwargs for Hopper-v4: its first step fails (TypeError")])
def test_bad_input(tmp_path, flags, expected):
    # in-process: the command line's path to main() is tests/test_errors.py's (negative --threads)
    args = tyro.cli(arch.Args, args=[*TINY, "--cache-dir", str(tmp_path / "cache"), "--output-dir",
                                     str(tmp_path / "out"), *flags], config=(tyro.conf.FlagCreatePairsOff,))
    with pytest.raises(SystemExit) as exit_info:
        arch.main(args)
    message = str(exit_info.value)
    assert message.startswith("arch_search.py: error: ") and expected in message and "\n" not in message, message
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_a_cache_dir_that_cannot_be_made_is_refused_before_the_collection(tmp_path, monkeypatch):
    monkeypatch.setattr(arch, "collect", lambda *a: pytest.fail("collected transitions it could not keep"))
    args = tyro.cli(arch.Args, args=[*TINY, "--cache-dir", "/proc/ofenet-no-such/cache", "--output-dir",
                                     str(tmp_path / "out")], config=(tyro.conf.FlagCreatePairsOff,))
    with pytest.raises(SystemExit) as exit_info:
        arch.main(args)
    assert str(exit_info.value).startswith("arch_search.py: error: cannot create the --cache-dir /proc/ofenet-no-such")


def test_the_grid_says_why_it_skips_an_architecture(capsys):
    args = tyro.cli(arch.Args, args=[*TINY, "--blocks", "resnet", "densenet", "--layers", "3", "--ofe-units", "8"])
    assert arch.grid(args) == []
    err = capsys.readouterr().err
    assert "skipping resnet with 3 layers (two per block: it needs an even count)" in err
    assert "skipping densenet with 3 layers (--ofe-units 8 does not divide by 3)" in err


def test_growing_replay_samples_only_the_first_n_transitions(monkeypatch):
    seen = []
    real = arch.torch.randint
    monkeypatch.setattr(arch.torch, "randint", lambda high, size: seen.append(high) or real(high, size))
    arch.DATA.update(train_obs=arch.torch.randn(50, 11), train_act=arch.torch.randn(50, 3),
                     train_next_obs=arch.torch.randn(50, 11), test_obs=arch.torch.randn(10, 11),
                     test_act=arch.torch.randn(10, 3), test_next_obs=arch.torch.randn(10, 11), target_dim=11)
    row = arch.train_one(("densenet", 2, "swish", 1, {"ofe_units": 40, "no_bn": False, "updates": 60,
                                                     "batch_size": 8, "learning_rate": 3e-4}))
    assert seen == [min(n, 50) for n in range(1, 61)] and row["test_loss"] > 0


def test_the_training_set_is_the_first_transitions_collected_in_order():
    """The growing replay's "first N" must be the first N collected: consecutive transitions of one episode."""
    args = arch.Args(env_id="HalfCheetah-v4", train_transitions=300, test_transitions=100)  # no termination
    data = arch.collect(args, {})
    obs, next_obs = data["train_obs"], data["train_next_obs"]
    assert (obs[1:] == next_obs[:-1]).all()
    assert (data["test_obs"][0] == next_obs[-1]).all()  # the test set comes after, from the same episode


def test_a_search_that_scored_nothing_does_not_block_the_corrected_command(tmp_path, monkeypatch):
    """A start that failed (before, a refusal or a crash after search.json was written) leaves a search.json of
    other settings and no score: the corrected command takes the same --output-dir without --overwrite."""
    class Collecting(Exception):  # the settings passed: the search would collect its transitions now
        pass

    def stop(*_):
        raise Collecting

    out = tmp_path / "out"
    out.mkdir()
    (out / "search.json").write_text('{"env_id": "Hopper-v4", "learning_rate": -1.0}')
    monkeypatch.setattr(arch, "load_or_collect", stop)
    args = tyro.cli(arch.Args, args=[*TINY, "--cache-dir", str(tmp_path / "cache"), "--output-dir", str(out)],
                    config=(tyro.conf.FlagCreatePairsOff,))
    with pytest.raises(Collecting):
        arch.main(args)
    assert read_json(out / "search.json")["learning_rate"] == args.learning_rate
