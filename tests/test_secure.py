"""``vdamp secure init`` and ``vdamp router``: mutual TLS and access control by role, for real.

A real router (``vdamp router --zenoh-config DIR/router.json5``) on a free loopback port, real
``vdamp sim`` and ``vdamp estimator`` subprocesses with their roles' configs, and sessions of
this process with the other roles' (or no) certificates. Everything addresses 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID
from mcap.reader import make_reader

from tests.conftest import wait_until
from vdamp_dash import secure, wire
from vdamp_dash.live.zenoh_conf import free_tcp_port
from vdamp_dash.zenoh_conf import make_config

pytestmark = pytest.mark.slow

TIMEOUT = 60.0


def _vdamp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vdamp_dash.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


class Proc:
    """A ``vdamp`` subprocess with stderr in a temporary file."""

    def __init__(self, *args: str) -> None:
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vdamp_dash.cli", *args],
            stdout=subprocess.DEVNULL,
            stderr=self._log,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def stderr(self) -> str:
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def _open(conf: zenoh.Config) -> zenoh.Session:
    """Open a client session, retrying while the router is still starting."""
    deadline = time.monotonic() + TIMEOUT
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class Collect:
    """Every payload a session receives on ``key``, as JSON."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, object]] = []
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            value = json.loads(sample.payload.to_bytes())
        except ValueError:
            value = None
        with self.lock:
            self.items.append((str(sample.key_expr), value))

    def values(self, key: str) -> list[object]:
        with self.lock:
            return [v for k, v in self.items if k == key]


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory):
    """``vdamp secure init``, the router, ``vdamp sim`` as the device ``rig1`` and ``vdamp
    estimator``, and an observer's session that collects ``vdamp/**``."""
    folder = tmp_path_factory.mktemp("secure") / "certs"
    router = f"tls/127.0.0.1:{free_tcp_port()}"
    r = _vdamp("secure", "init", str(folder), "--router", router, "--hosts", "localhost")
    assert r.returncode == 0, r.stderr
    procs = [Proc("router", "--zenoh-config", str(folder / "router.json5"))]
    sessions: list[zenoh.Session] = []

    def session(role: str) -> zenoh.Session:
        s = _open(make_config(config_file=folder / f"{role}.json5"))
        sessions.append(s)
        return s

    try:
        observer = session("observer")  # the router is up once this opens
        samples = Collect(observer, wire.ALL)
        procs.append(
            Proc(
                "sim",
                "--device",
                "rig1",
                "--rate",
                "100",
                "--value",
                "3",
                "--zenoh-config",
                str(folder / "device.json5"),
            )
        )
        wait_until(lambda: samples.values(wire.sample_key("rig1")), TIMEOUT, what="samples")
        procs.append(
            Proc("estimator", "--zenoh-config", str(folder / "estimator.json5")),
        )
        yield {"folder": folder, "router": router, "session": session, "samples": samples}
    finally:
        for s in sessions:
            s.close()
        for p in reversed(procs):
            p.stop()


def _refs_seen(samples: Collect) -> set[float]:
    return {v["damping_ref"][0] for v in samples.values(wire.sample_key("rig1")) if v}


def test_init_writes_ca_certificates_keys_and_configs(setup):
    folder: Path = setup["folder"]
    ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in secure.ROLES:
        cert = x509.load_pem_x509_certificate((folder / f"{role}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        assert stat.S_IMODE((folder / f"{role}.key").stat().st_mode) == 0o600
        conf = make_config(config_file=folder / f"{role}.json5")
        assert json.loads(conf.get_json("mode")) == ("router" if role == "router" else "client")
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] and Path(tls["root_ca_certificate"]) == folder / "ca.pem"
    assert stat.S_IMODE((folder / "ca.key").stat().st_mode) == 0o600
    router = x509.load_pem_x509_certificate((folder / "router.pem").read_bytes())
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["localhost"]


def test_init_refuses_a_folder_with_certificates_and_bad_flags(setup, tmp_path):
    r = _vdamp("secure", "init", str(setup["folder"]))
    assert r.returncode == 2 and "already holds ca.pem" in r.stderr, r.stderr
    r = _vdamp("secure", "init", str(tmp_path / "a"), "--router", "tcp/127.0.0.1:7447")
    assert r.returncode == 2 and "must be a tls/HOST:PORT endpoint" in r.stderr, r.stderr
    r = _vdamp("secure", "init", str(tmp_path / "b"), "--router", "tls/0.0.0.0:7447")
    assert r.returncode == 2 and "needs the router's own address" in r.stderr, r.stderr
    r = _vdamp("secure", "init", str(tmp_path / "c"), "--hosts", "bad host")
    assert r.returncode == 2 and "--hosts 'bad host': not an IP address" in r.stderr, r.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "c").exists()


