"""TLS and mutual TLS against the real server, with certificates made here (`cryptography`):
`PlannerClient` with PEM paths or bytes, refusals raised as `PlannerError`, the plaintext
health listener beside a TLS listener, and the demo's TLS flags."""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from clamp_planner import PlannerClient, PlannerError, demo

SERVER_NAME = "planner.test"
NOW = datetime.datetime.now(datetime.timezone.utc)


@dataclass
class Pem:
    cert: bytes
    key: bytes


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


class Ca:
    """A certificate authority of the test's own, signing server and client certificates."""

    def __init__(self, name: str) -> None:
        self.key = ec.generate_private_key(ec.SECP256R1())
        self.name = _name(name)
        self.cert = (
            x509.CertificateBuilder()
            .subject_name(self.name)
            .issuer_name(self.name)
            .public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(NOW - datetime.timedelta(days=1))
            .not_valid_after(NOW + datetime.timedelta(days=30))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
            )
            .sign(self.key, hashes.SHA256())
        )

    @property
    def pem(self) -> bytes:
        return self.cert.public_bytes(serialization.Encoding.PEM)

    def _leaf(self, common_name: str, names: list[x509.GeneralName], usage: x509.ObjectIdentifier) -> Pem:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(self.name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(NOW - datetime.timedelta(days=1))
            .not_valid_after(NOW + datetime.timedelta(days=30))
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .sign(self.key, hashes.SHA256())
        )
        return Pem(cert.public_bytes(serialization.Encoding.PEM), _key_pem(key))

    def server(self) -> Pem:
        import ipaddress

        names = [x509.DNSName(SERVER_NAME), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        return self._leaf(SERVER_NAME, names, ExtendedKeyUsageOID.SERVER_AUTH)

    def client(self, robot: str) -> Pem:
        return self._leaf(robot, [x509.DNSName(f"{robot}.robots.test")], ExtendedKeyUsageOID.CLIENT_AUTH)


@dataclass
class Tls:
    server_ca: Ca
    client_ca: Ca
    robot: Pem
    dir: Path

    def path(self, name: str) -> Path:
        return self.dir / name


@pytest.fixture
def tls(tmp_path: Path) -> Tls:
    server_ca, client_ca = Ca("server CA"), Ca("client CA")
    server = server_ca.server()
    robot = client_ca.client("r1")
    files = {
        "server.pem": server.cert,
        "server.key": server.key,
        "client_ca.pem": client_ca.pem,
        "ca.pem": server_ca.pem,
        "robot.pem": robot.cert,
        "robot.key": robot.key,
    }
    for name, contents in files.items():
        (tmp_path / name).write_bytes(contents)
    return Tls(server_ca, client_ca, robot, tmp_path)


def _serve_args(tls: Tls, mutual: bool) -> list[str]:
    args = ["--tls-cert", str(tls.path("server.pem")), "--tls-key", str(tls.path("server.key"))]
    if mutual:
        args += ["--tls-client-ca", str(tls.path("client_ca.pem"))]
    return args


def test_tls_client_with_a_ca_path_is_served(start_server, tls):
    server = start_server(*_serve_args(tls, mutual=False), health_listen=True)
    with PlannerClient(server.target, timeout=30.0, tls_ca=tls.path("ca.pem"), tls_server_name=SERVER_NAME) as client:
        assert client.health() == "SERVING"
        result = client.predict_connectivity(mean_a=[[0.0, 0.0]], mean_b=[[3.0, 0.0]], range=5.0)
        assert result.probabilities.shape == (1,)
    # The same listener refuses a plaintext client.
    with PlannerClient(server.target, timeout=5.0, max_attempts=1) as plaintext:
        with pytest.raises(PlannerError) as refused:
            plaintext.health()
    assert refused.value.code == grpc.StatusCode.UNAVAILABLE


def test_mutual_tls_with_pem_bytes_is_served_and_without_a_certificate_refused(start_server, tls):
    server = start_server(*_serve_args(tls, mutual=True), health_listen=True)
    with PlannerClient(
        server.target,
        timeout=30.0,
        tls_ca=tls.server_ca.pem,
        tls_cert=tls.robot.cert,
        tls_key=tls.robot.key,
        tls_server_name=SERVER_NAME,
    ) as client:
        assert client.health() == "SERVING"
    for identity in ({}, {"tls_cert": Ca("another CA").client("r1").cert, "tls_key": tls.robot.key}):
        with PlannerClient(
            server.target,
            timeout=10.0,
            max_attempts=1,
            tls_ca=tls.server_ca.pem,
            tls_server_name=SERVER_NAME,
            **identity,
        ) as refused_client:
            with pytest.raises(PlannerError) as refused:
                refused_client.health()
        assert refused.value.code == grpc.StatusCode.UNAVAILABLE, identity.keys()
    # The health listener answers in plaintext beside the mutual-TLS listener.
    assert server.health_target is not None
    with PlannerClient(server.health_target, timeout=10.0) as probe:
        assert probe.health() == "SERVING"


def test_a_wrong_server_name_is_refused_by_the_client(start_server, tls):
    server = start_server(*_serve_args(tls, mutual=False), health_listen=True)
    with PlannerClient(
        server.target, timeout=10.0, max_attempts=1, tls_ca=tls.server_ca.pem, tls_server_name="elsewhere.test"
    ) as client:
        with pytest.raises(PlannerError) as refused:
            client.health()
    assert refused.value.code == grpc.StatusCode.UNAVAILABLE


def test_tls_options_are_checked():
    with pytest.raises(ValueError, match="together"):
        PlannerClient("127.0.0.1:1", tls_cert=b"x")
    with pytest.raises(ValueError, match="not both"):
        PlannerClient("127.0.0.1:1", tls_ca=b"x", credentials=grpc.ssl_channel_credentials())


def test_the_demo_runs_over_mutual_tls(start_server, tls, capsys):
    server = start_server(*_serve_args(tls, mutual=True), health_listen=True)
    code = demo.main(
        [
            "--target",
            server.target,
            "--steps",
            "2",
            "--tls-ca",
            str(tls.path("ca.pem")),
            "--tls-cert",
            str(tls.path("robot.pem")),
            "--tls-key",
            str(tls.path("robot.key")),
            "--tls-server-name",
            SERVER_NAME,
        ]
    )
    assert code == 0
    assert "CLAMP-LF: 2 steps" in capsys.readouterr().out
