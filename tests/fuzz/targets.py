"""The fuzz ring's table: every decoder of outside bytes or text, its typed errors, its valid seeds
(made with the project's own encoders) and what an accepted input must satisfy.

One more decoder is one more ``Target`` in ``TARGETS``: ``decode(data)`` takes the fuzzer's bytes
(text decoders read them as UTF-8, bad sequences replaced), ``errors`` are the only exceptions it
may raise, ``check(data, result)`` asserts that an accepted input re-encodes consistently (where
the format allows), ``seeds()`` gives valid inputs to mutate, ``tokens`` are dictionary entries
the mutator may insert. Used by tests/unit/test_fuzz.py (10,000 inputs per decoder) and
bench/fuzz.py (100,000 and more, atheris when installed).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError, ObuConfig, apply_overrides
from obu.core.model import FrontType, JamFrontMessage

REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Target:
    name: str
    decode: Callable[[bytes], Any]
    errors: tuple[type[BaseException], ...]
    seeds: Callable[[], Sequence[bytes]]
    check: Callable[[bytes, Any], None] | None = None
    tokens: tuple[bytes, ...] = ()
    max_len: int = 4096


def _text(data: bytes) -> str:
    return data.decode("utf-8", "replace")


# ---------------------------------------------------------------------- jf1
_MSGS = (JamFrontMessage(7, 1, FrontType.UPSTREAM, 0, 1234.5, 10.25),
         JamFrontMessage(8, 2**32 - 1, FrontType.DOWNSTREAM, 1, -3.0, 0.0),
         JamFrontMessage(2**32 - 1, 0, FrontType.DUMMY,
                         0, 1e9, 1e10))


def _jf1_seeds() -> list[bytes]:
    from obu.wire.packet import Packet, encode_packet

    return [encode_packet(Packet(1, sid, cw, x, t, _MSGS[:n]))
            for n, (sid, cw, x, t) in enumerate([(3, 0, 100.0, 5.0), (9, 1, -1e9, 0.0),
                                                  (2**32 - 1, 0, 4999.5, 600.5), (0, 1, 1e9, 1e10)])]


def _jf1_decode(data: bytes) -> Any:
    from obu.wire.packet import decode_packet_view

    return decode_packet_view(data)


def _jf1_check(data: bytes, view: Any) -> None:
    from obu.wire.packet import decode_packet, encode_packet

    p = view.to_packet()
    assert encode_packet(p) == data
    assert decode_packet(data) == p


# ---------------------------------------------------------------------- denm (GN broadcast of DENM frames)
@functools.cache
def _denm_wire() -> Any:
    from obu.wire.ivc import wire_of

    return wire_of(dataclasses.replace(ObuConfig(), wire="denm"))


@functools.cache
def _denm_frames() -> tuple[bytes, ...]:
    from obu.wire.ivc import OwnState

    w = _denm_wire()
    out = []
    for i, m in enumerate(_MSGS[:2]):
        msg = dataclasses.replace(m, x_m=1000.0 + 700.0 * i, seq=i + 3, t_s=20.0 + i)
        history = [(15_000, 800.0 + 700 * i, m.carriageway), (18_000, 900.0 + 700 * i, m.carriageway)]
        frame, _ = w.own_record(40 + i, msg, OwnState(msg.t_s, msg.x_m, 25.0, m.carriageway), history)
        out.append(frame)
    return tuple(out)


def _denm_broadcast_seeds() -> list[bytes]:
    from obu.wire import broadcast as bc
    from obu.wire import geonet as gn
    from obu.wire.ivc import OwnState

    w = _denm_wire()
    frames = _denm_frames()
    state = OwnState(30.0, 1500.0, 27.5, 0)
    seeds = [w.broadcast(5, state, w.block(frames[:n]), n) for n in range(len(frames) + 1)]
    summary = bc.encode_summary(bc.summary_of(list(frames), True))
    sender = gn.encode_frame(gn.sender_frame(w._lpv(6, OwnState(31.0, 2500.0, 0.0, 1)), summary))
    seeds.append(bc.join_frames([sender, *frames]))
    return seeds


def _denm_decode(data: bytes) -> Any:
    return _denm_wire().decode(data)


def _denm_check(data: bytes, view: Any) -> None:
    from obu.wire import broadcast as bc
    from obu.wire import geonet as gn

    frames = bc.split_frames(data)
    assert len(view) + view.unsupported == len(frames) - 1
    assert view.sender_id == gn.decode_frame(frames[0]).source.station_id
    for i in range(len(view)):
        assert view.record(i) in frames[1:]
        assert _denm_wire().frame_info(view.record(i)).message == view.message(i)


# ---------------------------------------------------------------------- broadcast container, GN, DENM
def _split_frames(data: bytes) -> Any:
    from obu.wire.broadcast import split_frames

    return split_frames(data)


def _split_check(data: bytes, frames: Any) -> None:
    from obu.wire.broadcast import join_frames

    assert join_frames(list(frames)) == data


def _summary_seeds() -> list[bytes]:
    from obu.wire import broadcast as bc

    frames = list(_denm_frames())
    return [bc.encode_summary(bc.summary_of(frames[:n], d)) for n in (0, 2) for d in (False, True)]


def _summary_decode(data: bytes) -> Any:
    from obu.wire.broadcast import decode_summary

    return decode_summary(data)


def _summary_check(data: bytes, s: Any) -> None:
    from obu.wire.broadcast import encode_summary

    assert encode_summary(s) == data


def _gn_seeds() -> list[bytes]:
    from obu.wire import broadcast as bc
    from obu.wire import geonet as gn

    frames = []
    for b in _denm_broadcast_seeds():
        frames += bc.split_frames(b)
    from tests.fuzz.targets_security import _secured_seeds

    frames.append(gn.encode_frame(gn.SecuredFrame(_secured_seeds()[0], 20, 3)))
    return sorted(set(frames))


def _gn_decode(data: bytes) -> Any:
    from obu.wire.geonet import decode_frame

    return decode_frame(data)


def _gn_check(data: bytes, frame: Any) -> None:
    from obu.wire.geonet import encode_frame

    assert encode_frame(frame) == data


def _denm_seeds() -> list[bytes]:
    from obu.wire import geonet as gn

    return [gn.decode_frame(f).payload for f in _denm_frames()]


def _denm_msg_decode(data: bytes) -> Any:
    from obu.wire.denm import decode_denm

    return decode_denm(data)


def _denm_msg_check(data: bytes, d: Any) -> None:
    from obu.wire.denm import decode_denm, encode_denm

    assert decode_denm(encode_denm(d)) == d


# ---------------------------------------------------------------------- CAN frames, udp_multicast datagrams
def _can_ids() -> list[int]:
    from obu.wire import canframes as cf
    from obu.wire.can_e2e import message_of

    db = _dbc()
    names = (cf.VEHICLE_SPEED, cf.ROAD_POSITION, cf.GNSS_LAT_HEADING, cf.GNSS_LON_SPEED, cf.GNSS_TIME,
             cf.JAM_WARNING, cf.OBU_STATUS)
    return [message_of(db, n).frame_id for n in names] + [0x7FF, 0]


@functools.cache
def _dbc() -> Any:
    from obu.wire.can_e2e import load_dbc

    return load_dbc()


def frames_of(data: bytes) -> list[tuple[int, bytes, bool, bool, bool]]:
    """The fuzzer's bytes as CAN frames: records of (id selector, flags, length, data)."""
    ids = _CAN_IDS()
    out, i = [], 0
    while i + 3 <= len(data):
        sel, flags, n = data[i], data[i + 1], data[i + 2] % 10
        ident = ids[sel] if sel < len(ids) else (sel << 3 | flags >> 5)
        out.append((ident, data[i + 3:i + 3 + n], bool(flags & 1), bool(flags & 2), bool(flags & 4)))
        i += 3 + n
    return out


