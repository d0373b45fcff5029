"""--compile runs the same code: compiled and eager updates give the same losses on the same batch."""

import copy
import shutil

import pytest
import torch
from conftest import load_script

pytestmark = pytest.mark.slow  # a first compilation takes minutes on a loaded CPU


# torch._dynamo and Inductor are imported when a test here runs, not when the fast loop collects this file (~3 s)
def compiled_frames():
    import torch._dynamo.utils
    return torch._dynamo.utils.counters["frames"]["ok"]


def has_compiler():
    """Inductor's CPU code needs a C++ compiler: where there is one, ru.compiled must compile, not fall back."""
    import torch._inductor.cpp_builder
    return shutil.which(torch._inductor.cpp_builder.get_cpp_compiler()) is not None


def check_compilation(frames_before, capsys, functions):
    fallbacks = capsys.readouterr().err.count("torch.compile failed")
    if has_compiler():
        assert fallbacks == 0 and compiled_frames() > frames_before, "compiled and eager runs compared eager to eager"
    else:  # the fallback says so, once for each compiled function
        assert fallbacks == functions


def agents(script, **kw):
    m = load_script(script)
    target = () if script == "ml_sac.py" else (11,)
    make = lambda compile: m.Agent(m.Args(compile=compile, **kw), 11, 3, -torch.ones(3), torch.ones(3), *target,
                                   "cpu")
    torch.manual_seed(0)
    eager, fast = make(False), make(True)
    for k, module in eager.modules().items():
        fast.modules()[k].load_state_dict(copy.deepcopy(module.state_dict()))
    return eager, fast


def batches(n=3):
    g = torch.Generator().manual_seed(1)
    return [(torch.randn(64, 11, generator=g), torch.rand(64, 3, generator=g) * 2 - 1, torch.randn(64, generator=g),
             torch.randn(64, 11, generator=g), torch.zeros(64)) for _ in range(n)]


@pytest.mark.parametrize("script", ["sac_ofe.py", "td3_ofe.py"])
def test_compiled_and_eager_updates_agree(script, capsys):
    frames = compiled_frames()
    eager, fast = agents(script, batch_size=64, ofe_batch_size=64)
    for step, batch in enumerate(batches()):  # losses after the first step also compare the weights left behind
        results = []
        for agent in (eager, fast):
            torch.manual_seed(100 + step)  # the same policy noise for both
            results.append((agent.aux_update(batch), agent.update(batch)))
        (aux_e, losses_e), (aux_c, losses_c) = results
        torch.testing.assert_close(aux_c, aux_e, rtol=1e-4, atol=1e-5)
        assert set(losses_c) == set(losses_e)
        for k in losses_e:
            torch.testing.assert_close(losses_c[k], losses_e[k], rtol=1e-4, atol=1e-4)
    check_compilation(frames, capsys, functions=2)  # the TD targets and the auxiliary loss


def test_ppo_compiled_and_eager_auxiliary_updates_agree(capsys):
    frames = compiled_frames()
    eager, fast = agents("ppo_ofe.py")
    for batch in batches():
        torch.testing.assert_close(fast.aux_update(batch), eager.aux_update(batch), rtol=1e-4, atol=1e-5)
    check_compilation(frames, capsys, functions=1)
