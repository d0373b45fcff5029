"""PPO with an OFENet feature extractor (Ota et al., ICML 2020, sections 4 and 5; Table 1's PPO columns).

With PPO the OFENet has no action branch: z_o = phi_o(o) is 240 units wider than the (running-
normalised) observation, and f_pred predicts the next normalised observation from z_o alone.
The actor and the critic read z_o. The OFENet keeps its own replay of past on-policy transitions and,
after each rollout and before PPO's epochs on it, makes `horizon` auxiliary updates on it; it is
pre-trained on the random phase's transitions, kept apart. This is the order of the authors' release.

    python ppo_ofe.py --env-id Walker2d-v4 --ofe-layers 6
    python ppo_ofe.py --env-id Hopper-v4 --no-ofe          # PPO on raw observations
    python ppo_ofe.py --env-id Hopper-v4 --ofe-units 60    # one of the README's three options for PPO (OFE)
"""

import math
import os
import sys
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

    # PPO (Schulman et al. 2017), as the authors' release ran it
    num_envs: int = 1
    """environments stepped side by side (the paper: 1)"""
    horizon: int = 2048
    """steps of each environment per rollout"""
    minibatch_size: int = 64
    """transitions per PPO minibatch; it must divide a rollout (--horizon x --num-envs)"""
    update_epochs: int = 10
    """passes over each rollout"""
    learning_rate: float = 3e-4
    """Adam learning rate of the actor, its log-std and the critic"""
    gamma: float = 0.995
    """discount factor"""
    gae_lambda: float = 0.97
    """lambda of the generalised advantage estimate"""
    clip_coef: float = 0.2
    """PPO's clipping of the probability ratio"""
    hidden_dim: int = 64
    """units in each of the two tanh hidden layers of the actor and the critic"""
    log_std_init: float = -0.5
    """initial value of the state-independent log standard deviation of the policy"""
    obs_clip: float = 5.0
    """normalised observations are clipped to [-obs_clip, obs_clip]"""
    learning_starts: int = 10_000
    """steps of uniformly random actions before the first rollout: the OFENet's pre-training data"""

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
    """auxiliary updates on the random-phase transitions before the first rollout"""
    ofe_lr: float = 3e-4
    """Adam learning rate of the OFENet"""
    ofe_batch_size: int = 256
    """minibatch size of the auxiliary update"""
    ofe_pretrain_batch_size: int = 64
    """minibatch size of the pre-training updates (the release's 64)"""
    ofe_buffer_size: int = 1_000_000
    """capacity of the OFENet's own replay of past transitions"""
    no_aux: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = False
    """ablation: no auxiliary loss; the critic's loss trains the OFENet"""
    no_bn: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = False
    """ablation: no BatchNorm in the OFENet"""
    freeze_ofe: bool = False
    """ablation: train the OFENet during pre-training only"""
    ofe_standardize: bool = False
    """diagnostic, not the paper's: standardise each unit of z_o by running statistics of the rollouts' features
    (updated before PPO's epochs, as the normaliser is; frozen at evaluation, saved in model.pt)"""
    same_params: bool = False
    """ablation: raw observations, hidden widths raised to OFE-PPO's actor parameter count"""

    # Diagnostics of why PPO (OFE) trails PPO on Hopper and Walker2d (issue 19); the defaults are the release's
    actor_input: Literal["z_o", "obs"] = "z_o"
    """what the actor reads: z_o (the paper's), or only the normalised observation, which z_o carries as its last
    entries (the OFENet still trains as usual)"""
    critic_input: Literal["z_o", "obs"] = "z_o"
    """what the critic reads: z_o (the paper's), or only the normalised observation"""
    value_epochs: int | None = None
    """passes of the value loss over each rollout, the first of the --update-epochs passes (None: all of them,
    as in the release)"""
    ofe_updates_per_rollout: int | None = None
    """auxiliary updates after each rollout, before PPO's epochs (None: --horizon, as in the release); 256 is one
    of the README's three options: the features drift less and PPO (OFE) matched PPO on Hopper and Walker2d"""
    ofe_pretrain_normalized: bool = False
    """fit the normaliser to the random phase's observations, then pre-train the OFENet on normalised ones (the
    release pre-trains on raw observations and then feeds normalised ones)"""

    # Evaluation and output
    eval_frequency: int = 5_000
    """steps between evaluations (one more at the end)"""
    eval_episodes: int = 10
    """episodes of the deterministic policy per evaluation"""
    capture_video: bool = False
    """film the first episode of every evaluation into videos/step<N>.mp4 in the run directory (the [video] extra)"""
    output_dir: str | None = None
    """run directory (None: runs/{env_id}__{exp_name}__{seed}__{unix time})"""
    checkpoint_frequency: int = 50_000
    """steps between checkpoints of the whole training state, at rollout ends (0: none); the OFENet's replay
    dominates their size, (2 obs_dim + act_dim + 2) x 4 bytes a transition: 108 MB for Hopper at 1M"""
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


