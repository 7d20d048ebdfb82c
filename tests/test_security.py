"""Secure mode: ``platoon certs``, mutual TLS, user/password and the world's access control.

Real Zenoh sessions on loopback throughout: a router configured exactly as the world's
(``hub_config(..., secure=DIR)``), clients configured as the agents, the recorder and
``platoon fault`` (``client_config(..., secure=DIR, identity=...)``), and a real
``platoon run --secure`` with a forger holding ``f1``'s credentials.
"""

from __future__ import annotations

import json
import queue
import shutil
import stat
from pathlib import Path

import msgpack
import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from fuzz import malformed, rejected_by, valid_cmd, valid_gains
from helpers import Child, platoon_argv, reserve_endpoint, run_cli, short_scenario

from platoon.protocol.bus import CMD_QOS, DATA_QOS, MEAS_QOS
from platoon.protocol.keys import RunKeys
from platoon.protocol.messages import Command, Measurement
from platoon.protocol.scenario import load_scenario
from platoon.protocol.trajectory import Trajectory
from platoon.protocol.wire import CmdMsg, EventMsg, MeasMsg, decode_cmd, decode_event, encode
from platoon.tools.bus.certs import generate
from platoon.tools.bus.config import ConfigError, client_config, hub_config
from platoon.tools.bus.live_faults import request_fault
from platoon.tools.bus.security import (
    CA_CERT,
    CERT,
    KEY,
    OPERATOR,
    PASSWORD,
    PASSWORDS,
    RECORDER,
    WORLD,
    SecurityError,
    acl_rules,
    load_identity,
)
from platoon.tools.inprocess import run_in_process

ROBOTS = ("leader", "f1", "f2")
RUN = "sec"
#: Bound on every wait for a message in these tests.
WAIT_S = 30.0
#: Connect timeout of the sessions that must be refused (each refusal waits this long).
REFUSE_S = 2.0


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("secure") / "creds"
    generate(root, ROBOTS, hosts=("robots.example", "10.0.0.1"))
    return root


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


# --- platoon certs -----------------------------------------------------------------------


def test_certs_issue_one_verifiable_identity_per_participant(creds: Path) -> None:
    ca = _cert(creds / CA_CERT)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    dictionary = dict(
        line.split(":", 1) for line in (creds / WORLD / PASSWORDS).read_text().splitlines()
    )
    for name in (WORLD, *ROBOTS, RECORDER, OPERATOR):
        cert = _cert(creds / name / CERT)
        cert.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        want = ExtendedKeyUsageOID.SERVER_AUTH if name == WORLD else ExtendedKeyUsageOID.CLIENT_AUTH
        assert list(usage) == [want]
        secret = [creds / name / KEY] + ([] if name == WORLD else [creds / name / PASSWORD])
        for path in secret:
            assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
        if name != WORLD:
            assert dictionary[name] == (creds / name / PASSWORD).read_text().strip()
    assert set(dictionary) == {*ROBOTS, RECORDER, OPERATOR}
    assert len(set(dictionary.values())) == len(dictionary)  # no two share a password
    san = _cert(creds / WORLD / CERT).extensions.get_extension_for_class(
        x509.SubjectAlternativeName
    )
    names = {str(v) for v in san.value.get_values_for_type(x509.DNSName)}
    ips = {str(v) for v in san.value.get_values_for_type(x509.IPAddress)}
    assert names == {"localhost", "robots.example"}
    assert ips == {"127.0.0.1", "::1", "10.0.0.1"}
    assert stat.S_IMODE((creds / "ca-key.pem").stat().st_mode) == 0o600


def test_certs_cli_makes_a_directory_from_a_scenario_and_refuses_bad_input(
    tmp_path: Path,
) -> None:
    scen = "scenarios/paper-5.2-formation-case2-printed.toml"
    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "c"
    done = run_cli("certs", str(out), str(root / scen))
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "platoon-certs.json").read_text())["robots"] == list(ROBOTS)
    bad = {
        "is not empty (pass --force to overwrite)": ("certs", str(out), "--robot", "x"),
        "robot id 'world' is reserved": ("certs", str(tmp_path / "d"), "--robot", "world"),
        "'a b' is not a key segment": ("certs", str(tmp_path / "e"), "--robot", "a b"),
        "--host 'bad_host!' is neither": (
            "certs",
            str(tmp_path / "f"),
            "--robot",
            "r",
            "--host",
            "bad_host!",
        ),
        "name at least one robot": ("certs", str(tmp_path / "g")),
    }
    for needle, args in bad.items():
        got = run_cli(*args)
        assert got.returncode == 2, (args, got.stderr)
        lines = got.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in got.stderr, lines
    assert run_cli("certs", str(out), "--robot", "x", "--force").returncode == 0


