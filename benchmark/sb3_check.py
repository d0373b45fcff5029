"""Learning check of ofenet.sb3: OFESAC against SB3's SAC and OFETD3 against SB3's TD3, same hyper-parameters.

    python benchmark/sb3_check.py                       # HalfCheetah-v4, 50k steps (10k random): SAC pair on
                                                        # seeds 1 and 2, TD3 pair on seed 1
    python benchmark/sb3_check.py --algos OFESAC SAC --sac-seeds 1

Each run (an algorithm and a seed) is trained through SB3's own API (learn, with a callback) and evaluated every
--eval-frequency steps and at the end: the step score is the mean return of --eval-episodes deterministic episodes,
on the same start states for every run of a seed. The SPS is that of the learning phase (after the random phase),
with the evaluations and the OFENet's pre-training left out of the timed interval; the pre-training's seconds are
reported beside it. The two pairs differ from each other only where SAC and TD3 do: the OFE algorithm of a pair and
its raw one share every setting. Absolute figures belong to the machine that printed them.

Each finished run writes --output/runs/<algo>__seed<seed>/evaluations.csv and then summary.json (its mark of being
finished). A rerun skips the runs with a summary.json made with the same settings, so an interrupted check goes on
where it stopped (the run it was in starts again); delete a run's folder to redo it. At the end, sb3_check.json, .csv
(every evaluation) and .md (the table, also printed) gather every requested run in --output.
"""

import csv
import io
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)  # this tree's ofenet package, installed or not
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import report  # noqa: E402  (its atomic writes)

PAIRS = (("OFESAC", "SAC"), ("OFETD3", "TD3"))
ALGOS = tuple(a for pair in PAIRS for a in pair)
EVAL_FIELDS = ["algo", "seed", "global_step", "return_mean", "return_std"]


@dataclass
class Args:
    env_id: str = "HalfCheetah-v4"
    """Gymnasium id of the task"""
    total_timesteps: int = 50_000
    """environment steps of each run, the random phase included"""
    learning_starts: int = 10_000
    """steps of uniformly random actions before any update (the paper's 10,000; the OFE algorithms pre-train on them)"""
    algos: tuple[str, ...] = ALGOS
    """which to train: any of OFESAC, SAC, OFETD3, TD3"""
    sac_seeds: tuple[int, ...] = (1, 2)
    """seeds of OFESAC and SAC"""
    td3_seeds: tuple[int, ...] = (1,)
    """seeds of OFETD3 and TD3"""
    ofe_layers: int = 8
    """OFENet layers per branch (the paper's appendix: 8 for HalfCheetah and Humanoid, 6 for the others)"""
    ofe_units: int = 240
    """units each OFENet branch adds to its input"""
    ofe_pretrain_steps: int = 10_000
    """the OFE algorithms' auxiliary updates on the random-phase transitions"""
    ofe_batch_size: int = 256
    """the OFE algorithms' auxiliary minibatch"""
    batch_size: int = 256
    """minibatch of the agent's update (every algorithm)"""
    exploration_noise: float = 0.1
    """std of OFETD3's and TD3's Gaussian exploration noise (the paper's 0.1 of the action range's half)"""
    eval_frequency: int = 5_000
    """steps between evaluations (one more at the end)"""
    eval_episodes: int = 10
    """deterministic episodes per evaluation, run side by side in as many envs"""
    threads: int = 1
    """torch threads"""
    device: str = "cpu"
    """torch device of every run (SB3's "auto" takes a GPU where there is one)"""
    output: str = "benchmark/results/sb3_check"
    """folder of the runs' results (runs/), sb3_check.json, sb3_check.csv and sb3_check.md"""


def planned_runs(args: Args) -> list:
    """(algo, seed) of every requested run, seed by seed, each OFE algorithm beside its raw one."""
    seeds = {"OFESAC": args.sac_seeds, "SAC": args.sac_seeds, "OFETD3": args.td3_seeds, "TD3": args.td3_seeds}
    order = sorted(set(args.sac_seeds) | set(args.td3_seeds))
    return [(a, s) for s in order for a in ALGOS if a in args.algos and s in seeds[a]]


def settings(args: Args) -> dict:
    """What a run's results depend on: a finished run counts on a rerun only if these are the same."""
    return {k: v for k, v in asdict(args).items() if k not in ("algos", "sac_seeds", "td3_seeds", "output")}


