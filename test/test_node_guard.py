"""
The stability guard through the parameter services, as ``ros2 param set`` reaches it.

The oracle is independent of the guard: the frozen closed loop at the error the reason names,
built here from the paper's gain laws (eq. 8) and x3 = (r - e)/K_p(e), sampled with python-
control's zero-order hold at the model's period (the guard judges the sampled loop that runs,
with the delay measured: none in these tests), its poles by python-control.
"""

import math
import os
import re
import time

import control
from ebac_ros.core import evaluate
from ebac_ros.nodes import ebac_controller
from ebac_ros.nodes.qos import CONFIG_QOS
from ebac_ros.preset import build_controller, build_model, defaults
from ebac_ros.wire.config import config_text, ConfigRecord, parse_config
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_parameter_events
from std_msgs.msg import String
from test_node_controller import Harness

pytestmark = pytest.mark.node

MODEL = build_model(defaults('joint_sim'))
PAPER = build_controller(defaults('ebac_controller'))
REASON = re.compile(r'^(?P<names>[a-z_, ]+): refused by the stability guard: at e = '
                    r'(?P<e>\S+) with a command delay of 0 samples \(0 s at T = 0.001 s\) the '
                    r'sampled pole -> z = (?P<z>\S+j), \|z\| = (?P<radius>\S+) \(s = '
                    r'(?P<pole>\S+j), loop unstable\)$')
PERIOD_S = 0.001
#: Each alone keeps the paper loop stable over e in [-1, 1]; together they do not.
COMBINATION = {'k_pf': 400.0, 'k_vf': 1.0}


def sampled_poles(e, k_pf, k_vf, alpha=2.0, beta=1.0, r=1.0):
    """z-plane poles of the frozen loop sampled with a zero-order hold, by python-control."""
    k_p = k_pf * (1.0 + alpha * e * e)
    k_v = k_vf * math.exp(-beta * e * e)
    x3 = (r - e) / k_p
    psi = math.sin(x3) / x3 if x3 else 1.0
    a = MODEL.frozen_matrix(psi)
    b = MODEL.augmented()[1].reshape(-1, 1)
    sampled = control.c2d(control.ss(a, b, np.eye(a.shape[0]), 0), PERIOD_S, 'zoh')
    gain = np.zeros((1, a.shape[0]))
    gain[0, 2], gain[0, 3] = k_p, k_v
    return np.linalg.eigvals(np.asarray(sampled.A) - np.asarray(sampled.B) @ gain)


def stable_over_range(k_pf, k_vf):
    return all(np.abs(sampled_poles(e, k_pf, k_vf)).max() < 1.0 for e in np.linspace(-1, 1, 41))


class Services:
    """Clients of the controller's SetParameters and SetParametersAtomically services."""

    def __init__(self, harness):
        self.h = harness
        self.set = harness.probe.create_client(SetParameters, '/ebac_controller/set_parameters')
        self.atomic = harness.probe.create_client(
            SetParametersAtomically, '/ebac_controller/set_parameters_atomically')
        assert harness.spin_until(lambda: self.set.service_is_ready()
                                  and self.atomic.service_is_ready())

    def _call(self, client, srv, values):
        request = srv.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                          for k, v in values.items()])
        future = client.call_async(request)
        # the first judged set starts the guard's worker process (about a second)
        assert self.h.spin_until(future.done, 30.0), 'no answer from the service'
        return future.result()

    def set_parameters(self, **values):
        return self._call(self.set, SetParameters, values).results

    def set_atomically(self, **values):
        return self._call(self.atomic, SetParametersAtomically, values).result


def gains(h):
    return {name: h.controller.get_parameter(name).value for name in ('k_pf', 'k_vf', 'alpha')}


def assert_named_pole_is_real(reason, k_pf, k_vf):
    match = REASON.match(reason)
    assert match, reason
    e, z, pole = float(match['e']), complex(match['z']), complex(match['pole'])
    assert pole.real > 0 and abs(z) > 1.0 and float(match['radius']) > 1.0
    poles = sampled_poles(e, k_pf, k_vf)
    assert np.min(np.abs(poles - z)) <= 1e-3, (z, poles)


