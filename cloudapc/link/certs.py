"""The link's keys: an operator's certificate authority, and a certificate for the cloud and for
each site, made with the project's own commands (``cloudapc-market link``; docs/deployment.md).

Site and cloud authenticate each other with TLS 1.3 client and server certificates, both signed
by the operator's authority: a site is who its certificate names (``CN = site:<name>``), the
cloud who its certificate names (``CN = cloud``, with the addresses it serves at). Keys are
Ed25519 (the same library as the plugin signatures, ``cryptography``); the private key files are
written readable by their owner only.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import ssl
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ed25519
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

#: how long a certificate this project makes is valid
VALID_DAYS = 365
CA_NAME = "cloudapc operator"
CLOUD_NAME = "cloud"


class LinkKeyError(ValueError):
    """A key or certificate that cannot be made or used; the message says what to do."""


@dataclass(frozen=True)
class Identity:
    """A party's certificate and key files, and the authority's certificate it trusts."""

    cert: Path
    key: Path
    ca: Path


def site_name(name: str) -> str:
    """The certificate name of site ``name``."""
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise LinkKeyError(f"site name {name!r}: letters, digits, '-', '_' and '.' only")
    return f"site:{name}"


def _write_key(path: Path, key: ed25519.Ed25519PrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _builder(subject: x509.Name, issuer: x509.Name,
             key: ed25519.Ed25519PrivateKey) -> x509.CertificateBuilder:
    """A certificate for ``key`` named ``subject``, issued by ``issuer``, valid from five
    minutes ago (clocks differ) for ``VALID_DAYS``."""
    now = datetime.datetime.now(datetime.UTC)
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS)))


def _save(cert: x509.Certificate, cert_path: Path, key: ed25519.Ed25519PrivateKey,
          key_path: Path) -> None:
    _write_key(key_path, key)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_authority(folder: Path) -> Identity:
    """A new operator authority in ``folder`` (``ca.pem``, ``ca.key``); refuses to overwrite."""
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / "ca.pem", folder / "ca.key"
    if cert_path.exists() or key_path.exists():
        raise LinkKeyError(f"{folder} already holds an authority (ca.pem); use it, or choose "
                           f"another folder")
    key = ed25519.Ed25519PrivateKey.generate()
    cert = (_builder(_name(CA_NAME), _name(CA_NAME), key)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False,
                                         False), critical=True)
            .sign(key, None))
    _save(cert, cert_path, key, key_path)
    return Identity(cert_path, key_path, cert_path)


def issue(folder: Path, cn: str, addresses: tuple[str, ...] = ()) -> Identity:
    """A key and a certificate for ``cn`` signed by the authority in ``folder``, written there as
    ``<cn>.pem`` and ``<cn>.key`` (``:`` becomes ``_``); ``addresses``: the names and IP
    addresses a server is reached at (the cloud's)."""
    ca_cert_path, ca_key_path = folder / "ca.pem", folder / "ca.key"
    if not ca_key_path.exists():
        raise LinkKeyError(f"no authority in {folder}: make one with `cloudapc-market link "
                           f"authority --dir {folder}`")
    if cn == CLOUD_NAME and not addresses:
        raise LinkKeyError("the cloud's certificate needs the addresses sites dial it at "
                           "(host names or IP addresses)")
    try:
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
    except (OSError, ValueError, TypeError) as exc:
        raise LinkKeyError(f"the authority in {folder} cannot be read ({exc}); make a new "
                           f"one in another folder") from None
    if not isinstance(ca_key, ed25519.Ed25519PrivateKey):
        raise LinkKeyError(f"{ca_key_path} is not an Ed25519 key made by cloudapc")
    stem = cn.replace(":", "_")
    cert_path, key_path = folder / f"{stem}.pem", folder / f"{stem}.key"
    if cert_path.exists() or key_path.exists():
        raise LinkKeyError(f"{cert_path} exists already: {cn} has a certificate")
    key = ed25519.Ed25519PrivateKey.generate()
    server = cn == CLOUD_NAME
    builder = (_builder(_name(cn), ca_cert.subject, key)
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server
                                                     else ExtendedKeyUsageOID.CLIENT_AUTH]),
                              critical=False))
    if addresses:
        alt: list[x509.GeneralName] = []
        for a in addresses:
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(a)))
            except ValueError:
                alt.append(x509.DNSName(a))
        builder = builder.add_extension(x509.SubjectAlternativeName(alt), critical=False)
    _save(builder.sign(ca_key, None), cert_path, key, key_path)
    return Identity(cert_path, key_path, ca_cert_path)


