"""The committed gRPC stubs (server and client copies) are what protos/generate.py makes now."""

import importlib.util
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def load_generator():
    spec = importlib.util.spec_from_file_location("protos_generate", REPO / "protos" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_stubs_are_up_to_date():
    generate = load_generator()
    files = generate.generate_stubs()
    assert {"diffnav_pb2.py", "diffnav_pb2_grpc.py", "__init__.py"} <= set(files)
    assert generate.stale_targets(files) == [], "run: python protos/generate.py"


def test_stale_stub_is_detected(tmp_path, monkeypatch):
    generate = load_generator()
    files = generate.generate_stubs()
    copy = tmp_path / "proto"
    copy.mkdir()
    for name, text in files.items():
        (copy / name).write_text(text)
    monkeypatch.setattr(generate, "TARGETS", (copy,))
    assert generate.stale_targets(files) == []
    (copy / "diffnav_pb2.py").write_text(files["diffnav_pb2.py"] + "# edited\n")
    assert generate.stale_targets(files) == [copy / "diffnav_pb2.py"]


def test_both_copies_describe_one_service():
    from diffnav_client.proto import diffnav_pb2 as client_pb
    from diffnav_server.proto import diffnav_pb2 as server_pb

    service = server_pb.DESCRIPTOR.services_by_name["Navigation"]
    assert service.full_name == "diffnav.v1.Navigation"
    assert [m.name for m in service.methods] == [
        "PutMap",
        "GetMap",
        "DeleteMap",
        "Localize",
        "Plan",
        "ListModels",
        "ListReplicas",
        "Replan",
    ]
    replan = service.methods_by_name["Replan"]
    assert replan.client_streaming and replan.server_streaming
    assert client_pb.DESCRIPTOR.serialized_pb == server_pb.DESCRIPTOR.serialized_pb
