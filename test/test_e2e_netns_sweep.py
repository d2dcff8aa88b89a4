"""
The delay sweep across two hosts: the controller in one network namespace, the rest in another.

Two network namespaces joined by a veth pair stand for two computers on a link. The controller
runs in one, the delayed plant (``delayed_plant.py``), the monitor and the recorder in the
other; Fast DDS is restricted to UDPv4 (its shared-memory transport would bypass the link, as
both namespaces share /dev/shm) and discovers over the veth (``ROS_AUTOMATIC_DISCOVERY_RANGE``
SUBNET, which only sees the two namespaces' own interfaces, never the machine's network). This
kernel has no netem, so the delay is added where the delaying relay of the sweep adds it: the
plant's sensor path, D samples late. The bag is checked as in ``test_e2e_delay_sweep``: the
exact trajectory of the D-sample loop, the delay the monitor measures, its margin and its ERROR
before the divergence; and the link carried the loop's traffic.
"""

import json
import os
import shutil
import signal
import subprocess

import procutil
import pytest
from test_e2e_delay_sweep import _run, check_prediction

pytestmark = pytest.mark.e2e

SUBNET = '10.231.{}.{}'


def _ip(*args, check=True):
    return subprocess.run(['ip', *args], check=check, capture_output=True, text=True,
                          timeout=10.0)


def _link_bytes(namespace, device):
    stats = json.loads(_ip('-n', namespace, '-s', '-j', 'link', 'show', 'dev', device).stdout)
    return stats[0]['stats64']['rx']['bytes'] + stats[0]['stats64']['tx']['bytes']


@pytest.fixture
def two_hosts():
    """Create namespaces A and B joined by a veth (10.231.n.1 and .2); delete them after."""
    if os.geteuid() != 0 or shutil.which('ip') is None:
        pytest.skip('network namespaces need root and iproute2 (ip)')
    tag = os.getpid() % 10_000
    names = (f'ebac{tag}a', f'ebac{tag}b')
    devices = (f'ebv{tag}a', f'ebv{tag}b')
    net = tag % 250
    try:
        for name in names:
            _ip('netns', 'add', name)
        _ip('link', 'add', devices[0], 'type', 'veth', 'peer', 'name', devices[1])
        for i, (name, device) in enumerate(zip(names, devices)):
            _ip('link', 'set', device, 'netns', name)
            _ip('-n', name, 'addr', 'add', SUBNET.format(net, i + 1) + '/24', 'dev', device)
            _ip('-n', name, 'link', 'set', device, 'up')
            _ip('-n', name, 'link', 'set', 'lo', 'up')
            # Multicast discovery leaves by the veth (the namespace has no other route).
            _ip('-n', name, 'route', 'add', 'default', 'dev', device)
        yield names, devices
    finally:
        for name in names:
            # The test stops its processes by pid; anything still in a namespace goes too.
            for pid in _ip('netns', 'pids', name, check=False).stdout.split():
                os.kill(int(pid), signal.SIGKILL)
            _ip('netns', 'del', name, check=False)


@pytest.mark.parametrize('delay', [0, 26])
def test_the_prediction_holds_with_the_controller_on_another_host(two_hosts, ros_env,
                                                                  tmp_path, delay):
    (host_a, host_b), (dev_a, _) = two_hosts
    env = procutil.with_repo_path(ros_env)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
    before = _link_bytes(host_a, dev_a)
    topics = _run(env, tmp_path, delay, host=lambda role: [
        'ip', 'netns', 'exec', host_a if role == 'controller' else host_b])
    carried = _link_bytes(host_a, dev_a) - before
    records = len(topics['/ebac_controller/state'])
    print(f'\nD = {delay}: {records} controller records, {carried} bytes over the veth')
    # Every state reached the controller over the link and every command came back over it:
    # at least a JointState and a command per answered sample.
    assert records > 1000
    assert carried > records * 2 * 100
    check_prediction(topics, delay)
