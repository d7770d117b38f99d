"""The vehicles' CAN frames between two barrier steps, held back and sent in bursts (shell).

In lockstep, nothing waits for the frames of a step that is not a barrier step
(``obu.cosim.protocol.ack_due``): an OBU works through them in its own time, and no OBU output
reaches the traffic. Sent step by step, they wake each OBU process once a step, for four frames.
Held back for up to ``HOLD_STEPS`` steps (and up to the next barrier step) and then sent vehicle
by vehicle, an OBU wakes about once for all of them. The frames, their order on each bus and what
each OBU computes are the same (the frames carry simulated time), so are the event logs
(tests/hil/test_cosim_barrier_steps.py).

A frame is held only in lockstep (in real time each goes at its step's wall-clock time) and is
sent before the vehicle's ``Release`` (its OBU reads up to the last step it was sent). A
vehicle whose OBU died loses what was held for it, as the frames sent to a dead process are lost.
"""

from __future__ import annotations

from typing import Any


def holds_frames(settings: Any) -> bool:
    """Whether a run holds its frames between barrier steps: in lockstep with barrier acks (with
    ``acks = "every_step"`` every step is a barrier step)."""
    return settings.mode == "lockstep" and settings.acks == "barrier"


# at most this many steps held: an OBU then wakes once for up to three steps' frames and still
# works on them while simbridge makes the next (holding all steps between two barrier steps
# lost that overlap: fleet mode at 3 %, wall 1.19 x)
HOLD_STEPS = 3


class HeldFrames:
    """Per vehicle, the steps not yet sent: (t_ms, the bank's step frames), oldest first.
    ``last_sent`` (vid -> t_ms of the last step sent) is the bridge's, kept up to date here."""

    def __init__(self, bank: Any, last_sent: dict[int, int], hold: bool) -> None:
        self._bank = bank
        self._last_sent = last_sent
        self.hold = hold  # False: every step's frames go at once (real time, or acks at every step)
        self._held: dict[int, list[tuple[int, Any]]] = {}
        self._steps = 0

    def step(self, t_ms: int, frames: dict[int, Any], barrier: bool) -> None:
        """This step's frames (vid -> the bank's step frames), held; at a barrier step or the
        ``HOLD_STEPS``-th step held, everything held goes, vehicle by vehicle: at a barrier step
        those with no frame this step first (ascending vid), then this step's in their order."""
        for vid, step in frames.items():
            self._held.setdefault(vid, []).append((t_ms, step))
        self._steps += 1
        if self.hold and not barrier:
            if self._steps < HOLD_STEPS:
                return
            frames = {}  # (all of it in ascending vid)
        self._steps = 0
        for vid in [*sorted(self._held.keys() - frames.keys()), *frames]:
            self.send(vid)

    def send(self, vid: int) -> None:
        """What is held for the vehicle, now (before its Release, or at a barrier step)."""
        for t_ms, step in self._held.pop(vid, ()):
            self._bank.send(vid, step)
            self._last_sent[vid] = t_ms

    def flush(self) -> None:
        """Everything held, now, vehicle by vehicle in ascending vid (also when a run ends early:
        its OBUs may still read it)."""
        for vid in sorted(self._held):
            self.send(vid)

    def drop(self, vid: int) -> None:
        """The vehicle's OBU died: what was held for it is lost."""
        self._held.pop(vid, None)
