"""Issue 19's arms of ppo_ofe.py (each off by default) and the critic's fit that every PPO run logs."""

import copy

import numpy as np
import pytest
import torch
import tyro
from conftest import TINY_ARGS, load_script

ppo = load_script("ppo_ofe.py")
HOPPER = (11, 3, -np.ones(3), np.ones(3), 11, "cpu")


def args_of(*flags):
    return tyro.cli(ppo.Args, args=list(flags), config=(tyro.conf.FlagCreatePairsOff,))


def rollout(n=64, obs_dim=11, act_dim=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(n, obs_dim, generator=g), "act": torch.randn(n, act_dim, generator=g),
            "logp": torch.randn(n, generator=g) - 3, "adv": torch.randn(n, generator=g),
            "ret": torch.randn(n, generator=g) * 5}


@pytest.mark.parametrize("actor_input,critic_input", [("obs", "obs"), ("obs", "z_o"), ("z_o", "obs")])
def test_a_network_that_reads_obs_ignores_the_ofenet(actor_input, critic_input):
    torch.manual_seed(0)
    agent = ppo.Agent(args_of("--actor-input", actor_input, "--critic-input", critic_input), *HOPPER)
    obs = np.random.default_rng(0).normal(size=(5, 11)).astype(np.float32)
    reads = {"obs": 11, "z_o": 251}
    assert agent.actor.mean[0].in_features == reads[actor_input]
    assert agent.critic[0].in_features == reads[critic_input]
    act, value = agent.act(obs, deterministic=True), agent.value(obs)
    with torch.no_grad():  # another OFENet: only the networks that read z_o may notice
        for p in agent.feats.parameters():
            p.add_(torch.randn_like(p))
    assert np.array_equal(act, agent.act(obs, deterministic=True)) == (actor_input == "obs")
    assert torch.equal(value, agent.value(obs)) == (critic_input == "obs")


def test_value_epochs_train_the_critic_in_the_first_passes_only():
    def critic_after(*flags):
        torch.manual_seed(0)
        agent = ppo.Agent(args_of("--minibatch-size", "16", *flags), *HOPPER)
        torch.manual_seed(1)
        stats = agent.update(rollout())
        return [p.detach().clone() for p in agent.critic.parameters()], agent, stats

    one_pass, _, _ = critic_after("--update-epochs", "1")
    first_of_three, agent, stats = critic_after("--update-epochs", "3", "--value-epochs", "1")
    all_three, _, _ = critic_after("--update-epochs", "3")
    assert all(torch.equal(a, b) for a, b in zip(one_pass, first_of_three))
    assert not all(torch.equal(a, b) for a, b in zip(one_pass, all_three))
    # the actor went on for three passes all the same
    assert "value_ev_fitted" in stats and agent.optimizer.state[agent.actor.log_std]["step"] == 12
    with pytest.raises(SystemExit, match="--value-epochs must lie in"):
        ppo.check_args(args_of("--update-epochs", "3", "--value-epochs", "4"))


def tiny_run(tmp_path, monkeypatch, *flags):
    """A tiny in-process run; returns the `normalize` argument of every auxiliary update, in order."""
    calls, update = [], ppo.Agent.aux_update
    monkeypatch.setattr(ppo.Agent, "aux_update", lambda self, batch, normalize=True:
                        calls.append(normalize) or update(self, batch, normalize))
    tiny = [a for a in TINY_ARGS["ppo_ofe.py"]]
    ppo.main(args_of("--env-id", "Hopper-v4", *tiny, *flags, "--output-dir", str(tmp_path / "run")))
    return calls, torch.load(tmp_path / "run" / "model.pt", weights_only=True)


def test_the_release_pretrains_on_raw_observations_and_updates_horizon_times(tmp_path, monkeypatch):
    calls, model = tiny_run(tmp_path, monkeypatch)
    # 20 pre-training updates unnormalised, then two rollouts of 100 steps with --horizon (100) updates each
    assert calls == [False] * 20 + [True] * 200
    assert model["normalizer"]["count"] == 200  # on-policy observations only