def test_a_session_without_a_certificate_cannot_connect_and_receives_nothing(setup):
    folder, router = setup["folder"], setup["router"]
    # a client with the authority but no certificate of its own: the router refuses the link
    conf = make_config(config_file=folder / "observer.json5")
    conf.insert_json5("transport/link/tls/connect_certificate", "null")
    conf.insert_json5("transport/link/tls/connect_private_key", "null")
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(conf)
    # plain TCP to the router's port
    plain = make_config(mode="client", connect=[router.replace("tls/", "tcp/")], multicast=False)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(plain)
    # a peer without a certificate keeps trying in the background and gets nothing, while the
    # observer gets samples all along
    conf = make_config(config_file=folder / "observer.json5", mode="peer")
    conf.insert_json5("transport/link/tls/connect_certificate", "null")
    conf.insert_json5("transport/link/tls/connect_private_key", "null")
    conf.insert_json5("listen/endpoints", "[]")
    with zenoh.open(conf) as stranger:
        got = Collect(stranger, wire.ALL)
        samples = setup["samples"]
        before = len(samples.values(wire.sample_key("rig1")))
        wait_until(
            lambda: len(samples.values(wire.sample_key("rig1"))) >= before + 100,
            TIMEOUT,
            what="100 more samples at the observer",
        )
        assert got.items == []
        assert list(stranger.info.routers_zid()) == [] and list(stranger.info.peers_zid()) == []


def test_only_the_dashboards_reference_is_obeyed(setup):
    samples: Collect = setup["samples"]
    observer = setup["session"]("observer")
    dashboard = setup["session"]("dashboard")
    device_key = wire.reference_key("rig1")
    wait_until(lambda: 3.0 in _refs_seen(samples), TIMEOUT, what="the sim's own reference")
    refused = json.dumps({"v": 1, "profile": "constant", "value": 7.25})
    for _ in range(5):
        observer.put(device_key, refused, encoding=wire.ENCODING)
    time.sleep(0.5)  # the observer's puts go first (not a timing assertion)
    obeyed = json.dumps({"v": 1, "profile": "constant", "value": 4.5})
    wait_until(
        lambda: (
            dashboard.put(device_key, obeyed, encoding=wire.ENCODING) or 4.5 in _refs_seen(samples)
        ),
        TIMEOUT,
        interval=0.5,
        what="the device to follow the dashboard's reference",
    )
    assert 7.25 not in _refs_seen(samples)


def test_the_services_work_through_the_router_with_their_roles(setup, tmp_path):
    """The estimator's estimates and status and the sim's status reach a subscriber of
    ``vdamp/**``, and ``vdamp record`` records them."""
    seen: Collect = setup["samples"]
    for key in (wire.estimate_key("rig1"), wire.status_key("rig1")):
        wait_until(lambda key=key: seen.values(key), TIMEOUT, what=key)
    services = {v["service"] for v in seen.values(wire.status_key("rig1")) if v}
    wait_until(
        lambda: (
            {"sim", "estimator"}
            <= {v["service"] for v in seen.values(wire.status_key("rig1")) if v}
        ),
        TIMEOUT,
        what=f"the status of the sim and the estimator (so far {services})",
    )
    out = tmp_path / "r.mcap"
    r = _vdamp(
        "record",
        "-o",
        str(out),
        "--duration",
        "3",
        "--state-timeout",
        "10",
        "--zenoh-config",
        str(setup["folder"] / "recorder.json5"),
    )
    assert r.returncode == 0, r.stderr
    assert "vdamp: zenoh client: listens on nothing; connects to " + setup["router"] in r.stderr
    with out.open("rb") as f:
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert {wire.sample_key("rig1"), wire.estimate_key("rig1"), wire.status_key("rig1")} <= topics


