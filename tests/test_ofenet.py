"""The OFENet against the facts of the paper and the authors' release (../shared/reference-notes.md)."""

import re

import gymnasium as gym
import numpy as np
import pytest
import torch

import run_utils as ru
import sac_ofe as s


def test_hopper_dims():
    net = s.OFENet(11, 3)
    assert (net.dim_z_o, net.dim_z_oa) == (251, 494)
    z_o, z_oa = net.encode_obs(torch.randn(5, 11)), net.encode_obs_action(torch.randn(5, 11), torch.randn(5, 3))
    assert z_o.shape == (5, 251) and z_oa.shape == (5, 494)
    assert [layer.fc.out_features for layer in net.phi_o] == [40] * 6


def test_ant_parameter_counts_match_paper_appendix():
    net = s.OFENet(111, 8, target_dim=27)
    assert ru.count_params(net.phi_o) == 51_840
    actor = s.Actor(net.dim_z_o, 8, 256, -torch.ones(8), torch.ones(8))
    assert sum(ru.count_params(m) for m in (actor.fc1, actor.fc2, actor.fc_mean)) == 157_960
    assert ru.same_params_widths(111, 8, 51_840, net.dim_z_o, (256, 256)) == (401, 401)


# Each block at two depths, each activation at least once (an activation changes no size: a grid of both would
# run the same check 30 times)
BLOCKS = [("densenet", 2), ("densenet", 8), ("mlp", 1), ("mlp", 4), ("resnet", 2), ("resnet", 8)]
ACTIVATIONS = sorted(s.ACTIVATIONS)


@pytest.mark.parametrize("block,layers,activation", [(*BLOCKS[i % len(BLOCKS)], ACTIVATIONS[i % len(ACTIVATIONS)])
                                                     for i in range(max(len(BLOCKS), len(ACTIVATIONS)))])
def test_every_block_gives_the_same_sizes(block, layers, activation):
    net = s.OFENet(17, 6, num_layers=layers, block=block, activation=activation)
    assert (net.dim_z_o, net.dim_z_oa) == (257, 503)
    net.train()
    loss = net.aux_loss(torch.randn(8, 17), torch.randn(8, 6), torch.randn(8, 17))
    loss.backward()
    assert torch.isfinite(loss)
    assert net.encode_obs_action(torch.randn(4, 17), torch.randn(4, 6)).shape == (4, 503)



def test_densenet_output_contains_its_input():
    net = s.OFENet(11, 3)
    obs, act = torch.randn(4, 11), torch.randn(4, 3)
    z_o = net.encode_obs(obs)
    z_oa = net.encode_action(z_o, act)
    assert torch.equal(z_o[:, -11:], obs)  # new units first, input after
    assert torch.equal(z_oa[:, -(251 + 3):], torch.cat([z_o, act], 1))


def test_batchnorm_follows_keras_defaults_and_can_be_removed():
    bns = [m for m in s.OFENet(11, 3).modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert len(bns) == 12 and all(bn.momentum == 0.01 and bn.eps == 1e-3 for bn in bns)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in s.OFENet(11, 3, batchnorm=False).modules())


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="divisible"):
        s.OFENet(11, 3, num_layers=7)
    with pytest.raises(ValueError, match="even"):
        s.OFENet(11, 3, num_layers=3, block="resnet")
    with pytest.raises(ValueError, match="target_dim"):
        s.OFENet(11, 3, target_dim=12)


def test_no_action_branch_predicts_from_z_o():
    net = s.OFENet(11, 3, action_branch=False)
    assert net.phi_oa is None and net.dim_z_oa is None and net.f_pred.in_features == 251
    assert net.aux_loss(torch.randn(4, 11), None, torch.randn(4, 11)).ndim == 0


def test_twin_q_equals_two_separate_networks():
    qf = s.TwinQ(7, (16, 16))
    x = torch.randn(5, 7)
    for i in range(2):
        w1, b1 = qf.fc1.weight[16 * i:16 * (i + 1)], qf.fc1.bias[16 * i:16 * (i + 1)]
        h = torch.relu(x @ w1.T + b1)
        h = torch.relu(h @ qf.w2[i] + qf.b2[i])
        torch.testing.assert_close(qf(x)[i], (h @ qf.w3[i] + qf.b3[i]).squeeze(-1))


