"""Choose the OFENet architecture by its auxiliary score (Ota et al., ICML 2020, sections 4.3 and 5.1).

Transitions from uniformly random actions are split into a training and a test set (collected once
per task and cached). Each candidate OFENet learns the auxiliary task on the training set while the
replay grows (update N samples from the first N transitions), and scores its test-set loss; the
auxiliary score is the mean over seeds, and the lowest wins. No RL agent is trained. The paper's
grid is 60 architectures: MLP of 1-4 layers, ResNet and DenseNet of 2-8, times five activations.

    python arch_search.py --env-id Walker2d-v4                            # the paper's search
    python arch_search.py --env-id Hopper-v4 --blocks densenet --updates 5000 --seeds 2 --workers 2
    python sac_ofe.py $(python -c "import json; print(*json.load(open('runs/arch_search/best.json'))['flags'])")
"""

import contextlib
import csv
import hashlib
import json
import multiprocessing
import os
import signal
import sys
import time
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro

import run_utils as ru

PAPER_LAYERS = {"mlp": (1, 2, 3, 4), "resnet": (2, 4, 6, 8), "densenet": (2, 4, 6, 8)}
ACTIVATION_NAMES = ("relu", "tanh", "leaky_relu", "swish", "selu")


@dataclass
class Args:
    # Data
    env_id: str = "Walker2d-v4"
    """Gymnasium id of the task (the paper's comparison used Walker2d)"""
    env_kwargs: str = "{}"
    """keyword arguments for gym.make, as a JSON object"""
    seed: int = 1
    """seed of the random-action transitions (and of their split)"""
    train_transitions: int = 100_000
    """transitions of the training set"""
    test_transitions: int = 20_000
    """transitions of the test set"""
    cache_dir: str = ".cache/transitions"
    """where collected transitions are kept, keyed by task, kwargs, counts and seed"""

    # The grid
    blocks: tuple[Literal["mlp", "resnet", "densenet"], ...] = ("mlp", "resnet", "densenet")
    """connectivities to compare"""
    layers: tuple[int, ...] | None = None
    """layer counts to compare (None: the paper's, MLP 1-4 and ResNet/DenseNet 2, 4, 6, 8)"""
    activations: tuple[Literal["relu", "tanh", "leaky_relu", "swish", "selu"], ...] = ACTIVATION_NAMES
    """activations to compare"""
    ofe_units: int = 240
    """units each branch adds to its input, the same for every architecture"""
    no_bn: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = False
    """compare OFENets without BatchNorm"""

    # Training of each architecture
    updates: int = 100_000
    """auxiliary updates per architecture and seed"""
    batch_size: int = 256
    """minibatch size"""
    learning_rate: float = 3e-4
    """Adam learning rate"""
    seeds: int = 5
    """training seeds per architecture; the auxiliary score is their mean test loss"""

    # Execution and output
    workers: int = 1
    """architectures trained side by side, each in its own process"""
    threads: int = 1
    """torch threads of each worker"""
    output_dir: str = "runs/arch_search"
    """where scores.csv, ranking.csv, ranking.md, best.json and scores.png go"""
    overwrite: bool = False
    """discard the scores of an earlier search with other settings in --output-dir"""


# ======== OFENet: shared by every script, kept identical by tests/test_ofenet_copies.py ========
# Leaky ReLU with TensorFlow's default slope (tf.nn.leaky_relu), the release's framework; PyTorch's is 0.01.
ACTIVATIONS = {"swish": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh, "leaky_relu": lambda: nn.LeakyReLU(0.2),
               "selu": nn.SELU}


def ofe_linear(in_dim: int, out_dim: int) -> nn.Linear:
    # Keras' Dense initialisation (Glorot-uniform weights, zero bias), as in the authors' release.
    layer = nn.Linear(in_dim, out_dim)
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def ofe_norm(dim: int, batchnorm: bool) -> nn.Module:
    # Keras' BatchNormalization defaults, as in the authors' release: moving average 0.99, eps 1e-3.
    return nn.BatchNorm1d(dim, eps=1e-3, momentum=0.01) if batchnorm else nn.Identity()


class DenseNetLayer(nn.Module):
    """MLP-DenseNet layer (paper sec. 4.2): y = [act(BN(W x + b)), x], new units first."""

    def __init__(self, in_dim: int, units: int, activation: str, batchnorm: bool):
        super().__init__()
        self.fc, self.bn, self.act = ofe_linear(in_dim, units), ofe_norm(units, batchnorm), ACTIVATIONS[activation]()
        self.out_dim = units + in_dim

    def forward(self, x):
        return torch.cat([self.act(self.bn(self.fc(x))), x], dim=-1)


