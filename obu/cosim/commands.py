"""Command lines of the lockstep hosts (shell): ``obu fleet`` and ``obu run --cosim-run``.

``obu fleet`` started by simbridge gets the router endpoint, run and host id on its command line.
Started by hand on another machine it joins a running co-simulation: ``obu fleet --connect
tcp/127.0.0.1:PORT`` (the router of its own machine; ``--router --listen ... --connect ...``: the
host runs that router itself) finds the run (``obu/cosim/mesh.py``), takes the run's road and
timeouts and a host id of its own, and simbridge adds it to its pool on its ``Hello``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import uuid

from obu.cosim.host import run_host
from obu.cosim.station import HostOptions
from obu.io.control_key import NO_KEY, find_key

log = logging.getLogger(__name__)


def add_cosim_arguments(p: argparse.ArgumentParser, *, host: bool = False) -> None:
    """The co-simulation options (``host``: ``obu fleet``, which may also join a running run)."""
    p.add_argument("--zenoh-endpoint", "--connect", dest="zenoh_endpoint",
                   help="zenoh router endpoint, tcp/127.0.0.1:PORT (the router of this machine)")
    p.add_argument("--road", default="road", help="road name in the ivc key space (default road)")
    p.add_argument("--cosim-run", help="co-simulation run id given by simbridge: lockstep host mode"
                   + (" (default: join the one run the router knows of)" if host else ""))
    p.add_argument("--host-id", help="this host's id in the co-simulation protocol"
                   + (" (default when joining: its own key's, else a random one)" if host else ""))
    p.add_argument("--margin-m", type=float, default=100.0,
                   help="ivc subscription margin, more than one step's travel (default 100)")
    p.add_argument("--close-timeout-s", type=float, default=10.0,
                   help="lockstep: wait this long for a cycle's packets, then count a fault")
    p.add_argument("--idle-timeout-s", type=float, default=60.0,
                   help="lockstep: exit after this long without a message from simbridge")
    p.add_argument("--parent-pid", type=int, default=0, help="lockstep: exit when this parent is gone")
    from obu.cosim.mesh import add_remote_arguments

    add_remote_arguments(p)


def options_from_args(args: argparse.Namespace, *, fleet: bool, capacity: int) -> HostOptions:
    """The host's options, with its own control key (``control_key``: derived from the run's, or
    the node's own file, whose name is the host id if none is given; a node joining with the run's
    key and no id gets a random one); ControlKeyError for a key that cannot be read or is another's."""
    ck = find_key(args.control_key, args.tls_dir, args.tls_name or args.host_id or "")
    host_id = args.host_id or (ck.own_name("host") if ck is not None else "")
    if not host_id and fleet and ck is not None:
        host_id = f"j{uuid.uuid4().hex[:8]}"
    key = ck.for_member("host", host_id) if ck is not None and host_id else b""
    return HostOptions(endpoint=args.zenoh_endpoint, run=args.cosim_run, host_id=host_id,
                       road=args.road, capacity=capacity, fleet=fleet, margin_m=args.margin_m,
                       close_timeout_s=args.close_timeout_s, idle_timeout_s=args.idle_timeout_s,
                       parent_pid=args.parent_pid, allow_remote=args.allow_remote, tls_dir=args.tls_dir,
                       tls_name=args.tls_name, router=getattr(args, "router", False),
                       listen=tuple(getattr(args, "listen", None) or ()),
                       control_key=key)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_cosim_arguments(p, host=True)
    p.add_argument("--capacity", type=int, default=100_000, help="stations this host takes at most")
    p.add_argument("--router", action="store_true",
                   help="run this machine's router in this process (listening on --listen, connected "
                        "to --connect)")
    p.add_argument("--listen", action="append", default=[], help="with --router: where it listens")
    p.add_argument("--join-wait-s", type=float, default=60.0,
                   help="joining: wait this long for a co-simulation to answer")


def join_options(opts: HostOptions, wait_s: float) -> HostOptions:
    """The options of a host joining a running co-simulation: the run's id, road and timeouts
    (asked on a short-lived session, ``mesh.discover_run``)."""
    from obu.cosim import mesh
    from obu.cosim.credbox import HostKey  # the key the credentials of its assignments are sealed to

    probe = dataclasses.replace(opts, router=False, listen=())
    if opts.router:  # its own router is not up yet: ask through the one it will connect to
        probe = dataclasses.replace(probe, tls_name=opts.tls_name or opts.host_id or "client")
    session, _, _ = mesh.open_host_session(probe)
    try:
        info = mesh.discover_run(session, wait_s, opts.run, control_key=opts.control_key,
                                 member=f"host/{opts.host_id}")
    finally:
        session.close()
    return dataclasses.replace(
        opts, run=str(info["run"]), road=str(info["road"]),
        margin_m=float(info["margin_m"]), close_timeout_s=float(info["close_timeout_s"]),
        idle_timeout_s=float(info["idle_timeout_s"]), joined=True, box_key=HostKey())


def main_fleet(args: argparse.Namespace) -> int:
    """``obu fleet``: many OBU nodes in one process, one ivc subscription."""
    from obu.io.radio import RadioError

    if not args.zenoh_endpoint:
        log.error("obu fleet needs --connect (or --zenoh-endpoint) tcp/127.0.0.1:PORT")
        return 2
    try:
        opts = options_from_args(args, fleet=True, capacity=args.capacity)
    except ValueError as exc:  # ControlKeyError
        log.error("obu fleet: %s", exc)
        return 2
    if not opts.control_key:
        log.error("obu fleet: %s", NO_KEY)
        return 2
    if not (args.cosim_run and args.host_id and args.parent_pid):  # not started by simbridge: join
        try:
            opts = join_options(opts, args.join_wait_s)
        except RadioError as exc:
            log.error("obu fleet: cannot join: %s", exc)
            return 2
        log.info("joining co-simulation %s as host %s", opts.run, opts.host_id)
    return run_host(opts)


def main_cosim_run(args: argparse.Namespace) -> int:
    """``obu run --cosim-run``: a one-station host (its own radio subscribed to the cells in range)."""
    if not args.zenoh_endpoint or not args.host_id:
        log.error("obu run --cosim-run needs --zenoh-endpoint and --host-id")
        return 2
    try:
        opts = options_from_args(args, fleet=False, capacity=1)
    except ValueError as exc:  # ControlKeyError
        log.error("obu run: %s", exc)
        return 2
    return run_host(opts)
