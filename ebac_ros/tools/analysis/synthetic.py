"""
Synthetic bags of the sampled loop, for tests and benchmarks (no rclpy needed).

:func:`sampled_run` is :func:`ebac_ros.core.simulate_sampled` with a reference schedule
(:class:`~ebac_ros.core.PiecewiseProfile`) and gain changes given by time, so it falls back to
fixed gains where the E-BAC's error equation has no real root (a step down) exactly as the
controller node does. :class:`RunBagWriter` writes such a run as the nodes
publish it: joint states, controller states, commands, the monitor's poles and dominant pair every
``monitor_period_s`` (from :func:`~ebac_ros.core.analyze_poles`) and the nodes' ``~/config`` topics
(``std_msgs/String`` YAML, :mod:`ebac_ros.wire.config`: sequence 0 at start-up, then one per
accepted change before the first sample it applies to), interleaved per sample as a recorder
receives them. The controller state has the 9 fields ``e, k_p, k_v, u, v, r, y, x3, x4``. Messages
are little-endian CDR, built from one template per layout and patched with numpy, so long bags are
quick to make.
"""

import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from ebac_ros.bag import BagWriter
from ebac_ros.core import (analyze_poles, EbacParams, LoopModel, PiecewiseProfile, Run,
                           simulate_sampled)
from ebac_ros.core.poles import is_reported
from ebac_ros.tools.analysis.decode import DOMINANT_NAMES, JOINT_NAMES, STATE_NAMES
from ebac_ros.wire import config as wire_config
from ebac_ros.wire import qos as wire_qos
from ebac_ros.wire import topics
from ebac_ros.wire.cdr import Float64MultiArrayLayout, JointStateLayout, pack_string, restamp
import numpy as np

NS = 1_000_000_000
JOINT_STATE = 'sensor_msgs/msg/JointState'
STATE_COLUMNS = STATE_NAMES[:7]
STRING = 'std_msgs/msg/String'
_COMMAND = Float64MultiArrayLayout(1)   # one joint's effort command
CONFIG_NODES = ('joint_sim', 'ebac_controller', 'dpm_monitor')


# ---------------------------------------------------------------------------- the loop
def sampled_run(model: LoopModel, params: EbacParams, t_end_s: float, dt_s: float = 1e-3,
                steps: Sequence[Tuple[float, float]] = ((0.0, 1.0),), substeps: int = 1,
                params_changes: Sequence[Tuple[float, EbacParams]] = ()) -> Run:
    """
    Simulate the sampled loop with a piecewise-constant reference.

    ``steps`` are (time_s, r) from which time r holds (r = 0 before the first);
    ``params_changes`` (time_s, params) switch the controller from that sample on. Where the
    E-BAC's error equation has no real root the sample uses fixed gains, as the controller
    node does (:func:`ebac_ros.core.simulate_sampled` runs the loop).
    """
    changes = [(_first_sample_at(time_s, dt_s), changed)
               for time_s, changed in sorted(params_changes, key=lambda c: c[0])]
    return simulate_sampled(model, params, t_end_s, dt_s, PiecewiseProfile(tuple(steps)),
                            substeps, changes=changes)


def _first_sample_at(time_s: float, dt_s: float) -> int:
    """Return the first k with k dt_s >= time_s (the tolerance of the reference's steps)."""
    k = max(0, math.ceil((time_s - 1e-12) / dt_s))
    while k > 0 and (k - 1) * dt_s >= time_s - 1e-12:
        k -= 1
    while k * dt_s < time_s - 1e-12:
        k += 1
    return k


def monitor_indices(t: np.ndarray, period_s: float) -> np.ndarray:
    """Return the samples the monitor publishes: the first, then each >= last + period."""
    if period_s <= 0:
        return np.arange(len(t))
    stamps = np.round(np.asarray(t) * NS).astype(np.int64)
    period_ns = int(round(period_s * NS))
    out = []
    last = None
    for i, s in enumerate(stamps.tolist()):
        if is_reported(s, last, period_ns):
            out.append(i)
            last = s
    return np.asarray(out, dtype=np.int64)


def config_text(node: str, sequence: int, stamp_ns: Optional[int],
                parameters: Mapping[str, Any]) -> str:
    """Return the YAML of a ``~/config`` message exactly as the nodes write it."""
    return wire_config.config_text(wire_config.ConfigRecord(
        node=f'/{node}', sequence=int(sequence),
        stamp_ns=None if stamp_ns is None else int(stamp_ns), parameters=dict(parameters)))


