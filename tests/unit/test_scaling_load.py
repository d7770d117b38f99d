"""bench/scaling.py's window summary of the OBU logs: what the stores held and the broadcasts carried."""

from __future__ import annotations

import json
from pathlib import Path

from tests.benchmod import load_bench

scaling = load_bench("scaling")


def _line(**e: object) -> bytes:
    if e["kind"] in ("sent", "received", "dropped"):  # as the OBU writes them: "kind" first
        first = {"kind": e.pop("kind"), **dict(sorted(e.items()))}
        return (json.dumps(first, separators=(",", ":")) + "\n").encode()
    return (json.dumps(dict(sorted(e.items())), separators=(",", ":")) + "\n").encode()  # keys sorted


LOG = [
    _line(kind="detection", t_s=1.0, origin_id=7, seq=0, front=1, carriageway=0, x_m=10.0, v_mps=3.0,
          v_ema_mps=9.0),                                                            # store 1 (outside)
    _line(kind="received", t_s=2.0, sender_id=3, sender_x_m=0.0, n_messages=5, n_new=3),  # store 4
    _line(kind="sent", t_s=2.0, n_messages=4, n_bytes=1000),                             # in: store 4
    _line(kind="prediction", t_s=2.0, n=3),                                              # ignored
    _line(kind="detection", t_s=3.0, origin_id=7, seq=1, front=2, carriageway=0, x_m=30.0, v_mps=9.0,
          v_ema_mps=3.0),                                                            # store 5
    _line(kind="dropped", t_s=3.0, reason="passed", origin_id=1, seq=0),                 # store 4
    _line(kind="dropped", t_s=3.5, reason="capacity", origin_id=2, seq=0),               # store 3
    _line(kind="sent", t_s=4.0, n_messages=3, n_bytes=800),                              # in: store 3
    _line(kind="received", t_s=5.0, sender_id=4, sender_x_m=0.0, n_messages=2, n_new=2),  # outside
    _line(kind="sent", t_s=6.0, n_messages=5, n_bytes=1200),                             # outside
]


def test_one_log_by_hand() -> None:
    got = scaling.obu_load(LOG, 1.5, 4.0)  # t0 < t_s <= t1
    assert got == {"broadcasts": 2, "bytes": 1800, "frames": 7, "store_sum": 4 + 3, "store_max": 4,
                   "detections": 1, "received": 1}


def test_window_over_obus_by_hand(tmp_path: Path) -> None:
    other = {"broadcasts": 3, "bytes": 600, "frames": 2, "store_sum": 30, "store_max": 12,
             "detections": 0, "received": 9}
    got = scaling.window_load([scaling.obu_load(LOG, 1.5, 4.0), other], 2.5)
    # 5 broadcasts: 2400 bytes, 9 frames, 37 messages in the stores at them; over 2.5 s
    assert got == {"packets_per_sim_s": 2.0, "bytes_per_sim_s": 960.0, "frames_per_broadcast": 1.8,
                   "messages_per_store": 7.4, "store_max": 12, "detections_per_sim_s": 0.4,
                   "received_per_sim_s": 4.0}
    (tmp_path / "obu-1.jsonl").write_bytes(b"".join(LOG))
    (tmp_path / "obu-2.jsonl").write_bytes(b"".join(LOG[:3]))
    both = scaling.load_in_window(tmp_path, 1.5, 4.0)
    assert both["packets_per_sim_s"] == 3 / 2.5 and both["messages_per_store"] == round((7 + 4) / 3, 2)
    assert scaling.window_load([], 1.0)["frames_per_broadcast"] == 0.0  # no broadcast: no division by 0
