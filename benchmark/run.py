"""Run a benchmark suite: plan -> launch -> report.

    python benchmark/run.py --suite smoke                      # every script, tiny budgets (CI runs it)
    python benchmark/run.py --suite quick                      # does a change help or hurt learning? 1.2-3 h
    python benchmark/run.py --suite paper --dry-run            # Table 1: every command and its cost
    python benchmark/run.py --suite paper --envs Hopper-v4 --methods sac-ofe sac --seeds 1 2
    python benchmark/run.py --suite ablation --launcher ray --ray-address auto
    python benchmark/run.py --suite quick -- --cuda             # flags after -- go to every run

Each run is the command line a person would type, with its own --output-dir under --results-dir and
an --exp-name of its method (sac_ofe, sac, ...). Running a suite again skips the runs whose
evaluations.csv reached their target and resumes the unfinished ones from their checkpoints, so a
killed harness restarted with the same command goes on where it stopped, and a finished suite does
no work. A run that finishes removes its checkpoint.pt (--keep-checkpoints keeps them): the paper
suite's would fill about 160 GiB.
"""

import contextlib
import csv
import glob
import heapq
import importlib
import json
import os
import shlex
import signal
import statistics
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from typing import Literal

import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import launch  # noqa: E402
import report  # noqa: E402
import store  # noqa: E402
import suites  # noqa: E402


@dataclass
class Args:
    suite: Literal[tuple(suites.SUITES)] = "smoke"  # type: ignore[valid-type]
    """the suite to run (benchmark/suites.py)"""
    envs: tuple[str, ...] | None = None
    """tasks to run instead of the suite's (any Gymnasium ids)"""
    methods: tuple[str, ...] | None = None
    """methods of the suite to run (keys of benchmark/suites.py's METHODS; None: all of the suite's)"""
    seeds: tuple[int, ...] | None = None
    """seeds to run (None: 1 to the suite's count)"""
    total_timesteps: int | None = None
    """steps per run instead of the suite's, to scale a suite down"""
    results_dir: str | None = None
    """where the runs and the report go (None: benchmark/results/<suite>)"""
    dry_run: bool = False
    """print the plan (every command, shell-quoted, and the estimated CPU-hours and disk) and run nothing"""
    keep_checkpoints: bool = False
    """keep each finished run's checkpoint.pt (needed only to go on training it with --resume)"""
    overwrite: bool = False
    """run the damaged runs again from nothing (a run that ended, model.pt written, whose evaluations.csv is shorter
    than its model.pt says): without it they are left as they are"""
    workers: int = 0
    """runs side by side on this machine, one torch thread each (0: one per core)"""
    launcher: Literal["local", "ray"] = "local"
    """local processes, or tasks of a Ray cluster (pip install -e '.[ray]')"""
    ray_address: str | None = None
    """the Ray cluster to join (None: a new local Ray instance)"""
    extra: tyro.conf.Suppress[tuple[str, ...]] = ()
    """flags given after `--`, added to every run's command line"""


def fail(message: str):
    raise SystemExit(f"run.py: error: {message}")


def median_speeds(paths, key_of, cpu: str) -> dict:
    """{key_of(path): the median SPS of the run_summary.json files at those paths with that key that ran on this CPU
    model}: a summary, or what key_of reads beside it, that cannot be read is no measurement."""
    speeds = {}
    for path in paths:
        try:
            summary = report.read_json(path)
            sps, same_cpu, key = float(summary["sps"]), summary["cpu"] == cpu, key_of(path)
        except (OSError, ValueError, KeyError, TypeError, IndexError):
            continue  # the table's figure, or another run's, stands
        if same_cpu and sps > 0:
            speeds.setdefault(key, []).append(sps)
    return {key: statistics.median(values) for key, values in speeds.items()}


def measured_sps(results_dir: str, cpu: str) -> dict:
    """{(task, method): the median SPS of its finished runs in the suite's folder that ran on this CPU model}, from
    the run_summary.json each stored run has: a CPU model name can cover machines of several speeds (this
    project's AMD EPYC ran twice as fast on some days), the runs beside are this machine's own."""
    return median_speeds(glob.glob(os.path.join(results_dir, "*", "*", "seed*", "run_summary.json")),
                         lambda path: tuple(os.path.relpath(path, results_dir).split(os.sep)[:2]), cpu)


# Flags that leave the run a command makes as it is, wherever the repository lies (each with the number of words it
# takes after it): the folder it writes, its experiment's name, and how it starts; and what changes its speed or its
# logs but not what it learns (issue 60): torch's thread count (two of `medium`'s runs were resumed on two threads),
# how often it logs losses and saves checkpoints, its Weights and Biases mirror and its films. --cuda, --compile and
# --torch-deterministic stay in a run's identity: other kernels compute its numbers from the first update on.
SPEED_ONLY = {"--threads": 1, "--log-frequency": 1, "--checkpoint-frequency": 1, "--track": 0,
              "--wandb-project-name": 1, "--wandb-entity": 1, "--capture-video": 0}
