"""What the cores of one host share of the security checks of a received broadcast (pure).

A fleet host (and the in-process run) decodes each broadcast once and hands the same view to
every core within range (``obu.io.reception.route``); with every vehicle equipped that is ~100
broadcasts of up to 256 DENM frames per cycle, each judged by some hundred cores. Most of what
the gate checks depends on the frame bytes, the receive time and the trust anchors alone, the
same for every core of a run: it is worked out once per broadcast and replayed per core, with
each core's own counters, tickets, revocations, replay window and station bindings.

- ``SenderFacts`` (per sender frame, ``VerifyService.verify_sender``): its parse, the signature
  verdict for the signer certificate, and the receiver-independent part of the consistency check
  (the inner GN frame, its header type and port, timestamp and position against the signed
  header), the signer certificate's validity and permission check, and the digest of the signed
  data. Kept by the frame's bytes for ``SENDER_RETAIN_US`` of the receivers' clock (a sender
  frame older than the freshness window is refused anyway).
- ``MessageChecks`` (per broadcast and receive time, ``SecurityGate.check_messages``): which
  message frames pass for a receiver that has revoked none of their signers, the counter
  increments that judgement makes, and the certificates of the frames whose verdict was ok (each
  core learns them, and checks its own revocation list against them: a core that revoked one of
  them judges the broadcast frame by frame, as without sharing).
- ``BlockChecks`` (per block of message frames, ``SecurityGate.check_messages``): the same
  judgement kept across receive times. A sender repeats its block unchanged every cycle while its
  store does not change, and what the gate finds of it depends on the bytes and the trust anchors
  alone, but for the detection-time check, which a later time can only pass more easily: a
  judgement with no ``detection_in_future`` refusal holds at any later time, and is replayed on
  the new broadcast's view (which frames it keeps, the counts, the certificates).

The result for each core (what passes, its counters, what it learned) is the one of judging alone
(``tests/unit/test_shared_checks.py`` compares the two on random inputs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from obu.core.agecache import AgeCache

SENDER_RETAIN_US = 4_000_000  # two cycles of the paper's 2 s: a sender frame is fresh for 1 s at most
SENDER_ENTRIES = 8192


@dataclass(slots=True)
class SenderFacts:
    """A sender frame's receiver-independent checks (see the module docstring)."""

    packet: Any  # the SignedPacket, or the Reason its decoding failed for
    signature: tuple[bytes, bool] | None = None  # (signer certificate's encoding, verdict), once asked
    inner: Any = None  # the inner GnFrame when consistent with the signed header, else False; None: not yet
    # (signer certificate's encoding, its validity and permission check for the sender PSID), once asked
    certificate: tuple[bytes, Any] | None = None
    tbs_digest: bytes | None = None  # the SHA-256 of the packet's toBeSigned (the replay window keeps it)

    def for_certificate(self, slot: str, cert: Any, compute: Any) -> Any:
        """What ``compute()`` gives for this frame and signer certificate, kept in ``slot``
        ("signature" or "certificate") with the certificate's encoding: asked once per certificate."""
        got = getattr(self, slot)
        if got is not None and (got[0] is cert.encoded or got[0] == cert.encoded):
            return got[1]
        out = compute()
        setattr(self, slot, (cert.encoded, out))
        return out


class SenderMemo:
    """``SenderFacts`` by sender frame bytes, shared by the cores of a host."""

    def __init__(self) -> None:
        self._d: AgeCache[bytes, SenderFacts] = AgeCache(SENDER_RETAIN_US, SENDER_ENTRIES)

    def __len__(self) -> int:
        return len(self._d)

    def get(self, frame: bytes, now_us: int) -> SenderFacts | None:
        return self._d.get(frame, now_us)

    def put(self, frame: bytes, facts: SenderFacts, now_us: int) -> None:
        self._d.put(frame, facts, now_us)


@dataclass(frozen=True, slots=True)
class MessageChecks:
    """``check_messages`` of one broadcast at one receive time, for a core that revoked none of
    ``certificates``: the resulting view, the counter increments as (counter set, name, n)
    (counter set: "verify", "gate" or "plaus"), and the certificates of ok verdicts in first-seen
    order (each core learns them, ``TrustStore.accept``)."""

    view: Any
    increments: tuple[tuple[str, str, int], ...]
    certificates: tuple[Any, ...]
    # the same certificates by digest (made here, from ``certificates``): a core that knows them all
    # as they are learns nothing (``TrustStore.knows_all``, one test in C instead of an ``accept`` each)
    by_digest: dict[bytes, Any] = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_digest", {c.digest: c for c in self.certificates})


@dataclass(frozen=True, slots=True)
class BlockChecks:
    """``MessageChecks`` of a block, apart from its view: the positions of the frames kept (None:
    all of them), the terminations dropped, and the receive time it was judged at."""

    keep: tuple[int, ...] | None
    ended: int
    increments: tuple[tuple[str, str, int], ...]
    certificates: tuple[Any, ...]
    t_ms: int

    def checks(self, view: Any) -> MessageChecks:
        """The ``MessageChecks`` of ``view`` (a broadcast carrying this block)."""
        if self.ended:
            view = view.subset(range(len(view.ids)), terminations=False)
        if self.keep is not None:
            view = view.subset(self.keep)
        return MessageChecks(view, self.increments, self.certificates)


BLOCK_RETAIN_MS = 5000  # a sender repeats its block every cycle (2 s in the paper)
BLOCK_ENTRIES = 4096


class BlockMemo:
    """``BlockChecks`` by a view's ``block_key()`` (its message frames and its count of
    terminations), for the gate's profile; only judgements that hold at a later time are kept."""

    def __init__(self) -> None:
        self._d: AgeCache[Any, tuple[Any, BlockChecks]] = AgeCache(BLOCK_RETAIN_MS, BLOCK_ENTRIES)

    def get(self, key: Any, t_ms: int, profile: Any) -> BlockChecks | None:
        hit = self._d.get(key, t_ms)
        if hit is None or hit[0] != profile or hit[1].t_ms > t_ms:
            return None
        return hit[1]

    def put(self, key: Any, profile: Any, checks: BlockChecks) -> None:
        self._d.put(key, (profile, checks), checks.t_ms)


class PacketMemo:
    """``MessageChecks`` of the broadcasts of the current receive time, by view identity (the
    views of an earlier time are dropped when a later one comes: a cycle's broadcasts are judged
    at the cycle's time; an earlier time, a delayed copy, is judged without the memo)."""

    def __init__(self) -> None:
        self._t: tuple[int, Any] | None = None  # (receive time, profile) the entries were made for
        self._d: dict[int, tuple[Any, MessageChecks]] = {}

    def get(self, view: Any, t_ms: int, profile: Any) -> MessageChecks | None:
        if self._t != (t_ms, profile):
            return None
        hit = self._d.get(id(view))
        return hit[1] if hit is not None and hit[0] is view else None

    def put(self, view: Any, t_ms: int, profile: Any, checks: MessageChecks) -> None:
        key = (t_ms, profile)
        if self._t != key:
            if self._t is not None and t_ms < self._t[0]:
                return  # an earlier time: not kept (the current time's entries stay)
            self._t = key
            self._d = {}
        self._d[id(view)] = (view, checks)  # the view is held, so its id is not reused meanwhile


__all__ = ["BlockChecks", "BlockMemo", "MessageChecks", "PacketMemo", "SenderFacts", "SenderMemo"]
