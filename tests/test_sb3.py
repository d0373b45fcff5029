"""ofenet.sb3: OFESAC and OFETD3 through Stable-Baselines3's own API, with sac_ofe.py's semantics."""
# Stable-Baselines3 comes with [dev] (its [sb3] extra): missing, these tests fail to import rather than skip.

import inspect
import math
import os
import signal
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import ROOT, limit, read_csv, read_json, signal_at
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import ofenet
import run_utils as ru
from ofenet.sb3 import OFESAC, OFETD3

CLASSES = {"OFESAC": (OFESAC, SAC), "OFETD3": (OFETD3, TD3)}
TINY = dict(learning_starts=100, ofe_pretrain_steps=20, batch_size=64, ofe_batch_size=64, seed=1)


def make(name, env, **kwargs):
    cls = CLASSES[name][0]
    if cls is OFETD3:  # TD3 explores with the noise its user passes
        act_dim = env.action_space.shape[0]
        kwargs.setdefault("action_noise", NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)))
    return cls("MlpPolicy", env, **kwargs)


def ofenet_state(model):
    return {k: v.clone() for k, v in model.policy.ofenet.state_dict().items()}


def same_state(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def batch_norm_updates(model):
    """How many training-mode passes each BatchNorm of the OFENet has seen (one per auxiliary update)."""
    return {int(m.num_batches_tracked) for m in model.policy.ofenet.modules() if isinstance(m, torch.nn.BatchNorm1d)}


@pytest.mark.parametrize("name", CLASSES)
def test_sizes_wiring_and_optimisers(name):
    model = make(name, gym.make("Hopper-v4"), **TINY)
    policy, ofe = model.policy, model.policy.ofenet
    # Hopper (obs 11, act 3), 6 layers of 40: z_o 251-d, z_oa 251 + 3 + 240 = 494-d; f_pred predicts all 11 entries
    assert (ofe.dim_z_o, ofe.dim_z_oa, ofe.f_pred.out_features) == (251, 494, 11)
    assert [layer.fc.out_features for layer in ofe.phi_o] == [40] * 6
    first_actor_layer = policy.actor.latent_pi[0] if name == "OFESAC" else policy.actor.mu[0]
    assert first_actor_layer.in_features == 251
    critics = [policy.critic, policy.critic_target]
    assert all(q[0].in_features == 494 for c in critics for q in c.q_networks)

    # One OFENet, owned by the policy, read by every network (the targets read the current one)
    actors = [policy.actor] + ([policy.actor_target] if name == "OFETD3" else [])
    assert all(net.features_extractor.ofenet is ofe for net in actors + critics)
    ofe_keys = [k for k in policy.state_dict() if k.startswith("ofenet.")]
    assert len(ofe_keys) == len(ofe.state_dict())
    assert not any("ofenet" in k or "phi_o" in k for net in actors + critics for k in net.state_dict())

    # The RL optimisers hold none of its parameters; its own Adam holds exactly them
    ofe_ids = {id(p) for p in ofe.parameters()}
    rl_opts = [policy.actor.optimizer, policy.critic.optimizer]
    rl_opts += [model.ent_coef_optimizer] if name == "OFESAC" else []
    held = lambda opt: {id(p) for g in opt.param_groups for p in g["params"]}
    assert all(not held(opt) & ofe_ids for opt in rl_opts)
    assert held(model.ofe_optimizer) == ofe_ids and all(held(opt) for opt in rl_opts)

    # Changing the OFENet changes what the target networks compute
    obs, act = torch.randn(5, 11), torch.rand(5, 3) * 2 - 1
    with torch.no_grad():
        before = [policy.critic_target(obs, act)[0].clone()] + [a(obs).clone() for a in actors[1:]]
        ofe.phi_o[0].fc.weight.add_(0.5)
        after = [policy.critic_target(obs, act)[0]] + [a(obs) for a in actors[1:]]
    assert all(not torch.allclose(b, a) for b, a in zip(before, after))


def test_the_prediction_target_drops_the_contact_forces_as_the_scripts_do():
    cases = [("Hopper-v4", {}, 11), ("Ant-v4", {}, 27), ("Ant-v4", {"use_contact_forces": True}, 27),
             ("Ant-v5", {}, 27), ("Humanoid-v4", {}, 292), ("Humanoid-v5", {}, 270)]
    for env_id, kwargs, expected in cases:
        env = gym.make(env_id, **kwargs)
        vec_env = DummyVecEnv([lambda env_id=env_id, kwargs=kwargs: Monitor(gym.make(env_id, **kwargs))])
        got = (ru.default_target_dim(env), ofenet.default_target_dim(env), ofenet.default_target_dim(vec_env))
        assert got == (expected,) * 3, (env_id, kwargs, got)
    policy_kwargs = dict(net_arch=[64, 64])
    model = OFESAC("MlpPolicy", gym.make("Ant-v4", use_contact_forces=True), policy_kwargs=policy_kwargs, **TINY)
    assert model.policy.ofenet.f_pred.out_features == 27 and model.observation_space.shape == (111,)
    assert model.policy.actor.latent_pi[0].out_features == 64 and policy_kwargs == dict(net_arch=[64, 64])



@pytest.mark.slow
def test_a_subprocvecenv_of_tasks_without_an_observation_structure():
    # v4 MuJoCo tasks and Pendulum have no observation_structure: a get_attr of it killed the worker (an EOFError)
    for env_id, kwargs, expected in [("Ant-v4", {"use_contact_forces": True}, 27), ("Ant-v5", {}, 27)]:
        vec_env = make_vec_env(env_id, n_envs=2, vec_env_cls=SubprocVecEnv, env_kwargs=kwargs)
        try:
            assert ofenet.default_target_dim(vec_env) == expected, env_id
        finally:
            vec_env.close()
    vec_env = make_vec_env("Pendulum-v1", n_envs=2, vec_env_cls=SubprocVecEnv)
    try:
        assert ofenet.default_target_dim(vec_env) == 3
        # and its workers, asked, train on: OFESAC on the same vec env
        model = OFESAC("MlpPolicy", vec_env, **TINY)
        model.learn(104)  # 52 steps of both envs: the random phase, the pre-training, two updates
        assert model.policy.ofenet.f_pred.out_features == 3 and model.ofe_pretrained and model._n_updates == 2
    finally:
        vec_env.close()

@pytest.mark.parametrize("name", CLASSES)
def test_an_rl_update_leaves_the_ofenet_untouched(name):
    model = make(name, gym.make("Hopper-v4"), **{**TINY, "learning_starts": 200})
    model.learn(200)  # random-phase transitions only: no update yet
    assert not model.ofe_pretrained and model._n_updates == 0
    ofe, state = model.policy.ofenet, ofenet_state(model)
    actor, critic = [torch.cat([p.detach().flatten() for p in m.parameters()]) for m in (model.actor, model.critic)]

    CLASSES[name][1].train(model, gradient_steps=2, batch_size=64)  # SB3's own RL update, without the auxiliary one
    assert same_state(ofenet_state(model), state), "the RL update changed the OFENet's weights or statistics"
    assert all(p.grad is None for p in ofe.parameters()), "the RL losses computed gradients for the OFENet's weights"
    # ...while it did train the agent, the actor through dQ/da by way of phi_oa
    assert not torch.equal(actor, torch.cat([p.detach().flatten() for p in model.actor.parameters()]))
    assert not torch.equal(critic, torch.cat([p.detach().flatten() for p in model.critic.parameters()]))

    model.policy.set_training_mode(True)
    assert model.policy.actor.training and not ofe.training
    model.policy.train()
    assert not ofe.training

    model.train(gradient_steps=1, batch_size=64)  # OFESAC's: pre-training, then one auxiliary update, then SB3's
    assert model.ofe_pretrained and batch_norm_updates(model) == {TINY["ofe_pretrain_steps"] + 1}
    assert not same_state(ofenet_state(model), state) and not ofe.training
    assert all(not p.requires_grad for p in ofe.parameters())


@pytest.mark.slow
def test_the_aux_loss_falls_on_real_transitions(random_transitions):
    obs, act, next_obs = (x[-2000:] for x in random_transitions)  # held out: another seed than the model's env
    model = OFESAC("MlpPolicy", gym.make("HalfCheetah-v4"), learning_starts=2000, ofe_pretrain_steps=300,
                   ofe_kwargs=dict(num_layers=8), seed=1)
    model.learn(2000)  # the random phase: 2,000 transitions, no update yet
    ofe = model.policy.ofenet
    with torch.no_grad():
        before = ofe.aux_loss(obs, act, next_obs).item()
    model.learn(1, reset_num_timesteps=False)  # the policy's first action: pre-training comes first
    with torch.no_grad():
        after = ofe.aux_loss(obs, act, next_obs).item()
    info = model.ofe_pretrain_info
    assert info["updates"] == 300 and info["transitions"] == 2000
    target_var = next_obs.var(0).mean().item()  # 14.9 on these transitions
    print(f"held-out aux loss {before:.3g} -> {after:.3g} (target variance {target_var:.3g})")
    assert after < 0.3 * before and after < 0.5 * target_var, (before, after, target_var)  # 23.2 -> 4.3 here



def test_the_pretraining_summary_counts_the_transitions_of_every_env(capsys):
    model = OFESAC("MlpPolicy", make_vec_env("Hopper-v4", n_envs=4), verbose=1, **TINY)
    model.learn(104)  # 25 steps of 4 envs: 100 random transitions in 25 replay rows, then one step of the policy
    assert model.replay_buffer.size() == 26 and model.ofe_pretrain_info["transitions"] == 100
    assert f"{TINY['ofe_pretrain_steps']} updates on 100 transitions" in capsys.readouterr().out


@pytest.mark.slow  # both classes: the fast loop keeps the SB3 classes' construction and refusals
@pytest.mark.parametrize("name", CLASSES)
def test_ofe_lr_takes_an_sb3_schedule(name, tmp_path):
    schedule = lambda progress_remaining: 1e-4 + 1e-3 * progress_remaining
    model = make(name, gym.make("Hopper-v4"), learning_rate=schedule, ofe_lr=schedule, **TINY)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, log_interval=1)
    # the OFENet's Adam follows its schedule at every train() call, as the agent's optimisers follow theirs
    rows = [r for r in read_csv(tmp_path / "progress.csv") if r.get("train/ofe_learning_rate")]
    rates = [(float(r["train/ofe_learning_rate"]), float(r["train/learning_rate"])) for r in rows]
    assert len({ofe for ofe, _ in rates}) >= 3 and all(ofe == pytest.approx(rl) for ofe, rl in rates)
    assert model.ofe_optimizer.param_groups[0]["lr"] == pytest.approx(schedule(0.0))  # the last call: progress 0
    model.save(tmp_path / "model")
    assert CLASSES[name][0].load(tmp_path / "model").ofe_lr_at(0.5) == pytest.approx(schedule(0.5))

