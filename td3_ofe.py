"""TD3 with an OFENet feature extractor (Ota et al., ICML 2020, sections 4 and 5; Table 1's TD3 columns).

The OFENet maps an observation o to z_o = phi_o(o) and an observation-action pair to
z_oa = phi_oa([z_o, a]), each 240 units wider than its input, and learns both online by
predicting the next observation from z_oa. The TD3 actor reads z_o, the twin critics read z_oa;
the target actor and critics read the features of the next observation.

    python td3_ofe.py --env-id Walker2d-v4 --ofe-layers 6
    python td3_ofe.py --env-id Hopper-v4 --no-ofe          # TD3 on raw observations
"""

import contextlib
import copy
import csv
import json
import math
import os
import random
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro


@dataclass
class Args:
    # Experiment
    env_id: str = "Hopper-v4"
    """Gymnasium id of the task (MuJoCo v4 and v5 tasks are tested)"""
    env_kwargs: str = "{}"
    """keyword arguments for gym.make, as a JSON object, e.g. '{"use_contact_forces": true}'"""
    seed: int = 1
    """seed of the run (networks, replay sampling, environment resets)"""
    total_timesteps: int = 1_000_000
    """environment steps in all, the random phase included"""
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """name of the experiment, used in the default output directory"""
    torch_deterministic: bool = True
    """use PyTorch's deterministic algorithms (same seed, same results on CPU)"""
    cuda: bool = False
    """train on CUDA when it is available"""
    compile: bool = False
    """torch.compile the loss computations (eager where compilation is unavailable)"""
    threads: int = 0
    """torch threads for intra-op parallelism (0: PyTorch's default)"""
    track: bool = False
    """log to Weights and Biases (needs the wandb package)"""
    wandb_project_name: str = "ofenet"
    """the wandb project"""
    wandb_entity: str | None = None
    """the wandb entity (team)"""

    # TD3 (Fujimoto et al. 2018), with the OFENet paper's batch size of 256
    buffer_size: int = 1_000_000
    """replay capacity in transitions"""
    gamma: float = 0.99
    """discount factor"""
    tau: float = 0.005
    """target-network smoothing coefficient"""
    batch_size: int = 256
    """minibatch size of the agent's update (256 as in the OFENet paper; the TD3 paper used 100)"""
    learning_starts: int = 10_000
    """steps of uniformly random actions before any training"""
    learning_rate: float = 1e-3
    """Adam learning rate of the actor and the critics"""
    hidden_dims: tuple[int, int] = (400, 300)
    """units in the two hidden layers of the actor and of each critic"""
    exploration_noise: float = 0.1
    """std of the Gaussian exploration noise, as a fraction of each action's half-range"""
    policy_noise: float = 0.2
    """std of the target policy smoothing noise, as a fraction of each action's half-range"""
    noise_clip: float = 0.5
    """clip of the target policy smoothing noise, as a fraction of each action's half-range"""
    policy_delay: int = 2
    """critic updates per actor update (the target networks follow the actor's)"""

    # OFENet (paper sec. 4)
    no_ofe: bool = False
    """the raw baseline: the agent reads the observation itself"""
    ofe_layers: int = 6
    """layers in each OFENet branch (the paper's appendix: 6 for Hopper, Walker2d, Ant; 8 for HalfCheetah, Humanoid)"""
    ofe_units: int = 240
    """units each branch adds to its input (densenet: ofe_units / ofe_layers per layer)"""
    ofe_activation: Literal["swish", "relu", "tanh", "leaky_relu", "selu"] = "swish"
    """activation of the OFENet layers"""
    ofe_block: Literal["densenet", "mlp", "resnet"] = "densenet"
    """connectivity: MLP-DenseNet (the paper's), plain MLP, or MLP-ResNet (two layers per block)"""
    ofe_target_dim: int | None = None
    """entries of the next observation to predict (default: all but trailing contact forces)"""
    ofe_pretrain_steps: int = 10_000
    """auxiliary updates on the random-phase transitions before the agent starts"""
    ofe_lr: float = 3e-4
    """Adam learning rate of the OFENet"""
    ofe_batch_size: int = 256
    """minibatch size of the auxiliary update"""
    no_aux: bool = False
    """ablation: no auxiliary loss; the critics' loss trains the OFENet"""
    no_bn: bool = False
    """ablation: no BatchNorm in the OFENet"""
    freeze_ofe: bool = False
    """ablation: train the OFENet during pre-training only"""
    same_params: bool = False
    """ablation: raw observations, hidden widths raised to OFE-TD3's actor parameter count"""

    # Evaluation and output
    eval_frequency: int = 5_000
    """steps between evaluations (one more at the end)"""
    eval_episodes: int = 10
    """episodes of the deterministic policy per evaluation"""
    log_frequency: int = 1_000
    """steps between loss logs (and non-finite checks)"""
    output_dir: str | None = None
    """run directory (default: runs/{env_id}__{exp_name}__{seed}__{unix time})"""
    checkpoint_frequency: int = 50_000
    """steps between checkpoints of the whole training state (0: none); the replay dominates their size, (2 obs_dim +
    act_dim + 2) x 4 bytes a transition: 108 MB for Hopper, 0.9 GB for Ant (111-d), 3.1 GB for Humanoid at 1M"""
    resume: bool = False
    """continue the run in --output-dir from its checkpoint"""
    overwrite: bool = False
    """replace the results of an earlier run in --output-dir"""


