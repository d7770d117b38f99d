"""The live view in a real browser: a short process-mode run with ``--view``, watched by headless
Chromium (Debian's ``chromium`` + ``chromium-driver``, driven by selenium).

The run is paced at 4x real time so that the page is watched while it goes: the test waits for
vehicles and for an active JamWarning to appear, then for the run to finish, and checks what the
page shows against the run folder: every jam-front message against the ``detection`` events of
``events/obu-*.jsonl``, every OBU's warning (and the one seen mid-run) against the JamWarning
frames in ``obu_frames.jsonl``, the counters against the logs and ``cosim.json``, the vehicles
against the trajectories, and its event logs against an in-process run of the same scenario
(watching changes nothing). Without chromium the test skips, saying why; under ``CI=true`` it fails.
``JAMFRONT_VIEW_SCREENSHOT=PATH`` also saves the final screenshot there.
"""

from __future__ import annotations

import http.client
import json
import math
import os
import random
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simbridge.inprocess import run_inprocess
from simbridge.recorder import read_trajectories, trajectory_arrays
from simbridge.scenario import SCENARIO_DIR, load_scenario

# paced: on the wall clock, so `make test` runs it alone; private_netns: tests/conftest.py
pytestmark = [pytest.mark.hil, pytest.mark.paced, pytest.mark.usefixtures("private_netns")]

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=100",
         "equipment.alpha=0.1", "cosim.mode=realtime", "cosim.realtime_factor=4"]
CHROMIUM_ARGS = ["--no-sandbox", "--headless", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                 "--window-size=1280,1400"]


def _need(ok: bool, reason: str) -> None:
    if ok:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: the browser test must run)")
    pytest.skip(reason)


def _browser():
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    _need(chromium is not None and driver is not None,
          "Debian's chromium and chromium-driver are not installed "
          "(apt-get install chromium chromium-driver)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError as exc:
        _need(False, f"selenium is not installed: {exc}")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in CHROMIUM_ARGS:
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=opts)  # never Selenium Manager: no downloads


