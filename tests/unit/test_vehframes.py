"""simbridge.vehframes: a vehicle's step frames equal the codec's general encoder
(``VehicleFrameEncoder``) and cantools' own encoding with the E2E CRC of the standard's polynomial,
counters and refusals included."""

from __future__ import annotations

import random

import cantools
import pytest

from obu.core.config import ObuConfig
from obu.core.geo import geometry_of
from obu.wire.can_e2e import DEFAULT_DBC_PATH, crc8_sae_j1850
from obu.wire.canframes import VehicleFrameEncoder, load_dbc
from simbridge.canbus import VehicleBusBank
from simbridge.vehframes import StepFramePlan

DB = load_dbc()
GEOMETRY = geometry_of(ObuConfig())


def _states(seed: int, n: int) -> list[tuple[float, float, float, int]]:
    rng = random.Random(seed)
    out = []
    for k in range(n):
        v = rng.choice([0.0, -0.0, -1e-12, 1e-9, rng.uniform(0.0, 110.0), 399.99 / 3.6])
        x = rng.choice([0.0, rng.uniform(0.0, 5000.0), rng.uniform(-50.0, 6000.0)])
        out.append((0.25 * k + rng.choice([0.0, 1e-7]), v, x, rng.randrange(2)))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_plan_gives_the_general_encoders_frames(seed):
    plan = StepFramePlan.of(DB, GEOMETRY)
    assert plan is not None
    fast, ref = plan.encoder(), VehicleFrameEncoder(DB, GEOMETRY)
    for t_s, v, x, cw in _states(seed, 300):  # 300 steps: the 4-bit counters wrap many times
        assert fast.encode_step(t_s, v, x, cw) == ref.encode_step(t_s, v, x, cw)


def test_plan_frames_are_cantools_encoding_with_the_e2e_crc():
    db = cantools.database.load_file(str(DEFAULT_DBC_PATH))  # cantools itself, not the compiled codec
    enc = StepFramePlan.of(DB, GEOMETRY).encoder()
    for k, (t_s, v, x, cw) in enumerate(_states(9, 40)):
        v_kmh = max(v, 0.0) * 3.6
        lat, lon, heading = GEOMETRY.fix_deg(x, cw)
        physical = [("VehicleSpeed", {"VehicleSpeed": v_kmh}),
                    ("GnssLatHeading", {"FixType": 3, "HeadingValid": 1, "Latitude": lat,
                                        "Heading": round(heading * 100.0) % 36000 / 100.0}),
                    ("GnssLonSpeed", {"Longitude": lon, "SpeedOverGround": v_kmh}),
                    ("GnssTime", {"GnssTime": round(t_s * 1000.0)})]
        expected = []
        for name, values in physical:
            msg = db.get_message_by_name(name)
            data = msg.encode({**values, "Counter": k % 16, "CRC": 0}, strict=False)
            crc = crc8_sae_j1850(bytes((msg.frame_id & 0xFF, msg.frame_id >> 8)) + data[1:])
            expected.append((msg.frame_id, bytes((crc,)) + data[1:]))
        assert enc.encode_step(t_s, v, x, cw) == expected


def test_refusals_and_counters_as_the_general_encoder():
    fast, ref = StepFramePlan.of(DB, GEOMETRY).encoder(), VehicleFrameEncoder(DB, GEOMETRY)
    bad = {3: (1.0, 150.0, 100.0, 0),           # 540 km/h: VehicleSpeed refused
           5: (2.0, 30.0, 100.0, 2),            # no such carriageway
           7: (float("nan"), 30.0, 100.0, 0),   # non-finite time
           9: (-1.0, 30.0, 100.0, 1),           # negative GNSS time: GnssTime refused
           11: (3.0, -5.0, 100.0, 0)}           # reversing: VehicleSpeed refused
    for k in range(16):
        state = bad.get(k, (0.25 * k, 20.0, 100.0 + k, k % 2))
        if k in bad:
            with pytest.raises(ValueError):
                ref.encode_step(*state)
            with pytest.raises(ValueError):
                fast.encode_step(*state)
        else:
            assert fast.encode_step(*state) == ref.encode_step(*state)


def test_a_dbc_it_does_not_know_gets_no_plan_and_the_bank_uses_the_general_encoder(tmp_path):
    text = DEFAULT_DBC_PATH.read_text()
    anchor = ' SG_ VehicleSpeed : 16|16@1+ (0.01,0) [0|400] "km/h" OBU\n'
    assert anchor in text
    dbc = tmp_path / "other.dbc"
    dbc.write_text(text.replace(anchor, anchor + ' SG_ Spare : 32|8@1+ (1,0) [0|255] "" OBU\n'))
    other = load_dbc(dbc)
    assert StepFramePlan.of(other, GEOMETRY) is None
    bank = VehicleBusBank(db=other, channel_prefix="test-vehframes")
    with pytest.raises(ValueError, match="Spare missing"):  # what VehicleFrameEncoder says
        bank.encode(1, 0.0, 10.0, 5.0, 0)
