"""Regenerate the gRPC code from ``proto/lipsync/v1/lipsync.proto``: ``python -m lipsync.api.gen_proto``.

The generated modules land next to the .proto (``lipsync.api.proto.lipsync.v1``); protoc writes an
absolute ``from lipsync.v1 import ...`` that would look inside this package's top level, so it is
rewritten to a relative import.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

PROTO_ROOT = Path(__file__).resolve().parent / "proto"
PROTO = PROTO_ROOT / "lipsync" / "v1" / "lipsync.proto"


def generate() -> list[Path]:
    from grpc_tools import protoc  # dev dependency: only this command needs it

    args = [
        "grpc_tools.protoc",
        f"-I{PROTO_ROOT}",
        f"--python_out={PROTO_ROOT}",
        f"--pyi_out={PROTO_ROOT}",
        f"--grpc_python_out={PROTO_ROOT}",
        str(PROTO),
    ]
    if protoc.main(args) != 0:
        raise SystemExit(f"protoc failed on {PROTO}")
    out = sorted(PROTO.parent.glob("lipsync_pb2*.py*"))
    for path in out:
        text = path.read_text()
        fixed = re.sub(r"^from lipsync\.v1 import ", "from . import ", text, flags=re.M)
        if fixed != text:
            path.write_text(fixed)
    return out


def main() -> None:
    for path in generate():
        print(path.relative_to(PROTO_ROOT.parent), file=sys.stdout)


if __name__ == "__main__":
    main()