def _wait(what, predicate, timeout_s: float, proc=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the run ended ({proc.returncode}) while waiting for {what}")
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def _text(d, id_: str) -> str:
    return d.execute_script(f"return document.getElementById('{id_}').textContent")


ROWS_JS = """return [...document.querySelectorAll('#warnings tbody tr')].map(tr => ({
  vid: Number(tr.dataset.vid), active: tr.dataset.active === '1', present: tr.dataset.present === '1',
  cells: Object.fromEntries([...tr.querySelectorAll('td[data-field]')]
    .map(td => [td.dataset.field, td.textContent]))
}));"""
MSGS_JS = """return [...document.querySelectorAll('#messages tbody tr')].map(tr => ({
  key: tr.dataset.key, front: Number(tr.dataset.front), x: Number(tr.dataset.x), t: Number(tr.dataset.t),
  cw: Number(tr.dataset.cw)}));"""


def _same(cell: str, value) -> bool:
    """A table cell shows a frame field (integers as they are, other numbers to 2 decimals)."""
    if isinstance(value, bool):
        return cell in (str(value).lower(), str(int(value)))
    if isinstance(value, int | float):
        return cell != "" and math.isclose(float(cell), float(value), abs_tol=0.0051)
    return cell == ("" if value is None else str(value))


def _events(out: Path) -> dict[int, list[dict]]:
    return {int(p.name[4:-6]): [json.loads(x) for x in p.read_text().splitlines()]
            for p in sorted((out / "events").glob("obu-*.jsonl"))}


def _start_run(out: Path):
    ports = [f"cosim.router_port={random.randint(20000, 29999)}",
             "cosim.can_base_port=0"]
    cmd = [sys.executable, "-m", "simbridge", "run", str(SCENARIO_DIR / "paper.toml"), "--out", str(out),
           "--mode", "process", "--no-progress", "--no-figures", "--view", "--view-keep", "300"]
    for s in [*SHORT, *ports]:
        cmd += ["--set", s]
    err = (out.parent / "run.log").open("w")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
    line = proc.stdout.readline()
    m = re.search(r"live view: (http://127\.0\.0\.1:\d+/)", line)
    if m is None:
        proc.kill()
        pytest.fail(f"no view URL printed: {line!r}; log: {(out.parent / 'run.log').read_text()[-2000:]}")
    return proc, m.group(1)


def test_the_page_shows_the_run_as_it_goes_and_agrees_with_its_logs(tmp_path):
    out = tmp_path / "run"
    driver = _browser()
    proc, url = _start_run(out)
    try:
        # the server answers its own origin only, also in a real run
        port = int(url.rsplit(":", 1)[1].strip("/"))
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        c.request("GET", "/state", headers={"Host": "evil.example"})
        assert c.getresponse().status == 403
        c.close()

        driver.get(url)
        _wait("vehicles on the page", lambda: int(_text(driver, "n-vehicles")) > 0, 60, proc)
        assert _text(driver, "state") == "running"
        active = _wait("an active JamWarning", lambda: [r for r in driver.execute_script(ROWS_JS)
                                                        if r["active"] and r["present"]], 90, proc)
        seen_t_s = float(_text(driver, "t"))
        assert _text(driver, "state") == "running" and seen_t_s < 100.0  # seen live, not after the run
        _wait("the run to finish", lambda: _text(driver, "state") == "finished", 120, proc)
        rows, msgs = driver.execute_script(ROWS_JS), driver.execute_script(MSGS_JS)
        counters = {k: _text(driver, k) for k in ("n-vehicles", "packets-sent", "packets-received", "faults")}
        shot = tmp_path / "live_view.png"
        driver.save_screenshot(str(shot))
        if os.environ.get("JAMFRONT_VIEW_SCREENSHOT"):
            shutil.copy(shot, os.environ["JAMFRONT_VIEW_SCREENSHOT"])
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert severe == [], severe
    finally:
        driver.quit()
        proc.terminate()
        proc.wait(30)

    events = _events(out)
    # every jam-front message of the logs, and nothing else
    detections = {f"{e['origin_id']}:{e['seq']}": e for evs in events.values() for e in evs
                  if e["kind"] == "detection" and e["front"] in (1, 2)}
    assert detections, "the short run has detections"
    assert sorted(m["key"] for m in msgs) == sorted(detections)
    for m in msgs:
        e = detections[m["key"]]
        assert (m["front"], m["cw"], m["t"]) == (e["front"], e["carriageway"], e["t_s"])
        assert abs(m["x"] - e["x_m"]) <= 0.05 + 1e-9

    # every OBU's warning: of its last frame per front type the one that matters most (active, then
    # cleared, then none; the lower front type first); the one seen mid-run: one of its frames
    frames: dict[int, list[dict]] = {}
    for line in (out / "obu_frames.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["frame"] == "JamWarning":
            frames.setdefault(r["vid"], []).append(r)
    assert rows and {r["vid"] for r in rows} <= set(frames)
    rank = {1: 0, 2: 1, 0: 2}
    for r in rows:
        last_per_front = {f["front"]: f for f in frames[r["vid"]]}
        last = min(last_per_front.values(), key=lambda f: (rank[f["state"]], f["front"]))
        for k, v in last.items():
            if k not in ("vid", "frame", "t_s"):  # the page keeps the time the values were first sent
                assert _same(r["cells"][k], v), (r, last)
    for r in active:
        assert any(all(_same(r["cells"][k], v) for k, v in f.items() if k not in ("vid", "frame"))
                   for f in frames[r["vid"]]), r
        assert any(f["front"] != 0 for f in frames[r["vid"]])

    cosim = json.loads((out / "cosim.json").read_text())
    n_received = sum(e["kind"] == "received" for evs in events.values() for e in evs)
    n_fault_events = sum(e["kind"] == "fault" for evs in events.values() for e in evs)
    assert int(counters["packets-received"]) == n_received > 0
    assert int(counters["packets-sent"]) == cosim["counters"]["packets_published"]
    assert int(counters["faults"]) == len(cosim["faults"]) + n_fault_events
    cols = trajectory_arrays(read_trajectories(out))
    t_last = float(np.max(cols["t_s"]))
    assert t_last == 100.0
    assert int(counters["n-vehicles"]) == int(np.sum(cols["t_s"] == t_last))

    # watching changed nothing: the same event logs as an in-process run of the same scenario
    ref = tmp_path / "inprocess"
    run_inprocess(load_scenario(SCENARIO_DIR / "paper.toml", SHORT), ref, progress=False)
    logs = {p.name: p.read_bytes() for p in sorted((out / "events").glob("obu-*.jsonl"))}
    assert logs == {p.name: p.read_bytes() for p in sorted((ref / "events").glob("obu-*.jsonl"))}
