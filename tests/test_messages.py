"""What the scripts tell a person: the resume line, evaluate.py's summary, the help of every flag."""

from conftest import TINY_ARGS, run_script


def test_resume_says_from_which_step(tmp_path):
    run_dir = tmp_path / "run"
    flags = [*TINY_ARGS["ppo_ofe.py"], "--checkpoint-frequency", "100"]
    first = run_script("ppo_ofe.py", "--output-dir", run_dir, *flags)
    assert "resuming" not in first.stdout
    # PPO checkpoints at rollout ends (--horizon 100): the last before step 300 is at 200
    proc = run_script("ppo_ofe.py", "--output-dir", run_dir, *flags, "--total-timesteps", "400", "--resume")
    assert "resuming from step 200 (the checkpoint's) to 400" in proc.stdout.splitlines()
