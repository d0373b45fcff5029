"""The algorithm's own lines (issue 40): the order and the minibatches of Algorithm 1's updates, what a time-out
bootstraps from, TD3's target smoothing, SAC's target entropy, PPO's auxiliary target, arch_search's ranking.

Each test was seen red on the mutant its name denies (the commit message lists them)."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
import tyro
from conftest import load_script

import run_utils as ru

OFF_POLICY = ["sac_ofe.py", "td3_ofe.py", "ml_sac.py"]


class RecordSteps(gym.Wrapper):
    """What the task returned at each step: the observation, terminated, truncated."""

    def __init__(self, env):
        super().__init__(env)
        self.steps = []

    def step(self, action):
        out = self.env.step(action)
        self.steps.append((np.array(out[0]), bool(out[2]), bool(out[3])))
        return out


def record_the_training_env(monkeypatch):
    """The first env a script makes (its training env) records its steps; returns that recorder once made."""
    made, make_env = [], ru.make_env

    def make(*a, **k):
        env = make_env(*a, **k)
        if not made:
            env = RecordSteps(env)
            made.append(env)
        return env

    monkeypatch.setattr(ru, "make_env", make)
    return made


def main_in_process(script, tmp_path, *flags):
    m = load_script(script)
    args = tyro.cli(m.Args, args=[*flags, "--output-dir", str(tmp_path / "run")],
                    config=(tyro.conf.FlagCreatePairsOff,))
    return m.main(args)


# ---------------- off-policy: Algorithm 1's updates, and what a time-out stores ----------------

def tiny_off_policy_flags(script):
    """40 learning steps after 100 random ones, on a Hopper whose episodes time out after 15 steps (some fall first)."""
    ofe = "--ml-" if script == "ml_sac.py" else "--ofe-"
    net = {"sac_ofe.py": ["--hidden-dim", "32", "--ofe-layers", "2", "--ofe-units", "16"],
           "td3_ofe.py": ["--hidden-dims", "32", "32", "--ofe-layers", "2", "--ofe-units", "16"],
           "ml_sac.py": ["--hidden-dim", "32", "--ml-hidden", "16"]}[script]
    return ["--env-id", "Hopper-v4", "--env-kwargs", json.dumps({"max_episode_steps": 15}), "--total-timesteps", "140",
            "--learning-starts", "100", f"{ofe}pretrain-steps", "3", f"{ofe}batch-size", "16", "--batch-size", "32",
            "--eval-frequency", "1000", "--eval-episodes", "1", "--log-frequency", "1000", "--checkpoint-frequency",
            "0", "--threads", "1", *net]


@pytest.fixture(scope="module", params=OFF_POLICY)
def off_policy_run(request, tmp_path_factory):
    """A tiny in-process run with spies on the replay (its draws and its rows) and on the agent's two updates."""
    script, events, replays = request.param, [], []
    m = load_script(script)

    class SpyReplay(ru.ReplayBuffer):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            replays.append(self)

        def sample(self, batch_size):
            batch = super().sample(batch_size)
            events.append(("sample", batch_size, batch))
            return batch

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ru, "ReplayBuffer", SpyReplay)
        for name in ("aux_update", "update"):
            real = getattr(m.Agent, name)
            mp.setattr(m.Agent, name, lambda self, batch, name=name, real=real:
                       events.append((name, None, batch)) or real(self, batch))
        env = record_the_training_env(mp)
        main_in_process(script, tmp_path_factory.mktemp("run"), *tiny_off_policy_flags(script))
    return script, events, replays[0], env[0].steps


def test_the_aux_update_comes_before_the_agent_update(off_policy_run):
    """Algorithm 1: at every learning step the OFENet learns first, then the agent, once each."""
    _, events, _, _ = off_policy_run
    updates = [name for name, _, _ in events if name != "sample"]
    assert updates == ["aux_update"] * 3 + ["aux_update", "update"] * 40  # the pre-training, then 40 steps


