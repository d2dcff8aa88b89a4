"""
Benchmark the live loop: lockstep rate against a bare rclpy ping-pong, and 1 kHz real time.

Baseline (the middleware's round-trip limit, measured in the same run): two processes, one
publishes a ``Float64MultiArray`` and waits for the other to echo it back, with the package's
data QoS (reliable, volatile, keep_last 1000); with the default executor and with
``rclpy.experimental.EventsExecutor`` on both sides. Each lockstep sample is such a round trip
(joint state out, command back) plus the nodes' work, so

    ratio = lockstep samples/s (joint_sim + ebac_controller + dpm_monitor) / best ping-pong rt/s

is the share of the middleware limit the loop reaches (target >= 0.7). The loop's nodes move
serialized bytes (raw subscriptions, ``publish(bytes)``); for reference the run also measures a
ping-pong that does the same, and prints the loop's ratio to it.

Real time: joint_sim at 1 kHz on its deadline loop with the controller and the monitor for
``--realtime-s`` seconds (no observer process: joint_sim measures). Reported: samples per wall
second, the share of samples whose command reached joint_sim before its next sample (commands
matched to samples by order; a sample the joint skipped because it woke more than a period
late counts as late too; target >= 99.9 %), p50/p99/max of the state-to-command round trip
(joint state published -> its command received, in joint_sim), and each node's CPU share
(psutil, by pid). In the same run, the baseline for that share: the two-process ping-pong
paced at 1 kHz on the same kind of deadline loop, moving bytes, and the share of its pings
answered before the next one: what the middleware and this machine allow any loop. Below that,
the machine's own ceiling: a bare 1 kHz deadline loop in one process, no ROS, nothing but
``time.sleep`` to the next deadline, and the share of its ticks that wake less than a period
late. A loop whose timer wakes a period late cannot have its command back before the next
sample, so no ROS loop can beat that share here.

``--composed``: the launch file's sessions (composed and separate loops with the monitor and
the recorder) against the two ping-pongs, and the composed loop alone (no monitor, no
recorder): the loop's own ceiling, so that what the readers cost it shows in the same run. Its
cost per sample: the CPU of every process of the session (psutil, from the first sample to the
loop's end; a reader's drain after it is not counted) per sample, against the raw two-process
ping-pong's CPU per round trip, both processes together (target: at most 1.5x, issue 18).

Load on this machine moves every number: compare only within one run. Every process is started
in its own session and stopped by pid (SIGINT, SIGTERM, SIGKILL) in a finally block.

``--joints 1 2 4 8``: the composed loop (with the monitor and the recorder) driving that many
simulated joints, one E-BAC per joint in the one controller node: per joint count, the loop
thread's CPU time per sample in lockstep and in real time, and the share of 1 kHz real-time
samples whose command was not applied in time against the late wake-ups of the bare deadline
loop, run just before each real-time session (target: at most 2x the bare loop's share, all
bare runs pooled); a table, and a plot with ``--figure``.

Usage::

    python benchmarks/bench_loop.py [--samples 6001] [--pings 3000] [--reps 5] [--realtime-s 10]
    python benchmarks/bench_loop.py --composed [--reps 3] [--session-s 6] [--realtime-s 60]
    python benchmarks/bench_loop.py --joints 1 2 4 8 [--session-s 6] [--realtime-s 10]
        [--loop-priority 0] [--figure docs/loop_joints.png]
"""

import argparse
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

PRESET = REPO / 'config' / 'paper.yaml'
DONE_RE = re.compile(r'done: (\d+) samples in ([0-9.]+) s.*?(\d+) missed.*?(\d+) skipped')
ROUND_TRIP_RE = re.compile(r'round trip p50 ([0-9.]+) ms, p99 ([0-9.]+) ms, max ([0-9.]+) ms')


# -- processes ----------------------------------------------------------------------------------

def start(cmd, env, **kwargs):
    """Start ``cmd`` in its own session (so it can be stopped with its children)."""
    kwargs.setdefault('stdin', subprocess.DEVNULL)
    return subprocess.Popen([str(c) for c in cmd], env=env, start_new_session=True, **kwargs)


def stop(proc, timeout_s=5.0):
    """Stop ``proc`` by pid (the demo's SIGINT, SIGTERM, SIGKILL sequence); None is a no-op."""
    from ebac_ros.tools.demo import stop_process
    return None if proc is None else stop_process(proc, timeout_s)


