"""
A run of the loop as the launch file starts it: which nodes, with which files and parameters.

``launch/ebac.launch.py``, ``ebac_demo`` and the tests build their node list from
:func:`plan_session`, so a test that starts the plan's processes runs exactly what
``ros2 launch ebac_ros ebac.launch.py`` runs. The launch arguments are validated here, before
any node starts. No ROS import.
"""

from dataclasses import dataclass
from pathlib import Path
import re
from typing import Any, Dict, Optional, Tuple

from ebac_ros.core.errors import EbacValueError
from ebac_ros.cpus import allowed_cpus, format_cpu_list
from ebac_ros.preset import check_params_files, full_name, preset_file
from ebac_ros.wire.topics import CLOCK, COMMANDS, DOMINANT, JOINT_STATES, POLES, relative

MODES = ('realtime', 'lockstep')
#: ``composed``: joint_sim and ebac_controller in one process (``ebac_loop``), as ros2_control
#: runs hardware and controllers; ``separate``: one process per node.
LOOPS = ('composed', 'separate')
#: What the loop closes around: ``joint_sim`` (the package's simulator), ``mujoco``
#: (``mujoco_joint``, the MJCF behind ros2_control's topics, a process of its own) or ``none``
#: (real hardware, or any plant behind ros2_control's topics, started by the user).
PLANTS = ('joint_sim', 'mujoco', 'none')
#: The plant node each ``plant`` starts.
PLANT_NODES = {'joint_sim': 'joint_sim', 'mujoco': 'mujoco_joint'}
#: Lockstep runs flat out: without a duration it would fill the disk with one step.
LOCKSTEP_DEFAULT_DURATION_S = 10.0
#: Started first to last: joint_sim last, and it waits for the others (see its docstring).
NODE_ORDER = ('ebac_controller', 'dpm_monitor', 'mcap_recorder', 'joint_sim')
#: With a duration, the nodes that end by themselves after the loop, in the order they end
#: (``end_with_run``): the monitor once it has answered every record, then the recorder once
#: the monitor's last reports are written. The last one present ends the session.
DRAIN_ORDER = ('dpm_monitor', 'mcap_recorder')
#: The executable that hosts several nodes, and which.
HOSTS = {'ebac_loop': ('joint_sim', 'ebac_controller')}
#: joint_sim's ``start_delay_s`` after the start gate. The gate counts subscriptions in the
#: graph, which shows a reader once the writer's side has matched it; a volatile reader drops
#: what comes before its own side has matched the writer (a DDS property: Fast-DDS issues
#: #2062, #2641), which can take a few hundred ms on a loaded machine.
START_SETTLE_S = 0.5
#: A ROS namespace as ``namespace:=`` takes it (``arm1``, ``/arm1``, ``robots/arm1``).
_NAMESPACE_RE = re.compile(r'^/?([A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*)?/?$')
_TRUE = ('true', '1', 'yes', 'on')
_FALSE = ('false', '0', 'no', 'off')


@dataclass(frozen=True)
class NodePlan:
    """One process of a session: its executable and the parameters of each node it hosts."""

    name: str
    params: Dict[str, Dict[str, Any]]

    @property
    def nodes(self) -> Tuple[str, ...]:
        """Return the names of the ROS nodes this process hosts."""
        return tuple(self.params)


@dataclass(frozen=True)
class SessionPlan:
    """The nodes of a session, in start order, and the params files every node loads."""

    preset: str
    mode: str
    duration_s: float
    record: bool
    params_files: Tuple[Path, ...]
    nodes: Tuple[NodePlan, ...]
    #: The namespace of every node ('/': the root), e.g. '/arm1'.
    namespace: str = '/'
    #: Remap rules every process gets (``from:=to``): a lockstep arm's own clock, the
    #: hardware's commands topic.
    remaps: Tuple[str, ...] = ()
    #: The ``plant`` argument (PLANTS).
    plant: str = 'joint_sim'

    @property
    def plant_node(self) -> Optional[str]:
        """Return the plant node the plan starts (joint_sim, mujoco_joint), None for hardware."""
        return PLANT_NODES.get(self.plant)

    @property
    def last_process(self) -> str:
        """
        Return the process whose exit ends the session.

        With a duration, the last of DRAIN_ORDER that the plan runs (it ends only after the
        others have drained); forever, the loop's process (the controller's with hardware).
        """
        names = [p.name for p in self.nodes]
        if self.duration_s > 0.0:
            for name in reversed(DRAIN_ORDER):
                if name in names:
                    return name
        return self.loop_process

    @property
    def loop_process(self) -> str:
        """Return the process that hosts the plant node (the controller's with hardware)."""
        node = self.plant_node or 'ebac_controller'
        return next(p.name for p in self.nodes if node in p.nodes)

    def node(self, name: str) -> Dict[str, Any]:
        """Return the parameters of ROS node ``name`` (``KeyError`` when there is none)."""
        for plan in self.nodes:
            if name in plan.params:
                return plan.params[name]
        raise KeyError(name)