def test_the_aux_and_the_agent_update_draw_minibatches_of_their_own(off_policy_run):
    _, events, _, _ = off_policy_run
    learning = events[2 * 3:]  # past the pre-training's three draws and updates
    assert len(learning) == 4 * 40
    for i in range(0, len(learning), 4):
        (s1, n1, b1), (u1, _, a1), (s2, n2, b2), (u2, _, a2) = learning[i: i + 4]
        assert (s1, n1, u1, s2, n2, u2) == ("sample", 16, "aux_update", "sample", 32, "update")
        assert a1 is b1 and a2 is b2  # each update got the draw just before it
        assert not torch.equal(b1[0], b2[0][:16])  # two draws, not one batch shared


def test_off_policy_time_outs_store_no_done_flag(off_policy_run):
    """Only a termination stops the TD target: a time-out's stored flag is 0, so its target bootstraps."""
    _, _, rb, steps = off_policy_run
    terminated = np.array([t for _, t, _ in steps])
    truncated = np.array([t for _, _, t in steps])
    stored = rb.data[: rb.size, -1].numpy()
    assert len(stored) == len(steps) == 140
    assert (truncated & ~terminated).sum() >= 3 and terminated.sum() >= 1  # the run met both
    np.testing.assert_array_equal(stored, terminated.astype(np.float32))
    # and the stored next observation of a time-out is the final one, not the reset's
    final = np.array([o for o, _, _ in steps], dtype=np.float32)
    np.testing.assert_array_equal(rb.next_obs().numpy(), final)


# ---------------- TD3's target policy smoothing ----------------

def test_td3_target_smoothing_noise_is_0_2_clipped_at_0_5():
    """The target action is the target actor's plus N(0, 0.2) noise clipped at +-0.5 (Fujimoto et al.), over
    100,000 draws around a zero target action."""
    m = load_script("td3_ofe.py")
    agent = m.Agent(m.Args(no_ofe=True, hidden_dims=(16, 16)), 11, 3, -np.ones(3), np.ones(3), 11, "cpu")
    seen = []
    agent.actor_target = lambda z_o: torch.zeros(len(z_o), 3)
    agent.qf_target = lambda z_oa: seen.append(z_oa[:, -3:].clone()) or torch.zeros(2, len(z_oa))  # z_oa = [o, a]
    n = 100_000
    torch.manual_seed(0)
    agent.critic_targets(torch.zeros(n, 11), torch.zeros(n, 3), torch.zeros(n), torch.zeros(n, 11), torch.zeros(n))
    noise = seen[0]
    # N(0, 0.2) clipped at 2.5 standard deviations: std 0.988 x 0.2, and 1.24% of draws at the clip
    assert noise.std().item() == pytest.approx(0.1977, abs=0.002)
    assert noise.abs().max().item() == pytest.approx(0.5)
    assert (noise.abs() >= 0.5 - 1e-6).float().mean().item() == pytest.approx(0.0124, abs=0.0015)


# ---------------- SAC's target entropy ----------------

@pytest.mark.parametrize("script", ["sac_ofe.py", "ml_sac.py"])
@pytest.mark.parametrize("obs_dim, act_dim", [(11, 3), (17, 6)])
def test_sac_tunes_its_temperature_towards_entropy_minus_act_dim(script, obs_dim, act_dim):
    """d alpha_loss / d log_alpha = -(E[log pi] + target entropy): with log pi = 0 it is act_dim, whatever obs_dim."""
    m = load_script(script)
    if script == "ml_sac.py":
        agent = m.Agent(m.Args(hidden_dim=16), obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), "cpu")
    else:
        args = m.Args(no_ofe=True, hidden_dim=16)
        agent = m.Agent(args, obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), obs_dim, "cpu")
    agent.actor.sample = lambda z_o: (torch.zeros(len(z_o), act_dim), torch.zeros(len(z_o)))
    obs = torch.randn(5, obs_dim)
    z_o = agent.feats.encode_obs(obs)  # sac_ofe.py's actor loss reads (obs, z_o): --actor-input picks one
    alpha_loss = agent.actor_loss(z_o if script == "ml_sac.py" else (obs, z_o))[1]
    alpha_loss.backward()
    assert agent.log_alpha.grad.item() == pytest.approx(act_dim)


# ---------------- PPO: a time-out's bootstrap, the auxiliary target ----------------

