"""What every training script needs that is not its algorithm: CleanRL's `cleanrl_utils` for this project.

Refusals (`fail`, `one_line_errors`, and `cli`: tyro's parser with its usage errors in one line), the env factory,
seeding, the replay buffer, evaluation with optional video, and `Run`: the run directory with its refusals,
config.json, evaluations.csv, TensorBoard, progress lines and checkpoints. Everything here takes plain values
(dicts, paths, modules, callables; `cli` any dataclass), never a script's `Args` object or `Agent`, and imports no
script, so it reads alone. The algorithms, their networks and the OFENet stay in the scripts.

Contents, one section each, in this order (search for the section's `# ----` line):
- refusals: `fail`, `one_line_errors`, `cli`, `check_numbers`, `check_flags`, `parse_env_kwargs`, SIGTERM handling
- environments: `make_env`, `target_dim_for`, `seed_for`, `env_state` / `set_env_state` (what a checkpoint keeps)
- torch: `seed_torch`, `frozen`, `compiled`, `RawFeatures`, `same_params_widths`, `ReplayBuffer`, `RunningMeans`
- evaluation and video: `evaluate`, `discounted_returns`, `write_video`
- the run directory: `prepare_run_dir`, `EvaluationLog`, the run lock, and `Run` (`Run.start`, `Run.evaluate`,
  `Run.save_checkpoint` / `Run.load_checkpoint`, `Run.finish`)

One module, not a package of five (issue 59): the scripts, evaluate.py and the tests reach every name as `ru.<name>`
and the tests replace some there (`ru.make_env`, `ru.ReplayBuffer`, this module's clock); in a package, a name
replaced on the package would no longer reach the submodule that calls it.
"""

import contextlib
import copy
import csv
import functools
import inspect
import io
import json
import math
import os
import random
import re
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import tyro


# ---------------- refusals: one line, exit status 1 (a usage error: 2, as tyro's) ----------------
class Refusal(SystemExit):
    """Bad input or an unrecoverable fault. Uncaught it exits with status 1 and its message on stderr."""


def fail(message: str):
    raise Refusal(message)


class Terminated(KeyboardInterrupt):
    """A SIGTERM (`kill`, a batch scheduler's time limit, `docker stop`), raised where the program is, as Ctrl-C
    raises KeyboardInterrupt: the same unwinding keeps what a Ctrl-C keeps. `signum` tells the harness's launcher
    which signal to pass on to its runs."""

    signum = signal.SIGTERM


def _terminated(signum, frame):
    raise Terminated


def stopped(e: KeyboardInterrupt) -> tuple[str, int]:
    """How a program stopped by Ctrl-C or a SIGTERM says so, and the shell's status for it (128 + the signal)."""
    signum = getattr(e, "signum", signal.SIGINT)  # Terminated carries SIGTERM's
    return ("terminated" if signum == signal.SIGTERM else "interrupted"), 128 + signum


