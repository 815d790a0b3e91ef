"""The retry policy of every client, written once and free of I/O, and the two loops that drive it.

Every lipsync operation is a pure function of its request, so retrying one is safe. The service
answers ``503`` + ``Retry-After`` (REST) or ``RESOURCE_EXHAUSTED`` with ``retry-after`` metadata (gRPC)
when its bounded render queue is full: the client waits exactly the time asked. Without such a hint
(a refused connection, a ``502`` from a balancer whose replica died) it waits ``backoff * multiplier**k``
seconds, with a little jitter so that many clients do not retry in step. ``501`` / ``UNIMPLEMENTED``
(rendering disabled on the server) are never retried: a policy listing them is refused.

The policy is a flow in the way httpx drives its auth flows: :meth:`RetryPolicy.flow` is a generator
that yields decisions (:class:`Send` one try, :class:`Sleep` so long) and is sent, after each try,
``None`` (a success) or the :class:`Fault` that the try met, as plain data. It never sees a socket,
a response object or a clock, so tests drive it with fake faults. :func:`drive` and
:func:`drive_async` are the only loops that run it, one per concurrency model, shared by the REST
and gRPC clients; each client supplies its try (the I/O) and its ``judge`` (a response or an
exception of its transport turned into a :class:`Fault`, no I/O).
"""

from __future__ import annotations

import email.utils
import math
import random
import time
from collections.abc import Awaitable, Callable, Generator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Generic, TypeVar

#: HTTP statuses retried: 429 and 503 ask the client to come back; 502 is a balancer whose replica
#: went away. 504 (the service's own time limit) is not: the same request would take as long again.
RETRY_STATUSES: frozenset[int] = frozenset({429, 502, 503})

#: gRPC codes retried, for the same reasons.
RETRY_CODES: frozenset[str] = frozenset({"RESOURCE_EXHAUSTED", "UNAVAILABLE"})

#: Never retried, whatever a policy lists: ``501`` / ``UNIMPLEMENTED`` say the server does not do this
#: at all (rendering disabled on it, ``--workers 0``; an RPC it does not know), so asking again, even
#: after a wait, gets the same answer.
NEVER_STATUSES: frozenset[int] = frozenset({501})
NEVER_CODES: frozenset[str] = frozenset({"UNIMPLEMENTED"})

T = TypeVar("T")


def parse_retry_after(value: str | bytes | None, now: Callable[[], float] = time.time) -> float | None:
    """Seconds to wait from a ``Retry-After`` value: delta-seconds (``"2"``, ``"1.5"``) or an HTTP date
    (RFC 9110 §10.2.3); ``None`` when absent or unreadable. Negative waits become 0."""
    if value is None:
        return None
    value = (value.decode("latin-1") if isinstance(value, bytes) else value).strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when.tzinfo is None:
            when = when.replace(tzinfo=timezone.utc)
        seconds = (when - datetime.fromtimestamp(now(), timezone.utc)).total_seconds()
    if not math.isfinite(seconds):
        return None
    return max(0.0, seconds)


@dataclass(frozen=True)
class Fault:
    """What one failed try met, as the policy needs to know it. ``status``: the HTTP status of an
    answer; ``code``: the gRPC status code's name; ``retry_after``: the server's wait (s), parsed;
    ``connection``: no server answered (refused, reset, broken before an answer). A fault with none
    of them (a read timeout, a proxy's refusal) is never retried."""

    status: int | None = None
    code: str | None = None
    retry_after: float | None = None
    connection: bool = False


@dataclass(frozen=True)
class Send:
    """Decision: make a try, then send the flow its outcome (``None`` or a :class:`Fault`)."""


@dataclass(frozen=True)
class Sleep:
    """Decision: wait ``seconds``, then resume the flow (send it ``None``)."""

    seconds: float


Decision = Send | Sleep

#: A running policy: yields decisions, is sent outcomes, returns the number of tries when the last
#: outcome is final (a success, or a fault it gives up on).
Flow = Generator[Decision, Fault | None, int]


