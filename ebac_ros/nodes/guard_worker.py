"""
The core's long computations in a process of its own, so that they never hold a node's threads.

The controller's on-set callback sends the loop model and the candidate gains to the worker and
waits for the finding (:func:`ebac_ros.core.guard.find_unstable_point`); the monitor's
step-margin thread sends a configuration and waits for its step delay margin
(:func:`ebac_ros.core.step_margin.step_delay_margin`, seconds of simulation). Waiting releases
the GIL, so the node's other threads run through it. A node starts its worker (imports: about a
second of CPU, at a nice value that yields to the loop) in a session of its own (a terminal's
SIGINT is for the nodes); it imports no ROS and ends when its stdin closes: when the node closes
it or ends, however it ends. When it cannot be started, dies or does not answer in time, the
call runs in-process and that is logged once. Frames: a 4-byte little-endian length, a pickle.
"""

import os
from pathlib import Path
import pickle
import select
import struct
import subprocess
import sys
import threading
from typing import Any, BinaryIO, Callable, Dict, Optional

from ebac_ros.core.ebac import EbacParams
from ebac_ros.core.guard import find_unstable_point, GUARD_POINTS, GuardFinding
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.step_margin import step_delay_margin

#: How long a judgement may take in the worker before the guard judges in-process (s); the
#: first one may include the worker's start (Python, numpy, the core: 1-2 s of CPU here).
REPLY_TIMEOUT_S = 5.0
FIRST_REPLY_TIMEOUT_S = 30.0
#: The worker's nice increment: its start and its judgements yield to the loop and the monitor.
NICE = 10
_LENGTH = struct.Struct('<I')
#: What a worker computes, by the name a request gives.
FUNCTIONS: Dict[str, Callable[..., Any]] = {'find_unstable_point': find_unstable_point,
                                            'step_delay_margin': step_delay_margin}


class GuardWorker:
    """
    The worker process of one node; :meth:`judge` and :meth:`call` are safe from any thread.

    ``log`` receives one line when the worker cannot be used (the call then runs here); ``nice``
    is the worker's nice increment.
    """

    def __init__(self, log: Callable[[str], None], nice: int = NICE) -> None:
        self._log = log
        self._nice = int(nice)
        self._lock = threading.Lock()
        self._process: Optional[subprocess.Popen] = None
        self._failed = False
        self._closed = False
        self._fresh = False     # started, no answer yet: its imports may still be running

    def judge(self, model: LoopModel, params: EbacParams, reference: float,
              error_range: float, period_s: Optional[float] = None,
              delay_samples: int = 0) -> Optional[GuardFinding]:
        """Return :func:`find_unstable_point` of the arguments, computed by the worker."""
        return self.call('find_unstable_point', (
            model, params, float(reference), float(error_range), GUARD_POINTS, period_s,
            int(delay_samples)))

    def call(self, name: str, args: tuple, timeout_s: float = REPLY_TIMEOUT_S) -> Any:
        """
        Return ``FUNCTIONS[name](*args)``, computed by the worker (in-process if it cannot).

        Raises what the function raises, and RuntimeError once the worker is closed.
        """
        function = FUNCTIONS[name]
        with self._lock:
            if self._closed:
                raise RuntimeError('the worker is closed')
            reply = None if self._failed else self._ask((name, args), timeout_s)
        if reply is None or reply[0] != 'ok':
            if self._closed:
                raise RuntimeError('the worker is closed')
            return function(*args)    # raises what the worker could not say
        return reply[1]

    def start(self) -> None:
        """Start the worker now (it imports while the caller goes on), unless it runs."""
        with self._lock:
            if self._process is None and not self._failed:
                try:
                    self._process = _start(self._nice)
                    self._fresh = True
                except OSError as err:
                    self._log(f'stability guard: judging in-process ({err})')
                    self._failed = True

    @property
    def pid(self) -> Optional[int]:
        """Return the worker's pid while it runs, else None."""
        process = self._process
        return process.pid if process is not None and process.poll() is None else None

    def close(self) -> None:
        """End the worker (stdin closed; killed after 1 s), also while a call waits for it."""
        self._closed = self._failed = True
        process = self._process
        if process is not None:
            process.kill()       # a waiting call sees its pipe end, without the lock
        with self._lock:
            self._stop()

    def _ask(self, request: Any, timeout_s: float) -> Optional[Any]:
        try:
            if self._process is None:
                self._process = _start(self._nice)
                self._fresh = True
            process = self._process
            if self._fresh:
                timeout_s = max(timeout_s, FIRST_REPLY_TIMEOUT_S)
            _write_frame(process.stdin, request)
            reply = _read_frame(process.stdout.fileno(), timeout_s)
            self._fresh = False
            return reply
        except (OSError, EOFError, TimeoutError, ValueError, pickle.PickleError) as err:
            if not self._closed:
                self._log(f'core worker: computing in-process from now on ({err})')
            self._failed = True
            self._stop()
            return None

    def _stop(self) -> None:
        process, self._process = self._process, None
        if process is None:
            return
        for stream in (process.stdin, process.stdout):
            try:
                stream.close()
            except OSError:
                pass
        try:
            process.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


#: The worker's command: lower its priority and ignore SIGINT before it imports anything heavy.
_MAIN = ('import os, signal; signal.signal(signal.SIGINT, signal.SIG_IGN); '
         'os.nice({nice}); '
         'from ebac_ros.nodes.guard_worker import main; main()')


def _start(nice: int) -> subprocess.Popen:
    root = str(Path(__file__).resolve().parents[2])    # the folder that holds ebac_ros/
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (root, env.get('PYTHONPATH', '')) if p)
    return subprocess.Popen([sys.executable, '-c', _MAIN.format(nice=nice)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                            start_new_session=True, close_fds=True)


def _write_frame(stream: BinaryIO, value: Any) -> None:
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LENGTH.pack(len(data)) + data)
    stream.flush()


def _read_exactly(fd: int, size: int, timeout_s: Optional[float]) -> bytes:
    chunks, need = [], size
    while need:
        if timeout_s is not None and not select.select([fd], [], [], timeout_s)[0]:
            raise TimeoutError(f'no answer in {timeout_s:g} s')
        chunk = os.read(fd, need)
        if not chunk:
            raise EOFError('the worker ended')
        chunks.append(chunk)
        need -= len(chunk)
    return b''.join(chunks)


def _read_frame(fd: int, timeout_s: Optional[float]) -> Any:
    (size,) = _LENGTH.unpack(_read_exactly(fd, _LENGTH.size, timeout_s))
    return pickle.loads(_read_exactly(fd, size, timeout_s))


def serve(stdin: int, stdout: BinaryIO) -> None:
    """Answer (name, args) until ``stdin`` closes: ('ok', value) or ('error', what went wrong)."""
    while True:
        try:
            name, args = _read_frame(stdin, None)
        except EOFError:
            return
        try:
            reply = ('ok', FUNCTIONS[name](*args))
        except Exception as err:    # the node computes it again, and raises it there
            reply = ('error', f'{type(err).__name__}: {err}')
        _write_frame(stdout, reply)


def main() -> None:
    """Serve the node on stdin and stdout (see :data:`_MAIN`)."""
    serve(sys.stdin.fileno(), sys.stdout.buffer)
