"""``--secure DIR``: TLS, user/password authentication and access control on the bus.

Secure mode adds three layers to the default (open, loopback) bus:

1. **TLS** on every link, mutual: the world proves it holds the certificate of the name
   the client dialled, and each client proves it holds its own identity's certificate,
   both signed by the directory's CA.
2. **User/password** (Zenoh's ``usrpwd``): each client presents its identity's name and
   password; the world checks them against its dictionary.
3. **Access control** in the world, which runs as the Zenoh *router* every client
   connects to: default deny, and per identity only the keys of :func:`acl_rules`. An
   identity is matched by its user name *and* its certificate's common name, so a stolen
   password alone, or a certificate alone, grants nothing.

The directory (``platoon certs DIR`` writes one)::

    DIR/ca.pem                      the CA certificate every party trusts
    DIR/ca-key.pem                  the CA's key (to issue more; keep it off the robots)
    DIR/world/cert.pem, key.pem     the world's server identity
    DIR/world/passwords             user:password lines, one per client identity
    DIR/<name>/cert.pem, key.pem    a client identity: each robot id, recorder, operator
    DIR/<name>/password             its password
    DIR/platoon-certs.json          what was generated (robots, hosts, validity)

A robot's machine needs only ``ca.pem`` and its own ``<robot>/`` directory.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from platoon.protocol.errors import PlatoonError
from platoon.protocol.keys import SCENARIO_ANY_RUN, RunKeys

__all__ = [
    "CA_CERT",
    "CA_KEY",
    "CERT",
    "KEY",
    "MANIFEST",
    "OPERATOR",
    "PASSWORD",
    "PASSWORDS",
    "RECORDER",
    "RESERVED",
    "WORLD",
    "Identity",
    "SecurityError",
    "acl_rules",
    "apply_client",
    "apply_hub",
    "load_identity",
    "robot_identity",
]

CA_CERT: Final = "ca.pem"
CA_KEY: Final = "ca-key.pem"
CERT: Final = "cert.pem"
KEY: Final = "key.pem"
PASSWORD: Final = "password"
PASSWORDS: Final = "passwords"
MANIFEST: Final = "platoon-certs.json"

#: The world's identity (the TLS server and access-control router).
WORLD: Final = "world"
#: The recorder's identity: may read every key of the run, publish nothing but its token.
RECORDER: Final = "recorder"
#: The operator's identity (``platoon fault``): may call the live-fault queryable only.
OPERATOR: Final = "operator"
#: Identity names that cannot be robot ids.
RESERVED: Final = frozenset({WORLD, RECORDER, OPERATOR})

#: Zenoh's message kinds that access control filters (Zenoh 1.x ``access_control``).
_PUT = "put"
_SUB = "declare_subscriber"
_QUERYABLE = "declare_queryable"
_QUERY = "query"
_REPLY = "reply"
_TOKEN = "liveliness_token"
_LIVELY_SUB = "declare_liveliness_subscriber"
_LIVELY_QUERY = "liveliness_query"


class SecurityError(PlatoonError, ValueError):
    """A secure-mode directory, identity or endpoint that cannot be used."""


@dataclass(frozen=True)
class Identity:
    """One party's credentials, read from the secure directory."""

    name: str
    ca: Path
    cert: Path
    key: Path
    password: str | None  # None for the world, which checks passwords instead


def _require(path: Path, root: Path) -> Path:
    if not path.is_file():
        raise SecurityError(
            f"--secure {root}: missing {path.relative_to(root)} (create the directory with "
            f"`platoon certs {root} SCENARIO`)"
        )
    return path


def _read(path: Path, root: Path) -> bytes:
    """The bytes of ``path``; any failure to read it is a :class:`SecurityError`."""
    try:
        return _require(path, root).read_bytes()
    except OSError as exc:
        raise SecurityError(
            f"--secure {root}: cannot read {path.relative_to(root)}: {exc.strerror or exc}"
        ) from None


def _read_text(path: Path, root: Path) -> str:
    try:
        return _read(path, root).decode("utf-8")
    except UnicodeDecodeError:
        raise SecurityError(
            f"--secure {root}: {path.relative_to(root)} is not UTF-8 text"
        ) from None


def _certificate(path: Path, root: Path) -> Any:
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(_read(path, root))
    except ValueError as exc:
        raise SecurityError(
            f"--secure {root}: {path.relative_to(root)} is not a PEM certificate ({exc})"
        ) from None


