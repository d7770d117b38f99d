"""FrameChecker (length, E2E CRC, alive counter, range, then decoded values) against a reference
checker written here from the DBC's contract with independent parts: cantools' own decode (no
compiled layout), crccheck's CRC-8 SAE J1850, the counter rule of docs/DESIGN.md (a repeat is
``counter_repeat``, a step above ``max_delta_counter`` is ``counter_jump``, any counter seen
resynchronises), the signals' DBC ranges. Random and hand-made frames, fed to both in the same
order: the same verdict (reason or values) for every frame, and the same counts."""

from __future__ import annotations

import math
import random
from collections import Counter

import pytest
from crccheck.crc import Crc8SaeJ1850

from obu.wire.can_e2e import FrameChecker, FrameSender, load_dbc

DB = load_dbc()
INPUT = ["VehicleSpeed", "GnssLatHeading", "GnssLonSpeed", "GnssTime", "RoadPosition"]


class ReferenceChecker:
    def __init__(self, names: list[str], max_delta: int) -> None:
        self.msgs = {DB.get_message_by_name(n).frame_id: DB.get_message_by_name(n) for n in names}
        self.max_delta = max_delta
        self.last: dict[int, int] = {}
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.ignored = 0

    def check(self, fid: int, data: bytes, ext: bool = False, remote: bool = False, error: bool = False):
        msg = self.msgs.get(fid)
        if msg is None:
            self.ignored += 1
            return None
        names = {s.name for s in msg.signals}
        if ext or remote or error:
            return self._no("frame_kind")
        if len(data) != msg.length:
            return self._no("length")
        if "CRC" in names and data[0] != Crc8SaeJ1850.calc(bytes((fid & 0xFF, fid >> 8)) + data[1:]):
            return self._no("crc")
        values = msg.decode(data, decode_choices=False, scaling=True)
        if "Counter" in names:
            last = self.last.get(fid)
            self.last[fid] = values["Counter"]
            if last is not None:
                step = (values["Counter"] - last) % 16
                if step == 0:
                    return self._no("counter_repeat")
                if step > self.max_delta:
                    return self._no("counter_jump")
        for sig in msg.signals:
            tol = abs(sig.scale) * 1e-3
            lo = -math.inf if sig.minimum is None else sig.minimum - tol
            hi = math.inf if sig.maximum is None else sig.maximum + tol
            if not lo <= values[sig.name] <= hi:
                return self._no("range")
        self.accepted += 1
        return msg.name, values

    def _no(self, reason: str) -> None:
        self.rejected[reason] += 1
        return None


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return a[0] == b[0] and a[1].keys() == b[1].keys() and all(
        a[1][k] == pytest.approx(b[1][k], rel=1e-12, abs=1e-12) for k in a[1])


def _valid_frames(rng: random.Random, n: int) -> list[tuple[int, bytes]]:
    sender = FrameSender(DB, INPUT)
    out = []
    for i in range(n):
        name = rng.choice(INPUT)
        values = {}
        for sig in DB.get_message_by_name(name).signals:
            lo = sig.minimum if sig.minimum is not None else 0
            hi = sig.maximum if sig.maximum is not None else 1
            v = lo + (hi - lo) * rng.random()
            values[sig.name] = round(v) if sig.scale == 1 and sig.offset == 0 else v
        values["GnssTime"] = i if name == "GnssTime" else values.get("GnssTime", 0)
        out.append(sender.encode(name, values))
    return out


def _mutations(rng: random.Random, frames: list[tuple[int, bytes]]) -> list[tuple]:
    """Valid frames with some corrupted: a flipped bit, a replay, a dropped frame (a jump), a short
    or long frame, an unknown id, an odd frame kind, random bytes with a right CRC."""
    out: list[tuple] = []
    for fid, data in frames:
        r = rng.random()
        if r < 0.08:
            bad = bytearray(data)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            out.append((fid, bytes(bad)))
        elif r < 0.14 and out:
            out.append(out[-1])  # a replay
        elif r < 0.18:
            continue  # lost: the next counter of that id jumps by two
        elif r < 0.21:
            out.append((fid, data[:-1] if rng.random() < 0.5 else data + b"\x00"))
        elif r < 0.23:
            out.append((rng.choice([0x7FF, 0x123, 0x000]), data))
        elif r < 0.25:
            out.append((fid, data, rng.random() < 0.5, rng.random() < 0.5, True))
        elif r < 0.32:
            raw = bytearray(rng.randbytes(len(data)))
            raw[0] = Crc8SaeJ1850.calc(bytes((fid & 0xFF, fid >> 8)) + bytes(raw[1:]))
            out.append((fid, bytes(raw)))  # E2E right, values anywhere in their bits
        else:
            out.append((fid, data))
    return out


@pytest.mark.parametrize("max_delta", [1, 3])
@pytest.mark.parametrize("seed", range(6))
def test_checker_equals_the_reference(seed, max_delta):
    rng = random.Random(seed)
    frames = _mutations(rng, _valid_frames(rng, 1500))
    ours, ref = FrameChecker(DB, INPUT, max_delta_counter=max_delta), ReferenceChecker(INPUT, max_delta)
    for f in frames:
        got, want = ours.check(*f), ref.check(*f)
        assert _same(got, want), (f, got, want)
    assert ours.rejected == ref.rejected and ours.accepted == ref.accepted and ours.ignored == ref.ignored
    assert sum(ours.rejected.values()) > 50 and ours.accepted > 500  # both kinds were exercised


def test_hand_made_frames():
    """Hand-made: the first VehicleSpeed frame (counter 0) passes, the same bytes again are a
    repeat, a CRC off by one is a crc rejection, 7 bytes a length rejection, counter 2 after 0 a jump."""
    sender = FrameSender(DB, ["VehicleSpeed"])
    fid, first = sender.encode("VehicleSpeed", {"VehicleSpeed": 88.0})
    _, second = sender.encode("VehicleSpeed", {"VehicleSpeed": 88.0})
    _, third = sender.encode("VehicleSpeed", {"VehicleSpeed": 88.0})
    ours, ref = FrameChecker(DB, INPUT), ReferenceChecker(INPUT, 1)
    bad_crc = bytes(((first[0] + 1) & 0xFF,)) + first[1:]
    for data, reason in [(first, None), (first, "counter_repeat"), (bad_crc, "crc"), (first[:-1], "length"),
                         (third, "counter_jump"), (second, "counter_jump")]:
        got, want = ours.check(fid, data), ref.check(fid, data)
        assert _same(got, want)
        assert (got is None) == (reason is not None)
    assert ours.rejected == ref.rejected == Counter(counter_repeat=1, crc=1, length=1, counter_jump=2)
    assert ours.check(fid, first, is_remote=True) is None and ours.rejected["frame_kind"] == 1
