"""JSON from a client, read within limits (issue 19, attack 8): every fault of the text is a
:class:`JsonFault` (a ``ValueError`` with a reason a caller turns into its 400/422), never the
``RecursionError`` of a document nested thousands deep or the ``ValueError`` of an integer of more
than 4,300 digits that :func:`json.loads` raises. Stdlib only, for the label parsers and both wire
adapters alike.

Limits: integers of at most :data:`MAX_INT_DIGITS` digits (a frame rate or a time needs a handful;
the bound also caps the quadratic cost of converting long digit strings), nesting at most
:data:`MAX_DEPTH` deep (checked on the parsed value; deeper text fails in the parser itself, at
about 1,000 levels, with the same fault), ``NaN`` and ``Infinity`` refused (not JSON).
"""

from __future__ import annotations

import json
from typing import Any

#: the longest integer literal accepted (digits)
MAX_INT_DIGITS = 64
#: the deepest nesting of arrays and objects accepted
MAX_DEPTH = 64


class JsonFault(ValueError):
    """Text that is not JSON within the limits; ``line`` is 1-based where known."""

    def __init__(self, reason: str, line: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.line = line


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise JsonFault(f"an integer of {len(text.lstrip('-'))} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _constant(name: str) -> Any:
    raise JsonFault(f"{name} is not a JSON number")


def _depth(value: Any) -> int:
    """Nesting depth of a parsed value (iterative: no recursion of its own)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            v = v.values()
        elif not isinstance(v, list):
            continue
        deepest = max(deepest, d)
        if d > MAX_DEPTH:
            return d
        stack.extend((c, d + 1) for c in v if isinstance(c, (list, dict)))
    return deepest


def loads(text: str | bytes) -> Any:
    """The value of JSON ``text``; :class:`JsonFault` when it is not JSON within the limits."""
    try:
        value = json.loads(text, parse_int=_int, parse_constant=_constant)
    except JsonFault:
        raise
    except json.JSONDecodeError as exc:
        raise JsonFault(exc.msg, exc.lineno) from None
    except RecursionError:
        raise JsonFault(f"nested deeper than {MAX_DEPTH} levels") from None
    except (UnicodeDecodeError, ValueError) as exc:  # bytes that are no UTF-8; what int() refuses
        raise JsonFault(str(exc)) from None
    if _depth(value) > MAX_DEPTH:
        raise JsonFault(f"nested deeper than {MAX_DEPTH} levels")
    return value
