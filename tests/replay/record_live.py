"""Record ``tests/data/live_jam/``: a LIVE ``obu run`` process driven through the jam profile.

``python -m tests.replay.record_live`` (from the repository root) re-records both files:

- ``obu.log``: the OBU's own ``--can-log`` (every frame it read from the bus, and its own frames),
- ``events.jsonl``: the OBU's ``--events`` log of that run,
- ``meta.json``: where the profile started (``t0_s``) and how the recording was made,

which ``tests/replay/test_replay_live.py`` compares with what ``obu replay obu.log`` writes. The
expected log is made by the live process, not by the replay code under test.

The run: a zenoh router on 127.0.0.1 and one ``obu run --radio zenoh`` (station 7) on a real
udp_multicast bus, inside a private network namespace when the machine allows it (else on the host;
every bus has hop_limit=0). This harness is the vehicle: it sends VehicleSpeed, the GNSS fix
(GnssLatHeading, GnssLonSpeed; the recording in tests/data predates them and carries the
road-coordinate frame, now RoadPosition) and GnssTime frames of the jam profile
(tests/replay/jam_profile.py, after a free-flow pre-roll until the OBU answers) and, as a second
vehicle on the opposite carriageway, relays a jam-front message over zenoh so that the live log has
radio lines (received, prediction, the relayed message in "sent"). It also puts in what a replay
must reproduce: a 5 s gap of speed frames (GNSS time: fault on, fault off), a frame with a bad CRC,
a step sent twice and a fresh step of the same GNSS time (each counted by the decoder, which the
ObuStatus frames report).
The OBU runs with ``--wall-stale-timeout-s 0``: a wall-clock outage is not in a CAN log.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from tests import netns
from tests.procs import terminate

if TYPE_CHECKING:
    import can

    from obu.io.radio import ZenohRadio
    from obu.wire.canframes import ObuOutputDecoder, VehicleFrameEncoder

ROOT = Path(__file__).resolve().parents[2]
OUT_DIR = ROOT / "tests" / "data" / "live_jam"
STATION = 7
OTHER = 99  # the relaying vehicle on the opposite carriageway
JF1_WIRE = 'ivc.wire="jf1"'
V_FREE_MPS = 120.0 / 3.6
X_START_M = 1000.0
MAX_PRE_STEPS = 240  # free flow until the OBU answers (frames sent before it listens are not in its log)
RELAY_S = (10.0, 50.0)  # profile time during which the other vehicle relays the front message
SPEED_GAP_S = (170.0, 175.0)  # profile time without speed frames (after the jam, free flow again)
BAD_CRC_S = 30.0
REPEAT_S = 40.0  # this step's frames twice, then freshly encoded once more (time does not advance)


def _free_flow(k: int) -> tuple[float, float, float, int]:
    return 0.5 * k, V_FREE_MPS, X_START_M + V_FREE_MPS * 0.5 * k, 0


def _start_obu(group: str, port: int, zenoh_endpoint: str, events: Path,
               can_log: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "obu", "run", "--station-id", str(STATION), "--can-interface", "udp_multicast",
         "--can-channel", group, "--can-port", str(port), "--events", str(events), "--can-log", str(can_log),
         "--radio", "zenoh", "--zenoh-endpoint", zenoh_endpoint, "--wall-stale-timeout-s", "0",
         "--set", JF1_WIRE],  # the packets below are jf1 (and so is the recording in tests/data)
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _send(bus: can.BusABC, frames: list[tuple[int, bytes]]) -> None:
    import can

    for fid, data in frames:
        bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def _pre_roll(bus: can.BusABC, obu: subprocess.Popen[str], enc: VehicleFrameEncoder,
              dec: ObuOutputDecoder) -> int:
    """Slow free-flow steps until the OBU's first frame comes back; returns how many were sent."""
    from obu.io.canio import drain

    k = 0
    while not [m for m in drain(bus) if dec.feed(m.arbitration_id, bytes(m.data)) is not None]:
        if obu.poll() is not None:
            raise RuntimeError(f"obu run exited early: {obu.stderr.read()[-3000:]}")
        if k >= MAX_PRE_STEPS:
            raise RuntimeError("the OBU never answered during the pre-roll")
        _send(bus, enc.encode_step(*_free_flow(k)))
        k += 1
        time.sleep(0.05)
    return k