def _check_identity(ident: Identity, root: Path) -> None:
    """Check what Zenoh would only report as "unable to connect", after a time-out.

    The certificate names the identity, it and the CA are valid now, the CA issued it,
    and the private key next to it is its key.
    """
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import NameOID

    name, path = ident.name, ident.cert
    cert = _certificate(path, root)
    ca = _certificate(ident.ca, root)
    cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if cns != [name]:
        raise SecurityError(
            f"--secure {root}: {path.relative_to(root)} is issued to {cns}, not {name!r}"
        )
    now = dt.datetime.now(dt.UTC)
    for where, c in ((path, cert), (ident.ca, ca)):
        if not c.not_valid_before_utc <= now <= c.not_valid_after_utc:
            raise SecurityError(
                f"--secure {root}: {where.relative_to(root)} is valid from "
                f"{c.not_valid_before_utc:%Y-%m-%d %H:%M} to "
                f"{c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC, not now"
            )
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise SecurityError(
            f"--secure {root}: {path.relative_to(root)} was not issued by {CA_CERT}"
        ) from None
    try:
        key = serialization.load_pem_private_key(_read(ident.key, root), password=None)
    except (ValueError, TypeError) as exc:
        raise SecurityError(
            f"--secure {root}: {ident.key.relative_to(root)} is not an unencrypted PEM "
            f"private key ({exc})"
        ) from None
    pem = serialization.Encoding.PEM
    spki = serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(pem, spki) != cert.public_key().public_bytes(pem, spki):
        raise SecurityError(
            f"--secure {root}: {ident.key.relative_to(root)} is not the key of "
            f"{path.relative_to(root)}"
        )


def load_identity(root: Path, name: str) -> Identity:
    """Read identity ``name`` from ``root``; raise :class:`SecurityError` naming what is wrong."""
    if not root.is_dir():
        raise SecurityError(f"--secure {root}: no such directory (create it with `platoon certs`)")
    d = root / name
    password = None
    if name != WORLD:
        password = _read_text(d / PASSWORD, root).strip()
        if not password:
            raise SecurityError(f"--secure {root}: {name}/{PASSWORD} is empty")
    ident = Identity(name, root / CA_CERT, d / CERT, d / KEY, password)
    _check_identity(ident, root)
    return ident


def robot_identity(robot: str) -> str:
    """The identity name of robot ``robot``'s agent; reserved names are refused."""
    if robot in RESERVED:
        raise SecurityError(
            f"--secure: robot id {robot!r} is reserved for the {robot} identity; rename the robot"
        )
    return robot


def _users(root: Path) -> set[str]:
    users = set()
    for n, line in enumerate(_read_text(root / WORLD / PASSWORDS, root).splitlines(), 1):
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise SecurityError(f"--secure {root}: {WORLD}/{PASSWORDS} line {n} is not user:pw")
        users.add(user)
    return users


