"""Fork server for OBU processes (shell): ``obu zygote``.

Starting ``python -m obu run`` costs about 0.2 s of CPU (the interpreter, python-can, cantools,
zenoh, msgpack), which in process mode is paid once per OBU process. The zygote pays it once: it
imports what an OBU process needs, opens nothing (no zenoh session, no bus, no thread: a fork of
it is safe) and forks one child per request, which then runs ``obu <argv>`` exactly as the
command line would, with its output in the given log file.

Protocol (JSON lines; the client is ``simbridge.cosim``):
- stdin, one request a line: ``{"tag": str, "argv": [str, ...], "log": path, "key": str}``
  (``key``, optional: the child's control key as a key file holds it, ``host ID HEX``, put in its
  ``$OBU_CONTROL_KEY``: the zygote itself holds none), or once before
  the first ``{"warm": {"obu_tree": {...}, "root": hex, "aa": hex, "crl": hex}}`` (``warm``: the
  run's config and trust anchors built before the forks, replied ``{"warm": "ok"}`` or the error);
- stdout, one reply a line: ``{"tag": str, "pid": int}`` when forked (``"error"`` if not), and
  ``{"exit": pid, "code": int}`` when a child has ended (negative code: killed by that signal).

Debugging: with ``OBU_CPROFILE=DIR`` in simbridge's environment every child runs under cProfile
with the thread's CPU clock and writes ``DIR/host-PID.prof`` at its end (``_main_profiled``).

Lifetime: the zygote exits at EOF on stdin or when its parent dies (parent-death signal and a
ppid check); each child has its own parent-death signal on the zygote, so when simbridge dies the
zygote goes and takes every OBU process with it, as a directly started one would.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import os
import select
import signal
import sys
from typing import Any

log = logging.getLogger(__name__)


def _preload() -> None:
    """Import everything an OBU process imports, so that the forked child finds it loaded."""
    import can  # noqa: F401
    import cantools  # noqa: F401
    import msgpack  # noqa: F401
    import zenoh  # noqa: F401

    import obu.__main__
    import obu.cosim.commands
    import obu.io.node
    import obu.run
    from obu.io.configfile import load_obu_config
    from obu.wire.canframes import load_dbc

    load_dbc()  # cantools' parser modules too
    # the denm format: pycrate's DENM module (about 1 s to import) and the default road's
    # geometry, cached per process and so inherited by every fork
    import obu.wire.ivc_denm

    # security (on by default): pycrate's IEEE 1609.2 module and the cryptography library, else
    # every OBU process imports them (1-2 s) at its first assignment, while the bridge waits
    import obu.wire.secsigner  # noqa: F401

    with contextlib.suppress(Exception):  # a broken default config is the child's error to report
        _warm_config(load_obu_config())


def _warm_config(config: Any) -> None:
    """Build what every station of ``config`` builds the same: its wire format (the road geometry,
    the time base), the CAN codec's compiled layouts and range checks (caches per process,
    inherited by a fork)."""
    from obu.wire.canframes import ObuOutputEncoder, VehicleInputDecoder, load_dbc
    from obu.wire.ivc import wire_of

    wire_of(config)
    VehicleInputDecoder.from_config(config, load_dbc(config.dbc_path))
    ObuOutputEncoder(load_dbc(config.dbc_path))


def warm(request: dict[str, Any]) -> None:
    """``{"warm": ...}``: the run's own OBU config (``obu_tree``; the default config's road need
    not be the scenario's) and, for a signed run, its public trust anchors (``root``, ``aa``, the
    signed revocation list ``crl``; hex): parsed and checked once here (the parse and ECDSA
    verdict caches of the process's crypto backend) instead of at every station's opening, which
    simbridge waits for. ValueError (or the config's own error) for a request of any other shape."""
    from obu.core.config import ObuConfig
    from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH

    tree = request.get("obu_tree")
    if not isinstance(tree, dict):
        raise ValueError("warm: obu_tree is not a table")
    _warm_config(ObuConfig.from_tree(tree, base_dir=DEFAULT_OBU_CONFIG_PATH.parent))
    if request.get("root"):
        from obu.core.crl_check import apply_crl
        from obu.core.verify import TrustStore
        from obu.wire.secbackend import shared_backend
        from obu.wire.seccert import parse_certificate

        root, aa = (parse_certificate(bytes.fromhex(str(request[k]))) for k in ("root", "aa"))
        trust = TrustStore(root, (aa,), shared_backend())
        if request.get("crl"):
            apply_crl(trust, bytes.fromhex(str(request["crl"])))


def _exit_code(status: int) -> int:
    return os.waitstatus_to_exitcode(status)


def _child(argv: list[str], log_path: str, zygote_pid: int, key: str = "") -> None:
    """In the forked child: become ``obu <argv>`` (with ``key`` in its environment); never returns."""
    code = 70
    try:
        if key:
            from obu.io.control_key import ENV_VAR

            os.environ[ENV_VAR] = key
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        os.close(null)
        from obu.cosim.host import set_parent_death_signal

        set_parent_death_signal()
        if os.getppid() != zygote_pid:  # the zygote died between fork and here
            os._exit(3)
        _set_thread_name(f"obu-{argv[argv.index('--host-id') + 1]}" if "--host-id" in argv[:-1] else "obu")
        sys.argv = ["obu", *argv]
        code = _main_profiled(argv) if os.environ.get(PROFILE_ENV) else _main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # the traceback goes to the child's log, as with a started process
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


PROFILE_ENV = "OBU_CPROFILE"  # debug: DIR gets a cProfile of each child's main thread (CPU time)


def _main(argv: list[str]) -> int:
    from obu.__main__ import main

    return main(argv)


def _main_profiled(argv: list[str]) -> int:
    """``_main`` under cProfile with the thread's CPU clock (a loaded machine does not inflate it
    with waits), written to ``$OBU_CPROFILE/host-PID.prof`` when the child ends (read with pstats)."""
    import cProfile
    import time

    prof = cProfile.Profile(time.thread_time)
    try:
        return prof.runcall(_main, argv)
    finally:
        prof.dump_stats(os.path.join(os.environ[PROFILE_ENV], f"host-{os.getpid()}.prof"))


def _set_thread_name(name: str) -> None:
    """The name ps/top show (the command line stays the zygote's): Linux prctl(PR_SET_NAME)."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME


def _reply(out: Any, obj: dict[str, Any]) -> None:
    out.write(json.dumps(obj) + "\n")
    out.flush()


def serve(parent_pid: int) -> int:
    """The zygote loop; returns when stdin closes or the parent is gone."""
    from obu.cosim.host import set_parent_death_signal

    if parent_pid:
        set_parent_death_signal()
        if os.getppid() != parent_pid:
            return 3
    _preload()
    # what the preload built lives as long as every child: out of the collector's sight (a full
    # collection in a child then walks only the child's own objects, and never writes to the
    # inherited pages, which stay shared)
    gc.collect()
    gc.freeze()
    me = os.getpid()
    out = sys.stdout
    stdin_fd = sys.stdin.fileno()
    buf = b""
    children: set[int] = set()
    while True:
        ready, _, _ = select.select([stdin_fd], [], [], 0.1)
        while children:  # reap whoever ended (also between requests)
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            children.discard(pid)
            _reply(out, {"exit": pid, "code": _exit_code(status)})
        if parent_pid and os.getppid() != parent_pid:
            return 3
        if not ready:
            continue
        chunk = os.read(stdin_fd, 65536)
        if not chunk:
            return 0
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            try:
                req = json.loads(line)
                if isinstance(req, dict) and "warm" in req:
                    _reply(out, {"warm": _warm_reply(req["warm"])})
                    continue
                tag, argv, log_path = str(req["tag"]), [str(a) for a in req["argv"]], str(req["log"])
                key = str(req.get("key", ""))
            except (ValueError, KeyError, TypeError) as exc:
                _reply(out, {"tag": None, "error": f"bad request: {exc}"})
                continue
            try:
                pid = os.fork()
            except OSError as exc:
                _reply(out, {"tag": tag, "error": f"fork: {exc}"})
                continue
            if pid == 0:
                _child(argv, log_path, me, key)
            del line, req, key  # (a later child must not find this one's key in its memory)
            children.add(pid)
            _reply(out, {"tag": tag, "pid": pid})


def _warm_reply(request: Any) -> str:
    """``warm`` of a request; "ok", or why not (a child then builds it all itself, as before)."""
    try:
        if not isinstance(request, dict):
            raise ValueError("warm: not an object")
        warm(request)
    except Exception as exc:  # whatever a bad request raises, the zygote serves on
        return f"{type(exc).__name__}: {exc}"
    gc.collect()
    gc.freeze()  # as after the preload
    return "ok"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--parent-pid", type=int, default=0, help="exit when this parent is gone")


def main_zygote(args: argparse.Namespace) -> int:
    """``obu zygote``: a fork server for OBU processes (requests on stdin, see the module)."""
    return serve(args.parent_pid)
