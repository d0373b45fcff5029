"""evaluate.py on a tiny run of every script: score, check (model.pt is the policy the last CSV row scored), film;
the units of the policies on a scaled action range; what the training scripts film."""

import math
import os
import shlex
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import ROOT, TINY_ARGS, limit, load_script, read_csv, read_json, run_script, tiny_run

import run_utils as ru

# Short episodes: filming renders each frame in software here (about 0.3 s a 480 x 480 frame beside two trainings),
# and a tiny run's policy stays up for 50-300 steps. Hopper that tips past 0.02 rad (the task's bound: 0.2) falls in
# about 30 steps, and a time limit of 40 ends the episodes that do not fall: the films hold episodes of both ends, at
# different lengths (31 and 40 on the tiny PPO (OFE) run). Saved with the run, so evaluate.py's episodes have it too.
SHORT_EPISODES = ("--env-kwargs", '{"healthy_angle_range": [-0.02, 0.02], "max_episode_steps": 40}')

SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py"]
VARIANTS = [(s, ()) for s in SCRIPTS] + [("sac_ofe.py", ("--no-ofe",)), ("ppo_ofe.py", ("--no-ofe",)),
                                         ("ppo_ofe.py", ("--ofe-standardize",))]


def variant_run(variant):
    """A variant's tiny run (its command as tests/test_smoke.py's, which trains it once a session: ml_sac.py's is
    tests/test_ml_sac.py's fast ML-SAC (1/3) run on Walker2d); "ant": Ant-v4 with its 111-d observation for SAC,
    whose env kwargs must come back."""
    if variant == "ant":
        return ("sac_ofe.py", *TINY_ARGS["sac_ofe.py"], "--env-id", "Ant-v4", "--env-kwargs",
                '{"use_contact_forces": true}', "--learning-starts", "150", "--total-timesteps", "200")
    script, flags = variant
    if script == "ml_sac.py":
        return tiny_run(script, "Walker2d-v4", *flags, "--ml-size", "third")
    return tiny_run(script, "Hopper-v4", *flags)


class Runs(dict):
    """A copy of each variant's tiny run for this module, made when a test first asks for it (the fast loop asks for
    few)."""

    def __init__(self, shared):
        super().__init__()
        self.shared = shared

    def __missing__(self, variant):
        # each script's default run is the fast loop's process (test_smoke.py's, test_ml_sac.py's); the others, as
        # test_smoke.py trains its variants, in-process
        self[variant] = self.shared.run(*variant_run(variant), process=variant != "ant" and not variant[1])[0]
        return self[variant]


@pytest.fixture(scope="module")
def runs(shared):
    return Runs(shared)


FAST = [("sac_ofe.py", ())]  # what -m "not slow" checks: an off-policy run (PPO's in the whole suite)


@pytest.mark.parametrize("variant", [v if v in FAST else pytest.param(v, marks=pytest.mark.slow) for v in VARIANTS],
                         ids=lambda v: v[0] + "".join(v[1]))
def test_check_replays_the_last_evaluation_exactly(runs, variant, capsys):
    run_dir = runs[variant]
    evaluate = load_script("evaluate.py")  # main() in this process: a process added only its start (~4 s; below)
    evaluate.main(evaluate.Args(str(run_dir), check=True))
    said = capsys.readouterr().out
    last = read_csv(run_dir / "evaluations.csv")[-1]
    result = read_json(run_dir / "evaluate.json")
    assert result["check"] == {"global_step": int(last["global_step"]), "csv_return_mean": last["return_mean"],
                               "replayed_return_mean": last["return_mean"], "match": True}
    assert result["seeds"] == [ru.seed_for(1, 1, int(last["global_step"]), i) for i in range(2)]
    assert "check passed" in said


@pytest.mark.slow  # a fresh interpreter: the whole suite's
def test_check_on_the_command_line_as_a_person_types_it(runs):
    run_dir = runs[("sac_ofe.py", ())]
    if (run_dir / "evaluate.json").exists():  # the module's copy: an in-process --check may have written one
        (run_dir / "evaluate.json").unlink()
    proc = run_script("evaluate.py", run_dir, "--check")
    assert "check passed" in proc.stdout and read_json(run_dir / "evaluate.json")["check"]["match"]


