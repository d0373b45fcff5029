"""What SAC logs beside its losses so that a reader can tell two curves apart (issue 39, item 4), and TD3 but
for the entropy: the auxiliary loss on held-out transitions (the evaluation's, which no update has seen), the critics'
Q of the evaluated pairs beside the discounted return that followed them, the policy's entropy and its mean Q."""

import numpy as np
import pytest
import torch
import tyro
from conftest import load_script, tensorboard_tags, tiny_run

import run_utils as ru


def test_discounted_returns_by_hand():
    g = ru.discounted_returns(np.array([1.0, 2.0, 3.0]), 0.5)
    assert np.allclose(g, [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3])


def test_evaluate_records_each_episodes_transitions_in_order():
    envs = [ru.make_env("Hopper-v4", {}) for _ in range(2)]
    episodes = []
    returns, lengths = ru.evaluate(lambda o: np.zeros((len(o), 3)), envs, [1, 2], record=episodes)
    assert [len(e["rew"]) for e in episodes] == list(lengths)
    for e, r in zip(episodes, returns):
        assert np.isclose(e["rew"].sum(), r, rtol=1e-5)
        assert np.array_equal(e["obs"][1:], e["next_obs"][:-1])  # consecutive: o_{t+1} of one step is the next's o
        assert e["term"][:-1].sum() == 0


def agent_and_episodes():
    m = load_script("sac_ofe.py")
    args = tyro.cli(m.Args, args=["--gamma", "0.99"], config=(tyro.conf.FlagCreatePairsOff,))
    torch.manual_seed(0)
    agent = m.Agent(args, 4, 2, -np.ones(2), np.ones(2), 4, torch.device("cpu"))
    rng = np.random.default_rng(0)

    def episode(n, terminated):
        obs = rng.normal(size=(n + 1, 4)).astype(np.float32)
        return {"obs": obs[:-1], "act": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
                "rew": rng.normal(size=n).astype(np.float32), "next_obs": obs[1:],
                "term": np.array([0] * (n - 1) + [float(terminated)], np.float32)}

    return agent, [episode(20, True), episode(350, False)]


def test_diagnose_gives_the_held_out_aux_loss_and_q_beside_the_return_that_followed():
    agent, episodes = agent_and_episodes()
    out = agent.diagnose(episodes)
    t = lambda k: torch.as_tensor(np.concatenate([e[k] for e in episodes]))
    with torch.no_grad():
        assert out["heldout_aux_loss"] == pytest.approx(
            ((agent.feats.predict(t("obs"), t("act")) - t("next_obs")) ** 2).mean().item(), rel=1e-5)
        q = agent.qf(agent.feats.encode_obs_action(t("obs"), t("act"))).min(0).values.numpy()
    # the whole terminated episode; of the time-out, the 51 steps with at least 300 steps after them
    keep = np.r_[np.arange(20), 20 + np.arange(51)]
    g = np.concatenate([ru.discounted_returns(e["rew"], 0.99) for e in episodes])
    assert out["q_eval"] == pytest.approx(q[keep].mean(), rel=1e-5)
    assert out["return_eval"] == pytest.approx(g[keep].mean(), rel=1e-5)


@pytest.mark.parametrize("script", ["sac_ofe.py", "td3_ofe.py"])
def test_a_run_logs_the_diagnostics_and_the_update_statistics(script, shared):
    run_dir, _ = shared.run(*tiny_run(script))  # tests/test_smoke.py's run, trained once a session
    tags = tensorboard_tags(str(run_dir))
    for tag in ("diagnostics/heldout_aux_loss", "diagnostics/q_eval", "diagnostics/return_eval"):
        assert [s for s, _ in tags[tag]] == [150, 300]  # at each evaluation after learning began, and the end
    if script == "sac_ofe.py":  # SAC's policy has an entropy
        entropy = [v for _, v in tags["losses/entropy"]]
        assert tags["losses/q_pi"] and entropy and all(np.isfinite(entropy))
