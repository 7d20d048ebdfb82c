"""Two Linux network namespaces joined by a veth pair: a two-host network on one machine.

Used by the multi-host tests (and later the netem tests). Needs root and ``ip``; callers
skip with the reason :func:`unavailable_reason` gives when those are missing.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass

#: The test network. It exists only between the two namespaces the fixture creates.
SUBNET = "10.231.{n}.{host}"


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here, or None if they can."""
    if not shutil.which("ip"):
        return "the 'ip' command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"pl-probe-{secrets.token_hex(3)}"
    res = _ip("netns", "add", probe)
    if res.returncode != 0:
        return f"'ip netns add' failed: {res.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


@dataclass
class TwoHosts:
    """Namespaces ``a`` (address ``addr_a``) and ``b`` (``addr_b``) on one veth link."""

    a: str
    b: str
    addr_a: str
    addr_b: str
    veth_a: str
    veth_b: str

    def exec_argv(self, ns: str, argv: list[str]) -> list[str]:
        """``argv`` run inside namespace ``ns``."""
        return ["ip", "netns", "exec", ns, *argv]

    def tc(self, ns: str, *args: str) -> None:
        """Run ``tc`` in namespace ``ns`` (for netem), raising on failure."""
        res = subprocess.run(
            ["ip", "netns", "exec", ns, "tc", *args],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        if res.returncode != 0:
            raise RuntimeError(f"tc {' '.join(args)} failed: {res.stderr.strip()}")

    def close(self) -> None:
        for ns in (self.a, self.b):
            _ip("netns", "del", ns)


def make_two_hosts() -> TwoHosts:
    """Create the two namespaces and the link between them."""
    tag = secrets.token_hex(3)
    n = int(tag[:2], 16) % 250 + 1
    hosts = TwoHosts(
        a=f"pl-a-{tag}",
        b=f"pl-b-{tag}",
        addr_a=SUBNET.format(n=n, host=1),
        addr_b=SUBNET.format(n=n, host=2),
        veth_a=f"pla{tag}",
        veth_b=f"plb{tag}",
    )
    steps = [
        ("netns", "add", hosts.a),
        ("netns", "add", hosts.b),
        ("link", "add", hosts.veth_a, "type", "veth", "peer", "name", hosts.veth_b),
        ("link", "set", hosts.veth_a, "netns", hosts.a),
        ("link", "set", hosts.veth_b, "netns", hosts.b),
        ("-n", hosts.a, "addr", "add", f"{hosts.addr_a}/24", "dev", hosts.veth_a),
        ("-n", hosts.b, "addr", "add", f"{hosts.addr_b}/24", "dev", hosts.veth_b),
        ("-n", hosts.a, "link", "set", hosts.veth_a, "up"),
        ("-n", hosts.b, "link", "set", hosts.veth_b, "up"),
        ("-n", hosts.a, "link", "set", "lo", "up"),
        ("-n", hosts.b, "link", "set", "lo", "up"),
    ]
    for step in steps:
        res = _ip(*step)
        if res.returncode != 0:
            hosts.close()
            raise RuntimeError(f"ip {' '.join(step)} failed: {res.stderr.strip()}")
    return hosts
