"""In-run CPU time of named functions of an OBU process (shell; a measuring aid, off by default).

A profiler changes what it measures here: cProfile makes the many small calls of a step about
three times slower, and a sampling profiler reaches neither the zygote's forked children nor the
start of a short-lived process. A run's OBU processes also run cold (some 25 of them take turns
on two cores), so a function costs several times what a warm microbenchmark of it says. This
module measures what a function costs inside the run: with ``OBU_PART_TIMES=DIR`` in simbridge's
environment (inherited by every ``obu`` process: forked by the zygote or started), each process
wraps the functions of ``PARTS`` (or of ``OBU_PART_NAMES``, comma-separated ``module:Qual.name``)
with a thread CPU clock, and at the end of its ``obu`` command writes ``DIR/parts-PID.json``: the
CPU of the process and of its main thread (``getrusage``), and per part its calls and the
inclusive CPU seconds of the threads that called it. A wrapper adds about a microsecond per call.
``bench/cosim_parts.py`` runs a co-simulation with it and sums the processes.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import resource
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

PARTS_ENV = "OBU_PART_TIMES"   # DIR: switch it on, the reports go there
NAMES_ENV = "OBU_PART_NAMES"   # optional: the parts to wrap instead of PARTS

# an OBU's step and cycle, outermost first (inclusive times: a part contains the parts it calls)
PARTS: tuple[str, ...] = (
    "obu.cosim.host:LockstepHost._read_bus", "obu.cosim.host:LockstepHost._close",
    "obu.io.canio:drain_frames", "obu.cosim.station:Station.on_frame",
    "obu.wire.canframes:VehicleInputDecoder.feed_frame", "obu.io.node:ObuNode.ingest",
    "obu.io.node:ObuNode.run_cycle", "obu.io.node:ObuNode.deliver", "obu.io.node:ObuNode.finish",
    "obu.io.node:ObuNode.flush_events", "obu.core.obu_core:ObuCore.on_sample",
    "obu.core.obu_core:ObuCore.on_cycle", "obu.core.obu_core:ObuCore._encode",
    "obu.core.obu_core:ObuCore._accept", "obu.io.reception:route", "obu.io.reception:Reception.wait_for",
    "obu.io.radio:ZenohRadio.publish", "obu.wire.ivc_denm:DenmWire.decode",
    "obu.wire.ivc_denm:DenmWire.broadcast", "obu.core.store:MessageStore.receive",
    "obu.wire.secsigner:FrameSigner.sender", "obu.core.security_gate:SecurityGate.check_sender",
    "obu.core.security_gate:SecurityGate.check_messages", "obu.core.verify:VerifyService.verify_sender",
    "obu.wire.seccrypto:sign", "obu.wire.seccrypto:sign_prehashed", "obu.wire.seccrypto:verify",
)


class PartTimes:
    """The wrapped parts of one process: calls and CPU seconds per part since ``reset``."""

    def __init__(self, clock: Callable[[], float] = time.thread_time) -> None:
        self.clock = clock
        self.seconds: Counter[str] = Counter()
        self.calls: Counter[str] = Counter()
        self.missing: list[str] = []
        self.pid = os.getpid()

    def reset(self) -> None:
        self.seconds.clear()
        self.calls.clear()
        self.pid = os.getpid()

    def install(self, names: Iterable[str]) -> list[str]:
        """Wrap each ``module:Qual.name``; the ones that do not resolve are kept in ``missing``
        (a measurement of the parts that exist beats none). Returns the parts wrapped."""
        done = []
        for name in names:
            try:
                self._wrap(name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.missing.append(name)
                log.warning("part times: %s not wrapped: %s", name, exc)
            else:
                done.append(name)
        return done

    def _wrap(self, name: str) -> None:
        module_name, sep, qual = name.partition(":")
        if not sep or not qual:
            raise ValueError("a part is module:Qual.name")
        owner: Any = importlib.import_module(module_name)
        *path, attr = qual.split(".")
        for step in path:
            owner = getattr(owner, step)
        inner = getattr(owner, attr)
        if not callable(inner):
            raise ValueError(f"{qual} is not callable")
        wrapped = self._timed(qual, inner)
        setattr(owner, attr, wrapped)
        if not path:  # a module function: also where another module imported it by name
            for mod in list(sys.modules.values()):
                if mod is not None and getattr(mod, attr, None) is inner:
                    setattr(mod, attr, wrapped)

    def _timed(self, label: str, inner: Callable[..., Any]) -> Callable[..., Any]:
        clock, seconds, calls = self.clock, self.seconds, self.calls

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                seconds[label] += clock() - t0
                calls[label] += 1

        timed.__wrapped__ = inner  # type: ignore[attr-defined]
        return timed

    def report(self, command: str) -> dict[str, Any]:
        """This process's figures (call it from the main thread: its rusage is the main thread's)."""
        own = resource.getrusage(resource.RUSAGE_SELF)
        main = resource.getrusage(resource.RUSAGE_THREAD)
        return {"pid": os.getpid(), "command": command,
                "process": {"user_s": own.ru_utime, "system_s": own.ru_stime},
                "main_thread": {"user_s": main.ru_utime, "system_s": main.ru_stime},
                "parts": {k: {"calls": self.calls[k], "cpu_s": round(self.seconds[k], 6)}
                          for k in sorted(self.calls)},
                "missing": list(self.missing)}


_ACTIVE: PartTimes | None = None


def from_env(environ: dict[str, str] | None = None) -> PartTimes | None:
    """The process's part times if ``OBU_PART_TIMES`` is set (installed once per process; a
    forked child inherits the wrappers and starts its counts from zero), else None."""
    global _ACTIVE
    env = os.environ if environ is None else environ
    if not env.get(PARTS_ENV):
        return None
    if _ACTIVE is None:
        names = [n.strip() for n in env.get(NAMES_ENV, "").split(",") if n.strip()] or PARTS
        _ACTIVE = PartTimes()
        _ACTIVE.install(names)
    elif _ACTIVE.pid != os.getpid():
        _ACTIVE.reset()
    return _ACTIVE


def write_report(parts: PartTimes, command: str, environ: dict[str, str] | None = None) -> Path | None:
    """``DIR/parts-PID.json``; None (logged) if it cannot be written: a measurement never fails a run."""
    env = os.environ if environ is None else environ
    path = Path(env.get(PARTS_ENV, ".")) / f"parts-{os.getpid()}.json"
    try:
        path.write_text(json.dumps(parts.report(command), sort_keys=True) + "\n", encoding="utf-8")
    except OSError as exc:
        log.warning("part times: %s not written: %s", path, exc)
        return None
    return path


__all__ = ["NAMES_ENV", "PARTS", "PARTS_ENV", "PartTimes", "from_env", "write_report"]