@pytest.fixture(scope="module", params=[("OFESAC", {}), ("OFESAC", dict(train_freq=2, gradient_steps=2)),
                                        ("OFETD3", {})], ids=["OFESAC", "OFESAC-2-steps", "OFETD3"])
def trained(request, tmp_path_factory):
    """A few hundred steps on Hopper-v4: random phase, pre-training, learning; logged to a CSV file."""
    name, kwargs = request.param
    log_dir = tmp_path_factory.mktemp("log")
    model = make(name, gym.make("Hopper-v4"), **TINY, **kwargs)
    model.set_logger(configure(str(log_dir), ["csv"]))
    model.learn(300, log_interval=1)
    return name, model, log_dir


@pytest.mark.slow
def test_a_few_hundred_steps_on_hopper_through_sb3s_api(trained):
    name, model, log_dir = trained
    assert model.num_timesteps == 300 and model._n_updates == 200 and model.ofe_pretrained
    assert model.ofe_pretrain_info["transitions"] == 100
    # one auxiliary update per gradient step, after the pre-training's
    assert batch_norm_updates(model) == {TINY["ofe_pretrain_steps"] + 200}
    rows = read_csv(log_dir / "progress.csv")
    aux = [float(r["train/aux_loss"]) for r in rows if r.get("train/aux_loss")]
    assert aux and all(math.isfinite(v) for v in aux)
    assert any(r.get("train/pretrain_aux_loss") for r in rows)
    mean, _ = evaluate_policy(model, Monitor(gym.make("Hopper-v4")), n_eval_episodes=2)
    assert math.isfinite(mean)


