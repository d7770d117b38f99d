"""The lockstep barrier alone: hand-built message sequences in, what it still waits for out."""

from __future__ import annotations

from obu.cosim import protocol as cp
from simbridge.cosim.barrier import HOST_DIED, LockstepBarrier, publishers


def ack(host: str, t_ms: int, *stations: tuple[int, str]) -> cp.StepAck:
    return cp.StepAck(host, t_ms, tuple(stations))


def close_ack(host: str, t_ms: int) -> cp.CloseAck:
    return cp.CloseAck(host, t_ms, (), 0)


def test_a_step_waits_for_every_station_sent_frames_until_each_has_acked():
    b = LockstepBarrier()
    b.open_step(1500, {3: "h1", 7: "h2", 9: "h2"})
    assert b.step_waiting() == {3, 7, 9}
    assert b.feed(ack("h2", 1500, (7, ""), (9, "ivc/road/0/3/9")))  # a fleet host acks two at once
    assert b.step_waiting() == {3}
    assert b.feed(ack("h1", 1500, (3, "ivc/road/1/2/3")))
    assert b.step_waiting() == frozenset()
    acks = b.end_step()
    assert acks == {3: "ivc/road/1/2/3", 7: "", 9: "ivc/road/0/3/9"}
    assert publishers(acks) == [(3, "ivc/road/1/2/3"), (9, "ivc/road/0/3/9")]
    assert b.step_t_ms is None and b.ignored == {}


def test_a_lost_ack_keeps_the_station_waited_for():
    b = LockstepBarrier()
    b.open_step(500, {1: "h1", 2: "h2"})
    b.feed(ack("h1", 500, (1, "")))
    # h2's ack never comes: the barrier keeps naming it (the bridge's deadline decides)
    assert b.step_waiting() == {2}
    assert b.step_waiting() == {2}
    assert b.end_step() == {1: ""}  # what did come is kept


def test_a_late_ack_for_an_earlier_step_answers_nothing():
    b = LockstepBarrier()
    b.open_step(500, {1: "h1"})
    b.end_step()  # step 500 timed out without h1's ack
    b.open_step(1000, {1: "h1"})
    assert not b.feed(ack("h1", 500, (1, "ivc/road/0/0/1")))  # the late one
    assert b.step_waiting() == {1}
    assert b.feed(ack("h1", 1000, (1, "")))
    assert b.end_step() == {1: ""}
    assert b.ignored == {"step_ack_late": 1}


def test_an_ack_with_no_step_open_is_late():
    b = LockstepBarrier()
    assert not b.feed(ack("h1", 500, (1, "")))
    assert b.ignored == {"step_ack_late": 1}


def test_a_duplicate_ack_changes_nothing_and_the_first_key_stays():
    b = LockstepBarrier()
    b.open_step(2000, {4: "h1", 5: "h1"})
    b.feed(ack("h1", 2000, (4, "ivc/road/0/1/4")))
    assert not b.feed(ack("h1", 2000, (4, "ivc/road/0/9/4")))
    assert b.step_waiting() == {5}
    b.feed(ack("h1", 2000, (5, "")))
    assert b.end_step() == {4: "ivc/road/0/1/4", 5: ""}
    assert b.ignored == {"step_ack_duplicate": 1}


def test_acks_from_unknown_or_released_stations_or_the_wrong_host_are_ignored():
    b = LockstepBarrier()
    b.open_step(500, {1: "h1"})
    b.feed(ack("h1", 500, (8, "ivc/road/0/0/8")))   # a station not sent this step (released)
    b.feed(ack("h9", 500, (1, "")))                 # station 1, but not its host
    assert b.step_waiting() == {1}
    b.feed(ack("h1", 500, (1, ""), (8, "")))        # one message: one good, one unknown
    assert b.step_waiting() == frozenset()
    assert b.end_step() == {1: ""}
    assert b.ignored == {"step_ack_unknown_station": 3}


def test_a_host_that_dies_while_waited_for_is_waited_for_no_more_but_its_acks_stay():
    b = LockstepBarrier()
    b.open_step(500, {1: "h1", 2: "h2", 3: "h2"})
    b.feed(ack("h2", 500, (2, "ivc/road/0/0/2")))
    b.host_died("h2", [2, 3])
    assert b.step_waiting() == {1}
    b.feed(ack("h1", 500, (1, "")))
    assert b.end_step() == {1: "", 2: "ivc/road/0/0/2"}  # 2 published before h2 died


def test_a_host_death_also_covers_stations_the_bridge_did_not_list():
    b = LockstepBarrier()
    b.open_step(500, {1: "h1", 2: "h1"})
    b.host_died("h1", [])
    assert b.step_waiting() == frozenset()


def test_a_cycle_close_waits_for_each_host_once():
    b = LockstepBarrier()
    b.open_close(2000, ["h1", "h2", "h3"])
    assert b.close_waiting() == {"h1", "h2", "h3"}
    assert b.feed(close_ack("h2", 2000))
    assert not b.feed(close_ack("h2", 2000))       # duplicate
    assert not b.feed(close_ack("h1", 1500))       # late: an earlier cycle's
    assert not b.feed(close_ack("h7", 2000))       # a host that was not sent the close
    assert b.close_waiting() == {"h1", "h3"}
    b.host_died("h3", [5])
    assert b.close_waiting() == {"h1"}
    assert b.feed(close_ack("h1", 2000))
    assert b.close_waiting() == frozenset()
    b.end_close()
    assert not b.feed(close_ack("h1", 2000))       # after the close: late
    assert b.ignored == {"close_ack_unknown_or_duplicate": 2, "close_ack_late": 2}


