"""--track for real, with wandb offline (no network, no account): a new run, its resume on the same wandb run, and
a wandb that fails to start, which must leave nothing that blocks the same command without --track."""

import os
import re

import pytest
from conftest import TINY_ARGS, run_script, tiny_run

import run_utils as ru

SCRIPT = "ppo_ofe.py"  # the fastest tiny run; the tracking code is run_utils.Run's, the same for every script


def offline_run_ids(run_dir):
    """The ids of the wandb runs logged offline in the run directory (wandb/offline-run-<time>-<id>)."""
    names = os.listdir(run_dir / "wandb")
    return sorted({name.rsplit("-", 1)[1] for name in names if name.startswith("offline-run-")})


def leftovers(run_dir):
    return [name for name in os.listdir(run_dir) if ".tmp" in name]


@pytest.mark.slow
def test_track_logs_a_run_and_its_resume_to_one_wandb_run(tmp_path, monkeypatch):
    import wandb  # noqa: F401  (the [track] extra, which [dev] installs: missing, this fails rather than skips;
    # imported here, not at the top: 0.6 s in every worker's collection, for the slow tests alone)
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run_dir = tmp_path / "run"
    flags = [*TINY_ARGS[SCRIPT], "--checkpoint-frequency", "100", "--track"]
    run_script(SCRIPT, "--output-dir", run_dir, *flags)
    run_id = (run_dir / "wandb_id.txt").read_text()
    assert re.fullmatch(r"[0-9a-f]{8}", run_id)
    assert offline_run_ids(run_dir) == [run_id] and not leftovers(run_dir)
    assert (run_dir / "config.json").exists() and (run_dir / "model.pt").exists()

    run_script(SCRIPT, "--output-dir", run_dir, *flags, "--total-timesteps", "400", "--resume")
    assert (run_dir / "wandb_id.txt").read_text() == run_id
    assert offline_run_ids(run_dir) == [run_id] and not leftovers(run_dir)


@pytest.mark.slow
def test_a_wandb_that_fails_to_start_leaves_nothing_that_blocks_a_rerun(tmp_path, monkeypatch):
    import wandb  # noqa: F401
    monkeypatch.setenv("WANDB_MODE", "no-such-mode")  # wandb.init refuses it: as a missing login would, at start
    run_dir = tmp_path / "run"
    proc = run_script(SCRIPT, "--output-dir", run_dir, *TINY_ARGS[SCRIPT], "--track", check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith(f"{SCRIPT}: error: --track: wandb did not start")
    assert not [name for name in os.listdir(run_dir) if name not in ("wandb",)]  # no result, no id, no temporary
    monkeypatch.delenv("WANDB_MODE")
    proc = run_script(SCRIPT, "--output-dir", run_dir, *TINY_ARGS[SCRIPT])  # the same command, without --track
    assert (run_dir / "model.pt").exists()


def test_a_writer_that_fails_leaves_no_temporary_file(tmp_path):
    def write(f):
        f.write(b"half of it")
        raise RuntimeError("the writer fails")

    with pytest.raises(RuntimeError, match="the writer fails"):
        ru.atomic_write(str(tmp_path / "wandb_id.txt"), write)
    assert os.listdir(tmp_path) == []


@pytest.mark.slow
def test_overwrite_with_a_wandb_that_fails_to_start_keeps_the_old_results(shared, monkeypatch):
    run_dir, _ = shared.run(*tiny_run(SCRIPT))  # a copy of tests/test_smoke.py's run: the old results
    (run_dir / "wandb_id.txt").write_text("0123abcd")  # an old tracked run's id
    before = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    monkeypatch.setenv("WANDB_MODE", "no-such-mode")
    proc = run_script(SCRIPT, "--output-dir", run_dir, *TINY_ARGS[SCRIPT], "--overwrite", "--track", check=False)
    assert proc.returncode == 1 and "wandb did not start" in proc.stderr
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == before  # nothing lost
    monkeypatch.delenv("WANDB_MODE")
    run_script(SCRIPT, "--output-dir", run_dir, *TINY_ARGS[SCRIPT], "--overwrite")  # replaced, old id gone with it
    after = {p.name for p in run_dir.iterdir() if p.is_file()}
    assert "wandb_id.txt" not in after and {"config.json", "evaluations.csv", "model.pt"} <= after
    assert len([n for n in after if n.startswith("events.out.tfevents")]) == 1
