"""
ebac_analyze on bags recorded by the real demo (live nodes, lockstep, mcap_recorder).

A lockstep run is the sampled loop, so each preset's bag must give the numbers of
``ebac_reproduce --preset <it> --mode sampled``, from the config topics alone: also after
``rosbags-convert`` to rosbag2 sqlite3 and back (which keeps topics and drops MCAP metadata).
These tests need the node side of ebac_ros.wire.config (the ``~/config`` topics and the 9-field
controller state); on a bag without them they skip with that reason.
"""

import importlib.util
import json
from pathlib import Path
import re
import subprocess
import sys
import time

from analyze_helpers import analyze_cli, assert_close, RESULT_KEYS, run_tool
from ebac_ros.bag import read_raw, topic_types
from ebac_ros.wire.cdr_batch import decode_joint_states
import procutil
import pytest

pytestmark = pytest.mark.e2e

DEMO_MISSING = importlib.util.find_spec('ebac_ros.tools.demo') is None
CONVERT = Path(sys.executable).with_name('rosbags-convert')


def _demo_bag(demo_bag, preset):
    """Return the session's demo bag of ``preset`` (conftest.py), skipped without config."""
    bag = demo_bag(preset)
    types = topic_types(bag)
    nodes = ('joint_sim', 'ebac_controller', 'dpm_monitor')
    if not all(f'/{n}/config' in types for n in nodes):
        pytest.skip('needs node-side config topics (ebac_ros/wire/config.py): the bag has '
                    f'{sorted(t for t in types if t.endswith("/config"))}')
    state = read_raw(bag, ['/ebac_controller/state'])['/ebac_controller/state']
    if 'x3' not in decode_joint_states(state.data[:1]).names:
        pytest.skip('needs the node-side 9-field controller state (x3, x4)')
    return bag


def _converted(bag, tmp_path):
    sqlite = tmp_path / 'sqlite_bag'
    back = tmp_path / 'mcap_again'
    for src, dst, storage in ((bag, sqlite, 'sqlite3'), (sqlite, back, 'mcap')):
        proc = subprocess.run([str(CONVERT), '--src', str(src), '--dst', str(dst),
                               '--dst-storage', storage], capture_output=True, timeout=120)
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    return sqlite, back


def _rerecorded(bag, tmp_path, ros_env):
    """Replay ``bag`` with mcap_player while mcap_recorder records it again; return the copy."""
    copy = tmp_path / 'rerecorded.mcap'
    env = procutil.with_repo_path(ros_env)
    recorder = procutil.start_process(
        [sys.executable, '-m', 'ebac_ros.nodes.mcap_recorder', '--ros-args', '-p',
         f'path:={copy}'], env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # Not the old recorder's own losses: the new recorder writes its own (and does not
        # subscribe to them, so the player would wait its whole timeout for a reader).
        played = sorted(t for t in topic_types(bag) if t != '/mcap_recorder/losses')
        player = procutil.start_process(
            [sys.executable, '-m', 'ebac_ros.nodes.mcap_player', str(bag), '--start-delay', '2',
             '--wait-for-subscribers', '30', '--topics', *played], env,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            _out, err = player.communicate(timeout=120.0)
        finally:
            procutil.stop_process(player)
        assert player.returncode == 0, err.decode()[-2000:]
        time.sleep(2.0)   # the recorder takes the last messages
    finally:
        assert procutil.stop_process(recorder) == 0
    return copy


@pytest.mark.skipif(DEMO_MISSING, reason='ebac_ros.tools.demo is missing from this checkout: '
                    'no live demo to record a bag with')
@pytest.mark.parametrize('preset', ['paper', 'physical'])
def test_analyze_demo_bags_and_their_converted_copies(tmp_path, ros_env, demo_bag, preset):
    bag = _demo_bag(demo_bag, preset)
    code, out, err = run_tool(['ebac_ros.tools.reproduce', '--preset', preset, '--mode',
                               'sampled', '--json', '--figures', ''])
    assert code == 0, err
    reference = json.loads(out)
    sqlite, back = _converted(bag, tmp_path)
    _doc, err = analyze_cli(tmp_path, sqlite, expect=2, name='sqlite')
    assert 'sqlite3' in err and 'rosbags-convert' in err
    # The demo's bag holds every /clock message joint_sim published (first sample, every 10 ms).
    assert len(read_raw(bag, ['/clock'])['/clock'].data) == 101
    again = _rerecorded(bag, tmp_path, ros_env)
    for name, path in (('original', bag), ('converted', back), ('re-recorded replay', again)):
        doc, _err = analyze_cli(tmp_path, path, name=name)
        for key in RESULT_KEYS:
            assert_close(doc[key], reference[key], 1e-6, f'{name}.{key}')
        assert doc['preset'] == preset and doc['problems'] == [], doc['problems']
        assert doc['samples'] == 1001 and doc['complete'] is True
        assert {n: v['source'] for n, v in doc['config']['nodes'].items()} == \
            dict.fromkeys(('joint_sim', 'ebac_controller', 'dpm_monitor'), 'config topic')
        check = doc['pole_check']
        assert check['checked'] > 0 and check['unpaired'] == 0
        assert check['max_relative_difference'] < 1e-9


@pytest.mark.skipif(DEMO_MISSING, reason='ebac_ros.tools.demo is missing from this checkout')
def test_demo_without_out_keeps_the_bag_it_prints(tmp_path, ros_env):
    code, out, err = run_tool(['ebac_ros.tools.demo', '--preset', 'paper', '--domain-id',
                               ros_env['ROS_DOMAIN_ID']], timeout_s=300.0, env=ros_env,
                              cwd=tmp_path)
    assert code == 0, f'ebac_demo failed ({code}):\n{err[-4000:]}'
    found = re.findall(r'bag: (\S+\.mcap)', out)
    assert found, out[-2000:]
    bag = Path(found[-1])
    assert bag.is_file() and bag.is_relative_to((tmp_path / 'ebac_demo_output').resolve())
    assert read_raw(bag, ['/ebac_controller/state'])['/ebac_controller/state'].data