def make_algo(name: str, env, seed: int, args: Args):
    import numpy as np
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    from ofenet.sb3 import OFESAC, OFETD3

    # SB3's SAC defaults (256-256, Adam 3e-4, tau 0.005, gamma 0.99, one update a step, entropy tuning) and TD3
    # defaults (400-300, Adam 1e-3, policy delay 2, target noise 0.2 clipped at 0.5) are the papers'
    common = dict(learning_starts=args.learning_starts, batch_size=args.batch_size, seed=seed,
                  buffer_size=min(1_000_000, args.total_timesteps), device=args.device, verbose=0)
    if name in ("OFETD3", "TD3"):
        act_dim = env.action_space.shape[0]
        common["action_noise"] = NormalActionNoise(np.zeros(act_dim), args.exploration_noise * np.ones(act_dim))
    cls = {"OFESAC": OFESAC, "SAC": SAC, "OFETD3": OFETD3, "TD3": TD3}[name]
    if name in ("SAC", "TD3"):
        return cls("MlpPolicy", env, **common)
    return cls("MlpPolicy", env, ofe_kwargs=dict(num_layers=args.ofe_layers, total_units=args.ofe_units),
               ofe_pretrain_steps=args.ofe_pretrain_steps, ofe_batch_size=args.ofe_batch_size, **common)


def train_and_evaluate(name: str, seed: int, args: Args) -> tuple:
    """One run's evaluations (rows) and summary."""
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

        learn_start, eval_seconds, eval_seconds_all = None, 0.0, 0.0

        def _on_step(self) -> bool:
            step = self.model.num_timesteps
            if step % args.eval_frequency == 0 or step == args.total_timesteps:
                t0 = time.perf_counter()
                eval_env.seed(seed + 1_000_000)  # the same start states at every evaluation, for every run of a seed
                returns, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=args.eval_episodes,
                                             deterministic=True, return_episode_rewards=True)
                seconds = time.perf_counter() - t0
                self.eval_seconds += seconds
                self.eval_seconds_all += seconds
                rows.append({"algo": name, "seed": seed, "global_step": step, "return_mean": float(np.mean(returns)),
                             "return_std": float(np.std(returns))})
                print(f"{name} seed {seed} step {step}: step score {rows[-1]['return_mean']:.1f}", flush=True)
            if step == args.learning_starts:  # the learning phase starts after this step
                self.learn_start, self.eval_seconds = time.perf_counter(), 0.0
            return True

    try:
        model = make_algo(name, gym.make(args.env_id), seed, args)
    except ValueError as e:  # the OFE classes' refusals of their settings (e.g. too few random steps for a batch)
        raise SystemExit(f"sb3_check.py: error: {e}") from None
    callback = EvaluateAndTime()
    t_start = time.perf_counter()
    model.learn(args.total_timesteps, callback=callback)
    t_end = time.perf_counter()
    eval_env.close()
    pretrain = getattr(model, "ofe_pretrain_info", None)
    pretrain_seconds = pretrain["seconds"] if pretrain else None
    learn_seconds = t_end - callback.learn_start - callback.eval_seconds - (pretrain_seconds or 0.0)
    summary = {"algo": name, "seed": seed, "final_return": rows[-1]["return_mean"],
               "final_return_std": rows[-1]["return_std"], "best_step_score": max(r["return_mean"] for r in rows),
               "sps_learning": (args.total_timesteps - args.learning_starts) / learn_seconds,
               "learning_seconds": learn_seconds, "pretrain_seconds": pretrain_seconds, "pretrain": pretrain,
               "eval_seconds": callback.eval_seconds_all, "wall_seconds": t_end - t_start,
               "updates": model._n_updates}
    return rows, summary


def csv_text(rows: list) -> str:
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=EVAL_FIELDS)
    w.writeheader()
    w.writerows(rows)
    return text.getvalue()


def finished_run(run_dir: str, args: Args) -> tuple | None:
    """A finished run's (rows, summary) if run_dir holds one made with these settings; None if it holds none."""
    path = os.path.join(run_dir, "summary.json")
    if not os.path.exists(path):
        return None
    done = report.read_json(path)
    differ = {k: (done["settings"].get(k), v) for k, v in settings(args).items() if done["settings"].get(k) != v}
    if differ:
        what = ", ".join(f"{k} {old!r} (now {new!r})" for k, (old, new) in differ.items())
        raise SystemExit(f"sb3_check.py: error: {path} was made with other settings: {what}; pass the same ones, "
                         f"another --output, or delete {run_dir} to redo it")
    with open(os.path.join(run_dir, "evaluations.csv"), newline="") as f:
        rows = [{"algo": r["algo"], "seed": int(r["seed"]), "global_step": int(r["global_step"]),
                 "return_mean": float(r["return_mean"]), "return_std": float(r["return_std"])}
                for r in csv.DictReader(f)]
    return rows, done["summary"]