@pytest.mark.slow
def test_save_and_load_give_identical_actions(trained, tmp_path):
    name, model, _ = trained
    cls = CLASSES[name][0]
    model.save(tmp_path / "model")
    obs = np.stack([gym.make("Hopper-v4").reset(seed=s)[0] for s in range(8)])
    actions = model.predict(obs, deterministic=True)[0]
    for env in (gym.make("Hopper-v4"), None):
        loaded = cls.load(tmp_path / "model", env=env)
        assert np.array_equal(loaded.predict(obs, deterministic=True)[0], actions)
        assert same_state(loaded.policy.state_dict(), model.policy.state_dict())
        opt, opt_loaded = model.ofe_optimizer.state_dict(), loaded.ofe_optimizer.state_dict()
        assert all(torch.equal(opt["state"][i]["exp_avg"], opt_loaded["state"][i]["exp_avg"]) for i in opt["state"])
        assert loaded.ofe_pretrained and not loaded.policy.ofenet.training
        assert all(not p.requires_grad for p in loaded.policy.ofenet.parameters())
    # learning goes on without a second pre-training: one auxiliary update per gradient step
    loaded.set_env(gym.make("Hopper-v4"))
    loaded.learn(20, reset_num_timesteps=False)
    assert batch_norm_updates(loaded) == {TINY["ofe_pretrain_steps"] + 220}


