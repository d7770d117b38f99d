"""TLS for zenoh links that may leave the machine (shell): a run CA and the certificates it signs.

A co-simulation whose routers or hosts are on several machines (``[cosim] allow_remote``) runs
every zenoh link over ``tls/HOST:PORT`` with mutual authentication: each router and client
presents a certificate signed by the run's CA and accepts only peers with one. The CA lives in a
directory (``ca.pem``, ``ca-key.pem``); ``issue`` adds ``<name>.pem`` / ``<name>-key.pem`` for one
router or host, valid for the given IP addresses and DNS names. ``obu tls`` (``main_tls``) does
the same on the command line, to give a node on another machine its certificate.

Keys are ECDSA P-256 in PKCS#8 PEM, written with mode 0600 (``cryptography``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import logging
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

CA_CERT = "ca.pem"
CA_KEY = "ca-key.pem"
VALID_DAYS = 30
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")


class TlsError(RuntimeError):
    """A certificate cannot be made or read (bad name, missing CA, unreadable file)."""


@dataclass(frozen=True, slots=True)
class TlsFiles:
    """What one zenoh session needs: the CA to check peers with, its own certificate and key."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def in_dir(cls, directory: str | Path, name: str) -> TlsFiles:
        """The files ``issue(directory, name)`` wrote; TlsError if one is missing."""
        d = Path(directory)
        files = cls(d / CA_CERT, d / f"{_check_name(name)}.pem", d / f"{name}-key.pem")
        for p in (files.ca, files.cert, files.key):
            if not p.is_file():
                raise TlsError(f"{p}: no such file (make it with `obu tls --dir {d} --name {name}`)")
        return files


def _check_name(name: str) -> str:
    if not _NAME.match(name or "") or name in ("ca", "ca-key"):
        raise TlsError(f"certificate name {name!r}: letters, digits, _ . - (not 'ca')")
    return name


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _key_pem(key: object) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,  # type: ignore[attr-defined]
                             serialization.NoEncryption())


def ensure_ca(directory: str | Path, *, now: dt.datetime | None = None) -> Path:
    """The CA of ``directory``: kept if there, else made (a self-signed P-256 CA). Returns ca.pem."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    d = Path(directory)
    cert_path, key_path = d / CA_CERT, d / CA_KEY
    if cert_path.is_file() and key_path.is_file():
        return cert_path
    d.mkdir(parents=True, exist_ok=True)
    now = now or dt.datetime.now(dt.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "jamfront co-simulation CA")])
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_private(key_path, _key_pem(key))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    log.info("made a run CA in %s", d)
    return cert_path


def _san(hosts: Iterable[str]) -> list[object]:
    from cryptography import x509

    out: list[object] = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if not re.match(r"^[A-Za-z0-9.-]{1,253}$", h):
                raise TlsError(f"{h!r} is neither an IP address nor a DNS name") from None
            out.append(x509.DNSName(h))
    return out


def issue(directory: str | Path, name: str, hosts: Iterable[str] = ("127.0.0.1",), *,
          now: dt.datetime | None = None) -> TlsFiles:
    """A certificate for router/host ``name`` (server and client use), signed by the directory's
    CA (made if absent), valid for ``hosts`` (IP addresses or DNS names)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    _check_name(name)
    sans = _san(list(hosts) or ["127.0.0.1"])
    ensure_ca(d, now=now)
    try:
        ca_cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
        ca_key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
    except (OSError, ValueError) as exc:
        raise TlsError(f"cannot read the CA in {d}: {exc}") from exc
    now = now or dt.datetime.now(dt.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)  # type: ignore[arg-type]
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),  # type: ignore[arg-type]
                           critical=False)
            .sign(ca_key, hashes.SHA256()))  # type: ignore[arg-type]
    files = TlsFiles(d / CA_CERT, d / f"{name}.pem", d / f"{name}-key.pem")
    _write_private(files.key, _key_pem(key))
    files.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return files


def ensure_issued(directory: str | Path, name: str, hosts: Iterable[str] = ("127.0.0.1",)) -> TlsFiles:
    """``name``'s files in ``directory``, issued if absent."""
    try:
        return TlsFiles.in_dir(directory, name)
    except TlsError:
        return issue(directory, name, hosts)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dir", required=True, help="the run's certificate directory (its CA is made if absent)")
    p.add_argument("--name", required=True,
                   help="router or host name: writes NAME.pem, NAME-key.pem and its control key NAME.key")
    p.add_argument("--host", action="append", default=[],
                   help="IP address or DNS name the certificate is valid for (repeatable; default 127.0.0.1)")
    p.add_argument("--role", choices=("host", "router"), default="host",
                   help="NAME.key is the control key of this fleet node (host, the default) or mesh router")


def main_tls(args: argparse.Namespace) -> int:
    """``obu tls``: a certificate of the run's CA for one router or host, the run's control key
    beside it if absent, and NAME's own control key, derived from it (copy the directory's
    ca.pem, NAME.pem, NAME-key.pem and NAME.key to that machine; never ca-key.pem or control.key,
    which only simbridge's machine needs)."""
    from obu.io import control_key

    try:
        if f"{args.name}.key" == control_key.FILE_NAME:  # NAME.key would be the run's key's file
            raise control_key.ControlKeyError(f"--name {args.name}: the run's key is {control_key.FILE_NAME}")
        files = issue(args.dir, args.name, args.host or ["127.0.0.1"])
        run_key = control_key.ensure_key(Path(args.dir) / control_key.FILE_NAME)
        key_path = control_key.write_member_key(Path(args.dir) / f"{args.name}.key", run_key, args.role,
                                                args.name)
    except (TlsError, control_key.ControlKeyError) as exc:
        log.error("%s", exc)
        return 2
    except OSError as exc:  # the directory cannot be made or written (a file in the way, no room)
        log.error("--dir %s: cannot write the certificates there (%s)", args.dir, exc.strerror or exc)
        return 2
    print(f"{files.ca}\n{files.cert}\n{files.key}\n{key_path}")
    return 0
