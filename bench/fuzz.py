"""Long-run fuzzing of every decoder of outside bytes (the table of tests/fuzz/targets.py).

Each decoder runs in a fresh Python process (``--one NAME``) for ``--inputs`` inputs (default
100,000), ``--jobs`` of them at a time. With atheris installed (``pip install -e '.[fuzz]'``) the
process is coverage-guided: the project's modules and the libraries its decoders go through
(``INSTRUMENTED``) are imported inside ``atheris.instrument_imports()``, so libFuzzer sees their
branches and comparisons; it starts from the target's valid seeds (its corpus, in
``--work-dir/NAME``, emptied first) with a fixed ``-seed`` and keeps what reaches new code. Without
atheris (or with ``--mode mutate``) the inputs come from the suite's seeded mutation engine
(tests/fuzz/mutate.py), seeded by ``--seed``. Prints one JSON object per decoder, then a summary
as its LAST line:

    {"decoder": "jf1_packet", "mode": "atheris", "inputs": 100000, "seconds": .., "accepted": ..,
     "rejected": {"PacketError": ..}, "escaped": {}, "inputs_per_s": .., "coverage": {"cov": .., "ft": ..},
     "corpus": {"seeds": 4, "final": ..}, "instrumented": {"obu": 31, ...}, "not_instrumented": []}

``escaped`` counts exceptions other than the decoder's typed errors and inconsistent accepted
inputs (``check:...``); it must be empty. The first escaping inputs of each kind are written to
``--crash-dir`` for a regression test. ``coverage``: libFuzzer's last ``cov`` (edges) and ``ft``
(features) figures, ``coverage_seeds`` the same after the seeds alone; ``instrumented`` the
modules per package that were instrumented, ``not_instrumented`` those of the listed packages
imported before instrumentation began (must be empty). atheris mode only. ``--mode replay``
(coverage.py, extra ``fuzz``) then counts the lines of obu/ and simbridge/ that decoding the seeds,
then the corpus an atheris run left in ``--work-dir``, executes. Run under ``nice``.

    nice -n 10 .venv/bin/python bench/fuzz.py --jobs 2                # every decoder, 100,000 each
    nice -n 10 .venv/bin/python bench/fuzz.py --mode replay            # line coverage of those corpora
    nice -n 10 .venv/bin/python bench/fuzz.py --only denm_uper --inputs 1000000 --mode mutate
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zlib
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.fuzz.mutate import inputs  # noqa: E402  (the harness: not instrumented)

if TYPE_CHECKING:
    from tests.fuzz.target import Target

# what atheris instruments: the project and the libraries its decoders go through (pycrate's ASN.1
# runtime, not the compiled specification modules, which are data built once at import)
INSTRUMENTED = ("obu", "simbridge", "pycrate_core", "pycrate_asn1rt", "cantools", "can", "tomllib")
_COV = re.compile(rb"cov: (\d+) ft: (\d+)")
_INITED = re.compile(rb"INITED cov: (\d+) ft: (\d+)")
_KEEP_PER_KIND = 3


class _Tally:
    """Counts one decoder's outcomes; keeps the first escaping inputs of each kind."""

    def __init__(self, target: Target, crash_dir: Path) -> None:
        self.target = target
        self.crash_dir = crash_dir
        self.n = 0
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.escaped: Counter[str] = Counter()

    def run(self, data: bytes) -> None:
        t = self.target
        self.n += 1
        try:
            result = t.decode(data)
        except t.errors as exc:
            self.rejected[type(exc).__name__] += 1
            return
        except Exception as exc:
            self._escape(type(exc).__name__, data)
            return
        if t.check is not None:
            try:
                t.check(data, result)
            except Exception as exc:
                self._escape(f"check:{type(exc).__name__}", data)
                return
        self.accepted += 1

    def _escape(self, kind: str, data: bytes) -> None:
        self.escaped[kind] += 1
        if self.escaped[kind] <= _KEEP_PER_KIND:
            self.crash_dir.mkdir(parents=True, exist_ok=True)
            (self.crash_dir / f"{self.target.name}-{kind}-{self.escaped[kind]}.bin").write_bytes(data)

    def report(self, mode: str, elapsed_s: float) -> dict:
        return {"decoder": self.target.name, "mode": mode, "inputs": self.n, "seconds": round(elapsed_s, 1),
                "accepted": self.accepted, "rejected": dict(sorted(self.rejected.items())),
                "escaped": dict(sorted(self.escaped.items())),
                "inputs_per_s": round(self.n / elapsed_s, 1) if elapsed_s > 0 else None}


