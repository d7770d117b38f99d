"""The collector's thresholds during a run (obu/io/gcpolicy.py): raised within, restored after."""

from __future__ import annotations

import gc

import pytest

from obu.io.gcpolicy import RUN_GEN0_THRESHOLD, collecting_less
from simbridge.inprocess import run_inprocess
from simbridge.scenario import load_scenario


@pytest.fixture
def thresholds():
    before = gc.get_threshold()
    gc.set_threshold(700, 10, 10)  # CPython's defaults (the gc module's documentation)
    yield
    gc.set_threshold(*before)


def test_young_threshold_raised_within_and_restored_after(thresholds):
    with collecting_less():
        assert gc.get_threshold() == (20_000, 10, 10)
    assert gc.get_threshold() == (700, 10, 10)


def test_restored_after_an_error(thresholds):
    with pytest.raises(RuntimeError), collecting_less():
        raise RuntimeError("the run failed")
    assert gc.get_threshold() == (700, 10, 10)


def test_never_collects_more_often_than_before(thresholds):
    gc.set_threshold(RUN_GEN0_THRESHOLD * 3, 5, 7)
    with collecting_less():
        assert gc.get_threshold() == (RUN_GEN0_THRESHOLD * 3, 5, 7)
    assert gc.get_threshold() == (RUN_GEN0_THRESHOLD * 3, 5, 7)


class _Seen:
    """An observer of run_inprocess that notes the collector's thresholds at each step."""

    def __init__(self) -> None:
        self.at_steps: set[tuple[int, int, int]] = set()
        self.lines: list[object] = []  # the event lines the run hands on (unread here)

    def open(self, *_args: object, **_kw: object) -> None:
        pass

    def step(self, _t_s: float, _snap: object) -> None:
        self.at_steps.add(gc.get_threshold())

    def close(self, _info: object) -> None:
        pass


def test_an_inprocess_run_steps_with_it_and_gives_the_defaults_back(tmp_path, thresholds):
    sc = load_scenario("config/scenarios/paper.toml", ["traffic.duration_s=20", "equipment.alpha=0.1"])
    seen = _Seen()
    run_inprocess(sc, tmp_path, progress=False, observer=seen)
    assert seen.at_steps == {(20_000, 10, 10)}
    assert gc.get_threshold() == (700, 10, 10)