def test_check_fails_in_one_line_when_model_pt_is_another_policy(runs, tmp_path):
    run_dir = runs[("sac_ofe.py", ())]
    model = torch.load(run_dir / "model.pt", weights_only=True)
    model["actor"]["fc_mean.bias"] += 0.5  # not the policy the CSV scored
    other = tmp_path / "other"
    other.mkdir()
    torch.save(model, other / "model.pt")
    (other / "evaluations.csv").write_text((run_dir / "evaluations.csv").read_text())
    evaluate = load_script("evaluate.py")
    with pytest.raises(SystemExit) as exit_info:  # the refusal's one line (on the command line: status 1)
        evaluate.main(evaluate.Args(str(other), check=True))
    error = str(exit_info.value)
    assert error.startswith("evaluate.py: error: ") and "off by" in error and "\n" not in error
    assert not read_json(other / "evaluate.json")["check"]["match"]


@pytest.mark.slow
def test_scores_a_run_from_its_file_alone_with_the_saved_env_kwargs(runs, capsys):
    run_dir = runs["ant"]
    proc = run_script("evaluate.py", run_dir, "--episodes", "3", "--seed", "5", "--stochastic")
    result = read_json(run_dir / "evaluate.json")
    assert result["episodes"] == 3 and result["seeds"] == [5, 6, 7] and result["deterministic"] is False
    assert result["env_id"] == "Ant-v4" and result["script"] == "sac_ofe.py" and math.isfinite(result["return_mean"])
    assert set(result) >= {"return_mean", "return_std", "length_mean", "model", "versions"}
    assert "Ant-v4, 3 episodes (stochastic)" in proc.stdout
    # the same main() again in this process, whose torch generator has drawn since it started: --seed seeds the
    # sampling too
    evaluate = load_script("evaluate.py")
    torch.rand(7)
    capsys.readouterr()
    evaluate.main(evaluate.Args(str(run_dir), episodes=3, seed=5, stochastic=True))
    assert capsys.readouterr().out == proc.stdout


def one_error_line(proc):
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr[-2000:]
    return errors[0]


@pytest.mark.slow
def test_bad_runs_get_one_line(runs, tmp_path):
    # the terminal's view of a refusal, once (a process): one line, status 1, no traceback
    assert "no model.pt" in one_error_line(run_script("evaluate.py", tmp_path, check=False))
    # the other refusals come from the same main(): its one-line SystemExit, in this process
    evaluate = load_script("evaluate.py")
    model = torch.load(runs[("td3_ofe.py", ())] / "model.pt", weights_only=True)
    for saved, said in ((b"not a model", "cannot read"),
                        (dict(model, args=dict(model["args"], env_id="Gone-v0")), "cannot make 'Gone-v0'"),
                        (dict(model, actor={k: torch.zeros(3, *v.shape) for k, v in model["actor"].items()}),
                         "another version"),
                        (dict(model, args={**model["args"], "a_flag_of_the_future": 1}), "another version")):
        if isinstance(saved, bytes):
            (tmp_path / "model.pt").write_bytes(saved)
        else:
            torch.save(saved, tmp_path / "model.pt")
        message = refusal(evaluate.main, evaluate.Args(str(tmp_path)))
        assert message.startswith("evaluate.py: error: ") and said in message, message


def decode(path):
    """(frame count, every 10th frame): an episode of 1,000 steps is 0.7 GB of frames."""
    import imageio

    count, kept = 0, []
    with imageio.get_reader(path, format="FFMPEG") as reader:
        for frame in reader:
            if count % 10 == 0:
                kept.append(frame)
            count += 1
    return count, np.stack(kept)


