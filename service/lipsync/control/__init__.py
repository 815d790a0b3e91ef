"""Trajectory formation: from timed phones to articulatory trajectories (Bailly et al. 2009, sec. 4, 6).

``train(corpus, config) -> ControlModel``; ``ControlModel.synthesize(segments, system) -> Synthesis``.
The math lives in small modules: :mod:`.features` (Δ, ΔΔ), :mod:`.hmm`, :mod:`.durations`,
:mod:`.mlpg`, :mod:`.training`, :mod:`.phmm`, :mod:`.conc`, :mod:`.tda`, :mod:`.baseline`. The systems
and their names: :mod:`.systems` (the registry and the :class:`System` base class) and :mod:`.builtin`
(the paper's systems and the baselines); adding a system is one new module plus one import line here.
"""

from . import builtin, systems  # builtin registers the built-in systems in the registry (systems)
from .mlpg import mlpg
from .model import ALL_SYSTEMS, ControlModel, Synthesis, TrainConfig, train
from .systems import System

__all__ = ["ALL_SYSTEMS", "ControlModel", "Synthesis", "System", "TrainConfig", "builtin", "mlpg", "systems",
           "train"]