class MLPLayer(nn.Module):
    """Plain layer (paper sec. 5.1): y = act(BN(W x + b))."""

    def __init__(self, in_dim: int, units: int, activation: str, batchnorm: bool):
        super().__init__()
        self.fc, self.bn, self.act = ofe_linear(in_dim, units), ofe_norm(units, batchnorm), ACTIVATIONS[activation]()
        self.out_dim = units

    def forward(self, x):
        return self.act(self.bn(self.fc(x)))


class ResNetBlock(nn.Module):
    """MLP-ResNet block of two layers (paper sec. 5.1): y = act(BN(W2 act(BN(W1 x))) + x), x zero-padded."""

    def __init__(self, in_dim: int, units: int, activation: str, batchnorm: bool):
        super().__init__()
        if units < in_dim:
            raise ValueError(f"a ResNet block cannot narrow its input ({in_dim} -> {units})")
        self.fc1, self.bn1 = ofe_linear(in_dim, units), ofe_norm(units, batchnorm)
        self.fc2, self.bn2 = ofe_linear(units, units), ofe_norm(units, batchnorm)
        self.act, self.pad, self.out_dim = ACTIVATIONS[activation](), units - in_dim, units

    def forward(self, x):
        h = self.bn2(self.fc2(self.act(self.bn1(self.fc1(x)))))
        return self.act(h + F.pad(x, (0, self.pad)))


