"""Shared test fixtures: headless plotting, and no python-can virtual channel may outlive a test."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest


@pytest.fixture(autouse=True)
def _no_virtual_can_channel_left_open():
    """Like python-can's own suite: a test that leaves a virtual bus open fails."""
    from can.interfaces import virtual

    before = set(virtual.channels)
    yield
    leaked = set(virtual.channels) - before
    if leaked:
        with virtual.channels_lock:
            for ch in leaked:
                virtual.channels.pop(ch, None)
        pytest.fail(f"test left python-can virtual channel(s) open: {sorted(map(str, leaked))}")
