"""The bridge side of the attacker scenario (shell): start the attacker process, give it every
cycle, add its packets to the cycle's close (docs/v2x.md, "The attacker scenario").

A scenario with an ``[attack]`` section runs ``python -m simbridge.attacker`` beside the OBUs
(process and fleet mode; the in-process mode has no zenoh and refuses such a scenario). At each
cycle the bridge calls ``AttackDriver.cycle(t_ms, honest publishers)`` after the honest step
acks: the attacker hears those packets, publishes its own and names them; the bridge then sends
the OBU hosts one ``CycleClose`` with both, so that they wait for the attacker's packets as for
any other and the run stays deterministic (the same seed: the same attack, the same logs).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError
from obu.cosim import protocol as cp
from obu.io.control_key import env_without_key
from simbridge.attack_plan import (
    ATTACKER_HOST,
    INSIDER_STATION,
    AttackSettings,
    attack_settings,
    refuse_inprocess,
)

__all__ = ["AttackDriver", "attack_settings", "refuse_inprocess"]

log = logging.getLogger(__name__)

ROOT = str(Path(__file__).resolve().parents[1])


class AttackDriver:
    """The attacker process and its per-cycle exchange (see the module docstring)."""

    host = ATTACKER_HOST

    def __init__(self, settings: AttackSettings, control: Any, out: Path, cfg: dict[str, Any],
                 timeout_s: float, fault: Callable[..., None]) -> None:
        self.settings = settings
        self.control = control
        self.out = out
        self.timeout_s = timeout_s
        self._fault = fault
        self.answer: cp.StepAck | None = None
        self.hello = False
        self.report: dict[str, Any] | None = None  # after close: what the bridge writes to cosim.json
        self.counters = {"cycles": 0, "packets": 0, "timeouts": 0}
        logs = out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        path = logs / "attacker-config.json"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # only this user reads it
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({**cfg, "run": control.run_id, "endpoint": control.endpoint, "out_dir": str(out),
                       "control_key": control.host_key(ATTACKER_HOST).hex(),  # its own, as a node has
                       "parent_pid": os.getpid(), "attack": settings.as_dict()}, f, sort_keys=True)
        self._config_path = path
        control.add_host(ATTACKER_HOST)
        self._log = (logs / "attacker.log").open("ab")
        env = env_without_key(os.environ) | {"PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "simbridge.attacker", str(path)],
                                     stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT, env=env)

    @classmethod
    def of_bridge(cls, bridge: Any) -> AttackDriver | None:
        """Started for a ``simbridge.cosim.bridge.Bridge`` in its ``_open`` (control channel up) if
        its scenario has ``[attack]`` (else None); returns once the attacker said Hello."""
        settings = attack_settings(bridge.scenario)
        if settings is None:
            return None
        s = bridge.settings
        cfg = {"obu_tree": bridge.obu_tree, "seed": bridge.seed, "road": s.road,
               "idle_timeout_s": s.idle_timeout_s, "close_timeout_s": s.close_timeout_s,
               "road_length_m": float(bridge.scenario.road.length_m)}
        if settings.insider:  # a compromised vehicle: one valid ticket and key of the scenario PKI
            if bridge.keys is None:
                raise ConfigError("[attack] insider = true needs a signed run (obu.ivc.security = \"on\")")
            cfg["insider"] = [INSIDER_STATION, bridge.keys.pki.credentials(INSIDER_STATION).to_bytes().hex()]
        # the bridge's fault log and message pump
        driver = cls(settings, bridge.control, bridge.out, cfg, s.step_timeout_s + s.close_timeout_s,
                     bridge._fault_now)
        bridge.attack = driver  # its _pump hands the attacker's Hello to the driver
        driver.wait_hello(bridge._until, s.ready_timeout_s)
        return driver

    def feed(self, msg: cp.Message) -> bool:
        """Take a message if it is the attacker's (the bridge's ``_pump`` offers each one)."""
        if getattr(msg, "host", None) != ATTACKER_HOST:
            return False
        if isinstance(msg, cp.Hello):
            self.hello = True
        elif isinstance(msg, cp.StepAck):
            self.answer = msg
        elif isinstance(msg, cp.Bye):
            log.info("attacker: bye (%s)", msg.reason)
        return True

    def wait_hello(self, until: Callable[[Callable[[], bool], float], bool], timeout_s: float) -> None:
        if not until(lambda: not self.hello and self.proc.poll() is None, time.monotonic() + timeout_s) \
                or not self.hello:
            raise ConfigError(f"the attacker process did not start (see {self.out}/logs/attacker.log)")
        self._config_path.unlink(missing_ok=True)  # read at its start (it may hold the insider's key)

    def cycle(self, t_ms: int, published: list[tuple[int, str]],
              until: Callable[[Callable[[], bool], float], bool]) -> list[tuple[int, str]]:
        """The attacker's packets of cycle ``t_ms`` as (key station, key), after it heard ``published``."""
        if self.proc.poll() is not None:
            return []
        self.answer = None
        self.control.send(ATTACKER_HOST, cp.CycleClose(t_ms, tuple(published)))
        waiting = lambda: (self.answer is None or self.answer.t_ms != t_ms) and self.proc.poll() is None  # noqa: E731
        until(waiting, time.monotonic() + self.timeout_s)
        if self.answer is None or self.answer.t_ms != t_ms:
            self.counters["timeouts"] += 1
            self._fault("attacker_timeout", t_ms=t_ms, alive=self.proc.poll() is None)
            return []
        self.counters["cycles"] += 1
        self.counters["packets"] += len(self.answer.stations)
        return list(self.answer.stations)

    def close(self) -> dict[str, Any]:
        """Shut the attacker down (it writes attack.json); ``report``: what the bridge reports of it."""
        if self.proc.poll() is None:
            self.control.send(ATTACKER_HOST, cp.Shutdown("run complete"))
            try:
                self.proc.wait(timeout=30.0)  # it writes attack.json, then closes its session
            except subprocess.TimeoutExpired:
                self._fault("attacker_no_exit")
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        self._log.close()
        self.report = {**self.counters, "returncode": self.proc.returncode}
        return self.report

