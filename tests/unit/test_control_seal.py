"""The control channel's seal and key (obu/cosim/control_seal.py, obu/io/control_key.py).

The expected tags are made here with ``hmac.new`` from the layout the module's docstring gives,
not with the module's own helpers."""

from __future__ import annotations

import hashlib
import hmac
import stat

import pytest

from obu.__main__ import main as obu_main
from obu.cosim import protocol as cp
from obu.cosim.control_seal import BridgeSeal, HostSeal, SealError, SupersededError, unseal
from obu.io import control_key
from simbridge.cosim.settings import CosimSettings
from simbridge.scenario import SCENARIO_DIR

KEY = bytes(range(32))  # the run's
NONCE = b"\x01\x02\x03\x04\x05\x06\x07\x08"


def _member(role: bytes, name: bytes) -> bytes:
    return hmac.new(KEY, b"jamfront-" + role + b"-key/v1\0" + name, hashlib.sha256).digest()


H1 = _member(b"host", b"h1")  # host h1's own key, as the docstring derives it


def _by_hand(key: bytes, direction: bytes, run: bytes, host: bytes, nonce: bytes, seq: int,
             body: bytes) -> bytes:
    header = nonce + seq.to_bytes(8, "big")
    mac = hmac.new(key, b"jamfront-control/v1\0" + direction + b"\0" + run + b"\0" + host + b"\0"
                   + header + body, hashlib.sha256).digest()
    return header + body + mac[:16]


def test_a_hosts_messages_are_sealed_as_the_layout_says():
    host = HostSeal(H1, "run1", "h1", NONCE)
    body = cp.Hello("h1", 42, 1).encode()
    assert host.up(body) == _by_hand(H1, b"up", b"run1", b"h1", NONCE, 1, body)
    assert host.up(body) == _by_hand(H1, b"up", b"run1", b"h1", NONCE, 2, body)
    bridge = BridgeSeal(KEY, "run1")  # simbridge holds the run's key and derives h1's
    assert bridge.host_key("h1") == H1
    bridge.take("h1", NONCE, 1, hello=True)
    down = cp.Shutdown("done").encode()
    assert bridge.down("h1", down) == _by_hand(H1, b"down", b"run1", b"h1", NONCE, 1, down)


def _pair() -> tuple[HostSeal, BridgeSeal]:
    return HostSeal(H1, "run1", "h1", NONCE), BridgeSeal(KEY, "run1")


def _take(bridge: BridgeSeal, host: str, data: bytes, *, hello: bool = False) -> bytes:
    nonce, seq, body = bridge.open(host, data)
    bridge.take(host, nonce, seq, hello=hello)
    return body


def test_up_messages_in_order_are_taken_and_a_replay_is_refused():
    host, bridge = _pair()
    hello, ack = host.up(b"hello"), host.up(b"ack")
    assert _take(bridge, "h1", hello, hello=True) == b"hello"
    assert _take(bridge, "h1", ack) == b"ack"
    for again in (ack, hello):
        with pytest.raises(SealError, match="played again"):
            _take(bridge, "h1", again, hello=again is hello)


def test_a_message_moved_altered_cut_or_of_another_key_does_not_open():
    host, bridge = _pair()
    data = host.up(b"x" * 20)
    for other_host, blob in [("h2", data), ("h1", data[:-1] + bytes([data[-1] ^ 1])),
                             ("h1", data[:20] + b"y" + data[21:]), ("h1", data[:31]), ("h1", b"")]:
        with pytest.raises(SealError):
            bridge.open(other_host, blob)
    with pytest.raises(SealError):
        BridgeSeal(KEY, "run2").open("h1", data)
    with pytest.raises(SealError):
        BridgeSeal(bytes(32), "run1").open("h1", data)
    with pytest.raises(SealError):  # an up message put on a down key
        unseal(H1, "down", "run1", "h1", data)
    assert isinstance(SealError("x"), cp.ProtocolError)  # counted where bad messages are


def test_only_a_hello_starts_a_new_process_of_a_host_id():
    old, bridge = _pair()
    _take(bridge, "h1", old.up(b"hello"), hello=True)
    new = HostSeal(H1, "run1", "h1", b"\x09" * 8)  # the host id's next process
    with pytest.raises(SealError, match="did not say Hello"):
        _take(bridge, "h1", new.up(b"ack"))
    _take(bridge, "h1", new.up(b"hello"), hello=True)
    with pytest.raises(SealError, match="did not say Hello"):  # the old process (or its replay)
        _take(bridge, "h1", old.up(b"late"), hello=True)


