"""Inputs a new user tried (issue 60, item 2): each bad one is one clear line, each odd one a warning, and what an
earlier run wrote goes with it on --overwrite."""
import importlib
import os
import random
import subprocess
import sys
from dataclasses import asdict

import pytest
import torch
from conftest import ROOT, TINY, load_script, run_in_process

import run_utils as ru

OFENET_COPIES = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "arch_search.py", "ofenet/network.py"]


def refused(call, *args):
    with pytest.raises(SystemExit) as e:
        call(*args)
    message = str(e.value)
    assert "\n" not in message and "Traceback" not in message
    return message


@pytest.mark.parametrize("path", OFENET_COPIES)
def test_the_ofenet_names_the_widths_it_takes(path):
    """A user pasting the OFENet into their code: torch's `mat1 and mat2 shapes cannot be multiplied` names neither."""
    module = importlib.import_module("ofenet.network") if path.startswith("ofenet/") else load_script(path)
    ofe = module.OFENet(11, 3)
    with pytest.raises(ValueError, match=r"^the OFENet takes observations of 11 entries, not 17$"):
        ofe.encode_obs(torch.zeros(4, 17))
    with pytest.raises(ValueError, match=r"^the OFENet takes actions of 3 entries, not 2$"):
        ofe.encode_obs_action(torch.zeros(4, 11), torch.zeros(4, 2))
    assert ofe.encode_obs_action(torch.zeros(4, 11), torch.zeros(4, 3)).shape == (4, ofe.dim_z_oa)


def test_overwrite_takes_what_described_the_replaced_run_and_keeps_the_rest(tmp_path):
    """evaluate.json said `"match": true` of a model.pt that --overwrite had replaced."""
    run_dir = tmp_path / "run"
    (run_dir / "videos").mkdir(parents=True)
    old = ["config.json", "evaluations.csv", "model.pt", "evaluate.json", "run_summary.json", "videos/step300.mp4"]
    kept = ["run.json", "notes.txt"]  # the harness's record of the command; the user's own files
    for name in old + kept:
        (run_dir / name).write_text("old")
    sac = load_script("sac_ofe.py")
    run = ru.Run(asdict(sac.Args(output_dir=str(run_dir), overwrite=True, checkpoint_frequency=0)), 0)
    run.start(0, {}, "a test")
    run.writer.close()
    assert not (run_dir / "videos").exists()
    for name in ("model.pt", "evaluate.json", "run_summary.json"):
        assert not (run_dir / name).exists(), name
    assert all((run_dir / name).read_text() == "old" for name in kept)
    assert (run_dir / "config.json").read_text() != "old"  # the new run's


def test_resume_of_a_finished_run_says_it_has_finished(tmp_path):
    sac = load_script("sac_ofe.py")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "model.pt").write_bytes(b"a model")
    args = asdict(sac.Args(output_dir=str(tmp_path / "run"), resume=True))
    message = refused(ru.prepare_run_dir, args, 0, "--buffer-size")
    assert message == (f"the run in {tmp_path / 'run'} has finished (model.pt): nothing to resume; --overwrite "
                       "replaces it")
    (tmp_path / "run" / "model.pt").unlink()  # a run that ended early: the old line, which says so
    assert refused(ru.prepare_run_dir, args, 0, "--buffer-size").startswith("no checkpoint to resume in ")


def test_more_threads_than_cores_is_a_warning_not_a_refusal(tmp_path, capsys):
    sac = load_script("sac_ofe.py")
    many = (os.cpu_count() or 1) + 1
    args = sac.Args(output_dir=str(tmp_path / "run"), threads=many)
    assert sac.check_args(args) == {}
    assert f"warning: --threads {many} on {os.cpu_count()} cores" in capsys.readouterr().err
    sac.check_args(sac.Args(output_dir=str(tmp_path / "run"), threads=1))
    assert "warning" not in capsys.readouterr().err


def test_the_last_progress_line_has_nothing_left(tmp_path):
    """One evaluation, at the last step, whose interval began in the random phase: it said `ETA once learning has
    run for a while` at the end of the run."""
    out = run_in_process("sac_ofe.py", "--env-id", "Hopper-v4", *TINY, "--eval-frequency", "300",
                         "--output-dir", tmp_path / "run")["stdout"]
    lines = [line for line in out.splitlines() if line.startswith("step ")]
    assert lines[-1].startswith("step 300/300 ") and lines[-1].endswith("| ETA 00:00:00"), lines


# the same bytes in every xdist worker (each collects the tests itself), named by ids
@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 not a zip", random.Random(0).randbytes(3000)],
                         ids=["empty", "not-a-zip", "random-bytes"])
def test_a_garbage_model_pt_is_one_line_without_torchs_advice_to_unpickle_it(tmp_path, content):
    evaluate = load_script("evaluate.py")
    (tmp_path / "model.pt").write_bytes(content)
    message = refused(evaluate.main, evaluate.Args(str(tmp_path)))
    assert message.startswith(f"evaluate.py: error: cannot read {tmp_path / 'model.pt'} (")
    assert message.endswith("): a damaged file, or none of these scripts' model.pt")
    assert "weights_only" not in message and "trust" not in message


def test_store_on_a_folder_without_runs_refuses_it(tmp_path):
    (tmp_path / "Hopper-v4").mkdir()
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "store.py"), str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.strip() == \
        f"store.py: error: no run under {tmp_path} (a harness run's folder holds its run.json)"


@pytest.mark.parametrize("device,expected", [
    ("cuda", "--device cuda: this machine has no CUDA GPU (use cpu or auto)"),
    ("cuda:1", "--device cuda:1: this machine has no CUDA GPU (use cpu or auto)"),
    ("gpu", "--device 'gpu' is no torch device (cpu, cuda, cuda:1, auto)")])
def test_sb3_check_refuses_a_device_it_would_not_run_on(tmp_path, monkeypatch, device, expected):
    """SB3 quietly trains on the CPU where cuda is missing, and sb3_check.json said "device": "cuda"."""
    sb3_check = load_script("benchmark/sb3_check.py")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(sb3_check, "train_and_evaluate", lambda *a: pytest.fail("it trained"))  # not refused
    message = refused(sb3_check.main, sb3_check.Args(device=device, output=str(tmp_path / "out")))
    assert message == f"sb3_check.py: error: {expected}"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("flags,expected", [
    (["--env-id", "Foo-v0"], "cannot make 'Foo-v0': Environment `Foo` doesn't exist."),
    (["--env-id", "CartPole-v1"], "CartPole-v1 has a Discrete action space; this agent needs a continuous (Box) one"),
    (["--env-id", "Hopper-v4", "--total-timesteps", "100", "--learning-starts", "50"],
     "OFESAC: learning_starts (50) must be at least ofe_batch_size (256)")])
def test_sb3_check_refuses_a_task_or_setting_in_one_line(tmp_path, flags, expected):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "sb3_check.py"), *flags, "--output",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 1, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()  # (gymnasium's v4 deprecation warning may come before it)
    assert "Traceback" not in proc.stderr and lines[-1].startswith(f"sb3_check.py: error: {expected}"), \
        proc.stderr[-2000:]
