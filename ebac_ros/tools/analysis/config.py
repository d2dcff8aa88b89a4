"""
The nodes' configurations as the bag recorded them on their ``~/config`` topics.

Each node publishes its effective parameters on ``/<node>/config`` (``std_msgs/String``, a YAML
mapping: ``node``, ``sequence``, ``stamp_ns``, ``parameters``; transient-local) at start-up and
again after every accepted change, with ``stamp_ns`` the sample time of the first sample the new
configuration applies to (see :mod:`ebac_ros.wire.config`). A bag of any recorder (``ros2 bag
record``, ``rosbags-convert``, a replay re-recorded) therefore describes itself. Nothing else is
used: no MCAP metadata, no ``/parameter_events``, no preset unless the user names one. The
model (``plant.*``, ``drive.*``) is the record of one named node, ``model_node`` (default
joint_sim, as the nodes' parameter; mujoco_joint, dpm_monitor, ...), filed in the model slot
``MODEL_NODE``; keys it lacks are joint_sim's embedded defaults (``model_from_record``).
"""

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

from ebac_ros.core import EbacParams, LoopModel
from ebac_ros.core.errors import EbacError
from ebac_ros.preset import (build_controller, config_dir, defaults, load_preset,
                             model_from_record, PARAMETERS)
from ebac_ros.wire import cdr
from ebac_ros.wire import config as wire_config

MODEL_NODE = 'joint_sim'
CONTROLLER_NODE = 'ebac_controller'
MONITOR_NODE = 'dpm_monitor'
NODES = (MODEL_NODE, CONTROLLER_NODE, MONITOR_NODE)
#: The config topic of each node (the model from joint_sim).
CONFIG_TOPICS = {f'/{node}/config': node for node in NODES}


def model_node_name(source: str) -> str:
    """
    Return the bare node name of a model source: 'mujoco_joint', '/dpm_monitor/config' -> ...

    ``ValueError`` for an empty name.
    """
    name = source.strip().rstrip('/')
    if name.endswith('/config'):
        name = name[:-len('/config')]
    name = name.rsplit('/', 1)[-1]
    if not name:
        raise ValueError(f'model source {source!r}: name a node (joint_sim) or its config topic '
                         '(/joint_sim/config)')
    return name


def config_topics(model_node: str = MODEL_NODE) -> Dict[str, str]:
    """Return the config topics read, each with its node, the model from ``model_node``."""
    topics = {f'/{node}/config': node for node in (CONTROLLER_NODE, MONITOR_NODE)}
    topics[f'/{model_node}/config'] = model_node
    return topics


#: Parameters of joint_sim that define the loop model.
MODEL_KEYS = tuple(k for k in PARAMETERS[MODEL_NODE] if k.startswith(('plant.', 'drive.')))
#: Parameters of the controller that define its gain law (listed with each segment).
CONTROLLER_KEYS = ('law', 'alpha', 'beta', 'k_pf', 'k_vf', 'kp_law', 'kv_law', 'effort_limit')
#: Where a node's configuration came from (the report's wording).
FROM_TOPIC = 'config topic'
FROM_PRESET = 'preset (user choice)'
MISSING = 'missing'


#: One configuration message, ``node`` the bare node name (``ebac_controller``).
NodeConfig = wire_config.ConfigRecord


def parse_config(data: bytes) -> NodeConfig:
    """Parse a raw ``~/config`` message; ValueError when it is not one."""
    record = wire_config.parse_config(cdr.unpack_string(data))
    return NodeConfig(node=record.node.rstrip('/').rsplit('/', 1)[-1], sequence=record.sequence,
                      stamp_ns=record.stamp_ns,
                      parameters={str(k): v for k, v in record.parameters.items()})


def _build_or_none(build: Callable[[Mapping[str, Any]], Any],
                   values: Optional[Mapping[str, Any]]) -> Any:
    """Return ``build(values)``; None for no values or values that build nothing valid."""
    if values is None:
        return None
    try:
        return build(values)
    except (EbacError, KeyError, TypeError, ValueError):
        return None


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        fa, fb = float(a), float(b)
        return fa == fb or (math.isnan(fa) and math.isnan(fb)) or \
            (min(fa, fb) >= 1e300 and max(fa, fb) == math.inf)
    return bool(a == b)


