"""tests/conftest.py's guard of the fast loop: a suite whose -m "not slow" would run no copy of a script is refused,
and a developer's run of one test is not."""

import os
import subprocess
import sys
from types import SimpleNamespace

import pytest
from conftest import FAST_LOOP_RUNS, ROOT, limit, pytest_collection_modifyitems


class Item(SimpleNamespace):
    def get_closest_marker(self, name):
        return name if name in self.marks else None


def items(*nodeids, slow=()):
    return [Item(nodeid=n, path=os.path.join(ROOT, n.split("::")[0]), marks={"slow"} if n in slow else set())
            for n in nodeids]


def guard(args, collected, invoked_in=ROOT):
    config = SimpleNamespace(args=args, invocation_params=SimpleNamespace(dir=invoked_in), rootpath=ROOT)
    pytest_collection_modifyitems(config, collected)


SMOKE = FAST_LOOP_RUNS["td3_ofe.py"]
ML_SAC = FAST_LOOP_RUNS["ml_sac.py"]
OTHER_SMOKE = "tests/test_smoke.py::test_smoke[td3_ofe.py-Hopper-v4-raw]"
REST = [n for n in FAST_LOOP_RUNS.values() if n != SMOKE]  # every script's fast run but td3_ofe.py's


@pytest.mark.parametrize("args", [["tests"], ["tests/test_smoke.py"], [os.path.join(ROOT, "tests")],
                                  ["tests/test_ml_sac.py::test_sizes", "tests/test_smoke.py"]])
def test_a_file_collected_whole_without_its_fast_run_is_refused(args):
    with pytest.raises(pytest.UsageError, match="-m 'not slow' would run no td3_ofe.py"):
        guard(args, items(*REST, OTHER_SMOKE))  # renamed or gone
    with pytest.raises(pytest.UsageError, match="marked slow"):
        guard(args, items(*REST, SMOKE, OTHER_SMOKE, slow={SMOKE}))
    guard(args, items(*FAST_LOOP_RUNS.values(), OTHER_SMOKE))  # all there, fast


def test_a_file_named_from_another_folder_is_the_same_file():
    with pytest.raises(pytest.UsageError):
        guard(["test_smoke.py"], items(*REST, OTHER_SMOKE), invoked_in=os.path.join(ROOT, "tests"))


@pytest.mark.parametrize("args,collected", [
    ([OTHER_SMOKE], [OTHER_SMOKE]),
    (["tests/test_ml_sac.py::test_sizes"], ["tests/test_ml_sac.py::test_sizes"]),
    ([OTHER_SMOKE, "tests/test_ml_sac.py::test_sizes"], [OTHER_SMOKE, "tests/test_ml_sac.py::test_sizes"]),
    ([SMOKE], [SMOKE])])
def test_one_test_picked_by_its_node_id_runs(args, collected):
    guard(args, items(*collected))


def test_a_file_picked_by_node_id_beside_another_file_whole_is_checked_only_there():
    # test_smoke.py whole, without its td3 run: refused; test_ml_sac.py by node id, without its fast run: fine
    smoke_rest = [n for n in REST if n.startswith("tests/test_smoke.py::")]
    with pytest.raises(pytest.UsageError, match="td3_ofe.py"):
        guard(["tests/test_smoke.py", "tests/test_ml_sac.py::test_sizes"],
              items(*smoke_rest, OTHER_SMOKE, "tests/test_ml_sac.py::test_sizes"))
    guard(["tests/test_smoke.py", "tests/test_ml_sac.py::test_sizes"],
          items(*[n for n in FAST_LOOP_RUNS.values() if "test_smoke" in n], "tests/test_ml_sac.py::test_sizes"))
    assert ML_SAC.startswith("tests/test_ml_sac.py::")


@pytest.mark.slow  # a pytest of its own, which imports every test module (~8 s): the whole suite's
def test_pytest_runs_the_node_ids_of_the_issue():
    """Issue 40's two commands, as a developer types them (they exited 4): collected, exit 0."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-n", "0", "-p", "no:cacheprovider",
                           SMOKE, "tests/test_ml_sac.py::test_sizes"],
                          cwd=ROOT, capture_output=True, text=True, timeout=limit(300))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "4 tests collected" in proc.stdout
