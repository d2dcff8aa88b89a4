"""The monitor's step-margin thread: the newest configuration wins, errors do not end it."""

import math
import threading
import time

from ebac_ros.nodes.step_margin_worker import StepMarginWorker
import pytest

pytestmark = pytest.mark.core


def _wait(condition, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < end:
        time.sleep(0.005)
    return condition()


def test_a_newer_configuration_replaces_the_one_in_progress():
    gate = threading.Event()
    calls = []

    def margin(value):
        calls.append(value)
        if value == 1:
            gate.wait(5.0)
        return 10.0 * value

    worker = StepMarginWorker(margin, on_error=lambda err: None)
    worker.submit('a', (1,))
    assert _wait(lambda: calls == [1])
    worker.submit('b', (2,))          # while 'a' is computed
    worker.submit('b', (2,))          # the same again: no second computation
    assert math.isnan(worker.value)
    gate.set()
    assert _wait(lambda: worker.value == 20.0)
    assert calls == [1, 2]            # 'a' finished but its result is not the newest's
    worker.submit('b', (2,))
    time.sleep(0.05)
    assert calls == [1, 2] and worker.value == 20.0
    worker.stop()


def test_an_error_is_reported_and_the_thread_goes_on():
    errors = []

    def margin(value):
        if value < 0:
            raise ValueError('negative')
        return float(value)

    worker = StepMarginWorker(margin, on_error=errors.append)
    worker.submit('bad', (-1,))
    assert _wait(lambda: errors)
    assert math.isnan(worker.value) and str(errors[0]) == 'negative'
    worker.submit('good', (3,))
    assert _wait(lambda: worker.value == 3.0)
    worker.stop()
    worker.submit('later', (4,))      # stopped: nothing more is computed
    time.sleep(0.05)
    assert worker.value == 3.0
