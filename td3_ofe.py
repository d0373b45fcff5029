"""TD3 with an OFENet feature extractor (Ota et al., ICML 2020, sections 4 and 5; Table 1's TD3 columns).

The OFENet maps an observation o to z_o = phi_o(o) and an observation-action pair to
z_oa = phi_oa([z_o, a]), each 240 units wider than its input, and learns both online by
predicting the next observation from z_oa. The TD3 actor reads z_o, the twin critics read z_oa;
the target actor and critics read the features of the next observation.

    python td3_ofe.py --env-id Walker2d-v4 --ofe-layers 6
    python td3_ofe.py --env-id Hopper-v4 --no-ofe          # TD3 on raw observations
"""

import copy
import math
import os
from dataclasses import asdict, dataclass
from typing import Annotated, Literal

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro

import run_utils as ru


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
    # a flag of --no- form: its help shows the flag's default (not given), not the field's True
    torch_deterministic: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = True
    """--no-torch-deterministic lets PyTorch pick non-deterministic algorithms (by default it uses deterministic
    ones: the same seed gives the same results on CPU)"""
    cuda: bool = False
    """train on CUDA when it is available"""
    compile: bool = False
    """torch.compile the loss computations (eager where compilation is unavailable)"""
    threads: int = 1
    """torch threads for intra-op parallelism (0: PyTorch's default, one per core; docs/speed.md says why 1)"""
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
    no_ofe: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = False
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
    """entries of the next observation to predict (None: all but trailing contact forces)"""
    ofe_pretrain_steps: int = 10_000
    """auxiliary updates on the random-phase transitions before the agent starts"""
    ofe_lr: float = 3e-4
    """Adam learning rate of the OFENet"""
    ofe_batch_size: int = 256
    """minibatch size of the auxiliary update"""
    no_aux: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = False
    """ablation: no auxiliary loss; the critics' loss trains the OFENet"""
    no_bn: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = False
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
    capture_video: bool = False
    """film the first episode of every evaluation into videos/step<N>.mp4 in the run directory (the [video] extra)"""
    log_frequency: int = 1_000
    """steps between loss logs (and non-finite checks)"""
    output_dir: str | None = None
    """run directory (None: runs/{env_id}__{exp_name}__{seed}__{unix time})"""
    checkpoint_frequency: int = 50_000
    """steps between checkpoints of the whole training state (0: none); the replay dominates their size, (2 obs_dim +
    act_dim + 2) x 4 bytes a transition: 108 MB for Hopper, 0.9 GB for Ant (111-d), 3.1 GB for Humanoid at 1M"""
    resume: bool = False
    """continue the run in --output-dir from its checkpoint"""
    overwrite: bool = False
    """replace the results of an earlier run in --output-dir"""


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
            self.feats = ru.RawFeatures(obs_dim, act_dim).to(device)
            if args.same_params:
                ofe = OFENet(obs_dim, act_dim, target_dim, args.ofe_layers, args.ofe_units, args.ofe_activation,
                             args.ofe_block, batchnorm=not args.no_bn)
                hidden = ru.same_params_widths(obs_dim, act_dim, ru.count_params(ofe.phi_o), ofe.dim_z_o, hidden)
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
            self.critic_targets = ru.compiled(self.critic_targets)
            self.ofe_loss = ru.compiled(self.ofe_loss) if self.learn_aux else None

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
        """The TD loss of both critics (Algorithm 1, lines 8-10); also returns what the actor's loss reads."""
        for_actor, z_oa, q_target = self.critic_targets(obs, act, rew, next_obs, term)
        if self.args.no_aux:  # the critics' loss trains the OFENet, so this is the one pass in train() mode
            self.feats.train()
            z_oa = self.feats.encode_obs_action(obs, act)
            self.feats.eval()
        return (self.qf(z_oa) - q_target).pow(2).mean(1).sum(), for_actor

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

        with ru.frozen(self.qf, self.feats):  # the actor's loss needs dQ/da only, not the weights' gradients
            actor_loss = self.actor_loss(z_o)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        with torch.no_grad():
            for net, target in ((self.qf, self.qf_target), (self.actor, self.actor_target)):
                torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), self.args.tau)
        return {"qf_loss": qf_loss.detach(), "actor_loss": actor_loss.detach()}

    @torch.no_grad()
    def diagnose(self, episodes: list) -> dict:
        """What tells curves apart, on an evaluation's episodes (no update has seen them): the auxiliary loss on
        them (eval-mode BatchNorm, as the agent's features), and the critics' mean Q of their state-action pairs
        beside the discounted return that followed (over-estimation when Q is the larger)."""
        t = lambda k: torch.as_tensor(np.concatenate([e[k] for e in episodes]), device=self.device)
        obs, act, next_obs = t("obs"), t("act"), t("next_obs")
        out = {}
        if self.learn_aux:
            out["heldout_aux_loss"] = self.feats.aux_loss(obs, act, next_obs).item()
        # A time-out cuts the return short: keep the steps whose cut-off tail weighs under gamma^300 (0.05 at 0.99).
        keep = np.concatenate([np.ones(len(e["rew"]), bool) if e["term"][-1] else
                               np.arange(len(e["rew"]), 0, -1) >= 300 for e in episodes])
        if keep.any():
            g = np.concatenate([ru.discounted_returns(e["rew"], self.args.gamma) for e in episodes])
            q = self.qf(self.feats.encode_action(self.feats.encode_obs(obs), act)).min(0).values.cpu().numpy()
            out["q_eval"], out["return_eval"] = float(q[keep].mean()), float(g[keep].mean())
        return out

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