RUN_NEUTRAL = {"--output-dir": 1, "--exp-name": 1, "--resume": 0, "--overwrite": 0} | SPEED_ONLY
# and those that leave its cost as it is: the seed, and the temperature, fixed or tuned (one scalar's step; on the
# AMD EPYC medium-alpha's Walker2d-v4 SAC with alpha 0.2 made 65.5 SPS, medium's tuned SAC 64.5 and 64.9 beside the
# same load); a thread count is a run's cost, so it is kept in the cost's key
COST_NEUTRAL = {k: v for k, v in RUN_NEUTRAL.items() if k != "--threads"} | {"--seed": 1, "--alpha": 1,
                                                                            "--autotune": 0, "--no-autotune": 0}


def command_key(command, neutral: dict = RUN_NEUTRAL) -> tuple:
    """A command line (interpreter, script, flags) as the script's name and every word but the neutral flags and
    their values, in order (the harness writes a method's flags in one order)."""
    kept, words, i = [os.path.basename(command[1])], list(command[2:]), 0
    while i < len(words):
        skip = neutral.get(words[i])
        if skip is None:
            kept.append(words[i])
        i += 1 + (skip or 0)
    return tuple(kept)


def alike_sps(results_dir: str, cpu: str) -> dict:
    """{command_key with COST_NEUTRAL: the median SPS of the finished runs with that key on this CPU model}, over
    every suite's folder beside the suite's own (benchmark/results/*), each run's command from its run.json: a method
    with another temperature, or a suite with the same runs under another name, has no finished run of its own, and
    the CPU table's figure can be off twice over."""
    def key_of(path):
        return command_key(report.read_json(os.path.join(os.path.dirname(path), "run.json"))["command"], COST_NEUTRAL)
    return median_speeds(glob.glob(os.path.join(os.path.dirname(results_dir), "*", "*", "*", "seed*",
                                                "run_summary.json")), key_of, cpu)


def own_sps(run_dir: str, random_steps: int):
    """An unfinished run's own speed while it learnt: steps per wall-clock second between its first and last
    evaluations past its random phase (wall_time_s counts on across resumes; the pre-training falls before the
    first); None with fewer than two such rows or a file that cannot be read."""
    try:
        with open(os.path.join(run_dir, "evaluations.csv"), newline="") as f:
            rows = [(int(r["global_step"]), float(r["wall_time_s"])) for r in csv.DictReader(f)]
    except (OSError, KeyError, TypeError, ValueError):
        return None
    rows = [row for row in rows if row[0] > random_steps]
    if len(rows) < 2 or rows[-1][0] <= rows[0][0] or rows[-1][1] <= rows[0][1]:
        return None
    return (rows[-1][0] - rows[0][0]) / (rows[-1][1] - rows[0][1])


def results_folder(args: Args) -> str:
    return os.path.abspath(args.results_dir or os.path.join(launch.ROOT, "benchmark", "results", args.suite))


def check_env(env_id: str):
    """Refuse a task Gymnasium does not know, before planning runs of it (importing its module first, as gym.make
    does for 'module:Task-v0')."""
    import gymnasium as gym

    module, _, name = env_id.rpartition(":")
    try:
        if module:
            importlib.import_module(module)
        gym.spec(name)
    except ImportError as e:
        fail(f"cannot import the module of {env_id!r} in --envs: {e}")
    except gym.error.Error as e:
        fail(f"unknown task {env_id!r} in --envs: {e}")


def unique(values) -> tuple:
    """The values in their order, each once."""
    return tuple(dict.fromkeys(values))


