"""A signed run with a joined host (``obu fleet --connect``, as from another machine): the host's
credentials come sealed to its own X25519 key in the Assign (obu/cosim/credbox.py), not as a file;
its event logs equal the in-process run's, byte for byte; another client of the router that
subscribes to the control keys sees every Assign, and opens none of them."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from obu.cosim import protocol as cp
from obu.cosim.control_seal import HEADER_BYTES, TAG_BYTES
from obu.cosim.credbox import CredentialBoxError, HostKey
from obu.io import control_key
from obu.io.radio import open_client
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario
from simbridge.security import security_counts

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=90",
         "equipment.alpha=0.1", "security.salt=jamfront-test-salt-not-secret"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


class Snooper:
    """Another client of the router, without the control key: subscribes to every control key,
    keeps what it hears, and plays a mesh router that never answers (a token alone: before the
    routers' proofs simbridge ended the run when it did not answer), one whose name no router can
    have (it ended the run with a ProtocolError), one that answers without the key, and a second
    run's info (before the info's proof a node refused to join: several runs)."""

    def __init__(self, endpoint: str) -> None:
        self.samples: list[tuple[str, bytes]] = []
        self._endpoint = endpoint
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():  # simbridge's router is not up yet: try again
            try:
                session = open_client(self._endpoint)
                break
            except Exception:
                time.sleep(0.2)
        else:
            return
        sub = session.declare_subscriber(
            "cosim/**", lambda s: self.samples.append((str(s.key_expr), s.payload.to_bytes())))
        fake_info = json.dumps({"run": "f00d", "road": "other", "margin_m": 1.0, "close_timeout_s": 1.0,
                                "idle_timeout_s": 1.0}).encode()
        fakes = [session.liveliness().declare_token("cosim/_routers/silent"),
                 session.liveliness().declare_token("cosim/_routers/ spaced"),  # a name no router has
                 session.liveliness().declare_token("cosim/_routers/keyless"),
                 session.declare_queryable("cosim/_routers/keyless",
                                           lambda q: q.reply(q.key_expr, bytes(16))),
                 session.declare_queryable("cosim/f00d/info", lambda q: q.reply(q.key_expr, fake_info))]
        self._stop.wait()
        for ent in (sub, *fakes):
            ent.undeclare()
        session.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def _node(tmp_path: Path, name: str, port: int, key: Path) -> subprocess.Popen:
    log = (tmp_path / f"{name}.log").open("wb")
    return subprocess.Popen([sys.executable, "-m", "obu", "--log-level", "INFO", "fleet", "--connect",
                             f"tcp/127.0.0.1:{port}", "--host-id", name, "--control-key", str(key)],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT)


def test_a_joined_host_in_a_signed_run_gets_sealed_credentials(tmp_path):
    p1 = _free_port()
    key, wrong = tmp_path / "control.key", tmp_path / "other.key"
    sets = [*SHORT, "cosim.can_base_port=0", f"cosim.router_port={p1}",
            "cosim.joined_hosts=1", "cosim.fleet_hosts=0", f'cosim.control_key_file="{key}"']
    scenario = load_scenario(SCENARIO_DIR / "paper.toml", sets)
    assert scenario.obu_config().secured
    inproc = run_inprocess(scenario, tmp_path / "inprocess", progress=False)
    control_key.ensure_key(key)
    control_key.ensure_key(wrong)
    # beside the node: one with another key, which must get no station (and so no credentials)
    nodes = [_node(tmp_path, "node2", p1, key), _node(tmp_path, "rogue", p1, wrong)]
    snoop = Snooper(f"tcp/127.0.0.1:{p1}")
    try:
        cosim.run_fleet(scenario, tmp_path / "joined", progress=False)
    finally:
        snoop.stop()
        for node in nodes:
            if node.poll() is None:
                node.terminate()
            node.wait(timeout=10)
    info = json.loads((tmp_path / "joined" / "cosim.json").read_text())
    assert info["faults"] == [] and [h for h, v in info["hosts"].items() if v["joined"]] == ["node2"]
    # the node with another key found no run: the run's info did not prove itself to it
    assert "joining co-simulation" not in (tmp_path / "rogue.log").read_text()
    assert "joining co-simulation" in (tmp_path / "node2.log").read_text()
    assert info["hosts"]["node2"]["assigned"] >= 10
    logs = _logs(tmp_path / "joined")
    assert len(logs) >= 10 and logs == _logs(tmp_path / "inprocess")
    assert security_counts(tmp_path / "joined") == security_counts(tmp_path / "inprocess", inproc.counters)
    # what the other client heard: Assigns with a sealed box and no file, which its key cannot open
    assigns = []
    for key, payload in snoop.samples:
        try:
            msg = cp.decode(payload[HEADER_BYTES:-TAG_BYTES])  # sealed, not encrypted
        except cp.ProtocolError:
            continue
        if isinstance(msg, cp.Assign):
            assigns.append((key, msg))
    assert len(assigns) >= 5, f"the snooper heard {len(snoop.samples)} samples"
    mine = HostKey()
    for key, a in assigns:
        assert a.credentials_path == "" and len(a.credentials_box) > 200
        assert b'"key"' not in a.credentials_box
        with pytest.raises(CredentialBoxError):
            mine.open(a.credentials_box, key.split("/")[1], a.station, "node2")
