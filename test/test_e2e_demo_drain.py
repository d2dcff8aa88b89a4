"""
``ebac_demo`` ends the monitor and the recorder only once drained, and fails on a short bag.

The demo runs in this process (its node processes are real, each registered with procutil so
none outlives the test). A complete run: the monitor and the recorder end by themselves
(``end_with_run``), the bag holds every sample and every pole report the monitor counted, exit
0. An incomplete one: the recorder is told not to record ``/dpm_monitor/dominant`` (the start
gate and the monitor's readers adjusted to match), so its bag lacks the reports the run
produced and the demo must exit 1, naming the topic and both counts.
"""

import subprocess

from ebac_ros.bag import message_counts
from ebac_ros.wire import topics
import procutil
import pytest

pytestmark = pytest.mark.e2e


@pytest.fixture
def demo_env(ros_env, monkeypatch):
    """Run the demo in this process on ros_env's domain; register every process it starts."""
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOG_DIR',
                'AMENT_PREFIX_PATH'):
        monkeypatch.setenv(key, ros_env[key])
    popen = subprocess.Popen

    def tracked(*args, **kwargs):
        proc = popen(*args, **kwargs)
        procutil._STARTED.append(proc)
        return proc

    monkeypatch.setattr(subprocess, 'Popen', tracked)
    started = len(procutil._STARTED)
    yield ros_env
    for proc in list(procutil._STARTED[started:]):
        procutil.stop_process(proc)


def _run_demo(env, out_dir, capfd):
    from ebac_ros.tools import demo
    capfd.readouterr()
    code = demo.main(['--preset', 'paper', '--duration', '1', '--json', '--out', str(out_dir),
                      '--domain-id', env['ROS_DOMAIN_ID']])
    bags = sorted((out_dir / 'bags').glob('*.mcap'))
    return code, capfd.readouterr().err, bags[-1] if bags else None


def test_the_demo_waits_for_the_drained_nodes_and_its_bag_is_complete(demo_env, tmp_path,
                                                                      capfd):
    code, err, bag = _run_demo(demo_env, tmp_path / 'demo', capfd)
    assert code == 0, err[-4000:]
    assert 'incomplete' not in err and 'did not end by itself' not in err, err[-3000:]
    counts = message_counts(bag)
    assert counts[topics.JOINT_STATES] == counts[topics.CONTROLLER_STATE] == 1001
    # 1 s at the monitor's 10 ms: a report for each of the 101 reported samples
    assert counts[topics.POLES] == counts[topics.DOMINANT] == 101
    logs = tmp_path / 'demo' / 'logs'
    assert 'the loop has ended: 1001 records taken, 101 reports published, 0 lost' in \
        (logs / 'dpm_monitor.log').read_text()
    assert 'closing the bag' in (logs / 'mcap_recorder.log').read_text()


def test_the_demo_fails_when_its_bag_lacks_what_the_run_produced(demo_env, tmp_path,
                                                                 monkeypatch, capfd):
    from ebac_ros import session
    from ebac_ros.nodes.mcap_recorder import DEFAULT_TOPICS
    plan_session = session.plan_session

    def without_dominant(*args, **kwargs):
        plan = plan_session(*args, **kwargs)
        recorder = plan.node('mcap_recorder')
        # the default topics are relative to the recorder's namespace (dpm_monitor/dominant)
        dominant = topics.relative(topics.DOMINANT)
        recorder['topics'] = [t for t in DEFAULT_TOPICS if t.lstrip('/') != dominant]
        assert len(recorder['topics']) == len(DEFAULT_TOPICS) - 1
        sim = plan.node('joint_sim')
        sim['wait_for_topics'] = ','.join(
            e for e in sim['wait_for_topics'].split(',')
            if not e.lstrip('/').startswith(dominant))
        plan.node('dpm_monitor')['wait_for_readers'] = 0
        return plan

    monkeypatch.setattr(session, 'plan_session', without_dominant)
    code, err, bag = _run_demo(demo_env, tmp_path / 'short', capfd)
    assert code == 1, err[-4000:]
    counts = message_counts(bag)
    assert topics.DOMINANT not in counts or counts[topics.DOMINANT] == 0
    produced = counts[topics.POLES]      # the monitor sends a dominant pair with each report
    assert produced > 90
    assert (f'incomplete: the bag holds 0 of the {produced} messages on {topics.DOMINANT} '
            'the run produced') in err, err[-3000:]
