"""The OBU's security gate: signing its own frames and the checks of received broadcasts (pure).

``ObuCore`` is given a gate when it signs and verifies (``[ivc] security = "on"`` with the denm
format; the shell builds it from the OBU's credentials). The gate holds no cryptography itself:
its ``signer`` (``obu.wire.secsigner.FrameSigner``) and the verify service's backend
(``obu.wire.secbackend.CryptoBackend``) are handed in, so this module imports neither
``cryptography`` nor pycrate.

Sending: each DENM frame is signed once, when the message is generated (the record the store
keeps and every forwarder sends unchanged); each broadcast's sender frame is signed by the
sender with the digest of the message frames it carries. Its signer is the full certificate when
``certificate_period_ms`` has passed since the last one (0: every broadcast, the default), when a
receiver asked for it (its HashedId3 in an inlineP2pcdRequest) and on the first broadcast; else
the certificate's digest. The sender asks in turn for the certificates it lacks.
Why every broadcast by default: a receiver that meets a sender whose certificate it has not yet
seen refuses that broadcast as ``unknown_signer``; in this co-simulation that changes the event
log against security off (new opposite-carriageway neighbours every cycle), with a period it
costs the certificate's bytes only once a period.

Receiving (after the core's range, loss and direction rules, so no crypto is spent on packets the
core drops anyway): ``check_sender`` (the sender frame: present, ``VerifyService.verify_sender``,
a digest over the message frames, the sender-speed plausibility), then ``check_messages`` (each
message frame: secured, ``verify_message`` (a ``VerdictCache`` by the frame's bytes, which a host
may share among its cores), the DEN SSP of the decoded cause, the detection-time and
front-near-trace and -originator plausibility). Counters: ``sec_<verify reason>``, ``sec_unsigned``,
``sec_no_digest``, ``sec_ssp``, ``plaus_<reason>``, and ``sec_sender_ok`` / ``sec_message_ok``;
for signed revocation lists (``apply_crl``) ``sec_crl_ok`` and ``sec_crl_<reason>``.
"""

from __future__ import annotations

from typing import Any

from obu.core.agecache import AgeCache
from obu.core.crl_check import CRL_REASONS, HELD, apply_crl
from obu.core.plausibility import PLAUSIBILITY_REASONS, Plausibility
from obu.core.shared_checks import BlockChecks, MessageChecks
from obu.core.verify import DEFAULT_RETAIN_US, Reason, VerifyService
from obu.wire.secprofile import den_ssp_permits

GATE_REASONS = ("unsigned", "no_digest", "ssp", "termination_unbound")
CONTENT_CACHE_ENTRIES = 4096  # message frames; about 100 stores' worth at the paper's 3 %
MAX_REQUESTS = 8  # inlineP2pcdRequest entries per sender frame (obu.wire.secured.MAX_P2PCD_REQUESTS)


