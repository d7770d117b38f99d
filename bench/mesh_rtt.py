"""Benchmark: what a lockstep step costs in network round trips through 1 vs 3 zenoh routers.

A lockstep step is at least one round trip simbridge -> host -> simbridge (frames or a CycleClose
down, an ack up). Here simbridge's side is a router session (as in ``simbridge/cosim/control.py``:
down publisher, up FIFO subscriber pulled by the main thread) and the host is a client in its own
process that answers every message on its up key from its callback (as ``obu/cosim/host.py``'s
down subscriber, minus the OBU work). The host connects either to simbridge's router (1 router)
or to the end of a chain R1 <- R2 <- R3 of ``obu router`` processes (3 routers), over tcp/ or
tls/ (the run's certificates, mutual authentication). Cases are measured interleaved, in rounds.
All endpoints are on 127.0.0.1, inside a private network namespace where possible.

Prints one JSON object as its LAST line: per case the median, p90 and p99 round trip in µs:

    {"rtt_us": {"tcp_1_router": {"median": ..., "p90": ..., "p99": ...}, "tcp_3_routers": ...}, ...}
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _reexec_in_netns(argv: list[str]) -> int | None:
    if os.environ.get("MESH_BENCH_NETNS") == "1" or shutil.which("unshare") is None:
        return None
    if subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True).returncode:
        return None
    env = dict(os.environ, MESH_BENCH_NETNS="1")
    return subprocess.run(["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh",
                           sys.executable, str(Path(__file__).resolve()), *argv], env=env).returncode


def echo(endpoint: str, name: str, tls_dir: str) -> None:
    """The host: answer every sample on bench/down/<name> on bench/up/<name>."""
    import zenoh

    from obu.cosim.mesh import tls_files
    from obu.io.radio import open_client

    files = tls_files(tls_dir, "client") if tls_dir else None
    session = open_client(endpoint, tls=files, allow_remote=files is not None)
    pub = session.declare_publisher(f"bench/up/{name}", congestion_control=zenoh.CongestionControl.BLOCK)
    sub = session.declare_subscriber(f"bench/down/{name}", lambda s: pub.put(s.payload.to_bytes()))
    pub.put(b"hello")
    sys.stdin.read()  # until the bench closes our stdin
    sub.undeclare()
    session.close()


def _port() -> int:
    from obu.io.radio import free_loopback_port

    return free_loopback_port()


def _setup(proto: str, procs: list[subprocess.Popen], tls_dir: str) -> tuple[object, dict[str, str]]:
    """simbridge's router R1, the chain R2 <- R3 and two echo hosts: on R1 and on R3."""
    from obu.io import control_key, tls
    from obu.io.radio import Router

    files = tls.ensure_issued(tls_dir, "router") if proto == "tls" else None
    if proto == "tls":
        for n in ("r2", "r3", "client"):
            tls.ensure_issued(tls_dir, n)
    r1 = Router(_port(), tls=files, allow_remote=proto == "tls")
    p2, p3 = _port(), _port()
    key = Path(tls_dir) / control_key.FILE_NAME  # the routers' proofs to simbridge's probes
    control_key.ensure_key(key)
    remote = ["--allow-remote", "--tls-dir", tls_dir] if proto == "tls" else ["--control-key", str(key)]
    for name, listen, up in (("r2", p2, r1.port), ("r3", p3, p2)):
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "obu", "--log-level", "WARNING", "router", "--listen",
             f"{proto}/127.0.0.1:{listen}", "--connect", f"{proto}/127.0.0.1:{up}", "--name", name, *remote],
            cwd=ROOT, stdout=subprocess.DEVNULL))
    time.sleep(1.0)  # the chain connects
    hosts = {f"{proto}_1_router": r1.endpoint, f"{proto}_3_routers": f"{proto}/127.0.0.1:{p3}"}
    for name, ep in hosts.items():
        procs.append(subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo", ep, name,
                                       tls_dir if proto == "tls" else ""], cwd=ROOT, stdin=subprocess.PIPE))
    return r1, hosts


def measure(session: object, name: str, n: int) -> list[float]:
    import zenoh

    sub = session.declare_subscriber(f"bench/up/{name}", zenoh.handlers.FifoChannel(1024))
    pub = session.declare_publisher(f"bench/down/{name}", congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 20
    while sub.try_recv() is None:  # the host is there and its subscription routed
        pub.put(b"warm")
        time.sleep(0.05)
        if time.monotonic() > deadline:
            raise RuntimeError(f"no echo from {name}")
    time.sleep(0.2)
    while sub.try_recv() is not None:
        pass
    out = []
    payload = bytes(64)  # about a StepAck
    for _ in range(n):
        t0 = time.perf_counter()
        pub.put(payload)
        sub.recv()
        out.append((time.perf_counter() - t0) * 1e6)
    pub.undeclare()
    sub.undeclare()
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--n", type=int, default=300, help="round trips per case and round")
    ap.add_argument("--echo", nargs=3, metavar=("ENDPOINT", "NAME", "TLS_DIR"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.echo:
        echo(*args.echo)
        return 0
    rc = _reexec_in_netns(argv)
    if rc is not None:
        return rc
    procs: list[subprocess.Popen] = []
    samples: dict[str, list[float]] = {}
    routers = []
    try:
        with tempfile.TemporaryDirectory() as tls_dir:
            cases: list[tuple[object, str]] = []
            for proto in ("tcp", "tls"):
                r1, hosts = _setup(proto, procs, tls_dir)
                routers.append(r1)
                cases += [(r1.session, name) for name in hosts]
            for _ in range(args.rounds):  # interleaved: every case once per round
                for session, name in cases:
                    samples.setdefault(name, []).extend(measure(session, name, args.n))
    finally:
        for p in procs:
            if p.stdin is not None:
                p.stdin.close()
            else:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        for r in routers:
            r.close()

    def q(xs: list[float], f: float) -> float:
        return round(sorted(xs)[min(len(xs) - 1, int(f * len(xs)))], 1)

    result = {"rtt_us": {k: {"median": round(statistics.median(v), 1), "p90": q(v, 0.9), "p99": q(v, 0.99),
                             "n": len(v)} for k, v in samples.items()},
              "netns": os.environ.get("MESH_BENCH_NETNS") == "1", "rounds": args.rounds}
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
