"""Figure 4's arms are what the paper describes (issue 57): freeze-ofe, no-aux, no-bn and same-params, each held by a
fast test of what the agent builds or what its training loop does, before long runs trust them.

Each test was seen red on the mutant its docstring names (the commit message lists them)."""

import copy
import json

import pytest
import torch
import tyro
from conftest import load_script, read_csv, tensorboard_tags

import run_utils as ru

OFE_SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py"]
NET = ["--ofe-layers", "2", "--ofe-units", "16", "--ofe-batch-size", "16", "--ofe-pretrain-steps", "5"]
TINY = {  # 100 random steps, 5 pre-training updates, then 60 learning steps (PPO: two rollouts of 30)
    "sac_ofe.py": ["--hidden-dim", "32", "--batch-size", "32", "--total-timesteps", "160", "--log-frequency", "1000"],
    "td3_ofe.py": ["--hidden-dims", "32", "32", "--batch-size", "32", "--total-timesteps", "160", "--log-frequency",
                   "1000"],
    "ppo_ofe.py": ["--hidden-dim", "16", "--horizon", "30", "--minibatch-size", "15", "--update-epochs", "1",
                   "--ofe-pretrain-batch-size", "16", "--total-timesteps", "160"],
}


def spied_run(script, tmp_path, *flags):
    """A tiny in-process run on Hopper-v4 with a spy on the OFENet's auxiliary update: the OFENet's whole state
    (weights and BatchNorm statistics) after each call. Returns (states, the run's directory)."""
    m = load_script(script)
    states = []
    real = m.Agent.aux_update

    def aux_update(self, batch, *a, **k):
        out = real(self, batch, *a, **k)
        states.append(copy.deepcopy(self.feats.state_dict()))
        return out

    args = tyro.cli(m.Args, config=(tyro.conf.FlagCreatePairsOff,), args=[
        "--env-id", "Hopper-v4", "--env-kwargs", json.dumps({"max_episode_steps": 40}), "--learning-starts", "100",
        "--eval-frequency", "80", "--eval-episodes", "1", "--checkpoint-frequency", "0",
        "--threads", "1", *NET, *TINY[script], *flags, "--output-dir", str(tmp_path / "run")])
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(m.Agent, "aux_update", aux_update)
        run_dir = m.main(args)
    return states, run_dir


@pytest.mark.parametrize("script", OFE_SCRIPTS)
def test_freeze_ofe_trains_the_ofenet_in_pre_training_only(script, tmp_path):
    """Mutant: the loop's `and not args.freeze_ofe` left out (sac_ofe.py's and td3_ofe.py's aux update; ppo_ofe.py's
    OFENet replay, which its aux updates draw from): the OFENet learns on after pre-training."""
    states, run_dir = spied_run(script, tmp_path, "--freeze-ofe")
    assert len(states) == 5  # the pre-training's updates, and none after
    final = torch.load(f"{run_dir}/model.pt", weights_only=True)["feats"]
    for k, v in states[-1].items():  # weights and BatchNorm's running statistics alike, as pre-training left them
        assert torch.equal(final[k], v), k
    assert any(k.endswith("running_mean") for k in final)
    assert not torch.equal(states[0]["phi_o.0.fc.weight"], states[-1]["phi_o.0.fc.weight"])
    rows = read_csv(f"{run_dir}/evaluations.csv")
    assert [r["aux_loss"] for r in rows] == ["", ""]  # no minibatch aux loss where no aux update ran
    if script != "ppo_ofe.py":  # the held-out aux loss still says how the frozen features predict (its rise)
        held = tensorboard_tags(run_dir)["diagnostics/heldout_aux_loss"]
        assert [step for step, _ in held] == [80, 160] and all(v > 0 for _, v in held)


@pytest.mark.parametrize("script", OFE_SCRIPTS)
def test_the_default_ofenet_learns_on_after_pre_training(script, tmp_path):
    """The control of the test above: without --freeze-ofe the loop's aux updates run (one a step; PPO: a horizon's
    worth a rollout) and move the OFENet past its pre-trained state."""
    states, run_dir = spied_run(script, tmp_path)
    assert len(states) == 5 + 60
    final = torch.load(f"{run_dir}/model.pt", weights_only=True)["feats"]
    assert not torch.equal(final["phi_o.0.fc.weight"], states[4]["phi_o.0.fc.weight"])
    assert all(r["aux_loss"] != "" for r in read_csv(f"{run_dir}/evaluations.csv")[1:])


