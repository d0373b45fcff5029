"""Lines that once no test held (issue 60, item 3): the actor's gradient through its critics, the replay's draws, and
the OFENet's initialisation. Each test was seen red on the mutant its docstring names (the commit message lists
them)."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import load_script

import run_utils as ru

OBS, ACT = 11, 3


def batch(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, OBS, generator=g), torch.rand(n, ACT, generator=g) * 2 - 1, torch.randn(n, generator=g),
            torch.randn(n, OBS, generator=g), torch.zeros(n))


def cosine(a, b):
    return float(torch.dot(a, b) / (a.norm() * b.norm()))


def flat(params):
    """The parameters' gradients as one vector; zeros where none reached one (Q of the deterministic action never
    reads SAC's log-std head)."""
    return torch.cat([torch.zeros(p.numel()) if p.grad is None else p.grad.reshape(-1) for p in params])


def script_agent(script):
    """An agent of the script with a near-zero, fixed temperature (SAC's actor's loss is then -Q alone), and how it
    computes Q of its deterministic action on a batch of observations (SAC: the critics' min; TD3: Q1)."""
    m = load_script(script)
    if script == "td3_ofe.py":
        args = m.Args(batch_size=64, ofe_batch_size=64, policy_delay=1)
        agent = m.Agent(args, OBS, ACT, -torch.ones(ACT), torch.ones(ACT), OBS, "cpu")
        q = lambda obs: agent.qf(agent.feats.encode_action(z := agent.feats.encode_obs(obs), agent.actor(z)))[0]
    else:
        ofe = {"ml_sac.py": dict(ml_batch_size=64)}.get(script, dict(ofe_batch_size=64))
        args = m.Args(batch_size=64, alpha=1e-8, autotune=False, **ofe)
        extra = () if script == "ml_sac.py" else (OBS,)
        agent = m.Agent(args, OBS, ACT, -torch.ones(ACT), torch.ones(ACT), *extra, "cpu")

        def q(obs):
            z_o = agent.feats.encode_obs(obs)
            return agent.qf(agent.feats.encode_action(z_o, agent.actor.deterministic(z_o))).min(0).values
    return agent, agent.actor, agent.actor_optimizer, q


@pytest.mark.parametrize("script", ["sac_ofe.py", "td3_ofe.py", "ml_sac.py"])
def test_the_actors_step_climbs_its_critics_q(script):
    """Mutant: the actor's loss reading `q_pi.detach()` (sac_ofe.py, ml_sac.py) or the TD3 critic's output detached:
    every loss value unchanged, the gradient through the critics gone. The actor's gradient, as its optimiser steps,
    points down -Q's gradient (cosine against Q of the deterministic action: the sampled one's noise aside), as large
    as it; one step then raises the critics' Q of its actions on the batch."""
    torch.manual_seed(0)
    agent, actor, optimizer, q = script_agent(script)
    obs = batch()[0]
    seen = []
    step = optimizer.step

    def step_and_look(*a, **k):  # the critics have just made their own step: Q is theirs now
        grad = flat(actor.parameters())
        actor.zero_grad()
        with ru.frozen(agent.qf, agent.feats):
            q(obs).mean().backward()
        reference = flat(actor.parameters())
        with torch.no_grad():
            before = q(obs).mean().item()
        for p, g in zip(actor.parameters(), torch.split(grad, [p.numel() for p in actor.parameters()])):
            p.grad = g.view_as(p).clone()
        out = step(*a, **k)
        with torch.no_grad():
            seen.append((grad, reference, before, q(obs).mean().item()))
        return out

    optimizer.step = step_and_look
    agent.update(batch())
    (grad, reference, before, after), = seen
    assert cosine(-grad, reference) > 0.5 and grad.norm() > 0.1 * reference.norm()
    assert after > before


