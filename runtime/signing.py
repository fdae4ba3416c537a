"""Signed evidence (secure mode): a vehicle signs every map message it makes with the private key
of its own certificate, so that its evidence, relayed by another vehicle (a ``copy/<u>`` reply),
is checked against ``u``'s certificate, not trusted because one replier said so.

ECDSA over P-256 with SHA-256 (the key type ``runtime.pki`` issues), the signature ``r || s`` as
64 bytes appended to the message, whose header carries the signed flag
(``runtime.codec.with_signature``). A receiver's :class:`Keyring` holds each vehicle's public key
from ``usv-<u>.pem`` (the ``tls_cert`` path with ``{name}``), taken only after the certificate is
checked: issued by the swarm's CA, common name ``usv-<u>``, clientAuth, valid now. Needs the
``cryptography`` package (``pip install -e '.[secure]'``), as the keys themselves do.

What it costs is measured by ``bench/runtime_bench.py --secure`` (docs/security.md, "Costs").
"""

from __future__ import annotations

import datetime
from pathlib import Path

from runtime import codec
from runtime.swarm_config import NetConfig


def _crypto():
    try:
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec, utils
    except ImportError as exc:
        raise ValueError(
            f"secure mode needs the cryptography package: pip install -e '.[secure]' ({exc})"
        ) from None

    return hashes, serialization, ec, utils


class Signer:
    """Signs messages with one identity's private key (PEM, EC P-256)."""

    def __init__(self, key_pem: bytes) -> None:
        hashes, serialization, ec, self._utils = _crypto()
        self._key = serialization.load_pem_private_key(key_pem, password=None)
        if not isinstance(self._key, ec.EllipticCurvePrivateKey) or self._key.curve.name != "secp256r1":
            raise ValueError("a signing key must be EC P-256")
        self._alg = ec.ECDSA(hashes.SHA256())

    def sign(self, data: bytes) -> bytes:
        r, s = self._utils.decode_dss_signature(self._key.sign(data, self._alg))
        return r.to_bytes(32, "big") + s.to_bytes(32, "big")

    def __call__(self, message: bytes) -> bytes:
        """``message`` (a wire message) signed: flag set, signature appended."""
        return codec.with_signature(message, self.sign)


class Keyring:
    """The vehicles' public keys, each from a certificate the swarm's CA issued to ``usv-<u>``."""

    def __init__(self, ca_pem: bytes, certs: dict[int, bytes]) -> None:
        hashes, _, self._ec, self._utils = _crypto()
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        self._invalid = InvalidSignature
        ca = x509.load_pem_x509_certificate(ca_pem)
        now = datetime.datetime.now(datetime.UTC)
        self._alg = self._ec.ECDSA(hashes.SHA256())
        self.keys = {}
        for u, pem in certs.items():
            cert = x509.load_pem_x509_certificate(pem)
            try:
                cert.verify_directly_issued_by(ca)
            except (ValueError, TypeError, InvalidSignature) as exc:
                raise ValueError(f"usv-{u}'s certificate is not issued by the swarm's CA ({exc})") from None
            names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
            if names != [f"usv-{u}"]:
                raise ValueError(f"the certificate given for usv-{u} names {names}")
            if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
                raise ValueError(f"usv-{u}'s certificate is not valid now")
            try:
                usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
            except x509.ExtensionNotFound:
                usage = []
            if ExtendedKeyUsageOID.CLIENT_AUTH not in usage:
                raise ValueError(f"usv-{u}'s certificate is not a member's (no clientAuth)")
            self.keys[u] = cert.public_key()

    def verify(self, vehicle: int, data: bytes) -> bool:
        """``data`` is a message signed by ``vehicle`` (flag set, signature good)."""
        parts, key = codec.signature_of(data), self.keys.get(vehicle)
        if parts is None or key is None:
            return False
        covered, sig = parts
        der = self._utils.encode_dss_signature(
            int.from_bytes(sig[:32], "big"), int.from_bytes(sig[32:], "big")
        )
        try:
            key.verify(der, covered, self._alg)
        except (self._invalid, ValueError):
            return False
        return True


def _read(path: str, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise ValueError(f"secure mode: cannot read {what} {path} ({exc.strerror})") from None


def for_vehicle(net: NetConfig, me: int, n: int) -> tuple[Signer | None, Keyring | None]:
    """Vehicle ``me``'s signer and the swarm's keyring in secure mode (``net.tls_ca`` set), from
    the certificate paths of ``net``; (None, None) otherwise. Raises ValueError, one line, for a
    missing or unreadable file or a certificate that is not the CA's ``usv-<u>``."""
    if not net.tls_ca or not net.tls_cert or not net.tls_key:
        return None, None
    signer = Signer(_read(net.tls_key.format(name=f"usv-{me}"), "the signing key"))
    certs = {u: _read(net.tls_cert.format(name=f"usv-{u}"), f"usv-{u}'s certificate") for u in range(n)}
    return signer, Keyring(_read(net.tls_ca, "the CA certificate"), certs)
