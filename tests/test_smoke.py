"""Every script run as a person runs it, with a tiny budget, for every flag and block; its outputs parse."""

import pytest
import torch
from conftest import load_script, read_csv, read_json, replay_last_evaluation, tensorboard_tags, tiny_run

import run_utils as ru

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
# script -> (TensorBoard loss tags every run writes, default hidden widths)
SCRIPTS = {
    "sac_ofe.py": (("losses/qf_loss", "losses/actor_loss", "losses/alpha"), [256, 256]),
    "td3_ofe.py": (("losses/qf_loss", "losses/actor_loss"), [400, 300]),
    "ppo_ofe.py": (("losses/policy_loss", "losses/value_loss", "losses/approx_kl"), [64, 64]),
}
# a v5 task with an OFENet (whose sizes follow the task; without one, the run is v4's raw run on other arrays): Ant's,
# with the contact forces the OFENet's target leaves out (Hopper-v5's target, all 11 entries, is test_ofenet.py's)
# TD3's training loop is SAC's (test_script_copies.py holds main and Agent.aux_update identical) and the OFENet the same
# in every script (test_ofenet_copies.py): TD3 runs what its own Agent wires (the OFENet's flags, the block and its
# activation through mlp) on Hopper alone, and resnet, which only the OFENet reads, runs in SAC alone
LEFT_OUT = {("td3_ofe.py", "freeze-ofe"), ("td3_ofe.py", "resnet"), ("ppo_ofe.py", "resnet")}
CASES = [(script, "Hopper-v4", name) for script in SCRIPTS for name in FLAGS if (script, name) not in LEFT_OUT] + [
    (script, "Ant-v5", "ofe") for script in ("sac_ofe.py", "ppo_ofe.py")]
# the fast loop (-m "not slow") keeps one run of each script, OFENet on Hopper-v4 (tests/conftest.py holds it)
CASES = [case if case[1:] == ("Hopper-v4", "ofe") else pytest.param(*case, marks=pytest.mark.slow) for case in CASES]


@pytest.mark.parametrize("script,env_id,name", CASES)
def test_smoke(shared, script, env_id, name):
    # the fast loop's run of each script is a process of its own, as a person starts it; the others run in-process
    # (a flag's path through the code needs no process); tests/test_evaluate.py reads both kinds
    process = (env_id, name) == ("Hopper-v4", "ofe")
    out, proc = shared.run(*tiny_run(script, env_id, *FLAGS[name]), process=process)
    assert "step 300/300" in proc.stdout

    config = read_json(out / "config.json")
    assert config["args"]["env_id"] == env_id and config["versions"]["torch"] == torch.__version__
    # benchmark/report.py names a run's method from its command's script (an in-process run's too)
    assert config["command"][0].endswith(f"/{script}") and "--env-id" in config["command"]
    obs_dim, act_dim = config["obs_dim"], config["act_dim"]
    uses_ofe = name not in ("raw", "same-params")
    if uses_ofe:  # PPO's OFENet has no action branch
        assert config["dim_z_o"] == obs_dim + 240
        assert config["dim_z_oa"] == (None if script == "ppo_ofe.py" else obs_dim + act_dim + 480)
        assert config["parameters"]["ofenet_phi_o"] > 0
    else:
        assert (config["dim_z_o"], config["dim_z_oa"]) == (obs_dim, obs_dim + act_dim)
    loss_tags, hidden = SCRIPTS[script]
    if name == "same-params":
        assert config["hidden_dims"][0] > hidden[0]
    else:
        assert config["hidden_dims"] == hidden
    if env_id == "Ant-v5" and uses_ofe:
        assert (obs_dim, config["target_dim"]) == (105, 27)

    rows = read_csv(out / "evaluations.csv")
    assert list(rows[0]) == list(ru.CSV_FIELDS)
    assert [int(r["global_step"]) for r in rows] == [150, 300]
    assert all(float(r["length_mean"]) >= 1 and float(r["sps"]) > 0 for r in rows)
    aux_online = name in ("ofe", "no-bn", "mlp", "resnet")
    assert (rows[-1]["aux_loss"] != "") == aux_online
    if aux_online:
        assert 0 < float(rows[-1]["aux_loss"]) < 1e3

    tags = tensorboard_tags(str(out))
    for tag in ("charts/step_score", "charts/SPS", *loss_tags):
        assert tag in tags, tag
    assert ("losses/aux_loss" in tags) == (name not in ("raw", "same-params", "no-aux"))
    assert [step for step, _ in tags["charts/step_score"]] == [150, 300]
    if env_id.startswith("Hopper"):  # the training episodes (a tiny run's Hopper falls within 300 steps; Ant may not)
        assert len(tags["charts/episodic_return"]) >= 2

    model = torch.load(out / "model.pt", weights_only=True)
    assert set(model) >= {"args", "feats", "actor"}
    if uses_ofe:  # BatchNorm's statistics in the OFENet's layers, unless --no-bn
        assert any(k.endswith("running_mean") for k in model["feats"]) == (name != "no-bn")
    if name == "mlp":  # a block, depth and activation not the defaults: the rebuilt agent must take them from model.pt
        check_model_pt_acts_as_the_last_evaluation(out, script)


def check_model_pt_acts_as_the_last_evaluation(out, script):
    """model.pt holds what it takes to act: rebuild the agent from it and step the task."""
    m = load_script(script)
    model = torch.load(out / "model.pt", weights_only=True)
    args = m.Args(**{k: tuple(v) if isinstance(v, list) else v for k, v in model["args"].items()})
    env = ru.make_env(args.env_id, {})
    agent = m.Agent(args, model["obs_dim"], model["act_dim"], env.action_space.low, env.action_space.high,
                    model["target_dim"], "cpu")
    for k, module in agent.modules().items():
        module.load_state_dict(model[k])
    csv_return, replayed = replay_last_evaluation(out, lambda o: agent.act(o, deterministic=True), args)
    assert replayed == csv_return  # the very policy the last evaluation scored
