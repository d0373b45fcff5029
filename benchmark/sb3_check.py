"""Learning check of ofenet.sb3: OFESAC against Stable-Baselines3's SAC, same hyper-parameters, same seed.

    python benchmark/sb3_check.py                       # HalfCheetah-v4, 50k steps (10k random), seed 1
    python benchmark/sb3_check.py --algos SAC           # one of the two

Each algorithm is trained through SB3's own API (learn, with a callback) and evaluated every --eval-frequency steps
and at the end: the mean return of --eval-episodes deterministic episodes, on the same start states for both. The
SPS is that of the learning phase (after the random phase), with the evaluations and OFESAC's pre-training left out
of the timed interval; the pre-training's seconds are reported beside it. Writes sb3_check.json, sb3_check.csv
(the evaluations) and sb3_check.md (the table) to --output. Absolute figures belong to the machine that printed them.
"""

import csv
import io
import json
import os
import sys
import time
from dataclasses import asdict, dataclass

import tyro

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)  # this tree's ofenet package, installed or not
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import report  # noqa: E402  (its atomic writes)


@dataclass
class Args:
    env_id: str = "HalfCheetah-v4"
    """Gymnasium id of the task"""
    total_timesteps: int = 50_000
    """environment steps of each algorithm, the random phase included"""
    learning_starts: int = 10_000
    """steps of uniformly random actions before any update (the paper's 10,000; OFESAC pre-trains on them)"""
    seed: int = 1
    """seed of both algorithms"""
    algos: tuple[str, ...] = ("OFESAC", "SAC")
    """which to train, in this order: OFESAC, SAC"""
    ofe_layers: int = 8
    """OFENet layers per branch (the paper's appendix: 8 for HalfCheetah and Humanoid, 6 for the others)"""
    ofe_units: int = 240
    """units each OFENet branch adds to its input"""
    ofe_pretrain_steps: int = 10_000
    """OFESAC's auxiliary updates on the random-phase transitions"""
    ofe_batch_size: int = 256
    """OFESAC's auxiliary minibatch"""
    batch_size: int = 256
    """minibatch of the agent's update (both algorithms)"""
    eval_frequency: int = 5_000
    """steps between evaluations (one more at the end)"""
    eval_episodes: int = 10
    """deterministic episodes per evaluation, run side by side in as many envs"""
    threads: int = 1
    """torch threads"""
    device: str = "cpu"
    """torch device of both algorithms (SB3's "auto" takes a GPU where there is one)"""
    output: str = "benchmark/results/sb3_check"
    """folder of sb3_check.json, sb3_check.csv and sb3_check.md"""


def make_algo(name: str, env, args: Args):
    from stable_baselines3 import SAC

    from ofenet.sb3 import OFESAC

    # SB3's SAC defaults (256-256, Adam 3e-4, tau 0.005, gamma 0.99, one update a step, entropy tuning) are the paper's
    common = dict(learning_starts=args.learning_starts, batch_size=args.batch_size, seed=args.seed,
                  buffer_size=min(1_000_000, args.total_timesteps), device=args.device, verbose=0)
    if name == "SAC":
        return SAC("MlpPolicy", env, **common)
    return OFESAC("MlpPolicy", env, ofe_kwargs=dict(num_layers=args.ofe_layers, total_units=args.ofe_units),
                  ofe_pretrain_steps=args.ofe_pretrain_steps, ofe_batch_size=args.ofe_batch_size, **common)


