"""
The configuration records that make a bag describe itself: ``/<node>/config``.

Each node publishes its effective parameters as a ``std_msgs/String`` holding YAML, on a
latched (transient-local) topic like ``/robot_description``: at start-up (``stamp_ns`` null,
in effect from the start) and again after every accepted change, stamped with the sample time
from which it applies. Whatever records the topics (``mcap_recorder``, ``ros2 bag record -a``,
a replay re-recorded, a ``rosbags-convert`` copy) carries the configuration with the data.
"""

from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional

import yaml

#: Keep-last depth of the latched topic: a late subscriber still gets the start-up record and
#: the changes after it.
CONFIG_DEPTH = 100


def full_node_name(namespace: str, name: str) -> str:
    """Return ``name`` resolved in ``namespace``: ('/', 'joint_sim') -> '/joint_sim'."""
    if name.startswith('/'):
        return name
    return f'/{name}' if namespace == '/' else f'{namespace}/{name}'


def config_topic(node_name: str) -> str:
    """Return the config topic of a node: ``/joint_sim`` -> ``/joint_sim/config``."""
    return f'{node_name.rstrip("/")}/config'


@dataclass(frozen=True)
class ConfigRecord:
    """One configuration of a node: in effect from the sample at ``stamp_ns`` (None: start)."""

    node: str
    sequence: int
    stamp_ns: Optional[int]
    parameters: Dict[str, Any]
    #: A real-time reset's time on the clock that stamps the samples (None otherwise): the
    #: old run's samples are stamped before it, the new run's from it on.
    reset_clock_ns: Optional[int] = None


def config_text(record: ConfigRecord) -> str:
    """Return the YAML text of a record (the ``data`` of its ``std_msgs/String``)."""
    return config_body(record.node, record.parameters) + config_tail(
        record.sequence, record.stamp_ns, record.reset_clock_ns)


def config_body(node: str, parameters: Mapping[str, Any]) -> str:
    """
    Return the first part of a record's text: ``node`` and ``parameters`` (sorted keys).

    The costly part (a millisecond of YAML for the controller), made where a change is
    accepted; :func:`config_tail` adds what only the sample that uses it knows.
    """
    return yaml.safe_dump({'node': node,
                           'parameters': {k: _plain(v) for k, v in parameters.items()}},
                          sort_keys=True)


def config_tail(sequence: int, stamp_ns: Optional[int],
                reset_clock_ns: Optional[int] = None) -> str:
    """
    Return the rest of a record's text: the keys that sort after ``parameters``.

    ``reset_clock_ns`` (a real-time reset's clock time) is written only when given.
    """
    stamp = 'null' if stamp_ns is None else str(int(stamp_ns))
    reset = '' if reset_clock_ns is None else f'reset_clock_ns: {int(reset_clock_ns)}\n'
    return f'{reset}sequence: {int(sequence)}\nstamp_ns: {stamp}\n'


def parse_config(text: str) -> ConfigRecord:
    """Return the record of a YAML text; ``ValueError`` when it is not one."""
    try:
        content = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ValueError(f'config record is not YAML: {err}') from err
    if not isinstance(content, Mapping) or not isinstance(content.get('parameters'), Mapping):
        raise ValueError('config record has no parameters mapping')
    stamp = content.get('stamp_ns')
    sequence = content.get('sequence')
    reset = content.get('reset_clock_ns')
    if stamp is not None and not isinstance(stamp, int) or not isinstance(sequence, int) or \
            reset is not None and not isinstance(reset, int):
        raise ValueError('config record: stamp_ns and reset_clock_ns must be integers or '
                         'null, sequence an integer')
    return ConfigRecord(node=str(content.get('node', '')), sequence=sequence, stamp_ns=stamp,
                        parameters=dict(content['parameters']), reset_clock_ns=reset)


def model_period_s(parameters: Mapping[str, Any]) -> Optional[float]:
    """
    Return the sample period a model record states, or None.

    A plant's record (joint_sim, mujoco_joint) states it as ``period_s``; the monitor's
    ``period_s`` is its publishing period (its record has ``pole_model``), so a monitor that
    describes the model states none and the loop's own period is measured instead.
    """
    period_s = parameters.get('period_s')
    if 'pole_model' in parameters or isinstance(period_s, bool) or \
            not isinstance(period_s, (int, float)):
        return None
    return float(period_s)


def _plain(value: Any) -> Any:
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return [_plain(v) for v in value]