def parse_bool(name: str, text: Any) -> bool:
    """Return a launch argument's bool ('true'/'false', '1'/'0', ...), or raise naming it."""
    word = str(text).strip().lower()
    if word in _TRUE:
        return True
    if word in _FALSE:
        return False
    raise EbacValueError(name, f'{text!r} is not a bool; write true or false')


def parse_duration(mode: str, text: Any) -> float:
    """Return the sim time to run (s): '' is forever in real time, 10 s in lockstep."""
    word = str(text).strip()
    if word in ('', 'auto'):
        return LOCKSTEP_DEFAULT_DURATION_S if mode == 'lockstep' else 0.0
    try:
        duration_s = float(word)
    except ValueError as err:
        raise EbacValueError('duration_s', f'{text!r} is not a number of seconds') from err
    if not duration_s >= 0.0 or duration_s == float('inf'):
        raise EbacValueError('duration_s', f'{text!r}: give a finite duration >= 0 (0 = forever)')
    if mode == 'lockstep' and duration_s == 0.0:
        raise EbacValueError('duration_s', 'lockstep runs as fast as the machine can and '
                             'needs a duration > 0')
    return duration_s


def start_gate(record: bool, lockstep: bool = False,
               plant_node: str = 'joint_sim') -> Tuple[int, str]:
    """
    Return the plant node's ``wait_for_subscribers`` and ``wait_for_topics`` for a session.

    The first sample waits until the controller (and the recorder) subscribe to the joint
    states, and the monitor (and the recorder) to what the controller and the monitor publish,
    and in lockstep the controller (and the recorder) to ``/clock``, so the bag holds the run
    from sample 0.
    """
    extra = 1 if record else 0
    # Relative names: joint_sim resolves them in its namespace (and through its remaps).
    topics = [f'ebac_controller/state:{1 + extra}', f'{plant_node}/config:{1 + extra}']
    if record:
        # The configs too: a bag whose config records come after the first samples would have
        # samples that nothing in the bag describes yet.
        topics += ['effort_controller/commands:2', 'dpm_monitor/poles:1',
                   'dpm_monitor/dominant:1', 'ebac_controller/config:1',
                   'dpm_monitor/config:1']
    if lockstep:
        topics.append(f'{CLOCK}:{1 + extra}')
    return 1 + extra, ','.join(topics)


def add_listener(plan: 'SessionPlan', topics: Tuple[str, ...]) -> None:
    """
    Make the plant node wait for one more subscriber on each of ``topics`` (a test, the demo).

    ``/joint_states`` counts in ``wait_for_subscribers``; any other topic in
    ``wait_for_topics``; a listener to both ``/dpm_monitor/poles`` and ``dominant`` in the
    monitor's ``wait_for_readers`` too.
    """
    if plan.plant_node is None:
        raise EbacValueError('plant', 'no plant node in the plan to wait for listeners')
    sim = plan.node(plan.plant_node)
    wanted = dict(entry.rsplit(':', 1) for entry in sim['wait_for_topics'].split(',') if entry)
    topics = tuple(relative(topic) for topic in topics)    # the root's names, or relative ones
    for topic in topics:
        if topic == relative(JOINT_STATES):
            sim['wait_for_subscribers'] += 1
        else:
            wanted[topic] = str(int(wanted.get(topic, '0')) + 1)
    sim['wait_for_topics'] = ','.join(f'{t}:{n}' for t, n in wanted.items())
    if relative(POLES) in topics and relative(DOMINANT) in topics:
        # The monitor's writers must match the listener too (its wait_for_readers).
        monitor = plan.node('dpm_monitor')
        monitor['wait_for_readers'] = int(monitor.get('wait_for_readers', 0)) + 1