def fail(message: str):
    """Bad input or an unrecoverable fault: one line on stderr, exit status 1."""
    raise SystemExit(f"{os.path.basename(__file__)}: error: {message}")


def make_env(env_id: str, env_kwargs: dict) -> gym.Env:
    try:
        env = gym.make(env_id, **env_kwargs)
    except gym.error.Error as e:
        fail(f"cannot make {env_id!r}: {e}")
    except (TypeError, ValueError) as e:
        fail(f"bad --env-kwargs for {env_id}: {e}")
    if not isinstance(env.action_space, gym.spaces.Box):
        fail(f"{env_id} has a {type(env.action_space).__name__} action space; this agent needs a continuous (Box) one")
    if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
        fail(f"{env_id} needs a flat Box observation space, not {env.observation_space}")
    return gym.wrappers.RecordEpisodeStatistics(env)


def default_target_dim(env: gym.Env) -> int:
    """The observation less its trailing external contact forces, which the reference does not predict."""
    obs_dim, unwrapped = env.observation_space.shape[0], env.unwrapped
    contact = getattr(unwrapped, "observation_structure", {}).get("cfrc_ext", 0)  # v5 tasks describe their layout
    if env.spec.name == "Ant" and env.spec.version == 4 and getattr(unwrapped, "_use_contact_forces", False):
        contact = 84
    if env.spec.name == "Humanoid" and env.spec.version == 4:
        contact = 84
    return obs_dim - contact


def seed_for(*keys: int) -> int:
    """A seed derived from the run seed and a position (episode, evaluation): resumes need no env state."""
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0])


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
        if num_layers < 1 or total_units < 1:
            raise ValueError("num_layers and total_units must be positive")
        if block == "densenet" and total_units % num_layers:
            raise ValueError(f"total_units ({total_units}) must be divisible by num_layers ({num_layers})")
        if block == "resnet" and num_layers % 2:
            raise ValueError(f"a ResNet needs an even num_layers (two per block), not {num_layers}")
        target_dim = obs_dim if target_dim is None else target_dim
        if not 0 <= target_dim <= obs_dim:
            raise ValueError(f"target_dim ({target_dim}) must lie in [0, obs_dim={obs_dim}]")
        config = (num_layers, total_units, activation, block, batchnorm)
        self.phi_o, self.dim_z_o = ofe_branch(obs_dim, *config)
        self.phi_oa, self.dim_z_oa = ofe_branch(self.dim_z_o + act_dim, *config) if action_branch else (None, None)
        self.target_dim = target_dim
        self.f_pred = ofe_linear(self.dim_z_oa or self.dim_z_o, target_dim) if target_dim else None
        self.eval()

    def encode_obs(self, obs):
        return self.phi_o(obs)

    def encode_action(self, z_o, act):
        """z_oa from an already computed z_o."""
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


class Actor(nn.Module):
    """Deterministic policy on z_o: a = scale * tanh(MLP(z_o)) + bias."""

    def __init__(self, in_dim: int, act_dim: int, hidden: tuple, action_low, action_high):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(in_dim, hidden[0]), nn.Linear(*hidden), nn.Linear(hidden[1], act_dim)
        low, high = torch.as_tensor(action_low, dtype=torch.float32), torch.as_tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)

    def forward(self, z_o):
        return torch.tanh(self.fc3(F.relu(self.fc2(F.relu(self.fc1(z_o)))))) * self.action_scale + self.action_bias

    def perturbed(self, action, std: float, clip: float = math.inf):
        """action plus Gaussian noise of `std` (clipped at `clip`) half-ranges, kept inside the action bounds."""
        noise = (torch.randn_like(action) * std).clamp(-clip, clip) * self.action_scale
        return (action + noise).clamp(self.action_bias - self.action_scale, self.action_bias + self.action_scale)