def table(summaries: list, rows: list, args: Args) -> str:
    """Step scores by step, one column a run (each OFE algorithm beside its raw one), then the timings."""
    pair = {a: i for i, p in enumerate(PAIRS) for a in p}  # the runs' columns: SAC's pair, then TD3's, seed by seed
    summaries = sorted(summaries, key=lambda s: (pair[s["algo"]], s["seed"], ALGOS.index(s["algo"])))
    runs = [(s["algo"], s["seed"]) for s in summaries]
    score = {(r["algo"], r["seed"], r["global_step"]): r["return_mean"] for r in rows}
    steps = sorted({r["global_step"] for r in rows})
    lines = [f"{args.env_id}, {args.total_timesteps} steps ({args.learning_starts} random); step score: the mean "
             f"return of {args.eval_episodes} deterministic episodes", "",
             "| step | " + " | ".join(f"{a} s{s}" for a, s in runs) + " |",
             "| ---: |" + " ---: |" * len(runs)]
    for step in steps:
        cells = [f"{score[(a, s, step)]:.1f}" if (a, s, step) in score else "-" for a, s in runs]
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    timings = (("learning SPS", "sps_learning", "{:.1f}"), ("pre-training s", "pretrain_seconds", "{:.0f}"),
               ("wall s", "wall_seconds", "{:.0f}"))
    for label, key, fmt in timings:
        cells = [fmt.format(s[key]) if s[key] is not None else "-" for s in summaries]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(args: Args) -> int:
    unknown = sorted(set(args.algos) - set(ALGOS))
    if unknown or not args.algos:
        raise SystemExit(f"sb3_check.py: error: --algos takes any of {' '.join(ALGOS)}, not {list(args.algos)}")
    if not 0 < args.learning_starts < args.total_timesteps:
        raise SystemExit("sb3_check.py: error: --learning-starts must lie between 0 and --total-timesteps")
    runs = planned_runs(args)
    if not runs:
        raise SystemExit("sb3_check.py: error: no run: give the algorithms of --algos seeds (--sac-seeds, --td3-seeds)")
    import stable_baselines3
    import torch

    # the device the runs use, in the JSON: SB3 would quietly train on the CPU where --device names a missing GPU
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    try:
        kind = torch.device(device).type
    except RuntimeError:
        raise SystemExit(f"sb3_check.py: error: --device {args.device!r} is no torch device (cpu, cuda, cuda:1, "
                         "auto)") from None
    if kind == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"sb3_check.py: error: --device {args.device}: this machine has no CUDA GPU (use cpu or auto)")
    args = replace(args, device=device)
    import run_utils

    try:  # an unknown id, a non-Box task: one line before any run
        run_utils.make_env(args.env_id, {}).close()
    except run_utils.Refusal as e:
        raise SystemExit(f"sb3_check.py: error: {e}") from None
    torch.set_num_threads(args.threads)
    cpu = report.cpu_name()
    machine = f"{cpu}, {os.cpu_count()} cores, {args.threads} torch threads, device {args.device}"
    versions = {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}
    run_dirs = {run: os.path.join(args.output, "runs", f"{run[0]}__seed{run[1]}") for run in runs}
    finished = {run: finished_run(run_dirs[run], args) for run in runs}  # any with other settings: before training
    rows, summaries = [], []
    for name, seed in runs:
        run_dir, done = run_dirs[(name, seed)], finished[(name, seed)]
        if done is not None:
            print(f"{name} seed {seed}: finished earlier, skipped ({run_dir})", flush=True)
            r, s = done
        else:
            r, s = train_and_evaluate(name, seed, args)
            s["machine"] = machine  # a check resumed elsewhere mixes machines: each run's SPS says whose it is
            os.makedirs(run_dir, exist_ok=True)
            report.atomic_text(os.path.join(run_dir, "evaluations.csv"), csv_text(r))
            # written last: its presence marks the run finished
            run = {"summary": s, "settings": settings(args), "versions": versions, "date": time.strftime("%Y-%m-%d")}
            report.atomic_text(os.path.join(run_dir, "summary.json"), json.dumps(run, indent=2))
        rows += r
        summaries.append(s)
    text = table(summaries, rows, args)
    machines = sorted({s["machine"] for s in summaries})
    if len(machines) > 1:
        machine = "runs made on several machines (each run's in sb3_check.json): " + "; ".join(machines)
    print(f"\n{machine}\n\n{text}")
    out = {"machine": machine, "args": asdict(args), "date": time.strftime("%Y-%m-%d"), "versions": versions,
           "results": summaries, "evaluations": rows}
    for path, content in (("sb3_check.json", json.dumps(out, indent=2)), ("sb3_check.csv", csv_text(rows)),
                          ("sb3_check.md", f"{machine}\n\n{text}\n")):
        report.atomic_text(os.path.join(args.output, path), content)
    return 0


if __name__ == "__main__":
    cli = report.cli(Args)
    import run_utils  # the scripts' SIGTERM handling: a `kill` ends the check as Ctrl-C does

    run_utils.stop_on_sigterm()
    try:
        sys.exit(main(cli))
    except KeyboardInterrupt as e:  # Ctrl-C or a SIGTERM: each finished run's files are on disk; the run under way has
        said, status = run_utils.stopped(e)  # no checkpoint
        print(f"sb3_check.py: {said}; the finished runs are kept in {os.path.join(cli.output, 'runs')}: the same "
              "command goes on from them (the run under way starts again)", file=sys.stderr)
        sys.exit(status)
