"""The traffic of an in-process run, here or on the other core (shell: a process and a pipe).

The traffic does not depend on the OBUs (an OBU's warnings reach no driver), nor does what an
OBU's decoder reads of its vehicle's frames; so both can run ahead of the OBU cores:
``TrafficAhead`` is a child process that steps the traffic source, writes the trajectories,
reads each step's equipped vehicles' frames (``simbridge.vehinputs``) and sends their inputs, a
batch of steps at a time, while the run's process drives the OBU cores with them. The pipe's
buffer bounds how far ahead the child gets (it blocks on a full pipe).

The child is this process forked where that is safe (``fork_safe``: no thread that could hold a
lock the child needs), else a fresh interpreter (``python -m simbridge.inprocess_traffic``),
which has ~0.5 s of imports to make first. A fork from a process with zenoh's runtime or other
threads can hang in the child (see ``simbridge.sweep.local_pool``); multiprocessing's spawn
would import the caller's main script again (a benchmark's warm-up imports, a script without a
main guard). ``LocalTraffic`` does the same in the run's own process (a live view reads every
whole snapshot; a worker of a sweep's pool has no core to spare).

Either way the run folder is the same (tests/unit/test_inprocess_traffic.py): the same steps in
the same order, the same trajectories; a traffic error comes after the steps before it. If the
run's process fails, closing the pipe ends the child at its next send, after its recorder has
written what it holds.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import multiprocessing
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

STEPS_PER_BATCH = 25  # of 0.25 s steps: a send per 6 s of traffic, ~20 kB at the paper's 3 %
JOIN_TIMEOUT_S = 30.0  # the child's last act after the pipe closes: the recorder writes what it holds
AHEAD_FROM_S = 600.0  # a fresh child: shorter runs do not win back its start (~0.55 s) and its pipe
AHEAD_FORKED_FROM_S = 100.0  # a forked child starts in ~0.03 s: the paper's first 150 s 0.26 against 0.33 s
SILENCE_S = 300.0  # a child that sends nothing for this long hangs (25 steps take milliseconds): killed
AHEAD_ENV = "SIMBRIDGE_TRAFFIC_AHEAD"  # "0": never; "1": whenever it can (a live view still reads here)
# native threads that take their part at a fork (pyarrow's jemalloc); unnamed ones (numpy's BLAS
# pool) carry the main thread's name
FORK_SAFE_THREADS = frozenset({"jemalloc_bg_thd"})

# one step: its time (ms resolution: what the OBUs and their frames see), the equipped
# vehicles' inputs (``VehicleInputs.read``), and the whole snapshot where it is read
# (LocalTraffic; None from TrafficAhead)
Step = tuple[float, list, Any]


def ahead_wanted(scenario: Any, observer: Any, forced: bool | None = None) -> bool:
    """Whether an in-process run gets its traffic from a child process. Never with a live view
    (``observer``, which reads whole snapshots); else ``forced`` if given, else the environment's
    ``SIMBRIDGE_TRAFFIC_AHEAD`` = 0 or 1 if set, else for a run of at least ``AHEAD_FROM_S`` of
    traffic (``AHEAD_FORKED_FROM_S`` where the child can be forked, ``fork_safe``) on a machine
    with two cores or more, for a program's own run (not in a worker of a sweep's pool, whose
    runs already fill the cores)."""
    if observer is not None:
        return False
    if forced is not None:
        return forced
    env = os.environ.get(AHEAD_ENV, "")
    if env in ("0", "1"):
        return env == "1"
    if multiprocessing.parent_process() is not None:
        return False
    from_s = AHEAD_FORKED_FROM_S if fork_safe() else AHEAD_FROM_S
    return float(scenario.traffic.duration_s) >= from_s and _cores() >= 2


def _cores() -> int:
    getaffinity = getattr(os, "sched_getaffinity", None)  # (Linux; elsewhere the machine's count)
    return len(getaffinity(0)) if getaffinity is not None else os.cpu_count() or 1


def fork_safe() -> bool:
    """Whether this process may fork the traffic child: no Python thread but the main one, and
    no native thread but unnamed ones and ``FORK_SAFE_THREADS``. zenoh's runtime (whose threads
    stay after its session closes), a test runner's threads or an unknown library's: False."""
    if not hasattr(os, "fork") or threading.active_count() != 1:
        return False
    try:
        main = Path("/proc/self/comm").read_text()
        names = [Path("/proc/self/task", t, "comm").read_text() for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc (not Linux): the threads are unknown
        return False
    return all(n == main or n.strip() in FORK_SAFE_THREADS for n in names)


def open_traffic_steps(scenario: Any, out_dir: Path, ahead: bool) -> TrafficAhead | LocalTraffic:
    return TrafficAhead(scenario, out_dir) if ahead else LocalTraffic(scenario, out_dir)


class LocalTraffic:
    """The traffic source stepped in this process, its trajectories recorded, its equipped
    vehicles' frames read (``[record] can``: recorded in ``can/``)."""

    def __init__(self, scenario: Any, out_dir: Path) -> None:
        from simbridge import recorder as rec
        from simbridge.trafficsource import open_traffic
        from simbridge.vehinputs import VehicleInputs

        self._engine = open_traffic(scenario)
        self.n_steps = round(float(scenario.traffic.duration_s) / self._engine.dt_s)
        try:
            can_dir = out_dir / "can" if scenario.record_can else None
            self._inputs = VehicleInputs(scenario.obu_config(), can_dir)
            self._recorder = rec.TrajectoryRecorder(out_dir, scenario.record_interval_s).__enter__()
        except BaseException:
            self._engine.close()
            raise

    @property
    def t_s(self) -> float:
        return float(self._engine.t_s)

    def steps(self) -> Iterator[Step]:
        engine, recorder, read = self._engine, self._recorder, self._inputs.read
        for _ in range(self.n_steps):
            engine.step()
            snap = engine.snapshot()
            recorder.maybe_record(snap)
            t_s = snap.step_t_s
            eq = snap.equipped
            yield t_s, read(t_s, snap.vid[eq], snap.v_mps[eq], snap.x_m[eq], snap.carriageway[eq]), snap

    def close(self) -> None:
        """The traffic source closed, the trajectories and CAN recordings written (also after an
        error)."""
        try:
            self._engine.close()
        finally:
            try:
                self._inputs.close()
            finally:
                self._recorder.__exit__(None, None, None)

    def __enter__(self) -> LocalTraffic:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _ParentGoneError(Exception):
    """The run's process closed its end of the pipe (it failed or was stopped)."""