@pytest.mark.slow
def test_training_films_each_evaluation_and_evaluate_films_its_episodes(tmp_path):
    if ru.video_backend():  # the [video] extra is part of [dev], and CI renders headless: a failure, not a skip
        pytest.fail(f"no video here: {ru.video_backend()}")
    run_dir = tmp_path / "run"
    run_script("ppo_ofe.py", "--output-dir", run_dir, *TINY_ARGS["ppo_ofe.py"], "--eval-episodes", "1",
               "--capture-video", *SHORT_EPISODES)
    rows = read_csv(run_dir / "evaluations.csv")
    assert sorted(os.listdir(run_dir / "videos")) == sorted(f"step{r['global_step']}.mp4" for r in rows)
    for r in rows:  # the evaluation's one episode: a frame after the reset and one a step
        assert decode(run_dir / "videos" / f"step{r['global_step']}.mp4")[0] == float(r["length_mean"]) + 1
    proc = run_script("evaluate.py", run_dir, "--episodes", "2", "--capture-video", "--video-dir", tmp_path / "films")
    # what it says (one episode's "video: <path>" line: the docs' film example below)
    assert " 2 episodes (deterministic)" in proc.stdout
    assert f"videos: {tmp_path / 'films' / 'episode<i>.mp4'}, i = 0 to 1" in proc.stdout.splitlines()
    result = read_json(run_dir / "evaluate.json")
    assert result["videos"] == [str(tmp_path / "films" / f"episode{i}.mp4") for i in range(2)]
    assert sum(decode(path)[0] for path in result["videos"]) == 2 * (result["length_mean"] + 1)
    _, frames = decode(result["videos"][0])
    assert frames.shape[1:] == (480, 480, 3)  # MuJoCo's default 480 x 480 RGB
    assert frames.astype(float).std(0).mean() > 0.5, "the frames do not change"
    # episode 0 starts from the reset with seed 0, seen by the task's tracking camera, not by the free one
    views = {}
    for name, kwargs in (("track", {"camera_name": "track"}), ("free", {})):
        env = gym.make("Hopper-v4", render_mode="rgb_array", **kwargs)
        env.reset(seed=0)
        views[name] = np.abs(frames[0].astype(float) - env.render()).mean()
    assert views["track"] < 5 and views["free"] > 30, views


def test_policies_act_in_unit_space_on_a_scaled_action_range():
    """Humanoid's +-0.4: SAC's log-probability is that of the unit-range action (the target entropy -act_dim
    means the same as on a +-1 task) and PPO samples in unit space, then scales."""
    sac = load_script("sac_ofe.py")
    torch.manual_seed(0)
    unit = sac.Actor(5, 3, 16, -torch.ones(3), torch.ones(3))
    scaled = sac.Actor(5, 3, 16, -0.4 * torch.ones(3), 0.4 * torch.ones(3))
    scaled.load_state_dict(unit.state_dict() | {k: v for k, v in scaled.state_dict().items() if "action" in k})
    z = torch.randn(64, 5)
    torch.manual_seed(1)
    a_unit, logp_unit = unit.sample(z)
    torch.manual_seed(1)
    a_scaled, logp_scaled = scaled.sample(z)
    torch.testing.assert_close(a_scaled, 0.4 * a_unit)
    assert torch.equal(logp_scaled, logp_unit)

    ppo = load_script("ppo_ofe.py")
    actor = ppo.Actor(5, 3, (16, 16), -0.5, -0.4 * np.ones(3), 0.4 * np.ones(3))
    assert torch.equal(actor.to_env(torch.tensor([[2.0, -0.5, 0.25]])), torch.tensor([[0.4, -0.2, 0.1]]))
    unit_range = ppo.Actor(5, 3, (16, 16), -0.5, -np.ones(3), np.ones(3))
    assert torch.equal(unit_range.to_env(torch.tensor([[0.3, -2.0, 1.0]])), torch.tensor([[0.3, -1.0, 1.0]]))


def test_evaluate_runs_none_of_the_training_code(runs, monkeypatch):
    """evaluate.py imports the run's script for its classes: no main(), no argument parsing, no run directory."""
    import tyro

    evaluate = load_script("evaluate.py")

    def training(*args, **kwargs):
        raise AssertionError("evaluate.py ran the script's training code")

    monkeypatch.setattr(tyro, "cli", training)
    monkeypatch.setattr(ru.Run, "__init__", training)
    run_dir = runs[("sac_ofe.py", ())]
    before = set(os.listdir(run_dir))
    result = evaluate.main(evaluate.Args(str(run_dir), episodes=1))
    assert result["script"] == "sac_ofe.py" and set(os.listdir(run_dir)) == before | {"evaluate.json"}


def refusal(main, args):
    """The one line a refusal prints, made in-process."""
    with pytest.raises(SystemExit) as e:
        main(args)
    message = str(e.value)
    assert "\n" not in message
    return message


def test_evaluate_refuses_what_it_cannot_do_and_writes_nothing(runs, tmp_path, monkeypatch):
    evaluate = load_script("evaluate.py")
    run_dir = tmp_path / "run"  # model.pt without the evaluations.csv that --check replays
    run_dir.mkdir()
    (run_dir / "model.pt").write_bytes((runs[("sac_ofe.py", ())] / "model.pt").read_bytes())
    refused = lambda **flags: refusal(evaluate.main, evaluate.Args(str(run_dir), **flags))
    assert refused(episodes=0) == "evaluate.py: error: --episodes must be positive, not 0"
    for flags in ({"stochastic": True}, {"capture_video": True}):
        assert refused(check=True, **flags).startswith("evaluate.py: error: --check replays the run's own "
                                                       "deterministic evaluation: it takes no --stochastic or")
    assert "--check needs the run's evaluations.csv" in refused(check=True)
    (run_dir / "evaluations.csv").write_text(",".join(ru.CSV_FIELDS) + "\n")  # the header, no row
    assert "has no readable last row" in refused(check=True)
    monkeypatch.setattr(ru, "video_backend", lambda: "no MuJoCo rendering backend works here (a test)")
    assert refused(capture_video=True) == \
        "evaluate.py: error: --capture-video: no MuJoCo rendering backend works here (a test)"
    assert sorted(os.listdir(run_dir)) == ["evaluations.csv", "model.pt"]  # no evaluate.json, no videos


