"""
ebac_analyze's figures, read back from their matplotlib artists.

Each figure of a reset bag (three lockstep runs, gain changes) and of a real-time-like bag
(wall-clock stamps with jitter, skipped samples, a reset, 2 x 20 s: the traces are decimated
tenfold) is rendered; checked: no drawn line joins two runs (each line is one run's samples,
in time order, from that run's start), the extremes of y and K_p drawn are within 1 % of the
data's, every axis has a label with its unit, the pole map has a colour bar, the numbered
change labels do not overlap, and the comparison figure gives each bag one colour and its
own r.
"""

from ebac_ros.preset import build_controller, build_model, load_preset
from ebac_ros.tools import figures
from ebac_ros.tools.analysis.analyzer import analyze_bag
from ebac_ros.tools.analysis.output import bag_figures, comparison_figure
from ebac_ros.tools.analysis.synthetic import CONFIG_NODES, RunBagWriter, sampled_run
import matplotlib.pyplot as plt
import numpy as np
import pytest

pytestmark = pytest.mark.core

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
EBAC = build_controller(VALUES['ebac_controller'])
NS = 1_000_000_000


def _writer(path):
    writer = RunBagWriter(path, MODEL, 0.01, chunk_size_bytes=65536)
    writer.configure({n: VALUES[n] for n in CONFIG_NODES})
    return writer


def reset_bag(path):
    """Three lockstep runs: k_pf 80 at 2 s and alpha 3 at 4 s, a reset, r 0.5 at 2 s, a reset."""
    p80 = EBAC.with_changes(k_pf=80.0)
    p80a3 = p80.with_changes(alpha=3.0)
    run1 = sampled_run(MODEL, EBAC, 6.0, 1e-3, params_changes=[(2.0, p80), (4.0, p80a3)])
    run2 = sampled_run(MODEL, p80a3, 6.0, 1e-3, steps=[(0.0, 1.0), (2.0, 0.5)])
    run3 = sampled_run(MODEL, p80a3, 2.0, 1e-3)
    writer = _writer(path)
    writer.write_run(run1, events=[(2.0, 'ebac_controller', {'k_pf': 80.0}),
                                   (4.0, 'ebac_controller', {'alpha': 3.0})])
    for run, events in ((run2, [(2.0, 'ebac_controller', {'step_final': 0.5})]), (run3, [])):
        writer.log_offset_ns += 10 * NS
        writer.reconfigure('joint_sim', {}, 0, writer.log_offset_ns - 1000)
        writer.write_run(run, events=events)
    writer.close()
    return [run1, run2, run3]


