"""Who proves what with the members' keys (obu/cosim/mesh.py, obu/cosim/commands.py): the run's
info answers with the key of the member that asks; a node takes its host id and key from its own
key file. The expected keys and proofs are made here with ``hmac`` from the documented layouts."""

from __future__ import annotations

import argparse
import hashlib
import hmac

import pytest

from obu.cosim import commands, mesh
from obu.io import control_key

RUN_KEY = bytes(range(32))
CHALLENGE = bytes(range(100, 116))
INFO = b'{"run": "r1"}'


def _member(role: str, name: str) -> bytes:
    return hmac.new(RUN_KEY, f"jamfront-{role}-key/v1\0{name}".encode(), hashlib.sha256).digest()


def _proof(key: bytes, challenge: bytes, info: bytes) -> bytes:
    data = (b"jamfront-info/v1" + len(challenge).to_bytes(4, "big") + challenge
            + len(info).to_bytes(4, "big") + info)
    return hmac.new(key, data, hashlib.sha256).digest()[:16]


class _Query:
    def __init__(self, payload: bytes) -> None:
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()
        self.key_expr = "cosim/r1/info"
        self.replies: list[bytes] = []

    def reply(self, _key: str, data: bytes) -> None:
        self.replies.append(data)


@pytest.mark.parametrize(("asked", "key"), [(b"", RUN_KEY), (b"host/node2", _member("host", "node2")),
                                            (b"router/r2", _member("router", "r2")),
                                            ("host/nœud".encode(), _member("host", "nœud"))])
def test_the_run_info_is_proved_with_the_key_of_the_member_that_asks(asked, key):
    q = _Query(CHALLENGE + asked)
    mesh.info_answer(INFO, RUN_KEY)(q)
    assert q.replies == [INFO + _proof(key, CHALLENGE, INFO)]


@pytest.mark.parametrize("asked", [b"host/", b"/node2", b"guest/node2", b"host/a/b", b"host/*", b"host/a b",
                                   b"host/\xff", b"node2", b"host/ node2"])
def test_a_query_that_names_no_member_gets_no_answer(asked):
    for payload in (CHALLENGE + asked, b"", CHALLENGE[:15]):
        q = _Query(payload)
        mesh.info_answer(INFO, RUN_KEY)(q)
        assert q.replies == []




def _fleet_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    commands.add_arguments(p)
    return p.parse_args(["--connect", "tcp/127.0.0.1:9", *argv])


def test_a_node_takes_its_host_id_and_key_from_its_own_key_file(tmp_path, monkeypatch):
    monkeypatch.delenv(control_key.ENV_VAR, raising=False)
    own = control_key.write_member_key(tmp_path / "node2.key", RUN_KEY, "host", "node2")
    opts = commands.options_from_args(_fleet_args("--control-key", str(own)), fleet=True, capacity=10)
    assert (opts.host_id, opts.control_key) == ("node2", _member("host", "node2"))
    with pytest.raises(control_key.ControlKeyError, match="host node2's, not host node3's"):
        commands.options_from_args(_fleet_args("--control-key", str(own), "--host-id", "node3"), fleet=True,
                                   capacity=10)
    router = control_key.write_member_key(tmp_path / "r2.key", RUN_KEY, "router", "r2")
    with pytest.raises(control_key.ControlKeyError, match="router r2's"):
        commands.options_from_args(_fleet_args("--control-key", str(router), "--host-id", "r2"), fleet=True,
                                   capacity=10)
    # found in --tls-dir by its name, beside the run's key, which it is not given
    control_key.write_member_key(tmp_path / "node4.key", RUN_KEY, "host", "node4")
    (tmp_path / "control.key").write_text(RUN_KEY.hex() + "\n")
    opts = commands.options_from_args(_fleet_args("--tls-dir", str(tmp_path), "--tls-name", "node4"),
                                      fleet=True, capacity=10)
    assert (opts.host_id, opts.control_key) == ("node4", _member("host", "node4"))


def test_a_node_with_the_runs_key_derives_the_key_of_its_host_id(tmp_path, monkeypatch):
    monkeypatch.delenv(control_key.ENV_VAR, raising=False)
    run = tmp_path / "control.key"
    run.write_text(RUN_KEY.hex() + "\n")
    named = commands.options_from_args(_fleet_args("--control-key", str(run), "--host-id", "n7"), fleet=True,
                                       capacity=10)
    assert named.control_key == _member("host", "n7")
    anon = commands.options_from_args(_fleet_args("--control-key", str(run)), fleet=True, capacity=10)
    assert anon.host_id.startswith("j") and len(anon.host_id) == 9
    assert anon.control_key == _member("host", anon.host_id)
