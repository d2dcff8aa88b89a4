"""
``ebac_tune``: search E-BAC gains with the batch mode and compare with the best fixed gains.

Both search the sampled loop the nodes run (preset ``effort_limit``) with the same sets from
``--seed`` and constraints (overshoot, frozen poles stable at both ends); the report says who wins.
``--out FILE.yaml`` writes FILE.yaml (E-BAC) and FILE_fixed.yaml (the fixed pair) as params
files at full precision (one law per file). ``--workers`` processes simulate the sets in
chunks; the result does not depend on their number.

Examples
--------
ebac_tune --preset paper --sets 4000 --out tuned_paper.yaml
ebac_tune --preset physical --sets 3000 --t-end 3 --json

"""

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
from dataclasses import asdict, dataclass
import json
import math
import multiprocessing
import os
from pathlib import Path
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from ebac_ros.core import EbacParams, LoopModel, simulate_batch, simulate_sampled, StepProfile
from ebac_ros.core.plant import psi
from ebac_ros.core.simulate import BatchResult
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
import numpy as np

LAWS = ('ebac', 'fixed')
#: Sets per simulated chunk at most: the batch runs a chunk of 1000 sets some 1.3x faster per
#: set than chunks of 500, and a chunk is the unit of progress and of work for a worker.
CHUNK_SETS = 1000
#: Candidates, fastest first, whose end-of-step poles are checked before giving up.
END_CHECKS = 20


@dataclass(frozen=True)
class Candidate:
    """
    One gain set and its metrics on the sampled loop.

    Attributes
    ----------
    alpha, beta, k_pf, k_vf
        The gains (alpha = beta = 0 for the fixed law).
    rise_time_s, settling_time_s, overshoot_pct, final_output
        Step metrics of the batch run (the search's prediction of a lockstep run).
    law
        ``'ebac'`` or ``'fixed'``.
    peak_effort
        max |v| of the run (drive input units), after the effort limit.
    margin_start_rad_s, margin_end_rad_s
        Stability margin -max Re(p) of the frozen loop at the start and at the end of the step.

    """

    alpha: float
    beta: float
    k_pf: float
    k_vf: float
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    final_output: float = math.nan
    law: str = 'ebac'
    peak_effort: float = math.nan
    margin_start_rad_s: float = math.nan
    margin_end_rad_s: float = math.nan

    def params(self, base: EbacParams) -> EbacParams:
        """Return ``base`` (laws, effort limit) with this candidate's law and gains."""
        return base.with_changes(law=self.law, alpha=self.alpha, beta=self.beta,
                                 k_pf=self.k_pf, k_vf=self.k_vf)


@dataclass(frozen=True)
class SearchSetup:
    """What both searches share: loop, laws and limit, step, run length, constraints."""

    model: LoopModel
    base: EbacParams
    reference: float
    t_end_s: float
    dt_s: float
    substeps: int
    max_overshoot_pct: float


def frozen_margins(model: LoopModel, k_p: np.ndarray, k_v: np.ndarray,
                   x3: np.ndarray) -> np.ndarray:
    """
    Return -max Re(p) of the frozen realizable loop for each (K_p, K_v, x3) (vectorised).

    Notes
    -----
    Dynamic pole motion (Section 4.2): psi = sin(x3)/x3 and the gains frozen, the poles are the
    eigenvalues of A(psi) - B_v [0 0 K_p K_v ...]. The paper preset's cancelled plant pair is
    among them; it is stable, so it only caps the margin at 0.868 rad/s, never flips its sign.

    """
    k_p, k_v, x3 = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float))
                                         for a in (k_p, k_v, x3)))
    b_v = model.augmented()[1]
    stack = np.empty((k_p.size,) + model.augmented()[0].shape)
    psi_values = psi(x3)
    for psi_value in np.unique(psi_values):   # one matrix A(psi) per distinct psi
        sel = psi_values == psi_value
        gain_rows = np.zeros((int(sel.sum()), stack.shape[1]))
        gain_rows[:, 2], gain_rows[:, 3] = k_p[sel], k_v[sel]
        stack[sel] = model.frozen_matrix(float(psi_value))[None] - \
            b_v[None, :, None] * gain_rows[:, None, :]
    return np.asarray(-np.linalg.eigvals(stack).real.max(axis=1), dtype=float)


