"""Kills, resumes, seeds, numerical faults and bad run directories: no run lost, no result corrupted."""

import os
import signal
import subprocess
import sys
import time
from unittest import mock

import pytest
from conftest import ROOT, read_csv, run_script, tensorboard_tags

import sac_ofe as s

RUN = ["--env-id", "Hopper-v4", "--total-timesteps", "1200", "--learning-starts", "200", "--ofe-pretrain-steps", "20",
       "--batch-size", "64", "--ofe-batch-size", "64", "--eval-frequency", "200", "--eval-episodes", "2",
       "--log-frequency", "100", "--threads", "1"]
RESULTS = ("return_mean", "return_std", "length_mean", "aux_loss")


def results(run_dir):
    rows = read_csv(os.path.join(run_dir, "evaluations.csv"))
    return [(int(r["global_step"]), *(r[k] for k in RESULTS)) for r in rows]


def test_same_seed_gives_the_same_evaluations(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        run_script("sac_ofe.py", *RUN, "--checkpoint-frequency", "0", "--output-dir", out)
    assert results(a) == results(b)
    assert len(results(a)) == 6 and results(a)[-1][4] != ""  # aux_loss is part of what must match


def kill_after_first_checkpoint(out, *flags):
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "sac_ofe.py"), *RUN, *flags, "--output-dir", str(out)],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while not (out / "checkpoint.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"


def test_resume_after_sigkill_continues_exactly(tmp_path):
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    run_script("sac_ofe.py", *RUN, "--checkpoint-frequency", "300", "--output-dir", reference)
    kill_after_first_checkpoint(killed, "--checkpoint-frequency", "300")
    assert len(results(killed)) < 6  # it was interrupted
    run_script("sac_ofe.py", *RUN, "--checkpoint-frequency", "300", "--output-dir", killed, "--resume")

    steps = [r[0] for r in results(killed)]
    assert steps == [200, 400, 600, 800, 1000, 1200]  # every evaluation exactly once, in order
    assert results(killed) == results(reference)  # and the same as a run never interrupted
    tb_steps = [step for step, _ in tensorboard_tags(str(killed))["charts/step_score"]]
    assert tb_steps == steps  # TensorBoard hides what the killed run logged past its checkpoint


def test_resume_extends_a_run_but_refuses_other_settings(tmp_path):
    out = tmp_path / "run"
    kill_after_first_checkpoint(out, "--checkpoint-frequency", "300")
    proc = run_script("sac_ofe.py", *RUN, "--checkpoint-frequency", "300", "--output-dir", out, "--resume",
                      "--seed", "2", check=False)
    assert proc.returncode != 0 and "--seed" in proc.stderr and "Traceback" not in proc.stderr
    run_script("sac_ofe.py", *RUN, "--checkpoint-frequency", "300", "--output-dir", out, "--resume",
               "--total-timesteps", "1400")
    assert results(out)[-1][0] == 1400


def test_existing_results_are_refused_unless_resumed_or_overwritten(tmp_path):
    out = tmp_path / "run"
    tiny = [*RUN[:2], "--total-timesteps", "250", *RUN[4:], "--checkpoint-frequency", "0", "--output-dir", out]
    run_script("sac_ofe.py", *tiny)
    before = (out / "evaluations.csv").read_text()
    proc = run_script("sac_ofe.py", *tiny, check=False)
    assert proc.returncode != 0 and "another run's results" in proc.stderr
    assert (out / "evaluations.csv").read_text() == before  # nothing lost
    run_script("sac_ofe.py", *tiny, "--overwrite")


@pytest.mark.parametrize("content,message", [(None, "no checkpoint"), (b"not a checkpoint", "cannot read")])
def test_resume_needs_a_readable_checkpoint(tmp_path, content, message):
    out = tmp_path / "run"
    out.mkdir()
    if content is not None:
        (out / "checkpoint.pt").write_bytes(content)
    proc = run_script("sac_ofe.py", *RUN, "--output-dir", out, "--resume", check=False)
    assert proc.returncode != 0 and message in proc.stderr and "Traceback" not in proc.stderr


def test_non_finite_losses_stop_the_run_with_the_step(tmp_path):
    out = tmp_path / "run"
    proc = run_script("sac_ofe.py", *RUN, "--q-lr", "1e38", "--checkpoint-frequency", "250", "--output-dir", out,
                      check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "non-finite" in last and "step" in last, proc.stderr
    if (out / "checkpoint.pt").exists():  # whatever checkpoint is left holds finite weights
        state = s.torch.load(out / "checkpoint.pt", weights_only=False)
        assert all(s.torch.isfinite(v).all() for v in state["agent"]["modules"]["qf"].values())


def test_output_dir_that_cannot_be_created_is_refused(tmp_path):
    (tmp_path / "file").write_text("")
    proc = run_script("sac_ofe.py", *RUN, "--output-dir", tmp_path / "file" / "run", check=False)
    assert proc.returncode != 0 and "is a file" in proc.stderr and "Traceback" not in proc.stderr


def test_too_little_disk_for_a_checkpoint_is_refused(tmp_path):
    args = s.Args(output_dir=str(tmp_path / "run"), total_timesteps=1000)
    with mock.patch.object(s.shutil, "disk_usage", return_value=mock.Mock(free=1000)):
        with pytest.raises(SystemExit, match="GiB free, less than a checkpoint needs"):
            s.main(args)
    assert not (tmp_path / "run").exists()