def stop_on_sigterm():
    """Make a SIGTERM end this program as Ctrl-C does, not at once. Also the one way to stop it gracefully when it
    runs as a background job of a script, which starts with Ctrl-C (SIGINT) ignored. A SIGTERM already ignored or
    handled stays so; only the main thread may set a handler."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminated)


def one_line_errors(main):
    """Decorate a script's main: a refusal anywhere in the run becomes '<script>: error: <message>' (status 1), Ctrl-C
    '<script>: interrupted' with what is kept to go on from (status 130), a SIGTERM the same line with 'terminated'
    (status 143, the shell's for it)."""
    prog = os.path.basename(inspect.getfile(main))

    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        if main.__module__ == "__main__":  # a program of its own (in-process callers keep their handlers)
            stop_on_sigterm()
        try:
            return main(*args, **kwargs)
        except Refusal as e:
            raise SystemExit(f"{prog}: error: {e}") from None
        except KeyboardInterrupt as e:  # Ctrl-C or a SIGTERM: what the run keeps, in one line, and the shell's status
            said, status = stopped(e)
            print(f"{prog}: {said}" + "".join(f"; {kept()}" for _, kept in _held_locks.values()),
                  file=sys.stderr, flush=True)
            if main.__module__ != "__main__":  # called in-process (a test, a notebook): the caller's to handle
                raise
            raise SystemExit(status) from None
        finally:  # the run is over, however it ended: its directory is free (an in-process caller may go on)
            for run_dir in list(_held_locks):
                release_run_lock(run_dir)

    return wrapped


def cli(args_class, config=(tyro.conf.FlagCreatePairsOff,), **tyro_kwargs):
    """Parse the command line into `args_class` with tyro, and print tyro's boxed usage error (a bad choice, a value
    that does not parse, an unknown or missing flag) as one line: '<script>: error: <what tyro says>; see <script>
    --help' (status 2, tyro's). --help and a good command line behave as tyro's. The harness's tools pass their
    own `config`, `args` or `description`."""
    prog, captured = os.path.basename(sys.argv[0]), io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            args = tyro.cli(args_class, config=config, **tyro_kwargs)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(captured.getvalue())
        else:
            print(f"{prog}: error: {usage_error_line(captured.getvalue())}; see {prog} --help", file=sys.stderr)
        raise
    sys.stderr.write(captured.getvalue())  # tyro's warnings, if any
    return args


def usage_error_line(box: str) -> str:
    """tyro's error box (UTF-8 or ASCII) in one line: its first section's text (the box wraps it at the terminal's
    width, always at a space) with the name of each argument it lists (their help is in --help), and the flags it
    suggests under "Perhaps you meant:". Text that is not a box comes back joined."""
    lines = re.sub(r"\x1b\[[0-9;]*m", "", box).splitlines()  # less the colours tyro adds on a terminal
    if any(line.startswith("│") for line in lines):  # a UTF-8 box: "│ text │"
        rows = [line.strip()[1:-1].rstrip() for line in lines if line.startswith("│")]
    elif len(lines) > 2 and set(lines[1].strip()) == {"-"}:  # an ASCII one: " title", a rule, then "  text"
        rows = [line[1:].rstrip() for line in lines[2:]]
    else:
        return " ".join(box.split())
    sections, section = [], []
    for row in rows + ["-"]:  # sections end at a rule
        if row.strip() and set(row.strip()) in ({"─"}, {"-"}):
            sections.append(section)
            section = []
        else:
            section.append(row)

    def parts(section):  # its prose (after the box's 1-space margin) and its arguments' names (indented 4)
        prose = " ".join(row.strip() for row in section if row.strip() and not row.startswith("  "))
        return prose, [row.split()[0].rstrip(",") for row in section if re.match(r" {5}\S", row)]  # "--a, --no-a"

    prose, names = parts(sections[0])
    line = " ".join([prose.rstrip(".")] + [", ".join(names)] * bool(names))
    for section in sections[1:]:
        prose, names = parts(section)
        if prose == "Perhaps you meant:" and names:
            line += f" (perhaps you meant {' or '.join(names)})"
    return line


# Flags that are fractions, and the range where each means something (a predicate that NaN fails too): tau 0 would
# never move the target networks, and a clip of 1 or more would let the ratio's lower clip reach 0.
RATES = {"gamma": ("[0, 1]", lambda x: 0 <= x <= 1), "tau": ("(0, 1]", lambda x: 0 < x <= 1),
         "gae_lambda": ("[0, 1]", lambda x: 0 <= x <= 1), "clip_coef": ("(0, 1)", lambda x: 0 < x < 1)}


SEED_MAX = 2**32 - 1  # numpy's seeds: 0 to 2**32 - 1


def parse_env_kwargs(text: str) -> dict:
    """--env-kwargs as a dict: a JSON object, with finite numbers only (JSON's NaN and Infinity would train on NaN
    rewards) and no render_mode (the scripts choose it: a window of "human" aborts headless machines)."""
    try:
        env_kwargs = json.loads(text)
    except json.JSONDecodeError as e:
        fail(f"--env-kwargs is not valid JSON ({e.msg}): {text!r}")
    if not isinstance(env_kwargs, dict):
        fail(f"--env-kwargs must be a JSON object, not {text!r}")
    if "render_mode" in env_kwargs:
        fail(f"--env-kwargs may not set render_mode ({env_kwargs['render_mode']!r}): the scripts render for videos "
             "themselves (--capture-video)")

    def numbers(value, key):
        if isinstance(value, dict):
            for k, v in value.items():
                yield from numbers(v, k)
        elif isinstance(value, list):
            for v in value:
                yield from numbers(v, key)
        elif isinstance(value, float):
            yield key, value
    for key, value in numbers(env_kwargs, None):
        if not math.isfinite(value):
            fail(f"--env-kwargs holds a non-finite number ({key}: {value}): {text!r}")
    return env_kwargs


def check_numbers(args: dict):
    """Learning rates, --alpha, noise scales, --obs-clip and --seed outside the range where they mean anything (each
    test is one that NaN fails too)."""
    flag = lambda name: "--" + name.replace("_", "-")
    for name, value in args.items():
        if (name.endswith("_lr") or name in ("learning_rate", "alpha")) and not 0 < value < math.inf:
            fail(f"{flag(name)} must be positive and finite, not {value}")
    for name in ("exploration_noise", "policy_noise", "noise_clip", "lambda_m"):
        if name in args and not 0 <= args[name] < math.inf:
            fail(f"{flag(name)} must be a finite number >= 0, not {args[name]}")
    if "obs_clip" in args and not args["obs_clip"] > 0:
        fail(f"--obs-clip must be positive, not {args['obs_clip']}")
    if "seed" in args and not 0 <= args["seed"] <= SEED_MAX:
        fail(f"--seed must lie in [0, 2**32 - 1] (numpy's seeds), not {args['seed']}")


def check_flags(args: dict, positive: tuple, non_negative: tuple = (), random_phase: str | None = None,
                pretrain: tuple | None = None) -> dict:
    """The refusals every script shares, before anything is built; returns the env kwargs. `random_phase` names the
    flag of the random-action steps when the run has such a phase, `pretrain` the flags of the pre-training's updates
    and minibatch (steps, batch) on them."""
    env_kwargs = parse_env_kwargs(args["env_kwargs"])
    flag = lambda name: "--" + name.replace("_", "-")
    ablations = [f for f in ("no_aux", "no_bn", "freeze_ofe") if args.get(f)]
    raw = [f for f in ("no_ofe", "same_params") if args.get(f)]
    if raw and ablations:
        fail(f"{flag(raw[0])} uses no OFENet, so {flag(ablations[0])} means nothing")
    if args.get("no_aux") and args.get("freeze_ofe"):
        fail("--freeze-ofe keeps the OFENet its pre-training gave, and --no-aux has no pre-training")
    for name in positive:
        if args[name] < 1:
            fail(f"{flag(name)} must be positive, not {args[name]}")
    for name in ("seed", "checkpoint_frequency", "threads", *non_negative):
        if args[name] < 0:
            fail(f"{flag(name)} must not be negative, not {args[name]}")
    check_numbers(args)
    # after the sign checks: a size that does not divide is the message for positive sizes only
    if args.get("ofe_block") == "densenet" and args["ofe_units"] % args["ofe_layers"]:
        fail(f"--ofe-units ({args['ofe_units']}) must be divisible by --ofe-layers ({args['ofe_layers']})")
    if args.get("ofe_block") == "resnet" and args["ofe_layers"] % 2:
        fail(f"--ofe-block resnet needs an even --ofe-layers (two per block), not {args['ofe_layers']}")
    for name, (interval, within) in RATES.items():
        if name in args and not within(args[name]):
            fail(f"{flag(name)} must lie in {interval}, not {args[name]}")
    learns_aux = not (raw or args.get("no_aux"))  # the OFENet's minibatches come from the replay too
    # BatchNorm in training mode needs two samples: the auxiliary minibatches, or under --no-aux the critics'
    if "ofe_layers" in args and not (raw or args.get("no_bn")):
        batches = ("ofe_batch_size", "ofe_pretrain_batch_size") if learns_aux else ("batch_size", "minibatch_size")
        for name in batches:
            if name in args and args[name] < 2:
                fail(f"{flag(name)} must be at least 2, not {args[name]}: the OFENet's BatchNorm needs two samples "
                     "a minibatch (or pass --no-bn)")
    for buffer, batch in (("buffer_size", "batch_size"), ("buffer_size", "ofe_batch_size"),
                          ("buffer_size", "ml_batch_size"), ("ofe_buffer_size", "ofe_batch_size")):
        if "ofe" in batch and not learns_aux:
            continue
        if buffer in args and batch in args and args[buffer] < args[batch]:
            fail(f"{flag(buffer)} ({args[buffer]}) must hold at least a minibatch ({flag(batch)} {args[batch]}): "
                 "each minibatch would repeat the few transitions it keeps")
    # BatchNorm's batch statistics over a minibatch drawn from fewer transitions than it holds are those of a few
    # repeated rows: the running variance it keeps would shrink toward 0 over the pre-training. PPO's
    # --learning-starts 0 has no random phase and so pre-trains nothing.
    if pretrain and random_phase and learns_aux:
        steps, batch = pretrain
        if args[steps] and 0 < args[random_phase] < args[batch]:
            fail(f"{flag(random_phase)} ({args[random_phase]}) must be at least a pre-training minibatch "
                 f"({flag(batch)} {args[batch]}): pre-training would fill its minibatches with a few transitions, "
                 f"repeated; raise {flag(random_phase)}, lower {flag(batch)} or pass {flag(steps)} 0")
    if random_phase and args[random_phase] >= args["total_timesteps"]:
        fail(f"{flag(random_phase)} ({args[random_phase]}) must be below --total-timesteps "
             f"({args['total_timesteps']}): the run would act at random and train nothing")
    for name, value in args.items():  # the float flags no range above holds: NaN or inf means nothing in any of them
        if isinstance(value, float) and not math.isfinite(value):
            fail(f"{flag(name)} must be a finite number, not {value}")
    if args["resume"] and args["overwrite"]:
        fail("--resume continues a run and --overwrite replaces it: choose one")
    cores = os.cpu_count() or 1
    if args["threads"] > cores:  # odd, not wrong: another machine may run this command
        print(f"warning: --threads {args['threads']} on {cores} cores: torch threads beyond the cores slow a run down",
              file=sys.stderr, flush=True)
    return env_kwargs


# ---------------- environments ----------------
def check_mujoco_gl():
    """MuJoCo checks MUJOCO_GL when it is first imported and raises a RuntimeError that callers would take for
    something else (a model that does not fit): name the variable and the values that work instead."""
    try:
        import mujoco  # noqa: F401
    except RuntimeError as e:
        if "MUJOCO_GL" not in str(e):
            raise
        fail(f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} is not a MuJoCo rendering backend: set it to egl or "
             "osmesa (headless), glfw (with a display), or unset it")