def test_an_observer_cannot_publish_samples(setup):
    dashboard_samples = Collect(setup["session"]("dashboard"), wire.sample_key("fake"))
    observer = setup["session"]("observer")
    samples: Collect = setup["samples"]
    before = len(samples.values(wire.sample_key("rig1")))
    fake = wire.Sample(seq=0, stamp_ns=1, position=[0.0], velocity=[1.0], torque=[2.0]).to_json()
    while len(samples.values(wire.sample_key("rig1"))) < before + 100:
        observer.put(wire.sample_key("fake"), fake, encoding=wire.ENCODING)
        time.sleep(0.02)
    assert dashboard_samples.items == []


def test_docs_security_has_the_permissions_of_the_code():
    text = (Path(__file__).parents[1] / "docs" / "security.md").read_text()
    assert secure.permissions_table() in text
    router = secure.role_config("router", secure.DEFAULT_ROUTER)
    policies = {p["id"]: set(p["rules"]) for p in router["access_control"]["policies"]}
    assert set(policies) == set(secure.CLIENT_ROLES)


def test_the_recorder_may_ask_the_estimators_state_and_the_observer_may_not(setup):
    """Queries on ``vdamp/D/estimator/state``: answered by a session of the estimator's role
    (a stand-in for ``vdamp estimator``, whose answer missed a 10 s timeout once it had run a
    while on this loaded machine, through a plain TCP router too), asked by the recorder's,
    refused to the observer's."""
    key = "vdamp/qry1/estimator/state"
    estimator = setup["session"]("estimator")
    asked: list[str] = []

    def answer(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(key, b'{"state":1}')
        query.drop()

    queryable = estimator.declare_queryable(key, answer)
    observer = setup["session"]("observer")
    recorder = setup["session"]("recorder")

    def replies(session: zenoh.Session) -> list[str]:
        return [str(r.ok.key_expr) for r in session.get(key, timeout=10) if r.ok is not None]

    wait_until(lambda: replies(recorder) == [key], TIMEOUT, what="the answer to the recorder")
    n = len(asked)
    assert replies(observer) == []
    assert replies(recorder) == [key]  # the observer's query, if it had passed, came first
    assert len(asked) == n + 1
    queryable.undeclare()


#: what a session may put (by the key's kind) as each role of the commands that publish
#: recorded or simulated data: the router drops the rest
ROLE_PUTS = {
    "replay": {"sample", "estimate", "status", "reestimate"},
    "replay-control": {
        "sample", "estimate", "status", "reestimate",
        "reference", "config", "excitation", "controller",
    },
    "demo": {"sample", "estimate", "status", "reference", "config", "excitation", "controller"},
}  # fmt: skip
PUT_KINDS = ("sample", "estimate", "reestimate", "reference", "config", "excitation", "controller")


@pytest.mark.parametrize("role", sorted(ROLE_PUTS))
def test_what_the_replay_and_demo_roles_may_publish(setup, role):
    """Each key in turn, then a status as the round's last: once the round's status arrives,
    every put of the round that the router let through has arrived (one link, in order)."""
    device = {"replay": "aclr", "replay-control": "aclrc", "demo": "acld"}[role]
    seen = Collect(setup["session"]("dashboard"), f"{wire.PREFIX}/{device}/**")
    s = setup["session"](role)
    end = wire.key_pattern("status", device)

    def round_(n: int) -> bool:
        for kind in PUT_KINDS:
            s.put(wire.key_pattern(kind, device), b'{"v":1}', encoding=wire.ENCODING)
        s.put(end, json.dumps({"round": n}), encoding=wire.ENCODING)
        return bool(seen.values(end))

    n = iter(range(10**6))
    wait_until(lambda: round_(next(n)), TIMEOUT, interval=0.2, what=f"the {role}'s status")
    with seen.lock:
        kinds = {k.removeprefix(f"{wire.PREFIX}/{device}/") for k, _ in seen.items}
    suffix = {kind: wire.key_pattern(kind, device).split("/", 2)[2] for kind in PUT_KINDS}
    assert kinds == {suffix.get(kind, kind) for kind in ROLE_PUTS[role]}


def test_the_dashboard_and_the_demo_may_ask_the_state_and_the_replays_may_not(setup):
    """The dashboard's Record button and the demo's ask the estimators' state as the recorder
    does; the demo answers it as the estimator does; the replays do neither."""
    recorder = setup["session"]("recorder")

    def replies(session: zenoh.Session, key: str) -> list[str]:
        return [str(r.ok.key_expr) for r in session.get(key, timeout=10) if r.ok is not None]

    queryables = []
    for role, device in (("demo", "qdemo"), ("replay", "qrp"), ("replay-control", "qrpc")):
        key = wire.state_key(device)
        queryables.append(
            setup["session"](role).declare_queryable(
                key, lambda q, key=key: (q.reply(key, b"{}"), q.drop())
            )
        )
    wait_until(
        lambda: replies(recorder, wire.state_key("qdemo")), TIMEOUT, what="the demo's answer"
    )
    assert replies(recorder, wire.state_key("qrp")) == []
    assert replies(recorder, wire.state_key("qrpc")) == []
    key = wire.state_key("qdemo")
    for role, answered in (("dashboard", True), ("demo", True), ("replay", False)):
        got = replies(setup["session"](role), key)
        assert got == ([key] if answered else []), role
    for q in queryables:
        q.undeclare()


@pytest.mark.parametrize(("role", "references"), [("replay", False), ("replay-control", True)])
def test_vdamp_replay_with_control_publishes_references_only_as_replay_control(
    setup, tmp_path, role, references
):
    from tests.test_record_fixtures import session_messages, write_session

    path = tmp_path / "with-refs.mcap"
    s = session_messages(duration=0.5, joints=1, seed=1, record_from=0.2)
    write_session(path, s)  # (its references come first, then samples and estimates)
    n_samples = sum(t == wire.sample_key("rig1") for t, _, _ in s.messages)
    device = {"replay": "rp1", "replay-control": "rpc1"}[role]
    seen = Collect(setup["session"]("observer"), f"{wire.PREFIX}/{device}/**")
    r = _vdamp(
        "replay", str(path), "--speed", "0", "--no-progress", "--with-control",
        "--remap", f"rig1={device}", "--zenoh-config", str(setup["folder"] / f"{role}.json5"),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    wait_until(
        lambda: len(seen.values(wire.sample_key(device))) == n_samples,
        TIMEOUT,
        what=f"the {n_samples} replayed samples",
    )
    assert bool(seen.values(wire.reference_key(device))) == references


def test_vdamp_demo_works_through_the_router_as_demo(setup):
    """``vdamp demo --zenoh-config DIR/demo.json5``: its samples and estimates reach an
    observer, it answers the recorder's state query, and it follows the dashboard's reference."""
    seen = Collect(setup["session"]("observer"), f"{wire.PREFIX}/dm1/**")
    demo = Proc(
        "demo", "--device", "dm1", "--rate", "100", "--reference", "constant",
        "--port", str(free_tcp_port()), "--zenoh-config", str(setup["folder"] / "demo.json5"),
    )  # fmt: skip
    try:
        for key in (wire.sample_key("dm1"), wire.estimate_key("dm1")):
            wait_until(lambda key=key: seen.values(key), TIMEOUT, what=f"{key} ({demo.stderr()})")
        recorder = setup["session"]("recorder")
        key = wire.state_key("dm1")
        got = [str(r.ok.key_expr) for r in recorder.get(key, timeout=10) if r.ok is not None]
        assert got == [key]
        dashboard = setup["session"]("dashboard")
        ref = json.dumps({"v": 1, "profile": "constant", "value": 6.5})

        def follows() -> bool:
            dashboard.put(wire.reference_key("dm1"), ref, encoding=wire.ENCODING)
            return any(
                v and v["damping_ref"][0] == 6.5 for v in seen.values(wire.sample_key("dm1"))
            )

        wait_until(follows, TIMEOUT, interval=0.5, what="the demo to follow the reference")
    finally:
        demo.stop()