@pytest.mark.slow
def test_a_training_run_without_video_says_so_and_trains_on(tmp_path, monkeypatch, capsys):
    import tyro

    sac = load_script("sac_ofe.py")
    monkeypatch.setattr(ru, "video_backend", lambda: "no MuJoCo rendering backend works here (a test)")
    out = tmp_path / "run"
    sac.main(tyro.cli(sac.Args, args=[*TINY_ARGS["sac_ofe.py"], "--output-dir", str(out), "--capture-video"],
                      config=(tyro.conf.FlagCreatePairsOff,)))
    assert "--capture-video: no MuJoCo rendering backend works here (a test); training goes on without video" in \
        capsys.readouterr().err
    assert len(read_csv(out / "evaluations.csv")) == 2 and (out / "model.pt").exists()
    assert not (out / "videos").exists()


@pytest.mark.slow
def test_a_killed_run_is_scored_from_its_last_checkpoint_and_says_so(shared, tmp_path):
    finished = tmp_path / "finished"
    command = tiny_run("ppo_ofe.py", "Hopper-v4", "--checkpoint-frequency", "100")  # test_benchmark.py's run too
    killed, _ = shared.run(*command)
    os.remove(killed / "model.pt")  # what a run killed after its checkpoint at step 200 leaves
    # the same run, ended at that checkpoint: its model.pt holds the checkpoint's networks
    run_script(*command, "--output-dir", finished, "--total-timesteps", "200")
    proc = run_script("evaluate.py", killed, "--episodes", "2")
    assert f"{killed}: no model.pt (the run did not finish): evaluating its last checkpoint, step 200 of 300" in \
        proc.stdout.splitlines()
    from_checkpoint = read_json(killed / "evaluate.json")
    assert from_checkpoint["checkpoint_step"] == 200 and from_checkpoint["model"] == str(killed / "checkpoint.pt")
    # the finished run's score and the killed run's --check refusal: the same main() in this process
    evaluate = load_script("evaluate.py")
    evaluate.main(evaluate.Args(str(finished), episodes=2))
    from_model = read_json(finished / "evaluate.json")
    assert from_model["checkpoint_step"] is None and from_model["model"] == str(finished / "model.pt")
    assert from_checkpoint["return_mean"] == from_model["return_mean"]
    message = refusal(evaluate.main, evaluate.Args(str(killed), check=True))
    assert message.startswith("evaluate.py: error: ") and "model.pt's policy" in message


@pytest.mark.slow
def test_a_video_dir_under_a_file_is_refused_before_any_episode(tmp_path):
    (tmp_path / "a-file").write_text("")
    for video_dir in (tmp_path / "a-file", tmp_path / "a-file" / "videos"):
        # no run at all here: the refusal comes before the run is even read
        error = one_error_line(run_script("evaluate.py", tmp_path, "--capture-video", "--video-dir", video_dir,
                                          check=False))
        assert error == f"evaluate.py: error: cannot write videos to {video_dir}: {tmp_path / 'a-file'} is a file " \
                        "(see --video-dir)"


DOC_PAGES = ["README.md"] + sorted(os.path.relpath(os.path.join(d, f), ROOT)
                                    for d, _, files in os.walk(os.path.join(ROOT, "docs")) for f in files
                                    if f.endswith(".md"))


def command_blocks(page):
    """A page's indented command blocks, each a list of its lines."""
    blocks, block = [], []
    for line in open(os.path.join(ROOT, page)).read().splitlines() + [""]:
        if line.startswith("    ") and not line.startswith("     "):
            block.append(line.strip())
        elif block:
            blocks.append(block)
            block = []
    return blocks


