"""Smoke check of a running lipsync server, standard library only (it runs against a wheel's venv
and a container alike): wait for /readyz, then one trajectory and one render request.

    python3 .ci/smoke.py http://127.0.0.1:8000 [--timeout 180]

Exit 0 when all three answer as they should, 1 with a message otherwise. Prints the time to ready
and to each answer.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import urllib.error
import urllib.request

PHONES = [{"phone": "pau", "start": 0.0, "end": 0.2}, {"phone": "m", "start": 0.2, "end": 0.28},
          {"phone": "aa", "start": 0.28, "end": 0.45}, {"phone": "pau", "start": 0.45, "end": 0.6}]


def _post(url: str, body: dict[str, object], timeout: float) -> tuple[int, str, bytes]:
    req = urllib.request.Request(url, json.dumps(body).encode(), {"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.headers.get("content-type", ""), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers.get("content-type", ""), exc.read()


def wait_ready(base: str, timeout: float, require: str = "clones,renderer") -> float:
    """Seconds until ``/readyz?require=...`` answered 200 (by default the renderer too: the smoke
    renders); raises TimeoutError with its last answer."""
    t0 = time.monotonic()
    last = "no answer"
    while time.monotonic() - t0 < timeout:
        try:
            with urllib.request.urlopen(f"{base}/readyz?require={require}", timeout=5) as r:
                if r.status == 200:
                    return time.monotonic() - t0
        except urllib.error.HTTPError as exc:
            last = f"{exc.code} {exc.read()[:300]!r}"
        except OSError as exc:
            last = repr(exc)
        time.sleep(0.5)
    raise TimeoutError(f"/readyz not 200 within {timeout:.0f} s: {last}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds to wait for /readyz")
    a = ap.parse_args(argv)
    base = a.url.rstrip("/")
    try:
        ready = wait_ready(base, a.timeout)
    except TimeoutError as exc:
        print(f"smoke: {exc}", file=sys.stderr)
        return 1
    print(f"smoke: ready (clones and renderer) after {ready:.1f} s")
    t0 = time.monotonic()
    status, ctype, body = _post(base + "/v1/trajectories", {"phones": PHONES}, 60)
    if status != 200 or not ctype.startswith("application/json") or not json.loads(body).get("frames"):
        print(f"smoke: /v1/trajectories answered {status} {ctype}: {body[:300]!r}", file=sys.stderr)
        return 1
    print(f"smoke: trajectory {len(json.loads(body)['frames'])} frames in {time.monotonic() - t0:.2f} s")
    t0 = time.monotonic()
    status, ctype, body = _post(base + "/v1/render", {"phones": PHONES, "size": 256}, 120)
    if status != 200 or ctype != "video/mp4" or body[4:8] != b"ftyp":
        print(f"smoke: /v1/render answered {status} {ctype}: {body[:300]!r}", file=sys.stderr)
        return 1
    print(f"smoke: render {len(body)} bytes of MP4 in {time.monotonic() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
