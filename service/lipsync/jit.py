"""``numba.njit`` as the package compiles its kernels (:mod:`lipsync.control.kernels`, the JSON
formatter of :mod:`lipsync.api.wire`): ``nogil``, machine code cached on disk where numba finds a
writable place (``__pycache__`` beside the module, or ``NUMBA_CACHE_DIR``). ``NUMBA_DISABLE_JIT=1``
runs the same code as plain Python."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


def jit(fn: F) -> F:
    """``fn`` compiled on its first call; a read-only file system without ``NUMBA_CACHE_DIR`` has no
    cache location, and then each process compiles."""
    try:
        return numba.njit(cache=True, nogil=True)(fn)  # type: ignore[return-value]
    except RuntimeError:
        return numba.njit(nogil=True)(fn)  # type: ignore[return-value]
