"""Hostile input: every decoder of outside bytes or text (tests/fuzz/targets.py) gets 10,000 inputs,
random and mutated from valid ones, from a generator seeded by the decoder's name (the same inputs
on every run and machine). Only the decoder's typed errors may escape, and an accepted input must
re-encode consistently where the format allows. bench/fuzz.py runs the same table far longer.

A failure names the input in hex: add it to ``REGRESSIONS`` (below) with the fix.
"""

from __future__ import annotations

import random
import zlib

import pytest

from obu.core.geo import GeoError, RoadGeometry, polyline_length_m
from tests.fuzz.mutate import inputs
from tests.fuzz.target import Target
from tests.fuzz.targets import targets
from tests.fuzz.targets_security import _credentials_seeds as credentials_seeds

INPUTS_PER_DECODER = 10_000
TARGETS = {t.name: t for t in targets()}


def run_one(target: Target, data: bytes) -> str:
    """'accepted' or 'rejected'; anything else escaping fails (with the input in hex)."""
    try:
        result = target.decode(data)
    except target.errors:
        return "rejected"
    except Exception as exc:
        raise AssertionError(f"{target.name}: {type(exc).__name__} escaped: {exc}\n"
                             f"input: {data.hex()}") from exc
    if target.check is not None:
        try:
            target.check(data, result)
        except Exception as exc:
            raise AssertionError(f"{target.name}: accepted but inconsistent ({type(exc).__name__}: {exc})\n"
                                 f"input: {data.hex()}") from exc
    return "accepted"


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_seeds_are_accepted(name: str) -> None:
    """The valid inputs the mutations start from decode (else the fuzzing would test little)."""
    target = TARGETS[name]
    seeds = target.seeds()
    assert seeds
    assert all(run_one(target, s) == "accepted" for s in seeds)


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_only_typed_errors_escape(name: str) -> None:
    target = TARGETS[name]
    rng = random.Random(zlib.crc32(name.encode()))
    seeds = target.seeds()
    outcome = {"accepted": 0, "rejected": 0}
    for data in inputs(rng, seeds, INPUTS_PER_DECODER, target.tokens, target.max_len):
        outcome[run_one(target, data)] += 1
    assert sum(outcome.values()) == INPUTS_PER_DECODER
    # both ways are exercised: the mutations reach past the first checks, and most are refused
    assert outcome["accepted"] > 0
    if target.errors:
        assert outcome["rejected"] > 0


# inputs that once escaped or were inconsistent, each with its fix: (target, input)
REGRESSIONS = [
    # read_toml let tomllib's UnicodeDecodeError escape for a file that is not UTF-8
    ("obu_toml", b"[ivc]\ncycle_s = 0.5\n\xff"),
    ("scenario_toml", bytes.fromhex("b202b855")),
    # number_in: an integer beyond any float (TOML integers are unbounded) raised OverflowError
    ("scenario_overrides", b"run.seed=" + b"9" * 400),
    ("obu_overrides", b"ivc.range_m=1" + b"0" * 320),
    # the [map] / [road] points: math.isfinite of such an integer raised OverflowError too
    ("obu_overrides", b"map.origin_deg=[1" + b"0" * 320 + b", 11.5]"),
    ("scenario_overrides", b"road.origin_deg=[48, 1" + b"0" * 320 + b"]"),
    # [time] start_utc passed a pattern the time base then refused (a ValueError at start)
    ("obu_overrides", b'time.start_utc="2026-13-16T08:00:00Z"'),
    ("obu_overrides", b'time.start_utc="2026-02-29T08:00:00Z"'),
    ("obu_overrides", b'time.start_utc="1999-12-16T08:00:00Z"'),
    ("obu_overrides", b'time.start_utc="2026-12-16T08:00:00.0001Z"'),
    ("obu_overrides", 'time.start_utc="\u0662\u0660\u0662\u0666-12-16T08:00:00Z"'.encode()),
    # parse_ivc_key took keys that ivc_key never writes (leading zero, a '$' in the road)
    ("ivc_key", b"ivc/A1/01/-3/4294967295"),
    ("ivc_key", b"ivc/roc$/0/12/7"),
    ("ivc_key", b"ivc/road/+0/12/7"),
    ("ivc_key", "ivc/road/0/\u0663/7".encode()),
    # Credentials.from_bytes let int()'s OverflowError escape for a certificate period of 1e999
    ("credentials", credentials_seeds()[0].replace(b'"certificate_period_ms": 1000,',
                                                   b'"certificate_period_ms": 1e999,')),
]


# inputs that are accepted (and handled) though they look wrong: (target, input)
ACCEPTED = [
    # a candump line with 72 data bytes: LogFrames yields it, the vehicle decoder counts a length rejection
    ("candump_log", b"(57.500000) vcan0 101#" + b"E3233B812C000000" * 9 + b" T\n"),
]


@pytest.mark.parametrize(("name", "data"), ACCEPTED)
def test_accepted(name: str, data: bytes) -> None:
    assert run_one(TARGETS[name], data) == "accepted"


@pytest.mark.parametrize(("name", "data"), REGRESSIONS)
def test_regressions(name: str, data: bytes) -> None:
    assert run_one(TARGETS[name], data) == "rejected"


def test_polyline_length_is_what_the_road_geometry_measures() -> None:
    """Scenario validation measures a points road without densifying it (a 6,000 km polyline took
    a second); the length is the one RoadGeometry gives, and coinciding points are refused alike."""
    for points in ([(48.1, 11.5), (48.1, 11.51), (48.11, 11.52)], [(48.1, 11.5), (48.3, 11.9), (48.2, 12.0)]):
        assert polyline_length_m(points) == pytest.approx(RoadGeometry(points).length_m, abs=1e-6)
    with pytest.raises(GeoError, match="coincide"):
        polyline_length_m([(48.1, 11.5), (48.1, 11.5)])