class TwinQ(nn.Module):
    """Two Q networks in stacked weights: one matmul per layer evaluates both."""

    def __init__(self, in_dim: int, hidden: tuple):
        super().__init__()
        (h1, h2), self.h1 = hidden, hidden[0]
        self.fc1 = nn.Linear(in_dim, 2 * h1)  # both first layers side by side: they read the same input
        self.w2, self.b2 = nn.Parameter(torch.empty(2, h1, h2)), nn.Parameter(torch.empty(2, 1, h2))
        self.w3, self.b3 = nn.Parameter(torch.empty(2, h2, 1)), nn.Parameter(torch.empty(2, 1, 1))
        for w, b in ((self.w2, self.b2), (self.w3, self.b3)):  # nn.Linear's default initialisation
            bound = 1 / math.sqrt(w.shape[1])
            nn.init.uniform_(w, -bound, bound)
            nn.init.uniform_(b, -bound, bound)

    def forward(self, z_oa):
        """Q1 and Q2, shape (2, batch)."""
        h = F.relu(self.fc1(z_oa)).view(-1, 2, self.h1).transpose(0, 1)
        h = F.relu(torch.baddbmm(self.b2, h, self.w2))
        return torch.baddbmm(self.b3, h, self.w3).squeeze(-1)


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


