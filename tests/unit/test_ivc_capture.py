"""The radio of a run as a pcap (``[record] pcap``), read by Debian's tshark, and ``obu replay --ivc``
reproducing every vehicle's event log from its recorded bus and the capture (in-process runs).

The run: the paper scenario shortened (2 km, 100 s, 10 % equipped) so that it has detections,
forwarded messages and predictions in a few seconds."""

from __future__ import annotations

import io
import json
from collections import Counter
from pathlib import Path

import pytest

from obu.core.config import ConfigError
from obu.io.configfile import load_obu_config
from obu.io.pcap import PcapWriter, epoch_us_of, read_frames
from obu.io.replay import CaptureRadio, read_capture, replay_log, station_of_log
from obu.wire.broadcast import join_frames
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario
from tests.unit.test_pcap import _field, _need_tshark, _tshark

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=100",
         "equipment.alpha=0.1"]
RECORD = ["record.pcap=true", "record.can=true"]
START_UTC = "2026-12-16T08:00:00Z"  # config/obu.toml [time] start_utc
START_UNIX_S = 1_797_408_000  # that instant: 20803 days after 1970-01-01 (date -d @1797408000 -u)


def events_of(run_dir: Path) -> dict[int, list[dict]]:
    return {int(p.name[4:-6]): [json.loads(line) for line in p.read_text().splitlines()]
            for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("capture-inprocess")
    run_inprocess(load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, *RECORD]), out, progress=False)
    return out


def test_record_pcap_is_refused_with_jf1():
    with pytest.raises(ConfigError, match=r"pcap.*denm"):
        load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, "record.pcap=true", 'obu.ivc.wire="jf1"'])
    with pytest.raises(ConfigError, match="true/false"):
        load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, "record.pcap=1"])


def test_epoch_is_the_scenario_start_on_the_unix_clock():
    assert epoch_us_of(START_UTC) == START_UNIX_S * 1_000_000
    assert epoch_us_of("2026-12-16T08:00:00.25Z") == START_UNIX_S * 1_000_000 + 250_000


def test_every_broadcast_once_at_its_cycle_in_order(run_dir: Path):
    """Each 'sent' event (one broadcast) is one run of 1 + n_messages records from the sender's MAC
    at the cycle time, and nothing else is in the file; records ascend by (time, station)."""
    with (run_dir / "ivc.pcap").open("rb") as fh:
        recs = list(read_frames(fh, START_UNIX_S * 1_000_000))
    keys = [(r.time_us, r.station_id) for r in recs]
    assert keys == sorted(keys)
    got = Counter(keys)
    want = Counter()
    for vid, evs in events_of(run_dir).items():
        for e in evs:
            if e["kind"] == "sent":
                want[(START_UNIX_S * 1_000_000 + round(e["t_s"] * 1e6), vid)] += 1 + e["n_messages"]
    assert got == want
    # forwarded messages: more message frames than the messages generated
    n_detections = sum(e["kind"] == "detection" for evs in events_of(run_dir).values() for e in evs)
    assert sum(want.values()) - len(want) > 10 * n_detections > 0
    counters = json.loads((run_dir / "run.json").read_text())["counters"]
    assert counters["pcap_broadcasts"] == len(want) and counters["pcap_frames"] == len(recs)


def _expected_position_e7(x_m: float, carriageway: int) -> tuple[int, int]:
    """Independently of obu/core/geo.py: the paper road runs east (azimuth 90) along the geodesic
    from 48.137 N 11.575 E; carriageway 0 lies 3.5 m to the right of it, 1 to the left."""
    from geographiclib.geodesic import Geodesic

    g = Geodesic.WGS84
    c = g.Direct(48.137, 11.575, 90.0, x_m)
    side = c["azi2"] + (90.0 if carriageway == 0 else -90.0)
    p = g.Direct(c["lat2"], c["lon2"], side, 3.5)
    return round(p["lat2"] * 1e7), round(p["lon2"] * 1e7)


