"""
ebac_analyze on a bag recorded by the real demo (live nodes, lockstep, mcap_recorder).

A lockstep run is the sampled loop, so the bag's first step must give the numbers of
``ebac_reproduce --mode sampled`` and the monitor's recorded poles must be recomputed exactly.
"""

import importlib.util
import json
from pathlib import Path
import re

from analyze_helpers import assert_close, reproduce_sampled_json, RESULT_KEYS, run_tool
import pytest

DEMO_MISSING = importlib.util.find_spec('ebac_ros.tools.demo') is None


@pytest.mark.skipif(DEMO_MISSING, reason='ebac_ros.tools.demo is missing from this checkout: '
                    'no live demo to record a bag with')
def test_analyze_a_bag_recorded_by_the_demo(tmp_path, ros_env):
    code, _out, err = run_tool(
        ['ebac_ros.tools.demo', '--preset', 'paper', '--json', '--out', tmp_path / 'demo',
         '--domain-id', ros_env['ROS_DOMAIN_ID']], timeout_s=300.0, env=ros_env)
    assert code == 0, f'ebac_demo failed ({code}):\n{err[-4000:]}'
    found = re.findall(r'bag: (\S+\.mcap)', err)
    assert found, f'ebac_demo printed no bag path:\n{err[-2000:]}'
    bag = Path(found[-1])
    assert bag.is_file()

    code, out, err = run_tool(['ebac_ros.tools.analyze', bag, '--json', '--out',
                               tmp_path / 'analysis'], env=ros_env)
    assert code == 0, err
    doc = json.loads(out)
    reference = reproduce_sampled_json(tmp_path)
    for key in RESULT_KEYS:
        assert_close(doc[key], reference[key], 1e-6, key)
    assert doc['source'] == 'bag' and doc['samples'] == 1001
    check = doc['pole_check']
    assert check['checked'] > 0 and check['unpaired'] == 0
    assert check['max_relative_difference'] < 1e-9
    # The nodes declare their parameters before the recorder's /parameter_events subscription
    # matches; the recorder's parameter snapshots must make the bag complete on its own.
    nodes = doc['parameters']['nodes']
    assert set(nodes) == {'joint_sim', 'ebac_controller'}
    for node, info in nodes.items():
        assert info['from_preset'] == [] and info['source'] == 'bag', (node, info)
        assert 'preset fallback' not in info['origin'], (node, info)
        assert info['origin'] in ('metadata snapshot', 'parameter events',
                                  'metadata snapshot + parameter events'), (node, info)
    assert not any('taken from preset' in w for w in doc['warnings']), doc['warnings']
    assert 'preset fallback' not in (tmp_path / 'analysis' / 'report.md').read_text()
    assert (tmp_path / 'analysis' / 'report.md').is_file()
