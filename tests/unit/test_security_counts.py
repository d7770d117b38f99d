"""summary.json's ``security_counters``: the gates' counters summed over a run's OBUs, the same
shape from an in-process run's core counters and from a process or fleet run's exit reports."""

from __future__ import annotations

import json

from simbridge.security import security_counts


def test_in_process_counters_and_exit_reports_give_the_same_sums(tmp_path):
    core = {"core_sec_sender_ok": 7, "core_sec_stale": 2, "core_plaus_off_road": 1, "core_samples": 99,
            "obus_started": 2}
    assert security_counts(tmp_path, core) == {"plaus_off_road": 1, "sec_sender_ok": 7, "sec_stale": 2}
    lines = [{"vid": 1, "pid": 5, "event_lines": 3, "security": {"sec_sender_ok": 4, "sec_stale": 2,
                                                                  "plaus_off_road": 0}},
             {"vid": 2, "pid": 6, "event_lines": 1, "security": {"sec_sender_ok": 3, "sec_stale": 0,
                                                                  "plaus_off_road": 1}}]
    text = "".join(json.dumps(x) + "\n" for x in lines) + '{"vid": 3, "secur\n5\n'  # a torn line, junk
    (tmp_path / "obu_exits.jsonl").write_text(text)
    assert security_counts(tmp_path) == {"plaus_off_road": 1, "sec_sender_ok": 7, "sec_stale": 2}


def test_an_unsigned_run_has_none(tmp_path):
    assert security_counts(tmp_path, {"core_samples": 5}) is None
    (tmp_path / "obu_exits.jsonl").write_text('{"vid": 1, "pid": 2, "event_lines": 3}\n')
    assert security_counts(tmp_path) is None
