"""Helpers shared by the tests: run a script as a person would, read what it wrote."""

import csv
import fcntl
import hashlib
import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

# One torch thread per test process: pytest-xdist runs a worker per core, and a second torch thread in each
# oversubscribes the cores (test_ofenet_copies' few small matmuls took 7.4 s a test with two, 0.08 s with one).
os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

# A few hundred steps: enough to pass through every phase (random actions, pre-training, learning, evaluation). The
# off-policy scripts learn for the last 100 (an update a step is most of a tiny run's time), PPO for two rollouts.
COMMON = ["--total-timesteps", "300", "--ofe-pretrain-steps", "20", "--ofe-batch-size", "64", "--eval-frequency", "150",
          "--eval-episodes", "2", "--checkpoint-frequency", "0", "--threads", "1"]
OFF_POLICY = ["--learning-starts", "200", "--batch-size", "64", "--log-frequency", "50"]
TINY_ARGS = {
    "sac_ofe.py": COMMON + OFF_POLICY,
    "td3_ofe.py": COMMON + OFF_POLICY,
    "ppo_ofe.py": COMMON + ["--learning-starts", "100", "--horizon", "100", "--minibatch-size", "25", "--update-epochs",
                            "2"],
    "ml_sac.py": [a.replace("--ofe-", "--ml-") for a in COMMON] + OFF_POLICY,
}
TINY = TINY_ARGS["sac_ofe.py"]


def tiny_run(script, env_id="Hopper-v4", *flags):
    """A tiny run's command line as the `shared` fixture takes it: test_smoke.py's, which test_evaluate.py,
    test_ppo.py, test_benchmark.py, test_tracking.py and test_reliability.py read too (trained once a session)."""
    return (script, "--env-id", env_id, *TINY_ARGS[script], *flags)

# The fast loop (-m "not slow", pyproject.toml's marker) still runs every script once, at a tiny budget: in these.
FAST_LOOP_RUNS = {
    "sac_ofe.py": "tests/test_smoke.py::test_smoke[sac_ofe.py-Hopper-v4-ofe]",
    "td3_ofe.py": "tests/test_smoke.py::test_smoke[td3_ofe.py-Hopper-v4-ofe]",
    "ppo_ofe.py": "tests/test_smoke.py::test_smoke[ppo_ofe.py-Hopper-v4-ofe]",
    "ml_sac.py": "tests/test_ml_sac.py::test_smoke[Walker2d-v4-third]",
    "arch_search.py": "tests/test_arch_search.py::test_tiny_grid_end_to_end[1]",
}


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Each test starts on one thread, whatever an in-process run before it set (--threads)."""
    import torch
    torch.set_num_threads(1)


def collected_whole(config, path):
    """Whether this session collects the test file at `path` whole: an argument names it, or a folder above it,
    without a node id (`file::test`). A node-id selection leaves the file's other tests out on purpose."""
    path = os.path.abspath(path)
    for arg in config.args:
        if "::" in arg:
            continue
        for base in (str(config.invocation_params.dir), str(config.rootpath)):  # xdist may pass them rootdir-relative
            named = os.path.abspath(os.path.join(base, arg))
            if path == named or path.startswith(named.rstrip(os.sep) + os.sep):
                return True
    return False


@pytest.hookimpl(tryfirst=True)  # before -m and -k deselect: whatever this session selects
def pytest_collection_modifyitems(config, items):
    """Refuse a suite whose fast loop would leave a script out: its test renamed, gone, or marked slow. Checked in
    each file this session collects whole; a node-id selection (`pytest tests/test_smoke.py::test_smoke[...]`, one
    test a developer runs) is what it asks for."""
    collected = {item.nodeid: item for item in items}
    whole = {item.nodeid.split("::")[0] for item in items if collected_whole(config, item.path)}
    for script, nodeid in FAST_LOOP_RUNS.items():
        if nodeid.split("::")[0] in whole and (nodeid not in collected or collected[nodeid].get_closest_marker("slow")):
            raise pytest.UsageError(f"{nodeid} is gone or marked slow: -m 'not slow' would run no {script}")


def load_script(script):
    """Import a top-level script, or benchmark/<tool>.py, as a module (its main() does not run)."""
    folder, name = os.path.split(script[: -len(".py")])
    if folder and os.path.join(ROOT, folder) not in sys.path:  # the harness's tools import each other by name
        sys.path.insert(0, os.path.join(ROOT, folder))
    return importlib.import_module(name)


