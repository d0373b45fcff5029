"""The OFENet block appears in several scripts and in the ofenet package by design; every copy must be the same text."""

import glob
import os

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
