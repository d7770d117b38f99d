"""The zenoh router mesh of a co-simulation over several machines (shell): ``obu router``, the
router tokens, how a node finds the run it joins, and a host's session (docs/deployment.md).

One router per machine: simbridge's (inside simbridge), and on every other machine an ``obu
router`` (or the router inside ``obu fleet --router``) that connects to another router of the
mesh; each host and OBU is a client of the router of its own machine. Liveliness tokens say who is
there (zenoh removes a token when its session or the link to it goes):

``cosim/_routers/<name>``
    every router of the mesh but simbridge's: a token and a queryable. simbridge asks every router
    every second (and at once when its token goes) with a fresh challenge; a router that answered
    with the ``proof`` of its own key (router ``name``'s, or host ``name``'s for the router inside
    ``obu fleet --router``) is there, and when it later does not answer the run ends with a fault
    (the mesh is cut: the hosts behind it cannot be reached).
``cosim/<run>/alive/<host>``
    every host; a host that joined (not started by simbridge) is dead for simbridge when it goes.
``cosim/<run>/bridge``
    simbridge; a joined host exits when it goes.

``cosim/<run>/info`` is simbridge's queryable: a node started with ``obu fleet --connect
tcp/HOST:PORT`` and no run id asks ``cosim/*/info`` with a challenge and the member it is
(``host/NAME``), and joins the one run that answers with the proof of it made with that
member's key.
"""

from __future__ import annotations

import argparse
import contextlib
import hmac
import json
import logging
import secrets
import signal
import threading
import time
import uuid
from typing import Any

import zenoh

from obu.cosim.control_seal import (
    CHALLENGE_BYTES,
    MEMBER_ROLES,
    TAG_BYTES,
    check_key,
    member_key,
    member_name_ok,
    proof,
)
from obu.io.control_key import NO_KEY, find_key
from obu.io.radio import RadioError, Router, open_client
from obu.wire import keyspace as ks

log = logging.getLogger(__name__)

ROUTERS_SELECTOR = f"{ks.COSIM_PREFIX}/_routers/*"
INFO_SELECTOR = f"{ks.COSIM_PREFIX}/*/info"


def router_token_key(name: str) -> str:
    return f"{ks.COSIM_PREFIX}/_routers/{ks._check_chunk('router name', name)}"


def alive_key(run: str, host: str) -> str:
    return f"{ks.COSIM_PREFIX}/{ks._check_chunk('run', run)}/alive/{ks._check_chunk('host', host)}"


def alive_selector(run: str) -> str:
    return f"{ks.COSIM_PREFIX}/{ks._check_chunk('run', run)}/alive/*"


def bridge_key(run: str) -> str:
    return f"{ks.COSIM_PREFIX}/{ks._check_chunk('run', run)}/bridge"


def info_key(run: str) -> str:
    return f"{ks.COSIM_PREFIX}/{ks._check_chunk('run', run)}/info"


def tls_files(tls_dir: str, tls_name: str) -> Any:
    """The certificates of ``--tls-dir``/``--tls-name`` (None without a directory)."""
    if not tls_dir:
        return None
    from obu.io.tls import TlsError, TlsFiles

    try:
        return TlsFiles.in_dir(tls_dir, tls_name or "client")
    except TlsError as exc:
        raise RadioError(str(exc)) from exc


class Presence:
    """A mesh router's liveliness token and its queryable on the same key (simbridge asks it
    whether the router is still reachable: a token alone is not enough, zenoh may re-announce a
    token of a router behind a cut link). It answers simbridge's challenge with a ``proof`` made
    with its own key (``control_key``: router ``name``'s, or host ``name``'s): a token and
    queryable of someone without it never count."""

    def __init__(self, session: zenoh.Session, name: str, control_key: bytes) -> None:
        key = router_token_key(name)
        check_key(control_key)

        def answer(q: zenoh.Query) -> None:
            challenge = q.payload.to_bytes() if q.payload is not None else b""
            if len(challenge) == CHALLENGE_BYTES:  # (a proof of nothing else)
                q.reply(q.key_expr, proof(control_key, "router", challenge, name.encode()))

        self.token = session.liveliness().declare_token(key)
        self.queryable = session.declare_queryable(key, answer)

    def undeclare(self) -> None:
        for ent in (self.queryable, self.token):
            with contextlib.suppress(Exception):
                ent.undeclare()


def open_mesh_router(listen: list[str], connect: list[str], *, control_key: bytes, name: str,
                     tls: Any = None, allow_remote: bool = False) -> tuple[Router, Presence]:
    """A router of the mesh and its presence (``cosim/_routers/<name>``: token and queryable),
    ``control_key`` its own key."""
    router = Router(listen=listen, connect=connect, tls=tls, allow_remote=allow_remote)
    return router, Presence(router.session, name, control_key)


def member_of_query(payload: bytes) -> tuple[bytes, str, str] | None:
    """(challenge, role, name) of an info query: a challenge, then ``role/name`` of the member who
    asks ("" and "": the run's key); None for anything else."""
    challenge, rest = payload[:CHALLENGE_BYTES], payload[CHALLENGE_BYTES:]
    if len(challenge) != CHALLENGE_BYTES:
        return None
    if not rest:
        return challenge, "", ""
    try:
        role, name = rest.decode("utf-8").split("/", 1)
    except (UnicodeDecodeError, ValueError):
        return None
    return (challenge, role, name) if role in MEMBER_ROLES and member_name_ok(name) else None


