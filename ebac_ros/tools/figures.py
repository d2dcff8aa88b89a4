"""
Figures like the paper's Figs. 10-13, from any run's time series (simulated or recorded).

A series may carry a ``run`` column (the analysis' runs of a bag): each run is drawn as its own
line from t = 0 of that run, never joined to the next. Every axis is labelled with its unit
(y, r and e in output units, x3 in rad: ``docs/model.md``), the pole maps have a colour bar,
and change markers are numbered at staggered heights and listed under the plot.
"""

from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import matplotlib
matplotlib.use('Agg')
from matplotlib.lines import Line2D  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402

T_LABEL = 't from the start of the run (s)'
Y_LABEL = 'y = K_p(e) x3 (output units)'
GAINS_LABEL = 'K_p (output/rad), 10 K_v (output s/rad)'
E_LABEL = 'error e = r - y (output units)'
FREQ_LABEL = 'frequency (rad/s)'
#: Markers closer than this fraction of the time axis go to the next height.
MARKER_SPACING = 0.04
MARKER_LEVELS = 4
_COLOURS = plt.rcParams['axes.prop_cycle'].by_key()['color']


def colour(k: int) -> str:
    """Return the k-th colour of the cycle (a run, or a bag in a comparison)."""
    return _COLOURS[k % len(_COLOURS)]


def width(k: int, n: int) -> float:
    """Return the line width of the k-th of n lines: the first widest, so equal ones show."""
    return 1.5 + (2.0 * (n - 1 - k) / (n - 1) if n > 1 else 0.0)


def run_pieces(series: Dict[str, Any]) -> Iterator[Tuple[int, np.ndarray]]:
    """Yield (run, row mask) of each run in ``series['run']`` (one run 0 without it)."""
    t = np.asarray(series['t'], dtype=float)
    runs = series.get('run')
    if runs is None:
        yield 0, np.ones(len(t), dtype=bool)
        return
    runs = np.asarray(runs, dtype=float)
    for run in np.unique(runs[np.isfinite(runs)]):
        yield int(run), runs == run


def _save(fig: Any, path: Path, rect: Optional[Sequence[float]] = None) -> Path:
    """Lay ``fig`` out (within ``rect``), write it to ``path`` (PNG, 110 dpi), close it."""
    if rect is None:
        fig.tight_layout()
    else:
        fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _levels(times: Sequence[float], span: float) -> List[int]:
    """Return a height level per marker so that markers close in time do not share one."""
    levels: List[int] = []
    last_at: Dict[int, float] = {}
    for time_s in times:
        level = 0
        while level < MARKER_LEVELS - 1 and time_s - last_at.get(level, -np.inf) \
                < MARKER_SPACING * span:
            level += 1
        last_at[level] = time_s
        levels.append(level)
    return levels


def _mark(axes: Sequence[Any], markers: Sequence[Tuple[float, str]], span: float
          ) -> List[Any]:
    """Draw numbered vertical markers on ``axes``; return legend handles with their labels."""
    order = sorted(range(len(markers)), key=lambda i: markers[i][0])
    levels = _levels([markers[i][0] for i in order], span)
    handles = []
    for number, (i, level) in enumerate(zip(order, levels), start=1):
        time_s, label = markers[i]
        for ax in axes:
            ax.axvline(time_s, color='tab:red', lw=0.8, ls='--')
        axes[0].annotate(str(number), (time_s, 0.97 - 0.07 * level),
                         xycoords=('data', 'axes fraction'), xytext=(2, 0),
                         textcoords='offset points', fontsize=7, color='tab:red', va='top',
                         bbox={'boxstyle': 'round,pad=0.1', 'fc': 'white', 'ec': 'none',
                               'alpha': 0.8})
        handles.append(Line2D([], [], color='tab:red', ls='--', lw=0.8,
                              label=f'{number}: t = {time_s:.3f} s, {label}'))
    return handles