def _rule(rule_id: str, flow: str, messages: Sequence[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(dict.fromkeys(keys)),
    }


def acl_rules(keys: RunKeys, robots: Sequence[str]) -> dict[str, list[dict[str, Any]]]:
    """What each client identity may do on run ``keys.run``, as Zenoh ACL rules.

    ``ingress`` rules act on what the world's router receives from that identity,
    ``egress`` rules on what it sends to it. Everything else is denied. A rule's key
    expressions match a message whose key they include, so a subscription to a wider
    expression than a rule names (``platoon/<run>/**`` for an agent) is denied.

    Returns
    -------
    dict
        Identity name → its rules.
    """
    out: dict[str, list[dict[str, Any]]] = {}
    for r in robots:
        out[r] = [
            # What agent r sends: its commands, gains (put and served) and rejections.
            _rule(
                f"{r}:put", "ingress", [_PUT], [keys.cmd(r), keys.gains(r), keys.agent_events(r)]
            ),
            # Every robot's commands too: a follower may feed its predecessor's forward
            # (vehicle-to-vehicle, docs/controllers.md); they are read-only to it.
            _rule(f"{r}:sub", "ingress", [_SUB], [keys.meas(r), keys.events, keys.cmd_all]),
            _rule(f"{r}:serve", "ingress", [_QUERYABLE, _REPLY], [keys.gains(r)]),
            _rule(f"{r}:ask", "ingress", [_QUERY], [keys.scenario, SCENARIO_ANY_RUN]),
            _rule(f"{r}:token", "ingress", [_TOKEN], [keys.alive_agent(r)]),
            _rule(
                f"{r}:watch",
                "ingress",
                [_LIVELY_SUB, _LIVELY_QUERY],
                [keys.alive_world, keys.alive_agents],
            ),
            # What agent r receives: its measurements, the world's events and token, the
            # world's query for its gains, and the scenario.
            _rule(f"{r}:get", "egress", [_PUT], [keys.meas(r), keys.events, keys.cmd_all]),
            _rule(f"{r}:asked", "egress", [_QUERY], [keys.gains(r)]),
            _rule(f"{r}:answer", "egress", [_REPLY], [keys.scenario]),
            _rule(f"{r}:world", "egress", [_TOKEN], [keys.alive_world, keys.alive_agents]),
            # Who listens where it publishes (the world on cmd/* and agent/*/gains, the
            # recorder on everything): a client sends a put only to known subscribers.
            _rule(
                f"{r}:listeners", "egress", [_SUB], [keys.cmd_all, keys.gains_all, keys.everything]
            ),
            _rule(f"{r}:servers", "egress", [_QUERYABLE], [keys.scenario]),
        ]
    alive = f"{keys.root}/alive/**"
    out[RECORDER] = [
        _rule("recorder:sub", "ingress", [_SUB], [keys.everything]),
        _rule("recorder:watch", "ingress", [_LIVELY_SUB, _LIVELY_QUERY], [alive]),
        _rule("recorder:token", "ingress", [_TOKEN], [keys.alive_recorder]),
        _rule("recorder:ask", "ingress", [_QUERY], [keys.scenario, keys.gains_all]),
        _rule("recorder:get", "egress", [_PUT, _REPLY], [keys.everything]),
        _rule("recorder:tokens", "egress", [_TOKEN], [alive]),
        _rule("recorder:servers", "egress", [_QUERYABLE], [keys.scenario, keys.gains_all]),
    ]
    out[OPERATOR] = [
        _rule("operator:ask", "ingress", [_QUERY], [keys.control_fault]),
        _rule("operator:answer", "egress", [_REPLY], [keys.control_fault]),
        _rule("operator:servers", "egress", [_QUERYABLE], [keys.control_fault]),
    ]
    return out


def _acl(keys: RunKeys, robots: Sequence[str]) -> dict[str, Any]:
    rules, subjects, policies = [], [], []
    for name, granted in acl_rules(keys, robots).items():
        rules += granted
        # Both must match: the authenticated user name and the TLS certificate's name.
        subjects.append({"id": name, "usernames": [name], "cert_common_names": [name]})
        policies.append({"id": name, "rules": [g["id"] for g in granted], "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _insert(conf: Any, path: str, value: Any) -> None:
    conf.insert_json5(path, json.dumps(value))


def apply_hub(conf: Any, root: Path, run: str, robots: Sequence[str]) -> None:
    """Make ``conf`` (the world's router) serve TLS, check passwords and enforce the ACL.

    Raises
    ------
    SecurityError
        A missing or bad file, or a robot of the scenario without credentials.
    """
    for r in robots:
        robot_identity(r)
    ident = load_identity(root, WORLD)
    users = _users(root)
    missing = [r for r in (*robots, RECORDER, OPERATOR) if r not in users]
    if missing:
        raise SecurityError(
            f"--secure {root}: no credentials for {', '.join(missing)} (regenerate with "
            f"`platoon certs {root} SCENARIO --force`)"
        )
    _insert(
        conf,
        "transport/link/tls",
        {
            "root_ca_certificate": str(ident.ca),
            "listen_certificate": str(ident.cert),
            "listen_private_key": str(ident.key),
            "enable_mtls": True,
        },
    )
    _insert(conf, "transport/auth/usrpwd", {"dictionary_file": str(root / WORLD / PASSWORDS)})
    _insert(conf, "access_control", _acl(RunKeys(run), robots))


def apply_client(conf: Any, root: Path, name: str) -> None:
    """Give ``conf`` identity ``name``'s certificate and password."""
    ident = load_identity(root, name)
    _insert(
        conf,
        "transport/link/tls",
        {
            "root_ca_certificate": str(ident.ca),
            "connect_certificate": str(ident.cert),
            "connect_private_key": str(ident.key),
            "enable_mtls": True,
        },
    )
    _insert(conf, "transport/auth/usrpwd", {"user": name, "password": ident.password})
