"""The synthesis cache: an LRU of control-model syntheses keyed by the prepared utterance, with a
doorkeeper that admits an utterance on its second request.

Why a doorkeeper: the models are deterministic and front ends repeat prompts, but most of a dialogue
is one-off utterances; storing those would evict the repeated prompts and pay for entries nobody
reads (each holds its frames and their JSON; on the benchmark's distinct utterances storing them cost
a fifth of the server's time). The hashes of the last ``4 x size`` utterances seen are kept.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from .metrics import Metrics
from .types import Prepared

#: a synthesis and its memo dict (the wire encodings of its frames, shared by every hit)
Entry = tuple[Any, dict[str, Any]]


class SynthesisCache:
    """At most ``size`` syntheses (0: none); hits and misses counted in ``metrics``. Cached frames
    are read-only."""

    def __init__(self, size: int, metrics: Metrics) -> None:
        self.size = size
        self._hits = metrics.synthesis_cache.labels("hit")  # bound once: a look-up per request
        self._misses = metrics.synthesis_cache.labels("miss")
        self.entries: OrderedDict[tuple[Any, ...], Entry] = OrderedDict()
        self.seen: OrderedDict[int, None] = OrderedDict()  # hashes of utterances not (yet) cached
        self._lock = threading.Lock()

    def get(self, p: Prepared, synthesize: Callable[[Prepared], Any]) -> Entry:
        """The synthesis of ``p`` and its memo dict, from the cache or ``synthesize(p)``."""
        if not self.size:
            return synthesize(p), {}
        # a tuple of strings and two byte strings: hashed and compared in C
        key = (p.speaker, p.system, p.phones, p.starts.tobytes(), p.ends.tobytes())
        h = hash(key)
        with self._lock:
            hit = self.entries.get(key)
            if hit is not None:
                self.entries.move_to_end(key)
                admit = False
            else:
                admit = h in self.seen
                if not admit:
                    self.seen[h] = None
                    while len(self.seen) > 4 * self.size:
                        self.seen.popitem(last=False)
        (self._hits if hit is not None else self._misses).inc()
        if hit is not None:
            return hit
        syn = synthesize(p)
        if not admit:
            return syn, {}
        if isinstance(syn.frames, np.ndarray):
            syn.frames.setflags(write=False)
        entry: Entry = (syn, {})
        with self._lock:
            self.seen.pop(h, None)
            self.entries[key] = entry
            while len(self.entries) > self.size:
                self.entries.popitem(last=False)
        return entry