class ObsNormalizer(nn.Module):
    """Running mean and variance of observations (Chan et al.'s parallel update), clipped normalisation; updated
    after each rollout, before PPO's epochs on it, from on-policy observations only; eps = 1e-2: the release's."""

    def __init__(self, obs_dim: int, clip: float, eps: float = 1e-2):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(obs_dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, obs):
        obs = obs.to(torch.float64)
        n, mean, var = obs.shape[0], obs.mean(0), obs.var(0, unbiased=False)
        total, delta = self.count + n, mean - self.mean
        self.var.copy_((self.var * self.count + var * n + delta.pow(2) * self.count * n / total) / total)
        self.mean.add_(delta * n / total)
        self.count.copy_(total)

    def forward(self, obs):
        z = (obs - self.mean.float()) / (self.var.float() + self.eps).sqrt()
        return z.clamp(-self.clip, self.clip)


def mlp(in_dim: int, hidden: tuple, out_dim: int, out_std: float) -> nn.Sequential:
    """tanh MLP with orthogonal initialisation (as in PPO's baselines code); last layer scaled by out_std."""
    sizes = (in_dim, *hidden)
    layers = [m for a, b in zip(sizes[:-1], sizes[1:]) for m in (nn.Linear(a, b), nn.Tanh())]
    layers.append(nn.Linear(sizes[-1], out_dim))
    for layer in layers[::2]:
        nn.init.orthogonal_(layer.weight, out_std if layer is layers[-1] else math.sqrt(2))
        nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Gaussian policy on z_o with a state-independent log standard deviation."""

    def __init__(self, in_dim: int, act_dim: int, hidden: tuple, log_std_init: float, action_low, action_high):
        super().__init__()
        self.mean = mlp(in_dim, hidden, act_dim, out_std=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))
        low, high = (torch.as_tensor(x, dtype=torch.float32) for x in (action_low, action_high))
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)

    def log_prob(self, z_o, action):
        """log pi(action | z_o), and the policy's entropy."""
        mean, log_std = self.mean(z_o), self.log_std.expand(action.shape)
        log_prob = -0.5 * ((action - mean) / log_std.exp()).pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        return log_prob.sum(-1), (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)

    def sample(self, z_o):
        mean = self.mean(z_o)
        action = mean + self.log_std.exp() * torch.randn_like(mean)
        return action, self.log_prob(z_o, action)[0]

    def deterministic(self, z_o):
        return self.mean(z_o)

    def to_env(self, action):
        """The action the environment receives. The policy lives in unit space, as in the authors' release: its
        sample is clipped to [-1, 1] and then scaled to the task's range (Humanoid's is +-0.4); the unclipped unit
        sample is what PPO's ratios use."""
        return self.action_bias + self.action_scale * action.clamp(-1.0, 1.0)


