"""validate_segments' whole-array fast path gives the same answers as its per-segment loop."""

from __future__ import annotations

import numpy as np
import pytest


def _faults(segs: list, **kw: object) -> list | None:
    from lipsync.errors import InvalidInput
    from lipsync.segments import validate_segments

    try:
        validate_segments(segs, **kw)  # type: ignore[arg-type]
    except InvalidInput as exc:
        return [(e.field, e.reason) for e in exc.errors]
    return None


def test_validate_segments_fast_path_agrees_with_the_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    import lipsync.segments as seg_mod
    from lipsync.segments import Segment

    rng = np.random.default_rng(5)
    specials = [0.0, -0.1, float("nan"), float("inf"), 1e-7]
    n_valid = n_faulty = 0
    for trial in range(400):
        n = int(rng.integers(1, 8))
        edges = np.cumsum(rng.uniform(0.0, 0.2, size=2 * n))
        starts, ends = edges[0::2].copy(), edges[1::2].copy()
        if trial % 2:  # a fault or an edge case somewhere
            i = int(rng.integers(n))
            which = int(rng.integers(4))
            if which == 0:
                starts[i] = specials[int(rng.integers(len(specials)))]
            elif which == 1:
                ends[i] = starts[i] - float(rng.uniform(-1e-6, 0.1))
            elif which == 2 and i > 0:
                starts[i] = ends[i - 1] - float(rng.choice([5e-7, 2e-6, 0.05]))
            else:
                ends[i] = specials[int(rng.integers(len(specials)))]
        segs = [Segment("a", float(a), float(b)) for a, b in zip(starts, ends, strict=True)]
        kw = dict(max_duration=float(rng.choice([0.5, 100.0])), max_phones=int(rng.choice([3, 100])),
                  contiguous=bool(trial % 3 == 0))
        fast = _faults(segs, **kw)
        with monkeypatch.context() as m:
            m.setattr(seg_mod, "_all_valid", lambda *a, **k: False)
            slow = _faults(segs, **kw)
        assert fast == slow, (segs, kw)
        n_valid += slow is None
        n_faulty += slow is not None
    assert n_valid > 50 and n_faulty > 50
