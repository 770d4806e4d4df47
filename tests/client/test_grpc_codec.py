"""The client's dict -> proto encoding and the server's proto -> dict decoding are inverses, so a
request means the same over gRPC as over REST (validated by the same pydantic models)."""

import base64

import grpc
import pytest
from diffnav_client import grpc_codec as codec
from diffnav_client.client import localize_body, plan_body, replan_body
from diffnav_client.types import Odometry, Pose, Scan
from diffnav_server import grpc_service, schemas

GRID = {
    "width": 3,
    "height": 2,
    "resolution": 0.05,
    "origin": {"x": -1.0, "y": 0.5, "theta": 0.0},
    "data": [0, 100, -1, 50, 0, 0],
}
IMAGE = {
    "image_base64": base64.b64encode(b"P5 2 1 255 \x00\xff").decode(),
    "resolution": 0.1,
    "origin": [1.0, 2.0, 0.0],
    "negate": 1,
    "occupied_thresh": 0.7,
}
SCAN = Scan([1.0, float("inf"), None, 2.5, float("nan")], angle_min=0.1, angle_increment=0.5, range_max=30.0)


def test_scan_nulls_travel_as_no_hit_indices():
    body = SCAN.to_dict()
    assert body["ranges"] == [1.0, None, None, 2.5, None]
    message = codec.scan_msg(body)
    assert list(message.no_hit) == [1, 2, 4]
    assert grpc_service.scan_body(message) == body


def test_scan_defaults_stay_unset():
    message = codec.scan_msg(Scan([1.0, 2.0]).to_dict())
    assert not message.HasField("angle_increment") and not message.HasField("range_max")
    assert schemas.Scan.model_validate(grpc_service.scan_body(message)) == schemas.Scan(ranges=[1.0, 2.0])


@pytest.mark.parametrize("map_", ["map-id", GRID, IMAGE], ids=["map_id", "grid", "map_server"])
def test_plan_request_round_trip(map_):
    body = plan_body(
        map_,
        SCAN,
        Pose(1.0, 2.0, -0.5),
        num_samples=16,
        steps=3,
        seed=7,
        return_candidates=True,
        selection="scan",
    )
    decoded = grpc_service.plan_body(codec.plan_msg(body))
    assert schemas.PlanRequest.model_validate(decoded) == schemas.PlanRequest.model_validate(body)


def test_localize_request_round_trip_keeps_server_defaults():
    body = localize_body(GRID, [1.0, 2.0, 3.0], num_samples=8, steps=None, seed=None)
    decoded = grpc_service.localize_body(codec.localize_msg(body))
    assert "steps" not in decoded and "seed" not in decoded
    request = schemas.LocalizeRequest.model_validate(decoded)
    assert request == schemas.LocalizeRequest.model_validate({k: v for k, v in body.items() if v is not None})
    assert request.steps == 10


def test_replan_step_round_trip():
    body = replan_body([1.0, None], Odometry(0.1, -0.2, 0.3))
    decoded = grpc_service.replan_body(codec.step_msg(body).step)
    assert schemas.ReplanRequest.model_validate(decoded) == schemas.ReplanRequest.model_validate(body)
    assert "odometry" not in grpc_service.replan_body(codec.step_msg(replan_body([1.0])).step)


def test_bad_no_hit_index_is_refused():
    message = codec.scan_msg({"ranges": [1.0]})
    message.no_hit.append(5)
    with pytest.raises(grpc_service.RequestError, match="no_hit"):
        grpc_service.scan_body(message)


def test_response_round_trip():
    plan = {
        "path": [{"x": 0.0, "y": 1.0, "theta": 0.5}] * 3,
        "start": {"x": 0.0, "y": 1.0, "theta": 0.5},
        "collision_free": True,
        "candidates": [[{"x": 1.0, "y": 2.0, "theta": 3.0}]],
        "model": "joint@1",
        "timing_ms": {"total": 1.5},
        "modes": [
            {
                "x": 0.0,
                "y": 1.0,
                "theta": 0.5,
                "weight": 0.75,
                "spread": {"x": 0.25, "y": 0.5, "theta": 0.125},
            },
            {
                "x": 2.0,
                "y": 1.0,
                "theta": -0.5,
                "weight": 0.25,
                "spread": {"x": 0.5, "y": 0.25, "theta": 1.0},
            },
        ],
        "confidence": 0.75,
        "mode_paths": [[{"x": 0.0, "y": 1.0, "theta": 0.5}] * 3, [{"x": 2.0, "y": 1.0, "theta": -0.5}]],
        "degraded": {"steps": 3, "num_samples": 16},
    }
    assert codec.plan_dict(grpc_service.plan_msg(plan)) == plan
    localize = {
        "pose": plan["start"],
        "samples": [{"x": 1.0, "y": 2.0, "theta": 0.1, "density": 0.25}],
        "model": "localizer@1",
        "timing_ms": {"total": 2.0},
        "modes": plan["modes"][:1],
        "confidence": 1.0,
        "degraded": None,
    }
    assert codec.localize_dict(grpc_service.localize_msg(localize)) == localize
    replan = {
        **{k: plan[k] for k in ("path", "start", "collision_free", "timing_ms", "modes", "confidence")},
        "seq": 4,
        "warm_start": False,
        "distance_to_goal": 1.5,
        "arrived": True,
        "relocalized": True,
    }
    back = codec.replan_dict(grpc_service.replan_msg(replan, "abc", "joint@1"))
    assert {k: back[k] for k in replan} == replan and (back["session_id"], back["model"]) == (
        "abc",
        "joint@1",
    )


class FakeRpcError(grpc.RpcError):
    """grpc.RpcError's documented surface (code, details, trailing_metadata) for one failed call."""

    def __init__(self, code, details, metadata):
        self._code, self._details, self._metadata = code, details, metadata

    def code(self):
        return self._code

    def details(self):
        return self._details

    def trailing_metadata(self):
        return self._metadata


def test_rpc_error_maps_back_to_the_rest_status():
    too_large = codec.rpc_error(
        FakeRpcError(grpc.StatusCode.RESOURCE_EXHAUSTED, "big", (("diffnav-error-code", "too_large"),))
    )
    assert (too_large.status, too_large.code, too_large.retry_after) == (413, "too_large", None)
    busy = codec.rpc_error(
        FakeRpcError(
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "busy",
            (("diffnav-error-code", "overloaded"), ("retry-after", "2")),
        )
    )
    assert (busy.status, busy.retry_after, busy.grpc_status) == (429, 2.0, "RESOURCE_EXHAUSTED")
    bare = codec.rpc_error(FakeRpcError(grpc.StatusCode.UNAVAILABLE, "down", ()))
    assert (bare.status, bare.code) == (503, "unavailable")