_CAN_IDS = functools.cache(_can_ids)


def _records(frames: Sequence[tuple[int, bytes]]) -> bytes:
    ids = _CAN_IDS()
    return b"".join(bytes([ids.index(fid), 0, len(d)]) + d for fid, d in frames)


def _can_in_seeds() -> list[bytes]:
    from obu.wire.canframes import VehicleFrameEncoder

    seeds = []
    for road_position in (False, True):
        enc = VehicleFrameEncoder(_dbc(), road_position=road_position)
        frames = []
        for k in range(6):
            frames += enc.encode_step(10.0 + 0.5 * k, 30.0 - 3 * k, 1000.0 + 15 * k, k % 2, fix_valid=k != 3)
        seeds.append(_records(frames))
    return seeds


@functools.cache
def _matcher() -> Any:
    from obu.core.geo import MapMatcher, geometry_of

    return MapMatcher(geometry_of(ObuConfig()))


@functools.cache
def _can_in_decoder() -> Any:
    from obu.wire.canframes import VehicleInputDecoder

    return VehicleInputDecoder(_dbc(), matcher=_matcher())


def _can_in_decode(data: bytes) -> Any:
    # one long-lived decoder, as on a bus (counters and staleness carry over from input to input)
    dec = _can_in_decoder()
    before = (dec.accepted, dec.rejected_total, dec.fixes_refused, dec.ignored, dec.samples)
    frames = frames_of(data)
    samples = [s for fid, d, ext, rtr, err in frames
               if (s := dec.feed(fid, d, ext, is_remote=rtr, is_error=err)) is not None]
    after = (dec.accepted, dec.rejected_total, dec.fixes_refused, dec.ignored, dec.samples)
    return [b - a for a, b in zip(before, after, strict=True)], frames, samples