BAD = [
    (dict(ofe_kwargs=dict(num_layer=6)), r"unknown ofe_kwargs \['num_layer'\]"),
    (dict(ofe_kwargs=[6, 240]), r"ofe_kwargs must be a dict of the OFENet's settings .*, not \[6, 240\]"),
    (dict(ofe_kwargs=dict(num_layers=2.0)), r"num_layers must be an int of at least 1, not 2.0"),
    (dict(ofe_kwargs=dict(num_layers=7)), r"total_units \(240\) must be divisible by num_layers \(7\)"),
    (dict(ofe_kwargs=dict(activation="gelu")), r"activation must be one of"),
    (dict(ofe_kwargs=dict(target_dim=12)), r"target_dim \(12\) must lie in \[0, obs_dim=11\]"),
    (dict(ofe_kwargs=dict(target_dim=0)), r"target_dim must be at least 1"),
    (dict(env="CartPole-v1"), r"continuous actions \(a Box action space\), not Discrete\(2\)"),
    (dict(ofe_batch_size=1), r"ofe_batch_size must be an int >= 2"),
    (dict(ofe_lr=0.0), r"ofe_lr must be a positive number or an SB3 schedule"),
    (dict(ofe_lr=lambda progress_remaining: -progress_remaining),
     r"ofe_lr must be .* \(which gives -1.0 at progress remaining 1\)"),
    (dict(n_steps=3), r"n_steps must be 1"),
    (dict(learning_starts=0), r"learning_starts \(0\) must be at least ofe_batch_size \(256\) when ofe_pretrain"),
    (dict(learning_starts=100, ofe_batch_size=128), r"learning_starts \(100\) must be at least ofe_batch_size \(128"),
    (dict(replay_buffer_class=NStepReplayBuffer, replay_buffer_kwargs=dict(n_steps=5, gamma=0.99)),
     r"NStepReplayBuffer with n_steps=5 puts next_observations 5 steps ahead.*use SB3's default ReplayBuffer"),
    (dict(replay_buffer_class=NStepReplayBuffer), r"NStepReplayBuffer with n_steps=3 puts"),  # its default
    (dict(policy_kwargs=dict(features_extractor_class=FlattenExtractor)), r"pass ofe_kwargs to OFE(SAC|TD3) itself"),
    (dict(policy="CnnPolicy"), r"policy must be 'MlpPolicy'"),
]


@pytest.mark.parametrize("name", CLASSES)
@pytest.mark.parametrize("kwargs, message", BAD, ids=[m.split("\\")[0][:30] for _, m in BAD])
def test_bad_settings_give_one_clear_error(name, kwargs, message):
    kwargs = {"env": "Hopper-v4", "policy": "MlpPolicy", **kwargs}
    with pytest.raises(ValueError, match=message) as e:
        CLASSES[name][0](kwargs.pop("policy"), kwargs.pop("env"), **kwargs)
    # one error: no chained traceback above it
    assert str(e.value).startswith(f"{name}: ") and e.value.__cause__ is None
    assert e.value.__context__ is None or e.value.__suppress_context__