# ---------------------------------------------------------------------------- bags
class RunBagWriter:
    """
    Write runs of the sampled loop into a bag, as the nodes publish and a recorder stores them.

    Parameters
    ----------
    path
        The new ``.mcap`` file.
    model
        Loop model for the monitor's poles.
    monitor_period_s
        Monitor period (0: every sample; None: no monitor topics).
    commands
        Also write ``/effort_controller/commands``.
    log_offset_ns
        Log time = stamp + this (the recorder's clock against sim time).

    """

    TOPICS = {
        topics.JOINT_STATES: JOINT_STATE,
        topics.CONTROLLER_STATE: JOINT_STATE,
        topics.COMMANDS: 'std_msgs/msg/Float64MultiArray',
        topics.POLES: JOINT_STATE,
        topics.DOMINANT: JOINT_STATE,
        '/joint_sim/config': STRING,
        '/ebac_controller/config': STRING,
        '/dpm_monitor/config': STRING,
    }

    def __init__(self, path: Any, model: LoopModel, monitor_period_s: Optional[float] = 0.01,
                 commands: bool = True, log_offset_ns: int = 1_700_000_000 * NS,
                 pole_model: str = 'realizable', **writer_kwargs: Any) -> None:
        from ebac_ros.bag import qos_profiles_yaml
        self.writer = BagWriter(Path(path), **writer_kwargs)
        qos = qos_profiles_yaml([wire_qos.DATA.offered_profile()])
        latched = qos_profiles_yaml([wire_qos.CONFIG.offered_profile()])
        for topic, type_name in self.TOPICS.items():
            if topic == topics.COMMANDS and not commands:
                continue
            if topic.startswith('/dpm_monitor/') and topic != '/dpm_monitor/config' \
                    and monitor_period_s is None:
                continue
            self.writer.add_topic(topic, type_name, latched if topic.endswith('/config') else qos)
        self.model = model
        self.monitor_period_s = monitor_period_s
        self.commands = commands
        self.log_offset_ns = int(log_offset_ns)
        self.pole_model = pole_model
        self._joint = JointStateLayout(JOINT_NAMES, 2, 2, 2)
        self._state = JointStateLayout(STATE_NAMES, len(STATE_NAMES), 0, 0)
        self.config: Dict[str, Dict[str, Any]] = {}
        self.sequence: Dict[str, int] = {}
        self._dominant = JointStateLayout(DOMINANT_NAMES, len(DOMINANT_NAMES), 0, 0)
        self._poles: Dict[int, JointStateLayout] = {}

    def configure(self, values: Mapping[str, Mapping[str, Any]], log_ns: Optional[int] = None
                  ) -> None:
        """Write each node's start-up configuration ({node: {param: value}}, sequence 0)."""
        log = self.log_offset_ns - NS if log_ns is None else int(log_ns)
        self.config = {node: dict(values[node]) for node in values}
        self.sequence = dict.fromkeys(values, 0)
        for i, node in enumerate(values):
            self.writer.write(f'/{node}/config',
                              pack_string(config_text(node, 0, None, self.config[node])),
                              log + i)

    def reconfigure(self, node: str, changed: Mapping[str, Any], stamp_ns: int,
                    log_ns: int) -> None:
        """Write ``node``'s next configuration, from sample ``stamp_ns`` on."""
        self.config[node].update(changed)
        self.sequence[node] += 1
        self.writer.write(f'/{node}/config', pack_string(config_text(
            node, self.sequence[node], stamp_ns, self.config[node])), log_ns)

    def pole_messages(self, run: Run, indices: np.ndarray) -> Tuple[List[bytes], List[bytes]]:
        """Return (poles, dominant) messages of ``run`` at the samples ``indices``."""
        model = self.model
        poles_msgs: List[bytes] = []
        dominant: List[List[float]] = []
        stamps = np.round(run.t[indices] * NS).astype(np.int64)
        for i, stamp in zip(indices, stamps):
            report = analyze_poles(model, float(run.k_p[i]), float(run.k_v[i]),
                                   float(run.x[i, 2]), self.pole_model)
            k = len(report.poles)
            enc = self._poles.get(k)
            if enc is None:
                enc = self._poles[k] = JointStateLayout([f'p{j}' for j in range(k)], k, k, 0)
            poles_msgs.append(enc.pack(int(stamp), report.poles.real.tolist(),
                                       report.poles.imag.tolist()))
            d = report.dominant
            dominant.append([d.zeta, d.wn_rad_s, d.bandwidth_rad_s, d.bandwidth_3db_rad_s,
                             report.margin_rad_s])
        dom_msgs = self._dominant.pack_many(stamps, np.array(dominant).reshape(-1, 5))
        return poles_msgs, dom_msgs

    def write_run(self, run: Run, time_offset_s: float = 0.0,
                  monitor: Optional[Tuple[np.ndarray, List[bytes], List[bytes]]] = None,
                  events: Sequence[Tuple[float, str, Mapping[str, Any]]] = (),
                  stamps_ns: Optional[np.ndarray] = None,
                  keep_state: Optional[np.ndarray] = None,
                  keep_joint: Optional[np.ndarray] = None) -> None:
        """
        Write every sample of ``run`` (stamps shifted by ``time_offset_s``), interleaved.

        ``monitor`` is (sample indices, poles messages, dominant messages) computed before
        (e.g. once for a run written many times); by default they are computed here.
        ``events`` are (time_s, node, {param: new value}) accepted changes: the node's next
        configuration is written before the sample at that time, with its stamp.
        ``stamps_ns`` replaces the sample stamps (a real-time run: wall clock, jitter; log time
        = stamp + ``log_offset_ns``); ``keep_state`` / ``keep_joint`` (bool per sample, default
        all) leave out controller states (lost by a recorder) or joint states too (samples
        the loop skipped are on neither topic).
        """
        n = len(run.t)
        stamps = (np.round((run.t + time_offset_s) * NS).astype(np.int64) if stamps_ns is None
                  else np.asarray(stamps_ns, dtype=np.int64))
        keep_s = np.ones(n, dtype=bool) if keep_state is None else np.asarray(keep_state)
        keep_j = np.ones(n, dtype=bool) if keep_joint is None else np.asarray(keep_joint)
        tau = np.zeros(n)
        joint = self._joint.pack_many(stamps, np.column_stack([run.x[:, 0], run.x[:, 2]]),
                                      np.column_stack([run.x[:, 1], run.x[:, 3]]),
                                      np.column_stack([tau, tau]))
        state = self._state.pack_many(stamps, np.column_stack(
            [getattr(run, c) for c in STATE_COLUMNS] + [run.x[:, 2], run.x[:, 3]]))
        commands = _COMMAND.pack_rows(run.v[:, None]) if self.commands else None
        mon: Dict[int, Tuple[bytes, bytes]] = {}
        if self.monitor_period_s is not None:
            if monitor is None:
                idx = monitor_indices(run.t, self.monitor_period_s)
                monitor = (idx,) + self.pole_messages(run, idx)
            idx, poles_msgs, dom_msgs = monitor
            if time_offset_s or stamps_ns is not None:
                poles_msgs = [restamp(m, s) for m, s in zip(poles_msgs, stamps[idx])]
                dom_msgs = [restamp(m, s) for m, s in zip(dom_msgs, stamps[idx])]
            mon = {int(i): (p, d) for i, p, d in zip(idx, poles_msgs, dom_msgs)}
        pending = sorted(events)
        write = self.writer.write
        base = self.log_offset_ns
        for k in range(n):
            log = base + int(stamps[k])
            while pending and pending[0][0] <= run.t[k] + time_offset_s + 1e-12:
                _time_s, node, changed = pending.pop(0)
                self.reconfigure(node, changed, int(stamps[k]), log + 50_000)
            if keep_j[k]:
                write(topics.JOINT_STATES, joint[k], log + 100_000)
            if keep_s[k] and keep_j[k]:
                write(topics.CONTROLLER_STATE, state[k], log + 200_000)
                if commands is not None:
                    write(topics.COMMANDS, commands[k], log + 210_000)
            if k in mon and keep_j[k]:
                write(topics.POLES, mon[k][0], log + 300_000)
                write(topics.DOMINANT, mon[k][1], log + 310_000)

    def close(self) -> None:
        """Finish the bag (summary, statistics, metadata)."""
        self.writer.close()


