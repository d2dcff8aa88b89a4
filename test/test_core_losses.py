"""
Loss counts from sequence numbers (ebac_ros/wire/losses.py) and the analysis's problems of them.

The analysis test writes a synthetic bag of the paper preset (ebac_ros/tools/analysis/synthetic)
and adds the recorder's and the monitor's ``~/losses`` records as the nodes write them.
"""

from ebac_ros.bag import qos_profiles_yaml
from ebac_ros.preset import build_controller, build_model, load_preset
from ebac_ros.tools.analysis.analyzer import analyze_bag
from ebac_ros.tools.analysis.synthetic import CONFIG_NODES, RunBagWriter, sampled_run
from ebac_ros.wire import qos as wire_qos
from ebac_ros.wire import topics
from ebac_ros.wire.cdr import pack_string
from ebac_ros.wire.losses import (loss_problems, losses_text, losses_topic, LossRecord,
                                  parse_losses, SequenceGaps, TopicLosses)
import pytest

pytestmark = pytest.mark.core


def observe_all(numbers, writers=1):
    gaps = SequenceGaps()
    found = [gaps.observe(n, writers) for n in numbers]
    return gaps, found


def test_one_writer_gaps_are_counted_where_they_are():
    gaps, found = observe_all([1, 2, 5, 6, 10])
    assert found == [0, 0, 2, 0, 3]
    assert (gaps.received, gaps.missed, gaps.unchecked) == (5, 5, 0)


def test_a_late_reader_counts_from_its_first_sample():
    # volatile: what was sent before the reader matched is not a loss of the reader
    gaps, _ = observe_all([300, 301, 303])
    assert gaps.missed == 1


def test_a_restarted_writer_starts_again_and_no_number_is_no_gap():
    gaps, found = observe_all([1, 2, 3, 1, 2, None, 5, 7])
    # the restarted writer's 1 continues nothing; None (no number from the rmw) is taken
    # unchecked and the count starts again at 5
    assert found == [0, 0, 0, 0, 0, 0, 0, 1]
    assert (gaps.received, gaps.missed, gaps.unchecked) == (8, 1, 1)


def test_a_sample_without_its_number_fills_one_of_the_numbers_between():
    # the executor hands 3 over without message info (unnumbered), then 4 and 7 are taken:
    # 5 and 6 are lost, 3 is not
    gaps = SequenceGaps()
    assert gaps.observe(2) == 0
    gaps.unnumbered()
    assert [gaps.observe(n) for n in (4, 7)] == [0, 2]
    # two unnumbered between 7 and 9 is one more than the numbers there: no gap, not -1
    gaps.unnumbered()
    gaps.unnumbered()
    assert gaps.observe(9) == 0
    assert (gaps.received, gaps.missed, gaps.unchecked) == (7, 2, 0)


def test_samples_of_several_writers_are_unchecked_not_invented_gaps():
    # two writers joined at different times: 3 and 50 interleaved are no gap of 46
    gaps = SequenceGaps()
    found = [gaps.observe(n, 2) for n in (3, 50, 4, 51)]
    assert found == [0, 0, 0, 0]
    assert (gaps.received, gaps.missed, gaps.unchecked) == (4, 0, 4)
    # one writer left: counting starts again from its next number
    assert [gaps.observe(n, 1) for n in (52, 55)] == [0, 2]
    assert gaps.missed == 2


def test_the_record_round_trips_and_names_every_nonzero_count():
    record = LossRecord(node='/mcap_recorder', sequence=4, final=True, topics={
        '/joint_states': TopicLosses(received=1761, missed=239, dds_lost=239, unchecked=3),
        '/clock': TopicLosses(received=2000, missed=0, dds_lost=0)})
    assert parse_losses(losses_text(record)) == record
    assert loss_problems(record) == [
        '/mcap_recorder missed 239 message(s) on /joint_states (sequence numbers; 1761 taken)',
        '/mcap_recorder: DDS reports 239 sample(s) lost on /joint_states']
    assert losses_topic('/mcap_recorder') == topics.RECORDER_LOSSES
    with pytest.raises(ValueError):
        parse_losses('node: x\nsequence: 1\n')


def _bag_with_losses(path, records):
    values = load_preset('paper')
    model = build_model(values['joint_sim'])
    run = sampled_run(model, build_controller(values['ebac_controller']), 0.3, 1e-3,
                      steps=[(0.0, 1.0)])
    writer = RunBagWriter(path, model, None)
    writer.configure({k: values[k] for k in CONFIG_NODES})
    writer.write_run(run)
    latched = qos_profiles_yaml([wire_qos.LOSSES.offered_profile()])
    for i, record in enumerate(records):
        topic = losses_topic(record.node)
        writer.writer.add_topic(topic, 'std_msgs/msg/String', latched)
        writer.writer.write(topic, pack_string(losses_text(record)),
                            writer.log_offset_ns + 10 ** 9 + i)
    writer.close()
    return path


def test_the_analysis_lists_each_nonzero_count_of_the_last_records(tmp_path):
    early = LossRecord('/mcap_recorder', 0, False, {
        topics.JOINT_STATES: TopicLosses(100, 5, 0)})
    last = LossRecord('/mcap_recorder', 1, True, {
        topics.JOINT_STATES: TopicLosses(290, 10, 3),
        topics.CONTROLLER_STATE: TopicLosses(300, 0, 0)})
    monitor = LossRecord('/dpm_monitor', 7, False, {
        topics.CONTROLLER_STATE: TopicLosses(250, 50, 0)})
    analysis = analyze_bag(_bag_with_losses(tmp_path / 'lossy.mcap', [early, last, monitor]))
    listed = [p for p in analysis.problems if 'missed' in p or 'DDS reports' in p]
    assert listed == loss_problems(monitor) + loss_problems(last)
    assert len(listed) == 3 and '10 message(s) on /joint_states' in listed[1]
    assert analysis.losses['/mcap_recorder'] == last


def test_the_analysis_lists_no_loss_when_every_count_is_zero(tmp_path):
    clean = LossRecord('/mcap_recorder', 0, True, {
        topics.JOINT_STATES: TopicLosses(301, 0, 0)})
    analysis = analyze_bag(_bag_with_losses(tmp_path / 'clean.mcap', [clean]))
    assert not [p for p in analysis.problems if 'missed' in p or 'DDS reports' in p]
    assert analysis.losses['/mcap_recorder'] == clean


def test_the_summary_adds_up_the_messages_each_node_missed(tmp_path):
    many = LossRecord('/mcap_recorder', 0, True, {
        topic: TopicLosses(100, n, 0) for topic, n in (
            (topics.JOINT_STATES, 646), (topics.CONTROLLER_STATE, 642), (topics.COMMANDS, 646),
            (topics.MARKERS, 5))})
    analysis = analyze_bag(_bag_with_losses(tmp_path / 'many.mcap', [many]))
    assert len([p for p in analysis.problems if 'missed' in p]) == 4
    assert ('/mcap_recorder missed (sequence numbers): 4 times, 1939 messages (all in '
            'report.json)') in analysis.problem_summary