class Agent:
    """PPO (clipped surrogate, GAE, advantage normalisation) on OFENet features."""

    def __init__(self, args: Args, obs_dim: int, act_dim: int, action_low, action_high, target_dim: int, device):
        self.args, self.device = args, device
        self.use_ofe = not (args.no_ofe or args.same_params)
        self.learn_aux = self.use_ofe and not args.no_aux  # the OFENet learns its auxiliary task
        hidden = (args.hidden_dim, args.hidden_dim)
        if self.use_ofe:  # no action branch: f_pred reads z_o
            self.feats = OFENet(obs_dim, act_dim, 0 if args.no_aux else target_dim, args.ofe_layers, args.ofe_units,
                                args.ofe_activation, args.ofe_block, batchnorm=not args.no_bn,
                                action_branch=False).to(device)
        else:
            self.feats = ru.RawFeatures(obs_dim, act_dim).to(device)
            if args.same_params:
                ofe = OFENet(obs_dim, act_dim, target_dim, args.ofe_layers, args.ofe_units, args.ofe_activation,
                             args.ofe_block, batchnorm=not args.no_bn, action_branch=False)
                hidden = ru.same_params_widths(obs_dim, act_dim, ru.count_params(ofe.phi_o), ofe.dim_z_o, hidden)
        self.hidden_dims = hidden
        self.normalizer = ObsNormalizer(obs_dim, args.obs_clip).to(device)
        self.z_norm = ObsNormalizer(self.feats.dim_z_o, args.obs_clip).to(device) if args.ofe_standardize else None
        in_dim = {"z_o": self.feats.dim_z_o, "obs": obs_dim}
        self.actor = Actor(in_dim[args.actor_input], act_dim, hidden, args.log_std_init, action_low,
                           action_high).to(device)
        self.critic = mlp(in_dim[args.critic_input], hidden, 1, out_std=1.0).to(device)

        # Under no-aux the critic's loss trains the OFENet, with the agent's optimiser.
        params = [*self.actor.parameters(), *self.critic.parameters()]
        params += list(self.feats.parameters()) if args.no_aux else []
        self.optimizer = torch.optim.Adam(params, lr=args.learning_rate, fused=True)
        self.ofe_optimizer = torch.optim.Adam(self.feats.parameters(), lr=args.ofe_lr, fused=True) \
            if self.learn_aux else None
        self.ofe_loss = self.feats.aux_loss if self.learn_aux else None
        if args.compile:
            self.ofe_loss = ru.compiled(self.ofe_loss) if self.learn_aux else None

    def encode(self, obs_n):
        """z_o of normalised observations (standardised with --ofe-standardize)."""
        z_o = self.feats.encode_obs(obs_n)
        return z_o if self.z_norm is None else self.z_norm(z_o)

    def inputs(self, obs_n, z_o):
        """What the actor and the critic read: z_o, or the normalised observation (--actor-input, --critic-input)."""
        pick = {"z_o": z_o, "obs": obs_n}
        return pick[self.args.actor_input], pick[self.args.critic_input]

    @torch.no_grad()
    def features(self, obs):
        """The actor's and the critic's inputs for raw observations: normalised, then through the OFENet in eval()
        mode."""
        obs_n = self.normalizer(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
        return self.inputs(obs_n, self.encode(obs_n))

    @torch.no_grad()
    def value(self, obs):
        return self.critic(self.features(obs)[1]).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        x_actor = self.features(obs)[0]
        action = self.actor.deterministic(x_actor) if deterministic else self.actor.sample(x_actor)[0]
        return self.actor.to_env(action).cpu().numpy()

    def aux_update(self, batch, normalize: bool = True):
        """One step on the auxiliary loss: predict the next normalised observation from z_o. Pre-training, as in
        the authors' release, reads the random phase's observations unnormalised (normalize=False)."""
        obs, act, _, next_obs, _ = batch
        if normalize:
            obs, next_obs = self.normalizer(obs), self.normalizer(next_obs)
        self.feats.train()  # batch statistics here, and only here
        aux_loss = self.ofe_loss(obs, act, next_obs)
        self.feats.eval()
        self.ofe_optimizer.zero_grad(set_to_none=True)
        aux_loss.backward()
        self.ofe_optimizer.step()
        return aux_loss.detach()

    def update(self, rollout: dict):
        """PPO's epochs over one rollout (normalised observations, actions, log-probs, advantages, returns)."""
        args, n = self.args, len(rollout["obs"])
        adv = (rollout["adv"] - rollout["adv"].mean()) / (rollout["adv"].std() + 1e-8)  # per rollout
        losses = ru.RunningMeans()
        with torch.no_grad():  # the features do not change during the epochs: one pass for the whole rollout
            if self.z_norm is not None:
                self.z_norm.update(self.feats.encode_obs(rollout["obs"]))
            x_actor_all, x_critic_all = self.inputs(rollout["obs"], self.encode(rollout["obs"]))
            # the actor before its epochs, on the features the normaliser and the OFENet have just moved
            logp_before = self.actor.log_prob(x_actor_all, rollout["act"])[0]
        value_epochs = args.update_epochs if args.value_epochs is None else args.value_epochs
        for epoch in range(args.update_epochs):
            for idx in torch.randperm(n, device=self.device).split(args.minibatch_size):
                obs, act, x_actor, x_critic = rollout["obs"][idx], rollout["act"][idx], x_actor_all[idx], \
                    x_critic_all[idx]
                if args.no_aux and args.critic_input == "z_o":  # the critic's loss trains the OFENet: its one pass
                    self.feats.train()                             # in train() mode
                    x_critic = self.encode(obs)
                    self.feats.eval()
                log_prob, entropy = self.actor.log_prob(x_actor, act)
                ratio = (log_prob - rollout["logp"][idx]).exp()
                policy_loss = -torch.min(ratio * adv[idx], ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                                         * adv[idx]).mean()
                loss = policy_loss
                if epoch < value_epochs:
                    value_loss = (self.critic(x_critic).squeeze(-1) - rollout["ret"][idx]).pow(2).mean()
                    loss = loss + value_loss
                    losses.add({"value_loss": value_loss.detach()})
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - ratio.log()).mean()
                    clipfrac = ((ratio - 1).abs() > args.clip_coef).float().mean()
                losses.add({"policy_loss": policy_loss.detach(), "entropy": entropy.mean().detach(),
                            "approx_kl": approx_kl, "clipfrac": clipfrac})
        with torch.no_grad():  # the critic's fit to the returns it has just been trained on
            fitted = explained_variance(self.critic(x_critic_all).squeeze(-1), rollout["ret"])
            logp_after = self.actor.log_prob(x_actor_all, rollout["act"])[0]
        if fitted is not None:
            losses.add({"value_ev_fitted": fitted})
        # How far the update moved the policy from the one that collected the rollout, on the steps before a fall
        # and on the others: the whole update (policy_kl), the features' drift alone (the normaliser's and the
        # OFENet's updates under the old actor: policy_kl_features) and the actor's epochs alone on the new
        # features (policy_kl_actor). Each is the k3 estimate (r - 1) - log r on the rollout's actions, which the
        # collecting policy drew: unbiased for the first two, an approximation for the actor's.
        near = rollout.get("near", torch.zeros_like(logp_after, dtype=torch.bool))
        any_near, all_near = bool(near.any()), bool(near.all())  # two host syncs per rollout, not six
        for name, logp_to, logp_from in (("policy_kl", logp_after, rollout["logp"]),
                                         ("policy_kl_features", logp_before, rollout["logp"]),
                                         ("policy_kl_actor", logp_after, logp_before)):
            ratio = (logp_to - logp_from).exp()
            kl = (ratio - 1) - ratio.log()
            if any_near:
                losses.add({f"{name}_before_term": kl[near].mean()})
            if not all_near:
                losses.add({f"{name}_other": kl[~near].mean()})
        return {k: v / losses.counts[k] for k, v in losses.sums.items()}

    def modules(self):
        z_norm = {} if self.z_norm is None else {"z_norm": self.z_norm}
        return {"feats": self.feats, "normalizer": self.normalizer, **z_norm, "actor": self.actor,
                "critic": self.critic}

    def optimizers(self):
        opts = {"agent": self.optimizer, "ofe": self.ofe_optimizer}
        return {k: v for k, v in opts.items() if v is not None}

    def state_dict(self):
        return {"modules": {k: m.state_dict() for k, m in self.modules().items()},
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()}}

    def load_state_dict(self, state):
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])


