"""bench/fuzz.py, the long-run fuzzer: its tally counts what a decoder refuses by error type and
what escapes (kept on disk for a regression test), and a short run over two decoders prints the
per-decoder lines and the summary the closing notes quote."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.benchmod import BENCH_DIR, load_bench
from tests.fuzz.target import Target

BENCH = BENCH_DIR / "fuzz.py"


def _fuzz():
    return load_bench("fuzz")


class _RefusedError(Exception):
    pass


def _decode(data: bytes) -> bytes:
    if data.startswith(b"r"):
        raise _RefusedError
    if data.startswith(b"x"):
        raise ZeroDivisionError  # not one of the target's errors: escapes
    return data


def _check(data: bytes, result: bytes) -> None:
    assert not data.startswith(b"c")  # accepted but inconsistent


def test_tally_counts_refusals_escapes_and_keeps_the_first_escaping_inputs(tmp_path: Path) -> None:
    tally = _fuzz()._Tally(Target("toy", _decode, (_RefusedError,), lambda: [b"ok"], _check), tmp_path)
    inputs = [b"ok", b"r1", b"r2"] + [b"x%d" % i for i in range(5)] + [b"c1", b"ok2"]
    for data in inputs:
        tally.run(data)
    report = tally.report("mutate", 2.0)
    assert report["inputs"] == 10 and report["accepted"] == 2 and report["inputs_per_s"] == 5.0
    assert report["rejected"] == {"_RefusedError": 2}
    assert report["escaped"] == {"ZeroDivisionError": 5, "check:AssertionError": 1}
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert kept == [*(f"toy-ZeroDivisionError-{i}.bin" for i in (1, 2, 3)), "toy-check:AssertionError-1.bin"]
    assert (tmp_path / "toy-ZeroDivisionError-1.bin").read_bytes() == b"x0"


def test_a_short_run_prints_one_line_per_decoder_and_a_clean_summary(tmp_path: Path) -> None:
    cmd = [sys.executable, str(BENCH), "--mode", "mutate", "--only", "cycle_tag,credential_box",
           "--inputs", "300", "--jobs", "2", "--crash-dir", str(tmp_path / "crashes")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    per_decoder, summary = lines[:-1], lines[-1]
    assert sorted(r["decoder"] for r in per_decoder) == ["credential_box", "cycle_tag"]
    for r in per_decoder:
        assert r["mode"] == "mutate" and r["inputs"] == 300 and r["escaped"] == {}
        assert r["accepted"] + sum(r["rejected"].values()) == 300
    box = next(r for r in per_decoder if r["decoder"] == "credential_box")
    assert set(box["rejected"]) == {"CredentialBoxError"}  # a changed box never opens
    assert summary == {"mode": "mutate", "decoders": 2, "inputs": 600, "escaped": 0, "failed": []}
    assert not (tmp_path / "crashes").exists()


def test_an_unknown_decoder_is_an_error_naming_the_known_ones() -> None:
    proc = subprocess.run([sys.executable, str(BENCH), "--mode", "mutate", "--only", "no_such_decoder"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and "unknown decoders ['no_such_decoder']" in proc.stderr
    assert "credential_box" in proc.stderr
