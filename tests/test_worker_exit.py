"""Pool workers end with their parent, however it ends (here: SIGKILL, which it cannot handle)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
STUDY = {"name": "slow", "base": {"dimension": 2, "shots": 5},
         "factors": {"d": {"path": "shot.diameter_mm", "levels": [0.5, 1.18, 2.0]}},
         "design": {"type": "full_factorial"}, "replicates": 2, "seed": 1}
# The parent: a study on 2 workers whose runs sleep; "poll" disables the Linux parent-death
# signal so that only the portable fallback (watching getppid) is left. Fork keeps that patch
# in the workers.
PARENT = """
import multiprocessing, sys
import doe.runner
from doe.runner import FunctionModel, run_study
from doe.study import load_study
from test_worker_exit import STUDY, sleepy
if sys.argv[2] == "poll":
    multiprocessing.set_start_method("fork")
    doe.runner._parent_death_signal = lambda: False
study = load_study(STUDY)
run_study(study, workers=2, model=FunctionModel(sleepy, study.paths), out_dir=sys.argv[1],
          progress="off")
"""


def sleepy(d: float) -> float:
    """Logs the worker's pid, then sleeps far beyond the test."""
    with open(os.environ["PEEN_DOE_TEST_LOG"], "a") as log:
        log.write(f"{os.getpid()}\n")
    time.sleep(600)
    return d


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    try:  # a zombie is gone too, only not yet reaped (by init, which may be slow to)
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return not sys.platform.startswith("linux")


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
@pytest.mark.parametrize("guard", ["prctl", "poll"])
def test_workers_exit_when_the_parent_is_killed(tmp_path, guard):
    log = tmp_path / "pids.log"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(ROOT)]),
           "PEEN_DOE_TEST_LOG": str(log)}
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(tmp_path / "out"), guard],
                              env=env, start_new_session=True, stderr=subprocess.PIPE)
    pids: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        while len(pids) < 2:
            assert parent.poll() is None, parent.stderr.read().decode()
            assert time.monotonic() < deadline, "the workers did not start"
            time.sleep(0.05)
            pids = {int(p) for p in log.read_text().split()} if log.exists() else set()
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 20  # generous: the fallback polls every 0.5 s
        while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [pid for pid in pids if alive(pid)], "workers outlived their parent"
    finally:
        parent.kill()
        parent.wait()
        for pid in pids:  # a failed test must not leave its sleeping workers behind
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
