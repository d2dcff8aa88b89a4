"""
ebac_analyze's coverage: a monitor or recorder that stopped early or lost records is a problem.

The bags are written with the synthetic writer (the codec) from the core's sampled loop; the
nodes' ``/diagnostics`` counters are serialized with rosbags' Jazzy typestore, as the nodes'
messages arrive at a recorder. Each case asserts the exit code and the coverage rows against
the counts and times computed here from what was written.
"""

from analyze_helpers import analyze_main
from ebac_ros.preset import build_controller, build_model, load_preset
from ebac_ros.tools.analysis.coverage import parse_diagnostics
from ebac_ros.tools.analysis.synthetic import (CONFIG_NODES, monitor_indices, RunBagWriter,
                                               sampled_run)
from ebac_ros.wire import qos as wire_qos
from ebac_ros.wire import topics
import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores

pytestmark = pytest.mark.e2e

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
EBAC = build_controller(VALUES['ebac_controller'])
NS = 1_000_000_000
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'


@pytest.fixture(scope='module')
def run_5s():
    return sampled_run(MODEL, EBAC, 5.0, 1e-3)


def _writer(path):
    from ebac_ros.bag import qos_profiles_yaml
    writer = RunBagWriter(path, MODEL, 0.01, chunk_size_bytes=65536)
    writer.writer.add_topic(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY,
                            qos_profiles_yaml([wire_qos.DATA.offered_profile()]))
    writer.configure({n: VALUES[n] for n in CONFIG_NODES})
    return writer


