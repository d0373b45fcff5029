"""One torch thread by default (issue 41, item 1): beside other work on the cores, torch's default of a thread per
core slowed a run fivefold (docs/speed.md), so the scripts and the SB3 classes start on one unless told."""

import gymnasium as gym
import pytest
import torch
from conftest import load_script

import run_utils as ru


@pytest.mark.parametrize("script", ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py", "arch_search.py"])
def test_every_script_defaults_to_one_thread(script):
    assert load_script(script).Args.__dataclass_fields__["threads"].default == 1


def test_the_default_puts_torch_on_one_thread_and_0_leaves_torchs_own():
    args = load_script("sac_ofe.py").Args()
    torch.set_num_threads(2)
    ru.seed_torch(1, args.threads, False, False)
    assert torch.get_num_threads() == 1
    torch.set_num_threads(2)
    ru.seed_torch(1, 0, False, False)
    assert torch.get_num_threads() == 2


def test_the_sb3_classes_set_one_thread_unless_told_otherwise():
    from ofenet.sb3 import OFESAC

    env = gym.make("Hopper-v4")
    kwargs = dict(ofe_kwargs=dict(num_layers=2, total_units=8), buffer_size=1000, learning_starts=300, seed=1)
    torch.set_num_threads(2)
    OFESAC("MlpPolicy", env, **kwargs)
    assert torch.get_num_threads() == 1
    torch.set_num_threads(2)
    OFESAC("MlpPolicy", env, torch_threads=None, **kwargs)
    assert torch.get_num_threads() == 2
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="torch_threads must be a positive int or None"):
            OFESAC("MlpPolicy", env, torch_threads=bad, **kwargs)


def test_the_threads_table_times_one_and_two_threads_with_each_wait_policy_beside_each_load():
    import importlib
    import os
    import sys

    from conftest import ROOT

    sys.path.insert(0, os.path.join(ROOT, "benchmark"))
    throughput = importlib.import_module("throughput")
    configs = throughput.threads_configs(throughput.Args(threads_table=True, beside=(0, 1)))
    assert [(c["threads"], c["env"].get("OMP_WAIT_POLICY"), c["beside"]) for c in configs] == [
        (1, None, 0), (2, None, 0), (2, "PASSIVE", 0), (1, None, 1), (2, None, 1), (2, "PASSIVE", 1)]
    with pytest.raises(SystemExit, match="--beside counts runs"):
        throughput.main(throughput.Args(threads_table=True, beside=(-1,)))
