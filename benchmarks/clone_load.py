"""Load time and size of a clone (the issue's budget: under 1 s and under 20 MB), and the time of its
semantic checks.

    python benchmarks/clone_load.py models/jd3 [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("clone", nargs="?", default="models/jd3")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from lipsync.clone import load_clone

    root = Path(args.clone)
    size = sum(p.stat().st_size for p in root.iterdir() if p.is_file())
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        load_clone(root)  # verify=True: checksums, shapes, dtypes, then every component
        times.append(time.perf_counter() - t0)
    print(f"{root}: {size / 1e6:.2f} MB; load_clone (verified) median {statistics.median(times):.3f} s, "
          f"max {max(times):.3f} s over {args.repeat} loads")
    # the share of the semantic checks (lipsync.clone.checks) in that, on arrays already in memory
    from lipsync.bundle import read_bundle
    from lipsync.clone.checks import array_faults, manifest_faults

    manifest, files = read_bundle(root)
    checks = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        manifest_faults(manifest)
        array_faults(manifest, files)
        checks.append(time.perf_counter() - t0)
    print(f"semantic checks median {1e3 * statistics.median(checks):.1f} ms")


if __name__ == "__main__":
    main()