def make_env(env_id: str, env_kwargs: dict, render: bool = False) -> gym.Env:
    check_mujoco_gl()
    try:
        env = gym.make(env_id, **env_kwargs, **({"render_mode": "rgb_array"} if render else {}))
    except (gym.error.Error, ImportError) as e:  # ImportError: the v2 and v3 tasks, moved to gymnasium-robotics
        fail(f"cannot make {env_id!r}: {e}")
    except (TypeError, ValueError) as e:
        fail(f"bad --env-kwargs for {env_id}: {e}")
    if not isinstance(env.action_space, gym.spaces.Box):
        fail(f"{env_id} has a {type(env.action_space).__name__} action space; this agent needs a continuous (Box) one")
    if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
        fail(f"{env_id} needs a flat Box observation space, not {env.observation_space}")
    probe_env(env, env_id, env_kwargs)
    renderer = getattr(env.unwrapped, "mujoco_renderer", None)
    if render and renderer is not None:  # the task's own tracking camera, where it has one: the agent stays in view
        import mujoco

        track = mujoco.mj_name2id(env.unwrapped.model, mujoco.mjtObj.mjOBJ_CAMERA, "track")
        renderer.camera_id = track if track >= 0 else renderer.camera_id
    return gym.wrappers.RecordEpisodeStatistics(env)


def probe_env(env: gym.Env, env_id: str, env_kwargs: dict):
    """One reset and one step of the action midway between the bounds (no random generator is drawn from): an env
    kwarg of the wrong type (a string for a weight) fails here, before anything is written, not at the run's first
    step. The runs seed their resets, so the probe changes none of their episodes."""
    space = env.action_space
    action = np.clip(np.where(np.isfinite(space.low) & np.isfinite(space.high), (space.low + space.high) / 2, 0),
                     space.low, space.high).astype(space.dtype)
    try:
        env.reset(seed=0)
        obs, reward = env.step(action)[:2]
    except (TypeError, ValueError) as e:
        fail(f"bad --env-kwargs for {env_id}: its first step fails ({type(e).__name__}: {first_line(e)})")
    if not (np.isfinite(obs).all() and math.isfinite(reward)):
        fail(f"{env_id} with --env-kwargs {json.dumps(env_kwargs)} gives a non-finite observation or reward at its "
             "first step")
    env.reset(seed=0)


def first_line(e: BaseException) -> str:
    """An exception's message in one line of at most 200 characters (its type's name where it has no message)."""
    lines = str(e).strip().splitlines()
    return lines[0][:200] if lines else type(e).__name__


def default_target_dim(env: gym.Env) -> int:
    """The observation less its trailing external contact forces, which the reference does not predict."""
    obs_dim, unwrapped = env.observation_space.shape[0], env.unwrapped
    contact = getattr(unwrapped, "observation_structure", {}).get("cfrc_ext", 0)  # v5 tasks describe their layout
    if env.spec.name == "Ant" and env.spec.version == 4 and getattr(unwrapped, "_use_contact_forces", False):
        contact = 84
    if env.spec.name == "Humanoid" and env.spec.version == 4:
        contact = 84
    return obs_dim - contact


def target_dim_for(env: gym.Env, flag_value: int | None) -> int:
    """--ofe-target-dim, or the default; refused outside [1, obs_dim]."""
    obs_dim = env.observation_space.shape[0]
    target_dim = default_target_dim(env) if flag_value is None else flag_value
    if not 1 <= target_dim <= obs_dim:
        fail(f"--ofe-target-dim must lie in [1, {obs_dim}] for {env.spec.id}, not {target_dim}")
    return target_dim


def seed_for(*keys: int) -> int:
    """A seed derived from the run seed and a position (episode, evaluation): resumes need no env state."""
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0])


def env_state(env: gym.Env):
    """What a resumed run needs to finish the episode under way exactly: for MuJoCo tasks the simulator's
    integration state, the task's random generator and the time limit's step count; None elsewhere."""
    import mujoco

    unwrapped, limit = env.unwrapped, env
    while not hasattr(limit, "_elapsed_steps") and hasattr(limit, "env"):
        limit = limit.env
    if not (hasattr(unwrapped, "model") and hasattr(unwrapped, "data")):
        return None
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    physics = np.empty(mujoco.mj_stateSize(unwrapped.model, spec))
    mujoco.mj_getState(unwrapped.model, unwrapped.data, physics, spec)
    return {"physics": physics, "rng": copy.deepcopy(unwrapped.np_random.bit_generator.state),
            "elapsed_steps": getattr(limit, "_elapsed_steps", None)}


