"""Test PKI and the secure swarm's Zenoh settings: TLS with client certificates (mTLS) and
access-control rules with one role per identity. Vehicle ``i``'s agent (``usv-<i>``) writes its
commands, maps, query replies, status and liveliness token; its MAVLink bridge (``bridge-<i>``)
writes boat ``i``'s pose and bridge status (which may end the mission,
``runtime.codec.mission_end``); its sensor source (``sonar-<i>``: a real sonar's process or the
simulated one) writes boat ``i``'s scans; the world writes every pose and scan (simulation) and the
mission status; the ground station only reads. Nobody writes under another vehicle's keys.

``make_keys`` writes a CA and one certificate per identity (``router``, ``world``, ``station``,
``usv-<i>``, ``bridge-<i>``), EC P-256, 30 days, with the identity as the certificate's common name (what the
router's access control matches). Only the router's certificate may serve: it alone carries the
hosts as subject alternative names and the serverAuth extended key usage; every other one is
clientAuth only and names no host, so a member's certificate, stolen with its boat, cannot pass
for the router (the members' TLS refuses it on both counts). Keys are written to the folder
given and never committed.
"""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path

ROLES = ("usv", "bridge", "sonar")
"""The identities of each boat ``i``: ``usv-<i>`` (its agent), ``bridge-<i>`` (its autopilot's
bridge), ``sonar-<i>`` (its sensor source)."""


def identities(vehicles: int) -> list[str]:
    """Every identity ``make_keys`` issues a certificate to, the CA aside."""
    return ["router", "world", "station", *(f"{r}-{i}" for r in ROLES for i in range(vehicles))]


def tls_paths(folder: Path) -> dict[str, str]:
    """``NetConfig``'s secure-mode paths for the keys ``make_keys`` wrote to ``folder``
    (``{name}`` is each process's identity)."""
    return {
        "tls_ca": str(folder / "ca.pem"),
        "tls_cert": str(folder / "{name}.pem"),
        "tls_key": str(folder / "{name}.key"),
    }


def make_keys(
    out: Path, vehicles: int, hosts: tuple[str, ...] = ("localhost", "127.0.0.1"), days: int = 30
) -> list[str]:
    """Write ca.pem/ca.key and <name>.pem/<name>.key for router, world, station, usv-0..N-1 and
    bridge-0..N-1 and sonar-0..N-1."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)

    def save(key, cert, name: str) -> None:
        path = out / f"{name}.key"
        path.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            )
        )
        path.chmod(0o600)
        (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "usv-swarm test CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    save(ca_key, ca, "ca")
    sans: list = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    names = identities(vehicles)
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        server = name == "router"
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        )
        if server:
            cert = cert.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        save(key, cert.sign(ca_key, hashes.SHA256()), name)
    return ["ca", *names]


def access_control(mission: str, vehicles: int, revoked: tuple[str, ...] | list[str] = ()) -> dict:
    """The router's ACL (Zenoh 1.x format): deny by default; everyone may read the mission;
        agent ``i`` may write only its commands, maps, query replies, status and liveliness token
        under ``usv/<m>/<i>/``, bridge ``i`` only boat ``i``'s pose and bridge status, sonar ``i`` only
    boat ``i``'s scans; the world
        writes poses, scans and the mission status; the ground station (``station``) may subscribe
        and query and do nothing else. A ``revoked`` identity has no policy: under the
        default deny it may neither write nor read (revocation of a captured boat's certificate)."""
    m = f"usv/{mission}"
    read = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
    # what the router passes on to a member: data, replies, and the declarations that let a
    # publisher or a querier know someone is listening
    everything = [*read, "put", "delete", "reply", "declare_queryable", "liveliness_token"]
    rules = [
        {
            "id": "read",
            "messages": read,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{m}/**"],
        },
        {
            "id": "receive",
            "messages": everything,
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{m}/**"],
        },
        {
            "id": "world-writes",
            "messages": ["put", "delete", "liveliness_token"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{m}/*/pose", f"{m}/*/scan", f"{m}/world/status", f"{m}/alive/world"],
        },
    ]
    subjects = [
        {"id": "world", "cert_common_names": ["world"]},
        {"id": "station", "cert_common_names": ["station"]},
    ]
    policies = [
        {"rules": ["read", "receive", "world-writes"], "subjects": ["world"]},
        {"rules": ["read", "receive"], "subjects": ["station"]},
    ]
    for i in range(vehicles):
        v = f"{m}/{i}"
        own = [
            f"{v}/cmd",
            f"{v}/map",
            f"{v}/map/delta",
            f"{v}/map/latest",
            f"{v}/copy/*",
            f"{v}/status",
            f"{m}/alive/{i}",
        ]
        rules += [
            {
                "id": f"usv-{i}-writes",
                "messages": ["put", "delete", "declare_queryable", "reply", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": own,
            },
            {
                "id": f"bridge-{i}-writes",
                "messages": ["put", "delete"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{v}/pose", f"{v}/bridge"],
            },
            {
                "id": f"sonar-{i}-writes",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{v}/scan"],
            },
        ]
        for role in ROLES:
            subjects.append({"id": f"{role}-{i}", "cert_common_names": [f"{role}-{i}"]})
            policies.append({"rules": ["read", "receive", f"{role}-{i}-writes"], "subjects": [f"{role}-{i}"]})
    policies = [p for p in policies if not set(p["subjects"]) & set(revoked)]
    subjects = [s for s in subjects if s["id"] not in revoked]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
