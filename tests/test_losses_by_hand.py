"""Every update function's loss or target on a tiny fixed batch, against the same thing computed by hand (plain numpy
or torch ops, written from the papers' formulas): SAC, TD3, ML-SAC, PPO, the OFENet's auxiliary update, SB3's train.

The networks' own outputs (Q, pi, V) are read off the modules where the formula is the point; the twin critics, the
squashed Gaussian's density and the OFENet's forward pass are computed by hand from the weights."""

import copy
import math

import numpy as np
import pytest
import torch
from conftest import load_script

sac, td3, ml, ppo = (load_script(s) for s in ("sac_ofe.py", "td3_ofe.py", "ml_sac.py", "ppo_ofe.py"))

N, OBS, ACT = 5, 3, 2


@pytest.fixture(autouse=True)
def seeded():
    """The same initial weights whatever ran before."""
    torch.manual_seed(0)


def fixed_batch(seed=0, obs_dim=OBS, act_dim=ACT):
    """obs, act, reward, next_obs, terminated: one termination among N transitions."""
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(N, obs_dim, generator=g), torch.rand(N, act_dim, generator=g) * 2 - 1,
            torch.randn(N, generator=g), torch.randn(N, obs_dim, generator=g), torch.tensor([0.0, 1, 0, 0, 0]))


def np_(t):
    return t if isinstance(t, np.ndarray) else t.detach().double().numpy()


def twin_q_by_hand(qf, z_oa):
    """Both critics of a TwinQ, from its weights: two ReLU MLPs side by side; shape (2, batch)."""
    w1, b1 = np_(qf.fc1.weight), np_(qf.fc1.bias)
    h1 = qf.h1
    out = []
    for i in range(2):
        h = np.maximum(np_(z_oa) @ w1[i * h1:(i + 1) * h1].T + b1[i * h1:(i + 1) * h1], 0)
        h = np.maximum(h @ np_(qf.w2)[i] + np_(qf.b2)[i], 0)
        out.append((h @ np_(qf.w3)[i] + np_(qf.b3)[i])[:, 0])
    return np.stack(out)


def shake(module, seed=1):
    """Move a (target) network away from its online copy, so that mixing up the two shows."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.3)


def sac_agent(script, obs_dim=OBS, **kw):
    low, high = -np.ones(ACT), np.ones(ACT)
    if script == "ml_sac.py":
        return ml.Agent(ml.Args(hidden_dim=8, ml_size="2", ml_hidden=4, **kw), obs_dim, ACT, low, high, "cpu")
    return sac.Agent(sac.Args(no_ofe=True, hidden_dim=8, **kw), obs_dim, ACT, low, high, obs_dim, "cpu")


def z_o_by_hand(agent, obs):
    """sac_ofe.py --no-ofe reads the observation; ML-SAC's model network encodes it linearly, z_o = W o + b."""
    if isinstance(agent.feats, ml.ModelNetwork):
        return np_(obs) @ np_(agent.feats.encoder.weight).T + np_(agent.feats.encoder.bias)
    return np_(obs)


# ---------------- SAC and ML-SAC ----------------

@pytest.mark.parametrize("script", ["sac_ofe.py", "ml_sac.py"])
def test_sac_critic_loss_is_both_critics_squared_soft_td_error(script):
    """y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s')); loss = sum_i mean (Q_i(s, a) - y)^2."""
    agent = sac_agent(script, gamma=0.9, alpha=0.5)
    shake(agent.qf_target)
    obs, act, rew, next_obs, term = fixed_batch()
    a_next, logp_next = torch.rand(N, ACT) * 2 - 1, torch.randn(N)
    agent.actor.sample = lambda z_o: (a_next, logp_next)  # the policy's draw at s', fixed
    loss, _ = agent.critic_loss(obs, act, rew, next_obs, term)

    z_oa_next = np.concatenate([z_o_by_hand(agent, next_obs), np_(a_next)], 1)
    soft_v = twin_q_by_hand(agent.qf_target, z_oa_next).min(0) - 0.5 * np_(logp_next)
    y = np_(rew) + 0.9 * (1 - np_(term)) * soft_v
    q = twin_q_by_hand(agent.qf, np.concatenate([z_o_by_hand(agent, obs), np_(act)], 1))
    assert loss.item() == pytest.approx(((q - y) ** 2).mean(1).sum(), rel=1e-5)