def test_ppo_bootstraps_a_time_out_from_the_value_of_its_final_observation(tmp_path, monkeypatch):
    """Episodes time out after 7 steps; each time-out's bootstrap is V(final observation), not V(reset)."""
    ppo = load_script("ppo_ofe.py")
    calls, bootstraps = [], []
    value, gae = ppo.Agent.value, ppo.advantages_and_returns

    def spy_value(self, obs):
        v = value(self, obs)
        calls.append((np.array(obs, dtype=np.float64), v))
        return v

    monkeypatch.setattr(ppo.Agent, "value", spy_value)
    monkeypatch.setattr(ppo, "advantages_and_returns", lambda rew, val, ended, bootstrap, *a:
                        bootstraps.append(bootstrap.clone()) or gae(rew, val, ended, bootstrap, *a))
    env = record_the_training_env(monkeypatch)
    main_in_process("ppo_ofe.py", tmp_path, "--env-id", "Hopper-v4", "--env-kwargs", '{"max_episode_steps": 7}',
                    "--no-ofe", "--total-timesteps", "40", "--horizon", "20", "--minibatch-size", "10",
                    "--update-epochs", "1", "--hidden-dim", "16", "--eval-frequency", "1000", "--eval-episodes", "1",
                    "--checkpoint-frequency", "0", "--threads", "1")
    steps, bootstrap = env[0].steps, torch.cat(bootstraps)[:, 0]
    time_outs = [t for t, (_, term, trunc) in enumerate(steps) if trunc and not term]
    assert len(steps) == 40 and len(time_outs) >= 4
    for t in time_outs:
        final = steps[t][0]
        valued = [v for obs, v in calls if obs.shape == (1, 11) and np.array_equal(obs[0], final)]
        assert valued, f"step {t}: its final observation was never valued"
        assert bootstrap[t].item() == pytest.approx(valued[0].item(), abs=1e-6) and bootstrap[t] != 0


def test_ppo_ofenet_predicts_the_next_normalised_observation():
    """The auxiliary target is the normaliser's output for the next observation, not the raw observation."""
    ppo = load_script("ppo_ofe.py")
    agent = ppo.Agent(ppo.Args(ofe_layers=2, ofe_units=16), 11, 3, -np.ones(3), np.ones(3), 11, "cpu")
    g = torch.Generator().manual_seed(0)
    raw = lambda n: torch.randn(n, 11, generator=g) * 30 + 100  # far from unit scale
    agent.normalizer.update(raw(500))
    seen, loss = [], agent.ofe_loss
    agent.ofe_loss = lambda obs, act, next_obs: seen.append((obs, next_obs)) or loss(obs, act, next_obs)
    obs, next_obs = raw(32), raw(32)
    agent.aux_update((obs, torch.zeros(32, 3), torch.zeros(32), next_obs, torch.zeros(32)))
    mean, var = agent.normalizer.mean.numpy(), agent.normalizer.var.numpy()
    by_hand = lambda x: np.clip((x.numpy() - mean) / np.sqrt(var + 1e-2), -5, 5)
    np.testing.assert_allclose(seen[0][1].numpy(), by_hand(next_obs), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(seen[0][0].numpy(), by_hand(obs), rtol=1e-4, atol=1e-4)
    assert seen[0][1].abs().max() < 5.1


# ---------------- arch_search ranks by the test set ----------------

def test_arch_search_ranks_by_the_test_loss_where_the_train_loss_disagrees():
    arch = load_script("arch_search.py")
    row = lambda block, seed, test, train: {"block": block, "layers": 2, "activation": "swish", "seed": seed,
                                            "test_loss": test, "train_loss": train, "parameters": 10, "seconds": 1.0}
    # the MLP fits its training set best and generalises worst
    rows = [row("mlp", 1, 0.9, 0.01), row("mlp", 2, 0.7, 0.03), row("densenet", 1, 0.2, 0.5),
            row("densenet", 2, 0.4, 0.6)]
    ranking = arch.rank(rows)
    assert [r["block"] for r in ranking] == ["densenet", "mlp"]
    assert [r["score_mean"] for r in ranking] == pytest.approx([0.3, 0.8])
