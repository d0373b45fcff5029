"""tests/conftest.py's `shared` fixture: what several tests read is made once a session, by whichever asks first,
and each asker gets a copy of its own."""

import itertools
import os
import subprocess
import threading
import time

import pytest
from conftest import Shared


class Factory:
    """tmp_path_factory's two calls, in a folder of this test's."""

    def __init__(self, base):
        self.base, self.count = base, itertools.count()
        (base / "basetemp").mkdir()

    def getbasetemp(self):
        return self.base / "basetemp"

    def mktemp(self, name):
        path = self.base / f"{name}{next(self.count)}"
        path.mkdir()
        return path


def test_a_folder_is_made_once_for_askers_side_by_side_and_each_gets_its_own_copy(tmp_path):
    made = []

    def make(path):
        made.append(path)
        time.sleep(0.3)  # the second asker comes while it is being made: it waits, then reads it
        path.mkdir()
        (path / "result.txt").write_text("made")
        return {"said": "done"}

    # two workers' sessions: each its own Shared, one cache folder
    factory = Factory(tmp_path)
    askers = [Shared(factory, xdist_worker=True), Shared(factory, xdist_worker=True)]
    copies = [None, None]

    def ask(i):
        copies[i] = askers[i].folder(["a name", "--flag", "1"], make)

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(made) == 1
    (a, result_a), (b, result_b) = copies
    assert result_a == result_b == {"name": ["a name", "--flag", "1"], "said": "done"}
    assert a != b
    (a / "result.txt").write_text("changed by one test")
    assert (b / "result.txt").read_text() == "made"  # nor the cache: a third asker gets it as made
    assert (askers[0].folder(["a name", "--flag", "1"], make)[0] / "result.txt").read_text() == "made"
    assert len(made) == 1
    askers[0].folder(["a name", "--flag", "2"], make)  # another name: made again
    assert len(made) == 2


def test_a_failed_make_fails_every_asker_the_same_way_and_is_tried_once(tmp_path):
    tries = []

    def make(path):
        tries.append(path)
        raise AssertionError("sac_ofe.py exited 1: the reason")

    shared = Shared(Factory(tmp_path), xdist_worker=False)
    for _ in range(2):
        with pytest.raises(AssertionError, match="^sac_ofe.py exited 1: the reason$"):
            shared.folder(["a run"], make)
    assert len(tries) == 1

    def times_out(path):  # run_script's subprocess.run(..., timeout=300) on a loaded machine
        tries.append(path)
        raise subprocess.TimeoutExpired(["sac_ofe.py"], 300)

    for _ in range(2):
        with pytest.raises(AssertionError, match="^TimeoutExpired: Command .* timed out after 300 seconds$"):
            shared.folder(["another run"], times_out)
    assert len(tries) == 2


def test_xdist_workers_share_the_sessions_folder(tmp_path, request, tmp_path_factory):
    factory = Factory(tmp_path)
    assert Shared(factory, xdist_worker=True).cache == tmp_path / "shared"  # beside popen-gw0 and popen-gw1
    assert Shared(factory, xdist_worker=False).cache == tmp_path / "basetemp" / "shared"  # not beside other sessions'
    # and the fixture knows which this session is
    shared = request.getfixturevalue("shared")
    base = tmp_path_factory.getbasetemp()
    assert shared.cache == (base.parent if hasattr(request.config, "workerinput") else base) / "shared"


def test_a_starved_machine_makes_the_subprocess_limits_longer_not_red(monkeypatch):
    """Issue 60, item 4: the limits scale with the load per core (at least 1) and OFENET_TEST_TIMEOUT_SCALE."""
    from conftest import limit

    cores = len(os.sched_getaffinity(0))
    monkeypatch.delenv("OFENET_TEST_TIMEOUT_SCALE", raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.1, 0.1, 0.1))
    assert limit(300) == 300  # idle: the figure as written
    monkeypatch.setattr(os, "getloadavg", lambda: (3.0 * cores, 0.0, 0.0))
    assert limit(300) == 900  # three loads a core: three times as long
    monkeypatch.setenv("OFENET_TEST_TIMEOUT_SCALE", "2")
    assert limit(300) == 1800