class SecurityGate:
    """One OBU's signing and checks. ``timebase``: the format's ``TimeBase`` (Time64 of a time)."""

    def __init__(self, signer: Any, verify: VerifyService, timebase: Any, *,
                 plausibility: Plausibility | None = None, certificate_period_ms: int = 0) -> None:
        self.signer = signer
        self.verify = verify
        self.timebase = timebase
        self.plausibility = plausibility if plausibility is not None else Plausibility()
        self.certificate_period_ms = certificate_period_ms
        self._last_certificate_ms: int | None = None
        self._asked = False  # a receiver asked for our certificate
        self._own_id3 = signer.digest[-3:]
        self._counters = dict.fromkeys(GATE_REASONS, 0) | {f"crl_{r}": 0 for r in (*CRL_REASONS, "ok")}
        # message frame bytes -> (DEN SSP permits its cause, front_reason): both depend on the bytes
        # alone, and a stored message comes back in many broadcasts (kept while it is on the air)
        self._content: AgeCache[bytes, tuple[bool, str | None]] = AgeCache(DEFAULT_RETAIN_US,
                                                                          CONTENT_CACHE_ENTRIES)
        self._profile: tuple[Any, ...] | None = None  # what shared judgements must agree on

    @property
    def counters(self) -> dict[str, int]:
        out = {f"sec_{k}": v for k, v in self.verify.counters.items()}
        out.update({f"sec_{k}": v for k, v in self._counters.items()})
        out.update({f"plaus_{k}": v for k, v in self.plausibility.counters.items()})
        return out

    # ------------------------------------------------------------------ sending
    def sender_signer_args(self, t_ms: int) -> tuple[bool, tuple[bytes, ...]]:
        """(full certificate as signer?, HashedId3s to ask for) for this cycle's sender frame."""
        last = self._last_certificate_ms
        full = (self._asked or last is None or self.certificate_period_ms <= 0
                or t_ms - last >= self.certificate_period_ms)
        if full:
            self._last_certificate_ms = t_ms
            self._asked = False
        unknown = self.verify.unknown_signers
        requests = tuple(sorted(unknown)[:MAX_REQUESTS])
        unknown.difference_update(requests)
        return full, requests

    # ------------------------------------------------------------------ receiving
    def check_sender(self, view: Any, t_ms: int) -> str | None:
        """The sender frame of a decoded broadcast; the refusal reason, or None if accepted."""
        if not view.sender_frame:
            self._counters["unsigned"] += 1
            return "unsigned"
        now_us = self.timebase.time64_us(t_ms / 1000.0)
        v = self.verify.verify_sender(view.sender_frame, now_us, inner=getattr(view, "sender_inner", None))
        if not v.ok:
            return str(v.reason)
        p = v.packet
        if self._own_id3 in p.p2pcd_requests:
            self._asked = True
        if not view.summary_digest:  # the message frames would be unbound to the signature
            self._counters["no_digest"] += 1
            return "no_digest"
        src = v.frame.source
        if not self.plausibility.sender_speed(p.signer_digest, p.generation_time_us, src.lat_e7deg,
                                              src.lon_e7deg):
            return "too_fast"
        return None

    def check_messages(self, view: Any, t_ms: int) -> Any:
        """The broadcast with only the message frames that pass (``_check_alone``), judged once
        for the cores sharing this gate's verdict cache (``obu/core/shared_checks.py``)."""
        memo = getattr(self.verify.cache, "packets", None)
        if memo is None:
            return self._check_alone(view, t_ms)
        if self._profile is None:
            trust = self.verify.trust
            self._profile = (self.verify.max_frame_bytes, self.plausibility.config,
                             self.timebase.time64_us(0.0), tuple(trust._cas))
        checks = memo.get(view, t_ms, self._profile)
        if checks is None:
            checks = self._judge_block(view, t_ms)
            memo.put(view, t_ms, self._profile, checks)
        trust = self.verify.trust
        if trust.revocations.revoked_from_us:
            now_us = self.timebase.time64_us(t_ms / 1000.0)
            if any(trust.revoked(c, now_us) for c in checks.certificates):
                return self._check_alone(view, t_ms)  # frame by frame, with this core's revocations
        if not trust.knows_all(checks.by_digest):
            for cert in checks.certificates:
                trust.accept(cert)
        counters = {"verify": self.verify.counters, "gate": self._counters,
                    "plaus": self.plausibility.counters}
        for which, name, n in checks.increments:
            counters[which][name] += n
        return checks.view

    def _judge_block(self, view: Any, t_ms: int) -> MessageChecks:
        """``_judge``, replayed from an earlier receive time when the view carries a block judged
        then (``obu/core/shared_checks.py``: ``BlockMemo``)."""
        blocks = getattr(self.verify.cache, "blocks", None)
        key_of = getattr(view, "block_key", None)
        key = key_of() if blocks is not None and key_of is not None else None
        if key is not None:
            hit = blocks.get(key, t_ms, self._profile)
            if hit is not None:
                return hit.checks(view)
        judged, later_too = self._judge(view, t_ms)
        if key is not None and later_too:
            blocks.put(key, self._profile, judged)
        return judged.checks(view)

    def _judge(self, view: Any, t_ms: int) -> tuple[BlockChecks, bool]:
        """``_check_alone`` for a core that revoked none of the signers, counting nothing: which
        frames pass, the counter increments and the certificates of the ok verdicts; and whether
        the same holds at any later time (no frame refused as detected in the future)."""
        inc: dict[tuple[str, str], int] = {}
        ended = len(getattr(view, "terminations", ()))
        if ended:
            inc["gate", "termination_unbound"] = ended
        n = len(view.ids)
        now_us = self.timebase.time64_us(t_ms / 1000.0)
        latest_its_ms = now_us // 1000 + self.plausibility.config.max_skew_ms
        certs: dict[bytes, Any] = {}
        keep = []
        for i in range(n):
            info = view.info(i)
            if not info.secured:
                key: tuple[str, str] = ("gate", "unsigned")
            else:
                record = view.record(i)
                v = self.verify.message_verdict(record, now_us)
                cert = v.packet.certificate if v.packet is not None else None
                if v.ok and cert is not None:
                    certs.setdefault(cert.digest, cert)
                if not v.ok:
                    key = ("verify", str(v.reason))
                else:
                    inc["verify", "message_ok"] = inc.get(("verify", "message_ok"), 0) + 1
                    ssp_ok, front = self._content_verdict(record, v, info, now_us)
                    if not ssp_ok:
                        key = ("gate", "ssp")
                    elif info.detection_its_ms > latest_its_ms:
                        key = ("plaus", "detection_in_future")
                    elif front is not None:
                        key = ("plaus", front)
                    else:
                        keep.append(i)
                        continue
            inc[key] = inc.get(key, 0) + 1
        judged = BlockChecks(None if len(keep) == n else tuple(keep), ended,
                             tuple((*k, v) for k, v in inc.items()), tuple(certs.values()), t_ms)
        return judged, ("plaus", "detection_in_future") not in inc

    def _check_alone(self, view: Any, t_ms: int) -> Any:
        """The broadcast with only the message frames that pass (the view itself if all do).
        DENM terminations are dropped and counted (``termination_unbound``): a signature shows who
        signed a termination, not that it is the originator of the actionID it ends, and without
        that binding any certificate holder could erase other stations' DENMs."""
        ended = len(getattr(view, "terminations", ()))
        if ended:
            self._counters["termination_unbound"] += ended
            view = view.subset(range(len(view.ids)), terminations=False)
        n = len(view.ids)
        if not n:
            return view
        now_us = self.timebase.time64_us(t_ms / 1000.0)
        now_its_ms = now_us // 1000
        plaus = self.plausibility
        keep = []
        for i in range(n):
            info = view.info(i)
            if not info.secured:
                self._counters["unsigned"] += 1
                continue
            record = view.record(i)
            v = self.verify.verify_message(record, now_us)
            if not v.ok:
                continue
            ssp_ok, front = self._content_verdict(record, v, info, now_us)
            if not ssp_ok:
                self._counters["ssp"] += 1
                continue
            if not plaus.detection_time(info.detection_its_ms, now_its_ms):
                continue
            if front is not None:
                plaus.counters[front] += 1
                continue
            keep.append(i)
        return view if len(keep) == n else view.subset(keep)

    def _content_verdict(self, record: bytes, v: Any, info: Any, now_us: int) -> tuple[bool, str | None]:
        got = self._content.get(record, now_us) if isinstance(record, bytes) else None
        if got is None:
            got = (den_ssp_permits(v.ssp, info.cause),
                   self.plausibility.front_reason(info.event_e7, info.trace, info.originator_e7))
            if not isinstance(record, bytes):
                return got
            self._content.put(record, got, now_us)
        return got

    def apply_crl(self, data: bytes) -> str | None:
        """A signed revocation list (``obu.core.crl_check``): applied and counted ``sec_crl_ok``,
        or refused and counted ``sec_crl_<reason>`` (the reason returned); the list held already
        is neither."""
        reason = apply_crl(self.verify.trust, data)
        if reason != HELD:
            self._counters[f"crl_{reason or 'ok'}"] += 1
        return None if reason == HELD else reason


__all__ = ["GATE_REASONS", "PLAUSIBILITY_REASONS", "Reason", "SecurityGate"]
