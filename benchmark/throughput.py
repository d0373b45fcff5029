"""Speed tables: environment steps per second of each script's learning phase, and peak memory.

    python benchmark/throughput.py                        # main table: every script, OFE and raw, eager and compiled
    python benchmark/throughput.py --scaling              # SPS against observation size, OFENet depth and width
    python benchmark/throughput.py --cleanrl-dir ../cleanrl   # CleanRL's SAC side by side, as the reference
    python benchmark/throughput.py --quick                # a few seconds per config (CI runs this)
    python benchmark/throughput.py --threads-table        # 1 or 2 torch threads, alone and beside other runs

Each config runs as a subprocess of the script itself, as a person would run it, with evaluation out
of the timed interval: the script's evaluations.csv gives the SPS of an interval that holds learning
steps only (for PPO, whole rollouts with their updates and auxiliary updates), after a warm-up
interval of the same length in which torch.compile does its compiling. Configs are run
interleaved, --repeats times, and the median is reported; ratios compare medians of one invocation.
Absolute figures belong to the machine that printed them.
"""

import contextlib
import csv
import io
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Annotated

import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import report  # noqa: E402  (its atomic writes)
import suites  # noqa: E402  (the paper's OFENet depth per task)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclass
class Args:
    steps: int = 2000
    """learning steps in each timed interval (PPO: whole rollouts of --horizon, at least one)"""
    repeats: int = 3
    """interleaved repeats of every config; the median is reported"""
    threads: int = 2
    """torch threads of each run"""
    env_id: str = "Hopper-v4"
    """task of the main table"""
    scripts: tuple[str, ...] = ("sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py")
    """scripts of the main table"""
    # a flag of --no- form: its help shows the flag's default (not given), not the field's True
    compile: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = True
    """--no-compile leaves out the --compile configurations (by default they are timed too)"""
    scaling: bool = False
    """time sac_ofe.py against observation size, OFENet depth and OFENet width instead"""
    threads_table: bool = False
    """time sac_ofe.py with 1 and 2 torch threads (OpenMP's default wait, and a passive one), alone and beside the
    --beside runs: the busy machine a user's run meets (each run's own --threads is left out of it)"""
    beside: tuple[int, ...] | None = None
    """how many one-thread trainings run beside the timed one: each config is timed once per count (None: 0 and 1
    for --threads-table, 0 for the main table)"""
    cleanrl_dir: str | None = None
    """a CleanRL checkout: time its cleanrl/sac_continuous_action.py on the same task, side by side"""
    cuda: bool = False
    """pass --cuda to the scripts (CleanRL then runs on CUDA too)"""
    horizon: int = 2048
    """PPO's rollout length for its timings"""
    quick: bool = False
    """64 steps and minibatches of 64 (the off-policy scripts' random phase: one minibatch), one repeat, one thread,
    eager only, so no warm-up interval, and 10 pre-training updates: checks that every config runs (CI); its SPS are
    not the main table's"""
    output: str = "benchmark/results/throughput"
    """folder of throughput.json and throughput.csv"""


QUICK_FLAGS = {"sac_ofe.py": ["--batch-size", "64", "--ofe-batch-size", "64"],
               "td3_ofe.py": ["--batch-size", "64", "--ofe-batch-size", "64"],
               "ml_sac.py": ["--batch-size", "64", "--ml-batch-size", "64"],
               "ppo_ofe.py": ["--minibatch-size", "64", "--ofe-batch-size", "64"]}


def run_child(cmd: list, env: dict, cwd: str) -> tuple:
    """Run a command; returns (return code, peak resident memory in MiB, output)."""
    with tempfile.TemporaryFile(mode="w+") as out:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        return proc.returncode, usage.ru_maxrss / 1024, out.read()


