"""Remote zenoh endpoints: refused unless allowed, then TLS only (mutual authentication with the
run's CA), checked on loopback; the python-can interface for CAN frames over zenoh."""

from __future__ import annotations

import collections
import datetime as dt
import hashlib
import hmac
import json
import logging
import select
import time

import can
import pytest
from cryptography import x509

from obu.io import canio, radio, tls
from obu.io.zenoh_can import ZenohCanBus, can_key, check_can_channel
from obu.wire.keyspace import ProtocolError


@pytest.fixture(autouse=True)
def _fresh_warning(monkeypatch):
    monkeypatch.setattr(radio, "_remote_warned", False)


@pytest.mark.parametrize("ep", ["tls/10.0.0.1:7447", "tls/node2.example:7447", "tcp/10.0.0.1:7447",
                                "tls/0.0.0.0:7447"])
def test_remote_endpoints_need_allow_remote(ep):
    with pytest.raises(radio.RadioError, match=r"only 127\.0\.0\.1"):
        radio.check_endpoint(ep)


def test_remote_links_are_tls_only_and_warned_once(caplog):
    with pytest.raises(radio.RadioError, match="must be tls"):
        radio.check_endpoint("tcp/10.0.0.1:7447", allow_remote=True)
    with caplog.at_level(logging.WARNING, logger="obu.io.radio"):
        assert radio.check_endpoint("tls/10.0.0.1:7447", allow_remote=True) == "tls/10.0.0.1:7447"
        radio.check_endpoint("tls/[fd00::1]:7447", allow_remote=True)
    assert [r.levelno for r in caplog.records] == [logging.WARNING]  # once per process
    # allowed remote: a loopback tcp endpoint in the same session is refused too (all links TLS)
    with pytest.raises(radio.RadioError, match="every link is tls"):
        radio.zenoh_config("router", listen=["tcp/127.0.0.1:7447"], allow_remote=True)
    with pytest.raises(radio.RadioError, match="certificates"):
        radio.zenoh_config("client", connect=["tls/127.0.0.1:7447"])


def test_tls_config_is_mutual(tmp_path):
    files = tls.issue(tmp_path, "client")
    c = radio.zenoh_config("client", connect=["tls/10.0.0.1:7447"], tls=files, allow_remote=True)
    t = json.loads(c.get_json("transport/link/tls"))
    assert t["enable_mtls"] is True and t["verify_name_on_connect"] is True
    assert t["root_ca_certificate"] == str(files.ca) and t["connect_certificate"] == str(files.cert)


def test_certificates_of_the_run_ca(tmp_path):
    now = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    files = tls.issue(tmp_path, "router2", ["127.0.0.1", "node2.example"], now=now)
    ca = x509.load_pem_x509_certificate(files.ca.read_bytes())
    cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
    assert cert.issuer == ca.subject and cert.subject != ca.subject
    cert.verify_directly_issued_by(ca)  # raises if the signature does not check
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(i) for i in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["node2.example"]
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is True
    for key in (files.key, tmp_path / "ca-key.pem"):
        assert key.stat().st_mode & 0o777 == 0o600
    # the CA is kept: a second certificate is signed by the same one
    other = tls.issue(tmp_path, "host3")
    assert other.ca.read_bytes() == files.ca.read_bytes()
    for bad in ("", "ca", "a/b", "-x"):
        with pytest.raises(tls.TlsError):
            tls.issue(tmp_path, bad)


def _port() -> int:
    return radio.free_loopback_port()  # (a random one collided with another worker's)


def test_tls_router_and_client_on_loopback_with_mutual_authentication(tmp_path):
    run_dir, foreign_dir = tmp_path / "run", tmp_path / "foreign"
    router_files = tls.issue(run_dir, "router")
    client_files = tls.issue(run_dir, "client")
    with radio.Router(_port(), tls=router_files, allow_remote=True) as r:
        assert r.endpoint.startswith("tls/127.0.0.1:")
        got: list[bytes] = []
        sub = r.session.declare_subscriber("t/**", lambda s: got.append(s.payload.to_bytes()))
        s = radio.open_client(r.endpoint, tls=client_files, allow_remote=True)
        time.sleep(0.2)
        s.put("t/x", b"over tls")
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
        assert got == [b"over tls"]
        s.close()
        # a certificate of another CA, or plain tcp, does not get in
        foreign = tls.issue(foreign_dir, "intruder")
        with pytest.raises(radio.RadioError):
            radio.open_client(r.endpoint, tls=tls.TlsFiles(router_files.ca, foreign.cert, foreign.key))
        with pytest.raises(radio.RadioError):
            radio.open_client(r.endpoint.replace("tls/", "tcp/"))
        sub.undeclare()


