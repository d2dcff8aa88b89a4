"""
launch/ebac.launch.py run against stand-ins for the launch packages (not on PyPI).

The stand-ins record what the file asks for: its arguments and, when its OpaqueFunction runs
with given argument values, the Node actions it creates. So the tests check what `ros2 launch`
would start: the node list and parameters of :func:`ebac_ros.session.plan_session`, and that a
bad argument stops the launch before any node is created. Whether `ros2 launch` itself runs
the file is checked only on a real ROS 2 install.
"""

import importlib.util
from pathlib import Path
import sys
import types

from ebac_ros.core.errors import EbacValueError
from ebac_ros.session import plan_session
import pytest
import yaml

pytestmark = pytest.mark.core

REPO_ROOT = Path(__file__).resolve().parent.parent
LAUNCH_FILE = REPO_ROOT / 'launch' / 'ebac.launch.py'
NODES = ['ebac_controller', 'dpm_monitor', 'mcap_recorder', 'joint_sim']


class _Recorded:
    created = []

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs
        _Recorded.created.append(self)


def _stub_modules(share_dir):
    kinds = {}
    for name in ('LaunchDescription', 'DeclareLaunchArgument', 'EmitEvent', 'OpaqueFunction',
                 'RegisterEventHandler', 'OnProcessExit', 'Shutdown', 'Node'):
        kinds[name] = type(name, (_Recorded,), {})

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    modules = {
        'launch': {'LaunchDescription': kinds['LaunchDescription']},
        'launch.actions': {k: kinds[k] for k in ('DeclareLaunchArgument', 'EmitEvent',
                                                 'OpaqueFunction', 'RegisterEventHandler')},
        'launch.event_handlers': {'OnProcessExit': kinds['OnProcessExit']},
        'launch.events': {'Shutdown': kinds['Shutdown']},
        'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration},
        'launch_ros': {}, 'launch_ros.actions': {'Node': kinds['Node']},
        'ament_index_python': {},
        'ament_index_python.packages': {'get_package_share_directory': lambda _p: share_dir},
    }
    stubs = {}
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        stubs[name] = module
    return stubs, kinds


