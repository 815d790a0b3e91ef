"""The label-format registry: the single source of the label format names, their media types, file
suffixes and default phone sets. The service, the REST/gRPC schemas, ``openapi.yaml``, the proto's
documented values and the CLI read them from here; the client (which cannot import this package) keeps
copies that ``tests/test_registries.py`` checks against it.

A format is a :class:`LabelFormat` given to :func:`register` by its own module in this package (see
``docs/DESIGN.md``, "How to add a label format")."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from ..errors import FieldError, InvalidInput
from .common import LabelLine


@dataclass(frozen=True)
class LabelFormat:
    """One label format.

    ``name``: the wire name (``labels.format``); ``media_types``: raw-body content types, the first
    canonical (``text/x-htk-label``); ``default_phone_set``: the phone set (:data:`lipsync.phones.PHONE_SETS`)
    of its symbols when a request names none; ``parse_lines``: text -> :class:`LabelLine` list, raising
    :class:`lipsync.errors.LabelParseError` listing every bad line; ``suffixes``: lower-case file
    suffixes for the client's and CLI's format guess (``.lab``); ``description``: one phrase for the
    API docs; ``example``: a short sample body for the OpenAPI document; ``addressing``: what
    :attr:`LabelLine.line` holds (``line``: the 1-based source line,
    ``item``: a JSON item index, ``none``: nothing, 0), which :func:`lipsync.labels.locate` uses."""

    name: str
    media_types: tuple[str, ...]
    default_phone_set: str
    parse_lines: Callable[[str], list[LabelLine]]
    suffixes: tuple[str, ...] = ()
    description: str = ""
    example: str = ""
    addressing: Literal["line", "item", "none"] = "line"

    def __post_init__(self) -> None:
        if not self.name or not self.media_types:
            raise ValueError("a label format needs a name and at least one media type")


_FORMATS: dict[str, LabelFormat] = {}


def register(fmt: LabelFormat) -> LabelFormat:
    """Add ``fmt``; a name or media type already registered raises ``ValueError``. Returns ``fmt``."""
    if fmt.name in _FORMATS:
        raise ValueError(f"label format {fmt.name!r} is already registered")
    taken = by_media_type()
    clash = [m for m in fmt.media_types if m in taken]
    if clash:
        raise ValueError(f"media type(s) {clash} already belong to {taken[clash[0]].name!r}")
    _FORMATS[fmt.name] = fmt
    return fmt


def unregister(name: str) -> None:
    """Remove a format (tests register toy ones and clean up)."""
    _FORMATS.pop(name, None)


def get(name: str, field: str = "labels/format") -> LabelFormat:
    """The format called ``name``, or :class:`lipsync.errors.InvalidInput` naming ``field`` and the
    valid names."""
    fmt = _FORMATS.get(name)
    if fmt is None:
        raise InvalidInput(f"unknown label format {name!r}",
                           [FieldError(field, f"must be one of {', '.join(_FORMATS)}")])
    return fmt


def names() -> tuple[str, ...]:
    """The registered format names, in registration order."""
    return tuple(_FORMATS)


def formats() -> tuple[LabelFormat, ...]:
    """The registered formats, in registration order."""
    return tuple(_FORMATS.values())


def by_media_type() -> dict[str, LabelFormat]:
    """Media type (every one, canonical first per format) -> format."""
    return {m: f for f in _FORMATS.values() for m in f.media_types}


def by_suffix() -> dict[str, LabelFormat]:
    """File suffix (lower case, with the dot) -> format; the first format to claim a suffix keeps it."""
    out: dict[str, LabelFormat] = {}
    for f in _FORMATS.values():
        for s in f.suffixes:
            out.setdefault(s, f)
    return out