def plan(args: Args) -> list:
    """Every run of the (filtered) suite: its command line, directory and target steps."""
    suite = suites.SUITES[args.suite]
    unknown = [m for m in args.methods or () if m not in suites.METHODS]
    if unknown:
        fail(f"unknown method {unknown[0]!r}; the methods are: {', '.join(suites.METHODS)}")
    if args.seeds is not None and any(s < 1 for s in args.seeds):
        fail("--seeds must be positive")
    if args.total_timesteps is not None and args.total_timesteps < 1:
        fail("--total-timesteps must be positive")
    if args.workers < 0:
        fail(f"--workers must not be negative (0: one per core), not {args.workers}")
    results_dir = results_folder(args)
    existing = results_dir
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        fail(f"--results-dir {results_dir}: {existing} is a file")
    # each task, method and seed once, in the order given: `--seeds 1 1` is one run, not two into one directory
    envs, methods = unique(args.envs or suite.envs), unique(args.methods or suite.methods)
    seeds = unique(args.seeds or range(1, suite.seeds + 1))
    for env_id in args.envs or ():
        check_env(env_id)
    steps = args.total_timesteps or suite.total_timesteps
    cpu, runs = report.cpu_name(), []  # the estimate takes this CPU model's measured speeds where it has them
    measured = measured_sps(results_folder(args), cpu)  # and the suite's own finished runs' on it, before those
    alike = alike_sps(results_folder(args), cpu)  # then those of other suites' runs of the same command
    for env_id in envs:
        for key in methods:
            method = suites.METHODS[key]
            for seed in seeds:
                run_dir = os.path.join(results_dir, env_id, key, f"seed{seed}")
                flags = list(method.flags) + list(suites.ENV_FLAGS.get(env_id, ()) if method.task_flags else ())
                depth = suites.OFE_DEPTH.get(env_id.split("-")[0])
                if method.ofe_depth and depth:
                    flags += ["--ofe-layers", str(depth)]
                flags += list(suite.flags) + list(suite.script_flags.get(method.script, ())) + list(args.extra)
                # exp_name per method, as CleanRL names its runs: sac_ofe and sac, not sac_ofe for both
                command = [sys.executable, os.path.join(launch.ROOT, method.script), "--env-id", env_id,
                           "--seed", str(seed), "--exp-name", key.replace("-", "_"),
                           "--total-timesteps", str(steps), "--checkpoint-frequency", str(suite.checkpoint_frequency),
                           "--threads", "1", *flags, "--output-dir", run_dir]
                sps, speed_from = measured.get((env_id, key)), "finished"
                if sps is None:
                    sps, speed_from = alike.get(command_key(command, COST_NEUTRAL)), "alike"
                if sps is None:
                    sps, speed_from = suites.estimated_sps(method, cpu, env_id), "table"
                runs.append({"key": f"{env_id}/{key}/seed{seed}", "env_id": env_id, "method": key,
                             "label": method.label, "algo": method.algo, "role": method.role, "seed": seed,
                             "script": method.script, "steps": steps, "run_dir": run_dir, "command": command,
                             "cost_s": steps / sps, "speed_from": speed_from, "flags": flags,
                             "random_steps": suites.random_steps(method.script, flags)})
    for run in runs:  # a task the scripts refuse as their runs start (tests/test_errors.py) is refused here, once
        kwargs = env_kwargs(run["flags"])
        fault = space_fault(env_spaces(run["env_id"], kwargs))
        if fault:
            given = "in --envs" if run["env_id"] in (args.envs or ()) else f"of the suite {args.suite}"
            fail(f"{run['env_id']} {given} has {fault}" + (f" (--env-kwargs {kwargs})" if kwargs != "{}" else ""))
    # Refused here, not scaled to the budget: the random phase is part of what a suite compares, and a run
    # that is all random phase would only fail, once per run.
    short = [run for run in runs if run["random_steps"] >= run["steps"]]
    if short:
        longest = max(run["random_steps"] for run in short)
        fail(f"--total-timesteps {steps} is not above the random phase (--learning-starts) of {len(short)} of the "
             f"{len(runs)} runs, up to {longest} steps (e.g. {short[0]['key']}): pass a --total-timesteps above "
             f"{longest}, or give every run a shorter one after --, e.g. -- --learning-starts {max(1, steps // 5)}")
    for run in runs:
        flags = run.pop("flags")
        dims = env_dims(run["env_id"], flags)
        run["checkpoint_bytes"] = suites.checkpoint_bytes(run["script"], flags, steps, *dims) \
            if dims and suite.checkpoint_frequency else 0 if dims else None
    return runs


_SPACES = {}


@contextlib.contextmanager
def quiet_mujoco():
    """MuJoCo's own warnings dropped while the plan builds a task for its sizes: MuJoCo 4.1 prints one for
    HalfCheetah's XML (settotalmass deprecated) to stderr and MUJOCO_LOG.TXT; the runs themselves still print it."""
    try:
        import mujoco
    except ImportError:
        yield
        return
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def env_kwargs(flags: list) -> str:
    """The run's --env-kwargs (the last one given, as the scripts' parser keeps it), JSON text."""
    return next((flags[i + 1] for i in range(len(flags) - 1)[::-1] if flags[i] == "--env-kwargs"), "{}")


def env_spaces(env_id: str, kwargs: str):
    """(observation space, action space) of the task made with `kwargs` (JSON), built once per plan; None if it
    fails to build (an unknown id, bad kwargs, a missing dependency: the run itself then reports why)."""
    if (env_id, kwargs) not in _SPACES:
        try:
            import gymnasium as gym

            with warnings.catch_warnings(), quiet_mujoco():
                warnings.simplefilter("ignore")  # v4 tasks' deprecation notes: the runs print their own
                env = gym.make(env_id, **json.loads(kwargs))
            _SPACES[env_id, kwargs] = (env.observation_space, env.action_space)
            env.close()
        except Exception:  # many failures, one answer
            _SPACES[env_id, kwargs] = None
    return _SPACES[env_id, kwargs]