def measure_script(cfg: dict, args: Args) -> tuple:
    """SPS of the learning phase and peak MiB of one run of one of our scripts."""
    steps, script = cfg["steps"], cfg["script"]
    with tempfile.TemporaryDirectory() as tmp:
        common = ["--env-id", cfg["env_id"], "--threads", str(args.threads), "--checkpoint-frequency", "0",
                  "--eval-episodes", "1", "--output-dir", os.path.join(tmp, "run"), *cfg["flags"]]
        if args.cuda:
            common.append("--cuda")
        # Three evaluations: the first closes the random phase, the second a warm-up interval as long as the timed one
        # (torch.compile compiles there), the third the timed interval. --quick (eager: nothing compiles) has no
        # warm-up interval: its second evaluation closes the timed one.
        intervals, pretrain_steps = (2, "10") if args.quick else (3, "100")
        if script == "ppo_ofe.py":  # evaluations at k, 2k and 3k rollouts: each interval holds k whole rollouts
            # of --horizon (at least one), as the script runs them: a rollout must split into whole minibatches
            h = args.horizon
            k = max(1, steps // h)
            random_steps = (k - 1) * h
            common += ["--horizon", str(h), "--learning-starts", str(random_steps), "--ofe-pretrain-steps",
                       pretrain_steps, "--total-timesteps", str(intervals * k * h), "--eval-frequency", str(k * h)]
        else:
            pretrain = "--ml-pretrain-steps" if script == "ml_sac.py" else "--ofe-pretrain-steps"
            common += ["--learning-starts", str(steps), pretrain, pretrain_steps, "--total-timesteps",
                       str(intervals * steps), "--eval-frequency", str(steps)]
        threads = cfg.get("threads", args.threads)
        common[common.index("--threads") + 1] = str(threads)
        env = dict(os.environ, OMP_NUM_THREADS=str(threads), PYTHONWARNINGS="ignore", **cfg.get("env", {}))
        with load_beside(cfg.get("beside", 0), tmp):
            code, peak, output = run_child([sys.executable, os.path.join(ROOT, script), *common], env, ROOT)
        if code != 0:
            raise RuntimeError(f"{script} {' '.join(common)} exited {code}:\n{output[-1500:]}")
        with open(os.path.join(tmp, "run", "evaluations.csv")) as f:
            rows = list(csv.DictReader(f))
        return float(rows[intervals - 1]["sps"]), peak


@contextlib.contextmanager
def load_beside(runs: int, tmp: str):
    """`runs` one-thread SAC (OFE) trainings on Hopper-v4, in their learning phase from a few seconds on, killed
    after the block: the other work of a busy machine."""
    cmd = [sys.executable, os.path.join(ROOT, "sac_ofe.py"), "--threads", "1", "--learning-starts", "1000",
           "--ofe-pretrain-steps", "100", "--checkpoint-frequency", "0", "--eval-frequency", "1000000"]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    procs = [subprocess.Popen(cmd + ["--output-dir", os.path.join(tmp, f"beside{i}")], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(runs)]
    try:
        if procs:
            time.sleep(15)  # their random phase and pre-training: a few seconds
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def threads_configs(args: Args) -> list:
    configs = []
    for beside in args.beside:
        for threads, wait in ((1, None), (2, None), (2, "PASSIVE")):
            name = f"{threads} thread{'s' if threads > 1 else ''}{', passive wait' if wait else ''}, {where(beside)}"
            configs.append({"name": name, "script": "sac_ofe.py", "env_id": args.env_id, "steps": args.steps,
                            "flags": [], "threads": threads, "beside": beside,
                            "env": {"OMP_WAIT_POLICY": wait} if wait else {}})
    return configs


def measure_cleanrl(cfg: dict, args: Args) -> tuple:
    """SPS of CleanRL's SAC during learning, from two of its cumulative SPS prints (the 4th and the last: a timed
    interval of the learning steps less 300), and its peak MiB."""
    script = os.path.join(args.cleanrl_dir, "cleanrl", "sac_continuous_action.py")
    start, steps = 5000, max(cfg["steps"], 600)  # CleanRL prints every 100 steps: --quick's 64 would give 2 prints
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, script, "--env-id", cfg["env_id"], "--total-timesteps", str(start + steps + 200),
               "--learning-starts", str(start)] + ([] if args.cuda else ["--no-cuda"])
        env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), PYTHONWARNINGS="ignore",
                   PYTHONPATH=os.path.abspath(args.cleanrl_dir))
        code, peak, output = run_child(cmd, env, tmp)
        # CleanRL prints int(global_step / elapsed) every 100 steps after learning_starts (5100, 5200, ...)
        sps = [int(m) for m in re.findall(r"^SPS: (\d+)", output, re.M)]
        if len(sps) < 6:
            raise RuntimeError(f"CleanRL printed {len(sps)} SPS lines (exit {code}):\n{output[-1500:]}")
        at = [start + 100 * (i + 1) for i in range(len(sps))]
        i, j = 3, len(sps) - 1  # skip the first prints: warm-up of the first updates
        return (at[j] - at[i]) / (at[j] / sps[j] - at[i] / sps[i]), peak


