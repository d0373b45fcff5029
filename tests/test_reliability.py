"""Kills, resumes, seeds, numerical faults and bad run directories: no run lost, no result corrupted."""

import io
import os
import re
import signal
import socket
import sys
import time
from dataclasses import asdict
from unittest import mock

import numpy as np
import pytest
import torch
from conftest import ROOT, TINY_ARGS, load_script, read_csv, run_in_process, run_script, signal_at, tensorboard_tags

import run_utils as ru

OFF_POLICY = ["--env-id", "Hopper-v4", "--total-timesteps", "600", "--learning-starts", "200",
              "--ofe-pretrain-steps", "20", "--batch-size", "64", "--ofe-batch-size", "64", "--eval-frequency", "200",
              "--eval-episodes", "2", "--log-frequency", "100", "--threads", "1"]
# 600 steps that evaluate every 200; with --checkpoint-frequency 300 the first checkpoint falls at the first episode
# end (PPO: rollout end) from step 300 on, the next from step 600 on (in a run extended to 800). Small networks: what
# these tests check (seeds, kills, resumes) is the plumbing around the learning, which a 2-layer OFENet of 8 units a
# layer goes through as the paper's 6 x 40 does, at about half the CPU time a learning step takes
RUNS = {
    "sac_ofe.py": [*OFF_POLICY, "--hidden-dim", "32", "--ofe-layers", "2", "--ofe-units", "16"],
    "td3_ofe.py": [*OFF_POLICY, "--hidden-dims", "32", "32", "--ofe-layers", "2", "--ofe-units", "16"],
    "ppo_ofe.py": ["--env-id", "Hopper-v4", "--total-timesteps", "600", "--learning-starts", "200",
                   "--ofe-pretrain-steps", "20", "--horizon", "100", "--minibatch-size", "50", "--update-epochs", "2",
                   "--ofe-batch-size", "64", "--eval-frequency", "200", "--eval-episodes", "2", "--threads", "1",
                   "--ofe-layers", "2", "--ofe-units", "16"],
    "ml_sac.py": [*(a.replace("--ofe-", "--ml-") for a in OFF_POLICY), "--hidden-dim", "32", "--ml-hidden", "16"],
}
HUGE_LR = {"sac_ofe.py": "--q-lr", "td3_ofe.py": "--learning-rate", "ppo_ofe.py": "--learning-rate",
           "ml_sac.py": "--q-lr"}
_tiny = TINY_ARGS["sac_ofe.py"]
TINY_ARGS_SAC = [a for i, a in enumerate(_tiny) if "--checkpoint-frequency" not in _tiny[max(i - 1, 0):i + 1]]
RESULTS = ("return_mean", "return_std", "length_mean", "aux_loss")
scripts = pytest.mark.parametrize("script", sorted(RUNS))


def main(script, *flags):
    """The script's main() on these flags, in this process."""
    import tyro

    m = load_script(script)
    return m.main(tyro.cli(m.Args, args=list(map(str, flags)), config=(tyro.conf.FlagCreatePairsOff,)))


def results(run_dir):
    rows = read_csv(os.path.join(run_dir, "evaluations.csv"))
    return [(int(r["global_step"]), *(r[k] for k in RESULTS)) for r in rows]


@pytest.mark.slow
@scripts
def test_same_seed_gives_the_same_evaluations(shared, script):
    """Two runs of a seed: the resume tests' reference run, which writes checkpoints every 300 steps (a checkpoint
    must not change a run either), and the longer run without checkpoints that an extended resume must match (what
    it does up to step 600 cannot depend on its budget of 800)."""
    a, b = longer(shared, script), reference(shared, script)
    assert "resuming" not in shared.run(script, *RUNS[script], "--checkpoint-frequency", "300", process=False)[1].stdout
    assert len(results(b)) == 3 and results(b)[-1][4] != ""  # aux_loss is part of what must match
    # PPO scores a rollout's last step before that rollout's update, but the run's last after it (evaluate_if_due)
    same = 2 if script == "ppo_ofe.py" else 3
    assert results(a)[:same] == results(b)[:same] and len(results(a)) == 4


def reference(shared, script):
    """A copy of the script's run of RUNS, checkpoints every 300 steps, never interrupted: trained once a session, in
    this process (what the kills and resumes compare needs no process of its own: only a kill does)."""
    return shared.run(script, *RUNS[script], "--checkpoint-frequency", "300", process=False)[0]


