"""State bounded by what is alive, not by a run's history (the soak, docs/cosim.md): the receive
path's caches by the time since last use on the caller's clock (obu/core/agecache.py, the
message-verdict cache), simbridge's tickets of vehicles that left; the tracemalloc debug hook."""

from __future__ import annotations

import pytest

from obu.core.agecache import AgeCache
from obu.core.verify import VerdictCache
from obu.io import memtrace


def test_entries_go_once_unused_for_longer_than_retain():
    c: AgeCache[str, int] = AgeCache(retain=10, max_entries=100)
    c.put("a", 1, now=0)
    c.put("b", 2, now=5)
    assert c.get("a", now=8) == 1  # used at 8: now kept until 18
    c.put("c", 3, now=16)  # b (last used 5) is 11 old: gone; a (8) is 8 old: kept
    assert len(c) == 2 and c.get("b", now=16) is None and c.get("a", now=16) == 1
    c.prune(27)  # a last used 16 (11 old): gone; c last used 16: gone too
    assert len(c) == 0


def test_exactly_retain_old_is_kept_and_count_bound_drops_least_recently_used():
    c: AgeCache[int, int] = AgeCache(retain=10, max_entries=2)
    c.put(1, 1, now=0)
    c.prune(10)
    assert c.get(1, now=10) == 1  # 10 old is not more than 10
    c.put(2, 2, now=11)
    assert c.get(1, now=12) == 1  # 1 is now the most recently used
    c.put(3, 3, now=13)  # over 2 entries: 2 (used at 11) goes, not 1 (used at 12)
    assert c.get(2, now=13) is None and c.get(1, now=13) == 1 and c.get(3, now=13) == 3


def test_a_clock_that_goes_back_prunes_nothing_until_it_passes_its_latest_time():
    c: AgeCache[int, int] = AgeCache(retain=10, max_entries=10)
    c.put(1, 1, now=100)
    c.put(2, 2, now=0)  # a new run in the same process: its clock starts again
    c.prune(50)
    assert len(c) == 2
    c.prune(120)  # 1 last used 100 (20 old), 2 last used 0: both gone
    assert len(c) == 0
    with pytest.raises(ValueError):
        AgeCache(retain=-1, max_entries=1)


def test_verdict_cache_keeps_a_verdict_while_its_frame_is_heard():
    from obu.core.verify import Reason, Verdict

    cache = VerdictCache(retain_us=600_000_000)
    v = Verdict(Reason.BAD_SIGNATURE)
    cache.put(b"frame", v, 0)
    assert cache.get(b"frame", 500_000_000) is v  # heard again after 500 s: kept, now until 1100 s
    assert cache.get(b"frame", 1_100_000_000) is v
    cache.put(b"other", v, 1_700_000_001)  # 600 s and 1 us after the last use
    assert cache.get(b"frame", 1_700_000_001) is None and len(cache) == 1 and cache.hits == 2


def test_memtrace_is_off_unless_its_variable_names_a_folder(monkeypatch, tmp_path):
    monkeypatch.delenv(memtrace.ENV_DIR, raising=False)
    assert memtrace.from_env("h1") is None
    monkeypatch.setenv(memtrace.ENV_DIR, str(tmp_path))
    monkeypatch.setenv(memtrace.ENV_EVERY_S, "60")
    monkeypatch.setenv(memtrace.ENV_FROM_S, "120")
    import tracemalloc

    was = tracemalloc.is_tracing()
    try:
        t = memtrace.from_env("h1")
        assert t is not None
        t.tick(60.0)  # before FROM_S: nothing written
        assert not t.path.exists()
        t.tick(120.0)
        t.tick(150.0)  # not yet the next grid point (180)
        t.tick(185.0)
        lines = t.path.read_text().splitlines()
        assert lines[0].startswith("t_s=120 traced_mb=")
        assert sum(1 for ln in lines if ln.startswith("t_s=")) == 2
    finally:
        if not was:
            tracemalloc.stop()


def test_a_vehicle_that_left_has_its_tickets_dropped_and_issued_again_the_same():
    from simbridge.pki import TEST_SALT, build_pki

    pki = build_pki(7, TEST_SALT, [], 1_000_000)  # tickets issued when first asked for
    first = pki.tickets_of(5)[0]
    pki.forget(5)
    assert 5 not in pki.tickets
    again = pki.tickets_of(5)[0]
    assert again is not first and again.certificate.encoded == first.certificate.encoded
    assert again.private_bytes() == first.private_bytes()
    eager = build_pki(7, TEST_SALT, [5], 1_000_000)
    assert eager.tickets_of(5)[0].certificate.encoded == first.certificate.encoded


def test_issued_certificates_stay_out_of_the_parse_memo_and_a_receiver_still_shares_one():
    from obu.wire.seccert import _parse_certificate, parse_certificate
    from simbridge.pki import TEST_SALT, build_pki

    def calls() -> int:  # every call of the memo is a hit or a miss, whatever it already holds
        info = _parse_certificate.cache_info()
        return info.hits + info.misses

    pki = build_pki(7, TEST_SALT, [], 1_000_000)
    before = calls()
    issued = [pki.tickets_of(sid)[0].certificate for sid in range(100, 140)]
    assert calls() == before  # simbridge issues them without the memo: it keeps none of them
    got = parse_certificate(issued[0].encoded)  # a receiver parses the bytes it heard: memoised
    assert got == issued[0] and parse_certificate(bytes(issued[0].encoded)) is got
