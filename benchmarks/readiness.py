"""Time to ready of `lipsync serve`, by capability: from the process's start until ``/readyz``
(the clones: trajectories served) and ``/readyz?require=clones,renderer`` (a render worker up)
answer 200, and until the first trajectory answer. Targets (issue 18, 2 cores): trajectories
<= 5 s, renderer <= 15 s.

    python3 benchmarks/readiness.py [--runs 2] [--models models] [--workers 1]

The first run starts with an empty NUMBA_CACHE_DIR (a container's fresh /tmp: the synthesis
kernels compile), the later ones with the cache it left (a restart, or an image that ships it).
Prints the machine's load average: the 2 cores are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHONES = [{"phone": "pau", "start": 0.0, "end": 0.2}, {"phone": "m", "start": 0.2, "end": 0.3},
          {"phone": "aa", "start": 0.3, "end": 0.5}, {"phone": "pau", "start": 0.5, "end": 0.6}]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _status(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=2) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return exc.code
    except OSError:
        return 0


def one_run(models: Path, workers: int, cache: Path, timeout: float = 180.0) -> dict[str, float]:
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "LIPSYNC_MODELS": str(models),
           "LIPSYNC_PORT": str(port), "LIPSYNC_GRPC_PORT": str(_free_port()), "LIPSYNC_HOST": "127.0.0.1",
           "LIPSYNC_WORKERS": str(workers)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # bytecode cached, as an install has it (cli_startup.py)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "lipsync.cli", "serve"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out: dict[str, float] = {}
    try:
        while time.perf_counter() - t0 < timeout and len(out) < 3:
            if "trajectories" not in out and _status(base + "/readyz") == 200:
                out["trajectories"] = time.perf_counter() - t0
                body = json.dumps({"phones": PHONES}).encode()
                req = urllib.request.Request(base + "/v1/trajectories", body,
                                             {"content-type": "application/json"})
                with urllib.request.urlopen(req, timeout=10) as r:
                    r.read()
                out["first trajectory"] = time.perf_counter() - t0
            if "renderer" not in out and _status(base + "/readyz?require=clones,renderer") == 200:
                out["renderer"] = time.perf_counter() - t0
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    print(f"cpus={os.cpu_count()} load={os.getloadavg()} models={args.models} workers={args.workers}")
    with tempfile.TemporaryDirectory(prefix="lipsync-ready-") as tmp:
        for i in range(args.runs):
            r = one_run(args.models, args.workers, Path(tmp) / "numba")
            cache = "empty numba cache" if i == 0 else "numba cache kept"
            figures = ", ".join(f"{k} {v:.1f} s" for k, v in r.items())
            print(f"run {i + 1} ({cache}): {figures or 'never ready'}  [targets: trajectories <= 5 s, "
                  f"renderer <= 15 s]")
    print(f"load={os.getloadavg()}")


if __name__ == "__main__":
    main()
