"""The fuzz ring's wire decoders (the table of tests/fuzz/targets.py goes on here): jf1 packets,
GN broadcasts of DENM frames, the broadcast container and its sender summary, GN frames and DENM
UPER messages.
"""

from __future__ import annotations

from typing import Any

from tests.fuzz.target import _MSGS, _denm_broadcast_seeds, _denm_frames, _denm_wire
from tests.fuzz.targets_security import _secured_seeds


# ---------------------------------------------------------------------- jf1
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
