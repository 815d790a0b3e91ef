"""Retries with backoff, shared by the REST and gRPC clients.

Every lipsync operation is a pure function of its request, so retrying one is safe. The service
answers ``503`` + ``Retry-After`` (REST) or ``RESOURCE_EXHAUSTED`` with ``retry-after`` metadata (gRPC)
when its bounded render queue is full: the client waits exactly the time asked. Without such a hint
(a refused connection, a ``502`` from a balancer whose replica died) it waits ``backoff * multiplier**k``
seconds, with a little jitter so that many clients do not retry in step. ``501`` / ``UNIMPLEMENTED``
(rendering disabled on the server) are never retried: a policy listing them is refused.
"""

from __future__ import annotations

import email.utils
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone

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


def parse_retry_after(value: str | None, now: Callable[[], float] = time.time) -> float | None:
    """Seconds to wait from a ``Retry-After`` value: delta-seconds (``"2"``, ``"1.5"``) or an HTTP date
    (RFC 9110 §10.2.3); ``None`` when absent or unreadable. Negative waits become 0."""
    if value is None:
        return None
    value = value.strip()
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


NO_RETRY = RetryPolicy(attempts=1)
