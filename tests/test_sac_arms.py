"""sac_ofe.py's controls of issue 39 (`--actor-input obs`, `--critic-input obs`): one network on the observation inside
the same pipeline, the OFENet pre-trained and learning its auxiliary task as usual, the other network on its features.
Their losses by hand: tests/test_losses_by_hand.py."""

import numpy as np
import pytest
import torch
import tyro
from conftest import TINY_ARGS, load_script, read_json, tiny_run

sac = load_script("sac_ofe.py")
OBS, ACT = 11, 3  # Hopper's
ARMS = [("obs", "z_oa"), ("z_o", "obs"), ("obs", "obs")]


def agent(actor_input="z_o", critic_input="z_oa", **kw):
    args = sac.Args(actor_input=actor_input, critic_input=critic_input, **kw)
    return sac.Agent(args, OBS, ACT, -np.ones(ACT), np.ones(ACT), OBS, "cpu")


@pytest.mark.parametrize("actor_input,critic_input", [("z_o", "z_oa"), *ARMS])
def test_each_network_reads_what_its_flag_says_and_the_ofenet_still_learns(actor_input, critic_input):
    torch.manual_seed(0)
    a = agent(actor_input, critic_input)
    z_o, z_oa = a.feats.dim_z_o, a.feats.dim_z_oa  # 11 + 240, 251 + 3 + 480
    assert a.actor.fc1.in_features == (OBS if actor_input == "obs" else z_o)
    assert a.qf.fc1.in_features == (OBS + ACT if critic_input == "obs" else z_oa)
    # the actor's action on the observation: unchanged by the OFENet's weights when it reads the observation
    obs = np.random.default_rng(0).normal(size=(4, OBS)).astype(np.float32)
    before = a.act(obs, deterministic=True)
    with torch.no_grad():
        for p in a.feats.parameters():
            p.add_(0.5)
    assert np.array_equal(a.act(obs, deterministic=True), before) == (actor_input == "obs")
    # the auxiliary update trains the OFENet whatever the networks read
    weights = [p.detach().clone() for p in a.feats.parameters()]
    g = torch.Generator().manual_seed(1)
    batch = (torch.randn(8, OBS, generator=g), torch.rand(8, ACT, generator=g) * 2 - 1, torch.randn(8, generator=g),
             torch.randn(8, OBS, generator=g), torch.zeros(8))
    a.aux_update(batch)
    assert all(not torch.equal(w, p) for w, p in zip(weights, a.feats.parameters()))


@pytest.mark.parametrize("flags,line", [
    (["--no-ofe", "--actor-input", "obs"], "--no-ofe uses no OFENet, so --actor-input obs means nothing"),
    (["--same-params", "--critic-input", "obs"], "--same-params uses no OFENet, so --critic-input obs means nothing"),
    (["--no-aux", "--critic-input", "obs"], "--no-aux trains the OFENet through the critics' loss, which "
                                            "--critic-input obs gives the observation: nothing would train it")])
def test_a_control_without_an_ofenet_to_train_is_refused_in_one_line(tmp_path, flags, line):
    args = tyro.cli(sac.Args, args=[*TINY_ARGS["sac_ofe.py"], "--output-dir", str(tmp_path / "run"), *flags],
                    config=(tyro.conf.FlagCreatePairsOff,))
    with pytest.raises(SystemExit) as exit_info:
        sac.main(args)
    assert str(exit_info.value) == f"sac_ofe.py: error: {line}"
    assert not (tmp_path / "run").exists()


def test_no_aux_with_the_actor_on_the_observation_is_taken():
    assert sac.check_args(sac.Args(no_aux=True, actor_input="obs")) == {}


@pytest.mark.slow
@pytest.mark.parametrize("actor_input,critic_input", ARMS)
def test_a_run_of_each_control_trains_and_evaluate_replays_it(shared, actor_input, critic_input):
    """A tiny run in-process, and evaluate.py's rebuild of its policy from model.pt scores the last evaluation again."""
    run_dir, _ = shared.run(*tiny_run("sac_ofe.py", "Hopper-v4", "--actor-input", actor_input, "--critic-input",
                                      critic_input), process=False)
    evaluate = load_script("evaluate.py")
    evaluate.main(evaluate.Args(str(run_dir), check=True))  # refuses in one line if the replay is off
    assert read_json(run_dir / "evaluate.json")["check"]["match"]
    config = read_json(run_dir / "config.json")
    assert (config["args"]["actor_input"], config["args"]["critic_input"]) == (actor_input, critic_input)
