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
from ebac_ros.preset import node_blocks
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
                 'RegisterEventHandler', 'OnProcessExit', 'OnProcessIO', 'Shutdown', 'Node'):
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
        'launch.event_handlers': {'OnProcessExit': kinds['OnProcessExit'],
                                  'OnProcessIO': kinds['OnProcessIO']},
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
                        'loop': 'composed', 'loop_cpu': '', 'namespace': '',
                        'plant': 'joint_sim', 'commands_topic': ''}


@pytest.mark.parametrize('values', [
    {}, {'mode': 'lockstep', 'duration_s': '2.5'}, {'record': 'false', 'loop': 'separate'},
    {'preset': 'physical', 'output_dir': '/tmp/x'},
    {'namespace': 'arm1', 'mode': 'lockstep', 'loop': 'separate'},
    {'plant': 'mujoco', 'preset': 'physical', 'mode': 'lockstep', 'duration_s': '1'},
    {'plant': 'none', 'commands_topic': '/arm_effort_controller/commands'}])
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
        # Keyed by the node's full name, which rcl matches in the node's namespace.
        assert yaml.safe_load(Path(overrides).read_text()) == {
            f'{plan.namespace.rstrip("/")}/{name}': {'ros__parameters': params}
            for name, params in node_plan.params.items()}
        assert node.kwargs['namespace'] == plan.namespace
        assert node.kwargs['remappings'] == [tuple(r.split(':=')) for r in plan.remaps]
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
    handler = next(a for a in actions if isinstance(a, kinds['RegisterEventHandler'])
                   and 'on_exit' in a.args[0].kwargs
                   and isinstance(a.args[0].kwargs['on_exit'], list))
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
    ({'loop_cpu': '-1'}, 'loop_cpu'), ({'namespace': '1arm'}, 'namespace'),
    ({'namespace': 'arm 1'}, 'namespace'), ({'plant': 'gazebo'}, 'plant'),
    ({'plant': 'none', 'mode': 'lockstep', 'duration_s': '1'}, 'mode'),
    ({'plant': 'none', 'duration_s': '5'}, 'duration_s'),
    ({'plant': 'mujoco', 'loop_cpu': '0'}, 'loop_cpu'),
    ({'plant': 'none', 'commands_topic': 'two words'}, 'commands_topic')])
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
    # Relative: joint_sim resolves them in its own namespace.
    assert 'dpm_monitor/poles:1' in sim['wait_for_topics'].split(',')
    realtime = plan_session(record='false', loop='separate', config_dir=REPO_ROOT / 'config')
    assert realtime.duration_s == 0.0
    assert [n.name for n in realtime.nodes] == ['ebac_controller', 'dpm_monitor', 'joint_sim']
    assert realtime.node('joint_sim')['wait_for_subscribers'] == 1
    # in real time the monitor takes the newest record; in lockstep every one
    assert realtime.node('dpm_monitor') == {'input_policy': 'newest'}
    assert 'input_policy' not in plan.node('dpm_monitor')


def test_the_plant_argument_picks_the_plant_node_and_the_model_source():
    mujoco = plan_session(plant='mujoco', preset='physical', mode='lockstep', duration_s='1',
                          config_dir=REPO_ROOT / 'config')
    # its own process (loop:=composed is joint_sim's), the model from its MJCF's description
    assert [p.name for p in mujoco.nodes] == ['ebac_controller', 'dpm_monitor', 'mcap_recorder',
                                              'mujoco_joint']
    assert mujoco.plant_node == 'mujoco_joint' and mujoco.loop_process == 'mujoco_joint'
    assert mujoco.node('ebac_controller')['model_node'] == 'mujoco_joint'
    assert mujoco.node('dpm_monitor')['model_node'] == 'mujoco_joint'
    gate = mujoco.node('mujoco_joint')
    assert gate['clock_mode'] == 'lockstep' and gate['duration_s'] == 1.0
    assert 'mujoco_joint/config:2' in gate['wait_for_topics'].split(',')
    hardware = plan_session(plant='none', commands_topic='/arm_effort_controller/commands',
                            config_dir=REPO_ROOT / 'config')
    # no plant node: forever, ended by Ctrl-C; the model from the monitor's plant.* block
    assert [p.name for p in hardware.nodes] == ['ebac_controller', 'dpm_monitor',
                                                'mcap_recorder']
    assert hardware.plant_node is None and hardware.last_process == 'ebac_controller'
    assert hardware.node('ebac_controller')['model_node'] == 'dpm_monitor'
    assert 'end_with_run' not in hardware.node('mcap_recorder')
    assert hardware.remaps == ('effort_controller/commands:=/arm_effort_controller/commands',)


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
    # The keys are wildcards (/**/joint_sim): a block applies in the root and under any
    # namespace alike, as rcl matches it.
    content = yaml.safe_load((REPO_ROOT / 'config' / preset).read_text())
    for namespace in ('/', '/arm1', '/robots/arm2'):
        for node in NODES:
            assert node_blocks(content, node, namespace), f'{preset}: no {node} block'


class _Exited:
    def __init__(self, returncode):
        self.returncode = returncode


class _Output:
    def __init__(self, text):
        self.text = text


