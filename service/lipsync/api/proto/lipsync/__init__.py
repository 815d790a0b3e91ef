"""Generated gRPC code (python -m lipsync.api.gen_proto)."""