# --- loading credentials -----------------------------------------------------------------


def test_a_missing_or_misissued_credential_is_named(creds: Path, tmp_path: Path) -> None:
    def broken(name: str) -> Path:
        d = tmp_path / name
        shutil.copytree(creds, d)
        return d

    cases = {
        r"missing f1/key\.pem": (lambda d: (d / "f1" / KEY).unlink(), "f1"),
        r"leader/cert\.pem is issued to \['f2'\], not 'leader'": (
            lambda d: shutil.copy(d / "f2" / CERT, d / "leader" / CERT),
            "leader",
        ),
        r"f2/cert\.pem is not a PEM certificate": (
            lambda d: (d / "f2" / CERT).write_text("not a certificate\n"),
            "f2",
        ),
        r"ca\.pem is not a PEM certificate": (lambda d: (d / CA_CERT).write_text("x\n"), "f1"),
        r"f1/key\.pem is not an unencrypted PEM private key": (
            lambda d: (d / "f1" / KEY).write_text("x\n"),
            "f1",
        ),
        r"f1/key\.pem is not the key of f1/cert\.pem": (
            lambda d: shutil.copy(d / "f2" / KEY, d / "f1" / KEY),
            "f1",
        ),
        r"f1/password is not UTF-8 text": (
            lambda d: (d / "f1" / PASSWORD).write_bytes(b"\xff\xfe"),
            "f1",
        ),
        r"f1/password is empty": (lambda d: (d / "f1" / PASSWORD).write_text("\n"), "f1"),
    }
    for n, (needle, (damage, who)) in enumerate(cases.items()):
        d = broken(f"b{n}")
        damage(d)
        with pytest.raises(SecurityError, match=needle):
            load_identity(d, who)
    # A certificate from another `platoon certs` run: valid, but not issued by this CA.
    other = tmp_path / "other"
    generate(other, ["f1"])
    d = broken("mixed")
    for f in (CERT, KEY):
        shutil.copy(other / "f1" / f, d / "f1" / f)
    with pytest.raises(SecurityError, match=r"f1/cert\.pem was not issued by ca\.pem"):
        load_identity(d, "f1")
    with pytest.raises(SecurityError, match="no such directory"):
        load_identity(tmp_path / "nowhere", "f1")
    ep = reserve_endpoint()  # tcp
    tls = ep.replace("tcp", "tls")
    with pytest.raises(ConfigError, match="--secure needs TLS endpoints"):
        client_config([ep], secure=creds, identity="f1")
    with pytest.raises(ConfigError, match="--secure needs --mode router"):
        hub_config([tls], mode="peer", secure=creds, run=RUN, robots=ROBOTS)
    with pytest.raises(SecurityError, match="no credentials for f3"):
        hub_config([tls], mode="router", secure=creds, run=RUN, robots=(*ROBOTS, "f3"))
    # A robot may not take a reserved identity's name (its agent would get those rights).
    with pytest.raises(SecurityError, match="robot id 'recorder' is reserved"):
        hub_config([tls], mode="router", secure=creds, run=RUN, robots=(*ROBOTS, RECORDER))


def test_certs_force_rewrites_modes_and_does_not_follow_links(tmp_path: Path) -> None:
    root = tmp_path / "c"
    generate(root, ["f1"])
    (root / "f1" / KEY).chmod(0o644)
    target = tmp_path / "elsewhere"
    target.write_text("untouched\n")
    (root / "ca-key.pem").unlink()
    (root / "ca-key.pem").symlink_to(target)
    generate(root, ["f1"], force=True)
    assert stat.S_IMODE((root / "f1" / KEY).stat().st_mode) == 0o600
    assert not (root / "ca-key.pem").is_symlink()
    assert target.read_text() == "untouched\n"
    with pytest.raises(SecurityError, match="--days must be between 1 and 36500"):
        generate(tmp_path / "d", ["f1"], days=3_000_000)