def longer(shared, script):
    """A copy of the script's run of RUNS extended to 800 steps, no checkpoints: trained once a session."""
    return shared.run(script, *RUNS[script], "--checkpoint-frequency", "0", "--total-timesteps", "800",
                      process=False)[0]


def killed(shared, script):
    """A copy of that run killed past its first checkpoint (kill_past_the_first_checkpoint): made once a session."""
    make = lambda out: kill_past_the_first_checkpoint(script, out, "--checkpoint-frequency", "300")
    return shared.folder(["killed past the first checkpoint", script, *RUNS[script], "--checkpoint-frequency", "300"],
                         make)[0]


def checkpoint_step(run_dir):
    return torch.load(run_dir / "checkpoint.pt", weights_only=False)["step"]


def kill_past_the_first_checkpoint(script, out, *flags):
    """SIGKILL the run once it has logged the evaluation of step 400, past its first checkpoint (300-odd) and before
    its second (600 on): the resume must drop what the killed run wrote after its checkpoint."""
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    cmd = [sys.executable, os.path.join(ROOT, script), *RUNS[script], *flags, "--output-dir", str(out)]
    # the progress line comes once the row and the TensorBoard scalars are on disk
    code, _, _ = signal_at(cmd, "step 400/", signal.SIGKILL, env=env)
    assert code == -signal.SIGKILL, "the run ended before it could be killed"
    assert 300 <= checkpoint_step(out) < 400, "the kill did not land between the first and the second checkpoint"


TIMING = ("sps", "wall_time_s")


def everything_logged(run_dir):
    """Every column of evaluations.csv but the timings, every TensorBoard scalar but the SPS, model.pt's weights."""
    rows = [{k: v for k, v in r.items() if k not in TIMING} for r in read_csv(run_dir / "evaluations.csv")]
    tags = {tag: values for tag, values in tensorboard_tags(str(run_dir)).items() if tag != "charts/SPS"}
    model = torch.load(run_dir / "model.pt", weights_only=True)
    weights = {f"{k}.{name}": v for k, m in model.items() if isinstance(m, dict) and k != "args"
               for name, v in m.items() if isinstance(v, torch.Tensor)}
    return rows, tags, weights


@pytest.mark.slow
@scripts
def test_resume_after_sigkill_continues_exactly(shared, script):
    out = killed(shared, script)
    step = checkpoint_step(out)
    # what the resume must drop: an evaluation row and TensorBoard scalars past the checkpoint
    assert [r["global_step"] for r in read_csv(out / "evaluations.csv")] == ["200", "400"]
    assert any(s > step for s, _ in tensorboard_tags(str(out))["charts/step_score"])
    # the resume in this process: its generators come from the checkpoint, not from a fresh interpreter's defaults
    said = run_in_process(script, *RUNS[script], "--checkpoint-frequency", "300", "--output-dir", out, "--resume")
    assert f"resuming from step {step} (the checkpoint's) to 600" in said["stdout"].splitlines()

    rows, tags, weights = everything_logged(out)
    assert [int(r["global_step"]) for r in rows] == [200, 400, 600]  # every evaluation exactly once, in order
    expected_rows, expected_tags, expected_weights = everything_logged(reference(shared, script))
    assert rows == expected_rows and tags.keys() == expected_tags.keys()  # and the same as a run never interrupted
    for tag, values in expected_tags.items():
        assert tags[tag] == values, tag
    assert weights.keys() == expected_weights.keys() and len(weights) > 10
    assert all(torch.equal(weights[k], v) for k, v in expected_weights.items())


def test_a_checkpoint_holds_the_stored_transitions_only_and_gives_them_back():
    """Not the preallocated rows nobody has filled: a replay of 10 transitions out of 10,000 is a few KB on disk."""
    replay, rng = ru.ReplayBuffer(10_000, 100, 8, "cpu"), np.random.default_rng(0)
    for _ in range(10):
        replay.add(rng.normal(size=100), rng.normal(size=8), 1.0, rng.normal(size=100), False)
    saved = io.BytesIO()
    torch.save(replay.state_dict(), saved)
    assert saved.tell() < 10 * 209 * 4 + 4096  # 10 rows of 209 floats and the file's own few KB (a full one: 8 MB)
    saved.seek(0)
    again = ru.ReplayBuffer(10_000, 100, 8, "cpu")
    again.load_state_dict(torch.load(saved, weights_only=True))
    assert (again.size, again.ptr) == (10, 10) and torch.equal(again.data[:10], replay.data[:10])