def test_a_mesh_router_started_before_its_upstream_connects_when_it_comes():
    upstream_port = radio.free_loopback_port()
    with radio.Router(_port(), connect=[f"tcp/127.0.0.1:{upstream_port}"]) as r2:
        time.sleep(1.5)  # several failed attempts
        with radio.Router(upstream_port) as r1:
            got: list[bytes] = []
            sub = r1.session.declare_subscriber("m/**", lambda s: got.append(s.payload.to_bytes()))
            c = radio.open_client(r2.endpoint)
            deadline = time.monotonic() + 10
            while not got and time.monotonic() < deadline:
                c.put("m/x", b"through r2")
                time.sleep(0.05)
            assert got and got[0] == b"through r2"
            c.close()
            sub.undeclare()


def test_can_keys():
    assert can_key("r1", 7, "in") == "can/r1/7/in"
    for bad in (("r/1", 7, "in"), ("r1", -1, "in"), ("r1", 7, "up"), ("r*", 1, "out")):
        with pytest.raises(ProtocolError):
            can_key(*bad)
    for bad in ("can/**", "ivc/x", "can", "can/a/*/in"):
        with pytest.raises(ProtocolError):
            check_can_channel(bad)


def test_can_over_zenoh_is_a_python_can_interface():
    with radio.Router(_port()) as r:
        a, b = radio.open_client(r.endpoint), radio.open_client(r.endpoint)
        key = can_key("run1", 3, "in")
        tx = canio.open_out_bus("zenoh", key, session=a)
        rx = can.Bus(interface="zenoh", channel=key, session=b)  # the entry point finds it
        assert isinstance(rx, ZenohCanBus)
        echo = canio.open_bus("zenoh", key, session=a)  # same session as tx, but another bus
        try:
            time.sleep(0.2)
            sent = [can.Message(arbitration_id=0x120 + i, data=bytes([i, 0xA5]), is_extended_id=False,
                                timestamp=12.25) for i in range(20)]
            for m in sent:
                tx.send(m)
            got = [rx.recv(timeout=2.0) for _ in sent]
            assert [(m.arbitration_id, bytes(m.data), m.timestamp, m.dlc) for m in got] == \
                   [(m.arbitration_id, bytes(m.data), 12.25, 2) for m in sent]
            assert rx.recv(timeout=0) is None  # nothing more, and no wait
            # another bus on the sender's session hears it (zenoh delivers on its own threads:
            # what is waiting is drained until all 20 came, under load that can take a moment)
            heard: list[can.Message] = []
            deadline = time.monotonic() + 5.0
            while len(heard) < 20 and time.monotonic() < deadline:
                heard += canio.drain(echo)
                if len(heard) < 20:
                    select.select([echo], [], [], 0.1)
            assert [m.arbitration_id for m in heard] == [m.arbitration_id for m in sent]
            # the bus does not hear its own frames; it is selectable while frames wait
            rx.send(sent[0])
            assert canio.drain(rx) == []
            assert select.select([rx], [], [], 0)[0] == []
            tx.send(sent[1])
            assert select.select([rx], [], [], 2.0)[0] == [rx]
            assert rx.recv(timeout=0).arbitration_id == sent[1].arbitration_id
            # a sample that is not a frame is counted and dropped
            a.put(key, b"\xc1 not msgpack")
            tx.send(sent[2])
            assert rx.recv(timeout=2.0).arbitration_id == sent[2].arbitration_id
            assert rx.bad_frames == 1
        finally:
            for bus in (tx, rx, echo):
                bus.shutdown()
            a.close()
            b.close()