@pytest.mark.parametrize("script", OFE_SCRIPTS)
def test_no_aux_runs_no_aux_update_and_the_critics_loss_moves_the_ofenet(script, tmp_path):
    """Mutant: the agent's ofe_loss built under --no-aux (`learn_aux` true): a predictor and its updates appear."""
    states, run_dir = spied_run(script, tmp_path, "--no-aux")
    assert states == []  # no pre-training, no auxiliary update
    m = load_script(script)
    model = torch.load(f"{run_dir}/model.pt", weights_only=True)
    assert not any(k.startswith("f_pred") for k in model["feats"])  # no predictor
    fresh = m.OFENet(11, 3, 0, 2, 16, action_branch=script != "ppo_ofe.py").state_dict()
    assert set(fresh) == set(model["feats"])
    assert not torch.equal(model["feats"]["phi_o.0.fc.weight"], fresh["phi_o.0.fc.weight"])  # it learnt
    assert "diagnostics/heldout_aux_loss" not in tensorboard_tags(run_dir)


def agent_of(script, obs_dim=11, act_dim=3, **kw):
    m = load_script(script)
    args = m.Args(**kw)
    return m.Agent(args, obs_dim, act_dim, -torch.ones(act_dim), torch.ones(act_dim), obs_dim - 3, "cpu")


@pytest.mark.parametrize("script", OFE_SCRIPTS)
def test_no_bn_holds_no_batchnorm_anywhere_in_the_agent(script):
    """Mutant: `batchnorm=True` where the agent builds its OFENet (sac_ofe.py's, td3_ofe.py's, ppo_ofe.py's)."""
    modules = lambda agent: [m for module in agent.modules().values() for m in module.modules()]
    with_bn = [m for m in modules(agent_of(script)) if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert len(with_bn) == 2 * 6 if script != "ppo_ofe.py" else 6  # the control: one a layer of each branch
    agent = agent_of(script, no_bn=True)
    assert not [m for m in modules(agent) if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert not any("running_mean" in k for k in agent.feats.state_dict())


def hidden_params(sizes):
    """Parameters of an MLP of these layer sizes, as the paper's appendix counts them (hidden and output layers)."""
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))


@pytest.mark.parametrize("script,widths", [("sac_ofe.py", (401, 401)), ("td3_ofe.py", (574, 430))])
def test_same_params_widens_raw_actor_and_critics_to_the_ofe_actors_count_on_ants_111d(script, widths):
    """Mutant: same-params building raw SAC (TD3) at its default widths (the line that raises them left out).
    Ant's 111-d observation, 8-d action, a 6-layer OFENet: the paper's 401-401 for SAC."""
    ofe = agent_of(script, 111, 8, ofe_layers=6)
    raw = agent_of(script, 111, 8, ofe_layers=6, same_params=True)
    assert not raw.use_ofe and raw.feats.dim_z_o == 111 and raw.hidden_dims == widths
    # the modules built, not just the figure: the actor's and both critics' layers are that wide
    assert (raw.actor.fc1.in_features, raw.actor.fc1.out_features, raw.actor.fc2.out_features) == (111, *widths)
    actor_sizes = lambda agent: (agent.actor.fc1.in_features, agent.actor.fc1.out_features,
                                 agent.actor.fc2.out_features, 8)
    assert raw.qf.fc1.in_features == 119 and raw.qf.fc1.out_features == 2 * widths[0]
    assert tuple(raw.qf.w2.shape) == (2, *widths) and raw.qf.w3.shape[1] == widths[1]
    # within a unit's worth of phi_o's and the OFE actor's parameters: at most the budget, one unit more is over it
    budget = ru.count_params(ofe.feats.phi_o) + hidden_params(actor_sizes(ofe))
    one_more = tuple(round(w * (widths[0] + 1) / widths[0]) for w in widths)
    assert hidden_params(actor_sizes(raw)) <= budget < hidden_params((111, *one_more, 8))