def space_fault(spaces) -> str:
    """Why the scripts refuse a task of these spaces (run_utils.make_env): '' where they take it."""
    import gymnasium as gym

    if spaces is None:
        return ""
    obs, act = spaces
    if not isinstance(act, gym.spaces.Box):
        return f"a {type(act).__name__} action space; the scripts need a continuous (Box) one"
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        kind = f"observations of shape {obs.shape}" if isinstance(obs, gym.spaces.Box) else f"a {type(obs).__name__} " \
            "observation space"
        return f"{kind}; the scripts need flat (1-d) Box observations, not images or structures"
    return ""


def env_dims(env_id: str, flags: list):
    """(observation size, action size) of the task with its --env-kwargs, for the disk estimate; None if it fails
    to build."""
    spaces = env_spaces(env_id, env_kwargs(flags))
    return None if spaces is None else (spaces[0].shape[0], spaces[1].shape[0])


def same_run(command: list, other: list) -> bool:
    """Whether two command lines make the same run wherever the repository lies: the interpreter, the script's
    folder, the run directory, the experiment's name, --resume/--overwrite and the speed-only flags aside."""
    return command_key(command) == command_key(other)


def flag_values(key: tuple) -> dict:
    """{flag: its words} of a command_key, the last of a repeated flag (the scripts' parser keeps the last)."""
    flags, flag = {}, None
    for word in key[1:]:
        if word.startswith("--"):
            flag = word
            flags[flag] = ()
        elif flag is not None:
            flags[flag] += (word,)
    return flags


def changed_text(made_by: list, command: list) -> str:
    """Which flags tell a finished run's command from the suite's: 'made with --gamma 0.9, the suite gives --gamma
    0.99', one clause a flag."""
    made, wanted = command_key(made_by), command_key(command)
    if made[0] != wanted[0]:
        return f"made by {made[0]}, the suite gives {wanted[0]}"
    a, b = flag_values(made), flag_values(wanted)
    said = lambda flag, words: " ".join((flag, *words))
    parts = [f"made with {said(f, a[f])}, the suite gives " + (said(f, b[f]) if f in b else "no " + f)
             for f in a if a[f] != b.get(f)]
    parts += [f"made without {f}, the suite gives {said(f, b[f])}" for f in b if f not in a]
    return "; ".join(parts) or "the same flags in another order"


def running_elsewhere(run_dir: str) -> bool:
    """Whether a training (another harness's, or one by hand) is writing `run_dir` now: it holds a lock on the
    directory (run_utils.hold_run_lock)."""
    try:
        import fcntl
        fd = os.open(run_dir, os.O_RDONLY)
    except (ImportError, OSError):  # not on POSIX, or no directory yet: nobody
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def ended_steps(run_dir: str) -> tuple:
    """(the steps a run that ended says it ran, the file that says so): its model.pt's --total-timesteps, else its
    run_summary.json's steps (a stored run: model.pt is not in git); (None, None) where it has neither (it has not
    ended), (0, the file) where they cannot be read."""
    model, summary = (os.path.join(run_dir, name) for name in ("model.pt", "run_summary.json"))
    if os.path.exists(model):
        try:
            import torch

            return int(torch.load(model, map_location="cpu", weights_only=False)["args"]["total_timesteps"]), "model.pt"
        except Exception:  # a truncated or foreign file fails in many ways; the summary may still say
            pass
    if os.path.exists(summary):
        try:
            return int(report.read_json(summary)["steps"]), "run_summary.json"
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return (0, "model.pt") if os.path.exists(model) else (0, "run_summary.json") if os.path.exists(summary) else \
        (None, None)


def status(run: dict) -> str:
    """running (another process is training it: left alone), finished (its evaluations reached the target and it
    ended: model.pt or run_summary.json), changed (it finished, for a command that the suite no longer gives, in a
    flag that matters: left as it is unless --overwrite), damaged (it ended, and its evaluations.csv stops short of
    the steps its model.pt says: left as it is unless --overwrite), resumable (a checkpoint), or new."""
    if running_elsewhere(run["run_dir"]):
        return "running"
    # The last row comes before model.pt: a run killed between them has not finished. model.pt is not stored in
    # git, run_summary.json is (the harness writes it once the run exits cleanly).
    ended = any(os.path.exists(os.path.join(run["run_dir"], f)) for f in ("model.pt", "run_summary.json"))
    last = report.last_step(run["run_dir"]) or 0
    if last >= run["steps"] and ended:
        try:  # run.json says what made the evaluations (the harness writes it as the run starts)
            made_by = report.read_json(os.path.join(run["run_dir"], "run.json"))["command"]
        except (OSError, ValueError, KeyError, TypeError):
            return "finished"  # a run made before run.json, or by hand: its evaluations are what we have
        return "finished" if same_run(made_by, run["command"]) else "changed"
    if ended:  # its evaluations lost rows after it ended (or its model.pt cannot say): not a run to start again
        said, _ = ended_steps(run["run_dir"])
        if said is not None and (said == 0 or last < said):
            return "damaged"
    return "resumable" if os.path.exists(os.path.join(run["run_dir"], "checkpoint.pt")) else "new"