def diagnostic_cdr(node, values, stamp_ns=0):
    """Return the CDR of a DiagnosticArray with one status of ``node`` and its key values."""
    ts = TYPESTORE.types
    status = ts['diagnostic_msgs/msg/DiagnosticStatus'](
        level=0, name=f'{node}: test', message='', hardware_id=f'ebac_ros/{node}',
        values=[ts['diagnostic_msgs/msg/KeyValue'](key=k, value=str(v))
                for k, v in values.items()])
    msg = ts[DIAGNOSTIC_ARRAY](
        header=ts['std_msgs/msg/Header'](
            stamp=ts['builtin_interfaces/msg/Time'](sec=stamp_ns // NS, nanosec=stamp_ns % NS),
            frame_id=''),
        status=[status])
    return bytes(TYPESTORE.serialize_cdr(msg, DIAGNOSTIC_ARRAY))


def _monitor(writer, run, upto_s=None, drop=()):
    """Return the monitor's (indices, poles, dominant), cut at ``upto_s``, without ``drop``."""
    idx = monitor_indices(run.t, 0.01)
    keep = np.ones(len(idx), dtype=bool)
    if upto_s is not None:
        keep &= run.t[idx] <= upto_s + 1e-9
    keep[list(drop)] = False
    idx = idx[keep]
    return (idx,) + writer.pole_messages(run, idx)


def _rows(doc):
    return {(c['run'], c['topic']): c for c in doc['coverage']}


def test_parse_diagnostics_reads_what_rosbags_serializes():
    data = diagnostic_cdr('dpm_monitor', {'published': 17, 'lost_controller_records': 3})
    assert parse_diagnostics(data) == [
        ('dpm_monitor: test', {'published': '17', 'lost_controller_records': '3'})]
    with pytest.raises(ValueError):
        parse_diagnostics(data[:-3])


def test_an_intact_bag_covers_every_run_at_its_rate(tmp_path, run_5s):
    writer = _writer(tmp_path / 'intact.mcap')
    writer.write_run(run_5s)
    writer.close()
    doc, _err = analyze_main(tmp_path / 'intact.mcap', expect=0)
    rows = _rows(doc)
    n = len(run_5s.t)
    reports = len(monitor_indices(run_5s.t, 0.01))
    for topic, count in ((topics.CONTROLLER_STATE, n), (topics.JOINT_STATES, n),
                         (topics.POLES, reports), (topics.DOMINANT, reports)):
        row = rows[(0, topic)]
        assert (row['count'], row['expected']) == (count, count), topic
        assert row['first_s'] == 0.0 and row['last_s'] == pytest.approx(5.0, abs=1e-9)
    assert not [p for p in doc['problems'] if 'coverage' in p or 'stopped' in p]


def test_a_monitor_stopped_early_is_a_coverage_problem(tmp_path, run_5s):
    # The monitor's poles end at 1.9 s of a 5 s run (it was stopped with records queued).
    writer = _writer(tmp_path / 'early.mcap')
    writer.write_run(run_5s, monitor=_monitor(writer, run_5s, upto_s=1.9))
    writer.close()
    doc, _err = analyze_main(tmp_path / 'early.mcap', expect=1)
    rows = _rows(doc)
    poles = rows[(0, topics.POLES)]
    assert poles['count'] == 191 and poles['expected'] == 501
    assert poles['last_s'] == pytest.approx(1.9, abs=1e-9)
    assert rows[(0, topics.CONTROLLER_STATE)]['count'] == len(run_5s.t)
    early = [p for p in doc['problems'] if 'stopped early' in p]
    assert len(early) == 2, doc['problems']     # poles and dominant pair, nothing else
    assert any(topics.POLES in p and '1.9000' in p and '5.0000' in p for p in early)
    # the pole check still passes on the reports there are: coverage is its own problem
    assert doc['pole_check']['mismatches'] == 0


def test_a_run_after_a_reset_without_reports_is_listed_for_that_run(tmp_path, run_5s):
    writer = _writer(tmp_path / 'reset.mcap')
    writer.write_run(run_5s)
    writer.log_offset_ns += 10 * NS
    writer.reconfigure('joint_sim', {}, 0, writer.log_offset_ns - 1000)
    writer.write_run(run_5s, monitor=_monitor(writer, run_5s, upto_s=-1.0))   # no report
    writer.close()
    doc, _err = analyze_main(tmp_path / 'reset.mcap', expect=1)
    assert [r['reason'] for r in doc['runs']] == ['start', 'reset']
    rows = _rows(doc)
    assert rows[(0, topics.POLES)]['count'] == 501
    assert rows[(1, topics.POLES)]['count'] == 0
    assert rows[(1, topics.JOINT_STATES)]['count'] == len(run_5s.t)
    assert [p for p in doc['problems'] if p.startswith(topics.POLES)] == [
        f'{topics.POLES}: no pole reports in run 1 (0.0000-5.0000 s; 5001 controller '
        'states)']


def test_counters_on_diagnostics_tell_lost_reports_and_lost_records(tmp_path, run_5s):
    # The monitor says it published 501 reports and lost 40 records; the bag holds 491
    # (10 lost by the recorder in the middle, so the time coverage alone cannot see them).
    writer = _writer(tmp_path / 'lost.mcap')
    base = writer.log_offset_ns
    writer.writer.write(topics.DIAGNOSTICS, diagnostic_cdr(
        'dpm_monitor', {'published': 0, 'lost_controller_records': 0}), base - 10)
    writer.writer.write(topics.DIAGNOSTICS, diagnostic_cdr('joint_sim', {'samples': 0}),
                        base - 5)
    writer.write_run(run_5s, monitor=_monitor(writer, run_5s, drop=range(200, 210)))
    end = base + 6 * NS
    writer.writer.write(topics.DIAGNOSTICS, diagnostic_cdr(
        'dpm_monitor', {'published': 501, 'lost_controller_records': 40}), end)
    writer.writer.write(topics.DIAGNOSTICS, diagnostic_cdr(
        'joint_sim', {'samples': len(run_5s.t)}), end + 1)
    writer.close()
    doc, _err = analyze_main(tmp_path / 'lost.mcap', expect=1)
    assert _rows(doc)[(0, topics.POLES)]['count'] == 491
    problems = doc['problems']
    assert any('holds 491 of the 501 messages dpm_monitor counted' in p for p in problems)
    assert any('the monitor lost 40 controller records' in p for p in problems)
    assert not any(topics.JOINT_STATES in p for p in problems), problems   # all there


def test_a_counter_not_seen_from_zero_is_not_compared(tmp_path, run_5s):
    # A recorder started late sees joint_sim at 12000 samples: it cannot know the total.
    writer = _writer(tmp_path / 'late.mcap')
    writer.writer.write(topics.DIAGNOSTICS, diagnostic_cdr('joint_sim', {'samples': 12000}),
                        writer.log_offset_ns - 5)
    writer.write_run(run_5s)
    writer.writer.write(topics.DIAGNOSTICS, diagnostic_cdr('joint_sim', {'samples': 17001}),
                        writer.log_offset_ns + 6 * NS)
    writer.close()
    analyze_main(tmp_path / 'late.mcap', expect=0)