def _can_in_check(_data: bytes, result: Any) -> None:
    (accepted, rejected, refused, ignored, n_samples), frames, samples = result
    assert accepted + rejected - refused + ignored == len(frames)
    assert len(samples) == n_samples
    assert all(b.t_s > a.t_s for a, b in itertools.pairwise(samples))


def _can_out_seeds() -> list[bytes]:
    from obu.wire.canframes import ObuOutputEncoder

    enc = ObuOutputEncoder(_dbc())
    frames = [enc.jam_warning(1, 2, 30, 1500.0, 60.0, 20.0, 35.0), enc.jam_warning(2, 1, 7),
              enc.obu_status(speed_stale=False, position_stale=True, time_stale=False, input_errors=True,
                             stored_messages=12, rejected_frames=3),
              enc.jam_warning(3, 0, 63, 1e9, float("inf"), -50.0, None)]
    return [_records(frames), _records(frames[::-1])]


@functools.cache
def _can_out_decoder() -> Any:
    from obu.wire.canframes import ObuOutputDecoder

    return ObuOutputDecoder(_dbc())


def _can_out_decode(data: bytes) -> Any:
    checker = _can_out_decoder()._checker
    before = (checker.accepted, sum(checker.rejected.values()), checker.ignored)
    frames = frames_of(data)
    out = [_can_out_decoder().feed(fid, d, ext) for fid, d, ext, _, _ in frames]
    after = (checker.accepted, sum(checker.rejected.values()), checker.ignored)
    return [b - a for a, b in zip(before, after, strict=True)], frames, out


def _can_out_check(_data: bytes, result: Any) -> None:
    (accepted, rejected, ignored), frames, out = result
    assert accepted + rejected + ignored == len(frames)
    assert sum(o is not None for o in out) == accepted


def _datagram_seeds() -> list[bytes]:
    import can
    from can.interfaces.udp_multicast.utils import pack_message

    out = []
    for rec in _can_in_seeds()[:1]:
        for fid, d, *_ in frames_of(rec)[:5]:
            out.append(pack_message(can.Message(timestamp=12.5, arbitration_id=fid, data=d,
                                                is_extended_id=False)))
    out.append(pack_message(can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, is_remote_frame=True)))
    out.append(pack_message(can.Message(arbitration_id=0x123, data=bytes(64), is_fd=True,
                                        bitrate_switch=True)))
    return out


@functools.cache
def _datagram_decoder() -> Any:
    from obu.wire.canframes import VehicleInputDecoder

    return VehicleInputDecoder(_dbc(), matcher=_matcher())


def _datagram_decode(data: bytes) -> Any:
    from obu.io.canio import frame_of_datagram

    msg = frame_of_datagram(data)
    # what the node does with it (obu/io/node.py handle_frame): the input decoder never raises
    _datagram_decoder().feed(msg.arbitration_id, msg.data, msg.is_extended_id, is_remote=msg.is_remote_frame,
                             is_error=msg.is_error_frame)
    return msg


def _datagram_check(_data: bytes, msg: Any) -> None:
    from can.interfaces.udp_multicast.utils import pack_message

    from obu.io.canio import frame_of_datagram

    assert frame_of_datagram(pack_message(msg)).equals(msg, timestamp_delta=None)


def _candump_seeds() -> list[bytes]:
    lines = (REPO / "tests" / "data" / "jam_profile.log").read_bytes().splitlines(keepends=True)
    return [b"".join(lines[:8]), b"".join(lines[400:405])]


