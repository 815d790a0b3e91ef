"""Motion-capture test inputs: twelve markers moving as jaw, lips and larynx (with a small head
nod the import removes), written as C3D (the c3d package's Writer) or CSV, with HTK labels; used by
the clone's mocap tests and the CLI's import-mocap tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NAMES = ["CHIN", "JAWL", "JAWR", "ULIP", "LLIP", "LCOR", "RCOR", "LARX", "NOSE", "FHD", "LTMP", "RTMP"]
REST = np.array(
    [
        [0, -45, 5],
        [-50, -30, -30],
        [50, -30, -30],
        [0, 9, 12],
        [0, -10, 11],
        [-24, 0, 5],
        [24, 0, 5],
        [0, -90, -30],
        [0, 34, 24],
        [0, 60, 12],
        [-70, 20, -30],
        [70, 20, -30],
    ],
    dtype=float,
)
REGIONS = {
    "chin": ["CHIN"],
    "jaw_line": ["JAWL", "JAWR", "CHIN"],
    "lips": ["ULIP", "LLIP", "LCOR", "RCOR"],
    "upper_lip": ["ULIP"],
    "lower_lip": ["LLIP"],
    "larynx": ["LARX"],
    "head": ["NOSE", "FHD", "LTMP", "RTMP"],
}
SPEC = [
    {"name": "jaw1", "regions": ["chin", "jaw_line"], "axes": "xyz", "sign": {"axis": "y", "direction": -1}},
    {"name": "lips1", "regions": ["lips"], "axes": "xyz", "sign": {"axis": "z", "direction": 1}},
    {"name": "lar1", "regions": ["larynx"], "axes": "xyz", "sign": {"axis": "y", "direction": 1}},
]


def motion(n: int, rate: float, seed: int) -> np.ndarray:
    """(n, 12, 3): jaw opening, lip protrusion and larynx movement, slow sinusoids, plus a small
    head rotation (which the import removes with the head markers)."""
    t = np.arange(n) / rate
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 6, 3)
    jaw = 4 * (1 + np.sin(2 * np.pi * 2.1 * t + ph[0]))
    pro = 3 * np.sin(2 * np.pi * 1.3 * t + ph[1])
    lar = 5 * np.sin(2 * np.pi * 0.7 * t + ph[2])
    pts = np.repeat(REST[None], n, axis=0)
    pts[:, [0, 1, 2], 1] -= jaw[:, None] * np.array([1.0, 0.5, 0.5])
    pts[:, 4, 1] -= 0.7 * jaw
    pts[:, [3, 4], 2] += pro[:, None]
    pts[:, [5, 6], 0] += pro[:, None] * np.array([0.5, -0.5])
    pts[:, 7, 1] += lar
    a = np.deg2rad(2.0) * np.sin(2 * np.pi * 0.3 * t)  # head nod about x
    c, s = np.cos(a), np.sin(a)
    y, z = pts[..., 1].copy(), pts[..., 2].copy()
    pts[..., 1] = c[:, None] * y - s[:, None] * z
    pts[..., 2] = s[:, None] * y + c[:, None] * z
    return pts


def labels(duration: float) -> str:
    phones = ["pau", "m", "aa", "p", "uw", "l", "iy", "pau"]
    edges = np.linspace(0, duration, len(phones) + 1)
    return "".join(
        f"{round(a * 1e7)} {round(b * 1e7)} {p}\n"
        for p, a, b in zip(phones, edges[:-1], edges[1:], strict=True)
    )


def write_c3d(path: Path, pts: np.ndarray, rate: float, invalid: tuple[int, int] | None = None) -> None:
    import c3d  # optional test dependency: callers importorskip it

    w = c3d.Writer(point_rate=rate)
    w.set_point_labels(NAMES)
    frames = []
    for k, frame in enumerate(pts):
        arr = np.zeros((len(NAMES), 5), dtype=np.float32)
        arr[:, :3] = frame
        if invalid is not None and k == invalid[0]:
            arr[invalid[1], 3] = -1.0
        frames.append((arr, np.zeros((0, 0), dtype=np.float32)))
    w.add_frames(frames)
    with open(path, "wb") as f:
        w.write(f)


def write_csv(path: Path, pts: np.ndarray, rate: float) -> None:
    cols = ["time"] + [f"{n}_{a}" for n in NAMES for a in "xyz"]
    rows = [",".join(cols)]
    for k, frame in enumerate(pts):
        rows.append(",".join([f"{k / rate:.6f}"] + [f"{v:.5f}" for v in frame.ravel()]))
    path.write_text("\n".join(rows) + "\n")


def write_mocap_inputs(root: Path) -> Path:
    """Two 1-s C3D captures with their labels in ``root/in`` and ``root/regions.json``; returns
    ``root/in`` (the CLI tests' import-mocap input)."""
    src = root / "in"
    src.mkdir()
    for k in range(2):
        write_c3d(src / f"u{k}.c3d", motion(100, 100.0, k), 100.0)
        (src / f"u{k}.lab").write_text(labels(1.0))
    (root / "regions.json").write_text(json.dumps(REGIONS))
    return src
