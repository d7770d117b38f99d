"""simbridge.vehframes.StepReader (in-process mode's CAN input): what an OBU's decoder makes of a
vehicle's steps equals the long way, the bytes of the codec's general encoder
(``VehicleFrameEncoder``) fed frame by frame (``VehicleInputDecoder.feed``): samples, refusals,
counters, also across encode errors, repeated times and fixes off the road; and the quantiser
equals cantools' decoding of cantools' encoding."""

from __future__ import annotations

import random

import cantools
import pytest

from obu.core.config import ObuConfig
from obu.core.geo import MapMatcher, geometry_of
from obu.wire.can_e2e import DEFAULT_DBC_PATH
from obu.wire.can_layout import CompiledLayout
from obu.wire.canframes import VehicleFrameEncoder, VehicleInputDecoder, load_dbc
from simbridge.vehframes import StepFramePlan, StepReader

DB = load_dbc()
GEOMETRY = geometry_of(ObuConfig())
NAN = float("nan")


def _decoder(**kw) -> VehicleInputDecoder:
    return VehicleInputDecoder(DB, matcher=MapMatcher(GEOMETRY), **kw)


def _states(seed: int, n: int) -> list[tuple[float, float, float, int]]:
    """Mostly a vehicle driving; now and then a value CAN refuses, a repeated or earlier time,
    a position off the road, a jump."""
    rng = random.Random(seed)
    out, t, x = [], 0.0, rng.uniform(0.0, 4000.0)
    for _ in range(n):
        t += 0.25
        v = rng.choice([rng.uniform(0.0, 40.0)] * 6 + [0.0, -0.0, -1e-12, 399.99 / 3.6])
        x += v * 0.25
        state = (t, v, x, 0)
        r = rng.random()
        if r < 0.03:
            state = (t, rng.choice([150.0, -5.0, NAN, float("inf")]), x, 0)  # refused by the sender
        elif r < 0.05:
            state = (t, v, x, 2)  # no such carriageway
        elif r < 0.07:
            state = (rng.choice([t - 0.25, t - 1.0, -1.0]), v, x, 0)  # time repeated, earlier, negative
        elif r < 0.09:
            state = (t, v, rng.choice([-500.0, 9000.0, rng.uniform(0.0, 5000.0)]), 1)  # off road, a jump
        out.append(state)
    return out


def _facts(dec: VehicleInputDecoder) -> tuple:
    return (dict(dec.rejected), dec.accepted, dec.ignored, dec.samples, dec.fixes_refused, dec.last_t_ms)


def _long_way(states, **kw) -> tuple[list, tuple]:
    enc, dec = VehicleFrameEncoder(DB, GEOMETRY), _decoder(**kw)
    out = []
    for state in states:
        try:
            frames = enc.encode_step(*state)
        except ValueError:
            out.append("refused")
            continue
        sample = None
        for fid, data in frames:
            s = dec.feed(fid, data)
            if s is not None:
                sample = s
        out.append(repr(sample))  # (repr: NaN positions compare)
    return out, _facts(dec)


def _reader_way(states, **kw) -> tuple[list, tuple, bool]:
    plan = StepFramePlan.of(DB, GEOMETRY)
    reader = StepReader.of(plan)
    assert reader is not None
    enc, dec = plan.encoder(), _decoder(**kw)
    out = []
    for state in states:
        try:
            out.append(repr(reader.read(enc, dec, *state)))
        except ValueError:
            out.append("refused")
    return out, _facts(dec), enc.direct


@pytest.mark.parametrize("seed", range(6))
def test_reader_gives_what_the_frames_bytes_give(seed):
    states = _states(seed, 400)
    assert _reader_way(states)[:2] == _long_way(states)


def test_a_clean_drive_is_read_the_direct_way_and_still_equals_the_bytes():
    states = [(0.25 * k, 25.0 + (k % 7), 1000.0 + 6.25 * k, 0) for k in range(1, 300)]
    samples, facts, direct = _reader_way(states)
    assert direct  # never left the direct way (300 steps: the 4-bit counters wrap)
    assert (samples, facts) == _long_way(states)
    assert facts[1] == 4 * len(states)  # every frame accepted


def test_after_a_refused_step_the_counters_jump_as_on_the_bus():
    # step 3 (540 km/h) refused at VehicleSpeed: its counter moved on, the decoder saw no frame of that step
    states = [(0.25 * k, 150.0 if k == 3 else 20.0, 100.0 + 5 * k, 0) for k in range(1, 10)]
    samples, facts, direct = _reader_way(states)
    assert not direct
    assert (samples, facts) == _long_way(states)
    assert samples[2] == "refused"
    assert facts[0] == {"counter_jump": 1}  # VehicleSpeed of step 4 (delta 2); the other frames ran on


def test_a_scaled_speed_signal_is_read_alike():
    states = _states(11, 200)
    assert _reader_way(states, speed_scale_to_kmh=1.25)[:2] == _long_way(states, speed_scale_to_kmh=1.25)


def test_a_decoder_that_refuses_every_counter_step_is_fed_frame_by_frame():
    states = _states(12, 60)
    assert not _decoder(max_delta_counter=0).own_layout
    assert _reader_way(states, max_delta_counter=0)[:2] == _long_way(states, max_delta_counter=0)


def test_values_step_is_decoding_of_the_plans_bytes():
    plan = StepFramePlan.of(DB, GEOMETRY)
    by_bytes, by_values = plan.encoder(), plan.encoder()
    layouts = {m.frame_id: CompiledLayout.compile(m) for m in DB.messages}
    for t_s, v, x, cw in _states(5, 200):
        try:
            frames = by_bytes.encode_step(t_s, v, x, cw)
        except ValueError:
            with pytest.raises(ValueError):
                by_values.values_step(t_s, v, x, cw)
            continue
        values = by_values.values_step(t_s, v, x, cw)
        assert [fid for fid, _ in values] == [fid for fid, _ in frames]
        for (fid, data), (_, vals) in zip(frames, values, strict=True):
            assert {**layouts[fid].decode(data), "CRC": 0} == vals


def test_quantiser_is_cantools_decoding_of_cantools_encoding():
    db = cantools.database.load_file(str(DEFAULT_DBC_PATH))  # cantools itself
    rng = random.Random(3)
    for name in ("VehicleSpeed", "GnssLatHeading", "GnssLonSpeed", "GnssTime"):
        msg = db.get_message_by_name(name)
        layout = CompiledLayout.compile(DB.get_message_by_name(name))
        for sig in msg.signals:
            q = layout.quantiser(sig.name)
            for _ in range(200):
                v = rng.uniform(sig.minimum, sig.maximum)
                if sig.scale == 1 and sig.offset == 0:
                    v = round(v)
                values = {s.name: (s.minimum if s.name != sig.name else v) for s in msg.signals}
                expected = msg.decode(msg.encode(values, strict=False), decode_choices=False)[sig.name]
                assert q(v) == expected
                assert type(q(v)) is type(layout.roundtrip(values)[sig.name])
        with pytest.raises(KeyError):
            layout.quantiser("NoSuchSignal")
