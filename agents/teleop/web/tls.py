"""HTTPS for phones: a self-signed certificate made on first run (or a given one), and the LAN address.

Browsers give a page its motion sensors and WebHID only in a secure context: HTTPS, or
http://127.0.0.1 / localhost on the machine itself. A phone on the LAN therefore needs
HTTPS; `ensure_certificate` writes a self-signed certificate (ECDSA P-256, one year) for
localhost, 127.0.0.1 and the given LAN addresses into a folder, and reuses it while it is
valid and names every address asked for. The phone shows a warning once; the README says
how to accept it.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import socket
import ssl

CERT_FILE = "teleop-cert.pem"
KEY_FILE = "teleop-key.pem"
VALID_DAYS = 365
RENEW_BEFORE = datetime.timedelta(days=7)


def default_cert_dir() -> str:
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(cache, "granular-env", "teleop-tls")


def lan_address() -> str | None:
    """The IPv4 address of the interface that routes off this machine, or None when there is none.

    A UDP socket's connect() only asks the kernel for a route; no packet is sent."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("192.0.2.1", 9))  # TEST-NET-1 (RFC 5737): never a real host
        address = probe.getsockname()[0]
    except OSError:
        return None
    finally:
        probe.close()
    return None if address.startswith(("0.", "127.")) else address


def _cryptography():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as err:
        raise ImportError("making the HTTPS certificate needs cryptography: pip install cryptography "
                          "(or pip install 'granular-env[web]'), or pass --cert and --key, or --http") from err
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _names(hosts) -> tuple[list[str], list[str]]:
    dns, ips = ["localhost"], ["127.0.0.1"]
    for host in hosts:
        try:
            ip = str(ipaddress.ip_address(host))
        except ValueError:
            if host not in dns:
                dns.append(host)
            continue
        if ip not in ips:
            ips.append(ip)
    return dns, ips


def certificate_covers(cert_path: str, hosts=(), now: datetime.datetime | None = None) -> bool:
    """Whether the PEM certificate is valid for another week and names localhost, 127.0.0.1 and `hosts`."""
    x509, *_ = _cryptography()
    try:
        with open(cert_path, "rb") as f:
            cert = x509.load_pem_x509_certificate(f.read())
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except (OSError, ValueError, x509.ExtensionNotFound):
        return False
    now = now or datetime.datetime.now(datetime.timezone.utc)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc - RENEW_BEFORE:
        return False
    dns, ips = _names(hosts)
    have_dns = set(san.get_values_for_type(x509.DNSName))
    have_ips = {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    return set(dns) <= have_dns and set(ips) <= have_ips


def ensure_certificate(directory: str, hosts=()) -> tuple[str, str]:
    """(certificate, key) paths in `directory`, made anew unless the ones there cover `hosts`."""
    cert_path, key_path = os.path.join(directory, CERT_FILE), os.path.join(directory, KEY_FILE)
    if os.path.exists(key_path) and certificate_covers(cert_path, hosts):
        return cert_path, key_path
    x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID = _cryptography()
    dns, ips = _names(hosts)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "granular-env teleop (self-signed)")])
    now = datetime.datetime.now(datetime.timezone.utc)
    alt_names = [x509.DNSName(d) for d in dns] + [x509.IPAddress(ipaddress.ip_address(i)) for i in ips]
    cert = (
        x509.CertificateBuilder()
        .subject_name(name).issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(alt_names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    os.makedirs(directory, exist_ok=True)
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))
    with open(cert_path, "wb") as f:
        f.write(cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def server_ssl_context(cert_path: str, key_path: str) -> ssl.SSLContext:
    """A TLS server context; ValueError naming the files when they are missing or do not match."""
    for label, path in (("cert", cert_path), ("key", key_path)):
        if not os.path.isfile(path):
            raise ValueError(f"--{label} {path}: no such file")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(cert_path, key_path)
    except ssl.SSLError as err:
        raise ValueError(f"--cert {cert_path} / --key {key_path}: not a PEM certificate and its key ({err})") from err
    return context