def periodic_bag(path: Any, duration_s: float, step_every_s: float = 2.0,
                 preset: str = 'paper', dt_s: float = 1e-3,
                 monitor_period_s: Optional[float] = 0.01, **writer_kwargs: Any) -> Path:
    """
    Write a long bag of the preset's sampled loop with a reference step every ``step_every_s``.

    The reference alternates 1, 0, 1, ... (steps down use the fixed-gain fallback). One period
    (an up and a down step) is simulated and written again shifted in time: the loop is at rest
    again (to 1e-15) at the end of the period, so the tiles join as one run would. The nodes'
    start-up configurations of the preset come first on their config topics.
    """
    from ebac_ros.preset import build_controller, build_model, load_preset
    values = load_preset(preset)
    model = build_model(values['joint_sim'])
    params = build_controller(values['ebac_controller'])
    period_s = 2.0 * step_every_s
    run = sampled_run(model, params, period_s - dt_s, dt_s,
                      steps=[(0.0, 1.0), (step_every_s, 0.0)])
    writer = RunBagWriter(path, model, monitor_period_s, **writer_kwargs)
    writer.configure({k: values[k] for k in CONFIG_NODES})
    monitor = None
    if monitor_period_s is not None:
        idx = monitor_indices(run.t, monitor_period_s)
        monitor = (idx,) + writer.pole_messages(run, idx)
    tiles = int(math.ceil(duration_s / period_s - 1e-9))
    for i in range(tiles):
        writer.write_run(run, time_offset_s=i * period_s, monitor=monitor)
    writer.close()
    return Path(path)