# The states of finished runs that a plan leaves as they are unless --overwrite
KEPT = ("damaged", "changed")


def lost_text(run: dict, state: str) -> str:
    """What a new run's start throws away: the evaluations of an earlier try whose checkpoint is gone (a machine that
    was replaced keeps only the small files a checkout recovers)."""
    last = report.last_step(run["run_dir"]) if state == "new" else None
    return f" (its evaluations reach step {last:,}, but no checkpoint is left: it starts again from step 0)" if last \
        else ""


def borrowed_run(run: dict, results_dir: str, borrow: tuple):
    """The folder of a finished run of the same command in a suite this one borrows from (a sibling folder of
    results_dir), or None: the same task and seed, under whatever method name."""
    for suite in borrow:
        pattern = os.path.join(os.path.dirname(results_dir), suite, run["env_id"], "*", f"seed{run['seed']}")
        for found in sorted(glob.glob(pattern)):
            if status(run | {"run_dir": found}) == "finished":
                return found
    return None


def changed_note(run: dict, state: str) -> str:
    """For a changed run: '; ' and the flags its command differs in (from its run.json)."""
    if state != "changed":
        return ""
    try:
        return "; " + changed_text(report.read_json(os.path.join(run["run_dir"], "run.json"))["command"],
                                   run["command"])
    except (OSError, ValueError, KeyError, TypeError):
        return ""


def damaged_text(run: dict) -> str:
    said, source = ended_steps(run["run_dir"])
    last = report.last_step(run["run_dir"])
    csv = "has no readable evaluations.csv" if last is None else f"evaluations.csv ends at step {last}"
    return f"{run['key']} {csv}, " + (f"its {source} says {said}" if said else f"and its {source} cannot be read")


def final_command(run: dict, state: str) -> list:
    """The command that runs: resumed from its checkpoint, else started again from nothing."""
    command = list(run["command"])
    if state == "resumable":  # a run begun before runs had a per-method exp_name resumes with the one it began with
        try:
            began = report.read_json(os.path.join(run["run_dir"], "config.json"))["args"]["exp_name"]
            command[command.index("--exp-name") + 1] = began
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return command + (["--resume"] if state == "resumable" else ["--overwrite"])


def remove_checkpoint(run: dict):
    """A finished run's checkpoint serves only to go on training it; it holds up to 3 GiB (SAC on Humanoid)."""
    if status(run) == "finished":  # status() reads evaluations.csv, so the run stays finished without it
        for name in ("checkpoint.pt", "checkpoint.json"):
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(run["run_dir"], name))


def checkpoint_step(run_dir: str):
    """The step a resumable run goes on from: its checkpoint's (checkpoint.json, which the scripts write beside
    checkpoint.pt), else its last evaluation's (about there, up to a checkpoint interval past it); None for neither."""
    try:
        step = report.read_json(os.path.join(run_dir, "checkpoint.json"))["step"]
        if isinstance(step, int) and not isinstance(step, bool) and step >= 0:
            return step
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return report.last_step(run_dir)


def disk_text(runs: list, states: dict, workers: int, keep: bool) -> str:
    """The plan's disk estimate: checkpoints dominate (replay buffers, at their largest once full)."""
    sizes = [run["checkpoint_bytes"] for run in runs]
    known = [b for b in sizes if b is not None]
    resumed = sum(run["checkpoint_bytes"] or 0 for run in runs if states[run["key"]] == "resumable")
    fresh = sorted((run["checkpoint_bytes"] or 0 for run in runs
                    if states[run["key"]] in ("new", "changed", "damaged")), reverse=True)
    peak = sum(known) if keep else resumed + sum(fresh[:workers])
    text = (f"disk: at most {sum(known) / 2**30:.1f} GiB of checkpoints, all kept (--keep-checkpoints)" if keep else
            f"disk: at most {peak / 2**30:.1f} GiB of checkpoints at once, each removed as its run finishes "
            f"({sum(known) / 2**30:.1f} GiB with --keep-checkpoints)")
    unknown = len(sizes) - len(known)
    return text + (f"; {unknown} runs of unknown size" if unknown else "") + \
        " (an estimate: each script's checkpoint with a full replay)"


