"""``VehicleInputDecoder.feed_frame`` (a frame object, as a lockstep station reads it) gives what
``feed`` of the frame's fields gives: the same samples and the same counts, on good steps and on
random frames of every kind (extended, remote, error, wrong length, bad CRC)."""

from __future__ import annotations

import random

import can

from obu.io.canio import Frame
from obu.wire.canframes import VehicleFrameEncoder, VehicleInputDecoder, load_dbc

DB = load_dbc()


def _frames(seed: int) -> list[can.Message | Frame]:
    rng = random.Random(seed)
    enc = VehicleFrameEncoder(DB)
    out: list[can.Message | Frame] = []
    for k in range(200):
        for arb, data in enc.encode_step(0.1 * (k + 1), 30.0, 1000.0 + 3.0 * k, k // 100):
            r = rng.random()
            if r < 0.05:
                data = bytes([data[0] ^ 1]) + data[1:]
            elif r < 0.08:
                data = data[:-1]
            if rng.random() < 0.5:
                out.append(Frame(arb, data, False))
            else:
                odd = [rng.random() < 0.03 for _ in range(3)]
                out.append(can.Message(arbitration_id=arb, data=data, is_extended_id=odd[0],
                                       is_remote_frame=odd[1], is_error_frame=odd[2]))
    return out


def test_feed_frame_equals_feed_of_the_fields():
    for seed in range(3):
        a, b = VehicleInputDecoder(DB), VehicleInputDecoder(DB)
        for m in _frames(seed):
            got = a.feed_frame(m)
            want = b.feed(m.arbitration_id, m.data, m.is_extended_id, is_remote=m.is_remote_frame,
                          is_error=m.is_error_frame)
            assert got == want
        assert a.rejected == b.rejected and a.accepted == b.accepted and a.ignored == b.ignored
        assert a.samples == b.samples > 100 and sum(a.rejected.values()) > 10