@pytest.mark.parametrize("name", CLASSES)
def test_settings_near_the_refusals_are_accepted(name):
    env = gym.make("Hopper-v4")
    # a one-step NStepReplayBuffer stores the next observation itself
    model = make(name, env, replay_buffer_class=NStepReplayBuffer, replay_buffer_kwargs=dict(n_steps=1), **TINY)
    assert isinstance(model.replay_buffer, NStepReplayBuffer) and model.replay_buffer.n_steps == 1
    # learning_starts=0 without pre-training, and one batch of random transitions before it, as SB3 allows
    model = make(name, env, **{**TINY, "learning_starts": 0, "ofe_pretrain_steps": 0})
    model.learn(3)
    assert model._n_updates == 3 and model.ofe_pretrain_info is None
    model = make(name, env, **{**TINY, "learning_starts": TINY["ofe_batch_size"]})
    model.learn(TINY["ofe_batch_size"] + 1)
    assert model.ofe_pretrain_info["transitions"] == TINY["ofe_batch_size"] and model._n_updates == 1


@pytest.mark.parametrize("name", CLASSES)
def test_sb3s_arguments_are_positional_in_sb3s_order(name):
    cls, sb3_cls = CLASSES[name]
    env = gym.make("Hopper-v4")
    # learning_rate, buffer_size, learning_starts, batch_size, tau, gamma, train_freq, gradient_steps
    positional = (1e-4, 5_000, 300, 64, 0.01, 0.95, 2, 3)
    model, reference = cls("MlpPolicy", env, *positional), sb3_cls("MlpPolicy", env, *positional)
    attrs = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "gradient_steps")
    assert [getattr(model, a) for a in attrs] == [getattr(reference, a) for a in attrs] == list(positional[:6]) + [3]
    assert model.train_freq == reference.train_freq and model.train_freq.frequency == 2
    assert cls("MlpPolicy", env).learning_starts == 10_000  # the paper's random phase unless one is passed

    # inspect and help() show SB3's arguments in SB3's order, then the OFE ones, keyword-only
    sig, sb3_sig = inspect.signature(cls), inspect.signature(sb3_cls)
    assert list(sig.parameters)[: len(sb3_sig.parameters)] == list(sb3_sig.parameters)
    ofe = [p for p in sig.parameters.values() if p.kind is p.KEYWORD_ONLY]
    assert [p.name for p in ofe] == ["ofe_kwargs", "ofe_pretrain_steps", "ofe_lr", "ofe_batch_size", "torch_threads"]
    assert sig.parameters["learning_starts"].default == 10_000

    # positional arguments meet the same refusals (n_steps is the 15th of SB3's)
    assert list(sb3_sig.parameters).index("n_steps") == 14
    with pytest.raises(ValueError, match="n_steps must be 1"):
        cls("MlpPolicy", env, 3e-4, 1_000_000, 10_000, 256, 0.005, 0.99, 1, 1, None, None, None, False, 3)
    with pytest.raises(TypeError, match=f"{name}: too many positional arguments.*keyword-only"):
        cls("MlpPolicy", env, *[p.default for p in sb3_sig.parameters.values()][2:], {})
    with pytest.raises(TypeError, match=f"{name}: multiple values for argument 'learning_rate'"):
        cls("MlpPolicy", env, 1e-3, learning_rate=1e-3)


# the environment every run of the check gets: one torch thread, SB3's and Gymnasium's warnings quiet
CHECK_ENV = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")


def check_cmd(output, **flags):
    """The command line of benchmark/sb3_check.py at a tiny budget on Hopper-v4; flags override its arguments."""
    flags = {"env_id": "Hopper-v4", "total_timesteps": 300, "learning_starts": 100, "ofe_pretrain_steps": 20,
             "batch_size": 64, "ofe_batch_size": 64, "eval_frequency": 150, "eval_episodes": 2, "output": output,
             **flags}
    args = [a for k, v in flags.items() for a in ("--" + k.replace("_", "-"), *map(str, v if isinstance(v, tuple)
                                                                                          else (v,)))]
    return [sys.executable, os.path.join(ROOT, "benchmark", "sb3_check.py"), *args]


def run_check(output, **flags):
    """Run check_cmd(output, **flags) to its end."""
    return subprocess.run(check_cmd(output, **flags), cwd=ROOT, capture_output=True, text=True, timeout=limit(600),
                          env=CHECK_ENV)


