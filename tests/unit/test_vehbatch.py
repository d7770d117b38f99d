"""simbridge.vehbatch: every vehicle's frames of a step encoded at once equal the plan's own
per-vehicle encoding (bytes, datagrams, counters, refusals) and cantools' encoding of values
worked out by hand from config/vehicle.dbc."""

from __future__ import annotations

import math
import random

import cantools
import numpy as np
import pytest

from obu.core.config import ObuConfig
from obu.core.geo import geometry_of
from obu.wire.can_e2e import DEFAULT_DBC_PATH, crc8_sae_j1850
from obu.wire.canframes import load_dbc
from simbridge.canbus import BATCH_MIN, VehicleBusBank
from simbridge.vehbatch import BatchFramePlan
from simbridge.vehframes import StepFramePlan

DB = load_dbc()
GEOMETRY = geometry_of(ObuConfig())
PIECE_STARTS = [float(s) for s in GEOMETRY._s0]  # exactly where one piece of the road ends


def _columns(rng: random.Random, n: int, wild: bool) -> tuple[list[float], list[float], list[int]]:
    v, x, cw = [], [], []
    for _ in range(n):
        refused = [400.001 / 3.6, -5.0, math.nan, math.inf, 1e30] if wild else []
        v.append(rng.choice([0.0, -0.0, -1e-12, -1e-9, 1e-9, rng.uniform(0.0, 110.0), 399.99 / 3.6,
                             400.0 / 3.6, *refused]))
        x.append(rng.choice([0.0, rng.uniform(0.0, 5000.0), rng.uniform(-50.0, 6000.0), GEOMETRY.length_m,
                             rng.choice(PIECE_STARTS)]
                            + ([math.nan, -math.inf, 1e12] if wild else [])))
        cw.append(rng.choice([0, 1, 1] + ([2, -1] if wild else [])))
    return v, x, cw


def _step(bank: VehicleBusBank, vid: int, t_s: float, v: float, x: float, cw: int):
    try:
        return bank.encode_step(vid, t_s, v, x, cw)
    except ValueError as exc:
        return exc


@pytest.mark.parametrize(("seed", "wild", "fleet"), [(0, False, 40), (1, False, 40), (2, True, 40),
                                                    (3, True, 40), (4, False, 12), (5, True, 12)])
def test_batch_gives_the_plans_frames_datagrams_and_refusals(seed, wild, fleet):
    """40 vehicles: steps of ~32 go as arrays; 12: steps below and above BATCH_MIN, both ways."""
    rng = random.Random(seed)
    batch_bank, ref_bank = VehicleBusBank("virtual", db=DB), VehicleBusBank("virtual", db=DB)
    assert batch_bank._batch is not None
    one_by_one = []  # the rows the batch leaves to the plan
    scalar = batch_bank._encode_step_or_error
    batch_bank._encode_step_or_error = lambda *a: one_by_one.append(a) or scalar(*a)
    vids = list(range(100, 100 + fleet))
    small_steps = 0
    refused = 0
    for k in range(60):  # 60 steps: the 4-bit counters wrap, refusals desynchronise them
        t_s = round(0.25 * k + rng.choice([0.0, 1e-7, 0.0004]), 6)
        present = [vid for vid in vids if rng.random() < 0.8]
        small_steps += len(present) < BATCH_MIN
        v, x, cw = _columns(rng, len(present), wild)
        got = batch_bank.encode_steps(t_s, present, np.array(v), np.array(x), np.array(cw))
        for vid, step, vv, xx, cc in zip(present, got, v, x, cw, strict=True):
            want = _step(ref_bank, vid, t_s, vv, xx, cc)
            if isinstance(want, ValueError):
                refused += 1
                assert isinstance(step, ValueError) and str(step) == str(want)
            else:
                assert step == want  # t_s, (id, data) frames and the python-can datagrams
    if fleet > BATCH_MIN * 2:
        assert len(one_by_one) == refused and (refused > 0) == wild
    else:
        assert 0 < small_steps < 60 and (refused > 0) == wild