def test_can_over_zenoh_with_the_runs_key_takes_only_its_frames():
    key_a, key_b = bytes(range(32)), bytes(32)
    with radio.Router(_port()) as r:
        a, b, c = (radio.open_client(r.endpoint) for _ in range(3))
        key = can_key("run1", 4, "in")
        raw: list[tuple[bytes, bytes]] = []  # what another client hears: payload and attachment
        tap = c.declare_subscriber(key, lambda s: raw.append((s.payload.to_bytes(), s.attachment.to_bytes())))
        tx = canio.open_out_bus("zenoh", key, session=a, mac_key=key_a)
        rx = canio.open_bus("zenoh", key, session=b, mac_key=key_a)
        other = canio.open_bus("zenoh", key, session=b, mac_key=key_b)  # another run's key
        try:
            time.sleep(0.2)
            frames = [can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False)
                      for i in range(3)]
            for m in frames:
                tx.send(m)
            assert [rx.recv(timeout=2.0).arbitration_id for _ in frames] == [0x100, 0x101, 0x102]
            deadline = time.monotonic() + 5.0
            while len(raw) < 3 and time.monotonic() < deadline:
                time.sleep(0.02)
            payload, att = raw[0]
            # the tag by hand (obu/io/zenoh_can.py): keyed BLAKE2s-128 over id, seq, key, 0, frame
            mac_key = hmac.new(key_a, b"jamfront-can/v1", hashlib.sha256).digest()
            want = hashlib.blake2s(att[:16] + key.encode() + b"\0" + payload, key=mac_key, digest_size=16)
            assert att[16:] == want.digest() and int.from_bytes(att[8:16], "big") == 1
            c.put(key, payload, attachment=att)  # played again
            c.put(key, payload, attachment=att[:8])  # without a tag
            c.put(key, payload, attachment=att[:-1] + bytes([att[-1] ^ 1]))  # another tag
            tx.send(frames[0])
            assert rx.recv(timeout=2.0).arbitration_id == 0x100 and rx.recv(timeout=0.2) is None
            deadline = time.monotonic() + 5.0
            while rx.bad_frames < 3 and time.monotonic() < deadline:  # (zenoh's threads, under load)
                time.sleep(0.02)
            assert rx.bad_frames == 3 and rx.recv(timeout=0) is None
            assert canio.drain(other) == [] and other.bad_frames >= 4  # none opened with its key
        finally:
            for bus in (tx, rx, other):
                bus.shutdown()
            tap.undeclare()
            for s in (a, b, c):
                s.close()


def _until_heard(bus, senders: dict, timeout_s: float = 10.0) -> None:
    """Send a frame of each id from its bus until ``bus`` took one of each."""
    heard: set[int] = set()
    deadline = time.monotonic() + timeout_s
    while not heard >= senders.keys():
        assert time.monotonic() < deadline, f"only {sorted(heard)} came through"
        for fid, sender in senders.items():
            if fid not in heard:
                sender.send(can.Message(arbitration_id=fid, data=b"\x00", is_extended_id=False))
        time.sleep(0.1)
        heard |= {m.arbitration_id for m in canio.drain(bus)}


