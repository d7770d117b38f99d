"""The block cache of the denm decoder (obu/wire/denm_blocks.py): a broadcast decodes to the same
view, or is refused with the same error, whether its message frames were seen before or not;
the strict decoder of a fresh wire (no cache) is the reference."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.config import ObuConfig
from obu.core.model import FrontType, JamFrontMessage
from obu.wire.ivc_base import OwnState
from obu.wire.ivc_denm import DenmWire, denm_wire_of
from obu.wire.packet import PacketError
from obu.wire.timebase import TimeBase
from simbridge.pki import TEST_SALT, build_pki

CFG = ObuConfig(cycle_s=0.5)
PKI = build_pki(4, TEST_SALT, [], TimeBase.from_utc(CFG.start_utc).start_its_ms // 1000)
SIGNER = PKI.credentials(3).signer()


def _fresh() -> DenmWire:
    base = denm_wire_of(CFG)
    return DenmWire(base.geometry, base.timebase, base.max_offset_m, base.validity_s)


def _broadcast(wire: DenmWire, t_s: float, n: int, signed: bool) -> bytes:
    """A broadcast at t_s of station 3 with n messages detected at 20 s, 19 s, ..."""
    here = OwnState(t_s, 1000.0, 20.0, 0)
    msgs = [JamFrontMessage(3, k, FrontType.UPSTREAM, 0, 1000.0 - 10 * k, 20.0 - k) for k in range(n)]
    recs = [wire.own_record(3, m, OwnState(20.0, 1000.0, 20.0, 0), [], signer=SIGNER if signed else None)[0]
            for m in msgs]
    if signed:
        return wire.broadcast(3, here, wire.block(recs), n, SIGNER, wire.frames_digest(recs), True)
    return wire.broadcast(3, here, wire.block(recs), n)


def _outcome(wire: DenmWire, data: bytes):
    try:
        return wire.decode(data)
    except PacketError as exc:
        return type(exc), str(exc)


BASE = {signed: _broadcast(_fresh(), 20.0, 4, signed) for signed in (False, True)}
LATER = _broadcast(_fresh(), 22.0, 4, True)  # the same message frames, a new sender frame


@settings(max_examples=60, deadline=None)
@given(signed=st.booleans(),
       edits=st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(1, 255)), max_size=3),
       cut=st.integers(0, 8), count=st.sampled_from([None, 0, 1, 3, 4, 5]))
def test_a_known_block_decodes_as_the_strict_decoder_does(signed, edits, cut, count):
    data = bytearray(BASE[signed])
    for pos, flip in edits:  # flipped bytes anywhere (header, sender frame, message frames)
        data[pos % len(data)] ^= flip
    if count is not None:  # the header's frame count
        data[3:5] = (count + 1).to_bytes(2, "big")
    data = bytes(data[:len(data) - cut]) if cut else bytes(data)
    warm = _fresh()
    assert not isinstance(_outcome(warm, BASE[signed]), tuple)  # its message frames are now known
    assert _outcome(warm, data) == _outcome(_fresh(), data)


def test_the_same_frames_in_a_later_broadcast_come_from_the_cache_and_decode_alike():
    warm = _fresh()
    first = warm.decode(BASE[True])
    assert len(warm._blocks) == 1
    again = warm.decode(LATER)
    assert len(warm._blocks) == 1 and again._records == first._records and again.ids == first.ids
    assert again == _fresh().decode(LATER)
    assert again.sender_frame != first.sender_frame and again.sender_t_s == 22.0