def train_and_evaluate(name: str, args: Args) -> tuple:
    """One algorithm's evaluations (rows) and summary."""
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    eval_env = DummyVecEnv([lambda: Monitor(gym.make(args.env_id)) for _ in range(args.eval_episodes)])
    rows = []

    class EvaluateAndTime(BaseCallback):
        """Evaluations every eval_frequency steps; the start of the learning phase and the time spent evaluating."""

        learn_start, eval_seconds = None, 0.0

        def _on_step(self) -> bool:
            step = self.model.num_timesteps
            if step % args.eval_frequency == 0 or step == args.total_timesteps:
                t0 = time.perf_counter()
                eval_env.seed(args.seed + 1_000_000)  # the same start states at every evaluation, for both
                returns, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=args.eval_episodes,
                                             deterministic=True, return_episode_rewards=True)
                self.eval_seconds += time.perf_counter() - t0
                rows.append({"algo": name, "global_step": step, "return_mean": float(np.mean(returns)),
                             "return_std": float(np.std(returns))})
                print(f"{name} step {step}: step score {rows[-1]['return_mean']:.1f}", flush=True)
            if step == args.learning_starts:  # the learning phase starts after this step
                self.learn_start, self.eval_seconds = time.perf_counter(), 0.0
            return True

    model = make_algo(name, gym.make(args.env_id), args)
    callback = EvaluateAndTime()
    t_start = time.perf_counter()
    model.learn(args.total_timesteps, callback=callback)
    t_end = time.perf_counter()
    pretrain = getattr(model, "ofe_pretrain_info", None)
    learn_seconds = t_end - callback.learn_start - callback.eval_seconds - (pretrain["seconds"] if pretrain else 0.0)
    summary = {"algo": name, "final_return": rows[-1]["return_mean"], "final_return_std": rows[-1]["return_std"],
               "best_step_score": max(r["return_mean"] for r in rows),
               "sps_learning": (args.total_timesteps - args.learning_starts) / learn_seconds,
               "pretrain_seconds": pretrain["seconds"] if pretrain else None, "pretrain": pretrain,
               "wall_seconds": t_end - t_start, "updates": model._n_updates}
    eval_env.close()
    return rows, summary


def table(summaries: list, args: Args) -> str:
    lines = [f"{args.env_id}, {args.total_timesteps} steps ({args.learning_starts} random), seed {args.seed}, "
             f"{args.eval_episodes} deterministic episodes per evaluation", "",
             "| algorithm | final return | best step score | learning SPS | pre-training s | wall s |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for s in summaries:
        pretrain = f"{s['pretrain_seconds']:.0f}" if s["pretrain_seconds"] is not None else "-"
        lines.append(f"| {s['algo']} | {s['final_return']:.1f} +- {s['final_return_std']:.1f} | "
                     f"{s['best_step_score']:.1f} | {s['sps_learning']:.1f} | {pretrain} | {s['wall_seconds']:.0f} |")
    return "\n".join(lines)


def main(args: Args) -> int:
    unknown = sorted(set(args.algos) - {"OFESAC", "SAC"})
    if unknown or not args.algos:
        raise SystemExit(f"sb3_check.py: error: --algos takes OFESAC and/or SAC, not {list(args.algos)}")
    if not 0 < args.learning_starts < args.total_timesteps:
        raise SystemExit("sb3_check.py: error: --learning-starts must lie between 0 and --total-timesteps")
    import stable_baselines3
    import torch

    torch.set_num_threads(args.threads)
    rows, summaries = [], []
    for name in args.algos:
        r, s = train_and_evaluate(name, args)
        rows += r
        summaries.append(s)
    cpu = report.cpu_name()
    machine = f"{cpu}, {os.cpu_count()} cores, {args.threads} torch threads, device {args.device}"
    text = table(summaries, args)
    print(f"\n{machine}\n\n{text}")
    out = {"machine": machine, "args": asdict(args), "date": time.strftime("%Y-%m-%d"),
           "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__},
           "results": summaries, "evaluations": rows}
    evaluations = io.StringIO()
    w = csv.DictWriter(evaluations, fieldnames=["algo", "global_step", "return_mean", "return_std"])
    w.writeheader()
    w.writerows(rows)
    os.makedirs(args.output, exist_ok=True)
    for path, content in (("sb3_check.json", json.dumps(out, indent=2)), ("sb3_check.csv", evaluations.getvalue()),
                          ("sb3_check.md", f"{machine}\n\n{text}\n")):
        report.atomic_text(os.path.join(args.output, path), content)
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, config=(tyro.conf.FlagCreatePairsOff,))))
