"""Regenerate the protobuf / gRPC Python modules from ``proto/`` (``make proto``).

``proto/graspd/v1/graspd.proto`` is the wire contract. protoc writes
``graspd/v1/graspd_pb2*.py`` whose imports assume ``proto/`` is on sys.path; we
flatten them into the ``service.proto`` package and rewrite that one import, so
``from service.proto import graspd_pb2`` works from an installed package. The
generated files are committed; ``tests/test_proto_gen.py`` regenerates them into
a temporary folder and checks they are identical.

Usage: ``python -m service.proto.generate [--out DIR]`` (default: service/proto).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

from grpc_tools import protoc  # dev extra: only `make proto` and its test import this module

REPO_ROOT = Path(__file__).resolve().parents[2]
PROTO_ROOT = REPO_ROOT / "proto"
PROTO_FILE = "graspd/v1/graspd.proto"
DEFAULT_OUT = REPO_ROOT / "service" / "proto"
GENERATED = ("graspd_pb2.py", "graspd_pb2.pyi", "graspd_pb2_grpc.py")
PACKAGE = "service.proto"


def generate(out_dir: Path) -> list[Path]:
    """Run protoc (grpcio-tools) and write the flattened modules into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        include = Path(protoc.__file__).parent / "_proto"
        args = [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{include}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(PROTO_ROOT / PROTO_FILE),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"protoc failed on {PROTO_FILE}")
        written = []
        for name in GENERATED:
            text = (Path(tmp) / "graspd" / "v1" / name).read_text()
            text = re.sub(r"^from graspd\.v1 import ", f"from {PACKAGE} import ", text, flags=re.MULTILINE)
            target = out_dir / name
            target.write_text(text)
            written.append(target)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m service.proto.generate", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: service/proto)")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
