"""--compile runs the same code: compiled and eager updates give the same losses on the same batch."""

import copy

import torch

import sac_ofe as s


def test_compiled_and_eager_updates_agree():
    torch.manual_seed(0)
    eager = s.Agent(s.Args(batch_size=64, ofe_batch_size=64), 11, 3, -torch.ones(3), torch.ones(3), 11, "cpu")
    fast = s.Agent(s.Args(batch_size=64, ofe_batch_size=64, compile=True), 11, 3, -torch.ones(3), torch.ones(3),
                   11, "cpu")
    for k, m in eager.modules().items():
        fast.modules()[k].load_state_dict(copy.deepcopy(m.state_dict()))
    g = torch.Generator().manual_seed(1)
    for step in range(3):  # losses after the first step also compare the weights the updates left
        batch = (torch.randn(64, 11, generator=g), torch.rand(64, 3, generator=g) * 2 - 1,
                 torch.randn(64, generator=g), torch.randn(64, 11, generator=g), torch.zeros(64))
        results = []
        for agent in (eager, fast):
            torch.manual_seed(100 + step)  # the same policy noise for both
            results.append((agent.aux_update(batch), agent.update(batch)))
        (aux_e, losses_e), (aux_c, losses_c) = results
        torch.testing.assert_close(aux_c, aux_e, rtol=1e-4, atol=1e-5)
        for k in losses_e:
            torch.testing.assert_close(losses_c[k], losses_e[k], rtol=1e-4, atol=1e-4)
