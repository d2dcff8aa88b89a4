"""CPU lists and pinning (``ebac_ros.cpus``): the syntax taskset -c takes, refusals, threads."""

import os
import threading

from ebac_ros import cpus
from ebac_ros.core.errors import EbacValueError
import pytest

pytestmark = pytest.mark.core


@pytest.mark.parametrize('text, expected', [
    ('', set()), (' ', set()), ('0', {0}), ('0,1', {0, 1}), ('0-1', {0, 1}), (' 1 ', {1})])
def test_a_cpu_list_parses_like_taskset(monkeypatch, text, expected):
    monkeypatch.setattr(cpus, 'allowed_cpus', lambda: frozenset({0, 1}))
    assert cpus.parse_cpu_list(text) == expected
    assert cpus.cpu_list_reason(text) is None


@pytest.mark.parametrize('text, why', [
    ('x', 'is not a CPU list'), ('0,,1', 'is not a CPU list'), ('1-0', 'is not a CPU range'),
    ('-1', 'is not a CPU'), ('7', 'CPU 7 is not one this process may run on (0-1)')])
def test_a_bad_cpu_list_is_refused_with_a_reason(monkeypatch, text, why):
    monkeypatch.setattr(cpus, 'allowed_cpus', lambda: frozenset({0, 1}))
    with pytest.raises(EbacValueError, match='cpus: .*' + why.replace('(', r'\(').replace(
            ')', r'\)')):
        cpus.parse_cpu_list(text)
    assert why.split(' (')[0] in cpus.cpu_list_reason(text)


def test_the_cpu_list_of_a_set_joins_ranges():
    assert cpus.format_cpu_list({0, 1, 2, 5, 7, 8}) == '0-2,5,7-8'
    assert cpus.format_cpu_list([3]) == '3' and cpus.format_cpu_list([]) == ''


def _affinity_of_threads():
    return {int(tid): frozenset(os.sched_getaffinity(int(tid)))
            for tid in os.listdir('/proc/self/task')}


@pytest.mark.skipif(not hasattr(os, 'sched_setaffinity'), reason='Linux affinity calls')
def test_pinning_moves_every_thread_of_the_process_and_later_threads_inherit_it():
    before = frozenset(os.sched_getaffinity(0))
    one = frozenset({min(before)})
    started, release = threading.Event(), threading.Event()
    seen = {}

    def waiter():
        started.set()
        release.wait(10.0)

    early = threading.Thread(target=waiter)
    early.start()
    started.wait(10.0)
    try:
        assert cpus.pin_process(one) >= 2
        assert set(_affinity_of_threads().values()) == {one}
        late = threading.Thread(target=lambda: seen.update(cpus=os.sched_getaffinity(0)))
        late.start()
        late.join(10.0)
        assert frozenset(seen['cpus']) == one
    finally:
        release.set()
        early.join(10.0)
        cpus.pin_process(before)
    assert frozenset(os.sched_getaffinity(0)) == before


def test_pin_to_logs_the_pin_and_an_empty_list_leaves_the_process(monkeypatch):
    class Log:
        def __init__(self):
            self.lines = []

        def info(self, text):
            self.lines.append(('info', text))

        def warning(self, text):
            self.lines.append(('warning', text))

    log = Log()
    cpus.pin_to('', log)
    assert log.lines == []
    pinned = []
    monkeypatch.setattr(cpus, 'allowed_cpus', lambda: frozenset({0, 1}))
    monkeypatch.setattr(cpus, 'pin_process', lambda c: pinned.append(c) or 5)
    cpus.pin_to('1', log)
    assert pinned == [frozenset({1})] and log.lines == [('info', 'pinned to CPU 1 (5 threads)')]

    def refuse(_cpus):
        raise OSError(22, 'Invalid argument')

    monkeypatch.setattr(cpus, 'pin_process', refuse)
    cpus.pin_to('0', log)
    assert log.lines[-1][0] == 'warning' and 'runs on any CPU' in log.lines[-1][1]