def test_station_starts_wait_for_the_ready_of_the_assigned_host():
    b = LockstepBarrier()
    b.expect_ready(3, "h1")
    b.expect_ready(4, "h2")
    assert b.ready_waiting() == {3: "h1", 4: "h2"}
    assert not b.feed(cp.Ready("h2", 3, True, ""))   # not the host station 3 was assigned to
    assert not b.feed(cp.Ready("h1", 9, True, ""))   # a station nobody waits for
    assert b.feed(cp.Ready("h2", 4, False, "bus did not open"))
    assert b.ready_waiting() == {3: "h1"}
    assert b.take_ready() == [(4, "h2", False, "bus did not open")]
    assert b.take_ready() == []
    assert not b.feed(cp.Ready("h2", 4, True, ""))   # a second Ready for 4: nobody waits
    assert b.ignored == {"ready_unexpected": 3}


def test_a_ready_gives_its_obus_output_writer_and_only_the_expected_one_counts():
    b = LockstepBarrier()
    for station in (3, 4, 5):
        b.expect_ready(station, "h1")
    writer = bytes(range(16))
    assert not b.feed(cp.Ready("h2", 3, True, "", bytes(16)))  # another host's: ignored
    assert b.feed(cp.Ready("h1", 3, True, "", writer))
    assert b.feed(cp.Ready("h1", 4, False, "bus did not open", bytes(16)))  # a failed start: none
    assert b.feed(cp.Ready("h1", 5, True, ""))  # a udp bus: none
    assert b.out_writers == {3: writer}
    b.expect_ready(3, "h2")  # station 3 started anew (a writer not taken is not kept for it)
    assert b.out_writers == {}


def test_a_host_that_dies_before_ready_fails_its_starts_only():
    b = LockstepBarrier()
    b.expect_ready(3, "h1")
    b.expect_ready(4, "h2")
    b.host_died("h1", [3])
    assert b.ready_waiting() == {4: "h2"}
    assert b.take_ready() == [(3, "h1", False, HOST_DIED)]


def test_giving_up_on_starts_returns_the_pending_ones():
    b = LockstepBarrier()
    b.expect_ready(5, "h3")
    b.expect_ready(2, "h1")
    b.feed(cp.Ready("h1", 2, True, ""))
    assert b.give_up_ready() == {5: "h3"}
    assert b.ready_waiting() == {}
    assert b.take_ready() == [(2, "h1", True, "")]
    assert not b.feed(cp.Ready("h3", 5, True, ""))   # too late: given up


def test_other_messages_are_not_the_barriers():
    b = LockstepBarrier()
    b.open_step(500, {1: "h1"})
    assert not b.feed(cp.Hello("h1", 123, 1))
    assert not b.feed(cp.Bye("h1", "done"))
    assert b.step_waiting() == {1} and b.ignored == {}


def test_only_barrier_steps_wait_for_acks():
    # 250 ms steps, 2 s cycle: 1500 is an ordinary step, 1750 is before a cycle, 2000 is a cycle
    b = LockstepBarrier(step_ms=250, cycle_ms=2000)
    assert not b.open_step(1500, {3: "h1", 7: "h2"})
    assert b.step_waiting() == frozenset()  # nothing is waited for: the OBUs pipeline this step
    assert b.end_step() == {}
    assert b.open_step(1750, {3: "h1", 7: "h2"})
    assert b.step_waiting() == {3, 7}
    assert b.feed(ack("h1", 1750, (3, "")))
    assert b.feed(ack("h2", 1750, (7, "")))
    assert b.end_step() == {3: "", 7: ""}
    assert b.open_step(2000, {3: "h1", 7: "h2"})
    b.feed(ack("h1", 2000, (3, "ivc/road/0/1/3")))
    b.feed(ack("h2", 2000, (7, "ivc/road/0/2/7")))
    assert publishers(b.end_step()) == [(3, "ivc/road/0/1/3"), (7, "ivc/road/0/2/7")]
    assert not b.open_step(2250, {3: "h1"})
    assert b.ignored == {}


def test_an_ack_of_a_step_that_is_no_barrier_is_counted_not_taken():
    # a host that acks every step (an older one), or a publication off the grid: counted as late
    b = LockstepBarrier(step_ms=250, cycle_ms=2000)
    assert not b.open_step(500, {1: "h1"})
    assert not b.feed(ack("h1", 500, (1, "ivc/road/0/0/1")))
    assert b.end_step() == {}
    assert b.ignored == {"step_ack_unknown_station": 1}


def test_without_a_schedule_every_step_is_a_barrier():
    b = LockstepBarrier()
    for t_ms in (250, 500, 1500):
        assert b.open_step(t_ms, {1: "h1"}) and b.step_waiting() == {1}
        b.feed(ack("h1", t_ms, (1, "")))
        assert b.end_step() == {1: ""}


def test_a_release_waits_for_released_from_that_host():
    b = LockstepBarrier(step_ms=250, cycle_ms=2000)
    b.expect_released(4, "h1")
    b.expect_released(5, "h2")
    assert b.released_waiting() == {4: "h1", 5: "h2"}
    assert not b.feed(cp.Released("h2", 4, 1500))  # not its host
    assert b.feed(cp.Released("h1", 4, 1500))
    assert not b.feed(cp.Released("h1", 4, 1500))  # a duplicate
    assert b.released_waiting() == {5: "h2"}
    assert b.ignored == {"released_unexpected": 2}


def test_a_host_that_dies_is_no_longer_waited_for_its_releases():
    b = LockstepBarrier(step_ms=250, cycle_ms=2000)
    b.expect_released(4, "h1")
    b.expect_released(5, "h2")
    b.host_died("h1", [])
    assert b.released_waiting() == {5: "h2"}
    assert b.give_up_released() == {5: "h2"} and b.released_waiting() == {}
