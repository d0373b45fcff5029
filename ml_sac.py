"""ML-SAC: SAC fed by the model network of ML-DDPG (Munk et al. 2016), the OFENet paper's baselines (Table 1).

The model network encodes an observation linearly, z_o = W o, and pairs it with the action,
z_oa = [z_o, a]; one hidden ReLU layer on z_oa predicts the next z_o and the reward. Trained online
on the agent's own transitions (as the OFENet paper does; Munk et al. trained it beforehand only,
which --freeze-model gives), it feeds z_o to the SAC actor and z_oa to the critics.

    python ml_sac.py --env-id Walker2d-v4 --ml-size third      # ML-SAC (1/3): z_o has obs_dim // 3 entries
    python ml_sac.py --env-id Walker2d-v4 --ml-size ofe-like   # ML-SAC (OFE like): obs_dim + 240 entries
"""

import copy
import math
import os
from dataclasses import asdict, dataclass
from typing import Annotated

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

    # SAC (Haarnoja et al. 2018b)
    buffer_size: int = 1_000_000
    """replay capacity in transitions"""
    gamma: float = 0.99
    """discount factor"""
    tau: float = 0.005
    """target-network smoothing coefficient"""
    batch_size: int = 256
    """minibatch size of the agent's update"""
    learning_starts: int = 10_000
    """steps of uniformly random actions before any training"""
    policy_lr: float = 3e-4
    """Adam learning rate of the actor and of the entropy coefficient"""
    q_lr: float = 3e-4
    """Adam learning rate of the critics"""
    hidden_dim: int = 256
    """units in each of the two hidden layers of the actor and the critics"""
    autotune: Annotated[bool, tyro.conf.arg(help_behavior_hint="")] = True
    """--no-autotune keeps the entropy coefficient fixed at --alpha (by default it is tuned towards the target
    entropy -act_dim)"""
    alpha: float = 1.0
    """initial entropy coefficient (fixed with --no-autotune)"""

    # Model network (Munk et al. 2016)
    ml_size: str = "third"
    """size of z_o: third (obs_dim // 3, the paper's ML-SAC (1/3)), ofe-like (obs_dim + 240), or an integer"""
    ml_hidden: int = 100
    """units of the ReLU layer that predicts the next z_o and the reward"""
    lambda_m: float = 10.0
    """weight of the reward's squared error against the next z_o's"""
    ml_lr: float = 1e-3
    """Adam learning rate of the model network"""
    ml_batch_size: int = 256
    """minibatch size of the model network's update"""
    ml_pretrain_steps: int = 10_000
    """model-network updates on the random-phase transitions before the agent starts"""
    freeze_model: bool = False
    """train the model network during pre-training only, as Munk et al. did"""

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


def ml_linear(in_dim: int, out_dim: int) -> nn.Linear:
    # Keras' Dense initialisation (Glorot-uniform weights, zero bias), as in the authors' release.
    layer = nn.Linear(in_dim, out_dim)
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class ModelNetwork(nn.Module):
    """ML-DDPG's model network: z_o = W o, z_oa = [z_o, a]; a ReLU layer on z_oa predicts the next z_o and r."""

    def __init__(self, obs_dim: int, act_dim: int, dim_z_o: int, hidden: int = 100, lambda_m: float = 10.0):
        super().__init__()
        self.encoder = ml_linear(obs_dim, dim_z_o)  # W: one linear layer, no activation
        self.hidden, self.next_z_o, self.reward = ml_linear(dim_z_o + act_dim, hidden), ml_linear(hidden, dim_z_o), \
            ml_linear(hidden, 1)
        self.dim_z_o, self.dim_z_oa, self.lambda_m = dim_z_o, dim_z_o + act_dim, lambda_m

    def encode_obs(self, obs):
        return self.encoder(obs)

    def encode_action(self, z_o, act):
        return torch.cat([z_o, act], dim=-1)

    def model_loss(self, obs, act, rew, next_obs):
        """Squared error of the next z_o (its target without gradient) plus lambda_m times the reward's, per sample."""
        h = F.relu(self.hidden(self.encode_action(self.encode_obs(obs), act)))
        with torch.no_grad():
            z_o_next = self.encode_obs(next_obs)
        return (self.next_z_o(h) - z_o_next).pow(2).sum(-1).mean() + \
            self.lambda_m * (self.reward(h).squeeze(-1) - rew).pow(2).mean()


