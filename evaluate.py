"""Score, check or film a trained run from its model.pt alone (a killed run: from its last checkpoint).

    python evaluate.py RUN_DIR                               # 10 episodes of the deterministic policy
    python evaluate.py RUN_DIR --episodes 20 --seed 3 --stochastic
    python evaluate.py RUN_DIR --capture-video               # films every episode into RUN_DIR/videos/
    python evaluate.py RUN_DIR --check                       # replays the run's last evaluation exactly

The env is rebuilt from the run's saved env_id and env_kwargs, the networks from the saved sizes, with the classes
of the script that made the run (sac_ofe.py, td3_ofe.py, ppo_ofe.py or ml_sac.py, beside this file): that is the
one place where a file of this project loads a script, and it runs none of its training code. PPO's observation
normaliser comes with model.pt and stays frozen. A run killed before its end has no model.pt: its checkpoint.pt's
networks are scored instead, and the output says so. The result goes to RUN_DIR/evaluate.json.
"""

import csv
import importlib.util
import json
import math
import os
from dataclasses import dataclass
from typing import Annotated

import torch
import tyro

import run_utils as ru

ROOT = os.path.dirname(os.path.abspath(__file__))
SCRIPTS = ("sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py")


@dataclass
class Args:
    run_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """the run's directory (it holds model.pt; --check also reads evaluations.csv)"""
    episodes: int = 10
    """episodes to score (--check: the run's own --eval-episodes)"""
    seed: int = 0
    """episode i resets its env with seed + i; --stochastic also seeds the policy's sampling with it"""
    stochastic: bool = False
    """sample actions from the policy instead of taking its deterministic action"""
    capture_video: bool = False
    """film every episode into --video-dir as episode<i>.mp4 (the [video] extra)"""
    video_dir: str | None = None
    """where the videos go (None: RUN_DIR/videos)"""
    check: bool = False
    """replay the last evaluation of evaluations.csv with its very seeds; exit 1 unless return_mean matches"""


def script_of(model: dict) -> str:
    """The script that wrote model.pt (recorded since the plumbing module; older files tell by their arguments)."""
    if model.get("script") in SCRIPTS:
        return model["script"]
    args = model["args"]
    return "ppo_ofe.py" if "horizon" in args else "ml_sac.py" if "ml_size" in args else \
        "td3_ofe.py" if "policy_delay" in args else "sac_ofe.py"