@pytest.mark.parametrize("script", ["sac_ofe.py", "ml_sac.py"])
def test_sac_actor_and_temperature_losses(script):
    """actor: mean(alpha log pi - min_i Q_i(s, a~pi)); temperature: -mean(log alpha (log pi + target entropy))."""
    agent = sac_agent(script, alpha=0.3)
    obs = fixed_batch()[0]
    a_pi, logp = torch.rand(N, ACT) * 2 - 1, torch.randn(N)
    agent.actor.sample = lambda z_o: (a_pi, logp)
    z_o = agent.feats.encode_obs(obs)
    # sac_ofe.py's actor reads (obs, z_o) (--actor-input picks one) and returns a third: its entropy and mean Q
    actor_loss, alpha_loss, *stats = agent.actor_loss((obs, z_o) if script == "sac_ofe.py" else z_o)

    q = twin_q_by_hand(agent.qf, np.concatenate([z_o_by_hand(agent, obs), np_(a_pi)], 1))
    assert actor_loss.item() == pytest.approx((0.3 * np_(logp) - q.min(0)).mean(), rel=1e-5)
    assert alpha_loss.item() == pytest.approx(-(math.log(0.3) * (np_(logp) - ACT)).mean(), rel=1e-5)
    if stats:
        assert stats[0]["entropy"].item() == pytest.approx(-np_(logp).mean(), rel=1e-5)
        assert stats[0]["q_pi"].item() == pytest.approx(q.min(0).mean(), rel=1e-5)


@pytest.mark.parametrize("actor_input,critic_input", [("z_o", "z_oa"), ("obs", "z_oa"), ("z_o", "obs"), ("obs", "obs")])
def test_sac_targets_and_losses_read_what_the_input_flags_say(actor_input, critic_input):
    """sac_ofe.py's --actor-input and --critic-input (issue 39's controls): the actor reads z_o or the observation,
    the critics z_oa or (observation, action), at s and s', in the TD target, the critics' loss and the actor's;
    z_o and z_oa are read off a 2-layer OFENet (its forward pass is test_the_aux_update's)."""
    low, high = -np.ones(ACT), np.ones(ACT)
    args = sac.Args(hidden_dim=8, ofe_layers=2, ofe_units=4, gamma=0.9, alpha=0.5, actor_input=actor_input,
                    critic_input=critic_input)
    agent = sac.Agent(args, OBS, ACT, low, high, OBS, "cpu")
    agent.feats.eval()  # as between aux updates
    shake(agent.qf_target)
    obs, act, rew, next_obs, term = fixed_batch()
    with torch.no_grad():
        z_o, z_o_next = agent.feats.encode_obs(obs), agent.feats.encode_obs(next_obs)
        pi_in = lambda o, z: np_(o if actor_input == "obs" else z)
        q_in = lambda o, z, a: np.concatenate([np_(o), np_(a)], 1) if critic_input == "obs" else \
            np_(agent.feats.encode_action(z, a))
    read, draws = [], iter([(torch.rand(N, ACT) * 2 - 1, torch.randn(N)) for _ in range(2)])
    (a_next, logp_next), (a_pi, logp) = draw = next(draws), next(draws)
    agent.actor.sample = lambda x: (read.append(np_(x)), draw[len(read) - 1])[1]  # s' first, then s

    loss, for_actor = agent.critic_loss(obs, act, rew, next_obs, term)
    y = np_(rew) + 0.9 * (1 - np_(term)) * (twin_q_by_hand(agent.qf_target, q_in(next_obs, z_o_next, a_next)).min(0)
                                            - 0.5 * np_(logp_next))
    q = twin_q_by_hand(agent.qf, q_in(obs, z_o, act))
    assert loss.item() == pytest.approx(((q - y) ** 2).mean(1).sum(), rel=1e-5)
    actor_loss, _, _ = agent.actor_loss(for_actor)
    q_pi = twin_q_by_hand(agent.qf, q_in(obs, z_o, a_pi)).min(0)
    assert actor_loss.item() == pytest.approx((0.5 * np_(logp) - q_pi).mean(), rel=1e-5)
    np.testing.assert_allclose(read[0], pi_in(next_obs, z_o_next), rtol=1e-6)
    np.testing.assert_allclose(read[1], pi_in(obs, z_o), rtol=1e-6)