def where(beside: int) -> str:
    # "no load started": alone only where nothing else runs (the printed load average says)
    return "no load started" if beside == 0 else f"beside {beside} run{'s' if beside > 1 else ''}"


def main_configs(args: Args) -> list:
    configs = []
    # the OFENet a suite runs on the task: the paper's depth (8 layers on HalfCheetah and Humanoid, 6 elsewhere)
    depth = suites.OFE_DEPTH.get(args.env_id.split("-")[0])
    ofe = ["--ofe-layers", str(depth)] if depth else []
    # the task's observation as the suites give it (Ant's 111-d)
    task = list(suites.ENV_FLAGS.get(args.env_id, ()))
    for beside in args.beside:
        for script in args.scripts:
            modes = [("model net 1/3", ["--ml-size", "third"])] if script == "ml_sac.py" else \
                [("OFE", ofe), ("raw", ["--no-ofe"])]
            for mode, flags in modes:
                for compiled in ([False, True] if args.compile else [False]):
                    name = f"{script} {mode}{' compiled' if compiled else ''}" + \
                        (f", {where(beside)}" if len(args.beside) > 1 or beside else "")
                    configs.append({"name": name, "script": script, "env_id": args.env_id, "steps": args.steps,
                                    "flags": task + flags + (["--compile"] if compiled else []), "beside": beside})
    if args.cleanrl_dir:
        configs.append({"name": "CleanRL sac_continuous_action.py", "script": "cleanrl", "env_id": args.env_id,
                        "steps": args.steps, "flags": []})
    return configs


def scaling_configs(args: Args) -> list:
    configs = []
    for env_id, kwargs, label in (("Hopper-v4", None, "Hopper 11-d"), ("Ant-v4", None, "Ant-v4 27-d"),
                                  ("Ant-v4", '{"use_contact_forces": true}', "Ant-v4 111-d"),
                                  ("Humanoid-v4", None, "Humanoid-v4 376-d")):
        env_flags = ["--env-kwargs", kwargs] if kwargs else []
        for mode, flags in (("OFE", []), ("raw", ["--no-ofe"])):
            configs.append({"name": f"obs {label} {mode}", "script": "sac_ofe.py", "env_id": env_id,
                            "steps": args.steps, "flags": env_flags + flags})
    for layers in (2, 4, 6, 8):
        configs.append({"name": f"depth {layers} layers x 240", "script": "sac_ofe.py", "env_id": args.env_id,
                        "steps": args.steps, "flags": ["--ofe-layers", str(layers)]})
    for units in (4, 8, 16, 32, 64, 128):
        configs.append({"name": f"width 8 layers x {units} units", "script": "sac_ofe.py", "env_id": args.env_id,
                        "steps": args.steps, "flags": ["--ofe-layers", "8", "--ofe-units", str(8 * units)]})
    return configs


def table(results: dict, reference: str | None) -> str:
    head = f"| config | SPS (median) | SPS range | peak MiB |{' ratio to ' + reference + ' |' if reference else ''}"
    lines = [head, "| --- | ---: | --- | ---: |" + (" ---: |" if reference else "")]
    ref = statistics.median(results[reference]["sps"]) if reference in results else None
    for name, r in results.items():
        med = statistics.median(r["sps"])
        ratio = f" {med / ref:.2f} |" if ref else ""
        lines.append(f"| {name} | {med:.1f} | {min(r['sps']):.1f} - {max(r['sps']):.1f} | {max(r['peak_mib']):.0f} |"
                     + ratio)
    return "\n".join(lines)


