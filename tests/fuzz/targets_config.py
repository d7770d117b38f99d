"""The fuzz ring's configuration decoders (the table of tests/fuzz/targets.py goes on here): the
OBU's TOML file and its ``key=value`` overrides, scenario files and their overrides, and the
dictionary tokens their mutations insert.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from obu.core.config import ObuConfig, apply_overrides
from tests.fuzz.target import REPO, _read_file, _text


# ---------------------------------------------------------------------- configuration files and overrides
def _toml_lines(path: Path) -> bytes:
    """A TOML file without its comment and blank lines (less to parse per input, the same tables)."""
    lines = path.read_bytes().splitlines()
    return b"\n".join(x for x in lines if x.strip() and not x.lstrip().startswith(b"#")) + b"\n"


def _obu_toml_seeds() -> list[bytes]:
    return [_toml_lines(REPO / "config" / "obu.toml")]


def _obu_toml_decode(data: bytes) -> Any:
    from obu.io.configfile import load_obu_config

    return load_obu_config(_read_file(data, "obu.toml"))


def _config_check(_data: bytes, config: ObuConfig) -> None:
    """An accepted start_utc is one the time base takes (the road is built at start: a polyline
    with coinciding points is refused there, by a GeoError, not by the config's validation)."""
    from obu.wire.timebase import TimeBase

    TimeBase.from_utc(config.start_utc)


def _overrides_seeds() -> list[bytes]:
    return [b"ivc.cycle_s=0.5\nivc.wire=jf1", b"map.polyline_deg=[[48.1, 11.5], [48.2, 11.6]]\ncan.dbc=x.dbc",
            b"detector.dummy_at_x_m = 2500\npredictor.method=tracking\nivc.relay=false",
            b"time.start_utc=\"2026-12-16T08:00:00.25Z\"\ncan.heading_message=\"\""]


_OVERRIDE_TOKENS = (b"ivc.", b"map.", b"can.", b"detector.", b"time.", b"predictor.", b"=", b".", b"\n",
                    b"start_utc=", b"\"2026-02-29T24:00:00.0001Z\"", b"1999-", b"-13-",
                    b"1e400", b"-0.0", b"nan", b"inf", b"9" * 400, b"[", b"]", b"{", b"}", b'"', b"'", b",",
                    b"true", b"1979-05-27T07:32:00Z", b"capacity", b"origin_deg", b"polyline_deg", b"range_m",
                    b"0x7fffffffffffffff", b"\x00", b"\xff", b"\xef\xbf\xbd", "\u0663".encode())


@functools.cache
def _obu_tree() -> dict[str, Any]:
    from obu.io.configfile import default_obu_tree

    return default_obu_tree()


def _overrides_decode(data: bytes) -> Any:
    tree = apply_overrides(_obu_tree(), _text(data).split("\n"))
    return ObuConfig.from_tree(tree, base_dir=REPO / "config")


def _scenario_seeds() -> list[bytes]:
    return [_toml_lines(REPO / "config" / "scenarios" / n) for n in ("paper.toml", "propagation.toml")]


def _scenario_decode(data: bytes) -> Any:
    from simbridge.scenario import load_scenario

    return load_scenario(_read_file(data, "scenario.toml"))


def _scenario_set_seeds() -> list[bytes]:
    return [b"obu.ivc.cycle_s=0.5\ntraffic.dt_s=0.25",
            b"road.geometry=points\nroad.points_deg=[[48.1, 11.5], [48.1, 11.51], [48.11, 11.52]]\n"
            b"road.length_m=1500\nblockage.x_m=1200",
            b"equipment.alpha=1.0\nrun.seed=99\nblockage.lanes=[0]"]


@functools.cache
def _paper_tree() -> dict[str, Any]:
    from obu.io.configfile import read_toml

    return read_toml(REPO / "config" / "scenarios" / "paper.toml")


def _scenario_set_decode(data: bytes) -> Any:
    # what load_scenario(paper.toml, overrides) does after reading the file
    from simbridge.scenario import scenario_from_tree

    return scenario_from_tree(apply_overrides(_paper_tree(), _text(data).split("\n")), "paper.toml")


_TOML_TOKENS = (*_OVERRIDE_TOKENS, b"[ivc]\n", b"[map]\n", b"[obu.ivc]\n", b"[road]\n", b"[traffic]\n",
                b"geometry = \"points\"\n", b"backend = \"sumo\"\n", b"points_deg = [[0, 0], [0, 0.01]]\n",
                b"radius_m = 1e-300\n", b"= 1e308\n", b"[[x]]\n", b"\"\"\"", b"\\u0000")
_SCENARIO_TOKENS = (*_TOML_TOKENS, b"obu.", b"road.", b"traffic.", b"run.", b"blockage.", b"equipment.",
                    b"record.", b"drivers.", b"mobil.", b"sumo.", b"cosim.", b"length_m", b"lanes", b"dt_s",
                    b"duration_s")
