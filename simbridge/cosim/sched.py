"""How the OBU host processes of process mode are scheduled (shell helper of ``hosts``).

Each step simbridge writes four datagrams per vehicle, one ``sendto`` each, and every datagram
wakes the vehicle's OBU process; under the kernel's default policy a woken process may preempt the
sender, so simbridge's burst of a step is cut into as many context switches as there are
vehicles and it waits for CPU between its sends. ``SCHED_BATCH`` (``[cosim] host_sched =
"batch"``, the default; ``"normal"`` leaves the policy alone) is the same fair share without
wakeup preemption: a woken host runs on an idle core, or when the running task's slice ends.
What the OBUs read and write is unchanged (the lockstep orders it); only when they get the CPU.
The zygote gets the policy, so every host it forks inherits it; a started host gets it at start.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)

HOST_SCHED = ("normal", "batch")
_warned: set[str] = set()


def set_host_sched(pid: int, policy: str) -> None:
    """Give process ``pid`` the scheduling policy ``policy`` (one of ``HOST_SCHED``); where the
    system refuses it (another OS, a sandbox), a warning once and the default policy."""
    if policy == "normal":
        return
    try:
        os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError) as exc:
        if policy not in _warned:
            _warned.add(policy)
            log.warning("OBU hosts keep the default scheduling policy (SCHED_BATCH refused: %s)", exc)
