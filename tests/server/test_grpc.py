"""The gRPC side beyond unary calls: Replan streams, the standard health and reflection services."""

import math
import queue
import time

import grpc
import httpx
import pytest
from diffnav_client import DiffnavError
from diffnav_client import grpc_codec as codec
from diffnav_client.load import synthetic_scenario
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_client.proto import diffnav_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

SCENE = synthetic_scenario()


@pytest.fixture(scope="module")
def map_id(rest):
    return rest.put_map(SCENE["map"]).map_id


@pytest.fixture(scope="module")
def channel(server):
    with grpc.insecure_channel(server.grpc) as channel:
        yield channel


def open_message(map_id: str) -> pb.ReplanRequest:
    body = {
        "map_id": map_id,
        "scan": SCENE["scan"],
        "goal": SCENE["goal"],
        "num_samples": 4,
        "steps": 1,
        "seed": 0,
    }
    return pb.ReplanRequest(open=codec.plan_msg(body))


def step_message(ranges=None) -> pb.ReplanRequest:
    return codec.step_msg({"scan": {"ranges": ranges or SCENE["scan"]["ranges"]}, "odometry": None})


class Stream:
    """A raw Replan stream: put a message, read its answer."""

    def __init__(self, channel):
        self.requests: queue.Queue = queue.Queue()
        self.responses = pb_grpc.NavigationStub(channel).Replan(iter(self.requests.get, None))

    def send(self, message):
        self.requests.put(message)
        return next(self.responses)


def session_alive(server, session_id: str) -> bool:
    r = httpx.post(f"{server.url}/v1/sessions/{session_id}/replan", json={"scan": SCENE["scan"]})
    assert r.status_code in (200, 404), r.text
    return r.status_code == 200


def test_health_service(channel):
    stub = health_pb2_grpc.HealthStub(channel)
    for service in ("", "diffnav.v1.Navigation"):
        response = stub.Check(health_pb2.HealthCheckRequest(service=service))
        assert response.status == health_pb2.HealthCheckResponse.SERVING
    with pytest.raises(grpc.RpcError) as e:
        stub.Check(health_pb2.HealthCheckRequest(service="no.such.Service"))
    assert e.value.code() == grpc.StatusCode.NOT_FOUND


def test_reflection_lists_and_describes_the_service(channel):
    database = ProtoReflectionDescriptorDatabase(channel)
    services = set(database.get_services())
    assert {
        "diffnav.v1.Navigation",
        "grpc.health.v1.Health",
        "grpc.reflection.v1alpha.ServerReflection",
    } <= services
    file = database.FindFileContainingSymbol("diffnav.v1.Navigation")
    assert file.package == "diffnav.v1"
    methods = {m.name: m for m in file.service[0].method}
    assert methods["Replan"].client_streaming and methods["Replan"].server_streaming


def test_stream_answers_every_message_in_order(channel, map_id):
    stream = Stream(channel)
    opened = stream.send(open_message(map_id))
    assert opened.seq == 0 and opened.session_id and opened.model == "joint@test" and len(opened.path) == 32
    seqs = [stream.send(step_message()).seq for _ in range(4)]
    assert seqs == [1, 2, 3, 4]
    stream.requests.put(None)
    assert list(stream.responses) == []


def test_bad_message_fails_only_its_own_stream(server, channel, map_id):
    good, bad = Stream(channel), Stream(channel)
    good.send(open_message(map_id))
    bad_id = bad.send(open_message(map_id)).session_id
    with pytest.raises(grpc.RpcError) as e:
        bad.send(step_message([1.0, math.nan] * 32))
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert good.send(step_message()).seq == 1  # the other robot carries on
    good.requests.put(None)
    deadline = time.monotonic() + 5
    while session_alive(server, bad_id) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not session_alive(server, bad_id)  # the failed stream's session is closed


def test_first_message_must_open(channel):
    with pytest.raises(grpc.RpcError) as e:
        Stream(channel).send(step_message())
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_broken_stream_frees_its_session(server, map_id):
    channel = grpc.insecure_channel(server.grpc)
    stream = Stream(channel)
    session_id = stream.send(open_message(map_id)).session_id
    assert session_alive(server, session_id)
    stream.responses.cancel()  # the robot goes away without closing
    channel.close()
    deadline = time.monotonic() + 5
    while session_alive(server, session_id) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not session_alive(server, session_id)


def test_sdk_stream_session(grpc_client, map_id):
    with grpc_client.replan_session(map_id, SCENE["goal"], SCENE["scan"], num_samples=4, steps=1) as session:
        results = list(session.stream([(SCENE["scan"], None)] * 3))
    assert [r.seq for r in results] == [1, 2, 3]
    with pytest.raises(DiffnavError):
        session.replan(SCENE["scan"])
