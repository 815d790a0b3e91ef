"""Soak benchmark of the hostile clients of issue 19, at the issue's full scale:

    python3 benchmarks/hostile.py [--models DIR] [--only 1,2,...] [--timeouts 5]

Starts ``lipsync serve`` (models/jd3, else a tiny synthetic clone; render workers off) on loopback
and runs each attack in turn (``tests/hostile_support.py``, the code ``tests/api/test_hostile.py`` runs
small), printing what the service did (statuses, the largest error answer, cut streams) and the
latency of ``/healthz`` and of a small trajectory request (4 phones) measured meanwhile on their own
connections. Attack 12 (SIGTERM) runs last and stops the server. The attacks run in a thread at
nice ``--attacker-nice`` (10): they stand for clients on other machines, whose CPU (building
and reading tens of MB of JSON, gunzipping answers) would otherwise be counted, on these 2 shared
cores, as the server's latency; ``--attacker-nice 0`` measures the machine with both on it.
Every attack is bounded in count and time; the whole run takes about two minutes. The idle, send
and header timeouts are shortened to ``--timeouts`` seconds (their defaults are 30, 30 and 10 s:
docs/service.md) so that the waits for them stay short; every other limit is the default.

Attacks 10 and 11 (render-pool health, temp dir) are not run here (workers off): they are tests
(``tests/api/test_hostile.py::test_10_...``, ``tests/core/test_limits.py``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hostile_support import (  # noqa: E402
    Outcome,
    Probe,
    Server,
    a1_cost,
    a2_grpc_unread,
    a3_live_streams,
    a4_unread_answers,
    a5_slow_headers,
    a6_error_bodies,
    a7_large_body,
    a8_decode_faults,
    a9_wav,
    a12_sigterm,
)

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--only", default="1,2,3,4,5,6,7,8,9,12", help="attacks to run (issue 19's numbers)")
    ap.add_argument("--timeouts", type=float, default=5.0, help="idle, send and header timeouts (s)")
    ap.add_argument("--attacker-nice", type=int, default=10, help="CPU priority of the attacks (0-19)")
    args = ap.parse_args()
    only = {int(x) for x in args.only.split(",")}
    with tempfile.TemporaryDirectory() as tmp:
        models = args.models
        if models is None:
            default = ROOT / "models"
            if (default / "jd3" / "manifest.json").is_file():
                models = default
            else:
                from service_support import build_tiny_clone

                models = Path(tmp) / "models"
                build_tiny_clone(models / "tiny")
        t = f"{args.timeouts:g}"
        env = {
            "LIPSYNC_SEND_TIMEOUT": t,
            "LIPSYNC_STREAM_IDLE_TIMEOUT": t,
            "LIPSYNC_HEADER_TIMEOUT": t,
            "LIPSYNC_BODY_TIMEOUT": t,
        }
        srv = Server(models, env)
        print(f"lipsync serve --models {models} (workers 0), limits: defaults but {env}", flush=True)
        wait = args.timeouts + 2
        attacks = {
            # 8 x the longest utterance at the highest Oculus rate the default budget admits
            1: lambda: a1_cost(srv, 5000, 8, rate=140.0, over_target="oculus"),
            2: lambda: a2_grpc_unread(srv, 16, wait=wait),
            3: lambda: a3_live_streams(srv, 80),
            # the largest answer the default budget admits: 120 s at 1,000 Hz as parameters (6 MB)
            4: lambda: a4_unread_answers(srv, 40, 120.0, wait=wait, target="parameters"),
            5: lambda: a5_slow_headers(srv, 1100),
            6: lambda: a6_error_bodies(srv, 1_000_000, 10),
            7: lambda: a7_large_body(srv, 580_000),  # 29 MB: under the 32-MB body limit, over the text limit
            # over in milliseconds: repeated for 2 s, so that the probes measure something meanwhile
            8: lambda: repeated(lambda: a8_decode_faults(srv, 5000), 2.0),
            9: lambda: repeated(lambda: a9_wav(srv), 2.0),
        }
        try:
            with Probe(srv.url) as idle:
                time.sleep(2)
            print(f"idle:  {idle.summary()}", flush=True)
            for n, attack in attacks.items():
                if n not in only:
                    continue
                t0 = time.monotonic()
                with Probe(srv.url) as p:
                    out = attacking(attack, args.attacker_nice)
                print(
                    f"{out.line()}  [{time.monotonic() - t0:.1f} s]\n   meanwhile: {p.summary()}", flush=True
                )
            if 12 in only:
                out = a12_sigterm(srv)
                print(out.line(), flush=True)
        finally:
            srv.stop(wait=40)


def repeated(attack: Callable[[], Outcome], seconds: float) -> Outcome:
    """``attack()`` again and again for ``seconds``: statuses summed, the largest answer, the notes
    of the first run."""
    t0 = time.monotonic()
    total = attack()
    runs = 1
    while time.monotonic() - t0 < seconds:
        more = attack()
        total.statuses.update(more.statuses)
        total.largest_body = max(total.largest_body, more.largest_body)
        total.cut_streams += more.cut_streams
        runs += 1
    total.notes.append(f"{runs} runs in {time.monotonic() - t0:.1f} s")
    return total


def attacking(attack: Callable[[], Outcome], nice: int) -> Outcome:
    """``attack()`` in a thread at CPU priority ``nice`` (Linux: the threads it starts inherit it)."""
    from concurrent.futures import ThreadPoolExecutor

    from lipsync.core.budget import lower_priority

    def run() -> Outcome:
        lower_priority(nice)
        return attack()

    with ThreadPoolExecutor(1, thread_name_prefix="attacker") as ex:
        return ex.submit(run).result()


if __name__ == "__main__":
    main()
