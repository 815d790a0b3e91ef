"""Figure 7 of the paper: original vs predicted trajectories of one utterance, with the acoustic
boundaries (dashed, bottom) and PHMM's gestural boundaries (solid, top). matplotlib is imported here
only."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..corpus import Utterance
    from .model import ControlModel

COLOURS = {"conc": "black", "hmm": "deepskyblue", "phmm": "red", "tda": "green", "baseline": "grey"}


def plot_utterance(model: ControlModel, utterance: Utterance, path: str | os.PathLike[str],
                   systems: Sequence[str] = ("conc", "hmm", "phmm"), max_parameters: int = 6) -> None:
    """Write a PNG: one panel per parameter (at most ``max_parameters``), natural trajectory in dark
    blue and one line per system; acoustic boundaries dashed at the bottom of each panel, PHMM gestural
    boundaries solid at the top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = [s for s in systems if s in model.systems]
    ref = np.asarray(utterance.frames)
    fr = model.frame_rate
    D = min(len(model.parameters), max_parameters)
    fig, axes = plt.subplots(D, 1, figsize=(12, 1.8 * D + 0.6), sharex=True, squeeze=False)
    syn = {s: model.synthesize(utterance.segments, s) for s in systems}
    gest = syn["phmm"].gestures if "phmm" in syn else (
        model.synthesize(utterance.segments, "phmm").gestures if "phmm" in model.systems else [])
    t_ref = np.arange(len(ref)) / fr
    for d in range(D):
        ax = axes[d, 0]
        ax.plot(t_ref, ref[:, d], color="navy", lw=2.0, label="original")
        for s, y in syn.items():
            ax.plot(np.arange(len(y.frames)) / fr, y.frames[:, d], color=COLOURS.get(s.split("_")[0], None),
                    lw=1.2, label=s)
        lo, hi = ax.get_ylim()
        span = hi - lo
        for seg in utterance.segments[1:]:
            ax.plot([seg.start, seg.start], [lo, lo + 0.25 * span], ls="--", color="0.4", lw=0.8)
        for seg in gest[1:]:
            ax.plot([seg.start, seg.start], [hi - 0.25 * span, hi], ls="-", color="red", lw=0.8)
        ax.set_ylim(lo, hi)
        ax.set_ylabel(model.parameters[d])
    top = axes[0, 0]
    for seg in utterance.segments:
        top.text(0.5 * (seg.start + seg.end), top.get_ylim()[0], seg.phone, ha="center", va="bottom",
                 fontsize=7, color="0.3")
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=len(systems) + 1)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{utterance.id}: original vs predicted (dashed: acoustic, solid: gestural boundaries)")
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=100)
    plt.close(fig)
