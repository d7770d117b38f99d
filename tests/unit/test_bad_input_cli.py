"""Broken command lines and input files: a one-line error (exit 2) or a counted rejection, never a
traceback, and never a file of an earlier run changed by a run that was refused."""

from __future__ import annotations

import argparse
import io
import os
from pathlib import Path

import can
import pytest

from obu.__main__ import main as obu_main
from obu.cli import log_level, non_negative_float, port_number, positive_float, positive_int
from obu.core.config import ConfigError
from obu.io.canlog import LogFrames
from obu.io.configfile import load_obu_config
from obu.io.radio import RadioError, Router
from obu.io.replay import replay_log as real_replay_log
from simbridge.__main__ import main as simbridge_main
from simbridge.analysis.runfolder import make_run_folder
from tests.replay.jam_profile import EVENTS_PATH, STATION_ID
from tests.replay.jam_profile import LOG_PATH as PROFILE_LOG

ROOT = Path(__file__).resolve().parent.parent.parent


@pytest.mark.parametrize(("parse", "text"), [
    (log_level, "bogus"), (port_number, "99999"), (port_number, "-1"), (port_number, "abc"),
    (positive_int, "0"), (positive_int, "-3"), (positive_float, "0"), (positive_float, "-1"),
    (positive_float, "nan"), (non_negative_float, "-5"), (non_negative_float, "nan"),
    (non_negative_float, "inf")])
def test_argument_types_refuse_bad_values(parse, text):
    with pytest.raises(argparse.ArgumentTypeError):
        parse(text)


def test_argument_types_take_good_values():
    assert log_level("warning") == "WARNING"
    assert port_number("0") == 0 and port_number("65535") == 65535
    assert positive_int("2") == 2 and positive_float("0.5") == 0.5 and non_negative_float("0") == 0.0


@pytest.mark.parametrize("argv", [
    ["--log-level", "bogus", "run", "config/scenarios/paper.toml", "--out", "x"],
    ["run", "config/scenarios/paper.toml", "--out", "x", "--view", "--view-port", "99999"],
    ["sweep", "config/scenarios/paper.toml", "--out", "x", "--grid", "obu.detector.dv_up_kmh=10,15",
     "--jobs", "0"],
    ["view", "x", "--speed", "0"]])
def test_simbridge_bad_flags_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exit_:
        simbridge_main(argv)
    assert exit_.value.code == 2
    assert "error: argument" in capsys.readouterr().err


def test_obu_bad_flags_are_usage_errors(capsys):
    for argv in (["--log-level", "loud", "replay", str(PROFILE_LOG)],
                 ["run", "--wall-stale-timeout-s", "nan"]):
        with pytest.raises(SystemExit) as exit_:
            obu_main(argv)
        assert exit_.value.code == 2
    assert "not a finite number" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["run", "traffic"])
def test_an_out_that_is_a_file_is_a_clear_error(tmp_path, command, capsys):
    in_the_way = tmp_path / "file"
    in_the_way.write_text("keep\n")
    for out in (in_the_way, in_the_way / "sub"):
        argv = [command, "config/scenarios/paper.toml", "--out", str(out), "--no-progress"]
        if command == "run":
            argv += ["--mode", "inprocess"]
        assert simbridge_main(argv) == 2
    assert in_the_way.read_text() == "keep\n"
    err = capsys.readouterr().err
    assert "is not a folder" in err and "cannot make the folder" in err


def test_a_run_folder_name_must_be_utf8(tmp_path):
    with pytest.raises(ConfigError, match="not valid UTF-8"):
        make_run_folder(Path(str(tmp_path) + "/x\udcff"))
    assert make_run_folder(tmp_path / "a" / "b").is_dir()


def _blf(path: Path, n: int = 200) -> Path:
    with can.BLFWriter(str(path)) as w:
        for i in range(n):
            w.on_message_received(can.Message(timestamp=1.0 + i * 0.01, arbitration_id=0x100 + i % 4,
                                              data=bytes([i % 256] * 8), is_extended_id=False))
    return path