@pytest.fixture
def guarded(context):
    h = Harness(context)
    yield h, Services(h)
    h.close()


def test_a_destabilising_gain_is_refused_with_its_pole_and_nothing_changes(guarded):
    h, services = guarded
    assert not stable_over_range(PAPER.k_pf, 0.0)
    before = gains(h)
    result, = services.set_parameters(k_vf=0.0)
    assert not result.successful
    assert result.reason.startswith('k_vf: refused by the stability guard: at e = ')
    assert_named_pole_is_real(result.reason, PAPER.k_pf, 0.0)
    assert gains(h) == before
    h.sample(1_000_000, 0.004, 0.1)
    assert h.wait_state(1_000_000).k_v == float(evaluate(PAPER, 1.0, 0.004, 0.1).k_v)


@pytest.mark.parametrize('service', ['set_parameters', 'set_atomically'])
def test_two_gains_safe_alone_but_unstable_together_are_both_refused(guarded, service):
    h, services = guarded
    k_pf, k_vf = COMBINATION['k_pf'], COMBINATION['k_vf']
    assert stable_over_range(k_pf, PAPER.k_vf) and stable_over_range(PAPER.k_pf, k_vf)
    assert not stable_over_range(k_pf, k_vf)
    before = gains(h)
    answer = getattr(services, service)(**COMBINATION)
    for result in (answer if service == 'set_parameters' else [answer]):
        assert not result.successful
        assert result.reason.startswith('k_pf, k_vf: refused by the stability guard')
        assert_named_pole_is_real(result.reason, k_pf, k_vf)
    assert gains(h) == before
    # Each part alone is accepted; the second then meets the first and is refused.
    assert services.set_parameters(k_pf=k_pf)[0].successful
    second, = services.set_parameters(k_vf=k_vf)
    assert not second.successful and second.reason.startswith('k_vf: refused')
    assert services.set_parameters(k_pf=PAPER.k_pf)[0].successful
    assert services.set_parameters(k_vf=k_vf)[0].successful


def test_a_safe_set_is_accepted_and_in_effect_at_the_next_sample(guarded):
    h, services = guarded
    h.sample(1_000_000, 0.004, 0.1)
    results = services.set_parameters(k_pf=80.0, alpha=2.5)
    assert all(r.successful for r in results), [r.reason for r in results]
    h.sample(2_000_000, 0.004, 0.1)
    new = evaluate(PAPER.with_changes(k_pf=80.0, alpha=2.5), 1.0, 0.004, 0.1)
    assert h.wait_state(2_000_000).k_p == float(new.k_p)


def test_with_the_guard_off_both_destabilising_sets_are_accepted(guarded):
    h, services = guarded
    assert services.set_parameters(stability_guard=False)[0].successful
    assert services.set_parameters(k_vf=0.0)[0].successful
    assert services.set_parameters(k_vf=PAPER.k_vf)[0].successful
    assert all(r.successful for r in services.set_parameters(**COMBINATION))
    assert gains(h)['k_pf'] == COMBINATION['k_pf']
    # Turning it back on judges the gains in effect: they are unstable, so that is refused.
    back, = services.set_parameters(stability_guard=True)
    assert not back.successful and 'refused by the stability guard' in back.reason