def draw_sets(box: Mapping[str, Tuple[float, float]], sets: int, law: str,
              seed: int) -> Dict[str, np.ndarray]:
    """Return ``sets`` random gain sets, uniform in ``box`` (the same draws for any worker)."""
    rng = np.random.default_rng(seed)
    draw = {k: rng.uniform(lo, hi, sets) for k, (lo, hi) in box.items()}
    if law == 'fixed':
        draw['alpha'] = np.zeros(sets)
        draw['beta'] = np.zeros(sets)
    return draw


def _simulate_chunk(setup: SearchSetup, law: str, gains: Tuple[np.ndarray, ...]) -> BatchResult:
    """Simulate one chunk of sets (runs in a worker process)."""
    return simulate_batch(setup.model, setup.base.with_changes(law=law), *gains,
                          t_end_s=setup.t_end_s, dt_s=setup.dt_s, reference=setup.reference,
                          substeps=setup.substeps)


def _chunks(sets: int, workers: int) -> List[slice]:
    # At least one chunk per worker, none above CHUNK_SETS, all about the same size.
    count = max(workers, math.ceil(sets / CHUNK_SETS), 1)
    edges = np.linspace(0, sets, count + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _pool_context() -> Any:
    """
    Return fork where it is safe (no other Python thread, as from the command line), else spawn.

    A spawned worker imports numpy and scipy again, 2-4 s on the loaded 2-core machine, which
    is most of a default search; a forked one starts at once. Forking a process whose other
    threads may hold locks (a test's executor, a node host) can deadlock the child: spawn then.
    OpenBLAS's own threads are safe to fork (it re-creates its pool in the child).
    """
    methods = multiprocessing.get_all_start_methods()
    if 'fork' in methods and threading.active_count() == 1:
        return multiprocessing.get_context('fork')
    return multiprocessing.get_context('spawn')


def simulate_sets(setup: SearchSetup, draws: Mapping[str, Mapping[str, np.ndarray]],
                  workers: int = 1,
                  progress: Optional[Callable[[str, int, int], None]] = None
                  ) -> Dict[str, BatchResult]:
    """
    Return the batch result of every law's sets, simulated in chunks by ``workers`` processes.

    ``progress(law, done, total)`` is called after each chunk. Each set's result is that of
    :func:`simulate_batch` on the set alone: sets do not interact, so chunks do not change it.
    """
    jobs = [(law, sl) for law in draws for sl in _chunks(len(draws[law]['k_pf']), workers)]
    parts: Dict[Tuple[str, int], BatchResult] = {}
    done = dict.fromkeys(draws, 0)

    def gains(law: str, sl: slice) -> Tuple[np.ndarray, ...]:
        return tuple(draws[law][k][sl] for k in ('alpha', 'beta', 'k_pf', 'k_vf'))

    def finished(law: str, sl: slice, result: BatchResult) -> None:
        parts[(law, sl.start)] = result
        done[law] += sl.stop - sl.start
        if progress is not None:
            progress(law, done[law], len(draws[law]['k_pf']))

    if workers <= 1:
        for law, sl in jobs:
            finished(law, sl, _simulate_chunk(setup, law, gains(law, sl)))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=_pool_context()) as pool:
            futures = {pool.submit(_simulate_chunk, setup, law, gains(law, sl)): (law, sl)
                       for law, sl in jobs}
            for future in as_completed(futures):
                finished(*futures[future], future.result())
    out = {}
    for law in draws:
        pieces = [parts[key] for key in sorted(k for k in parts if k[0] == law)]
        out[law] = BatchResult(*(np.concatenate([getattr(p, f) for p in pieces])
                                 for f in ('rise_time_s', 'settling_time_s', 'overshoot_pct',
                                           'final_output', 'failed')))
    return out