def _drained(bus, done, timeout_s: float = 5.0, n: int = 1, rejected=None) -> list[can.Message]:
    """What ``bus`` takes until it holds ``n`` frames and ``done()``, or ``timeout_s``."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while not (len(got) >= n and done()) and time.monotonic() < deadline:
        got += canio.drain(bus, rejected=rejected)
        time.sleep(0.02)
    return got + canio.drain(bus, rejected=rejected)


def test_a_bus_made_with_its_writer_takes_only_that_writers_later_frames():
    """An OBU restarted on a joined host gets a new input bus: told its writer (Assign.can_in_writer)
    it must not take the vehicle's earlier frames played to it again, nor another key holder's."""
    key_a = bytes(range(32))
    with radio.Router(_port()) as r:
        a, b, c = (radio.open_client(r.endpoint) for _ in range(3))
        key = can_key("run1", 5, "in")
        raw: list[tuple[bytes, bytes]] = []
        tap = c.declare_subscriber(key, lambda s: raw.append((s.payload.to_bytes(), s.attachment.to_bytes())))
        tx = canio.open_out_bus("zenoh", key, session=a, mac_key=key_a)
        forger = canio.open_out_bus("zenoh", key, session=c, mac_key=key_a)  # holds the key too
        buses = [tx, forger]
        try:
            time.sleep(0.2)
            for i in range(3):
                tx.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False))
            deadline = time.monotonic() + 5.0
            while len(raw) < 3 and time.monotonic() < deadline:
                time.sleep(0.02)
            tap.undeclare()  # (what c sends below must not come back into the list being played)
            earlier = list(raw)
            assert len(earlier) == 3
            # the writer: the sending bus's id (as its frames carry it) and its last seq, 3
            assert tx.writer == earlier[0][1][:8] + (3).to_bytes(8, "big")
            with pytest.raises(canio.BusOpenError):
                canio.open_bus("zenoh", key, session=b, mac_key=key_a, writer=b"short")
            fresh = canio.open_bus("zenoh", key, session=b, mac_key=key_a, writer=tx.writer)
            anyone = canio.open_bus("zenoh", key, session=b, mac_key=key_a)  # no writer given
            buses += [fresh, anyone]
            # the routes from sessions a and c to the new buses are up once a frame from each came
            # through (a client may drop what it sends before it knows of a subscriber); not from
            # tx, whose seq the buses would then take
            probe = canio.open_out_bus("zenoh", key, session=a, mac_key=key_a)
            buses.append(probe)
            _until_heard(anyone, {0x150: forger, 0x152: probe})
            time.sleep(0.3)  # (probes still on the way)
            canio.drain(fresh, rejected=collections.Counter())  # (the probes' refusals taken)
            base, rejected = fresh.bad_frames, collections.Counter()
            for payload, att in earlier:  # the vehicle's earlier frames, in order
                c.put(key, payload, attachment=att)
            forger.send(can.Message(arbitration_id=0x1EE, data=b"\x01", is_extended_id=False))
            # (then tx's next frame: across sessions zenoh keeps no order, and a bus that took it
            # first would refuse the earlier ones as played again)
            heard = [m for m in _drained(anyone, lambda: fresh.bad_frames >= base + 4, n=4)
                     if m.arbitration_id not in (0x150, 0x152)]
            tx.send(can.Message(arbitration_id=0x1FF, data=b"\x02", is_extended_id=False))
            got = _drained(fresh, lambda: fresh.bad_frames >= base + 4, rejected=rejected)
            assert [m.arbitration_id for m in got] == [0x1FF]
            assert fresh.bad_frames == base + 4 and rejected == {"unauthenticated": 4}
            assert canio.drain(fresh, rejected=rejected) == [] and rejected == {"unauthenticated": 4}
            # without a writer the played-again frames and the other key holder's get through
            heard += [m for m in _drained(anyone, lambda: True) if m.arbitration_id not in (0x150, 0x152)]
            assert sorted(m.arbitration_id for m in heard) == [0x100, 0x101, 0x102, 0x1EE, 0x1FF]
            # ... until told its writer (simbridge, at the OBU's Ready: its output bus)
            assert anyone.take_only(b"short") is False
            assert anyone.take_only(tx.writer) is True
            forger.send(can.Message(arbitration_id=0x1ED, data=b"\x01", is_extended_id=False))
            tx.send(can.Message(arbitration_id=0x1FE, data=b"\x02", is_extended_id=False))
            assert [m.arbitration_id for m in _drained(anyone, lambda: anyone.bad_frames >= 1)
                    if m.arbitration_id not in (0x150, 0x152)] == [0x1FE]
            # a writer named with an older seq does not lower the floor: what was taken stays taken
            assert anyone.take_only(earlier[0][1][:8] + bytes(8))
            c.put(key, earlier[0][0], attachment=earlier[0][1])
            _drained(anyone, lambda: anyone.bad_frames >= 2, n=0)
            anyone.take_none()  # ... and none at all until the next writer is named
            tx.send(can.Message(arbitration_id=0x1FD, data=b"\x03", is_extended_id=False))
            _drained(anyone, lambda: anyone.bad_frames >= 3, n=0)
            assert anyone.bad_frames == 3 and canio.drain(anyone) == []
        finally:
            for bus in buses:
                bus.shutdown()
            for s in (a, b, c):
                s.close()


def test_a_bus_nobody_reads_holds_a_bounded_queue_and_counts_the_rest(monkeypatch):
    from obu.io import zenoh_can

    monkeypatch.setattr(zenoh_can, "MAX_QUEUED_FRAMES", 50)
    with radio.Router() as r:
        a, b = radio.open_client(r.endpoint), radio.open_client(r.endpoint)
        rx = canio.open_bus("zenoh", "can/r1/9/in", session=b)
        tx = canio.open_out_bus("zenoh", "can/r1/9/in", session=a)
        try:
            _until_heard(rx, {0x001: tx})
            time.sleep(0.2)
            canio.drain(rx)  # (probes that came late)
            for i in range(80):
                tx.send(can.Message(arbitration_id=0x100, data=bytes([i]), is_extended_id=False))
            deadline = time.monotonic() + 5.0
            while rx.overflow < 30 and time.monotonic() < deadline:
                time.sleep(0.02)
            rejected: collections.Counter[str] = collections.Counter()
            got = canio.drain(rx, rejected=rejected)
            assert [m.data[0] for m in got] == list(range(50))  # the first 50, in order; the newest dropped
            assert rx.overflow == 30 and rejected == {"overflow": 30}
            assert canio.drain(rx, rejected=rejected) == [] and rejected == {"overflow": 30}
        finally:
            for bus in (rx, tx):
                bus.shutdown()
            a.close()
            b.close()
