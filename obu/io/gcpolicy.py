"""The cyclic garbage collector during a run (shell helper of the processes that run one).

CPython starts a young-generation collection every 700 net allocations of container objects,
every 10th of them also collects the middle generation and, now and then, the whole heap. A run
that keeps hundreds of OBU cores in one process (in-process mode, a fleet host) allocates short-lived
objects by the million (frames, samples, events, verdicts) beside a large, long-lived heap
(stores, caches): at 100 % equipment the collector took ~9 % of an in-process run's CPU and ~5 %
of a fleet host's, most of it walking live objects again, and its walks pushed the run's own data
out of the caches. Almost all of those objects die by reference counting long before a
collection, so collecting less often frees the same memory a little later.

``RUN_GEN0_THRESHOLD`` young allocations between collections (the middle and old thresholds left
as they are) roughly halve the collector's share; measured in docs/benchmarks.md ("The cyclic
garbage collector"). A young collection then takes some tens of milliseconds at 100 % equipment,
against a step of ~70 ms wall: larger thresholds would stall the lockstep for longer at a time.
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
