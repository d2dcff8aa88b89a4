"""
Presets: the parameters of every node, their descriptions and ranges, and the core objects.

One table, :data:`PARAMETERS`, is the single source of truth: the nodes declare their ROS
parameters from it (defaults are the ``paper`` preset, so the embedded defaults run the paper's
experiment), the YAML files in ``config/`` override it per preset, and the offline tools build the
same core objects from the same values. No ROS import here.
"""

from dataclasses import replace
import math
from pathlib import Path
import re
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from ebac_ros.core import Drive, EbacParams, FlexibleJointPlant, LoopModel, StepProfile
from ebac_ros.core.errors import EbacValueError
from ebac_ros.cpus import cpu_list_reason
from ebac_ros.param_tables import OTHER_PARAMETERS, ParamSpec
from ebac_ros.paths import config_dir
import yaml

INF = math.inf


_PAPER_ZEROS_RE = [-102.0, -102.0, -0.867893, -0.867893]
_PAPER_ZEROS_IM = [1.18, -1.18, 1.177007, -1.177007]
_PAPER_POLES_RE = [-100.867893, -100.867893]
_PAPER_POLES_IM = [1.177007, -1.177007]

_MODEL: Dict[str, ParamSpec] = {
    'plant.model': ParamSpec('coefficients', 'Plant form: "coefficients" (a1..a7, b of eq. 14) '
                             'or "physical" (constants of eq. 12 through eq. 15)', read_only=True,
                             choices=('coefficients', 'physical')),
    **{f'plant.a{i}': ParamSpec(-1.0 if i == 4 else 1.0, f'Coefficient a{i} of eq. (14)',
                                -1e12, 1e12, read_only=True) for i in range(1, 8)},
    'plant.b': ParamSpec(1.0, 'Input gain b of eq. (14)', -1e12, 1e12, read_only=True),
    'plant.j_m_kgm2': ParamSpec(1.0, 'Rotor inertia J_M (kg m^2), physical form', 1e-9, 1e6,
                                read_only=True),
    'plant.b_m_nms': ParamSpec(0.0, 'Motor viscous damping B_M (N m s/rad), physical form', 0.0,
                               1e6, read_only=True),
    'plant.k_nm_rad': ParamSpec(1.0, 'Joint stiffness k (N m/rad), physical form', 1e-9, 1e9,
                                read_only=True),
    'plant.gear_ratio': ParamSpec(1.0, 'Gear ratio n of eq. (12) (sign sets the coupling '
                                  'direction), physical form', -1e6, 1e6, read_only=True),
    'plant.m_kg': ParamSpec(1.0, 'Link mass m (kg), physical form', 1e-9, 1e6, read_only=True),
    'plant.l_m': ParamSpec(1.0, 'Link length l (m), physical form', 1e-9, 1e6, read_only=True),
    'plant.b_l_nms': ParamSpec(0.0, 'Link viscous damping B_L (N m s/rad), physical form', 0.0,
                               1e6, read_only=True),
    'plant.g_m_s2': ParamSpec(9.81, 'Gravity g (m/s^2), physical form', 0.0, 100.0,
                              read_only=True),
    'drive.enabled': ParamSpec(True, 'Put the compensator G_c in the drive (paper preset)',
                               read_only=True),
    'drive.zeros_re': ParamSpec(_PAPER_ZEROS_RE, 'Real parts of the zeros of G_c (rad/s)',
                                read_only=True),
    'drive.zeros_im': ParamSpec(_PAPER_ZEROS_IM, 'Imaginary parts of the zeros of G_c (rad/s)',
                                read_only=True),
    'drive.poles_re': ParamSpec(_PAPER_POLES_RE, 'Real parts of the poles of G_c (rad/s)',
                                read_only=True),
    'drive.poles_im': ParamSpec(_PAPER_POLES_IM, 'Imaginary parts of the poles of G_c (rad/s)',
                                read_only=True),
    'drive.gain': ParamSpec(10.0, 'Gain of G_c (monic zeros and poles)', -1e12, 1e12,
                            read_only=True),
    'drive.filter_tau_s': ParamSpec(1e-5, 'Time constant tau_c (s) of the filter that makes an '
                                    'improper G_c realizable', 0.0, 1.0, read_only=True),
}