def advantages_and_returns(rew, val, ended, bootstrap, gamma: float, lam: float):
    """GAE(gamma, lam) advantages and discounted returns-to-go of a rollout, shapes (T, num_envs).

    val[t] = V(o_t); ended[t]: the episode ended after step t; bootstrap[t]: the value that follows step t
    where the rollout cannot see it: 0 after a termination, V(final observation) after a time-out,
    V(o_T) after the rollout's last step, and unused otherwise.
    """
    adv, ret = torch.zeros_like(rew), torch.zeros_like(rew)
    next_adv, next_ret = torch.zeros_like(rew[0]), torch.zeros_like(rew[0])
    for t in reversed(range(len(rew))):
        # nothing of the next step belongs to this trajectory after an episode's end or the rollout's last step
        cut = ended[t] if t + 1 < len(rew) else torch.ones_like(ended[t])
        next_val = torch.where(cut, bootstrap[t], val[t + 1] if t + 1 < len(rew) else bootstrap[t])
        delta = rew[t] + gamma * next_val - val[t]
        next_adv = adv[t] = delta + gamma * lam * torch.where(cut, 0.0, next_adv)
        next_ret = ret[t] = rew[t] + gamma * torch.where(cut, bootstrap[t], next_ret)
    return adv, ret


def explained_variance(val, ret):
    """1 - Var(ret - val) / Var(ret): 1 for a perfect critic, 0 for a constant one; None where ret is constant."""
    var = ret.var()
    return None if var.item() == 0 else 1 - (ret - val).var() / var


