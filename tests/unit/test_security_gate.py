"""Security wired into the OBU core (obu/core/security_gate.py): originators sign each DENM frame
once and forwarders send it unchanged, senders sign each broadcast's sender frame, receivers
verify both and count every refusal by its reason; ``[ivc] security`` and jf1 (unsigned)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess

import pytest

from obu.core.config import ConfigError, ObuConfig
from obu.core.model import FrontType, JamFrontMessage
from obu.core.obu_core import ObuCore
from obu.core.verify import VerdictCache
from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH
from obu.io.pcap import PcapWriter
from obu.wire import broadcast as bc
from obu.wire import geonet
from obu.wire.ivc_base import OwnState
from obu.wire.ivc_denm import denm_wire_of
from obu.wire.secsigner import Credentials
from obu.wire.secured import parse_signed
from obu.wire.timebase import TimeBase
from simbridge.pki import TEST_SALT, build_pki
from tests.corepair import cruise

CFG = ObuConfig(cycle_s=0.5)
TB = TimeBase.from_utc(CFG.start_utc)
PKI = build_pki(3, TEST_SALT, [], TB.start_its_ms // 1000)


def load_obu_tree() -> dict:
    import tomllib

    return tomllib.loads(DEFAULT_OBU_CONFIG_PATH.read_text())


def _core(station: int, cache: VerdictCache | None = None, pki=PKI, cfg: ObuConfig = CFG) -> ObuCore:
    return ObuCore(station, cfg, 0, pki.credentials(station).gate(cfg, cache))


def _drive(a: ObuCore, b: ObuCore, until_s: float = 30.0) -> list:
    """a on carriageway 0 brakes hard at 20 s (an upstream front), b on carriageway 1 beside it;
    both broadcast every cycle and hear each other. Returns a's packets."""
    sent = []
    for k in range(round(until_s * 10) + 1):
        t = round(k * 0.1, 3)
        xa = 1000.0 + 28.0 * min(t, 20.0) + 2.0 * max(0.0, t - 20.0)
        a.on_sample(t, 28.0 if t < 20.0 else 2.0, xa, 0)
        b.on_sample(t, 28.0, xa + 100.0, 1)
        if a.cycle_due(t):
            pa, _ = a.on_cycle(t)
            pb, _ = b.on_cycle(t)
            b.on_packet(t, pa)
            a.on_packet(t, pb)
            sent.append((t, pa))
    return sent


def test_security_setting_default_on_and_jf1_runs_unsigned():
    assert ObuConfig().security == "on" and ObuConfig().secured
    assert dataclasses.replace(ObuConfig(), wire="jf1").secured is False
    tree = load_obu_tree()
    assert ObuConfig.from_tree(tree).security == "on"  # config/obu.toml
    tree["ivc"]["security"] = "off"
    assert ObuConfig.from_tree(tree).secured is False
    tree["ivc"]["security"] = "yes"
    with pytest.raises(ConfigError, match="security"):
        ObuConfig.from_tree(tree)
    jf1 = dataclasses.replace(CFG, wire="jf1")
    core = ObuCore(1, jf1, 0, security=object())  # a gate is ignored: jf1 has no security layer
    assert core.security is None


def test_signed_frames_are_accepted_and_forwarded_unchanged():
    a, b = _core(1), _core(2)
    sent = _drive(a, b)
    assert b.counters["sec_sender_ok"] == len(sent) and b.counters["sec_message_ok"] > 0
    own = a.messages()
    assert own, "a detected a front"
    # the record b stores is a's secured frame, byte for byte; it is signed with a's ticket
    rec_a = a._store.records(10)[0]
    assert rec_a in b._store.records(10)
    frame = geonet.decode_frame(rec_a)
    assert isinstance(frame, geonet.SecuredFrame)
    p = parse_signed(frame.secured)
    assert p.psid == 37 and p.certificate == PKI.tickets_of(1)[0].certificate
    assert p.generation_time_us == TB.time64_us(own[0].t_s)
    # b forwards it unchanged in its own broadcast; its sender frame is b's, signed by b
    frames = bc.split_frames(b.on_cycle(31.0)[0])
    assert rec_a in frames[1:]
    sender = parse_signed(geonet.decode_frame(frames[0]).secured)
    assert sender.psid == 0x1D and sender.signer_digest == PKI.tickets_of(2)[0].certificate.digest


