"""The layout the README describes, checked: no import cycle in obu/, simbridge/, tests/ and bench/,
a pure core (obu/core/) and a pure traffic engine (simbridge/traffic/, numpy only), and the size
limits of the house rules (files under 450 lines, functions under 80) in all four.

The import graph is read with ``ast`` from the source (every ``import`` statement, at module
level and inside functions), not by importing anything. Purity is proven twice: by importing
every pure module in a fresh interpreter whose import system refuses the I/O, network and
process modules, and by reading the source for clock, environment, randomness and file calls.
"""

from __future__ import annotations

import ast
import itertools
import json
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("obu", "simbridge")
CHECKED = (*PACKAGES, "tests", "bench")  # sizes and cycles: the tests and benchmarks are code too
MAX_FILE_LINES = 449
MAX_FUNCTION_LINES = 80

# refused when a pure module (or anything it pulls in) imports them; a name blocks its submodules
BLOCKED_FOR_PURE = ("can", "cantools", "zenoh", "msgpack", "pyarrow", "matplotlib", "rich", "scipy", "socket",
                    "selectors", "select", "ssl", "subprocess", "threading", "multiprocessing", "asyncio",
                    "concurrent", "signal", "http", "urllib.request", "shutil", "tempfile", "glob", "sqlite3")
PURE = {"obu/core": BLOCKED_FOR_PURE,  # numpy is pure computation (map matching, tracking)
        "simbridge/traffic": (*BLOCKED_FOR_PURE, "obu", "simbridge.cosim", "simbridge.canbus")}
# no clock, environment, randomness or file API in the pure packages' source
FORBIDDEN_IMPORTS = frozenset({"time", "os", "random", "datetime", "io", "sys", "secrets", "uuid", "socket",
                               "subprocess", "threading", "shutil", "tempfile", "glob", "can", "zenoh"})
FORBIDDEN_CALLS = frozenset({"open", "read_text", "read_bytes", "write_text", "write_bytes", "exists",
                             "is_file", "is_dir", "iterdir", "mkdir", "unlink", "stat", "touch", "rglob",
                             "resolve", "cwd", "home", "getenv", "print", "input"})
FORBIDDEN_ATTR_CALLS = frozenset({("tomllib", "load"), ("json", "load"), ("json", "dump"), ("np", "load"),
                                  ("np", "save"), ("numpy", "load"), ("np", "loadtxt"), ("np", "savetxt")})


# ---------------------------------------------------------------------- the source as data
def _module_files(folders: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file under ``folders``."""
    out: dict[str, Path] = {}
    for pkg in folders:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _module_files()
ALL_MODULES = _module_files(CHECKED)


def _is_package(name: str) -> bool:
    return ALL_MODULES[name].name == "__init__.py"


def _resolve(importer: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = importer.split(".")
    if not _is_package(importer):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _internal(name: str) -> str | None:
    """The module of ours that importing ``name`` loads (the longest existing prefix), or None."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in ALL_MODULES:
            return candidate
        parts.pop()
    return None


def _function_bodies(tree: ast.AST) -> Iterator[ast.AST]:
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield from node.body


def imports_of(name: str, *, only_in_functions: bool = False) -> dict[str, int]:
    """Our modules imported by module ``name`` anywhere in its source -> first line that does it
    (with ``only_in_functions``: the imports inside function bodies only)."""
    tree = ast.parse(ALL_MODULES[name].read_text(encoding="utf-8"))
    roots = list(_function_bodies(tree)) if only_in_functions else [tree]
    nodes = [n for r in roots for n in ast.walk(r)]
    out: dict[str, int] = {}
    for node in nodes:
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(name, node)
            # `from pkg import mod` imports the submodule pkg.mod when there is one
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in ALL_MODULES else base for a in node.names]
        for t in targets:
            dep = _internal(t)
            if dep is not None and dep != name:
                out.setdefault(dep, node.lineno)
    return out


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Every strongly connected component with more than one module (Tarjan), as a cycle path."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    sccs: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_path(graph, comp) for comp in sccs]


def _cycle_path(graph: dict[str, dict[str, int]], comp: list[str]) -> list[str]:
    """One concrete cycle inside a strongly connected component: a -> b -> ... -> a."""
    members = set(comp)
    start = comp[0]
    path, seen = [start], {start}
    while True:
        nxt = next(w for w in sorted(graph[path[-1]]) if w in members)
        if nxt in seen:
            return [*path[path.index(nxt):], nxt]
        path.append(nxt)
        seen.add(nxt)


def _describe(graph: dict[str, dict[str, int]], cycle: list[str]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in itertools.pairwise(cycle)) + f" -> {cycle[-1]}"


# ---------------------------------------------------------------------- (a) no import cycle
def test_the_cycle_finder_reports_a_cycle():
    """The finder itself on a hand-built graph (so that an empty answer below means something)."""
    graph = {"a": {"b": 1}, "b": {"c": 2}, "c": {"a": 3, "d": 4}, "d": {}, "e": {"e": 5}}
    assert find_cycles(graph) == [["a", "b", "c", "a"]]
    assert _describe(graph, ["a", "b", "c", "a"]) == "a (line 1) -> b (line 2) -> c (line 3) -> a"


def test_relative_and_function_level_imports_are_edges():
    tree = ast.parse(textwrap.dedent("""
        from . import predictor
        def f():
            from obu.io import radio
            import simbridge.traffic.engine as e
    """))
    got = {n.lineno for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)}
    assert got == {2, 4, 5}
    assert _resolve("obu.core.store", tree.body[0]) == "obu.core"