def test_a_reset_judges_the_republished_model_only_when_it_changed(guarded, monkeypatch):
    """
    joint_sim's ~/reset republishes its model record (stamp 0): the run restarts, not the guard.

    The sampled judgement takes tens of ms on the thread that answers the joint states; run
    on a reset, it held the joint's last command open loop (a 604 % overshoot in real time).
    """
    h, _ = guarded
    calls = []
    judge = ebac_controller.guard_finding
    monkeypatch.setattr(ebac_controller, 'guard_finding',
                        lambda *args: calls.append(args) or judge(*args))
    h.sample(1_000_000, 0.004, 0.1)
    again = ConfigRecord('joint_sim', 1, 0, defaults('joint_sim'))
    h.model_pub.publish(String(data=config_text(again)))
    assert h.spin_until(lambda: h.controller._run_reference.pending == 'reset')
    assert calls == []
    changed = dict(defaults('joint_sim'), **{'plant.a3': 1.1})
    h.model_pub.publish(String(data=config_text(ConfigRecord('joint_sim', 2, 0, changed))))
    assert h.spin_until(lambda: len(calls) == 1)
    assert h.controller._model_record == changed


def test_without_a_model_the_guard_refuses_and_says_why(context):
    h = Harness(context, model=False)
    try:
        services = Services(h)
        result, = services.set_parameters(k_pf=80.0)
        assert not result.successful
        assert 'no model of the loop yet (no /joint_sim/config record)' in result.reason
        assert services.set_parameters(effort_limit=5.0)[0].successful  # not a gain
        assert services.set_parameters(stability_guard=False)[0].successful
        assert services.set_parameters(k_pf=80.0)[0].successful
    finally:
        h.close()


def test_sets_are_judged_by_a_worker_process_that_ends_with_the_node(context):
    h = Harness(context)
    try:
        services = Services(h)
        results = services.set_parameters(**COMBINATION)
        assert len(results) == 2 and all(not r.successful and 'refused by the stability guard'
                                         in r.reason for r in results)
        pid = h.controller._guard_worker.pid
        assert pid is not None and pid != os.getpid()
        assert 'guard_worker' in open(f'/proc/{pid}/cmdline').read()
    finally:
        h.close()
    end = time.monotonic() + 2.0
    while os.path.exists(f'/proc/{pid}') and time.monotonic() < end:
        time.sleep(0.05)
    assert not os.path.exists(f'/proc/{pid}'), 'the worker outlived the node'


def test_a_set_parameters_call_with_two_safe_gains_is_one_change_and_one_record(guarded):
    """Judged whole and applied whole: no sample sees one gain without the other."""
    h, services = guarded
    records, events = [], []
    h.probe.create_subscription(String, '/ebac_controller/config', records.append, CONFIG_QOS)
    h.probe.create_subscription(ParameterEvent, '/parameter_events', events.append,
                                qos_profile_parameter_events)
    assert h.spin_until(lambda: len(records) >= 1)
    h.spin_for(0.3)
    events.clear()
    k_pf, k_vf = 60.0, 5.0
    assert stable_over_range(k_pf, k_vf)
    results = services.set_parameters(k_pf=k_pf, k_vf=k_vf)
    assert [r.successful for r in results] == [True, True]
    # One change of the node's parameters (rclpy's per-parameter path would make two).
    assert h.spin_until(lambda: events)
    h.spin_for(0.3)
    changed_names = [[p.name for p in e.changed_parameters] for e in events
                     if e.node == '/ebac_controller']
    assert changed_names == [['k_pf', 'k_vf']], changed_names
    h.sample(1_000_000, 0.004, 0.1)        # a change's record names the first sample it is in
    h.spin_for(0.3)
    assert len(records) == 2, [r.data for r in records]
    assert parse_config(records[-1].data).stamp_ns == 1_000_000
    changed = parse_config(records[-1].data)
    assert (changed.parameters['k_pf'], changed.parameters['k_vf']) == (k_pf, k_vf)
    assert gains(h)['k_pf'] == k_pf and gains(h)['k_vf'] == k_vf
    # One with an invalid value is set parameter by parameter, as rclpy does: the valid one
    # is applied, the other refused with its reason.
    before = len(records)
    first, second = services.set_parameters(k_pf=65.0, k_vf=-1.0)
    assert first.successful and not second.successful and second.reason
    h.sample(2_000_000, 0.004, 0.1)
    h.spin_for(0.3)
    assert len(records) == before + 1 and gains(h)['k_vf'] == k_vf
