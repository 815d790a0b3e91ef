"""What a request may cost, checked before its work starts, and its deadline, checked while it runs
(issue 19, attack 1). Protocol-free: both adapters and the live streams use it.

**Cost model.** Every stage of a trajectory or boundary request is linear in its size (the rig
conversions too, :func:`lipsync.rigs.visemes.viseme_activation`), so one number bounds its CPU time
and its answer's bytes::

    cost = frames_model x parameters      (synthesis: MLPG on the clone's frame rate)
         + frames_out x columns           (resampling, rig map, JSON/CSV encoding)
         + phones                         (normalisation, gestures, boundaries)

with ``frames = ceil(duration x rate) + 1``, ``columns`` the target's (6 parameters, 52 ARKit
shapes, 15 Oculus visemes; 0 for Azure events and for boundaries) plus :data:`MESH_FRAME_COST` for
a target computed from the clone's rig maps (a mesh per output frame). One unit is about 0.19 µs of
CPU on the development machine (a plain trajectory of 120 s at 1,000 Hz, 720,000 values, took
0.136 s with its JSON; as Oculus visemes 1.97 s, ARKit 3.38 s: in process, ``LipsyncService``
over models/jd3, cache off). A request over ``LIPSYNC_MAX_REQUEST_COST`` is a 422 naming the limit
before any work: the default (2,000,000, about 0.4 s) admits the longest utterance
(``LIPSYNC_MAX_DURATION`` 120 s) at 1,000 Hz as parameters (0.73 M) and at about 140 Hz as Oculus
visemes from rig maps.

**Deadlines.** :func:`run_until` runs a job in a thread under a deadline that :func:`checkpoint`
(called between the stages of the service's operations) enforces: a job whose caller has already
had its 504 stops at its next stage and frees its thread rather than burning its CPU to the end.

**Lanes.** :class:`Lane` is a bounded thread pool for one class of work: ``threads`` running and
``queue`` waiting, one more refused at once with :class:`~lipsync.errors.Overloaded` (503 /
RESOURCE_EXHAUSTED + Retry-After), so that large requests cannot take the threads the small ones
and the probes need.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

from ..errors import DeadlineExceeded, FieldError, InvalidInput, Overloaded
from .types import Prepared, TrajectoryRequest

T = TypeVar("T")


def _frames(duration: float, rate: float) -> int:
    return math.ceil(duration * rate) + 1


#: cost of a rig target's output frame beyond its columns: the articulation reconstructs the mesh
#: of every output frame (lipsync.rigs.geometry), 16 µs a frame for Oculus and 28 µs for ARKit on
#: models/jd3 against 0.19 µs per value of a plain trajectory (module docstring's command)
MESH_FRAME_COST = 100


#: columns_of's answers by (target, clone parameters, whether the clone has rig maps)
_COLUMNS: dict[tuple[str, tuple[str, ...], bool], int] = {}


def columns_of(p: Prepared) -> int:
    """Output cost per frame of a prepared request: its target's columns (the clone's parameters by
    default), plus :data:`MESH_FRAME_COST` for a target that reads the clone's rig maps (and the
    clone has them); 0 for a request without frames in its answer (boundaries, renders)."""
    if not isinstance(p.request, TrajectoryRequest):
        return 0
    target = getattr(p.request, "target", None) or "parameters"
    key = (target, tuple(p.clone.parameters), getattr(p.clone, "rigs", None) is not None)
    columns = _COLUMNS.get(key)
    if columns is None:  # once per (target, clone): every request asks it twice (size, then limit)
        columns = _columns(*key)
        if len(_COLUMNS) < 256:  # bounded against made-up target names
            _COLUMNS[key] = columns
    return columns


def _columns(target: str, parameters: tuple[str, ...], has_rigs: bool) -> int:
    from ..rigs import registry

    try:
        t = registry.get(target)
        columns = len(t.columns(list(parameters)))
    except Exception:  # an unknown target: refused by its own check, after this one
        return len(parameters)
    rigs = t.rigs == "required" or (t.rigs == "optional" and has_rigs)
    return columns + (MESH_FRAME_COST if rigs else 0)


def request_cost(p: Prepared) -> int:
    """The cost (module docstring) of a prepared request."""
    model = _frames(p.duration, float(p.clone.frame_rate)) * len(p.clone.parameters)
    out = _frames(p.duration, p.frame_rate) * columns_of(p)
    return model + out + len(p.phones)


def check_cost(p: Prepared, limit: int) -> None:
    """:class:`InvalidInput` (422) naming ``LIPSYNC_MAX_REQUEST_COST`` when ``p`` costs more."""
    cost = request_cost(p)
    if cost > limit:
        raise InvalidInput(
            f"the request costs {cost} (frames x columns + phones), over the limit of {limit}",
            [FieldError("frame_rate", f"{p.duration:.3f} s at {p.frame_rate:g} Hz with {columns_of(p)} "
                        f"column(s) and {len(p.phones)} phones costs {cost}; at most {limit} "
                        "(LIPSYNC_MAX_REQUEST_COST): a lower frame rate or a shorter utterance")],
        )


#: label lines allowed per phone of ``max_phones``: a TextGrid interval takes 4 lines, its tiers and
#: header a few dozen more; HTK, MBROLA and Festival one line per phone
LINES_PER_PHONE = 8
_LINE_SLACK = 1000


def check_label_lines(text: str, max_phones: int) -> None:
    """:class:`InvalidInput` (422) for label text of more lines than ``max_phones`` phones need, counted
    (in C, no parsing) before the parser spends ~10 µs a line on them: a 12-MB label of 10^6 bad
    lines is refused at once rather than parsed for 10 s into a million faults."""
    limit = LINES_PER_PHONE * max_phones + _LINE_SLACK
    n = text.count("\n")
    if n > limit:
        raise InvalidInput(
            f"the labels have {n} lines, more than {max_phones} phones need",
            [FieldError("labels", f"at most {limit} lines ({LINES_PER_PHONE} per phone of "
                        "LIPSYNC_MAX_PHONES, and a header)")],
        )


# ---------------------------------------------------------------------------------------------------
# deadlines

#: the largest cost (:func:`request_cost`) a request may have and still count as small: run where it
#: arrives (REST's event loop, a gRPC handler thread) rather than in a lane of large requests. A
#: sentence at the clone's rate is ~2,000; 20 s at 1,000 Hz as Oculus visemes (300,000) would hold
#: the event loop for ~0.1 s
SMALL_COST = 50_000


def by_size(service: Any, req: Any, small_duration: float) -> tuple[Any, bool]:
    """(what to run, whether it is small) for an utterance request ``req`` of ``service``: a
    request of up to 500 phones or 32 KiB of labels is prepared here (cheap) and is small when it
    lasts at most ``small_duration`` s and costs at most :data:`SMALL_COST`; a larger one is
    returned unprepared (its normalisation is work for the lane too)."""
    cheap = (req.phones is not None and len(req.phones) <= 500) or (
        req.labels is not None and len(req.labels.text) <= 32 * 1024
    )
    if not cheap:
        return req, False
    p = service.prepare(req)
    return p, p.duration <= small_duration and request_cost(p) <= SMALL_COST


_local = threading.local()


def checkpoint() -> None:
    """:class:`DeadlineExceeded` when the job running in this thread is past its deadline (none
    outside :func:`run_until`)."""
    deadline = getattr(_local, "deadline", None)
    if deadline is not None and time.monotonic() > deadline:
        raise DeadlineExceeded("the request was stopped at its deadline")


def run_until(deadline: float | None, fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` with ``deadline`` (``time.monotonic()`` seconds) enforced by :func:`checkpoint`."""
    before = getattr(_local, "deadline", None)
    _local.deadline = deadline
    try:
        checkpoint()  # a job that waited in a queue past its deadline does not start
        return fn(*args)
    finally:
        _local.deadline = before