def set_env_state(env: gym.Env, state) -> bool:
    import mujoco

    if state is None:
        return False
    env.reset()  # the wrappers' own bookkeeping starts as after a reset; the state below replaces the rest
    unwrapped, limit = env.unwrapped, env
    while not hasattr(limit, "_elapsed_steps") and hasattr(limit, "env"):
        limit = limit.env
    mujoco.mj_setState(unwrapped.model, unwrapped.data, state["physics"], mujoco.mjtState.mjSTATE_INTEGRATION)
    unwrapped.np_random.bit_generator.state = state["rng"]
    if state["elapsed_steps"] is not None:
        limit._elapsed_steps = state["elapsed_steps"]
    return True


# ---------------- torch ----------------
def seed_torch(seed: int, threads: int, deterministic: bool, cuda: bool) -> torch.device:
    """Seed Python, NumPy and torch; set the threads and determinism; return the training device."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    if threads:
        torch.set_num_threads(threads)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    return torch.device("cuda" if cuda and torch.cuda.is_available() else "cpu")


def compiled(fn):
    """torch.compile(fn), or fn itself, with one message, where compilation is unavailable here."""
    import torch._inductor.config

    torch._inductor.config.fallback_random = True  # eager's random numbers: compiled and eager runs agree
    fast = torch.compile(fn)

    def call(*args):
        nonlocal fast
        if fast is not None:
            try:
                return fast(*args)
            except Exception as e:  # no C++ compiler, an unsupported platform: compilation fails before running
                print(f"torch.compile failed ({type(e).__name__}: {str(e).splitlines()[0][:200]}); running eager",
                      file=sys.stderr, flush=True)
                fast = None
        return fn(*args)

    return call


@contextlib.contextmanager
def frozen(*modules: nn.Module):
    """Gradients flow through these modules to their inputs, but their weights get none."""
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class RawFeatures(nn.Module):
    """--no-ofe: z_o = o and z_oa = [o, a], so that the agent's code is the same with and without OFENet."""

    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.dim_z_o, self.dim_z_oa = obs_dim, obs_dim + act_dim

    def encode_obs(self, obs):
        return obs

    def encode_action(self, z_o, act):
        return torch.cat([z_o, act], dim=-1)


def count_params(module: nn.Module) -> int:
    """Parameters plus BatchNorm's running statistics, as the paper's appendix counts them."""
    buffers = sum(b.numel() for name, b in module.named_buffers() if name.endswith(("running_mean", "running_var")))
    return sum(p.numel() for p in module.parameters()) + buffers


def same_params_widths(obs_dim: int, act_dim: int, phi_o_params: int, dim_z_o: int, hidden: tuple) -> tuple:
    """Hidden widths of a raw actor with as many parameters as phi_o plus the OFE actor, at most (401 for Ant's 111-d
    observation and SAC's 256-256), keeping the widths' ratio. Counted as the paper's appendix table counts them:
    the hidden layers and one output layer of act_dim units."""
    def actor_params(in_dim, widths):
        sizes = (in_dim, *widths, act_dim)
        return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))

    budget, first = phi_o_params + actor_params(dim_z_o, hidden), hidden[0]
    scaled = lambda w: tuple(round(w * h / hidden[0]) for h in hidden)
    while actor_params(obs_dim, scaled(first + 1)) <= budget:
        first += 1
    return scaled(first)


class ReplayBuffer:
    """Transitions packed in one preallocated tensor on the training device; indices are drawn there."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, device, flag: str = "--buffer-size"):
        self.capacity, self.size, self.ptr = capacity, 0, 0
        self.splits = (obs_dim, act_dim, 1, obs_dim, 1)  # obs, act, reward, next_obs, terminated
        try:
            self.data = torch.empty(capacity, sum(self.splits), device=device)
        except RuntimeError:  # torch's allocator refuses a buffer that memory cannot hold
            size = capacity * sum(self.splits) * 4 / 2**30
            fail(f"no memory for a replay buffer of {capacity} transitions ({size:.1f} GiB on {device}); lower {flag}")

    def add(self, obs, act, reward, next_obs, terminated):
        row = np.concatenate([obs, act, [reward], next_obs, [float(terminated)]]).astype(np.float32)
        self.data[self.ptr] = torch.from_numpy(row)
        self.ptr, self.size = (self.ptr + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, batch_size: int):
        """obs, act, reward, next_obs, terminated of a uniform minibatch."""
        idx = torch.randint(self.size, (batch_size,), device=self.data.device)
        obs, act, rew, next_obs, term = self.data[idx].split(self.splits, dim=1)
        return obs, act, rew.squeeze(1), next_obs, term.squeeze(1)

    def next_obs(self):
        """Every stored next observation: the auxiliary task's targets."""
        start = sum(self.splits[:3])
        return self.data[: self.size, start:start + self.splits[3]]

    def state_dict(self):
        # a copy: torch.save writes a view's whole storage, so a slice of the preallocated tensor would fill every
        # checkpoint with the empty rows too (an Ant checkpoint of 20k transitions: 290 MB)
        return {"data": self.data[: self.size].to("cpu", copy=True), "ptr": self.ptr}

    def load_state_dict(self, state):
        self.size, self.ptr = len(state["data"]), state["ptr"]
        self.data[: self.size] = state["data"].to(self.data.device)


class RunningMeans:
    """Sums of loss tensors between two reports: adding never waits for the device, pop() does, once."""

    def __init__(self):
        self.sums, self.counts = {}, {}

    def add(self, values: dict):
        for k, v in values.items():
            self.sums[k] = self.sums[k] + v if k in self.sums else v.detach().clone()
            self.counts[k] = self.counts.get(k, 0) + 1

    def pop(self) -> dict:
        means = {k: v.item() / self.counts[k] for k, v in self.sums.items()}
        self.sums, self.counts = {}, {}
        return means

    def state_dict(self):
        return {"sums": {k: v.item() for k, v in self.sums.items()}, "counts": dict(self.counts)}

    def load_state_dict(self, state, device):
        self.sums = {k: torch.tensor(v, device=device) for k, v in state["sums"].items()}
        self.counts = dict(state["counts"])