@pytest.mark.parametrize("script", ["sac_ofe.py", "ml_sac.py"])
def test_sac_policy_samples_a_squashed_gaussian_and_its_log_density(script):
    """a = tanh(u) scale + bias, u ~ N(mu, sigma); log pi = sum log N(u) - log(1 - tanh(u)^2) (of the unit-range
    action: the task's scale adds no term)."""
    m = ml if script == "ml_sac.py" else sac
    actor = m.Actor(OBS, ACT, 8, np.array([-2.0, 0.0]), np.array([2.0, 2.0]))  # log-scales summing to log 2, not 0
    with torch.no_grad():  # wider log-stds than a fresh actor's, so that tanh saturates somewhere
        actor.fc_logstd.bias.fill_(1.0)
    z_o = fixed_batch()[0]
    torch.manual_seed(3)
    action, logp = actor.sample(z_o)
    torch.manual_seed(3)
    eps = np_(torch.randn(N, ACT))  # the one draw sample() makes
    mean, log_std = (np_(x) for x in actor(z_o))
    u = mean + np.exp(log_std) * eps
    log_n = -0.5 * eps ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    log_sech2 = 2 * np.log(2) - 2 * np.logaddexp(u, -u)  # log(1 - tanh(u)^2), exact where tanh(u) rounds to 1
    by_hand = (log_n - log_sech2).sum(1)
    np.testing.assert_allclose(np_(logp), by_hand, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np_(action), np.tanh(u) * [2.0, 1.0] + [0.0, 1.0], rtol=1e-5, atol=1e-6)
    assert (np.exp(log_std) > 1).any()


@pytest.mark.parametrize("script", ["sac_ofe.py", "ml_sac.py"])
def test_sac_update_moves_the_target_critics_by_tau(script):
    """After one update: Q' <- (1 - tau) Q' + tau Q, with Q the critics just updated."""
    agent = sac_agent(script, tau=0.1)
    shake(agent.qf_target)
    before = [np_(p) for p in agent.qf_target.parameters()]
    agent.update(fixed_batch())
    for old, new, online in zip(before, agent.qf_target.parameters(), agent.qf.parameters()):
        np.testing.assert_allclose(np_(new), 0.9 * old + 0.1 * np_(online), rtol=1e-5, atol=1e-6)


def test_ml_sac_model_loss_predicts_the_next_code_and_the_reward():
    """mean ||f(z_o, a) - W o'||^2 + lambda_m mean (r_hat - r)^2, the next code W o' a target without gradient."""
    agent = sac_agent("ml_sac.py", obs_dim=6, lambda_m=10.0)
    net = agent.feats
    obs, act, rew, next_obs, term = fixed_batch(obs_dim=6)
    w = {k: v.detach().clone().double().requires_grad_(True) for k, v in net.named_parameters()}
    loss = agent.aux_update((obs, act, rew, next_obs, term))

    lin = lambda x, name: x @ w[f"{name}.weight"].T + w[f"{name}.bias"]
    z_o, z_o_next = lin(obs.double(), "encoder"), lin(next_obs.double(), "encoder").detach()
    h = torch.relu(lin(torch.cat([z_o, act.double()], 1), "hidden"))
    by_hand = (lin(h, "next_z_o") - z_o_next).pow(2).sum(1).mean() + 10.0 * (lin(h, "reward")[:, 0] - rew).pow(2).mean()
    assert loss.item() == pytest.approx(by_hand.item(), rel=1e-5)
    by_hand.backward()  # the encoder's gradient comes through z_o alone, not through its target
    np.testing.assert_allclose(np_(net.encoder.weight.grad), np_(w["encoder.weight"].grad), rtol=1e-4, atol=1e-6)


# ---------------- TD3 ----------------

def td3_agent(**kw):
    return td3.Agent(td3.Args(no_ofe=True, hidden_dims=(8, 8), **kw), OBS, ACT, -2 * np.ones(ACT), 2 * np.ones(ACT),
                     OBS, "cpu")


def test_td3_critic_loss_uses_the_smoothed_target_action_and_the_smaller_target_critic():
    """a' = clip(pi'(s') + clip(sigma eps, -c, c) scale, low, high); y = r + gamma (1 - d) min_i Q'_i(s', a')."""
    agent = td3_agent(gamma=0.9, policy_noise=0.3, noise_clip=0.4)
    shake(agent.qf_target)
    shake(agent.actor_target, seed=2)
    obs, act, rew, next_obs, term = fixed_batch()
    torch.manual_seed(5)
    loss, _ = agent.critic_loss(obs, act, rew, next_obs, term)
    torch.manual_seed(5)
    noise = np.clip(0.3 * np_(torch.randn(N, ACT)), -0.4, 0.4)  # the one draw: the smoothing noise
    assert (np.abs(noise) == 0.4).any()  # the clip is met

    a_next = np.clip(np_(agent.actor_target(next_obs)) + 2 * noise, -2, 2)
    y = np_(rew) + 0.9 * (1 - np_(term)) * twin_q_by_hand(agent.qf_target, np.concatenate([np_(next_obs), a_next],
                                                                                            1)).min(0)
    q = twin_q_by_hand(agent.qf, np.concatenate([np_(obs), np_(act)], 1))
    assert loss.item() == pytest.approx(((q - y) ** 2).mean(1).sum(), rel=1e-5)