def before_termination(term, before: int = 20):
    """The mask of the `before` steps that end in a termination (a fall), shapes (T, num_envs)."""
    near = torch.zeros_like(term)
    for t, i in term.nonzero().tolist():
        near[max(t - before + 1, 0): t + 1, i] = True
    return near


def value_fit(val, ret, near) -> dict:
    """How well the critic that collected a rollout predicts its returns (shapes (T, num_envs)); it has not trained
    on this rollout yet. Its explained variance, and its mean absolute error on the steps before a termination (a
    fall: `near`, from before_termination) and on the others."""
    err = (val - ret).abs()
    stats = {"value_ev_new": explained_variance(val, ret)}
    if near.any():
        stats["value_err_before_term"] = err[near].mean()
    if not near.all():
        stats["value_err_other"] = err[~near].mean()
    return {k: v for k, v in stats.items() if v is not None}


def checkpoint_bytes(args: Args, obs_dim: int, act_dim: int) -> int:
    """A checkpoint's size once the OFENet's replay is full (it dominates): 4 bytes per stored float."""
    rows = 0 if args.no_ofe or args.same_params or args.no_aux else min(args.ofe_buffer_size, args.total_timesteps)
    return rows * (2 * obs_dim + act_dim + 2) * 4 + 64 * 2**20


def run_facts(agent: Agent, obs_dim: int, act_dim: int, target_dim: int, device, ckpt_bytes: int) -> dict:
    """What config.json records of this run beside its arguments."""
    params = {name: ru.count_params(m) for name, m in (("actor", agent.actor), ("critic", agent.critic))}
    if agent.use_ofe:
        params.update({f"ofenet_{k}": ru.count_params(m) for k, m in agent.feats.named_children()})
    return {"device": str(device), "obs_dim": obs_dim, "act_dim": act_dim,
            "target_dim": target_dim if agent.learn_aux else None, "dim_z_o": agent.feats.dim_z_o,
            "dim_z_oa": agent.feats.dim_z_oa, "hidden_dims": agent.hidden_dims, "parameters": params,
            "checkpoint_bytes_when_full": ckpt_bytes}