def _table() -> dict[str, Target]:
    from tests.fuzz.targets import targets

    return {t.name: t for t in targets()}


def _one_mutate(target: Target, n: int, seed: int, crash_dir: Path) -> dict:
    tally = _Tally(target, crash_dir)
    seeds = target.seeds()
    rng = random.Random(seed ^ zlib.crc32(target.name.encode()))
    t0 = time.perf_counter()
    for data in inputs(rng, seeds, n, target.tokens, target.max_len):
        tally.run(data)
    return tally.report("mutate", time.perf_counter() - t0)


def _is_instrumented(module: object) -> bool:
    loader = getattr(getattr(module, "__spec__", None), "loader", None)
    return "Atheris" in type(loader).__name__


def _instrumentation() -> tuple[dict[str, int], list[str]]:
    """Modules of INSTRUMENTED packages: how many per package atheris instrumented, and the
    Python-source ones it did not (imported before the hook, or after it was removed)."""
    done: Counter[str] = Counter()
    missed = []
    for name, module in list(sys.modules.items()):
        package = name.split(".")[0]
        if package not in INSTRUMENTED or module is None:
            continue
        if _is_instrumented(module):
            done[package] += 1
        elif str(getattr(module, "__file__", "") or "").endswith(".py"):
            missed.append(name)
    return dict(sorted(done.items())), sorted(missed)


def _one_atheris(name: str, n: int, seed: int, crash_dir: Path, work_dir: Path) -> None:
    """libFuzzer until ``n`` inputs, then the JSON line and exit (libFuzzer's own exit skips Python's)."""
    import importlib
    import pkgutil

    import atheris

    with atheris.instrument_imports(include=INSTRUMENTED):
        # the byte contracts import one another lazily (the denm wire its secured layer): all of them now
        for module in pkgutil.iter_modules(importlib.import_module("obu.wire").__path__, "obu.wire."):
            importlib.import_module(module.name)
        target = _table()[name]
        seeds = target.seeds()
        for s in seeds:  # the decoder's lazy imports, inside the hook
            target.decode(s)
    corpus = work_dir / name  # libFuzzer adds what reaches new code: left for a rerun
    shutil.rmtree(corpus, ignore_errors=True)
    corpus.mkdir(parents=True)
    for i, s in enumerate(seeds):
        (corpus / f"seed{i}").write_bytes(s)
    tally = _Tally(target, crash_dir)
    t0 = time.perf_counter()

    def one_input(data: bytes) -> None:
        tally.run(data)
        if tally.n >= n:
            report = tally.report("atheris", time.perf_counter() - t0)
            done, missed = _instrumentation()
            report |= {"corpus": {"seeds": len(seeds), "final": sum(1 for _ in corpus.iterdir())},
                       "instrumented": done, "not_instrumented": missed}
            print(json.dumps(report), flush=True)
            sys.stderr.flush()
            os._exit(0)

    args = [sys.argv[0], f"-seed={seed or 1}", f"-max_len={target.max_len}", "-rss_limit_mb=2048",
            "-timeout=60", f"-atheris_runs={n + 1}", str(corpus)]
    if target.tokens:
        dict_path = work_dir / f"{name}.dict"
        dict_path.write_text("".join(f'"{_escape_token(t)}"\n' for t in target.tokens))
        args.insert(1, f"-dict={dict_path}")
    atheris.Setup(args, one_input)
    atheris.Fuzz()


def _one_replay(target: Target, work_dir: Path) -> dict:
    """coverage.py's line coverage of obu/ and simbridge/ by decoding the target's seeds, then the
    corpus an atheris run left in ``work_dir`` (which holds the seeds too): lines and files executed."""
    import coverage

    corpus = sorted((work_dir / target.name).iterdir()) if (work_dir / target.name).is_dir() else []
    seeds = target.seeds()  # made by the project's encoders: before measuring
    cov = coverage.Coverage(data_file=None, include=[str(ROOT / "obu" / "*"), str(ROOT / "simbridge" / "*")])
    figures = {}
    cov.start()
    for label, batch in (("seeds", seeds), ("corpus", [f.read_bytes() for f in corpus])):
        for data in batch:
            with contextlib.suppress(Exception):  # what escapes is the fuzz run's business
                target.decode(data)
        data_now = cov.get_data()
        files = [f for f in data_now.measured_files() if data_now.lines(f)]
        figures[label] = {"inputs": len(batch), "lines": sum(len(data_now.lines(f)) for f in files),
                          "files": len(files)}
    cov.stop()
    return {"decoder": target.name, "mode": "replay", "line_coverage": figures}