def test_the_access_rules_are_exactly_the_documented_table() -> None:
    """Every (identity, flow, message kind) with its key expressions, and nothing more.

    This is docs/security.md's table as data: any rule widened or added fails here.
    """
    keys = RunKeys(RUN)
    robots = ("leader", "f1", "f2", "f3")
    got: dict[str, dict[tuple[str, str], set[str]]] = {}
    for name, rules in acl_rules(keys, robots).items():
        table = got.setdefault(name, {})
        for rule in rules:
            assert rule["permission"] == "allow", rule
            for flow in rule["flows"]:
                for msg in rule["messages"]:
                    table.setdefault((flow, msg), set()).update(rule["key_exprs"])
    alive = f"{keys.root}/alive/**"
    for r in robots:
        assert got[r] == {
            ("ingress", "put"): {keys.cmd(r), keys.gains(r), keys.agent_events(r)},
            ("ingress", "declare_subscriber"): {keys.meas(r), keys.events, keys.cmd_all},
            ("ingress", "declare_queryable"): {keys.gains(r)},
            ("ingress", "reply"): {keys.gains(r)},
            ("ingress", "query"): {keys.scenario, "platoon/*/scenario"},
            ("ingress", "liveliness_token"): {keys.alive_agent(r)},
            ("ingress", "declare_liveliness_subscriber"): {keys.alive_world, keys.alive_agents},
            ("ingress", "liveliness_query"): {keys.alive_world, keys.alive_agents},
            ("egress", "put"): {keys.meas(r), keys.events, keys.cmd_all},
            ("egress", "query"): {keys.gains(r)},
            ("egress", "reply"): {keys.scenario},
            ("egress", "liveliness_token"): {keys.alive_world, keys.alive_agents},
            ("egress", "declare_subscriber"): {keys.cmd_all, keys.gains_all, keys.everything},
            ("egress", "declare_queryable"): {keys.scenario},
        }, r
    assert got[RECORDER] == {
        ("ingress", "declare_subscriber"): {keys.everything},
        ("ingress", "declare_liveliness_subscriber"): {alive},
        ("ingress", "liveliness_query"): {alive},
        ("ingress", "liveliness_token"): {keys.alive_recorder},
        ("ingress", "query"): {keys.scenario, keys.gains_all},
        ("egress", "put"): {keys.everything},
        ("egress", "reply"): {keys.everything},
        ("egress", "liveliness_token"): {alive},
        ("egress", "declare_queryable"): {keys.scenario, keys.gains_all},
    }
    assert got[OPERATOR] == {
        ("ingress", "query"): {keys.control_fault},
        ("egress", "reply"): {keys.control_fault},
        ("egress", "declare_queryable"): {keys.control_fault},
    }


# --- real sessions on loopback -----------------------------------------------------------


def _sink(q: queue.SimpleQueue[tuple[str, bytes]]):  # type: ignore[no-untyped-def]
    return lambda sample: q.put((str(sample.key_expr), sample.payload.to_bytes()))


def _next(q: queue.SimpleQueue[tuple[str, bytes]], what: str) -> tuple[str, bytes]:
    try:
        return q.get(timeout=WAIT_S)
    except queue.Empty:
        raise AssertionError(f"timed out after {WAIT_S} s waiting for {what}") from None


def _raw_client(
    endpoint: str, creds: Path, cert_of: str, user: str | None, password: str | None
) -> zenoh.Config:
    """A client with any certificate and any user/password, or none (an attacker's choice)."""
    conf = client_config([endpoint], timeout_s=REFUSE_S)
    tls = {
        "root_ca_certificate": str(creds / CA_CERT),
        "connect_certificate": str(creds / cert_of / CERT),
        "connect_private_key": str(creds / cert_of / KEY),
        "enable_mtls": True,
    }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    if user is not None:
        auth = {"user": user, "password": password}
        conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    return conf


def _matched(pub: zenoh.Publisher) -> None:
    """Wait until the router knows a subscriber for ``pub`` (an event, not a sleep)."""
    got: queue.SimpleQueue[bool] = queue.SimpleQueue()
    listener = pub.declare_matching_listener(lambda status: got.put(status.matching))
    try:
        if not pub.matching_status.matching:
            assert got.get(timeout=WAIT_S)
    finally:
        listener.undeclare()


