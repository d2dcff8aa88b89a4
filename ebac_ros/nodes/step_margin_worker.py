"""
A background thread that has the step delay margin of the configuration in force computed.

:func:`ebac_ros.core.step_margin.step_delay_margin` simulates the step a dozen times over
(seconds of CPU), so the monitor hands each new configuration (model, gains, profile) to this
thread, which waits for the monitor's worker process to compute it (the wait releases the GIL,
the monitor's analysis goes on), and reads the newest result; a configuration handed over while
one is computed replaces the waiting one (only the newest is worth computing).
"""

import math
import threading
from typing import Any, Callable, Optional, Tuple


class StepMarginWorker:
    """Compute ``function(*args)`` for the newest submitted key on one daemon thread."""

    def __init__(self, function: Callable[..., float],
                 on_error: Callable[[Exception], None]) -> None:
        self._function = function
        self._on_error = on_error
        self._lock = threading.Condition()
        self._job: Optional[Tuple[Any, tuple]] = None
        self._result: Tuple[Any, float] = (None, math.nan)
        self._stopped = False
        self._thread: Optional[threading.Thread] = None

    def submit(self, key: Any, args: tuple) -> None:
        """Ask for ``function(*args)``, known as ``key``; nothing new if it is the newest."""
        with self._lock:
            if self._stopped or key == self._result[0] or (self._job and self._job[0] == key):
                return
            self._job = (key, args)
            self._result = (None, math.nan)      # the old margin is not of this configuration
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name='step_margin',
                                                daemon=True)
                self._thread.start()
            self._lock.notify()

    @property
    def value(self) -> float:
        """Return the margin of the newest configuration, nan while it is computed."""
        return self._result[1]

    def stop(self) -> None:
        """End the thread after the simulation it is in (a daemon: exit does not wait)."""
        with self._lock:
            self._stopped = True
            self._job = None
            self._lock.notify()

    def _run(self) -> None:
        while True:
            with self._lock:
                while self._job is None and not self._stopped:
                    self._lock.wait()
                if self._stopped:
                    return
                assert self._job is not None
                key, args = self._job
            try:
                value = float(self._function(*args))
            except Exception as err:     # noqa: B902 - a failed search must not end the node
                if not self._stopped:
                    self._on_error(err)
                value = math.nan
            with self._lock:
                if self._job is not None and self._job[0] == key:
                    self._job = None
                    self._result = (key, value)
