"""The ``[cosim]`` scenario section (``CosimSettings``) and the OBU configuration tree the bridge
hands to every OBU host (docs/cosim.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError
from obu.cosim import protocol as cp
from obu.io import control_key
from obu.io.radio import RadioError, check_endpoint
from obu.wire import keyspace as ks
from simbridge.cosim.sched import HOST_SCHED
from simbridge.scenario import obu_tree_of

CAN_TRANSPORTS = ("udp_multicast", "zenoh")
ACK_MODES = ("barrier", "every_step")  # which lockstep steps are acked (obu.cosim.protocol.ack_due)


def endpoints(text: str) -> list[str]:
    """A comma-separated list of endpoints ("" = none)."""
    return [e.strip() for e in text.split(",") if e.strip()]


def router_hosts(listen: str) -> list[str]:
    """The names simbridge's router certificate is valid for: loopback and its listen hosts."""
    hosts = ["127.0.0.1"]
    for ep in endpoints(listen):
        host = ep.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
        if host not in hosts and host not in ("0.0.0.0", "::"):
            hosts.append(host)
    return hosts


@dataclass(frozen=True)
class CosimSettings:
    """The ``[cosim]`` section of a scenario."""

    mode: str = "lockstep"          # lockstep | realtime (the lockstep loop paced to the wall clock)
    realtime_factor: float = 1.0    # simulated s per wall s in realtime mode (1 = real time)
    router_port: int = 0            # zenoh router port on 127.0.0.1; 0: a free port
    can_base_port: int = 0          # first udp_multicast port; 0: free blocks of 20000..40000 (locked)
    warm_pool: int = 3              # process mode: idle pre-started OBU processes kept ready
    recycle_hosts: bool = True      # process mode: a process whose vehicle left takes the next one
    zygote: bool = True             # process mode: fork OBU processes from ``obu zygote`` (pre-loaded)
    host_sched: str = "batch"       # process mode: the OBU processes' scheduling (normal | batch, sched.py)
    restart_killed: bool = False    # an OBU process that dies is replaced (its log is appended)
    fleet_hosts: int = 1            # fleet mode: number of ``obu fleet`` processes
    step_timeout_s: float = 10.0    # wait for the step acks, then count a fault and go on
    acks: str = "barrier"           # barrier: only the cycle steps and the step before are acked | every_step
    close_timeout_s: float = 10.0   # host side: wait for a cycle's packets
    ready_timeout_s: float = 30.0   # wait for a host to start / open a station
    idle_timeout_s: float = 60.0    # a host running OBUs exits after this long without hearing simbridge
    margin_m: float = 100.0         # ivc subscription margin (> one step's travel)
    road: str = "road"              # road name in the ivc key space
    record_can: bool = False        # candump log of every vehicle bus into DIR/can/
    # beyond one machine (docs/deployment.md)
    allow_remote: bool = False      # zenoh endpoints off 127.0.0.1 allowed; then every link is tls/
    tls_dir: str = ""               # the run's CA and certificates ("" = DIR/tls); used with allow_remote
    router_listen: str = ""         # more listen endpoints of simbridge's router, comma separated
    router_connect: str = ""        # routers simbridge's router connects to, comma separated
    joined_hosts: int = 0           # fleet: wait for this many hosts that join (obu fleet --connect)
    join_timeout_s: float = 60.0    # ... for at most this long before the first step
    can_transport: str = "udp_multicast"  # udp_multicast | zenoh (joined hosts always get zenoh)
    control_key_file: str = ""      # the control channel's key ("" = tls_dir's with allow_remote, else DIR's)

    @classmethod
    def from_tree(cls, tree: dict[str, Any] | None) -> CosimSettings:
        tree = dict(tree or {})
        known = {f.name: f for f in fields(cls)}
        for key in tree:
            if key not in known:
                raise ConfigError(f"[cosim] unknown key {key!r} (known: {', '.join(sorted(known))})")
        defaults = cls()
        values: dict[str, Any] = {}
        for name in known:
            default = getattr(defaults, name)
            v = tree.get(name, default)
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise ConfigError(f"[cosim] {name} = {v!r} is not true/false")
            elif isinstance(default, int):
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ConfigError(f"[cosim] {name} = {v!r} is not an integer")
            elif isinstance(default, float):
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ConfigError(f"[cosim] {name} = {v!r} is not a number")
                v = float(v)
            elif not isinstance(v, str):
                raise ConfigError(f"[cosim] {name} = {v!r} is not a string")
            values[name] = v
        s = cls(**values)
        if s.mode not in ("lockstep", "realtime"):
            raise ConfigError(f"[cosim] mode = {s.mode!r}: use lockstep or realtime")
        if s.realtime_factor <= 0:
            raise ConfigError(f"[cosim] realtime_factor = {s.realtime_factor} must be > 0")
        for name in ("router_port", "can_base_port"):
            port = getattr(s, name)
            if port != 0 and not 1024 <= port <= 65535:
                raise ConfigError(f"[cosim] {name} = {port} outside 1024..65535 (0: automatic)")
        if s.warm_pool < 0 or s.warm_pool > 64:
            raise ConfigError(f"[cosim] warm_pool = {s.warm_pool} outside 0..64")
        if not 0 <= s.fleet_hosts <= 64 or (s.fleet_hosts == 0 and s.joined_hosts == 0):
            raise ConfigError(f"[cosim] fleet_hosts = {s.fleet_hosts} outside 1..64 "
                              "(0 only with joined_hosts > 0)")
        if not 0 <= s.joined_hosts <= 256:
            raise ConfigError(f"[cosim] joined_hosts = {s.joined_hosts} outside 0..256")
        if s.acks not in ACK_MODES:
            raise ConfigError(f"[cosim] acks = {s.acks!r}: use {' or '.join(ACK_MODES)}")
        if s.host_sched not in HOST_SCHED:
            raise ConfigError(f"[cosim] host_sched = {s.host_sched!r}: use {' or '.join(HOST_SCHED)}")
        if s.can_transport not in CAN_TRANSPORTS:
            raise ConfigError(f"[cosim] can_transport = {s.can_transport!r}: "
                              f"use {' or '.join(CAN_TRANSPORTS)}")
        for name in ("router_listen", "router_connect"):
            for ep in endpoints(getattr(s, name)):
                try:
                    check_endpoint(ep, allow_remote=s.allow_remote)
                except RadioError as exc:
                    raise ConfigError(f"[cosim] {name}: {exc}") from exc
        for name in ("step_timeout_s", "close_timeout_s", "ready_timeout_s", "idle_timeout_s",
                     "join_timeout_s"):
            if getattr(s, name) <= 0:
                raise ConfigError(f"[cosim] {name} must be > 0")
        if s.margin_m < 0:
            raise ConfigError("[cosim] margin_m must be >= 0")
        try:
            ks.ivc_road_selector(s.road)
        except cp.ProtocolError as exc:
            raise ConfigError(f"[cosim] road: {exc}") from exc
        return s

    def tls_path(self, out: Path) -> Path | None:
        """With ``allow_remote``: the run's certificate directory; None without."""
        if not self.allow_remote:
            return None
        return Path(self.tls_dir) if self.tls_dir else out / "tls"

    def control_key_path(self, out: Path) -> Path:
        """Where the run's control key is (obu/io/control_key.py): ``control_key_file``, else
        ``control.key`` in the certificate directory (``allow_remote``) or in the run folder."""
        if self.control_key_file:
            return Path(self.control_key_file)
        return (self.tls_path(out) or out) / control_key.FILE_NAME


def full_obu_tree(scenario: Any) -> dict[str, Any]:
    """The OBU config tree every host gets: config/obu.toml merged with the scenario's [obu]
    section, its [map] the road's place from [road] (``Scenario.obu_tree``, which
    ``Scenario.obu_config`` validates)."""
    raw = getattr(scenario, "raw", None)
    return obu_tree_of(raw if isinstance(raw, dict) else {})