def main(args: Args) -> int:
    if args.quick:
        args.steps, args.repeats, args.compile, args.horizon, args.threads = 64, 1, False, 64, 1
        args.scaling = False
    if args.threads < 1:  # each run's OMP_NUM_THREADS and --threads: a count, not a default
        raise SystemExit(f"throughput.py: error: --threads must be positive, not {args.threads}")
    if args.beside is None:
        args.beside = (0, 1) if args.threads_table else (0,)
    if any(b < 0 for b in args.beside):
        raise SystemExit(f"throughput.py: error: --beside counts runs: not {min(args.beside)}")
    # The off-policy scripts' random phase is --steps long, and their pre-training draws minibatches of 256 (--quick:
    # 64) from it: a shorter one is refused by the child after the first start
    off_policy = args.scaling or args.threads_table or set(args.scripts) - {"ppo_ofe.py"}
    if not args.quick and args.steps < 256 and off_policy:
        raise SystemExit(f"throughput.py: error: --steps must be at least 256, not {args.steps}: the timed scripts' "
                         "random phase of --steps transitions must hold a pre-training minibatch of 256 (--quick "
                         "times 64 steps with minibatches of 64)")
    if args.cleanrl_dir and not os.path.exists(os.path.join(args.cleanrl_dir, "cleanrl", "sac_continuous_action.py")):
        raise SystemExit(f"throughput.py: error: no cleanrl/sac_continuous_action.py in {args.cleanrl_dir}")
    configs = threads_configs(args) if args.threads_table else scaling_configs(args) if args.scaling else \
        main_configs(args)
    if args.quick:  # minibatches the 64 random steps hold
        for cfg in configs:
            cfg["flags"] = cfg["flags"] + QUICK_FLAGS.get(cfg["script"], [])
    results = {cfg["name"]: {"sps": [], "peak_mib": [], "config": cfg} for cfg in configs}
    t0, load_at_start = time.time(), os.getloadavg()[0]  # what else the cores had to do
    for repeat in range(args.repeats):  # interleaved: every config once per round
        for cfg in configs:
            measure = measure_cleanrl if cfg["script"] == "cleanrl" else measure_script
            sps, peak = measure(cfg, args)
            results[cfg["name"]]["sps"].append(sps)
            results[cfg["name"]]["peak_mib"].append(peak)
            print(f"[round {repeat + 1}/{args.repeats}, {time.time() - t0:.0f} s] {cfg['name']}: {sps:.1f} SPS, "
                  f"peak {peak:.0f} MiB", flush=True)
    reference = "CleanRL sac_continuous_action.py" if args.cleanrl_dir and not args.scaling else \
        ("obs Hopper 11-d raw" if args.scaling else None)
    cpu = report.cpu_name()
    threads = "the torch threads of each row" if args.threads_table else f"{args.threads} torch threads per run"
    machine = f"{cpu}, {os.cpu_count()} cores, load average {load_at_start:.1f} at the start, {threads}"
    text = table(results, reference)
    print(f"\n{machine}; {args.steps} learning steps per timing, median of {args.repeats}\n\n{text}")
    os.makedirs(args.output, exist_ok=True)
    name = "threads" if args.threads_table else "scaling" if args.scaling else "throughput"
    out = {"machine": machine, "args": vars(args), "date": time.strftime("%Y-%m-%d"),
           "results": {k: {"sps": v["sps"], "sps_median": statistics.median(v["sps"]), "peak_mib": v["peak_mib"],
                           "command_flags": v["config"]["flags"], "script": v["config"]["script"],
                           "env_id": v["config"]["env_id"]} for k, v in results.items()}}
    rows = io.StringIO()
    w = csv.writer(rows)
    w.writerow(["config", "sps_median", "sps_min", "sps_max", "peak_mib"])
    for k, v in results.items():
        w.writerow([k, statistics.median(v["sps"]), min(v["sps"]), max(v["sps"]), max(v["peak_mib"])])
    for path, content in ((f"{name}.json", json.dumps(out, indent=2)), (f"{name}.md", f"{machine}\n\n{text}\n"),
                          (f"{name}.csv", rows.getvalue())):
        report.atomic_text(os.path.join(args.output, path), content)
    return 0


if __name__ == "__main__":
    sys.exit(main(report.cli(Args)))
