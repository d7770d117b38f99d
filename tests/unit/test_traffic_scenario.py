"""Scenario loader: values, overrides, the [obu] merge and every kind of broken input."""

from __future__ import annotations

from pathlib import Path

import pytest

from obu.core.config import ConfigError
from simbridge.scenario import SCENARIO_DIR, load_scenario

PAPER = SCENARIO_DIR / "paper.toml"


def test_paper_scenario_values() -> None:
    sc = load_scenario(PAPER)
    assert sc.name == "paper"
    assert sc.road.length_m == 5000.0 and sc.road.lanes == 2 and sc.road.carriageways == 2
    assert sc.traffic.inflow_veh_h_lane == (1800.0, 1800.0)
    assert sc.drivers.v0_mean_mps == pytest.approx(120.0 / 3.6)
    assert sc.drivers.v0_sd_mps == pytest.approx(18.0 / 3.6)
    assert sc.alpha == 0.03
    assert sc.blockage is not None and sc.blockage.carriageway == 0
    assert sc.traffic.duration_s == 1200.0 and sc.traffic.dt_s == 0.25  # paper.toml
    assert sc.raw["road"]["length_m"] == 5000.0


def test_propagation_scenario_values() -> None:
    sc = load_scenario("propagation")
    assert sc.road.length_m == 10000.0
    assert sc.traffic.inflow_veh_h_lane == (1240.0, 1240.0)
    assert sc.blockage is None


def test_overrides_and_obu_section(tmp_path: Path) -> None:
    sc = load_scenario(PAPER, ["traffic.inflow_veh_h_lane=[1500, 1200]", "blockage.enabled=false",
                               "obu.ivc.cycle_s=0.5", "drivers.v0_mean_kmh=100", "cosim.warm_pool=5"])
    assert sc.traffic.inflow_veh_h_lane == (1500.0, 1200.0)
    assert sc.blockage is None
    assert sc.drivers.v0_mean_mps == pytest.approx(100.0 / 3.6)
    cfg = sc.obu_config()
    assert cfg.cycle_s == 0.5
    assert cfg.range_m == 250.0  # the rest from config/obu.toml
    base = load_scenario(PAPER).section("cosim")
    assert sc.section("cosim") == {**base, "warm_pool": 5}  # the override, the rest from the file
    assert sc.section("no_such_section") == {}


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(("text", "overrides", "needle"), [
    ("[roads]\nlength_m = 5\n", [], "unknown section [roads]"),
    ("[road]\nlenght_m = 5000.0\n", [], "unknown key 'lenght_m'"),
    ("[road]\nlength_m = 'long'\n", [], "not a number"),
    ("[road]\nlength_m = -5.0\n", [], "outside"),
    ("[road]\nlanes = 2.5\n", [], "not a whole number"),
    ("[traffic]\ndt_s = 0.0\n", [], "dt_s"),
    ("[traffic]\ndt_s = 0.3\nduration_s = 900.0\n", [], "multiple"),
    ("[traffic]\ninflow_veh_h_lane = [1800.0]\n", [], "one per"),
    ("[drivers]\nv0_min_kmh = 150.0\nv0_max_kmh = 100.0\n", [], "above"),
    ("[blockage]\nlanes = [0, 5]\nx_m = 1.0\nstart_s = 1.0\nduration_s = 1.0\n", [], "lanes"),
    ("[blockage]\nlanes = [0]\n", [], "x_m is missing"),
    ("[blockage]\nx_m = 1.0\nstart_s = 1.0\nduration_s = 90.0\nperiod_s = 90.0\n", [], "period_s"),
    ("[mobil]\nenabled = 'yes'\n", [], "true/false"),
    ("[obu.ivc]\ncycle_sec = 2.0\n", [], "[obu]"),
    ("[obu.ivc]\ncycle_s = 0.6\n", [], "multiple"),
    ("road = 5\n", [], "must be a table"),
    ("[road\n", [], "not valid TOML"),
    ("", ["road.length_m"], "section.key=value"),
    ("[road]\nlength_m = 5000.0\n", ["road.length_m.x=1"], "is a value"),
    ("", ["equipment.alpha=1.5"], "outside"),
])
def test_broken_scenarios_give_a_clear_config_error(tmp_path: Path, text: str, overrides: list[str],
                                                    needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path, text), overrides)
    assert needle in str(info.value)


def test_periodic_blockage_comes_back_every_period() -> None:
    sc = load_scenario(PAPER, ["blockage.start_s=180.0", "blockage.duration_s=90.0",
                               "blockage.period_s=1200.0"])
    b = sc.blockage
    assert b is not None and b.period_s == 1200.0
    # active in [180, 270), [1380, 1470), [2580, 2670), ... (hand-computed from the settings)
    on = [180.0, 269.75, 1380.0, 1469.75, 2580.0, 21780.0]
    off = [0.0, 179.75, 270.0, 1379.75, 1470.0, 2670.0]
    assert all(b.active(t) for t in on) and not any(b.active(t) for t in off)
    once = load_scenario(PAPER).blockage
    assert once is not None and once.period_s == 0.0 and once.active(180.0) and not once.active(1380.0)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")


def test_a_scenarios_own_relative_dbc_is_found_beside_it(tmp_path: Path) -> None:
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "my.dbc").write_bytes((SCENARIO_DIR.parent / "vehicle.dbc").read_bytes())
    (folder / "s.toml").write_text(PAPER.read_text() + '\n[obu.can]\ndbc = "my.dbc"\n')
    assert load_scenario(folder / "s.toml").obu_config().dbc_path == str((folder / "my.dbc").resolve())
    # an absolute one and config/obu.toml's own are kept as they are
    assert load_scenario(PAPER).obu_config().dbc_path == str(SCENARIO_DIR.parent / "vehicle.dbc")
