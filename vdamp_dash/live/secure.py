"""``vdamp secure init DIR``: a certificate authority, a certificate per role, a config per role.

The router (``vdamp router --zenoh-config DIR/router.json5``) accepts only TLS links whose
other end shows a certificate of this authority (mutual TLS), and lets each through only what
its role may do (zenoh's ``access_control``, the subject being the certificate's common name,
which is the role's name). Every other role is a zenoh client that connects to the router only:
in a peer-to-peer mesh no router sits between two processes, so nothing could be enforced.

=============  ===============================================  ====================================
role           publishes                                        receives
=============  ===============================================  ====================================
``device``     samples, status                                  references, excitation, controller mode
``estimator``  estimates, status; answers state queries         samples, estimator configs
``dashboard``  references, configs, excitation, controller mode  everything
``recorder``   status; asks the estimators' state               everything
``observer``   nothing                                          everything
``replay``     samples, estimates, status, re-estimates          nothing
``replay-      what ``replay`` publishes and what ``dashboard``  nothing
control``      publishes (``vdamp replay --with-control``)
``demo``       what ``device``, ``estimator`` and ``dashboard``  everything
               do together (``vdamp demo``)
=============  ===============================================  ====================================

The dashboard asks the estimators' state too: its Record button records as ``vdamp record``
does. ``vdamp replay`` without ``--with-control`` runs as ``replay``, which may not publish a
reference, config, excitation or controller mode, whatever the file holds.

The rules are written from the router's side (``flows``): what a role sends is *ingress*
(``put``, ``declare_subscriber``, ``declare_queryable``, ``query``, ``reply``), what it is sent is
*egress*. A publisher also needs the subscribers' declarations (egress ``declare_subscriber``,
on ``vdamp/**``: zenoh's publishers send only where a subscriber is, and an ACL key expression
allows a declaration only if it includes the declared one, so ``vdamp/*/status`` would hide the
recorder's ``vdamp/**`` from a device, which then never sent it its status).

See ``docs/security.md`` for the set-up on several machines.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from vdamp_dash import wire
from vdamp_dash.errors import CliError

HELP = "write a certificate authority, certificates and Zenoh configs for a router set-up"

#: the router endpoint every role connects to when ``--router`` is not given
DEFAULT_ROUTER = "tls/127.0.0.1:7447"
#: the roles besides the router, in the order of the table above
CLIENT_ROLES = (
    "device", "estimator", "dashboard", "recorder", "observer", "replay", "replay-control", "demo"
)  # fmt: skip
ROLES = ("router", *CLIENT_ROLES)
#: validity of the certificate authority and of the certificates (days)
CA_DAYS = 3650
CERT_DAYS = 825
#: the files of the authority
CA_CERT = "ca.pem"
CA_KEY = "ca.key"


@dataclass(frozen=True)
class Permissions:
    """What a role may do, as key expressions."""

    publishes: tuple[str, ...] = ()
    receives: tuple[str, ...] = ()
    answers: tuple[str, ...] = ()  # queryables it declares
    asks: tuple[str, ...] = ()  # queries it sends


def permissions() -> dict[str, Permissions]:
    """The permissions of each client role (the table of the module docstring)."""
    excitation = wire.key_pattern("excitation")
    controller = wire.key_pattern("controller")
    state = wire.key_pattern("state")
    reestimate = wire.key_pattern("reestimate")
    out = {
        "device": Permissions(
            publishes=(wire.ALL_SAMPLES, wire.ALL_STATUS),
            receives=(wire.ALL_REFERENCES, excitation, controller),
        ),
        "estimator": Permissions(
            publishes=(wire.ALL_ESTIMATES, wire.ALL_STATUS),
            receives=(wire.ALL_SAMPLES, wire.ALL_CONFIGS),
            answers=(state,),
        ),
        "dashboard": Permissions(
            publishes=(wire.ALL_REFERENCES, wire.ALL_CONFIGS, excitation, controller),
            receives=(wire.ALL,),
            asks=(state,),  # (its Record button)
        ),
        "recorder": Permissions(publishes=(wire.ALL_STATUS,), receives=(wire.ALL,), asks=(state,)),
        "observer": Permissions(receives=(wire.ALL,)),
    }
    replay = Permissions(
        publishes=(wire.ALL_SAMPLES, wire.ALL_ESTIMATES, wire.ALL_STATUS, reestimate)
    )
    out["replay"] = replay
    out["replay-control"] = _union(replay, Permissions(publishes=out["dashboard"].publishes))
    out["demo"] = _union(out["device"], out["estimator"], out["dashboard"])
    return out


def _union(*perms: Permissions) -> Permissions:
    """What any of ``perms`` may do (each key expression once, in order)."""

    def keys(field: str) -> tuple[str, ...]:
        out = tuple(dict.fromkeys(k for p in perms for k in getattr(p, field)))
        return (wire.ALL,) if wire.ALL in out else out  # (vdamp/** includes the others)

    return Permissions(keys("publishes"), keys("receives"), keys("answers"), keys("asks"))


def permissions_table() -> str:
    """The permissions as the Markdown table of ``docs/security.md`` (a test compares them)."""

    def cell(keys: tuple[str, ...]) -> str:
        return ", ".join(f"`{k}`" for k in keys) or "nothing"

    lines = [
        "| role | publishes | receives | answers queries on | queries |",
        "|------|-----------|----------|--------------------|---------|",
    ]
    for role, perm in permissions().items():
        lines.append(
            f"| `{role}` | {cell(perm.publishes)} | {cell(perm.receives)} | "
            f"{cell(perm.answers)} | {cell(perm.asks)} |"
        )
    return "\n".join(lines)


def _rules(role: str, perm: Permissions) -> list[dict[str, object]]:
    """zenoh ACL rules of one role, from the router's side."""
    wanted: list[tuple[str, str, tuple[str, ...]]] = [
        ("ingress", "put", perm.publishes),
        # every subscriber's declaration (``vdamp/**`` too, which no narrower key expression
        # includes): without it the publisher sees no subscriber and sends nothing
        ("egress", "declare_subscriber", (wire.ALL,) if perm.publishes else ()),
        ("ingress", "declare_subscriber", perm.receives),
        ("egress", "put", perm.receives),
        ("ingress", "declare_queryable", perm.answers),
        ("egress", "query", perm.answers),
        ("ingress", "reply", perm.answers),
        ("ingress", "query", perm.asks),
        ("egress", "reply", perm.asks),
        ("egress", "declare_queryable", perm.asks),
    ]
    return [
        {
            "id": f"{role}-{flow}-{message}",
            "permission": "allow",
            "flows": [flow],
            "messages": [message],
            "key_exprs": list(keys),
        }
        for flow, message, keys in wanted
        if keys
    ]


