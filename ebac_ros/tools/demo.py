"""
``ebac_demo``: the paper's experiment on the live ROS 2 nodes, with the reproduction table.

It runs the launch file's session (:func:`~ebac_ros.session.plan_session`, lockstep, 1 s or
``--duration``) on a free ROS_DOMAIN_ID, collects what the nodes publish, lets the monitor and
the recorder end once drained, stops the rest by pid and prints ``ebac_reproduce --mode
sampled``'s table from the data; exit 1 when the bag holds less than the run produced.
``--params-file`` loads a file after the preset (e.g. ``ebac_tune --out``'s gains).

Examples
--------
ebac_demo --preset paper
ebac_demo --preset physical --params-file tuned_physical.yaml --duration 3 --json

"""

import argparse
import importlib.util
import math
import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from ebac_ros.nodes.start import signals_blocked
from ebac_ros.wire import topics

DURATION_S = 1.0
POLE_TIMES_S = (0.0, 0.5)
RUN_TIMEOUT_S = 120.0
LAST_MESSAGES_S = 15.0
#: Wall time the monitor and then the recorder may each take, after the loop has ended, to
#: drain and end by themselves (their ``end_with_run``) before they are stopped.
DRAIN_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
DOMAIN_PROBE_S = 1.0


def _log(message: str) -> None:
    print(f'ebac_demo: {message}', file=sys.stderr, flush=True)


