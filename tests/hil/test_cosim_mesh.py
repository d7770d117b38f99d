"""A co-simulation over a chain of three zenoh routers on loopback ports, as over three machines.

simbridge's router R1 <- R2 (``obu router``) <- R3 (``obu router``, or the router inside ``obu
fleet --router``); one fleet host started by simbridge on R1 and one joined ``obu fleet
--connect`` node on each of R2 and R3, their vehicles' CAN frames over zenoh
(``obu/io/zenoh_can.py``). The event logs are those of the same run on one
router, byte for byte. A joined host killed mid-run is survived (a fault in cosim.json); a cut link
between two routers ends the run with a clear fault, not a hang. All inside the session's private
network namespace (tests/netns.py), loopback only.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from obu.__main__ import main as obu_main
from obu.io import control_key
from simbridge import cosim
from simbridge.cosim.bridge import Bridge
from simbridge.scenario import SCENARIO_DIR, load_scenario

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=90",
         "equipment.alpha=0.1"]
ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scenario(*extra: str):
    return load_scenario(SCENARIO_DIR / "paper.toml",
                         [*SHORT, "cosim.can_base_port=0", *extra])


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


class Procs:
    """The routers and nodes a test starts, each logging to its own file; all ended at the end."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.log_dir / f"{name}.log").open("wb")
        p = subprocess.Popen([sys.executable, "-m", "obu", "--log-level", "INFO", *args], stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT)
        self.procs[name] = p
        return p

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class CutLink:
    """A TCP relay on loopback between two routers; ``cut`` closes every connection and the
    listener, as a failed network link would."""

    def __init__(self, target_port: int) -> None:
        self.port = _free_port()
        self._target = target_port
        self._lsock = socket.create_server(("127.0.0.1", self.port))
        self._socks: list[socket.socket] = []
        self._cut = False
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while not self._cut:
            try:
                a, _ = self._lsock.accept()
            except OSError:
                return
            try:
                b = socket.create_connection(("127.0.0.1", self._target))
            except OSError:  # the router behind is not up yet: the caller retries
                a.close()
                continue
            with self._lock:
                if self._cut:  # cut while this connection was being made
                    a.close()
                    b.close()
                    return
                self._socks += [a, b]
            for src, dst in ((a, b), (b, a)):
                threading.Thread(target=self._pipe, args=(src, dst), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass

    def cut(self) -> None:
        with self._lock:
            self._cut = True
        self._lsock.close()
        for s in self._socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()


@pytest.fixture(scope="module")
def one_router_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("one-router")
    cosim.run_fleet(_scenario(f"cosim.router_port={_free_port()}"), out, progress=False)
    return out


def test_three_routers_over_tls_give_the_event_logs_of_one_router(tmp_path, one_router_run):
    certs = tmp_path / "tls"
    for name, role in (("r2", "router"), ("node2", "host"), ("node3", "host")):
        # a certificate and the member's own control key, NAME.key: each finds its own in --tls-dir
        # (and node3's router proves itself with node3's host key)
        assert obu_main(["tls", "--dir", str(certs), "--name", name, "--role", role]) == 0
    p1, p2, p3 = _free_port(), _free_port(), _free_port()
    remote = ["--allow-remote", "--tls-dir", str(certs)]
    procs = Procs(tmp_path)
    try:
        procs.start("r2", "router", "--listen", f"tls/127.0.0.1:{p2}", "--connect", f"tls/127.0.0.1:{p1}",
                    "--name", "r2", *remote)
        procs.start("node2", "fleet", "--connect", f"tls/127.0.0.1:{p2}", *remote, "--tls-name", "node2")
        # the third router inside the third node's host process
        procs.start("node3", "fleet", "--router", "--listen", f"tls/127.0.0.1:{p3}", "--connect",
                    f"tls/127.0.0.1:{p2}", *remote, "--tls-name", "node3")
        out = tmp_path / "mesh"
        cosim.run_fleet(_scenario(f"cosim.router_port={p1}", "cosim.joined_hosts=2",
                                  "cosim.allow_remote=true", f'cosim.tls_dir="{certs}"'), out, progress=False)
    finally:
        procs.stop()
    info = json.loads((out / "cosim.json").read_text())
    assert info["faults"] == [] and info["router_endpoint"] == f"tls/127.0.0.1:{p1}"
    joined = {h: v for h, v in info["hosts"].items() if v["joined"]}
    assert len(joined) == 2 and all(v["assigned"] > 0 for v in info["hosts"].values()), info["hosts"]
    # the OBUs' output frames (over zenoh from the joined nodes, each bus bound to its OBU at Ready)
    ref_counters = json.loads((one_router_run / "cosim.json").read_text())["counters"]
    assert info["counters"]["obu_frames_rejected"] == 0 and info["obu_frames_rejected_by_reason"] == {}
    assert info["counters"]["obu_frames_received"] == ref_counters["obu_frames_received"] > 0
    ref = _logs(one_router_run)
    assert len(ref) >= 10
    logs = _logs(out)
    assert logs.keys() == ref.keys()
    for name in ref:
        assert logs[name] == ref[name], f"{name} differs from the one-router run"


def _wait_t(bridge: Bridge, t_s: float, thread: threading.Thread, errors: list[BaseException],
            timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while bridge.t_s < t_s:
        assert thread.is_alive() and time.monotonic() < deadline, f"the run did not get there: {errors}"
        time.sleep(0.05)


def test_a_killed_node_is_survived_and_a_cut_link_ends_the_run(tmp_path):
    p1, p2, p3 = _free_port(), _free_port(), _free_port()
    procs = Procs(tmp_path)
    errors: list[BaseException] = []
    try:
        key = tmp_path / "control.key"
        run_key = control_key.ensure_key(key)
        own = {name: str(control_key.write_member_key(tmp_path / f"{name}.key", run_key, role, name))
               for name, role in (("r2", "router"), ("node2", "host"))}
        # r2 and node2 with keys of their own (the name from the key), r3 and node3 with the run's
        procs.start("r2", "router", "--listen", f"tcp/127.0.0.1:{p2}", "--connect", f"tcp/127.0.0.1:{p1}",
                    "--control-key", own["r2"])
        link = CutLink(p2)
        procs.start("r3", "router", "--listen", f"tcp/127.0.0.1:{p3}", "--connect",
                    f"tcp/127.0.0.1:{link.port}", "--name", "r3", "--control-key", str(key))
        node2 = procs.start("node2", "fleet", "--connect", f"tcp/127.0.0.1:{p2}",
                            "--control-key", own["node2"])
        procs.start("node3", "fleet", "--connect", f"tcp/127.0.0.1:{p3}", "--host-id", "node3",
                    "--control-key", str(key))
        out = tmp_path / "run"
        # long enough that the run is still going when the cut is noticed (the cut ends it, not the clock)
        sc = _scenario(f"cosim.router_port={p1}", "cosim.joined_hosts=2", "traffic.duration_s=600",
                       f'cosim.control_key_file="{key}"')
        bridge = Bridge(sc, out, fleet=True, progress=False)

        def run() -> None:
            try:
                bridge.run()
            except BaseException as exc:
                errors.append(exc)

        thread = threading.Thread(target=run, daemon=True)  # a hang must not keep pytest
        thread.start()
        _wait_t(bridge, 30.0, thread, errors)
        first_assigned = bridge.hosts["node2"].assigned
        node2.kill()  # one node's host dies
        _wait_t(bridge, 50.0, thread, errors)  # ... and the run goes on
        procs.start("node2-again", "fleet", "--connect", f"tcp/127.0.0.1:{p2}", "--host-id", "node2",
                    "--control-key", own["node2"])  # ... and it comes back under its name
        deadline = time.monotonic() + 60
        while not ((again := bridge.hosts.get("node2")) is not None and again.stations and not again.dead):
            assert thread.is_alive() and time.monotonic() < deadline, f"node2 got no vehicle again: {errors}"
            time.sleep(0.05)
        cut_at = time.monotonic()
        link.cut()
        thread.join(timeout=30)
        assert not thread.is_alive(), "the run hangs after the cut"
        ended_after_s = time.monotonic() - cut_at
    finally:
        procs.stop()
    info = json.loads((out / "cosim.json").read_text())
    assert len(errors) == 1 and "router r3 of the mesh is gone" in str(errors[0]), errors
    kinds = [f["kind"] for f in info["faults"]]
    died = [f for f in info["faults"] if f["kind"] == "host_died"]
    assert died and died[0]["host"] == "node2" and 30.0 <= died[0]["t_s"] < 50.0, info["faults"]
    # both processes' vehicles, the second one counted as a rejoin
    assert 0 < first_assigned < info["hosts"]["node2"]["assigned"], (first_assigned, info["hosts"])
    assert info["hosts"]["node2"]["rejoins"] == 1 and info["hosts"]["node3"]["rejoins"] == 0
    assert "router_lost" in kinds and info["ended_early"], kinds
    # the loss is noticed on the wall clock (zenoh's link lease), while the lockstep run goes on at
    # tens of times real time: bound the wall time after the cut, and check the run ended before its end
    assert info["sim_s"] < 600.0 and ended_after_s < 30.0
    assert os.path.exists(out / "events")
