"""Garbage and truncated protobuf bytes to every gRPC method: bytes that are no message of the
method's type are INVALID_ARGUMENT ("malformed_body", the REST 400), bytes that happen to parse are
answered like that message (OK or the contract's statuses), never UNKNOWN/INTERNAL, and the server
answers normally afterwards.

The calls go through grpc's generic channel methods with identity serializers, so the bytes reach
the server as they are.
"""

import zlib

import grpc
import numpy as np
import pytest
from diffnav_client import grpc_codec as codec
from diffnav_client.load import synthetic_scenario
from diffnav_client.proto import diffnav_pb2 as pb
from google.protobuf.message import DecodeError
from grpc_health.v1 import health_pb2

from tests.server.conftest import ServerProcess

SCENE = synthetic_scenario()
FAST = {"num_samples": 4, "steps": 1, "seed": 0}
PLAN = {"map": SCENE["map"], "scan": SCENE["scan"], "goal": SCENE["goal"], **FAST}
NAVIGATION = "/diffnav.v1.Navigation/"
# method -> a valid request (whose truncations are sent) and its type (to tell whether bytes parse)
REQUESTS = {
    NAVIGATION + "PutMap": codec.map_msg(SCENE["map"]),
    NAVIGATION + "GetMap": pb.MapId(map_id="0" * 64),
    NAVIGATION + "DeleteMap": pb.MapId(map_id="0" * 64),
    NAVIGATION + "Localize": codec.localize_msg({"map": SCENE["map"], "scan": SCENE["scan"], **FAST}),
    NAVIGATION + "Plan": codec.plan_msg(PLAN),
    NAVIGATION + "ListModels": pb.Empty(),
    NAVIGATION + "ListReplicas": pb.Empty(),
    NAVIGATION + "Replan": pb.ReplanRequest(open=codec.plan_msg(PLAN)),
    "/grpc.health.v1.Health/Check": health_pb2.HealthCheckRequest(service="diffnav.v1.Navigation"),
}
STREAMING = {NAVIGATION + "Replan"}
# what a request that parses may get: the statuses of the contract's 400/404/413/422/429/503
ANSWERS = {
    grpc.StatusCode.OK,
    grpc.StatusCode.INVALID_ARGUMENT,
    grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.RESOURCE_EXHAUSTED,
    grpc.StatusCode.UNAVAILABLE,
}


def garbage(rng: np.random.Generator, count: int) -> list[bytes]:
    """Random bytes of many lengths, and a few shapes parsers trip on (bad tags, endless varints)."""
    shaped = [b"\xff" * 11, b"\x0a\xff\xff\xff\xff\x0f", b"\x08" + b"\x80" * 12, b"\x12\x05abc", b"\x07"]
    lengths = rng.integers(1, 300, count)
    return shaped + [rng.integers(0, 256, n).astype(np.uint8).tobytes() for n in lengths]


def truncations(raw: bytes, count: int) -> list[bytes]:
    cuts = np.unique(np.linspace(1, len(raw) - 1, count).astype(int)) if len(raw) > 1 else []
    return [raw[:cut] for cut in cuts]


def parses(message_type, raw: bytes) -> bool:
    try:
        message_type.FromString(raw)
    except DecodeError:
        return False
    return True


@pytest.fixture(scope="module")
def server(tiny_models_dir, tmp_path_factory):
    proc = ServerProcess(tiny_models_dir, tmp_path_factory.mktemp("grpc-fuzz") / "data").start()
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def channel(server):
    with grpc.insecure_channel(server.grpc) as channel:
        yield channel


def call(channel, method: str, raw: list[bytes]) -> tuple[grpc.StatusCode, dict]:
    """Send `raw` (one message, or a stream of them) as they are; the final status and trailing metadata."""
    try:
        if method in STREAMING:
            call = channel.stream_stream(method)(iter(raw), timeout=60)
            for _ in call:
                pass
        else:
            _, call = channel.unary_unary(method).with_call(raw[0], timeout=60)
        return grpc.StatusCode.OK, dict(call.trailing_metadata() or ())
    except grpc.RpcError as e:
        return e.code(), dict(e.trailing_metadata() or ())


def test_every_method_is_fuzzed():
    methods = {NAVIGATION + m.name for m in pb.DESCRIPTOR.services_by_name["Navigation"].methods}
    assert methods <= REQUESTS.keys()


@pytest.mark.parametrize("method", sorted(REQUESTS), ids=lambda m: m.rsplit("/", 1)[-1])
def test_garbage_and_truncated_bytes(channel, method):
    message = REQUESTS[method]
    rng = np.random.default_rng(zlib.crc32(method.encode()))  # another stream per method, every run
    payloads = garbage(rng, 24) + truncations(message.SerializeToString(), 16)
    malformed = 0
    for raw in payloads:
        status, trailers = call(channel, method, [raw])
        if parses(type(message), raw):
            assert status in ANSWERS, (raw, status)
        else:
            malformed += 1
            assert status == grpc.StatusCode.INVALID_ARGUMENT, (raw, status)
            if method.startswith(NAVIGATION):
                assert trailers.get("diffnav-error-code") == "malformed_body"
    assert malformed >= 5  # the case this test is about did occur


def test_garbage_after_a_good_message_ends_only_that_stream(channel):
    opening = REQUESTS[NAVIGATION + "Replan"].SerializeToString()
    status, trailers = call(channel, NAVIGATION + "Replan", [opening, b"\xff" * 11])
    assert status == grpc.StatusCode.INVALID_ARGUMENT
    assert trailers.get("diffnav-error-code") == "malformed_body"


def test_server_answers_normally_afterwards(server, channel):
    test_garbage_and_truncated_bytes(channel, NAVIGATION + "PutMap")
    assert server.process.poll() is None
    plan = REQUESTS[NAVIGATION + "Plan"].SerializeToString()
    answer = pb.PlanResponse.FromString(channel.unary_unary(NAVIGATION + "Plan")(plan, timeout=60))
    assert len(answer.path) > 1 and answer.model