@pytest.mark.slow
def test_the_docs_film_example_runs_as_written_on_a_fresh_clone(tmp_path):
    """Its commands, word for word, from a folder that holds no results (the scripts read from the clone).
    The example lives on docs/reference.md (its evaluate/film section), which the README links."""
    import imageio_ffmpeg  # noqa: F401  (the [video] extra is part of [dev]: a missing one fails, not skips)
    if ru.video_backend():
        pytest.fail(f"no headless rendering here: {ru.video_backend()}")
    found = [(page, b) for page in DOC_PAGES for b in command_blocks(page)
             if any("--capture-video" in line and "evaluate.py runs/" in line for line in b)]
    assert [page for page, _ in found] == ["docs/reference.md"], \
        f"one film example, on docs/reference.md: found on {[page for page, _ in found]}"
    ((page, block),) = found
    assert "](docs/reference.md)" in open(os.path.join(ROOT, "README.md")).read()  # the README leads to it
    assert len(block) == 2 and block[0].startswith("python ppo_ofe.py ")
    out = []
    for line in block:
        words = shlex.split(line)
        assert words[0] == "python" and not os.path.isabs(words[1])
        env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
        proc = subprocess.run([sys.executable, os.path.join(ROOT, words[1]), *words[2:]], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=limit(600))
        assert proc.returncode == 0, f"{line}:\n{proc.stderr[-2000:]}"
        out.append(proc.stdout)
    video = "runs/film-example/videos/episode0.mp4"
    # one episode is one episode, and its video is named (two: test_training_films_each_evaluation_...'s)
    assert any(" 1 episode (deterministic): return " in line for line in out[1].splitlines()), out[1]
    assert f"video: {video}" in out[1].splitlines() and (tmp_path / video).stat().st_size > 1000
    assert f"(`{video}`)" in open(os.path.join(ROOT, page)).read()  # where the page says it goes


def test_a_zero_byte_model_pt_is_one_line(tmp_path):
    """torch's EOFError has no message: the refusal's own str(e).splitlines()[0] was an IndexError (issue 41)."""
    evaluate = load_script("evaluate.py")
    (tmp_path / "model.pt").write_bytes(b"")
    message = refusal(evaluate.main, evaluate.Args(str(tmp_path)))
    assert message.startswith(f"evaluate.py: error: cannot read {tmp_path / 'model.pt'} (")


@pytest.mark.parametrize("seed", [-1, 2**32 - 9])  # 10 episodes: seeds up to 2**32 - 10 + 9
def test_seeds_outside_numpys_range_are_refused_before_the_run_is_read(runs, seed):
    evaluate = load_script("evaluate.py")
    message = refusal(evaluate.main, evaluate.Args(str(runs[("sac_ofe.py", ())]), seed=seed))
    assert message == f"evaluate.py: error: --seed must lie in [0, {2**32 - 10}] (numpy's seeds: episode i resets " \
                      f"with --seed + i), not {seed}"


def test_a_video_dir_that_cannot_be_written_is_refused_before_any_episode(runs, monkeypatch):
    evaluate = load_script("evaluate.py")
    monkeypatch.setattr(ru, "video_backend", lambda: None)  # as where filming works
    monkeypatch.setattr(ru, "evaluate", lambda *a: pytest.fail("an episode was played"))
    video_dir = "/proc/ofenet-videos"  # not writable, by root either
    message = refusal(evaluate.main, evaluate.Args(str(runs[("sac_ofe.py", ())]), capture_video=True,
                                                   video_dir=video_dir, episodes=1))
    assert message.startswith(f"evaluate.py: error: cannot write videos to {video_dir}: ")


def test_check_fails_on_a_non_finite_return(runs, tmp_path):
    """A policy of NaN weights scores NaN, and evaluations.csv's "nan" used to match it: "check passed"."""
    evaluate = load_script("evaluate.py")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    model = torch.load(runs[("sac_ofe.py", ())] / "model.pt", weights_only=True)
    model["actor"] = {k: torch.full_like(v, math.nan) if k.startswith("fc") else v for k, v in model["actor"].items()}
    torch.save(model, run_dir / "model.pt")
    rows = (runs[("sac_ofe.py", ())] / "evaluations.csv").read_text().splitlines()
    fields = rows[-1].split(",")
    fields[1] = "nan"  # return_mean
    (run_dir / "evaluations.csv").write_text("\n".join([*rows[:-1], ",".join(fields)]) + "\n")
    message = refusal(evaluate.main, evaluate.Args(str(run_dir), check=True))
    assert message.startswith("evaluate.py: error: --check: model.pt scores a non-finite return (nan) on the seeds "
                              "of step 300")