def test_down_messages_open_for_their_process_once():
    host, bridge = _pair()
    before = bridge.down("h1", b"too early")  # no Hello yet: no process can open it
    with pytest.raises(SealError, match="another process"):
        host.down(before)
    _take(bridge, "h1", host.up(b"hello"), hello=True)
    first, second = bridge.down("h1", b"assign"), bridge.down("h1", b"close")
    assert host.down(first) == b"assign" and host.down(second) == b"close"
    with pytest.raises(SealError, match="played again"):
        host.down(first)
    later = HostSeal(H1, "run1", "h1", b"\x0a" * 8)
    with pytest.raises(SealError, match="another process") as caught:  # what went to the earlier one
        later.down(bridge.down("h1", b"shutdown"))
    assert not isinstance(caught.value, SupersededError)  # (it took nothing yet: it may be the later)
    _take(bridge, "h1", later.up(b"hello"), hello=True)
    assert later.down(bridge.down("h1", b"assign")) == b"assign"
    with pytest.raises(SupersededError):  # the earlier process hears one for the later: not the host
        host.down(bridge.down("h1", b"close"))


def test_a_key_file_is_made_private_once_and_read_back(tmp_path):
    path = tmp_path / "sub" / "control.key"
    key = control_key.ensure_key(path)
    assert len(key) == 32 and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text() == key.hex() + "\n"
    assert control_key.ensure_key(path) == key == control_key.read_key(path).key


@pytest.mark.parametrize("text", ["", "zz" * 32, "ab" * 31, "ab" * 33])
def test_a_key_file_without_a_key_is_refused(tmp_path, text):
    path = tmp_path / "control.key"
    path.write_text(text)
    with pytest.raises(control_key.ControlKeyError, match="no control key"):
        control_key.read_key(path)


def test_a_missing_key_file_is_refused_by_a_reader(tmp_path):
    with pytest.raises(control_key.ControlKeyError, match="cannot read"):
        control_key.read_key(tmp_path / "none.key")


def test_the_key_path_follows_the_settings(tmp_path):
    assert CosimSettings().control_key_path(tmp_path) == tmp_path / "control.key"
    remote = CosimSettings.from_tree({"allow_remote": True})
    assert remote.control_key_path(tmp_path) == tmp_path / "tls" / "control.key"
    named = CosimSettings.from_tree({"allow_remote": True, "control_key_file": "/k/ck"})
    assert str(named.control_key_path(tmp_path)) == "/k/ck"