def model_size(spec: str, obs_dim: int) -> int:
    """--ml-size: third, ofe-like, or an integer."""
    if spec == "third":
        return obs_dim // 3
    if spec == "ofe-like":
        return obs_dim + 240
    if spec.isdigit() and int(spec) > 0:
        return int(spec)
    ru.fail(f"--ml-size must be third, ofe-like or a positive integer, not {spec!r}")


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy on z_o."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int, action_low, action_high):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(in_dim, hidden), nn.Linear(hidden, hidden)
        self.fc_mean, self.fc_logstd = nn.Linear(hidden, act_dim), nn.Linear(hidden, act_dim)
        low, high = torch.as_tensor(action_low, dtype=torch.float32), torch.as_tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)

    def forward(self, z_o):
        h = F.relu(self.fc2(F.relu(self.fc1(z_o))))
        log_std = torch.tanh(self.fc_logstd(h))
        return self.fc_mean(h), LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)

    def sample(self, z_o):
        """A reparameterised action and its log-probability."""
        mean, log_std = self(z_o)
        noise = torch.randn_like(mean)
        u = mean + log_std.exp() * noise
        # log N(u) less log|d tanh(u)/du|, in its stable form: the density of the unit-range action tanh(u), as the
        # release and SAC's own code compute it, so that the target entropy -act_dim means the same on every task
        # (Humanoid's +-0.4 range included); the scaling to the task's range adds no term.
        log_prob = -0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        log_prob = log_prob - 2 * (math.log(2) - u - F.softplus(-2 * u))
        return torch.tanh(u) * self.action_scale + self.action_bias, log_prob.sum(-1)

    def deterministic(self, z_o):
        return torch.tanh(self(z_o)[0]) * self.action_scale + self.action_bias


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
    """SAC (twin Q, automatic entropy tuning) on the model network's features; only the model loss trains them."""

    def __init__(self, args: Args, obs_dim: int, act_dim: int, action_low, action_high, device):
        self.args, self.device = args, device
        hidden = (args.hidden_dim, args.hidden_dim)
        self.feats = ModelNetwork(obs_dim, act_dim, model_size(args.ml_size, obs_dim), args.ml_hidden,
                                  args.lambda_m).to(device)
        self.hidden_dims = hidden
        self.actor = Actor(self.feats.dim_z_o, act_dim, hidden[0], action_low, action_high).to(device)
        self.qf = TwinQ(self.feats.dim_z_oa, hidden).to(device)
        self.qf_target = copy.deepcopy(self.qf).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(args.alpha), device=device, requires_grad=args.autotune)
        self.target_entropy = -float(act_dim)

        # fused: one kernel for all tensors of an optimiser, instead of a Python loop over them
        adam = lambda params, lr: torch.optim.Adam(params, lr=lr, fused=True)
        self.q_optimizer = adam(self.qf.parameters(), args.q_lr)
        self.actor_optimizer = adam(list(self.actor.parameters()) + [self.log_alpha], args.policy_lr)
        self.model_optimizer = adam(self.feats.parameters(), args.ml_lr)
        if args.compile:
            self.critic_targets = ru.compiled(self.critic_targets)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        z_o = self.feats.encode_obs(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
        action = self.actor.deterministic(z_o) if deterministic else self.actor.sample(z_o)[0]
        return action.cpu().numpy()

    def aux_update(self, batch):
        """One step on the model loss, the only loss that trains the model network."""
        obs, act, rew, next_obs, _ = batch
        model_loss = self.feats.model_loss(obs, act, rew, next_obs)
        self.model_optimizer.zero_grad(set_to_none=True)
        model_loss.backward()
        self.model_optimizer.step()
        return model_loss.detach()

    @torch.no_grad()
    def critic_targets(self, obs, act, rew, next_obs, term):
        """What the critics' update needs without gradients: z_o, z_oa and the soft TD targets."""
        feats, alpha = self.feats, self.log_alpha.exp()
        z_o, z_o_next = feats.encode_obs(torch.cat([obs, next_obs])).chunk(2)
        a_next, logp_next = self.actor.sample(z_o_next)
        q_next = self.qf_target(feats.encode_action(z_o_next, a_next)).min(0).values - alpha * logp_next
        return z_o, feats.encode_action(z_o, act), rew + self.args.gamma * (1 - term) * q_next

    def critic_loss(self, obs, act, rew, next_obs, term):
        """The soft TD loss of both critics; also returns z_o for the actor."""
        z_o, z_oa, q_target = self.critic_targets(obs, act, rew, next_obs, term)
        return (self.qf(z_oa) - q_target).pow(2).mean(1).sum(), z_o

    def actor_loss(self, z_o):
        """The actor's loss and the entropy coefficient's; call it with the critics and the model network frozen."""
        alpha = self.log_alpha.detach().exp()
        a_pi, logp = self.actor.sample(z_o)
        q_pi = self.qf(self.feats.encode_action(z_o, a_pi)).min(0).values
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        return (alpha * logp - q_pi).mean(), alpha_loss

    def update(self, batch):
        """One SAC step on model-network features: critics first, then the actor; returns the losses as tensors."""
        qf_loss, z_o = self.critic_loss(*batch)
        self.q_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.q_optimizer.step()

        with ru.frozen(self.qf, self.feats):  # the actor's loss needs dQ/da only, not the weights' gradients
            actor_loss, alpha_loss = self.actor_loss(z_o)
        self.actor_optimizer.zero_grad(set_to_none=True)
        (actor_loss + alpha_loss if self.args.autotune else actor_loss).backward()
        self.actor_optimizer.step()

        with torch.no_grad():
            torch._foreach_lerp_(list(self.qf_target.parameters()), list(self.qf.parameters()), self.args.tau)
        return {"qf_loss": qf_loss.detach(), "actor_loss": actor_loss.detach(), "alpha": self.log_alpha.detach().exp()}

    def modules(self):
        return {"feats": self.feats, "actor": self.actor, "qf": self.qf, "qf_target": self.qf_target}

    def optimizers(self):
        return {"q": self.q_optimizer, "actor": self.actor_optimizer, "model": self.model_optimizer}

    def state_dict(self):
        return {"modules": {k: m.state_dict() for k, m in self.modules().items()}, "log_alpha": self.log_alpha.detach(),
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()}}

    def load_state_dict(self, state):
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])