def atomic_json(path: str, obj):
    report.atomic_text(path, json.dumps(obj, indent=2))


def eta_s(finished: list, running: list, pending: list, workers: int, now: float) -> float:
    """Seconds the suite has left: each run's estimate (cost_s) scaled by how long the finished runs of its kind
    took against theirs (1 before any), the running ones less the time they have had, the pending ones given in
    turn to the first worker free, as the launcher does. A run's kind: whether its estimate is measured (this
    CPU's finished runs, or its own evaluations) or the speed table's; a measured estimate is already this
    machine's pace, so the table's runs running slow must not slow it again. `finished`: (cost_s, seconds,
    measured) of each run that finished; `running`: (cost_s, start time, measured); `pending`: (cost_s,
    measured), in launch order."""
    def pace(measured: bool) -> float:
        took = [(c, s) for c, s, m in finished if m == measured]
        return sum(s for _, s in took) / sum(c for c, _ in took) if took else 1.0

    paces = {True: pace(True), False: pace(False)}
    free = [max(paces[m] * c - (now - t0), 0.0) for c, t0, m in running] + [0.0] * max(workers - len(running), 0)
    heapq.heapify(free)  # when each worker is next free
    for c, m in pending:
        heapq.heappush(free, heapq.heappop(free) + paces[m] * c)
    return max(free, default=0.0)


def estimate(run: dict) -> tuple:
    """A run's entry in the ETA's ledger: its estimate, and whether it is measured on this CPU (not the table's)."""
    return run["cost_s"], run["speed_from"] != "table"


def plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def hms(seconds: float) -> str:
    """H:MM:SS, the hours past 24 as they are (a suite on few cores can take days)."""
    seconds = int(round(seconds))
    return f"{seconds // 3600:02d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def launch_and_summarize(args: Args, runs: list, todo: list, states: dict, workers: int) -> dict:
    """Run what is left to run, write summary.json; returns the failures by run key."""
    for run in todo:
        os.makedirs(run["run_dir"], exist_ok=True)
        run["lost"] = lost_text(run, states[run["key"]])  # said as it starts: by then the run is overwriting them
        run["command"] = final_command(run, states[run["key"]])

    t0, counts = time.time(), {"running": 0, "done": 0, "failed": 0, "skipped": 0}
    busy = "submitted" if args.launcher == "ray" else "running"  # Ray queues what it cannot start yet
    # the ETA's ledger: runs not started, running (since when), finished (estimate against time taken). Ray starts
    # what it has CPUs for and queues the rest, unseen from here: its submitted runs stay pending until they end.
    pending, started, finished = {run["key"]: estimate(run) for run in todo}, {}, []

    def progress(event, run, code=None, seconds=None, peak_mib=None):
        if event == "start":
            # run.json says which command made the evaluations there, so it is written as that command starts: not
            # for a run whose turn never came (a Ctrl-C, a Ray cluster not found), whose evaluations are an older
            # command's (status() once took such a run, its command changed, as finished)
            atomic_json(os.path.join(run["run_dir"], "run.json"), {k: run[k] for k in (
                "env_id", "method", "label", "algo", "role", "seed", "script", "steps", "command")}
                | {"suite": args.suite})
            if args.launcher != "ray":
                cost, measured = pending.pop(run["key"])
                started[run["key"]] = (cost, time.time(), measured)
            counts["running"] += 1
            word = "resume" if "--resume" in run["command"] else "start" + run.get("lost", "")
        elif event == "skip":
            pending.pop(run["key"])
            counts["skipped"] += 1
            word = "skip (another process finished it or is training it)"
        else:  # seconds: the launcher's measure of the run (Ray's from the run's start on its node, not its queue)
            if run["key"] in started:
                cost, _, measured = started.pop(run["key"])
            else:
                cost, measured = pending.pop(run["key"])
            counts["running"] -= 1
            counts["done" if code == 0 else "failed"] += 1
            if code == 0:  # a failed run's time says nothing of how fast the others go
                finished.append((cost, seconds, measured))
                # a resumed run's time is its own (the wall_time_s of its kept steps, over every invocation): the
                # harness saw only this invocation's part of its steps
                store.write_run_summary(run["run_dir"], run["steps"], None if "--resume" in run["command"] else seconds,
                                        peak_mib)
                if not args.keep_checkpoints:
                    remove_checkpoint(run)
            word = "done" if code == 0 else f"FAILED ({code})"
        eta = eta_s(finished, list(started.values()), list(pending.values()), workers, time.time())
        skipped = f" | {counts['skipped']} skipped" if counts["skipped"] else ""
        print(f"[{counts['done']}/{len(todo)} done | {counts['running']} {busy} | {counts['failed']} failed{skipped} | "
              f"ETA {hms(eta)}] {word}: {run['key']}", flush=True)

    if args.launcher == "ray":
        results = launch.run_ray(todo, args.ray_address, progress)
    else:
        # a second harness on the same suite may have finished a run, or be training it, by the time its turn comes
        left = ("finished", "running") + (() if args.overwrite else KEPT)
        results = launch.run_local(todo, workers, progress, lambda run: status(run) not in left)

    failures = {key: {"returncode": code, "log_tail": tail} for key, (code, _, tail, _) in results.items() if code}
    path = os.path.join(results_folder(args), "summary.json")
    # A suite is often run in parts (--methods, --seeds, a restart): the earlier invocations' failures and durations
    # stay, each run's entry replaced by its latest try (a failure run again with success leaves the list).
    earlier = {}
    try:
        with open(path) as f:
            earlier = json.load(f)
    except (OSError, ValueError):  # none yet, or unreadable: start afresh
        pass
    earlier_failures = earlier.get("failures", {}) if isinstance(earlier.get("failures"), dict) else {}
    earlier_durations = earlier.get("durations_s", {}) if isinstance(earlier.get("durations_s"), dict) else {}
    all_failures = {k: v for k, v in earlier_failures.items() if k not in results} | failures
    atomic_json(path, {
        "suite": args.suite, "args": asdict(args), "runs": len(runs), "ran": len(todo), "failed": len(failures),
        "seconds": round(time.time() - t0, 1), "failures": failures, "failures_so_far": all_failures,
        "durations_s": earlier_durations | {key: round(seconds, 1) for key, (_, seconds, *_) in results.items()}})
    return failures