@dataclass(frozen=True)
class ConfigChange:
    """An accepted change: ``node``'s configuration ``sequence`` from sample ``stamp_ns``."""

    node: str
    sequence: int
    stamp_ns: Optional[int]
    changed: Mapping[str, Tuple[Any, Any]]
    run: int = 0


@dataclass
class ConfigTracker:
    """
    The configurations of the package's nodes while a bag is streamed.

    Parameters
    ----------
    preset
        A preset the user named explicitly for nodes without a config topic (None: none).
    model_node
        The node whose records are the model (bare name; default joint_sim).

    """

    preset: Optional[str] = None
    model_node: str = MODEL_NODE
    configs: Dict[str, List[NodeConfig]] = field(default_factory=dict)
    changes: List[ConfigChange] = field(default_factory=list)
    late: List[ConfigChange] = field(default_factory=list)
    invalid: int = 0

    def __post_init__(self) -> None:
        """Load the user's preset."""
        self.preset_values = load_preset(self.preset) if self.preset else {}
        self._model: Optional[Tuple[int, Optional[LoopModel]]] = None
        self.runs: Dict[Tuple[str, int], int] = {}
        self._controllers: Dict[int, Optional[EbacParams]] = {}

    def on_message(self, data: bytes, processed_upto_ns: Optional[int], run: int = 0,
                   processed_run: Optional[int] = None) -> Optional[NodeConfig]:
        """
        Take one raw config message; return it when it is new (repeats are ignored).

        ``run`` is the run it was recorded in: a change applies from its stamp in that run
        and stays in effect in the runs after it. ``processed_upto_ns`` and
        ``processed_run`` are the last sample already split into segments.
        """
        try:
            config = parse_config(data)
        except (ValueError, TypeError):
            self.invalid += 1
            return None
        roles = [node for node in (CONTROLLER_NODE, MONITOR_NODE) if node == config.node]
        if config.node == self.model_node:
            roles.append(MODEL_NODE)    # the model slot, whichever node describes the model
        new = None
        for role in roles:
            if self._take(config, role, processed_upto_ns, run, processed_run):
                new = config
        if new is not None:
            self._model = None
            self._controllers.clear()
        return new

    def _take(self, config: NodeConfig, role: str, processed_upto_ns: Optional[int], run: int,
              processed_run: Optional[int]) -> bool:
        """File ``config`` in ``role``'s history; False for a repeat."""
        history = self.configs.setdefault(role, [])
        if any(c.sequence == config.sequence for c in history):
            return False  # a transient-local repeat (a late subscriber, a re-recorded replay)
        config = NodeConfig(node=role, sequence=config.sequence, stamp_ns=config.stamp_ns,
                            parameters=config.parameters)
        previous = history[-1] if history else None
        self.runs[(config.node, config.sequence)] = int(run)
        history.append(config)
        history.sort(key=lambda c: c.sequence)
        if previous is not None and config.sequence > previous.sequence:
            changed = {k: (previous.parameters.get(k), v) for k, v in config.parameters.items()
                       if not _same(previous.parameters.get(k), v)}
            change = ConfigChange(config.node, config.sequence, config.stamp_ns, changed,
                                  int(run))
            self.changes.append(change)
            # only the controller's changes split segments; joint_sim's reset (stamp 0) does not
            if (config.node == CONTROLLER_NODE and config.stamp_ns is not None
                    and processed_upto_ns is not None and config.stamp_ns <= processed_upto_ns
                    and (processed_run is None or processed_run == run)):
                self.late.append(change)
        return True

    # -- values -------------------------------------------------------------------------------
    def source(self, node: str) -> str:
        """Return where ``node``'s configuration comes from."""
        if self.configs.get(node):
            return FROM_TOPIC
        if node in self.preset_values:
            return FROM_PRESET
        return MISSING

    def _current(self, node: str, stamp_ns: Optional[int], run: Optional[int]
                 ) -> Optional[NodeConfig]:
        """
        Return ``node``'s record in effect at sample ``stamp_ns`` of ``run``.

        Every record of an earlier run is in effect; one of ``run`` from its stamp on (None:
        the last record; ``run`` None: stamps alone, one run).
        """
        history = self.configs.get(node)
        if not history:
            return None
        current = history[0]
        for config in history[1:]:
            own = self.runs.get((node, config.sequence), 0)
            if run is not None and own > run:
                continue
            if stamp_ns is None or config.stamp_ns is None or config.stamp_ns <= stamp_ns or \
                    (run is not None and own < run):
                current = config
        return current

    def values(self, node: str, stamp_ns: Optional[int] = None, run: Optional[int] = None
               ) -> Optional[Mapping[str, Any]]:
        """Return ``node``'s parameters in effect at sample ``stamp_ns`` of ``run``."""
        current = self._current(node, stamp_ns, run)
        if current is None:
            return self.preset_values.get(node)
        return current.parameters

    def sequence(self, node: str, stamp_ns: Optional[int] = None, run: Optional[int] = None
                 ) -> Optional[int]:
        """Return the sequence number of ``node``'s configuration at ``stamp_ns`` of ``run``."""
        current = self._current(node, stamp_ns, run)
        return None if current is None else current.sequence

    def model(self) -> Optional[LoopModel]:
        """Return the loop model of the model node's record (None: missing or invalid)."""
        key = len(self.configs.get(MODEL_NODE, []))
        if self._model is None or self._model[0] != key:
            self._model = (key, _build_or_none(model_from_record, self.values(MODEL_NODE)))
        return self._model[1]

    def controller(self, stamp_ns: Optional[int] = None, run: Optional[int] = None
                   ) -> Optional[EbacParams]:
        """Return the controller's gain law at ``stamp_ns`` (None: missing or invalid)."""
        seq = self.sequence(CONTROLLER_NODE, stamp_ns, run)
        key = -1 if seq is None else seq
        if key not in self._controllers:
            self._controllers[key] = _build_or_none(
                build_controller, self.values(CONTROLLER_NODE, stamp_ns, run))
        return self._controllers[key]

    def pole_model(self, stamp_ns: Optional[int] = None, run: Optional[int] = None
                   ) -> Optional[str]:
        """Return the monitor's pole model at ``stamp_ns`` (None: no configuration)."""
        values = self.values(MONITOR_NODE, stamp_ns, run)
        return None if values is None else str(values.get('pole_model', 'realizable'))

    def period_ns(self) -> Optional[int]:
        """Return joint_sim's sample period (ns) or None."""
        values = self.values(MODEL_NODE)
        try:
            return int(round(float(values['period_s']) * 1e9)) if values else None
        except (KeyError, TypeError, ValueError):
            return None

    def controller_summary(self, stamp_ns: Optional[int] = None, run: Optional[int] = None
                           ) -> Optional[Dict[str, Any]]:
        """Return the controller's gain parameters at ``stamp_ns`` of ``run`` (for tables)."""
        values = self.values(CONTROLLER_NODE, stamp_ns, run)
        if values is None:
            return None
        return {k: values.get(k) for k in CONTROLLER_KEYS}

    def preset_name(self) -> str:
        """
        Return the preset whose model and controller equal the recorded start configuration.

        'recorded' when none does, 'unknown' when a configuration is missing, the user's
        preset name when it was used.
        """
        if not self.configs.get(MODEL_NODE) or not self.configs.get(CONTROLLER_NODE):
            return self.preset if self.preset else 'unknown'
        # A description names only the keys it defines; the rest are the embedded defaults.
        model = {**defaults(MODEL_NODE), **self.configs[MODEL_NODE][0].parameters}
        ctl = self.configs[CONTROLLER_NODE][0].parameters
        for path in sorted(config_dir().glob('*.yaml')):
            try:
                preset = load_preset(str(path))
            except EbacError:
                continue
            if all(_same(model.get(k), preset[MODEL_NODE][k]) for k in MODEL_KEYS) and \
                    all(_same(ctl.get(k), preset[CONTROLLER_NODE][k]) for k in CONTROLLER_KEYS):
                return path.stem
        return 'recorded'


def changes_table(changes: List[ConfigChange],
                  relative: Optional[Callable[[int, Optional[int]], Optional[float]]] = None
                  ) -> List[Dict[str, Any]]:
    """
    Return the changes as JSON-ready dicts.

    ``relative(run, stamp_ns)`` gives the time from the run's start (default: the stamp in s).
    """
    def when(c: ConfigChange) -> Optional[float]:
        if relative is not None:
            return relative(c.run, c.stamp_ns)
        return None if c.stamp_ns is None else c.stamp_ns * 1e-9
    return [{'node': c.node, 'sequence': c.sequence, 'run': c.run, 'sample_time_s': when(c),
             'changed': {k: {'old': old, 'new': new} for k, (old, new) in c.changed.items()}}
            for c in changes]