def _step_frames(enc: VehicleFrameEncoder, t: float, v: float, x: float, c: int,
                 rel: float) -> list[tuple[int, bytes]]:
    """One profile step's frames, with the faults a replay must reproduce put in at their times."""
    frames = enc.encode_step(t, v, x, c)
    if SPEED_GAP_S[0] < rel <= SPEED_GAP_S[1]:
        frames = frames[1:]  # VehicleSpeed is the first frame of a step
    if rel == BAD_CRC_S:
        bad = bytearray(frames[0][1])
        bad[0] ^= 0x5A
        frames = [(frames[0][0], bytes(bad)), *frames]
    if rel == REPEAT_S:  # the frames again (stale counters), then a fresh step of the same time
        frames = [*frames, *frames, *enc.encode_step(t, v, x, c)]
    return frames


def _drive_profile(bus: can.BusABC, other: ZenohRadio, enc: VehicleFrameEncoder, t0: float, x0_m: float,
                   counts: dict[str, int]) -> None:
    """The jam profile from ``t0``, with the other vehicle relaying a front message during RELAY_S."""
    from obu.core.model import FrontType, JamFrontMessage
    from obu.io.canio import drain
    from obu.wire.packet import VERSION, Packet, encode_packet
    from tests.replay.jam_profile import jam_profile

    timeline = list(jam_profile(t0_s=t0, x0_m=x0_m))
    x_jam_m = next(x for t, _, x, _ in timeline if t == t0 + 63.0)  # where the braking is detected
    msg = JamFrontMessage(origin_id=42, seq=0, front=FrontType.UPSTREAM, carriageway=0, x_m=x_jam_m,
                          t_s=t0 + 5.0)
    for t, v, x, c in timeline:
        rel = t - t0
        _send(bus, _step_frames(enc, t, v, x, c, rel))
        if RELAY_S[0] <= rel <= RELAY_S[1] and round(t * 2) % 4 == 0:
            other.publish(encode_packet(Packet(VERSION, OTHER, 1, x + 60.0, t, (msg,))), t, x + 60.0, 1)
            counts["relayed"] += 1
        drain(bus)
        counts["steps"] += 1
        time.sleep(0.004)



def _write_meta(out_dir: Path, t0: float, counts: dict[str, int]) -> None:
    meta = {"station_id": STATION, "t0_s": t0, "speed_gap_s": SPEED_GAP_S, "relay_s": RELAY_S,
            "bad_crc_s": BAD_CRC_S, "repeat_s": REPEAT_S, **counts,
            "private_netns": netns.in_private_netns(),
            "recorded_utc": time.strftime("%Y-%m-%d", time.gmtime()),
            "commit": _git_head(), "command": "python -m tests.replay.record_live"}
    (out_dir / "meta.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")


def record(out_dir: Path = OUT_DIR) -> dict[str, int]:
    from obu.io.canio import open_bus, udp_endpoint
    from obu.io.radio import Router, open_free_running_radio
    from obu.wire.canframes import ObuOutputDecoder, VehicleFrameEncoder

    out_dir.mkdir(parents=True, exist_ok=True)
    events, can_log = out_dir / "events.jsonl", out_dir / "obu.log"
    for p in (events, can_log):
        p.unlink(missing_ok=True)
    group, port = udp_endpoint(0, random.randint(40000, 59000))
    bus = open_bus("udp_multicast", group, port=port)
    router = Router()
    other = open_free_running_radio(router.endpoint, "road", OTHER, 250.0)
    enc, dec = VehicleFrameEncoder(), ObuOutputDecoder()
    obu = _start_obu(group, port, router.endpoint, events, can_log)
    counts = {"steps": 0, "relayed": 0}
    try:
        k = _pre_roll(bus, obu, enc, dec)
        t0 = 0.5 * k  # the profile starts where the pre-roll stopped
        _drive_profile(bus, other, enc, t0, _free_flow(k)[2], counts)
        time.sleep(0.5)
    finally:
        err = terminate(obu)
        other.close()
        router.close()
        bus.shutdown()
    if obu.returncode != 0:
        raise RuntimeError(f"obu run exited with {obu.returncode}: {err[-3000:]}")
    counts["pre_steps"] = k
    _write_meta(out_dir, t0, counts)
    return counts


def _git_head() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else "unknown"


def main() -> int:
    if not netns.in_private_netns():
        try:
            netns.enter_private_netns()
        except (netns.NetnsError, OSError) as exc:
            sys.stderr.write(f"no private network namespace ({exc}); recording on the host, hop_limit=0\n")
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    counts = record()
    sys.stdout.write(json.dumps({"out": str(OUT_DIR), "netns": netns.in_private_netns(), **counts}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
