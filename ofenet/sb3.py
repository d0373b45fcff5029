"""OFENet for Stable-Baselines3: OFESAC and OFETD3, SB3's SAC and TD3 on OFENet features (Ota et al., ICML 2020).

    from ofenet.sb3 import OFESAC
    model = OFESAC("MlpPolicy", env, ofe_kwargs=dict(num_layers=6, total_units=240), ofe_pretrain_steps=10_000, seed=1)
    model.learn(1_000_000); model.save("ofe_sac"); model = OFESAC.load("ofe_sac", env=env)

The semantics are sac_ofe.py's and td3_ofe.py's. The policy owns one OFENet. The actor reads z_o = phi_o(o); the
critics (and the target networks, which read the current OFENet) read z_oa = phi_oa([z_o, a]) where SB3's critic
reads [features, a]. Only the auxiliary loss trains the OFENet, with its own Adam: its parameters are in no RL
optimiser and require no gradient outside the auxiliary update, so the RL losses reach the action through phi_oa
but never its weights. BatchNorm runs in training mode inside the auxiliary update alone: SB3's
set_training_mode(True) and policy.train() leave the OFENet in eval mode. Each call of train() makes one auxiliary
update (batch ofe_batch_size, a minibatch of its own from SB3's replay buffer) per gradient step, all of them before
SB3's agent updates (with the default gradient_steps=1: one auxiliary update, then one agent update). When the
policy first acts, after the learning_starts random steps, the OFENet is pre-trained with ofe_pretrain_steps
auxiliary updates on those transitions. f_pred predicts the next observation less its trailing contact forces
(default_target_dim). The replay buffer holds SB3's actions, rescaled to [-1, 1]: phi_oa reads those. A new model
puts torch on torch_threads threads (1; None leaves torch's setting): torch's default, a thread per core, ran a fifth
as fast as one thread beside other work on a 2-core machine (docs/speed.md).
"""

import inspect
import numbers
import time
from collections.abc import Callable, Mapping
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy

from ofenet import OFENet, default_target_dim

try:
    from stable_baselines3.common.buffers import NStepReplayBuffer
    NSTEP_DEFAULT = inspect.signature(NStepReplayBuffer).parameters["n_steps"].default
except ImportError:  # SB3 before 2.7
    NStepReplayBuffer = None

__all__ = ["OFESAC", "OFETD3", "OFESACPolicy", "OFETD3Policy", "ZoExtractor", "OFECritic", "OFE_KWARGS"]

# What ofe_kwargs may set: the OFENet's own arguments less those the env fixes (obs_dim, act_dim) and the action
# branch, which SAC's and TD3's critics need.
OFE_KWARGS = ("num_layers", "total_units", "activation", "block", "batchnorm", "target_dim")
LEARNING_STARTS = 10_000  # the paper's random phase (SB3's SAC and TD3: 100)


class ZoExtractor(BaseFeaturesExtractor):
    """z_o = phi_o(o) of the policy's OFENet, in eval mode and without gradients. It references the OFENet and does not
    own it, so the actor's and the critics' parameters (and their optimisers) leave it out."""

    def __init__(self, observation_space: spaces.Box, ofenet: OFENet):
        super().__init__(observation_space, ofenet.dim_z_o)
        self.__dict__["ofenet"] = ofenet  # set past nn.Module.__setattr__: not a submodule

    def forward(self, obs: th.Tensor) -> th.Tensor:
        with th.no_grad():
            return self.ofenet.encode_obs(obs)