def test_tshark_reads_station_ids_causes_positions_and_counts(run_dir: Path):
    _need_tshark()
    pytest.importorskip("pycrate_asn1dir.ITS_DENM_3")
    fields = ["eth.src", "frame.time_epoch", "btpb.dstport", "its.originatingStationID", "its.stationID",
              "its.sequenceNumber", "its.causeCode", "its.subCauseCode", "its.latitude",
              _field("its.longitude")]
    rows = _tshark(run_dir / "ivc.pcap", *fields)
    events = events_of(run_dir)
    # frame counts per transmission (source MAC, time) against the broadcasts of the event logs
    per_tx = Counter((r[0], round(float(r[1]) * 1000)) for r in rows)
    sent = Counter()
    for vid, evs in events.items():
        for e in (e for e in evs if e["kind"] == "sent"):
            sent[(f"02:00:{vid >> 24 & 255:02x}:{vid >> 16 & 255:02x}:{vid >> 8 & 255:02x}:{vid & 255:02x}",
                  START_UNIX_S * 1000 + round(e["t_s"] * 1000))] += 1 + e["n_messages"]
    assert per_tx == sent
    # every DENM as tshark decodes it, against the detections (generation events)
    denms = {(int(r[3]), int(r[5])): (int(r[4]), int(r[6]), int(r[7]), int(r[8]), int(r[9]))
             for r in rows if r[2] == "2002"}
    assert sum(r[2] == "2002" for r in rows) > len(denms)  # forwarded: the same DENM many times
    dets = [(vid, e) for vid, evs in events.items() for e in evs if e["kind"] == "detection"]
    assert dets and len(denms) == len(dets)
    for vid, d in dets:
        station, cause, sub, lat, lon = denms[(d["origin_id"], d["seq"])]
        assert d["origin_id"] == vid and station == vid
        assert (cause, sub) == ((27, 0) if d["front"] == 1 else (1, 7))
        exp_lat, exp_lon = _expected_position_e7(d["x_m"], d["carriageway"])
        assert abs(lat - exp_lat) <= 2 and abs(lon - exp_lon) <= 2  # 2e-7 deg: about 2 cm


def test_a_recorded_signed_run_keeps_each_vehicles_credentials_private(run_dir: Path):
    import stat

    folder = run_dir / "credentials"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = sorted(folder.glob("obu-*.cred"))
    assert len(files) == len(list((run_dir / "can").glob("obu-*.log")))
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in files)


def test_replay_with_the_capture_reproduces_every_event_log(run_dir: Path):
    config = load_obu_config(run_dir / "obu-config.json")
    logs = sorted((run_dir / "can").glob("obu-*.log"))
    live = {p.name: p.read_bytes() for p in (run_dir / "events").glob("obu-*.jsonl")}
    assert len(logs) == len(live) > 5
    kinds = Counter()
    for log_path in logs:
        vid = station_of_log(log_path)
        out = io.StringIO()
        replay_log(log_path, config, station_id=vid, events=out, ivc=run_dir / "ivc.pcap",
                   credentials=run_dir / "credentials" / f"obu-{vid}.cred")
        assert out.getvalue().encode() == live[f"obu-{vid}.jsonl"], vid
        kinds.update(json.loads(line)["kind"] for line in out.getvalue().splitlines())
    assert kinds["received"] > 100 and kinds["prediction"] > 0 and kinds["warning"] > 0


def test_replay_cli(run_dir: Path, tmp_path: Path):
    from obu.__main__ import main

    vid = max(events_of(run_dir).items(), key=lambda kv: sum(e["kind"] == "prediction" for e in kv[1]))[0]
    out = tmp_path / "replayed.jsonl"
    assert main(["replay", str(run_dir / "can" / f"obu-{vid}.log"), "--ivc", str(run_dir / "ivc.pcap"),
                 "--config", str(run_dir / "obu-config.json"),
                 "--credentials", str(run_dir / "credentials" / f"obu-{vid}.cred"),
                 "--events", str(out)]) == 0
    assert out.read_bytes() == (run_dir / "events" / f"obu-{vid}.jsonl").read_bytes()
    # without the capture the vehicle hears nothing: fewer events
    assert main(["replay", str(run_dir / "can" / f"obu-{vid}.log"), "--config",
                 str(run_dir / "obu-config.json"), "--events", str(out)]) == 0
    assert '"received"' not in out.read_text()
    assert main(["replay", str(run_dir / "can" / f"obu-{vid}.log"), "--ivc", str(run_dir / "ivc.pcap"),
                 "--set", 'ivc.wire="jf1"', "--events", str(out)]) == 2