def load_script(name: str):
    """The script's module, imported for its classes only (its main() is not called)."""
    spec = importlib.util.spec_from_file_location(name[: -len(".py")], os.path.join(ROOT, name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def first_sentence(e: Exception) -> str:
    """What went wrong, without what torch goes on to advise (for a file of more than tensors: to load it with
    weights_only=False, which runs whatever code a pickle holds)."""
    return ru.first_line(e).split(". ")[0].rstrip(".")


def from_checkpoint(path: str) -> dict:
    """What model.pt would hold, from a killed run's checkpoint: its networks and arguments, and the sizes that
    model.pt records, from the task as the script computes them."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)  # ours: it holds the RNGs' states
        args, modules, step = state["args"], state["agent"]["modules"], state["step"]
    except Exception as e:  # a truncated or foreign file fails in many ways
        ru.fail(f"cannot read {path} ({type(e).__name__}: {first_sentence(e)})")
    env = ru.make_env(args["env_id"], json.loads(args["env_kwargs"]))
    target_dim = ru.target_dim_for(env, args["ofe_target_dim"]) if "ofe_target_dim" in args else None
    model = {"args": args, "obs_dim": env.observation_space.shape[0], "act_dim": env.action_space.shape[0],
             "target_dim": target_dim, "checkpoint_step": step, **modules}
    env.close()
    return model


def load_agent(run_dir: str):
    """(the script's module, its Agent with the run's weights on the CPU, the run's Args, model.pt's contents or the
    checkpoint's, with its step as checkpoint_step, where the run has no model.pt)."""
    path, checkpoint = os.path.join(run_dir, "model.pt"), os.path.join(run_dir, "checkpoint.pt")
    if os.path.isfile(path):
        try:
            model = torch.load(path, map_location="cpu", weights_only=True)
            model["args"], model["obs_dim"]
        except Exception as e:  # a truncated or foreign file fails in many ways
            ru.fail(f"cannot read {path} ({type(e).__name__}: {first_sentence(e)}): a damaged file, or none of "
                    "these scripts' model.pt")
    elif os.path.isfile(checkpoint):
        path, model = checkpoint, from_checkpoint(checkpoint)
    else:
        ru.fail(f"no model.pt in {run_dir}, and no checkpoint.pt: not a run directory, or a run that stopped before "
                "its first checkpoint")
    name = script_of(model)
    script = load_script(name)
    try:
        args = script.Args(**model["args"])
        env = ru.make_env(args.env_id, json.loads(args.env_kwargs))
        low, high = env.action_space.low, env.action_space.high
        env.close()
        extra = () if name == "ml_sac.py" else (model["target_dim"],)
        agent = script.Agent(args, model["obs_dim"], model["act_dim"], low, high, *extra, "cpu")
        for key, module in agent.modules().items():
            module.load_state_dict(model[key])
    except (TypeError, KeyError, RuntimeError) as e:  # unknown flags, missing networks, other shapes
        ru.fail(f"{path} does not fit today's {name} (made by another version of it?): "
                f"{type(e).__name__}: {ru.first_line(e)}")
    return script, agent, args, model


def last_evaluation(run_dir: str) -> dict:
    path = os.path.join(run_dir, "evaluations.csv")
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        row = rows[-1]
        return {"global_step": int(row["global_step"]), "return_mean": row["return_mean"]}
    except (OSError, IndexError, KeyError, ValueError, csv.Error) as e:
        ru.fail(f"--check needs the run's evaluations.csv, and {path} has no readable last row ({type(e).__name__})")


@ru.one_line_errors
def main(args: Args) -> dict:
    for name in ("episodes",):
        if getattr(args, name) < 1:
            ru.fail(f"--{name} must be positive, not {getattr(args, name)}")
    if not 0 <= args.seed <= ru.SEED_MAX - args.episodes + 1:  # episode i resets with seed + i
        ru.fail(f"--seed must lie in [0, {ru.SEED_MAX - args.episodes + 1}] (numpy's seeds: episode i resets with "
                f"--seed + i), not {args.seed}")
    if args.check and (args.stochastic or args.capture_video):
        ru.fail("--check replays the run's own deterministic evaluation: it takes no --stochastic or --capture-video")
    video_dir = args.video_dir or os.path.join(args.run_dir, "videos")
    if args.capture_video:  # before any episode is played: refused after them, their frames would be lost
        existing = os.path.abspath(video_dir)
        while not os.path.exists(existing):
            existing = os.path.dirname(existing)
        if not os.path.isdir(existing):
            ru.fail(f"cannot write videos to {video_dir}: {existing} is a file (see --video-dir)")
        try:  # a folder that cannot be written fails here, not after every episode was filmed (nothing is made)
            probe = os.path.join(existing, f".write-test{os.getpid()}")  # where write_video makes its folders
            with open(probe, "w"):
                pass
            os.remove(probe)
        except OSError as e:
            ru.fail(f"cannot write videos to {video_dir}: {e.strerror} (see --video-dir)")
    script, agent, run_args, model = load_agent(args.run_dir)
    step = model.get("checkpoint_step")
    if step is not None and args.check:
        ru.fail(f"--check replays the last evaluation of model.pt's policy, and {args.run_dir} has no model.pt, only "
                f"a checkpoint (step {step})")
    if step is not None:
        print(f"{args.run_dir}: no model.pt (the run did not finish): evaluating its last checkpoint, step {step} of "
              f"{run_args.total_timesteps}", flush=True)
    torch.manual_seed(args.seed)
    if args.check:
        last = last_evaluation(args.run_dir)
        episodes = run_args.eval_episodes
        seeds = [ru.seed_for(run_args.seed, 1, last["global_step"], i) for i in range(episodes)]
    else:
        episodes, seeds = args.episodes, [args.seed + i for i in range(args.episodes)]
    videos = None
    if args.capture_video:
        reason = ru.video_backend()
        if reason:
            ru.fail(f"--capture-video: {reason}")
        videos = {i: os.path.join(video_dir, f"episode{i}.mp4") for i in range(episodes)}
    envs = [ru.make_env(run_args.env_id, json.loads(run_args.env_kwargs), render=videos is not None)
            for _ in range(episodes)]
    deterministic = not args.stochastic
    returns, lengths = ru.evaluate(lambda o: agent.act(o, deterministic=deterministic), envs, seeds, videos)
    for env in envs:
        env.close()
    result = {"return_mean": float(returns.mean()), "return_std": float(returns.std()),
              "length_mean": float(lengths.mean()), "episodes": episodes, "seeds": seeds,
              "deterministic": deterministic, "checkpoint_step": step,
              "model": os.path.abspath(os.path.join(args.run_dir, "model.pt" if step is None else "checkpoint.pt")),
              "script": script_of(model), "env_id": run_args.env_id, "videos": sorted((videos or {}).values()),
              "versions": ru.versions()}
    if args.check:
        # evaluations.csv holds 6 significant digits: the same policy, envs and seeds give the same text
        replayed = f"{result['return_mean']:.6g}"
        result["check"] = {"global_step": last["global_step"], "csv_return_mean": last["return_mean"],
                           "replayed_return_mean": replayed, "match": replayed == last["return_mean"]}
    ru.atomic_write(os.path.join(args.run_dir, "evaluate.json"),
                    lambda f: f.write(json.dumps(result, indent=2).encode()))
    mode = "deterministic" if deterministic else "stochastic"
    print(f"{args.run_dir}: {run_args.env_id}, {episodes} episode{'s' if episodes > 1 else ''} ({mode}): return "
          f"{result['return_mean']:.1f} +- {result['return_std']:.1f}, length {result['length_mean']:.0f}")
    if videos:
        print(f"video: {videos[0]}" if episodes == 1 else f"videos: {os.path.join(video_dir, 'episode<i>.mp4')}, "
              f"i = 0 to {episodes - 1}")
    if args.check:
        c = result["check"]
        if not math.isfinite(result["return_mean"]):  # "nan" would match a NaN run's evaluations.csv
            ru.fail(f"--check: model.pt scores a non-finite return ({replayed}) on the seeds of step "
                    f"{c['global_step']}: its policy is broken (non-finite weights or actions)")
        if not c["match"]:
            diff = float(replayed) - float(c["csv_return_mean"])
            ru.fail(f"--check: model.pt scores {replayed} on the seeds of step {c['global_step']}, evaluations.csv "
                    f"says {c['csv_return_mean']} (off by {diff:+.6g})")
        print(f"check passed: model.pt reproduces the last evaluation (step {c['global_step']}, return_mean "
              f"{replayed})")
    return result


if __name__ == "__main__":
    main(ru.cli(Args))
