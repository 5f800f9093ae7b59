"""`teleop certs`: a local certificate authority and one certificate + key per identity (the one
module that speaks `cryptography`).

Layout of a certificate directory (what `--secure DIR` reads, see security.TlsFiles):

    ca.pem            the authority's certificate: every process trusts it, and only it
    ca-key.pem        the authority's key: needed only here, to issue; never mount it anywhere
    NAME.pem          certificate of identity NAME (leader, follower, netem, operator)
    NAME-key.pem      its private key (mode 0600): mount it into NAME's container only

Each identity's certificate has subject CN = NAME (the router's access rules match on it) and
subject alternative names DNS:NAME, DNS:localhost, IP:127.0.0.1 plus any `extra_sans`, so the same
files serve a router reached as `tls/netem:7447` on Compose (service name), `tls/leader:7447` in
direct mode, or `tls/127.0.0.1:PORT` on one machine. Keys are ECDSA P-256; certificates allow both
TLS server and client use (a site is a client of the proxy, the leader a server in direct mode).

Rotation: issuing again with the same authority replaces the identities' certificates and keys
and leaves ca.pem as it is, so nothing else needs redistributing; `new_ca=True` replaces the
authority too, after which every identity must be reissued (old certificates stop verifying).
Every file is written to a temporary name and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from teleop.errors import UserError
from teleop.net.keys import IDENTITIES
from teleop.net.security import TlsFiles

CA_NAME = "teleop local CA"
DEFAULT_DAYS = 365       # an identity's certificate
CA_DAYS = 3650           # the authority outlives many routine reissues
_BACKDATE = datetime.timedelta(minutes=5)  # tolerate small clock differences between containers


class CertError(UserError):
    """A certificate directory that cannot be used as asked (missing authority, bad name)."""


def _write(path: Path, data: bytes, private: bool) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _san(value: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(value))
    except ValueError:
        return x509.DNSName(value)


def _new_ca(days: int, now: datetime.datetime) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    cert = (x509.CertificateBuilder()
            .subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return cert, key


def _issue(name: str, sans: Sequence[str], ca: x509.Certificate, ca_key: ec.EllipticCurvePrivateKey, days: int,
           now: datetime.datetime) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    not_after = min(now + datetime.timedelta(days=days), ca.not_valid_after_utc)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName([_san(s) for s in dict.fromkeys(sans)]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return cert, key


def create(certdir: Path, names: Sequence[str] = IDENTITIES, *, days: int = DEFAULT_DAYS, new_ca: bool = False,
           extra_sans: Sequence[str] = (), bundles: bool = False) -> list[Path]:
    """Create (or reuse) the authority in `certdir` and issue a fresh certificate and key for every
    name in `names`; returns the paths written. days: validity of what is issued [days] (the
    authority's own: CA_DAYS; an identity never outlives it).

    The authority is created if `certdir` has none or `new_ca`; otherwise ca.pem and ca-key.pem
    are reused (CertError if only one of them is there, or they do not belong together).
    bundles: also write certdir/NAME/ holding just what that process reads (ca.pem, NAME.pem,
    NAME-key.pem), so a container can be given its own directory and nothing else.
    """
    if days <= 0:
        raise CertError(f"days={days} must be > 0")
    certdir = Path(certdir)
    issue = [TlsFiles.in_dir(certdir, n) for n in dict.fromkeys(names)]  # checks every name first
    if not issue:
        raise CertError("no identity to issue")
    for s in extra_sans:
        if not s or any(c.isspace() for c in s):
            raise CertError(f"subject alternative name {s!r} is empty or has blanks")
    certdir.mkdir(parents=True, exist_ok=True)
    ca_path, ca_key_path = certdir / TlsFiles.CA, certdir / TlsFiles.CA_KEY
    now = datetime.datetime.now(datetime.timezone.utc)
    written = []
    if new_ca or not (ca_path.exists() or ca_key_path.exists()):
        ca, ca_key = _new_ca(max(CA_DAYS, days), now)
        _write(ca_key_path, _key_pem(ca_key), private=True)
        _write(ca_path, ca.public_bytes(serialization.Encoding.PEM), private=False)
        written += [ca_path, ca_key_path]
    elif not (ca_path.exists() and ca_key_path.exists()):
        missing = ca_path if not ca_path.exists() else ca_key_path
        raise CertError(f"{certdir}: {missing.name} is missing; pass --new-ca to replace the authority "
                        "(every identity must then be reissued)")
    else:
        ca = x509.load_pem_x509_certificate(ca_path.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
        if ca_key.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo) \
                != ca.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo):
            raise CertError(f"{certdir}: {ca_key_path.name} is not the key of {ca_path.name}")
        if ca.not_valid_after_utc <= now:
            raise CertError(f"{certdir}: the authority expired on {ca.not_valid_after_utc:%Y-%m-%d}; pass --new-ca")
    for files in issue:
        name = files.identity
        cert, key = _issue(name, [name, "localhost", "127.0.0.1", *extra_sans], ca, ca_key, days, now)
        _write(files.key, _key_pem(key), private=True)
        _write(files.cert, cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [files.cert, files.key]
        if bundles:
            own = TlsFiles.in_dir(certdir / name, name)
            own.ca.parent.mkdir(exist_ok=True)
            _write(own.ca, ca.public_bytes(serialization.Encoding.PEM), private=False)
            _write(own.cert, cert.public_bytes(serialization.Encoding.PEM), private=False)
            _write(own.key, _key_pem(key), private=True)
            written += [own.ca, own.cert, own.key]
    return written


def describe(path: Path) -> str:
    """One line about the certificate at `path`: subject CN, names, expiry."""
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    try:
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        names = ", ".join(str(getattr(n, "value", n)) for n in sans)
    except x509.ExtensionNotFound:
        names = "-"
    return f"{path.name}: CN={cn}; names {names}; valid until {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"