def realtime_bag(path):
    """Two real-time runs of 20 s (steps every 5 s), jitter, 1 % skipped, a reset between."""
    rng = np.random.default_rng(11)
    steps = [(0.0, 1.0), (5.0, 0.0), (10.0, 1.0), (15.0, 0.0)]
    runs = [sampled_run(MODEL, EBAC, 20.0, 1e-3, steps=steps),
            sampled_run(MODEL, EBAC.with_changes(k_pf=90.0), 20.0, 1e-3, steps=steps)]
    writer = _writer(path)
    writer.log_offset_ns = 2_000_000
    base = 1_800_000_000 * NS
    for i, run in enumerate(runs):
        stamps = base + i * 30 * NS + np.round(run.t * NS).astype(np.int64) + \
            rng.integers(0, 200_000, len(run.t))
        keep = np.ones(len(run.t), dtype=bool)
        keep[rng.choice(np.arange(1, len(run.t) - 1), len(run.t) // 100, replace=False)] = False
        if i == 1:
            writer.reconfigure('joint_sim', {}, 0, int(stamps[0]) - 500_000)
            writer.reconfigure('ebac_controller', {'k_pf': 90.0}, int(stamps[0]),
                               int(stamps[0]) - 400_000)
        writer.write_run(run, stamps_ns=stamps, keep_joint=keep)
    writer.close()
    return runs


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp('figure_bags')
    return {'reset': (folder / 'reset.mcap', reset_bag(folder / 'reset.mcap')),
            'realtime': (folder / 'realtime.mcap', realtime_bag(folder / 'realtime.mcap'))}


@pytest.fixture
def drawn(monkeypatch):
    """Keep every figure the module closes: {file name: Figure}."""
    kept = {}
    close = plt.close
    savefig = plt.Figure.savefig

    def keep_savefig(fig, path, *args, **kwargs):
        kept[str(path).rsplit('/', 1)[-1]] = fig
        return savefig(fig, path, *args, **kwargs)

    monkeypatch.setattr(plt.Figure, 'savefig', keep_savefig)
    monkeypatch.setattr(figures.plt, 'close', lambda fig=None: None)
    yield kept
    for fig in kept.values():
        close(fig)


def _data_lines(fig):
    return [(ax, line) for ax in fig.axes for line in ax.get_lines() if line.get_gid()]


def _run_of(line):
    return int(line.get_gid().rsplit(' run ', 1)[1])


@pytest.mark.parametrize('kind', ['reset', 'realtime'])
def test_every_figure_draws_each_run_apart_with_its_extremes(tmp_path, bags, drawn, kind):
    path, runs = bags[kind]
    analysis = analyze_bag(path)
    assert len(analysis.runs) == len(runs)
    paths = bag_figures(tmp_path, analysis)
    assert len(paths) == 5 and all(p.is_file() for p in paths)
    for name, fig in drawn.items():
        lines = _data_lines(fig)
        # the pole map is points (a line between decimated reports is no pole motion)
        assert bool(lines) != ('fig11a' in name), name
        for ax, line in lines:
            x = np.asarray(line.get_xdata(), dtype=float)
            x = x[np.isfinite(x)]
            run = runs[_run_of(line)]
            # one run's samples in time order, within that run's time from its start: a line
            # across a reset would go back to 0 (or span two runs' times)
            assert np.all(np.diff(x) >= 0), (name, line.get_gid())
            assert x.min() >= -1e-9 and x.max() <= run.t[-1] + 1e-3, (name, line.get_gid())
        for prefix in ('y ', 'k_p '):
            mine = [line for _ax, line in lines if line.get_gid().startswith(prefix)]
            if not mine:
                continue
            assert sorted({_run_of(line) for line in mine}) == list(range(len(runs)))
            values = np.concatenate([np.asarray(line.get_ydata(), dtype=float)
                                     for line in mine])
            data = np.concatenate([run.y if prefix == 'y ' else run.k_p for run in runs])
            span = data.max() - data.min()
            assert abs(np.nanmax(values) - data.max()) <= 0.01 * span, (name, prefix)
            assert abs(np.nanmin(values) - data.min()) <= 0.01 * span, (name, prefix)
        for ax in fig.axes:
            if ax.get_label() == '<colorbar>':
                continue
            for label, ticks in ((ax.get_xlabel(), ax.get_xticklabels()),
                                 (ax.get_ylabel(), ax.get_yticklabels())):
                if not any(t.get_visible() and t.get_text() for t in ticks):
                    continue          # a shared axis without tick labels (the one below has)
                assert label and '(' in label, (name, label)
    poles = next(fig for name, fig in drawn.items() if 'fig11a' in name)
    bars = [ax for ax in poles.axes if ax.get_label() == '<colorbar>']
    assert len(bars) == 1 and 's)' in bars[0].get_ylabel()


def test_change_labels_do_not_overlap(tmp_path, bags, drawn):
    path, _runs = bags['reset']
    bag_figures(tmp_path, analyze_bag(path))
    fig = next(fig for name, fig in drawn.items() if 'fig10' in name)
    renderer = fig.canvas.get_renderer()
    numbers = [t for t in fig.axes[0].texts if t.get_text().isdigit()]
    # three changes: k_pf and alpha in run 0, step_final in run 1 (at the same 2 s as k_pf)
    assert sorted(t.get_text() for t in numbers) == ['1', '2', '3']
    boxes = [t.get_window_extent(renderer) for t in numbers]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (a, b)
    listed = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert len(listed) == 3 and any('k_pf 70.0 -> 80.0' in t for t in listed), listed


def test_the_comparison_gives_each_bag_one_colour_and_its_own_r(tmp_path, bags, drawn):
    analyses = [analyze_bag(bags['reset'][0]), analyze_bag(bags['realtime'][0])]
    comparison_figure(tmp_path, analyses)
    fig = drawn['comparison_fig10_response.png']
    colours = {}
    for _ax, line in _data_lines(fig):
        what, label = line.get_gid().split(' ')[:2]
        colours.setdefault(label, set()).add(line.get_color())
        if what == 'r':
            r = np.asarray(line.get_ydata(), dtype=float)
            assert np.nanmax(r) == 1.0, label     # each bag's own first step to 1
    assert set(colours) == {a.label for a in analyses}
    assert all(len(c) == 1 for c in colours.values()), colours
    assert len(set.union(*colours.values())) == 2
    assert sum(1 for _a, line in _data_lines(fig) if line.get_gid().startswith('r ')) == 2
