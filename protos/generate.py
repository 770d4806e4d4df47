"""Regenerate the Python gRPC stubs in server/proto/ and client/diffnav_client/proto/.

Both packages ship their own copy (the client installs without the server). The stubs are
generated from protos/ with grpcio-tools and their cross-module import made relative, so
they load as `diffnav_server.proto` and `diffnav_client.proto` alike.

    python protos/generate.py          # rewrite both copies
    python protos/generate.py --check  # exit 1 when a committed copy is out of date
"""

import argparse
import pathlib
import sys
import tempfile

PROTO_ROOT = pathlib.Path(__file__).resolve().parent
REPO = PROTO_ROOT.parent
PROTO = "diffnav/v1/diffnav.proto"
TARGETS = (REPO / "server" / "proto", REPO / "client" / "diffnav_client" / "proto")
INIT = '"""Generated gRPC stubs of protos/diffnav/v1/diffnav.proto (protos/generate.py; do not edit)."""\n'


def generate_stubs() -> dict[str, str]:
    """Run protoc on the proto and return {file name: text} of the stub package."""
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory() as out:
        args = [
            "protoc",
            f"-I{PROTO_ROOT}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            f"--grpc_python_out={out}",
            str(PROTO_ROOT / PROTO),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"protoc failed on {PROTO}")
        generated = pathlib.Path(out) / "diffnav" / "v1"
        files = {p.name: p.read_text() for p in sorted(generated.glob("diffnav_pb2*"))}
    files["diffnav_pb2_grpc.py"] = files["diffnav_pb2_grpc.py"].replace(
        "from diffnav.v1 import diffnav_pb2", "from . import diffnav_pb2"
    )
    files["__init__.py"] = INIT
    return files


def stale_targets(files: dict[str, str]) -> list[pathlib.Path]:
    """The stub files whose committed text differs from `files`."""
    stale = []
    for target in TARGETS:
        for name, text in files.items():
            path = target / name
            if not path.exists() or path.read_text() != text:
                stale.append(path)
    return stale


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check", action="store_true", help="only check that the committed stubs are current"
    )
    args = parser.parse_args()
    files = generate_stubs()
    if args.check:
        stale = stale_targets(files)
        for path in stale:
            print(f"out of date: {path.relative_to(REPO)}", file=sys.stderr)
        return 1 if stale else 0
    for target in TARGETS:
        target.mkdir(parents=True, exist_ok=True)
        for name, text in files.items():
            (target / name).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
