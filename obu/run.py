"""``obu run``: one OBU on a CAN bus with the zenoh radio, as in a car (shell, command line).

Under simbridge (``--cosim-run``) the same command is a lockstep host of one station
(``obu/cosim/host.py``); otherwise it opens its bus, event log and radio and runs ``ObuNode``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from typing import IO, Any

from obu.cli import non_negative_float
from obu.core.config import ConfigError, ObuConfig
from obu.io.configfile import load_obu_config
from obu.io.node import ObuNode
from obu.io.radio import NullRadio, Radio
from obu.wire.canframes import ObuOutputEncoder, VehicleInputDecoder, load_dbc

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    # station id, channel and event log are assigned by simbridge in co-simulation (--cosim-run)
    p.add_argument("--station-id", type=int, help="this OBU's station id")
    p.add_argument("--can-interface", choices=("virtual", "udp_multicast", "socketcan"),
                   help="python-can interface (default: [can] interface of the config)")
    p.add_argument("--can-channel",
                   help="udp_multicast: IPv4 group such as 239.77.0.1; socketcan: can0; virtual: a name")
    p.add_argument("--can-port", type=int, help="udp_multicast port (one per vehicle)")
    p.add_argument("--can-out-channel",
                   help="write the OBU's frames on this second bus (as on a HIL rig; default: none, "
                        "on the input bus as in a car)")
    p.add_argument("--can-out-port", type=int, help="udp_multicast port of --can-out-channel")
    p.add_argument("--events", help="event log (JSON lines), appended")
    p.add_argument("--config", help="OBU config TOML (default config/obu.toml)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable)")
    p.add_argument("--can-log", help="record the bus (frames in and out) to this candump .log")
    p.add_argument("--car-dbc", action="append", default=[],
                   help="extra DBC with the car's speed message ([can] speed_message/speed_signal)")
    p.add_argument("--speed-checksum", choices=("toyota",),
                   help="check the car's own checksum of the mapped speed message")
    p.add_argument("--radio", choices=("none", "zenoh"), default="none", help="IVC radio (default none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the core's simulated packet loss")
    p.add_argument("--credentials", help="this OBU's credentials file (ticket, key, trust anchors; "
                                         "obu.wire.secsigner.Credentials) for [ivc] security = on")
    p.add_argument("--wall-stale-timeout-s", type=non_negative_float,
                   help="no GnssTime frame for this long (wall clock) -> stale; 0 disables "
                        "(default: [can] stale_timeout_s)")


    from obu.cosim.commands import add_cosim_arguments

    add_cosim_arguments(p)


def make_radio(args: argparse.Namespace, config: ObuConfig) -> Radio:
    """The radio named by ``--radio``: none, or zenoh (a client of the router at --zenoh-endpoint)."""
    if args.radio == "zenoh":
        from obu.cosim.mesh import tls_files
        from obu.io.radio import RadioError, open_free_running_radio

        try:  # off 127.0.0.1 only with --allow-remote, then over tls/ (--tls-dir, --tls-name)
            return open_free_running_radio(args.zenoh_endpoint, args.road, args.station_id, config.range_m,
                                           tls=tls_files(args.tls_dir, args.tls_name),
                                           allow_remote=args.allow_remote)
        except RadioError as exc:
            raise SystemExit(f"obu run --radio zenoh: {exc}") from exc
    return NullRadio()


class _StartError(RuntimeError):
    """``obu run`` cannot start as asked: one clear message, exit code 2."""


def _open_io(args: argparse.Namespace, interface: str) -> tuple[IO[str], Any, Any, Any]:
    """The event log, the bus recorder (or None), the bus and the output bus (or None). Files
    first, then the buses; on a failure whatever was opened is closed again."""
    from obu.io.canio import BusOpenError, open_bus, open_out_bus
    from obu.io.canlog import open_recorder

    try:
        Path(args.events).parent.mkdir(parents=True, exist_ok=True)
        events = open(args.events, "a", encoding="utf-8")  # noqa: SIM115 - the caller closes it
    except OSError as exc:
        raise _StartError(f"cannot open the event log {args.events}: {exc}") from exc
    try:
        recorder = open_recorder(args.can_log) if args.can_log else None
    except (OSError, ValueError) as exc:
        events.close()
        raise _StartError(f"cannot record the bus to {args.can_log}: {exc}") from exc
    out_bus = None
    try:
        bus = open_bus(interface, args.can_channel, port=args.can_port)
        if args.can_out_channel:
            try:
                out_bus = open_out_bus(interface, args.can_out_channel, port=args.can_out_port)
            except BusOpenError:
                bus.shutdown()
                raise
    except BusOpenError as exc:
        events.close()
        if recorder is not None:
            recorder.stop()
        raise _StartError(str(exc)) from exc
    return events, recorder, bus, out_bus


def _gate(args: argparse.Namespace, config: ObuConfig) -> Any:
    """The security gate of a standalone OBU from ``--credentials``; without them it runs unsigned
    (said once, loudly: a standalone unit has no PKI of its own)."""
    if not config.secured:
        return None
    if not args.credentials:
        log.warning("[ivc] security = on but no --credentials: this OBU neither signs nor verifies")
        return None
    from obu.wire.secsigner import Credentials

    with open(args.credentials, "rb") as f:
        return Credentials.from_bytes(f.read()).gate(config)


def main_run(args: argparse.Namespace) -> int:
    from obu.core.obu_core import ObuCore
    from obu.wire.canframes import CanLayoutError

    if args.cosim_run:  # lockstep under simbridge: station, bus and log come over the protocol
        from obu.cosim.commands import main_cosim_run

        return main_cosim_run(args)
    missing = [f"--{n.replace('_', '-')}" for n in ("station_id", "can_channel", "events")
               if getattr(args, n) is None]
    if missing:
        log.error("obu run needs %s (or --cosim-run under simbridge)", ", ".join(missing))
        return 2
    try:
        config = load_obu_config(args.config, args.set)
        db = load_dbc(config.dbc_path, *args.car_dbc)
        decoder = VehicleInputDecoder.from_config(config, db, speed_checksum=args.speed_checksum)
        out = ObuOutputEncoder(db)
        core = ObuCore(args.station_id, config, seed=args.seed, security=_gate(args, config))
    except (ConfigError, CanLayoutError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    interface = args.can_interface or config.can_interface
    try:
        events, recorder, bus, out_bus = _open_io(args, interface)
    except _StartError as exc:
        log.error("%s", exc)
        return 2
    stop = {"flag": False}

    def _on_signal(signum: int, _frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    radio: Radio | None = None
    node = None
    try:
        radio = make_radio(args, config)
        node = ObuNode(core, bus, radio, config, decoder=decoder, out_encoder=out, events=events,
                       can_log=recorder, out_bus=out_bus, wall_stale_timeout_s=args.wall_stale_timeout_s)
        log.info("OBU %d on %s %s port %s", args.station_id, interface, args.can_channel, args.can_port)
        node.run(lambda: stop["flag"])
    finally:
        if node is not None:
            node.flush_events()
        if radio is not None:
            radio.close()
        bus.shutdown()
        if out_bus is not None:
            out_bus.shutdown()
        if recorder is not None:
            recorder.stop()
        events.close()
        if node is not None:
            log.info("OBU %d stopped: %d frames in, %d out, %d steps, %d events, rejected %s",
                     args.station_id, node.frames_in, node.frames_out, node.steps, node.event_lines,
                     dict(node.decoder.rejected))
    return 0


if __name__ == "__main__":
    from obu.__main__ import main

    sys.exit(main(["run", *sys.argv[1:]]))
