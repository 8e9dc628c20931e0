"""The public-key set-up of a flight: a CA and one TLS certificate per node (issue #9).

Zenoh's TLS links (rustls) check both ends against the flight's CA (mutual TLS); the
router's access control then confines each link to the keys of the node whose
certificate it presented, by the certificate's common name (``docs/security.md``).

ECDSA P-256 keys: rustls and every TLS stack accept them, and a key is made in a
millisecond.  Names: ``uav.<uav id>``, ``cloud.<uav id>``, ``relay``, ``operator`` (the
common names the ACL of :mod:`common.acl` names), and ``router``, the certificate the
router listens with, whose subject-alternative names are the addresses clients dial
(``localhost``, ``127.0.0.1`` and every ``--host``).  The CA's private key is written
beside the certificates for issuing more later; no node reads it, and
``cloudwing keys --for ROLE`` leaves it out.

``cryptography`` is imported only where certificates are made or read: a node only
hands Zenoh the paths (:class:`TlsFiles`), and a flying process loads no OpenSSL.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from cloudwing.common.errors import ConfigError

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

TLS_DIR = "tls"
CA_CERT, CA_KEY = "ca.pem", "ca-key.pem"
# node role -> the certificate it presents; the relay listens as the router when it is one
ROLES = ("uav", "cloud", "relay", "operator", "router")
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
DEFAULT_VALID_DAYS = 365


def common_name(role: str, uav_id: str) -> str:
    """The certificate name of ``role``: the ACL tells nodes apart by it."""
    return f"{role}.{uav_id}" if role in ("uav", "cloud") else role


@dataclass(frozen=True)
class TlsFiles:
    """What a node hands Zenoh: the CA to trust, its own certificate and private key."""
    ca: Path
    cert: Path
    key: Path
    role: str

    @staticmethod
    def of_paths(directory: str | Path, role: str) -> TlsFiles:
        """Where ``role``'s files are in a key directory (not checked)."""
        d = Path(directory) / TLS_DIR
        return TlsFiles(d / CA_CERT, d / f"{role}.pem", d / f"{role}-key.pem", role)

    @staticmethod
    def of(directory: str | Path, role: str) -> TlsFiles:
        """``role``'s files, or a one-line error naming the first one missing."""
        f = TlsFiles.of_paths(directory, role)
        for p in (f.ca, f.cert, f.key):
            if not p.is_file():
                raise ConfigError(str(p), "", f"is missing (the {role} needs it): make "
                                  "the flight's keys with `cloudwing keys --out DIR`, or fly "
                                  "with --insecure")
        return f


def _name(cn: str) -> x509.Name:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "cloudwing"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(host: str) -> x509.GeneralName:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def make_ca(cn: str, not_before: dt.datetime, not_after: dt.datetime
            ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(_name(cn))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def issue(ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, cn: str,
          hosts: tuple[str, ...], not_before: dt.datetime, not_after: dt.datetime
          ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A leaf certificate for client and server use; ``hosts`` become its SAN (a name
    is always needed: webpki ignores the common name when it checks a server)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                         crl_sign=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH,
                                                  ExtendedKeyUsageOID.SERVER_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName([_san(h) for h in hosts]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _write(path: Path, data: bytes, secret: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    os.fchmod(fd, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert: x509.Certificate) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def write_pki(out: Path, uav_id: str, hosts: tuple[str, ...] = (),
              valid_days: float = DEFAULT_VALID_DAYS, *, now: dt.datetime | None = None,
              roles: tuple[str, ...] = ROLES, ca_name: str = "",
              ca: tuple[ec.EllipticCurvePrivateKey, x509.Certificate] | None = None,
              keep_ca_key: bool = True) -> list[Path]:
    """A CA (fresh, or ``ca``) and one certificate per role in ``out/tls``; the files
    written.  ``ca_name`` tells two flights' CAs apart (the flight id), so a certificate
    of another flight is reported as of an unknown CA.  The CA's key is written only for
    a fresh CA with ``keep_ca_key``."""
    if not valid_days > 0:
        raise ConfigError("command line", "--valid-days", f"must be > 0, got {valid_days}")
    now = now or dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=valid_days)
    d = out / TLS_DIR
    d.mkdir(parents=True, exist_ok=True)
    fresh = ca is None
    ca_key, ca_cert = ca or make_ca(f"cloudwing CA {uav_id} {ca_name}".strip(), start, end)
    files = [d / CA_CERT]
    _write(files[0], _pem_cert(ca_cert), secret=False)
    if fresh and keep_ca_key:
        files.append(d / CA_KEY)
        _write(files[1], _pem_key(ca_key), secret=True)
    names = tuple(dict.fromkeys((*DEFAULT_HOSTS, *hosts)))
    for role in roles:
        cn = common_name(role, uav_id)
        key, cert = issue(ca_key, ca_cert, cn, names if role == "router" else (cn,),
                          start, end)
        files += [d / f"{role}.pem", d / f"{role}-key.pem"]
        _write(files[-2], _pem_cert(cert), secret=False)
        _write(files[-1], _pem_key(key), secret=True)
    return files


def describe(directory: str | Path, role: str) -> str:
    """Name, names and validity of a role's certificate, for ``cloudwing keys``."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    c = x509.load_pem_x509_certificate((Path(directory) / TLS_DIR / f"{role}.pem").read_bytes())
    cn = c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    try:
        sans = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        names = ", ".join(str(getattr(n, "value", n)) for n in sans)
    except x509.ExtensionNotFound:
        names = ""
    return (f"{role}: CN={cn} valid {c.not_valid_before_utc:%Y-%m-%d} .. "
            f"{c.not_valid_after_utc:%Y-%m-%d}" + (f", names {names}" if names else ""))


def load_ca(directory: str | Path
            ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """The CA of a key directory made by ``cloudwing keys`` (its certificate and key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    d = Path(directory) / TLS_DIR
    try:
        ca_key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
    except (OSError, ValueError) as exc:
        raise ConfigError(str(d / CA_KEY), TLS_DIR, "cannot issue certificates: the CA's "
                          f"key is needed ({getattr(exc, 'strerror', None) or exc})") from None
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise ConfigError(str(d / CA_KEY), TLS_DIR, "is not an EC private key")
    return ca_key, ca_cert


def reissue(directory: str | Path, role: str, uav_id: str, *, not_before: dt.datetime,
            not_after: dt.datetime, hosts: tuple[str, ...] = ()) -> Path:
    """A new certificate for ``role`` from the flight's CA (``tls/ca-key.pem``), e.g. to
    renew one; the certificate file written (its key beside it)."""
    d = Path(directory) / TLS_DIR
    ca_key, ca_cert = load_ca(directory)
    cn = common_name(role, uav_id)
    names = tuple(dict.fromkeys((*DEFAULT_HOSTS, *hosts))) if role == "router" else (cn,)
    key, cert = issue(ca_key, ca_cert, cn, names, not_before, not_after)
    _write(d / f"{role}.pem", _pem_cert(cert), secret=False)
    _write(d / f"{role}-key.pem", _pem_key(key), secret=True)
    return d / f"{role}.pem"