def discover_run(session: zenoh.Session, wait_s: float, run: str | None = None, *,
                 control_key: bytes = b"", member: str = "") -> dict[str, Any]:
    """The info of the run to join (``run`` or the only one answering), asked until ``wait_s``.
    Each query carries a fresh challenge and the ``member`` who asks (``host/NAME``; "" with the
    run's key); with ``control_key`` (that member's) a reply counts only with simbridge's
    ``proof`` of it, so a client without the key can neither lure nor block a node (a joining
    node always has its key; a passive capture may go without, unverified)."""
    deadline = time.monotonic() + wait_s
    refused = 0
    while True:
        runs: dict[str, dict[str, Any]] = {}
        challenge = secrets.token_bytes(CHALLENGE_BYTES)
        # every reply (no consolidation: another queryable's must not hide simbridge's)
        for reply in session.get(info_key(run) if run else INFO_SELECTOR, payload=challenge + member.encode(),
                                 timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE):
            ok = reply.ok
            if ok is None:
                continue
            data = ok.payload.to_bytes()
            info_bytes, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
            if control_key and not hmac.compare_digest(tag, proof(control_key, "info", challenge,
                                                                  info_bytes)):
                refused += 1
                continue
            try:
                info = json.loads(info_bytes)
                runs[str(info["run"])] = info
            except (ValueError, KeyError, TypeError):
                log.warning("unreadable run info on %s", ok.key_expr)
        if len(runs) == 1:
            return next(iter(runs.values()))
        if len(runs) > 1:
            raise RadioError(f"several co-simulations answer ({', '.join(sorted(runs))}): give --cosim-run")
        if time.monotonic() > deadline:
            hint = f" ({refused} answers without the proof of this node's key refused)" if refused else ""
            raise RadioError(f"no co-simulation answered within {wait_s:.0f} s{hint}")
        time.sleep(0.2)


def info_answer(info_bytes: bytes, control_key: bytes) -> Any:
    """simbridge's queryable for its run info: the info and the proof of the query's challenge,
    made with the key of the member who asks (derived from the run's ``control_key``)."""
    def answer(q: zenoh.Query) -> None:
        asked = member_of_query(q.payload.to_bytes() if q.payload is not None else b"")
        if asked is not None:  # (a proof of nothing else)
            challenge, role, name = asked
            key = member_key(control_key, role, name) if role else control_key
            q.reply(q.key_expr, info_bytes + proof(key, "info", challenge, info_bytes))

    return answer


# ------------------------------------------------------------------ obu router
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=[], required=True,
                   help="endpoint to listen on, tcp/127.0.0.1:PORT (tls/HOST:PORT with --allow-remote)")
    p.add_argument("--connect", action="append", default=[],
                   help="another router of the mesh (repeatable)")
    p.add_argument("--name", default="",
                   help="this router's name in the mesh (default: its key's, else random)")
    add_remote_arguments(p)


def add_remote_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--allow-remote", action="store_true",
                   help="allow endpoints off 127.0.0.1 (logged; every link then tls/)")
    p.add_argument("--tls-dir", default="", help="the run's certificate directory (obu tls)")
    p.add_argument("--tls-name", default="", help="this process's certificate name in --tls-dir")
    p.add_argument("--control-key", default="", metavar="FILE",
                   help="this node's or router's own control key (obu tls writes NAME.key) or the run's "
                        "(default: $OBU_CONTROL_KEY, as simbridge gives it to the hosts it starts, else "
                        "--tls-dir's NAME.key, else its control.key); a joining node or router needs one")


def main_router(args: argparse.Namespace) -> int:
    """``obu router``: one router of the mesh, until SIGTERM/SIGINT."""
    try:
        ck = find_key(args.control_key, args.tls_dir, args.tls_name or args.name)
        if ck is None:
            raise RadioError(f"obu router: {NO_KEY}")
        name = args.name or ck.own_name("router") or ck.own_name("host") or f"r{uuid.uuid4().hex[:8]}"
        # (a host's key of the same name proves a router too, as for the router inside obu fleet)
        key = ck.key if (ck.role, ck.name) == ("host", name) else ck.for_member("router", name)
        files = tls_files(args.tls_dir, args.tls_name or args.name or ck.name)
        router, presence = open_mesh_router(args.listen, args.connect, name=name, control_key=key, tls=files,
                                            allow_remote=args.allow_remote)
    except (RadioError, ValueError) as exc:  # (ControlKeyError)
        log.error("%s", exc)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(f"router {router.endpoint}", flush=True)
    while not stop.wait(0.5):
        pass
    presence.undeclare()
    router.close()
    return 0


def open_host_session(opts: Any) -> tuple[zenoh.Session, Router | None, Any]:
    """A host's session: a client of the router at ``opts.endpoint``, or (``opts.router``) its own
    router of the mesh (listening on ``opts.listen``, connected to ``opts.endpoint``), used
    directly. Returns (session, router or None, its ``Presence`` or None)."""
    files = tls_files(opts.tls_dir, opts.tls_name)
    if opts.router:
        router, presence = open_mesh_router(list(opts.listen), [opts.endpoint], name=opts.host_id, tls=files,
                                            allow_remote=opts.allow_remote, control_key=opts.control_key)
        return router.session, router, presence
    return open_client(opts.endpoint, tls=files, allow_remote=opts.allow_remote), None, None
