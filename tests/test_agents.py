"""What every agent must do with its OFENet: only the auxiliary loss trains it, in train() mode only there."""

import collections
import copy

import pytest
import torch
from conftest import load_script

import run_utils as ru

AGENTS = ["sac_ofe.py", "td3_ofe.py"]


def make_agent(script, obs_dim=11, act_dim=3, **kw):
    m = load_script(script)
    args = m.Args(batch_size=32, ofe_batch_size=32, **kw)
    return m, m.Agent(args, obs_dim, act_dim, -torch.ones(act_dim), torch.ones(act_dim), obs_dim, "cpu")


def fake_batch(obs_dim=11, act_dim=3, n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, obs_dim, generator=g) * 3 + 1, torch.rand(n, act_dim, generator=g) * 2 - 1,
            torch.randn(n, generator=g), torch.randn(n, obs_dim, generator=g) * 3 + 1, torch.zeros(n))


@pytest.mark.parametrize("script", AGENTS)
def test_only_the_aux_update_uses_batch_statistics(script):
    _, agent = make_agent(script)
    assert not agent.feats.training
    before = copy.deepcopy(agent.feats.state_dict())
    agent.aux_update(fake_batch())
    after = agent.feats.state_dict()
    assert not agent.feats.training
    assert not torch.equal(before["phi_o.0.bn.running_mean"], after["phi_o.0.bn.running_mean"])
    assert not torch.equal(before["phi_o.0.fc.weight"], after["phi_o.0.fc.weight"])


@pytest.mark.parametrize("script", AGENTS)
def test_agent_updates_leave_the_ofenet_alone(script):
    _, agent = make_agent(script)
    feats, actor, qf = (copy.deepcopy(m.state_dict()) for m in (agent.feats, agent.actor, agent.qf))
    for seed in range(4):
        agent.update(fake_batch(seed=seed))
    for k, v in agent.feats.state_dict().items():  # weights and running statistics alike
        assert torch.equal(v, feats[k]), k
    assert not torch.equal(agent.actor.state_dict()["fc1.weight"], actor["fc1.weight"])
    assert not torch.equal(agent.qf.state_dict()["fc1.weight"], qf["fc1.weight"])
    assert all(p.requires_grad for p in agent.feats.parameters())  # frozen() gave the gradients back


@pytest.mark.parametrize("script", AGENTS)
def test_no_aux_lets_the_critic_loss_train_the_ofenet(script):
    _, agent = make_agent(script, no_aux=True)
    assert agent.feats.f_pred is None and agent.ofe_optimizer is None
    before = copy.deepcopy(agent.feats.state_dict())
    agent.update(fake_batch())
    after = agent.feats.state_dict()
    for name in ("phi_o.0.fc.weight", "phi_oa.0.fc.weight", "phi_o.0.bn.running_mean"):
        assert not torch.equal(before[name], after[name]), name


@pytest.mark.parametrize("script,no_aux", [("sac_ofe.py", False), ("sac_ofe.py", True), ("td3_ofe.py", False),
                                           ("td3_ofe.py", True), ("ml_sac.py", False)])
def test_the_actors_loss_gives_the_critics_and_the_ofenet_no_weight_gradient(script, no_aux):
    """The agent's own update: each critic weight gets the gradient of the critics' loss alone, the OFENet's weights
    none (under --no-aux, that of the critics' loss alone); the actor's loss needs dQ/da only."""
    if script == "ml_sac.py":
        m = load_script(script)
        agent = m.Agent(m.Args(batch_size=32, ml_batch_size=32), 11, 3, -torch.ones(3), torch.ones(3), "cpu")
    else:
        _, agent = make_agent(script, no_aux=no_aux)
    counts = collections.Counter()
    for name, module in (("qf", agent.qf), ("feats", agent.feats), ("actor", agent.actor)):
        for p in module.parameters():
            p.register_post_accumulate_grad_hook(lambda p, name=name: counts.update([name]))
    sizes = {name: len(list(m.parameters())) for name, m in (("qf", agent.qf), ("feats", agent.feats),
                                                              ("actor", agent.actor))}
    for seed in range(2):  # TD3's second update is its first of the actor
        agent.update(fake_batch(seed=seed))
    assert sizes["feats"] > 0 and counts["qf"] == 2 * sizes["qf"]
    assert counts["feats"] == (2 * sizes["feats"] if no_aux else 0)
    assert counts["actor"] == (1 if script == "td3_ofe.py" else 2) * sizes["actor"]  # the actor's loss did run


def test_td3_updates_its_actor_and_targets_every_second_step():
    _, agent = make_agent("td3_ofe.py")
    snapshot = lambda: [copy.deepcopy(m.state_dict()["fc1.weight"]) for m in
                        (agent.actor, agent.actor_target, agent.qf, agent.qf_target)]
    changed = lambda a, b: [not torch.equal(x, y) for x, y in zip(a, b)]
    s0 = snapshot()
    assert set(agent.update(fake_batch(seed=0))) == {"qf_loss"}
    s1 = snapshot()
    assert changed(s0, s1) == [False, False, True, False]  # critics only
    assert set(agent.update(fake_batch(seed=1))) == {"qf_loss", "actor_loss"}
    assert changed(s1, snapshot()) == [True, True, True, True]


def test_td3_noise_is_clipped_and_actions_stay_in_bounds():
    m = load_script("td3_ofe.py")
    actor = m.Actor(5, 2, (16, 16), torch.tensor([-2.0, 0.0]), torch.tensor([2.0, 1.0]))
    action = actor(torch.randn(1000, 5))
    assert (action[:, 0].abs() <= 2).all() and ((action[:, 1] >= 0) & (action[:, 1] <= 1)).all()
    centre = torch.zeros(1000, 2) + torch.tensor([0.0, 0.5])
    noisy = actor.perturbed(centre, std=10.0, clip=0.5)
    assert torch.allclose((noisy - centre).abs().amax(0), torch.tensor([1.0, 0.25]))  # clip * half-range
    assert ((actor.perturbed(action, std=10.0) - actor.action_bias).abs() <= actor.action_scale + 1e-6).all()


def test_td3_same_params_widths_match_the_ofe_actor():
    m = load_script("td3_ofe.py")
    net = m.OFENet(111, 8, target_dim=27)
    widths = ru.same_params_widths(111, 8, ru.count_params(net.phi_o), net.dim_z_o, (400, 300))
    count = lambda in_dim, w: (in_dim + 1) * w[0] + (w[0] + 1) * w[1] + (w[1] + 1) * 8
    budget = ru.count_params(net.phi_o) + count(net.dim_z_o, (400, 300))
    assert widths == (574, 430) and count(111, widths) <= budget < count(111, (575, 431))
