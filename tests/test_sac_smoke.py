"""sac_ofe.py run as a person runs it, with a tiny budget, for every flag and block; its outputs parse."""

import os

import pytest
import torch
from conftest import TINY, read_csv, read_json, run_script, tensorboard_tags

import sac_ofe as s

FLAGS = {
    "ofe": [],
    "raw": ["--no-ofe"],
    "no-aux": ["--no-aux"],
    "no-bn": ["--no-bn"],
    "freeze-ofe": ["--freeze-ofe"],
    "same-params": ["--same-params"],
    "mlp": ["--ofe-block", "mlp", "--ofe-layers", "2", "--ofe-activation", "tanh"],
    "resnet": ["--ofe-block", "resnet", "--ofe-layers", "2", "--ofe-activation", "selu"],
}
CASES = [("Hopper-v4", name) for name in FLAGS] + [("Hopper-v5", "ofe"), ("Ant-v5", "ofe"), ("Ant-v5", "raw")]


@pytest.mark.parametrize("env_id,name", CASES)
def test_smoke(tmp_path, env_id, name):
    out = tmp_path / "run"
    proc = run_script("sac_ofe.py", "--env-id", env_id, "--output-dir", out, *TINY, *FLAGS[name])
    assert "step 300/300" in proc.stdout

    config = read_json(out / "config.json")
    assert config["args"]["env_id"] == env_id and config["versions"]["torch"] == torch.__version__
    obs_dim, act_dim = config["obs_dim"], config["act_dim"]
    uses_ofe = name not in ("raw", "same-params")
    if uses_ofe:
        assert config["dim_z_o"] == obs_dim + 240 and config["dim_z_oa"] == obs_dim + act_dim + 480
        assert config["parameters"]["ofenet_phi_o"] > 0
    else:
        assert (config["dim_z_o"], config["dim_z_oa"]) == (obs_dim, obs_dim + act_dim)
    assert config["hidden_dim"] > 256 if name == "same-params" else config["hidden_dim"] == 256
    if env_id == "Ant-v5" and uses_ofe:
        assert (obs_dim, config["target_dim"]) == (105, 27)

    rows = read_csv(out / "evaluations.csv")
    assert list(rows[0]) == list(s.CSV_FIELDS)
    assert [int(r["global_step"]) for r in rows] == [150, 300]
    assert all(float(r["length_mean"]) >= 1 and float(r["sps"]) > 0 for r in rows)
    aux_online = name in ("ofe", "no-bn", "mlp", "resnet")
    assert (rows[-1]["aux_loss"] != "") == aux_online
    if aux_online:
        assert 0 < float(rows[-1]["aux_loss"]) < 1e3

    tags = tensorboard_tags(str(out))
    for tag in ("charts/step_score", "charts/SPS", "losses/qf_loss", "losses/actor_loss", "losses/alpha"):
        assert tag in tags, tag
    assert ("losses/aux_loss" in tags) == (name not in ("raw", "same-params", "no-aux"))
    assert [step for step, _ in tags["charts/step_score"]] == [150, 300]

    model = torch.load(out / "model.pt", weights_only=True)
    actor = s.Actor(config["dim_z_o"], act_dim, config["hidden_dim"], -torch.ones(act_dim), torch.ones(act_dim))
    actor.load_state_dict(model["actor"])
    assert set(model) >= {"args", "feats", "actor", "qf"}


def test_episodic_return_is_logged_on_a_task_that_ends_episodes(tmp_path):
    out = tmp_path / "run"
    run_script("sac_ofe.py", "--env-id", "Hopper-v4", "--output-dir", out, *TINY)
    assert len(tensorboard_tags(str(out))["charts/episodic_return"]) >= 2


def test_model_pt_evaluates_the_policy_later(tmp_path):
    """model.pt holds what it takes to act: rebuild the OFENet and actor from it and step the task."""
    out = tmp_path / "run"
    run_script("sac_ofe.py", "--env-id", "Hopper-v4", "--output-dir", out, *TINY)
    model = torch.load(out / "model.pt", weights_only=True)
    args = s.Args(**model["args"])
    env = s.make_env(args.env_id, {})
    agent = s.Agent(args, model["obs_dim"], model["act_dim"], env.action_space.low, env.action_space.high,
                    model["target_dim"], "cpu")
    for k, m in agent.modules().items():
        m.load_state_dict(model[k])
    returns, lengths = s.evaluate(agent, [env], [0])
    assert lengths[0] >= 1 and returns[0] != 0
    assert os.path.getsize(out / "model.pt") > 100_000
