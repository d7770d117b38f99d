"""A scripted own-vehicle run through a jam: 120 km/h -> 10 km/h -> 100 km/h (pure).

Used to record ``tests/data/jam_profile.log`` and by the CAN HIL tests and the bench.
Run ``python -m tests.replay.jam_profile`` to re-record the log and its expected events (the log
in tests/data carries the road-coordinate frame 0x101, now RoadPosition; a re-recording carries
the GNSS fix frames).
"""

from __future__ import annotations

import io
import sys
from collections.abc import Iterator
from pathlib import Path

DT_S = 0.5
X0_M = 1000.0
DATA = Path(__file__).resolve().parent.parent / "data"
LOG_PATH = DATA / "jam_profile.log"
EVENTS_PATH = DATA / "jam_profile.events.jsonl"
STATION_ID = 7

# (duration_s, target speed km/h at the end of the phase): linear speed ramps
PHASES_KMH: tuple[tuple[float, float], ...] = (
    (60.0, 120.0),  # free flow
    (16.0, 10.0),  # braking into the jam, about -1.9 m/s^2
    (60.0, 10.0),  # crawling in the jam
    (25.0, 100.0),  # accelerating out of it, about 1 m/s^2
    (40.0, 100.0),  # free flow again
)


def jam_profile(t0_s: float = 0.0, dt_s: float = DT_S, x0_m: float = X0_M, carriageway: int = 0
                ) -> Iterator[tuple[float, float, float, int]]:
    """(t_s, v_mps, x_m, carriageway) every dt_s; x integrates v (trapezoid) in the driving direction."""
    sign = 1 if carriageway == 0 else -1
    v_kmh, x, t = 120.0, x0_m, t0_s
    steps = 0
    yield t, v_kmh / 3.6, x, carriageway
    for duration_s, target_kmh in PHASES_KMH:
        n = round(duration_s / dt_s)
        start = v_kmh
        for k in range(1, n + 1):
            v_new = start + (target_kmh - start) * k / n
            x += sign * 0.5 * (v_kmh + v_new) / 3.6 * dt_s
            v_kmh = v_new
            steps += 1
            t = t0_s + steps * dt_s
            yield t, v_kmh / 3.6, x, carriageway


def record(log_path: Path = LOG_PATH, events_path: Path = EVENTS_PATH) -> None:
    """Live run on a virtual bus pair: the vehicle side records every frame; the OBU node's events
    are the expected output of the replay."""
    import can

    from obu.core.obu_core import ObuCore
    from obu.io.canio import drain, open_bus, send_frames
    from obu.io.canlog import open_recorder
    from obu.io.configfile import load_obu_config
    from obu.io.node import ObuNode
    from obu.io.radio import NullRadio
    from obu.wire.canframes import VehicleFrameEncoder

    config = load_obu_config()
    vehicle = open_bus("virtual", "jam-profile-record")
    obu_bus = open_bus("virtual", "jam-profile-record")
    recorder = open_recorder(log_path)
    events = io.StringIO()
    try:
        node = ObuNode(ObuCore(STATION_ID, config), obu_bus, NullRadio(), config, events=events,
                       wall_stale_timeout_s=0.0)
        enc = VehicleFrameEncoder()
        for t, v, x, c in jam_profile():
            send_frames(vehicle, enc.encode_step(t, v, x, c), timestamp_s=t, recorder=recorder,
                        channel="vcan0")
            for msg in drain(obu_bus):
                node.handle_frame(msg)
            for msg in drain(vehicle):  # the OBU's frames, recorded at the step's GNSS time
                recorder.on_message_received(can.Message(
                    arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False,
                    timestamp=t, channel="vcan0", is_rx=True))
        node.flush_events()
    finally:
        recorder.stop()
        vehicle.shutdown()
        obu_bus.shutdown()
    events_path.write_text(events.getvalue(), encoding="utf-8")


if __name__ == "__main__":
    record()
    sys.stdout.write(f"wrote {LOG_PATH} and {EVENTS_PATH}\n")
