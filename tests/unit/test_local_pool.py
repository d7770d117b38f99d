"""The local process pool of sweeps and grids (``simbridge.sweep.local_pool``) works from a caller
with zenoh's runtime going, as a pytest worker has after a co-simulation ran in it.

A child forked from such a caller inherits zenoh objects whose runtime threads it does not have:
the first garbage collection that drops one waits for those threads forever (with the plain fork
pool, this test's tasks never return). The pool's workers come from a fresh forkserver instead.
"""

from __future__ import annotations

import gc
from concurrent.futures import TimeoutError as FutureTimeout

import pytest

from obu.io.radio import Router, open_client
from simbridge.sweep import local_pool


def _collect(i: int) -> int:
    gc.collect()
    return i * i


class _Cycle:
    """Holds zenoh objects in a reference cycle, so that only a garbage collection drops them."""


def test_the_pool_runs_tasks_from_a_caller_with_zenoh_sessions():
    router = Router()
    gc.disable()  # until the children exist: the garbage must reach them (the parent keeps it)
    held = _Cycle()
    held.me, held.session = held, open_client(router.endpoint)
    held.publisher = held.session.declare_publisher("test/pool")
    del held
    pool = local_pool(2)
    try:
        futures = [pool.submit(_collect, i) for i in range(4)]
        gc.enable()
        try:
            assert [f.result(timeout=30) for f in futures] == [0, 1, 4, 9]
        except FutureTimeout:
            for p in list(pool._processes.values()):  # a hung child must not keep pytest
                p.kill()
            pytest.fail("the pool's workers hang in a child forked from a caller with zenoh sessions")
    finally:
        gc.enable()
        pool.shutdown(wait=True, cancel_futures=True)
        gc.collect()  # (closes the client session)
        router.close()
