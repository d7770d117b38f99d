"""The co-simulation's control key on disk and in a host's environment (shell).

The key (``obu/cosim/control_seal.py``) is 32 random bytes, kept as 64 hex digits and a newline in
a file of mode 0600: ``[cosim] control_key_file``, by default ``<tls_dir>/control.key`` with
``allow_remote`` (made beside the run's CA; ``obu tls`` makes it too, to copy to other machines
with the certificates) and ``<run folder>/control.key`` otherwise. simbridge makes the file when
it is absent and keeps it from run to run; a node that joins reads it (``obu fleet
--control-key FILE``, by default ``<--tls-dir>/control.key``); the hosts simbridge starts get it
in their environment (``OBU_CONTROL_KEY``), never on a command line, which every user can read.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
from pathlib import Path

from obu.cosim.control_seal import KEY_BYTES

log = logging.getLogger(__name__)

ENV_VAR = "OBU_CONTROL_KEY"
FILE_NAME = "control.key"


# what a process that needs the key says without one (a joining node, a mesh router, a host)
NO_KEY = ("no control key: a host started by simbridge gets it in $OBU_CONTROL_KEY; give a node or a "
          "router the run's with --control-key FILE (or --tls-dir DIR with its control.key; simbridge "
          "makes it: [cosim] control_key_file, by default control.key in the run folder or its tls_dir)")


class ControlKeyError(ValueError):
    """A control key file that cannot be made or read, or that holds no key."""


def parse_key(text: str, where: str) -> bytes:
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ControlKeyError(f"{where}: no control key ({2 * KEY_BYTES} hex digits)")
    return key


def read_key(path: str | Path) -> bytes:
    """The key in ``path``; ControlKeyError if it is missing or holds none."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise ControlKeyError(f"{p}: cannot read the control key: {exc}") from exc
    if p.stat().st_mode & 0o077:
        log.warning("%s: the control key can be read by other users (chmod 600 it)", p)
    return parse_key(text, str(p))


def ensure_key(path: str | Path) -> bytes:
    """The key in ``path``, made there (mode 0600) if the file is absent: written whole to a
    temporary file first and linked into place, so no reader ever sees half a key."""
    p = Path(path)
    if not p.exists():
        tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w", encoding="ascii") as f:
                f.write(secrets.token_bytes(KEY_BYTES).hex() + "\n")
            os.link(tmp, p)
            log.info("made the co-simulation's control key %s", p)
        except FileExistsError:
            pass  # made by another process meanwhile: read it
        except OSError as exc:
            raise ControlKeyError(f"{p}: cannot make the control key: {exc}") from exc
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
    return read_key(p)


def key_from_env() -> bytes:
    """The key simbridge gave this host process (b"": none)."""
    text = os.environ.get(ENV_VAR, "")
    return parse_key(text, f"${ENV_VAR}") if text else b""


def find_key(path: str = "", tls_dir: str = "") -> bytes:
    """A process's key: the file ``path`` (``--control-key``), else ``$OBU_CONTROL_KEY``, else
    ``tls_dir``'s ``control.key`` if there is one; b"" if none; ControlKeyError if a file holds none."""
    if path:
        return read_key(path)
    key = key_from_env()
    if not key and tls_dir and (p := Path(tls_dir) / FILE_NAME).is_file():
        key = read_key(p)
    return key


__all__ = ["ENV_VAR", "FILE_NAME", "NO_KEY", "ControlKeyError", "ensure_key", "find_key", "key_from_env",
           "parse_key", "read_key"]
