"""Code that several scripts carry on purpose, so that each reads alone, must not drift apart.

The OFENet block has its own test (test_ofenet_copies.py). Here: every other function, class or method that two
scripts define alike, and the flags they share. A new copy must be declared below, and a declared copy that
changes in one script only fails.
"""

import ast
import os

from conftest import ROOT

SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py", "arch_search.py"]
OFENET_BLOCK = {"ofe_linear", "ofe_norm", "DenseNetLayer", "MLPLayer", "ResNetBlock", "ofe_branch", "OFENet"}
SAC, TD3, ML = "sac_ofe.py", "td3_ofe.py", "ml_sac.py"
# name -> the scripts whose copies are identical. The off-policy loop (main) is the same for SAC and TD3: only the
# agent differs. ML-SAC's SAC is sac_ofe.py's; its model network replaces the OFENet.
COPIES = {
    "Actor": {SAC, ML}, "TwinQ": {SAC, TD3, ML}, "checkpoint_bytes": {SAC, TD3, ML}, "run_facts": {SAC, TD3},
    "main": {SAC, TD3}, "Agent.aux_update": {SAC, TD3}, "Agent.critic_loss": {SAC, TD3},
    "Agent.modules": {SAC, ML}, "Agent.optimizers": {SAC, TD3}, "Agent.state_dict": {SAC, ML},
    "Agent.load_state_dict": {SAC, ML},
}
# Flags of one name that mean something else per script, by design (the algorithms' own settings; PPO's no-aux
# trains the OFENet through its one critic; PPO's inputs are the normalised observation, its critic reads z_o).
DIFFERENT_FLAGS = {"batch_size", "learning_starts", "learning_rate", "hidden_dim", "gamma", "ofe_pretrain_steps",
                   "same_params", "checkpoint_frequency", "no_aux", "actor_input", "critic_input"}


def definitions(path):
    src = open(os.path.join(ROOT, path)).read()
    # a definition's text starts at its def line: its decorators (@torch.no_grad(), @ru.one_line_errors) go with it
    text = lambda node: "\n".join(f"@{ast.get_source_segment(src, d)}" for d in node.decorator_list) + "\n" + \
        ast.get_source_segment(src, node)
    found = {}
    for node in ast.parse(src).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name not in OFENET_BLOCK:
            found[node.name] = text(node)
            for sub in node.body if isinstance(node, ast.ClassDef) else ():
                if isinstance(sub, ast.FunctionDef):
                    found[f"{node.name}.{sub.name}"] = text(sub)
    return found


def test_declared_copies_are_identical_and_no_other_copy_exists():
    defs = {path: definitions(path) for path in SCRIPTS}
    identical = {}
    for name in {n for d in defs.values() for n in d}:
        texts = {}
        for path, d in defs.items():
            if name in d:
                texts.setdefault(d[name], set()).add(path)
        groups = [paths for paths in texts.values() if len(paths) > 1]
        if groups:
            identical[name] = set().union(*groups)
    # classes count as copies when the whole class is; their methods then need no entry of their own
    whole = {n for n in identical if "." not in n}
    identical = {n: p for n, p in identical.items() if n.split(".")[0] not in whole or "." not in n}
    expected = {n: p for n, p in COPIES.items() if n.split(".")[0] not in whole or "." not in n}
    assert identical == expected


def args_fields(path):
    src = open(os.path.join(ROOT, path)).read()
    (cls,) = [n for n in ast.parse(src).body if isinstance(n, ast.ClassDef) and n.name == "Args"]
    fields = {}
    for i, node in enumerate(cls.body):
        if isinstance(node, ast.AnnAssign):
            doc = cls.body[i + 1].value.value if i + 1 < len(cls.body) else None
            fields[node.target.id] = (ast.unparse(node.annotation), ast.unparse(node.value) if node.value else None,
                                      doc)
    return fields


def test_a_flag_means_the_same_in_every_script():
    seen, differing = {}, set()
    for path in SCRIPTS[:4]:  # the training scripts; arch_search.py trains no agent
        for name, spec in args_fields(path).items():
            if name in seen and seen[name][1] != spec:
                differing.add(name)
            seen.setdefault(name, (path, spec))
    assert differing == DIFFERENT_FLAGS