PARAMETERS: Dict[str, Dict[str, ParamSpec]] = {
    'joint_sim': {
        'period_s': ParamSpec(1e-3, 'Sample period (s)', 1e-5, 1.0, read_only=True),
        'clock_mode': ParamSpec('lockstep', '"lockstep": publish /clock and advance one sample '
                                'per command; "realtime": wall-clock timer', read_only=True,
                                choices=('lockstep', 'realtime')),
        'clock_period_s': ParamSpec(0.01, 'Lockstep: publish /clock at the first sample and then '
                                    'every this much sim time (s); 0 = every sample', 0.0, 10.0),
        'lockstep_timeout_s': ParamSpec(0.5, 'Lockstep: wall time without the command of a '
                                        'sample after which the stall is reported (ERROR on '
                                        '/diagnostics); time holds until it comes (s)',
                                        1e-3, 60.0),
        'start_delay_s': ParamSpec(0.0, 'Wall time to wait before the first sample (s), for '
                                   'subscribers to connect', 0.0, 60.0),
        'duration_s': ParamSpec(0.0, 'Stop after this much simulated time (s); 0 = run forever',
                                0.0, 1e7),
        'wait_for_subscribers': ParamSpec(
            1, 'Lockstep: before the first sample wait until this many subscriptions on '
            'joint_states are matched and a command publisher is (0 = start at once)', 0, 10000),
        'wait_for_topics': ParamSpec(
            '', 'Before the first sample also wait for subscriptions on these topics: '
            'comma-separated TOPIC or TOPIC:COUNT entries (e.g. dpm_monitor/poles:1; a '
            "relative one is in the node's namespace)",
            read_only=True),
        'round_trip_file': ParamSpec('', 'At the end of the run write the state-to-command round '
                                     'trip histogram here as CSV (upper bin edge in us, count; '
                                     "'' = none)", read_only=True),
        'substeps': ParamSpec(1, 'Sub-steps per sample for the residual x3 - sin(x3)', 1, 1000,
                              read_only=True),
        'loop_priority': ParamSpec(0, 'SCHED_FIFO priority of the loop thread, like '
                                   "ros2_control's thread_priority (0 = normal scheduling; "
                                   'needs root or CAP_SYS_NICE)', 0, 99, read_only=True),
        'loop_cpu': ParamSpec(-1, 'CPU the loop thread is pinned to (-1 = any)', -1, 1023,
                              read_only=True),
        'initial_state': ParamSpec([0.0, 0.0, 0.0, 0.0], 'Initial (x1, x2, x3, x4): motor and '
                                   'link angle (rad) and rate (rad/s)', read_only=True),
        'joint_count': ParamSpec(1, 'Number of identical, independent simulated joints (same '
                                 'model and initial state); N > 1: one /joint_states message '
                                 'names motor_joint_1, link_joint_1, ..., and data[i] of a '
                                 'command drives joint i + 1', 1, 64, read_only=True),
        'command_timeout_s': ParamSpec(0.05, 'Real time: a command older than this is stale and '
                                       'the drive input goes to 0 (s)', 1e-4, 10.0),
        'max_link_turns': ParamSpec(10.0, 'End the run (ERROR on /diagnostics with the reason, '
                                    'exit 0) when the link angle |x3| exceeds this many turns '
                                    'or a state is not finite: a diverging loop, not data '
                                    '(0 = no bound)', 0.0, 1e9),
        **_MODEL,
    },
    'ebac_controller': {
        'law': ParamSpec('ebac', '"ebac" (gains follow the error, eq. 8) or "fixed" (K_p = '
                         'K_pf, K_v = K_vf)', choices=('ebac', 'fixed')),
        'alpha': ParamSpec(2.0, 'Slope alpha of K_p(e) (1/output^2)', 0.0, 1e6),
        'beta': ParamSpec(1.0, 'Slope beta of K_v(e) (1/output^2)', 0.0, 1e6),
        'k_pf': ParamSpec(70.0, 'Final position gain K_pf', 1e-9, 1e9),
        'k_vf': ParamSpec(5.5, 'Final velocity gain K_vf (s)', 0.0, 1e9),
        'kp_law': ParamSpec('quadratic', 'Position-gain law (Table 1)',
                            choices=('quadratic', 'abs', 'tanh', 'cosh', 'constant')),
        'kv_law': ParamSpec('exp', 'Velocity-gain law (Table 1)',
                            choices=('exp', 'inverse_abs', 'inverse_quadratic', 'sech', 'tanh',
                                     'constant')),
        'effort_limit': ParamSpec(10.0, 'Limit on |command| (drive input units); the paper '
                                  "case study's unit step commands at most 1", 1e-12, 1e300),
        'reference_source': ParamSpec('profile', '"profile" (built-in step) or "topic" '
                                      '(~/reference)', choices=('profile', 'topic')),
        'step_time_s': ParamSpec(0.0, 'Built-in step: time of the step (s)', 0.0, 1e7),
        'step_initial': ParamSpec(0.0, 'Built-in step: reference before the step (output '
                                  'units)', -1e9, 1e9),
        'step_final': ParamSpec(1.0, 'Built-in step: reference after the step (output units)',
                                -1e9, 1e9),
        'joints': ParamSpec(['motor_joint'], 'Joints commanded, in command order',
                            read_only=True),
        'feedback_joint': ParamSpec('link_joint', 'Joint whose position/velocity are x3/x4',
                                    read_only=True),
        'feedback_joints': ParamSpec([''], 'One feedback joint per entry of joints, in the same '
                                     "order: one E-BAC (same gains) per pair; [''] = "
                                     '[feedback_joint]', read_only=True),
        'state_timeout_s': ParamSpec(0.1, 'Real time: a joint state older than this is missing '
                                     'and the command goes to 0 (s)', 1e-4, 10.0),
        'max_state_age_s': ParamSpec(0.02, 'A joint state older than this when its command is '
                                     'computed (node clock minus its stamp) gets the safe '
                                     'command 0.0 and a diagnostic, never a late answer (s)',
                                     1e-4, 10.0),
        'stability_guard': ParamSpec(True, 'Refuse a set of gains or laws that puts a '
                                     'frozen-time pole of the loop on or right of the imaginary '
                                     'axis for an error in [-E, E] (E = guard_error_range)'),
        'guard_error_range': ParamSpec(0.0, 'E of the stability guard (output units; 0 = the '
                                       "step's range, abs(step_final - step_initial))",
                                       0.0, 1e9),
        'model_node': ParamSpec('joint_sim', 'Node whose ~/config record (plant.*, drive.*) is '
                                "the stability guard's model of the loop", read_only=True),
        'guard_delay_s': ParamSpec(0.0, 'Command delay the stability guard assumes until the '
                                   "loop's own is measured (s): the guard judges the sampled "
                                   "loop at the model's period_s with the larger of this and the "
                                   'p99 state age of the last 1000 cycles', 0.0, 10.0),
    },
    'dpm_monitor': {
        'period_s': ParamSpec(0.01, 'Publish poles every period (s of sample time; a period '
                              'below the sample period publishes every sample)', 1e-4, 10.0),
        'pole_model': ParamSpec('realizable', '"realizable": the loop the joint runs (drive '
                                'with filter); "ideal": the ideal compensator',
                                choices=('realizable', 'ideal')),
        'model_node': ParamSpec('joint_sim', 'Node whose ~/config record (plant.*, drive.*) '
                                'defines the model', read_only=True),
        'controller_node': ParamSpec('ebac_controller', 'Node whose ~/state records are '
                                     'analysed', read_only=True),
        'warn_margin_rad_s': ParamSpec(1.0, 'WARN when the stability margin is below this',
                                       0.0, 1e6),
        'step_margin_duration_s': ParamSpec(20.0, 'Simulated time of each run of the step '
                                            'delay margin search: the smallest command delay '
                                            "with which the controller's step does not settle "
                                            '(0 = no search)', 0.0, 600.0),
        'input_timeout_s': ParamSpec(0.5, 'Wall time without a controller record after which '
                                     'the level is STALE: the poles describe a loop that is '
                                     'not heard from (s)', 0.01, 60.0),
        'idle_priority': ParamSpec(True, 'Run the analysis thread at low priority (nice 19): '
                                   'it yields to the control loop and still gets a share '
                                   'beside busy processes', read_only=True),
        'input_period_s': ParamSpec(0.005, 'Wall time between two takes of the queued '
                                    'controller records (s); the queue holds 10,000', 1e-4, 0.2),
        'input_policy': ParamSpec('every', '"every": take every controller record (the reports '
                                  'fall on the same sample stamps in every lockstep run, and the '
                                  "measured delay is the p99 of every record's state age); "
                                  '"newest": keep only the newest (best effort, depth 1) and '
                                  'take it every input_period_s, a cost per report, not per '
                                  'sample (the measured delay is then the p99 of the taken '
                                  "records' ages; the launch sets it in real time)",
                                  choices=('every', 'newest'), read_only=True),
        'cpus': ParamSpec('', 'CPUs this process runs on, as taskset -c takes them (0,2 or '
                          "1-3; '' = any): the session's loop_cpu keeps the loop's CPU free of "
                          'the monitor', read_only=True, check=cpu_list_reason),
        'wait_for_readers': ParamSpec(0, 'Hold the first report (the records queue) until '
                                      '~/poles and ~/dominant each have this many matched '
                                      'readers, at most 5 s of wall time (0 = at once)',
                                      0, 1000, read_only=True),
        'end_with_run': ParamSpec(False, 'End once the loop has ended (no publisher of '
                                  'joint_states left) and every queued record is answered and '
                                  'acknowledged by the readers: a session with a duration '
                                  'sets it, so nothing stops the monitor with records queued',
                                  read_only=True),
        **_MODEL,
    },
}


