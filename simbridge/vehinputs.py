"""The vehicles' side of an in-process run: each equipped vehicle's frames read by its OBU's decoder.

An OBU's ``VehicleInputDecoder`` reads only its own vehicle's frames, and those depend only on
the traffic (no OBU output reaches a driver). So a step's samples can be made where the traffic
is stepped, also in the traffic's child process ahead of the OBU cores
(``simbridge.inprocess_traffic``), and handed over as ``VehicleInput`` tuples.

Per step at time t, in ascending vid, the vehicle's frames are made as in every mode and read by
its decoder as on the CAN bus, so positions and speeds are quantised as in the process mode. They
go over as what decoding their bytes gives (``simbridge.vehframes.StepReader``: the same
quantisation, alive counters and checks, no bytes, CRC or bit unpacking); as bytes through the
bank (``simbridge/canbus.py``) where they are recorded (``[record] can``, a candump .log per
vehicle) or the DBC is one the plan does not know.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, NamedTuple

from obu.core.config import ObuConfig
from obu.core.geo import geometry_of
from obu.wire.canframes import VehicleInputDecoder, VehicleSample, load_dbc
from simbridge.canbus import VehicleBusBank
from simbridge.vehframes import StepReader

log = logging.getLogger(__name__)


class VehicleInput(NamedTuple):
    """One equipped vehicle's step as its OBU's CAN input gives it."""

    vid: int
    sample: VehicleSample | None  # None: no sample completed (or none made, see ``error``)
    error: str  # "" or why the vehicle's frames were not made (a value CAN cannot carry)
    can_rejected: int  # frames and fixes the vehicle's decoder has refused so far


def as_rows(inputs: list[VehicleInput]) -> list[tuple]:
    """The inputs as plain tuples (for a pipe: pickle takes a named tuple's class ~10 x longer)."""
    return [(vid, None if s is None else tuple(s), error, rejected) for vid, s, error, rejected in inputs]


def from_rows(rows: list[tuple]) -> list[VehicleInput]:
    """``as_rows`` undone."""
    new = tuple.__new__
    return [new(VehicleInput, (vid, None if s is None else new(VehicleSample, s), error, rejected))
            for vid, s, error, rejected in rows]


class _Vehicle:
    __slots__ = ("decoder", "frames")

    def __init__(self, decoder: VehicleInputDecoder, frames: Any) -> None:
        self.decoder = decoder
        self.frames = frames  # the vehicle's frames as what its decoder reads (None: as bytes)


class VehicleInputs:
    """The equipped vehicles' encoders and their OBUs' decoders; ``read`` makes a step's inputs,
    ``close`` ends what is recorded. ``can_dir``: each vehicle's input frames as a candump .log."""

    def __init__(self, config: ObuConfig, can_dir: Path | None = None) -> None:
        self._config = config
        self._db = load_dbc(config.dbc_path)
        # the frame encoding of every run mode (no buses here), GNSS fixes on the OBUs' own road
        self._bank = VehicleBusBank(db=self._db, geometry=geometry_of(config))
        plan = None if can_dir is not None else self._bank.plan
        self._reader = StepReader.of(plan)
        self._plan = plan if self._reader is not None else None
        self._vehicles: dict[int, _Vehicle] = {}
        self._can_dir = can_dir
        self._can_logs: dict[int, Any] = {}

    def read(self, t_s: float, vids: Any, v_mps: Any, x_m: Any, carriageway: Any) -> list[VehicleInput]:
        """The inputs of the equipped vehicles present after a traffic step (columns in any
        order; the inputs in ascending vid). A vehicle absent since the last step has left."""
        vids, v_mps, x_m, carriageway = (_items(a) for a in (vids, v_mps, x_m, carriageway))
        present = {int(v) for v in vids}
        for vid in [v for v in self._vehicles if v not in present]:
            self._forget(vid)
        vehicles, reader, encode = self._vehicles, self._reader, self._bank.encode
        out = []
        for i in sorted(range(len(vids)), key=lambda i: int(vids[i])):
            vid = int(vids[i])
            veh = vehicles.get(vid)
            if veh is None:
                decoder = VehicleInputDecoder.from_config(self._config, self._db)
                veh = vehicles[vid] = _Vehicle(decoder, None if self._plan is None else self._plan.encoder())
            state = (t_s, float(v_mps[i]), float(x_m[i]), int(carriageway[i]))
            try:
                if veh.frames is not None:
                    sample = reader.read(veh.frames, veh.decoder, *state)
                else:
                    sample = self._feed(veh, vid, encode(vid, *state), t_s)
            except ValueError as exc:  # a value CAN cannot carry: the bus would see no frame
                why = str(exc) or type(exc).__name__  # (never "", which means no error)
                out.append(VehicleInput(vid, None, why, veh.decoder.rejected_total))
                continue
            out.append(VehicleInput(vid, sample, "", veh.decoder.rejected_total))
        return out

    def _feed(self, veh: _Vehicle, vid: int, frames: list[tuple[int, bytes]],
              t_s: float) -> VehicleSample | None:
        """The vehicle's frames as bytes through its decoder (recorded with ``[record] can``)."""
        if self._can_dir is not None:
            self._record_can(vid, t_s, frames)
        sample = None
        for fid, data in frames:
            s = veh.decoder.feed(fid, data)
            if s is not None:
                sample = s
        return sample

    def _record_can(self, vid: int, t_s: float, frames: list[tuple[int, bytes]]) -> None:
        """The frames as the process mode records the vehicle's input bus (stamped ``t_s``)."""
        from obu.io.canio import make_message
        from obu.io.canlog import open_recorder

        rec = self._can_logs.get(vid)
        if rec is None:
            assert self._can_dir is not None
            rec = self._can_logs[vid] = open_recorder(self._can_dir / f"obu-{vid}.log")
        for fid, data in frames:
            rec.on_message_received(make_message(fid, data, t_s))

    def _forget(self, vid: int) -> None:
        del self._vehicles[vid]
        self._bank.forget(vid)
        rec = self._can_logs.pop(vid, None)
        if rec is not None:
            rec.stop()

    def close(self) -> None:
        """Every recording written (also after an error)."""
        for vid in list(self._vehicles):
            self._forget(vid)


def _items(column: Any) -> list:
    return column.tolist() if hasattr(column, "tolist") else list(column)
