"""The OBU's output frames (JamWarning, ObuStatus) from ``ObuOutputEncoder``, whose frames of
values seen before at the same alive counter come from a memo: every frame, repeated or not, equals
an independent encoding (cantools' own encoder, the CRC-8 SAE J1850 over id and bytes 1..7 by the
bitwise definition, the counter +1 mod 16 per message, the saturation of the DBC ranges by hand)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.wire.canframes import ObuOutputEncoder, load_dbc

DB = load_dbc()
WARNING = DB.get_message_by_name("JamWarning")
STATUS = DB.get_message_by_name("ObuStatus")


def _crc_bitwise(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _frame(msg, values: dict, counter: int) -> tuple[int, bytes]:
    data = bytearray(msg.encode({**values, "Counter": counter, "CRC": 0}, strict=True))
    data[0] = _crc_bitwise(bytes((msg.frame_id & 0xFF, msg.frame_id >> 8)) + bytes(data[1:]))
    return msg.frame_id, bytes(data)


def _clip(v: float, lo: float, hi: float) -> float:
    return hi if math.isnan(v) else min(max(v, lo), hi)


def _warning_values(front, state, front_id, distance, time_s, speed, sd) -> dict:
    return {"FrontType": front, "State": state, "FrontId": front_id,
            "DistanceToFront": round(_clip(distance, -16384, 16383)), "TimeToFront": _clip(time_s, 0, 1023.5),
            "FrontSpeed": _clip(speed, -64, 63.5),
            "PositionSigma": 510 if sd is None or math.isnan(sd) else min(max(sd, 0.0), 508.0)}


_NUM = st.one_of(st.sampled_from([0.0, -0.0, 12.5, 1530.4, math.inf, -math.inf, math.nan, 1e9, -1e9]),
                 st.floats(-20000, 20000))
_WARNING = st.tuples(st.just("w"), st.sampled_from([1, 2]), st.sampled_from([0, 1, 2]), st.integers(0, 63),
                     _NUM, _NUM, _NUM, st.one_of(st.none(), _NUM))
_STATUS = st.tuples(st.just("s"), st.booleans(), st.booleans(), st.booleans(), st.booleans(),
                    st.sampled_from([0, 3, 65535, 70000]), st.sampled_from([0, 1, 2**20]))


@settings(max_examples=200, deadline=None)
@given(calls=st.lists(st.one_of(_WARNING, _STATUS), max_size=40), repeat=st.integers(1, 40))
def test_output_frames_repeated_or_not_equal_an_independent_encoding(calls, repeat):
    enc = ObuOutputEncoder(DB)
    counters = {"w": 0, "s": 0}
    for call in calls * repeat:  # the same values again, at other counters and at the same ones
        kind, *args = call
        if kind == "w":
            frame = enc.jam_warning(*args)
            ref = _frame(WARNING, _warning_values(*args), counters["w"])
        else:
            frame = enc.obu_status(speed_stale=args[0], position_stale=args[1], time_stale=args[2],
                                   input_errors=args[3], stored_messages=args[4], rejected_frames=args[5])
            ref = _frame(STATUS, {"SpeedStale": int(args[0]), "PositionStale": int(args[1]),
                                  "TimeStale": int(args[2]), "InputErrors": int(args[3]),
                                  "StoredMessages": min(args[4], 65535),
                                  "RejectedFrames": min(args[5], 65535)},
                         counters["s"])
        counters[kind] = (counters[kind] + 1) % 16
        assert frame == ref


def test_a_refused_frame_is_refused_every_time_and_takes_its_counter():
    """A state the frame cannot carry raises each time (an error is never remembered), and takes
    its alive counter value as the encoder always did (the counter is set before the range check):
    after one frame and three refused ones the next frames carry counters 4, 5, ..."""
    enc = ObuOutputEncoder(DB)
    none = _warning_values(1, 0, 0, 0.0, math.inf, 0.0, None)
    assert enc.jam_warning(1, 0, 0) == _frame(WARNING, none, 0)
    for _ in range(3):
        with pytest.raises(ValueError):
            enc.jam_warning(1, 3, 1)
    for i in range(40):
        assert enc.jam_warning(1, 0, 0) == _frame(WARNING, none, (4 + i) % 16)
