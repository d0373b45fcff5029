"""ofenet.sb3's promises that tests/test_sb3.py does not reach: the paper's random phase by default, actions rescaled
to [-1, 1] where the task's bounds are not, the auxiliary updates of a train() call before its agent updates."""
# Stable-Baselines3 comes with [dev] (its [sb3] extra): missing, these tests fail to import rather than skip.

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.noise import NormalActionNoise

from ofenet.sb3 import OFESAC, OFETD3


class RecordActions(gym.Wrapper):
    """The actions the task itself receives."""

    def __init__(self, env):
        super().__init__(env)
        self.actions = []

    def step(self, action):
        self.actions.append(np.array(action, dtype=np.float64))
        return self.env.step(action)


def make(cls, env, **kwargs):
    noise = NormalActionNoise(np.zeros(env.action_space.shape), 0.1 * np.ones(env.action_space.shape))
    return cls("MlpPolicy", env, **({"action_noise": noise} if cls is OFETD3 else {}), **kwargs)


@pytest.mark.parametrize("cls", [OFESAC, OFETD3])
def test_the_random_phase_is_the_papers_by_default(cls):
    model = make(cls, gym.make("Hopper-v4"), ofe_batch_size=32, batch_size=32, seed=1)
    assert model.learning_starts == 10_000  # SB3's own SAC waits 100 steps
    model.learn(300)
    assert model._n_updates == 0 and not model.ofe_pretrained


@pytest.mark.parametrize("cls", [OFESAC, OFETD3])
def test_the_replay_and_the_ofenet_read_actions_rescaled_to_unit_range(cls):
    """Pendulum's torque lies in [-2, 2]: the task gets it so, the replay and phi_oa get it halved."""
    env = RecordActions(gym.make("Pendulum-v1"))
    model = make(cls, env, learning_starts=100, ofe_pretrain_steps=5, ofe_batch_size=32, batch_size=32, seed=1)
    fed = []
    aux_loss = model.policy.ofenet.aux_loss
    model.policy.ofenet.aux_loss = lambda obs, act, next_obs: fed.append(act.detach().clone()) or \
        aux_loss(obs, act, next_obs)
    model.learn(150)
    executed, stored = np.array(env.actions)[:, 0], model.replay_buffer.actions[:150, 0, 0]
    assert len(executed) == 150 and np.abs(executed).max() > 1.5  # the random phase spans the task's range
    np.testing.assert_allclose(stored, executed / 2, rtol=1e-5, atol=1e-6)
    fed = np.concatenate([a.numpy().ravel() for a in fed])
    assert len(fed) > 0 and np.abs(fed).max() <= 1 and np.abs(fed).max() > 0.75


def test_a_train_call_makes_its_auxiliary_updates_before_its_agent_updates():
    """gradient_steps=2: the OFENet's two updates, then SAC's two, as the module's docstring says."""
    model = make(OFESAC, gym.make("Hopper-v4"), learning_starts=100, ofe_pretrain_steps=3, ofe_batch_size=32,
                 batch_size=32, train_freq=2, gradient_steps=2, seed=1)
    order = []
    for name, optimizer in (("aux", model.ofe_optimizer), ("critic", model.critic.optimizer),
                            ("actor", model.actor.optimizer)):
        step = optimizer.step
        optimizer.step = lambda *a, name=name, step=step, **k: order.append(name) or step(*a, **k)
    model.learn(110)
    assert order[:3] == ["aux"] * 3  # the pre-training
    calls = order[3:]
    per_call = ["aux", "aux", "critic", "actor", "critic", "actor"]
    assert len(calls) == len(per_call) * 5 and calls == per_call * 5  # steps 102, 104, ..., 110