def check_args(args: Args) -> dict:
    """Refuse contradictory or impossible settings before anything is built; returns the env kwargs."""
    positive = ("ofe_layers", "ofe_units", "total_timesteps", "minibatch_size", "ofe_batch_size", "ofe_buffer_size",
                "ofe_pretrain_batch_size", "eval_frequency", "eval_episodes", "hidden_dim", "num_envs", "horizon",
                "update_epochs")
    if args.ofe_standardize and (args.no_ofe or args.same_params):
        ru.fail("--ofe-standardize standardises the OFENet's features, and this run has none")
    if args.value_epochs is not None and not 1 <= args.value_epochs <= args.update_epochs:
        ru.fail(f"--value-epochs must lie in [1, --update-epochs={args.update_epochs}], not {args.value_epochs}")
    if args.ofe_updates_per_rollout is not None and args.ofe_updates_per_rollout < 0:
        ru.fail(f"--ofe-updates-per-rollout must not be negative, not {args.ofe_updates_per_rollout}")
    learns_aux = not (args.no_ofe or args.same_params or args.no_aux)
    if args.ofe_pretrain_normalized and not learns_aux:
        ru.fail("--ofe-pretrain-normalized changes the OFENet's pre-training, and this run has none")
    random_phase = "learning_starts" if learns_aux else None
    env_kwargs = ru.check_flags(asdict(args), positive, ("ofe_pretrain_steps", "learning_starts"), random_phase,
                                ("ofe_pretrain_steps", "ofe_pretrain_batch_size"))
    rollout = args.horizon * args.num_envs
    if rollout % args.minibatch_size:  # else a short last minibatch takes a full step
        ru.fail(f"--minibatch-size ({args.minibatch_size}) must divide a rollout, --horizon x --num-envs "
                f"({args.horizon} x {args.num_envs} = {rollout})")
    return env_kwargs


