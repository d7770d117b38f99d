"""``python -m simbridge.attacker CONFIG.json``: the attacker process of a scenario with ``[attack]``
(shell; the decisions are ``simbridge/attack_plan.py``, the bridge side ``simbridge/attack.py``).

Not an OBU: a zenoh client of the run's router (loopback only, scouting off: ``obu.io.radio``)
with one subscription to the whole road's IVC keys. It takes part in the lockstep cycle so that
its packets reach the OBUs in the cycle they were made for, every run alike:

1. simbridge, once the honest stations of cycle t have published, sends it
   ``CycleClose(t, honest publishers)`` on ``cosim/<run>/down/attacker``;
2. it waits for those packets (the keys say which to wait for; what it learns of the vehicles
   comes from the packets), hands them to the plan, publishes the plan's packets on
   ``ivc/<road>/<cw>/<cell>/<KEY_STATION_BASE + i>`` tagged with cycle t, and answers
   ``StepAck("attacker", t, [(key station, key), ...])``;
3. simbridge adds those to the cycle's ``CycleClose`` for the OBU hosts, who wait for them as for
   any publisher's.

At ``Shutdown`` it writes ``attack.json`` (counts by kind) beside its ``attack.jsonl`` (one line
per packet: cycle, kind, key, size, what it claims) and says ``Bye``. It exits when its parent
(simbridge) dies or after ``idle_timeout_s`` without a message.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import secrets
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from obu.cosim import protocol as cp
from obu.cosim.control_seal import NONCE_BYTES, HostSeal
from obu.cosim.host import HARD_EXIT_AFTER_S, set_parent_death_signal
from obu.io.radio import RadioError, open_client
from obu.io.reception import MAX_AHEAD_MS, MAX_KEPT_AHEAD
from obu.wire import keyspace as ks
from simbridge.attack_plan import ATTACKER_HOST, KEY_STATION_BASE, AttackPlan, AttackSettings, Heard

log = logging.getLogger("simbridge.attacker")


class RoadEar:
    """Every honest ivc sample of the road, by cycle (the attacker's own keys are skipped)."""

    def __init__(self, session: zenoh.Session, road: str, key_base: int) -> None:
        self._sub = session.declare_subscriber(ks.ivc_road_selector(road),
                                               zenoh.handlers.FifoChannel(1 << 16))
        self._base = key_base
        self.samples: list[tuple[ks.IvcKey, int | None, bytes]] = []
        self.bad_keys = 0
        self.early = 0  # samples tagged far ahead (or too many ahead): dropped

    def _pull(self) -> None:
        while (s := self._sub.try_recv()) is not None:
            try:
                k = ks.parse_ivc_key(str(s.key_expr))
            except ks.ProtocolError:
                self.bad_keys += 1
                continue
            if k.station >= self._base:
                continue
            att = s.attachment
            self.samples.append((k, ks.parse_cycle_tag(att.to_bytes() if att is not None else None),
                                 s.payload.to_bytes()))

    def wait(self, senders: set[int], t_ms: int, timeout_s: float) -> list[tuple[ks.IvcKey, bytes]]:
        """The packets of cycle ``t_ms`` once those of ``senders`` are in (or the timeout passed);
        older ones are dropped."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._pull()
            have = {k.station for k, c, _ in self.samples if c == t_ms}
            if senders <= have or time.monotonic() > deadline:
                break
            time.sleep(0.0005)
        now = [(k, p) for k, c, p in self.samples if c == t_ms]
        later = [x for x in self.samples if x[1] is not None and x[1] > t_ms]
        # only the next cycles are kept (the receive buffer's bound, obu/io/reception.py)
        self.samples = [x for x in later if x[1] <= t_ms + MAX_AHEAD_MS][:MAX_KEPT_AHEAD]
        self.early += len(later) - len(self.samples)
        return now

    def close(self) -> None:
        self._sub.undeclare()


class Attacker:
    def __init__(self, cfg: dict[str, Any], session: zenoh.Session) -> None:
        from obu.core.config import ObuConfig
        from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH
        from obu.wire.ivc import wire_of

        self.cfg = cfg
        self.session = session
        self.run = cfg["run"]
        self.road = cfg["road"]
        obu = ObuConfig.from_tree(cfg["obu_tree"], base_dir=DEFAULT_OBU_CONFIG_PATH.parent)
        if obu.wire != "denm":
            raise ValueError(f"the attacker speaks the denm wire format, not [ivc] wire = {obu.wire!r}")
        insider = None
        if cfg.get("insider"):  # (station, its credentials): the compromised vehicle's ticket and key
            from obu.wire.secsigner import Credentials

            creds = Credentials.from_bytes(bytes.fromhex(cfg["insider"][1]))
            insider = (int(cfg["insider"][0]), creds.signer())
        self.plan = AttackPlan(AttackSettings.from_tree(cfg["attack"]), wire_of(obu), int(cfg["seed"]),
                               cell_m=max(obu.range_m, 1.0), cycle_s=obu.cycle_s,
                               road_length_m=float(cfg["road_length_m"]), insider=insider)
        self.key_base = KEY_STATION_BASE
        self.out = Path(cfg["out_dir"])
        self.records = (self.out / "attack.jsonl").open("w", encoding="utf-8")
        self.ear = RoadEar(session, self.road, self.key_base)
        self.inbox: queue.SimpleQueue[cp.Message] = queue.SimpleQueue()
        self.bad_messages = 0
        self.cycles = 0
        self._seal = HostSeal(bytes.fromhex(cfg["control_key"]), self.run, ATTACKER_HOST,
                              secrets.token_bytes(NONCE_BYTES))
        self._up = session.declare_publisher(ks.up_key(self.run, ATTACKER_HOST),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._down = session.declare_subscriber(ks.down_key(self.run, ATTACKER_HOST), self._on_down)

    def _on_down(self, sample: zenoh.Sample) -> None:
        try:
            self.inbox.put(cp.decode(self._seal.down(sample.payload.to_bytes())))
        except cp.ProtocolError:
            self.bad_messages += 1

    def send(self, msg: cp.Message) -> None:
        self._up.put(self._seal.up(msg.encode()))

    def on_close(self, close: cp.CycleClose) -> None:
        expected = cp.expected_senders(close, self.road, None, None)
        got = self.ear.wait(expected, close.t_ms, float(self.cfg["close_timeout_s"]))
        heard = [Heard(k.station, k.carriageway, k.cell, p) for k, p in got]
        pairs = []
        for i, inj in enumerate(self.plan.cycle(close.t_ms, heard)):
            key = ks.ivc_key(self.road, inj.carriageway, inj.cell, self.key_base + i)
            self.session.put(key, inj.payload, attachment=ks.cycle_tag(close.t_ms),
                             congestion_control=zenoh.CongestionControl.BLOCK)
            pairs.append((self.key_base + i, key))
            self.records.write(json.dumps({"t_ms": close.t_ms, "kind": inj.kind, "key": key,
                                           "n_bytes": len(inj.payload), **inj.claims}, sort_keys=True) + "\n")
        self.cycles += 1
        self.send(cp.StepAck(ATTACKER_HOST, close.t_ms, tuple(pairs)))

    def serve(self, parent_pid: int, idle_timeout_s: float) -> str:
        self.send(cp.Hello(ATTACKER_HOST, os.getpid(), 0))
        last = time.monotonic()
        while True:
            if parent_pid and os.getppid() != parent_pid:
                return "parent gone"
            try:
                msg = self.inbox.get(timeout=0.25)
            except queue.Empty:
                if time.monotonic() - last > idle_timeout_s:
                    return "idle timeout"
                continue
            last = time.monotonic()
            if isinstance(msg, cp.CycleClose):
                self.on_close(msg)
            elif isinstance(msg, cp.Shutdown):
                return "shutdown"
            else:
                self.bad_messages += 1

    def close(self, reason: str) -> None:
        self.records.close()
        summary = {"injected": dict(self.plan.injected), "total": sum(self.plan.injected.values()),
                   "cycles": self.cycles, "failed": self.plan.failed, "bad_messages": self.bad_messages,
                   "heard_undecodable": self.plan.undecodable_heard, "bad_keys": self.ear.bad_keys,
                   "heard_early": self.ear.early,
                   "settings": self.plan.s.as_dict(), "exit": reason}
        (self.out / "attack.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        try:
            self.send(cp.Bye(ATTACKER_HOST, reason))
        finally:
            self.ear.close()
            self._down.undeclare()
            self._up.undeclare()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if len(argv) != 1:
        print("usage: python -m simbridge.attacker CONFIG.json", file=sys.stderr)
        return 2
    cfg = json.loads(Path(argv[0]).read_text(encoding="utf-8"))
    parent = int(cfg.get("parent_pid", 0))
    if parent:
        set_parent_death_signal()
        if os.getppid() != parent:
            return 3
    try:
        session = open_client(cfg["endpoint"])  # loopback only, scouting off (obu.io.radio)
    except RadioError as exc:
        log.error("%s", exc)
        return 2
    try:
        attacker = Attacker(cfg, session)
        reason = attacker.serve(parent, float(cfg.get("idle_timeout_s", 60.0)))
        attacker.close(reason)
        log.info("attacker: %s; injected %s", reason, attacker.plan.injected)
    finally:
        # its files are written: a session close that blocks (a loaded machine) must not hold it
        timer = threading.Timer(HARD_EXIT_AFTER_S, os._exit, args=(0,))
        timer.daemon = True
        timer.start()
        session.close()
    return 0 if reason == "shutdown" else 3


if __name__ == "__main__":
    sys.exit(main())