def cloud_context(me: Identity) -> ssl.SSLContext:
    """The cloud's TLS: TLS 1.3 only, its own certificate, and a site's required and checked
    against the operator's authority."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_3
    _load(ctx, me)
    ctx.verify_mode = ssl.CERT_REQUIRED
    return ctx


def site_context(me: Identity) -> ssl.SSLContext:
    """A site's TLS: TLS 1.3 only, the cloud's certificate checked against the operator's
    authority and the address dialled, and the site's own certificate presented."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_3
    _load(ctx, me)
    ctx.check_hostname = True
    ctx.verify_mode = ssl.CERT_REQUIRED
    return ctx


def _load(ctx: ssl.SSLContext, me: Identity) -> None:
    try:
        ctx.load_cert_chain(me.cert, me.key)
        ctx.load_verify_locations(me.ca)
    except (OSError, ssl.SSLError) as exc:
        raise LinkKeyError(f"cannot use the link keys {me.cert}, {me.key}, {me.ca}: {exc}"
                           ) from None


def peer_name(cert: dict[str, object] | None) -> str | None:
    """The common name of a peer's certificate as ``ssl`` gives it (None: none)."""
    if not cert:
        return None
    for rdn in cert.get("subject", ()):  # type: ignore[attr-defined]
        for key, value in rdn:
            if key == "commonName":
                return str(value)
    return None


def identity_in(folder: Path, cn: str) -> Identity:
    """The identity ``cn`` that ``link issue`` wrote into ``folder``, with its authority's
    certificate; LinkKeyError naming the missing file."""
    stem = cn.replace(":", "_")
    me = Identity(folder / f"{stem}.pem", folder / f"{stem}.key", folder / "ca.pem")
    for path in (me.cert, me.key, me.ca):
        if not path.is_file():
            raise LinkKeyError(f"{path} is missing: make it with `cloudapc-market link issue "
                               f"--dir {folder}` (the authority's folder)")
    return me


#: the TLS alerts a peer sends about the certificate it was shown (RFC 8446, 6.2)
CERTIFICATE_ALERTS = ("BAD_CERTIFICATE", "UNSUPPORTED_CERTIFICATE", "CERTIFICATE_REVOKED",
                      "CERTIFICATE_EXPIRED", "CERTIFICATE_UNKNOWN", "UNKNOWN_CA",
                      "ACCESS_DENIED", "DECRYPT_ERROR", "CERTIFICATE_REQUIRED")


def tls_refusal(reason: str, me: str, peer: str) -> str | None:
    """What a failed TLS handshake's ``reason`` (``ssl.SSLError.reason``) says, seen by ``me``
    talking to ``peer`` (``"site tank"``, ``"the cloud"``), in words a person can act on: whose
    certificate was refused, and by whom; None where it is not about a certificate."""
    if "ALERT" in reason and any(a in reason for a in CERTIFICATE_ALERTS):  # the peer
        # sent an alert about our certificate: it refused it
        return (f"{peer} refused the certificate of {me} in the TLS handshake ({reason}): "
                f"it trusts only certificates its operator's authority issued "
                f"(`cloudapc-market link issue`)")
    if "CERTIFICATE_VERIFY_FAILED" in reason:
        return (f"{me} refused the certificate of {peer} in the TLS handshake ({reason}): "
                f"the authority in {me}'s keys folder (ca.pem) did not issue it")
    return None