class ReplayBuffer:
    """Transitions packed in one preallocated tensor on the training device; indices are drawn there."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, device):
        self.capacity, self.size, self.ptr = capacity, 0, 0
        self.splits = (obs_dim, act_dim, 1, obs_dim, 1)  # obs, act, reward, next_obs, terminated
        self.data = torch.empty(capacity, sum(self.splits), device=device)

    def add(self, obs, act, reward, next_obs, terminated):
        row = np.concatenate([obs, act, [reward], next_obs, [float(terminated)]]).astype(np.float32)
        self.data[self.ptr] = torch.from_numpy(row)
        self.ptr, self.size = (self.ptr + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, batch_size: int):
        """obs, act, reward, next_obs, terminated of a uniform minibatch."""
        idx = torch.randint(self.size, (batch_size,), device=self.data.device)
        obs, act, rew, next_obs, term = self.data[idx].split(self.splits, dim=1)
        return obs, act, rew.squeeze(1), next_obs, term.squeeze(1)

    def target_variance(self, target_dim: int) -> float:
        """Mean variance of the auxiliary target (next_obs[:target_dim]) over the stored transitions."""
        start = sum(self.splits[:3])
        return self.data[: self.size, start:start + target_dim].var(0).mean().item()

    def state_dict(self):
        return {"data": self.data[: self.size].cpu(), "ptr": self.ptr}

    def load_state_dict(self, state):
        self.size, self.ptr = len(state["data"]), state["ptr"]
        self.data[: self.size] = state["data"].to(self.data.device)


class Agent:
    """TD3 (twin critics, target policy smoothing, delayed actor updates) on OFENet features (Algorithm 1)."""

    def __init__(self, args: Args, obs_dim: int, act_dim: int, action_low, action_high, target_dim: int, device):
        self.args, self.device = args, device
        self.use_ofe = not (args.no_ofe or args.same_params)
        self.learn_aux = self.use_ofe and not args.no_aux  # the OFENet learns its auxiliary task
        hidden = tuple(args.hidden_dims)
        if self.use_ofe:
            self.feats = OFENet(obs_dim, act_dim, 0 if args.no_aux else target_dim, args.ofe_layers, args.ofe_units,
                                args.ofe_activation, args.ofe_block, batchnorm=not args.no_bn).to(device)
        else:
            self.feats = RawFeatures(obs_dim, act_dim).to(device)
            if args.same_params:
                ofe = OFENet(obs_dim, act_dim, target_dim, args.ofe_layers, args.ofe_units, args.ofe_activation,
                             args.ofe_block, batchnorm=not args.no_bn)
                hidden = same_params_widths(obs_dim, act_dim, count_params(ofe.phi_o), ofe.dim_z_o, hidden)
        self.hidden_dims = hidden
        self.actor = Actor(self.feats.dim_z_o, act_dim, hidden, action_low, action_high).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.qf = TwinQ(self.feats.dim_z_oa, hidden).to(device)
        self.qf_target = copy.deepcopy(self.qf).requires_grad_(False)
        self.updates = 0  # critic updates so far: the actor learns on every policy_delay-th

        # Under no-aux the critics' loss trains the OFENet, with the critics' optimiser.
        critic_params = list(self.qf.parameters()) + (list(self.feats.parameters()) if args.no_aux else [])
        # fused: one kernel for all tensors of an optimiser, instead of a Python loop over them
        adam = lambda params, lr: torch.optim.Adam(params, lr=lr, fused=True)
        self.q_optimizer = adam(critic_params, args.learning_rate)
        self.actor_optimizer = adam(self.actor.parameters(), args.learning_rate)
        self.ofe_optimizer = adam(self.feats.parameters(), args.ofe_lr) if self.learn_aux else None

        # --compile compiles the same code where Inductor is faster on a CPU: the gradient-free TD targets and
        # the ReLU-free auxiliary loss. The critics' and actor's losses stay eager: compiled with their
        # backward passes they ran slower here (benchmark/throughput.py measures it).
        self.ofe_loss = self.feats.aux_loss if self.learn_aux else None
        if args.compile:
            self.critic_targets = compiled(self.critic_targets)
            self.ofe_loss = compiled(self.ofe_loss) if self.learn_aux else None

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        action = self.actor(self.feats.encode_obs(torch.as_tensor(obs, dtype=torch.float32, device=self.device)))
        return (action if deterministic else self.actor.perturbed(action, self.args.exploration_noise)).cpu().numpy()

    def aux_update(self, batch):
        """One step on the auxiliary loss, the only loss that trains the OFENet (Algorithm 1, line 6)."""
        obs, act, _, next_obs, _ = batch
        self.feats.train()  # batch statistics here, and only here
        aux_loss = self.ofe_loss(obs, act, next_obs)
        self.feats.eval()
        self.ofe_optimizer.zero_grad(set_to_none=True)
        aux_loss.backward()
        self.ofe_optimizer.step()
        return aux_loss.detach()

    @torch.no_grad()
    def critic_targets(self, obs, act, rew, next_obs, term):
        """What the critics' update needs without gradients: z_o, z_oa and the clipped double-Q targets."""
        args, feats = self.args, self.feats
        # z_o of both observation batches in one pass: eval-mode BatchNorm treats samples independently
        z_o, z_o_next = feats.encode_obs(torch.cat([obs, next_obs])).chunk(2)
        a_next = self.actor.perturbed(self.actor_target(z_o_next), args.policy_noise, args.noise_clip)  # smoothing
        z_oa, z_oa_next = feats.encode_action(torch.cat([z_o, z_o_next]), torch.cat([act, a_next])).chunk(2)
        q_next = self.qf_target(z_oa_next).min(0).values
        return z_o, z_oa, rew + args.gamma * (1 - term) * q_next  # time-outs bootstrap: only terminations stop

    def critic_loss(self, obs, act, rew, next_obs, term):
        """The soft TD loss of both critics (Algorithm 1, lines 8-10); also returns z_o for the actor."""
        z_o, z_oa, q_target = self.critic_targets(obs, act, rew, next_obs, term)
        if self.args.no_aux:  # the critics' loss trains the OFENet, so this is the one pass in train() mode
            self.feats.train()
            z_oa = self.feats.encode_obs_action(obs, act)
            self.feats.eval()
        return (self.qf(z_oa) - q_target).pow(2).mean(1).sum(), z_o

    def actor_loss(self, z_o):
        """The deterministic policy gradient's loss, -Q1; call it with the critics and the OFENet frozen."""
        return -self.qf(self.feats.encode_action(z_o, self.actor(z_o)))[0].mean()

    def update(self, batch):
        """One TD3 step on OFENet features: the critics, and every policy_delay-th step the actor and targets."""
        qf_loss, z_o = self.critic_loss(*batch)
        self.q_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.q_optimizer.step()
        self.updates += 1
        if self.updates % self.args.policy_delay:
            return {"qf_loss": qf_loss.detach()}

        with frozen(self.qf, self.feats):  # the actor's loss needs dQ/da only, not the weights' gradients
            actor_loss = self.actor_loss(z_o)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        with torch.no_grad():
            for net, target in ((self.qf, self.qf_target), (self.actor, self.actor_target)):
                torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), self.args.tau)
        return {"qf_loss": qf_loss.detach(), "actor_loss": actor_loss.detach()}

    def modules(self):
        return {"feats": self.feats, "actor": self.actor, "actor_target": self.actor_target, "qf": self.qf,
                "qf_target": self.qf_target}

    def optimizers(self):
        opts = {"q": self.q_optimizer, "actor": self.actor_optimizer, "ofe": self.ofe_optimizer}
        return {k: v for k, v in opts.items() if v is not None}

    def state_dict(self):
        return {"modules": {k: m.state_dict() for k, m in self.modules().items()}, "updates": self.updates,
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()}}

    def load_state_dict(self, state):
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])
        self.updates = state["updates"]
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])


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


