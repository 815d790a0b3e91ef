"""The control model: training of every system and synthesis from timed phones.

Systems (Bailly et al. 2009, sec. 4 and 6.1): ``hmm`` (context-dependent HMMs anchored on acoustic
boundaries = PHMM iteration 0), ``phmm`` (after the last phasing iteration) and ``phmm_iter<k>``,
``conc`` (multi-represented diphones), ``tda`` (gestural units selected by distance to PHMM), and the
reference ``baseline`` / ``baseline_cd`` (smoothed per-phone / per-context means).

One file (over 500 lines) because training and synthesis share the model's arrays and their
indexing (context table, state layout, lag table); the algorithms themselves live in their own
modules (hmm, phmm, mlpg, durations, conc, tda) and the dispatch in :mod:`.systems`.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import LinAlgError

from ..errors import FieldError, InvalidInput
from ..segments import Segment, validate_segments
from . import baseline as _baseline
from . import systems as _systems
from .conc import UnitDictionary, Weights, build_units, render, select
from .durations import fit_state_durations
from .features import WINDOWS, dynamic_features
from .phmm import align_utterances, estimate_lags, shift_boundaries
from .systems import Synthesis  # the systems' output type, defined with their base class
from .tda import prediction_cost
from .training import (
    END,
    ModelSet,
    assign_models,
    class_key,
    context_key,
    context_keys,
    frame_to_time,
    neighbours,
    phone_class,
    segment_frames,
    train_models,
)

if TYPE_CHECKING:
    from ..corpus import Corpus

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
_WINDOWS = np.ascontiguousarray(np.stack(WINDOWS))


@functools.cache
def load_kernels() -> Any:
    """:mod:`lipsync.control.kernels`, imported on the first call (it imports numba, half a second),
    then without the cost of an import statement on every request."""
    from . import kernels

    return kernels

PAUSE = "pau"
#: The utterance-initial pause is modelled as a phone of its own: the rest posture before speech and the
#: prephonatory gesture out of it (sec. 4.4) share nothing with phrase-internal pauses.
INITIAL_PAUSE = "^pau"
#: The built-in trainable systems (:mod:`lipsync.control.builtin`; tests/test_registries.py checks them).
#: ``TrainConfig.systems`` defaults to the registry's trainable names: these and any registered since.
ALL_SYSTEMS = ("hmm", "phmm", "conc", "tda", "baseline")
FORMAT = "lipsync-control/1"


@dataclass(frozen=True)
class TrainConfig:
    """Training options. ``systems``: which to build (``phmm`` implies ``hmm``; ``tda`` needs ``phmm``);
    ``n_iterations``: at most this many phasing iterations; ``min_context_count``: samples needed for a
    context-dependent model (the paper: 10); ``min_phone_s``: shortest gestural phone (30 ms);
    ``max_shift_s``: how far forced alignment may move a boundary from the acoustic one;
    ``tolerance_frames``: stop once the lags change less than this between two iterations (the mean
    over the training boundaries of |lag_k − lag_(k−1)|; never after iteration 1, whose change is the
    lag itself); ``left_context``: carry-over models ``l-p+q`` and ``l-p`` besides ``p+q``
    (:func:`lipsync.control.training.context_keys`; off by default: on the synthetic corpora it cost
    0.003–0.007 in r and cross-validation never chose it there, ``--select auto`` tries it);
    ``align_passes``: forced alignments per iteration, each but the last followed by re-estimation on
    the aligned segmentation (embedded training); ``align_with``: ``"phone"`` aligns with the
    context-independent models, which cannot absorb a lag (docs/control.md: the lag is recovered, no
    drift); ``"context"`` with the context-dependent models as the paper does, which absorb
    anticipation (``p+q``) and carry-over (``l-p``) and so find only part of the lag, and drift late
    with right-only contexts (+28 ms after 4 iterations where the truth is 0, docs/control.md);
    ``class_backoff``: between a missing ``phone+next`` model and the context-independent one, try a
    ``phone+@viseme-of-next`` model (built where it has ``min_context_count`` samples); ``lag_prior``:
    shrink each context's lag towards its phone's with a prior worth this many samples."""

    systems: tuple[str, ...] = field(default_factory=_systems.trainable_names)
    n_iterations: int = 4
    min_context_count: int = 10
    n_states: int = 3
    kmeans_iterations: int = 3
    min_phone_s: float = 0.030
    max_shift_s: float = 0.3
    var_floor: float = 0.01
    dur_var_floor: float = 0.5
    align_skip: float = 0.02
    tolerance_frames: float = 0.1
    align_passes: int = 3
    align_with: str = "phone"
    class_backoff: bool = False
    lag_prior: float = 0.0
    left_context: bool = False

    def __post_init__(self) -> None:
        known = _systems.trainable_names()
        bad = [s for s in self.systems if s not in known]
        if bad:
            raise InvalidInput(f"unknown system(s) {bad}",
                               [FieldError("systems", f"choose from {known}")])
        if self.align_with not in ("phone", "context") or self.align_passes < 1:
            raise InvalidInput("bad alignment options", [FieldError("align_with", "phone or context; "
                                                                    "align_passes >= 1")])
        if self.n_iterations < 0 or self.min_context_count < 1 or self.n_states < 1:
            raise InvalidInput("bad training options", [FieldError("config", "n_iterations >= 0, "
                                                                   "min_context_count >= 1, n_states >= 1")])


class Gestures(Sequence[Segment]):
    """Segments of ``phones`` (N,) between ``bounds`` (N+1,) seconds, made on first access: a
    trajectory request never reads them, and making 60 segments cost as much as the synthesis. The
    phones may be given as ids (N,) into ``names`` instead (:meth:`of_ids`)."""

    __slots__ = ("_phones", "_bounds", "_items", "_ids", "_names")

    def __init__(self, phones: Sequence[str], bounds: FloatArray) -> None:
        self._phones: Sequence[str] | None = phones
        self._bounds = bounds
        self._items: list[Segment] | None = None
        self._ids: IntArray | None = None
        self._names: Sequence[str] = ()

    @classmethod
    def of_ids(cls, names: Sequence[str], ids: IntArray, bounds: FloatArray) -> Gestures:
        g = cls((), bounds)
        g._phones, g._ids, g._names = None, ids, names
        return g

    def _list(self) -> list[Segment]:
        if self._items is None:
            if self._phones is None:
                assert self._ids is not None
                self._phones = [self._names[i] for i in self._ids.tolist()]
            b = self._bounds.tolist()  # Python floats, as float() of each element
            self._items = [Segment(p, a, e) for p, a, e in zip(self._phones, b[:-1], b[1:], strict=True)]
        return self._items

    def __len__(self) -> int:
        return len(self._bounds) - 1

    def __getitem__(self, i: Any) -> Any:
        return self._list()[i]

    def __iter__(self) -> Iterator[Segment]:
        return iter(self._list())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Sequence) and self._list() == list(other)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Gestures({self._list()!r})"


def phone_key(phones: Sequence[str]) -> int:
    """A stable 56-bit key of a phone string (pauses included), to recognise training utterances."""
    h = hashlib.blake2b(" ".join(phones).encode(), digest_size=7).digest()
    return int.from_bytes(h, "big")


def model_phones(phones: Sequence[str]) -> list[str]:
    """The phones as the models see them: an utterance-initial pause becomes :data:`INITIAL_PAUSE`."""
    out = list(phones)
    if out and out[0] == PAUSE:
        out[0] = INITIAL_PAUSE
    return out


def complete_segments(segments: Sequence[Segment]) -> tuple[list[str], FloatArray]:
    """Phones and boundaries (N+1,) in seconds from validated segments, starting at 0: a gap (before the
    first phone or between two) becomes a pause, so the prephonatory interval is modelled too."""
    validate_segments(segments)
    phones: list[str] = []
    bounds: list[float] = [0.0]
    for s in segments:
        if s.start > bounds[-1] + 1e-6:
            phones.append(PAUSE)
            bounds.append(s.start)
        phones.append(s.phone)
        bounds.append(max(s.end, bounds[-1]))
    return phones, np.array(bounds)


def complete_timed(phones: Sequence[str], starts: FloatArray, ends: FloatArray
                   ) -> tuple[list[str], FloatArray]:
    """:func:`complete_segments` of validated segments given as phones (N,) and ``starts`` / ``ends``
    (N,) seconds, by array operations: returns phones with the gaps as pauses and boundaries from 0."""
    e = np.maximum.accumulate(np.asarray(ends, dtype=np.float64))
    prev = np.empty_like(e)
    prev[0] = 0.0
    prev[1:] = e[:-1]
    gap = np.asarray(starts, dtype=np.float64) > prev + 1e-6
    if not gap.any():
        bounds = np.empty(len(e) + 1)
        bounds[0] = 0.0
        bounds[1:] = e
        return list(phones), bounds
    out: list[str] = []
    b: list[float] = [0.0]
    for p, g, a, z in zip(phones, gap.tolist(), np.asarray(starts).tolist(), e.tolist(), strict=True):
        if g:
            out.append(PAUSE)
            b.append(a)
        out.append(p)
        b.append(z)
    return out, np.array(b)


@dataclass
class ControlModel:
    """A trained control model; see the module docstring for the systems. Arrays: ``iterations[k]`` the
    models of PHMM iteration ``k`` (0 = HMM), ``lags`` (K+1, M) their phasing models in seconds,
    ``store`` (F, D) float32 training frames for the unit systems, ``scale`` (D,), ``base_means`` (M, D).
    Model ids ``0..P-1`` are the phones' context-independent models, ``P+i`` the context ``contexts[i]``.
    """

    parameters: list[str]
    frame_rate: float
    phones: list[str]
    contexts: list[str]
    iterations: list[ModelSet]
    lags: FloatArray
    min_phone_s: float = 0.030
    store: np.ndarray | None = None
    scale: FloatArray | None = None
    conc: UnitDictionary | None = None
    tda: UnitDictionary | None = None
    base_means: FloatArray | None = None
    base_sigma: FloatArray | None = None  # (2,) seconds: context-independent, context-dependent
    train_keys: IntArray | None = None
    report: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.phone_ids = {p: i for i, p in enumerate(self.phones)}
        self.context_ids = {c: len(self.phones) + i for i, c in enumerate(self.contexts)}
        S = self.n_states
        self._flat_mean = [np.ascontiguousarray(m.means.reshape(-1, m.means.shape[2]), dtype=np.float64)
                           for m in self.iterations]
        self._flat_prec = [1.0 / m.variances.reshape(-1, m.variances.shape[2]) for m in self.iterations]
        self._dur = [(np.ascontiguousarray(m.dur_mean, dtype=np.float64),
                      np.ascontiguousarray(m.dur_var, dtype=np.float64)) for m in self.iterations]
        self._backoff: dict[str, int] = {}
        self._contexts: IntArray | None = None
        self._terms: dict[int, tuple[FloatArray, FloatArray]] = {}
        self._kernel_args: dict[str, tuple[Any, ...]] = {}  # timed_trajectory's model arguments per system
        self._has_classes = any("+@" in c for c in self.contexts)
        self._has_left = any("-" in c for c in self.contexts)
        # (preceding, phone, following) -> model id: the back-off walk builds up to four key strings
        # per phone, 0.05 ms of a 5-s utterance's 0.125 ms (cProfile); the triples seen are few
        self._ids: dict[tuple[str | None, str, str | None], int] = {}
        self._S = S
        self._store64 = None if self.store is None else np.asarray(self.store, dtype=np.float64)
        self._system_of: dict[str, _systems.System] = {}  # served name -> system object
        self._system_gen = -1  # the registry generation _system_of was made under

    # ---- introspection -------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self.iterations[0].n_states

    @property
    def n_phmm_iterations(self) -> int:
        return len(self.iterations) - 1

    @property
    def systems(self) -> list[str]:
        """The systems this model offers (:func:`lipsync.control.systems.offered`)."""
        return _systems.offered(self)

    def system(self, name: str) -> _systems.System:
        """The system object serving ``name`` on this model (made once per registry state), or
        :class:`InvalidInput` naming ``system`` when the model does not offer it."""
        if self._system_gen != _systems.generation():
            self._system_of, self._system_gen = {}, _systems.generation()
        obj = self._system_of.get(name)
        if obj is None:
            offered = self.systems
            if name not in offered:
                raise InvalidInput(f"unknown system {name!r}",
                                   [FieldError("system", f"choose from {offered}")])
            obj = self._system_of[name] = _systems.get(name)(self, name)
        return obj

    # ---- phone and model look-up -----------------------------------------------------------------
    def phone_id(self, phone: str) -> int:
        """Id of ``phone``; a phone never seen in training backs off to the trained phone sharing most
        articulatory features (``lipsync.phones.info``), else to the pause."""
        i = self.phone_ids.get(phone)
        if i is not None:
            return i
        if phone not in self._backoff:
            self._backoff[phone] = self._closest_phone(phone)
        return self._backoff[phone]

    def _closest_phone(self, phone: str) -> int:
        fallback = self.phone_ids.get(PAUSE, 0)
        try:
            from .. import phones as _phones

            target = _phones.info(phone)
        except Exception:  # an unknown symbol: no features to compare
            return fallback
        best, best_score = fallback, -1.0
        for p, i in self.phone_ids.items():
            try:
                f = _phones.info(p)
            except Exception:
                continue
            score = (3.0 * (f.kind == target.kind) + 2.0 * (f.place == target.place)
                     + 2.0 * (f.manner == target.manner) + (f.rounded == target.rounded)
                     + 0.5 * (f.voiced == target.voiced) + 0.5 * (f.oculus == target.oculus))
            if score > best_score:
                best, best_score = i, score
        return best

    def warm_up(self) -> None:
        """Compile the synthesis kernels and build the look-up tables of the HMM and PHMM systems now
        rather than on the first request (:mod:`lipsync.control.kernels`)."""
        load_kernels().warm_up()
        self._context_table()
        for k in sorted({0, self.n_phmm_iterations}):
            self._state_terms(k)

    def _state_terms(self, k: int) -> tuple[FloatArray, FloatArray]:
        """:func:`lipsync.control.kernels.state_terms` of model set ``k`` (made on first use)."""
        terms = self._terms.get(k)
        if terms is None:
            kernels = load_kernels()
            terms = self._terms[k] = kernels.state_terms(self._flat_mean[k], self._flat_prec[k], _WINDOWS)
        return terms

    def _context_table(self) -> IntArray:
        """Model ids (P+2, P+1, P+1) of :meth:`model_ids` for every phone triple: ``[l, i, j]`` is phone
        ``i`` after ``l`` and before ``j``; on the middle axis ``P`` is the utterance-initial pause; on the
        first, ``P`` is the initial pause as a predecessor and ``P+1`` the start; on the last, ``P`` the
        end. Painted from the least specific back-off level to the most (``l-p`` < ``p+@c`` < ``p+q``
        < ``l-p+q``), so each cell holds :meth:`_model_id`'s choice."""
        if self._contexts is None:
            P = len(self.phones)
            mids = [*self.phones, INITIAL_PAUSE]
            mid_of: dict[str, list[int]] = {}
            for i, p in enumerate(mids):
                mid_of.setdefault(p, []).append(i)
            left_of = {p: list(v) for p, v in mid_of.items()}
            left_of[END] = [P + 1]
            right_of = {p: [i] for i, p in enumerate(self.phones)}
            right_of[END] = [P]
            t = np.empty((P + 2, P + 1, P + 1), dtype=np.int64)
            t[:] = np.array([self.phone_id(p) for p in mids], dtype=np.int64)[None, :, None]
            levels: list[list[tuple[list[int], list[int], list[int], int]]] = [[], [], [], []]
            every_l, every_r = list(range(P + 2)), list(range(P + 1))
            for c, m in self.context_ids.items():
                if "+@" in c:  # p+@class
                    b, klass = c.split("+@", 1)
                    cols = [i for q, v in right_of.items() if phone_class(q) == klass for i in v]
                    levels[1].append((every_l, mid_of.get(b, []), cols, m))
                elif "+" in c and "-" in c.split("+", 1)[0]:  # l-p+q
                    a, rest = c.split("-", 1)
                    b, q = rest.split("+", 1)
                    levels[3].append((left_of.get(a, []), mid_of.get(b, []), right_of.get(q, []), m))
                elif "+" in c:  # p+q
                    b, q = c.split("+", 1)
                    levels[2].append((every_l, mid_of.get(b, []), right_of.get(q, []), m))
                else:  # l-p
                    a, b = c.split("-", 1)
                    levels[0].append((left_of.get(a, []), mid_of.get(b, []), every_r, m))
            for level in levels:  # least specific first: the more specific overwrite
                for ls, bs, qs, m in level:
                    if ls and bs and qs:
                        t[np.ix_(ls, bs, qs)] = m
            self._contexts = t
        return self._contexts

    def _model_id(self, a: str | None, p: str, q: str | None) -> int:
        """The model of phone ``p`` after ``a`` and before ``q`` (``None``: an utterance edge): its most
        specific context model (:func:`~lipsync.control.training.context_keys`), else its phone's
        (:meth:`phone_id`, with back-off)."""
        hit = self._ids.get((a, p, q))
        if hit is not None:
            return hit
        found = next((cd for k in context_keys(a, p, q, left=self._has_left, classes=self._has_classes)
                      if (cd := self.context_ids.get(k)) is not None), None)
        mid = self.phone_id(p) if found is None else found
        if len(self._ids) < 1 << 16:  # bounded: unseen phone strings from requests must not grow it
            self._ids[(a, p, q)] = mid
        return mid

    def model_ids(self, phones: Sequence[str]) -> IntArray:
        """Model id (N,) of each phone in its context (figure 6: the phone and its following phone;
        with left context, its preceding one too), backing off to the context-independent model, then
        to the closest phone."""
        phones = model_phones(phones)
        prev, nxt = neighbours(phones)
        return np.array([self._model_id(a, p, q) for a, p, q in zip(prev, phones, nxt, strict=True)],
                        dtype=np.int64)

    def _iteration(self, system: str) -> int:
        if system == "hmm":
            return 0
        if system == "phmm":
            return self.n_phmm_iterations
        if system.startswith("phmm_iter") and system[len("phmm_iter"):].isdigit():
            k = int(system[len("phmm_iter"):])
            if 1 <= k <= self.n_phmm_iterations:
                return k
        raise InvalidInput(f"unknown system {system!r}",
                           [FieldError("system", f"choose from {self.systems}")])

    # ---- synthesis -------------------------------------------------------------------------------
    def gestural_boundaries(self, phones: Sequence[str], bounds: FloatArray, system: str = "phmm"
                            ) -> tuple[IntArray, FloatArray]:
        """Model ids (N,) and gestural boundaries (N+1,) in seconds: the acoustic ``bounds`` shifted by
        the lags of the models (sec. 4.3), each phone kept at least ``min_phone_s``."""
        k = self._iteration(system)
        ids = self.model_ids(phones)
        if k == 0 or len(ids) < 2:
            return ids, np.asarray(bounds, dtype=np.float64)
        return ids, shift_boundaries(bounds, self.lags[k][ids[:-1]], self.min_phone_s)

    def frame_statistics(self, segments: Sequence[Segment], system: str = "phmm"
                         ) -> tuple[FloatArray, FloatArray, list[Segment]]:
        """Per-frame means and precisions (T, 3*D) of the observation vectors for ``segments`` under an
        HMM system, and the gestural segments: state durations fitted by ML to each gestural phone
        (sec. 4.1), means/precisions of the states repeated over their frames. The input of
        :func:`lipsync.control.mlpg.mlpg` (or of a sliding-window MLPG)."""
        phones, bounds = complete_segments(segments)
        k = self._iteration(system)
        ids, g = self.gestural_boundaries(phones, bounds, system)
        T = int(math.floor(bounds[-1] * self.frame_rate + 0.5))
        f = segment_frames(g, self.frame_rate, T)
        ms = self.iterations[k]
        dur = fit_state_durations(ms.dur_mean[ids], ms.dur_var[ids], np.diff(f))
        keys = (ids[:, None] * self._S + np.arange(self._S)[None, :]).ravel()
        idx = np.repeat(keys, dur.ravel())
        gl = g.tolist()  # Python floats at once: the same values as float() of each element, cheaper
        gestures = [Segment(p, a, b) for p, a, b in zip(phones, gl[:-1], gl[1:], strict=True)]
        return self._flat_mean[k][idx], self._flat_prec[k][idx], gestures

    def _synthesize_hmm(self, phones: Sequence[str], bounds: FloatArray, system: str) -> Synthesis:
        """:meth:`frame_statistics` followed by :func:`~lipsync.control.mlpg.mlpg`, in one compiled
        kernel (:mod:`lipsync.control.kernels`; the same numbers to rounding, several times faster),
        for phones (N,) between contiguous ``bounds`` (N+1,) from 0."""
        k = self._iteration(system)
        ids, g = self.gestural_boundaries(phones, bounds, system)
        T = int(math.floor(bounds[-1] * self.frame_rate + 0.5))
        gestures = Gestures(phones, g)
        if T == 0:
            return Synthesis(np.zeros((0, len(self.parameters))), self.frame_rate, gestures, system)
        f = segment_frames(g, self.frame_rate, T)
        frames, info = load_kernels().hmm_trajectory(*self._state_terms(k), *self._dur[k], ids, f)
        if info:
            raise LinAlgError(f"{info}th leading minor not positive definite")
        return Synthesis(frames, self.frame_rate, gestures, system)

    def synthesize_timed(self, phones: Sequence[str], starts: FloatArray, ends: FloatArray,
                         system: str = "phmm") -> Synthesis:
        """:meth:`synthesize` of phones (N,) with ``starts`` / ``ends`` (N,) seconds that already
        passed :func:`lipsync.segments.validate_segments`, without an object per phone where the
        system has a timed path (:meth:`lipsync.control.systems.System.synthesize_timed`)."""
        return self.system(system).synthesize_timed(phones, starts, ends)

    def _synthesize_timed_hmm(self, phones: Sequence[str], starts: FloatArray, ends: FloatArray,
                              system: str) -> Synthesis:
        """The HMM systems' timed path: for phones the model knows, one compiled call
        (:func:`lipsync.control.kernels.timed_trajectory`)."""
        args = self._kernel_args.get(system)
        if args is None and (system == "hmm" or system.startswith("phmm")):
            k = self._iteration(system)
            args = self._kernel_args[system] = (
                self._context_table(), self.phone_ids.get(PAUSE, -1), self.lags[k], k > 0, self.min_phone_s,
                self.frame_rate, *self._state_terms(k), *self._dur[k])
        if args is not None:
            try:
                pid = np.fromiter(map(self.phone_ids.__getitem__, phones), np.int64, len(phones))
            except KeyError:  # a phone the model backs off from: the general path
                pid = None
            if pid is None or args[1] < 0:
                return self._synthesize_hmm(*complete_timed(phones, starts, ends), system)
            frames, g, seq, info = load_kernels().timed_trajectory(
                pid, np.asarray(starts, dtype=np.float64), np.asarray(ends, dtype=np.float64), *args)
            if info:
                raise LinAlgError(f"{info}th leading minor not positive definite")
            return Synthesis(frames, self.frame_rate, Gestures.of_ids(self.phones, seq, g), system)
        s, e = np.asarray(starts).tolist(), np.asarray(ends).tolist()
        return self.synthesize([Segment(p, a, b) for p, a, b in zip(phones, s, e, strict=True)], system)

    def synthesize(self, segments: Sequence[Segment], system: str = "phmm") -> Synthesis:
        """Trajectories for timed phones ``segments`` (acoustic boundaries, seconds) with ``system``:
        ``frames`` (T, D), ``T = round(end * frame_rate)``. A training utterance given to ``conc`` or
        ``tda`` is synthesized without its own units (sec. 4.4). Dispatched through the system registry
        (:mod:`lipsync.control.systems`)."""
        return self.system(system).synthesize(segments)

    def _acoustic(self, segments: Sequence[Segment]) -> tuple[list[str], FloatArray, int, list[Segment]]:
        """Phones, boundaries (N+1,) s, frame count and acoustic segments of ``segments``."""
        phones, bounds = complete_segments(segments)
        T = int(math.floor(bounds[-1] * self.frame_rate + 0.5))
        acoustic = [Segment(p, float(a), float(b))
                    for p, a, b in zip(phones, bounds[:-1], bounds[1:], strict=True)]
        return phones, bounds, T, acoustic

    def _synthesize_baseline(self, segments: Sequence[Segment], system: str) -> Synthesis:
        """``baseline`` / ``baseline_cd``: smoothed per-phone / per-context means."""
        phones, bounds, T, acoustic = self._acoustic(segments)
        assert self.base_means is not None and self.base_sigma is not None
        ids = self.model_ids(phones) if system == "baseline_cd" else np.array(
            [self.phone_id(p) for p in model_phones(phones)], dtype=np.int64)
        f = segment_frames(bounds, self.frame_rate, T)
        sig = float(self.base_sigma[1 if system == "baseline_cd" else 0]) * self.frame_rate
        return Synthesis(_baseline.smooth(_baseline.step_trajectory(self.base_means, ids, f), sig),
                         self.frame_rate, acoustic, system)

    def _synthesize_units(self, segments: Sequence[Segment], system: str) -> Synthesis:
        """``conc`` and ``tda``: unit selection and rendering (sec. 4.4, 6.1)."""
        phones, bounds, T, acoustic = self._acoustic(segments)
        assert self._store64 is not None and self.scale is not None
        pid = np.array([self.phone_id(p) for p in model_phones(phones)], dtype=np.int64)
        if len(phones) < 2:
            return Synthesis(self.synthesize(segments, "hmm").frames, self.frame_rate, acoustic, system)
        key = phone_key(phones)
        if system == "conc":
            assert self.conc is not None
            fb = bounds * self.frame_rate
            units = select(self.conc, pid, fb, exclude_key=key)
            frames = render(self.conc, self._store64, units, fb, T)
            return Synthesis(frames, self.frame_rate, acoustic, system)
        assert self.tda is not None
        ph = self.synthesize(segments, "phmm")
        gb = np.array([ph.gestures[0].start] + [s.end for s in ph.gestures]) * self.frame_rate
        extra = prediction_cost(self.tda, self._store64, ph.frames, gb, self.scale)
        units = select(self.tda, pid, gb, exclude_key=key, extra=extra, use_phonetic=False,
                       weights=Weights(extra=4.0))
        return Synthesis(render(self.tda, self._store64, units, gb, T), self.frame_rate, ph.gestures, system)

    # ---- bundle ----------------------------------------------------------------------------------
    def to_bundle(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """``(manifest section, arrays)`` for :func:`lipsync.clone.save_clone`: JSON for names and
        options, arrays for every number (no pickle)."""
        section: dict[str, Any] = {
            "format": FORMAT, "parameters": list(self.parameters), "frame_rate": self.frame_rate,
            "phones": list(self.phones), "contexts": list(self.contexts), "n_states": self.n_states,
            "n_phmm_iterations": self.n_phmm_iterations, "min_phone_s": self.min_phone_s,
            "systems": self.systems, "config": self.config, "report": self.report,
        }
        arrays: dict[str, np.ndarray] = {
            "means": np.stack([m.means for m in self.iterations]),
            "variances": np.stack([m.variances for m in self.iterations]),
            "dur_mean": np.stack([m.dur_mean for m in self.iterations]),
            "dur_var": np.stack([m.dur_var for m in self.iterations]),
            "lags": np.asarray(self.lags, dtype=np.float64),
        }
        for name in ("store", "scale", "base_means", "base_sigma", "train_keys"):
            v = getattr(self, name)
            if v is not None:
                arrays[name] = np.asarray(v)
        if self.conc is not None:
            arrays.update(self.conc.arrays("conc_"))
        if self.tda is not None:
            arrays.update(self.tda.arrays("tda_"))
        return section, arrays

    @classmethod
    def from_bundle(cls, section: dict[str, Any], arrays: dict[str, np.ndarray]) -> ControlModel:
        """Inverse of :meth:`to_bundle`; a missing or inconsistent array raises ``KeyError`` or
        ``ValueError``."""
        if section.get("format") != FORMAT:
            raise ValueError(f"control section format {section.get('format')!r}, expected {FORMAT!r}")
        means = arrays["means"]
        n_models = len(section["phones"]) + len(section["contexts"])
        if means.ndim != 4 or means.shape[1] != n_models or means.shape[3] != 3 * len(section["parameters"]):
            raise ValueError(f"means of shape {means.shape} do not fit {n_models} models and "
                             f"{len(section['parameters'])} parameters")
        iters = [ModelSet(means[k], arrays["variances"][k], arrays["dur_mean"][k], arrays["dur_var"][k])
                 for k in range(means.shape[0])]
        conc = UnitDictionary.from_arrays(arrays, "conc_") if "conc_a" in arrays else None
        tda = UnitDictionary.from_arrays(arrays, "tda_") if "tda_a" in arrays else None
        return cls(parameters=list(section["parameters"]), frame_rate=float(section["frame_rate"]),
                   phones=list(section["phones"]), contexts=list(section["contexts"]), iterations=iters,
                   lags=arrays["lags"], min_phone_s=float(section.get("min_phone_s", 0.03)),
                   store=arrays.get("store"), scale=arrays.get("scale"), conc=conc, tda=tda,
                   base_means=arrays.get("base_means"), base_sigma=arrays.get("base_sigma"),
                   train_keys=arrays.get("train_keys"), report=dict(section.get("report", {})),
                   config=dict(section.get("config", {})))


# ---- training ----------------------------------------------------------------------------------------

@dataclass
class _Data:
    """The training corpus as flat arrays: ``obs`` (F, 3D), ``static`` (F, D), ``utt_offset`` (U+1,),
    ``occ_offset`` (U+1,); per occurrence (O,): ``phone``, ``model``, ``is_last``; per utterance the
    acoustic boundaries (N_u+1,) in seconds and the phone strings; ``member_occ``, ``member_model``
    (R,): every (occurrence, context-dependent model it matches) pair, back-off levels included."""

    obs: FloatArray
    static: FloatArray
    utt_offset: IntArray
    occ_offset: IntArray
    phone: IntArray
    model: IntArray
    is_last: NDArray[np.bool_]
    acoustic: list[FloatArray]
    phones: list[list[str]]
    member_occ: IntArray
    member_model: IntArray


def _segments_of(data: _Data, bounds: list[FloatArray], frame_rate: float, n_phones: int
                 ) -> tuple[IntArray, IntArray, IntArray, list[IntArray]]:
    """Training segments (global start, length, model) for boundaries in seconds: every occurrence once
    for its context-independent model and once more for each context-dependent model it matches."""
    starts, lens, frames = [], [], []
    for u, b in enumerate(bounds):
        T = int(data.utt_offset[u + 1] - data.utt_offset[u])
        f = segment_frames(b, frame_rate, T)
        frames.append(f)
        starts.append(f[:-1] + data.utt_offset[u])
        lens.append(np.diff(f))
    st, ln = np.concatenate(starts), np.concatenate(lens)
    mo = data.member_occ
    seg_start = np.concatenate([st, st[mo]])
    seg_len = np.concatenate([ln, ln[mo]])
    seg_model = np.concatenate([data.phone, data.member_model])
    return seg_start, seg_len, seg_model, frames


def train(corpus: Corpus, config: TrainConfig | None = None, progress: bool = True) -> ControlModel:
    """Train every system of ``config.systems`` (default: :class:`TrainConfig`'s) on ``corpus`` (sec. 4.1,
    4.3, 4.4, 6.1)."""
    # None rather than a TrainConfig() default: its check reads the system registry, which is filled
    # after this module is imported (lipsync.control.builtin)
    config = TrainConfig() if config is None else config
    from tqdm import tqdm

    if not corpus.utterances:
        raise InvalidInput("the training corpus is empty", [FieldError("corpus", "no utterances")])
    fr = float(corpus.frame_rate)
    want_phmm = "phmm" in config.systems or "tda" in config.systems
    n_iter = config.n_iterations if want_phmm else 0
    steps = 2 + n_iter + sum(s in config.systems for s in ("conc", "tda", "baseline"))
    bar = tqdm(total=steps, disable=not progress, desc="train", unit="step")

    # -- inventory and contexts
    phones_u: list[list[str]] = []
    originals: list[list[str]] = []
    acoustic: list[FloatArray] = []
    for utt in corpus.utterances:
        u_phones, u_bounds = complete_segments(utt.segments)
        originals.append(u_phones)
        phones_u.append(model_phones(u_phones))
        acoustic.append(u_bounds)
    inventory = sorted({p for ps in phones_u for p in ps})
    phone_ids = {p: i for i, p in enumerate(inventory)}
    counts: dict[str, int] = {}
    for ps in phones_u:
        before, after = neighbours(ps)
        for a, ph, q in zip(before, ps, after, strict=True):
            for key in context_keys(a, ph, q, left=config.left_context, classes=False):
                counts[key] = counts.get(key, 0) + 1
    contexts = sorted(k for k, c in counts.items() if c >= config.min_context_count)
    if config.class_backoff:  # class contexts from the occurrences left without a phone+next model
        have = set(contexts)
        ccounts: dict[str, int] = {}
        for ps in phones_u:
            for i, ph in enumerate(ps):
                nx = ps[i + 1] if i + 1 < len(ps) else None
                if context_key(ph, nx) not in have:
                    ck = class_key(ph, nx)
                    ccounts[ck] = ccounts.get(ck, 0) + 1
        contexts += sorted(k for k, c in ccounts.items() if c >= config.min_context_count)
    context_ids = {c: len(inventory) + i for i, c in enumerate(contexts)}
    P, M, S = len(inventory), len(inventory) + len(contexts), config.n_states

    # -- observation vectors (sec. 4.1)
    statics = [np.asarray(u.frames, dtype=np.float64) for u in corpus.utterances]
    obs = np.concatenate([dynamic_features(x) for x in statics])
    static = np.concatenate(statics)
    utt_offset = np.concatenate([[0], np.cumsum([len(x) for x in statics])]).astype(np.int64)
    occ_phone = np.array([phone_ids[p] for ps in phones_u for p in ps], dtype=np.int64)
    assigned = [assign_models(ps, phone_ids, context_ids, left=config.left_context,
                              classes=config.class_backoff) for ps in phones_u]
    occ_model = np.concatenate([a for a, _ in assigned])
    occ_offset = np.concatenate([[0], np.cumsum([len(ps) for ps in phones_u])]).astype(np.int64)
    pairs = [(o0 + i, m) for (_, members), o0 in zip(assigned, occ_offset[:-1].tolist(), strict=True)
             for i, ms_ in enumerate(members) for m in ms_]
    member_occ = np.array([o for o, _ in pairs], dtype=np.int64)
    member_model = np.array([m for _, m in pairs], dtype=np.int64)
    is_last = np.zeros(len(occ_phone), dtype=bool)
    is_last[occ_offset[1:] - 1] = True
    data = _Data(obs, static, utt_offset, occ_offset, occ_phone, occ_model, is_last, acoustic, phones_u,
                 member_occ, member_model)
    var_floor = config.var_floor * np.maximum(obs.var(0), 1e-12)
    bar.update(1)

    def fit(bounds: list[FloatArray], phones_only: bool = False) -> tuple[ModelSet, list[IntArray]]:
        """Models trained within ``bounds``: all ``M``, or (``phones_only``) the ``P`` context-independent
        ones, all that an alignment with them needs."""
        st, ln, md, frames = _segments_of(data, bounds, fr, P)
        if phones_only:
            keep = md < P
            st, ln, md = st[keep], ln[keep], md[keep]
        return train_models(obs, st, ln, md, P if phones_only else M, S, var_floor, config.dur_var_floor,
                            config.kmeans_iterations), frames

    # -- HMM: iteration 0, acoustic boundaries
    bar.set_postfix_str("hmm")
    models, acoustic_frames = fit(acoustic)
    iterations = [models]
    lags = [np.zeros(M)]
    bar.update(1)
    acoustic_first = np.concatenate([f[:-1] for f in acoustic_frames])
    acoustic_end_s = np.concatenate([b[1:] for b in acoustic])
    max_shift = int(round(config.max_shift_s * fr))
    current = acoustic
    movements: list[float] = []
    changes: list[float] = []
    mean_lag: list[float] = []

    align_ids = occ_phone if config.align_with == "phone" else occ_model

    def align(ms: ModelSet) -> IntArray:
        return align_utterances(obs, utt_offset, occ_offset, align_ids, acoustic_first, ms, max_shift,
                                config.align_skip)

    # -- PHMM: the analysis-synthesis loop (sec. 4.3, figure 5)
    for it in range(1, n_iter + 1):
        bar.set_postfix_str(f"phmm iteration {it}")
        n_u = np.diff(utt_offset)
        ms = iterations[-1]
        for r in range(config.align_passes):
            first = align(ms)
            nxt = np.concatenate([first[1:], [0]])
            ends = np.where(is_last, np.repeat(n_u, np.diff(occ_offset)), nxt)
            if r + 1 < config.align_passes:  # embedded re-estimation on the aligned segmentation
                ms, _ = fit([np.concatenate([[0.0], frame_to_time(ends[occ_offset[u]:occ_offset[u + 1]], fr)])
                             for u in range(len(acoustic))], phones_only=config.align_with == "phone")
        lag = estimate_lags(frame_to_time(ends, fr), acoustic_end_s, occ_phone, is_last, member_occ,
                            member_model, M, P, config.lag_prior)
        new = [shift_boundaries(acoustic[u], lag[occ_model[occ_offset[u]:occ_offset[u + 1] - 1]],
                                config.min_phone_s) for u in range(len(acoustic))]
        move = float(np.mean(np.abs(np.concatenate([a[1:-1] - b[1:-1] for a, b in zip(new, current,
                                                                                       strict=True)]))))
        # convergence is the change of the lags, not the lags: iteration 1's change is the lag itself
        change = float(np.mean(np.abs(lag - lags[-1])[occ_model[~is_last]]))
        models, _ = fit(new)
        iterations.append(models)
        lags.append(lag)
        movements.append(move)
        changes.append(change)
        mean_lag.append(float(np.mean(lag[occ_model[~is_last]])))
        current = new
        bar.update(1)
        if it >= 2 and change < config.tolerance_frames / fr:
            bar.update(n_iter - it)
            break

    # -- frame store and unit dictionaries (sec. 4.4, 6.1)
    scale = np.maximum(static.std(0), 1e-9)
    keys = np.array([phone_key(ps) for ps in originals], dtype=np.int64)
    pids = [occ_phone[occ_offset[u]:occ_offset[u + 1]] for u in range(len(phones_u))]
    store = static.astype(np.float32)
    store64 = store.astype(np.float64)
    conc = tda = None
    if "conc" in config.systems:
        bar.set_postfix_str("conc")
        # the acoustic times themselves, not the frames rounded up from them (half a frame late on average)
        conc = build_units(store64, utt_offset, [b * fr for b in acoustic], pids, keys, scale)
        bar.update(1)
    if "tda" in config.systems and len(iterations) > 1:
        bar.set_postfix_str("tda")
        # cut at the phasing boundaries (acoustic + lags, the last iteration's), the boundaries TDA's
        # targets are given at in synthesis: forced-alignment boundaries are another segmentation
        gbounds = [b * fr for b in current]
        tda = build_units(store64, utt_offset, gbounds, pids, keys, scale)
        bar.update(1)

    # -- baseline: smoothed per-model means, kernel width chosen on (part of) the training data
    base_means = base_sigma = None
    if "baseline" in config.systems:
        bar.set_postfix_str("baseline")
        st, ln, md, _ = _segments_of(data, acoustic, fr, P)
        rows = np.repeat(np.arange(len(st)), ln)
        fidx = np.repeat(st, ln) + (np.arange(int(ln.sum())) - np.repeat(np.cumsum(ln) - ln, ln))
        cnt = np.bincount(md[rows], minlength=M).astype(float)
        sums = np.stack([np.bincount(md[rows], weights=static[fidx, d], minlength=M)
                         for d in range(static.shape[1])], 1)
        base_means = np.where(cnt[:, None] > 0, sums / np.maximum(cnt, 1)[:, None], static.mean(0))
        sig = []
        pick = np.linspace(0, len(phones_u) - 1, min(len(phones_u), 60)).astype(int)
        for use_cd in (False, True):
            scores = []
            for s_sec in _baseline.SIGMAS_S:
                c = []
                for u in pick:
                    ids = (occ_model if use_cd else occ_phone)[occ_offset[u]:occ_offset[u + 1]]
                    step = _baseline.step_trajectory(base_means, ids, acoustic_frames[u])
                    x = _baseline.smooth(step, s_sec * fr)
                    c.append(_baseline.mean_correlation(x, statics[u]))
                scores.append(np.nanmean(c))
            sig.append(_baseline.SIGMAS_S[int(np.nanargmax(scores))])
        base_sigma = np.array(sig)
        bar.update(1)
    bar.close()

    report = {"utterances": len(corpus.utterances), "frames": int(len(obs)), "phones": P,
              "context_models": len(contexts), "phmm_iterations": len(iterations) - 1,
              "boundary_movement_s": movements, "lag_change_s": changes, "mean_lag_s": mean_lag}
    cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}
    model = ControlModel(parameters=list(corpus.parameters), frame_rate=fr, phones=inventory,
                         contexts=contexts, iterations=iterations, lags=np.stack(lags),
                         min_phone_s=config.min_phone_s, store=store, scale=scale, conc=conc, tda=tda,
                         base_means=base_means, base_sigma=base_sigma, train_keys=keys, report=report,
                         config=cfg)
    for cls in _systems.classes():  # each system's own training hook, after the shared passes
        if cls.name in config.systems:
            cls.train(model, corpus, config)
    return model