def select(setup: SearchSetup, law: str, draw: Mapping[str, np.ndarray],
           result: BatchResult) -> Optional[Candidate]:
    """
    Return the fastest-settling admissible set of a searched law, or None.

    Admissible: the error equation kept its real root, the run settled, overshoot <= the
    limit, and the frozen loop is stable with the gains at the start (e = r, x3 = 0) and at
    the end of the step (the final error; x3 = y / K_p(e), eq. (7)).
    """
    ctl = setup.base.with_changes(law=law)
    r = setup.reference
    kp0 = ctl.kp.value(np.full_like(draw['k_pf'], r), draw['k_pf'], draw['alpha'])
    kv0 = ctl.kv.value(np.full_like(draw['k_vf'], r), draw['k_vf'], draw['beta'])
    start = frozen_margins(setup.model, kp0, kv0, np.zeros_like(kp0))
    ok = (start > 0.0) & ~result.failed & np.isfinite(result.settling_time_s) & \
        (result.overshoot_pct <= setup.max_overshoot_pct)
    order = np.argsort(np.where(ok, result.settling_time_s, np.inf))
    for i in order[:END_CHECKS]:
        if not ok[i]:
            break
        y_end = float(result.final_output[i])
        e_end = r - y_end
        kp_end = float(ctl.kp.value(e_end, draw['k_pf'][i], draw['alpha'][i]))
        kv_end = float(ctl.kv.value(e_end, draw['k_vf'][i], draw['beta'][i]))
        end = float(frozen_margins(setup.model, kp_end, kv_end, y_end / kp_end)[0])
        if end > 0.0:
            cand = Candidate(float(draw['alpha'][i]), float(draw['beta'][i]),
                             float(draw['k_pf'][i]), float(draw['k_vf'][i]),
                             float(result.rise_time_s[i]), float(result.settling_time_s[i]),
                             float(result.overshoot_pct[i]), y_end, law,
                             margin_start_rad_s=float(start[i]), margin_end_rad_s=end)
            run = simulate_sampled(setup.model, cand.params(setup.base), setup.t_end_s,
                                   setup.dt_s, StepProfile(final=r), substeps=setup.substeps)
            return Candidate(**{**asdict(cand), 'peak_effort': float(np.max(np.abs(run.v)))})
    return None


def search(model: LoopModel, base: EbacParams, reference: float, sets: int,
           box: Dict[str, Tuple[float, float]], t_end_s: float, dt_s: float, substeps: int,
           max_overshoot_pct: float, law: str, seed: int = 0,
           workers: int = 1) -> Optional[Candidate]:
    """Return the fastest-settling admissible candidate of one law's random search, or None."""
    setup = SearchSetup(model, base, reference, t_end_s, dt_s, substeps, max_overshoot_pct)
    draw = draw_sets(box, sets, law, seed)
    return select(setup, law, draw, simulate_sets(setup, {law: draw}, workers)[law])


def fixed_path(out: Path) -> Path:
    """Return the fixed pair's file beside ``out``: tuned.yaml -> tuned_fixed.yaml."""
    return out.with_name(f'{out.stem}_fixed{out.suffix}')


def params_yaml(cand: Candidate, header: Sequence[str]) -> str:
    """
    Return a ROS 2 params file with the candidate's law and gains for ebac_controller.

    Full-precision floats (PyYAML writes repr, which the nodes parse back to the same double),
    each a float even when whole (``70.0``), since the nodes refuse an int for a double.
    """
    import yaml
    block: Dict[str, Any] = {'law': cand.law}
    if cand.law == 'ebac':
        block.update(alpha=float(cand.alpha), beta=float(cand.beta))
    block.update(k_pf=float(cand.k_pf), k_vf=float(cand.k_vf))
    # /**/: the gains apply to the controller in any namespace (an arm's, too).
    text = yaml.safe_dump({'/**/ebac_controller': {'ros__parameters': block}}, sort_keys=False)
    return ''.join(f'# {line}\n'.rstrip(' ') if line else '#\n' for line in header) + text