def defaults(node: str) -> Dict[str, Any]:
    """Return the embedded default parameters (the paper preset) of ``node``."""
    return {name: spec.default for name, spec in PARAMETERS[node].items()}


def preset_file(name_or_path: str) -> Path:
    """Return the YAML file of a preset name (``paper``) or a path."""
    path = Path(name_or_path)
    if path.suffix in ('.yaml', '.yml') and path.is_file():
        return path
    candidate = config_dir() / f'{name_or_path}.yaml'
    if not candidate.is_file():
        raise EbacValueError('preset', f'no preset {name_or_path!r} (looked for {candidate})')
    return candidate


#: Nodes a params file may have a block for besides the table's (their tables:
#: :data:`ebac_ros.param_tables.OTHER_PARAMETERS`, ``cpus`` checked as a CPU list here).
OTHER_NODES = tuple(OTHER_PARAMETERS)
_OTHER_TABLES: Dict[str, Dict[str, ParamSpec]] = {
    node: {name: (replace(spec, check=cpu_list_reason) if name == 'cpus' else spec)
           for name, spec in table.items()} for node, table in OTHER_PARAMETERS.items()}
#: Parameters every node has (rclpy's own).
COMMON_PARAMETERS = ('use_sim_time',)


class _RclLoader(yaml.SafeLoader):
    """YAML as rcl's params parser reads it: ``1e-3`` is a double (YAML 1.1 says string)."""


_RclLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+$'), list('-+0123456789.'))


def read_params_file(path: Any) -> Dict[str, Any]:
    """Return the top-level mapping of a params file (node key -> block), in file order."""
    with open(path, encoding='utf-8') as stream:
        try:
            doc = yaml.load(stream, Loader=_RclLoader) or {}   # noqa: S506 - a SafeLoader
        except yaml.YAMLError as err:
            raise EbacValueError('params_file', f'{path}: not YAML: {err}') from err
    if not isinstance(doc, Mapping):
        raise EbacValueError('params_file', f'{path}: not a mapping of node names')
    return dict(doc)


def full_name(namespace: str, node: str) -> str:
    """Return the fully qualified name of ``node`` in ``namespace`` ('' or '/' is the root)."""
    ns = namespace.strip('/')
    return f'/{ns}/{node}' if ns else f'/{node}'


def key_matches(key: str, fqn: str) -> bool:
    """
    Return whether the params-file key ``key`` applies to the node named ``fqn``, as rcl does.

    A key without a leading ``/`` is a name in the root namespace (``joint_sim`` is
    ``/joint_sim``); ``*`` stands for one name token, ``**`` for any number of them (``/**``
    every node, ``/**/joint_sim`` joint_sim in any namespace).
    """
    pattern = key if key.startswith('/') else f'/{key}'
    regex = ''
    i = 0
    while i < len(pattern):
        if pattern.startswith('/**', i):
            regex += '(?:/[^/]+)*'
            i += 3
        elif pattern[i] == '*':
            regex += '[^/]*'
            i += 1
        else:
            regex += re.escape(pattern[i])
            i += 1
    return re.fullmatch(regex, fqn) is not None


