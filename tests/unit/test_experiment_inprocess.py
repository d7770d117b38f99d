"""In-process mode: deterministic logs, the prefilter changes nothing, the CAN codec quantises."""

from __future__ import annotations

import json

import numpy as np
import pytest

from obu.wire.canframes import VehicleFrameEncoder, VehicleInputDecoder, load_dbc
from simbridge.inprocess import InProcessFleet, apply_sample, run_inprocess
from simbridge.scenario import load_scenario
from simbridge.traffic.engine import TrafficEngine
from simbridge.vehinputs import VehicleInputs

SHORT = ["traffic.duration_s=300", "equipment.alpha=0.1"]


def _logs(d):
    return {p.name: p.read_bytes() for p in sorted((d / "events").glob("obu-*.jsonl"))}


@pytest.fixture(scope="module")
def paper_short():
    return load_scenario("config/scenarios/paper.toml", SHORT)


def test_same_seed_same_logs_and_run_folder(tmp_path, paper_short):
    a = run_inprocess(paper_short, tmp_path / "a", progress=False)
    b = run_inprocess(paper_short, tmp_path / "b", progress=False)
    la, lb = _logs(tmp_path / "a"), _logs(tmp_path / "b")
    assert la == lb and len(la) == a.counters["obus_started"] > 5
    assert (tmp_path / "a" / "trajectories.parquet").exists()
    assert json.loads((tmp_path / "a" / "run.json").read_text())["mode"] == "inprocess"
    assert a.sim_s == pytest.approx(300.0) and b.counters == a.counters
    # every OBU that ever ran has its log, and the events are well-formed lines of the core
    kinds = {json.loads(line)["kind"] for blob in la.values() for line in blob.decode().splitlines()}
    assert {"sent", "received"} <= kinds


def test_prefilter_does_not_change_the_event_logs(paper_short):
    cfg = paper_short.obu_config()

    def drive(prefilter: bool) -> dict[int, list[str]]:
        out: dict[int, list[str]] = {}
        fleet = InProcessFleet(cfg, paper_short.seed, prefilter=prefilter,
                               on_close=lambda v, lines: out.setdefault(v, list(lines)))
        eng, inputs = TrafficEngine.from_scenario(paper_short), VehicleInputs(cfg)
        for _ in range(round(200 / eng.dt_s)):
            eng.step()
            s = eng.snapshot()
            e, t_s = s.equipped, s.step_t_s
            fleet.step(t_s, inputs.read(t_s, s.vid[e], s.v_mps[e], s.x_m[e], s.carriageway[e]))
        fleet.close_all()
        return out, fleet.counters

    with_pf, c1 = drive(True)
    without, c2 = drive(False)
    assert with_pf == without
    assert c1["packets_delivered"] < c2["packets_delivered"]  # it did skip far senders


def test_samples_pass_through_the_can_codec_quantisation(paper_short):
    """The core sees the CAN-quantised position and speed, not the engine's floats."""
    from obu.core.obu_core import ObuCore

    cfg = paper_short.obu_config()
    db = load_dbc(cfg.dbc_path)
    enc, dec = VehicleFrameEncoder(db), VehicleInputDecoder.from_config(cfg, db)
    sample = None
    for fid, data in enc.encode_step(12.25, 27.123456789, 1234.56789, 0):
        sample = dec.feed(fid, data) or sample
    core = ObuCore(5, cfg, 0)
    apply_sample(core, sample)
    assert core.x_m == sample.x_m and core.x_m != 1234.56789
    assert abs(core.x_m - 1234.56789) < 1.0 and abs(core.v_mps - 27.123456789) < 0.1
    assert apply_sample(core, None) == []


def test_vehicle_leaving_closes_its_obu(paper_short):
    closed = []
    fleet = InProcessFleet(paper_short.obu_config(), 0, on_close=lambda v, lines: closed.append(v))
    inputs = VehicleInputs(paper_short.obu_config())
    first = inputs.read(1.0, np.array([3, 1]), np.array([30.0, 30.0]), np.array([100.0, 200.0]),
                        np.array([0, 1]))
    assert [i.vid for i in first] == [1, 3] and all(i.sample is not None and not i.error for i in first)
    fleet.step(1.0, first)
    assert fleet.active == [1, 3]
    fleet.step(1.25, inputs.read(1.25, np.array([3]), np.array([30.0]), np.array([107.5]), np.array([0])))
    assert closed == [1] and fleet.active == [3]
    fleet.close_all()
    assert closed == [1, 3] and fleet.counters["obus_started"] == 2


def test_frames_as_values_and_as_recorded_bytes_give_the_same_logs(tmp_path):
    """The default run hands its CAN frames over as values (``vehframes.StepReader``); a run that
    records them (``[record] can``) makes the bytes and decodes them frame by frame: same logs."""
    paper = "config/scenarios/paper.toml"
    direct = run_inprocess(load_scenario(paper, SHORT), tmp_path / "v", progress=False)
    recorded = run_inprocess(load_scenario(paper, [*SHORT, "record.can=true"]),
                             tmp_path / "b", progress=False)
    assert not (tmp_path / "v" / "can").exists() and any((tmp_path / "b" / "can").glob("obu-*.log"))
    la, lb = _logs(tmp_path / "v"), _logs(tmp_path / "b")
    assert la == lb and len(la) > 5
    assert direct.counters == {k: v for k, v in recorded.counters.items() if k in direct.counters}
