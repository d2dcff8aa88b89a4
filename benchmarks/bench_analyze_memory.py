"""
Peak memory of ebac_analyze's analysis for 1, 5 and 10 minute bags: it must not grow.

Each analysis runs in a fresh interpreter (``ebac_analyze BAG --json --no-report --quiet``
through its ``main``) that reports its own peak resident set size
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``) when it is done.
Baseline (named): the 1-minute bag's peak; the ratio is 10-minute peak / 1-minute peak
(target < 1.3, ideally ~1). Also printed: the same process' peak after only importing the
analysis (the floor), and the bag sizes. The bags: the paper preset's sampled loop at 1 kHz with
a step every 2 s and the monitor at 100 Hz (see bench_analyze.py). The pole check is limited
to its default budget so the run stays short; it holds no per-message state either way.

Usage: python benchmarks/bench_analyze_memory.py [--minutes 1 5 10] [--keep DIR]
"""

import argparse
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time

from ebac_ros.tools.analysis.synthetic import periodic_bag

REPO = Path(__file__).resolve().parent.parent
IMPORT_ONLY = 'import ebac_ros.tools.analyze\nfrom ebac_ros.tools.analysis import output'
ANALYZE = ('from ebac_ros.tools.analyze import main\n'
           'main([{path!r}, "--json", "--no-report", "--quiet"])')


def child_env():
    """Return the environment of the child processes (this checkout first on the path)."""
    env = dict(os.environ)
    old = [env['PYTHONPATH']] if env.get('PYTHONPATH') else []
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + old)
    return env


def peak_rss_mb(code):
    """Run ``code`` in a fresh interpreter; return (its peak RSS in MB, seconds, stdout)."""
    wrapped = (f'{code}\nimport resource, sys\n'
               'print("MAXRSS_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, '
               'file=sys.stderr)')
    started = time.perf_counter()
    proc = subprocess.Popen([sys.executable, '-c', wrapped], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=child_env(), cwd=REPO)
    try:
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f'analysis failed ({proc.returncode}): {err.decode()[-2000:]}')
    line = [ln for ln in err.decode().splitlines() if ln.startswith('MAXRSS_KB')][-1]
    # Linux reports ru_maxrss in kB
    return int(line.split()[1]) / 1024.0, time.perf_counter() - started, out.decode()


def main():
    """Write the bags, measure each analysis' peak RSS, print the ratio."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--minutes', type=float, nargs='+', default=[1.0, 5.0, 10.0])
    parser.add_argument('--keep', type=Path, default=None, help='write the bags here')
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='bench_analyze_memory_'))
    try:
        floor, _, _ = peak_rss_mb(IMPORT_ONLY)
        print(f'floor (interpreter + analysis imports): {floor:.1f} MB', flush=True)
        peaks = []
        for minutes in args.minutes:
            path = (args.keep or tmp) / f'bench_{minutes:g}min.mcap'
            if path.exists():
                path.unlink()
            started = time.perf_counter()
            periodic_bag(path, 60.0 * minutes)
            write_s = time.perf_counter() - started
            peak, run_s, out = peak_rss_mb(ANALYZE.format(path=str(path)))
            doc = json.loads(out)
            peaks.append(peak)
            print(f'{minutes:4g} min: bag {path.stat().st_size / 1e6:6.1f} MB '
                  f'(written in {write_s:.1f} s), {doc["messages_read"]} messages, '
                  f'{len(doc["segments"])} segments, analysis {run_s:.1f} s, '
                  f'peak RSS {peak:.1f} MB ({peak - floor:+.1f} MB over the floor)', flush=True)
            if args.keep is None:
                path.unlink()
        ratio = peaks[-1] / peaks[0]
        print(f'RATIO peak RSS {args.minutes[-1]:g} min / {args.minutes[0]:g} min: {ratio:.3f} '
              f'(target < 1.3) {"PASS" if ratio < 1.3 else "FAIL"}')
        return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