def node_blocks(doc: Mapping[str, Any], node: str, namespace: str = '/',
                source: str = 'preset') -> List[Tuple[str, Dict[str, Any]]]:
    """
    Return ``[(key, flat parameters)]`` of the blocks of ``doc`` that apply to ``node``.

    In file order: where two blocks set a parameter, the later one wins (as rcl applies them).
    Raises ``EbacValueError`` for a key that names no node of the package.
    """
    known = set(PARAMETERS) | set(OTHER_NODES)
    fqn = full_name(namespace, node)
    out = []
    for key, block in doc.items():
        last = str(key).rstrip('/').rsplit('/', 1)[-1]
        if '*' not in last and last not in known:
            raise EbacValueError(source, f'unknown node {key!r} (nodes: '
                                 f'{", ".join(sorted(known))}, or a wildcard such as /**)')
        if not isinstance(block, Mapping) or not isinstance(
                block.get('ros__parameters', {}), Mapping):
            raise EbacValueError(source, f'{key}: needs a ros__parameters mapping')
        if key_matches(str(key), fqn):
            out.append((str(key), _flatten(block.get('ros__parameters') or {})))
    return out


def load_preset(name_or_path: str, namespace: str = '/') -> Dict[str, Dict[str, Any]]:
    """
    Return {node: {param: value}} of a preset: embedded defaults overridden by its file.

    The file's blocks apply as rcl applies them to the nodes in ``namespace``: bare node
    names in the root namespace only, wildcard keys (``/**``, ``/**/joint_sim``) anywhere.
    A parameter no node of the package has is refused; one a wildcard block sets is taken
    by the nodes that have it.
    """
    doc = read_params_file(preset_file(name_or_path))
    out = {}
    offered: Dict[str, str] = {}
    for node in (*PARAMETERS, *OTHER_NODES):
        blocks = node_blocks(doc, node, namespace)
        if node in OTHER_NODES:
            continue
        params = defaults(node)
        for key, block in blocks:
            wildcard = '*' in key
            for name, value in block.items():
                if name in PARAMETERS[node]:
                    params[name] = value
                elif name in COMMON_PARAMETERS:
                    pass
                elif wildcard:
                    offered.setdefault(name, key)
                else:
                    raise EbacValueError('preset', f'{node}: unknown parameters {[name]}')
        out[node] = params
    known = {name for table in PARAMETERS.values() for name in table}
    stray = sorted(name for name in offered if name not in known)
    if stray:
        raise EbacValueError('preset', f'{offered[stray[0]]}: unknown parameters {stray}')
    return out


def value_reason(name: str, spec: ParamSpec, value: Any) -> Optional[str]:
    """
    Return why a params-file ``value`` is refused for the parameter (``'<name>: <why>'``).

    What the node's declaration then checks (nodes/params.py), without ROS: the type of the
    default (rclpy types a parameter by it: ``80`` is an integer and a double needs ``80.0``),
    finiteness, the range, the choices and the entry's own check.
    """
    expected = _kind(spec.default)
    got = _kind(value)
    if got != expected:
        reason = f'{name}: wrong type: expected {expected}, got {got} {value!r}'
        if expected == 'a double' and got == 'an integer':
            reason += f' (a double needs a decimal point: write {float(value)!r})'
        elif expected == 'a double array' and got == 'an integer array':
            reason += ' (write every entry with a decimal point, e.g. 0.0)'
        elif expected == 'a string':
            reason += f" (quote it to make it a string: '{value}')"
        return reason
    scalar = got in ('a double', 'an integer')
    return content_reason(name, spec, value, scalar,
                          got in ('a double array', 'an integer array'))


