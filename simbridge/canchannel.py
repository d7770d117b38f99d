"""Where a vehicle's two buses are and what the bank holds of them once open (simbridge/canbus.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can

from obu.wire.canframes import ObuOutputDecoder


@dataclass(frozen=True, slots=True)
class Endpoint:
    """Where a vehicle's buses are: the input bus (``channel``, ``port``) and the output bus the
    OBU writes (``out_channel``, ``out_port``); ``obu_args`` gives the ``obu run`` options."""

    interface: str
    channel: str
    port: int | None
    out_channel: str
    out_port: int | None

    def obu_args(self) -> list[str]:
        args = ["--can-interface", self.interface, "--can-channel", self.channel]
        if self.port is not None:
            args += ["--can-port", str(self.port)]
        args += ["--can-out-channel", self.out_channel]
        if self.out_port is not None:
            args += ["--can-out-port", str(self.out_port)]
        return args


@dataclass
class VehicleChannel:
    """One open vehicle's buses in the bank (``VehicleBusBank._open``)."""

    endpoint: Endpoint
    bus: can.BusABC          # the input bus: simbridge writes the vehicle's frames
    out_bus: can.BusABC      # the output bus: the OBU writes, simbridge reads
    decoder: ObuOutputDecoder
    recorder: can.Listener | None
    sock: Any = None         # udp_multicast: the input bus's socket and destination (datagrams)
    dest: Any = None
    mac_key: bytes = b""     # zenoh: the key of the host the vehicle's OBU is on
