"""``obu replay FILE.log [--ivc ivc.pcap]``: the OBU over a recorded candump log, no simbridge, no bus.

Only the frames from the vehicle are used (the OBU's own JamWarning/ObuStatus frames in the log
are ignored by the decoder); the same ``ObuNode`` phases as the live run produce the same events.
Without ``--ivc`` there is no radio, so detections (own samples only) match the live run exactly,
predictions only where the live run had no radio either.

With ``--ivc`` (a capture of the run's radio, ``[record] pcap`` or ``simbridge capture``) the
replayed OBU hears every broadcast of the capture in the cycle it was sent, as the live run
delivered them: at the step whose GNSS time is the broadcast's cycle time, after the OBU's own
cycle, in ascending sender id, its own broadcasts left out. The core's range rule decides what it
hears (the live run's prefilter only spares the core packets it would count out of range), so
the replay writes the live run's whole event log. A broadcast is rebuilt from the capture's
records: the consecutive frames of one station at one time (``broadcasts_of_capture``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from obu.core.config import ConfigError, ObuConfig
from obu.io.configfile import load_obu_config
from obu.io.node import ObuNode
from obu.io.pcap import PcapError, epoch_us_of, read_frames
from obu.io.radio import NullRadio
from obu.io.reception import Heard
from obu.wire.broadcast import join_frames
from obu.wire.canframes import CanLayoutError, ObuOutputEncoder, VehicleInputDecoder, load_dbc
from obu.wire.geonet import GeoNetError

log = logging.getLogger(__name__)

_LOG_NAME = re.compile(r"obu-(\d+)\.log")  # simbridge's per-vehicle recordings: DIR/can/obu-<vid>.log


def read_capture(path: str | Path, epoch_us: int) -> dict[int, list[tuple[int, bytes]]]:
    """Cycle time (ms since ``epoch_us``) -> the broadcasts of that cycle as ``(sender, sample)``,
    in capture order. One broadcast is the run of consecutive records with the same time and
    source station; its sample is rebuilt byte for byte (``join_frames``). Records from a MAC that
    is no station's are skipped; PcapError for a damaged capture."""
    out: dict[int, list[tuple[int, bytes]]] = {}
    run: list[bytes] = []
    run_key: tuple[int, int] | None = None

    def close_run() -> None:
        if run_key is not None and run:
            try:
                sample = join_frames(run)
            except GeoNetError as exc:
                raise PcapError(f"broadcast of station {run_key[1]} at {run_key[0]} us: {exc}") from exc
            t_ms = round((run_key[0] - epoch_us) / 1000)
            out.setdefault(t_ms, []).append((run_key[1], sample))

    with Path(path).open("rb") as fh:
        for rec in read_frames(fh, epoch_us):
            if rec.station_id is None:
                continue
            key = (rec.time_us, rec.station_id)
            if key != run_key:
                close_run()
                run, run_key = [], key
            run.append(rec.frame)
        close_run()
    return out


class CaptureRadio:
    """The radio of a replay (a ``obu.io.radio.Radio``): ``poll`` gives the captured broadcasts of
    the cycle at the node's current GNSS time (``clock``), ascending sender id, none of its own."""

    bad_keys = 0
    late = 0

    def __init__(self, broadcasts: dict[int, list[tuple[int, bytes]]], station_id: int,
                 clock: Callable[[], float | None]) -> None:
        self._broadcasts = broadcasts
        self._station = station_id
        self._clock = clock
        self.published = 0
        self.delivered = 0

    def publish(self, payload: bytes, t_s: float, x_m: float, carriageway: int) -> None:
        self.published += 1  # the own broadcasts are in the capture already

    def poll(self) -> list[bytes]:
        t_s = self._clock()
        if t_s is None:
            return []
        heard = self._broadcasts.pop(round(t_s * 1000.0), [])
        out = [p for s, p in sorted(heard, key=lambda h: h[0]) if s != self._station]
        self.delivered += len(out)
        return out

    def wait_for(self, senders: set[int], timeout_s: float, abort: Any = None,
                 cycle_ms: int | None = None) -> set[int]:
        return set()

    def take(self, cycle_ms: int | None = None) -> list[Heard]:
        return []

    def close(self) -> None:
        pass


def station_of_log(path: str | Path) -> int | None:
    """The vehicle id in a simbridge recording's name (``obu-<vid>.log``), else None."""
    m = _LOG_NAME.fullmatch(Path(path).name)
    return int(m.group(1)) if m else None


