"""simbridge/cosim/held.py: a vehicle's frames between barrier steps wait and go, in step order,
before the next barrier step's or after HOLD_STEPS steps; before its Release; not after its OBU
died; never in real time."""

from __future__ import annotations

from simbridge.cosim.held import HOLD_STEPS, HeldFrames, holds_frames
from simbridge.cosim.settings import CosimSettings


class _Bank:
    def __init__(self) -> None:
        self.sent: list[tuple[int, str]] = []

    def send(self, vid: int, step: str) -> int:
        self.sent.append((vid, step))
        return 4


def test_frames_wait_for_the_next_barrier_step_and_go_vehicle_by_vehicle():
    bank, last = _Bank(), {}
    held = HeldFrames(bank, last, hold=True)
    held.step(250, {1: "1@250", 2: "2@250"}, barrier=False)
    held.step(500, {1: "1@500", 2: "2@500", 3: "3@500"}, barrier=False)
    assert bank.sent == [] and last == {}
    # vehicle 2 has no frame at the barrier step (an encode error): what it had goes anyway
    held.step(750, {3: "3@750", 1: "1@750"}, barrier=True)
    assert bank.sent == [(2, "2@250"), (2, "2@500"),
                         (3, "3@500"), (3, "3@750"),
                         (1, "1@250"), (1, "1@500"), (1, "1@750")]
    assert last == {1: 750, 2: 500, 3: 750}
    bank.sent.clear()
    held.step(1000, {1: "1@1000"}, barrier=True)  # nothing held any more
    assert bank.sent == [(1, "1@1000")] and last[1] == 1000


def test_at_most_three_steps_wait():
    assert HOLD_STEPS == 3
    bank, last = _Bank(), {}
    held = HeldFrames(bank, last, hold=True)
    for t_ms in (250, 500):
        held.step(t_ms, {4: f"4@{t_ms}", 2: f"2@{t_ms}"}, barrier=False)
    assert bank.sent == []
    held.step(750, {4: "4@750"}, barrier=False)  # the third: all of it goes, ascending vid
    assert bank.sent == [(2, "2@250"), (2, "2@500"), (4, "4@250"), (4, "4@500"), (4, "4@750")]
    assert last == {2: 500, 4: 750}
    bank.sent.clear()
    held.step(1000, {4: "4@1000"}, barrier=False)  # and the count starts again
    assert bank.sent == []


def test_a_release_sends_what_is_held_and_a_death_drops_it():
    bank, last = _Bank(), {7: 0}
    held = HeldFrames(bank, last, hold=True)
    held.step(250, {7: "7@250", 8: "8@250"}, barrier=False)
    held.step(500, {7: "7@500", 8: "8@500"}, barrier=False)
    held.send(7)  # before its Release: the OBU reads up to its last step sent
    assert bank.sent == [(7, "7@250"), (7, "7@500")] and last == {7: 500}
    held.send(7)
    held.drop(8)  # its OBU died: as the frames sent to a dead process, lost
    held.step(750, {}, barrier=True)
    assert bank.sent == [(7, "7@250"), (7, "7@500")] and 8 not in last


def test_without_holding_every_step_goes_at_once():
    bank, last = _Bank(), {}
    held = HeldFrames(bank, last, hold=False)
    held.step(250, {1: "1@250"}, barrier=False)
    assert bank.sent == [(1, "1@250")] and last == {1: 250}


def test_only_lockstep_with_barrier_acks_holds():
    assert holds_frames(CosimSettings())  # the defaults: lockstep, barrier acks
    assert not holds_frames(CosimSettings(mode="realtime"))  # each frame at its wall-clock time
    assert not holds_frames(CosimSettings(acks="every_step"))  # every step is a barrier step
