"""Per-process identity over mutual TLS: a per-run certificate authority, one certificate per process.

In ``security.mode: tls`` the orchestrator makes a certificate authority for the run
(:meth:`Authority.create`: an EC P-256 key that never leaves the orchestrator's memory and
is dropped with it), and issues every process of the run a certificate of its own
(:meth:`Authority.issue`) whose common name names its role and index: ``orchestrator``,
``peer-<i>`` for user i, ``server-<i>`` for a scheme's server node i, ``observer`` for a
lab's own read-only observer (docs/wire.md). Every Zenoh session of the run then uses
``tls/`` endpoints with mutual authentication (``transport/link/tls``, ``enable_mtls``): a
link opens only between two holders of certificates from the run's authority, so an
expired certificate, or one from another authority, gets no link at all. Who may do what
on a link is Zenoh's access control (network.access), matched on the common names.

A process gets one file, its :class:`Identity` (JSON: the authority's certificate, its own
certificate and private key, the access-control policy its session enforces), written
0600 like the run's user/password file (network.auth) and read back the same way; only
the orchestrator's code holds the authority's key. Reading an identity needs no
cryptography: Zenoh takes the PEM text as it is (``*_base64`` options), so a peer does not
import the ``cryptography`` package, only the orchestrator does (to make the authority).

Names are not verified on connect (``verify_name_on_connect: false``): peers learn each
other's locators by gossip, as whatever addresses their hosts have, and a certificate
bound to an address would refuse a correct peer behind another interface. Identity is the
common name under the run's authority, and the access control enforces it on every
message; the certificates still carry the addresses a process was planned on (SAN).
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from haptic_coop.network.auth import CredentialsError, read_secret, write_secret

ORCHESTRATOR = "orchestrator"  # the run's control plane (and the router of the client topology)
OBSERVER = "observer"  # a lab's own read-only observer of a run (docs/examples/observe.py)
_NODE = re.compile(r"(peer|server)-(\d+)")
KIND = "haptic-identity"  # the file's "kind": what tells an identity file from a user/password one
# A certificate matters only within its run: no other run trusts that run's authority. It
# outlives any run it can serve (a lockstep run of an hour, paused, re-linked after a cut).
VALIDITY = datetime.timedelta(days=2)
_BACKDATE = datetime.timedelta(minutes=5)  # hosts whose clocks are a little apart


def node_name(index: int, *, server: bool = False) -> str:
    """The common name of node ``index``: ``peer-<i>`` (a user's site) or ``server-<i>`` (a scheme's server)."""
    return f"{'server' if server else 'peer'}-{index}"


def node_index(common_name: str) -> int | None:
    """The node index a common name stands for (None: the orchestrator, an observer)."""
    m = _NODE.fullmatch(common_name)
    return int(m.group(2)) if m else None


@dataclass(frozen=True)
class Identity:
    """One process's identity: its certificate and key (PEM), the run's authority, its session's policy.

    ``repr`` hides the private key."""

    common_name: str
    ca_certificate: str
    certificate: str
    private_key: str
    access_control: dict[str, Any] | None = None

    def __repr__(self) -> str:
        return f"Identity(common_name={self.common_name!r}, private_key=<hidden>)"

    def session_options(self) -> dict[str, Any]:
        """The Zenoh config entries (slash paths) of a session with this identity: mutual TLS from
        the run's authority, and the access-control policy (if it has one)."""
        ca, cert, key = (_b64(t) for t in (self.ca_certificate, self.certificate, self.private_key))
        out: dict[str, Any] = {
            "transport/link/tls": {
                "root_ca_certificate_base64": ca,
                "enable_mtls": True,
                "listen_certificate_base64": cert,
                "listen_private_key_base64": key,
                "connect_certificate_base64": cert,
                "connect_private_key_base64": key,
                "verify_name_on_connect": False,  # see the module's docstring
            }
        }
        if self.access_control is not None:
            out["access_control"] = self.access_control
        return out

    def to_text(self) -> str:
        return json.dumps(
            {
                "kind": KIND,
                "common_name": self.common_name,
                "ca_certificate": self.ca_certificate,
                "certificate": self.certificate,
                "private_key": self.private_key,
                "access_control": self.access_control,
            },
            indent=1,
        )


def _b64(pem: str) -> str:
    return base64.b64encode(pem.encode()).decode()