def test_actor_log_prob_is_the_unit_range_actions_by_torch_distributions():
    """The density of tanh(u), whatever the task's range: bounds whose scales (2, 1, 0.4) multiply to 0.8, not 1, so
    that a log(action_scale) term would show."""
    torch.manual_seed(0)
    actor = s.Actor(5, 3, 16, torch.tensor([-2.0, -1, 0]), torch.tensor([2.0, 1, 0.8]))
    z = torch.randn(64, 5)
    torch.manual_seed(1)
    action, log_prob = actor.sample(z)
    torch.manual_seed(1)
    mean, log_std = actor(z)
    u = mean + log_std.exp() * torch.randn_like(mean)
    y = torch.tanh(u)
    gaussian = torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
    expected = (gaussian - torch.log(1 - y.pow(2) + 1e-12)).sum(1)
    torch.testing.assert_close(action, y * actor.action_scale + actor.action_bias)
    torch.testing.assert_close(log_prob, expected, rtol=1e-4, atol=1e-3)
    assert abs(torch.log(actor.action_scale).sum()) > 0.2  # the two conventions are 0.22 apart here


@pytest.mark.parametrize("env_id,kwargs,obs_dim,target_dim", [
    ("Hopper-v4", {}, 11, 11), ("Hopper-v5", {}, 11, 11), ("Ant-v4", {}, 27, 27),
    ("Ant-v4", {"use_contact_forces": True}, 111, 27), ("Ant-v5", {}, 105, 27),
    ("Ant-v5", {"include_cfrc_ext_in_observation": False}, 27, 27),
    ("Humanoid-v4", {}, 376, 292), ("Humanoid-v5", {}, 348, 270)])
def test_default_target_leaves_out_contact_forces(env_id, kwargs, obs_dim, target_dim):
    env = ru.make_env(env_id, kwargs)
    assert env.observation_space.shape == (obs_dim,)
    assert ru.default_target_dim(env) == target_dim


@pytest.mark.slow
def test_aux_loss_explains_most_of_the_target_variance(random_transitions):
    """On real random-action transitions, the held-out loss falls below 10% of the target's variance."""
    torch.manual_seed(0)
    obs, act, next_obs = random_transitions
    train, test = slice(0, 5000), slice(5000, None)
    net = s.OFENet(obs.shape[1], act.shape[1], num_layers=8)
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    with torch.no_grad():
        first = net.aux_loss(obs[test], act[test], next_obs[test]).item()
    for _ in range(1000):  # below 10% from about 500 on (0.093 at 500, 0.076 at 1000, 0.070 at 2000)
        idx = torch.randint(5000, (256,))
        net.train()
        loss = net.aux_loss(obs[train][idx], act[train][idx], next_obs[train][idx])
        net.eval()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = net.aux_loss(obs[test], act[test], next_obs[test]).item()
    variance = next_obs[test].var(0).mean().item()
    assert final < 0.1 * variance < first, (first, final, variance)


def test_shared_block_needs_nothing_but_torch():
    """The block between the markers runs on its own: a researcher can paste it into their code."""
    src = open(s.__file__).read()
    block = src[src.index("# ======== OFENet"):src.index("# ======== end of the shared OFENet block")]
    namespace = {}
    exec("import torch\nimport torch.nn as nn\nimport torch.nn.functional as F\n" + block, namespace)
    net = namespace["OFENet"](11, 3)
    assert net.encode_obs_action(torch.randn(2, 11), torch.randn(2, 3)).shape == (2, 494)


def test_make_env_refuses_discrete_actions():
    with pytest.raises(SystemExit, match="Discrete"):
        ru.make_env("CartPole-v1", {})
    assert isinstance(ru.make_env("Hopper-v5", {}).action_space, gym.spaces.Box)


def test_ofenet_sizes_that_are_not_ints_of_at_least_one_are_refused():
    import ofenet

    for OFENet in (ofenet.OFENet, s.OFENet):
        for kwargs, message in ((dict(num_layers=2.0), "num_layers must be an int of at least 1, not 2.0"),
                                (dict(total_units=240.0), "total_units must be an int of at least 1, not 240.0"),
                                (dict(obs_dim=0), "obs_dim must be an int of at least 1, not 0"),
                                (dict(act_dim=0), "act_dim must be an int of at least 1, not 0"),
                                (dict(target_dim=-1), "target_dim must be an int of at least 0, not -1"),
                                (dict(num_layers=True), "num_layers must be an int of at least 1, not True")):
            with pytest.raises(ValueError, match=re.escape(message)):
                OFENet(**{"obs_dim": 11, "act_dim": 3, **kwargs})
    assert ofenet.OFENet(np.int64(11), 0, action_branch=False, num_layers=np.int64(2)).dim_z_o == 251
