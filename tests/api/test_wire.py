"""The shared wire helpers (lipsync.api.wire): the compiled JSON formatter of trajectory frames
against json.dumps of the rounded numbers, problem documents, bearer tokens, byte limits."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lipsync.api import wire
from lipsync.errors import FieldError, InvalidInput, PayloadTooLarge


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e13, 1e13, allow_nan=False), min_size=1, max_size=24), st.integers(0, 6))
def test_fixed_json_reads_back_as_the_rounded_numbers(values: list[float], decimals: int) -> None:
    x = np.array(values + [0.5, -0.5, -4e-6, 1e-5, -2.0, 123.456789])[:, None].repeat(2, axis=1)
    out = wire.fixed_json(x, decimals)
    if np.abs(x).max() >= 1e12:
        assert len(out) == 0
        return
    text = out.tobytes().decode("ascii")
    np.testing.assert_array_equal(np.array(json.loads(text)), np.round(x, decimals))
    assert "-0." + "0" * decimals + "," not in text and "e" not in text


def test_fixed_json_refuses_what_it_cannot_write() -> None:
    for bad in (np.nan, np.inf, -np.inf, 1e12):
        assert len(wire.fixed_json(np.array([[0.0, bad]]), 5)) == 0
    assert wire.fixed_json(np.zeros((0, 3)), 5).tobytes() == b"[]"
    assert wire.fixed_json(np.array([[1.0, -0.25]]), 2).tobytes() == b"[[1.00,-0.25]]"




def test_problem_document_names_the_fields() -> None:
    doc = wire.problem_document(404, "Not found", "no route", [FieldError("path", "no route")])
    assert doc == {"type": "https://lipsync.dev/problems/not-found", "title": "Not found", "status": 404,
                   "detail": "no route", "errors": [{"field": "path", "reason": "no route"}]}


def test_bearer_tokens() -> None:
    keys = [b"k1", b"k2"]
    assert wire.bearer_ok("Bearer k2", keys) and wire.bearer_ok("bearer k1 ", keys)
    assert not wire.bearer_ok("Bearer k3", keys) and not wire.bearer_ok("Basic k1", keys)
    assert not wire.bearer_ok("", keys) and not wire.bearer_ok("Bearer", keys)


async def _chunks(*parts: bytes) -> AsyncIterator[bytes]:
    for p in parts:
        yield p


def test_byte_limits_and_json_lines() -> None:
    assert asyncio.run(wire.read_limited(_chunks(b"ab", b"c"), 3)) == b"abc"
    with pytest.raises(PayloadTooLarge) as big:
        asyncio.run(wire.read_limited(_chunks(b"ab", b"cd"), 3))
    assert big.value.errors[0].field == "body"

    async def lines(*parts: bytes) -> list[object]:
        return [x async for x in wire.json_lines(_chunks(*parts), 100)]

    assert asyncio.run(lines(b'{"a":', b'1}\n\n[2]')) == [{"a": 1}, [2]]
    with pytest.raises(InvalidInput) as bad:
        asyncio.run(lines(b'{"a":1}\nnope\n'))
    assert bad.value.errors[0].line == 2


def test_warm_up_compiles_the_formatter_for_read_only_frames_too() -> None:
    # numba specialises on the writeable flag: the synthesis cache's read-only frames would have
    # loaded a second version on the event loop at the first cached answer (~0.1 s held)
    from lipsync.api import wire

    wire.warm_up()
    before = len(wire.fixed_json.signatures)
    frames = np.arange(12.0).reshape(4, 3) / 7
    frames.flags.writeable = False
    assert wire.frames_json(frames) == wire.frames_json(frames.copy())
    assert len(wire.fixed_json.signatures) == before >= 2