def replay_log(path: str | Path, config: ObuConfig, *, station_id: int = 0, seed: int = 0,
               events: IO[str] | None = None, extra_dbc: tuple[str, ...] = (),
               speed_checksum: str | None = None, ivc: str | Path | None = None,
               credentials: str | Path | None = None) -> ObuNode:
    """Run one OBU over every frame of ``path``; returns the node (outbox, counters, decoder).

    ``ivc``: a pcap of the run's radio, delivered as the live run did (module docstring).
    ``credentials``: with ``[ivc] security = "on"``, the vehicle's credentials file (the run's
    ``credentials/obu-<vid>.cred``, kept with ``[record] can``): the replayed OBU signs and verifies
    as the live one did. Without it a signed run replays unsigned (a warning), which the event log
    shows in its sent sizes and in what it refuses.
    """
    from obu.core.obu_core import ObuCore
    from obu.io.canlog import LogFrames

    gate = _gate(config, credentials)
    db = load_dbc(config.dbc_path, *extra_dbc)
    radio: Any = NullRadio()
    holder: list[ObuNode] = []
    if ivc is not None:
        if config.wire != "denm":
            raise ConfigError("--ivc: a capture holds GN frames; the OBU config has [ivc] wire = \"jf1\"")
        radio = CaptureRadio(read_capture(ivc, epoch_us_of(config.start_utc)), station_id,
                             lambda: holder[0].last_sample.t_s if holder[0].last_sample is not None else None)
    node = ObuNode(ObuCore(station_id, config, seed=seed, security=gate), None, radio, config,
                   decoder=VehicleInputDecoder.from_config(config, db, speed_checksum=speed_checksum),
                   out_encoder=ObuOutputEncoder(db),
                   events=events, wall_stale_timeout_s=0.0)
    holder.append(node)
    frames = LogFrames(path)
    for msg in frames:
        node.handle_frame(msg)
    node.flush_events()
    if frames.bad_lines:
        node.decoder.rejected["log_line"] += frames.bad_lines
    return node


def _gate(config: ObuConfig, credentials: str | Path | None) -> Any:
    """The security gate of a replay from a credentials file (None: unsigned)."""
    if credentials is None:
        if config.secured:
            log.warning("[ivc] security = on but no --credentials: the replay neither signs nor verifies")
        return None
    data = Path(credentials).read_bytes()  # FileNotFoundError: a clear error in main_replay
    if not config.secured:
        return None
    from obu.wire.secsigner import Credentials

    return Credentials.from_bytes(data).gate(config)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="candump .log recorded by simbridge or obu run --can-log")
    p.add_argument("--station-id", type=int, default=None,
                   help="station id of the replayed OBU (default: N of a file named obu-N.log, else 0)")
    p.add_argument("--config", help="OBU config TOML, or a run's obu-config.json (default config/obu.toml)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--ivc", help="pcap of the run's radio (DIR/ivc.pcap): the broadcasts the OBU hears")
    p.add_argument("--credentials", help="the vehicle's credentials of a signed run "
                                         "(DIR/credentials/obu-N.cred, kept with [record] can)")
    p.add_argument("--car-dbc", action="append", default=[], help="extra DBC with the car's speed message")
    p.add_argument("--speed-checksum", choices=("toyota",),
                   help="check the car's own checksum of the mapped speed message")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--events", help="write the event lines here (default: standard output)")


def main_replay(args: argparse.Namespace) -> int:
    try:
        config = load_obu_config(args.config, args.set)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    station = args.station_id if args.station_id is not None else (station_of_log(args.log) or 0)
    out: Any = sys.stdout
    partial = Path(f"{args.events}.partial") if args.events else None
    if args.events and Path(args.events).is_dir():
        log.error("--events %s: is a folder, not a file", args.events)
        return 2
    try:
        if partial is not None:  # the named file is replaced only by a whole replay
            partial.parent.mkdir(parents=True, exist_ok=True)
            out = partial.open("w", encoding="utf-8")
        node = replay_log(args.log, config, station_id=station, seed=args.seed, events=out,
                          extra_dbc=tuple(args.car_dbc), speed_checksum=args.speed_checksum,
                          ivc=args.ivc, credentials=args.credentials)
        if out is not sys.stdout:
            out.close()  # (a full disk may only show here)
    except (OSError, CanLayoutError, ConfigError, ValueError, KeyboardInterrupt) as exc:
        if out is not sys.stdout:
            with contextlib.suppress(OSError):
                out.close()
        log.error("%s", "interrupted" if isinstance(exc, KeyboardInterrupt) else exc)
        if partial is not None and partial.exists():
            if partial.stat().st_size == 0:
                partial.unlink()
            else:
                log.error("the events so far are in %s; %s is unchanged", partial, args.events)
        return 130 if isinstance(exc, KeyboardInterrupt) else 2
    if partial is not None:
        try:
            os.replace(partial, args.events)
        except OSError as exc:
            log.error("could not write %s (%s); the events are in %s", args.events, exc, partial)
            return 2
    log.info("replayed %s as station %d: %d frames, %d samples, %d events, rejected %s", args.log, station,
             node.frames_in, node.steps, node.event_lines, dict(node.decoder.rejected))
    return 0