def _candump_decode(data: bytes) -> Any:
    import logging

    from obu.io.canio import LogFrames

    logging.getLogger("obu.io.canio").setLevel(logging.ERROR)  # a warning per bad line otherwise
    frames = LogFrames(_read_file(data, "replay.log"))
    dec = _datagram_decoder()  # what obu replay does with them: the vehicle input decoder
    msgs = list(frames)
    for m in msgs:
        dec.feed(m.arbitration_id, m.data, m.is_extended_id, is_remote=m.is_remote_frame,
                 is_error=m.is_error_frame)
    return msgs, frames.bad_lines


def _candump_check(data: bytes, result: Any) -> None:
    msgs, bad = result
    assert bad <= len(data.splitlines())  # (str.splitlines splits at more characters than a file)
    # python-can's reader does not check frames (a line may give 72 data bytes): the vehicle
    # decoder counts such a frame as a length rejection, so only the types are asserted here
    assert all(isinstance(m.arbitration_id, int) and isinstance(m.data, bytes | bytearray) for m in msgs)


# ---------------------------------------------------------------------- co-simulation control, keys
def _cosim_seeds() -> list[bytes]:
    from obu.cosim import protocol as cp
    from obu.io.configfile import default_obu_tree

    msgs = [cp.Hello("h1", 4242, 100), cp.Ready("h1", 7, True, ""), cp.Release(7, 1750),
            cp.Released("h1", 7, 1750),
            cp.Assign(7, "udp_multicast", "239.0.0.1", 43000, "", 0, "/tmp/ev.jsonl", default_obu_tree(), 5,
                      1234.5),
            cp.StepAck("h1", 500, ((7, "ivc/road/0/4/7"), (8, ""))),
            cp.CycleClose(1000, ((7, "ivc/road/1/-2/7"),)),
            cp.CloseAck("h2", 1000, ((7, 8),), 1), cp.Shutdown("done"), cp.Bye("h1", "shutdown")]
    return [m.encode() for m in msgs]


def _cosim_decode(data: bytes) -> Any:
    from obu.cosim import protocol as cp

    msg = cp.decode(data)
    if isinstance(msg, cp.CycleClose):  # what a host does with it at once (obu/cosim/host.py)
        cp.expected_senders(msg, "road", frozenset(range(-5, 5)), 7)
    if isinstance(msg, cp.Assign):  # the host validates the config tree (obu/cosim/station.py)
        with contextlib.suppress(ConfigError):
            ObuConfig.from_tree(msg.obu_tree, base_dir=REPO / "config")
    return msg


def _cosim_check(_data: bytes, msg: Any) -> None:
    from obu.cosim import protocol as cp

    again = cp.decode(msg.encode())
    assert type(again) is type(msg) and again.encode() == msg.encode()


def _ivc_key_decode(data: bytes) -> Any:
    from obu.wire.keyspace import parse_ivc_key

    return parse_ivc_key(_text(data))


def _ivc_key_check(data: bytes, k: Any) -> None:
    from obu.wire.keyspace import ivc_key

    assert ivc_key(k.road, k.carriageway, k.cell, k.station) == _text(data)


def _cycle_tag_decode(data: bytes) -> Any:
    from obu.wire.keyspace import parse_cycle_tag

    return parse_cycle_tag(data)


def _cycle_tag_check(data: bytes, t: Any) -> None:
    from obu.wire.keyspace import cycle_tag

    assert t is None or cycle_tag(t) == data


# ---------------------------------------------------------------------- pcap captures
def _pcap_seeds() -> list[bytes]:
    from obu.io.pcap import PcapWriter

    out = []
    for epoch in (0, 1_797_408_000_000_000):
        buf = io.BytesIO()
        w = PcapWriter(buf, epoch)
        for k, b in enumerate(_denm_broadcast_seeds()[:3]):
            w.write_broadcast(0.5 * k, 5 + k, b)
        out.append(buf.getvalue())
    return out


def _pcap_decode(data: bytes) -> Any:
    from obu.io.pcap import read_frames

    return list(read_frames(io.BytesIO(data)))


def _pcap_check(_data: bytes, frames: Any) -> None:
    from obu.io.pcap import PcapWriter, read_frames

    ours = [f for f in frames if f.station_id is not None and f.frame]
    buf = io.BytesIO()
    w = PcapWriter(buf, 0)
    for f in ours:
        w.write_frame(f.t_s, f.station_id, f.frame)
    back = list(read_frames(io.BytesIO(buf.getvalue())))
    assert [(f.time_us, f.station_id, f.frame) for f in back] == [(f.time_us, f.station_id, f.frame)
                                                                 for f in ours]