@pytest.mark.slow
@pytest.mark.parametrize("signum, code, said",
                         [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
                         ids=["Ctrl-C", "SIGTERM"])
def test_ctrl_c_or_a_sigterm_in_the_learning_check_is_one_line_and_keeps_the_finished_runs(tmp_path, signum, code,
                                                                                            said):
    flags = {"algos": ("SAC", "TD3"), "sac_seeds": (1,), "td3_seeds": (1,), "eval_frequency": 100}
    # TD3's first evaluation: SAC's run is finished, TD3's has 200 steps to go
    got, err, _ = signal_at(check_cmd(tmp_path, **flags), "TD3 seed 1 step 100", signum=signum, env=CHECK_ENV)
    assert got == code and "Traceback" not in err, err[-3000:]
    assert err.strip().splitlines()[-1] == (f"sb3_check.py: {said}; the finished runs are kept in "
                                            f"{tmp_path / 'runs'}: the same command goes on from them (the run "
                                            "under way starts again)")
    assert (tmp_path / "runs" / "SAC__seed1" / "summary.json").exists()
    assert not (tmp_path / "runs" / "TD3__seed1").exists()


@pytest.mark.slow
def test_the_learning_check_runs_with_a_tiny_budget(tmp_path):
    import test_style

    test_style.test_every_args_field_has_a_docstring("benchmark/sb3_check.py")
    # 100 learning steps a run (check_cmd's 300 less 100), the evaluations at the learning's start and end
    tiny = {"total_timesteps": 200, "eval_frequency": 100}
    proc = run_check(tmp_path, sac_seeds=(1,), td3_seeds=(1,), **tiny)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = [("OFESAC", 1), ("SAC", 1), ("OFETD3", 1), ("TD3", 1)]
    results = {(r["algo"], r["seed"]): r for r in read_json(tmp_path / "sb3_check.json")["results"]}
    assert list(results) == runs and all(r["updates"] == 100 for r in results.values())
    assert all(results[(a, 1)]["pretrain"]["updates"] == 20 for a in ("OFESAC", "OFETD3"))
    assert results[("SAC", 1)]["pretrain_seconds"] is None and results[("TD3", 1)]["pretrain_seconds"] is None
    assert all(r["sps_learning"] > 0 and math.isfinite(r["final_return"]) for r in results.values())
    rows = read_csv(tmp_path / "sb3_check.csv")
    assert [(r["algo"], int(r["seed"]), int(r["global_step"])) for r in rows] == [
        (a, s, step) for a, s in runs for step in (100, 200)]
    table = (tmp_path / "sb3_check.md").read_text()
    assert "| step | OFESAC s1 | SAC s1 | OFETD3 s1 | TD3 s1 |" in table
    assert "| 200 | " in table and "| learning SPS | " in table
    assert table.split("\n\n", 1)[1] in proc.stdout  # the table it printed
    run_dir = lambda algo, seed: tmp_path / "runs" / f"{algo}__seed{seed}"
    assert all((run_dir(a, s) / "summary.json").exists() and (run_dir(a, s) / "evaluations.csv").exists()
               for a, s in runs)

    # Interrupted in SAC seed 1 (no summary yet): a rerun redoes it, skips the finished runs, adds the new ones
    finished = (run_dir("OFETD3", 1) / "summary.json").stat().st_mtime_ns
    (run_dir("SAC", 1) / "summary.json").unlink()
    proc = run_check(tmp_path, algos=("SAC", "OFETD3"), sac_seeds=(1, 2), td3_seeds=(1,), **tiny)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OFETD3 seed 1: finished earlier, skipped" in proc.stdout and "OFETD3 seed 1 step" not in proc.stdout
    assert "SAC seed 1 step 200" in proc.stdout and "SAC seed 2 step 200" in proc.stdout
    assert (run_dir("OFETD3", 1) / "summary.json").stat().st_mtime_ns == finished
    results = [(r["algo"], r["seed"]) for r in read_json(tmp_path / "sb3_check.json")["results"]]
    assert results == [("SAC", 1), ("OFETD3", 1), ("SAC", 2)]
    assert "| step | SAC s1 | SAC s2 | OFETD3 s1 |" in (tmp_path / "sb3_check.md").read_text()

    # Finished runs made with other settings are not mixed in: one line, before anything trains
    proc = run_check(tmp_path, algos=("SAC", "TD3"), sac_seeds=(0,), td3_seeds=(1,), eval_episodes=3, **tiny)
    assert proc.returncode != 0 and "SAC seed 0 step" not in proc.stdout  # SAC seed 0 would come first
    assert "TD3__seed1/summary.json was made with other settings: eval_episodes 2 (now 3)" in proc.stderr