@ru.one_line_errors
def main(args: Args) -> str:
    """Train one run (the paper's Algorithm 1, as the authors' release ran it for PPO); returns its directory."""
    env_kwargs = check_args(args)
    envs = [ru.make_env(args.env_id, env_kwargs) for _ in range(args.num_envs)]
    obs_dim, act_dim = envs[0].observation_space.shape[0], envs[0].action_space.shape[0]
    target_dim = ru.target_dim_for(envs[0], args.ofe_target_dim)
    device = ru.seed_torch(args.seed, args.threads, args.torch_deterministic, args.cuda)
    agent = Agent(args, obs_dim, act_dim, envs[0].action_space.low, envs[0].action_space.high, target_dim, device)
    random_steps = args.learning_starts if agent.learn_aux else 0  # the random phase feeds pre-training only
    # As in the authors' release, pre-training draws from a buffer of its own (the random phase's transitions);
    # the OFENet's replay and the normaliser only ever see on-policy data.
    rb, flag = None, "--ofe-buffer-size"
    pretrain_rb = ru.ReplayBuffer(min(random_steps, args.total_timesteps) + args.num_envs, obs_dim, act_dim, device,
                                  flag) if random_steps else None
    if agent.learn_aux and not args.freeze_ofe:  # raw transitions, normalised when sampled
        rows = max(min(args.ofe_buffer_size, args.total_timesteps - random_steps), 0) + args.num_envs
        rb = ru.ReplayBuffer(rows, obs_dim, act_dim, device, flag)
    ckpt_bytes = checkpoint_bytes(args, obs_dim, act_dim)
    run = ru.Run(asdict(args), ckpt_bytes, flag)

    step = 0
    log_means, eval_means = ru.RunningMeans(), ru.RunningMeans()  # losses for TensorBoard, aux loss for the CSV
    ep_return, ep_length = np.zeros(args.num_envs), np.zeros(args.num_envs, dtype=int)
    if args.resume:
        state = run.load_checkpoint()
        agent.load_state_dict(state["agent"])
        if rb is not None:
            rb.load_state_dict(state["replay"])
        step = state["step"]
        log_means.load_state_dict(state["log_means"], device)
        eval_means.load_state_dict(state["eval_means"], device)
        if all(ru.set_env_state(env, s) for env, s in zip(envs, state["env_states"])):
            obs, ep_return, ep_length = state["obs"], state["ep_return"], state["ep_length"]
        else:  # not a MuJoCo task: the episodes under way start again
            print("resume: this task's state cannot be saved, so its episodes start again", file=sys.stderr)
            obs = np.stack([env.reset(seed=ru.seed_for(args.seed, 3, step, i))[0] for i, env in enumerate(envs)])
    else:
        obs = np.stack([env.reset(seed=ru.seed_for(args.seed, 0, i))[0] for i, env in enumerate(envs)])
        for i, env in enumerate(envs):
            env.action_space.seed(ru.seed_for(args.seed, 2, i))
    run.start(step, None if args.resume else run_facts(agent, obs_dim, act_dim, target_dim, device, ckpt_bytes),
              f"{'OFENet ' + args.ofe_block if agent.use_ofe else 'raw observations'}, z_o {agent.feats.dim_z_o}-d, "
              f"{args.num_envs} env(s), {device}", random_steps)
    eval_envs = [ru.make_env(args.env_id, env_kwargs, render=args.capture_video and i == 0)
                 for i in range(args.eval_episodes)]

    def env_step(actions, buffer):
        """Step every env and store the transitions in `buffer`; an ended episode is reset at once and its final
        observation returned apart."""
        next_obs, final_obs = np.empty_like(obs), np.empty_like(obs)
        rew, term, trunc = np.zeros(args.num_envs), np.zeros(args.num_envs, bool), np.zeros(args.num_envs, bool)
        for i, env in enumerate(envs):
            final_obs[i], rew[i], term[i], trunc[i], _ = env.step(actions[i])
            ep_return[i] += rew[i]
            ep_length[i] += 1
            next_obs[i] = final_obs[i]
            if term[i] or trunc[i]:
                run.log_episode(step + i + 1, ep_return[i], ep_length[i])
                ep_return[i], ep_length[i] = 0, 0
                next_obs[i] = env.reset()[0]  # unseeded: the env's generator continues, and checkpoints save it
            if buffer is not None:
                buffer.add(obs[i], actions[i], rew[i], final_obs[i], term[i])
        return next_obs, final_obs, rew, term, trunc

    def evaluate_now():
        aux_loss = eval_means.pop().get("aux_loss", "")
        run.evaluate(step, lambda o: agent.act(o, deterministic=True), eval_envs, aux_loss,
                     lambda: agent.normalizer(rb.next_obs())[:, :target_dim].var(0).mean().item())

    def evaluate_if_due(step_before):
        # the last evaluation waits for the last update, so that it scores the policy model.pt holds
        if step // args.eval_frequency != step_before // args.eval_frequency and step < args.total_timesteps:
            evaluate_now()

    # random phase: uniformly random actions, the OFENet's pre-training data (paper sec. 5.2)
    while step < min(random_steps, args.total_timesteps):
        obs = env_step(np.stack([env.action_space.sample() for env in envs]), pretrain_rb)[0]
        step += args.num_envs
        evaluate_if_due(step - args.num_envs)
    if random_steps and not args.resume:  # on unnormalised observations, as in the release
        if args.ofe_pretrain_normalized:  # the scale the OFENet will see in the rollouts, from its first update on
            agent.normalizer.update(pretrain_rb.data[: pretrain_rb.size, :obs_dim])
        run.pretrain(step, args.ofe_pretrain_steps, lambda: agent.aux_update(
            pretrain_rb.sample(args.ofe_pretrain_batch_size), normalize=args.ofe_pretrain_normalized))

    while step < args.total_timesteps:
        # one rollout of the current policy, OFENet and normaliser
        steps = min(args.horizon, math.ceil((args.total_timesteps - step) / args.num_envs))
        roll = {k: [] for k in ("obs", "act", "logp", "rew", "val", "ended", "term", "bootstrap")}
        for _ in range(steps):
            with torch.no_grad():
                raw_obs = torch.as_tensor(obs, dtype=torch.float32, device=device)
                x_actor, x_critic = agent.features(raw_obs)
                action, logp = agent.actor.sample(x_actor)
                value = agent.critic(x_critic).squeeze(-1)
            obs, final_obs, rew, term, trunc = env_step(agent.actor.to_env(action).cpu().numpy(), rb)
            bootstrap = torch.zeros(args.num_envs, device=device)
            if trunc.any():  # a time-out is no termination: its value bootstraps from the final observation
                bootstrap[torch.as_tensor(trunc, device=device)] = agent.value(final_obs[trunc])
            for k, v in (("obs", raw_obs), ("act", action), ("logp", logp), ("val", value), ("bootstrap", bootstrap),
                         ("rew", torch.as_tensor(rew, dtype=torch.float32, device=device)),
                         ("ended", torch.as_tensor(term | trunc, device=device)),
                         ("term", torch.as_tensor(term, device=device))):
                roll[k].append(v)
            step += args.num_envs
            evaluate_if_due(step - args.num_envs)
            run.heartbeat(step)
        # the rollout's last step bootstraps from V(o_T) where its episode goes on
        roll["bootstrap"][-1] = torch.where(roll["ended"][-1], roll["bootstrap"][-1], agent.value(obs))
        roll = {k: torch.stack(v) for k, v in roll.items()}
        adv, ret = advantages_and_returns(roll["rew"], roll["val"], roll["ended"], roll["bootstrap"],
                                          args.gamma, args.gae_lambda)
        near = before_termination(roll["term"])  # once per rollout: the critic's fit and the update's KL use it
        log_means.add(value_fit(roll["val"], ret, near))
        flat = lambda x: x.reshape(-1, *x.shape[2:])

        # The authors' order: the normaliser and the OFENet learn from the rollout first, then PPO's epochs run on
        # the new features, its ratios against the policy that collected the rollout.
        agent.normalizer.update(flat(roll["obs"]))
        if rb is not None:
            for _ in range(args.horizon if args.ofe_updates_per_rollout is None else args.ofe_updates_per_rollout):
                aux = {"aux_loss": agent.aux_update(rb.sample(args.ofe_batch_size))}
                log_means.add(aux)
                eval_means.add(aux)
        log_means.add(agent.update({"obs": agent.normalizer(flat(roll["obs"])), "act": flat(roll["act"]),
                                    "logp": flat(roll["logp"]), "adv": flat(adv), "ret": flat(ret),
                                    "near": flat(near)}))
        run.log(step, log_means.pop(), f"in the rollout that ended at step {step}")  # the rollout's one host sync

        # checkpoints fall on rollout boundaries; the envs' simulator states go with them
        if run.checkpoint_due(step):
            run.save_checkpoint(step, agent.modules(), {
                "agent": agent.state_dict(), "replay": rb.state_dict() if rb else None,
                "log_means": log_means.state_dict(), "eval_means": eval_means.state_dict(),
                "env_states": [ru.env_state(env) for env in envs], "obs": obs, "ep_return": ep_return,
                "ep_length": ep_length})

    evaluate_now()  # the final evaluation, of the policy that model.pt holds
    return run.finish({"script": os.path.basename(__file__), "obs_dim": obs_dim, "act_dim": act_dim,
                       "target_dim": target_dim, "hidden_dims": agent.hidden_dims,
                       **{k: m.state_dict() for k, m in agent.modules().items()}},
                      [*envs, *eval_envs], step, log_means.pop())  # checked finite first


if __name__ == "__main__":
    main(ru.cli(Args))