class OFECritic(ContinuousCritic):
    """SB3's critics, reading z_oa = phi_oa([z_o, a]) instead of [features, a]."""

    def __init__(self, action_space: spaces.Box, features_extractor: ZoExtractor, features_dim: int, **kwargs):
        # ContinuousCritic sizes its q-networks for features_dim + action_dim inputs: make that dim_z_oa
        z_oa_dim = features_extractor.ofenet.dim_z_oa
        super().__init__(action_space=action_space, features_extractor=features_extractor,
                         features_dim=z_oa_dim - get_action_dim(action_space), **kwargs)

    def z_oa(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        # phi_oa's weights require no gradient here: the one gradient through z_oa is the actor's, dQ/da
        z_o = self.extract_features(obs, self.features_extractor)
        return self.features_extractor.ofenet.encode_action(z_o, actions)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        z_oa = self.z_oa(obs, actions)
        return tuple(q_net(z_oa) for q_net in self.q_networks)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.q_networks[0](self.z_oa(obs, actions))


class OFEPolicyMixin:
    """What OFESACPolicy and OFETD3Policy add to SB3's policies: the OFENet, which every network reads."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule,
                 ofe_kwargs: dict | None = None, **kwargs):
        # SB3's policies build their networks at the end of __init__ (_build), and those need the OFENet's settings;
        # nn.Module allows plain attributes before its __init__
        self.ofe_kwargs = dict(ofe_kwargs or {})
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self, lr_schedule) -> None:
        # A submodule of the policy alone: in its state_dict (saved and loaded with it) and moved by .to(), but in
        # none of the actor's and critics' parameters. Its weights want gradients in the auxiliary update only.
        obs_dim, act_dim = self.observation_space.shape[0], get_action_dim(self.action_space)
        self.ofenet = OFENet(obs_dim, act_dim, **self.ofe_kwargs).requires_grad_(False)
        super()._build(lr_schedule)

    def make_features_extractor(self) -> ZoExtractor:
        return ZoExtractor(self.observation_space, self.ofenet)

    def make_critic(self, features_extractor: ZoExtractor | None = None) -> OFECritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return OFECritic(**critic_kwargs).to(self.device)

    def train(self, mode: bool = True):
        super().train(mode)
        self.ofenet.eval()  # BatchNorm's batch statistics belong to the auxiliary update alone
        return self

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "ofe_kwargs": self.ofe_kwargs}


class OFESACPolicy(OFEPolicyMixin, SACPolicy):
    """SAC's policy on OFENet features: the actor reads z_o, the critics z_oa."""


class OFETD3Policy(OFEPolicyMixin, TD3Policy):
    """TD3's policy on OFENet features: the actors read z_o, the critics z_oa."""


class OFEAlgorithmMixin:
    """What OFESAC and OFETD3 add to SB3's SAC and TD3: the auxiliary updates and the pre-training."""

    ofe_policy: type
    _sb3_signature: inspect.Signature

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # SB3's arguments in SB3's order, positional as in SAC("MlpPolicy", env, 1e-3), with the paper's
        # learning_starts; the OFE ones after them, keyword-only
        sb3_init = super().__init__  # SAC.__init__ or TD3.__init__, next in the MRO
        params = [p.replace(default=LEARNING_STARTS) if p.name == "learning_starts" else p
                  for p in list(inspect.signature(sb3_init).parameters.values())[1:]]  # less self
        cls._sb3_signature, cls._sb3_name = inspect.Signature(params), sb3_init.__qualname__.split(".")[0]
        ofe = [p for p in inspect.signature(OFEAlgorithmMixin.__init__).parameters.values() if p.kind is p.KEYWORD_ONLY]
        # what help() and inspect show; a subclass with an __init__ of its own gets its own
        cls.__signature__ = None if "__init__" in cls.__dict__ else inspect.Signature(params + ofe)

    def __init__(self, policy, env, *args, ofe_kwargs: dict | None = None, ofe_pretrain_steps: int = 10_000,
                 ofe_lr: float | Callable[[float], float] = 3e-4, ofe_batch_size: int = 256,
                 torch_threads: int | None = 1, **kwargs):
        name = type(self).__name__
        if torch_threads is not None:  # torch's default, a thread per core, collapses beside other work (docs/speed.md)
            if not isinstance(torch_threads, int) or isinstance(torch_threads, bool) or torch_threads < 1:
                raise ValueError(f"{name}: torch_threads must be a positive int or None, not {torch_threads!r}")
            th.set_num_threads(torch_threads)
        try:
            kwargs = self._sb3_signature.bind(policy, env, *args, **kwargs).arguments
        except TypeError as e:
            raise TypeError(f"{name}: {e}; its positional arguments are {self._sb3_name}'s, in {self._sb3_name}'s "
                            "order, and the OFE arguments are keyword-only") from None
        policy, env = kwargs.pop("policy"), maybe_make_env(kwargs.pop("env"), kwargs.get("verbose", 0))
        learning_starts = kwargs.pop("learning_starts", LEARNING_STARTS)
        _init_setup_model = kwargs.pop("_init_setup_model", True)
        ofe_kwargs = self._check_ofe_args(policy, env, ofe_kwargs, ofe_pretrain_steps, ofe_lr, ofe_batch_size,
                                          learning_starts, kwargs)
        kwargs["policy_kwargs"] = dict(kwargs.get("policy_kwargs") or {})  # ours to extend, not the caller's dict
        super().__init__(policy, env, learning_starts=learning_starts, _init_setup_model=False, **kwargs)
        self.ofe_kwargs, self.ofe_pretrain_steps = ofe_kwargs, ofe_pretrain_steps
        self.ofe_lr, self.ofe_batch_size = ofe_lr, ofe_batch_size
        self.ofe_pretrained = False  # saved with the model: a loaded one is not pre-trained again
        self.ofe_pretrain_info: dict | None = None
        if env is not None:  # (load() may pass no env: it restores the saved policy_kwargs in any case)
            self.policy_kwargs["ofe_kwargs"] = {"target_dim": default_target_dim(self.env), **ofe_kwargs}
        if _init_setup_model:
            self._setup_model()

    @classmethod
    def _check_ofe_args(cls, policy, env, ofe_kwargs, pretrain_steps, lr, batch_size, learning_starts,
                        kwargs) -> dict:
        """Every mistake in the OFENet's settings as one ValueError, before anything is built."""
        name = cls.__name__
        if not (ofe_kwargs is None or isinstance(ofe_kwargs, Mapping)):  # a list of values: dict() would raise
            raise ValueError(f"{name}: ofe_kwargs must be a dict of the OFENet's settings ({list(OFE_KWARGS)}), "
                             f"not {ofe_kwargs!r}")
        ofe_kwargs = dict(ofe_kwargs or {})
        unknown = sorted(set(ofe_kwargs) - set(OFE_KWARGS))
        if unknown:
            raise ValueError(f"{name}: unknown ofe_kwargs {unknown}; the keys are {list(OFE_KWARGS)}")
        if not (policy == "MlpPolicy" or isinstance(policy, type) and issubclass(policy, cls.ofe_policy)):
            raise ValueError(f"{name}: policy must be 'MlpPolicy' or a subclass of {cls.ofe_policy.__name__}, "
                             f"not {policy!r}")
        taken = sorted({"ofe_kwargs", "features_extractor_class", "features_extractor_kwargs"}
                       & set(kwargs.get("policy_kwargs") or {}))
        if taken:
            raise ValueError(f"{name}: the OFENet is the features extractor: pass ofe_kwargs to {name} itself, "
                             f"not {taken} in policy_kwargs")
        if kwargs.get("n_steps", 1) != 1:
            raise ValueError(f"{name}: n-step replay puts next_observations n steps ahead; the auxiliary task "
                             "predicts the next observation, so n_steps must be 1")
        # SB3's n_steps argument fills in an NStepReplayBuffer; the class can also be passed itself
        buffer_class, buffer_kwargs = kwargs.get("replay_buffer_class"), kwargs.get("replay_buffer_kwargs") or {}
        if NStepReplayBuffer is not None and isinstance(buffer_class, type) and issubclass(buffer_class,
                                                                                            NStepReplayBuffer):
            n = buffer_kwargs.get("n_steps", NSTEP_DEFAULT)
            if n != 1:
                raise ValueError(f"{name}: {buffer_class.__name__} with n_steps={n} puts next_observations {n} steps "
                                 "ahead, and the auxiliary task predicts the next observation: use SB3's default "
                                 "ReplayBuffer (or n_steps=1 in replay_buffer_kwargs)")
        if not (isinstance(pretrain_steps, int) and pretrain_steps >= 0):
            raise ValueError(f"{name}: ofe_pretrain_steps must be an int >= 0, not {pretrain_steps!r}")
        if not (isinstance(batch_size, int) and batch_size >= 2):  # BatchNorm needs two samples in training mode
            raise ValueError(f"{name}: ofe_batch_size must be an int >= 2, not {batch_size!r}")
        # Pre-training samples its minibatches from the learning_starts random transitions: with fewer than a batch
        # of them (learning_starts=0: one) BatchNorm's running variance decays toward 0 over the pre-training
        if pretrain_steps and not (isinstance(learning_starts, int) and learning_starts >= batch_size):
            raise ValueError(f"{name}: learning_starts ({learning_starts!r}) must be at least ofe_batch_size "
                             f"({batch_size}) when ofe_pretrain_steps > 0: the pre-training needs a batch of "
                             "random transitions; raise learning_starts (the paper's 10,000)")
        lr_start = lr(1.0) if callable(lr) else lr  # an SB3 schedule: progress remaining (1 -> 0) to a rate
        if not (isinstance(lr_start, numbers.Real) and lr_start > 0):
            start = f" (which gives {lr_start!r} at progress remaining 1)" if callable(lr) else ""
            raise ValueError(f"{name}: ofe_lr must be a positive number or an SB3 schedule positive at the start, "
                             f"not {lr!r}{start}")
        if env is None:
            return ofe_kwargs
        if not isinstance(env.action_space, spaces.Box):
            raise ValueError(f"{name}: OFENet reads continuous actions (a Box action space), not {env.action_space}")
        if not isinstance(env.observation_space, spaces.Box) or len(env.observation_space.shape) != 1:
            raise ValueError(f"{name}: OFENet reads flat observations (a 1-d Box), not {env.observation_space}")
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        full = {"target_dim": default_target_dim(env), **ofe_kwargs}
        try:
            with th.random.fork_rng(devices=[]):  # a trial build checks every setting and leaves the RNG as it was
                OFENet(obs_dim, act_dim, **full)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}: bad ofe_kwargs {ofe_kwargs}: {e}") from None
        if full["target_dim"] < 1:
            raise ValueError(f"{name}: ofe_kwargs target_dim must be at least 1: the auxiliary loss alone trains the "
                             "OFENet")
        return ofe_kwargs

    def _setup_model(self) -> None:
        super()._setup_model()
        # Its own Adam (paper sec. 4): the RL optimisers do not hold its parameters. Fused (one kernel for all its
        # tensors, as in the scripts: a fifth faster on a CPU here) where the device and torch have it.
        params, lr = list(self.policy.ofenet.parameters()), self.ofe_lr_at(1.0)  # as SB3 builds its optimisers
        try:
            self.ofe_optimizer = th.optim.Adam(params, lr=lr, fused=True)
        except RuntimeError:
            self.ofe_optimizer = th.optim.Adam(params, lr=lr)

    def ofe_lr_at(self, progress_remaining: float) -> float:
        """The OFENet's learning rate at this progress remaining (1 at the start of learn(), 0 at its end)."""
        return float(self.ofe_lr(progress_remaining)) if callable(self.ofe_lr) else float(self.ofe_lr)

    def _update_ofe_learning_rate(self) -> None:
        # As SB3's _update_learning_rate does for the agent's optimisers, at each train() call
        for group in self.ofe_optimizer.param_groups:
            group["lr"] = self.ofe_lr_at(self._current_progress_remaining)
        self.logger.record("train/ofe_learning_rate", self.ofe_optimizer.param_groups[0]["lr"])

    def aux_update(self) -> th.Tensor:
        """One step on the auxiliary loss, on a minibatch of its own; returns the loss (a tensor)."""
        data = self.replay_buffer.sample(self.ofe_batch_size, env=self._vec_normalize_env)
        ofenet = self.policy.ofenet
        ofenet.train().requires_grad_(True)  # batch statistics and weight gradients here, and only here
        try:
            # float32, as the policy's preprocessing makes them: the buffer keeps the spaces' dtypes (float64 in MuJoCo)
            aux_loss = ofenet.aux_loss(data.observations.float(), data.actions.float(), data.next_observations.float())
            self.ofe_optimizer.zero_grad(set_to_none=True)
            aux_loss.backward()
            self.ofe_optimizer.step()
        finally:
            ofenet.eval().requires_grad_(False)
        return aux_loss.detach()

    def pretrain_ofenet(self) -> None:
        """Pre-training (paper sec. 5.2): ofe_pretrain_steps auxiliary updates on the transitions stored so far."""
        self.ofe_pretrained = True
        if not self.ofe_pretrain_steps:
            return
        self._update_ofe_learning_rate()
        t0 = time.time()
        losses = th.stack([self.aux_update() for _ in range(self.ofe_pretrain_steps)]).cpu()
        transitions = self.replay_buffer.size() * self.replay_buffer.n_envs  # a row holds one transition of each env
        self.ofe_pretrain_info = {"updates": self.ofe_pretrain_steps, "transitions": transitions,
                                  "aux_loss_first": losses[0].item(), "aux_loss_last": losses[-1].item(),
                                  "seconds": time.time() - t0}
        self.logger.record("train/pretrain_aux_loss", losses[-1].item())
        if self.verbose >= 1:
            info = self.ofe_pretrain_info
            print(f"pre-trained the OFENet: {info['updates']} updates on {info['transitions']} transitions, aux loss "
                  f"{info['aux_loss_first']:.4g} -> {info['aux_loss_last']:.4g} in {info['seconds']:.0f} s")

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        # The policy is about to act for the first time: pre-train the OFENet on the random-phase transitions first
        if not self.ofe_pretrained and self.num_timesteps >= learning_starts and self.replay_buffer.size() > 0:
            self.pretrain_ofenet()
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        if not self.ofe_pretrained:  # train() called before the policy first acted (learning_starts=0, or by hand)
            self.pretrain_ofenet()
        self._update_ofe_learning_rate()
        aux_losses = [self.aux_update() for _ in range(gradient_steps)]  # Algorithm 1: the OFENet before the agent
        self.logger.record("train/aux_loss", th.stack(aux_losses).mean().item())
        super().train(gradient_steps, batch_size)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "ofe_optimizer"], variables


