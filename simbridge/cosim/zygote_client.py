"""simbridge's side of the OBU fork server ``obu zygote`` (shell; ``obu/cosim/zygote.py``): the
requests on its stdin, its replies read without blocking, and ``ForkedProc``, the part of
``subprocess.Popen`` the host pool uses for a process the zygote forked."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import select
import signal
import subprocess
import time
from pathlib import Path
from typing import IO, Any

log = logging.getLogger(__name__)

LOOK_EVERY_S = 0.002  # Zygote.refresh: how stale a look at the zygote a host's poll may use


class ZygoteError(RuntimeError):
    """The zygote is gone, did not fork in time or could not fork (the pool then starts hosts
    directly)."""


class Zygote:
    """simbridge's side of ``obu zygote`` (``obu/cosim/zygote.py``): fork requests on its stdin, replies
    (pids, exit codes) read without blocking from its stdout."""

    def __init__(self, python: str, cwd: str, env: dict[str, str], log_file: IO[bytes]) -> None:
        self.proc = subprocess.Popen(
            [python, "-m", "obu", "--log-level", "WARNING", "zygote", "--parent-pid", str(os.getpid())],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log_file, cwd=cwd, env=env)
        os.set_blocking(self.proc.stdout.fileno(), False)
        self._buf = b""
        self.exited: dict[int, int] = {}
        self._pids: dict[str, int | str] = {}
        self._abandoned: set[str] = set()  # requests given up (fork timed out): their late child is ended
        self._next = 0
        self._looked_at = -1.0  # refresh(): when the pipe and the zygote were last looked at
        self._alive = True

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def refresh(self) -> bool:
        """``pump`` and ``alive`` at most once per ``LOOK_EVERY_S``: a reap polls every host, and
        one look at the pipe serves them all. Whether the zygote is alive."""
        now = time.monotonic()
        if now - self._looked_at >= LOOK_EVERY_S:
            self.pump()
            self._alive = self.alive()
            self._looked_at = now
        return self._alive

    def pump(self) -> None:
        """Take every reply waiting on the pipe."""
        while True:
            try:
                chunk = os.read(self.proc.stdout.fileno(), 65536)
            except BlockingIOError:
                break
            except OSError:
                chunk = b""
            if not chunk:
                break
            self._buf += chunk
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            try:
                rep = json.loads(line)
                if "exit" in rep:
                    self.exited[int(rep["exit"])] = int(rep["code"])
                elif "warm" in rep:  # not warm: each child builds it itself, as without the request
                    if rep["warm"] != "ok":
                        log.warning("zygote: not warmed: %s", str(rep["warm"])[:300])
                elif isinstance(rep.get("pid"), int):
                    self._took(str(rep["tag"]), rep["pid"])
                elif str(rep.get("tag")) in self._abandoned:
                    self._abandoned.discard(str(rep.get("tag")))
                else:
                    self._pids[str(rep.get("tag"))] = str(rep.get("error", "no pid"))
            except (ValueError, KeyError, TypeError):
                log.warning("zygote: unreadable reply %r", line[:200])

    def _took(self, tag: str, pid: int) -> None:
        if tag not in self._abandoned:
            self._pids[tag] = pid
            return
        # the pool started that host another way: a second process of its host id must not run
        self._abandoned.discard(tag)
        log.warning("zygote: a fork given up came late (pid %d): ended", pid)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)

    def warm(self, request: dict[str, Any]) -> None:
        """Have the zygote build the run's config and trust anchors before its first fork
        (``obu.cosim.zygote.warm``); its reply comes with the others (``pump``)."""
        try:
            self.proc.stdin.write((json.dumps({"warm": request}) + "\n").encode())
            self.proc.stdin.flush()
        except OSError as exc:
            log.warning("zygote: cannot send the warm-up: %s", exc)

    def fork(self, argv: list[str], log_path: Path, timeout_s: float, key: str = "") -> ForkedProc:
        """A child running ``obu <argv>``, its output in ``log_path``, ``key`` its control key
        (``host ID HEX``, in its environment)."""
        self._next += 1
        tag = str(self._next)
        req = json.dumps({"tag": tag, "argv": argv, "log": str(log_path), "key": key}) + "\n"
        try:
            self.proc.stdin.write(req.encode())
            self.proc.stdin.flush()
        except OSError as exc:
            raise ZygoteError(f"the OBU zygote is gone: {exc}") from exc
        deadline = time.monotonic() + timeout_s
        while tag not in self._pids:
            if time.monotonic() > deadline or not self.alive():
                self._abandoned.add(tag)
                raise ZygoteError("the OBU zygote did not fork within "
                                 f"{timeout_s} s (alive: {self.alive()})")
            select.select([self.proc.stdout], [], [], 0.05)
            self.pump()
        pid = self._pids.pop(tag)
        if isinstance(pid, str):
            raise ZygoteError(f"the OBU zygote could not fork: {pid}")
        return ForkedProc(pid, self)

    def close(self, timeout_s: float = 5.0) -> None:
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        with contextlib.suppress(OSError):
            self.proc.stdout.close()


class ForkedProc:
    """The part of ``subprocess.Popen`` simbridge uses, for a process forked by the zygote (the
    zygote reaps it and reports its exit code; if the zygote itself is gone, its children have
    been sent SIGTERM by their parent-death signal, and one that no longer exists is done)."""

    def __init__(self, pid: int, zygote: Zygote) -> None:
        self.pid = pid
        self._zygote = zygote
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            z = self._zygote
            zygote_alive = z.refresh()
            if self.pid in z.exited:
                self.returncode = z.exited.pop(self.pid)
            elif not zygote_alive:
                try:
                    os.kill(self.pid, 0)
                except ProcessLookupError:
                    self.returncode = -signal.SIGTERM
                except OSError:
                    pass
        return self.returncode

    def _signal(self, sig: int) -> None:
        # only while the zygote has not reported it: after that the pid may be someone else's
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self._signal(signal.SIGTERM)

    def kill(self) -> None:
        self._signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(0.01)
        return self.returncode  # type: ignore[return-value]