# ---------------- evaluation and video ----------------
def evaluate(policy, envs: list, seeds: list, videos: dict | None = None, record: list | None = None):
    """Returns and lengths of one episode per env with `policy` (a batch of observations -> a batch of actions),
    all envs stepped together. `videos` maps env indices (envs made with render=True) to the mp4 files to film.
    `record`, a list, receives each episode's transitions as a dict of arrays (obs, act, rew, next_obs, term)."""
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)])
    returns, lengths, running = np.zeros(len(envs)), np.zeros(len(envs), dtype=int), np.ones(len(envs), dtype=bool)
    frames = {i: [envs[i].render()] for i in videos or {}}
    steps = [[] for _ in envs]  # (obs, act, rew, next_obs, term) of each env's episode, when recorded
    while running.any():
        idx = np.flatnonzero(running)
        for i, action in zip(idx, policy(obs[idx])):
            before = obs[i].copy() if record is not None else None
            obs[i], reward, terminated, truncated, _ = envs[i].step(action)
            if record is not None:
                steps[i].append((before, np.asarray(action), reward, obs[i].copy(), terminated))
            returns[i] += reward
            lengths[i] += 1
            running[i] = not (terminated or truncated)
            if i in frames:
                frames[i].append(envs[i].render())
    for i, path in (videos or {}).items():
        write_video(path, frames[i], fps=envs[i].metadata.get("render_fps", 30))
    if record is not None:
        record.extend({k: np.array(v, dtype=np.float32) for k, v in zip(("obs", "act", "rew", "next_obs", "term"),
                                                                        zip(*episode))} for episode in steps)
    return returns, lengths


def discounted_returns(rew: np.ndarray, gamma: float) -> np.ndarray:
    """The discounted return from each step of one episode to its end."""
    out, g = np.zeros(len(rew)), 0.0
    for t in range(len(rew) - 1, -1, -1):
        g = rew[t] + gamma * g
        out[t] = g
    return out


def video_backend() -> str | None:
    """Set MUJOCO_GL for headless rendering when there is no display: EGL, else OSMesa. Returns a reason when
    nothing renders here (one line, for the caller to print), None when filming works."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return "videos need imageio and imageio-ffmpeg: pip install -e '.[video]'"
    candidates = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else \
        (["glfw"] if os.environ.get("DISPLAY") else []) + ["egl", "osmesa"]
    reasons = []
    for backend in candidates:
        # a fresh interpreter per try: MuJoCo binds its GL backend once per process
        code = ("import gymnasium as gym; e = gym.make('InvertedPendulum-v4', render_mode='rgb_array');"
                " e.reset(seed=0); assert e.render().shape[2] == 3")
        proc = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, MUJOCO_GL=backend),
                              capture_output=True, text=True, timeout=120)
        if proc.returncode == 0:
            os.environ["MUJOCO_GL"] = backend
            return None
        reasons.append(f"{backend}: {(proc.stderr.strip().splitlines() or ['failed'])[-1][:120]}")
    return "no MuJoCo rendering backend works here (" + "; ".join(reasons) + ")"


def write_video(path: str, frames: list, fps: int):
    import imageio

    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}.mp4"  # a killed run leaves no half-written video under the real name
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for frame in frames:
            writer.append_data(frame)
    os.replace(tmp, path)


# ---------------- the run directory ----------------
PROGRESS_S = 30.0  # the longest a run goes without a line of progress
RESULT_FILES = ("config.json", "evaluations.csv", "checkpoint.pt", "checkpoint.json", "model.pt")
# what else describes a run's model, and goes with it on --overwrite: evaluate.py's check, the harness's summary, films
ABOUT_RESULTS = ("evaluate.json", "run_summary.json", "videos")
CSV_FIELDS = ("global_step", "return_mean", "return_std", "length_mean", "aux_loss", "sps", "wall_time_s")
# Arguments that may change when a run is resumed; every other one must match the checkpoint's.
RESUMABLE_ARGS = ("total_timesteps", "output_dir", "resume", "overwrite", "cuda", "threads", "track",
                  "eval_frequency", "log_frequency", "checkpoint_frequency", "capture_video", "exp_name")


def changed_settings(args: dict, saved: dict) -> list:
    """The arguments a resume changes from its checkpoint's that it may not change."""
    return [k for k, v in args.items() if k not in RESUMABLE_ARGS and saved.get(k) != v]