class OFESAC(OFEAlgorithmMixin, SAC):
    """SB3's SAC on OFENet features (sac_ofe.py's semantics).

    :param ofe_kwargs: the OFENet's settings: num_layers (6; the paper: 8 for HalfCheetah and Humanoid), total_units
        (240), activation ("swish"), block ("densenet"), batchnorm (True), target_dim (default_target_dim(env))
    :param ofe_pretrain_steps: auxiliary updates on the random-phase transitions before the policy first acts
    :param ofe_lr: learning rate of the OFENet's Adam: a number, or an SB3 schedule (a callable of the progress
        remaining, 1 -> 0) as for learning_rate
    :param ofe_batch_size: minibatch of each auxiliary update
    :param learning_starts: steps of uniformly random actions (the paper's 10,000; SB3's SAC has 100); at least
        ofe_batch_size when ofe_pretrain_steps > 0
    Every other argument is SAC's. SAC's arguments may be positional, in SAC's order (OFESAC("MlpPolicy", env, 1e-3));
    the OFE arguments (ofe_*) are keyword-only.
    """

    policy_aliases = {"MlpPolicy": OFESACPolicy}
    ofe_policy = OFESACPolicy

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 4, tb_log_name: str = "OFESAC",
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)


class OFETD3(OFEAlgorithmMixin, TD3):
    """SB3's TD3 on OFENet features (td3_ofe.py's semantics). Arguments as OFESAC's; every other one is TD3's,
    positional in TD3's order as with TD3.
    As with TD3, pass an action_noise to explore; the paper's:
    NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)).
    """

    policy_aliases = {"MlpPolicy": OFETD3Policy}
    ofe_policy = OFETD3Policy

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 4, tb_log_name: str = "OFETD3",
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

