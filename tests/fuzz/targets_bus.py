"""The fuzz ring's bus and control decoders (the table of tests/fuzz/targets.py goes on here): CAN
frames in and out, udp_multicast datagrams, candump logs, the co-simulation control protocol, IVC
keys and cycle tags, pcap captures.
"""

from __future__ import annotations

import contextlib
import functools
import io
import itertools
from collections.abc import Callable, Sequence
from typing import Any

from obu.core.config import ConfigError, ObuConfig
from tests.fuzz.target import REPO, _denm_broadcast_seeds, _read_file, _text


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


def _log_decoder(name: str) -> Callable[[bytes], Any]:
    """What ``obu replay`` does with a log file named ``name``: its frames, into the vehicle decoder."""
    def decode(data: bytes) -> Any:
        import logging

        from obu.io.canlog import LogFrames

        logging.getLogger("obu.io.canlog").setLevel(logging.ERROR)  # a warning per bad line otherwise
        frames = LogFrames(_read_file(data, name))
        dec = _datagram_decoder()
        msgs = list(frames)
        for m in msgs:
            dec.feed(m.arbitration_id, m.data, m.is_extended_id, is_remote=m.is_remote_frame,
                     is_error=m.is_error_frame)
        return msgs, frames.bad_lines
    return decode


_candump_decode = _log_decoder("replay.log")
_asc_decode = _log_decoder("replay.asc")


def _asc_seeds() -> list[bytes]:
    import can

    path = _read_file(b"", "seed.asc")
    w = can.ASCWriter(str(path))
    for i in range(6):
        w.on_message_received(can.Message(timestamp=10.0 + 0.25 * i, arbitration_id=0x101 + i % 4,
                                          data=bytes([i, 0x5A] * 4), is_extended_id=i == 3))
    w.stop()
    return [path.read_bytes()]


_blf_decode = _log_decoder("replay.blf")


def _blf_seeds() -> list[bytes]:
    """Two small logs: containers of whole frames, and frames across containers' edges."""
    import can

    out = []
    for size in (480, 100):
        path = _read_file(b"", f"seed{size}.blf")
        with can.BLFWriter(str(path), max_container_size=size) as w:
            for i in range(24):
                w.on_message_received(can.Message(timestamp=5.0 + 0.25 * i, arbitration_id=0x101 + i % 4,
                                                  data=bytes([i, 0x5A] * 4), is_extended_id=i == 3))
        out.append(path.read_bytes())
    return out


def _blf_check(data: bytes, result: Any) -> None:
    """Where nothing was counted bad, the frames are what python-can's own reader gives for the file
    (an independent reading), if that reader ends by itself (it loops on some broken bytes)."""
    import itertools
    import logging

    import can

    msgs, bad = result
    assert isinstance(bad, int) and bad >= 0
    assert all(isinstance(m.arbitration_id, int) and isinstance(m.data, bytes | bytearray) for m in msgs)
    if bad:
        return
    logging.getLogger("can.io.blf").setLevel(logging.ERROR)
    theirs, ended = [], True
    try:
        for m in itertools.islice(can.BLFReader(str(_read_file(data, "check.blf"))), len(msgs) + 1):
            theirs.append(m)
    except Exception:  # python-can's reader stops where ours counted nothing: what it gave before
        ended = False
    def fields(frames: list) -> list[tuple]:
        return [(m.timestamp, m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame,
                 m.is_fd, m.dlc, bytes(m.data), m.channel) for m in frames]
    assert fields(msgs if ended else msgs[:len(theirs)]) == fields(theirs)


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


_SEAL_KEY = bytes(range(32))


def _sealed_seeds() -> list[bytes]:
    from obu.cosim.control_seal import HostSeal, member_key

    host = HostSeal(member_key(_SEAL_KEY, "host", "h1"), "run1", "h1", bytes(8))  # h1's own key
    return [host.up(body) for body in _cosim_seeds()]


def _sealed_decode(data: bytes) -> Any:
    """simbridge's end of the control channel: open, decode, take (simbridge/cosim/control.py)."""
    from obu.cosim import protocol as cp
    from obu.cosim.control_seal import BridgeSeal

    seal = BridgeSeal(_SEAL_KEY, "run1")
    seal.take("h1", bytes(8), 0, hello=True)  # the seeds' process said Hello
    nonce, seq, body = seal.open("h1", data)
    msg = cp.decode(body)
    seal.take("h1", nonce, seq, hello=isinstance(msg, cp.Hello))
    return msg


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