def speed_note(cpu: str) -> str:
    """What the CPU-hours estimate stands on, where this machine is none of those its speeds were measured on."""
    if cpu in suites.EST_SPS:
        return ""
    return (f" at the speed of the {suites.EST_CPU} it was measured on; this machine's {cpu} may differ "
            "several-fold (docs/harness.md)")


def measured_note(todo: list) -> str:
    known = sum(run["speed_from"] == "finished" for run in todo)
    alike = sum(run["speed_from"] == "alike" for run in todo)
    own = sum(run["speed_from"] == "own" for run in todo)
    return ((f"; {known} of them at the speed of the same task and method's finished runs on this CPU" if known else "")
            + (f"; {alike} at the speed of other suites' finished runs of the same command bar the seed and temperature"
               " on this CPU" if alike else "")
            + (f"; {own} resumed at the speed of {'its' if own == 1 else 'their'} own evaluations so far"
               if own else ""))


def main(args: Args) -> int:
    runs = plan(args)
    results_dir = results_folder(args)
    if not args.dry_run:  # before any run starts: a folder that cannot be made is one line, not a traceback
        try:
            os.makedirs(results_dir, exist_ok=True)
        except OSError as e:
            fail(f"cannot create --results-dir {results_dir}: {e.strerror}")
    states = {run["key"]: status(run) for run in runs}
    borrow = suites.SUITES[args.suite].borrow
    for run in runs:  # a run that another suite has finished with the same command is not made twice
        if states[run["key"]] == "new" and borrow:
            run["borrowed"] = borrowed_run(run, results_dir, borrow)
            states[run["key"]] = "borrowed" if run["borrowed"] else "new"
    borrowed = [run for run in runs if states[run["key"]] == "borrowed"]
    # a finished run is replaced only when asked, damaged or made by another command: it may be days of CPU
    left = ("finished", "borrowed", "running") + (() if args.overwrite else KEPT)
    todo = [run for run in runs if states[run["key"]] not in left]
    damaged = [run for run in runs if states[run["key"]] == "damaged" and not args.overwrite]
    changed = [run for run in runs if states[run["key"]] == "changed" and not args.overwrite]
    for run in todo:  # a resumed run has only the steps past its checkpoint left
        if states[run["key"]] == "resumable":
            done = min(checkpoint_step(run["run_dir"]) or 0, run["steps"])
            sps = own_sps(run["run_dir"], run["random_steps"])  # this run's own speed, where it has learnt a while
            if sps:
                run["cost_s"], run["speed_from"] = (run["steps"] - done) / sps, "own"
            else:
                run["cost_s"] *= 1 - done / run["steps"]
    elsewhere = sum(state == "running" for state in states.values())
    hours = sum(run["cost_s"] for run in todo) / 3600
    workers = args.workers or cores()
    if workers > cores():  # one torch thread a run: more runs than cores share them, each slower
        print(f"run.py: warning: --workers {workers} is more than this machine's {plural(cores(), 'core')}: the "
              "runs share them, each runs slower, and the plan's hours (one core a run) are too low", file=sys.stderr,
              flush=True)
    wall = eta_s([], [], list(map(estimate, todo)), workers, 0.0) / 3600  # a run is not split over workers
    print(f"suite {args.suite}: {plural(len(runs), 'run')}, "
          f"{len(runs) - len(todo) - elsewhere - len(damaged) - len(changed)} finished already"
          + (f" ({len(borrowed)} of them in {', '.join(borrow)}, the same commands)" if borrowed else "") + ", "
          + (f"{elsewhere} running in another process (left to it), " if elsewhere else "")
          + (f"{len(damaged)} damaged (left as they are; --overwrite runs them again), " if damaged else "")
          + (f"{len(changed)} changed (finished by another command: left as they are; --overwrite runs them again), "
             if changed else "")
          + f"{len(todo)} to run "
          f"(about {hours:.1f} CPU-hours, {wall:.1f} h on {plural(workers, 'worker')}"
          f"{speed_note(report.cpu_name())}{measured_note(todo)}); "
          f"{disk_text(todo, states, workers, args.keep_checkpoints)}", flush=True)
    if args.dry_run:  # what will run, quoted to paste into a shell
        to_run = {run["key"] for run in todo}
        for run in runs:
            state = states[run["key"]]
            # the state on a comment line of its own: the command's line pastes into a shell whole
            said = f"finished in {os.path.relpath(run['borrowed'], os.path.dirname(results_dir))}" \
                if state == "borrowed" else state
            print(f"# {run['key']}: {said}{lost_text(run, state)}{changed_note(run, state)}")
            print(shlex.join(final_command(run, state) if run["key"] in to_run else run["command"]))
        return 0
    failures = launch_and_summarize(args, runs, todo, states, workers) if todo else {}
    report.report(results_dir, suites.SUITES[args.suite].window, bars=args.suite in ("ablation", "dimensionality"),
                  title=f"Suite {args.suite}", also=tuple(run["borrowed"] for run in borrowed))
    if failures:
        print(f"\n{len(failures)} of {len(todo)} runs failed:", file=sys.stderr)
        for key, failure in failures.items():
            print(f"--- {key} (exit {failure['returncode']}), last lines of its log:\n{failure['log_tail']}",
                  file=sys.stderr)
        return 1
    if damaged:
        print(f"\n{plural(len(damaged), 'damaged run')} left as they are: " + "; ".join(map(damaged_text, damaged))
              + ". Restore their evaluations.csv, or pass --overwrite to run them again from nothing", file=sys.stderr)
    if changed:
        print(f"\n{plural(len(changed), 'changed run')} left as they are: "
              + "; ".join(f"{run['key']} ({changed_note(run, 'changed')[2:]})" for run in changed)
              + ". Pass --overwrite to run them again with the suite's command", file=sys.stderr)
    if damaged or changed:
        return 1
    return 0


