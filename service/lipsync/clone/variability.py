"""Between-token variability of the virtual speaker (recipe v2): a person never says a sentence the
same way twice, VocalTractLab always does. Seeded and reproducible: every draw comes from
``numpy.random.default_rng([seed, crc32(utterance id)])``.

=====================  ======================================  =====================================
what                   how                                     magnitude (default :class:`Variability`)
=====================  ======================================  =====================================
speaking rate          Festival's ``Duration_Stretch`` per      log-normal, sd 0.07 (about +-7 % of
                       utterance (audio and segments)           duration; within-speaker rate varies
                                                                by 10-20 % across utterances, Miller,
                                                                Grosjean & Lomanto 1984)
gesture timing         every interior gesture boundary of the   utterance shift sd 8 ms + boundary sd
                       lip, tongue-tip, tongue-body and vowel   12 ms (token sd of movement onsets
                       tiers moves (consonant tiers share an    relative to acoustic landmarks of
                       utterance-level shift)                   10-20 ms, Loefqvist & Gracco 1997)
articulation speed     every gesture's time constant scaled     utterance log-sd 0.15, gesture log-sd
                       (utterance factor x gesture factor);     0.08 (peak velocities vary by 10-30 %
                       the visible channels' too                across tokens, Tasko & McClean 2004)
target undershoot      per-token gain of the visible targets    log-normal, sd 0.10, about a neutral
                       about a neutral posture                  posture; plus the duration-dependent
                                                                undershoot of the dynamics (Lindblom
                                                                1963)
=====================  ======================================  =====================================

Pure: XML text in, XML text out; no VocalTractLab here.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: Gestural-score tiers whose timing varies (the others drive VTL's audio, which is not used).
TIMED_TIERS = ("lip-gestures", "tongue-tip-gestures", "tongue-body-gestures", "vowel-gestures")
CONSONANT_TIERS = ("lip-gestures", "tongue-tip-gestures", "tongue-body-gestures")
#: Shortest gesture after a perturbation (s).
MIN_GESTURE_S = 0.01


@dataclass(frozen=True)
class Variability:
    """Magnitudes of the between-token variability (see the module table); all zero = VTL's
    deterministic speaker."""

    rate_sd: float = 0.07
    timing_utterance_sd_s: float = 0.008
    timing_sd_s: float = 0.012
    speed_sd: float = 0.15
    speed_gesture_sd: float = 0.08
    undershoot_sd: float = 0.10

    @classmethod
    def none(cls) -> Variability:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def rng_for(seed: int, uid: str) -> np.random.Generator:
    """The generator of one utterance: reproducible for (seed, id), independent across ids."""
    return np.random.default_rng([int(seed), zlib.crc32(uid.encode())])


@dataclass(frozen=True)
class UtteranceDraw:
    """One utterance's draws: ``rate`` (duration scale, > 1 slower), ``speed`` (time-constant scale,
    > 1 slower movements), ``shift_s`` (consonant-gesture shift), ``seed``."""

    rate: float
    speed: float
    shift_s: float
    seed: int
    uid: str

    def rng(self, stream: int) -> np.random.Generator:
        """A further generator for ``stream`` (1: the gestural score, 2: the visible targets)."""
        return np.random.default_rng([self.seed, zlib.crc32(self.uid.encode()), stream])


def draw_utterance(seed: int, uid: str, var: Variability) -> UtteranceDraw:
    r = rng_for(seed, uid)
    z = r.standard_normal(3)
    return UtteranceDraw(
        rate=float(np.exp(var.rate_sd * z[0])),
        speed=float(np.exp(var.speed_sd * z[1])),
        shift_s=float(var.timing_utterance_sd_s * z[2]),
        seed=int(seed),
        uid=uid,
    )


def perturb_boundaries(
    durations: np.ndarray, offsets: np.ndarray, min_s: float = MIN_GESTURE_S
) -> np.ndarray:
    """New durations (J,) after moving the J-1 interior boundaries of consecutive gestures of
    ``durations`` (J,) by ``offsets`` (J-1,) s; the total is kept and no gesture gets shorter than
    ``min_s`` (or its own duration, when that is already shorter)."""
    d = np.asarray(durations, dtype=np.float64)
    if len(d) < 2:
        return d.copy()
    b = np.cumsum(d)[:-1] + np.asarray(offsets, dtype=np.float64)
    total = float(d.sum())
    lo_gap = np.minimum(d, min_s)
    edges = np.concatenate([[0.0], b, [total]])
    # forward pass: each boundary at least lo_gap after the previous; backward: before the end.
    for i in range(1, len(edges) - 1):
        edges[i] = max(edges[i], edges[i - 1] + lo_gap[i - 1])
    for i in range(len(edges) - 2, 0, -1):
        edges[i] = min(edges[i], edges[i + 1] - lo_gap[i])
    return np.diff(edges)


def perturb_score(xml: str, draw: UtteranceDraw, var: Variability) -> str:
    """A varied gestural score (VTL XML text): boundary timing and time constants of the
    :data:`TIMED_TIERS` perturbed by ``draw`` and ``var`` (see the module table)."""
    root = ET.fromstring(xml)
    rng = draw.rng(1)
    for seq in root.iter("gesture_sequence"):
        tier = seq.get("type", "")
        if tier not in TIMED_TIERS:
            continue
        gs = list(seq.iter("gesture"))
        if not gs:
            continue
        d = np.array([float(g.get("duration_s", "0")) for g in gs])
        shift = draw.shift_s if tier in CONSONANT_TIERS else 0.0
        off = shift + var.timing_sd_s * rng.standard_normal(len(gs) - 1) if len(gs) > 1 else np.zeros(0)
        nd = perturb_boundaries(d, off)
        tau_f = draw.speed * np.exp(var.speed_gesture_sd * rng.standard_normal(len(gs)))
        for g, dur, f in zip(gs, nd, tau_f, strict=True):
            g.set("duration_s", f"{dur:.6f}")
            tau = float(g.get("time_constant_s", "0.012"))
            g.set("time_constant_s", f"{tau * f:.6f}")
    return ET.tostring(root, encoding="unicode")


def token_gains(n: int, draw: UtteranceDraw, var: Variability) -> np.ndarray:
    """Per-token target gains (n,) (log-normal about 1, sd ``var.undershoot_sd``)."""
    return np.exp(var.undershoot_sd * draw.rng(2).standard_normal(n))


def token_taus(n: int, draw: UtteranceDraw, var: Variability, base: float) -> np.ndarray:
    """Per-token time constants (n,) of the visible channels: ``base`` x utterance speed x a
    per-token factor."""
    return base * draw.speed * np.exp(var.speed_gesture_sd * draw.rng(3).standard_normal(n))


def summary(var: Variability, draws: Sequence[UtteranceDraw]) -> dict[str, Any]:
    """What the recording drew: the magnitudes and the spread of the utterance draws."""
    rate = np.array([d.rate for d in draws]) if draws else np.ones(1)
    speed = np.array([d.speed for d in draws]) if draws else np.ones(1)
    return {
        "magnitudes": var.as_dict(),
        "rate_range": [float(rate.min()), float(rate.max())],
        "speed_range": [float(speed.min()), float(speed.max())],
    }
