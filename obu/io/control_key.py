"""The co-simulation's control keys on disk and in a host's environment (shell).

The run's key (``obu/cosim/control_seal.py``) is 32 random bytes, kept as 64 hex digits and a
newline in a file of mode 0600: ``[cosim] control_key_file``, by default ``<tls_dir>/control.key``
with ``allow_remote`` (made beside the run's CA) and ``<run folder>/control.key`` otherwise.
simbridge makes the file when it is absent and keeps it from run to run; the hosts simbridge
starts get their own member key (below) in their environment (``OBU_CONTROL_KEY``, as a key file
holds it), never on a command line, which every user can read.

A member's key (``member_key``: one host's or one mesh router's) is kept as ``<role> <name> <64
hex digits>`` in a 0600 file: ``obu tls --dir DIR --name NAME`` writes ``DIR/NAME.key`` beside
NAME's certificate, to copy to that machine instead of the run's key, so that a node can speak
only for itself. A node or router finds its key in ``--control-key FILE``, else
``$OBU_CONTROL_KEY``, else ``<--tls-dir>/<its name>.key``, else ``<--tls-dir>/control.key``; with
the run's key it derives its own (it then holds every member's power: for simbridge's machine).
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from obu.cosim.control_seal import KEY_BYTES, MEMBER_ROLES, member_key, member_name_ok

log = logging.getLogger(__name__)

ENV_VAR = "OBU_CONTROL_KEY"
FILE_NAME = "control.key"


# what a process that needs the key says without one (a joining node, a mesh router, a host)
NO_KEY = ("no control key: a host started by simbridge gets it in $OBU_CONTROL_KEY; give a node or a "
          "router its own with --control-key FILE (obu tls --dir DIR --name NAME writes DIR/NAME.key; "
          "--tls-dir DIR with --tls-name, --host-id or --name NAME finds it there) or the run's "
          "(control.key: [cosim] control_key_file, by default in the run folder or its tls_dir)")


class ControlKeyError(ValueError):
    """A control key file that cannot be made or read, or that holds no key."""


@dataclass(frozen=True, slots=True)
class ControlKey:
    """A key as read: the run's (``role`` "") or one member's (``role`` host or router, ``name``)."""

    key: bytes
    role: str = ""
    name: str = ""

    def for_member(self, role: str, name: str) -> bytes:
        """The key of member ``role`` ``name``: derived from the run's, or this one if it is its;
        ControlKeyError for another member's."""
        if not self.role:
            return member_key(self.key, role, name)
        if (self.role, self.name) != (role, name):
            raise ControlKeyError(f"the control key is {self.role} {self.name}'s, not {role} {name}'s")
        return self.key

    def own_name(self, role: str) -> str:
        """The member name the key is for, if it is a ``role``'s ("" otherwise)."""
        return self.name if self.role == role else ""


def key_text(key: bytes, role: str = "", name: str = "") -> str:
    """A key as its file (and ``$OBU_CONTROL_KEY``) holds it: the run's ``HEX``, a member's
    ``ROLE NAME HEX`` (``parse_key`` reads it back)."""
    return f"{role} {name} {key.hex()}" if role else key.hex()


def env_without_key(env: Mapping[str, str]) -> dict[str, str]:
    """``env`` without ``$OBU_CONTROL_KEY`` (for a child that is to have none, or its own)."""
    return {k: v for k, v in env.items() if k != ENV_VAR}


def parse_key(text: str, where: str) -> ControlKey:
    parts = text.split()
    role, name = (parts[0], parts[1]) if len(parts) == 3 else ("", "")
    try:
        key = bytes.fromhex(parts[-1]) if len(parts) in (1, 3) else b""
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES or (role and role not in MEMBER_ROLES):
        raise ControlKeyError(f"{where}: no control key ({2 * KEY_BYTES} hex digits, or "
                              f"'host|router NAME' and them)")
    return ControlKey(key, role, name)


def read_key(path: str | Path) -> ControlKey:
    """The key in ``path``; ControlKeyError if it is missing or holds none."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise ControlKeyError(f"{p}: cannot read the control key: {exc}") from exc
    if p.stat().st_mode & 0o077:
        log.warning("%s: the control key can be read by other users (chmod 600 it)", p)
    return parse_key(text, str(p))


def _write_new(p: Path, text: str, *, replace: bool) -> None:
    """``text`` in a new 0600 file ``p``, written whole to a temporary file first and linked (or,
    ``replace``, renamed) into place, so no reader ever sees half a key."""
    tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text)
        if replace:
            os.replace(tmp, p)
        else:
            os.link(tmp, p)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def ensure_key(path: str | Path) -> bytes:
    """The run's key in ``path``, made there (mode 0600) if the file is absent; ControlKeyError
    if the file holds a member's key (simbridge needs the run's)."""
    p = Path(path)
    if not p.exists():
        try:
            _write_new(p, key_text(secrets.token_bytes(KEY_BYTES)) + "\n", replace=False)
            log.info("made the co-simulation's control key %s", p)
        except FileExistsError:
            pass  # made by another process meanwhile: read it
        except OSError as exc:
            raise ControlKeyError(f"{p}: cannot make the control key: {exc}") from exc
    ck = read_key(p)
    if ck.role:
        raise ControlKeyError(f"{p}: holds {ck.role} {ck.name}'s key, not the run's control key")
    return ck.key


def write_member_key(path: str | Path, run_key: bytes, role: str, name: str) -> Path:
    """``role`` ``name``'s key, derived from the run's, written to ``path`` (0600, replaced whole)."""
    p = Path(path)
    if not member_name_ok(name):
        raise ControlKeyError(f"a member's name is a word (no space, none of / * $ ? #), not {name!r}")
    if p.name == FILE_NAME:  # (obu tls --name control): never over the run's key
        raise ControlKeyError(f"{p}: is the run's control key's file; give the member another name")
    text = key_text(member_key(run_key, role, name), role, name) + "\n"
    try:
        _write_new(p, text, replace=True)
    except OSError as exc:
        raise ControlKeyError(f"{p}: cannot write {role} {name}'s control key: {exc}") from exc
    return p


def key_from_env() -> ControlKey | None:
    """The key simbridge gave this host process (None: none)."""
    text = os.environ.get(ENV_VAR, "")
    return parse_key(text, f"${ENV_VAR}") if text else None


def find_key(path: str = "", tls_dir: str = "", name: str = "") -> ControlKey | None:
    """A process's key: the file ``path`` (``--control-key``), else ``$OBU_CONTROL_KEY``, else in
    ``tls_dir`` ``<name>.key`` or ``control.key``, if there is one; None if none;
    ControlKeyError if a file holds none."""
    if path:
        return read_key(path)
    key = key_from_env()
    if key is None and tls_dir:
        for file_name in ((f"{name}.key",) if name else ()) + (FILE_NAME,):
            if (p := Path(tls_dir) / file_name).is_file():
                return read_key(p)
    return key


__all__ = ["ENV_VAR", "FILE_NAME", "NO_KEY", "ControlKey", "ControlKeyError", "ensure_key", "env_without_key",
           "find_key", "key_from_env", "key_text", "parse_key", "read_key", "write_member_key"]