def checkpoint_bytes(args: Args, obs_dim: int, act_dim: int) -> int:
    """A checkpoint's size once the replay is full (it dominates): 4 bytes per stored float."""
    rows = min(args.buffer_size, args.total_timesteps)
    return rows * (2 * obs_dim + act_dim + 2) * 4 + 64 * 2**20


def run_facts(agent: Agent, obs_dim: int, act_dim: int, target_dim: int, device, ckpt_bytes: int) -> dict:
    """What config.json records of this run beside its arguments."""
    params = {name: ru.count_params(m) for name, m in (("actor", agent.actor), ("critics", agent.qf))}
    if agent.use_ofe:
        params.update({f"ofenet_{k}": ru.count_params(m) for k, m in agent.feats.named_children()})
    return {"device": str(device), "obs_dim": obs_dim, "act_dim": act_dim,
            "target_dim": target_dim if agent.learn_aux else None, "dim_z_o": agent.feats.dim_z_o,
            "dim_z_oa": agent.feats.dim_z_oa, "hidden_dims": agent.hidden_dims, "parameters": params,
            "checkpoint_bytes_when_full": ckpt_bytes}


def check_args(args: Args) -> dict:
    """Refuse contradictory or impossible settings before anything is built; returns the env kwargs."""
    if min(args.hidden_dims) < 1:
        ru.fail(f"--hidden-dims must be positive, not {args.hidden_dims}")
    positive = ("ofe_layers", "ofe_units", "total_timesteps", "learning_starts", "batch_size", "ofe_batch_size",
                "buffer_size", "eval_frequency", "eval_episodes", "log_frequency", "policy_delay")
    return ru.check_flags(asdict(args), positive, ("ofe_pretrain_steps",), "learning_starts",
                          ("ofe_pretrain_steps", "ofe_batch_size"))


