"""What PPO does differently: GAE and returns-to-go, the observation normaliser, OFENet without action branch."""

import numpy as np
import pytest
import torch
from conftest import load_script, replay_last_evaluation, tiny_run

import run_utils as ru

ppo = load_script("ppo_ofe.py")


def test_gae_and_returns_against_a_hand_computed_rollout():
    """Three steps of one env: a time-out after step 1 (bootstraps from V(final obs) = 2), the rollout ends
    after step 2 (bootstraps from V(o_T) = 4); gamma 0.9, lambda 0.8."""
    rew, val = torch.tensor([[1.0], [2.0], [3.0]]), torch.tensor([[0.5], [1.0], [1.5]])
    ended, bootstrap = torch.tensor([[False], [True], [False]]), torch.tensor([[0.0], [2.0], [4.0]])
    adv, ret = ppo.advantages_and_returns(rew, val, ended, bootstrap, gamma=0.9, lam=0.8)
    # t=2: 3 + .9*4 - 1.5 = 5.1; t=1: 2 + .9*2 - 1 = 2.8, cut; t=0: (1 + .9*1 - .5) + .72*2.8 = 3.416
    torch.testing.assert_close(adv[:, 0], torch.tensor([3.416, 2.8, 5.1]))
    # returns-to-go: 3 + .9*4 = 6.6; 2 + .9*2 = 3.8; 1 + .9*3.8 = 4.42
    torch.testing.assert_close(ret[:, 0], torch.tensor([4.42, 3.8, 6.6]))


def test_a_termination_bootstraps_nothing():
    adv, ret = ppo.advantages_and_returns(torch.tensor([[1.0], [1.0]]), torch.tensor([[0.3], [0.7]]),
                                          torch.tensor([[True], [False]]), torch.tensor([[0.0], [5.0]]), 0.99, 0.95)
    torch.testing.assert_close(ret[0, 0], torch.tensor(1.0))
    torch.testing.assert_close(adv[0, 0], torch.tensor(0.7))


def test_normalizer_matches_numpy_over_batches_and_clips():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, [0.1, 10.0], size=(1000, 2)).astype(np.float32)
    norm = ppo.ObsNormalizer(2, clip=5.0)
    for chunk in np.array_split(data, 7):
        norm.update(torch.as_tensor(chunk))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-5)
    assert norm(torch.tensor([[1e6, -1e6]])).tolist() == [[5.0, -5.0]]


def test_ppo_ofenet_has_no_action_branch():
    agent = ppo.Agent(ppo.Args(), 11, 3, -np.ones(3), np.ones(3), 11, "cpu")
    assert agent.feats.phi_oa is None and agent.feats.f_pred.in_features == 251
    assert agent.actor.mean[0].in_features == 251 and agent.critic[0].in_features == 251


# in the fast loop: it reads the run the fast loop trains for tests/test_smoke.py
def test_normalizer_round_trips_through_model_pt(shared):
    out, _ = shared.run(*tiny_run("ppo_ofe.py"))  # tests/test_smoke.py's PPO (OFE) run
    model = torch.load(out / "model.pt", weights_only=True)
    # two rollouts of 100: as in the authors' release, the random phase's observations are not counted
    assert model["normalizer"]["count"] == 200
    args = ppo.Args(**model["args"])
    env = ru.make_env("Hopper-v4", {})
    agent = ppo.Agent(args, 11, 3, env.action_space.low, env.action_space.high, 11, "cpu")
    fresh = {k: v.clone() for k, v in agent.normalizer.state_dict().items()}
    for k, m in agent.modules().items():
        m.load_state_dict(model[k])
    act = lambda o: agent.act(o, deterministic=True)
    csv_return, replayed = replay_last_evaluation(out, act, args)
    assert replayed == csv_return  # the policy the last evaluation scored, its normaliser included
    agent.normalizer.load_state_dict(fresh)
    assert replay_last_evaluation(out, act, args)[1] != csv_return  # without the saved statistics, another policy


@pytest.mark.parametrize("env_id", ["Hopper-v4", "Ant-v5"])
def test_env_state_continues_an_episode_exactly(env_id):
    env, clone = ru.make_env(env_id, {}), ru.make_env(env_id, {})
    env.reset(seed=0)
    clone.reset(seed=99)
    rng = np.random.default_rng(0)
    for _ in range(25):
        env.step(rng.uniform(-0.3, 0.3, env.action_space.shape))
    assert ru.set_env_state(clone, ru.env_state(env))
    for _ in range(40):
        a = rng.uniform(-0.3, 0.3, env.action_space.shape)
        assert np.array_equal(env.step(a)[0], clone.step(a)[0])
    assert np.array_equal(env.reset()[0], clone.reset()[0])  # the task's generator came along too
