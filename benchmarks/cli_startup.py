"""Wall time of `lipsync render` and `lipsync say` run as processes, start-up included, against the
utterance's duration (the target: under 1x real time for a 5-s utterance at 512 px).

    python3 benchmarks/cli_startup.py [--runs 3] [--size 512] [--model models/jd3]

Each command runs ``--runs`` times with the numba cache the commands share (NUMBA_CACHE_DIR, a fresh
folder: the first run compiles the synthesis kernels into it and the later ones load them, as an
installed package's second and later runs do), and Python's bytecode cache on (the first run
writes what a wheel's install would have compiled). The utterance is made once by Festival; `render` gets
its labels (HTK) and WAV, `say` its text. Prints the machine's load average: 2 shared cores. The CPU
seconds (user + sys of the command and its children) bound what the wall would be on an idle
machine: the work runs on up to two cores at once (GL thread, main thread, ffmpeg).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TEXT = "The lack of employment ensures that the poor earn less than the rest of the town."


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(cmd: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """Wall and CPU seconds (user + sys of the command and its children: ffmpeg, Festival) and
    the command's last line on stderr."""
    c0, t0 = _cpu(), time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:4])} ... exited {p.returncode}: {p.stderr[-800:]}")
    return wall, cpu, p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--model", type=Path, default=None, help="clone directory (default: the CLI's)")
    args = ap.parse_args()

    from lipsync import labels, tts

    with tempfile.TemporaryDirectory(prefix="lipsync-cli-bench-") as tmp:
        work = Path(tmp)
        speech = tts.festival(TEXT, work / "utt.wav")
        (work / "utt.lab").write_text(labels.write_htk(speech.segments))
        dur = speech.duration
        env = {**os.environ, "NUMBA_CACHE_DIR": str(work / "numba")}
        # Bytecode as an installed package has it (pip compiles it at install): with
        # PYTHONDONTWRITEBYTECODE set, as on these machines, every run of a source checkout compiled
        # lipsync's modules again (~0.2-0.3 s CPU on the 2-core host). The first run writes it.
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        lipsync = [sys.executable, "-m", "lipsync.cli"]
        model = ["--model", str(args.model)] if args.model else []
        common = ["--size", str(args.size), *model]
        cmds = {
            "render": [*lipsync, "render", str(work / "utt.lab"), "--audio", str(work / "utt.wav"),
                       "-o", str(work / "r.mp4"), *common],
            "say": [*lipsync, "say", TEXT, "-o", str(work / "s.mp4"), *common],
        }
        print(f"cpus={os.cpu_count()} load={os.getloadavg()} utterance {dur:.2f} s, {args.size} px, "
              f"{args.runs} runs each")
        for name, cmd in cmds.items():
            walls = []
            for i in range(args.runs):
                wall, cpu, last = _run(cmd, env)
                walls.append(wall)
                print(f"  {name} run {i + 1}: {wall:.2f} s wall = {wall / dur:.2f}x real time, "
                      f"{cpu:.2f} s CPU ({cpu / dur:.2f}x)   [{last}]")
            later = walls[1:] or walls
            print(f"{name}: first {walls[0]:.2f} s ({walls[0] / dur:.2f}x), later median "
                  f"{statistics.median(later):.2f} s ({statistics.median(later) / dur:.2f}x real time)")
        print(f"load={os.getloadavg()}")


if __name__ == "__main__":
    main()
