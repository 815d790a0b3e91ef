"""Regenerate the gRPC code from ``proto/lipsync/v1/lipsync.proto``: ``python -m lipsync.api.gen_proto``.

The generated modules land next to the .proto (``lipsync.api.proto.lipsync.v1``); protoc writes an
absolute ``from lipsync.v1 import ...`` that would look inside this package's top level, so it is
rewritten to a relative import.

``generate(out_root)`` writes elsewhere (the tests compare a fresh generation with the committed code
without touching the source tree); ``descriptor_set()`` compiles the .proto to its
``FileDescriptorProto``, the generator-independent meaning of the code (messages, fields, services).
The code is generated with the grpcio-tools version pinned in ``constraints.txt``: the generated
``GRPC_GENERATED_VERSION`` names it, and the runtime refuses an older grpcio.
"""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path
from typing import Any

PROTO_ROOT = Path(__file__).resolve().parent / "proto"
PROTO = PROTO_ROOT / "lipsync" / "v1" / "lipsync.proto"
GENERATED = ("lipsync_pb2.py", "lipsync_pb2.pyi", "lipsync_pb2_grpc.py")


def _protoc(*outputs: str) -> None:
    from grpc_tools import protoc  # dev dependency: only this command and the tests need it

    if protoc.main(["grpc_tools.protoc", f"-I{PROTO_ROOT}", *outputs, str(PROTO)]) != 0:
        raise SystemExit(f"protoc failed on {PROTO}")


def generate(out_root: Path = PROTO_ROOT) -> list[Path]:
    """Write the generated modules under ``out_root/lipsync/v1/``; returns their paths."""
    (out_root / "lipsync" / "v1").mkdir(parents=True, exist_ok=True)
    _protoc(f"--python_out={out_root}", f"--pyi_out={out_root}", f"--grpc_python_out={out_root}")
    out = [out_root / "lipsync" / "v1" / name for name in GENERATED]
    for path in out:
        text = path.read_text()
        fixed = re.sub(r"^from lipsync\.v1 import ", "from . import ", text, flags=re.M)
        if fixed != text:
            path.write_text(fixed)
    return out


def descriptor_set() -> Any:
    """The .proto compiled by the installed protoc: a ``FileDescriptorProto``."""
    from google.protobuf import descriptor_pb2

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "lipsync.desc"
        _protoc(f"--descriptor_set_out={out}")
        fds = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes())
    (proto,) = fds.file
    return without_json_names(proto)


def without_json_names(proto: Any) -> Any:
    """``proto`` with every field's ``json_name`` cleared: protoc fills it in a descriptor set, the
    runtime's ``CopyToProto`` leaves it out, and it is derived from the field name either way."""
    stack = list(proto.message_type)
    while stack:
        message = stack.pop()
        for field in (*message.field, *message.extension):
            field.ClearField("json_name")
        stack.extend(message.nested_type)
    return proto


def tools_version() -> str:
    """The installed grpcio-tools version (the version the generated code would name)."""
    from importlib.metadata import version

    return version("grpcio-tools")


def main() -> None:
    for path in generate():
        print(path.relative_to(PROTO_ROOT.parent), file=sys.stdout)


if __name__ == "__main__":
    main()
