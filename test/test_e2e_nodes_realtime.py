"""
joint_sim in real time at 1 kHz with the controller and the monitor, for about 3 s.

For the composed loop (``ebac_loop``, the launch file's default) and for the nodes as separate
processes: what must hold on any machine, loaded or not: the joint keeps sim time on wall time
(samples published + skipped = wall time / period), no command is rejected, the stamps span the
duration, and every sample was answered or dropped by the controller, as the records the listener
took or counted as missed say. The rate and the share of commands in
time are printed; they are benchmark figures (benchmarks/bench_loop.py, bench_realtime.py,
against baselines measured in the same run), not thresholds here: on a loaded machine they move
with the load (issue 18).
"""

from pathlib import Path
import re
import subprocess
import sys
import time

from ebac_ros.nodes import conversions as conv
from ebac_ros.nodes.qos import DATA_QOS
from ebac_ros.wire.losses import SequenceGaps
import numpy as np
import procutil
import pytest
import rclpy
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
PRESET = REPO / 'config' / 'paper.yaml'
DONE_RE = re.compile(r'done: (\d+) samples in ([0-9.]+) s .*?(\d+) missed, .*?(\d+) rejected '
                     r'commands, (\d+) skipped')
DURATION_S = 3.0
#: The composed loop's thread in SCHED_FIFO, as ros2_control runs its loop (root here): on this
#: VM it took the on-time share from 0.43-0.94 to 0.99 with the monitor and a listener running.
COMPOSED_PARAMS = ('loop_priority:=50',)


def _cmd(name, *params):
    cmd = [sys.executable, '-m', f'ebac_ros.nodes.{name}', '--ros-args', '--params-file',
           PRESET]
    for param in params:
        cmd += ['-p', param]
    return cmd


@pytest.mark.parametrize('loop', ['composed', 'separate'])
def test_real_time_at_1khz_keeps_up(ros_env, monkeypatch, loop):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env = procutil.with_repo_path(ros_env)
    context, node = procutil.driver_node(env, 'rt_listener')
    received = []
    joint_stamps = []
    # What this listener itself missed (its queue overflows when the test process is starved):
    # counted from the writers' sequence numbers, the records before its first one included.
    state_gaps, joint_gaps = SequenceGaps(), SequenceGaps()
    before_first = {}

    def count(gaps, topic, info):
        sequence = info.get('publication_sequence_number')
        if topic not in before_first and isinstance(sequence, int):
            before_first[topic] = sequence - 1
        gaps.observe(sequence)

    def on_state(data, info):
        received.append((time.time_ns(), conv.cdr_stamp_ns(data), conv.state_dropped(data)))
        count(state_gaps, 'state', info)

    def on_joint_state(data, info):
        joint_stamps.append(conv.cdr_stamp_ns(data))
        count(joint_gaps, 'joint', info)

    # Taken here with their message info, not by an executor (the events executor gives a
    # callback none, the single-threaded one takes too slowly beside two hogs).
    state_sub = node.create_subscription(JointState, '/ebac_controller/state', on_state,
                                         DATA_QOS, raw=True)
    # Also on /joint_states, so that joint_sim waits for this node too.
    joint_sub = node.create_subscription(JointState, '/joint_states', on_joint_state, DATA_QOS,
                                         raw=True)

    def take_for(wall_s):
        end = time.monotonic() + wall_s
        while True:
            for sub in (state_sub, joint_sub):
                with sub.handle:
                    while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                        sub.callback(*taken)
            if time.monotonic() >= end:
                return
            time.sleep(0.002)

    procs = []
    try:
        loop_params = ('clock_mode:=realtime', f'duration_s:={DURATION_S}',
                       'wait_for_subscribers:=2', 'start_delay_s:=0.5')
        if loop == 'separate':
            procs.append(procutil.start_process(_cmd('ebac_controller'), env))
        procs.append(procutil.start_process(_cmd('dpm_monitor'), env))
        if loop == 'separate':
            # joint_sim waits for its subscribers only; be connected to the controller first.
            end = time.monotonic() + 60.0
            while state_sub.get_publisher_count() < 1 and time.monotonic() < end:
                take_for(0.05)
            assert state_sub.get_publisher_count() >= 1, 'no controller'
        if loop == 'composed':
            loop_params += COMPOSED_PARAMS
        sim = procutil.start_process(
            _cmd('joint_sim' if loop == 'separate' else 'ebac_loop', *loop_params),
            env, stderr=subprocess.PIPE, text=True)
        procs.append(sim)
        end = time.monotonic() + 60.0
        while sim.poll() is None and time.monotonic() < end:
            take_for(0.05)
        assert sim.poll() == 0, 'joint_sim did not finish in time'
        _, err = sim.communicate(timeout=10.0)
        take_for(0.5)
    finally:
        for proc in reversed(procs):
            procutil.stop_process(proc)
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    match = DONE_RE.search(err)
    assert match, err
    samples, wall_s, missed, rejected, skipped = (float(g) for g in match.groups())
    rate_hz = samples / wall_s
    share = 1.0 - missed / max(samples - 1.0, 1.0)
    stamps = np.array(sorted(joint_stamps), dtype=float) * 1e-9
    latency_ms = np.array([(r - s) * 1e-6 for r, s, _ in received])
    dropped = max(d for _, _, d in received)
    print(f'\nreal time 1 kHz: {samples:.0f} samples + {skipped:.0f} skipped in {wall_s:.3f} s '
          f'({rate_hz:.1f} Hz published), commands before the next sample {100 * share:.2f} %,'
          f' observed latency p50 {np.percentile(latency_ms, 50):.3f} ms, '
          f'p99 {np.percentile(latency_ms, 99):.3f} ms')
    assert rejected == 0
    # The joint keeps sim time on wall time: samples published + skipped = wall time / period.
    assert abs((samples + skipped) / (wall_s * 1000.0) - 1.0) < 0.01
    assert abs((stamps[-1] - stamps[0]) - DURATION_S) < 0.05 * DURATION_S
    heard = len(received) + state_gaps.missed + before_first.get('state', 0)
    heard_joint = len(joint_stamps) + joint_gaps.missed + before_first.get('joint', 0)
    print(f'the listener missed {state_gaps.missed} controller records and '
          f'{joint_gaps.missed} joint states')
    # Every sample the controller had was answered or counted as dropped (a newer one was
    # there), as the records the listener heard or counted say; the 5 % are the last samples,
    # published after the last record it took.
    assert heard + dropped >= 0.95 * samples
    assert heard_joint >= 0.95 * samples