def tuned_figure(path: Path, setup: SearchSetup, found: Mapping[str, Candidate],
                 title: str) -> Path:
    """Write y(t) and the command v(t) of the tuned candidates (sampled loop) to ``path``."""
    from ebac_ros.tools.figures import _save, plt
    fig, (ax_y, ax_v) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    labels = {'ebac': 'tuned E-BAC', 'fixed': 'tuned fixed gains'}
    for law, cand in found.items():
        run = simulate_sampled(setup.model, cand.params(setup.base), setup.t_end_s, setup.dt_s,
                               StepProfile(final=setup.reference), substeps=setup.substeps)
        label = (f'{labels[law]}: settling {cand.settling_time_s:.3f} s, '
                 f'peak |v| {cand.peak_effort:.3g}')
        ax_y.plot(run.t, run.y, label=label)
        ax_v.plot(run.t, run.v, label=labels[law])
    ax_y.axhline(setup.reference, color='k', ls=':', lw=1, label='r')
    ax_y.set_ylabel('y = K_p(e) x3')
    ax_y.set_title(title)
    ax_y.grid(True)
    ax_y.legend(loc='lower right', fontsize=8)
    limit = setup.base.effort_limit
    peak = max(cand.peak_effort for cand in found.values())
    if limit <= 10.0 * peak:
        for sign in (1.0, -1.0):
            ax_v.axhline(sign * limit, color='tab:red', ls='--', lw=0.8,
                         label=f'effort limit {limit:g}' if sign > 0 else None)
    else:   # far off the scale of the run (the paper preset has none that matters)
        ax_v.plot([], [], ' ', label=f'effort limit {limit:g} (off scale)')
    # the steps settle well before a long run ends: show three settling times of the slower
    ax_v.set_xlim(0.0, min(setup.t_end_s, 3.0 * max(c.settling_time_s for c in found.values())))
    ax_v.set_xlabel('t (s)')
    ax_v.set_ylabel('command v (drive input)')
    ax_v.grid(True)
    ax_v.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, path)