def _escape_token(tok: bytes) -> str:
    return "".join(chr(b) if 0x20 <= b < 0x7F and b not in b'"\\' else f"\\x{b:02x}" for b in tok)


def _has_atheris() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


def _child(args: argparse.Namespace, name: str, mode: str) -> dict:
    cmd = [sys.executable, __file__, "--one", name, "--inputs", str(args.inputs), "--seed", str(args.seed),
           "--mode", mode, "--crash-dir", str(args.crash_dir), "--work-dir", str(args.work_dir)]
    try:
        proc = subprocess.run(cmd, capture_output=True, timeout=args.timeout_s, check=False)
    except subprocess.TimeoutExpired as exc:
        return {"decoder": name, "mode": mode, "error": f"timeout after {exc.timeout} s"}
    if mode == "atheris":
        args.work_dir.mkdir(parents=True, exist_ok=True)
        (args.work_dir / f"{name}.log").write_bytes(proc.stderr)  # libFuzzer's log
    lines = [x for x in proc.stdout.decode(errors="replace").splitlines() if x.startswith("{")]
    if not lines:
        return {"decoder": name, "mode": mode, "error": f"exit {proc.returncode}",
                "stderr": proc.stderr.decode(errors="replace")[-2000:]}
    out = json.loads(lines[-1])
    cov, inited = _COV.findall(proc.stderr), _INITED.findall(proc.stderr)
    if cov:
        out["coverage"] = {"cov": int(cov[-1][0]), "ft": int(cov[-1][1])}
    if inited:
        out["coverage_seeds"] = {"cov": int(inited[-1][0]), "ft": int(inited[-1][1])}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--inputs", type=int, default=100_000, help="inputs per decoder (default 100,000)")
    p.add_argument("--only", default="", help="comma-separated decoder names (default: all)")
    p.add_argument("--mode", choices=("auto", "atheris", "mutate", "replay"), default="auto",
                   help="auto: atheris when installed, else the seeded mutation engine; replay: "
                        "line coverage (coverage.py) of the seeds and of the corpus an atheris run left")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1, help="decoder processes at a time (default 1)")
    p.add_argument("--crash-dir", type=Path, default=Path(tempfile.gettempdir()) / "fuzz-crashes")
    p.add_argument("--work-dir", type=Path, default=Path(tempfile.gettempdir()) / "fuzz-work",
                   help="atheris: a corpus folder and libFuzzer's log per decoder")
    p.add_argument("--timeout-s", type=float, default=3600.0, help="per decoder")
    p.add_argument("--one", help=argparse.SUPPRESS)
    args = p.parse_args()
    mode = args.mode if args.mode != "auto" else ("atheris" if _has_atheris() else "mutate")
    if mode == "replay" and importlib.util.find_spec("coverage") is None:
        p.error("--mode replay needs coverage.py: pip install -e '.[fuzz]'")
    if args.one and mode == "atheris":  # before any import of the project: see _one_atheris
        _one_atheris(args.one, args.inputs, args.seed, args.crash_dir, args.work_dir)
        return 0
    table = _table()
    if args.one and mode == "replay":
        print(json.dumps(_one_replay(table[args.one], args.work_dir)), flush=True)
        return 0
    if args.one:
        print(json.dumps(_one_mutate(table[args.one], args.inputs, args.seed, args.crash_dir)), flush=True)
        return 0
    names = [n for n in args.only.split(",") if n] or list(table)
    unknown = sorted(set(names) - set(table))
    if unknown:
        p.error(f"unknown decoders {unknown}; known: {', '.join(table)}")
    results = []
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for r in pool.map(lambda name: _child(args, name, mode), names):
            print(json.dumps(r), flush=True)
            results.append(r)
    escaped = sum(sum(r.get("escaped", {}).values()) for r in results)
    failed = [r["decoder"] for r in results if "error" in r or r.get("not_instrumented")]
    total = sum(r.get("inputs", 0) for r in results)
    print(json.dumps({"mode": mode, "decoders": len(results), "inputs": total, "escaped": escaped,
                      "failed": failed}))
    return 1 if escaped or failed else 0


if __name__ == "__main__":
    sys.exit(main())