def ros_env(executor=None):
    """Return an environment with its own domain id, localhost discovery and logs in tmp."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(1 + (os.getpid() * 13 + int(time.time() * 1000)) % 100)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_LOG_DIR', str(Path(tempfile.gettempdir()) / 'ebac_bench_log'))
    env['PYTHONPATH'] = os.pathsep.join(
        [str(REPO)] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    env['PYTHONUNBUFFERED'] = '1'
    if executor:
        env['EBAC_ROS_EXECUTOR'] = executor
    return env


def node_cmd(name, *params):
    """Return the command line of one package node with the paper preset."""
    cmd = [sys.executable, '-m', f'ebac_ros.nodes.{name}', '--ros-args', '--params-file',
           PRESET]
    for param in params:
        cmd += ['-p', param]
    return cmd


# -- baseline: bare ping-pong -------------------------------------------------------------------

def role_main(role, executor_kind, count, raw=False, pace_s=0.0):
    """
    Run one side of the ping-pong (a child process of this script).

    ``raw``: publish bytes and subscribe with ``raw=True`` (as the package's loop does).
    ``pace_s`` > 0: the ping side sends one ping per period on its own deadline loop (as
    joint_sim does in real time) and counts the pings not answered before the next one.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray

    from ebac_ros.nodes.executor import make_executor
    from ebac_ros.nodes.qos import COMMAND_QOS, DATA_QOS

    rclpy.init()
    node = rclpy.create_node(f'bench_{role}')
    executor = make_executor(node.context, executor_kind)
    executor.add_node(node)
    if role == 'inproc':
        # Both sides in this process, on this executor: the composed loop's hand-over.
        echo = rclpy.create_node('bench_pong')
        echo_pub = echo.create_publisher(Float64MultiArray, 'bench_pong', COMMAND_QOS)
        echo.create_subscription(Float64MultiArray, 'bench_ping', echo_pub.publish, DATA_QOS,
                                 raw=raw)
        executor.add_node(echo)
    try:
        if role == 'pong':
            pub = node.create_publisher(Float64MultiArray, 'bench_pong', COMMAND_QOS)
            node.create_subscription(Float64MultiArray, 'bench_ping', pub.publish, DATA_QOS,
                                     raw=raw)
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
            return
        pub = node.create_publisher(Float64MultiArray, 'bench_ping', DATA_QOS)
        answers = [0]

        def on_pong(msg):
            answers[0] += 1

        sub = node.create_subscription(Float64MultiArray, 'bench_pong', on_pong, COMMAND_QOS,
                                       raw=raw)
        while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        msg = Float64MultiArray(data=[0.0])
        if raw:
            from rclpy.serialization import serialize_message
            msg = serialize_message(msg)
        if pace_s > 0.0:
            print(json.dumps(_paced_pings(executor, pub, msg, answers, count, pace_s)),
                  flush=True)
            return
        latencies = []
        print(json.dumps({'started': True}), flush=True)   # the parent reads the pong's CPU
        cpu_started = time.process_time()
        started = time.perf_counter()
        for i in range(count):
            sent = time.perf_counter()
            before = answers[0]
            if not raw:
                msg.data = [float(i)]
            pub.publish(msg)
            while answers[0] == before:
                executor.spin_once(timeout_sec=1.0)
            latencies.append(time.perf_counter() - sent)
        elapsed = time.perf_counter() - started
        cpu_s = time.process_time() - cpu_started
        latencies.sort()
        print(json.dumps({'rate_hz': count / elapsed, 'cpu_s': cpu_s,
                          'p50_ms': 1e3 * latencies[len(latencies) // 2],
                          'p99_ms': 1e3 * latencies[int(0.99 * (len(latencies) - 1))]}),
              flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _paced_pings(executor, pub, msg, answers, count, pace_s):
    """
    Send ``count`` pings on a deadline loop; return the on-time share and latencies.

    Answers are matched to pings by order, as joint_sim matches commands to samples: the k-th
    answer belongs to the k-th ping, so a late answer is never taken for the next ping's.
    """
    import numpy as np
    sent_s = []
    latencies = []
    missed = 0
    base = answers[0]
    matched = 0
    next_s = time.monotonic()
    for i in range(count + 1):
        while True:
            now_s = time.monotonic()
            while matched < min(answers[0] - base, len(sent_s)):
                latencies.append(now_s - sent_s[matched])
                matched += 1
            if now_s >= next_s:
                break
            executor.spin_once(timeout_sec=next_s - now_s)
        if matched < len(sent_s):
            missed += 1                           # the last ping's answer has not arrived
        if i == count:
            break
        next_s += pace_s
        sent_s.append(time.monotonic())
        pub.publish(msg)
    lat_ms = 1e3 * np.asarray(latencies)
    return {'pings': count, 'missed': missed, 'in_time_share': 1.0 - missed / count,
            'p50_ms': float(np.percentile(lat_ms, 50)), 'p99_ms': float(np.percentile(lat_ms, 99))}


def _cpu_of(proc):
    """Return the CPU time (user + system, s) of ``proc`` so far, 0 for None."""
    if proc is None:
        return 0.0
    import psutil
    times = psutil.Process(proc.pid).cpu_times()
    return times.user + times.system


def pingpong(executor_kind, count, timeout_s=60.0, raw=False, pace_s=0.0, inproc=False):
    """
    Return the round-trip rate (or, paced, the on-time share) of a two-process ping-pong.

    ``inproc``: both nodes in one process on one executor instead.
    """
    env = ros_env()
    pong = ping = None
    extra = (['--raw'] if raw else []) + (['--pace-s', pace_s] if pace_s else [])
    try:
        if not inproc:
            pong = start([sys.executable, __file__, '--role', 'pong', '--executor',
                          executor_kind] + extra, env)
        ping = start([sys.executable, __file__, '--role', 'inproc' if inproc else 'ping',
                      '--executor', executor_kind, '--count', count] + extra, env,
                     stdout=subprocess.PIPE, text=True)
        pong_cpu = _cpu_of(pong)
        first = ping.stdout.readline()
        if not pace_s and json.loads(first or '{}').get('started'):
            pong_cpu = _cpu_of(pong)          # from the first ping on
        out, _ = ping.communicate(timeout=timeout_s)
        result = json.loads((first + out).strip().splitlines()[-1])
        if 'cpu_s' in result:
            # Both processes' CPU per round trip (the pong's from psutil, the ping's own).
            result['cpu_us_per_round_trip'] = 1e6 * (
                result['cpu_s'] + _cpu_of(pong) - pong_cpu) / count
        return result
    finally:
        stop(ping)
        stop(pong)


# -- the machine's ceiling for real time: a bare deadline loop -----------------------------------

def tick_main(count, period_s):
    """Run ``count`` ticks of a bare deadline loop (no ROS); print the lateness figures."""
    import numpy as np
    lateness = np.empty(count)
    next_s = time.monotonic() + period_s
    for i in range(count):
        wait_s = next_s - time.monotonic()
        if wait_s > 0.0:
            time.sleep(wait_s)
        now_s = time.monotonic()
        lateness[i] = now_s - next_s
        next_s += period_s
        if now_s >= next_s:               # as joint_sim does: no catching up on missed ticks
            next_s += (int((now_s - next_s) / period_s) + 1) * period_s
    late_ms = 1e3 * lateness
    print(json.dumps({
        'ticks': count, 'within_period': int(np.count_nonzero(lateness < period_s)),
        'within_period_share': float(np.mean(lateness < period_s)),
        'p50_ms': float(np.percentile(late_ms, 50)), 'p99_ms': float(np.percentile(late_ms, 99)),
        'p999_ms': float(np.percentile(late_ms, 99.9)), 'max_ms': float(late_ms.max())}),
        flush=True)


def bare_loop(seconds, period_s=1e-3):
    """Return the lateness figures of a bare 1 kHz deadline loop run as its own process."""
    proc = None
    try:
        proc = start([sys.executable, __file__, '--role', 'tick', '--count',
                      int(round(seconds / period_s)), '--pace-s', period_s], dict(os.environ),
                     stdout=subprocess.PIPE, text=True)
        out, _ = proc.communicate(timeout=seconds + 30.0)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        stop(proc)


# -- the package's loop -------------------------------------------------------------------------

def lockstep(samples, executor_kind, timeout_s=120.0):
    """Return the lockstep rate of joint_sim + ebac_controller + dpm_monitor."""
    env = ros_env(executor_kind)
    duration_s = (samples - 1) * 1e-3
    procs = []
    try:
        for name in ('ebac_controller', 'dpm_monitor'):
            procs.append(start(node_cmd(name, 'use_sim_time:=true'), env,
                               stderr=subprocess.DEVNULL))
        sim = start(node_cmd('joint_sim', 'use_sim_time:=true', 'clock_mode:=lockstep',
                             f'duration_s:={duration_s}', 'wait_for_subscribers:=1'),
                    env, stderr=subprocess.PIPE, text=True)
        procs.append(sim)
        _, err = sim.communicate(timeout=timeout_s)
        match = DONE_RE.search(err)
        if sim.returncode != 0 or match is None:
            raise RuntimeError(f'joint_sim failed (exit {sim.returncode}):\n{err}')
        n, loop_s, missed = int(match.group(1)), float(match.group(2)), int(match.group(3))
        return {'rate_hz': n / loop_s, 'samples': n, 'missed': missed}
    finally:
        for proc in reversed(procs):
            stop(proc)


def joint_params(joints):
    """
    Return (joint_sim, ebac_controller) parameters for ``joints`` simulated joints.

    One E-BAC per joint: ``joints`` and ``feedback_joints`` pair motor_joint_i with
    link_joint_i, joint_sim's names for N > 1; one joint is the contract's default.
    """
    if joints == 1:
        return {}, {}
    return {'joint_count': joints}, {
        'joints': [f'motor_joint_{i}' for i in range(1, joints + 1)],
        'feedback_joints': [f'link_joint_{i}' for i in range(1, joints + 1)]}


def _session_procs(mode, seconds, loop, record, out_dir, env, sim_log, sim_params=None,
                   controller_params=None, monitor=True, loop_cpu='', monitor_params=None):
    """
    Start the launch file's plan (monitor, recorder, loop); return {process: Popen}.

    ``monitor=False`` leaves the monitor out (and joint_sim's wait for its topics).
    """
    import dataclasses
    from ebac_ros.session import overrides_yaml, plan_session, ros_args
    plan = plan_session('paper', mode, str(seconds), 'true' if record else 'false',
                        str(out_dir), loop=loop, loop_cpu=loop_cpu)
    if not monitor:
        plan.node('joint_sim')['wait_for_topics'] = ''
        plan = dataclasses.replace(plan, nodes=tuple(n for n in plan.nodes
                                                     if n.name != 'dpm_monitor'))
    plan.node('joint_sim').update(sim_params or {})
    plan.node('ebac_controller').update(controller_params or {})
    if monitor:
        plan.node('dpm_monitor').update(monitor_params or {})
    procs = {}
    for node in plan.nodes:
        overrides = Path(out_dir) / f'{node.name}_overrides.yaml'
        overrides.write_text(overrides_yaml(node))
        cmd = [sys.executable, '-m', f'ebac_ros.nodes.{node.name}'] + ros_args(
            node, plan.params_files, overrides)
        is_loop = 'joint_sim' in node.nodes
        procs[node.name] = start(cmd, env, stderr=sim_log if is_loop else subprocess.DEVNULL,
                                 stdout=subprocess.DEVNULL)
    return procs, next(p.name for p in plan.nodes if 'joint_sim' in p.nodes)


def _wait_first_sample(sim, sim_log, deadline):
    """Wait until the loop logs its first sample (it first waits for its peers)."""
    while time.monotonic() < deadline and sim.poll() is None:
        sim_log.seek(0)
        if 'first sample' in sim_log.read():
            return
        time.sleep(0.01)


def session(mode, seconds, loop, record=True, timeout_s=300.0, loop_priority=0, joints=1,
            monitor=True, loop_cpu='', monitor_params=None):
    """
    Run the launch file's plan (a composed or separate loop, with monitor and recorder).

    ``record=False, monitor=False``: the loop alone, the loop's own ceiling without readers.
    ``loop_cpu``: the launch argument (the loop thread on that CPU, the readers on the others).

    ``joints`` simulated joints, one E-BAC each (:func:`joint_params`); ``loop_priority`` is
    joint_sim's SCHED_FIFO priority (0 = normal scheduling, the default); ``monitor_params``
    override the plan's monitor parameters (``input_policy``).

    Returns joint_sim's figures (rate, late and skipped samples, round trip and its histogram),
    each process's CPU share over the run and the loop process's CPU time per sample.
    """
    import psutil

    env = ros_env('events')
    with tempfile.TemporaryDirectory() as out_dir, tempfile.TemporaryFile('w+') as sim_log:
        procs = {}
        histogram_file = Path(out_dir) / 'round_trips.csv'
        try:
            sim_params, controller_params = joint_params(joints)
            sim_params.update(round_trip_file=str(histogram_file), loop_priority=loop_priority)
            procs, loop_name = _session_procs(mode, seconds, loop, record, out_dir, env,
                                              sim_log, sim_params, controller_params, monitor,
                                              loop_cpu, monitor_params)
            sim = procs[loop_name]
            handles = {name: psutil.Process(p.pid) for name, p in procs.items()}
            deadline = time.monotonic() + timeout_s
            _wait_first_sample(sim, sim_log, deadline)

            def cpu_s():
                out = {}
                for name, handle in handles.items():
                    try:
                        times = handle.cpu_times()
                        out[name] = times.user + times.system
                        if name == loop_name:
                            # The main thread (its id is the pid) runs the executor: the loop.
                            out['loop thread'] = next(
                                t.user_time + t.system_time for t in handle.threads()
                                if t.id == handle.pid)
                    except (psutil.Error, StopIteration):
                        pass
                return out

            start_cpu, start_wall = cpu_s(), time.monotonic()
            last_cpu, last_wall = start_cpu, start_wall
            while sim.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
                now = cpu_s()
                if loop_name in now:
                    last_cpu, last_wall = now, time.monotonic()
            wall = max(last_wall - start_wall, 1e-9)
            used = {name: last_cpu[name] - start_cpu[name] for name in last_cpu}
        finally:
            for proc in reversed(list(procs.values())):
                stop(proc)
        sim_log.seek(0)
        err = sim_log.read()
        histogram = [(float(edge), int(count)) for edge, count in
                     (line.split(',') for line in histogram_file.read_text().splitlines()[1:])
                     ] if histogram_file.exists() else []
    out = loop_figures(err)
    out.update(loop=loop, mode=mode, round_trip_histogram=histogram, loop_priority=loop_priority,
               late_share=(out['missed'] + out['skipped']) / max(out['samples'] + out['skipped'],
                                                                 1),
               cpu_pct={name: 100.0 * t / wall for name, t in used.items()},
               loop_cpu_us_per_sample=1e6 * used.get(loop_name, float('nan'))
               / max(out['samples'], 1),
               loop_thread_cpu_us_per_sample=1e6 * used.get('loop thread', float('nan'))
               / max(out['samples'], 1),
               # every process of the session, the loop thread being part of its process's
               session_cpu_us_per_sample=1e6 * sum(t for n, t in used.items()
                                                   if n != 'loop thread')
               / max(out['samples'], 1))
    return out


def loop_figures(err):
    """Return joint_sim's figures from its final log line (samples, rate, late, round trip)."""
    match = DONE_RE.search(err)
    if match is None:
        raise RuntimeError(f'the loop did not finish:\n{err[-3000:]}')
    n, loop_s, missed = int(match.group(1)), float(match.group(2)), int(match.group(3))
    trip = ROUND_TRIP_RE.search(err)
    return {
        'samples': n, 'wall_s': loop_s, 'rate_hz': n / loop_s, 'missed': missed,
        'skipped': int(match.group(4)),
        'round_trip_p50_ms': float(trip.group(1)) if trip else float('nan'),
        'round_trip_p99_ms': float(trip.group(2)) if trip else float('nan'),
        'round_trip_max_ms': float(trip.group(3)) if trip else float('nan'),
    }


def realtime(seconds, executor_kind, timeout_s=60.0):
    """Run the loop at 1 kHz in real time; return timing, latency and CPU figures."""
    import psutil

    env = ros_env(executor_kind)
    procs = {}
    with tempfile.TemporaryFile('w+') as sim_log:
        try:
            for name in ('ebac_controller', 'dpm_monitor'):
                procs[name] = start(node_cmd(name), env, stderr=subprocess.DEVNULL)
            procs['joint_sim'] = sim = start(
                node_cmd('joint_sim', 'clock_mode:=realtime', f'duration_s:={seconds}',
                         'wait_for_subscribers:=1'), env, stderr=sim_log)
            cpu = {name: psutil.Process(p.pid) for name, p in procs.items()}
            # joint_sim waits for the controller; measure CPU from its first sample on.
            deadline = time.monotonic() + timeout_s
            _wait_first_sample(sim, sim_log, deadline)
            for proc in cpu.values():
                proc.cpu_percent(None)
            time.sleep(0.95 * seconds)
            cpu_pct = {name: proc.cpu_percent(None) for name, proc in cpu.items()}
            sim.wait(timeout=max(deadline - time.monotonic(), 1.0))
        finally:
            for proc in reversed(list(procs.values())):
                stop(proc)
        sim_log.seek(0)
        err = sim_log.read()
    out = loop_figures(err)
    # joint_sim checks every sample it published at its next tick (the last one at the final
    # tick); a skipped sample (the joint's own deadline missed) is not on time either
    out['in_time_share'] = 1.0 - (out['missed'] + out['skipped']) / max(
        out['samples'] + out['skipped'], 1)
    out['cpu_pct'] = cpu_pct
    return out


def main(argv=None):
    """Run the benchmark and print its figures and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--role', choices=('ping', 'pong', 'inproc', 'tick'),
                        help=argparse.SUPPRESS)
    parser.add_argument('--count', type=int, default=4000, help=argparse.SUPPRESS)
    parser.add_argument('--executor', default='events', help=argparse.SUPPRESS)
    parser.add_argument('--raw', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--pace-s', type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument('--pings', type=int, default=3000, help='ping-pong round trips per run')
    parser.add_argument('--samples', type=int, default=6001, help='lockstep samples per run')
    parser.add_argument('--reps', type=int, default=5,
                        help='interleaved ping-pong / lockstep pairs with the EventsExecutor')
    parser.add_argument('--realtime-s', type=float, default=10.0,
                        help='real-time run length (0 to skip)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--composed', action='store_true',
                        help='only the launch-file sessions: composed vs separate loop with '
                             'monitor and recorder, against the ping-pongs and the bare loop')
    parser.add_argument('--session-s', type=float, default=6.0,
                        help='lockstep sim time per session run (--composed, --joints)')
    parser.add_argument('--realtime-reps', type=int, default=1,
                        help='interleaved real-time reps (bare, composed, separate) (--composed)')
    parser.add_argument('--loop-priority', type=int, default=0,
                        help="joint_sim's loop_priority (SCHED_FIFO) in the real-time sessions "
                             '(--composed; --joints: in all its sessions)')
    parser.add_argument('--loop-cpu', default='',
                        help="the launch's loop_cpu in the real-time sessions (--composed, "
                             '--joints): the loop thread on that CPU, monitor and recorder on '
                             'the others')
    parser.add_argument('--figure', default=None,
                        help='save the round-trip histogram of the real-time sessions here '
                             '(--composed), or the joints figure (--joints)')
    parser.add_argument('--joints', type=int, nargs='+', metavar='N',
                        help='only the composed loop driving N simulated joints, one E-BAC '
                             'each (e.g. 1 2 4 8): CPU per sample and real time per N')
    args = parser.parse_args(argv)
    if args.role == 'tick':
        tick_main(args.count, args.pace_s)
        return 0
    if args.role:
        role_main(args.role, args.executor, args.count, args.raw, args.pace_s)
        return 0

    log = sys.stderr if args.json else sys.stdout
    if args.joints:
        return joints_main(args, log)
    if args.composed:
        return composed_main(args, log)
    out = {'baseline': {}, 'lockstep': {}}
    runs = {('baseline', k): [] for k in ('events', 'single')}
    runs.update({('lockstep', k): [] for k in ('events', 'single')})
    # Interleaved, so that a change in the machine's load hits both sides alike; the
    # default executor once (it is the slower one), the EventsExecutor --reps times.
    plan = [('single', 1)] + [('events', i) for i in range(args.reps)]
    for kind, i in plan:
        print(f'ping-pong ({kind} executor) ...', file=log, flush=True)
        runs[('baseline', kind)].append(pingpong(kind, args.pings))
        print(f'lockstep loop ({kind} executor) ...', file=log, flush=True)
        runs[('lockstep', kind)].append(lockstep(args.samples, kind))
    for (side, kind), results in runs.items():
        rates = sorted(r['rate_hz'] for r in results)
        median = dict(results[0])
        median.update(rate_hz=rates[len(rates) // 2], runs=rates)
        out[side][kind] = median
    pairs = list(zip(runs[('lockstep', 'events')], runs[('baseline', 'events')]))
    out['ratio_per_run'] = [loop['rate_hz'] / base['rate_hz'] for loop, base in pairs]
    per_run = sorted(out['ratio_per_run'])
    out['ratio_per_run_median'] = per_run[len(per_run) // 2]
    best_baseline = max(v['rate_hz'] for v in out['baseline'].values())
    best_loop = max(v['rate_hz'] for v in out['lockstep'].values())
    out['ratio'] = best_loop / best_baseline
    out['ratio_same_executor'] = {
        kind: out['lockstep'][kind]['rate_hz'] / out['baseline'][kind]['rate_hz']
        for kind in out['lockstep']}
    print('ping-pong moving bytes (raw=True, as the loop does) ...', file=log, flush=True)
    out['baseline_raw'] = pingpong('events', args.pings, raw=True)
    out['ratio_to_raw_baseline'] = best_loop / out['baseline_raw']['rate_hz']
    if args.realtime_s > 0:
        pings = int(round(args.realtime_s * 1000))
        print(f'bare deadline loop (no ROS) at 1 kHz for {args.realtime_s:g} s ...', file=log,
              flush=True)
        out['baseline_bare_loop'] = bare_loop(args.realtime_s)
        print(f'ping-pong paced at 1 kHz for {args.realtime_s:g} s ...', file=log, flush=True)
        out['baseline_paced'] = pingpong('events', pings, timeout_s=args.realtime_s + 60,
                                         raw=True, pace_s=1e-3)
        print(f'real time at 1 kHz for {args.realtime_s:g} s ...', file=log, flush=True)
        out['realtime'] = realtime(args.realtime_s, 'events')
    if args.json:
        print(json.dumps(out, indent=2, sort_keys=True))
        return 0
    print()
    for kind, res in out['baseline'].items():
        print(f'baseline ping-pong, {kind:6s} executor: {res["rate_hz"]:7.0f} rt/s median of '
              f'{len(res["runs"])} (runs {", ".join(f"{r:.0f}" for r in res["runs"])})')
    for kind, res in out['lockstep'].items():
        print(f'lockstep 3 nodes,   {kind:6s} executor: {res["rate_hz"]:7.0f} samples/s median '
              f'of {len(res["runs"])} (runs {", ".join(f"{r:.0f}" for r in res["runs"])}); '
              f'ratio to the same-executor ping-pong {out["ratio_same_executor"][kind]:.2f}')
    print('ratio per interleaved pair (events): '
          + ', '.join(f'{r:.2f}' for r in out['ratio_per_run'])
          + f'; median {out["ratio_per_run_median"]:.2f}')
    verdict = 'meets' if out['ratio'] >= 0.7 else 'misses'
    print(f'ratio (best loop median / best ping-pong median): {out["ratio"]:.2f} ({verdict} the '
          '0.7 target)')
    raw = out['baseline_raw']
    print(f'for reference, a ping-pong moving bytes: {raw["rate_hz"]:.0f} rt/s; the loop\'s '
          f'ratio to it {out["ratio_to_raw_baseline"]:.2f}')
    if 'realtime' in out:
        rt = out['realtime']
        paced = out['baseline_paced']
        bare = out['baseline_bare_loop']
        print("bare deadline loop at 1 kHz (no ROS, this machine's ceiling): "
              f'{100 * bare["within_period_share"]:.3f} % of ticks woke less than a period late '
              f'({bare["ticks"] - bare["within_period"]} of {bare["ticks"]} did not); lateness '
              f'p50 {bare["p50_ms"]:.3f} ms, p99 {bare["p99_ms"]:.3f} ms, p99.9 '
              f'{bare["p999_ms"]:.3f} ms, max {bare["max_ms"]:.3f} ms')
        print(f'baseline ping-pong paced at 1 kHz: {100 * paced["in_time_share"]:.3f} % answered '
              f'before the next ping ({paced["missed"]} of {paced["pings"]} late), round trip '
              f'p50 {paced["p50_ms"]:.3f} ms, p99 {paced["p99_ms"]:.3f} ms')
        verdict = 'meets' if rt['in_time_share'] >= 0.999 else 'misses'
        print(f'real time 1 kHz: {rt["samples"]} samples in {rt["wall_s"]:.2f} s '
              f'({rt["rate_hz"]:.1f} Hz); commands before the next sample '
              f'{100 * rt["in_time_share"]:.3f} % ({rt["missed"]} late, {rt["skipped"]} '
              f'skipped; {verdict} the 99.9 % target); state-to-command round trip (joint '
              f'state published -> command received, joint_sim) p50 '
              f'{rt["round_trip_p50_ms"]:.3f} ms, p99 {rt["round_trip_p99_ms"]:.3f} ms, max '
              f'{rt["round_trip_max_ms"]:.3f} ms')
        print('CPU per node: ' + ', '.join(f'{name} {pct:.0f} %'
                                           for name, pct in rt['cpu_pct'].items()))
    return 0


def latency_figure(realtime, path, seconds):
    """Save the round-trip distributions of the real-time sessions: share of samples > x."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for loop, run in realtime.items():
        histogram = run['round_trip_histogram']
        total = sum(count for _, count in histogram)
        if not total:
            continue
        edges, above, seen = [], [], 0
        for edge, count in histogram:
            seen += count
            if edge != float('inf') and seen < total:
                edges.append(edge / 1000.0)
                above.append((total - seen) / total)
        ax.step(edges, above, where='post',
                label=f'{loop} (p50 {run["round_trip_p50_ms"]:.2f} ms, p99 '
                      f'{run["round_trip_p99_ms"]:.2f} ms, max {run["round_trip_max_ms"]:.1f} ms)')
    ax.axvline(1.0, color='grey', linestyle=':', label='sample period (1 ms)')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel('joint state published -> its command received (ms)')
    ax.set_ylabel('share of samples longer')
    ax.set_title(f'1 kHz real time with monitor and recorder, {seconds:g} s per loop')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def core_us_per_sample(samples=20000, joints=1):
    """
    Return the per-sample CPU time (us) of the loop's own work without the middleware.

    ``joints`` > 1: the same for that many joints, one E-BAC each, as joint_sim's
    ``joint_count`` and the controller's ``feedback_joints`` run them.

    What the composed loop thread does per sample besides DDS and the executor: the joint's
    step and drive output, the joint state's bytes, the controller's read of them, the E-BAC
    evaluation, the state record's and the command's bytes, and the joint's read of the command
    (the paper preset, r = 1, along a real trajectory). Measured in this process with
    ``time.process_time``; the loop thread's total minus this is the middleware's share.
    """
    from ebac_ros.core import evaluate_sample_or_fixed, JointSimulator
    from ebac_ros.nodes import conversions as conv
    from ebac_ros.preset import build_controller, build_model, load_preset
    values = load_preset(str(PRESET))
    sim_values = values['joint_sim']
    sim = JointSimulator(build_model(sim_values), float(sim_values['period_s']),
                         int(sim_values['substeps']))
    params = build_controller(values['ebac_controller'])
    fallback = params.with_changes(law='fixed')
    feedback = conv.FeedbackReader('link_joint')
    commands = conv.CommandReader(1)
    if joints > 1:
        return _core_us_per_sample_joints(samples, joints, build_model(sim_values), sim_values,
                                          params, fallback)
    v = 0.0
    t0 = time.process_time()
    for k in range(samples):
        if k % 1000 == 0:
            sim.reset()
        tau = sim.drive_output(v)
        data = conv.joint_state_bytes(k * 1_000_000, sim.x, tau)
        stamp_ns, x3, x4 = feedback.read(data)
        out, _ = evaluate_sample_or_fixed(params, 1.0, x3, x4, fallback)
        conv.control_output_to_state_bytes(out, stamp_ns, x3, x4)
        (v,) = commands.read(conv.command_bytes((float(out.v),)))
        sim.step(v)
    return 1e6 * (time.process_time() - t0) / samples


def _core_us_per_sample_joints(samples, joints, model, sim_values, params, fallback):
    from ebac_ros.core import evaluate_sample_or_fixed, JointSimulator
    from ebac_ros.nodes import conversions as conv
    sims = [JointSimulator(model, float(sim_values['period_s']), int(sim_values['substeps']))
            for _ in range(joints)]
    feedback = conv.FeedbacksReader([f'link_joint_{i}' for i in range(1, joints + 1)])
    commands = conv.CommandReader(joints)
    vs = (0.0,) * joints
    t0 = time.process_time()
    for k in range(samples):
        if k % 1000 == 0:
            for sim in sims:
                sim.reset()
        data = conv.joints_state_bytes(k * 1_000_000, [sim.x for sim in sims],
                                       [sim.drive_output(v) for sim, v in zip(sims, vs)])
        stamp_ns, x3s, x4s = feedback.read(data)
        outs = [evaluate_sample_or_fixed(params, 1.0, x3, x4, fallback)[0]
                for x3, x4 in zip(x3s, x4s)]
        conv.control_output_to_state_bytes(outs[0], stamp_ns, x3s[0], x4s[0])
        vs = commands.read(conv.command_bytes([float(out.v) for out in outs]))
        for sim, v in zip(sims, vs):
            sim.step(v)
    return 1e6 * (time.process_time() - t0) / samples


def _median(values):
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


def composed_main(args, log):
    """Issue 13's figures: the composed loop against its baselines, medians of --reps."""
    runs = {'pingpong_2proc': [], 'pingpong_inproc': [], 'composed': [], 'separate': [],
            'composed_alone': []}
    pingpong_cpu = []
    for i in range(args.reps):
        print(f'rep {i + 1}/{args.reps}: ping-pongs, composed and separate lockstep '
              'sessions ...', file=log, flush=True)
        two = pingpong('events', args.pings, raw=True)
        runs['pingpong_2proc'].append(two['rate_hz'])
        pingpong_cpu.append(two['cpu_us_per_round_trip'])
        runs['pingpong_inproc'].append(
            pingpong('events', args.pings, raw=True, inproc=True)['rate_hz'])
        for loop in ('composed', 'separate'):
            runs[loop].append(session('lockstep', args.session_s, loop))
        # The same loop with no monitor and no recorder: what their readers cost it.
        runs['composed_alone'].append(session('lockstep', args.session_s, 'composed',
                                              record=False, monitor=False))
    rate = {k: _median(v if k.startswith('ping') else [r['rate_hz'] for r in v])
            for k, v in runs.items()}
    out = {'runs': runs, 'median_rate': rate, 'core_us_per_sample': core_us_per_sample(),
           'ratio_composed_to_2proc_pingpong': rate['composed'] / rate['pingpong_2proc'],
           'ratio_separate_to_2proc_pingpong': rate['separate'] / rate['pingpong_2proc'],
           'ratio_composed_alone_to_2proc_pingpong': (rate['composed_alone']
                                                      / rate['pingpong_2proc']),
           'pingpong_cpu_us_per_round_trip': _median(pingpong_cpu)}
    for loop in ('composed', 'separate', 'composed_alone'):
        out[f'{loop}_session_cpu_us_per_sample'] = _median(
            [r['session_cpu_us_per_sample'] for r in runs[loop]])
        out[f'{loop}_session_cpu_to_pingpong'] = (out[f'{loop}_session_cpu_us_per_sample']
                                                  / out['pingpong_cpu_us_per_round_trip'])
    if args.realtime_s > 0:
        # composed_every: the launch's composed session with the monitor taking every record
        # (input_policy every, lockstep's), the baseline of the real-time newest policy.
        bare_runs, rt_runs = [], {'composed': [], 'separate': [], 'composed_every': []}
        for i in range(args.realtime_reps):
            print(f'real-time rep {i + 1}/{args.realtime_reps}: bare deadline loop (no ROS), '
                  f'composed and separate loops with monitor and recorder, and composed with '
                  f'the monitor taking every record, {args.realtime_s:g} s each ...', file=log,
                  flush=True)
            bare_runs.append(bare_loop(args.realtime_s))
            for loop in rt_runs:
                rt_runs[loop].append(session(
                    'realtime', args.realtime_s, loop.split('_')[0],
                    loop_priority=args.loop_priority, loop_cpu=args.loop_cpu,
                    monitor_params={'input_policy': 'every'} if loop.endswith('every')
                    else None))
        # The median run of each by late share (the upper one of an even count, for the bare
        # loop as for the loops), so its figures belong together.
        out['bare_loop'] = sorted(bare_runs, key=lambda b: 1.0 - b['within_period_share'])[
            len(bare_runs) // 2]
        out['realtime'] = {loop: sorted(v, key=lambda r: r['late_share'])[len(v) // 2]
                           for loop, v in rt_runs.items()}
        out['realtime_runs'] = {'bare_late_share': [1.0 - b['within_period_share']
                                                    for b in bare_runs],
                                **{loop: [r['late_share'] for r in v]
                                   for loop, v in rt_runs.items()}}
        # Each rep's loop against the bare loop measured just before it.
        out['realtime_ratio_per_rep'] = {
            loop: [r['late_share'] / max(1.0 - b['within_period_share'], 1e-12)
                   for r, b in zip(v, bare_runs)] for loop, v in rt_runs.items()}
        if args.figure:
            latency_figure(out['realtime'], args.figure, args.realtime_s)
    if args.json:
        print(json.dumps(out, indent=2, sort_keys=True))
        return 0
    print()
    print('lockstep with monitor and recorder (medians of '
          f'{args.reps} interleaved reps, samples or round trips per s):')
    for key in ('pingpong_2proc', 'pingpong_inproc', 'composed', 'separate', 'composed_alone'):
        values = runs[key] if key.startswith('ping') else [r['rate_hz'] for r in runs[key]]
        print(f'  {key:16s} {rate[key]:7.0f}   (runs {", ".join(f"{v:.0f}" for v in values)})')
    core_us = out['core_us_per_sample']
    for loop in ('composed', 'separate', 'composed_alone'):
        per_sample = _median([r['loop_cpu_us_per_sample'] for r in runs[loop]])
        thread = _median([r['loop_thread_cpu_us_per_sample'] for r in runs[loop]])
        cpu = runs[loop][-1]['cpu_pct']
        split = (f"; its loop thread {thread:.0f} us = the core's work {core_us:.0f} + "
                 f'executor and middleware {thread - core_us:.0f}' if loop != 'separate' else '')
        # The processes' CPU, 'loop thread' being part of its process's.
        total = sum(c for n, c in cpu.items() if n != 'loop thread')
        print(f'  {loop}: {rate[loop] / rate["pingpong_2proc"]:.2f}x the two-process '
              f'ping-pong; loop process CPU {per_sample:.0f} us per sample{split}; CPU of the '
              'last run: ' + ', '.join(f'{n} {c:.0f} %' for n, c in cpu.items())
              + f' (processes together {total:.0f} % of {100 * (os.cpu_count() or 1)} %, '
              'all cores)')
    base = out['pingpong_cpu_us_per_round_trip']
    for loop in ('composed', 'separate', 'composed_alone'):
        ratio = out[f'{loop}_session_cpu_to_pingpong']
        print(f'  {loop}: CPU of every process of the session '
              f"{out[f'{loop}_session_cpu_us_per_sample']:.0f} us per sample = {ratio:.2f}x the "
              f"raw two-process ping-pong's {base:.0f} us per round trip (both processes; "
              f"{'meets' if ratio <= 1.5 else 'misses'} the 1.5x target)")
    verdict = 'meets' if out['ratio_composed_to_2proc_pingpong'] >= 1.0 else 'misses'
    print(f'  composed / two-process ping-pong = {out["ratio_composed_to_2proc_pingpong"]:.2f} '
          f'({verdict} the 1.0x target)')
    if 'realtime' in out:
        bare = out['bare_loop']
        bare_late = 1.0 - bare['within_period_share']
        runs_text = '; '.join(f'{k} ' + ', '.join(f'{100 * v:.3f}' for v in values)
                              for k, values in out['realtime_runs'].items())
        print(f'real time 1 kHz ({args.realtime_s:g} s, median of {args.realtime_reps} '
              f'interleaved reps, loop_priority {args.loop_priority}, loop_cpu '
              f'{args.loop_cpu or "-"}): bare deadline loop late '
              f'wake-ups {100 * bare_late:.3f} % (p99.9 {bare["p999_ms"]:.3f} ms); late shares '
              f'of the reps in %: {runs_text}')
        for loop, rt in out['realtime'].items():
            ratio = rt['late_share'] / bare_late if bare_late > 0 else float('inf')
            verdict = 'meets' if ratio <= 2.0 else 'misses'
            per_rep = ', '.join(f'{r:.1f}x' for r in out['realtime_ratio_per_rep'][loop])
            print(f'  {loop}: each rep against the bare loop run just before it: {per_rep}')
            print(f'  {loop}: {rt["rate_hz"]:.1f} Hz, samples without their command in time '
                  f'{100 * rt["late_share"]:.3f} % ({rt["missed"]} late, {rt["skipped"]} '
                  f'skipped) = {ratio:.1f}x the bare loop ({verdict} the 2x target); round trip '
                  f'p50 {rt["round_trip_p50_ms"]:.3f} ms, p99 {rt["round_trip_p99_ms"]:.3f} ms, '
                  f'max {rt["round_trip_max_ms"]:.3f} ms; CPU '
                  + ', '.join(f'{n} {c:.0f} %' for n, c in rt['cpu_pct'].items()))
            cpu_ratio = rt['session_cpu_us_per_sample'] / base
            print(f'  {loop}: CPU of every process of the session '
                  f'{rt["session_cpu_us_per_sample"]:.0f} us per sample = {cpu_ratio:.2f}x the '
                  f"raw two-process ping-pong's {base:.0f} us per round trip "
                  f"({'meets' if cpu_ratio <= 1.5 else 'misses'} the 1.5x target)")
    return 0


def joints_main(args, log):
    """Issue 13's scaling: the composed loop from 1 to N joints, one E-BAC per joint."""
    rows = []
    for n in args.joints:
        if n < 1:
            raise SystemExit(f'--joints: {n} is not a joint count')
        print(f'{n} joint(s): lockstep session ({args.session_s:g} s of sim time) ...', file=log,
              flush=True)
        row = {'joints': n, 'core_us_per_sample': core_us_per_sample(joints=n)}
        row['lockstep'] = session('lockstep', args.session_s, 'composed', joints=n,
                                  loop_priority=args.loop_priority)
        if args.realtime_s > 0:
            print(f'{n} joint(s): bare deadline loop, then real time 1 kHz for '
                  f'{args.realtime_s:g} s ...', file=log, flush=True)
            row['bare_loop'] = bare_loop(args.realtime_s)
            row['realtime'] = session('realtime', args.realtime_s, 'composed', joints=n,
                                      loop_priority=args.loop_priority, loop_cpu=args.loop_cpu)
        rows.append(row)
    out = {'rows': rows, 'loop_priority': args.loop_priority}
    if args.realtime_s > 0:
        ticks = sum(r['bare_loop']['ticks'] for r in rows)
        late = sum(r['bare_loop']['ticks'] - r['bare_loop']['within_period'] for r in rows)
        out['bare_late_share'] = late / ticks
        out['bare_late_ticks'] = [late, ticks]
        for row in rows:
            rt = row['realtime']
            row['ratio_to_bare'] = (rt['late_share'] / out['bare_late_share']
                                    if late else float('inf'))
    if args.figure:
        plot_joints(out, args.figure)
    if args.json:
        print(json.dumps(out, indent=2, sort_keys=True))
        return 0
    print()
    print('composed loop with monitor and recorder, one E-BAC per joint '
          f'(loop_priority {args.loop_priority}, loop_cpu {args.loop_cpu or "-"}); CPU in us '
          'per sample')
    header = ('| joints | lockstep samples/s | loop thread CPU, lockstep | loop process CPU, '
              "lockstep | the core's work | loop thread CPU, real time | real time rate | "
              'not in time | ratio to the bare loop |')
    print(header)
    print('|' + '---|' * header.count(' | ') + '---|')
    for row in rows:
        ls = row['lockstep']
        cells = [str(row['joints']), f'{ls["rate_hz"]:.0f}',
                 f'{ls["loop_thread_cpu_us_per_sample"]:.0f}',
                 f'{ls["loop_cpu_us_per_sample"]:.0f}', f'{row["core_us_per_sample"]:.0f}']
        if 'realtime' in row:
            rt = row['realtime']
            verdict = 'meets' if row['ratio_to_bare'] <= 2.0 else 'misses'
            cells += [f'{rt["loop_thread_cpu_us_per_sample"]:.0f}', f'{rt["rate_hz"]:.1f} Hz',
                      f'{100 * rt["late_share"]:.3f} % ({rt["missed"]} late, {rt["skipped"]} '
                      'skipped)', f'{row["ratio_to_bare"]:.1f}x ({verdict} 2x)']
        else:
            cells += ['-'] * 4
        print('| ' + ' | '.join(cells) + ' |')
    if args.realtime_s > 0:
        late, ticks = out['bare_late_ticks']
        print(f'bare deadline loop (no ROS), all runs: {late} of {ticks} ticks woke a period or '
              f'more late ({100 * out["bare_late_share"]:.3f} %); per run: ' + ', '.join(
                  f'{r["bare_loop"]["ticks"] - r["bare_loop"]["within_period"]}' for r in rows))
    if args.figure:
        print(f'figure: {args.figure}')
    return 0


def plot_joints(out, path):
    """Save the scaling figure: CPU per sample and the real-time late share against N."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = out['rows']
    n = [r['joints'] for r in rows]
    fig, (cpu_ax, late_ax) = plt.subplots(1, 2, figsize=(10, 4))
    cpu_ax.plot(n, [r['lockstep']['loop_thread_cpu_us_per_sample'] for r in rows], 'o-',
                label='loop thread, lockstep')
    if 'bare_late_share' in out:
        cpu_ax.plot(n, [r['realtime']['loop_thread_cpu_us_per_sample'] for r in rows], 's-',
                    label='loop thread, real time 1 kHz')
    cpu_ax.plot(n, [r['core_us_per_sample'] for r in rows], '^--',
                label="the core's work (no middleware)")
    cpu_ax.set_xlabel('simulated joints (one E-BAC each)')
    cpu_ax.set_ylabel('CPU time per sample (us)')
    cpu_ax.set_ylim(bottom=0)
    cpu_ax.set_xticks(n)
    cpu_ax.grid(True, alpha=0.3)
    cpu_ax.legend()
    cpu_ax.set_title('cost of a sample')
    if 'bare_late_share' in out:
        bare = 100 * out['bare_late_share']
        late_ax.plot(n, [100 * r['realtime']['late_share'] for r in rows], 'o-',
                     label='composed loop: command not in time')
        late_ax.axhline(bare, color='gray', label='bare deadline loop: late wake-ups')
        late_ax.axhline(2 * bare, color='red', linestyle='--', label='target: 2x the bare loop')
        late_ax.set_xlabel('simulated joints (one E-BAC each)')
        late_ax.set_ylabel('share of samples (%)')
        # Log above 0.01 %: the target and a loop far above it both stay readable.
        late_ax.set_yscale('symlog', linthresh=0.01)
        late_ax.set_ylim(bottom=0)
        late_ax.set_xticks(n)
        late_ax.grid(True, alpha=0.3)
        late_ax.legend()
        late_ax.set_title('real time at 1 kHz')
    else:
        late_ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == '__main__':
    sys.exit(main())
