"""Run a plan's command lines: a local pool of processes, or a Ray cluster for users who outgrow one machine.

Each run writes its output to <run_dir>/log.txt. A run that exits non-zero is reported with the tail of
that log; the others go on. Local runs die with the harness (a killed harness leaves no orphans behind),
and their checkpoints let the next harness resume them.
"""

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def log_tail(path: str, lines: int = 15) -> str:
    try:
        with open(path, errors="replace") as f:
            return "".join(f.readlines()[-lines:])
    except OSError:
        return "(no log)"


def child_env() -> dict:
    # One torch thread per run: runs side by side must not oversubscribe the cores.
    return dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def die_with_parent():
    """In the child, before exec: SIGKILL it when the harness dies (Linux), so no orphan keeps running."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def peak_mib(pid: int, before=None):
    """The larger of `before` and a running child's peak resident memory so far, in MiB: Linux's VmHWM, that of the
    program it runs (rusage's maxrss would count the harness's own memory, which a fork copies before the exec);
    `before` where it cannot be read (another system, a child that has ended)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            now = next((int(line.split()[1]) / 1024 for line in f if line.startswith("VmHWM:")), None)
    except OSError:
        return before
    return before if now is None else max(now, before or 0.0)


def run_local(runs: list, workers: int, progress, still_to_run=lambda run: True) -> dict:
    """Run up to `workers` commands at once; returns {run key: (return code, seconds, log tail, peak memory in MiB
    or None)}. A run for which `still_to_run` is false when its turn comes (another process has finished it or is
    training it) is skipped."""
    pending, running, results, peaks = list(runs), {}, {}, {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                run = pending.pop(0)
                if not still_to_run(run):
                    progress("skip", run)
                    continue
                log = open(os.path.join(run["run_dir"], "log.txt"), "a")
                proc = subprocess.Popen(run["command"], cwd=ROOT, env=child_env(), stdout=log,
                                        stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
                running[proc] = (run, log, time.time())
                progress("start", run)
            time.sleep(0.2)
            for proc in running:  # read while it runs: once it has exited its memory is gone
                peaks[proc] = peak_mib(proc.pid, peaks.get(proc))
            for proc in [p for p in running if p.poll() is not None]:
                run, log, t0 = running.pop(proc)
                log.close()
                code, seconds, peak = proc.returncode, time.time() - t0, peaks.pop(proc, None)
                results[run["key"]] = (code, seconds, log_tail(log.name), peak)
                progress("end", run, code, seconds, peak)
    except KeyboardInterrupt as e:  # Ctrl-C or a SIGTERM (run_utils.Terminated): stop the runs; the same command
        # resumes them from their checkpoints
        stop(list(running), getattr(e, "signum", signal.SIGINT))
        raise
    return results


def stop(procs: list, signum: int = signal.SIGINT, own_line_s: float = 5.0, grace_s: float = 30.0,
         term_s: float = 10.0):
    """Stop the runs after a Ctrl-C (signum SIGINT) or a SIGTERM. A terminal's Ctrl-C reaches them as well (the
    harness's process group), as does a scheduler's SIGTERM to the job's processes, and each ends in its own line of
    what it keeps, which a second signal on its heels would cut: so wait for that first (a script exits within a
    second of it). A run still going after `own_line_s` is taken not to have had it (a signal sent to the harness
    alone) and gets it now; after a Ctrl-C one still going `grace_s` later gets SIGTERM (a background job of a script
    starts with SIGINT ignored; the scripts end in their line on SIGTERM too) and `term_s` after that SIGKILL; after
    a SIGTERM, SIGKILL `grace_s` later."""
    # The harness ignores a second Ctrl-C or SIGTERM while it waits (the runs get it as well, and may end at once
    # with it); only the main thread may touch the handlers, and a handler set from C (None) is left as it is.
    handled = (signal.SIGINT, signal.SIGTERM)
    main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in handled if main and signal.getsignal(s) is not None}
    steps = ((None, own_line_s), (signum, grace_s)) + (((signal.SIGTERM, term_s),) if signum == signal.SIGINT else ())
    try:
        for sent, wait_s in (*steps, (signal.SIGKILL, float("inf"))):
            for proc in procs:
                if sent is not None and proc.poll() is None:
                    proc.send_signal(sent)
            deadline = time.monotonic() + wait_s
            while any(proc.poll() is None for proc in procs) and time.monotonic() < deadline:
                time.sleep(0.1)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def run_ray(runs: list, address: str | None, progress) -> dict:
    """The same commands as Ray tasks of one CPU each; the results folder must be visible to every node."""
    try:
        import ray
    except ImportError:
        raise SystemExit("run.py: error: --launcher ray needs Ray: pip install -e '.[ray]'") from None
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    except ConnectionError as e:  # --ray-address auto (or a node's address) with no cluster there
        raise SystemExit(f"run.py: error: --ray-address {address}: no Ray cluster to connect to "
                         f"({' '.join(str(e).split())[:160]}); start one with `ray start --head` on this machine (and "
                         "`ray start --address <head>:6379` on each other node), or leave out --ray-address to run "
                         "on a Ray instance of this machine alone") from None

    @ray.remote(num_cpus=1)
    def execute(command, run_dir):
        t0 = time.time()
        command = [sys.executable, *command[1:]]  # the worker's own Python: a node's may live elsewhere
        with open(os.path.join(run_dir, "log.txt"), "a") as log:
            proc = subprocess.Popen(command, cwd=ROOT, env=child_env(), stdout=log, stderr=subprocess.STDOUT)
            peak = None
            while proc.poll() is None:
                peak = peak_mib(proc.pid, peak)
                time.sleep(0.2)
        return proc.returncode, time.time() - t0, log_tail(os.path.join(run_dir, "log.txt")), peak

    futures = {}
    for run in runs:
        futures[execute.remote(run["command"], run["run_dir"])] = run
        progress("start", run)
    results = {}
    try:
        while futures:
            done, _ = ray.wait(list(futures), num_returns=1)
            run = futures.pop(done[0])
            try:
                results[run["key"]] = ray.get(done[0])
            except ray.exceptions.RayError as e:  # a lost node or worker: the run is a failure, the rest go on
                results[run["key"]] = (-1, 0.0, f"Ray: {type(e).__name__}: {e}", None)
            progress("end", run, *results[run["key"]][:2], results[run["key"]][3])
    finally:
        ray.shutdown()
    return results
