"""
A starved recorder counts exactly what it missed.

A publisher process sends ``std_msgs/Float64MultiArray`` at 1 kHz (``data[0]`` its index, 8 KB
each) with a keep_last 10 history, and counts what it sent. The recorder's process is stopped
with SIGSTOP for at least 300 ms in the middle, while the publisher sends a burst of
``BURST`` (8 MB, more than any transport buffer holds; a publisher paced at 1 kHz and itself
starved by a busy host may send nothing while the recorder is stopped): everything Fast DDS
had to buffer for it beyond its buffers and the writer's 10 kept samples is gone for good.
The bag, read by rosbags (an independent reader), must hold the
indices it holds without repeats, and the recorder's final ``/mcap_recorder/losses`` record and
its last ``/diagnostics`` must say exactly how many of the sent messages are not in it.
"""

from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

from ebac_ros.wire import losses, topics
import procutil
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

pytestmark = pytest.mark.e2e

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TOPIC = '/starved'
#: The publisher's run (the recorder is stopped half-way), and the shortest stop.
PUBLISH_S = 2.0
STOP_S = 0.3
#: Messages sent at once while the recorder is stopped.
BURST = 1000

PUBLISHER = textwrap.dedent("""
    import sys
    import time

    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    reliable, duration_s = sys.argv[1] == 'reliable', float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('starving_publisher')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=(
        ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT))
    pub = node.create_publisher(Float64MultiArray, sys.argv[3], qos)
    deadline = time.monotonic() + 60.0
    while pub.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            print('no subscriber', flush=True)
            sys.exit(3)
        time.sleep(0.02)
    time.sleep(0.5)  # discovery settles in both directions
    payload = [0.0] * 1024
    sent = 0

    def send(count, paced):
        global sent
        start, first = time.monotonic(), sent
        for _ in range(count):
            payload[0] = float(sent)
            pub.publish(Float64MultiArray(data=payload))
            sent += 1
            delay = start + (sent - first) / 1000.0 - time.monotonic()
            if paced and delay > 0:
                time.sleep(delay)

    # 1 kHz for half the run, a burst on the test's word (the recorder is stopped then), the
    # rest at 1 kHz
    print('publishing', flush=True)
    send(int(duration_s * 500), True)
    print('paused', flush=True)
    sys.stdin.readline()
    send(int(sys.argv[4]), False)
    print('burst', flush=True)
    sys.stdin.readline()
    send(int(duration_s * 500), True)
    # The tail must arrive: a loss after the last sample taken is not numbered for the reader.
    acked = pub.wait_for_all_acked(Duration(seconds=10)) if reliable else True
    time.sleep(0.5)
    print('sent', sent, 'acked' if acked else 'NOT ACKED', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
""")


def bag_content(path):
    """Return the indices recorded on TOPIC, the loss records and the recorder's diagnostics."""
    indices, records, diagnostics = [], [], []
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as bag:
        for connection, _t, raw in bag.messages():
            msg = bag.deserialize(raw, connection.msgtype)
            if connection.topic == TOPIC:
                indices.append(int(msg.data[0]))
            elif connection.topic == topics.RECORDER_LOSSES:
                records.append(losses.parse_losses(msg.data))
            elif connection.topic == topics.DIAGNOSTICS:
                diagnostics += [{kv.key: kv.value for kv in status.values} | {
                    'level': int(status.level)}
                    for status in msg.status if status.name.startswith('mcap_recorder')]
    return indices, records, diagnostics


@pytest.mark.parametrize('reliability', ['reliable', 'best_effort'])
def test_a_starved_recorder_reports_exactly_what_it_missed(ros_env, tmp_path, reliability):
    env = procutil.with_repo_path(ros_env)
    path = tmp_path / 'starved.mcap'
    log_path = tmp_path / 'recorder.log'
    with open(log_path, 'w') as log:
        recorder = procutil.start_process(
            [sys.executable, '-m', 'ebac_ros.nodes.mcap_recorder', '--ros-args',
             '-p', f'path:={path}', '-p', f'topics:=[{TOPIC},{topics.DIAGNOSTICS}]',
             '-p', 'discovery_period_s:=0.1'], env, stdout=log, stderr=subprocess.STDOUT)
    script = tmp_path / 'publisher.py'
    script.write_text(PUBLISHER)
    publisher = procutil.start_process(
        [sys.executable, script, reliability, PUBLISH_S, TOPIC, BURST], env,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert publisher.stdout.readline().strip() == 'publishing'
        assert publisher.stdout.readline().strip() == 'paused'
        recorder.send_signal(signal.SIGSTOP)
        try:
            stopped = time.monotonic()
            publisher.stdin.write('burst\n')
            publisher.stdin.flush()
            assert publisher.stdout.readline().strip() == 'burst'
            time.sleep(max(0.0, STOP_S - (time.monotonic() - stopped)))
        finally:
            recorder.send_signal(signal.SIGCONT)
        publisher.stdin.write('go\n')
        publisher.stdin.flush()
        out, _ = publisher.communicate(timeout=60)
        assert publisher.returncode == 0, out
        words = out.split()
        assert words[0] == 'sent' and words[2] == 'acked', out
        sent = int(words[1])
        time.sleep(1.5)  # the recorder's diagnostics (1 s) see the final counts
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=30) == 0
    finally:
        procutil.stop_process(publisher)
        procutil.stop_process(recorder)
    log = log_path.read_text()
    assert 'Traceback' not in log, log
    indices, records, diagnostics = bag_content(path)
    # What the bag holds: a subsequence of what was sent, the first and the last included
    # (the losses the sequence numbers can count lie between them).
    assert indices == sorted(set(indices)), 'repeated or reordered messages'
    assert indices[0] == 0 and indices[-1] == sent - 1, (indices[:3], indices[-3:], sent)
    not_recorded = sent - len(indices)
    print(f'{reliability}: sent {sent}, recorded {len(indices)}, records {records[-1]}')
    assert not_recorded > 0, 'the stop lost nothing: the test proves nothing'
    final = records[-1]
    assert final.final and final.node == '/mcap_recorder'
    assert final.topics[TOPIC] == losses.TopicLosses(
        received=len(indices), missed=not_recorded, dds_lost=final.topics[TOPIC].dds_lost)
    # DDS's own count covers what the writer or the transport dropped, never more than that
    assert 0 <= final.topics[TOPIC].dds_lost <= not_recorded
    # /diagnostics: WARN with the same count, as recorded from the recorder itself
    last = diagnostics[-1]
    assert last['level'] == 1 and last[f'missed {TOPIC}'] == str(not_recorded), last
    assert f'missed {TOPIC}: {not_recorded}' in log