@contextlib.contextmanager
def deadline_in(seconds: float | None) -> Iterator[None]:
    """The work of this thread, within the block, stops at its next :func:`checkpoint` once
    ``seconds`` have passed (``None``: no deadline of its own; an outer one stays)."""
    before = getattr(_local, "deadline", None)
    if seconds is not None:
        mine = time.monotonic() + seconds
        _local.deadline = mine if before is None else min(before, mine)
    try:
        yield
    finally:
        _local.deadline = before


def lower_priority(nice: int) -> None:
    """Lower the calling thread's scheduling priority by ``nice`` steps (its nice value + ``nice``,
    at most 19). Linux applies ``setpriority`` to one thread when given its id; elsewhere this does
    nothing."""
    if nice > 0 and sys.platform.startswith("linux"):
        tid = threading.get_native_id()
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))


class Lane:
    """A bounded thread pool for one class of work (module docstring). ``nice`` > 0 runs its
    threads at a lower CPU priority than the event loop's: on 2 cores, seconds of numba/NumPy work
    in them (which hold no GIL) would otherwise take the cores from the loop that answers the
    probes and the small requests, and the kernel's scheduler, not the GIL, would decide."""

    def __init__(self, name: str, threads: int, queue: int, retry_after: float, nice: int = 0) -> None:
        self.name = name
        self.capacity = threads + queue
        self.retry_after = retry_after
        self._executor = ThreadPoolExecutor(max_workers=threads, thread_name_prefix=f"lipsync-{name}",
                                            initializer=lower_priority, initargs=(nice,))
        self._admitted = 0
        self._lock = threading.Lock()

    @property
    def admitted(self) -> int:
        """Jobs running or waiting."""
        return self._admitted

    def submit(self, deadline: float | None, fn: Callable[..., T], *args: Any) -> Future[T]:
        """``fn(*args)`` under ``deadline`` (:func:`run_until`); :class:`Overloaded` at once when the
        lane's threads and queue are full."""
        with self._lock:
            if self._admitted >= self.capacity:
                raise Overloaded(
                    f"the server already has {self.capacity} {self.name} requests in hand",
                    self.retry_after,
                    [FieldError("body", f"at most {self.capacity} {self.name} requests at once")],
                )
            self._admitted += 1
        try:
            fut = self._executor.submit(run_until, deadline, fn, *args)
        except BaseException:
            self._release(None)
            raise
        fut.add_done_callback(self._release)
        return fut

    def _release(self, _: object) -> None:
        with self._lock:
            self._admitted -= 1

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


