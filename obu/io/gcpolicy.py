"""The cyclic garbage collector during a run (shell helper of the processes that run one).

CPython collects its young generation every 700 net allocations of container objects, and with
every tenth of those the middle one, now and then the whole heap. A process that keeps hundreds
of OBU cores (in-process mode, a fleet host) allocates short-lived objects by the million
(frames, samples, events, verdicts) beside a large, long-lived heap (stores, caches): the
collector then walks live objects again and again, and its walks push the run's own data out of
the caches. Almost all of those objects die by reference counting long before a collection, so
collecting less often frees the same memory a little later.

``RUN_GEN0_THRESHOLD`` allocations between young collections (the middle and old thresholds as
they are): a young collection then takes some tens of milliseconds at 100 % equipment, against a
lockstep step of ~70 ms of wall time; a larger threshold would stall the lockstep for longer at a
time. The figures: docs/benchmarks.md, "the cyclic garbage collector".
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

RUN_GEN0_THRESHOLD = 20_000


@contextlib.contextmanager
def collecting_less() -> Iterator[None]:
    """Within the block, young collections only every ``RUN_GEN0_THRESHOLD`` allocations (never
    more often than before); the thresholds before it are restored after it."""
    before = gc.get_threshold()
    gc.set_threshold(max(before[0], RUN_GEN0_THRESHOLD), *before[1:])
    try:
        yield
    finally:
        gc.set_threshold(*before)


__all__ = ["RUN_GEN0_THRESHOLD", "collecting_less"]