def test_a_resume_in_the_killed_runs_second_still_hides_what_it_logged_after_the_checkpoint(tmp_path):
    """TensorBoard reads event files in name order (the second a file was opened, the host, the pid): a resume that
    opens its file in the second of the killed run's, whose pid sorts later, must still be read after it."""
    from torch.utils.tensorboard import SummaryWriter

    killed = SummaryWriter(str(tmp_path))
    for step in range(1, 11):
        killed.add_scalar("x", step, step)
    killed.close()
    (name,) = os.listdir(tmp_path)  # dated as if opened in the resume's second, by a process of a later-sorting pid
    os.rename(tmp_path / name, tmp_path / f"events.out.tfevents.{int(time.time()) + 1:010d}.{socket.gethostname()}"
              ".999999999.0")
    resumed = ru.open_tensorboard(str(tmp_path), purge_step=6)  # a checkpoint of step 5
    for step in (6, 7, 8):
        resumed.add_scalar("x", 100 + step, step)
    resumed.close()
    assert tensorboard_tags(str(tmp_path))["x"] == [(s, s) for s in range(1, 6)] + [(s, 100 + s) for s in (6, 7, 8)]


# SIGTERM: `kill`, a scheduler's time limit, the harness stopping a run that ignores Ctrl-C (a background job's)
@pytest.mark.slow
@pytest.mark.parametrize("signum, code, said",
                         [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
                         ids=["Ctrl-C", "SIGTERM"])
def test_ctrl_c_or_a_sigterm_ends_a_training_in_one_line_that_names_its_checkpoint(tmp_path, signum, code, said):
    script, out = "sac_ofe.py", tmp_path / "run"
    cmd = [sys.executable, os.path.join(ROOT, script), *RUNS[script], "--checkpoint-frequency", "300",
           "--output-dir", str(out)]
    # past the first checkpoint (kill_past_the_first_checkpoint's)
    returncode, err, _ = signal_at(cmd, "step 400/", signum=signum)
    assert returncode == code and "Traceback" not in err, err
    checkpoint = out / "checkpoint.pt"
    assert err.strip().splitlines()[-1] == (f"{script}: {said}; the last good checkpoint is kept in {checkpoint}: "
                                            "--resume goes on from it")
    run_in_process(script, *RUNS[script], "--checkpoint-frequency", "300", "--output-dir", out, "--resume")
    assert [r["global_step"] for r in read_csv(out / "evaluations.csv")] == ["200", "400", "600"]


def test_an_interrupt_in_process_says_what_each_held_directory_keeps_and_goes_on_up(tmp_path, capsys):
    """A main called in-process (a test, a notebook) prints the line and leaves KeyboardInterrupt to its caller."""
    kept, bare, search = (tmp_path / name for name in ("kept", "bare", "search"))
    for d in (kept, bare, search):
        d.mkdir()
    (kept / "checkpoint.pt").write_bytes(b"x")

    @ru.one_line_errors
    def interrupted(*dirs):
        for d in dirs:
            ru.hold_run_lock(str(d), kept=(lambda: "what a search keeps") if d == search else None)
        raise KeyboardInterrupt

    for dirs, said in [((), ""),
                       ((kept,), f"; the last good checkpoint is kept in {kept / 'checkpoint.pt'}: "
                                 "--resume goes on from it"),
                       ((bare, search), "; no checkpoint was written; what a search keeps")]:
        with pytest.raises(KeyboardInterrupt):
            interrupted(*dirs)
        assert not ru._held_locks  # and the directories are free again
        assert capsys.readouterr().err == f"test_reliability.py: interrupted{said}\n"


# What a resume may change (docs/reference.md says so): nothing that touches the learning
MAY_CHANGE_ON_RESUME = {"total_timesteps", "output_dir", "resume", "overwrite", "cuda", "threads", "track",
                        "eval_frequency", "log_frequency", "checkpoint_frequency", "capture_video", "exp_name"}


def another_value(v):
    return not v if isinstance(v, bool) else v + 1 if isinstance(v, (int, float)) else \
        (v or "") + "x" if isinstance(v, str) or v is None else (*v, 0) if isinstance(v, tuple) else [*v, 0]


@scripts
def test_a_resume_refuses_every_setting_but_those_that_leave_the_learning_alone(script):
    saved = asdict(load_script(script).Args())
    for name, value in saved.items():
        changed = ru.changed_settings(saved | {name: another_value(value)}, saved)
        assert changed == ([] if name in MAY_CHANGE_ON_RESUME else [name]), name


@pytest.mark.slow
@scripts
def test_resume_extends_a_run_but_refuses_other_settings(shared, script):
    out = killed(shared, script)
    files = {name: (out / name).read_bytes() for name in ("checkpoint.pt", "evaluations.csv")}
    resume = [*RUNS[script], "--checkpoint-frequency", "300", "--output-dir", out, "--resume"]
    with pytest.raises(SystemExit, match=f"^{script}: error: [^\n]*--seed[^\n]*$"):  # one line
        main(script, *resume, "--seed", "2")
    assert {name: (out / name).read_bytes() for name in files} == files  # refused before anything changed
    run_in_process(script, *resume, "--total-timesteps", "800")  # past a second checkpoint (600 on)
    # the same as a run of 800 steps from the start
    (rows, tags, weights), (expected_rows, expected_tags, expected_weights) = map(everything_logged,
                                                                                 (out, longer(shared, script)))
    assert [int(r["global_step"]) for r in rows] == [200, 400, 600, 800]
    assert rows == expected_rows and tags == expected_tags and weights.keys() == expected_weights.keys()
    assert all(torch.equal(weights[k], v) for k, v in expected_weights.items())


@pytest.mark.slow
@scripts
def test_existing_results_are_refused_unless_resumed_or_overwritten(tmp_path, script):
    import tyro

    out = tmp_path / "run"
    run = RUNS[script]
    tiny = [*run[:2], "--total-timesteps", "250", *run[4:], "--checkpoint-frequency", "0", "--output-dir", str(out)]
    m = load_script(script)
    parse = lambda *flags: tyro.cli(m.Args, args=[*tiny, *flags], config=(tyro.conf.FlagCreatePairsOff,))
    m.main(parse())  # in-process: the refusal is what a person sees, from a process of its own
    files = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"config.json", "evaluations.csv", "model.pt"} <= files.keys()
    proc = run_script(script, *tiny, check=False)
    assert proc.returncode != 0 and "another run's results" in proc.stderr
    # --overwrite with a setting refused, however late the refusal (the task, the target, the replay's memory,
    # the disk): nothing is deleted
    parse = lambda *flags: tyro.cli(m.Args, args=[*tiny, "--overwrite", *flags], config=(tyro.conf.FlagCreatePairsOff,))
    buffer = "--ofe-buffer-size" if script == "ppo_ofe.py" else "--buffer-size"
    late = {"no_such_option": ["--env-kwargs", '{"no_such_option": 1}'],
            "no memory": [buffer, "100000000000", "--total-timesteps", "100000000000"]}
    late.update({} if script == "ml_sac.py" else {"--ofe-target-dim": ["--ofe-target-dim", "99"]})
    for message, flags in late.items():
        with pytest.raises(SystemExit, match=message):
            m.main(parse(*flags))
    with mock.patch.object(ru.shutil, "disk_usage", return_value=mock.Mock(free=1000)):
        with pytest.raises(SystemExit, match="GiB free, less than a checkpoint needs"):
            m.main(parse("--checkpoint-frequency", "100"))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == files  # nothing lost
    written = (out / "model.pt").stat().st_mtime_ns
    m.main(parse())
    assert (out / "model.pt").stat().st_mtime_ns > written and len(read_csv(out / "evaluations.csv")) == 2