def test_the_router_refuses_rogues_and_confines_each_identity(creds: Path, tmp_path: Path) -> None:
    keys = RunKeys(RUN)
    endpoint = reserve_endpoint("tls")
    hub = hub_config([endpoint], mode="router", secure=creds, run=RUN, robots=ROBOTS)
    f1_pw = (creds / "f1" / PASSWORD).read_text().strip()
    f2_pw = (creds / "f2" / PASSWORD).read_text().strip()
    with zenoh.open(hub) as world:
        cmds: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        world.declare_subscriber(keys.cmd_all, _sink(cmds))
        queries: queue.SimpleQueue[zenoh.Query] = queue.SimpleQueue()
        world.declare_queryable(keys.control_fault, queries.put)  # replied in this thread

        # Without credentials, with a wrong password, an unknown user, a certificate but
        # no password, or plain TCP, a session cannot connect at all.
        rogues = {
            "no credentials": client_config([endpoint], timeout_s=REFUSE_S),
            "wrong password": _raw_client(endpoint, creds, "f1", "f1", "guess"),
            "unknown user": _raw_client(endpoint, creds, "f1", "mallory", f1_pw),
            "a certificate, no password": _raw_client(endpoint, creds, "f1", None, None),
            "plain TCP": client_config([endpoint.replace("tls", "tcp")], timeout_s=REFUSE_S),
        }
        for what, conf in rogues.items():
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(conf).close()
                pytest.fail(f"a session with {what} connected")

        # f2's password with f1's certificate: it connects (both are valid), but matches no
        # subject, so the router registers none of its declarations.
        stolen = zenoh.open(_raw_client(endpoint, creds, "f1", "f2", f2_pw))
        try:
            # meas/f2 is f2's: with f2's user name alone, the router would register it.
            stolen.declare_subscriber(keys.meas("f2"), lambda s: None)
            with zenoh.open(client_config([endpoint], secure=creds, identity="f1")) as f1:
                pub_forged = f1.declare_publisher(keys.cmd("f2"), **CMD_QOS)
                pub_own = f1.declare_publisher(keys.cmd("f1"), **CMD_QOS)
                for _ in range(50):
                    pub_forged.put(b"forged by f1")
                # Sent after the forgeries on the same link: when it arrives, they would have.
                pub_own.put(b"f1 marker")
                assert _next(cmds, "f1's own command") == (keys.cmd("f1"), b"f1 marker")
                assert cmds.empty(), [cmds.get() for _ in range(cmds.qsize())]

                # f1 may subscribe to its own measurements, not to f2's.
                seen: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
                f1.declare_subscriber(keys.meas("f2"), _sink(seen))
                f1.declare_subscriber(keys.meas("f1"), _sink(seen))
                meas_f1 = world.declare_publisher(keys.meas("f1"), **MEAS_QOS)
                meas_f2 = world.declare_publisher(keys.meas("f2"), **MEAS_QOS)
                _matched(meas_f1)  # f1's later declaration has arrived, so its earlier one too
                meas_f2.put(b"for f2 only")
                meas_f1.put(b"for f1")
                assert _next(seen, "f1's measurement") == (keys.meas("f1"), b"for f1")
                assert seen.empty()
                # Neither f1's subscription to it nor the stolen session's, declared before
                # all this, was registered.
                assert not meas_f2.matching_status.matching

                # Only the operator reaches the live-fault queryable. f1's query ends (the
                # router answers it, or it times out) without the world ever seeing it.
                f1_done: queue.SimpleQueue[str] = queue.SimpleQueue()
                f1.get(
                    keys.control_fault,
                    zenoh.handlers.Callback(
                        lambda r: f1_done.put("reply"), lambda: f1_done.put("end")
                    ),
                    timeout=REFUSE_S,
                )
                assert f1_done.get(timeout=WAIT_S) == "end"
                assert queries.empty()
            with zenoh.open(client_config([endpoint], secure=creds, identity=OPERATOR)) as op:
                replies: queue.SimpleQueue[bytes] = queue.SimpleQueue()
                op.get(
                    keys.control_fault,
                    lambda r: replies.put(r.ok.payload.to_bytes() if r.ok else b"error"),
                    timeout=WAIT_S,
                )
                with queries.get(timeout=WAIT_S) as query:
                    assert str(query.key_expr) == keys.control_fault
                    query.reply(keys.control_fault, b"seen")
                assert replies.get(timeout=WAIT_S) == b"seen"
        finally:
            stolen.close()


# --- a whole secure run, with a forger inside -------------------------------------------


def _far_future_meas(robot: str) -> bytes:
    m = Measurement(k=10**12, robot=robot, pos=(0.0, 0.0), vel=(0.0, 0.0), theta=0.0, v=0.0)
    return encode(MeasMsg(run=RUN, seq=10**12, meas=m))


