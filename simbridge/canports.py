"""The udp_multicast ports a run's vehicle buses use, reserved in blocks (shell helper of
``simbridge.canbus``).

python-can sets SO_REUSEADDR/SO_REUSEPORT, so the kernel lets two runs bind the same port and
hear each other's frames. ``PortBlocks`` therefore reserves the ports a run uses in blocks, each
held by an ``fcntl.flock`` on a lock file for the life of the bank.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path

from obu.io.canio import BusOpenError

__all__ = ["AUTO_PORTS", "BLOCK_PORTS", "LOCK_DIR_NAME", "PortBlocks", "PortsInUseError"]

BLOCK_PORTS = 256                 # ports are reserved in aligned blocks of this many
AUTO_PORTS = (20000, 40000)       # where automatic blocks are taken from
LOCK_DIR_NAME = "simbridge-can-ports"  # under the temporary directory, shared by all users


class PortsInUseError(BusOpenError):
    """Another run holds the udp_multicast ports this one was told to use."""


class PortBlocks:
    """The udp_multicast ports of one run: slot -> port, reserved block by block on first use.

    ``base_port`` > 0: slot s uses port ``base_port + s`` (the blocks it touches are locked; one
    held by another run is ``PortsInUseError``). ``base_port`` = 0: slots fill free blocks of
    ``AUTO_PORTS``, in ascending order. Locks are ``flock``s on ``<lock_dir>/<first port>.lock``,
    released by ``close`` (or by the kernel when the process dies)."""

    def __init__(self, base_port: int = 0, *, lock_dir: str | Path | None = None,
                 auto: tuple[int, int] = AUTO_PORTS, block: int = BLOCK_PORTS) -> None:
        self.base_port = base_port
        self._auto = auto
        self._block = block
        self._dir = Path(lock_dir) if lock_dir is not None else Path(tempfile.gettempdir()) / LOCK_DIR_NAME
        self._held: dict[int, int] = {}   # block's first port -> lock fd
        self._taken: set[int] = set()      # every block held at some time (for the run's report)
        self._auto_blocks: list[int] = []  # automatic mode: the blocks taken, in slot order

    @property
    def blocks(self) -> list[int]:
        """First ports of the blocks this run held, ascending (also after ``close``)."""
        return sorted(self._taken)

    def _lock(self, first: int) -> bool:
        if first in self._held:
            return True
        if not self._dir.is_dir():
            self._dir.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(OSError):  # shared by every user of the machine
                self._dir.chmod(0o1777)
        fd = os.open(self._dir / f"{first}.lock", os.O_RDONLY | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        self._held[first] = fd
        self._taken.add(first)
        return True

    def port(self, slot: int) -> int:
        if self.base_port:
            port = self.base_port + slot
            first = port - port % self._block
            if not self._lock(first):
                raise PortsInUseError(f"udp_multicast ports {first}..{first + self._block - 1} are in use by "
                                 f"another run (lock {self._dir / f'{first}.lock'})")
            return port
        k, offset = divmod(slot, self._block)
        while len(self._auto_blocks) <= k:
            self._auto_blocks.append(self._free_block())
        return self._auto_blocks[k] + offset

    def _free_block(self) -> int:
        lo, hi = self._auto
        for first in range(lo - lo % self._block, hi, self._block):
            if first >= lo and first not in self._held and self._lock(first):
                return first
        raise PortsInUseError(f"no free block of {self._block} udp_multicast ports in {lo}..{hi}")

    def close(self) -> None:
        for fd in self._held.values():
            os.close(fd)  # closing the only descriptor releases its flock
        self._held.clear()
