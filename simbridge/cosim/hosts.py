"""The OBU host processes of a run (shell): spawn, warm pool, the zygote client, reap.

A host is an ``obu run --cosim-run`` process (process mode: one station at a time) or an
``obu fleet`` process (fleet mode: many stations). In process mode a warm pool of idle started
hosts is kept so that a vehicle entering does not wait for Python's start-up, with ``[cosim]
zygote`` they are forked from a pre-loaded ``obu zygote`` (``obu/cosim/zygote.py``), and they
run under ``[cosim] host_sched`` (``sched.py``). Hosts exit when simbridge dies.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from obu.io import control_key
from simbridge.cosim.control import ControlChannel
from simbridge.cosim.remote import RemoteProc
from simbridge.cosim.sched import set_host_sched
from simbridge.cosim.settings import CosimSettings
from simbridge.cosim.zygote_client import ForkedProc, Zygote, ZygoteError

log = logging.getLogger(__name__)

ROOT = str(Path(__file__).resolve().parents[2])  # the hosts' working directory (python -m obu)


class CosimError(RuntimeError):
    """The co-simulation cannot run (no router, no host starts, ...)."""


@dataclass
class Host:
    """One host process and the stations it runs."""

    host_id: str
    proc: subprocess.Popen | ForkedProc | RemoteProc
    capacity: int
    log_file: IO[bytes] | None
    started_mono: float
    hello: bool = False
    stations: set[int] = field(default_factory=set)
    dead: bool = False
    leaving: bool = False  # told to shut down
    joined: bool = False   # said Hello without being started by simbridge
    order: int = 0         # started or joined as the order-th host of the run
    assigned: int = 0      # stations assigned to it over the run (a joined host id: all its processes)
    rejoins: int = 0       # a joined host id: its later processes (obu fleet restarted with --host-id)
    box_key: bytes = b""   # a joined host's X25519 key for its sealed credentials (obu/cosim/credbox.py)


class HostPool:
    """The run's hosts and which runs which station.

    ``wait(timeout_s)`` is the bridge's: it handles control messages (a host's Hello reaches
    ``hello``) and reaps; ``fault(kind, **info)`` records a fault of the current step;
    ``counters["hosts_started"]`` counts the hosts started."""

    def __init__(self, settings: CosimSettings, control: ControlChannel, out: Path, *, fleet: bool,
                 counters: dict[str, int], fault: Callable[..., None], wait: Callable[[float], None]) -> None:
        self.settings = settings
        self.control = control
        self.logs = out / "logs"
        self.fleet = fleet
        self._fault = fault
        self._wait = wait
        self.hosts: dict[str, Host] = {}
        self.station_host: dict[int, str] = {}   # running station -> host id
        self.counters = counters
        counters.setdefault("hosts_started", 0)
        self.python = sys.executable
        self._zygote: Zygote | None = None
        self._zygote_log: IO[bytes] | None = None
        self._zygotes_started = 0
        self._zygote_off = False
        self.tls_dir = ""  # the run's certificates (allow_remote): the hosts' "client" certificate
        self.zygote_warm: dict[str, Any] | None = None  # what a new zygote builds first (Zygote.warm)
        self.joined_count = 0
        self._rejoin: dict[str, tuple[int, int, bytes]] = {}  # joined host id -> its new process's Hello

    # ------------------------------------------------------------------ processes
    def _argv(self, host_id: str, parent_pid: int) -> list[str]:
        s = self.settings
        common = ["--zenoh-endpoint", self.control.endpoint, "--cosim-run", self.control.run_id,
                  "--host-id", host_id, "--road", s.road, "--margin-m", str(s.margin_m),
                  "--close-timeout-s", str(s.close_timeout_s), "--idle-timeout-s", str(s.idle_timeout_s),
                  "--parent-pid", str(parent_pid)]
        if self.tls_dir:
            common += ["--tls-dir", self.tls_dir, "--tls-name", "client"]
        if s.allow_remote:
            common.append("--allow-remote")
        return ["--log-level", "WARNING", "fleet" if self.fleet else "run", *common]

    def spawn(self) -> Host:
        host_id = f"h{len(self.hosts) + 1}"
        zygote = self._zygote_for_spawn()
        argv = self._argv(host_id, zygote.pid if zygote is not None else os.getpid())
        self.logs.mkdir(parents=True, exist_ok=True)
        log_file = (log_path := self.logs / f"host-{host_id}.log").open("ab")
        proc: subprocess.Popen | ForkedProc | None = None
        key = control_key.key_text(self.control.host_key(host_id), "host", host_id)  # its own, not the run's
        if zygote is not None:
            try:
                proc = zygote.fork(argv, log_path, self.settings.ready_timeout_s, key)
            except ZygoteError as exc:  # no fork server: start processes directly from now on
                self._fault("zygote_failed", error=str(exc))
                self._zygote_off = True
                argv[argv.index("--parent-pid") + 1] = str(os.getpid())
        if proc is None:
            proc = subprocess.Popen([self.python, "-m", "obu", *argv], stdout=log_file,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=_child_env(key), cwd=ROOT)
            set_host_sched(proc.pid, "normal" if self.fleet else self.settings.host_sched)
        self.control.add_host(host_id)
        host = Host(host_id, proc, 100_000 if self.fleet else 1, log_file, time.monotonic(),
                    order=len(self.hosts))
        self.hosts[host_id] = host
        self.counters["hosts_started"] += 1
        return host

    def _zygote_for_spawn(self) -> Zygote | None:
        """Process mode with ``zygote = true``: the fork server, started on first use (and again
        if it died); None: start the host with ``python -m obu``."""
        if self.fleet or not self.settings.zygote or self._zygote_off:
            return None
        z = self._zygote
        if z is not None and z.alive():
            return z
        if z is not None:
            self._fault("zygote_died", returncode=z.proc.returncode)
            if self._zygotes_started >= 3:  # it keeps dying: start processes directly
                self._zygote_off = True
                return None
            z.close()
        if self._zygote_log is not None:
            self._zygote_log.close()
        self.logs.mkdir(parents=True, exist_ok=True)
        self._zygote_log = (self.logs / "zygote.log").open("ab")
        self._zygote = Zygote(self.python, ROOT, _child_env(""), self._zygote_log)
        set_host_sched(self._zygote.pid, self.settings.host_sched)  # (its forks inherit it)
        if self.zygote_warm is not None:
            self._zygote.warm(self.zygote_warm)
        self._zygotes_started += 1
        return self._zygote

    # ------------------------------------------------------------------ state
    @staticmethod
    def alive(host: Host) -> bool:
        return not host.dead and host.proc.poll() is None

    def hello(self, host_id: str, pid: int, capacity: int = 1, box_key: bytes = b"") -> None:
        host = self.hosts.get(host_id)
        if host is None:
            self._join(host_id, pid, capacity, box_key)
            return
        if host.joined and capacity >= 1:  # a new process of a joined host id (the seal took its new nonce)
            log.info("host %s joined again (pid %d on its machine)", host_id, pid)
            host.proc.lost()  # its stations are reaped first; it ends on a message for the later one
            self._rejoin[host_id] = (pid, capacity, box_key)
            if host.dead:  # reaped already
                self._rejoined(host_id)
            return
        host.hello = True
        log.debug("host %s up (pid %d) after %.2f s", host_id, pid, time.monotonic() - host.started_mono)

    def _join(self, host_id: str, pid: int, capacity: int, box_key: bytes = b"") -> None:
        """A Hello from a host simbridge did not start (``obu fleet --connect``): in fleet mode it
        joins the pool with the capacity it announced; otherwise it is ignored."""
        if not self.fleet or capacity < 1:
            log.warning("ignored the Hello of host %s (pid %d, capacity %d): only fleet runs take joining "
                        "hosts", host_id, pid, capacity)
            return
        self.control.add_host(host_id)
        self.hosts[host_id] = Host(host_id, RemoteProc(self._pump_liveliness), capacity, None,
                                   time.monotonic(), hello=True, joined=True, order=len(self.hosts),
                                   box_key=box_key)
        self.joined_count += 1
        log.info("host %s joined the run (pid %d on its machine, capacity %d)", host_id, pid, capacity)

    def _pump_liveliness(self) -> None:
        self.lost(self.control.liveliness()[0])

    def lost(self, host_ids: set[str]) -> None:
        """Liveliness tokens gone: a joined host among them has exited (or is cut off)."""
        for hid in host_ids:
            host = self.hosts.get(hid)
            if host is not None and isinstance(host.proc, RemoteProc):
                host.proc.lost()

    def wait_for_joined(self, n: int, timeout_s: float, stop: Callable[[], bool] = lambda: False) -> None:
        """Until ``n`` hosts have joined (or ``stop()``); CosimError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.joined_count < n and not stop():
            if time.monotonic() > deadline:
                refused = self.control.refused
                hint = (f"; {refused} control messages refused: another control key, or an older obu?"
                        if refused else "")
                raise CosimError(f"{self.joined_count} of {n} joining hosts said Hello within {timeout_s} s "
                                 f"(router {self.control.endpoint}, run {self.control.run_id}{hint})")
            self._wait(0.05)

    def bye(self, host_id: str) -> None:
        host = self.hosts.get(host_id)
        if host is not None:
            host.leaving = True

    def _idle(self) -> list[Host]:
        return [h for h in self.hosts.values() if not h.leaving and not h.stations and self.alive(h)]

    def busy_hosts(self) -> list[Host]:
        """Hosts alive with at least one station (those a cycle close goes to)."""
        return [h for h in self.hosts.values() if h.stations and self.alive(h)]

    def top_up(self) -> None:
        """Process mode: start hosts until ``warm_pool`` idle ones are there."""
        if self.fleet:
            return
        for _ in range(max(0, self.settings.warm_pool - len(self._idle()))):
            self.spawn()

    def start_fleet(self) -> None:
        """Start the fleet hosts and wait (up to ``ready_timeout_s``) until each one alive said Hello:
        a vehicle goes to a ready host, and on a road filled at the start every OBU comes in the
        first step, so without the wait they all went to the host that was ready first."""
        for _ in range(self.settings.fleet_hosts):
            self.spawn()
        deadline = time.monotonic() + self.settings.ready_timeout_s
        while time.monotonic() < deadline and not all(h.hello for h in self.hosts.values() if self.alive(h)):
            self._wait(0.05)

    def _candidate(self) -> tuple[Host | None, bool]:
        """A host with room for one more station, and whether none is even starting."""
        if self.fleet:
            # the host with the most room for its capacity (lowest share in use), the earlier one on a
            # tie; a full host takes no station
            alive = [h for h in self.hosts.values() if self.alive(h) and not h.leaving]
            ready = [h for h in alive if h.hello and len(h.stations) < h.capacity]
            return (min(ready, key=lambda h: (len(h.stations) / h.capacity, h.order)) if ready else None,
                    not alive)
        idle = sorted(self._idle(), key=lambda h: int(h.host_id[1:]))
        return next((h for h in idle if h.hello), None), not idle

    def acquire(self) -> Host:
        """A host with room for one more station, started/waited for if need be."""
        deadline = time.monotonic() + self.settings.ready_timeout_s
        spawned = 0
        while True:
            host, none_starting = self._candidate()
            if host is not None:
                return host
            if none_starting and spawned < 3:  # a few tries: a host that cannot start must not loop
                self.spawn()
                spawned += 1
            if time.monotonic() > deadline:
                raise CosimError(f"no OBU host came up within {self.settings.ready_timeout_s} s; "
                                 f"see {self.logs}")
            self._wait(0.05)

    def reap(self) -> list[tuple[Host, list[int]]]:
        """Hosts that died since the last call, each with the stations it ran (now dropped);
        a host that was leaving and had no station is only marked dead."""
        died = []
        if self._zygote is not None:
            self._zygote.refresh()  # (its replies: a fork given up that came late is ended there)
        for host in self.hosts.values():
            if host.dead or host.proc.poll() is None:
                continue
            host.dead = True
            if host.leaving and not host.stations:
                continue
            stations = sorted(host.stations)
            for station in stations:
                self.station_host.pop(station, None)
            host.stations.clear()
            died.append((host, stations))
        for host_id in [h for h in self._rejoin if self.hosts[h].dead]:  # (hello)
            self._rejoined(host_id)
        return died

    def _rejoined(self, host_id: str) -> None:
        """A joined host's new process takes the place of its reaped predecessor (and keeps its count
        of stations and its place in the order of the hosts)."""
        old = self.hosts.pop(host_id)
        self.joined_count -= 1
        self._join(host_id, *self._rejoin.pop(host_id))
        new = self.hosts[host_id]
        new.assigned, new.order, new.rejoins = old.assigned, old.order, old.rejoins + 1

    def release(self, station: int) -> Host | None:
        """The station's vehicle left: the host that ran it (None if none did)."""
        hid = self.station_host.pop(station, None)
        if hid is None:
            return None
        host = self.hosts[hid]
        host.stations.discard(station)
        return host

    # ------------------------------------------------------------------ the end
    def shutdown(self, send: Callable[[Host], None]) -> None:
        """Every host still running is told to exit (``send``) or terminated, then waited for."""
        hosts = [h for h in self.hosts.values() if h.proc.poll() is None]
        for h in hosts:
            if h.hello:
                with contextlib.suppress(Exception):
                    send(h)
            else:  # still starting: it may not listen yet, so a message could be lost
                h.proc.terminate()
            h.leaving = True
        # a host closes every station's log and bus on its way out: thousands take seconds
        deadline = time.monotonic() + 10.0 + 0.005 * sum(len(h.stations) for h in hosts)
        for h in hosts:
            try:
                h.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("host %s did not exit; killing it", h.host_id)
                h.proc.kill()
                try:
                    h.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:  # the run's results are written; never fail on it
                    log.error("host %s (pid %s) did not end 5 s after SIGKILL; left", h.host_id, h.proc.pid)
        for h in self.hosts.values():
            if h.log_file is not None:
                h.log_file.close()
        if self._zygote is not None:
            self._zygote.close()
            self._zygote = None
        if self._zygote_log is not None:
            self._zygote_log.close()


def _child_env(key: str) -> dict[str, str]:
    """A host's environment: its own control key in it (``host ID HEX``, obu/io/control_key.py),
    not on its command line, which every user of the machine can read ("": none, the zygote's)."""
    env = {"PYTHONUNBUFFERED": "1", **control_key.env_without_key(os.environ)}
    return {**env, control_key.ENV_VAR: key} if key else env