def test_td3_actor_loss_is_minus_the_first_critic():
    agent = td3_agent()
    obs = fixed_batch()[0]
    q = twin_q_by_hand(agent.qf, np.concatenate([np_(obs), np_(agent.actor(obs))], 1))
    assert agent.actor_loss(obs).item() == pytest.approx(-q[0].mean(), rel=1e-5)
    assert not np.allclose(q[0], q[1])  # Q2 would give another loss


def test_td3_second_update_moves_both_targets_by_tau():
    agent = td3_agent(tau=0.1)
    shake(agent.qf_target)
    shake(agent.actor_target, seed=2)
    agent.update(fixed_batch(seed=0))
    before = {k: [np_(p) for p in getattr(agent, k).parameters()] for k in ("qf_target", "actor_target")}
    agent.update(fixed_batch(seed=1))  # the delayed step: the actor, then both targets
    for target, online in (("qf_target", "qf"), ("actor_target", "actor")):
        pairs = zip(getattr(agent, target).parameters(), getattr(agent, online).parameters())
        for old, (new, p) in zip(before[target], pairs):
            np.testing.assert_allclose(np_(new), 0.9 * old + 0.1 * np_(p), rtol=1e-5, atol=1e-6)


# ---------------- PPO ----------------

def test_ppo_losses_on_a_one_minibatch_rollout():
    """Clipped surrogate on normalised advantages, squared value error, Gaussian entropy, k3 KL and clip fraction."""
    n = 6
    agent = ppo.Agent(ppo.Args(no_ofe=True, hidden_dim=8, update_epochs=1, minibatch_size=n, clip_coef=0.2), OBS, ACT,
                      -np.ones(ACT), np.ones(ACT), OBS, "cpu")
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(n, OBS, generator=g), torch.randn(n, ACT, generator=g)
    adv, ret = torch.randn(n, generator=g) * 3 + 1, torch.randn(n, generator=g)
    mean, log_std = np_(agent.actor.mean(obs)), np_(agent.actor.log_std)
    logp_new = (-0.5 * ((np_(act) - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(1)
    offset = np.array([0.5, -0.5, 0.1, -0.1, 0.3, -0.02])  # ratios exp(offset): some outside [0.8, 1.2]
    value = np_(agent.critic(obs))[:, 0]
    stats = agent.update({"obs": obs, "act": act, "logp": torch.tensor(logp_new - offset, dtype=torch.float32),
                          "adv": adv, "ret": ret})

    ratio, a = np.exp(offset), (np_(adv) - np_(adv).mean()) / (np_(adv).std(ddof=1) + 1e-8)
    assert stats["policy_loss"].item() == pytest.approx(-np.minimum(ratio * a, np.clip(ratio, 0.8, 1.2) * a).mean(),
                                                        rel=1e-4)
    assert stats["value_loss"].item() == pytest.approx(((value - np_(ret)) ** 2).mean(), rel=1e-5)
    assert stats["entropy"].item() == pytest.approx((log_std + 0.5 * np.log(2 * np.pi * np.e)).sum(), rel=1e-5)
    assert stats["approx_kl"].item() == pytest.approx(((ratio - 1) - np.log(ratio)).mean(), rel=1e-3)
    assert stats["clipfrac"].item() == pytest.approx(3 / 6)


# ---------------- the OFENet's auxiliary update, in the scripts and in SB3 ----------------

def densenet_by_hand(branch, x):
    """MLP-DenseNet in train() mode: x <- [swish(BN(W x + b)), x], BN on the batch's mean and biased variance."""
    for layer in branch:
        y = x @ layer.fc.weight.double().T + layer.fc.bias.double()
        y = (y - y.mean(0)) / (y.var(0, unbiased=False) + 1e-3).sqrt()
        y = y * layer.bn.weight.double() + layer.bn.bias.double()
        x = torch.cat([y * torch.sigmoid(y), x], 1)
    return x


def aux_loss_by_hand(net, obs, act, next_obs):
    """Paper eq. 1: mean squared error of f_pred(z_oa) (z_o without an action branch) against o'[:target_dim]."""
    z = densenet_by_hand(net.phi_o, obs.double())
    if net.phi_oa is not None:
        z = densenet_by_hand(net.phi_oa, torch.cat([z, act.double()], 1))
    pred = z @ net.f_pred.weight.double().T + net.f_pred.bias.double()
    return (pred - next_obs.double()[:, : net.target_dim]).pow(2).mean()


def check_adam_first_step(module, by_hand, lr):
    """Each parameter took Adam's first step on the hand-computed gradient g: -lr g / (|g| + eps), bias-corrected.
    Where g is 0 but for rounding (a bias before BatchNorm, which subtracts it again) the step is rounding's: it is
    only held to lr."""
    before = dict(by_hand.named_parameters())
    for name, p in module.named_parameters():
        old, g = before[name].detach(), before[name].grad
        step, held = np_(p) - np_(old), (g.abs() > 1e-5).numpy()
        np.testing.assert_allclose(step[held], np_(-lr * g / (g.abs() + 1e-8))[held], rtol=1e-3, atol=1e-7,
                                   err_msg=name)
        assert (np.abs(step) <= lr * 1.001).all(), name
        assert held.any() or name.endswith("fc.bias"), name  # only those biases have no gradient


@pytest.mark.parametrize("script", ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py"])
def test_the_aux_update_steps_the_ofenet_on_its_prediction_error(script):
    """The loss on batch statistics, one Adam step on its gradient, BatchNorm's running mean moved by 0.01."""
    m = load_script(script)
    args = m.Args(ofe_layers=2, ofe_units=4, ofe_lr=1e-3)
    obs_dim, target_dim = 4, 3  # the last entry is not predicted
    agent = m.Agent(args, obs_dim, ACT, -np.ones(ACT), np.ones(ACT), target_dim, "cpu")
    obs, act, rew, next_obs, term = fixed_batch(obs_dim=obs_dim)
    net = copy.deepcopy(agent.feats).double().requires_grad_(True)
    by_hand = aux_loss_by_hand(net, obs * 3 + 1, act, next_obs)
    by_hand.backward()
    batch = (obs * 3 + 1, act, rew, next_obs, term)
    loss = agent.aux_update(batch, normalize=False) if script == "ppo_ofe.py" else agent.aux_update(batch)

    assert loss.item() == pytest.approx(by_hand.item(), rel=1e-5)
    check_adam_first_step(agent.feats, net, 1e-3)
    first = np_(obs * 3 + 1) @ np_(net.phi_o[0].fc.weight).T  # the weights before the step; zero bias
    np.testing.assert_allclose(np_(agent.feats.phi_o[0].bn.running_mean), 0.01 * first.mean(0), rtol=1e-3, atol=1e-5)
    assert not agent.feats.training


def test_sb3_train_makes_an_aux_update_on_its_own_minibatch_and_leaves_the_rest_to_sb3():
    """OFESAC.train(1): aux loss by hand on the minibatch it drew (ofe_batch_size rows), the OFENet moved by that
    one Adam step alone (SAC's own losses do not reach its weights), BatchNorm's statistics by that batch alone."""
    from stable_baselines3.common.logger import configure

    from ofenet.sb3 import OFESAC

    model = OFESAC("MlpPolicy", "Pendulum-v1", ofe_kwargs=dict(num_layers=2, total_units=4), ofe_pretrain_steps=0,
                   ofe_batch_size=6, ofe_lr=1e-3, batch_size=4, learning_starts=0, seed=0,
                   policy_kwargs=dict(net_arch=[8, 8]))
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    for _ in range(20):
        model.replay_buffer.add(rng.normal(size=(1, 3)), rng.normal(size=(1, 3)), rng.uniform(-1, 1, size=(1, 1)),
                                rng.normal(size=1), np.zeros(1), [{}])
    drawn, sample = [], model.replay_buffer.sample
    model.replay_buffer.sample = lambda n, env=None: drawn.append(sample(n, env)) or drawn[-1]
    ofenet = model.policy.ofenet
    net = copy.deepcopy(ofenet).double().requires_grad_(True)
    model.train(gradient_steps=1, batch_size=4)

    aux = [d for d in drawn if len(d.observations) == 6]
    assert len(aux) == 1 and len(drawn) == 2
    data = aux[0]
    by_hand = aux_loss_by_hand(net, data.observations.float(), data.actions.float(), data.next_observations.float())
    by_hand.backward()
    assert model.logger.name_to_value["train/aux_loss"] == pytest.approx(by_hand.item(), rel=1e-5)
    check_adam_first_step(ofenet, net, 1e-3)
    # SAC's forward passes left BatchNorm's running mean alone: 0.99 x 0 + 0.01 x the aux batch's mean
    first = np_(data.observations) @ np_(net.phi_o[0].fc.weight).T  # the weights before the step; zero bias
    np.testing.assert_allclose(np_(ofenet.phi_o[0].bn.running_mean), 0.01 * first.mean(0), rtol=1e-3, atol=1e-6)