# ---------------------------------------------------------------------- configuration files and overrides
@functools.cache
def _scratch() -> Path:
    import atexit
    import shutil
    import tempfile

    shm = Path("/dev/shm")  # a file per input: in memory where there is one
    path = Path(tempfile.mkdtemp(prefix="fuzz-config-", dir=shm if shm.is_dir() else None))
    atexit.register(shutil.rmtree, path, True)
    return path


def _read_file(data: bytes, name: str) -> Any:
    p = _scratch() / name
    p.write_bytes(data)
    return p


def _toml_lines(path: Path) -> bytes:
    """A TOML file without its comment and blank lines (less to parse per input, the same tables)."""
    lines = path.read_bytes().splitlines()
    return b"\n".join(x for x in lines if x.strip() and not x.lstrip().startswith(b"#")) + b"\n"


def _obu_toml_seeds() -> list[bytes]:
    return [_toml_lines(REPO / "config" / "obu.toml")]


def _obu_toml_decode(data: bytes) -> Any:
    from obu.io.configfile import load_obu_config

    return load_obu_config(_read_file(data, "obu.toml"))


def _config_check(_data: bytes, config: ObuConfig) -> None:
    """An accepted start_utc is one the time base takes (the road is built at start: a polyline
    with coinciding points is refused there, by a GeoError, not by the config's validation)."""
    from obu.wire.timebase import TimeBase

    TimeBase.from_utc(config.start_utc)


def _overrides_seeds() -> list[bytes]:
    return [b"ivc.cycle_s=0.5\nivc.wire=jf1", b"map.polyline_deg=[[48.1, 11.5], [48.2, 11.6]]\ncan.dbc=x.dbc",
            b"detector.dummy_at_x_m = 2500\npredictor.method=tracking\nivc.relay=false",
            b"time.start_utc=\"2026-12-16T08:00:00.25Z\"\ncan.heading_message=\"\""]


_OVERRIDE_TOKENS = (b"ivc.", b"map.", b"can.", b"detector.", b"time.", b"predictor.", b"=", b".", b"\n",
                    b"start_utc=", b"\"2026-02-29T24:00:00.0001Z\"", b"1999-", b"-13-",
                    b"1e400", b"-0.0", b"nan", b"inf", b"9" * 400, b"[", b"]", b"{", b"}", b'"', b"'", b",",
                    b"true", b"1979-05-27T07:32:00Z", b"capacity", b"origin_deg", b"polyline_deg", b"range_m",
                    b"0x7fffffffffffffff", b"\x00", b"\xff", b"\xef\xbf\xbd", "\u0663".encode())


@functools.cache
def _obu_tree() -> dict[str, Any]:
    from obu.io.configfile import default_obu_tree

    return default_obu_tree()


def _overrides_decode(data: bytes) -> Any:
    tree = apply_overrides(_obu_tree(), _text(data).split("\n"))
    return ObuConfig.from_tree(tree, base_dir=REPO / "config")


def _scenario_seeds() -> list[bytes]:
    return [_toml_lines(REPO / "config" / "scenarios" / n) for n in ("paper.toml", "propagation.toml")]


def _scenario_decode(data: bytes) -> Any:
    from simbridge.scenario import load_scenario

    return load_scenario(_read_file(data, "scenario.toml"))


def _scenario_set_seeds() -> list[bytes]:
    return [b"obu.ivc.cycle_s=0.5\ntraffic.dt_s=0.25",
            b"road.geometry=points\nroad.points_deg=[[48.1, 11.5], [48.1, 11.51], [48.11, 11.52]]\n"
            b"road.length_m=1500\nblockage.x_m=1200",
            b"equipment.alpha=1.0\nrun.seed=99\nblockage.lanes=[0]"]


@functools.cache
def _paper_tree() -> dict[str, Any]:
    from obu.io.configfile import read_toml

    return read_toml(REPO / "config" / "scenarios" / "paper.toml")


def _scenario_set_decode(data: bytes) -> Any:
    # what load_scenario(paper.toml, overrides) does after reading the file
    from simbridge.scenario import scenario_from_tree

    return scenario_from_tree(apply_overrides(_paper_tree(), _text(data).split("\n")), "paper.toml")