def test_unsigned_altered_and_replayed_broadcasts_are_refused_by_reason():
    a, b = _core(1), _core(2)
    sent = _drive(a, b, 25.0)
    t, honest = sent[-1]
    # the same content from an unsigned sender (security off builds it)
    off = dataclasses.replace(CFG, security="off")
    forger = ObuCore(1, off, 0)
    c = _core(3)
    c.on_sample(t, 28.0, a.x_m + 50.0, 1)
    forger.on_sample(t, 28.0, a.x_m, 0)
    assert c.on_packet(t, forger.on_cycle(t)[0]) == []
    assert c.counters["sec_unsigned"] == 1
    # a replay of a's last broadcast at the same receiver
    before = b.counters["sec_replay"]
    b.on_sample(t + 0.1, 28.0, b.x_m + 2.8, 1)
    b.on_packet(t + 0.1, honest)
    assert b.counters["sec_replay"] == before + 1
    # a flipped byte inside the sender frame's signature
    frames = list(bc.split_frames(honest))
    frames[0] = frames[0][:-1] + bytes([frames[0][-1] ^ 1])
    c.on_sample(t + 0.1, 28.0, a.x_m + 52.8, 1)
    c.on_packet(t + 0.1, bc.join_frames(frames))
    assert c.counters["sec_bad_signature"] == 1