def checkpoint_bytes(args: Args, obs_dim: int, act_dim: int) -> int:
    """A checkpoint's size once the replay is full (it dominates): 4 bytes per stored float."""
    rows = min(args.buffer_size, args.total_timesteps)
    return rows * (2 * obs_dim + act_dim + 2) * 4 + 64 * 2**20


def run_facts(agent: Agent, obs_dim: int, act_dim: int, device, ckpt_bytes: int) -> dict:
    """What config.json records of this run beside its arguments."""
    params = {name: ru.count_params(m) for name, m in (("actor", agent.actor), ("critics", agent.qf),
                                                        ("model_network", agent.feats))}
    return {"device": str(device), "obs_dim": obs_dim, "act_dim": act_dim, "dim_z_o": agent.feats.dim_z_o,
            "dim_z_oa": agent.feats.dim_z_oa, "hidden_dims": agent.hidden_dims, "parameters": params,
            "checkpoint_bytes_when_full": ckpt_bytes}


def check_args(args: Args) -> dict:
    """Refuse contradictory or impossible settings before anything is built; returns the env kwargs."""
    positive = ("total_timesteps", "learning_starts", "batch_size", "ml_batch_size", "ml_hidden", "buffer_size",
                "eval_frequency", "eval_episodes", "log_frequency", "hidden_dim")
    return ru.check_flags(asdict(args), positive, ("ml_pretrain_steps",), "learning_starts",
                          ("ml_pretrain_steps", "ml_batch_size"))


@ru.one_line_errors
def main(args: Args) -> str:
    """Train one run (the paper's Algorithm 1); returns its directory."""
    env_kwargs = check_args(args)
    env = ru.make_env(args.env_id, env_kwargs)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    model_size(args.ml_size, obs_dim)  # a bad --ml-size fails here, before anything is built
    device = ru.seed_torch(args.seed, args.threads, args.torch_deterministic, args.cuda)
    agent = Agent(args, obs_dim, act_dim, env.action_space.low, env.action_space.high, device)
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
    run.start(start, None if args.resume else run_facts(agent, obs_dim, act_dim, device, ckpt_bytes),
              f"model network, z_o {agent.feats.dim_z_o}-d, z_oa {agent.feats.dim_z_oa}-d, {device}",
              args.learning_starts)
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

        # learn: pre-train the model network on the random-phase transitions, then one model and one SAC update a step
        if step == args.learning_starts and args.ml_pretrain_steps:
            run.pretrain(step, args.ml_pretrain_steps, lambda: agent.aux_update(rb.sample(args.ml_batch_size)),
                         "the model network", "model")
        if step > args.learning_starts:
            if not args.freeze_model:
                aux = {"aux_loss": agent.aux_update(rb.sample(args.ml_batch_size))}
                log_means.add(aux)
                eval_means.add(aux)
            log_means.add(agent.update(rb.sample(args.batch_size)))

        if step % args.log_frequency == 0 and log_means.counts:  # the one host sync of the interval
            run.log(step, log_means.pop(), f"between steps {step - args.log_frequency} and {step}")
        if step % args.eval_frequency == 0 or step == args.total_timesteps:
            aux_loss = eval_means.pop().get("aux_loss", "")
            run.evaluate(step, lambda o: agent.act(o, deterministic=True), eval_envs, aux_loss, aux_name="model loss")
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
                       "hidden_dims": agent.hidden_dims,
                       **{k: m.state_dict() for k, m in agent.modules().items()}},
                      [env, *eval_envs], args.total_timesteps, log_means.pop())  # checked finite first


if __name__ == "__main__":
    main(ru.cli(Args))