def cores() -> int:
    """The cores this process may run on (its affinity, as taskset or a container sets it)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def parse(argv: list) -> Args:
    """The harness's flags, and the flags after `--` for every run (as CleanRL's benchmark.py forwards them)."""
    split = argv.index("--") if "--" in argv else len(argv)
    # An unknown suite in one line, as the scripts refuse an unknown task (tyro would draw a box of choices)
    named = [a[len("--suite="):] for a in argv[:split] if a.startswith("--suite=")]
    named += [argv[i + 1] for i in range(split - 1) if argv[i] == "--suite" and not argv[i + 1].startswith("-")]
    for name in named:
        if name not in suites.SUITES:
            fail(f"unknown suite {name!r}; the suites are: {', '.join(suites.SUITES)}")
    args = report.cli(Args, args=argv[:split],
                      description=__doc__.split("\n\n")[0] + " Flags after `--` are added to every run's command.")
    args.extra = tuple(argv[split + 1:])
    return args


if __name__ == "__main__":
    try:
        parsed = parse(sys.argv[1:])
        import run_utils  # on the path once parsed (report.cli): its SIGTERM handling is the scripts'

        run_utils.stop_on_sigterm()
        sys.exit(main(parsed))
    except KeyboardInterrupt as e:  # Ctrl-C or a SIGTERM: launch.py has stopped the runs; their checkpoints stay
        signum = getattr(e, "signum", signal.SIGINT)  # run_utils.Terminated's is SIGTERM
        said = "terminated" if signum == signal.SIGTERM else "interrupted"
        print(f"run.py: {said}; the finished runs and each stopped run's last checkpoint are kept: the same command "
              "goes on from them", file=sys.stderr)
        sys.exit(128 + signum)  # the shell's status for the signal
    except BrokenPipeError:  # the plan piped into `head`
        report.exit_on_a_closed_pipe()