def _default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ebac_tune``."""
    parser = argparse.ArgumentParser(prog='ebac_tune', description=__doc__.splitlines()[1])
    parser.add_argument('--preset', default='paper')
    parser.add_argument('--sets', type=int, default=3000, help='random sets per search')
    parser.add_argument('--t-end', type=float, default=1.0,
                        help='run length (s); the live check needs the same ebac_demo --duration')
    parser.add_argument('--dt', type=float, default=None, help='sample period (preset default)')
    parser.add_argument('--max-overshoot', type=float, default=0.01, help='percent')
    parser.add_argument('--gain-span', type=float, default=2.0,
                        help='search K_pf, K_vf within [x/span, x*span] of the preset values')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--workers', type=int, default=_default_workers(),
                        help='worker processes (default: the CPUs this process may use)')
    parser.add_argument('--out', type=Path, default=None,
                        help='write FILE.yaml (E-BAC) and FILE_fixed.yaml (fixed pair) params')
    parser.add_argument('--figure', type=Path, default=None,
                        help='write a PNG of both tuned step responses and commands')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    if args.sets < 1 or args.workers < 1:
        parser.error('--sets and --workers must be >= 1')
    if args.out is not None and args.out.suffix not in ('.yaml', '.yml'):
        parser.error('--out must end in .yaml (the nodes and ebac_demo load params files)')
    preset = load_preset(args.preset)
    base = build_controller(preset['ebac_controller'])
    dt = args.dt or float(preset['joint_sim']['period_s'])
    setup = SearchSetup(model=build_model(preset['joint_sim']), base=base,
                        reference=build_profile(preset['ebac_controller']).final,
                        t_end_s=args.t_end, dt_s=dt, substeps=int(preset['joint_sim']['substeps']),
                        max_overshoot_pct=args.max_overshoot)
    span = args.gain_span
    box = {'alpha': (0.0, max(4.0, 2.0 * base.alpha)), 'beta': (0.0, max(4.0, 2.0 * base.beta)),
           'k_pf': (base.k_pf / span, base.k_pf * span),
           'k_vf': (base.k_vf / span, base.k_vf * span)}
    draws = {law: draw_sets(box, args.sets, law, args.seed) for law in LAWS}
    t0 = time.perf_counter()
    print(f'searching {args.sets} sets per law ({", ".join(LAWS)}), {args.t_end:g} s each, '
          f'on {args.workers} worker(s) ...', file=sys.stderr, flush=True)

    def progress(law: str, done: int, total: int) -> None:
        print(f'  {law}: {done}/{total} sets ({time.perf_counter() - t0:.1f} s)',
              file=sys.stderr, flush=True)

    results = simulate_sets(setup, draws, args.workers, progress)
    found = {law: select(setup, law, draws[law], results[law]) for law in LAWS}
    elapsed_s = time.perf_counter() - t0
    print(f'  done in {elapsed_s:.1f} s', file=sys.stderr, flush=True)

    files: Dict[str, str] = {}
    if args.out is not None:
        command = 'ebac_tune ' + ' '.join(sys.argv[1:] if argv is None else argv)
        for law, cand in found.items():
            if cand is None:
                continue
            path = args.out if law == 'ebac' else fixed_path(args.out)
            header = [f'{"E-BAC" if law == "ebac" else "Fixed"} gains tuned by: {command}',
                      f'preset {args.preset}, r = {setup.reference:g}, {args.t_end:g} s, '
                      f'dt = {dt:g} s, effort limit {base.effort_limit:g}; predicted: rise '
                      f'{cand.rise_time_s:.4f} s, settling {cand.settling_time_s:.4f} s,',
                      f'overshoot {cand.overshoot_pct:.4f} %, peak |v| {cand.peak_effort:.4g}.',
                      f'Run: ebac_demo --preset {args.preset} --params-file {path.name} '
                      f'--duration {args.t_end:g}', '']
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(params_yaml(cand, header), encoding='utf-8')
            files[law] = str(path)
            print(f'  wrote {path}', file=sys.stderr)
    if args.figure is not None and all(found.values()):
        tuned_figure(args.figure, setup, found,
                     f'Tuned gains, preset {args.preset}: E-BAC against fixed, same budget')
        print(f'  wrote {args.figure}', file=sys.stderr)
    missing = [law for law, cand in found.items() if cand is None]

    if args.json:
        run = {'preset': args.preset, 'sets': args.sets, 'seed': args.seed,
               't_end_s': args.t_end, 'dt_s': dt, 'reference': setup.reference,
               'max_overshoot_pct': args.max_overshoot, 'effort_limit': base.effort_limit,
               'workers': args.workers, 'elapsed_s': elapsed_s, 'files': files}
        out: Dict[str, Any] = {k: (asdict(v) if v else None) for k, v in found.items()}
        out['run'] = run
        print(json.dumps(out, indent=2))
        return 1 if missing else 0
    print(f'Gain search on preset {args.preset!r}: {args.sets} random sets per law, '
          f'r = {setup.reference:g}, {args.t_end:g} s, dt = {dt:g} s, effort limit '
          f'{base.effort_limit:g}, overshoot <= {args.max_overshoot:g} %, frozen poles stable '
          'at start and end')
    for law, cand in found.items():
        if cand is None:
            print(f'  {law:6s}: no admissible set found')
            continue
        print(f'  {law:6s}: alpha {cand.alpha:.3f}  beta {cand.beta:.3f}  K_pf {cand.k_pf:.4g}  '
              f'K_vf {cand.k_vf:.4g}  ->  rise {cand.rise_time_s:.4f} s  settling '
              f'{cand.settling_time_s:.4f} s  overshoot {cand.overshoot_pct:.4f} %  peak |v| '
              f'{cand.peak_effort:.4g}')
    if not missing:
        e, f = found['ebac'], found['fixed']
        winner = 'E-BAC' if e.settling_time_s < f.settling_time_s else 'fixed gains'
        print(f'  faster settling: {winner} ({min(e.settling_time_s, f.settling_time_s):.4f} s '
              f'vs {max(e.settling_time_s, f.settling_time_s):.4f} s)')
    if files:
        print('  run live with: ' + '; '.join(
            f'ebac_demo --preset {args.preset} --params-file {p} --duration {args.t_end:g}'
            for p in files.values()))
    elif not missing and not math.isclose(found['ebac'].settling_time_s,
                                          found['fixed'].settling_time_s):
        print('  apply with: ros2 param set /ebac_controller alpha '
              f'{found["ebac"].alpha:.3f} (and beta, k_pf, k_vf likewise; type doubles as 5.0)')
    return 1 if missing else 0


if __name__ == '__main__':
    sys.exit(main())
