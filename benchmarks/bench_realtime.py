"""
Benchmark real time that tells the truth: state ages and applied command delays under load.

For 0, 1 and 2 CPU hogs (busy Python processes this script starts and stops), in the same run:

* baseline: the bare 1 kHz deadline loop (no ROS, ``bench_loop.bare_loop``): its lateness p99,
  this machine's ceiling for any 1 kHz loop under that load;
* the launch's real-time session (monitor, recorder, loop) with the composed loop and with the
  separate loop (the controller in its own process): from the bag, the age of the joint state
  each command answers (the controller's ``state_age_s``, p50/p99/max), the joint states
  dropped because a newer one was queued; from joint_sim's log, the applied command delay
  (samples between the one a held command answers and the one it drives, p99/max) and the
  round trip.

Printed: a table per row, and the ratio of the state-age p99 to the bare loop's lateness p99
(how much of the delay the loop adds over what the machine imposes). The issue's target is a
state-age p99 of at most 5 ms (5 periods) under two hogs with the separate loop.

Usage: ``python benchmarks/bench_realtime.py [--seconds 10] [--hogs 0 1 2] [--json]``.
"""

import argparse
import json
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_loop  # noqa: E402, I100 - needs the benchmarks folder on sys.path first

DELAY_RE = re.compile(r'applied command delay p99 (\d+), max (\d+) samples')
HOG = 'import signal\nsignal.signal(signal.SIGINT, signal.SIG_DFL)\nwhile True: pass'


def _state_ages(bag):
    """Return (state_age_s array, dropped count) of the controller records of a bag."""
    from ebac_ros.nodes import conversions as conv
    from mcap.reader import make_reader
    import numpy as np
    ages, dropped = [], []
    with open(bag, 'rb') as stream:
        for _, _, message in make_reader(stream).iter_messages(
                topics=['/ebac_controller/state']):
            ages.append(conv.state_age_s(message.data))
            dropped.append(conv.state_dropped(message.data))
    return np.array(ages), (int(dropped[-1] - dropped[0]) if dropped else 0)


def run_session(loop, seconds):
    """Run the launch's real-time session; return its figures."""
    import numpy as np
    env = bench_loop.ros_env('events')
    with tempfile.TemporaryDirectory() as out_dir, tempfile.TemporaryFile('w+') as sim_log:
        procs = {}
        try:
            procs, loop_name = bench_loop._session_procs('realtime', seconds, loop, True,
                                                         out_dir, env, sim_log)
            procs[loop_name].wait(timeout=seconds + 120.0)
            time.sleep(1.0)                       # the recorder takes what is queued
        finally:
            for proc in reversed(list(procs.values())):
                bench_loop.stop(proc)
        sim_log.seek(0)
        err = sim_log.read()
        bags = sorted(Path(out_dir).glob('**/*.mcap'))
        ages, dropped = _state_ages(bags[0]) if bags else (np.array([]), 0)
    figures = bench_loop.loop_figures(err)
    delay = DELAY_RE.search(err)
    age_ms = ages[np.isfinite(ages)] * 1e3
    return {
        'loop': loop, 'samples': figures['samples'], 'skipped': figures['skipped'],
        'records': int(age_ms.size), 'dropped_states': dropped,
        'state_age_p50_ms': float(np.percentile(age_ms, 50)) if age_ms.size else None,
        'state_age_p99_ms': float(np.percentile(age_ms, 99)) if age_ms.size else None,
        'state_age_max_ms': float(age_ms.max()) if age_ms.size else None,
        'applied_delay_p99_samples': int(delay.group(1)) if delay else None,
        'applied_delay_max_samples': int(delay.group(2)) if delay else None,
        'round_trip_p99_ms': figures.get('round_trip_p99_ms'),
    }


def main(argv=None):
    """Run the table; print it (and JSON with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--hogs', type=int, nargs='+', default=[0, 1, 2])
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    rows = []
    for hogs in args.hogs:
        procs = [bench_loop.start([sys.executable, '-c', HOG], bench_loop.ros_env(),
                                  stdout=subprocess.DEVNULL) for _ in range(hogs)]
        try:
            print(f'{hogs} hog(s): bare deadline loop {args.seconds:g} s ...', file=sys.stderr,
                  flush=True)
            bare = bench_loop.bare_loop(args.seconds)
            for loop in ('composed', 'separate'):
                print(f'{hogs} hog(s): {loop} session {args.seconds:g} s ...', file=sys.stderr,
                      flush=True)
                row = run_session(loop, args.seconds)
                row.update(hogs=hogs, baseline_bare_p99_ms=bare['p99_ms'],
                           baseline_bare_late_share=1.0 - bare['within_period_share'])
                if row['state_age_p99_ms'] is not None:
                    row['ratio_age_p99_to_bare_p99'] = row['state_age_p99_ms'] / max(
                        bare['p99_ms'], 1e-3)
                rows.append(row)
        finally:
            for proc in procs:
                bench_loop.stop(proc)
    header = ('hogs', 'loop', 'age p50 ms', 'age p99 ms', 'age max ms', 'dropped',
              'delay p99/max', 'bare p99 ms', 'p99 ratio')
    print(' | '.join(header))
    for r in rows:
        print(' | '.join(str(x) for x in (
            r['hogs'], r['loop'], _f(r['state_age_p50_ms']), _f(r['state_age_p99_ms']),
            _f(r['state_age_max_ms']), r['dropped_states'],
            f'{r["applied_delay_p99_samples"]}/{r["applied_delay_max_samples"]}',
            _f(r['baseline_bare_p99_ms']), _f(r.get('ratio_age_p99_to_bare_p99')))))
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


def _f(value):
    return '-' if value is None else f'{value:.3f}'


if __name__ == '__main__':
    sys.exit(main())