def ofe_branch(in_dim: int, num_layers: int, total_units: int, activation: str, block: str, batchnorm: bool):
    """One branch (phi_o or phi_oa): its output is `total_units` wider than its input, whatever the block."""
    if block == "densenet":  # num_layers layers of total_units / num_layers new units each
        widths, layer = [total_units // num_layers] * num_layers, DenseNetLayer
    elif block == "mlp":  # every layer as wide as the DenseNet's output
        widths, layer = [in_dim + total_units] * num_layers, MLPLayer
    else:  # resnet: num_layers / 2 blocks of two layers, as wide as the DenseNet's output
        widths, layer = [in_dim + total_units] * (num_layers // 2), ResNetBlock
    layers = []
    for width in widths:
        layers.append(layer(in_dim, width, activation, batchnorm))
        in_dim = layers[-1].out_dim
    return nn.Sequential(*layers), in_dim


class OFENet(nn.Module):
    """Online Feature Extractor Network (Ota et al., ICML 2020). Needs nothing but torch.

    z_o = phi_o(o) and z_oa = phi_oa([z_o, a]) are each `total_units` wider than their inputs;
    f_pred, one linear layer, predicts the first `target_dim` entries of the next observation from
    z_oa (from z_o with action_branch=False). Train it with aux_loss alone, in train() mode; compute
    every feature the agent sees in eval() mode, so that BatchNorm uses its running statistics.
    It is built in eval() mode. target_dim=0 builds no f_pred (the no-aux ablation).
    """

    def __init__(self, obs_dim: int, act_dim: int, target_dim: int | None = None, num_layers: int = 6,
                 total_units: int = 240, activation: str = "swish", block: str = "densenet",
                 batchnorm: bool = True, action_branch: bool = True):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, not {activation!r}")
        if block not in ("densenet", "mlp", "resnet"):
            raise ValueError(f"block must be densenet, mlp or resnet, not {block!r}")
        # sizes are ints (numpy's too): 2.0 layers or 0 inputs would build a network that fails, or trains, later
        for name, value, least in (("obs_dim", obs_dim, 1), ("act_dim", act_dim, 1 if action_branch else 0),
                                   ("num_layers", num_layers, 1), ("total_units", total_units, 1),
                                   ("target_dim", 0 if target_dim is None else target_dim, 0)):
            if isinstance(value, bool) or not hasattr(value, "__index__") or value < least:
                raise ValueError(f"{name} must be an int of at least {least}, not {value!r}")
        if block == "densenet" and total_units % num_layers:
            raise ValueError(f"total_units ({total_units}) must be divisible by num_layers ({num_layers})")
        if block == "resnet" and num_layers % 2:
            raise ValueError(f"a ResNet needs an even num_layers (two per block), not {num_layers}")
        target_dim = obs_dim if target_dim is None else target_dim
        self.obs_dim, self.act_dim = obs_dim, act_dim
        if not 0 <= target_dim <= obs_dim:
            raise ValueError(f"target_dim ({target_dim}) must lie in [0, obs_dim={obs_dim}]")
        config = (num_layers, total_units, activation, block, batchnorm)
        self.phi_o, self.dim_z_o = ofe_branch(obs_dim, *config)
        self.phi_oa, self.dim_z_oa = ofe_branch(self.dim_z_o + act_dim, *config) if action_branch else (None, None)
        self.target_dim = target_dim
        self.f_pred = ofe_linear(self.dim_z_oa or self.dim_z_o, target_dim) if target_dim else None
        self.eval()

    def encode_obs(self, obs):
        if obs.shape[-1] != self.obs_dim:  # torch's own error names neither the OFENet nor the width it needs
            raise ValueError(f"the OFENet takes observations of {self.obs_dim} entries, not {obs.shape[-1]}")
        return self.phi_o(obs)

    def encode_action(self, z_o, act):
        """z_oa from an already computed z_o."""
        if act.shape[-1] != self.act_dim:
            raise ValueError(f"the OFENet takes actions of {self.act_dim} entries, not {act.shape[-1]}")
        return self.phi_oa(torch.cat([z_o, act], dim=-1))

    def encode_obs_action(self, obs, act):
        return self.encode_action(self.encode_obs(obs), act)

    def predict(self, obs, act=None):
        """f_pred's estimate of the next observation's first target_dim entries."""
        z = self.encode_obs(obs) if self.phi_oa is None else self.encode_obs_action(obs, act)
        return self.f_pred(z)

    def aux_loss(self, obs, act, next_obs):
        """Mean squared error of the prediction (paper eq. 1); act is ignored without an action branch."""
        return F.mse_loss(self.predict(obs, act), next_obs[..., : self.target_dim])
# ======== end of the shared OFENet block ========


# ---------------- data: random-action transitions, collected once per task ----------------
def cache_path(args: Args, env_kwargs: dict) -> str:
    key = [args.env_id, env_kwargs, args.train_transitions, args.test_transitions, args.seed, "in collection order"]
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    name = f"{args.env_id}__{args.train_transitions}_{args.test_transitions}__seed{args.seed}__{digest}.npz"
    return os.path.join(args.cache_dir, name)


def collect(args: Args, env_kwargs: dict) -> dict:
    """Uniformly random actions, in the order collected: the first train_transitions are the training set (so that
    the growing replay's "first N" are the first N collected), the rest the test set."""
    env = ru.make_env(args.env_id, env_kwargs)
    env.action_space.seed(args.seed)
    obs, _ = env.reset(seed=args.seed)
    n = args.train_transitions + args.test_transitions
    rows = {k: [] for k in ("obs", "act", "next_obs")}
    for _ in range(n):
        act = env.action_space.sample()
        next_obs, _, terminated, truncated, _ = env.step(act)
        for k, v in (("obs", obs), ("act", act), ("next_obs", next_obs)):
            rows[k].append(v)
        obs = env.reset()[0] if terminated or truncated else next_obs
    data = {k: np.asarray(v, dtype=np.float32) for k, v in rows.items()}
    split = args.train_transitions
    return {**{f"train_{k}": v[:split] for k, v in data.items()}, **{f"test_{k}": v[split:] for k, v in data.items()},
            "target_dim": np.array(ru.default_target_dim(env))}


def load_or_collect(args: Args, env_kwargs: dict) -> str:
    path = cache_path(args, env_kwargs)
    if os.path.exists(path):
        try:
            with np.load(path) as f:
                f["test_next_obs"]  # a truncated file fails here
            print(f"transitions: {path} (cached)", flush=True)
            return path
        except Exception as e:  # a corrupt cache is collected again, never trusted
            print(f"transitions: {path} is unreadable ({type(e).__name__}); collecting again", flush=True)
    try:  # before the collection: a folder that cannot be made would lose the transitions collected
        os.makedirs(args.cache_dir, exist_ok=True)
    except OSError as e:
        ru.fail(f"cannot create the --cache-dir {args.cache_dir}: {e.strerror}")
    t0 = time.time()
    data = collect(args, env_kwargs)
    ru.atomic_write(path, lambda f: np.savez(f, **data))
    print(f"transitions: collected {args.train_transitions} + {args.test_transitions} in {time.time() - t0:.0f} s "
          f"-> {path}", flush=True)
    return path


# ---------------- one architecture, one seed ----------------
DATA = {}  # a worker's copy of the transitions, loaded once


def load_data(path: str, threads: int):
    torch.set_num_threads(threads)
    with np.load(path) as f:
        DATA.update({k: torch.from_numpy(f[k]) for k in f.files if k != "target_dim"}, target_dim=int(f["target_dim"]))


@torch.no_grad()
def mean_loss(net: OFENet, split: str, chunk: int = 8192) -> float:
    """The auxiliary loss over a whole set, in eval() mode (running statistics), as the agent would see it."""
    obs, act, next_obs = (DATA[f"{split}_{k}"] for k in ("obs", "act", "next_obs"))
    total = sum(net.aux_loss(obs[i:i + chunk], act[i:i + chunk], next_obs[i:i + chunk]).item() * len(obs[i:i + chunk])
                for i in range(0, len(obs), chunk))
    return total / len(obs)


def train_one(job: tuple) -> dict:
    """Train one OFENet on the growing replay (update N samples from the first N training transitions)."""
    block, layers, activation, seed, args = job
    t0 = time.time()
    torch.manual_seed(seed)
    obs, act, next_obs = DATA["train_obs"], DATA["train_act"], DATA["train_next_obs"]
    net = OFENet(obs.shape[1], act.shape[1], DATA["target_dim"], layers, args["ofe_units"], activation, block,
                 batchnorm=not args["no_bn"])
    opt = torch.optim.Adam(net.parameters(), lr=args["learning_rate"], fused=True)
    net.train()
    for n in range(1, args["updates"] + 1):
        idx = torch.randint(min(n, len(obs)), (args["batch_size"],))
        loss = net.aux_loss(obs[idx], act[idx], next_obs[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    net.eval()
    return {"block": block, "layers": layers, "activation": activation, "seed": seed,
            "test_loss": mean_loss(net, "test"), "train_loss": mean_loss(net, "train"),
            "parameters": ru.count_params(net), "seconds": round(time.time() - t0, 1)}


# ---------------- scores, ranking, best, plot ----------------
FIELDS = ("block", "layers", "activation", "seed", "test_loss", "train_loss", "parameters", "seconds")
KEY = ("block", "layers", "activation", "seed")


def read_scores(path: str) -> list:
    """scores.csv's rows; a row a kill cut short (the last line) is dropped, so that run is trained again."""
    if not os.path.exists(path):
        return []
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                if None in row or None in row.values():  # fields missing or too many: not a row as written
                    raise ValueError
                rows.append({"block": row["block"], "layers": int(row["layers"]), "activation": row["activation"],
                             "seed": int(row["seed"]), "test_loss": float(row["test_loss"]),
                             "train_loss": float(row["train_loss"]), "parameters": int(row["parameters"]),
                             "seconds": float(row["seconds"])})
            except (TypeError, ValueError, KeyError):
                print(f"scores: skipping an incomplete row of {path}: {row}", file=sys.stderr)
    return rows


def rank(rows: list) -> list:
    """Mean and std of the test loss over seeds per architecture, best (lowest) first."""
    groups = {}
    for r in rows:
        groups.setdefault((r["block"], r["layers"], r["activation"]), []).append(r)
    ranking = []
    for (block, layers, activation), rs in groups.items():
        losses = np.array([r["test_loss"] for r in rs])
        ranking.append({"block": block, "layers": layers, "activation": activation, "score_mean": losses.mean(),
                        "score_std": losses.std(ddof=1) if len(losses) > 1 else 0.0, "seeds": len(losses),
                        "train_loss_mean": float(np.mean([r["train_loss"] for r in rs])),
                        "parameters": rs[0]["parameters"]})
    return sorted(ranking, key=lambda r: (r["score_mean"], r["block"], r["layers"], r["activation"]))


def flags_for(best: dict, args: Args) -> list:
    """The arguments that give sac_ofe.py and td3_ofe.py this architecture."""
    flags = ["--ofe-block", best["block"], "--ofe-layers", str(best["layers"]), "--ofe-activation", best["activation"]]
    if args.ofe_units != 240:
        flags += ["--ofe-units", str(args.ofe_units)]
    return flags + (["--no-bn"] if args.no_bn else [])


def write_reports(out: str, ranking: list, args: Args):
    def write_csv(f):
        f.write((",".join(ranking[0]) + "\n").encode())
        for r in ranking:
            f.write((",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in r.values()) + "\n").encode())
    ru.atomic_write(os.path.join(out, "ranking.csv"), write_csv)
    lines = [f"Auxiliary score (test-set auxiliary loss, mean ± std over seeds) on {args.env_id}: "
             f"{args.train_transitions} train / {args.test_transitions} test transitions, {args.updates} updates.", "",
             "| rank | block | layers | activation | auxiliary score | seeds | parameters |",
             "| ---: | --- | ---: | --- | --- | ---: | ---: |"]
    lines += [f"| {i} | {r['block']} | {r['layers']} | {r['activation']} | {r['score_mean']:.4g} "
              f"± {r['score_std']:.2g} | {r['seeds']} | {r['parameters']} |" for i, r in enumerate(ranking, 1)]
    ru.atomic_write(os.path.join(out, "ranking.md"), lambda f: f.write(("\n".join(lines) + "\n").encode()))
    densenets = [r for r in ranking if r["block"] == "densenet"]
    best = {"env_id": args.env_id, **ranking[0], "flags": flags_for(ranking[0], args)}
    if densenets:  # the paper chose among the DenseNets for its RL experiments
        best["best_densenet"] = {**densenets[0], "flags": flags_for(densenets[0], args)}
    ru.atomic_write(os.path.join(out, "best.json"), lambda f: f.write(json.dumps(best, indent=2).encode()))
    plot(os.path.join(out, "scores.png"), ranking, args)


def plot(path: str, ranking: list, args: Args):
    """Auxiliary score per architecture with std error bars, grouped by connectivity (the paper's Figure 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    blocks = [b for b in ("mlp", "resnet", "densenet") if any(r["block"] == b for r in ranking)]
    acts = [a for a in ACTIVATION_NAMES if any(r["activation"] == a for r in ranking)]
    fig, axes = plt.subplots(1, len(blocks), figsize=(4.5 * len(blocks), 3.8), sharey=True, squeeze=False)
    for ax, block in zip(axes[0], blocks):
        layer_counts = sorted({r["layers"] for r in ranking if r["block"] == block})
        width = 0.8 / len(acts)
        for j, act in enumerate(acts):
            rs = {r["layers"]: r for r in ranking if r["block"] == block and r["activation"] == act}
            xs = [i + (j - (len(acts) - 1) / 2) * width for i, n in enumerate(layer_counts) if n in rs]
            ax.bar(xs, [rs[n]["score_mean"] for n in layer_counts if n in rs], width,
                   yerr=[rs[n]["score_std"] for n in layer_counts if n in rs], capsize=2, label=act)
        ax.set_xticks(range(len(layer_counts)), [str(n) for n in layer_counts])
        ax.set_title({"mlp": "MLP", "resnet": "MLP-ResNet", "densenet": "MLP-DenseNet"}[block])
        ax.set_xlabel("layers")
    axes[0][0].set_ylabel("auxiliary score (test loss)")
    axes[0][-1].legend(fontsize=8)
    fig.suptitle(f"{args.env_id}: {args.updates} updates, {args.seeds} seeds (lower is better)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=120)
    os.replace(path + ".tmp.png", path)
    plt.close(fig)


# ---------------- the search ----------------
SETTINGS = ("env_id", "env_kwargs", "seed", "train_transitions", "test_transitions", "ofe_units", "no_bn", "updates",
            "batch_size", "learning_rate")  # scores from runs that differ in these cannot be compared


def grid(args: Args) -> list:
    jobs = []
    for block in args.blocks:
        for layers in (args.layers or PAPER_LAYERS[block]):
            if block == "resnet" and layers % 2:
                print(f"grid: skipping resnet with {layers} layers (two per block: it needs an even count)",
                      file=sys.stderr)
                continue
            if block == "densenet" and args.ofe_units % layers:
                print(f"grid: skipping densenet with {layers} layers (--ofe-units {args.ofe_units} does not divide "
                      f"by {layers})", file=sys.stderr)
                continue
            jobs += [(block, layers, act, seed) for act in args.activations for seed in range(1, args.seeds + 1)]
    return jobs


@ru.one_line_errors
def main(args: Args) -> str:
    env_kwargs = ru.parse_env_kwargs(args.env_kwargs)
    ru.check_numbers({"learning_rate": args.learning_rate, "seed": args.seed})
    for name in ("train_transitions", "test_transitions", "updates", "batch_size", "seeds", "workers", "threads",
                 "ofe_units"):
        if getattr(args, name) < 1:
            ru.fail(f"--{name.replace('_', '-')} must be positive, not {getattr(args, name)}")
    if any(n < 1 for n in args.layers or ()):
        ru.fail(f"--layers must be positive, not {min(args.layers)}")
    if args.batch_size < 2 and not args.no_bn:
        ru.fail(f"--batch-size must be at least 2, not {args.batch_size}: BatchNorm needs two samples a minibatch "
                "(or pass --no-bn)")
    if args.batch_size > args.train_transitions:
        ru.fail(f"--batch-size ({args.batch_size}) must not exceed --train-transitions ({args.train_transitions}): "
                "each minibatch would repeat the few transitions there are")
    ru.make_env(args.env_id, env_kwargs).close()  # an unknown task or a discrete one fails here, in one line
    jobs = grid(args)
    if not jobs:
        ru.fail("the grid is empty: check --blocks, --layers and --activations")

    out = args.output_dir
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        ru.fail(f"cannot create the output directory {out}: {e.strerror}")
    scores_path, config_path = os.path.join(out, "scores.csv"), os.path.join(out, "search.json")
    # a second search into the same directory would interleave its scores
    ru.hold_run_lock(out, kept=lambda: (f"the scores so far are kept in {scores_path}: the same command goes on "
                                        "from them" if os.path.exists(scores_path) else "no run of the grid had ended"))
    settings = {k: getattr(args, k) for k in SETTINGS}
    if os.path.exists(config_path):
        try:
            with open(config_path) as f:
                earlier = json.load(f)
        except (OSError, json.JSONDecodeError):
            earlier = None
        # a search of other settings that scored nothing (a start that failed) loses nothing: it is replaced
        scored = read_scores(scores_path) or any(os.path.exists(os.path.join(out, n)) for n in ("ranking.csv",
                                                                                             "best.json"))
        if earlier != settings and not args.overwrite and scored:
            ru.fail(f"{out} holds a search with other settings ({config_path}); choose another --output-dir or pass "
                 "--overwrite to discard its scores")
        if earlier != settings:
            for name in ("scores.csv", "ranking.csv", "ranking.md", "best.json", "scores.png"):
                if os.path.exists(os.path.join(out, name)):
                    os.remove(os.path.join(out, name))
    ru.atomic_write(config_path, lambda f: f.write(json.dumps(settings, indent=2).encode()))

    done = {tuple(r[k] for k in KEY) for r in read_scores(scores_path)}
    todo = [job for job in jobs if job not in done]
    print(f"grid: {len(jobs)} runs ({len(jobs) // args.seeds} architectures x {args.seeds} seeds), "
          f"{len(jobs) - len(todo)} already in {scores_path}", flush=True)
    data_path = load_or_collect(args, env_kwargs)

    job_args = {k: getattr(args, k) for k in ("ofe_units", "no_bn", "updates", "batch_size", "learning_rate")}
    work = [(*job, job_args) for job in todo]
    t0, finished = time.time(), 0
    if args.workers == 1:
        load_data(data_path, args.threads)
        pool, rows = contextlib.nullcontext(), map(train_one, work)
    else:  # the workers start with Ctrl-C ignored (a spawned child keeps an ignored signal): it is this process's
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # to answer, and leaving `with pool` ends them
        try:
            pool = multiprocessing.get_context("spawn").Pool(args.workers, load_data, (data_path, args.threads))
        finally:
            signal.signal(signal.SIGINT, previous)
        rows = pool.imap_unordered(train_one, work)
    with pool:
        for row in rows:
            ru.append_csv_row(scores_path, FIELDS, row)  # as each run ends: a killed search resumes where it stopped
            finished += 1
            eta = (time.time() - t0) / finished * (len(todo) - finished)
            print(f"[{len(jobs) - len(todo) + finished}/{len(jobs)}] {row['block']} {row['layers']} "
                  f"{row['activation']} seed {row['seed']}: test loss {row['test_loss']:.4g} "
                  f"({row['seconds']:.0f} s) | ETA {time.strftime('%H:%M:%S', time.gmtime(eta))}", flush=True)

    wanted = set(jobs)
    ranking = rank([r for r in read_scores(scores_path) if tuple(r[k] for k in KEY) in wanted])
    write_reports(out, ranking, args)
    best = ranking[0]
    print(f"best: {best['block']} {best['layers']} layers {best['activation']}, auxiliary score "
          f"{best['score_mean']:.4g} ± {best['score_std']:.2g} -> {os.path.join(out, 'best.json')}", flush=True)
    return out


if __name__ == "__main__":
    main(ru.cli(Args))