@pytest.fixture
def launch(monkeypatch):
    stubs, kinds = _stub_modules(str(REPO_ROOT))
    for name, module in stubs.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('ebac_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _Recorded.created = []
    description = module.generate_launch_description()
    declared = {a.args[0]: a.kwargs['default_value'] for a in description.args[0]
                if isinstance(a, kinds['DeclareLaunchArgument'])}
    opaque = next(a for a in description.args[0] if isinstance(a, kinds['OpaqueFunction']))

    def run(**values):
        _Recorded.created = []
        context = {**declared, **values}
        actions = opaque.kwargs['function'](context)
        nodes = [a for a in actions if isinstance(a, kinds['Node'])]
        return nodes, actions, list(_Recorded.created)

    return declared, run, kinds


def test_declares_the_session_arguments_with_their_defaults(launch):
    declared, _run, _kinds = launch
    assert declared == {'preset': 'paper', 'mode': 'realtime', 'duration_s': '',
                        'params_file': '', 'record': 'true', 'output_dir': '',
                        'loop': 'composed', 'loop_cpu': ''}


@pytest.mark.parametrize('values', [
    {}, {'mode': 'lockstep', 'duration_s': '2.5'}, {'record': 'false', 'loop': 'separate'},
    {'preset': 'physical', 'output_dir': '/tmp/x'}])
def test_starts_the_plan_of_the_session(launch, values):
    declared, run, _kinds = launch
    nodes, _actions, _created = run(**values)
    plan = plan_session(config_dir=REPO_ROOT / 'config', **{**declared, **values})
    assert [n.kwargs['executable'] for n in nodes] == [p.name for p in plan.nodes]
    for node, node_plan in zip(nodes, plan.nodes):
        assert node.kwargs['package'] == 'ebac_ros'
        # A composed process keeps its nodes' own names: no name remap.
        assert node.kwargs.get('name') == (node_plan.name if len(node_plan.nodes) == 1
                                           else None)
        *files, overrides = node.kwargs['parameters']
        assert files == [str(p) for p in plan.params_files]
        assert yaml.safe_load(Path(overrides).read_text()) == {
            name: {'ros__parameters': params} for name, params in node_plan.params.items()}
        Path(overrides).unlink()


@pytest.mark.parametrize('values, last', [
    ({'mode': 'lockstep'}, 'mcap_recorder'),
    ({'mode': 'lockstep', 'record': 'false'}, 'dpm_monitor'),
    ({'mode': 'realtime', 'duration_s': '20', 'loop': 'separate'}, 'mcap_recorder'),
    ({'mode': 'realtime'}, 'ebac_loop')])
def test_the_launch_ends_when_the_last_node_has_drained(launch, values, last):
    # With a duration the monitor and the recorder end by themselves after the run (their
    # end_with_run) and the launch ends with the last of them; forever, with joint_sim.
    _declared, run, kinds = launch
    nodes, actions, _created = run(**values)
    handler = next(a for a in actions if isinstance(a, kinds['RegisterEventHandler']))
    on_exit = handler.args[0]
    assert on_exit.kwargs['target_action'] is next(
        n for n in nodes if n.kwargs['executable'] == last)
    assert isinstance(on_exit.kwargs['on_exit'][0].kwargs['event'], kinds['Shutdown'])
    forever = values.get('mode') == 'realtime' and not values.get('duration_s')
    plan = plan_session(**values)
    for name in ('dpm_monitor', 'mcap_recorder'):
        if any(name in p.nodes for p in plan.nodes):
            assert plan.node(name).get('end_with_run', False) is (not forever), name


@pytest.mark.parametrize('values, word', [
    ({'record': 'maybe'}, 'record'), ({'mode': 'fast'}, 'mode'),
    ({'mode': 'lockstep', 'duration_s': '0'}, 'duration_s'),
    ({'duration_s': 'ten'}, 'duration_s'), ({'preset': 'nope'}, 'preset'),
    ({'params_file': '/no/such.yaml'}, 'params_file'), ({'loop': 'fused'}, 'loop'),
    ({'loop_cpu': 'one'}, 'loop_cpu'), ({'loop_cpu': '4096'}, 'loop_cpu'),
    ({'loop_cpu': '-1'}, 'loop_cpu')])
def test_a_bad_argument_stops_the_launch_before_any_node(launch, values, word):
    _declared, run, kinds = launch
    with pytest.raises(EbacValueError, match=word):
        run(**values)
    assert not [a for a in _Recorded.created if isinstance(a, kinds['Node'])]


def test_lockstep_nodes_follow_sim_time_and_joint_sim_waits_for_the_recorder():
    plan = plan_session(mode='lockstep', config_dir=REPO_ROOT / 'config')
    assert plan.duration_s == 10.0
    assert [p.name for p in plan.nodes] == ['dpm_monitor', 'mcap_recorder', 'ebac_loop']
    assert set(plan.nodes[-1].nodes) == {'ebac_controller', 'joint_sim'}
    assert plan.node('ebac_controller') == {'use_sim_time': True}
    sim = plan.node('joint_sim')
    assert sim['clock_mode'] == 'lockstep' and sim['wait_for_subscribers'] == 2
    assert '/dpm_monitor/poles:1' in sim['wait_for_topics']
    realtime = plan_session(record='false', loop='separate', config_dir=REPO_ROOT / 'config')
    assert realtime.duration_s == 0.0
    assert [n.name for n in realtime.nodes] == ['ebac_controller', 'dpm_monitor', 'joint_sim']
    assert realtime.node('joint_sim')['wait_for_subscribers'] == 1


def test_loop_cpu_keeps_one_cpu_for_the_loop_thread_and_the_others_for_the_readers(
        monkeypatch):
    import ebac_ros.session as session
    monkeypatch.setattr(session, 'allowed_cpus', lambda: frozenset({0, 1, 2, 3}))
    for loop in ('composed', 'separate'):
        plan = plan_session(loop_cpu='2', loop=loop, config_dir=REPO_ROOT / 'config')
        assert plan.node('joint_sim')['loop_cpu'] == 2
        assert plan.node('dpm_monitor')['cpus'] == '0-1,3'
        assert plan.node('mcap_recorder')['cpus'] == '0-1,3'
        assert 'cpus' not in plan.node('ebac_controller')
    plain = plan_session(config_dir=REPO_ROOT / 'config')
    assert 'loop_cpu' not in plain.node('joint_sim') and 'cpus' not in plain.node('dpm_monitor')
    monkeypatch.setattr(session, 'allowed_cpus', lambda: frozenset({0}))
    with pytest.raises(EbacValueError, match='loop_cpu: CPU 0 is the only one'):
        plan_session(loop_cpu='0', config_dir=REPO_ROOT / 'config')


@pytest.mark.parametrize(
    'preset', sorted(path.name for path in (REPO_ROOT / 'config').glob('*.yaml')))
def test_preset_has_a_parameter_block_per_launched_node(preset):
    # The launch file names each node after its executable; the preset's top-level keys are
    # node names, so every launched node must find its ros__parameters block.
    content = yaml.safe_load((REPO_ROOT / 'config' / preset).read_text())
    for node in NODES:
        block = content.get(node, content.get('/' + node, {}))
        assert 'ros__parameters' in block, f'{preset}: no {node} block'
