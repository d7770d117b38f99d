"""obu/io/parttimes.py: wrapped parts count their calls and their clock's time, module functions
are wrapped where they were imported by name too, a fork starts from zero, bad names are kept
aside, and the report is written (or its failure logged) without failing the process."""

from __future__ import annotations

import json
import sys
import types

import pytest

from obu.io import parttimes


class _Clock:
    """A clock that advances by the seconds the wrapped function says it spent."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def fake_module(monkeypatch):
    clock = _Clock()
    mod = types.ModuleType("parttimes_fake")

    def work(seconds: float, fail: bool = False) -> str:
        clock.now += seconds
        if fail:
            raise RuntimeError("boom")
        return "done"

    class Thing:
        def step(self, seconds: float) -> float:
            clock.now += seconds
            return seconds * 2

    mod.work, mod.Thing = work, Thing
    user = types.ModuleType("parttimes_user")
    user.work = work  # as after `from parttimes_fake import work`
    monkeypatch.setitem(sys.modules, "parttimes_fake", mod)
    monkeypatch.setitem(sys.modules, "parttimes_user", user)
    return mod, user, clock


def test_calls_and_seconds_of_methods_and_functions(fake_module):
    mod, user, clock = fake_module
    pt = parttimes.PartTimes(clock=clock)
    assert pt.install(["parttimes_fake:work", "parttimes_fake:Thing.step"]) == [
        "parttimes_fake:work", "parttimes_fake:Thing.step"]
    thing = mod.Thing()
    assert thing.step(0.25) == 0.5 and thing.step(0.5) == 1.0   # results pass through
    assert mod.work(1.0) == "done"
    assert user.work(2.0) == "done"          # the name imported elsewhere is the wrapped one too
    with pytest.raises(RuntimeError):         # an exception passes through and is still timed
        mod.work(4.0, fail=True)
    assert pt.calls == {"Thing.step": 2, "work": 3}
    assert pt.seconds["Thing.step"] == pytest.approx(0.75)
    assert pt.seconds["work"] == pytest.approx(7.0)


def test_names_that_do_not_resolve_are_kept_aside(fake_module):
    pt = parttimes.PartTimes(clock=fake_module[2])
    got = pt.install(["parttimes_fake:missing", "no.such.module:f", "parttimes_fake", "parttimes_fake:work"])
    assert got == ["parttimes_fake:work"]
    assert pt.missing == ["parttimes_fake:missing", "no.such.module:f", "parttimes_fake"]


def test_from_env_installs_once_and_a_fork_starts_from_zero(fake_module, monkeypatch, tmp_path):
    mod = fake_module[0]
    monkeypatch.setattr(parttimes, "_ACTIVE", None)
    assert parttimes.from_env({}) is None     # off without the variable
    env = {parttimes.PARTS_ENV: str(tmp_path), parttimes.NAMES_ENV: "parttimes_fake:work"}
    pt = parttimes.from_env(env)
    assert pt is not None and parttimes.from_env(env) is pt
    mod.work(0.0)
    assert pt.calls["work"] == 1              # wrapped once, not twice
    monkeypatch.setattr(parttimes.os, "getpid", lambda: pt.pid + 1)  # as in a forked child
    assert parttimes.from_env(env) is pt and pt.calls == {}


def test_report_is_written_and_a_failure_only_logged(fake_module, tmp_path, caplog):
    mod, _user, clock = fake_module
    pt = parttimes.PartTimes(clock=clock)
    pt.install(["parttimes_fake:work"])
    mod.work(1.5)
    path = parttimes.write_report(pt, "run", {parttimes.PARTS_ENV: str(tmp_path)})
    got = json.loads(path.read_text())
    assert got["command"] == "run" and got["parts"] == {"work": {"calls": 1, "cpu_s": 1.5}}
    assert got["main_thread"]["user_s"] >= 0.0 and got["process"]["user_s"] >= got["main_thread"]["user_s"]
    assert parttimes.write_report(pt, "run", {parttimes.PARTS_ENV: str(tmp_path / "gone" / "x")}) is None
    assert "not written" in caplog.text