@pytest.mark.parametrize("name", ["OFESAC", "OFETD3"])
def test_the_sb3_classes_actors_step_follows_their_critics(name):
    """Mutant: OFECritic.z_oa detaching the actions (the SB3 classes' one change to the critic's graph): SB3's actor
    loss then has no gradient through the critic, and the actor learns from the entropy term alone (SAC) or not at
    all (TD3)."""
    from stable_baselines3.common.noise import NormalActionNoise

    from ofenet.sb3 import OFESAC, OFETD3

    cls = {"OFESAC": OFESAC, "OFETD3": OFETD3}[name]
    kwargs = dict(learning_starts=100, ofe_pretrain_steps=5, batch_size=64, ofe_batch_size=64, seed=1,
                  policy_kwargs=dict(net_arch=[32, 32]), ofe_kwargs=dict(num_layers=2, total_units=16))
    if cls is OFESAC:
        kwargs["ent_coef"] = 1e-8  # fixed and near zero: the actor's loss is -Q
    else:
        kwargs.update(policy_delay=1, action_noise=NormalActionNoise(np.zeros(3), 0.1 * np.ones(3)))
    model = cls("MlpPolicy", gym.make("Hopper-v4"), **kwargs)
    model.learn(101)  # the random phase and pre-training: one learning step would follow
    policy, obs = model.policy, torch.as_tensor(model.replay_buffer.observations[:64, 0])
    actor, seen = policy.actor, []
    step = actor.optimizer.step

    def q(o):
        return model.critic(o, actor(o))[0] if cls is OFETD3 else \
            torch.min(*model.critic(o, actor(o, deterministic=True)))

    def step_and_look(*a, **k):
        grad = flat(actor.parameters())
        saved = [None if p.grad is None else p.grad.clone() for p in actor.parameters()]
        actor.zero_grad()
        policy.set_training_mode(False)
        for p in model.critic.parameters():
            p.requires_grad_(False)
        q(obs).mean().backward()
        for p in model.critic.parameters():
            p.requires_grad_(True)
        reference = flat(actor.parameters())
        for p, g in zip(actor.parameters(), saved):
            p.grad = g
        seen.append((grad, reference))
        return step(*a, **k)

    actor.optimizer.step = step_and_look
    model.train(gradient_steps=1, batch_size=64)
    (grad, reference), = seen
    assert cosine(-grad, reference) > 0.5
    assert grad.norm() > 0.1 * reference.norm()


def test_the_replay_draws_every_stored_row_the_newest_included():
    """Mutant: `torch.randint(self.size - 1, ...)`: the newest transition never drawn. Uniform over what is stored,
    before and after the buffer wraps."""
    rb = ru.ReplayBuffer(50, 1, 1, "cpu")
    for i in range(30):
        rb.add([float(i)], [0.0], 0.0, [0.0], False)
    torch.manual_seed(0)
    drawn = torch.cat([rb.sample(256)[0][:, 0] for _ in range(40)])
    counts = torch.bincount(drawn.long(), minlength=30)
    assert len(counts) == 30 and counts.min() > 0.5 * counts.float().mean()  # each of the 30, the newest (29) too
    for i in range(30, 70):  # wrapped: rows 20-69 stored, 69 the newest
        rb.add([float(i)], [0.0], 0.0, [0.0], False)
    drawn = torch.cat([rb.sample(256)[0][:, 0] for _ in range(40)]).long()
    assert set(drawn.tolist()) == set(range(20, 70))


@pytest.mark.parametrize("script", ["sac_ofe.py", "ppo_ofe.py", "ofenet/network.py"])
def test_the_ofenet_starts_as_the_releases_keras_layers(script):
    """Mutant: ofe_linear keeping PyTorch's default initialisation (Kaiming-uniform weights, biases up to
    1/sqrt(fan_in)): the release's Keras Dense layers start with Glorot-uniform weights, bound sqrt(6 / (fan_in +
    fan_out)), and zero biases, in every OFENet layer and f_pred."""
    m = load_script(script) if script.endswith("_ofe.py") else __import__("ofenet").network
    torch.manual_seed(0)
    net = m.OFENet(111, 8, target_dim=27, num_layers=6)
    linears = [layer for layer in net.modules() if isinstance(layer, torch.nn.Linear)]
    assert len(linears) == 2 * 6 + 1  # every layer of each branch, and f_pred
    for layer in linears:
        fan_out, fan_in = layer.weight.shape
        bound = math.sqrt(6 / (fan_in + fan_out))
        w = layer.weight.detach()
        assert torch.count_nonzero(layer.bias) == 0
        assert w.abs().max() <= bound and w.abs().max() > 0.9 * bound  # fills its range, no further
        assert abs(w.std().item() - bound / math.sqrt(3)) < 0.1 * bound / math.sqrt(3)  # uniform's std
