"""
The nodes' parameters as a bag recorded them, with a preset fallback.

Nodes publish their declared parameters (``new_parameters``) when they start and every later
``ros2 param set`` (``changed_parameters``) on ``/parameter_events``. A recorder started after a
node misses that node's declarations, so ``mcap_recorder`` also writes a snapshot of each
node's parameters as a metadata record (``ebac_ros/parameters``). Precedence: the snapshot
gives the values at the start of the bag; declarations logged before the snapshot replace them
(they are earlier), and every later event is a change on top. The parameters the analysis
needs and found in neither are taken from the preset. The report names the source of each
node's parameters: ``metadata snapshot``, ``parameter events`` or ``preset fallback``.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Dict, List, Mapping, Optional, Tuple

from ebac_ros.bag import ParameterEventRecord
from ebac_ros.core import EbacParams, LoopModel
from ebac_ros.core.errors import EbacError
from ebac_ros.preset import build_controller, build_model, load_preset, PARAMETERS

MODEL_NODE = 'joint_sim'
CONTROLLER_NODE = 'ebac_controller'
MONITOR_NODE = 'dpm_monitor'
#: Parameters of joint_sim that define the loop model.
MODEL_KEYS = tuple(k for k in PARAMETERS[MODEL_NODE] if k.startswith(('plant.', 'drive.')))
#: Parameters of the controller that define its gain law.
CONTROLLER_KEYS = ('law', 'alpha', 'beta', 'k_pf', 'k_vf', 'kp_law', 'kv_law', 'effort_limit')
REQUIRED = {MODEL_NODE: MODEL_KEYS, CONTROLLER_NODE: CONTROLLER_KEYS}
#: Where a parameter value came from (the report's wording).
FROM_SNAPSHOT = 'metadata snapshot'
FROM_EVENTS = 'parameter events'
FROM_PRESET = 'preset fallback'


@dataclass
class ParameterChange:
    """
    One parameter set while the bag was recorded.

    Attributes
    ----------
    node, name, old, new
        Node (without leading '/'), parameter, value before (None: unknown) and after.
    kind
        'changed' (``ros2 param set``) or 'redeclared' (a node declared it again, another value).
    stamp_s
        The event's own stamp (the node's clock: sim time with use_sim_time).
    log_time_ns
        When the recorder received the event.
    sample_time_s
        Stamp of the first controller state the recorder received after the event: the change
        on the samples' time axis (None until known; the event stamp at the end otherwise).

    """

    node: str
    name: str
    old: Any
    new: Any
    kind: str
    stamp_s: float
    log_time_ns: int
    sample_time_s: Optional[float] = None
    version: int = 0


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or (isinstance(a, bool) and isinstance(b, bool) and a == b)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return bool(a == b)


def _node_name(full: str) -> str:
    return full.rstrip('/').rsplit('/', 1)[-1]


@dataclass
class ParameterTracker:
    """
    Current parameters of the package's nodes while a bag is streamed.

    Parameters
    ----------
    preset
        Preset name or file for what the bag does not hold.

    """

    preset: str = 'paper'
    recorded: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    changes: List[ParameterChange] = field(default_factory=list)
    events: int = 0
    version: int = 0
    frozen: Optional[Dict[str, List[str]]] = None
    #: {node: {parameter: FROM_SNAPSHOT or FROM_EVENTS}} of the recorded start values
    origin: Dict[str, Dict[str, str]] = field(default_factory=dict)
    #: {node: system time (ns) of its parameter snapshot}
    snapshots: Dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Load the preset."""
        self.preset_values = load_preset(self.preset)
        self._pending: List[ParameterChange] = []
        self._model: Optional[Tuple[int, LoopModel]] = None
        self._controller: Optional[Tuple[int, Optional[EbacParams]]] = None
        self._model_version = 0

    # -- snapshots and events ----------------------------------------------------------------
    def add_snapshot(self, node: str, stamp_ns: int, values: Mapping[str, Any]) -> None:
        """
        Take a node's parameter snapshot (metadata record) as its values at the bag's start.

        Call before the events are streamed. ``stamp_ns`` is the snapshot's system time, on
        the clock of the events' log times.
        """
        name = _node_name(node)
        self.snapshots[name] = int(stamp_ns)
        recorded = self.recorded.setdefault(name, {})
        origin = self.origin.setdefault(name, {})
        for key, value in values.items():
            if key not in recorded:
                recorded[key] = value
                origin[key] = FROM_SNAPSHOT

    def on_event(self, log_time_ns: int, event: ParameterEventRecord) -> None:
        """Take one decoded ParameterEvent."""
        self.events += 1
        node = _node_name(event.node)
        values = self.recorded.setdefault(node, {})
        origin = self.origin.setdefault(node, {})
        snapshot_ns = self.snapshots.get(node)
        before_snapshot = snapshot_ns is not None and int(log_time_ns) < snapshot_ns
        for name, _value in event.new:
            if name not in values or (before_snapshot and origin.get(name) == FROM_SNAPSHOT):
                origin[name] = FROM_EVENTS
        for kind, items in (('new', event.new), ('changed', event.changed)):
            for name, value in items:
                if (kind == 'new' and before_snapshot and name in values
                        and self.frozen is None):
                    # declared before the snapshot was taken: the earlier start value
                    values[name] = value
                    continue
                known = name in values
                if known and _same(values[name], value):
                    continue
                old = values[name] if known else self._preset_value(node, name)
                if kind == 'changed':
                    self._change(node, name, old, value, 'changed', event.stamp_ns, log_time_ns)
                elif known or (self.frozen is not None and not _same(old, value)):
                    # declared again with another value (a restart), or declared after the
                    # analysis had to fall back to the preset for it
                    self._change(node, name, old, value, 'redeclared', event.stamp_ns,
                                 log_time_ns)
                values[name] = value
        for name in event.deleted:
            values.pop(name, None)

    def _preset_value(self, node: str, name: str) -> Any:
        return self.preset_values.get(node, {}).get(name)

    def _change(self, node: str, name: str, old: Any, new: Any, kind: str, stamp_ns: int,
                log_time_ns: int) -> None:
        self.version += 1
        if node == MODEL_NODE and name in MODEL_KEYS:
            self._model_version += 1
        change = ParameterChange(node=node, name=name, old=old, new=new, kind=kind,
                                 stamp_s=stamp_ns * 1e-9, log_time_ns=int(log_time_ns),
                                 version=self.version)
        self.changes.append(change)
        self._pending.append(change)

    def align(self, log_ns: Any, stamp_ns: Any) -> None:
        """Give pending changes the stamp of the first controller state logged after them."""
        if not self._pending or len(log_ns) == 0:
            return
        import numpy as np
        still = []
        for change in self._pending:
            later = np.nonzero(np.asarray(log_ns) >= change.log_time_ns)[0]
            if len(later):
                change.sample_time_s = int(np.asarray(stamp_ns)[later[0]]) * 1e-9
            else:
                still.append(change)
        self._pending = still

    def finish(self) -> None:
        """Give changes that no controller state followed their event's stamp."""
        for change in self._pending:
            change.sample_time_s = change.stamp_s
        self._pending = []

    # -- resolved values ---------------------------------------------------------------------
    def values(self, node: str) -> Dict[str, Any]:
        """Return the node's parameters: the preset's, overridden by the recorded ones."""
        out = dict(self.preset_values.get(node, {}))
        out.update({k: v for k, v in self.recorded.get(node, {}).items() if k in out})
        return out

    def missing(self) -> Dict[str, List[str]]:
        """Return {node: [required parameters the bag did not hold]} (empty when complete)."""
        out = {}
        for node, keys in REQUIRED.items():
            lost = [k for k in keys if k not in self.recorded.get(node, {})]
            if lost:
                out[node] = lost
        return out

    def freeze(self) -> None:
        """Fix the fallback at the first use; later declarations count as changes."""
        if self.frozen is None:
            self.frozen = self.missing()

    def model(self) -> LoopModel:
        """Return the loop model of the current joint_sim parameters."""
        self.freeze()
        if self._model is None or self._model[0] != self._model_version:
            self._model = (self._model_version, build_model(self.values(MODEL_NODE)))
        return self._model[1]

    def controller(self) -> Optional[EbacParams]:
        """Return the controller's current gain law (None when its parameters are invalid)."""
        if self._controller is None or self._controller[0] != self.version:
            try:
                params: Optional[EbacParams] = build_controller(self.values(CONTROLLER_NODE))
            except (EbacError, ValueError, TypeError, KeyError):
                params = None
            self._controller = (self.version, params)
        return self._controller[1]

    def pole_model(self) -> str:
        """Return the monitor's pole model ('realizable' unless the bag says otherwise)."""
        return str(self.values(MONITOR_NODE).get('pole_model', 'realizable'))

    def controller_summary(self) -> Dict[str, Any]:
        """Return the controller's gain parameters now (for tables)."""
        values = self.values(CONTROLLER_NODE)
        return {k: values.get(k) for k in CONTROLLER_KEYS}

    def matches_preset(self) -> bool:
        """Return True when every recorded model/controller parameter equals the preset's."""
        for node, keys in REQUIRED.items():
            for key in keys:
                recorded = self.recorded.get(node, {})
                if key in recorded and not _same(recorded[key], self._preset_value(node, key)):
                    return False
        return not any(c.node in REQUIRED and c.name in REQUIRED[c.node] for c in self.changes)

    def source_summary(self) -> Dict[str, Any]:
        """Return where the parameters came from, per node, for the report."""
        frozen = self.frozen if self.frozen is not None else self.missing()
        out: Dict[str, Any] = {}
        for node in REQUIRED:
            recorded = self.recorded.get(node, {})
            lost = [k for k in frozen.get(node, []) if k not in recorded]
            late = [k for k in frozen.get(node, []) if k in recorded]
            out[node] = {
                'source': 'bag' if not lost and not late else
                ('preset' if len(lost) == len(REQUIRED[node]) else 'bag+preset'),
                'from_preset': lost,
                'declared_late': late,
                'recorded': len(recorded),
                'origin': self._origin_text(node, lost),
            }
        return out

    def _origin_text(self, node: str, lost: List[str]) -> str:
        """Return the sources of the node's required start values, e.g. 'metadata snapshot'."""
        origin = self.origin.get(node, {})
        found = {origin.get(key, FROM_EVENTS) for key in REQUIRED.get(node, ())
                 if key not in lost}
        names = [n for n in (FROM_SNAPSHOT, FROM_EVENTS) if n in found]
        if lost:
            names.append(FROM_PRESET)
        return ' + '.join(names) or FROM_PRESET


def changes_table(changes: List[ParameterChange]) -> List[Mapping[str, Any]]:
    """Return the changes as JSON-ready dicts."""
    return [{'node': c.node, 'name': c.name, 'old': c.old, 'new': c.new, 'kind': c.kind,
             'stamp_s': c.stamp_s, 'log_time_ns': c.log_time_ns,
             'sample_time_s': c.sample_time_s} for c in changes]
