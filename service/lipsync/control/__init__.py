"""Trajectory formation: from timed phones to articulatory trajectories (Bailly et al. 2009, sec. 4, 6).

``train(corpus, config) -> ControlModel``; ``ControlModel.synthesize(segments, system) -> Synthesis``.
The math lives in small modules: :mod:`.features` (Δ, ΔΔ), :mod:`.hmm`, :mod:`.durations`,
:mod:`.mlpg`, :mod:`.training`, :mod:`.phmm`, :mod:`.conc`, :mod:`.tda`, :mod:`.baseline`.
"""

from .mlpg import mlpg
from .model import ALL_SYSTEMS, ControlModel, Synthesis, TrainConfig, train

__all__ = ["ALL_SYSTEMS", "ControlModel", "Synthesis", "TrainConfig", "mlpg", "train"]