@scripts
@pytest.mark.parametrize("content,message", [(None, "no checkpoint"), (b"not a checkpoint", "cannot read")])
def test_resume_needs_a_readable_checkpoint(tmp_path, script, content, message):
    out = tmp_path / "run"
    out.mkdir()
    if content is not None:
        (out / "checkpoint.pt").write_bytes(content)
    with pytest.raises(SystemExit, match=f"^{script}: error: {message}[^\n]*$"):  # one line, in-process: fast
        main(script, *RUNS[script], "--output-dir", out, "--resume")


# in-process, every script (the huge learning rate ends them early); the whole suite also runs SAC's and PPO's as a
# person does: a run stopped mid-training exits 1 with that line last, no traceback
@pytest.mark.parametrize("script,process", [(s, False) for s in sorted(RUNS)] + [
    pytest.param(s, True, marks=pytest.mark.slow) for s in ("sac_ofe.py", "ppo_ofe.py")])
def test_non_finite_losses_stop_the_run_with_the_step(tmp_path, script, process):
    """Checkpoints every 50 steps: the off-policy scripts write some in the random phase, before the huge learning rate
    can do harm; PPO's first would come at the end of its first rollout, which already fails."""
    out = tmp_path / "run"
    flags = [*RUNS[script], HUGE_LR[script], "1e38", "--checkpoint-frequency", "50", "--output-dir", out]
    if process:
        proc = run_script(script, *flags, check=False)
        assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        last = proc.stderr.strip().splitlines()[-1]
    else:
        with pytest.raises(SystemExit) as exit_info:  # in-process: the refusal's line is the SystemExit's message
            main(script, *flags)
        last = str(exit_info.value)
    assert last.startswith(f"{script}: error: non-finite") and "step" in last and "\n" not in last, last
    if script == "ppo_ofe.py":
        assert last.endswith("; no checkpoint was written") and not (out / "checkpoint.pt").exists()
        return
    assert last.endswith(f"; the last good checkpoint is kept in {out / 'checkpoint.pt'}")
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    assert 50 <= state["step"] <= 200  # written before learning began
    for module in state["agent"]["modules"].values():
        assert all(torch.isfinite(v).all() for v in module.values() if v.is_floating_point())