class Slots:
    """At most ``limit`` holders at once (live streams): :meth:`take` a slot or get
    :class:`~lipsync.errors.Overloaded` naming ``setting`` at once."""

    def __init__(self, what: str, limit: int, setting: str, retry_after: float) -> None:
        self.what, self.limit, self.setting, self.retry_after = what, limit, setting, retry_after
        self._sem = threading.BoundedSemaphore(limit)
        self._held = 0
        self._lock = threading.Lock()

    @property
    def held(self) -> int:
        return self._held

    def take(self, field: str = "body") -> Slot:
        """A slot, or :class:`~lipsync.errors.Overloaded` whose fault names ``field``."""
        if not self._sem.acquire(blocking=False):
            raise Overloaded(
                f"this server already has its {self.limit} {self.what} open",
                self.retry_after,
                [FieldError(field, f"at most {self.limit} {self.what} at once ({self.setting})")],
            )
        with self._lock:
            self._held += 1
        return Slot(self)

    def _give_back(self) -> None:
        with self._lock:
            self._held -= 1
        self._sem.release()


class Slot:
    """One taken slot of :class:`Slots`; :meth:`release` is idempotent."""

    def __init__(self, slots: Slots) -> None:
        self._slots: Slots | None = slots

    def release(self) -> None:
        slots, self._slots = self._slots, None
        if slots is not None:
            slots._give_back()
