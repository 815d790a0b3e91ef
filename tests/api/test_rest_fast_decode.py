"""The msgspec decoder of the usual request body accepts nothing that pydantic refuses, and what it
accepts it reads as pydantic does (lipsync.api.schemas.fast_request)."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import example, given, settings
from hypothesis import strategies as st
from lipsync import core
from lipsync.api import schemas
from lipsync.api.http.requests import parse_json_model
from lipsync.errors import InvalidInput

_numbers = st.one_of(st.floats(allow_nan=False, allow_infinity=False, width=64), st.integers(-10, 10**6))
_values = st.one_of(st.none(), st.booleans(), _numbers, st.text(max_size=4), st.just("1.5"), st.just([]))
_timed = st.fixed_dictionaries({"phone": st.sampled_from(["pau", "dh", "AH0", ""]), "start": _numbers,
                                "end": _numbers})
_options = st.fixed_dictionaries(
    {"phones": st.lists(_timed, max_size=4)},
    optional={"speaker": st.one_of(st.none(), st.text(max_size=3)),
              "system": st.sampled_from(["phmm", "hmm", "conc", "tda"]),
              "phone_set": st.one_of(st.none(), st.sampled_from(["arpabet", "ipa"])),
              "frame_rate": st.one_of(st.none(), _numbers),
              "target": st.sampled_from(["parameters", "arkit", "azure"])},
)
_KEYS = ["phones", "speaker", "system", "phone_set", "frame_rate", "target", "labels", "size", "extra"]
_PHONE_KEYS = ["phone", "start", "end", "duration", "extra"]


@st.composite
def _body(draw: st.DrawFn) -> dict[str, Any]:
    """A body of the usual form (which the fast path takes), then maybe a few changes of a key or of
    a phone's key to any JSON value, or a removal (which it may have to refuse)."""
    obj = draw(_options)
    for _ in range(draw(st.integers(0, 2))):
        phones = obj.get("phones")
        if isinstance(phones, list) and phones and isinstance(phones[0], dict) and draw(st.booleans()):
            phone = phones[draw(st.integers(0, len(phones) - 1))]
            key = draw(st.sampled_from(_PHONE_KEYS))
            if draw(st.booleans()):
                phone[key] = draw(_values)
            else:
                phone.pop(key, None)
        else:
            key = draw(st.sampled_from(_KEYS))
            if draw(st.booleans()):
                obj[key] = draw(st.one_of(_values, st.just({"format": "htk", "text": "0 100 pau\n"})))
            else:
                obj.pop(key, None)
    return obj


def _fields(r: Any) -> dict[str, Any]:
    out = {k: getattr(r, k) for k in ("speaker", "system", "phone_set", "frame_rate", "labels")}
    out["target"] = getattr(r, "target", None)
    ph = r.phones
    out["phones"] = (list(ph.phones), [float(x) for x in ph.start], [float(x) for x in ph.end]) \
        if isinstance(ph, core.TimedPhones) else ph
    return out


@settings(max_examples=400, deadline=None)
@given(_body(), st.sampled_from([schemas.TrajectoryIn, schemas.BoundaryIn]))
@example({"phones": [{"phone": "dh", "start": 0, "end": 1}], "frame_rate": 100}, schemas.TrajectoryIn)
@example({"phones": [{"phone": "dh", "start": 0.1, "end": 0.2}], "target": "arkit"}, schemas.BoundaryIn)
def test_fast_decoding_is_pydantic_on_a_subset(obj: dict[str, Any], model: Any) -> None:
    body = json.dumps(obj).encode()
    fast = schemas.fast_request(model, body)
    if fast is None:
        return
    try:
        slow = parse_json_model(model, body).to_domain()
    except InvalidInput as exc:  # pragma: no cover - the failure this test exists for
        raise AssertionError(f"fast path accepted what pydantic refuses: {body!r}: {exc.errors}") from exc
    assert type(fast) is type(slow)
    assert _fields(fast) == _fields(slow)


def test_the_usual_body_takes_the_fast_path_and_others_do_not() -> None:
    usual = {"speaker": "jd3", "phones": [{"phone": "dh", "start": 0.0, "end": 0.1}]}
    got = schemas.fast_request(schemas.TrajectoryIn, json.dumps(usual).encode())
    assert isinstance(got, core.TrajectoryRequest)
    for other in (
        {"phones": [{"phone": "dh", "duration": 0.1}]},
        {"labels": {"format": "htk", "text": "0 1000000 pau\n"}},
        {**usual, "size": 512},
        {"phones": [{"phone": "dh", "start": "0.0", "end": 0.1}]},
    ):
        assert schemas.fast_request(schemas.TrajectoryIn, json.dumps(other).encode()) is None
    assert schemas.fast_request(schemas.RenderIn, json.dumps(usual).encode()) is None
    assert schemas.fast_request(schemas.TrajectoryIn, b"{not json") is None
