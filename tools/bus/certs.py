"""``platoon certs``: a certificate authority and one identity per participant, for tests.

The directory it writes is what ``--secure DIR`` reads (:mod:`platoon.tools.bus.security`
defines the layout). Every certificate and key is made by the ``cryptography`` library: ECDSA P-256
keys, SHA-256 signatures, X.509 v3 with the usual extensions (a CA constrained to sign
leaf certificates, leaves that are not CAs, server or client extended key usage). The
passwords for Zenoh's user/password authentication come from :mod:`secrets`.

This is a test setup, not a PKI: the CA's private key is written next to the certificates
so that more identities can be issued later, and nothing is revoked. See
``docs/security.md`` for how to deploy it.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from platoon.protocol.keys import check_run_id
from platoon.tools.bus.security import (
    CA_CERT,
    CA_KEY,
    CERT,
    KEY,
    MANIFEST,
    OPERATOR,
    PASSWORD,
    PASSWORDS,
    RECORDER,
    RESERVED,
    WORLD,
    SecurityError,
)

__all__ = ["CertsResult", "generate"]

#: Default validity of the generated certificates, and the longest accepted (100 years).
DEFAULT_DAYS = 365
MAX_DAYS = 36500
#: Names every world certificate answers to, besides the ``--host`` ones.
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
#: Margin before "now" for the start of validity, against small clock differences.
_CLOCK_SKEW = dt.timedelta(minutes=5)
#: Bytes of randomness in each password (URL-safe base64: no ':' for the dictionary file).
_PASSWORD_BYTES = 24


@dataclass(frozen=True)
class CertsResult:
    """What :func:`generate` wrote."""

    root: Path
    identities: tuple[str, ...]
    hosts: tuple[str, ...]
    not_after: dt.datetime


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _write(path: Path, data: bytes, mode: int = 0o644) -> None:
    """Write a new file ``path`` with ``mode``, replacing (never following) what was there.

    An existing file or symlink is removed first, so ``--force`` neither keeps an old,
    wider mode nor writes through a link to somewhere else.
    """
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` readable by the owner only (keys and passwords)."""
    _write(path, data, 0o600)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _san(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _check_host(host: str) -> str:
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    labels = host.rstrip(".").split(".")
    if not host or not all(
        0 < len(lab) <= 63 and lab.replace("-", "").isalnum() and not lab.startswith("-")
        for lab in labels
    ):
        raise SecurityError(f"--host {host!r} is neither an IP address nor a DNS name")
    return host


def generate(
    root: Path,
    robots: Sequence[str],
    *,
    hosts: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    force: bool = False,
) -> CertsResult:
    """Write a CA, the world's server identity and a client identity per participant.

    Parameters
    ----------
    root : Path
        The directory to fill (created if missing). It must be empty unless ``force``.
    robots : sequence of str
        The robot ids; each gets an identity of that name.
    hosts : sequence of str
        Extra DNS names or IP addresses the world is reached at (its certificate's
        subject alternative names, besides ``localhost``, ``127.0.0.1`` and ``::1``).
    days : int
        Validity of every certificate, from now.
    force : bool
        Overwrite the files of an existing directory.

    Raises
    ------
    SecurityError
        A robot id that is not a key segment or is reserved, a bad host, a non-empty
        directory without ``force``.
    """
    robots = list(dict.fromkeys(robots))
    if not robots:
        raise SecurityError("name at least one robot (a scenario or --robot ID)")
    for robot in robots:
        try:
            check_run_id(robot)
        except ValueError:
            raise SecurityError(f"robot id {robot!r} is not a key segment") from None
        if robot in RESERVED:
            raise SecurityError(f"robot id {robot!r} is reserved for the {robot} identity")
    if not 1 <= days <= MAX_DAYS:
        raise SecurityError(f"--days must be between 1 and {MAX_DAYS}, got {days}")
    all_hosts = tuple(dict.fromkeys([*LOOPBACK_HOSTS, *(_check_host(h) for h in hosts)]))
    if root.exists() and not root.is_dir():
        raise SecurityError(f"{root} exists and is not a directory")
    if root.is_dir() and any(root.iterdir()) and not force:
        raise SecurityError(f"{root} is not empty (pass --force to overwrite)")
    root.mkdir(parents=True, exist_ok=True)

    now = dt.datetime.now(dt.UTC)
    not_before, not_after = now - _CLOCK_SKEW, now + dt.timedelta(days=days)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("platoon test CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    _write(root / CA_CERT, ca.public_bytes(serialization.Encoding.PEM))
    _write_private(root / CA_KEY, _pem_key(ca_key))

    def issue(name: str, server: bool) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        builder = (
            x509.CertificateBuilder()
            .subject_name(_name(name))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(not_before)
            .not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
        )
        if server:
            builder = builder.add_extension(_san(all_hosts), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        d = root / name
        if d.is_symlink():
            raise SecurityError(f"{d} is a symbolic link; remove it first")
        d.mkdir(exist_ok=True)
        _write(d / CERT, cert.public_bytes(serialization.Encoding.PEM))
        _write_private(d / KEY, _pem_key(key))

    issue(WORLD, server=True)
    clients = [*robots, RECORDER, OPERATOR]
    passwords = {}
    for name in clients:
        issue(name, server=False)
        passwords[name] = secrets.token_urlsafe(_PASSWORD_BYTES)
        _write_private(root / name / PASSWORD, (passwords[name] + "\n").encode())
    # Zenoh's user/password dictionary: one "user:password" line each, read by the world.
    lines = "".join(f"{name}:{pw}\n" for name, pw in passwords.items())
    _write_private(root / WORLD / PASSWORDS, lines.encode())
    manifest = {
        "robots": robots,
        "identities": [WORLD, *clients],
        "hosts": list(all_hosts),
        "not_before": not_before.isoformat(),
        "not_after": not_after.isoformat(),
    }
    _write(root / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
    return CertsResult(root, (WORLD, *clients), all_hosts, not_after)