def _legend_below(fig: Any, handles: Sequence[Any]) -> Optional[Sequence[float]]:
    """Put the marker list under the axes; return the layout rectangle that leaves room."""
    if not handles:
        return None
    ncol = 2 if len(handles) > 4 else 1
    rows = (len(handles) + ncol - 1) // ncol
    fig.legend(handles=list(handles), loc='lower left', ncol=ncol, fontsize=7, frameon=False,
               title='configuration changes', title_fontsize=7)
    height_in = fig.get_size_inches()[1]
    return (0.0, min(0.5, (0.35 + 0.17 * rows) / height_in), 1.0, 1.0)


def response_figure(path: Path, runs: Dict[str, Dict[str, ArrayLike]], title: str,
                    xlabel: str = T_LABEL) -> Path:
    """Fig. 10: output y(t) and the gains of one or more series (a colour each)."""
    return marked_response_figure(path, runs, title, (), xlabel)


def marked_response_figure(path: Path, runs: Dict[str, Dict[str, ArrayLike]], title: str,
                           markers: Sequence[Tuple[float, str]], xlabel: str = T_LABEL
                           ) -> Path:
    """
    Fig. 10 with numbered vertical markers at given times (the configuration changes of a bag).

    One series: a colour per run (``run`` column); several (a comparison): a colour per
    series, each with its own r, the first drawn widest so that equal curves stay visible.
    Every run is its own line from its start.
    """
    fig, (ax_y, ax_g) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    several = len(runs) > 1
    t_max = 0.0
    for j, (label, series) in enumerate(runs.items()):
        pieces = list(run_pieces(series))
        for n, (k, mask) in enumerate(pieces):
            c = colour(j if several else k)
            lw = width(j, len(runs)) if several else width(n, len(pieces))
            name = label if several else (f'run {k}' if len(pieces) > 1 else label)
            first = k == pieces[0][0]
            t = np.asarray(series['t'], dtype=float)[mask]
            if len(t):
                t_max = max(t_max, float(np.nanmax(t)))
            ax_y.plot(t, np.asarray(series['y'])[mask], color=c, gid=f'y {label} run {k}',
                      lw=lw, label=name if (first or not several) else None)
            ax_y.plot(t, np.asarray(series['r'])[mask], color=c, ls=':', lw=1,
                      gid=f'r {label} run {k}',
                      label=(f'r {name}' if several else 'r') if first else None)
            ax_g.plot(t, np.asarray(series['k_p'])[mask], color=c, gid=f'k_p {label} run {k}',
                      lw=lw, label=f'K_p {name}' if (first or not several) else None)
            ax_g.plot(t, np.asarray(series['k_v'])[mask] * 10.0, '--', color=c, lw=lw,
                      gid=f'k_v {label} run {k}',
                      label=f'10 K_v {name}' if (first or not several) else None)
    handles = _mark((ax_y, ax_g), markers, t_max or 1.0)
    ax_y.set_ylabel(Y_LABEL)
    ax_y.set_title(title, fontsize=10)
    ax_y.grid(True)
    ax_y.legend(loc='lower right', fontsize=7, ncol=2 if len(ax_y.lines) > 8 else 1)
    ax_g.set_xlabel(xlabel)
    ax_g.set_ylabel(GAINS_LABEL)
    ax_g.grid(True)
    ax_g.legend(fontsize=7, loc='upper right', ncol=2 if len(ax_g.lines) > 8 else 1)
    return _save(fig, path, _legend_below(fig, handles))


