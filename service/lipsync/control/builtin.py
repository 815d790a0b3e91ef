"""The built-in control systems (Bailly et al. 2009, sec. 4 and 6.1), one :class:`System` class each,
registered in the order of ``ControlModel.systems``: ``hmm`` (PHMM iteration 0), ``phmm`` and
``phmm_iter<k>``, ``conc``, ``tda``, and the reference ``baseline`` / ``baseline_cd``. The math stays in
:mod:`.model` (HMM synthesis and its compiled timed path), :mod:`.conc`, :mod:`.tda` and
:mod:`.baseline`; these classes only say what each system reads and which method makes it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..segments import Segment
from .model import ControlModel, complete_segments
from .systems import ModelLike, Synthesis, System, register

_ITER = "phmm_iter"


class _Builtin(System):
    """The built-in systems read the model's own synthesis methods."""

    model: ControlModel


@register
class HMM(_Builtin):
    name = "hmm"
    description = "context-dependent HMMs on the acoustic boundaries (PHMM iteration 0)"
    needs = ("iterations", "lags")
    streaming = True

    def synthesize(self, segments: Sequence[Segment]) -> Synthesis:
        return self.model._synthesize_hmm(*complete_segments(segments), self.system)

    def synthesize_timed(self, phones: Sequence[str], starts: NDArray[np.float64],
                         ends: NDArray[np.float64]) -> Synthesis:
        return self.model._synthesize_timed_hmm(phones, starts, ends, self.system)


@register
class PHMM(HMM):
    name = "phmm"
    family = "phmm_iter<k>"
    description = "phased HMMs after the last phasing iteration (phmm_iter<k>: after iteration k)"

    @classmethod
    def matches(cls, name: str) -> bool:
        k = name[len(_ITER):]
        return name == cls.name or (name.startswith(_ITER) and k.isdigit() and k[0] != "0")

    @classmethod
    def offered(cls, model: ModelLike) -> list[str]:
        n = getattr(model, "n_phmm_iterations", 0)
        return ["phmm", *(f"{_ITER}{k}" for k in range(1, n + 1))] if n else []


@register
class Conc(_Builtin):
    name = "conc"
    description = "concatenation of multi-represented diphones selected on the acoustic boundaries"
    needs = ("conc", "store", "scale")

    def synthesize(self, segments: Sequence[Segment]) -> Synthesis:
        return self.model._synthesize_units(segments, self.system)


@register
class TDA(_Builtin):
    name = "tda"
    description = "gestural units selected by their distance to the PHMM trajectory"
    needs = ("tda", "store", "scale")

    def synthesize(self, segments: Sequence[Segment]) -> Synthesis:
        return self.model._synthesize_units(segments, self.system)


@register
class Baseline(_Builtin):
    name = "baseline"
    names = ("baseline", "baseline_cd")
    description = "smoothed per-phone (baseline) or per-context (baseline_cd) means"
    needs = ("base_means", "base_sigma")

    def synthesize(self, segments: Sequence[Segment]) -> Synthesis:
        return self.model._synthesize_baseline(segments, self.system)