def evaluate(agent: Agent, envs: list, seeds: list):
    """Returns and lengths of one episode per env with the deterministic policy, all envs stepped together."""
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)])
    returns, lengths, running = np.zeros(len(envs)), np.zeros(len(envs), dtype=int), np.ones(len(envs), dtype=bool)
    while running.any():
        idx = np.flatnonzero(running)
        for i, action in zip(idx, agent.act(obs[idx], deterministic=True)):
            obs[i], reward, terminated, truncated, _ = envs[i].step(action)
            returns[i] += reward
            lengths[i] += 1
            running[i] = not (terminated or truncated)
    return returns, lengths


# ---------------- run directory: config, evaluations, checkpoints ----------------
RESULT_FILES = ("config.json", "evaluations.csv", "checkpoint.pt", "model.pt")
CSV_FIELDS = ("global_step", "return_mean", "return_std", "length_mean", "aux_loss", "sps", "wall_time_s")
# Arguments that may change when a run is resumed; every other one must match the checkpoint's.
RESUMABLE_ARGS = ("total_timesteps", "output_dir", "resume", "overwrite", "cuda", "threads", "track",
                  "eval_frequency", "log_frequency", "checkpoint_frequency")


def checkpoint_bytes(args: Args, obs_dim: int, act_dim: int) -> int:
    """A checkpoint's size once the replay is full (it dominates): 4 bytes per stored float."""
    rows = min(args.buffer_size, args.total_timesteps)
    return rows * (2 * obs_dim + act_dim + 2) * 4 + 64 * 2**20