def test_no_import_cycle_in_obu_simbridge_tests_and_bench():
    graph = {name: imports_of(name) for name in ALL_MODULES}
    assert any(dep.startswith("tests.") for name in graph if name.startswith("tests.") for dep in graph[name])
    assert sum(len(v) for v in graph.values()) > 50  # the graph was read
    # function-level imports are edges too (the shells import lazily)
    in_functions = {name: imports_of(name, only_in_functions=True) for name in ALL_MODULES}
    assert sum(len(v) for v in in_functions.values()) >= 5
    cycles = find_cycles(graph)
    assert cycles == [], "import cycles:\n" + "\n".join(_describe(graph, c) for c in cycles)


# ---------------------------------------------------------------------- (b) pure packages
def _pure_modules(folder: str) -> list[str]:
    prefix = folder.replace("/", ".")
    return sorted(n for n in MODULES if n == prefix or n.startswith(prefix + "."))


_IMPORT_WITH_BLOCKER = textwrap.dedent("""
    import importlib, json, sys
    BLOCKED = tuple(json.loads(sys.argv[1]))
    MODULES = json.loads(sys.argv[2])
    before = set(sys.modules)

    class Refuse:
        def find_spec(self, fullname, path=None, target=None):
            if any(fullname == b or fullname.startswith(b + ".") for b in BLOCKED):
                raise ImportError(f"pure code may not import {fullname}")
            return None

    sys.meta_path.insert(0, Refuse())
    errors = {}
    for m in MODULES:
        try:
            importlib.import_module(m)
        except ImportError as exc:
            errors[m] = str(exc)
    loaded = sorted(n for n in set(sys.modules) - before
                    if any(n == b or n.startswith(b + ".") for b in BLOCKED))
    imported = sorted(set(MODULES) & set(sys.modules))
    print(json.dumps({"errors": errors, "loaded_blocked": loaded, "imported": imported}))
""")


@pytest.mark.parametrize("folder", sorted(PURE))
def test_pure_packages_import_with_io_and_network_modules_blocked(folder):
    mods = _pure_modules(folder)
    assert len(mods) >= 4, mods
    cmd = [sys.executable, "-c", _IMPORT_WITH_BLOCKER, json.dumps(PURE[folder]), json.dumps(mods)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["errors"] == {} and res["loaded_blocked"] == []
    assert res["imported"] == mods


def test_the_blocker_refuses_what_it_should():
    """The same subprocess on shells that do import blocked modules reports them."""
    cmd = [sys.executable, "-c", _IMPORT_WITH_BLOCKER, json.dumps(PURE["obu/core"]),
           json.dumps(["obu.io.canio", "obu.io.radio", "json"])]
    res = json.loads(subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120).stdout)
    assert sorted(res["errors"]) == ["obu.io.canio", "obu.io.radio"]
    assert all(e.startswith("pure code may not import ") for e in res["errors"].values())


def _calls_and_imports(path: Path) -> Iterator[tuple[int, str]]:
    """(line, what) for every forbidden import or call in a pure module's source."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in FORBIDDEN_IMPORTS:
                    yield node.lineno, f"import {a.name}"
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            if node.module.split(".")[0] in FORBIDDEN_IMPORTS:
                yield node.lineno, f"from {node.module} import ..."
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_CALLS:
                yield node.lineno, f"{f.id}()"
            elif isinstance(f, ast.Attribute):
                if f.attr in FORBIDDEN_CALLS:
                    yield node.lineno, f".{f.attr}()"
                if isinstance(f.value, ast.Name) and (f.value.id, f.attr) in FORBIDDEN_ATTR_CALLS:
                    yield node.lineno, f"{f.value.id}.{f.attr}()"
                if f.attr == "default_rng" and not node.args and not node.keywords:
                    yield node.lineno, "default_rng() without a seed"


def test_the_source_check_finds_what_it_should(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import time\nfrom os import environ\nimport tomllib\ndef f(p):\n"
                   "    tomllib.load(open(p, 'rb'))\n    return p.read_text(), np.random.default_rng()\n")
    assert sorted(_calls_and_imports(bad)) == [(1, "import time"), (2, "from os import ..."), (5, "open()"),
                                               (5, "tomllib.load()"), (6, ".read_text()"),
                                               (6, "default_rng() without a seed")]


@pytest.mark.parametrize("folder", sorted(PURE))
def test_pure_packages_read_no_clock_environment_randomness_or_files(folder):
    found = {f"{MODULES[m].relative_to(ROOT)}:{line}": what for m in _pure_modules(folder)
             for line, what in _calls_and_imports(MODULES[m])}
    assert found == {}


def test_the_traffic_engine_uses_numpy_and_nothing_else_outside_the_standard_library():
    third_party = set()
    for m in _pure_modules("simbridge/traffic"):
        for node in ast.walk(ast.parse(MODULES[m].read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and not node.level and node.module else []
            top = {n.split(".")[0] for n in names}
            third_party |= {n for n in top if n not in sys.stdlib_module_names and n != "simbridge"}
    assert third_party == {"numpy"}


# ---------------------------------------------------------------------- (c) sizes
def _long_functions() -> dict[str, int]:
    out = {}
    for name, path in ALL_MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    out[f"{name}.{node.name} (line {node.lineno})"] = n
    return out


def test_no_file_of_450_lines_and_no_function_over_80():
    assert any(n.startswith("bench.") for n in ALL_MODULES) and "tests.unit.test_structure" in ALL_MODULES
    long_files = {str(p.relative_to(ROOT)): n for p in ALL_MODULES.values()
                  if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_FILE_LINES}
    long_functions = _long_functions()
    assert not long_files and not long_functions, f"files: {long_files}\nfunctions: {long_functions}"
