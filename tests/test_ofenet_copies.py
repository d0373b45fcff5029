"""The OFENet block appears in several scripts and in the ofenet package by design; every copy must be the same text,
nothing outside a copy may change what it defines, and every copy must build and train the same network."""

import ast
import glob
import importlib
import os

import pytest
import torch
from conftest import ROOT

START, END = "# ======== OFENet: shared by every script", "# ======== end of the shared OFENet block"
# The files that must carry the block: the test fails if one loses it.
EXPECTED = {"sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "arch_search.py", "ofenet/network.py"}


def block(path):
    src = open(path).read()
    if START not in src:
        return None
    return src[src.index(START):src.index(END)]


def test_every_copy_of_the_ofenet_block_is_identical():
    paths = glob.glob(os.path.join(ROOT, "*.py")) + glob.glob(os.path.join(ROOT, "ofenet", "*.py"))
    blocks = {os.path.relpath(p, ROOT): block(p) for p in paths}
    blocks = {k: v for k, v in blocks.items() if v is not None}
    assert EXPECTED <= set(blocks), f"missing the OFENet block: {EXPECTED - set(blocks)}"
    reference = blocks["sac_ofe.py"]
    assert "class OFENet" in reference and "def aux_loss" in reference
    differing = sorted(name for name, text in blocks.items() if text != reference)
    assert not differing, f"OFENet block differs from sac_ofe.py's in: {differing}"


BLOCK_FILES = sorted(EXPECTED)


def names_bound_at_top_level(statements):
    """The module-level names the statements define, assign, import or mutate (x[k] = v, x.a = v, x.update(...))."""
    names = set()
    for node in statements:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
        else:
            targets = node.targets if isinstance(node, ast.Assign) else \
                [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else \
                [node.value.func] if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call) else []
            for target in targets:
                while isinstance(target, (ast.Subscript, ast.Attribute)):
                    target = target.value
                if isinstance(target, ast.Name):
                    names.add(target.id)
    return names


def test_nothing_outside_a_block_redefines_or_changes_what_the_block_defines():
    # Python keeps the last definition: a second ofe_linear below the block, or ACTIVATIONS["x"] = ..., would
    # change that script's OFENet while its block's text stays the reference's.
    for name in BLOCK_FILES:
        src = open(os.path.join(ROOT, name)).read()
        start, end = src.index(START), src.index(END)
        inside = ast.parse(src[start:end]).body
        defined = names_bound_at_top_level(inside) - names_bound_at_top_level(
            [n for n in inside if isinstance(n, (ast.Import, ast.ImportFrom))])
        outside = ast.parse(src[:start] + "\n" * src[start:end].count("\n") + src[end:]).body
        clash = defined & names_bound_at_top_level(outside)
        assert not clash, f"{name} redefines or changes the OFENet block's {sorted(clash)} outside the block"


def networks(seed, **kwargs):
    """The OFENet of every file that carries the block, each built from the same seed."""
    modules = {name: importlib.import_module(name[:-3].replace("/", ".")) for name in BLOCK_FILES}
    built = {}
    for name, module in modules.items():
        torch.manual_seed(seed)
        built[name] = module.OFENet(11, 3, **kwargs)
    return modules, built


CONFIGS = [dict(block=b, activation=a) for b in ("densenet", "mlp", "resnet")
           for a in ("swish", "relu", "tanh", "leaky_relu")] + \
          [dict(batchnorm=False), dict(action_branch=False), dict(target_dim=5, num_layers=4, total_units=40)]


@pytest.mark.parametrize("kwargs", CONFIGS, ids=lambda k: ",".join(f"{n}={v}" for n, v in k.items()))
def test_every_copy_builds_the_same_network_and_computes_the_same_loss(kwargs):
    modules, built = networks(0, **kwargs)
    assert all(set(m.ACTIVATIONS) == set(modules["sac_ofe.py"].ACTIVATIONS) for m in modules.values())
    g = torch.Generator().manual_seed(1)
    obs, act, next_obs = torch.randn(32, 11, generator=g), torch.randn(32, 3, generator=g), torch.randn(32, 11,
                                                                                                         generator=g)
    reference = built["sac_ofe.py"].state_dict()
    for name, net in built.items():
        state = net.state_dict()
        assert list(state) == list(reference), name
        assert all(torch.equal(state[k], reference[k]) for k in state), f"{name}: other initial weights"
    out = {}
    for name, net in built.items():
        net.train()
        loss = net.aux_loss(obs, act, next_obs)
        loss.backward()
        net.eval()
        out[name] = (loss.detach(), net.encode_obs(obs).detach(), [p.grad for p in net.parameters()])
    ref_loss, ref_z, ref_grads = out["sac_ofe.py"]
    for name, (loss, z, grads) in out.items():
        assert torch.equal(loss, ref_loss) and torch.equal(z, ref_z), f"{name}: another loss or z_o"
        assert all(torch.equal(a, b) for a, b in zip(grads, ref_grads)), f"{name}: other gradients"