def parse_loop_cpu(text: Any) -> Optional[Tuple[int, str]]:
    """
    Return (the loop thread's CPU, the other CPUs as a cpulist) of ``loop_cpu``; '' is None.

    Raises ``EbacValueError`` naming ``loop_cpu`` unless it is one CPU this process may run
    on and at least one other is left for the monitor and the recorder.
    """
    word = str(text).strip()
    if word == '':
        return None
    try:
        cpu = int(word)
    except ValueError:
        raise EbacValueError('loop_cpu', f'{text!r} is not a CPU number') from None
    allowed = allowed_cpus()
    if cpu not in allowed:
        raise EbacValueError('loop_cpu', f'CPU {cpu} is not one this process may run on '
                             f'({format_cpu_list(allowed)})')
    others = allowed - {cpu}
    if not others:
        raise EbacValueError('loop_cpu', f'CPU {cpu} is the only one: no CPU is left for the '
                             'monitor and the recorder')
    return cpu, format_cpu_list(others)


def plan_session(preset: str = 'paper', mode: str = 'realtime', duration_s: Any = '',
                 record: Any = 'true', output_dir: str = '', params_file: str = '',
                 loop: str = 'composed', config_dir: Optional[Path] = None,
                 loop_cpu: Any = '', namespace: str = '', plant: str = 'joint_sim',
                 commands_topic: str = '') -> SessionPlan:
    """
    Return the plan of a session from the launch arguments, or raise ``EbacValueError``.

    ``preset`` names ``<config_dir>/<preset>.yaml`` (or is a path); ``params_file``, when
    given, is loaded after it by every node (its values win). ``output_dir`` overrides the
    preset's recorder folder; ``loop`` is ``composed`` or ``separate``; ``loop_cpu`` pins
    joint_sim's loop thread to that CPU and the monitor and the recorder to the others.
    ``namespace`` puts every node in it (``arm1``: ``/arm1/joint_sim``, its topics
    ``/arm1/joint_states``, ...); in lockstep the arm's ``/clock`` is ``<namespace>/clock``, so
    that two lockstep arms keep their own time. Every params file is checked as the nodes
    will check it (:func:`ebac_ros.preset.check_params_files`), before any node starts.

    ``plant`` (PLANTS) is what the loop closes around. ``mujoco`` starts ``mujoco_joint`` (its
    own process: ``loop`` applies to joint_sim only) and the controller's and the monitor's
    ``model_node`` is it. ``none`` starts no plant: real time only, forever (the hardware
    does not end), the model from the monitor's own ``plant.*`` parameters (``model_node``
    dpm_monitor); ``commands_topic`` names the hardware's effort command topic (ros2_control:
    ``/<controller>/commands``), remapped for every node.
    """
    if plant not in PLANTS:
        raise EbacValueError('plant', f'{plant!r}: choose one of {", ".join(PLANTS)}')
    if plant == 'none' and mode != 'realtime':
        raise EbacValueError('mode', f'{mode!r} with plant:=none: real hardware runs in real '
                             'time only')
    if plant == 'none' and str(duration_s).strip() not in ('', '0', '0.0'):
        raise EbacValueError('duration_s', f'{duration_s!r} with plant:=none: the hardware '
                             'runs until Ctrl-C (no duration)')
    commands = str(commands_topic).strip()
    if commands and not re.match(r'^[~/A-Za-z][A-Za-z0-9_/~]*$', commands):
        raise EbacValueError('commands_topic', f'{commands_topic!r} is not a topic name')
    if mode not in MODES:
        raise EbacValueError('mode', f'{mode!r}: choose one of {", ".join(MODES)}')
    if loop not in LOOPS:
        raise EbacValueError('loop', f'{loop!r}: choose one of {", ".join(LOOPS)}')
    ns = parse_namespace(namespace)
    duration = parse_duration(mode, duration_s)
    recording = parse_bool('record', record)
    pinning = parse_loop_cpu(loop_cpu)
    if pinning is not None and plant != 'joint_sim':
        raise EbacValueError('loop_cpu', f"pins joint_sim's loop thread; plant:={plant} has none")
    try:
        files = [preset_file(preset) if config_dir is None
                 else _in_dir(config_dir, preset)]
    except EbacValueError as err:
        raise EbacValueError('preset', str(err)) from err
    if str(params_file).strip():
        extra = Path(str(params_file)).expanduser()
        if not extra.is_file():
            raise EbacValueError('params_file', f'no file {extra}')
        files.append(extra)
    # Raises naming the file, the node and the parameter: types, ranges, the guard.
    check_params_files(files, ns)
    lockstep = mode == 'lockstep'
    plant_node = PLANT_NODES.get(plant)
    subscribers, topics = start_gate(recording, lockstep, plant_node or 'joint_sim')
    per_node: Dict[str, Dict[str, Any]] = {}
    for name in NODE_ORDER:
        if name == 'mcap_recorder' and not recording:
            continue
        if name == 'joint_sim':
            if plant_node is None:
                continue
            name = plant_node
        params: Dict[str, Any] = {}
        if name == plant_node:
            params = {'clock_mode': mode, 'duration_s': duration,
                      'wait_for_subscribers': subscribers, 'wait_for_topics': topics,
                      'start_delay_s': START_SETTLE_S}
        elif name == 'dpm_monitor':
            if recording:
                # The first pole report waits until the monitor's own writers match the
                # recorder's readers (joint_sim's gate sees them in its graph earlier).
                params['wait_for_readers'] = 1
            if not lockstep:
                # In real time a report needs the newest record, not every one.
                params['input_policy'] = 'newest'
        elif name in ('ebac_controller', 'mcap_recorder'):
            # In lockstep they follow /clock: the controller's staleness and every stamp of
            # their diagnostics are sim time, like joint_sim's and the monitor's.
            params = {'use_sim_time': lockstep}
        if name in ('dpm_monitor', 'mcap_recorder') and duration > 0.0:
            # They end by themselves once the loop has ended and they have drained: the
            # launch and the demo wait for that instead of signalling a node with data queued.
            params['end_with_run'] = True
        if name == 'mcap_recorder' and output_dir:
            params['output_dir'] = str(output_dir)
        if plant != 'joint_sim' and name in ('ebac_controller', 'dpm_monitor'):
            # the model: mujoco_joint's description of its MJCF, or the monitor's own
            params['model_node'] = plant_node or 'dpm_monitor'
        if pinning is not None:
            if name == 'joint_sim':
                params['loop_cpu'] = pinning[0]
            elif name in ('dpm_monitor', 'mcap_recorder'):
                params['cpus'] = pinning[1]
        per_node[name] = params
    nodes = []
    for name, params in per_node.items():
        if loop == 'composed' and plant == 'joint_sim' and name in HOSTS['ebac_loop']:
            if name == 'joint_sim':   # the loop process starts where joint_sim did
                nodes.append(NodePlan('ebac_loop', {n: per_node[n]
                                                    for n in HOSTS['ebac_loop']}))
            continue
        nodes.append(NodePlan(name, {name: params}))
    remaps = (f'{CLOCK}:={ns}{CLOCK}',) if lockstep and ns != '/' else ()
    if commands:
        remaps += (f'{relative(COMMANDS)}:={commands}',)
    return SessionPlan(preset=preset, mode=mode, duration_s=duration, record=recording,
                       params_files=tuple(files), nodes=tuple(nodes), namespace=ns,
                       remaps=remaps, plant=plant)