def test_batch_of_a_list_and_an_empty_step():
    bank, ref = VehicleBusBank("virtual", db=DB), VehicleBusBank("virtual", db=DB)
    assert bank.encode_steps(1.0, [], np.array([]), np.array([]), np.array([], dtype=np.int64)) == []
    assert bank.encode_steps(1.25, [7], [10.0], [123.0], [1]) == [ref.encode_step(7, 1.25, 10.0, 123.0, 1)]


def test_batch_frames_are_cantools_encoding_of_hand_values():
    """100 km/h (raw 10000 at 0.01 km/h), GnssTime 1250 ms: cantools' bytes with the J1850 CRC."""
    db = cantools.database.load_file(str(DEFAULT_DBC_PATH))
    batch = BatchFramePlan.of(StepFramePlan.of(DB, GEOMETRY), GEOMETRY)
    counters = np.array([[5, 5, 5, 5], [15, 15, 15, 15]], dtype=np.int64)
    x = [1000.0, 2500.0]
    data, ok = batch.encode(1.25, counters, np.array([100.0 / 3.6, 0.0]), np.array(x), np.array([0, 1]))
    assert ok.tolist() == [True, True]
    assert counters.tolist() == [[6, 6, 6, 6], [0, 0, 0, 0]]
    # VehicleSpeed: Counter 5 in bits 8..11, 10000 = 0x2710 little-endian from bit 16
    assert bytes(data[0, 0, 1:]) == bytes((0x05, 0x10, 0x27, 0, 0, 0, 0))
    for row, (counter, v_kmh) in enumerate(((5, 100.0), (15, 0.0))):
        lat, lon, heading = GEOMETRY.fix_deg(x[row], row)
        physical = [("VehicleSpeed", {"VehicleSpeed": v_kmh}),
                    ("GnssLatHeading", {"FixType": 3, "HeadingValid": 1, "Latitude": lat,
                                        "Heading": round(heading * 100.0) % 36000 / 100.0}),
                    ("GnssLonSpeed", {"Longitude": lon, "SpeedOverGround": v_kmh}),
                    ("GnssTime", {"GnssTime": 1250})]
        for j, (name, values) in enumerate(physical):
            msg = db.get_message_by_name(name)
            want = msg.encode({**values, "Counter": counter, "CRC": 0}, strict=False)
            crc = crc8_sae_j1850(bytes((msg.frame_id & 0xFF, msg.frame_id >> 8)) + want[1:])
            assert bytes(data[row, j]) == bytes((crc,)) + want[1:], (row, name)
    assert bytes(data[1, 3, 2:]) == (1250).to_bytes(6, "little")


def test_counters_of_many_vehicles_and_of_one_that_came_back():
    """100 vehicles (more rows than the table starts with); one that left starts again from 0."""
    bank = VehicleBusBank("virtual", db=DB)
    vids = list(range(1000, 1100))
    for k in range(3):
        steps = bank.encode_steps(0.25 * k, vids, np.full(100, 10.0), np.linspace(0.0, 4000.0, 100),
                                  np.zeros(100, dtype=np.int64))
    assert {step.frames[j][1][1] & 0x0F for step in steps for j in range(4)} == {2}  # the 3rd frame each
    bank.forget(1042)
    again = bank.encode_steps(1.0, [1042, 1043], [10.0, 10.0], [5.0, 6.0], [0, 0])
    assert [again[0].frames[j][1][1] & 0x0F for j in range(4)] == [0, 0, 0, 0]
    assert [again[1].frames[j][1][1] & 0x0F for j in range(4)] == [3, 3, 3, 3]
    assert bank.encode(1043, 1.25, 10.0, 6.0, 0)[0][1][1] & 0x0F == 4  # the one-by-one way shares them