class Collector:
    """
    An in-process node that keeps the raw messages the demo's nodes publish.

    Raw subscriptions: a message costs a copy, not a deserialization, so the collector keeps up
    with the lockstep loop; the messages are decoded once the run is over.
    """

    TOPICS = {
        'state': topics.CONTROLLER_STATE,
        'joint': topics.JOINT_STATES,
        'poles': topics.POLES,
        'dominant': topics.DOMINANT,
    }

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        from ebac_ros.nodes.executor import make_executor
        from ebac_ros.nodes.qos import DATA_QOS

        self._rclpy = rclpy
        self.context = rclpy.Context()
        # Ctrl-C stays a KeyboardInterrupt here, so the demo's finally block stops the nodes.
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('ebac_demo_collector', context=self.context)
        self.raw: Dict[str, List[bytes]] = {key: [] for key in self.TOPICS}
        self._subs: List[Any] = []
        # Subscribed once each topic's publisher is in this node's graph (subscribe_new), so
        # the reader matches the writer when it is created: see DpmMonitor's input.
        self._pending = dict(self.TOPICS)
        self._make_sub = lambda key, topic: self.node.create_subscription(
            JointState, topic, self.raw[key].append, DATA_QOS, raw=True)
        # What the nodes say they produced (their last /diagnostics): the bag must hold it.
        from diagnostic_msgs.msg import DiagnosticArray
        self.recorder_counts: Dict[str, int] = {}
        self.produced: Dict[str, Dict[str, str]] = {}
        self._subs.append(self.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, 100))
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            node = status.name.split(':', 1)[0]
            if node in ('joint_sim', 'dpm_monitor', 'ebac_controller'):
                self.produced[node] = {kv.key: kv.value for kv in status.values}
            if 'mcap_recorder' not in status.name:
                continue
            for kv in status.values:
                if kv.key.startswith('count '):
                    self.recorder_counts[kv.key[len('count '):]] = int(kv.value)

    def subscribe_new(self) -> None:
        """Subscribe to each collected topic that has a publisher now."""
        for key, topic in list(self._pending.items()):
            if self.node.count_publishers(topic) > 0:
                self._subs.append(self._make_sub(key, topic))
                del self._pending[key]

    def subscriptions_on(self, topics: Sequence[str]) -> List[Any]:
        """Return the collector's subscriptions on ``topics``."""
        return [sub for sub in self._subs if sub.topic_name in topics]

    def foreign_nodes(self) -> List[str]:
        """Return the other nodes (and the topics of the package) visible on this domain."""
        names = self.node.get_node_names_and_namespaces()
        found = [f'{ns.rstrip("/")}/{name}' for name, ns in names
                 if name != self.node.get_name()]
        ours = set(self.TOPICS.values()) | {topics.COMMANDS, topics.CLOCK}
        for topic, _ in self.node.get_topic_names_and_types():
            if topic in ours and (self.node.count_publishers(topic) > 0
                                  or topic == topics.JOINT_STATES
                                  and self.node.count_subscribers(topic)
                                  > len(self.subscriptions_on((topic,)))):
                found.append(topic)
        return sorted(found)

    def spin_for(self, wall_s: float) -> None:
        """Process messages for ``wall_s`` seconds (and subscribe to what has appeared)."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            if self._pending:
                self.subscribe_new()
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def open_collector(domain_id: Optional[int]) -> Tuple[Collector, int]:
    """Return a collector on ``domain_id``, or on a domain where no other node is visible."""
    if domain_id is not None:
        return Collector(domain_id), domain_id
    candidates = list(range(1, 102))
    random.shuffle(candidates)
    for candidate in candidates[:20]:
        collector = Collector(candidate)
        collector.spin_for(DOMAIN_PROBE_S)
        others = collector.foreign_nodes()
        if not others:
            return collector, candidate
        _log(f'ROS_DOMAIN_ID {candidate} is in use ({", ".join(others[:3])}); trying another')
        collector.close()
    raise RuntimeError('no free ROS_DOMAIN_ID found in 20 tries; pass --domain-id')


def child_env(domain_id: int) -> Dict[str, str]:
    """Return the environment of the node processes."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONUNBUFFERED'] = '1'
    # The children import this very package, wherever it was imported from.
    package_root = str(Path(__file__).resolve().parent.parent.parent)
    env['PYTHONPATH'] = os.pathsep.join(
        [package_root] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    return env


def stop_process(proc: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> Optional[int]:
    """Stop ``proc`` by pid: SIGINT, then SIGTERM, then SIGKILL to its process group."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        if proc.poll() is not None:
            break
        try:
            proc.send_signal(sig)
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            break
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        proc.wait(timeout=timeout_s)
    return proc.returncode


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


def wait_drained(collector: Collector, procs: Dict[str, subprocess.Popen],
                 timeout_s: float = DRAIN_TIMEOUT_S) -> List[str]:
    """
    Wait for the monitor, then the recorder, to end by themselves after the loop ended.

    They end once drained (``end_with_run``: the monitor when it has answered every record,
    the recorder when the monitor's last reports are written); the demo signals neither while
    it holds data. Returns the problems: a node that did not end within ``timeout_s`` (it is
    then stopped, and what it held is lost) or ended with an error.
    """
    from ebac_ros.session import DRAIN_ORDER

    problems = []
    for name in DRAIN_ORDER:
        proc = procs.get(name)
        if proc is None:
            continue
        end = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < end:
            collector.spin_for(0.05)
        if proc.poll() is None:
            problems.append(f'{name} did not end by itself within {timeout_s:g} s of the run '
                            'ending (not drained): stopped, the bag may be incomplete')
            stop_process(proc)
        elif proc.returncode != 0:
            problems.append(f'{name} exited with code {proc.returncode}')
    collector.spin_for(0.1)
    return problems


def produced_counts(collector: Collector, samples: int) -> Dict[str, int]:
    """
    Return {topic: messages the run produced}, from the nodes' own last counts.

    joint_sim's ``samples`` (its last /diagnostics, sent at the run's end), the controller
    states the demo received (one per sample in lockstep, at least ``samples``), and the
    monitor's ``published`` reports (its last /diagnostics, sent when it ended), else the
    reports the demo received.
    """
    def count(node: str, key: str, fallback: int) -> int:
        try:
            return max(int(collector.produced.get(node, {})[key]), fallback)
        except (KeyError, ValueError):
            return fallback

    states = len({_stamp_ns(d) for d in collector.raw['state']})
    poles = len(collector.raw['poles'])
    return {topics.JOINT_STATES: count('joint_sim', 'samples', samples),
            topics.CONTROLLER_STATE: max(states, samples),
            topics.POLES: count('dpm_monitor', 'published', poles),
            topics.DOMINANT: count('dpm_monitor', 'published', len(collector.raw['dominant']))}


def bag_shortfalls(bag_path: Path, produced: Dict[str, int]) -> List[str]:
    """Return one line per topic of which the bag holds fewer messages than ``produced``."""
    from ebac_ros.bag import message_counts

    try:
        counts = message_counts(bag_path)
    except (OSError, ValueError) as err:
        return [f'the bag {bag_path} cannot be read: {err}']
    return [f'the bag holds {counts.get(topic, 0)} of the {n} messages on {topic} the run '
            'produced' for topic, n in produced.items() if counts.get(topic, 0) < n]


def _complete(collector: Collector, samples: int) -> bool:
    # The monitor runs at idle priority: its last reports may come well after the loop ends.
    last_pole_s = max(POLE_TIMES_S)
    return len(collector.raw['state']) >= samples and any(
        _stamp_ns(d) >= int(round(last_pole_s * 1e9)) for d in collector.raw['dominant'])


def _stamp_ns(data: bytes) -> int:
    from ebac_ros.nodes import conversions as conv
    return conv.cdr_stamp_ns(data)


def decode(collector: Collector):
    """Return the collected messages decoded, each list sorted by stamp."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from ebac_ros.nodes import conversions as conv

    decoded = {}
    for key, items in collector.raw.items():
        msgs = [deserialize_message(data, JointState) for data in items]
        decoded[key] = sorted(msgs, key=lambda m: conv.stamp_to_ns(m.header.stamp))
    return decoded


def result_from_messages(preset: str, decoded, expected_samples: int):
    """Return the ReproductionResult of the published data and a list of problems found."""
    import numpy as np

    from ebac_ros.nodes import conversions as conv
    from ebac_ros.tools.report import build_result

    problems = []
    by_stamp = {}
    for msg in decoded['state']:
        by_stamp[conv.stamp_to_ns(msg.header.stamp)] = conv.state_msg_to_control_output(msg)
    stamps = np.array(sorted(by_stamp), dtype=np.int64)
    if len(stamps) != expected_samples:
        problems.append(f'{len(stamps)} controller states received, {expected_samples} expected')
    if len(stamps) < 3:
        raise RuntimeError(f'only {len(stamps)} controller states received: nothing to analyze')
    t = stamps * 1e-9
    y = np.array([float(by_stamp[s].y) for s in stamps])

    poles = {conv.stamp_to_ns(m.header.stamp): m for m in decoded['poles']}
    dominant = {conv.stamp_to_ns(m.header.stamp): m for m in decoded['dominant']}
    common = sorted(set(poles) & set(dominant))
    if not common:
        raise RuntimeError('the monitor published no poles')
    reports = []
    for time_s in POLE_TIMES_S:
        want_ns = int(round(time_s * conv.NS_PER_S))
        stamp_ns = min(common, key=lambda s: abs(s - want_ns))
        if stamp_ns != want_ns:
            problems.append(f'no poles at t = {time_s:g} s; using t = {stamp_ns * 1e-9:g} s')
        reports.append(conv.msgs_to_pole_report(poles[stamp_ns], dominant[stamp_ns]))
    return build_result('sampled', preset, t, y, reports[0], reports[1]), problems


def run_demo(args: argparse.Namespace) -> int:
    """Run the nodes, collect, stop everything, print; return the exit code."""
    from ebac_ros.preset import load_preset, preset_file
    from ebac_ros.session import add_listener, overrides_yaml, plan_session, ros_args
    from ebac_ros.tools.report import format_table

    params_file = preset_file(args.preset).resolve()
    values = load_preset(str(params_file))
    period_s = float(values['joint_sim']['period_s'])
    duration_s = args.duration
    samples = int(round(duration_s / period_s)) + 1
    record = (not args.no_record
              and importlib.util.find_spec('ebac_ros.nodes.mcap_recorder') is not None)
    temp_out = args.out is None
    out_dir = Path(tempfile.mkdtemp(prefix='ebac_demo_')) if temp_out else Path(args.out)
    if record and temp_out:
        out_dir = Path('ebac_demo_output')
    log_dir = out_dir / 'logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    bag_path = None
    if record:
        bag_path = (out_dir / 'bags' / f'ebac_demo_{time.strftime("%Y%m%d_%H%M%S")}.mcap'
                    ).resolve()
        bag_path.parent.mkdir(parents=True, exist_ok=True)

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    collector, domain_id = open_collector(args.domain_id)
    env = child_env(domain_id)
    extra = f', then {args.params_file}' if args.params_file else ''
    _log(f'preset {args.preset} ({params_file}{extra}), ROS_DOMAIN_ID {domain_id}, node logs '
         f'in {log_dir}')

    # The launch file's plan, lockstep for duration_s; joint_sim also waits for this collector.
    plan = plan_session(preset=str(params_file), mode='lockstep', duration_s=duration_s,
                        record=record, loop=args.loop,
                        params_file=str(Path(args.params_file).resolve())
                        if args.params_file else '')
    add_listener(plan, tuple(Collector.TOPICS.values()))
    if record:
        plan.node('mcap_recorder')['path'] = str(bag_path)
    procs: Dict[str, subprocess.Popen] = {}
    logs = {}
    ok = True
    loop_name = next(p.name for p in plan.nodes if 'joint_sim' in p.nodes)
    try:
        _log('starting: ' + ', '.join(
            f'{p.name} ({", ".join(p.nodes)})' if len(p.nodes) > 1 else p.name
            for p in plan.nodes))
        run_timeout_s = RUN_TIMEOUT_S * max(1.0, duration_s / DURATION_S)
        deadline = time.monotonic() + run_timeout_s
        for node_plan in plan.nodes:
            name = node_plan.name
            overrides = log_dir / f'{name}_params.yaml'
            overrides.write_text(overrides_yaml(node_plan))
            logs[name] = open(log_dir / f'{name}.log', 'w')
            # Started with SIGINT/SIGTERM blocked until the node's handlers are in place, so a
            # Ctrl-C at any moment of its start-up ends it quietly (nodes/start.py).
            with signals_blocked():
                procs[name] = subprocess.Popen(
                    [sys.executable, '-m', f'ebac_ros.nodes.{name}'] + ros_args(
                        node_plan, plan.params_files, overrides),
                    env=env, stdin=subprocess.DEVNULL, stdout=logs[name],
                    stderr=subprocess.STDOUT, start_new_session=True)
        sim = procs[loop_name]
        announced = False
        while sim.poll() is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f'joint_sim did not finish within {run_timeout_s:g} s')
            for name, proc in procs.items():
                if proc.poll() is not None and name != loop_name:
                    raise RuntimeError(f'{name} exited with code {proc.returncode}:\n'
                                       f'{_tail(log_dir / f"{name}.log")}')
            collector.spin_for(0.05)
            if not announced and collector.raw['state']:
                announced = True
                _log(f'running {samples - 1} samples ({duration_s:g} s of sim time, lockstep '
                     f'at {1.0 / period_s:g} Hz)')
        if sim.returncode != 0:
            raise RuntimeError(f'{loop_name} exited with code {sim.returncode}:\n'
                               f'{_tail(log_dir / f"{loop_name}.log")}')
        _log('joint_sim finished; collecting the last messages (so far: '
             + ', '.join(f'{len(v)} {k}' for k, v in collector.raw.items()) + ')')
        end = time.monotonic() + LAST_MESSAGES_S
        while time.monotonic() < end and not _complete(collector, samples):
            collector.spin_for(0.05)
        collector.spin_for(0.2)
        # a long run leaves the low-priority monitor more records to answer after the loop
        drain_problems = wait_drained(collector, procs, DRAIN_TIMEOUT_S + 2.0 * duration_s)
    except BaseException:
        ok = False
        raise
    finally:
        _log('stopping the nodes still running')
        for name in reversed(list(procs)):
            code = stop_process(procs[name])
            if code not in (0, None, -signal.SIGINT) and name != loop_name and ok:
                _log(f'{name} exited with code {code}')
        for stream in logs.values():
            stream.close()
        decoded = decode(collector)
        collector.close()
        if (temp_out and not record and ok and len(decoded['state']) == samples
                and decoded['poles']):
            # only the node logs of a run without a bag are temporary; a bag is never deleted
            shutil.rmtree(out_dir, ignore_errors=True)

    try:
        result, problems = result_from_messages(args.preset, decoded, samples)
    except RuntimeError as err:
        monitor_log = log_dir / 'dpm_monitor.log'
        raise RuntimeError(f'{err}; the monitor log ({monitor_log}) ends:\n'
                           f'{_tail(monitor_log)}') from err
    produced = produced_counts(collector, samples)
    incomplete = list(drain_problems)
    if bag_path is not None:
        incomplete += bag_shortfalls(bag_path, produced)
    for problem in problems:
        _log(f'warning: {problem}')
    for problem in incomplete:
        _log(f'incomplete: {problem}')
    if args.json:
        print(result.to_json())
    else:
        gains = f' with {Path(args.params_file).name}' if args.params_file else ''
        print(format_table(result, f'E-BAC on the live ROS 2 nodes: preset {args.preset}'
                                   f'{gains}, lockstep at {1.0 / period_s:g} Hz, '
                                   f'{len(decoded["state"])} samples'))
    if bag_path is not None:
        if args.json:
            _log(f'bag: {bag_path}')
        else:
            print(f'\nbag: {bag_path}')
    return 1 if problems or incomplete else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ebac_demo``."""
    parser = argparse.ArgumentParser(prog='ebac_demo', description=__doc__.strip().splitlines()[0])
    parser.add_argument('--preset', default='paper', help='preset name or YAML file')
    parser.add_argument('--params-file', default=None,
                        help='params file loaded after the preset (e.g. ebac_tune --out)')
    parser.add_argument('--duration', type=float, default=DURATION_S,
                        help=f'sim time to run (s, default {DURATION_S:g})')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--no-record', action='store_true', help='do not record an MCAP bag')
    parser.add_argument('--out', default=None,
                        help='folder for bags/ and logs/ (default ./ebac_demo_output when '
                             'recording, else a temporary folder)')
    parser.add_argument('--loop', default='composed', choices=('composed', 'separate'),
                        help='joint_sim and ebac_controller in one process (ebac_loop, the '
                             "launch file's default) or a process each")
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID to use (default: a free one)')
    args = parser.parse_args(argv)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        parser.error('--domain-id must be in 0..232')
    if not max(POLE_TIMES_S) <= args.duration < math.inf:
        parser.error(f'--duration must be finite and >= {max(POLE_TIMES_S):g} s (the table '
                     f'has the poles at t = {max(POLE_TIMES_S):g} s)')
    from ebac_ros.core.errors import EbacError
    try:
        return run_demo(args)
    except KeyboardInterrupt:
        _log('interrupted; every node was stopped')
        return 130
    except (EbacError, RuntimeError, TimeoutError, OSError) as err:
        _log(f'error: {err}')
        return 1


if __name__ == '__main__':
    sys.exit(main())