def parse_namespace(text: Any) -> str:
    """Return the namespace of ``namespace:=`` as ROS names it: '' -> '/', 'arm1' -> '/arm1'."""
    word = str(text).strip()
    if not _NAMESPACE_RE.match(word):
        raise EbacValueError('namespace', f'{text!r} is not a ROS namespace (tokens of letters, '
                             'digits and _, each starting with a letter, separated by /)')
    return '/' + word.strip('/') if word.strip('/') else '/'


def _in_dir(config_dir: Path, preset: str) -> Path:
    path = Path(preset)
    if path.suffix in ('.yaml', '.yml') and path.is_file():
        return path
    candidate = Path(config_dir) / f'{preset}.yaml'
    if not candidate.is_file():
        installed = sorted(p.stem for p in Path(config_dir).glob('*.yaml'))
        raise EbacValueError('preset', f'{preset!r} not found in {config_dir} (installed: '
                             f'{", ".join(installed)})')
    return candidate


def overrides_yaml(plan: NodePlan, namespace: str = '/') -> str:
    """
    Return a params file (YAML) with the plan's parameters, a block per hosted node.

    Keyed by each node's fully qualified name in ``namespace`` (``/arm1/joint_sim``), the key
    rcl matches there.
    """
    import yaml
    return yaml.safe_dump({full_name(namespace, node): {'ros__parameters': dict(params)}
                           for node, params in plan.params.items()}, sort_keys=False)


def ros_args(plan: NodePlan, files: Tuple[Path, ...], overrides_file: Path,
             namespace: str = '/', remaps: Tuple[str, ...] = ()) -> list:
    """
    Return the ``--ros-args`` of a process of the plan (as ``ros2 launch`` passes them).

    ``overrides_file`` is where the caller wrote :func:`overrides_yaml` of the plan;
    ``namespace`` and ``remaps`` are the session's (:attr:`SessionPlan.namespace`, ``remaps``).
    """
    args = ['--ros-args']
    if namespace != '/':
        args += ['-r', f'__ns:={namespace}']
    for rule in remaps:
        args += ['-r', rule]
    for path in tuple(files) + (Path(overrides_file),):
        args += ['--params-file', str(path)]
    return args
