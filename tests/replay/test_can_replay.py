"""Replay of the recorded jam-profile log (tests/data/jam_profile.log) against its expected events.

The log and the events were recorded by ``python -m tests.replay.jam_profile`` from a live node on
a virtual bus. Like openpilot's process_replay, the comparison names the fields it ignores and
the tolerance it allows; re-record both files when the core changes on purpose.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from obu.io.canlog import read_log
from obu.io.configfile import load_obu_config
from obu.io.replay import replay_log
from obu.wire.canframes import JamWarningFrame, ObuOutputDecoder, ObuStatusFrame, load_dbc
from tests.replay.jam_profile import EVENTS_PATH, LOG_PATH, STATION_ID

ROOT = Path(__file__).resolve().parent.parent.parent
JF1 = ['ivc.wire="jf1"']  # the reference events were recorded with jf1 packets (their sizes)
IGNORED_FIELDS: frozenset[str] = frozenset()  # nothing is ignored: a replay is exact
FLOAT_TOL = 1e-9


def _lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def _same(expected: dict, actual: dict) -> bool:
    if set(expected) != set(actual):
        return False
    for k, v in expected.items():
        if k in IGNORED_FIELDS:
            continue
        w = actual[k]
        if isinstance(v, float) and isinstance(w, float):
            if abs(v - w) > FLOAT_TOL:
                return False
        elif v != w:
            return False
    return True


def test_replay_gives_the_recorded_events():
    out = io.StringIO()
    node = replay_log(LOG_PATH, load_obu_config(overrides=JF1), station_id=STATION_ID, events=out)
    expected = _lines(EVENTS_PATH.read_text(encoding="utf-8"))
    actual = _lines(out.getvalue())
    assert len(actual) == len(expected)
    bad = [(e, a) for e, a in zip(expected, actual, strict=True) if not _same(e, a)]
    assert bad == []
    # the jam was crossed: one upstream and one downstream detection
    assert [(e["front"], e["t_s"]) for e in actual if e["kind"] == "detection"] == [(1, 63.0), (2, 139.5)]
    assert node.decoder.rejected_total == 0
    # the replay writes the same status frames the live OBU wrote into the log (recorded before
    # JamWarning was sent every cycle: the log holds status frames only)
    dec = ObuOutputDecoder(load_dbc())
    recorded = [dec.feed(m.arbitration_id, bytes(m.data)) for m in read_log(LOG_PATH)
                if m.arbitration_id in dec.ids]
    dec2 = ObuOutputDecoder(load_dbc())
    replayed = [dec2.feed(i, d) for i, d in node.outbox]
    assert None not in replayed and sum(dec2.rejected.values()) == 0
    assert [f for f in replayed if isinstance(f, ObuStatusFrame)] == recorded
    assert all(isinstance(f, ObuStatusFrame) for f in recorded) and len(recorded) == 202
    # and at each of its 101 communication cycles (t = 0, 2, ..., 200 s) a JamWarning per front
    # type, state none: no message was received, own messages are not predicted from
    warnings = [f for f in replayed if isinstance(f, JamWarningFrame)]
    assert [(f.front, f.state, f.front_id) for f in warnings] == [(1, 0, 0), (2, 0, 0)] * 101


def test_replay_cli_writes_the_same_events(tmp_path):
    out = tmp_path / "ev.jsonl"
    r = subprocess.run([sys.executable, "-m", "obu", "replay", str(LOG_PATH), "--station-id", str(STATION_ID),
                        "--events", str(out), "--set", JF1[0]], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.read_text(encoding="utf-8") == EVENTS_PATH.read_text(encoding="utf-8")


def test_replay_cli_bad_input_is_a_clear_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "obu", "replay", str(tmp_path / "missing.log")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no such CAN log" in r.stderr


def test_replay_survives_a_garbled_log(tmp_path):
    # a corrupted line and a junk line in the middle: skipped and counted, the rest is replayed
    lines = LOG_PATH.read_text().splitlines()
    garbled = tmp_path / "garbled.log"
    garbled.write_text("\n".join([*lines[:300], "(12.0) vcan0 102#ZZZZ", "junk", *lines[300:]]) + "\n")
    out = io.StringIO()
    node = replay_log(garbled, load_obu_config(), station_id=STATION_ID, events=out)
    assert node.decoder.rejected["log_line"] == 2
    assert node.steps == 403  # every step of the profile (0..201 s at 0.5 s)
    assert [e["front"] for e in _lines(out.getvalue()) if e["kind"] == "detection"] == [1, 2]


def test_cantools_decodes_the_recorded_log():
    with LOG_PATH.open("rb") as f:
        r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "config" / "vehicle.dbc")],
                           stdin=f, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "VehicleSpeed: 120.0 km/h" in r.stdout
    assert "GnssTime: 63000 ms" in r.stdout
    assert r.stdout.count("ObuStatus(") == 202
    assert "Unknown" not in r.stdout


@pytest.mark.parametrize("name", ["jam_profile.log"])
def test_recorded_log_is_plain_candump(name):
    first = (LOG_PATH.parent / name).read_text().splitlines()[0]
    assert first.startswith("(0.000000) vcan0 100#")


def _toyota_speed_frame(db, v_kmh: float) -> bytes:
    msg = db.get_message_by_name("SPEED")
    data = bytearray(msg.encode({"ENCODER": 0, "SPEED": v_kmh, "CHECKSUM": 0}))
    data[-1] = (len(data) + 0xB4 + sum(data[:-1])) & 0xFF  # Toyota's own checksum
    return bytes(data)


def test_replay_reads_speed_from_a_real_car_layout(tmp_path):
    """A car with Toyota's SPEED 0xB4 (opendbc layout) instead of VehicleSpeed: the jam profile is
    detected from it, with the car's checksum checked, over the CLI."""
    from obu.io.canio import make_message
    from obu.io.canlog import open_recorder
    from obu.wire.canframes import VehicleFrameEncoder
    from tests.replay.jam_profile import jam_profile

    toyota = ROOT / "tests" / "data" / "toyota_speed_excerpt.dbc"
    db = load_dbc(ROOT / "config" / "vehicle.dbc", toyota)
    enc = VehicleFrameEncoder(db)
    path = tmp_path / "toyota.log"
    rec = open_recorder(path)
    for t, v, x, c in jam_profile():
        _, *fix_and_time = enc.encode_step(t, v, x, c)  # our own VehicleSpeed frame is not on this car
        for fid, data in ((0xB4, _toyota_speed_frame(db, v * 3.6)), *fix_and_time):
            rec.on_message_received(make_message(fid, data, t))
    rec.stop()
    out = tmp_path / "ev.jsonl"
    r = subprocess.run([sys.executable, "-m", "obu", "replay", str(path), "--station-id", str(STATION_ID),
                        "--car-dbc", str(toyota), "--set", 'can.speed_message="SPEED"',
                        "--set", 'can.speed_signal="SPEED"', "--speed-checksum", "toyota",
                        "--events", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    det = [(e["front"], e["t_s"]) for e in _lines(out.read_text()) if e["kind"] == "detection"]
    assert det == [(1, 63.0), (2, 139.5)]  # as from the own layout (same 0.01 km/h resolution)
    assert "rejected {}" in r.stderr


def test_the_profile_as_gnss_fixes_gives_the_recorded_events(tmp_path):
    """The recording carries the earlier road-coordinate frame (RoadPosition, 1 mm). The same
    profile sent as GNSS fixes on the default road (1e-7 deg, map-matched) gives the same events:
    same kinds, times, fronts and counts; positions within 3.8 mm (half of 1e-7 deg of longitude
    on this eastward road at 48.137 N is 3.7 mm, plus the 0.5 mm of the recorded millimetres)."""
    from obu.io.canio import make_message
    from obu.io.canlog import open_recorder
    from obu.wire.canframes import VehicleFrameEncoder
    from tests.replay.jam_profile import jam_profile

    path = tmp_path / "gnss.log"
    rec = open_recorder(path)
    enc = VehicleFrameEncoder(load_dbc())
    for t, v, x, c in jam_profile():
        for fid, data in enc.encode_step(t, v, x, c):
            rec.on_message_received(make_message(fid, data, t))
    rec.stop()
    out = io.StringIO()
    node = replay_log(path, load_obu_config(overrides=JF1), station_id=STATION_ID, events=out)
    expected, actual = _lines(EVENTS_PATH.read_text(encoding="utf-8")), _lines(out.getvalue())
    assert len(actual) == len(expected) and node.decoder.rejected_total == 0
    worst = 0.0
    for e, a in zip(expected, actual, strict=True):
        assert set(e) == set(a)
        for k, v in e.items():
            if k.endswith("_m") and isinstance(v, float):
                worst = max(worst, abs(a[k] - v))
            else:
                assert a[k] == v, (k, e, a)
    assert 0.0 < worst <= 0.0038