def access_control() -> dict[str, object]:
    """The router's ``access_control`` section: deny all but each role's permissions."""
    rules: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []
    for role, perm in permissions().items():
        mine = _rules(role, perm)
        rules += mine
        policies.append({"id": role, "rules": [r["id"] for r in mine], "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": role, "cert_common_names": [role]} for role in CLIENT_ROLES],
        "policies": policies,
    }


def _tls(role: str) -> dict[str, object]:
    side = "listen" if role == "router" else "connect"
    return {
        "root_ca_certificate": CA_CERT,
        f"{side}_certificate": f"{role}.pem",
        f"{side}_private_key": f"{role}.key",
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


def role_config(role: str, router: str) -> dict[str, object]:
    """The zenoh configuration of ``role`` (certificate paths relative to its file)."""
    if role not in ROLES:
        raise ValueError(f"role {role!r}: must be one of {', '.join(ROLES)}")
    conf: dict[str, object] = {
        "mode": "router" if role == "router" else "client",
        "listen": {"endpoints": [router] if role == "router" else []},
        "connect": {"endpoints": [] if role == "router" else [router]},
        # nothing found by scouting: the router is the only way in
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": _tls(role)}},
    }
    if role == "router":
        conf["access_control"] = access_control()
    return conf


# --------------------------------------------------------------------------------------------
# Certificates
# --------------------------------------------------------------------------------------------


def _host_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host.strip("[]")))
    except ValueError:
        return x509.DNSName(host)


def check_host(host: str) -> str:
    """``host`` if it is an IP address or a DNS name, else :class:`CliError`."""
    try:
        ipaddress.ip_address(host.strip("[]"))
        return host.strip("[]")
    except ValueError:
        pass
    labels = host.rstrip(".").split(".")
    if not host or len(host) > 253 or not all(_label_ok(label) for label in labels):
        raise CliError(
            f"--hosts {host!r}: not an IP address or a DNS name (letters, digits, '-' and '.', "
            "labels of at most 63 characters)"
        )
    return host