def atomic_write(path: str, write):
    """Write to a temporary file, fsync, rename: a kill leaves the old file or the new one, never half of one."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def prepare_run_dir(args: Args, needed_bytes: int) -> str:
    """Check the run directory (results of another run, free disk) before anything in it is replaced."""
    run_dir = args.output_dir or f"runs/{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    existing = os.path.abspath(run_dir)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        fail(f"cannot create the output directory {run_dir}: {existing} is a file")
    free = shutil.disk_usage(existing).free
    if free < needed_bytes:
        fail(f"{run_dir} has {free / 2**30:.1f} GiB free, less than a checkpoint needs ({needed_bytes / 2**30:.1f} GiB)"
             "; free space, lower --buffer-size, or pass --checkpoint-frequency 0")
    if args.resume:
        if not args.output_dir:
            fail("--resume needs the --output-dir of the run to continue")
        if not os.path.isfile(os.path.join(run_dir, "checkpoint.pt")):
            fail(f"no checkpoint to resume in {run_dir} (is --checkpoint-frequency 0, or did the run end early?)")
    elif any(os.path.exists(os.path.join(run_dir, f)) for f in RESULT_FILES):
        if not args.overwrite:
            fail(f"{run_dir} holds another run's results: pass --resume to continue it or --overwrite to replace it")
        for name in os.listdir(run_dir):
            if name in RESULT_FILES or name.startswith("events.out.tfevents"):
                os.remove(os.path.join(run_dir, name))
    try:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, ".write-test"), "w"):
            pass
        os.remove(os.path.join(run_dir, ".write-test"))
    except OSError as e:
        fail(f"cannot write to the output directory {run_dir}: {e.strerror}")
    return run_dir


def load_checkpoint(path: str, args: Args) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)  # our own file: it holds RNG states
        saved = state["args"]
    except Exception as e:  # a truncated or foreign file fails in many ways
        fail(f"cannot read the checkpoint {path} ({type(e).__name__}: {e}); start again with --overwrite")
    changed = [k for k, v in asdict(args).items() if k not in RESUMABLE_ARGS and saved.get(k) != v]
    if changed:
        flags = ", ".join("--" + k.replace("_", "-") for k in changed)
        fail(f"--resume with other settings than the checkpoint's: {flags}")
    return state


def save_checkpoint(path: str, agent: Agent, rb: ReplayBuffer, progress: dict, args: Args):
    for name, m in agent.modules().items():
        if not all(torch.isfinite(p).all() for p in m.state_dict().values() if p.is_floating_point()):
            fail(f"non-finite {name} weights at step {progress['step']}; the last good checkpoint is kept in {path}")
    rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
           "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}
    state = {"args": asdict(args), "agent": agent.state_dict(), "replay": rb.state_dict(), "rng": rng, **progress}
    atomic_write(path, lambda f: torch.save(state, f))


def restore_rng(rng: dict):
    torch.set_rng_state(rng["torch"])
    np.random.set_state(rng["numpy"])
    random.setstate(rng["python"])
    if rng["cuda"] is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])


class EvaluationLog:
    """evaluations.csv, one row per evaluation, flushed as it is written; on resume, rows past the checkpoint go."""

    def __init__(self, path: str, keep_until: int | None = None):
        self.path = path
        rows = []
        if keep_until is not None and os.path.exists(path):
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["global_step"]) <= keep_until]
        def write(f):
            f.write((",".join(CSV_FIELDS) + "\n").encode())
            for r in rows:
                f.write((",".join(r[k] for k in CSV_FIELDS) + "\n").encode())
        atomic_write(path, write)

    def append(self, row: dict):
        with open(self.path, "a") as f:
            f.write(",".join(f"{row[k]:.6g}" if isinstance(row[k], float) else str(row[k]) for k in CSV_FIELDS) + "\n")
            f.flush()
            os.fsync(f.fileno())


def run_config(args: Args, agent: Agent, env: gym.Env, target_dim: int, device) -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=os.path.dirname(os.path.abspath(__file__)),
                                capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    import mujoco
    params = {name: count_params(m) for name, m in (("actor", agent.actor), ("critics", agent.qf))}
    if agent.use_ofe:
        params.update({f"ofenet_{k}": count_params(m) for k, m in agent.feats.named_children()})
    return {
        "args": asdict(args), "command": sys.argv, "git_commit": commit, "device": str(device),
        "obs_dim": env.observation_space.shape[0], "act_dim": env.action_space.shape[0],
        "target_dim": target_dim if agent.learn_aux else None, "dim_z_o": agent.feats.dim_z_o,
        "dim_z_oa": agent.feats.dim_z_oa, "hidden_dims": agent.hidden_dims, "parameters": params,
        "checkpoint_bytes_when_full": checkpoint_bytes(args, env.observation_space.shape[0], env.action_space.shape[0]),
        "versions": {"python": sys.version.split()[0], "torch": torch.__version__, "gymnasium": gym.__version__,
                     "mujoco": mujoco.__version__, "numpy": np.__version__},
    }


def check_args(args: Args) -> dict:
    """Refuse contradictory or impossible settings before anything is built; returns the env kwargs."""
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as e:
        fail(f"--env-kwargs is not valid JSON ({e.msg}): {args.env_kwargs!r}")
    if not isinstance(env_kwargs, dict):
        fail(f"--env-kwargs must be a JSON object, not {args.env_kwargs!r}")
    ablations = [f for f in ("no_aux", "no_bn", "freeze_ofe") if getattr(args, f)]
    raw = [f for f in ("no_ofe", "same_params") if getattr(args, f)]
    if raw and ablations:
        fail(f"--{raw[0].replace('_', '-')} uses no OFENet, so --{ablations[0].replace('_', '-')} means nothing")
    if args.no_aux and args.freeze_ofe:
        fail("--freeze-ofe keeps the OFENet its pre-training gave, and --no-aux has no pre-training")
    if args.ofe_block == "densenet" and args.ofe_layers > 0 and args.ofe_units % args.ofe_layers:
        fail(f"--ofe-units ({args.ofe_units}) must be divisible by --ofe-layers ({args.ofe_layers})")
    if args.ofe_block == "resnet" and args.ofe_layers % 2:
        fail(f"--ofe-block resnet needs an even --ofe-layers (two per block), not {args.ofe_layers}")
    for name in ("ofe_layers", "ofe_units", "total_timesteps", "learning_starts", "batch_size", "ofe_batch_size",
                 "buffer_size", "eval_frequency", "eval_episodes", "log_frequency", "policy_delay"):
        if getattr(args, name) < 1:
            fail(f"--{name.replace('_', '-')} must be positive, not {getattr(args, name)}")
    if min(args.hidden_dims) < 1:
        fail(f"--hidden-dims must be positive, not {args.hidden_dims}")
    if args.ofe_pretrain_steps < 0 or args.checkpoint_frequency < 0:
        fail("--ofe-pretrain-steps and --checkpoint-frequency must not be negative")
    if args.resume and args.overwrite:
        fail("--resume continues a run and --overwrite replaces it: choose one")
    return env_kwargs


def main(args: Args) -> str:
    """Train one run; returns its directory."""
    env_kwargs = check_args(args)
    env = make_env(args.env_id, env_kwargs)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    target_dim = default_target_dim(env) if args.ofe_target_dim is None else args.ofe_target_dim
    if not 1 <= target_dim <= obs_dim:
        fail(f"--ofe-target-dim must lie in [1, {obs_dim}] for {args.env_id}, not {target_dim}")

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.torch_deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    device = torch.device("cuda" if args.cuda and torch.cuda.is_available() else "cpu")

    agent = Agent(args, obs_dim, act_dim, env.action_space.low, env.action_space.high, target_dim, device)
    rows = min(args.buffer_size, args.total_timesteps)
    try:
        rb = ReplayBuffer(rows, obs_dim, act_dim, device)
    except RuntimeError:  # torch's allocator refuses a buffer that memory cannot hold
        size = checkpoint_bytes(args, obs_dim, act_dim) / 2**30
        fail(f"no memory for a replay buffer of {rows} transitions ({size:.0f} GiB on {device}); lower --buffer-size")
    run_dir = prepare_run_dir(args, checkpoint_bytes(args, obs_dim, act_dim) if args.checkpoint_frequency else 0)
    ckpt_path = os.path.join(run_dir, "checkpoint.pt")

    progress = {"step": 0, "episode": 0, "wall_time": 0.0}
    log_means, eval_means = RunningMeans(), RunningMeans()  # losses for TensorBoard, aux loss for the CSV
    if args.resume:
        state = load_checkpoint(ckpt_path, args)
        agent.load_state_dict(state["agent"])
        rb.load_state_dict(state["replay"])
        restore_rng(state["rng"])
        progress = {k: state[k] for k in progress}
        log_means.load_state_dict(state["log_means"], device)
        eval_means.load_state_dict(state["eval_means"], device)
    else:
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump(run_config(args, agent, env, target_dim, device), f, indent=2)
    if args.track:
        try:
            import wandb
        except ImportError:
            fail("--track needs the wandb package: pip install wandb")
        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=asdict(args), name=os.path.basename(run_dir), dir=run_dir, resume="allow")
    from torch.utils.tensorboard import SummaryWriter

    # purge_step hides what a killed run logged after its checkpoint, so TensorBoard continues from it
    writer = SummaryWriter(run_dir, purge_step=progress["step"] + 1 if args.resume else None)
    evaluations = EvaluationLog(os.path.join(run_dir, "evaluations.csv"), progress["step"] if args.resume else None)
    eval_envs = [make_env(args.env_id, env_kwargs) for _ in range(args.eval_episodes)]
    print(f"{run_dir}: {args.env_id}, {'OFENet ' + args.ofe_block if agent.use_ofe else 'raw observations'}, "
          f"z_o {agent.feats.dim_z_o}-d, z_oa {agent.feats.dim_z_oa}-d, {device}", flush=True)

    t_start, t_interval, step_interval = time.time() - progress["wall_time"], time.time(), progress["step"]
    next_checkpoint = (progress["step"] // args.checkpoint_frequency + 1) * args.checkpoint_frequency \
        if args.checkpoint_frequency else None

    def reset():
        seed = seed_for(args.seed, 0, progress["episode"])
        env.action_space.seed(seed)
        return env.reset(seed=seed)[0]

    obs = reset()
    for step in range(progress["step"] + 1, args.total_timesteps + 1):
        # act and store (Algorithm 1, lines 2-4): uniformly random actions in the first learning_starts steps
        action = env.action_space.sample() if step <= args.learning_starts else agent.act(obs[None])[0]
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, action, reward, next_obs, terminated)
        obs = next_obs

        # learn: pre-train the OFENet once on the random-phase transitions, then one aux and one agent update a step
        if step == args.learning_starts and agent.learn_aux and args.ofe_pretrain_steps:
            t0 = time.time()
            losses = [agent.aux_update(rb.sample(args.ofe_batch_size)) for _ in range(args.ofe_pretrain_steps)]
            writer.add_scalar("losses/aux_loss", losses[-1].item(), step)
            print(f"pre-trained the OFENet: {len(losses)} updates, aux loss {losses[0].item():.4g} -> "
                  f"{losses[-1].item():.4g} in {time.time() - t0:.0f} s", flush=True)
        if step > args.learning_starts:
            if agent.learn_aux and not args.freeze_ofe:
                aux = {"aux_loss": agent.aux_update(rb.sample(args.ofe_batch_size))}
                log_means.add(aux)
                eval_means.add(aux)
            log_means.add(agent.update(rb.sample(args.batch_size)))

        if step % args.log_frequency == 0 and log_means.counts:
            means = log_means.pop()  # the one host sync of the interval
            bad = [k for k, v in means.items() if not math.isfinite(v)]
            if bad:
                kept = f"the last good checkpoint is kept in {ckpt_path}" if os.path.exists(ckpt_path) else \
                    "no checkpoint was written"
                fail(f"non-finite {', '.join(bad)} between steps {step - args.log_frequency} and {step}; {kept}")
            for k, v in means.items():
                writer.add_scalar(f"losses/{k}", v, step)

        if step % args.eval_frequency == 0 or step == args.total_timesteps:
            now = time.time()  # SPS of the training alone: the evaluation comes after
            sps = (step - step_interval) / (now - t_interval)
            seeds = [seed_for(args.seed, 1, step, i) for i in range(len(eval_envs))]
            returns, lengths = evaluate(agent, eval_envs, seeds)
            aux_loss = eval_means.pop().get("aux_loss", "")
            row = {"global_step": step, "return_mean": float(returns.mean()), "return_std": float(returns.std()),
                   "length_mean": float(lengths.mean()), "aux_loss": aux_loss, "sps": sps,
                   "wall_time_s": time.time() - t_start}
            evaluations.append(row)
            writer.add_scalar("charts/step_score", row["return_mean"], step)
            writer.add_scalar("charts/SPS", sps, step)
            eta = (args.total_timesteps - step) / max(sps, 1e-9)
            aux_text = ""
            if aux_loss != "":  # a working OFENet explains most of its target's variance
                target_var = rb.target_variance(target_dim)
                writer.add_scalar("losses/aux_target_var", target_var, step)
                aux_text = f" | aux loss {row['aux_loss']:.4g} (target variance {target_var:.4g})"
            print(f"step {step}/{args.total_timesteps} | {sps:.0f} SPS | step score {row['return_mean']:.1f}"
                  f"{aux_text} | ETA {time.strftime('%H:%M:%S', time.gmtime(eta))}", flush=True)
            t_interval, step_interval = time.time(), step

        if terminated or truncated:
            writer.add_scalar("charts/episodic_return", info["episode"]["r"], step)
            writer.add_scalar("charts/episodic_length", info["episode"]["l"], step)
            progress["episode"] += 1
            # Checkpoints fall on episode boundaries: the next episode's reset is seeded, so no env state is lost.
            if next_checkpoint and step >= next_checkpoint and step < args.total_timesteps:
                progress.update(step=step, wall_time=time.time() - t_start)
                save_checkpoint(ckpt_path, agent, rb, {**progress, "log_means": log_means.state_dict(),
                                                       "eval_means": eval_means.state_dict()}, args)
                next_checkpoint += args.checkpoint_frequency
            obs = reset()

    model = {"args": asdict(args), "obs_dim": obs_dim, "act_dim": act_dim, "target_dim": target_dim,
             "hidden_dims": agent.hidden_dims, **{k: m.state_dict() for k, m in agent.modules().items()}}
    atomic_write(os.path.join(run_dir, "model.pt"), lambda f: torch.save(model, f))
    writer.close()
    env.close()
    for e in eval_envs:
        e.close()
    return run_dir


if __name__ == "__main__":
    main(tyro.cli(Args, config=(tyro.conf.FlagCreatePairsOff,)))