@ru.one_line_errors
def main(args: Args) -> str:
    """Train one run (the paper's Algorithm 1); returns its directory."""
    env_kwargs = check_args(args)
    env = ru.make_env(args.env_id, env_kwargs)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    target_dim = ru.target_dim_for(env, args.ofe_target_dim)
    device = ru.seed_torch(args.seed, args.threads, args.torch_deterministic, args.cuda)
    agent = Agent(args, obs_dim, act_dim, env.action_space.low, env.action_space.high, target_dim, device)
    rb = ru.ReplayBuffer(min(args.buffer_size, args.total_timesteps), obs_dim, act_dim, device)
    ckpt_bytes = checkpoint_bytes(args, obs_dim, act_dim)
    run = ru.Run(asdict(args), ckpt_bytes)

    start, episode = 0, 0
    log_means, eval_means = ru.RunningMeans(), ru.RunningMeans()  # losses for TensorBoard, aux loss for the CSV
    if args.resume:
        state = run.load_checkpoint()
        agent.load_state_dict(state["agent"])
        rb.load_state_dict(state["replay"])
        start, episode = state["step"], state["episode"]
        log_means.load_state_dict(state["log_means"], device)
        eval_means.load_state_dict(state["eval_means"], device)
    run.start(start, None if args.resume else run_facts(agent, obs_dim, act_dim, target_dim, device, ckpt_bytes),
              f"{'OFENet ' + args.ofe_block if agent.use_ofe else 'raw observations'}, z_o {agent.feats.dim_z_o}-d, "
              f"z_oa {agent.feats.dim_z_oa}-d, {device}", args.learning_starts)
    eval_envs = [ru.make_env(args.env_id, env_kwargs, render=args.capture_video and i == 0)
                 for i in range(args.eval_episodes)]

    def reset():
        seed = ru.seed_for(args.seed, 0, episode)
        env.action_space.seed(seed)
        return env.reset(seed=seed)[0]

    obs = reset()
    for step in range(start + 1, args.total_timesteps + 1):
        # act and store (Algorithm 1, lines 2-4): uniformly random actions in the first learning_starts steps
        action = env.action_space.sample() if step <= args.learning_starts else agent.act(obs[None])[0]
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, action, reward, next_obs, terminated)
        obs = next_obs

        # learn: pre-train the OFENet once on the random-phase transitions, then one aux and one agent update a step
        if step == args.learning_starts and agent.learn_aux and args.ofe_pretrain_steps:
            run.pretrain(step, args.ofe_pretrain_steps, lambda: agent.aux_update(rb.sample(args.ofe_batch_size)))
        if step > args.learning_starts:
            if agent.learn_aux and not args.freeze_ofe:
                aux = {"aux_loss": agent.aux_update(rb.sample(args.ofe_batch_size))}
                log_means.add(aux)
                eval_means.add(aux)
            log_means.add(agent.update(rb.sample(args.batch_size)))

        if step % args.log_frequency == 0 and log_means.counts:  # the one host sync of the interval
            run.log(step, log_means.pop(), f"between steps {step - args.log_frequency} and {step}")
        if step % args.eval_frequency == 0 or step == args.total_timesteps:
            aux_loss = eval_means.pop().get("aux_loss", "")
            run.evaluate(step, lambda o: agent.act(o, deterministic=True), eval_envs, aux_loss,
                         lambda: rb.next_obs()[:, :target_dim].var(0).mean().item(),
                         diagnose=agent.diagnose)
        run.heartbeat(step)
        if terminated or truncated:
            run.log_episode(step, info["episode"]["r"], info["episode"]["l"])
            episode += 1
            # Checkpoints fall on episode boundaries: the next episode's reset is seeded, so no env state is lost.
            if run.checkpoint_due(step):
                run.save_checkpoint(step, agent.modules(), {
                    "agent": agent.state_dict(), "replay": rb.state_dict(), "episode": episode,
                    "log_means": log_means.state_dict(), "eval_means": eval_means.state_dict()})
            obs = reset()

    return run.finish({"script": os.path.basename(__file__), "obs_dim": obs_dim, "act_dim": act_dim,
                       "target_dim": target_dim, "hidden_dims": agent.hidden_dims,
                       **{k: m.state_dict() for k, m in agent.modules().items()}},
                      [env, *eval_envs], args.total_timesteps, log_means.pop())  # checked finite first


if __name__ == "__main__":
    main(ru.cli(Args))
