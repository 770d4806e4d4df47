"""Access (contract "Access"): a server started with a token and TLS refuses every REST route and
gRPC method but health without the token (401 / UNAUTHENTICATED with the error body), answers with
it, and serves both APIs over TLS to the client SDK trusting a self-signed certificate."""

import datetime
import ipaddress
import json
import logging
import ssl
import time

import grpc
import httpx
import pytest
from diffnav_client import DiffnavClient, DiffnavError
from diffnav_client.load import main as load_main
from diffnav_client.load import synthetic_scenario
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_server.auth import TokenCheck, read_token, warn_if_open
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from .conftest import ServerProcess

TOKEN = "s3cret-token.with_symbols~"
SCENE = synthetic_scenario()
PLAN = {"num_samples": 4, "steps": 1, "seed": 0}


def self_signed(directory) -> tuple:
    """A self-signed certificate for localhost and 127.0.0.1 (its own CA) and its key, as PEM files."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.UTC)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    sans = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .add_extension(ski, critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ski), critical=False)
        .sign(key, hashes.SHA256())
    )
    cert_file, key_file = directory / "cert.pem", directory / "key.pem"
    cert_file.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_file.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    return cert_file, key_file


class TlsServer(ServerProcess):
    """The suite's server process, polled over https trusting its own certificate."""

    def wait(self, path: str, timeout: float = 60.0) -> None:
        self.url = self.url.replace("http://", "https://")
        end = time.monotonic() + timeout
        with httpx.Client(verify=ssl.create_default_context(cafile=str(self.ca))) as http:
            while time.monotonic() < end:
                if self.process.poll() is not None:
                    raise RuntimeError(f"server exited: {self.log.read_text()[-3000:]}")
                try:
                    if http.get(self.url + path, timeout=1.0).status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.1)
        raise TimeoutError(f"{path} not 200 after {timeout} s: {self.log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def secured(tiny_models_dir, tmp_path_factory):
    """A server with --auth-token-file, --tls-cert and --tls-key."""
    root = tmp_path_factory.mktemp("secured")
    cert, key = self_signed(root)
    token_file = root / "token"
    token_file.write_text(TOKEN + "\n")  # a trailing newline, as `echo` writes it
    args = ("--auth-token-file", str(token_file), "--tls-cert", str(cert), "--tls-key", str(key))
    proc = TlsServer(tiny_models_dir, root / "data", args)
    proc.ca = cert
    proc.start()
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def http(secured):
    with httpx.Client(base_url=secured.url, verify=ssl.create_default_context(cafile=str(secured.ca))) as c:
        yield c


@pytest.fixture(scope="module")
def channel(secured):
    credentials = grpc.ssl_channel_credentials(secured.ca.read_bytes())
    with grpc.secure_channel(secured.grpc, credentials) as channel:
        yield channel


def bearer(token: str = TOKEN) -> dict:
    return {"Authorization": f"Bearer {token}"}


def routes(http) -> list[tuple[str, str]]:
    """Every (method, path) the served OpenAPI document lists, path parameters filled in."""
    document = http.get("/openapi.json", headers=bearer()).raise_for_status().json()
    return [
        (method.upper(), path.replace("{map_id}", "m").replace("{session_id}", "s"))
        for path, item in document["paths"].items()
        for method in item
    ]


def test_every_rest_route_but_health_needs_the_token(http):
    listed = routes(http)
    assert ("POST", "/v1/plan") in listed and ("GET", "/metrics") in listed
    for method, path in [*listed, ("GET", "/openapi.json"), ("GET", "/docs")]:
        answers = {
            "none": http.request(method, path, json={}),
            "wrong": http.request(method, path, json={}, headers=bearer(TOKEN + "x")),
            "other scheme": http.request(method, path, json={}, headers={"Authorization": f"Basic {TOKEN}"}),
            "prefix": http.request(method, path, json={}, headers=bearer(TOKEN[:-1])),
        }
        for why, r in answers.items():
            if path in ("/healthz", "/readyz"):
                assert r.status_code == 200, (method, path, why)
                continue
            assert r.status_code == 401, (method, path, why, r.status_code)
            assert r.json()["error"]["code"] == "unauthorized"
            assert r.json()["error"]["message"]
            assert r.headers["WWW-Authenticate"] == "Bearer"
        allowed = http.request(method, path, json={}, headers=bearer())
        assert allowed.status_code != 401, (method, path)


def test_the_console_pages_load_without_the_token(http):
    """A browser's navigation cannot carry a header: the console's static files are open (its API
    calls are not); whatever the server has under /console, it is never a 401."""
    assert http.get("/console/").status_code != 401
    assert http.get("/consoleX").status_code == 401  # only the console's own path is open


def test_the_sdk_round_trips_over_tls_with_the_token(secured):
    with DiffnavClient(secured.url, transport="rest", token=TOKEN, ca_file=secured.ca) as rest:
        map_id = rest.put_map(SCENE["map"]).map_id
        rest_plan = rest.plan(map_id, SCENE["scan"], SCENE["goal"], **PLAN)
        assert rest.get_map(map_id).map_id == map_id
        assert rest.ready()
    with DiffnavClient(secured.grpc, transport="grpc", token=TOKEN, ca_file=secured.ca) as grpc_client:
        grpc_plan = grpc_client.plan(map_id, SCENE["scan"], SCENE["goal"], **PLAN)
        with grpc_client.replan_session(map_id, SCENE["goal"], SCENE["scan"], **PLAN) as session:
            assert session.replan(SCENE["scan"]).seq == 1
        assert grpc_client.ready()
    assert grpc_plan.path == rest_plan.path  # the same seeded answer over both transports


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_the_load_tester_takes_a_token_and_a_ca(secured, tmp_path, capsys, transport):
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    common = ["--url", secured.url, "--grpc-url", secured.grpc, "--transport", transport, "--op", "plan"]
    common += ["--concurrency", "2", "--requests", "4", "--num-samples", "4", "--steps", "1", "--json"]
    assert load_main([*common, "--token-file", str(token_file), "--ca-file", str(secured.ca)]) == 0
    (level,) = json.loads(capsys.readouterr().out)
    assert level["requests"] == 4 and level["errors"] == {}
    assert load_main([*common, "--ca-file", str(secured.ca)]) == 2  # no token: its setup is refused
    assert "401 unauthorized" in capsys.readouterr().err


@pytest.mark.parametrize("transport", ["rest", "grpc"])
@pytest.mark.parametrize("token", [None, "wrong"])
def test_the_sdk_without_the_token_gets_401(secured, transport, token):
    url = secured.url if transport == "rest" else secured.grpc
    with DiffnavClient(url, transport=transport, token=token, ca_file=secured.ca) as client:
        with pytest.raises(DiffnavError) as refused:
            client.models()
        assert (refused.value.status, refused.value.code) == (401, "unauthorized")
        assert client.ready()  # health stays open


def test_plain_http_and_untrusted_tls_do_not_connect(secured):
    with pytest.raises(httpx.TransportError):
        httpx.get(secured.url.replace("https://", "http://") + "/healthz", timeout=5)
    with pytest.raises(httpx.TransportError):  # the system's roots do not know the self-signed cert
        httpx.get(secured.url + "/healthz", timeout=5)


def navigation_methods() -> list:
    return list(pb.DESCRIPTOR.services_by_name["Navigation"].methods)


def call_raw(channel, method, metadata):
    """Call a Navigation method with an empty message (raw bytes), streaming ones with one message."""
    path = f"/{method.containing_service.full_name}/{method.name}"
    if method.client_streaming:
        call = channel.stream_stream(path)
        return list(call(iter([b""]), metadata=metadata, timeout=10))
    return channel.unary_unary(path)(b"", metadata=metadata, timeout=10)


def rpc_status(channel, method, metadata) -> tuple[grpc.StatusCode, dict]:
    try:
        call_raw(channel, method, metadata)
        return grpc.StatusCode.OK, {}
    except grpc.RpcError as e:
        return e.code(), dict(e.trailing_metadata() or ())


def test_every_grpc_method_needs_the_token(channel):
    methods = navigation_methods()
    assert {m.name for m in methods} >= {"PutMap", "Plan", "Localize", "Replan", "ListModels"}
    for method in methods:
        for metadata in (
            None,
            (("authorization", f"Bearer {TOKEN}x"),),
            (("authorization", f"Basic {TOKEN}"),),
        ):
            code, trailing = rpc_status(channel, method, metadata)
            assert code == grpc.StatusCode.UNAUTHENTICATED, (method.name, metadata)
            assert trailing.get("diffnav-error-code") == "unauthorized"
        for token in (f"Bearer {TOKEN}", TOKEN):  # the bare token is accepted on gRPC too
            code, _ = rpc_status(channel, method, (("authorization", token),))
            assert code != grpc.StatusCode.UNAUTHENTICATED, method.name


def test_grpc_health_is_open_and_reflection_is_not(channel):
    health = health_pb2_grpc.HealthStub(channel)
    assert (
        health.Check(health_pb2.HealthCheckRequest(), timeout=10).status
        == health_pb2.HealthCheckResponse.SERVING
    )
    reflection = reflection_pb2_grpc.ServerReflectionStub(channel)
    ask = reflection_pb2.ServerReflectionRequest(list_services="")
    with pytest.raises(grpc.RpcError) as refused:
        list(reflection.ServerReflectionInfo(iter([ask]), timeout=10))
    assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
    (answer,) = reflection.ServerReflectionInfo(
        iter([ask]), metadata=(("authorization", f"Bearer {TOKEN}"),), timeout=10
    )
    assert "diffnav.v1.Navigation" in {s.name for s in answer.list_services_response.service}


def test_token_check():
    check = TokenCheck(TOKEN)
    assert check.accepts(f"Bearer {TOKEN}") and check.accepts(f"bearer {TOKEN}".encode())
    for refused in (None, "", TOKEN, f"Bearer {TOKEN}x", f"Bearer {TOKEN[1:]}", f"Basic {TOKEN}", "Bearer"):
        assert not check.accepts(refused), refused
    assert check.accepts(TOKEN, scheme_optional=True)
    assert not check.accepts("Bearer nope", scheme_optional=True)


def test_read_token(tmp_path):
    path = tmp_path / "token"
    path.write_text(f"  {TOKEN}\n")
    assert read_token(path) == TOKEN
    for bad in ("", "\n", "two words"):
        path.write_text(bad)
        with pytest.raises(ValueError):
            read_token(path)


def test_an_open_non_loopback_server_warns(caplog):
    with caplog.at_level(logging.WARNING, logger="diffnav.server"):
        warn_if_open("0.0.0.0", None)
        assert len(caplog.records) == 1 and "auth-token-file" in caplog.records[0].getMessage()
        for host, token in (("0.0.0.0", TOKEN), ("127.0.0.1", None), ("localhost", None), ("::1", None)):
            warn_if_open(host, token)
    assert len(caplog.records) == 1