def is_identity_text(text: str) -> bool:
    """Whether a secret file's text is an identity (JSON) rather than a ``user:password`` line."""
    return text.lstrip().startswith("{")


def parse(text: str, where: str) -> Identity:
    """The identity in ``text`` (the content of file ``where``); CredentialsError (one line) if malformed."""
    try:
        d = json.loads(text)
        if d.get("kind") != KIND:
            raise ValueError
        ident = Identity(
            str(d["common_name"]),
            str(d["ca_certificate"]),
            str(d["certificate"]),
            str(d["private_key"]),
            d.get("access_control"),
        )
    except (ValueError, KeyError, TypeError, AttributeError):
        raise CredentialsError(f"{where}: not an identity file (expected the JSON an orchestrator writes)") from None
    for name in ("ca_certificate", "certificate", "private_key"):
        if "-----BEGIN " not in getattr(ident, name):
            raise CredentialsError(f"{where}: not an identity file ({name} is not PEM)")
    return ident


def write_file(identity: Identity, path: str | Path) -> Path:
    """Write ``identity`` to a new file ``path``, mode 0600 (network.auth.write_secret)."""
    return write_secret(path, identity.to_text())


def read_file(path: str | Path) -> Identity:
    """The identity in ``path`` (CredentialsError, one line: missing, open to others, malformed)."""
    return parse(read_secret(path), str(path))


def check_holder(path: str | Path, index: int) -> None:
    """CredentialsError if secret file ``path`` is an identity, but not node ``index``'s (a peer
    handed another process's file would otherwise be refused by every neighbour, silently)."""
    text = read_secret(path)
    if is_identity_text(text):
        name = parse(text, str(path)).common_name
        if node_index(name) != index:
            raise CredentialsError(f"{path}: the identity of {name}, not of node {index} (peer-{index}.json)")


class Authority:
    """A run's certificate authority: its key lives in this object only (never written anywhere)."""

    def __init__(self, key: Any, certificate: Any, run_id: str):
        self._key = key
        self._certificate = certificate
        self.run_id = run_id

    @classmethod
    def create(cls, *, run_id: str, now: datetime.datetime | None = None) -> Authority:
        """A fresh authority for run ``run_id`` (EC P-256, self-signed, may sign end certificates only)."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        now = now or datetime.datetime.now(datetime.timezone.utc)
        key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name(  # a run id has up to 64 characters: all an attribute may hold
            [
                x509.NameAttribute(NameOID.COMMON_NAME, "haptic run authority"),
                x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, run_id),
            ]
        )
        usage = dict.fromkeys(
            ("content_commitment", "key_encipherment", "data_encipherment", "key_agreement", "encipher_only"), False
        )
        cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE)
            .not_valid_after(now + VALIDITY)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, decipher_only=False, **usage),
                critical=True,
            )
            .sign(key, hashes.SHA256())
        )
        return cls(key, cert, run_id)

    @property
    def certificate_pem(self) -> str:
        from cryptography.hazmat.primitives import serialization

        return self._certificate.public_bytes(serialization.Encoding.PEM).decode()

    def issue(
        self,
        common_name: str,
        *,
        addresses: Sequence[str] = (),
        access_control: dict[str, Any] | None = None,
        now: datetime.datetime | None = None,
        valid_for: datetime.timedelta = VALIDITY,
    ) -> Identity:
        """An identity for ``common_name``: a fresh EC P-256 key and a certificate this authority signs,
        for TLS servers and clients alike (every Zenoh session both listens and dials). ``addresses``:
        the IP addresses or host names it was planned on (subject alternative names). ``now`` and
        ``valid_for``: tests make expired certificates with them."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        now = now or datetime.datetime.now(datetime.timezone.utc)
        key = ec.generate_private_key(ec.SECP256R1())
        names: list[x509.GeneralName] = [x509.DNSName("localhost")]
        for a in dict.fromkeys(addresses):
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(a)))
            except ValueError:
                names.append(x509.DNSName(a))
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(self._certificate.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE)
            .not_valid_after(now + valid_for)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .sign(self._key, hashes.SHA256())
        )
        pkcs8 = key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
        return Identity(
            common_name,
            self.certificate_pem,
            cert.public_bytes(serialization.Encoding.PEM).decode(),
            pkcs8.decode(),
            access_control,
        )