def test_a_blf_that_is_not_one_is_a_value_error(tmp_path):
    for name, data in (("garbage.blf", b"\x00garbage" * 50), ("short.blf", b"LOGG")):
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(ValueError, match="not a readable CAN log"):
            list(LogFrames(p))


def test_a_blf_with_a_broken_block_is_counted_and_keeps_the_frames_before(tmp_path):
    good = _blf(tmp_path / "good.blf")
    assert len(list(LogFrames(good))) == 200
    data = bytearray(good.read_bytes())
    data[-40:] = b"\xff" * 40  # the end of the last compressed block
    broken = tmp_path / "broken.blf"
    broken.write_bytes(bytes(data))
    frames = LogFrames(broken)
    got = list(frames)
    assert frames.bad_lines == 1 and len(got) < 200


# python-can's text formats: the line of frame 0x105 broken in each (a data byte that is no hex
# number, an id that is none), as a damaged file or a hand edit leaves it
_TEXT_LOGS = {".asc": (can.ASCWriter, " 105 ", "ZZ AA"), ".trc": (can.TRCWriter, " 0105 ", "ZZ AA"),
              ".csv": (can.CSVWriter, ",0x105,", None)}


@pytest.mark.parametrize("suffix", sorted(_TEXT_LOGS))
def test_a_text_log_with_a_broken_line_keeps_the_frames_before_and_after_it(tmp_path, suffix):
    writer, marker, new_data = _TEXT_LOGS[suffix]
    path = tmp_path / f"drive{suffix}"
    w = writer(str(path))
    for i in range(10):
        w.on_message_received(can.Message(timestamp=100.0 + 0.5 * i, arbitration_id=0x100 + i,
                                          data=bytes([i, 0xAA]), is_extended_id=False))
    w.stop()
    lines = path.read_text().splitlines(True)
    k = next(n for n, line in enumerate(lines) if marker in line)
    lines[k] = (lines[k].replace("05 AA", new_data) if new_data else lines[k].replace("0x105", "0x1G5"))
    path.write_text("".join(lines))
    frames = LogFrames(path)
    got = list(frames)
    assert frames.bad_lines == 1
    want = [i for i in range(10) if i != 5]
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x100 + i, bytes([i, 0xAA])) for i in want]
    # the header was given again: the frames after the bad line keep the file's time base
    assert [round(m.timestamp - got[0].timestamp, 6) for m in got] == [0.5 * i for i in want]


def test_a_text_log_that_breaks_on_every_line_ends(tmp_path):
    path = tmp_path / "noise.csv"
    path.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n" + "x,y\n" * 50)
    frames = LogFrames(path)
    assert list(frames) == [] and frames.bad_lines == 50


def _replay(tmp_path: Path, log_path: Path, events: Path) -> int:
    return obu_main(["replay", str(log_path), "--events", str(events), "--station-id", str(STATION_ID),
                     "--set", 'ivc.wire="jf1"'])


def test_a_refused_replay_leaves_the_events_file_as_it_was(tmp_path, capsys):
    events = tmp_path / "events.jsonl"
    events.write_text("recorded before\n")
    garbage = tmp_path / "garbage.blf"
    garbage.write_bytes(b"\x00garbage" * 50)
    for bad_log in (tmp_path / "missing.log", garbage):
        assert _replay(tmp_path, bad_log, events) == 2
        assert events.read_text() == "recorded before\n"
    assert not (tmp_path / "events.jsonl.partial").exists()  # nothing was written: nothing left over
    assert _replay(tmp_path, PROFILE_LOG, events) == 0  # a whole replay replaces it
    assert events.read_text() == EVENTS_PATH.read_text()  # the recorded events of that log
    assert _replay(tmp_path, PROFILE_LOG, tmp_path) == 2  # a folder as --events
    assert "is a folder" in capsys.readouterr().err


