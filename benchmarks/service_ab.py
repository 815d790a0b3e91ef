"""Server CPU per request of two (or more) versions of the service, loaded in alternation.

    git worktree add /tmp/base main          # or any commit
    python benchmarks/service_ab.py /tmp/base/service service [--requests 2000] [--rounds 6]

On a shared machine the host's load moves a benchmark by ±30 % from one minute to the next, more than
most changes are worth. This starts one ``lipsync serve`` per source tree given (``PYTHONPATH`` set to
it; every server on the first CPU, the load generator on the second), then runs rounds in which every
server in turn gets the no-op and distinct 5-s trajectory requests (benchmarks/service.py's client and
bodies), reversing the order each round, so drift hits all versions alike. Prints, per version, the
median server CPU time per request of each phase and the median of the per-round throughput ratio
trajectories / no-op.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from service import closed_loop, cpu_seconds, free_port, raw_request, utterance, wait_ready  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trees", nargs="+", type=Path, help="directories holding the lipsync package")
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[1] / "models")
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--concurrency", type=int, default=8)
    args = ap.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    pin = len(cpus) >= 2
    servers: list[tuple[Path, subprocess.Popen[bytes], int]] = []
    try:
        for tree in args.trees:
            port = free_port()
            env = {**os.environ, "PYTHONPATH": str(tree.resolve()),
                   "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "osmesa")}
            proc = subprocess.Popen(
                [sys.executable, "-m", "lipsync.cli", "serve", "--models", str(args.models),
                 "--port", str(port), "--grpc-port", "-1", "--workers", "1", "--log-level", "warning"],
                env=env, preexec_fn=(lambda: os.sched_setaffinity(0, {cpus[0]})) if pin else None)
            servers.append((tree, proc, port))
        if pin:
            os.sched_setaffinity(0, {cpus[1]})
        speaker = [wait_ready(port) for _, _, port in servers][0]
        seeds = iter(range(10**9))
        n, c = args.requests, args.concurrency

        def distinct(k: int) -> list[bytes]:
            out = []
            for _ in range(k):
                body = {"speaker": speaker, "phones": utterance(5.0, next(seeds))}
                out.append(raw_request("POST", "/v1/trajectories", json.dumps(body).encode()))
            return out

        noop = raw_request("GET", "/v1/noop")
        for _, _, port in servers:  # warm-up
            asyncio.run(closed_loop(port, distinct(300), 300, c))
            asyncio.run(closed_loop(port, noop, 300, c))
        cpu: dict[tuple[int, str], list[float]] = {}
        rps: dict[tuple[int, str], list[float]] = {}
        for r in range(args.rounds):
            order = list(enumerate(servers))
            for i, (_, proc, port) in order if r % 2 == 0 else order[::-1]:
                for phase in ("noop", "distinct"):
                    raws = noop if phase == "noop" else distinct(n)
                    s0 = cpu_seconds(proc.pid)
                    rps.setdefault((i, phase), []).append(asyncio.run(closed_loop(port, raws, n, c))[0])
                    cpu.setdefault((i, phase), []).append((cpu_seconds(proc.pid) - s0) / n)
        print(f"{n} requests x {args.rounds} rounds per phase and version, {c} connections, "
              + (f"servers on CPU {cpus[0]}, load generator on CPU {cpus[1]}" if pin else "unpinned"))
        for i, (tree, _, _) in enumerate(servers):
            ratio = np.median([a / b for a, b in zip(rps[(i, "distinct")], rps[(i, "noop")], strict=True)])
            rounds = ", ".join(f"{1e3 * x:.3f}" for x in cpu[(i, "distinct")])
            noop_ms = 1e3 * np.median(cpu[(i, "noop")])
            print(f"{str(tree):40s} server CPU per request: no-op {noop_ms:.3f} ms, "
                  f"distinct 5-s utterance {1e3 * np.median(cpu[(i, 'distinct')]):.3f} ms [{rounds}]; "
                  f"throughput {100 * ratio:.0f} % of the no-op")
    finally:
        for _, proc, _ in servers:
            proc.terminate()
        for _, proc, _ in servers:
            proc.wait(60)


if __name__ == "__main__":
    main()