def content_reason(name: str, spec: ParamSpec, value: Any, scalar: bool,
                   array: bool) -> Optional[str]:
    """
    Return why a value of the right type is refused: finiteness, range, choices, own check.

    The one rule of both the launch's check (:func:`value_reason`) and the node's
    (nodes/params.py); ``scalar``/``array``: the value is a number / a list of numbers.
    """
    numbers = [value] if scalar else (list(value) if array else [])
    for number in numbers:
        if not math.isfinite(number):
            return f'{name}: must be finite, got {number!r}'
    if scalar:
        if spec.min_value is not None and value < spec.min_value:
            return f'{name}: {value!r} is below the minimum {spec.min_value!r}'
        if spec.max_value is not None and value > spec.max_value:
            return f'{name}: {value!r} is above the maximum {spec.max_value!r}'
    if spec.choices and value not in spec.choices:
        return f'{name}: {value!r} is not one of {", ".join(spec.choices)}'
    why = spec.check(value) if spec.check is not None else None
    return f'{name}: {why}' if why else None


def _kind(value: Any) -> str:
    """Return the ROS parameter type of a Python value in words (as nodes/params.py says)."""
    if isinstance(value, bool):
        return 'a bool (true/false)'
    if isinstance(value, int):
        return 'an integer'
    if isinstance(value, float):
        return 'a double'
    if isinstance(value, str):
        return 'a string'
    if isinstance(value, (list, tuple)):
        kinds = {_kind(item) for item in value}
        if len(kinds) == 1:
            item = kinds.pop()
            return {'a bool (true/false)': 'a bool array', 'an integer': 'an integer array',
                    'a double': 'a double array', 'a string': 'a string array'}.get(
                        item, 'a mixed list')
        return 'an empty list' if not kinds else 'a mixed list'
    return f'a {type(value).__name__}'


def check_params_files(paths: Sequence[Any], namespace: str = '/') -> Dict[str, Dict[str, Any]]:
    """
    Check params files as the nodes in ``namespace`` will; return the values they start with.

    Every value a file gives a node of the package is checked (:func:`value_reason`), in each
    file; then the merged values (later files win) must build the core objects, and the
    controller's starting gains must pass its stability guard on the model it will use
    (:func:`starting_gains_reason`) unless the files set its ``stability_guard`` to false.
    Raises ``EbacValueError`` naming the file, the node and the parameter.
    """
    merged = {node: defaults(node) for node in PARAMETERS}
    for path in paths:
        doc = read_params_file(path)
        for node in (*PARAMETERS, *OTHER_NODES):
            try:
                blocks = node_blocks(doc, node, namespace, source=str(path))
            except EbacValueError as err:
                raise EbacValueError('params_file', str(err)) from err
            table = _OTHER_TABLES[node] if node in OTHER_NODES else PARAMETERS[node]
            for key, block in blocks:
                for name, value in block.items():
                    spec = table.get(name)
                    if spec is None:
                        if name in COMMON_PARAMETERS or '*' in key:
                            continue
                        raise EbacValueError('params_file', f'{path}: {key}: unknown '
                                             f'parameter {name!r}')
                    reason = value_reason(name, spec, value)
                    if reason is not None:
                        raise EbacValueError('params_file', f'{path}: {key}: {reason}')
                    if node not in OTHER_NODES:
                        merged[node][name] = value
        nodes = [full_name(namespace, n) for n in (*PARAMETERS, *OTHER_NODES)]
        for key in doc:
            if not any(key_matches(str(key), fqn) for fqn in nodes):
                raise EbacValueError('params_file', (
                    f'{path}: {key}: applies to no node under /{namespace.strip("/")}: '
                    'a bare node name is a node of the root namespace; write /**/<node> (any '
                    'namespace) or <namespace>/<node>'))
    try:
        build_model(merged['joint_sim'])
        build_model(merged['dpm_monitor'])
        build_controller(merged['ebac_controller'])
        build_profile(merged['ebac_controller'])
    except EbacValueError as err:
        raise EbacValueError('params_file', f'{", ".join(map(str, paths))}: {err}') from err
    reason = starting_gains_reason(merged)
    if reason is not None:
        raise EbacValueError('params_file', f'{", ".join(map(str, paths))}: {reason}')
    return merged


