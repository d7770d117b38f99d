"""Shared test fixtures: headless plotting, no python-can virtual channel may outlive a test, and
the private network namespace of the HIL tests.

At start-up, while pytest is still single-threaded, the whole test session moves into a private
network namespace (``tests/netns.py``: loopback up, multicast routed on lo), so every socket a
test or its subprocesses open (udp_multicast CAN, zenoh on 127.0.0.1) stays inside it. Every HIL
test asks for the ``private_netns`` fixture, which checks that this worked: if it did not, the
test runs on the host (hop_limit=0, zenoh on 127.0.0.1) and the session says so once; under
``CI=true`` a missing namespace fails the test instead. ``JAMFRONT_NETNS=host`` skips the
namespace on purpose (then the HIL tests say why they run on the host).
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest

from tests import netns

log = logging.getLogger(__name__)
_NETNS: dict[str, str | None] = {"unavailable": None, "announced": None}


def pytest_configure(config: pytest.Config) -> None:
    if netns.in_private_netns():
        return
    if os.environ.get(netns.ENV_FLAG) == "host":
        _NETNS["unavailable"] = f"{netns.ENV_FLAG}=host was set"
        return
    try:
        netns.enter_private_netns()
    except (netns.NetnsError, OSError) as exc:
        _NETNS["unavailable"] = str(exc)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """One fixture for every HIL test: a test in tests/hil/ or marked ``hil`` without it is a
    collection error."""
    hil_dir = Path(__file__).resolve().parent / "hil"

    def is_hil(it: pytest.Item) -> bool:
        return it.get_closest_marker("hil") is not None or hil_dir in Path(str(it.path)).resolve().parents

    missing = [it.nodeid for it in items
               if is_hil(it) and "private_netns" not in getattr(it, "fixturenames", ())]
    if missing:
        raise pytest.UsageError("HIL tests without the private_netns fixture: " + ", ".join(missing))


@pytest.fixture(scope="session")
def private_netns() -> str:
    """Where this session's sockets live: "private" (a network namespace of its own) or "host"."""
    reason = _NETNS["unavailable"]
    if reason is None:
        assert netns.in_private_netns() and netns.interfaces() == ["lo"], netns.interfaces()
        return "private"
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true: the HIL tests must run in a private network namespace, but: {reason}")
    _NETNS["announced"] = reason
    log.warning("HIL tests run on the host (hop_limit=0, zenoh on 127.0.0.1): %s", reason)
    return "host"


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    if _NETNS["announced"] is not None:
        terminalreporter.write_line(
            f"HIL tests ran on the host, not in a private network namespace: {_NETNS['announced']}",
            yellow=True)


# the short propagation run (6 km, alpha 0.1, a dummy message source at 3 km) several test modules read
PROPAGATION_SHORT_SETS = ["road.length_m=6000", "obu.detector.dummy_at_x_m=3000", "experiment.alphas=[0.1]",
                          "experiment.min_messages=25", "experiment.warmup_s=250"]


@pytest.fixture(scope="session")
def propagation_short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run folder of config/scenarios/propagation.toml with ``PROPAGATION_SHORT_SETS``, in-process,
    with its figures: one run (about 40 s) for every test that reads it; none of them writes to it.
    Under pytest-xdist the workers share it: the first to ask makes it under a file lock in the
    session's common temporary folder, the others wait for it and read it."""
    from simbridge.__main__ import main as simbridge_main

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # (each worker's basetemp is a folder of the session's)
    out, done = base / "propagation-short-shared", base / "propagation-short-shared.done"
    with open(base / "propagation-short-shared.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)  # what a worker that failed left
            args = ["run", "config/scenarios/propagation.toml", "--out", str(out), "--mode", "inprocess",
                    "--no-progress"]
            for s in PROPAGATION_SHORT_SETS:
                args += ["--set", s]
            assert simbridge_main(args) == 0
            done.touch()
    return out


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