def bandwidth_figure(path: Path, t: ArrayLike, bandwidth: ArrayLike, bandwidth_3db: ArrayLike,
                     wn: ArrayLike, title: str,
                     markers: Sequence[Tuple[float, str]] = (),
                     runs: Optional[ArrayLike] = None) -> Path:
    """Fig. 12: bandwidth (eq. 5 and exact -3 dB) and omega_n of the frozen loop, per run."""
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    series = {'t': t, 'run': runs}
    pieces = list(run_pieces(series))
    t_a = np.asarray(t, dtype=float)
    for k, mask in pieces:
        c = colour(k)
        name = f' run {k}' if len(pieces) > 1 else ''
        ax.plot(t_a[mask], np.asarray(bandwidth)[mask], color=c, gid=f'bandwidth run {k}',
                label=f'bandwidth eq. (5){name}')
        ax.plot(t_a[mask], np.asarray(bandwidth_3db)[mask], '-.', color=c, alpha=0.7,
                label=f'bandwidth -3 dB{name}')
        ax.plot(t_a[mask], np.asarray(wn)[mask], '--', color=c, label=f'omega_n{name}')
    handles = _mark((ax,), markers, float(np.nanmax(t_a)) if len(t_a) else 1.0)
    ax.set_xlabel(T_LABEL)
    ax.set_ylabel(FREQ_LABEL)
    ax.set_title(title, fontsize=10)
    ax.grid(True)
    ax.legend(fontsize=7, ncol=2 if len(pieces) > 1 else 1)
    return _save(fig, path, _legend_below(fig, handles))


def gains_figure(path: Path, t: ArrayLike, e: ArrayLike, k_p: ArrayLike, k_v: ArrayLike,
                 title: str, runs: Optional[ArrayLike] = None) -> Path:
    """Gain trajectories K_p(e), K_v(e): against time (a line per run) and against the error."""
    fig, (ax_t, ax_e) = plt.subplots(1, 2, figsize=(11, 4.4))
    pieces = list(run_pieces({'t': t, 'run': runs}))
    t_a = np.asarray(t, dtype=float)
    for n, (k, mask) in enumerate(pieces):
        c = colour(k)
        name = f' run {k}' if len(pieces) > 1 else ''
        lw = width(n, len(pieces))
        ax_t.plot(t_a[mask], np.asarray(k_p)[mask], color=c, gid=f'k_p run {k}', lw=lw,
                  label=f'K_p{name}')
        ax_t.plot(t_a[mask], np.asarray(k_v)[mask] * 10.0, '--', color=c, gid=f'k_v run {k}',
                  lw=lw, label=f'10 K_v{name}')
        ax_e.scatter(np.asarray(e)[mask], np.asarray(k_p)[mask], s=5, color=c, marker='o',
                     label=f'K_p{name}')
        ax_e.scatter(np.asarray(e)[mask], np.asarray(k_v)[mask] * 10.0, s=5, color=c,
                     marker='x', label=f'10 K_v{name}')
    ax_t.set_xlabel(T_LABEL)
    ax_t.set_ylabel(GAINS_LABEL)
    ax_t.set_title(title, fontsize=10)
    ax_t.grid(True)
    ax_t.legend(fontsize=7)
    ax_e.set_xlabel(E_LABEL)
    ax_e.set_ylabel(GAINS_LABEL)
    ax_e.set_title('against the error (Table 1 gain laws)', fontsize=10)
    ax_e.grid(True)
    ax_e.legend(fontsize=7)
    return _save(fig, path)


