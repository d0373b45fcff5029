"""Inputs to the harness and the scripts' run directory that once tripped (issue 41, item 6): each in-process, the
plan called as run.py calls it."""

import os
import sys

from conftest import ROOT

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import run as harness_module  # noqa: E402


def plan_of(*argv):
    return harness_module.plan(harness_module.parse([str(a) for a in argv]))


def test_a_seed_method_or_task_given_twice_is_planned_once(tmp_path):
    # `--seeds 1 1` planned two runs into one directory, and the launcher's ledger failed on the second (KeyError)
    runs = plan_of("--suite", "smoke", "--envs", "Hopper-v4", "Hopper-v4", "--methods", "sac", "td3", "sac",
                   "--seeds", 2, 1, 2, "--results-dir", tmp_path)
    assert [run["key"] for run in runs] == ["Hopper-v4/sac/seed2", "Hopper-v4/sac/seed1", "Hopper-v4/td3/seed2",
                                            "Hopper-v4/td3/seed1"]
