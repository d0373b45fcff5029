"""ml_sac.py: the model network of ML-DDPG on SAC, at the paper's two sizes."""

import copy

import pytest
import torch
import tyro
from conftest import TINY_ARGS, read_csv, read_json, tensorboard_tags, tiny_run

import ml_sac as ml

TINY = TINY_ARGS["ml_sac.py"]


@pytest.mark.parametrize("spec,dim_z_o", [("third", 5), ("ofe-like", 257), ("12", 12)])
def test_sizes(spec, dim_z_o):
    net = ml.ModelNetwork(17, 6, ml.model_size(spec, 17))
    assert (net.dim_z_o, net.dim_z_oa) == (dim_z_o, dim_z_o + 6)
    assert net.encode_action(net.encode_obs(torch.randn(3, 17)), torch.randn(3, 6)).shape == (3, dim_z_o + 6)
    assert net.hidden.out_features == 100 and net.next_z_o.out_features == dim_z_o


@pytest.mark.slow
def test_model_loss_falls_on_real_transitions(random_transitions):
    torch.manual_seed(0)
    obs, act, next_obs = random_transitions
    rew = next_obs[:, 8]  # HalfCheetah's reward is dominated by the forward velocity, observation entry 8
    net = ml.ModelNetwork(17, 6, ml.model_size("third", 17))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    test = slice(5000, None)
    with torch.no_grad():
        first = net.model_loss(obs[test], act[test], rew[test], next_obs[test]).item()
    for _ in range(1000):
        idx = torch.randint(5000, (256,))
        loss = net.model_loss(obs[idx], act[idx], rew[idx], next_obs[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = net.model_loss(obs[test], act[test], rew[test], next_obs[test]).item()
    assert final < 0.2 * first, (first, final)


def test_rl_losses_do_not_train_the_model_network():
    agent = ml.Agent(ml.Args(ml_size="third"), 17, 6, -torch.ones(6), torch.ones(6), "cpu")
    before = copy.deepcopy(agent.feats.state_dict())
    g = torch.Generator().manual_seed(0)
    batch = (torch.randn(32, 17, generator=g), torch.rand(32, 6, generator=g), torch.randn(32, generator=g),
             torch.randn(32, 17, generator=g), torch.zeros(32))
    qf = copy.deepcopy(agent.qf.state_dict())
    agent.update(batch)
    assert all(torch.equal(v, before[k]) for k, v in agent.feats.state_dict().items())
    assert not torch.equal(agent.qf.state_dict()["fc1.weight"], qf["fc1.weight"])
    agent.aux_update(batch)
    assert not torch.equal(agent.feats.state_dict()["encoder.weight"], before["encoder.weight"])


# each setting once, and a v5 task once: the task reaches ml_sac.py through run_utils.make_env, whatever the setting
SMOKE = [("Walker2d-v4", ["--ml-size", "third"]), ("Walker2d-v5", ["--ml-size", "ofe-like"]),
         ("Walker2d-v4", ["--freeze-model"])]
# the fast loop (-m "not slow") keeps the first, the paper's ML-SAC (1/3) (tests/conftest.py holds it)
SMOKE = [pytest.param(env_id, flags, id=f"{env_id}-{flags[-1].lstrip('-')}", marks=[pytest.mark.slow] if i else [])
         for i, (env_id, flags) in enumerate(SMOKE)]


@pytest.mark.parametrize("env_id,flags", SMOKE)
def test_smoke(shared, env_id, flags):
    # the first (the fast loop's, tests/test_evaluate.py's ML-SAC run too) a process of its own; the others in-process
    out, _ = shared.run(*tiny_run("ml_sac.py", env_id, *flags), process=flags == ["--ml-size", "third"])
    config = read_json(out / "config.json")
    expected = {"third": 5, "ofe-like": 257}.get(flags[-1], 5)
    assert (config["dim_z_o"], config["dim_z_oa"]) == (expected, expected + 6)
    rows = read_csv(out / "evaluations.csv")
    assert [int(r["global_step"]) for r in rows] == [150, 300]
    assert (rows[-1]["aux_loss"] != "") == ("--freeze-model" not in flags)  # the model loss
    tags = tensorboard_tags(str(out))
    assert {"charts/step_score", "losses/aux_loss", "losses/qf_loss", "losses/actor_loss"} <= set(tags)
    assert set(torch.load(out / "model.pt", weights_only=True)) >= {"feats", "actor", "qf", "args"}


@pytest.mark.parametrize("flags,expected", [
    (["--ml-size", "half"], "--ml-size"), (["--env-id", "Walker2d-v9"], "version `v9` for environment `Walker2d`"),
    (["--env-id", "CartPole-v1"], "Box"), (["--env-kwargs", "{bad"], "JSON"), (["--ml-batch-size", "0"], "positive")])
def test_bad_input(tmp_path, flags, expected):
    # in-process, as tests/test_errors.py's refusals: the command line's path to main() is its own test there
    args = tyro.cli(ml.Args, args=[*TINY, "--output-dir", str(tmp_path / "run"), *flags],
                    config=(tyro.conf.FlagCreatePairsOff,))
    with pytest.raises(SystemExit) as exit_info:
        ml.main(args)
    message = str(exit_info.value)
    assert message.startswith("ml_sac.py: error: ") and expected in message and "\n" not in message, message
    assert not (tmp_path / "run").exists()  # refused before anything was built