def _failure_handlers(actions, kinds, executable):
    """Return (on_stderr, on_exit) the launch registered for the node of ``executable``."""
    node = next(a for a in actions if isinstance(a, kinds['Node'])
                and a.kwargs['executable'] == executable)
    handlers = [a.args[0] for a in actions if isinstance(a, kinds['RegisterEventHandler'])
                and a.args[0].kwargs['target_action'] is node]
    on_stderr = next(h.kwargs['on_stderr'] for h in handlers
                     if isinstance(h, kinds['OnProcessIO']))
    on_exit = next(h.kwargs['on_exit'] for h in handlers
                   if isinstance(h, kinds['OnProcessExit']) and callable(h.kwargs['on_exit']))
    return on_stderr, on_exit


@pytest.mark.parametrize('executable', ['ebac_loop', 'dpm_monitor', 'mcap_recorder'])
def test_a_node_that_fails_ends_the_launch_with_its_reason(launch, executable):
    # An exception in an event handler is what makes ros2 launch return 1.
    _declared, run, kinds = launch
    _nodes, actions, _created = run()
    on_stderr, on_exit = _failure_handlers(actions, kinds, executable)
    on_stderr(_Output(b'[INFO] starting\n'))
    on_stderr(_Output(b"mcap_recorder: compression: unknown value 'brotli'\n\n"))
    with pytest.raises(RuntimeError, match=f'{executable} exited with code 2: mcap_recorder: '
                       "compression: unknown value 'brotli'"):
        on_exit(_Exited(2), None)
    # The end of the run and the signals of a shutdown are no failure.
    for code in (0, -2, -15):
        assert on_exit(_Exited(code), None) is None


def _params(tmp_path, text):
    path = tmp_path / 'extra.yaml'
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize('text, reason', [
    ('/**/ebac_controller:\n  ros__parameters:\n    k_pf: 80\n',
     r'k_pf: wrong type: expected a double, got an integer 80 \(a double needs a decimal '
     r'point: write 80.0\)'),
    ('ebac_controller:\n  ros__parameters:\n    alpha: -1.0\n',
     'alpha: -1.0 is below the minimum 0.0'),
    ('ebac_controller:\n  ros__parameters:\n    kp_law: cubic\n', "kp_law: 'cubic' is not one"),
    ('/**:\n  ros__parameters:\n    period_s: 1\n', 'period_s: wrong type'),
    ('dpm_monitor:\n  ros__parameters:\n    cpus: "4096"\n', 'cpus:'),
    ('ebac_controller:\n  ros__parameters:\n    k_vf: 0.0\n',
     'starting gains are refused by the stability guard on the joint_sim model: at e = '),
    ('ebac_contoller:\n  ros__parameters:\n    k_vf: 1.0\n', "unknown node 'ebac_contoller'"),
    ('ebac_controller:\n  ros__parameters:\n    k_vff: 1.0\n', "unknown parameter 'k_vff'"),
    # the recorder's and the MuJoCo joint's blocks, by the tables the nodes declare from
    ('mcap_recorder:\n  ros__parameters:\n    chunk_size_bytes: big\n',
     'mcap_recorder: chunk_size_bytes: wrong type: expected an integer'),
    ('mcap_recorder:\n  ros__parameters:\n    compression: gzip\n', "compression: 'gzip'"),
    ('mcap_recorder:\n  ros__parameters:\n    topic: [/a]\n', "unknown parameter 'topic'"),
    ('/**/mujoco_joint:\n  ros__parameters:\n    period_s: 5\n',
     'mujoco_joint: period_s: wrong type: expected a double'),
    ('mujoco_joint:\n  ros__parameters:\n    clock_mode: fast\n', "clock_mode: 'fast'"),
])
def test_a_params_file_the_nodes_would_refuse_stops_the_launch(launch, tmp_path, text, reason):
    _declared, run, kinds = launch
    with pytest.raises(EbacValueError, match=f'params_file: .*{reason}'):
        run(params_file=_params(tmp_path, text))
    assert not [a for a in _Recorded.created if isinstance(a, kinds['Node'])]


def test_the_guard_override_and_a_stable_change_start(launch, tmp_path):
    _declared, run, _kinds = launch
    # stability_guard: false is the controller's own override: unjudged, as ros2 param set.
    nodes, _actions, _created = run(params_file=_params(
        tmp_path, '/**/ebac_controller:\n  ros__parameters:\n    k_vf: 0.0\n'
        '    stability_guard: false\n'))
    assert nodes
    nodes, _actions, _created = run(params_file=_params(
        tmp_path, '/**/ebac_controller:\n  ros__parameters:\n    k_pf: 65.0\n    k_vf: 1e1\n'))
    assert nodes


def test_bare_node_keys_are_refused_under_a_namespace(tmp_path):
    # rcl applies 'ebac_controller:' to /ebac_controller only: under /arm1 it would be ignored.
    extra = _params(tmp_path, 'ebac_controller:\n  ros__parameters:\n    k_pf: 65.0\n')
    with pytest.raises(EbacValueError, match='applies to no node under /arm1'):
        plan_session(namespace='arm1', params_file=extra, config_dir=REPO_ROOT / 'config')
    assert plan_session(params_file=extra, config_dir=REPO_ROOT / 'config').namespace == '/'
    wildcard = _params(tmp_path, '/arm1/ebac_controller:\n  ros__parameters:\n    k_pf: 65.0\n')
    plan = plan_session(namespace='/arm1/', params_file=wildcard, mode='lockstep',
                        config_dir=REPO_ROOT / 'config')
    assert plan.namespace == '/arm1' and plan.remaps == ('/clock:=/arm1/clock',)