def test_capture_records_group_into_broadcasts(tmp_path: Path):
    """Consecutive records of one station at one time are one broadcast, rebuilt byte for byte."""
    a = [b"\x11" * 3, b"\x22" * 4]
    b = [b"\x33"]
    path = tmp_path / "c.pcap"
    with path.open("wb") as fh:
        w = PcapWriter(fh, epoch_us=5_000_000)
        w.write_broadcast(2.0, 7, join_frames(a))
        w.write_broadcast(2.0, 3, join_frames(b))  # capture order is kept; the radio sorts
        w.write_broadcast(2.0, 7, join_frames(b))  # a second run of station 7 at 2 s
        w.write_broadcast(4.0, 7, join_frames(a))
    got = read_capture(path, 5_000_000)
    assert got == {2000: [(7, join_frames(a)), (3, join_frames(b)), (7, join_frames(b))],
                   4000: [(7, join_frames(a))]}
    now = [2.0]
    radio = CaptureRadio(got, station_id=3, clock=lambda: now[0])
    assert radio.poll() == [join_frames(a), join_frames(b)]  # station 7's two; its own left out
    assert radio.poll() == []  # a cycle is delivered once
    now[0] = 3.0
    assert radio.poll() == []
    now[0] = 4.0
    assert radio.poll() == [join_frames(a)]


def test_live_sorter_releases_cycles_in_order_after_the_lag():
    from simbridge.capture import CycleSorter

    s = CycleSorter(lag=2)
    assert s.add(2000, 9, b"a") == []
    assert s.add(2000, 4, b"b") == []
    assert s.add(4000, 4, b"c") == []
    assert s.add(None, 4, b"untagged") == [] and s.untagged == 1
    # a third cycle makes the first ready: ascending sender id, not arrival order
    assert s.add(6000, 1, b"d") == [(2000, [(4, None, b"b"), (9, None, b"a")])]
    assert s.add(4000, 2, b"e") == []  # a cycle still pending takes more
    assert s.add(2000, 5, b"late") == [(2000, [(5, None, b"late")])] and s.late == 1
    assert s.rest() == [(4000, [(2, None, b"e"), (4, None, b"c")]), (6000, [(1, None, b"d")])]
    assert s.pending == {}


def test_live_sorter_drops_what_is_tagged_far_ahead_and_bounds_what_waits(monkeypatch):
    from simbridge import capture

    s = capture.CycleSorter(lag=1)
    assert s.add(10**12, 7, b"forged before any cycle") == []  # kept: nothing is known yet
    assert s.add(2000, 4, b"a") == [(2000, [(4, None, b"a")])]  # (the forged one is a newer cycle)
    assert s.early == 1 and s.pending == {}  # 2000 released: the forged one was far ahead of it
    assert s.add(4000, 4, b"b") == []
    assert s.add(2000 + 10_001, 7, b"forged") == [] and s.early == 2  # beyond MAX_AHEAD_MS (10 s)
    assert s.add(2000 + 10_000, 5, b"c") == [(4000, [(4, None, b"b")])]  # just within: kept
    monkeypatch.setattr(capture, "MAX_BUFFERED", 1)
    assert s.add(12_000, 6, b"d") == [] and s.overflow == 1
    assert s.rest() == [(12_000, [(5, None, b"c")])]


def test_bad_input_is_a_counted_omission_or_a_clear_error(tmp_path: Path, run_dir: Path):
    from obu.__main__ import main
    from simbridge.ivcpcap import BroadcastCapture

    cap = BroadcastCapture(tmp_path / "x.pcap", START_UTC)
    cap.write_cycle(2000, [(4, None, b"no broadcast container"), (3, None, join_frames([b"\x01\x02"]))])
    cap.close()
    assert cap.counters() == {"pcap_broadcasts": 1, "pcap_frames": 1, "pcap_unreadable": 1}
    garbage = tmp_path / "garbage.pcap"
    garbage.write_bytes(b"\xd4\xc3\xb2\xa1" + b"\x00" * 30)
    log = str(next((run_dir / "can").glob("obu-*.log")))
    for bad in (garbage, tmp_path / "absent.pcap"):
        assert main(["replay", log, "--ivc", str(bad), "--config", str(run_dir / "obu-config.json"),
                     "--events", str(tmp_path / "e.jsonl")]) == 2
    events = str(tmp_path / "e.jsonl")
    assert main(["replay", log, "--credentials", str(tmp_path / "absent"), "--events", events]) == 2
    assert main(["replay", log, "--credentials", str(garbage), "--events", events]) == 2