def test_non_finite_weights_or_losses_keep_the_last_good_checkpoint_and_say_so(tmp_path):
    sac = load_script("sac_ofe.py")
    run = ru.Run(asdict(sac.Args(output_dir=str(tmp_path / "run"), checkpoint_frequency=100)), 0)
    run.start(0, None, "a test")
    good, bad = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    with torch.no_grad():
        bad.weight[0, 0] = float("nan")
    path = tmp_path / "run" / "checkpoint.pt"
    with pytest.raises(SystemExit,
                       match=r"^non-finite actor weights \(weight\) at step 100; no checkpoint was written$"):
        run.save_checkpoint(100, {"actor": bad}, {})
    with pytest.raises(SystemExit, match="^non-finite qf_loss here; no checkpoint was written$"):
        run.log(100, {"qf_loss": float("inf"), "actor_loss": 1.0}, "here")
    assert not path.exists()
    run.save_checkpoint(100, {"actor": good}, {})
    saved = path.read_bytes()
    kept = re.escape(f"the last good checkpoint is kept in {path}")
    with pytest.raises(SystemExit, match=rf"^non-finite qf weights \(weight\) at step 200; {kept}$"):
        run.save_checkpoint(200, {"actor": good, "qf": bad}, {})
    with pytest.raises(SystemExit, match=f"^non-finite qf_loss here; {kept}$"):
        run.log(200, {"qf_loss": float("nan")}, "here")
    assert path.read_bytes() == saved  # nothing written over it
    run.writer.close()


@scripts
def test_output_dir_that_cannot_be_created_is_refused(tmp_path, script):
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit, match=f"^{script}: error: cannot create the output directory [^\n]* is a file$"):
        main(script, *RUNS[script], "--output-dir", tmp_path / "file" / "run")


@scripts
def test_too_little_disk_for_a_checkpoint_is_refused(tmp_path, script):
    m = load_script(script)
    args = m.Args(output_dir=str(tmp_path / "run"), total_timesteps=20_000)
    with mock.patch.object(ru.shutil, "disk_usage", return_value=mock.Mock(free=1000)):
        with pytest.raises(SystemExit, match="GiB free, less than a checkpoint needs"):
            m.main(args)
    assert not (tmp_path / "run").exists()