def test_a_revoked_vehicle_is_refused_from_the_revocation_on():
    a, b = _core(1), _core(2)
    _drive(a, b, 10.0)
    ok = b.counters["sec_sender_ok"]
    pki = build_pki(3, TEST_SALT, [], TB.start_its_ms // 1000)  # PKI's twin: a list of its own
    pki.revoke(1, TB.time64_us(10.5))
    assert b.security.apply_crl(pki.issue_crl(TB.time64_us(10.5))) is None
    cruise(a, b, 101, 121)  # a cruises on, b still hears it
    assert b.counters["sec_sender_ok"] == ok  # 10.5 .. 12.0: 4 broadcasts, all refused
    assert b.counters["sec_revoked"] == 4


def test_a_certificate_period_sends_the_digest_between_and_the_certificate_on_request():
    cred = PKI.credentials(1)
    gate = cred.gate(CFG, certificate_period_ms=1000)
    assert gate.sender_signer_args(0) == (True, ())
    assert gate.sender_signer_args(500)[0] is False
    assert gate.sender_signer_args(1000)[0] is True
    gate._asked = True  # what a verified sender frame with our HashedId3 in its requests sets
    assert gate.sender_signer_args(1500)[0] is True


def test_credentials_round_trip_and_bad_bytes():
    pki = build_pki(3, TEST_SALT, [], TB.start_its_ms // 1000)
    pki.revoke(7, TB.time64_us(1.0))
    pki.issue_crl(TB.time64_us(1.0))
    cred = pki.credentials(5)
    assert cred.crl
    back = Credentials.from_bytes(cred.to_bytes())
    assert back == cred
    plain = cred.to_bytes().replace(b'"crl"', b'"revoked": {}, "crl"')  # the old unsigned form
    with pytest.raises(ValueError, match="unsigned"):
        Credentials.from_bytes(plain)
    with pytest.raises(ValueError):
        Credentials.from_bytes(b"{not json")
    with pytest.raises(ValueError):
        Credentials.from_bytes(b'{"ticket": "00"}')


def _tshark() -> str:
    path = shutil.which("tshark")
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail("tshark is not installed (apt-get install tshark)")
        pytest.skip("tshark is not installed")
    return path


def test_tshark_shows_both_layers_of_a_signed_broadcast(tmp_path):
    tshark = _tshark()
    a, b = _core(1), _core(2)
    _drive(a, b)
    sample, _ = a.on_cycle(31.0)
    pcap = tmp_path / "signed.pcap"
    with pcap.open("wb") as f:
        assert PcapWriter(f, epoch_us=1_800_000_000_000_000).write_broadcast(31.0, 1, sample) == 2
    fields = ["geonw.bh.nh", "ieee1609dot2.protocolVersion", "ieee1609dot2.psid",
              "ieee1609dot2.generationTime", "btpb.dstport", "its.originatingStationID", "its.causeCode"]
    out = subprocess.run([tshark, "-r", str(pcap), "-T", "fields", "-E", "separator=|",
                          *[a for f in fields for a in ("-e", f)]],
                         capture_output=True, text=True, check=True, timeout=60).stdout.splitlines()
    rows = [dict(zip(fields, line.split("|"), strict=True)) for line in out]
    assert len(rows) == 2, rows
    sender, message = rows
    # both: GN basic header next header 2 (secured), Ieee1609Dot2Data version 3 outside and inside;
    # psid lists the header's psid first, then the certificate's appPermissions (37, 0x1D)
    for row in rows:
        assert row["geonw.bh.nh"] == "2" and row["ieee1609dot2.protocolVersion"] == "3,3"
        assert row["ieee1609dot2.psid"].split(",")[1:] == ["37", "29"]
    # the sender frame: psid 0x1D, generationTime = the cycle's Time64. Wireshark 4.0 hands the
    # unsecuredData of a psid it does not know to no dissector, so its SHB shows as data
    assert sender["ieee1609dot2.psid"].split(",")[0] == "29"
    assert sender["ieee1609dot2.generationTime"] == str(TB.time64_us(31.0))
    # the message frame: psid 37 and the GN frame with the DENM inside, decoded (cause 27, station 1)
    assert message["ieee1609dot2.psid"].split(",")[0] == "37" and message["btpb.dstport"] == "2002"
    assert message["its.originatingStationID"] == "1" and message["its.causeCode"] == "27"
    assert message["ieee1609dot2.generationTime"] == str(TB.time64_us(a.messages()[0].t_s))
    expert = subprocess.run([tshark, "-r", str(pcap), "-z", "expert", "-q"], capture_output=True, text=True,
                            check=True, timeout=60).stdout
    assert "Malformed" not in expert and "Error" not in expert, expert


def test_an_insiders_implausible_fronts_are_refused_by_reason():
    """A vehicle with a valid ticket (a compromised one) signs fronts no detector would report:
    2 km from where it is, and detected 2 s in the receiver's future."""
    wire = denm_wire_of(CFG)
    signer = PKI.credentials(9).signer()
    here = OwnState(10.0, 1000.0, 20.0, 0)
    far = JamFrontMessage(9, 0, FrontType.UPSTREAM, 0, 3000.0, 10.0)
    future = JamFrontMessage(9, 1, FrontType.UPSTREAM, 0, 1000.0, 12.0)
    honest = JamFrontMessage(9, 2, FrontType.UPSTREAM, 0, 1000.0, 10.0)
    recs = [wire.own_record(9, m, here, [], signer=signer)[0] for m in (far, future, honest)]
    sample = wire.broadcast(9, here, wire.block(recs), 3, signer, wire.frames_digest(recs), True)
    b = _core(2)
    b.on_sample(10.0, 28.0, 1100.0, 1)
    b.on_packet(10.0, sample)
    c = b.counters
    assert c["sec_sender_ok"] == 1 and c["sec_message_ok"] == 3  # all validly signed
    assert c["plaus_front_far_from_originator"] == 1 and c["plaus_detection_in_future"] == 1
    assert [m.seq for m in b.messages()] == [2]
    # the same message frames again in a later broadcast: a refusal that depends on the bytes
    # alone is counted again; the one that depends on the clock is judged anew (12 s is now)
    later = OwnState(12.0, 1040.0, 20.0, 0)
    b.on_sample(12.0, 28.0, 1140.0, 1)
    b.on_packet(12.0, wire.broadcast(9, later, wire.block(recs), 3, signer, wire.frames_digest(recs), True))
    c = b.counters
    assert c["sec_sender_ok"] == 2 and c["sec_message_ok"] == 6, {k: v for k, v in c.items() if v}
    assert c["plaus_front_far_from_originator"] == 2 and c["plaus_detection_in_future"] == 1
    assert sorted(m.seq for m in b.messages()) == [1, 2]


def test_payload_of_reads_what_the_strict_parse_reads_and_refuses_junk():
    from obu.wire.secured import SecuredError, payload_of

    a, b = _core(1), _core(2)
    _drive(a, b, 2.0)
    for frame in bc.split_frames(a.on_cycle(2.5)[0]):
        secured = geonet.decode_frame(frame).secured
        assert payload_of(secured) == parse_signed(secured).payload
        for junk in (b"", secured[:5], b"\x03\x81\x01" + secured[3:], secured[:6] + b"\xff" + secured[7:]):
            with pytest.raises(SecuredError):
                payload_of(junk)


def test_a_secured_receiver_drops_terminations_as_unbound():
    """A signed termination proves its signer, not that the signer originated the DENM it ends:
    with security on, terminations never reach the store (counted)."""

    class View:
        def __init__(self, terminations):
            self.ids, self.terminations = (), terminations

        def subset(self, keep, *, terminations=True):
            assert list(keep) == []
            return View(self.terminations if terminations else ())

    gate = PKI.credentials(2).gate(CFG, None)
    out = gate.check_messages(View(((7, None), (8, None))), 30_000)
    assert out.terminations == () and gate.counters["sec_termination_unbound"] == 2
    assert gate.check_messages(View(()), 30_000).terminations == ()
    assert gate.counters["sec_termination_unbound"] == 2
