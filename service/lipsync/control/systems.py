"""The control-system registry: the single source of the trajectory formation system names (``system``
of a request, ``TrainConfig.systems``, ``lipsync control train --system``), and the base class every
system implements.

In the manner of hmmlearn's ``BaseHMM``, a system is a class with a few hooks; an instance is bound to
one trained :class:`lipsync.control.model.ControlModel` and one of the names the class serves (``phmm``
serves ``phmm`` and ``phmm_iter<k>``):

- :meth:`System.offered` -- which of its names a trained model offers (default: all of :attr:`names`
  when every model attribute in :attr:`needs` is there);
- :meth:`System.train` -- what training adds to the model for it, after the shared HMM/PHMM passes;
- :meth:`System.synthesize` -- timed phones -> :class:`~lipsync.control.model.Synthesis`;
- :meth:`System.synthesize_timed` -- the same from phones and start/end arrays (override where a
  faster path exists; the default makes segments).

The built-in systems (:mod:`lipsync.control.builtin`) register on import of :mod:`lipsync.control`.
This module imports no model code, so that :mod:`.model` can dispatch through it without an import
circle. See ``docs/DESIGN.md``, "How to add a control system".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..errors import FieldError, InvalidInput
from ..segments import Segment

if TYPE_CHECKING:
    from ..corpus import Corpus

#: The system of a request that names none.
DEFAULT = "phmm"


@dataclass
class Synthesis:
    """Generated trajectories ``frames`` (T, D) at ``frame_rate`` with the gestural boundaries used
    (``gestures``; for systems anchored on acoustics, the acoustic ones)."""

    frames: np.ndarray
    frame_rate: float
    gestures: Sequence[Segment]
    system: str = "phmm"


class ModelLike(Protocol):
    """What every system may use of its :class:`lipsync.control.model.ControlModel` (typed here as a
    protocol: this module imports no model code). A system that needs more of it annotates
    ``model: ControlModel`` in its own class, as :mod:`lipsync.control.builtin` does."""

    parameters: list[str]
    frame_rate: float

    def synthesize(self, segments: Sequence[Segment], system: str = ...) -> Synthesis: ...


class System:
    """A trajectory formation system bound to ``model`` under the served name ``system``.

    Class attributes: ``name`` (the registry key), ``names`` (the fixed wire names it serves; default
    ``(name,)``), ``family`` (a documented name pattern it also serves, e.g. ``phmm_iter<k>``),
    ``description`` (one phrase for the docs), ``needs`` (the :class:`ControlModel` attributes it
    reads, which must not be ``None``), ``trainable`` (whether ``TrainConfig.systems`` may name it),
    ``streaming`` (whether a live stream can run it: it has per-frame HMM statistics,
    ``ControlModel.frame_statistics``)."""

    name: ClassVar[str]
    names: ClassVar[tuple[str, ...]] = ()
    family: ClassVar[str] = ""
    description: ClassVar[str] = ""
    needs: ClassVar[tuple[str, ...]] = ()
    trainable: ClassVar[bool] = True
    streaming: ClassVar[bool] = False

    def __init__(self, model: ModelLike, name: str) -> None:
        self.model = model
        self.system = name  # the served name (phmm_iter2), one of the class's

    @classmethod
    def served(cls) -> tuple[str, ...]:
        """The fixed names this class serves."""
        return cls.names or (cls.name,)

    @classmethod
    def matches(cls, name: str) -> bool:
        """Whether ``name`` is one of this class's names (override for a :attr:`family`)."""
        return name in cls.served()

    @classmethod
    def offered(cls, model: ModelLike) -> list[str]:
        """The names a trained ``model`` offers: all of :meth:`served` when it has every :attr:`needs`."""
        if all(getattr(model, a, None) is not None for a in cls.needs):
            return list(cls.served())
        return []

    @classmethod
    def train(cls, model: ModelLike, corpus: Corpus, config: Any) -> None:
        """Add what this system needs to a ``model`` trained by :func:`lipsync.control.model.train`
        with ``config`` (a :class:`lipsync.control.model.TrainConfig`) on ``corpus`` (its
        HMM and PHMM passes, frame store and unit dictionaries are done). The built-in systems are
        trained by those passes, so theirs does nothing; a new system that needs data of its own
        computes it here."""

    def synthesize(self, segments: Sequence[Segment]) -> Synthesis:
        """Trajectories for timed phones ``segments`` (acoustic boundaries, s): ``frames`` (T, D),
        ``T = round(end * frame_rate)``, and the gestural segments."""
        raise NotImplementedError

    def synthesize_timed(self, phones: Sequence[str], starts: NDArray[np.float64],
                         ends: NDArray[np.float64]) -> Synthesis:
        """:meth:`synthesize` of phones (N,) with ``starts`` / ``ends`` (N,) s that already passed
        :func:`lipsync.segments.validate_segments`."""
        s, e = np.asarray(starts).tolist(), np.asarray(ends).tolist()
        return self.synthesize([Segment(p, a, b) for p, a, b in zip(phones, s, e, strict=True)])