def atomic_write(path: str, write):
    """Write to a temporary file, fsync, rename: a kill leaves the old file or the new one, never half of one."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # a writer that fails leaves no temporary file behind either
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def append_csv_row(path: str, fields: tuple, row: dict):
    """Append one row to a CSV file, fsynced; a new or empty file gets the header first. A last line that a kill
    cut short (no trailing newline) is cut off first: appended to, it would glue two rows into one bad row."""
    with open(path, "a+b") as f:  # every write goes to the end; truncate() still works
        f.seek(0)
        text = f.read()
        kept = text if text.endswith(b"\n") else text[: text.rfind(b"\n") + 1]
        if len(kept) < len(text):
            f.truncate(len(kept))
        line = ",".join(f"{row[k]:.6g}" if isinstance(row[k], float) else str(row[k]) for k in fields) + "\n"
        f.write(("" if kept else ",".join(fields) + "\n").encode() + line.encode())
        f.flush()
        os.fsync(f.fileno())


class EvaluationLog:
    """evaluations.csv, one row per evaluation, flushed as it is written; on resume, rows past the checkpoint go,
    and so does a row that a kill cut short."""

    def __init__(self, path: str, keep_until: int | None = None):
        self.path = path
        rows = []
        if keep_until is not None and os.path.exists(path):
            with open(path, newline="") as f:
                # a row with fields missing (or extra) is one a kill cut short
                rows = [r for r in csv.DictReader(f) if None not in r and None not in r.values()
                        and r["global_step"].isdigit() and int(r["global_step"]) <= keep_until]

        def write(f):
            f.write((",".join(CSV_FIELDS) + "\n").encode())
            for r in rows:
                f.write((",".join(r[k] for k in CSV_FIELDS) + "\n").encode())
        atomic_write(path, write)

    def append(self, row: dict):
        append_csv_row(self.path, CSV_FIELDS, row)


# run directory -> (an open descriptor of it, locked for the life of this process's training; what Ctrl-C leaves in it,
# as a line: a function, said when it comes)
_held_locks = {}


def kept_checkpoint(run_dir: str, then: str = "") -> str:
    """What a training that stops early leaves to go on from (`then`: what to do with it)."""
    path = os.path.join(run_dir, "checkpoint.pt")
    return f"the last good checkpoint is kept in {path}{then}" if os.path.exists(path) else "no checkpoint was written"


def hold_run_lock(run_dir: str, kept=None):
    """Refuse a second training into a directory that one is writing (two harness invocations of one suite, or a
    hand run beside a suite): an advisory lock on the directory itself (no file in it), which the OS drops when
    its process ends, however it ends; benchmark/run.py looks at the same lock. `kept()` says what an interrupt
    leaves there to go on from (by default a training's checkpoint, which --resume continues)."""
    try:
        import fcntl
    except ImportError:  # not on POSIX: no lock
        return
    key = os.path.realpath(run_dir)
    if key in _held_locks:  # this process's own earlier run into the same directory (tests run scripts in-process)
        return
    fd = os.open(run_dir, os.O_RDONLY)
    for _ in range(10):  # a harness's look at the lock holds it for an instant: try again for a second
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except OSError:
            time.sleep(0.1)
    else:
        os.close(fd)
        fail(f"{run_dir} is being written by another training: let it finish, or choose another --output-dir")
    _held_locks[key] = fd, kept or functools.partial(kept_checkpoint, run_dir, ": --resume goes on from it")


def release_run_lock(run_dir: str):
    fd, _ = _held_locks.pop(os.path.realpath(run_dir), (None, None))
    if fd is not None:
        os.close(fd)  # closing it drops the lock


def prepare_run_dir(args: dict, needed_bytes: int, buffer_flag: str) -> str:
    """Check the run directory (results of another run, free disk) before anything in it is replaced."""
    name = args["exp_name"]  # a part of the run directory's name: "../../x" would put the run outside runs/
    if any(sep and sep in name for sep in ("/", os.sep, os.altsep)):
        fail(f"--exp-name must be a name, not a path: {name!r}; the run goes to runs/{{env_id}}__{{exp_name}}__"
             "{seed}__{time} (--output-dir chooses the directory itself)")
    run_dir = args["output_dir"] or f"runs/{args['env_id']}__{args['exp_name']}__{args['seed']}__{int(time.time())}"
    existing = os.path.abspath(run_dir)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        fail(f"cannot create the output directory {run_dir}: {existing} is a file")
    free = shutil.disk_usage(existing).free
    if free < needed_bytes:
        fail(f"{run_dir} has {free / 2**30:.1f} GiB free, less than a checkpoint needs ({needed_bytes / 2**30:.1f} GiB)"
             f"; free space, lower {buffer_flag}, or pass --checkpoint-frequency 0")
    if args["resume"]:
        if not args["output_dir"]:
            fail("--resume needs the --output-dir of the run to continue")
        if not os.path.isfile(os.path.join(run_dir, "checkpoint.pt")):
            if os.path.isfile(os.path.join(run_dir, "model.pt")):  # a finished run removes its checkpoint
                fail(f"the run in {run_dir} has finished (model.pt): nothing to resume; --overwrite replaces it")
            fail(f"no checkpoint to resume in {run_dir} (is --checkpoint-frequency 0, or did the run end early?)")
    elif any(os.path.exists(os.path.join(run_dir, f)) for f in RESULT_FILES):
        if not args["overwrite"] and not failed_start(run_dir):
            fail(f"{run_dir} holds another run's results: pass --resume to continue it or --overwrite to replace it")
    try:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, ".write-test"), "w"):
            pass
        os.remove(os.path.join(run_dir, ".write-test"))
    except OSError as e:
        fail(f"cannot write to the output directory {run_dir}: {e.strerror}")
    hold_run_lock(run_dir)  # before Run.start replaces anything of an earlier run
    if not args["resume"] and failed_start(run_dir):  # a start that failed left its stubs: they go, as nothing else
        for name in os.listdir(run_dir):
            if name in ("config.json", "evaluations.csv") or name.startswith("events.out.tfevents"):
                os.remove(os.path.join(run_dir, name))
    return run_dir


EVENT_FILE = re.compile(r"events\.out\.tfevents\.(\d+)\.")


def open_tensorboard(run_dir: str, purge_step: int | None):
    """A SummaryWriter for `run_dir`; a resume's (`purge_step`: the checkpoint's step + 1) hides what the killed run
    logged after its checkpoint, so TensorBoard continues from it."""
    from torch.utils.tensorboard import SummaryWriter

    # TensorBoard reads a run's event files in name order, and a name begins with the second its file was opened,
    # then the host and the pid: a resume opened in the killed run's second could sort before that run's file, and
    # its purge would come before the values it must hide. So a resume opens its file in a later second (waiting
    # at most 3 s: a file dated further ahead came from another clock, and no wait here would help).
    if purge_step is not None:
        latest = max((int(m.group(1)) for m in map(EVENT_FILE.match, os.listdir(run_dir)) if m), default=-1)
        give_up = time.time() + 3
        while int(time.time()) <= latest and time.time() < give_up:
            time.sleep(0.05)
    return SummaryWriter(run_dir, purge_step=purge_step)


def failed_start(run_dir: str) -> bool:
    """Whether `run_dir` holds only what a start that failed before the run's first step left (config.json, an
    evaluations.csv of no row, TensorBoard files of no value): nothing a rerun of the corrected command would lose."""
    names = os.listdir(run_dir) if os.path.isdir(run_dir) else []
    if "checkpoint.pt" in names or "model.pt" in names or "config.json" not in names:
        return False
    if "evaluations.csv" in names:
        with open(os.path.join(run_dir, "evaluations.csv"), "rb") as f:
            if len(f.read().splitlines()) > 1:
                return False
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    for name in names:
        if name.startswith("events.out.tfevents"):
            try:
                if any(event.HasField("summary") for event in EventFileLoader(os.path.join(run_dir, name)).Load()):
                    return False
            except Exception:  # a file it cannot read is kept, and so is the run
                return False
    return True


def versions() -> dict:
    import mujoco

    return {"python": sys.version.split()[0], "torch": str(torch.__version__), "gymnasium": gym.__version__,
            "mujoco": mujoco.__version__, "numpy": np.__version__}


def git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=os.path.dirname(os.path.abspath(__file__)),
                              capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def check_finite(step: int, losses: dict, state_dicts: dict, kept: str):
    """Refuse to write a checkpoint or model.pt that holds NaN or infinite values: the first non-finite loss (a mean
    or a sum since the last log), else the first module's first non-finite weight, with the step."""
    for name, value in losses.items():
        if not math.isfinite(float(value)):
            fail(f"non-finite {name} ({float(value)}) by step {step}; {kept}")
    for module, weights in state_dicts.items():
        for name, w in weights.items():
            if isinstance(w, torch.Tensor) and w.is_floating_point() and not torch.isfinite(w).all():
                fail(f"non-finite {module} weights ({name}) at step {step}; {kept}")