def test_ofe_pretrain_normalized_and_updates_per_rollout(tmp_path, monkeypatch):
    calls, model = tiny_run(tmp_path, monkeypatch, "--ofe-pretrain-normalized", "--ofe-updates-per-rollout", "7")
    assert calls == [True] * 20 + [True] * 14
    assert model["normalizer"]["count"] == 100 + 200  # the random phase's 100 observations count too


def test_explained_variance_and_the_error_before_a_termination():
    ret = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert ppo.explained_variance(ret, ret) == 1
    assert ppo.explained_variance(torch.full((4,), 9.0), ret) == 0
    assert ppo.explained_variance(ret, torch.ones(4)) is None
    # 30 steps of two envs; env 0 terminates after step 25, env 1 never: 20 steps (6..25) of env 0 are near a fall
    val, ret, term = torch.zeros(30, 2), torch.ones(30, 2), torch.zeros(30, 2, dtype=torch.bool)
    term[25, 0] = True
    val[6:26, 0] = 4.0  # off by 3 there, by 1 elsewhere
    stats = ppo.value_fit(val, ret, ppo.before_termination(term))
    assert stats["value_err_before_term"] == 3.0 and stats["value_err_other"] == 1.0
    assert "value_err_before_term" not in ppo.value_fit(val, ret, ppo.before_termination(torch.zeros_like(term)))


def test_the_update_reports_its_policy_change_near_falls_and_elsewhere():
    torch.manual_seed(0)
    agent = ppo.Agent(args_of("--minibatch-size", "16", "--update-epochs", "2"), *HOPPER)
    data = rollout()
    with torch.no_grad():  # the collecting policy's own log-probs
        data["logp"] = agent.actor.log_prob(agent.inputs(data["obs"], agent.encode(data["obs"]))[0], data["act"])[0]
        for p in agent.feats.parameters():  # the OFENet's updates between the rollout and PPO's epochs
            p.add_(0.05 * torch.randn_like(p))
        x_actor = agent.inputs(data["obs"], agent.encode(data["obs"]))[0]
    actor_before = copy.deepcopy(agent.actor)
    near = torch.zeros(64, dtype=torch.bool)
    near[:10] = True
    data["adv"][:10] *= 50  # large advantages near the fall: the policy moves most there
    torch.manual_seed(1)
    stats = agent.update(data | {"near": near})

    def kl(actor_to, logp_from):
        with torch.no_grad():
            ratio = (actor_to.log_prob(x_actor, data["act"])[0] - logp_from).exp()
        return (ratio - 1) - ratio.log()
    with torch.no_grad():
        logp_before = actor_before.log_prob(x_actor, data["act"])[0]
    for name, k in (("policy_kl", kl(agent.actor, data["logp"])),
                    ("policy_kl_features", kl(actor_before, data["logp"])),
                    ("policy_kl_actor", kl(agent.actor, logp_before))):
        assert stats[f"{name}_before_term"] == pytest.approx(k[:10].mean().item(), rel=1e-5), name
        assert stats[f"{name}_other"] == pytest.approx(k[10:].mean().item(), rel=1e-5), name
        assert stats[f"{name}_before_term"] > 0 and stats[f"{name}_other"] > 0, name
    # three different measures: the drift is the features' alone, the epochs' the actor's alone
    names = ("policy_kl", "policy_kl_features", "policy_kl_actor")
    assert len({round(float(stats[f"{n}_other"]), 8) for n in names}) == 3
    assert "policy_kl_before_term" not in agent.update(rollout())  # no fall in the rollout
    mask = ppo.before_termination(torch.tensor([[False], [False], [True], [False]]), before=2)
    assert mask.squeeze(-1).tolist() == [False, True, True, False]