def test_a_node_without_the_key_cannot_join(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(control_key.ENV_VAR, raising=False)
    assert obu_main(["fleet", "--connect", "tcp/127.0.0.1:9"]) == 2
    assert "no control key" in capsys.readouterr().err
    assert obu_main(["fleet", "--connect", "tcp/127.0.0.1:9", "--control-key", str(tmp_path / "x")]) == 2
    assert "cannot read the control key" in capsys.readouterr().err
    monkeypatch.setenv(control_key.ENV_VAR, "not hex")
    argv = ["run", "--cosim-run", "r", "--host-id", "h1", "--zenoh-endpoint", "tcp/127.0.0.1:9"]
    assert obu_main(argv) == 2
    assert "OBU_CONTROL_KEY: no control key" in capsys.readouterr().err


@pytest.mark.parametrize("named", [True, False])
def test_a_run_with_a_broken_key_file_is_refused_before_its_folder_is_touched(tmp_path, capsys, named):
    from simbridge.__main__ import main as simbridge_main

    out = tmp_path / "run"
    bad = tmp_path / "bad.key" if named else out / "control.key"  # [cosim] control_key_file, the default
    (out / "events").mkdir(parents=True)
    before = {out / "events" / "obu-1.jsonl": "earlier\n", out / "trajectories.parquet": "earlier"}
    for path, text in before.items():
        path.write_text(text)
    bad.write_text("not a key\n")
    sets = ["--set", f'cosim.control_key_file="{bad}"'] if named else []
    code = simbridge_main(["run", str(SCENARIO_DIR / "paper.toml"), "--out", str(out), "--mode", "process",
                           "--no-progress", *sets])
    assert code == 2 and "control_key_file" in capsys.readouterr().err
    assert {path: path.read_text() for path in before} == before


def test_a_proof_answers_its_challenge_with_the_key():
    from obu.cosim.control_seal import proof

    challenge = bytes(range(16))
    by_hand = b"jamfront-router/v1" + (16).to_bytes(4, "big") + challenge + (2).to_bytes(4, "big") + b"r2"
    want = hmac.new(KEY, by_hand, hashlib.sha256).digest()[:16]
    assert proof(KEY, "router", challenge, b"r2") == want
    assert proof(KEY, "info", challenge, b"r2") != want
    assert proof(bytes(32), "router", challenge, b"r2") != want
    # no text of an attacker's choosing is proved: only a challenge of the asker's size
    for bad in (b"", challenge + b"\0", challenge[:15]):
        with pytest.raises(ValueError):
            proof(KEY, "router", bad, b"r2")


def test_a_hosts_own_key_speaks_for_it_alone():
    """A node holds only its host key: it cannot seal as another host, nor open what goes to one."""
    bridge = BridgeSeal(KEY, "run1")
    h2_with_h1s_key = HostSeal(H1, "run1", "h2", NONCE)
    with pytest.raises(SealError):
        bridge.open("h2", h2_with_h1s_key.up(b"hello"))
    h2 = HostSeal(_member(b"host", b"h2"), "run1", "h2", NONCE)
    _take(bridge, "h2", h2.up(b"hello"), hello=True)
    with pytest.raises(SealError):
        HostSeal(H1, "run1", "h2", NONCE).down(bridge.down("h2", b"assign"))
    # neither the run's key nor a router's is a host's
    assert _member(b"router", b"h1") != H1 != KEY


def test_member_key_files_are_written_private_read_back_and_kept_to_their_member(tmp_path):
    path = control_key.write_member_key(tmp_path / "node2.key", KEY, "host", "node2")
    node2 = _member(b"host", b"node2")
    assert path.read_text() == f"host node2 {node2.hex()}\n" and stat.S_IMODE(path.stat().st_mode) == 0o600
    ck = control_key.read_key(path)
    assert (ck.key, ck.role, ck.name, ck.own_name("host"), ck.own_name("router")) == (node2, "host", "node2",
                                                                                     "node2", "")
    assert ck.for_member("host", "node2") == node2
    with pytest.raises(control_key.ControlKeyError, match="host node2's, not host node3's"):
        ck.for_member("host", "node3")
    with pytest.raises(control_key.ControlKeyError, match="not the run's"):
        control_key.ensure_key(path)  # simbridge needs the run's key
    run = control_key.parse_key(KEY.hex(), "text")
    assert run.role == "" and run.for_member("router", "r2") == _member(b"router", b"r2")
    for bad in (f"guest node2 {node2.hex()}", f"host {node2.hex()}", f"host a b {node2.hex()}"):
        with pytest.raises(control_key.ControlKeyError, match="no control key"):
            control_key.parse_key(bad, "text")
    with pytest.raises(control_key.ControlKeyError, match="a word"):
        control_key.write_member_key(tmp_path / "x.key", KEY, "host", "two words")


def test_obu_tls_writes_the_members_own_key_and_finds_it_by_name(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(control_key.ENV_VAR, raising=False)
    d = tmp_path / "tls"
    assert obu_main(["tls", "--dir", str(d), "--name", "r2", "--role", "router"]) == 0
    assert obu_main(["tls", "--dir", str(d), "--name", "node2"]) == 0
    capsys.readouterr()
    run_key = control_key.read_key(d / "control.key").key
    for name, role in (("r2", "router"), ("node2", "host")):
        ck = control_key.find_key("", str(d), name)
        assert (ck.role, ck.name) == (role, name)
        label = f"jamfront-{role}-key/v1\0{name}".encode()
        assert ck.key == hmac.new(run_key, label, hashlib.sha256).digest()
    assert control_key.find_key("", str(d), "other").role == ""  # no NAME.key: the run's
    assert obu_main(["tls", "--dir", str(d), "--name", "control"]) == 2  # its NAME.key: the run's file
    assert "the run's key is control.key" in capsys.readouterr().err
    assert control_key.read_key(d / "control.key").key == run_key and not (d / "control.pem").exists()
