"""
Benchmark the stability guard: its cost per judged set, and the 1 kHz loop while sets come in.

1. Cost. The guard judges a set with one batch of frozen-pole eigenvalue problems over its
   error grid (``ebac_ros.core.guard``). Baseline, measured in the same run: one call of
   ``analyze_poles`` (the monitor's work per published sample). Printed: the medians and their
   ratio, for the paper and the physical preset, the guard's cost in 1 kHz sample periods, and
   the round trip of a judgement by the controller's worker process (what a set waits).
2. The loop. The launch file's real-time session (composed loop, monitor, no recorder) for
   ``--seconds``; a client sends ``SetParameters`` of k_pf (alternating two safe values, so
   each is judged and accepted) every ``--set-period-s``. Baselines, run just before: the same
   session without sets, and with the same sets but the guard off (what a set costs anyway).
   Each session with sets starts with one set before its run: the guard off, or a judged set
   that starts the controller's guard worker (a one-off, not a per-set cost). Printed: the
   share of samples whose command came back in time in each, and the ratios (1.0 = the sets
   cost the loop nothing; guard on / guard off = 1.0: the judgement costs it nothing).

Every process is started in its own session and stopped by pid. Load moves every number:
compare only within one run.

Usage::

    python benchmarks/bench_guard.py [--seconds 10] [--set-period-s 0.1] [--reps 2]
"""

import argparse
from pathlib import Path
import statistics
import sys
import tempfile
import time

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

import bench_loop  # noqa: E402  (the session helpers; it puts the repository on sys.path)


def _median_s(fn, reps):
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def guard_cost(preset):
    """Return the medians (guard, analyze_poles, guard by the worker) in s for a preset."""
    from ebac_ros.core import analyze_poles
    from ebac_ros.nodes.ebac_controller import guard_finding, guard_inputs
    from ebac_ros.nodes.guard_worker import GuardWorker
    from ebac_ros.preset import build_model, load_preset
    values = load_preset(preset)
    model = build_model(values['joint_sim'])
    controller = values['ebac_controller']
    assert guard_finding(model, controller) is None, f'{preset}: its own gains are refused'
    guard_s = _median_s(lambda: guard_finding(model, controller), 50)
    k_p, k_v = float(controller['k_pf']), float(controller['k_vf'])
    poles_s = _median_s(lambda: analyze_poles(model, k_p, k_v, 0.01), 200)
    worker = GuardWorker(print)
    try:
        inputs = guard_inputs(controller)
        worker.judge(model, *inputs)                     # starts it
        worker_s = _median_s(lambda: worker.judge(model, *inputs), 50)
    finally:
        worker.close()
    return guard_s, poles_s, worker_s


def session_with_sets(seconds, set_period_s, guard=True, loop_priority=0):
    """Run a real-time composed session; set k_pf every set_period_s (0: never)."""
    import rclpy
    import rclpy.executors
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    env = bench_loop.ros_env('events')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('bench_guard_client', context=context)
    client = node.create_client(SetParameters, '/ebac_controller/set_parameters')
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    accepted = refused = 0
    with tempfile.TemporaryDirectory() as out_dir, tempfile.TemporaryFile('w+') as sim_log:
        procs = {}
        try:
            procs, loop_name = bench_loop._session_procs(
                'realtime', seconds, 'composed', False, out_dir, env, sim_log,
                {'loop_priority': loop_priority})
            # One set before the run in both variants: the guard off, or a judged set that
            # starts the controller's guard worker (its start is not a per-set cost).
            warm_up = Parameter('stability_guard', value=False) if not guard else \
                Parameter('k_pf', value=70.0)
            if set_period_s > 0:
                _set_until_done(executor, client, warm_up)
            sim = procs[loop_name]
            deadline = time.monotonic() + seconds + 60.0
            bench_loop._wait_first_sample(sim, sim_log, deadline)
            values = (70.0, 70.5)
            next_set = time.monotonic()
            while sim.poll() is None and time.monotonic() < deadline:
                if set_period_s > 0 and time.monotonic() >= next_set and \
                        client.service_is_ready():
                    next_set += set_period_s
                    request = SetParameters.Request(parameters=[Parameter(
                        'k_pf', value=values[(accepted + refused) % 2]).to_parameter_msg()])
                    future = client.call_async(request)
                    end = time.monotonic() + 2.0
                    while not future.done() and time.monotonic() < end:
                        executor.spin_until_future_complete(future, timeout_sec=0.05)
                    if future.done() and future.result().results[0].successful:
                        accepted += 1
                    else:
                        refused += 1
                else:
                    executor.spin_once(timeout_sec=0.005)
        finally:
            for proc in reversed(list(procs.values())):
                bench_loop.stop(proc)
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
        sim_log.seek(0)
        out = bench_loop.loop_figures(sim_log.read())
    on_time = 1.0 - (out['missed'] + out['skipped']) / max(out['samples'] + out['skipped'], 1)
    return on_time, accepted, refused


def _set_until_done(executor, client, param, timeout_s=30.0):
    """Send a SetParameters request until it succeeds (the guard refuses until its model came)."""
    from rcl_interfaces.srv import SetParameters
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not client.service_is_ready():
            executor.spin_once(timeout_sec=0.05)
            continue
        future = client.call_async(SetParameters.Request(parameters=[param.to_parameter_msg()]))
        executor.spin_until_future_complete(future, timeout_sec=max(end - time.monotonic(), 0.1))
        if future.done() and future.result().results[0].successful:
            return future.result()
        executor.spin_once(timeout_sec=0.1)
    raise RuntimeError(f'could not set {param.name}')


def main(argv=None):
    """Run both parts and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--set-period-s', type=float, default=0.1)
    parser.add_argument('--reps', type=int, default=2)
    parser.add_argument('--loop-priority', type=int, default=0,
                        help="joint_sim's loop_priority (SCHED_FIFO; 0 = normal scheduling)")
    args = parser.parse_args(argv)
    print('== guard cost per judged set (baseline: one analyze_poles call)', flush=True)
    for preset in ('paper', 'physical'):
        guard_s, poles_s, worker_s = guard_cost(preset)
        print(f'  {preset:8s}: guard {guard_s * 1e3:.2f} ms, analyze_poles {poles_s * 1e3:.3f} '
              f'ms, ratio {guard_s / poles_s:.1f}; {guard_s / 1e-3:.1f} sample periods at 1 kHz; '
              f'by the worker process (round trip) {worker_s * 1e3:.2f} ms')
    print(f'== real-time composed loop, {args.seconds:g} s, loop_priority {args.loop_priority}, '
          f'k_pf set every {args.set_period_s:g} s (baselines: no sets; sets, guard off)')
    for rep in range(args.reps):
        prio = args.loop_priority
        base, _, _ = session_with_sets(args.seconds, 0.0, loop_priority=prio)
        unjudged, unjudged_sets, _ = session_with_sets(args.seconds, args.set_period_s, False,
                                                       prio)
        judged, accepted, refused = session_with_sets(args.seconds, args.set_period_s,
                                                      loop_priority=prio)
        print(f'  rep {rep + 1}: on time {100 * base:.2f} % without sets, '
              f'{100 * unjudged:.2f} % with {unjudged_sets} sets and the guard off, '
              f'{100 * judged:.2f} % with '
              f'{accepted} judged sets ({refused} failed); ratio to no sets: guard off '
              f'{unjudged / max(base, 1e-9):.4f}, guard on {judged / max(base, 1e-9):.4f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