def test_a_secure_run_is_bit_identical_and_a_forger_with_f1s_credentials_changes_nothing(
    creds: Path, tmp_path: Path
) -> None:
    path = short_scenario(tmp_path, "paper-5.2-formation-case2-printed", 20.0)
    scen = load_scenario(path)
    keys = RunKeys(RUN)
    endpoint = reserve_endpoint("tls")
    out = tmp_path / "out"
    run = Child(
        platoon_argv(
            "run",
            "--allow-not-verified",
            str(path),
            "--out",
            str(out),
            "--run",
            RUN,
            "--listen",
            endpoint,
            "--secure",
            str(creds),
            "--no-plots",
            "-q",
        )
    )
    # What f1's identity tries beyond its rights: a command for f2 at every tick, a
    # far-future measurement that would silence f2's agent, a forged stop, forged gains.
    forged = {
        keys.cmd("f2"): [
            encode(
                CmdMsg(
                    run=RUN,
                    seq=k,
                    cmd=Command(k=k, robot="f2", a=1.0, omega=1.0, u=(1.0, 1.0), u_fb=(1.0, 1.0)),
                )
            )
            for k in range(scen.ticks)
        ],
        keys.meas("f2"): [_far_future_meas("f2")],
        keys.events: [
            encode(EventMsg(run=RUN, seq=0, k=1, kind="stop", robot=None, detail="forged"))
        ],
        keys.gains("f2"): [msgpack.packb(valid_gains(RUN, "f2"))],
        keys.state("f2"): [b"\x00"],
    }
    # What it may do: publish on its own command key. These are malformed, so the world
    # rejects each with an event: proof that the forger was connected during the run.
    control = [
        p
        for p, _ in malformed(
            valid_cmd(RUN, "f1", 5), 40, seed=5, keep=rejected_by(decode_cmd, run=RUN, robot="f1")
        )
    ]
    try:
        with zenoh.open(client_config([endpoint], secure=creds, identity="f1")) as forger:
            inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
            forger.declare_subscriber(keys.meas("f1"), _sink(inbox))
            forger.declare_subscriber(keys.events, _sink(inbox))
            _next(inbox, "the run's first measurement of f1")
            for key, payloads in forged.items():
                pub = forger.declare_publisher(key, **DATA_QOS)
                for payload in payloads:
                    pub.put(payload)
            own = forger.declare_publisher(keys.cmd("f1"), **DATA_QOS)
            for payload in control:
                own.put(payload)
            rejected = 0
            while rejected < len(control):
                key, payload = _next(inbox, f"{len(control)} rejected events")
                if key == keys.events:
                    ev = decode_event(payload, run=RUN)
                    rejected += ev.kind == "rejected"
                    # (Its own forged stop reaches its own subscriber: local delivery.)
                    real_stop = ev.kind == "stop" and ev.detail != "forged"
                    assert not real_stop, "the run stopped before the forger was done"
        # The operator may use the live-fault queryable (a clear changes nothing).
        op = client_config([endpoint], secure=creds, identity=OPERATOR)
        assert request_fault(op, RUN, "clear", None, None, None).startswith("cleared 0 ")
        assert run.wait(240) == 0, run.err[-5:]
    finally:
        run.kill()
    world = json.loads((out / "world.json").read_text())
    assert world["bus"]["rejected"] == {keys.cmd("f1"): len(control)}
    assert world["bus"]["received"][keys.cmd("f2")] == scen.ticks  # only f2's own replies
    assert world["bus"]["stale_commands"] == {}
    assert [e["kind"] for e in world["events"]].count("live_fault") == 1
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["exit_codes"].values()) == {0}
    assert summary["endpoint"] == endpoint
    assert summary["bus"]["agents"]["f2"] == {"commands": scen.ticks, "rejected": 0, "stale": 0}
    per_key = summary["bus"]["recorded"]["per_key"]
    # Nobody else saw the forgeries either: the recorder got f2's keys from their owners.
    assert per_key[keys.cmd("f2")] == per_key[keys.meas("f2")] == scen.ticks
    assert per_key[keys.state("f2")] == scen.ticks + 1
    assert per_key[keys.gains("f2")] == 1
    ref = run_in_process(scen)
    assert world["agents"]["f2"]["K"] == ref.controllers["f2"].design.K.tolist()
    assert Trajectory.load(out / "trajectory.npz").equal(ref.trajectory)