def ignores(pid, signum):
    """Whether a process ignores a signal (its SigIgn mask in /proc)."""
    with open(f"/proc/{pid}/status") as f:
        mask = next(line.split()[1] for line in f if line.startswith("SigIgn:"))
    return bool(int(mask, 16) >> (signum - 1) & 1)


def limit(seconds: float) -> float:
    """A subprocess's wall-clock limit: long enough that only a hang reaches it. The figures are for an idle 2-core
    machine, several times what a run takes there; a starved one (a test run niced beside two full loads failed 3
    tests at 300 s, issue 60) scales them by its load per core (the 1-minute load average over the cores this
    process may use, at least 1) and by OFENET_TEST_TIMEOUT_SCALE (default 1; e.g. 5 beside long trainings at a
    lower priority): slower, not red."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    load = max(1.0, os.getloadavg()[0] / max(cores, 1))
    return seconds * load * float(os.environ.get("OFENET_TEST_TIMEOUT_SCALE", "1"))


def signal_at(cmd, marker, signum=signal.SIGINT, delay=0.0, timeout=120, env=None, group=True):
    """Start `cmd` as a terminal would and, once a line of its stdout holds `marker` (and `delay` seconds more), send
    `signum` (SIGINT: Ctrl-C; SIGKILL: a kill) to its whole process group (group=False: to it alone). Returns (return
    code, stderr, {pid of each of its children at the signal: whether that child was ignoring SIGINT})."""
    # SIGINT's default disposition, as a terminal leaves it (pytest-xdist's workers ignore it, and a child inherits
    # that); a process group of its own, as a terminal's foreground job
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: (os.setpgrp(), signal.signal(signal.SIGINT, signal.SIG_DFL)))
    for line in proc.stdout:
        if marker in line:
            break
    time.sleep(delay)
    with open(f"/proc/{proc.pid}/task/{proc.pid}/children") as f:
        children = {int(pid): ignores(int(pid), signal.SIGINT) for pid in f.read().split()}
    (os.killpg if group else os.kill)(proc.pid, signum)
    _, err = proc.communicate(timeout=limit(timeout))
    return proc.returncode, err, children


def run_script(script, *args, timeout=300, check=True):
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, os.path.join(ROOT, script), *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=limit(timeout))
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} {' '.join(map(str, args))} exited {proc.returncode}:\n{proc.stderr[-3000:]}")
    return proc


class Shared:
    """What several tests read, made once a session: a tiny run (`run`) or any folder (`folder`), kept under a name
    (its script and flags, the output directory left out) in a cache folder that pytest-xdist's workers share, made
    by the first to ask under a file lock, and handed to each asker as a copy of its own (a test that writes into its
    run, evaluate.json or a resume, changes no other test's)."""

    def __init__(self, tmp_path_factory, xdist_worker):
        self.tmp_path_factory = tmp_path_factory
        base = tmp_path_factory.getbasetemp()
        # each worker's basetemp is popen-gw<n> in the session's folder; without xdist, basetemp is that folder
        self.cache = (base.parent if xdist_worker else base) / "shared"
        self.cache.mkdir(exist_ok=True)

    def key(self, name):
        return hashlib.sha256(json.dumps(name).encode()).hexdigest()[:16]

    def folder(self, name, make):
        """A copy of the folder that make(path) fills, made once a session for this name (a list of strings)."""
        key = self.key(name)
        done = self.cache / key / "done.json"
        with open(self.cache / f"{key}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another worker making it: wait for it
            if not done.exists():
                shutil.rmtree(self.cache / key, ignore_errors=True)  # a maker that failed half-way
                (self.cache / key).mkdir()
                try:
                    result = make(self.cache / key / "run")
                except Exception as e:  # a failure or a time-out: every asker fails the same way, tried once
                    result = {"failed": str(e) if isinstance(e, AssertionError) else f"{type(e).__name__}: {e}"}
                done.write_text(json.dumps({"name": name, **(result or {})}))
        result = json.loads(done.read_text())
        if "failed" in result:
            raise AssertionError(result["failed"])
        copy = self.tmp_path_factory.mktemp("shared") / "run"
        if (self.cache / key / "run").exists():
            shutil.copytree(self.cache / key / "run", copy, symlinks=True)
        return copy, result

    def run(self, script, *args, process=True):
        """(a copy of the output directory, the finished process's returncode, stdout, stderr and made_in) of
        `run_script(script, *args, "--output-dir", <its folder>)`, trained once a session. process=False: the
        script's main() on those flags in this worker, its prints captured (no interpreter to start, no torch to
        import: about 3 s a run), for what a process of its own does not change (a flag's path through the code)."""
        args = list(map(str, args))

        def make(out):
            if not process:
                return run_in_process(script, *args, "--output-dir", out)
            proc = run_script(script, *args, "--output-dir", out)
            return {"returncode": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr}

        name = [script, *args] + ([] if process else ["(in-process)"])
        copy, result = self.folder(name, make)
        # made_in: the --output-dir it trained in (what its own lines name), of which `copy` is a copy
        return copy, SimpleNamespace(**{k: result[k] for k in ("returncode", "stdout", "stderr")},
                                     made_in=str(self.cache / self.key(name) / "run"))


def run_in_process(script, *args):
    """What run_script gives, from the script's main() called here as its __main__ block calls it."""
    import contextlib
    import io
    import warnings

    import run_utils as ru

    m, out, err, args = load_script(script), io.StringIO(), io.StringIO(), list(map(str, args))
    argv, sys.argv = sys.argv, [os.path.join(ROOT, script), *args]  # config.json's "command": the run's, not pytest's
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # as run_script's PYTHONWARNINGS=ignore
            m.main(ru.cli(m.Args, args=args))
    except SystemExit as e:
        said = err.getvalue()[-3000:]
        raise AssertionError(f"{script} {' '.join(args)} exited {e.code}:\n{said}") from None
    finally:
        sys.argv = argv
    return {"returncode": 0, "stdout": out.getvalue(), "stderr": err.getvalue()}


def harness(*args, check=True, timeout=900):
    """benchmark/run.py on these flags, a process of its own: the finished process (check: one that exited 0)."""
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmark", "run.py"), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=limit(timeout),
                          env=dict(os.environ, PYTHONWARNINGS="ignore"))
    if check and proc.returncode != 0:
        raise AssertionError(f"run.py exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return proc


def smoke_suite(shared):
    """(a copy of `benchmark/run.py --suite smoke --workers 2`'s results folder, its stdout): run once a session, for
    tests/test_benchmark.py's end-to-end test and tests/test_store.py's fresh clone."""
    make = lambda results: {"stdout": harness("--suite", "smoke", "--results-dir", results, "--workers", 2).stdout}
    copy, result = shared.folder(["benchmark/run.py --suite smoke --workers 2"], make)
    return copy, result["stdout"]


@pytest.fixture(scope="session")
def shared(request, tmp_path_factory):
    return Shared(tmp_path_factory, xdist_worker=hasattr(request.config, "workerinput"))


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_json(path):
    with open(path) as f:
        return json.load(f)


def replay_last_evaluation(run_dir, act, args):
    """(evaluations.csv's last return_mean, that evaluation replayed with `act` on its seeds), as the CSV writes it."""
    import run_utils as ru

    last = read_csv(os.path.join(run_dir, "evaluations.csv"))[-1]
    seeds = [ru.seed_for(args.seed, 1, int(last["global_step"]), i) for i in range(args.eval_episodes)]
    returns, _ = ru.evaluate(act, [ru.make_env(args.env_id, json.loads(args.env_kwargs)) for _ in seeds], seeds)
    return last["return_mean"], f"{returns.mean():.6g}"


def tensorboard_tags(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir)
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(scope="session")
def random_transitions():
    """6,000 uniformly random HalfCheetah-v4 transitions as float32 tensors (obs, act, next_obs)."""
    import gymnasium as gym
    import numpy as np
    import torch

    env = gym.make("HalfCheetah-v4")
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    rows = []
    for _ in range(6000):
        act = env.action_space.sample()
        next_obs, _, terminated, truncated, _ = env.step(act)
        rows.append((obs, act, next_obs))
        obs = env.reset()[0] if terminated or truncated else next_obs
    return [torch.tensor(np.array(x), dtype=torch.float32) for x in zip(*rows)]
