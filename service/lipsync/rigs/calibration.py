"""The physical calibration of the avatar rigs: ARKit blendshape weights and the Oculus visemes'
articulatory gains from :class:`lipsync.rigs.geometry.Articulation` (millimetres of real movement).

Every weight is a measure over a fixed physical span (:data:`SPAN_MM`), clipped to [0, 1]: the same
movement gives the same weight on any clone, and a clone that moves little shows little. The spans
are chosen from adult speech and anatomy (docs/avatars.md has the table and the reasons):

- ``jawOpen = jaw_opening / 25 mm`` (about half the adults' maximal voluntary interincisal opening of
  40-60 mm; speech uses up to ~15 mm, so an open vowel is 0.3-0.6): with the incisors 100 mm ahead of
  the condyle, 1.0 is a rotation of about 14 degrees;
- ``mouthClose = clip(jawOpen - max(aperture, 0) / 25 mm, 0, jawOpen)``: ARKit's mouthClose closes
  the lips against an open jaw, so with jawOpen opening the lips by ``jawOpen x 25 mm`` the lips
  are held together by what the jaw opens and the lips do not: never above jawOpen;
- ``mouthPress = compression / 3 mm``: only when the lips press past contact;
- rounding ``r = min((narrowing - 3 mm) / 9 mm, protrusion / 6 mm)`` (narrowing: rest width minus
  width; the first 3 mm are what opening the mouth alone draws in):
  ``mouthPucker = r``, ``mouthFunnel = r x aperture / 6 mm`` (rounded lips around an opening);
- spreading (each corner's outward movement ``s``): ``mouthStretch = s / 5 mm``,
  ``mouthSmile = s / 10 mm``;
- labiodental contact ``c = (3 mm - lip_teeth) / 2 mm`` (1 within 1 mm of the upper incisors, 0 from
  3 mm): ``mouthRollLower = c``, ``mouthUpperUp = max(upper-lip raise / 4 mm, c / 2)`` (the lower lip
  tucked under the incisors, the upper lip clear of them);
- ``mouthLowerDown`` = lower lip lowered relative to the chin / 4 mm, ``mouthShrugLower`` = raised /
  4 mm, ``jawForward`` = the jaw's translation / 8 mm.

Oculus visemes keep the phone's identity (:func:`lipsync.rigs.visemes.viseme_activation`) and scale
it by how much of the viseme's articulation the face shows: gain ``0.6 + 0.4 d`` with the degree ``d``
in [0, 1] of :func:`viseme_degrees` (a phone's viseme stays dominant where its activation is full).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .geometry import Articulation

FloatArray = NDArray[np.float64]

#: The physical span (mm) that maps to weight 1 (see the module docstring).
SPAN_MM: dict[str, float] = {
    "jaw_open": 25.0,
    "jaw_forward": 8.0,
    "press": 3.0,
    "narrowing": 9.0,
    "protrusion": 6.0,
    "funnel_aperture": 6.0,
    "stretch": 5.0,
    "smile": 10.0,
    "lip_raise": 4.0,
    "open_vowel": 12.0,
    "mid_vowel": 8.0,
    "spread_vowel": 4.0,
}
#: Mouth narrowing (mm below the rest width) that an open vowel's opening alone gives: no rounding.
NARROWING_FREE_MM = 3.0
#: Labiodental contact: full within NEAR, none beyond FAR (mm from the upper incisors' edge).
CONTACT_NEAR_MM, CONTACT_FAR_MM = 1.0, 3.0
#: A bilabial counts as closed at this aperture (mm) or less, open from OPEN.
CLOSED_MM, CLOSING_OPEN_MM = 0.5, 3.0
#: The least gain of a phone's viseme (its identity), the rest scaled by the articulation.
VISEME_FLOOR = 0.6


def _clip(x: FloatArray) -> FloatArray:
    return np.clip(x, 0.0, 1.0)


def contact(a: Articulation) -> FloatArray:
    """Labiodental contact (T,) in [0, 1] from the lower lip's distance to the upper incisors."""
    return _clip((CONTACT_FAR_MM - a.lip_teeth) / (CONTACT_FAR_MM - CONTACT_NEAR_MM))


def rounding(a: Articulation, rest_width: float) -> FloatArray:
    """Lip rounding (T,) in [0, 1]: narrowing *and* protrusion, the lesser of the two degrees. The
    narrowing (``rest_width - width``) counts from :data:`NARROWING_FREE_MM`: opening the mouth draws
    the corners in that much without rounding."""
    narrow = (rest_width - a.width - NARROWING_FREE_MM) / SPAN_MM["narrowing"]
    prot = a.protrusion / SPAN_MM["protrusion"]
    return _clip(np.minimum(narrow, prot))


def closure(a: Articulation) -> FloatArray:
    """Bilabial closure (T,) in [0, 1]: 1 at :data:`CLOSED_MM` of aperture or less, 0 from
    :data:`CLOSING_OPEN_MM`."""
    return _clip((CLOSING_OPEN_MM - a.aperture) / (CLOSING_OPEN_MM - CLOSED_MM))