def test_track_without_wandb_leaves_nothing_that_blocks_the_same_command(tmp_path, monkeypatch):
    import tyro

    m = load_script("sac_ofe.py")
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb fails, as where it is not installed
    flags = [*TINY_ARGS_SAC, "--output-dir", str(tmp_path / "run")]
    with pytest.raises(SystemExit, match="--track needs the wandb package"):
        m.main(tyro.cli(m.Args, args=[*flags, "--track"], config=(tyro.conf.FlagCreatePairsOff,)))
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_resumed_tracked_run_continues_the_same_wandb_run(tmp_path, monkeypatch):
    import tyro

    inits = []
    fake = mock.MagicMock()
    fake.init.side_effect = lambda **kw: inits.append(kw)
    monkeypatch.setitem(sys.modules, "wandb", fake)
    m = load_script("sac_ofe.py")
    out = tmp_path / "run"
    flags = [*TINY_ARGS_SAC, "--track", "--checkpoint-frequency", "100", "--output-dir", str(out)]
    parse = lambda extra: tyro.cli(m.Args, args=[*flags, *extra], config=(tyro.conf.FlagCreatePairsOff,))
    m.main(parse(["--total-timesteps", "250"]))
    m.main(parse(["--total-timesteps", "300", "--resume"]))
    ids = [kw["id"] for kw in inits]  # our own id (tests/test_tracking.py runs wandb itself, offline)
    assert len(ids) == 2 and ids[0] == ids[1] and all(kw["resume"] == "allow" for kw in inits)
    assert (out / "wandb_id.txt").read_text() == ids[0]


@pytest.mark.slow
def test_eta_waits_for_the_learning_phase(shared):
    _, proc = shared.run("sac_ofe.py", *RUNS["sac_ofe.py"], "--checkpoint-frequency", "300")  # the reference run
    lines = [line for line in proc.stdout.splitlines() if line.startswith("step ")]
    assert "ETA once learning has run for a while" in lines[0]  # the interval to step 200: the random phase
    assert "ETA 00:" in lines[-1]  # from 400 to 600: learning


def test_a_row_cut_by_a_kill_is_cut_off_before_the_next_is_appended(tmp_path):
    path, fields = tmp_path / "scores.csv", ("a", "b")
    ru.append_csv_row(str(path), fields, {"a": 1, "b": 0.5})
    path.write_text(path.read_text() + "2,0.")  # the kill
    ru.append_csv_row(str(path), fields, {"a": 3, "b": 1.25})
    assert path.read_text() == "a,b\n1,0.5\n3,1.25\n"
    path.write_text("a,")  # the header itself cut short
    ru.append_csv_row(str(path), fields, {"a": 3, "b": 1.25})
    assert path.read_text() == "a,b\n3,1.25\n"


def test_a_resume_drops_an_evaluation_row_cut_by_a_kill(tmp_path):
    path = tmp_path / "evaluations.csv"
    log = ru.EvaluationLog(str(path))
    for step in (100, 200):
        log.append({"global_step": step, "return_mean": 1.5, "return_std": 0.0, "length_mean": 10.0, "aux_loss": "",
                    "sps": 99.0, "wall_time_s": 1.0})
    path.write_text(path.read_text() + "3")  # the kill cut the row of step 300 after its first digit
    ru.EvaluationLog(str(path), keep_until=200)
    assert [r["global_step"] for r in read_csv(path)] == ["100", "200"]


@pytest.mark.slow
def test_ppo_resumes_a_task_whose_state_cannot_be_saved_and_says_so(tmp_path):
    """Pendulum is no MuJoCo task: its episodes (200 steps) under way at the checkpoint (step 100) start again."""
    out = tmp_path / "run"
    flags = ["--env-id", "Pendulum-v1", "--learning-starts", "50", "--ofe-pretrain-steps", "10", "--horizon", "50",
             "--minibatch-size", "25", "--update-epochs", "1", "--ofe-batch-size", "32",
             "--ofe-pretrain-batch-size", "32", "--eval-frequency", "100",
             "--eval-episodes", "1", "--checkpoint-frequency", "100", "--threads", "1", "--output-dir", out]
    run_in_process("ppo_ofe.py", *flags, "--total-timesteps", "150")
    assert checkpoint_step(out) == 100
    said = run_in_process("ppo_ofe.py", *flags, "--total-timesteps", "400", "--resume")
    assert "resume: this task's state cannot be saved, so its episodes start again" in said["stderr"]
    assert [int(r["global_step"]) for r in read_csv(out / "evaluations.csv")] == [100, 200, 300, 400]
    assert tensorboard_tags(str(out))["charts/episodic_length"] == [(300, 200.0)]  # begun again at step 100