def _label_ok(label: str) -> bool:
    return 0 < len(label) <= 63 and label.replace("-", "").isalnum() and label.isascii()


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "vdamp"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def make_ca(now: dt.datetime) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A self-signed certificate authority (ECDSA P-256) that signs certificates only."""
    key = _key()
    name = _name("vdamp certificate authority")
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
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
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def make_cert(
    role: str,
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    now: dt.datetime,
    hosts: Sequence[str] = (),
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A certificate for ``role`` (common name: the role), signed by ``ca``.

    The router's is a server certificate for ``hosts`` (subjectAltName, which the others check
    against the address they connect to); the others are client certificates.
    """
    key = _key()
    usage = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if role == "router":
        usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(role))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=CERT_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    names = [_host_name(h) for h in dict.fromkeys(hosts)] if role == "router" else []
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return builder.sign(ca_key, hashes.SHA256()), key


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``path`` new with permissions ``mode`` (no moment with wider ones)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        os.fchmod(fd, mode)  # whatever the umask
        os.write(fd, data)
    finally:
        os.close(fd)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _pem_cert(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def router_host(router: str) -> str:
    """The host of a ``tls/HOST:PORT`` router endpoint, else :class:`CliError`."""
    from vdamp_dash.live.zenoh_conf import check_endpoint

    check_endpoint(router, "--router")
    proto, _, addr = router.partition("/")
    addr = addr.split("?")[0].split("#")[0]
    host, _, port = addr.rpartition(":")
    if proto != "tls":
        raise CliError(f"--router {router!r}: must be a tls/HOST:PORT endpoint")
    host = host.strip("[]")
    if host in ("0.0.0.0", "::") or int(port) == 0:
        raise CliError(
            f"--router {router!r}: the others connect to it, so it needs the router's own "
            "address and a fixed port, e.g. tls/192.168.1.10:7447"
        )
    return host


def init(folder: str | os.PathLike[str], router: str = DEFAULT_ROUTER, hosts: Sequence[str] = ()):
    """Write the authority, the certificates and keys and the configs of every role.

    Files: ``ca.pem``, ``ca.key``, and per role ``ROLE.pem``, ``ROLE.key``, ``ROLE.json5``. Keys
    are readable by their owner only (0600), the folder too (0700) when it is made here.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    CliError
        A bad ``router`` or host, a folder that already holds an authority, or one that cannot
        be written.
    """
    host = router_host(router)
    names = [host, *(check_host(h) for h in hosts)]
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise CliError(f"{out}: is a file, not a folder")
    taken = [n for n in (CA_CERT, CA_KEY) if (out / n).exists()]
    taken += [
        f"{r}{ext}"
        for r in ROLES
        for ext in (".pem", ".key", ".json5")
        if (out / f"{r}{ext}").exists()
    ]
    if taken:
        raise CliError(
            f"{out}: already holds {', '.join(taken[:3])}{' ...' if len(taken) > 3 else ''}; "
            "give an empty or new folder (vdamp does not overwrite certificates or keys)"
        )
    try:
        out.mkdir(parents=True, exist_ok=True, mode=0o700)
        now = dt.datetime.now(dt.UTC)
        ca, ca_key = make_ca(now)
        written = [out / CA_CERT, out / CA_KEY]
        _write(written[0], _pem_cert(ca), 0o644)
        _write(written[1], _pem_key(ca_key), 0o600)
        for role in ROLES:
            cert, key = make_cert(role, ca, ca_key, now, hosts=names)
            conf = role_config(role, router)
            text = (
                f"// vdamp secure init: the zenoh configuration of the {role} role.\n"
                f"// Certificate paths are relative to this file's folder (vdamp reads them so).\n"
                + json.dumps(conf, indent=2)
                + "\n"
            )
            for name, data, mode in (
                (f"{role}.pem", _pem_cert(cert), 0o644),
                (f"{role}.key", _pem_key(key), 0o600),
                (f"{role}.json5", text.encode(), 0o644),
            ):
                _write(out / name, data, mode)
                written.append(out / name)
    except OSError as exc:
        raise CliError(f"{exc.filename or out}: {exc.strerror}") from None
    return written


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="secure_command", metavar="ACTION", required=True)
    p = sub.add_parser(
        "init",
        help="write DIR/ca.pem, a certificate, key and zenoh config per role",
        description="Write a certificate authority (DIR/ca.pem, DIR/ca.key) and, for each role "
        f"({', '.join(ROLES)}), DIR/ROLE.pem, DIR/ROLE.key and DIR/ROLE.json5. Keys are "
        "readable by their owner only. Run the router with `vdamp router --zenoh-config "
        "DIR/router.json5` and every other command with `--zenoh-config DIR/ROLE.json5` "
        "(docs/security.md).",
    )
    p.add_argument("dir", metavar="DIR", help="the folder to write (new, or empty of these files)")
    p.add_argument(
        "--router",
        metavar="EP",
        default=DEFAULT_ROUTER,
        help=f"the endpoint the router listens on and every role connects to "
        f"(default {DEFAULT_ROUTER})",
    )
    p.add_argument(
        "--hosts",
        metavar="H,...",
        default="",
        help="more DNS names or IP addresses of the router for its certificate (the host of "
        "--router is always in it)",
    )


def run(args: argparse.Namespace) -> int:
    hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
    written = init(args.dir, router=args.router, hosts=hosts)
    print(f"wrote {len(written)} files to {args.dir}:")
    for role in ROLES:
        print(f"  {role:<14} {role}.json5  {role}.pem  {role}.key")
    print(
        f"  {'authority':<14} {CA_CERT} (every machine)  {CA_KEY} (keep it here; it signs "
        "certificates)"
    )
    print(f"the router: vdamp router --zenoh-config {os.path.join(args.dir, 'router.json5')}")
    return 0
