"""Where memory goes over a long run: tracemalloc snapshots on the simulated clock (debug, off by
default).

``OBU_TRACEMALLOC=DIR`` in the environment of an OBU host (``obu/cosim/host.py``; simbridge's
soak bench sets it for its own process too, ``bench/soak.py --tracemalloc DIR``) starts tracemalloc
and, every ``OBU_TRACEMALLOC_EVERY_S`` simulated seconds (default 600) from
``OBU_TRACEMALLOC_FROM_S`` on (default 0), appends to ``DIR/<label>-<pid>.txt`` the memory
tracemalloc sees in total and the allocation sites (file:line) that grew most since the first
snapshot, each after a full collection (the garbage in reference cycles it freed is reported
beside: memory that only waits for the collector is not a leak). What tracemalloc does not see
(zenoh's Rust heap, OpenSSL, free lists and arenas the allocator keeps) is the difference to the
RSS the bench samples.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import logging
import os
import tracemalloc
from pathlib import Path

ENV_DIR = "OBU_TRACEMALLOC"
ENV_EVERY_S = "OBU_TRACEMALLOC_EVERY_S"
ENV_FROM_S = "OBU_TRACEMALLOC_FROM_S"
ENV_FRAMES = "OBU_TRACEMALLOC_FRAMES"  # stack frames per allocation (1: file:line; more: who called)
TOP_SITES = 25

log = logging.getLogger(__name__)


class MemTrace:
    """Snapshots at simulated times ``from_s + k * every_s``; each report is a diff to the first."""

    def __init__(self, out_dir: Path, label: str, every_s: float = 600.0, from_s: float = 0.0,
                 frames: int = 1) -> None:
        self.path = out_dir / f"{label}-{os.getpid()}.txt"
        out_dir.mkdir(parents=True, exist_ok=True)
        self.every_s = every_s
        self._next_s = from_s
        self._first: tracemalloc.Snapshot | None = None
        self._key = "lineno" if frames <= 1 else "traceback"
        if not tracemalloc.is_tracing():
            tracemalloc.start(frames)

    def tick(self, t_s: float) -> None:
        """Call with the simulated time as often as convenient; snapshots only on the grid."""
        if t_s < self._next_s:
            return
        while self._next_s <= t_s:
            self._next_s += self.every_s
        # what is garbage in reference cycles, not yet collected, is told apart from what lives:
        # the snapshot is taken after a full collection, the totals before it (its own objects
        # are traced too, and would count as the process's)
        before, _ = tracemalloc.get_traced_memory()
        found = gc.collect()
        current, peak = tracemalloc.get_traced_memory()
        snap = tracemalloc.take_snapshot().filter_traces(
            (tracemalloc.Filter(False, tracemalloc.__file__),))
        lines = [f"t_s={t_s:.0f} traced_mb={current / 1e6:.2f} peak_mb={peak / 1e6:.2f} "
                 f"cyclic_garbage_mb={(before - current) / 1e6:.2f} ({found} objects)"]
        if self._first is None:
            self._first = snap
        else:
            for st in snap.compare_to(self._first, self._key)[:TOP_SITES]:
                lines.append(f"  {st.size_diff / 1e6:+8.3f} MB {st.count_diff:+8d} blocks "
                             f"(now {st.size / 1e6:7.3f} MB) {st.traceback}")
                if self._key == "traceback":
                    lines.extend(f"      {fr.strip()}" for fr in st.traceback.format()
                                 if fr.lstrip().startswith("File"))
        try:
            with self.path.open("a", encoding="utf-8") as f:
                f.write("\n".join(lines) + "\n")
        except OSError as exc:
            log.warning("memtrace: cannot write %s: %s", self.path, exc)


def from_env(label: str) -> MemTrace | None:
    """A MemTrace when ``OBU_TRACEMALLOC`` names a folder, else None (the normal case)."""
    out = os.environ.get(ENV_DIR)
    if not out:
        return None
    try:
        every_s = float(os.environ.get(ENV_EVERY_S, "600"))
        from_s = float(os.environ.get(ENV_FROM_S, "0"))
        frames = int(os.environ.get(ENV_FRAMES, "1"))
    except ValueError:
        log.warning("memtrace: %s / %s / %s not numbers: off", ENV_EVERY_S, ENV_FROM_S, ENV_FRAMES)
        return None
    if every_s <= 0.0 or frames < 1:
        return None
    return MemTrace(Path(out), label, every_s, from_s, frames)


@functools.cache
def _libc_malloc_trim() -> object | None:
    name = ctypes.util.find_library("c")
    try:
        return getattr(ctypes.CDLL(name), "malloc_trim", None) if name else None
    except OSError:
        return None


def give_back_free_memory() -> bool:
    """Collect Python's cycles and hand the C allocator's free pages back to the system (glibc's
    ``malloc_trim``; elsewhere only the collection). For a recycled host between its stations:
    what the last station freed in the many arenas of zenoh's threads otherwise stays resident and
    shows as growth over hours. True when malloc_trim released memory."""
    gc.collect()
    trim = _libc_malloc_trim()
    return bool(trim(0)) if callable(trim) else False


__all__ = ["MemTrace", "from_env", "give_back_free_memory"]