_TOML_TOKENS = (*_OVERRIDE_TOKENS, b"[ivc]\n", b"[map]\n", b"[obu.ivc]\n", b"[road]\n", b"[traffic]\n",
                b"geometry = \"points\"\n", b"backend = \"sumo\"\n", b"points_deg = [[0, 0], [0, 0.01]]\n",
                b"radius_m = 1e-300\n", b"= 1e308\n", b"[[x]]\n", b"\"\"\"", b"\\u0000")
_SCENARIO_TOKENS = (*_TOML_TOKENS, b"obu.", b"road.", b"traffic.", b"run.", b"blockage.", b"equipment.",
                    b"record.", b"drivers.", b"mobil.", b"sumo.", b"cosim.", b"length_m", b"lanes", b"dt_s",
                    b"duration_s")


# ---------------------------------------------------------------------- the table
def _errors() -> dict[str, tuple[type[BaseException], ...]]:
    import can

    from obu.wire.broadcast import BroadcastError
    from obu.wire.denm import DenmError
    from obu.wire.geonet import GeoNetError
    from obu.wire.ivc_base import BroadcastDecodeError
    from obu.wire.keyspace import ProtocolError
    from obu.wire.packet import PacketError
    from obu.wire.secprofile import SecuredError

    return {"packet": (PacketError,), "denm_broadcast": (BroadcastDecodeError,),
            "broadcast": (BroadcastError,),
            "geonet": (GeoNetError,), "denm": (DenmError,), "secured": (SecuredError,),
            "protocol": (ProtocolError,), "config": (ConfigError,), "can": (can.CanOperationError,),
            "pcap": (__import__("obu.io.pcap", fromlist=["PcapError"]).PcapError,)}


def targets() -> list[Target]:
    from tests.fuzz.targets_security import security_targets

    e = _errors()
    return [
        Target("jf1_packet", _jf1_decode, e["packet"], _jf1_seeds, _jf1_check),
        Target("denm_broadcast", _denm_decode, e["denm_broadcast"], _denm_broadcast_seeds, _denm_check),
        Target("gn_broadcast_frames", _split_frames, e["broadcast"], _denm_broadcast_seeds, _split_check),
        Target("gn_sender_summary", _summary_decode, e["broadcast"], _summary_seeds, _summary_check),
        Target("gn_frame", _gn_decode, e["geonet"], _gn_seeds, _gn_check),
        Target("denm_uper", _denm_msg_decode, e["denm"], _denm_seeds, _denm_msg_check),
        Target("can_vehicle_frames", _can_in_decode, (), _can_in_seeds, _can_in_check),
        Target("can_obu_frames", _can_out_decode, (), _can_out_seeds, _can_out_check),
        Target("can_udp_datagram", _datagram_decode, e["can"], _datagram_seeds, _datagram_check),
        Target("candump_log", _candump_decode, (), _candump_seeds, _candump_check,
               (b" (", b") vcan0 ", b"#", b"##", b"R", b"\n", b"0" * 20, b"1.5e400", b"FFFFFFFF")),
        Target("cosim_control", _cosim_decode, e["protocol"], _cosim_seeds, _cosim_check),
        Target("ivc_key", _ivc_key_decode, e["protocol"],
               lambda: [b"ivc/road/0/12/7", b"ivc/A1/1/-3/4294967295", b"ivc/r/0/0/0"], _ivc_key_check,
               (b"/", b"-", b"+", b"_", b" ", b"0", b"*", b"\xd9\xa3", b"99999999999999999999")),
        Target("cycle_tag", _cycle_tag_decode, (), lambda: [bytes(8), (1500).to_bytes(8, "little")],
               _cycle_tag_check),
        Target("pcap", _pcap_decode, e["pcap"], _pcap_seeds, _pcap_check, max_len=16_384),
        Target("obu_toml", _obu_toml_decode, e["config"], _obu_toml_seeds, _config_check, _TOML_TOKENS),
        Target("obu_overrides", _overrides_decode, e["config"], _overrides_seeds, _config_check,
               _OVERRIDE_TOKENS),
        Target("scenario_toml", _scenario_decode, e["config"], _scenario_seeds, None, _SCENARIO_TOKENS),
        Target("scenario_overrides", _scenario_set_decode, e["config"], _scenario_set_seeds, None,
               _SCENARIO_TOKENS),
        *security_targets(),
    ]
