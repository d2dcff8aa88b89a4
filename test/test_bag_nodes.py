"""
The recorder and player as real processes: clean stops by SIGINT/SIGTERM, recovery after SIGKILL.

A publisher process (a script written under tmp_path) sends N sensor_msgs/JointState on
/joint_states with the sequence number in header.stamp and the values, and N
Float64MultiArray on /effort_controller/commands, then waits until the recorder acknowledged
everything. The bag is then read by rosbags and by mcap_ros2 and compared with what was sent.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

from ebac_ros.bag import reader, schemas
from ebac_ros.bag.recover import recover
from ebac_ros.bag.writer import BagWriter, qos_profiles_yaml
from ebac_ros.wire import cdr_batch, losses, topics
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import breakup_chunk, StreamReader
from mcap_ros2.reader import read_ros2_messages
import numpy as np
import procutil
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
import yaml

pytestmark = pytest.mark.e2e

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TOPICS = ['/joint_states', '/effort_controller/commands']
N = 800
RATE_HZ = 400.0

PUBLISHER = textwrap.dedent("""
    import sys
    import time

    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    count, rate_hz = int(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = Node('bag_test_publisher')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    states = node.create_publisher(JointState, '/joint_states', qos)
    commands = node.create_publisher(Float64MultiArray, '/effort_controller/commands', qos)
    deadline = time.monotonic() + 60.0
    while states.get_subscription_count() < 1 or commands.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            print('no subscriber', flush=True)
            sys.exit(3)
        time.sleep(0.05)
    time.sleep(0.5)  # discovery settles in both directions
    start = time.monotonic()
    for i in range(count):
        msg = JointState()
        msg.header.stamp.sec = i
        msg.header.stamp.nanosec = 1000 * i
        msg.name = ['motor_joint', 'link_joint']
        msg.position = [0.001 * i, -0.002 * i]
        msg.velocity = [float(i), 2.0 * i]
        msg.effort = [0.5 * i, 0.0]
        states.publish(msg)
        commands.publish(Float64MultiArray(data=[float(i), -float(i)]))
        delay = start + (i + 1) / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    acked = (states.wait_for_all_acked(Duration(seconds=20))
             and commands.wait_for_all_acked(Duration(seconds=20)))
    print('published', count, 'acked' if acked else 'NOT ACKED', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(0 if acked else 4)
""")


def node_env(ros_env):
    return procutil.with_repo_path(ros_env)


def start_recorder(env, tmp_path, *params, name='recorder'):
    cmd = [sys.executable, '-m', 'ebac_ros.nodes.mcap_recorder', '--ros-args']
    for param in params:
        cmd += ['-p', param]
    log = open(tmp_path / f'{name}.log', 'w')
    proc = procutil.start_process(cmd, env, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    return proc, tmp_path / f'{name}.log'


def run_publisher(env, tmp_path, count=N, rate_hz=RATE_HZ):
    script = tmp_path / 'publisher.py'
    script.write_text(PUBLISHER)
    proc = procutil.start_process([sys.executable, str(script), str(count), str(rate_hz)], env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, out
        assert f'published {count} acked' in out
    finally:
        procutil.stop_process(proc)


def wait_for_counts(path, expected, timeout_s=30.0):
    """Poll the growing bag (complete chunks only) until every topic has its count."""
    deadline = time.monotonic() + timeout_s
    counts = {}
    while time.monotonic() < deadline:
        if Path(path).exists() and Path(path).stat().st_size > 8:
            counts = reader.message_counts(path)
            if all(counts.get(t, 0) >= n for t, n in expected.items()):
                return counts
        time.sleep(0.2)
    raise AssertionError(f'recorder wrote {counts}, expected {expected}')


def stop_with(proc, sig, timeout_s=20.0):
    os.kill(proc.pid, sig)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def assert_exact_content(path, count, started_ns, finished_ns):
    """
    Both readers see exactly ``count`` messages per topic, in order, with the sent values.

    Returns the number of the recorder's losses records in the bag.
    """
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as bag:
        got = {topic: [] for topic in TOPICS}
        records = []
        for connection, timestamp, raw in bag.messages():
            msg = bag.deserialize(raw, connection.msgtype)
            if connection.topic == topics.RECORDER_LOSSES:
                records.append(losses.parse_losses(msg.data))
            else:
                got[connection.topic].append((timestamp, msg))
    assert {t: len(v) for t, v in got.items()} == {t: count for t in TOPICS}
    # the recorder's last word on losses: nothing missed, every message taken
    assert records and records[-1].final and not any(r.final for r in records[:-1])
    assert records[-1].topics == {t: losses.TopicLosses(count, 0, 0) for t in TOPICS}
    for i, (_t, msg) in enumerate(got['/joint_states']):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (i, 1000 * i)
        assert list(msg.name) == ['motor_joint', 'link_joint']
        assert list(msg.position) == [0.001 * i, -0.002 * i]
        assert list(msg.velocity) == [float(i), 2.0 * i]
        assert list(msg.effort) == [0.5 * i, 0.0]
    for i, (_t, msg) in enumerate(got['/effort_controller/commands']):
        assert list(msg.data) == [float(i), -float(i)]
    for topic in TOPICS:
        times = [t for t, _m in got[topic]]
        assert times == sorted(times)
        assert started_ns <= times[0] and times[-1] <= finished_ns

    seen = dict.fromkeys(TOPICS, 0)
    for item in read_ros2_messages(str(path), topics=TOPICS):
        i = seen[item.channel.topic]
        if item.channel.topic == '/joint_states':
            assert item.ros_msg.header.stamp.sec == i
            assert list(item.ros_msg.position) == [0.001 * i, -0.002 * i]
        else:
            assert list(item.ros_msg.data) == [float(i), -float(i)]
        # publish time: the publisher's source timestamp, before the reception
        assert item.publish_time_ns <= item.log_time_ns
        seen[item.channel.topic] += 1
    assert seen == {t: count for t in TOPICS}

    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary.statistics.message_count == 2 * count + len(records)
    for channel in summary.channels.values():
        if channel.topic == topics.RECORDER_LOSSES:
            continue
        (profile,) = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert profile['reliability'] == 'reliable' and profile['durability'] == 'volatile'
        type_name = summary.schemas[channel.schema_id].name
        # the graph's hash (rclpy) equals the typestore's (rosbags)
        assert channel.metadata['topic_type_hash'] == schemas.type_hash(type_name)
    return len(records)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_recorder_stops_cleanly_and_records_everything(ros_env, tmp_path, sig):
    env = node_env(ros_env)
    directory_mode = sig == signal.SIGTERM
    if directory_mode:
        # a timestamped rosbag2 directory in output_dir
        params = [f'output_dir:={tmp_path / "bags"}', 'prefix:=run', 'rosbag2_directory:=true']
    else:
        params = [f'path:={tmp_path / "explicit.mcap"}']
    params += [f'topics:=[{",".join(TOPICS)}]', 'flush_period_s:=0.2',
               'chunk_size_bytes:=65536']
    started_ns = time.time_ns()
    recorder, log_path = start_recorder(env, tmp_path, *params)
    try:
        run_publisher(env, tmp_path)
        if directory_mode:
            (bag_dir,) = list((tmp_path / 'bags').iterdir())
            assert bag_dir.name.startswith('run_') and bag_dir.is_dir()
            path = bag_dir / f'{bag_dir.name}_0.mcap'
        else:
            path = tmp_path / 'explicit.mcap'
        wait_for_counts(path, {t: N for t in TOPICS})
        assert stop_with(recorder, sig) == 0
    finally:
        procutil.stop_process(recorder)
    finished_ns = time.time_ns()
    log = log_path.read_text()
    assert f'Recording to {bag_dir if directory_mode else path}' in log
    assert f'/joint_states: {N}' in log and f'/effort_controller/commands: {N}' in log
    assert reader.summary(path) is not None
    records = assert_exact_content(path, N, started_ns, finished_ns)
    if directory_mode:
        info = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())
        info = info['rosbag2_bagfile_information']
        assert info['version'] == 9 and info['message_count'] == 2 * N + records
        with AnyReader([bag_dir], default_typestore=TYPESTORE) as bag:
            assert bag.message_count == 2 * N + records


def complete_chunk_messages(path):
    """Read a killed bag with the mcap library, stopping at the cut: the complete chunks."""
    channels, messages, chunks = {}, [], 0
    with open(path, 'rb') as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    records = breakup_chunk(record, validate_crc=True)
                    chunks += 1
                    for inner in records:
                        if isinstance(inner, Channel):
                            channels[inner.id] = inner.topic
                        elif isinstance(inner, Message):
                            messages.append((channels[inner.channel_id], inner.log_time,
                                             bytes(inner.data)))
        except Exception:  # noqa: B902 - the cut-off record ends the readable part
            pass
    return chunks, messages


def _publish_then_kill(env, tmp_path, recorder):
    """Run the publisher, let the recorder take what came, then SIGKILL it."""
    try:
        run_publisher(env, tmp_path)
        time.sleep(1.5)  # the executor drains what DDS acknowledged
        os.kill(recorder.pid, signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        procutil.stop_process(recorder)


def test_recorder_after_sigkill_keeps_every_finished_chunk(ros_env, tmp_path):
    env = node_env(ros_env)
    path = tmp_path / 'killed.mcap'
    recorder, _log = start_recorder(
        env, tmp_path, f'path:={path}', f'topics:=[{",".join(TOPICS)}]',
        'chunk_size_bytes:=4096', 'flush_period_s:=0.0', 'compression:=lz4')
    _publish_then_kill(env, tmp_path, recorder)
    assert reader.summary(path) is None  # no summary: the process died
    chunks, truth = complete_chunk_messages(path)
    assert chunks >= 10
    recovered_path = tmp_path / 'recovered.mcap'
    count = recover(path, recovered_path)
    assert count == len(truth)
    with open(recovered_path, 'rb') as stream:
        recovered = [(channel.topic, message.log_time, bytes(message.data))
                     for _s, channel, message in make_reader(stream).iter_messages(
                         log_time_order=False)]
    assert recovered == truth
    # what survived is an unbroken prefix of what was sent, missing at most the open chunk
    with AnyReader([recovered_path], default_typestore=TYPESTORE) as bag:
        stamps = [bag.deserialize(raw, c.msgtype).header.stamp.sec
                  for c, _t, raw in bag.messages() if c.topic == '/joint_states']
    assert stamps == list(range(len(stamps)))
    assert N - 60 <= len(stamps) <= N
    commands = reader.read_raw(recovered_path)['/effort_controller/commands']
    values = cdr_batch.decode_float64_multiarray(commands.data)
    np.testing.assert_array_equal(values[:, 0], np.arange(len(values)))


def test_recorder_rejects_an_unknown_compression(ros_env, tmp_path):
    proc, log_path = start_recorder(
        node_env(ros_env), tmp_path, f'path:={tmp_path / "x.mcap"}', 'compression:=gzip')
    try:
        assert proc.wait(timeout=30) == 2
    finally:
        procutil.stop_process(proc)
    assert 'compression' in log_path.read_text()
    assert not (tmp_path / 'x.mcap').exists()


@pytest.mark.parametrize('value, why', [
    ("'4096'", 'cpus: CPU 4096 is not one this process may run on'),
    ('1', 'cpus: a CPU list is a string: quote it')])
def test_recorder_rejects_a_cpu_list_it_cannot_use(ros_env, tmp_path, value, why):
    proc, log_path = start_recorder(
        node_env(ros_env), tmp_path, f'path:={tmp_path / "x.mcap"}', f'cpus:={value}')
    try:
        assert proc.wait(timeout=30) == 2
    finally:
        procutil.stop_process(proc)
    assert why in log_path.read_text()
    assert not (tmp_path / 'x.mcap').exists()


def _player_source(path, count, step_ns, base_ns=1_000_000_000_000):
    writer = BagWriter(path)
    qos = qos_profiles_yaml([{
        'history': 'keep_last', 'depth': 1000, 'reliability': 'reliable',
        'durability': 'volatile', 'deadline': 0, 'lifespan': 0, 'liveliness': 'automatic',
        'liveliness_lease_duration': 0, 'avoid_ros_namespace_conventions': False}])
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', qos)
    writer.add_topic('/effort_controller/commands', 'std_msgs/msg/Float64MultiArray', qos)
    ts = TYPESTORE.types
    for i in range(count):
        state = ts['sensor_msgs/msg/JointState'](
            header=ts['std_msgs/msg/Header'](
                stamp=ts['builtin_interfaces/msg/Time'](sec=i, nanosec=0), frame_id=''),
            name=['motor_joint', 'link_joint'], position=np.array([float(i), 1.0]),
            velocity=np.array([0.0, 0.0]), effort=np.array([0.0, 0.0]))
        command = ts['std_msgs/msg/Float64MultiArray'](
            layout=ts['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
            data=np.array([float(i)]))
        t = base_ns + i * step_ns
        writer.write('/joint_states',
                     bytes(TYPESTORE.serialize_cdr(state, 'sensor_msgs/msg/JointState')), t)
        writer.write('/effort_controller/commands', bytes(
            TYPESTORE.serialize_cdr(command, 'std_msgs/msg/Float64MultiArray')), t + 1000)
    writer.close()
    return path


def _play_and_record(env, tmp_path, source, target, args, count):
    recorder, _log = start_recorder(
        env, tmp_path, f'path:={target}', 'topics:=[/joint_states,'
        '/effort_controller/commands,/clock]', 'flush_period_s:=0.2')
    player = None
    try:
        player = procutil.start_process(
            [sys.executable, '-m', 'ebac_ros.nodes.mcap_player', str(source), *args,
             '--start-delay', '0.5', '--wait-for-subscribers', '30'],
            env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        out, _ = player.communicate(timeout=90)
        assert player.returncode == 0, out
        assert f'Played {2 * count} messages' in out
        wait_for_counts(target, {'/joint_states': count, '/effort_controller/commands': count,
                                 '/clock': 1})
        assert stop_with(recorder, signal.SIGINT) == 0
    finally:
        if player is not None:
            procutil.stop_process(player)
        procutil.stop_process(recorder)


def test_player_republishes_the_recorded_bytes_with_clock(ros_env, tmp_path):
    env = node_env(ros_env)
    count, step_ns, base_ns = 200, 5_000_000, 1_000_000_000_000
    source = _player_source(tmp_path / 'source.mcap', count, step_ns, base_ns)
    target = tmp_path / 'replayed.mcap'
    _play_and_record(env, tmp_path, source, target, ['--rate', '4', '--clock', '200'], count)
    original = reader.read_raw(source)
    replayed = reader.read_raw(target)
    for topic in TOPICS:
        assert replayed[topic].data == original[topic].data  # byte for byte
    clock_ns = [m.ros_msg.clock.sec * 10 ** 9 + m.ros_msg.clock.nanosec
                for m in read_ros2_messages(str(target), topics=['/clock'])]
    # /clock at 200 Hz of playback: bag time advancing 4 x 5 ms per tick, from the first
    # message's log time, within the bag (a loaded machine may skip no tick, only delay one)
    assert clock_ns[0] == base_ns
    steps = np.diff(clock_ns)
    assert np.all(steps == 20_000_000)
    assert base_ns + (count - 1) * step_ns - 20_000_000 < clock_ns[-1] <= \
        base_ns + (count - 1) * step_ns
    # recorded duration ~ 1/4 of the bag's (loose bounds: the machine may be busy)
    span = replayed['/joint_states'].log_time_ns[-1] - replayed['/joint_states'].log_time_ns[0]
    bag_span = (count - 1) * step_ns
    assert bag_span / 8 < span < bag_span / 2


def test_player_with_clock_keeps_the_recorded_rate_at_1khz(ros_env, tmp_path):
    env = node_env(ros_env)
    count, step_ns = 2000, 1_000_000  # 2 topics at 1 kHz for 2 s
    source = _player_source(tmp_path / 'fast.mcap', count, step_ns)
    target = tmp_path / 'fast_replayed.mcap'
    _play_and_record(env, tmp_path, source, target, ['--clock'], count)
    replayed = reader.read_raw(target)
    span = replayed['/joint_states'].log_time_ns[-1] - replayed['/joint_states'].log_time_ns[0]
    # the recorded 1.999 s, not stretched by a /clock message per bag message
    assert 0.9 * 1.999e9 < span < 1.15 * 1.999e9, span * 1e-9
    assert 150 <= len(replayed['/clock'].data) <= 201


def test_recorder_killed_in_directory_mode_recovers_to_a_valid_directory(ros_env, tmp_path):
    env = node_env(ros_env)
    recorder, _log = start_recorder(
        env, tmp_path, f'output_dir:={tmp_path / "bags"}', 'prefix:=run',
        'rosbag2_directory:=true', f'topics:=[{",".join(TOPICS)}]', 'chunk_size_bytes:=4096',
        'flush_period_s:=0.0')
    _publish_then_kill(env, tmp_path, recorder)
    (bag_dir,) = list((tmp_path / 'bags').iterdir())
    _chunks, truth = complete_chunk_messages(bag_dir / f'{bag_dir.name}_0.mcap')
    recovered = tmp_path / 'recovered'
    recover(bag_dir, recovered)
    info = yaml.safe_load((recovered / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['message_count'] == len(truth) > 0
    with AnyReader([recovered], default_typestore=TYPESTORE) as bag:
        stamps = [bag.deserialize(raw, c.msgtype).header.stamp.sec
                  for c, _t, raw in bag.messages() if c.topic == '/joint_states']
    assert stamps == list(range(len(stamps))) and N - 60 <= len(stamps) <= N
