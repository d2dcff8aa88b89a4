"""
Batch mode against one scipy solve_ivp run per gain set, at equal metric accuracy.

Baseline (named): ``scipy.integrate.solve_ivp`` of the same continuous loop, one call per gain
set, at the loosest tolerance whose rise/settling-time error against a tight Radau oracle is no
worse than the batch mode's. Both are timed in this run; the ratio is time per set.
Target: batch at least 100x faster per set.

Usage: python benchmarks/bench_batch.py [--sets 10000] [--sample 8] [--h 1e-3]
"""

import argparse
import math
import sys
import time

from ebac_ros.core import EbacParams, evaluate, simulate_batch, step_metrics
from ebac_ros.preset import build_model, load_preset
import numpy as np
from scipy.integrate import solve_ivp


def random_gains(n, seed=1):
    """Return n gain sets spread around the paper's (alpha, beta, K_pf, K_vf)."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(0.5, 3.0, n), rng.uniform(0.2, 2.0, n), rng.uniform(55.0, 90.0, n),
            rng.uniform(4.0, 7.0, n))


def solve_one(model, params, t_grid, method, rtol, atol):
    """Return (y on t_grid, wall time) of one solve_ivp run of the ideal continuous loop."""
    a, b_v, b_d, c3, c4, _ = model.ideal_realization()

    def rhs(_t, w):
        x3 = c3 @ w
        out = evaluate(params, 1.0, x3, c4 @ w)
        return a @ w + b_v * float(out.v) + b_d * (x3 - math.sin(x3))

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, t_grid[-1]), np.zeros(a.shape[0]), method=method, t_eval=t_grid,
                    rtol=rtol, atol=atol)
    out = evaluate(params, 1.0, sol.y.T @ c3, sol.y.T @ c4)
    return np.asarray(out.y), time.perf_counter() - t0


def metric_error(metrics, oracle):
    """Return the worst relative error of rise and settling time against the oracle."""
    return max(max(abs(m[0] / o[0] - 1.0), abs(m[1] / o[1] - 1.0))
               for m, o in zip(metrics, oracle))


def main():
    """Run the benchmark and print the ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--sets', type=int, default=10000)
    parser.add_argument('--sample', type=int, default=8, help='sets timed with solve_ivp')
    parser.add_argument('--h', type=float, default=5e-3,
                        help='batch RK4 step = common output grid of all three (s)')
    args = parser.parse_args()
    model = build_model(load_preset('paper')['joint_sim'])
    base = EbacParams()
    gains = random_gains(args.sets)
    t_grid = np.linspace(0.0, 1.0, int(round(1.0 / args.h)) + 1)

    print(f'batch mode: {args.sets} gain sets, 1 s each, RK4 h = {args.h:g} s ...', flush=True)
    t0 = time.perf_counter()
    batch = simulate_batch(model, base, *gains, dt_s=args.h, mode='continuous')
    batch_s = time.perf_counter() - t0
    batch_per_set = batch_s / args.sets
    print(f'  {batch_s:.2f} s total, {1e3 * batch_per_set:.3f} ms per set', flush=True)

    ok = np.nonzero(~batch.failed)[0]
    print(f'  {args.sets - ok.size} sets left the real branch of the error equation',
          flush=True)
    sample = [int(i) for i in ok[:args.sample]]
    params = [EbacParams(alpha=gains[0][i], beta=gains[1][i], k_pf=gains[2][i],
                         k_vf=gains[3][i]) for i in sample]
    print(f'oracle: Radau rtol 1e-11 on {args.sample} sets ...', flush=True)
    oracle = []
    for p in params:
        y, _ = solve_one(model, p, t_grid, 'Radau', 1e-11, 1e-14)
        m = step_metrics(t_grid, y)
        oracle.append((m.rise_time_s, m.settling_time_s))
    batch_err = metric_error([(batch.rise_time_s[i], batch.settling_time_s[i]) for i in sample],
                             oracle)
    print(f'  batch metric error vs oracle: {batch_err:.2e}', flush=True)

    best = None
    for method in ('RK45', 'DOP853', 'LSODA', 'Radau'):
        for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
            try:
                runs = [solve_one(model, p, t_grid, method, rtol, rtol * 1e-3) for p in params]
            except ArithmeticError:
                continue  # a loose step left the real branch of the error equation
            err = metric_error([(step_metrics(t_grid, y).rise_time_s,
                                 step_metrics(t_grid, y).settling_time_s) for y, _ in runs],
                               oracle)
            if err <= batch_err:
                per_set = sum(s for _, s in runs) / len(runs)
                print(f'  solve_ivp {method:6s} rtol {rtol:.0e}: error {err:.2e}, '
                      f'{1e3 * per_set:.2f} ms per set', flush=True)
                if best is None or per_set < best[2]:
                    best = (method, rtol, per_set)
                break
    if best is None:
        print('no solve_ivp setting reached the batch accuracy', file=sys.stderr)
        return 1
    ratio = best[2] / batch_per_set
    print(f'baseline: solve_ivp {best[0]} rtol {best[1]:.0e}, one run per set, '
          f'{1e3 * best[2]:.2f} ms per set')
    print(f'batch: {1e3 * batch_per_set:.3f} ms per set')
    print(f'RATIO batch speed-up per set at equal metric accuracy: {ratio:.0f}x '
          f'(target >= 100x) {"PASS" if ratio >= 100 else "FAIL"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