def starting_gains_reason(values: Mapping[str, Mapping[str, Any]]) -> Optional[str]:
    """
    Return why the stability guard would refuse the controller's starting gains, or None.

    The judgement ``ros2 param set`` gets (nodes/ebac_controller.py): the gains at the step's
    reference over the error range, on the model of the controller's ``model_node`` (joint_sim's
    or the monitor's parameters), the sampled loop at joint_sim's ``period_s`` with the
    ``guard_delay_s`` command delay. None also when ``stability_guard`` is false (the
    documented override) or the model node is neither of those (the guard waits for its record).
    """
    from ebac_ros.core.guard import find_unstable_point
    controller = values['ebac_controller']
    if not controller['stability_guard']:
        return None
    source = str(controller['model_node']).strip('/').rsplit('/', 1)[-1]
    if source not in ('joint_sim', 'dpm_monitor'):
        return None
    period_s = float(values['joint_sim']['period_s']) if source == 'joint_sim' else None
    delay = 0
    if period_s is not None:
        delay = max(0, int(math.floor(float(controller['guard_delay_s']) / period_s + 1e-9)))
    reference = float(controller['step_final'])
    error_range = float(controller['guard_error_range']) or abs(
        reference - float(controller['step_initial']))
    finding = find_unstable_point(build_model(values[source]), build_controller(controller),
                                  reference, error_range, period_s=period_s,
                                  delay_samples=delay)
    if finding is None:
        return None
    return ('ebac_controller: the starting gains are refused by the stability guard on the '
            f'{source} model: {finding.describe()}; change the gains, or set stability_guard '
            'to false to start them unjudged')


def _flatten(block: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    flat: Dict[str, Any] = {}
    for key, value in block.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def build_model(params: Mapping[str, Any]) -> LoopModel:
    """Return the LoopModel from a node's ``plant.*`` and ``drive.*`` parameters."""
    if params['plant.model'] == 'physical':
        plant = FlexibleJointPlant.from_physical(
            params['plant.j_m_kgm2'], params['plant.b_m_nms'], params['plant.k_nm_rad'],
            params['plant.gear_ratio'], params['plant.m_kg'], params['plant.l_m'],
            params['plant.b_l_nms'], params['plant.g_m_s2'])
    elif params['plant.model'] == 'coefficients':
        plant = FlexibleJointPlant(*(float(params[f'plant.a{i}']) for i in range(1, 8)),
                                   b=float(params['plant.b']))
    else:
        raise EbacValueError('plant.model', f'unknown value {params["plant.model"]!r}')
    drive = None
    if params['drive.enabled']:
        drive = Drive.from_parts(params['drive.zeros_re'], params['drive.zeros_im'],
                                 params['drive.poles_re'], params['drive.poles_im'],
                                 params['drive.gain'], params['drive.filter_tau_s'])
    return LoopModel(plant=plant, drive=drive)


def model_from_record(parameters: Mapping[str, Any],
                      base: Optional[Mapping[str, Any]] = None) -> LoopModel:
    """
    Return the LoopModel of a config record's ``plant.*``/``drive.*`` parameters.

    What the record lacks comes from ``base`` (default: joint_sim's embedded defaults); other
    parameters in the record are ignored.
    """
    values = dict(defaults('joint_sim') if base is None else base)
    values.update({k: v for k, v in parameters.items() if k.startswith(('plant.', 'drive.'))})
    return build_model(values)


def build_controller(params: Mapping[str, Any]) -> EbacParams:
    """Return the EbacParams from the controller's parameters."""
    limit = float(params['effort_limit'])
    return EbacParams(alpha=float(params['alpha']), beta=float(params['beta']),
                      k_pf=float(params['k_pf']), k_vf=float(params['k_vf']),
                      kp_law=str(params['kp_law']), kv_law=str(params['kv_law']),
                      law=str(params['law']), effort_limit=INF if limit >= 1e300 else limit)


def build_profile(params: Mapping[str, Any]) -> StepProfile:
    """Return the built-in step profile from the controller's parameters."""
    return StepProfile(step_time_s=float(params['step_time_s']),
                       initial=float(params['step_initial']), final=float(params['step_final']))