def _replay_that(monkeypatch, then) -> None:
    """``obu replay`` whose replay writes one event line, then ``then(events)``."""
    from obu.io import replay

    real = real_replay_log

    def fake(*_a, events, **_k):
        events.write("one line\n")
        then(events)
        return real(PROFILE_LOG, load_obu_config(None, ['ivc.wire="jf1"']), station_id=STATION_ID,
                    events=io.StringIO())

    monkeypatch.setattr(replay, "replay_log", fake)


def test_a_replay_stopped_by_ctrl_c_or_a_full_disk_leaves_the_events_file_as_it_was(tmp_path, capsys,
                                                                                    monkeypatch):
    events, partial = tmp_path / "events.jsonl", tmp_path / "events.jsonl.partial"
    events.write_text("recorded before\n")

    def ctrl_c(_events) -> None:
        raise KeyboardInterrupt

    _replay_that(monkeypatch, ctrl_c)
    assert _replay(tmp_path, PROFILE_LOG, events) == 130
    assert "interrupted" in capsys.readouterr().err
    assert events.read_text() == "recorded before\n" and partial.read_text() == "one line\n"

    def disk_full(out) -> None:  # what is still buffered fails at the close
        os.dup2(os.open("/dev/full", os.O_WRONLY), out.fileno())

    _replay_that(monkeypatch, disk_full)
    assert _replay(tmp_path, PROFILE_LOG, events) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert events.read_text() == "recorded before\n"


def test_replay_inputs_that_are_folders_are_clear_errors(tmp_path, capsys):
    for flag in ("--ivc", "--credentials"):
        assert obu_main(["replay", str(PROFILE_LOG), flag, str(tmp_path)]) == 2
    assert "Is a directory" in capsys.readouterr().err


def test_an_obu_config_error_names_its_file(tmp_path):
    p = tmp_path / "obu.toml"
    p.write_text((ROOT / "config" / "obu.toml").read_text().replace("capacity", "kapacity", 1))
    with pytest.raises(ConfigError, match=f"^{p}: "):
        load_obu_config(p)
    with pytest.raises(ConfigError, match="window_s"):
        load_obu_config(None, ["predictor.window_s=0"])


@pytest.mark.parametrize("endpoint", ["garbage", "tcp/127.0.0.1:abc", "tcp/127.0.0.1:", "tcp/127.0.0.1:0"])
def test_a_router_refuses_a_malformed_listen_endpoint(endpoint):
    with pytest.raises(RadioError, match="refused"):
        Router(listen=[endpoint])


def test_tls_into_a_file_is_a_clear_error(tmp_path, capsys):
    in_the_way = tmp_path / "file"
    in_the_way.write_text("")
    assert obu_main(["tls", "--dir", str(in_the_way), "--name", "r1"]) == 2
    assert "cannot write the certificates" in capsys.readouterr().err


def test_an_inflow_error_names_its_key(tmp_path, capsys):
    argv = ["run", "config/scenarios/paper.toml", "--out", str(tmp_path / "r"), "--mode", "inprocess",
            "--no-progress", "--set", "traffic.inflow_veh_h_lane=-100"]
    assert simbridge_main(argv) == 2
    assert "inflow_veh_h_lane = -100" in capsys.readouterr().err


def test_a_log_line_with_an_id_wider_than_candump_writes_is_counted(tmp_path):
    lines = PROFILE_LOG.read_text().splitlines()
    p = tmp_path / "wide.log"
    wide, extended = "(1.0) vcan0 FFFFFFFFFFFF#00", "(1.0) vcan0 1FFFFFFF#00"
    p.write_text("\n".join([lines[0], wide, extended, *lines[1:3]]) + "\n")
    frames = LogFrames(p)
    got = list(frames)
    assert frames.bad_lines == 1 and len(got) == 4  # a 29-bit id is a frame, a 48-bit one none
    assert got[1].arbitration_id == 0x1FFFFFFF and got[1].is_extended_id