S = TypeVar("S", bound=type[System])

_SYSTEMS: dict[str, type[System]] = {}
_generation = [0]  # bumped on every change, so that models drop the system objects they cached


def register(cls: S) -> S:
    """Add a :class:`System` subclass (usable as a class decorator); a key or served name already
    registered raises ``ValueError``."""
    taken = {n for c in _SYSTEMS.values() for n in c.served()}
    if cls.name in _SYSTEMS or taken & set(cls.served()):
        raise ValueError(f"control system {cls.name!r} (or one of its names) is already registered")
    _SYSTEMS[cls.name] = cls
    _generation[0] += 1
    return cls


def unregister(name: str) -> None:
    """Remove a system class by its key (tests register toy ones and clean up)."""
    if _SYSTEMS.pop(name, None) is not None:
        _generation[0] += 1


def generation() -> int:
    """A number that changes whenever the registry does."""
    return _generation[0]


def classes() -> tuple[type[System], ...]:
    """The registered system classes, in registration order (the order of ``ControlModel.systems``)."""
    return tuple(_SYSTEMS.values())


def find(name: str) -> type[System] | None:
    """The class serving ``name``, else ``None``."""
    return next((c for c in _SYSTEMS.values() if c.matches(name)), None)


def get(name: str, field: str = "system") -> type[System]:
    """The class serving ``name``, or :class:`lipsync.errors.InvalidInput` naming ``field`` and the
    valid names."""
    cls = find(name)
    if cls is None:
        raise InvalidInput(f"unknown system {name!r}",
                           [FieldError(field, f"must be one of {', '.join(names())}")])
    return cls


def names() -> tuple[str, ...]:
    """Every fixed system name, :data:`DEFAULT` first, then in registration order (the API's enum;
    families such as ``phmm_iter<k>`` are in :func:`families`)."""
    out = [n for c in _SYSTEMS.values() for n in c.served()]
    return tuple(sorted(out, key=lambda n: n != DEFAULT))


def families() -> tuple[str, ...]:
    """The documented name patterns (``phmm_iter<k>``)."""
    return tuple(c.family for c in _SYSTEMS.values() if c.family)


def trainable_names() -> tuple[str, ...]:
    """The keys ``TrainConfig.systems`` accepts, in registration order."""
    return tuple(k for k, c in _SYSTEMS.items() if c.trainable)


def streaming_names() -> tuple[str, ...]:
    """The fixed names a live stream can run, :data:`DEFAULT` first."""
    return tuple(n for n in names() if (c := find(n)) is not None and c.streaming)


def offered(model: ModelLike) -> list[str]:
    """The names a trained model offers, over every registered class in order."""
    return [n for c in _SYSTEMS.values() for n in c.offered(model)]


def describe() -> dict[str, Any]:
    """Name -> description of every fixed name (for docs and help texts)."""
    return {n: c.description for c in _SYSTEMS.values() for n in c.served()}