def _send(conn: Any, msg: tuple[Any, ...]) -> None:
    try:
        conn.send(msg)
    except (BrokenPipeError, EOFError, ConnectionResetError) as exc:
        raise _ParentGoneError from exc


def _produce(conn: Any, scenario: Any, out_dir: str, log_level: int = logging.WARNING,
             open_steps: Any = LocalTraffic) -> None:
    """The child: the traffic source stepped to the end, the trajectories written, the steps sent.
    An error is sent after the steps before it (the OBUs get as far as with ``LocalTraffic``)."""
    from obu.cli import LOG_FORMAT
    from simbridge.vehinputs import as_rows

    logging.basicConfig(level=log_level, format=LOG_FORMAT)
    batch: list[Step] = []
    try:
        traffic = open_steps(scenario, Path(out_dir))
        try:
            _send(conn, ("start", traffic.n_steps))
            for step in traffic.steps():
                batch.append((step[0], as_rows(step[1]), None))
                if len(batch) >= STEPS_PER_BATCH:
                    _send(conn, ("steps", batch))
                    batch = []
            t_end = traffic.t_s
        finally:
            traffic.close()
        if batch:
            _send(conn, ("steps", batch))
        _send(conn, ("done", t_end))
    except _ParentGoneError:  # nobody to tell
        pass
    except BaseException as exc:  # handed to the run's process, raised there
        with contextlib.suppress(_ParentGoneError):
            if batch:
                _send(conn, ("steps", batch))
            _send(conn, ("error", *_portable(exc)))
    finally:
        conn.close()


def _portable(exc: BaseException) -> tuple[bytes | None, str]:
    """The exception pickled (None if it does not pickle) and its traceback's text."""
    text = traceback.format_exc()
    try:
        return pickle.dumps(exc), text
    except Exception:  # e.g. libsumo's errors, which hold a SWIG object
        return None, text


def _raise_from_child(pickled: bytes | None, text: str) -> None:
    exc: BaseException | None = None
    if pickled is not None:
        with contextlib.suppress(Exception):  # one that pickles but does not load: its text
            exc = pickle.loads(pickled)
    if not isinstance(exc, BaseException):
        raise RuntimeError(f"the traffic process failed:\n{text}")
    exc.add_note("in the traffic process:\n" + text)
    raise exc


