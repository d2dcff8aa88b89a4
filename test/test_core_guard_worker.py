"""
The stability guard's worker process: the same findings as in-process, and no process left over.

The oracle is :func:`ebac_ros.core.guard.find_unstable_point` called here. The worker imports no
ROS, so this runs in the fast tier.
"""

import dataclasses
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

from ebac_ros.core.guard import find_unstable_point
from ebac_ros.nodes.guard_worker import GuardWorker
from ebac_ros.preset import build_controller, build_model, load_preset
import pytest

pytestmark = pytest.mark.core

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
SAFE = build_controller(VALUES['ebac_controller'])
#: Each gain alone keeps the paper loop stable over e in [-1, 1]; together they do not.
UNSAFE = dataclasses.replace(SAFE, k_pf=1400.0, k_vf=0.55)
REPO = Path(__file__).resolve().parent.parent


def _alive(pid):
    """Return True while ``pid`` runs (a zombie waiting for its reaper counts as ended)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != 'Z'


def _wait_gone(pid, timeout_s=10.0):
    end = time.monotonic() + timeout_s
    while _alive(pid) and time.monotonic() < end:
        time.sleep(0.05)
    return not _alive(pid)


def test_the_worker_finds_what_the_guard_finds_in_process_and_ends_when_closed():
    lines = []
    worker = GuardWorker(lines.append)
    try:
        assert worker.pid is None                          # started by start() or a judgement
        assert worker.judge(MODEL, SAFE, 1.0, 1.0) is None
        pid = worker.pid
        assert pid is not None and pid != os.getpid()
        assert 'ebac_ros.nodes.guard_worker' in Path(f'/proc/{pid}/cmdline').read_text()
        assert os.getsid(pid) != os.getsid(0)              # a terminal's SIGINT is not for it
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0) + 10
        worker.start()                                     # running: nothing new
        assert worker.pid == pid
        found = worker.judge(MODEL, UNSAFE, 1.0, 1.0)
        assert found is not None and found == find_unstable_point(MODEL, UNSAFE, 1.0, 1.0)
        assert found.pole.real > 0.0
        assert worker.pid == pid and lines == []
    finally:
        worker.close()
    assert _wait_gone(pid, 2.0)


def test_a_dead_worker_leaves_the_guard_judging_in_process():
    lines = []
    worker = GuardWorker(lines.append)
    try:
        assert worker.judge(MODEL, SAFE, 1.0, 1.0) is None
        os.kill(worker.pid, signal.SIGKILL)
        found = worker.judge(MODEL, UNSAFE, 1.0, 1.0)
        assert found == find_unstable_point(MODEL, UNSAFE, 1.0, 1.0)
        assert worker.judge(MODEL, SAFE, 1.0, 1.0) is None and worker.pid is None
        assert len(lines) == 1 and 'computing in-process from now on' in lines[0], lines
    finally:
        worker.close()


def test_a_killed_controller_leaves_no_worker():
    script = textwrap.dedent("""
        import sys, time
        from ebac_ros.nodes.guard_worker import GuardWorker
        from ebac_ros.preset import build_controller, build_model, load_preset
        values = load_preset('paper')
        worker = GuardWorker(print)
        worker.judge(build_model(values['joint_sim']), build_controller(
            values['ebac_controller']), 1.0, 1.0)
        print(worker.pid, flush=True)
        time.sleep(60)
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    parent = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, env=env,
                              text=True)
    pid = None
    try:
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        parent.kill()                                      # SIGKILL: no close() runs
        parent.wait(timeout=5.0)
        assert _wait_gone(pid), 'the worker outlived its controller'
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if pid is not None and _alive(pid):
            os.kill(pid, signal.SIGKILL)
