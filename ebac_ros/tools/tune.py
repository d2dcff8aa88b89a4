"""
``ebac_tune``: search E-BAC gains with the batch mode and compare with the best fixed gains.

Both searches run on the same loop, with the same budget of random sets, the same run length and
the same constraints (no overshoot above --max-overshoot, frozen-time poles stable at the start
and at the end of the step). The report says plainly which wins.

Examples
--------
ebac_tune --preset paper --sets 4000
ebac_tune --preset physical --sets 3000 --t-end 3 --json

"""

import argparse
from dataclasses import asdict, dataclass
import json
import math
import sys
import time
from typing import Dict, Optional, Sequence, Tuple

from ebac_ros.core import EbacParams, LoopModel, simulate_batch
from ebac_ros.core.errors import NoRealSolutionError
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
import numpy as np


@dataclass(frozen=True)
class Candidate:
    """One gain set and its metrics."""

    alpha: float
    beta: float
    k_pf: float
    k_vf: float
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float


def _frozen_margin(model: LoopModel, k_p: np.ndarray, k_v: np.ndarray, x3: float) -> np.ndarray:
    from ebac_ros.core.plant import psi
    psi_value = float(psi(x3))
    out = np.empty(k_p.size)
    for i, (kp, kv) in enumerate(zip(k_p, k_v)):
        out[i] = -np.max(np.linalg.eigvals(model.closed_loop_matrix(kp, kv, psi_value)).real)
    return out


def search(model: LoopModel, base: EbacParams, reference: float, sets: int,
           box: Dict[str, Tuple[float, float]], t_end_s: float, dt_s: float, substeps: int,
           max_overshoot_pct: float, law: str, seed: int = 0) -> Optional[Candidate]:
    """Return the fastest-settling admissible candidate of a random search, or None."""
    rng = np.random.default_rng(seed)
    draw = {k: rng.uniform(lo, hi, sets) for k, (lo, hi) in box.items()}
    if law == 'fixed':
        draw['alpha'] = np.zeros(sets)
        draw['beta'] = np.zeros(sets)
    kp0 = draw['k_pf'] * (1.0 + draw['alpha'] * reference ** 2) if law == 'ebac' else draw['k_pf']
    kv0 = draw['k_vf'] * np.exp(-draw['beta'] * reference ** 2) if law == 'ebac' else draw['k_vf']
    stable = _frozen_margin(model, kp0, kv0, 0.0) > 0.0
    ctl = base.with_changes(law=law)
    result = simulate_batch(model, ctl, draw['alpha'], draw['beta'], draw['k_pf'], draw['k_vf'],
                            t_end_s=t_end_s, dt_s=dt_s, reference=reference, substeps=substeps)
    ok = stable & ~result.failed & np.isfinite(result.settling_time_s) & \
        (result.overshoot_pct <= max_overshoot_pct)
    if not ok.any():
        return None
    order = np.argsort(np.where(ok, result.settling_time_s, np.inf))
    for i in order[:20]:
        if not ok[i]:
            break
        x3_end = float(result.final_output[i]) / float(draw['k_pf'][i])
        if _frozen_margin(model, draw['k_pf'][i:i + 1], draw['k_vf'][i:i + 1], x3_end)[0] > 0:
            return Candidate(float(draw['alpha'][i]), float(draw['beta'][i]),
                             float(draw['k_pf'][i]), float(draw['k_vf'][i]),
                             float(result.rise_time_s[i]), float(result.settling_time_s[i]),
                             float(result.overshoot_pct[i]))
    return None


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ebac_tune``."""
    parser = argparse.ArgumentParser(prog='ebac_tune', description=__doc__.splitlines()[1])
    parser.add_argument('--preset', default='paper')
    parser.add_argument('--sets', type=int, default=3000, help='random sets per search')
    parser.add_argument('--t-end', type=float, default=1.0)
    parser.add_argument('--dt', type=float, default=None, help='sample period (preset default)')
    parser.add_argument('--max-overshoot', type=float, default=0.01, help='percent')
    parser.add_argument('--gain-span', type=float, default=2.0,
                        help='search K_pf, K_vf within [x/span, x*span] of the preset values')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    preset = load_preset(args.preset)
    model = build_model(preset['joint_sim'])
    base = build_controller(preset['ebac_controller'])
    reference = build_profile(preset['ebac_controller']).final
    dt = args.dt or float(preset['joint_sim']['period_s'])
    span = args.gain_span
    box = {'alpha': (0.0, max(4.0, 2.0 * base.alpha)), 'beta': (0.0, max(4.0, 2.0 * base.beta)),
           'k_pf': (base.k_pf / span, base.k_pf * span),
           'k_vf': (base.k_vf / span, base.k_vf * span)}
    found = {}
    for law in ('ebac', 'fixed'):
        t0 = time.perf_counter()
        print(f'searching {args.sets} {law} sets ...', file=sys.stderr, flush=True)
        try:
            found[law] = search(model, base, reference, args.sets, box, args.t_end, dt,
                                int(preset['joint_sim']['substeps']), args.max_overshoot, law,
                                args.seed)
        except NoRealSolutionError as err:  # pragma: no cover - marked per set by the batch
            print(f'  {err}', file=sys.stderr)
            found[law] = None
        print(f'  done in {time.perf_counter() - t0:.1f} s', file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps({k: (asdict(v) if v else None) for k, v in found.items()}, indent=2))
        return 0
    print(f'Gain search on preset {args.preset!r}: {args.sets} random sets per law, '
          f'r = {reference:g}, {args.t_end:g} s, dt = {dt:g} s, overshoot <= '
          f'{args.max_overshoot:g} %, frozen poles stable at start and end')
    for law, cand in found.items():
        if cand is None:
            print(f'  {law:6s}: no admissible set found')
            continue
        print(f'  {law:6s}: alpha {cand.alpha:.3f}  beta {cand.beta:.3f}  K_pf {cand.k_pf:.4g}  '
              f'K_vf {cand.k_vf:.4g}  ->  rise {cand.rise_time_s:.4f} s  settling '
              f'{cand.settling_time_s:.4f} s  overshoot {cand.overshoot_pct:.4f} %')
    if found.get('ebac') and found.get('fixed'):
        e, f = found['ebac'], found['fixed']
        winner = 'E-BAC' if e.settling_time_s < f.settling_time_s else 'fixed gains'
        print(f'  faster settling: {winner} ({min(e.settling_time_s, f.settling_time_s):.4f} s '
              f'vs {max(e.settling_time_s, f.settling_time_s):.4f} s)')
        if not math.isclose(e.settling_time_s, f.settling_time_s):
            print('  apply with: ros2 param set /ebac_controller alpha '
                  f'{e.alpha:.3f} (and beta, k_pf, k_vf likewise; type doubles as 5.0)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