def _interpreter(child_conn: Any) -> subprocess.Popen:
    """The child as a fresh interpreter: this module as its main (not the caller's script, which
    spawn would import again) with the caller's import path (a checkout's own code)."""
    fd = child_conn.fileno()
    from obu.io.control_key import env_without_key  # (a user's control key is none of the traffic's matter)

    env = env_without_key(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    return subprocess.Popen([sys.executable, "-m", __spec__.name, str(fd)], pass_fds=(fd,), env=env)


def _fork(conn: Any, child_conn: Any, scenario: Any, out_dir: Path, level: int) -> _Forked:
    """The child as this process forked: it produces, then leaves by ``os._exit`` (never back
    into the caller's stack, its atexit handlers, its objects' finalizers or its buffered files,
    whose locks a thread of the caller may hold; logging flushes at every record)."""
    for f in (sys.stdout, sys.stderr):  # (else the child could write the caller's buffered text again)
        with contextlib.suppress(Exception):
            f.flush()
    # no signal until the child is inside its try (a Ctrl-C must not unwind the caller's stack
    # there); the caller's objects frozen, so that the child's collector never finalizes them
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    gc.freeze()
    try:
        with warnings.catch_warnings():  # (Python >= 3.12 warns of any thread; fork_safe judged them)
            warnings.filterwarnings("ignore", r"This process .* is multi-threaded", DeprecationWarning)
            pid = os.fork()
        if pid == 0:
            code = 1
            try:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
                conn.close()
                _produce(child_conn, scenario, str(out_dir), level)
                code = 0
            finally:
                os._exit(code)
    finally:
        gc.unfreeze()
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    return _Forked(pid)


class _Forked:
    """A forked child as much of a ``subprocess.Popen`` as ``TrafficAhead`` uses."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped by someone else (SIGCHLD ignored): as Popen says
                self.returncode = 0
                return 0
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"traffic process {self.pid}", timeout or 0.0)
            time.sleep(0.01)
        return code

    def kill(self) -> None:
        if self.poll() is None:
            os.kill(self.pid, signal.SIGKILL)


class TrafficAhead:
    """The child of the module docstring; ``n_steps`` waits for its start, ``steps()`` gives every
    step in order, then ``t_s`` is the traffic's end time."""

    def __init__(self, scenario: Any, out_dir: Path, fork: bool | None = None) -> None:
        """``fork``: fork this process (None: where ``fork_safe``), else a fresh interpreter."""
        from simbridge.trafficsource import check_traffic

        check_traffic(scenario)  # a backend that is unknown or not installed: said here, no child
        self._conn, child_conn = multiprocessing.Pipe(duplex=True)
        level = logging.getLogger().getEffectiveLevel()  # (a fresh child has no logging set up)
        self._proc: subprocess.Popen | _Forked
        try:
            if fork if fork is not None else fork_safe():
                self._proc = _fork(self._conn, child_conn, scenario, out_dir, level)
            else:
                self._proc = _interpreter(child_conn)
                self._conn.send((scenario, str(out_dir), level))
        finally:
            child_conn.close()
        self.t_s = 0.0
        self._n_steps: int | None = None

    @property
    def n_steps(self) -> int:
        if self._n_steps is None:
            self._n_steps = int(self._expect("start")[1])
        return self._n_steps

    def _expect(self, kind: str) -> tuple[Any, ...]:
        try:
            if not self._conn.poll(SILENCE_S):
                self._proc.kill()
                raise RuntimeError(f"the traffic process sent nothing for {SILENCE_S:.0f} s: killed")
            msg = self._conn.recv()
        except (EOFError, OSError):  # (OSError: it died in the middle of a message)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(JOIN_TIMEOUT_S)
            raise RuntimeError(f"the traffic process ended without a word (exit code {self._proc.poll()})"
                               ) from None
        if msg[0] == "error":
            _raise_from_child(*msg[1:])
        if msg[0] != kind:
            raise RuntimeError(f"the traffic process sent {msg[0]!r} where {kind!r} was due")
        return msg

    def steps(self) -> Iterator[Step]:
        from simbridge.vehinputs import from_rows

        done, n_steps = 0, self.n_steps
        while done < n_steps:
            _, batch = self._expect("steps")
            done += len(batch)
            for t_s, rows, snap in batch:
                yield t_s, from_rows(rows), snap
        self.t_s = float(self._expect("done")[1])

    def close(self) -> None:
        """End the child: once the pipe is closed it stops at its next send (its recorder closes)."""
        self._conn.close()
        try:
            self._proc.wait(JOIN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.warning("the traffic process did not end in %.0f s: killed", JOIN_TIMEOUT_S)
            self._proc.kill()
            self._proc.wait()

    def __enter__(self) -> TrafficAhead:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    """The child's entry: ``python -m simbridge.inprocess_traffic FD`` (FD: its end of the pipe)."""
    from multiprocessing.connection import Connection

    args = sys.argv[1:] if argv is None else argv
    conn = Connection(int(args[0]))
    try:
        scenario, out_dir, level = conn.recv()
    except (EOFError, OSError):  # the run's process went before it said what to run
        return 1
    _produce(conn, scenario, out_dir, level)
    return 0


if __name__ == "__main__":
    sys.exit(main())
