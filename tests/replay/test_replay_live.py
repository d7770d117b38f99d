"""``obu replay`` of a LIVE run's CAN log reproduces that run's event log apart from the radio lines.

The recording in tests/data/live_jam/ was made by ``python -m tests.replay.record_live``: a real
``obu run`` process on a udp_multicast bus with a zenoh radio, driven through the jam profile by
that harness, its bus recorded with ``--can-log`` (obu.log) and its own ``--events`` log kept
(events.jsonl). Nothing of the expected side comes from the replay code under test.

What a replay reproduces, line for line and byte for byte (README, "Replay"): every ``detection``
and ``fault`` line (GNSS-time staleness of the speed or position frames), every ``rejected`` line
about a sample, every ``dropped`` line of an own message, and the time of every ``sent`` line (one
per communication cycle). What it cannot: ``received``, ``prediction``, ``rejected`` packets and
``dropped`` received messages come from the radio, which is not in a CAN log, and the size of a
``sent`` packet counts the relayed messages; a wall-clock outage (no frames at all) is not in the
log either, so the recording ran with ``--wall-stale-timeout-s 0``.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import pytest

from obu.wire.packet import HEADER_BYTES

ROOT = Path(__file__).resolve().parents[2]
LIVE = ROOT / "tests" / "data" / "live_jam"
META = json.loads((LIVE / "meta.json").read_text(encoding="utf-8"))
STATION = META["station_id"]
RADIO_KINDS = frozenset({"received", "prediction"})
MESSAGE_BYTES = 26  # one jam-front message in the jf1 packet (<IIBBdd, obu/wire/packet.py docstring)


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def reproduced(e: dict) -> bool:
    """The lines a replay of the CAN log must give exactly as the live run did."""
    kind = e["kind"]
    if kind in ("detection", "fault"):
        return True
    if kind == "rejected":
        return e["reason"].startswith("sample:")
    if kind == "dropped":
        return e["origin_id"] == STATION
    return False


@pytest.fixture(scope="module")
def replayed(tmp_path_factory) -> list[dict]:
    out = tmp_path_factory.mktemp("replay-live") / "events.jsonl"
    cmd = [sys.executable, "-m", "obu", "replay", str(LIVE / "obu.log"), "--station-id", str(STATION),
           "--events", str(out), "--set", 'ivc.wire="jf1"']  # the sizes below are jf1's
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return _lines(out)


def test_replay_reproduces_the_live_lines_that_come_from_can(replayed):
    live = _lines(LIVE / "events.jsonl")
    assert [e for e in replayed if reproduced(e)] == [e for e in live if reproduced(e)]
    # a communication cycle every 2 s of GNSS time, in both
    cycles = [e["t_s"] for e in live if e["kind"] == "sent"]
    assert [e["t_s"] for e in replayed if e["kind"] == "sent"] == cycles
    assert all(b - a == 2.0 for a, b in itertools.pairwise(cycles)) and cycles[0] % 2.0 == 0.0


def test_the_replay_has_no_radio_and_sends_only_its_own_messages(replayed):
    assert not [e for e in replayed if e["kind"] in RADIO_KINDS]
    assert {e["kind"] for e in replayed} <= {"detection", "fault", "sent", "rejected", "dropped"}
    detections = [e["t_s"] for e in replayed if e["kind"] == "detection"]
    for e in (e for e in replayed if e["kind"] == "sent"):
        n_own = sum(1 for t in detections if t <= e["t_s"])  # own messages stored so far (none dropped)
        assert (e["n_messages"], e["n_bytes"]) == (n_own, HEADER_BYTES + MESSAGE_BYTES * n_own)


def test_the_recording_is_a_live_run_with_radio_and_can_faults():
    """What the harness did, seen in the live files (so that the comparison above is not vacuous)."""
    live = _lines(LIVE / "events.jsonl")
    t0 = META["t0_s"]
    # the jam profile's fronts (tests/replay/jam_profile.py: braking from 60 s, accelerating from 136 s)
    assert [(e["front"], e["t_s"]) for e in live if e["kind"] == "detection"] == [(1, t0 + 63.0),
                                                                                  (2, t0 + 139.5)]
    # speed frames missing in (t0+170, t0+175]: stale 1 s (stale_timeout_s) after the last good one;
    # valid again with the second speed frame back (the first is a counter jump)
    assert [(e["stale"], e["t_s"]) for e in live if e["kind"] == "fault"] == [(True, t0 + 171.5),
                                                                              (False, t0 + 176.0)]
    # the relayed message came over the radio: received lines, a prediction from it, then passed
    received = [e for e in live if e["kind"] == "received"]
    assert len(received) >= 10 and {e["sender_id"] for e in received} == {99}
    assert next(e["keys"] for e in live if e["kind"] == "prediction") == [[42, 0]]
    assert [(e["origin_id"], e["reason"]) for e in live if e["kind"] == "dropped"] == [(42, "passed")]
    assert any(e["kind"] == "sent" and e["n_messages"] > sum(
        1 for d in live if d["kind"] == "detection" and d["t_s"] <= e["t_s"]) for e in live)
    # the CAN log is obu run's --can-log: wall-clock timestamps, frames read (R) and written (T)
    first = (LIVE / "obu.log").read_text().splitlines()[0]
    assert float(first[1:first.index(")")]) > 1.0e9
    directions = {line.rsplit(" ", 1)[1] for line in (LIVE / "obu.log").read_text().splitlines()}
    assert directions == {"R", "T"}


def test_replay_writes_the_live_status_frames_apart_from_the_stored_count():
    """The live OBU's ObuStatus frames (in its log) and the replay's: same staleness flags and the
    same counted bad input (1 bad CRC, 3 repeated counters, 1 time not advancing, 1 counter jump
    after the speed gap); the stored-message count differs by the relayed message."""
    from obu.io.canlog import LogFrames
    from obu.io.configfile import load_obu_config
    from obu.io.replay import replay_log
    from obu.wire.canframes import ObuOutputDecoder, ObuStatusFrame

    dec = ObuOutputDecoder()
    live = [dec.feed(m.arbitration_id, bytes(m.data)) for m in LogFrames(LIVE / "obu.log")
            if m.arbitration_id in dec.ids]
    live_status = [f for f in live if isinstance(f, ObuStatusFrame)]
    node = replay_log(LIVE / "obu.log", load_obu_config(overrides=['ivc.wire="jf1"']), station_id=STATION)
    dec2 = ObuOutputDecoder()
    replay_status = [f for f in (dec2.feed(i, d) for i, d in node.outbox) if isinstance(f, ObuStatusFrame)]

    def flags(f) -> tuple:
        return f.speed_stale, f.position_stale, f.time_stale, f.input_errors, f.rejected_frames

    assert [flags(f) for f in replay_status] == [flags(f) for f in live_status]
    assert live_status[-1].rejected_frames == 6 and node.decoder.rejected_total == 6
    stored = [(a.stored_messages, b.stored_messages) for a, b in zip(live_status, replay_status, strict=True)]
    assert any(a != b for a, b in stored)