def pole_map_figure(path: Path, t: ArrayLike, poles: Sequence[np.ndarray], title: str,
                    zeros: ArrayLike = ()) -> Path:
    """Fig. 11a: dynamic pole motion in the s-plane, coloured by the time from the run start."""
    fig, (ax_all, ax_dom) = plt.subplots(1, 2, figsize=(12, 5), layout='constrained')
    t_a = np.asarray(t, dtype=float)
    finite = t_a[np.isfinite(t_a)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    # one scatter per axes: every pole with its time (no line: a decimated branch or a run
    # after a reset would be joined by chords that are no pole motion)
    points = [(complex(p), t_a[k]) for k, ps in enumerate(poles)
              for p in np.asarray(ps, dtype=complex) if abs(p) < 1e3]
    dominant = [(complex(p), t_a[k]) for k, ps in enumerate(poles)
                for p in np.asarray(ps, dtype=complex)[:2]]
    sc = None
    for ax, data in ((ax_all, points), (ax_dom, dominant)):
        if data:
            z = np.array([p for p, _ in data])
            c = np.array([time_s for _, time_s in data])
            sc = ax.scatter(z.real, z.imag, c=c, s=6, cmap='viridis', vmin=vmin, vmax=vmax)
        zs = np.asarray(zeros, dtype=complex)
        if zs.size and ax is ax_all:
            ax.scatter(zs.real, zs.imag, marker='o', facecolors='none', edgecolors='r',
                       label='zeros of the drive')
        ax.axvline(0.0, color='k', lw=0.5)
        ax.axhline(0.0, color='k', lw=0.5)
        ax.grid(True)
        ax.set_xlabel('Re s (rad/s)')
        ax.set_ylabel('Im s (rad/s)')
    if len(poles):
        first = np.asarray(poles[0], dtype=complex)[:2]
        ax_dom.plot(first.real, first.imag, 'kx', ms=9, label='first report')
        ax_dom.legend(fontsize=8)
    if zeros is not None and np.asarray(zeros).size:
        ax_all.legend(fontsize=8)
    ax_all.set_title(title, fontsize=10)
    ax_dom.set_title('dominant pair', fontsize=10)
    if sc is not None:
        fig.colorbar(sc, ax=[ax_all, ax_dom], fraction=0.04, pad=0.02,
                     label='t of the report, from the start of its run (s)')
    fig.savefig(path, dpi=110)     # constrained layout: room for the colour bar
    plt.close(fig)
    return path


def damping_figure(path: Path, t: ArrayLike, e: ArrayLike, zeta: ArrayLike, wn: ArrayLike,
                   bandwidth: ArrayLike, title: str, runs: Optional[ArrayLike] = None) -> Path:
    """Figs. 12-13: damping ratio against error (colour: time) and bandwidth against time."""
    fig, (ax_z, ax_b) = plt.subplots(1, 2, figsize=(11.5, 4.6))
    sc = ax_z.scatter(e, zeta, c=t, s=8, cmap='viridis')
    ax_z.set_xlabel(E_LABEL)
    ax_z.set_ylabel('damping ratio zeta (-)')
    ax_z.set_title(title, fontsize=10)
    ax_z.grid(True)
    fig.colorbar(sc, ax=ax_z, label=T_LABEL)
    pieces = list(run_pieces({'t': t, 'run': runs}))
    t_a = np.asarray(t, dtype=float)
    for k, mask in pieces:
        c = colour(k)
        name = f' run {k}' if len(pieces) > 1 else ''
        ax_b.plot(t_a[mask], np.asarray(bandwidth)[mask], color=c, gid=f'bandwidth run {k}',
                  label=f'bandwidth eq. (5){name}')
        ax_b.plot(t_a[mask], np.asarray(wn)[mask], '--', color=c, label=f'omega_n{name}')
    ax_b.set_xlabel(T_LABEL)
    ax_b.set_ylabel(FREQ_LABEL)
    ax_b.grid(True)
    ax_b.legend(fontsize=7)
    return _save(fig, path)


def paper_figures(out_dir: Path, prefix: str, t: ArrayLike, run: Dict[str, ArrayLike],
                  reports: List, zeros: ArrayLike = ()) -> List[Path]:
    """Write Figs. 10, 11a and 12/13 for one run; ``reports`` are PoleReports at times ``t``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    zeta = [r.dominant.zeta for r in reports]
    wn = [r.dominant.wn_rad_s for r in reports]
    bw = [r.dominant.bandwidth_rad_s for r in reports]
    return [
        response_figure(out_dir / f'{prefix}_fig10_response.png', {prefix: run},
                        'Step response with the E-BAC (Fig. 10)'),
        pole_map_figure(out_dir / f'{prefix}_fig11a_poles.png', t, [r.poles for r in reports],
                        'Dynamic pole motion (Fig. 11a)', zeros),
        damping_figure(out_dir / f'{prefix}_fig13_damping.png', t, run['e_at_poles'], zeta, wn,
                       bw, 'Damping ratio vs error (Fig. 13)'),
    ]