class Run:
    """One run's directory and everything written to it, from the arguments as a dict (dataclasses.asdict):
    refusals before anything is replaced, config.json, evaluations.csv, TensorBoard, wandb, progress lines,
    checkpoints (with every random generator's state) and model.pt."""

    def __init__(self, args: dict, checkpoint_bytes: int, buffer_flag: str = "--buffer-size"):
        self.args = args
        if args["track"]:  # refused before anything is written, so the same command works once wandb is there
            try:
                import wandb  # noqa: F401
            except ImportError:
                fail("--track needs the wandb package: pip install wandb")
        self.video_off = video_backend() if args.get("capture_video") else None
        self.dir = prepare_run_dir(args, checkpoint_bytes if args["checkpoint_frequency"] else 0, buffer_flag)
        self.checkpoint_path = os.path.join(self.dir, "checkpoint.pt")
        self.wall_time, freq = 0.0, args["checkpoint_frequency"]
        self.next_checkpoint = freq or None

    def load_checkpoint(self) -> dict:
        """The checkpoint's state, refused if unreadable or made with other settings; restores the random generators."""
        try:
            state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=False)  # ours: it holds RNGs
            saved = state["args"]
        except Exception as e:  # a truncated or foreign file fails in many ways
            fail(f"cannot read the checkpoint {self.checkpoint_path} ({type(e).__name__}: {e}); start again with "
                 "--overwrite")
        changed = changed_settings(self.args, saved)
        if changed:
            flags = ", ".join("--" + k.replace("_", "-") for k in changed)
            fail(f"--resume with other settings than the checkpoint's: {flags}")
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        if rng["cuda"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])
        self.wall_time, freq = state["wall_time"], self.args["checkpoint_frequency"]
        self.next_checkpoint = (state["step"] // freq + 1) * freq if freq else None
        return state

    def start(self, step: int, config: dict | None, description: str, learning_starts: int = 0):
        """Open the logs at `step` (0, or the checkpoint's); a new run writes config.json (with the run's own facts)."""
        resumed = self.args["resume"]
        if self.args["track"]:  # first: a wandb that fails to start leaves no result file to block the rerun
            self.start_wandb(resumed)
        if self.args["overwrite"]:  # only now, after every refusal and wandb's start: a failed start loses nothing
            for name in os.listdir(self.dir):
                old_id = name == "wandb_id.txt" and not self.args["track"]  # --track has just written the new one
                if name in RESULT_FILES + ABOUT_RESULTS or name.startswith("events.out.tfevents") or old_id:
                    path = os.path.join(self.dir, name)
                    shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)  # videos/ is a folder
        if config is not None:
            text = json.dumps({"args": self.args, "command": sys.argv, "git_commit": git_commit(), **config,
                               "versions": versions()}, indent=2)
            atomic_write(os.path.join(self.dir, "config.json"), lambda f: f.write(text.encode()))
        self.writer = open_tensorboard(self.dir, step + 1 if resumed else None)
        self.evaluations = EvaluationLog(os.path.join(self.dir, "evaluations.csv"), step if resumed else None)
        if self.video_off:
            print(f"--capture-video: {self.video_off}; training goes on without video", file=sys.stderr, flush=True)
        print(f"{self.dir}: {self.args['env_id']}, {description}", flush=True)
        if resumed:
            print(f"resuming from step {step} (the checkpoint's) to {self.args['total_timesteps']}", flush=True)
        self.learning_starts = learning_starts
        self.t_start, self.t_interval, self.step_interval = time.time() - self.wall_time, time.time(), step
        self.t_line, self.step_line = time.time(), step  # the last progress line, for heartbeat()

    def start_wandb(self, resumed: bool):
        """wandb.init with an id of our own (wandb.util.generate_id is gone from wandb 0.31), kept in wandb_id.txt
        once wandb has started, so that a resumed run continues the same wandb run."""
        import wandb

        id_path = os.path.join(self.dir, "wandb_id.txt")
        if resumed and os.path.exists(id_path):
            with open(id_path) as f:
                run_id = f.read().strip()
        else:  # 8 characters from [0-9a-f], as wandb's own ids are 8 from [0-9a-z]
            run_id = secrets.token_hex(4)
        try:
            wandb.init(project=self.args["wandb_project_name"], entity=self.args["wandb_entity"], id=run_id,
                       resume="allow", sync_tensorboard=True, config=self.args, name=os.path.basename(self.dir),
                       dir=self.dir)
        except Exception as e:  # no login, no network, a bad WANDB_MODE: wandb fails in many ways
            fail(f"--track: wandb did not start ({type(e).__name__}: {' '.join(str(e).split())[:200]}); no result "
                 "was written, so the same command runs again once wandb works, or without --track")
        atomic_write(id_path, lambda f: f.write(run_id.encode()))

    def kept(self) -> str:
        """What a run that stops on a numerical fault leaves to resume from."""
        return kept_checkpoint(self.dir)

    def log(self, step: int, means: dict, where: str):
        """Losses to TensorBoard; a non-finite one ends the run, keeping the last good checkpoint."""
        bad = [k for k, v in means.items() if not math.isfinite(v)]
        if bad:
            fail(f"non-finite {', '.join(bad)} {where}; {self.kept()}")
        for k, v in means.items():
            self.writer.add_scalar(f"losses/{k}", v, step)

    def log_episode(self, step: int, episodic_return: float, length: int):
        self.writer.add_scalar("charts/episodic_return", episodic_return, step)
        self.writer.add_scalar("charts/episodic_length", length, step)

    def pretrain(self, step: int, updates: int, update, name: str = "the OFENet", loss: str = "aux") -> list:
        """`updates` calls of `update()` (each returns its loss tensor) at `step`, with a progress line every tenth
        of them or every PROGRESS_S seconds, whichever comes first: 10,000 updates take minutes on a busy CPU."""
        t0 = last = time.time()
        tenth, losses = max(1, updates // 10), []
        for i in range(1, updates + 1):
            losses.append(update())
            now = time.time()
            if i < updates and (i % tenth == 0 or now - last >= PROGRESS_S):
                eta = (updates - i) * (now - t0) / i
                print(f"pre-training {name}: {i}/{updates} updates, {loss} loss {losses[-1].item():.4g} | "
                      f"{now - t0:.0f} s, ETA {eta:.0f} s", flush=True)
                last = now
        self.log_pretraining(step, losses, time.time() - t0, name, loss)
        self.t_line, self.step_line = time.time(), step  # the heartbeat's SPS leaves the pre-training out
        return losses

    def log_pretraining(self, step: int, losses: list, seconds: float, name: str = "the OFENet", loss: str = "aux"):
        if losses:
            self.writer.add_scalar("losses/aux_loss", losses[-1].item(), step)
            print(f"pre-trained {name}: {len(losses)} updates, {loss} loss {losses[0].item():.4g} -> "
                  f"{losses[-1].item():.4g} in {seconds:.0f} s", flush=True)

    def heartbeat(self, step: int):
        """A progress line when none was printed for PROGRESS_S seconds (evaluations may be far apart): call it every
        step; it reads the clock and nothing else."""
        now = time.time()
        if now - self.t_line < PROGRESS_S:
            return
        sps = (step - self.step_line) / (now - self.t_line)
        eta = time.strftime("%H:%M:%S", time.gmtime((self.args["total_timesteps"] - step) / max(sps, 1e-9)))
        print(f"step {step}/{self.args['total_timesteps']} | {sps:.0f} SPS | ETA {eta}", flush=True)
        self.t_line, self.step_line = now, step

    def eval_seeds(self, step: int, episodes: int) -> list:
        """The seeds of the evaluation at `step`: evaluate.py --check replays them."""
        return [seed_for(self.args["seed"], 1, step, i) for i in range(episodes)]

    def evaluate(self, step: int, policy, envs: list, aux_loss="", aux_target=None, aux_name: str = "aux loss",
                 diagnose=None):
        """Score `policy` on one seeded episode per env, write the row and the progress line. The SPS is the
        training's alone; `aux_target`, when given, computes the variance of the auxiliary task's target;
        `diagnose`, when given, maps the evaluation's episodes (evaluate()'s `record`) to scalars for TensorBoard's
        diagnostics/ (transitions no update has seen)."""
        now = time.time()
        sps = (step - self.step_interval) / (now - self.t_interval)
        film = self.args.get("capture_video") and not self.video_off
        videos = {0: os.path.join(self.dir, "videos", f"step{step}.mp4")} if film else None
        episodes = [] if diagnose else None
        returns, lengths = evaluate(policy, envs, self.eval_seeds(step, len(envs)), videos, episodes)
        for k, v in (diagnose(episodes) if diagnose else {}).items():
            self.writer.add_scalar(f"diagnostics/{k}", v, step)
        row = {"global_step": step, "return_mean": float(returns.mean()), "return_std": float(returns.std()),
               "length_mean": float(lengths.mean()), "aux_loss": aux_loss, "sps": sps,
               "wall_time_s": time.time() - self.t_start}
        self.evaluations.append(row)
        self.writer.add_scalar("charts/step_score", row["return_mean"], step)
        self.writer.add_scalar("charts/SPS", sps, step)
        aux_text = ""
        if aux_loss != "":  # a working OFENet explains most of its target's variance
            aux_text = f" | {aux_name} {aux_loss:.4g}"
            if aux_target is not None:
                target_var = aux_target()
                self.writer.add_scalar("losses/aux_target_var", target_var, step)
                aux_text += f" (target variance {target_var:.4g})"
        self.writer.flush()  # TensorBoard holds what evaluations.csv does before the line says so
        # The random phase runs far faster than learning: its speed says nothing of the time left.
        if step >= self.args["total_timesteps"]:  # the last line: nothing is left, whatever phase the interval held
            eta = "00:00:00"
        elif self.step_interval >= self.learning_starts:
            eta = time.strftime("%H:%M:%S", time.gmtime((self.args["total_timesteps"] - step) / max(sps, 1e-9)))
        else:
            eta = "once learning has run for a while"
        print(f"step {step}/{self.args['total_timesteps']} | {sps:.0f} SPS | step score {row['return_mean']:.1f}"
              f"{aux_text} | ETA {eta}", flush=True)
        self.t_interval, self.step_interval = time.time(), step
        self.t_line, self.step_line = self.t_interval, step

    def checkpoint_due(self, step: int) -> bool:
        """Whether a checkpoint falls at `step` (the first boundary after every --checkpoint-frequency steps)."""
        return self.next_checkpoint is not None and self.next_checkpoint <= step < self.args["total_timesteps"]

    def save_checkpoint(self, step: int, modules: dict, state: dict):
        """The whole training state (`state`, with its losses and `modules`' weights checked finite) and every
        generator's."""
        losses = {k: v for key in ("log_means", "eval_means") for k, v in state.get(key, {}).get("sums", {}).items()}
        check_finite(step, losses, {name: m.state_dict() for name, m in modules.items()}, self.kept())
        self.writer.flush()  # what was logged up to the checkpoint is on disk before the checkpoint claims its step
        rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
               "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}
        full = {"args": self.args, **state, "rng": rng, "step": step, "wall_time": time.time() - self.t_start}
        atomic_write(self.checkpoint_path, lambda f: torch.save(full, f))
        # its step, small, for benchmark/run.py's plan of what is left (after the checkpoint: never ahead of it)
        step_text = json.dumps({"step": step}).encode()
        atomic_write(os.path.join(self.dir, "checkpoint.json"), lambda f: f.write(step_text))
        freq = self.args["checkpoint_frequency"]
        self.next_checkpoint = (step // freq + 1) * freq

    def finish(self, model: dict, envs: list, step: int | None = None, losses: dict | None = None):
        """model.pt (the networks' weights and what evaluate.py needs to rebuild them), then close everything. The
        losses since the last log (`losses`) and every weight are checked finite first, at `step` (the last)."""
        check_finite(self.args["total_timesteps"] if step is None else step, losses or {},
                     {k: v for k, v in model.items() if isinstance(v, dict)}, self.kept())
        model = {"args": self.args, "versions": versions(), **model}
        atomic_write(os.path.join(self.dir, "model.pt"), lambda f: torch.save(model, f))
        self.writer.close()
        if self.args["track"]:  # after the writer: the last TensorBoard events are synced first
            import wandb

            wandb.finish()
        for env in envs:
            env.close()
        release_run_lock(self.dir)
        model_path = os.path.join(self.dir, "model.pt")
        print(f"done: {model_path}; score it again with: python evaluate.py {shlex.quote(self.dir)}", flush=True)
        return self.dir