def arkit_weights(a: Articulation, rest_width: float, names: tuple[str, ...]) -> FloatArray:
    """ARKit weights (T, len(names)) in [0, 1] (``names``: :data:`lipsync.rigs.maps.ARKIT_NAMES`)
    of articulation ``a``; ``rest_width`` (mm) the rest posture's mouth width. Shapes the lips and
    jaw do not drive (eyes, brows, cheeks, nose, tongue, sideways moves) stay 0."""
    T = len(a.aperture)
    w = np.zeros((T, len(names)))

    def put(name: str, value: FloatArray) -> None:
        w[:, names.index(name)] = _clip(value)

    jaw = _clip(a.jaw_opening / SPAN_MM["jaw_open"])
    put("jawOpen", jaw)
    put("jawForward", a.jaw_forward / SPAN_MM["jaw_forward"])
    put("mouthClose", np.minimum(jaw, jaw - np.maximum(a.aperture, 0.0) / SPAN_MM["jaw_open"]))
    press = a.compression / SPAN_MM["press"]
    put("mouthPressLeft", press)
    put("mouthPressRight", press)
    r = rounding(a, rest_width)
    put("mouthPucker", r)
    put("mouthFunnel", r * _clip(a.aperture / SPAN_MM["funnel_aperture"]))
    for side in ("Left", "Right"):
        s = np.maximum(getattr(a, f"corner_out_{side.lower()}"), 0.0)
        put(f"mouthStretch{side}", s / SPAN_MM["stretch"])
        put(f"mouthSmile{side}", s / SPAN_MM["smile"])
        put(f"mouthLowerDown{side}", getattr(a, f"lower_down_{side.lower()}") / SPAN_MM["lip_raise"])
    c = contact(a)
    put("mouthRollLower", c)
    for side in ("Left", "Right"):
        raise_ = getattr(a, f"upper_raise_{side.lower()}") / SPAN_MM["lip_raise"]
        put(f"mouthUpperUp{side}", np.maximum(raise_, 0.5 * c))
    put("mouthShrugLower", a.lower_raise / SPAN_MM["lip_raise"])
    return w


#: The Oculus visemes whose gain the articulation sets, and how (:func:`viseme_degrees`).
VISEME_MEASURE: dict[str, str] = {
    "PP": "bilabial closure (1 at 0.5 mm of aperture or less, 0 from 3 mm)",
    "FF": "labiodental contact (1 within 1 mm of the upper incisors, 0 from 3 mm)",
    "aa": "aperture / 12 mm",
    "E": "aperture / 8 mm",
    "ih": "spreading: width - rest width, / 4 mm",
    "oh": "rounding min((narrowing - 3 mm) / 9 mm, protrusion / 6 mm)",
    "ou": "rounding",
}


def viseme_degrees(a: Articulation, rest_width: float) -> dict[str, FloatArray]:
    """Degree (T,) in [0, 1] of each articulated Oculus viseme (:data:`VISEME_MEASURE`); the tongue
    and teeth visemes the mesh does not show are absent (gain 1)."""
    r = rounding(a, rest_width)
    return {
        "PP": closure(a),
        "FF": contact(a),
        "aa": _clip(a.aperture / SPAN_MM["open_vowel"]),
        "E": _clip(a.aperture / SPAN_MM["mid_vowel"]),
        "ih": _clip((a.width - rest_width) / SPAN_MM["spread_vowel"]),
        "oh": r,
        "ou": r,
    }


#: The ARKit calibration as a table (docs/avatars.md, ``python -m lipsync.rigs``): shapes -> rule.
ARKIT_TABLE: dict[str, str] = {
    "jawOpen": "jaw_opening / 25 mm (lower-incisor drop below closed teeth; ~14 degrees of rotation)",
    "jawForward": "jaw_forward / 8 mm (the chin's advance not explained by the rotation, vs rest)",
    "mouthClose": "jawOpen - max(aperture, 0) / 25 mm, clipped to [0, jawOpen]",
    "mouthPressLeft/Right": "compression / 3 mm (lips pressed past contact; 0 while they are apart)",
    "mouthPucker": "rounding r = min((narrowing - 3 mm) / 9 mm, protrusion / 6 mm)",
    "mouthFunnel": "r x aperture / 6 mm",
    "mouthStretchLeft/Right": "corner outward movement (vs rest) / 5 mm",
    "mouthSmileLeft/Right": "corner outward movement (vs rest) / 10 mm",
    "mouthRollLower": "labiodental contact c = (3 mm - lip-teeth distance) / 2 mm",
    "mouthUpperUpLeft/Right": "max(upper-lip raise (vs rest) / 4 mm, c / 2)",
    "mouthLowerDownLeft/Right": "lower-lip drop relative to the chin (vs rest) / 4 mm",
    "mouthShrugLower": "lower-lip raise relative to the chin (vs rest) / 4 mm",
}


def describe(rigs: Any) -> str:
    """The ARKit calibration (:data:`ARKIT_TABLE`) as a Markdown table, and the clone's rest posture
    (mm) where ``rigs`` (:class:`lipsync.rigs.maps.RigMaps`) carries its mesh geometry."""
    lines = ["| ARKit shape | weight (clipped to [0, 1]) |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in ARKIT_TABLE.items()]
    lines.append("| the other 34 | 0 (eyes, brows, cheeks, nose, tongue, sideways moves) |")
    geometry = getattr(rigs, "geometry", None)
    if geometry is not None:
        rest = geometry.articulation(geometry.rest_params[None])
        lines.append(f"\nrest posture: aperture {float(rest.aperture[0]):.2f} mm, width "
                     f"{float(rest.width[0]):.2f} mm, jaw opening {float(rest.jaw_opening[0]):.2f} mm, "
                     f"lower lip to upper incisors {float(rest.lip_teeth[0]):.2f} mm")
    return "\n".join(lines)