@dataclass(frozen=True)
class RetryPolicy:
    """``attempts``: tries in all (1 = no retry). A server's ``Retry-After`` is honoured as given; one
    above ``max_delay`` ends the retries (the client raises rather than wait that long, or sooner than
    asked). Without one, the k-th retry waits ``min(max_delay, backoff * multiplier**k)`` times a random
    factor in ``[1 - jitter, 1 + jitter]``."""

    attempts: int = 4
    backoff: float = 0.25
    multiplier: float = 2.0
    max_delay: float = 30.0
    jitter: float = 0.1
    statuses: frozenset[int] = RETRY_STATUSES
    codes: frozenset[str] = RETRY_CODES
    retry_transport_errors: bool = True
    random: Callable[[], float] = field(default=random.random, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError("attempts must be at least 1")
        never = [str(s) for s in sorted(set(self.statuses) & NEVER_STATUSES)]
        never += sorted(set(self.codes) & NEVER_CODES)
        if never:
            raise ValueError(f"{', '.join(never)}: the server does not do this at all; a retry cannot help")

    def delay(self, retry: int, retry_after: float | None) -> float | None:
        """Seconds to wait before retry number ``retry`` (0-based), or ``None``: give up."""
        if retry + 1 >= self.attempts:
            return None
        if retry_after is not None:
            return retry_after if retry_after <= self.max_delay else None
        base = min(self.max_delay, self.backoff * self.multiplier**retry)
        return base * (1.0 + self.jitter * (2.0 * self.random() - 1.0))

    def retries(self, fault: Fault) -> bool:
        """Whether ``fault`` is of a kind this policy retries at all (attempts and waits aside). A
        connection fault that carries a gRPC code (``UNAVAILABLE``) needs that code listed too."""
        if fault.status in NEVER_STATUSES or fault.code in NEVER_CODES:
            return False  # __post_init__ keeps them out of a policy; a fault may still carry one
        listed = (fault.status is not None and fault.status in self.statuses) or (
            fault.code is not None and fault.code in self.codes
        )
        if fault.connection:
            return self.retry_transport_errors and (fault.code is None or listed)
        return listed

    def wait(self, retry: int, fault: Fault) -> float | None:
        """Seconds to wait after ``fault`` before retry number ``retry`` (0-based), or ``None``."""
        return self.delay(retry, fault.retry_after) if self.retries(fault) else None

    def flow(self) -> Flow:
        """The policy as a generator of decisions (module docstring): ``Send``, then after each
        fault either ``Sleep(wait)`` and ``Send`` again, or the end, returning the tries made."""
        retry = 0
        while True:
            fault = yield Send()
            wait = None if fault is None else self.wait(retry, fault)
            if wait is None:
                return retry + 1
            yield Sleep(wait)
            retry += 1


NO_RETRY = RetryPolicy(attempts=1)


@dataclass(frozen=True)
class Tried(Generic[T]):
    """The last try of a driven flow: ``outcome`` (the transport's result, or the exception it
    raised), its ``fault`` (``None``: a success) and the ``attempts`` made in all."""

    outcome: T | Exception
    fault: Fault | None
    attempts: int

    def result(self, error: Callable[[T | Exception, int], Exception]) -> T:
        """The successful outcome, or ``error(outcome, attempts)`` raised (chained to the
        transport's exception, when the outcome is one)."""
        if self.fault is None and not isinstance(self.outcome, Exception):
            return self.outcome
        cause = self.outcome if isinstance(self.outcome, Exception) else None
        raise error(self.outcome, self.attempts) from cause


@dataclass
class _Driver(Generic[T]):
    """The bookkeeping both loops share: the flow, the judge and the last outcome."""

    flow: Flow
    judge: Callable[[T | Exception], Fault | None]
    outcome: T | Exception | None = None
    fault: Fault | None = None

    def tried(self, outcome: T | Exception) -> Decision | Tried[T]:
        """Records a try's outcome and returns the flow's next decision, or the end."""
        self.outcome, self.fault = outcome, self.judge(outcome)
        return self.resume(self.fault)

    def resume(self, sent: Fault | None) -> Decision | Tried[T]:
        try:
            return self.flow.send(sent)
        except StopIteration as stop:
            assert self.outcome is not None
            return Tried(self.outcome, self.fault, stop.value)


def drive(
    policy: RetryPolicy,
    send: Callable[[], T],
    judge: Callable[[T | Exception], Fault | None],
    sleep: Callable[[float], None],
    errors: tuple[type[Exception], ...],
) -> Tried[T]:
    """Runs ``policy``'s flow with blocking I/O: ``send()`` for each try (``errors`` it raises are
    outcomes too, judged like answers), ``sleep(s)`` for each wait."""
    run = _Driver[T](policy.flow(), judge)
    step: Decision | Tried[T] = next(run.flow)
    while not isinstance(step, Tried):
        if isinstance(step, Sleep):
            sleep(step.seconds)
            step = run.resume(None)
            continue
        try:
            outcome: T | Exception = send()
        except errors as exc:
            outcome = exc
        step = run.tried(outcome)
    return step


async def drive_async(
    policy: RetryPolicy,
    send: Callable[[], Awaitable[T]],
    judge: Callable[[T | Exception], Fault | None],
    sleep: Callable[[float], Awaitable[None]],
    errors: tuple[type[Exception], ...],
) -> Tried[T]:
    """:func:`drive` for asyncio: ``send()`` and ``sleep(s)`` are awaited."""
    run = _Driver[T](policy.flow(), judge)
    step: Decision | Tried[T] = next(run.flow)
    while not isinstance(step, Tried):
        if isinstance(step, Sleep):
            await sleep(step.seconds)
            step = run.resume(None)
            continue
        try:
            outcome: T | Exception = await send()
        except errors as exc:
            outcome = exc
        step = run.tried(outcome)
    return step
