"""The rig-target registry: the single source of the output target names (``target`` of a trajectory
request or a live stream), what each outputs and how. The service, the schemas, ``openapi.yaml``, the
proto's documented values and the CLI read the names from here; the client keeps a copy that
``tests/test_registries.py`` checks against it.

A target is a :class:`Target` given to :func:`register` by its own module in this package (see
``docs/DESIGN.md``, "How to add a rig target")."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..errors import FieldError, InvalidInput
from ..segments import Segment
from .maps import RigMaps

FloatArray = NDArray[np.float64]

#: The target of a request that names none.
DEFAULT = "parameters"


@dataclass(frozen=True)
class VisemeEvent:
    """A timed event of a target (Azure viseme events): ``viseme_id`` at ``offset`` seconds on the
    audio clock."""

    viseme_id: int
    offset: float

    @property
    def audio_offset_ticks(self) -> int:
        """Azure's unit: 100-ns ticks."""
        return int(round(self.offset * 1e7))


@dataclass(frozen=True)
class TargetOutput:
    """One request's output for a ``target``: ``names`` the columns of ``frames`` (T, C) (the clone's
    parameters, the 52 ARKit shapes, the 15 Oculus visemes; C = 0 for an events-only target),
    ``times`` (T,) s on the audio clock, and the target's timed ``events``."""

    target: str
    names: list[str]
    times: FloatArray
    frames: FloatArray
    events: list[VisemeEvent] = field(default_factory=list)


#: ``convert(params (T, K), times (T,) s, gestures, parameter names (K,), rigs) -> TargetOutput``:
#: parameter frames at audio times, the gestural phone segments and the clone's rig maps (``None``
#: when the target's ``rigs`` is ``"none"``, or ``"optional"`` and the clone has none).
Converter = Callable[[FloatArray, FloatArray, Sequence[Segment], Sequence[str], RigMaps | None],
                     TargetOutput]


@dataclass(frozen=True)
class Target:
    """One output target.

    ``name``: the wire name; ``description``: one phrase for the API docs; ``units``: of the columns
    (``"0-1 weights"``); ``columns(parameter names) -> column names`` (``[]`` for events only);
    ``convert``: see :data:`Converter`; ``rigs``: whether it reads the clone's :class:`RigMaps`
    (``required``: a clone without them is refused, naming ``target``); ``streaming``: whether a live
    stream can produce it chunk by chunk (each chunk converted on its own); ``events``: whether its
    output carries timed events, which a stream sends once the frames up to their onset are out."""

    name: str
    description: str
    units: str
    columns: Callable[[Sequence[str]], list[str]]
    convert: Converter
    rigs: Literal["none", "optional", "required"] = "none"
    streaming: bool = True
    events: bool = False


_TARGETS: dict[str, Target] = {}


def register(target: Target) -> Target:
    """Add ``target``; a name already registered raises ``ValueError``. Returns ``target``."""
    if target.name in _TARGETS:
        raise ValueError(f"target {target.name!r} is already registered")
    _TARGETS[target.name] = target
    return target


def unregister(name: str) -> None:
    """Remove a target (tests register toy ones and clean up)."""
    _TARGETS.pop(name, None)


def get(name: str | None, field: str = "target") -> Target:
    """The target called ``name`` (:data:`DEFAULT` for ``None`` or ``""``), or
    :class:`lipsync.errors.InvalidInput` naming ``field`` and the valid names."""
    t = _TARGETS.get(DEFAULT if name in (None, "") else str(name))
    if t is None:
        raise InvalidInput(f"unknown target {name!r}",
                           [FieldError(field, f"must be one of {', '.join(_TARGETS)}")])
    return t


def names() -> tuple[str, ...]:
    """The registered target names, in registration order."""
    return tuple(_TARGETS)


def streaming_names() -> tuple[str, ...]:
    """The targets a live stream can produce."""
    return tuple(n for n, t in _TARGETS.items() if t.streaming)


def check_rigs(target: Target, rigs: RigMaps | None, field: str = "target") -> None:
    """:class:`lipsync.errors.InvalidInput` when ``target`` requires rig maps and ``rigs`` is ``None``."""
    if target.rigs == "required" and rigs is None:
        raise InvalidInput("this speaker's clone has no rig maps (and no shape model to fit them from)",
                           [FieldError(field, f"{target.name} needs a clone with a shape model or rigs")])
