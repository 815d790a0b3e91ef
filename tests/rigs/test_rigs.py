"""Rig maps (lipsync.rigs): ARKit / Oculus / Azure outputs from the physical movement of a shape
model's mesh (lipsync.rigs.geometry, lipsync.rigs.calibration)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from avatar_support import PARAMS, linear_shape_model
from lipsync.rigs import (
    ARKIT_NAMES,
    OCULUS_NAMES,
    RigMaps,
    azure_events,
    fit_rig_maps,
    viseme_activation,
)
from lipsync.segments import Segment, from_durations


def _linear_shape_model() -> Any:
    return linear_shape_model()


@pytest.fixture(scope="module")
def shape() -> Any:
    return _linear_shape_model()


@pytest.fixture(scope="module")
def rigs(shape: Any) -> RigMaps:
    return fit_rig_maps(shape)


def _frames(**kw: float) -> np.ndarray:
    p = np.zeros((1, len(PARAMS)))
    for k, val in kw.items():
        p[0, PARAMS.index(k)] = val
    return p


def _closing_lips3(rigs: RigMaps, jaw1: float) -> float:
    """The lips3 value that brings the inner lips together at this jaw opening (fitted measure)."""
    ap = rigs.measure_names.index("aperture")
    a0 = rigs.measures(_frames(jaw1=jaw1))[0, ap]
    slope = rigs.measure_matrix[ap, PARAMS.index("lips3")]
    return float(-a0 / slope)


def test_fit_is_exact_for_a_linear_model(rigs: RigMaps) -> None:
    assert min(rigs.report["r2"].values()) > 0.999999 or all(
        v > 0.999999 or v == 0 for v in rigs.report["r2"].values())
    assert rigs.arkit_matrix.shape == (52, 6) and len(ARKIT_NAMES) == 52 and len(set(ARKIT_NAMES)) == 52


def test_arkit_shapes_and_ranges(rigs: RigMaps) -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(-4, 4, size=(200, 6))
    w = rigs.arkit(p)
    assert w.shape == (200, 52) and w.min() >= 0.0 and w.max() <= 1.0
    jaw, close = ARKIT_NAMES.index("jawOpen"), ARKIT_NAMES.index("mouthClose")
    assert np.all(w[:, close] <= w[:, jaw])
    # shapes the lips and jaw do not drive stay 0
    for name in ARKIT_NAMES:
        if name.startswith(("eye", "brow", "cheek", "nose", "tongue")):
            assert np.all(w[:, ARKIT_NAMES.index(name)] == 0.0), name
    # physical units: jawOpen is the lower incisors' drop over 25 mm, whatever the parameter range
    a = rigs.articulation(p)
    np.testing.assert_allclose(w[:, jaw], np.clip(a.jaw_opening / 25.0, 0, 1), atol=1e-12)


def test_weights_follow_the_mesh_not_the_parameter_scale(shape: Any) -> None:
    """A clone whose parameters are scaled (basis x 2, parameters / 2: the same meshes) gets the
    same weights: nothing is normalised to a clone's own range."""
    from types import SimpleNamespace

    double = SimpleNamespace(**{**vars(shape), "basis": 2.0 * shape.basis,
                                "reconstruct": lambda p: shape.reconstruct(2.0 * np.asarray(p))})
    p = np.random.default_rng(2).uniform(-2, 2, size=(50, 6))
    np.testing.assert_allclose(fit_rig_maps(double).arkit(p / 2.0), fit_rig_maps(shape).arkit(p), atol=1e-9)


def test_arkit_directions(rigs: RigMaps) -> None:
    def w(name: str, **kw: float) -> float:
        return float(rigs.arkit(_frames(**kw))[0, ARKIT_NAMES.index(name)])

    assert w("jawOpen", jaw1=2.0) > w("jawOpen", jaw1=0.5) > w("jawOpen", jaw1=-2.0)
    assert w("mouthPucker", lips1=2.0) > 0.3 and w("mouthStretchLeft", lips1=2.0) == 0.0
    assert w("mouthStretchLeft", lips1=-2.0) > 0.3 and w("mouthStretchRight", lips1=-2.0) > 0.3
    assert w("mouthPucker", lips1=-2.0) == 0.0 and w("mouthFunnel", lips1=-2.0) == 0.0
    assert w("mouthUpperUpLeft", lips2=2.0) > 0.5 and w("mouthUpperUpRight", lips2=2.0) > 0.5
    assert w("mouthLowerDownLeft", lips3=2.0) > 0.5
    assert w("jawForward", jaw2=2.0) > 0.2 and w("jawForward", jaw2=-2.0) == 0.0
    # a bilabial closure (jaw a little open, lower lip raised past the upper): mouthClose = jawOpen,
    # pressed; an open vowel: no mouthClose, no press
    bilabial = {"jaw1": 0.3, "lips3": _closing_lips3(rigs, 0.3) - 1.0}
    vowel = {"jaw1": 2.0, "lips3": 0.3}
    assert w("mouthClose", **bilabial) == pytest.approx(w("jawOpen", **bilabial))
    assert w("mouthClose", **vowel) < 0.05
    assert w("mouthPressLeft", **bilabial) > 0.3 and w("mouthPressLeft", **vowel) == 0.0
    assert w("mouthPressLeft", **{"jaw1": 0.3, "lips3": _closing_lips3(rigs, 0.3) + 0.5}) == 0.0
    assert w("jawOpen", **vowel) > w("jawOpen", **bilabial) + 0.1


def test_calibration_rules() -> None:
    """The spans of lipsync.rigs.calibration on hand-made articulations (mm)."""
    from lipsync.rigs.calibration import arkit_weights
    from lipsync.rigs.geometry import Articulation

    def art(**kw: float) -> Articulation:
        base = {k: 0.0 for k in Articulation.__dataclass_fields__}
        base.update({"width": 50.0, "lip_teeth": 5.0, **kw})
        return Articulation(**{k: np.array([v]) for k, v in base.items()})

    def w(a: Articulation, name: str) -> float:
        return float(arkit_weights(a, 50.0, ARKIT_NAMES)[0, ARKIT_NAMES.index(name)])

    assert w(art(jaw_opening=12.5), "jawOpen") == pytest.approx(0.5)
    assert w(art(jaw_opening=10.0, aperture=0.0), "mouthClose") == pytest.approx(0.4)
    assert w(art(jaw_opening=10.0, aperture=10.0), "mouthClose") == 0.0
    assert w(art(jaw_opening=2.0, aperture=-1.0), "mouthClose") == pytest.approx(0.08)
    assert w(art(compression=1.5), "mouthPressLeft") == pytest.approx(0.5)
    labiodental = art(lip_teeth=0.5)
    assert w(labiodental, "mouthRollLower") == 1.0 and w(labiodental, "mouthUpperUpLeft") >= 0.5
    assert w(art(lip_teeth=4.0), "mouthRollLower") == 0.0
    rounded = art(width=38.0, protrusion=6.0, aperture=3.0)
    assert w(rounded, "mouthPucker") == 1.0 and w(rounded, "mouthFunnel") == pytest.approx(0.5)
    spread = art(width=58.0, corner_out_left=4.0, corner_out_right=4.0)
    assert w(spread, "mouthStretchLeft") == pytest.approx(0.8)
    assert w(spread, "mouthSmileRight") == pytest.approx(0.4)
    assert w(spread, "mouthPucker") == 0.0


def test_bundle_round_trip_and_faults(rigs: RigMaps) -> None:
    from dataclasses import replace

    section, arrays = rigs.to_bundle()
    back = RigMaps.from_bundle(section, arrays)
    assert back.geometry is None  # the geometry is the shape model's, attached by rigs_for
    p = np.random.default_rng(1).normal(size=(10, 6))
    again = replace(back, geometry=rigs.geometry)
    np.testing.assert_array_equal(again.arkit(p), rigs.arkit(p))
    np.testing.assert_array_equal(again.oculus(p, np.arange(10) / 100, [Segment("b", 0, 0.1)]),
                                  rigs.oculus(p, np.arange(10) / 100, [Segment("b", 0, 0.1)]))
    # without the mesh: the fitted linear measures, the same aperture and width
    np.testing.assert_allclose(back.articulation(p).aperture, rigs.articulation(p).aperture, atol=1e-6)
    assert back.arkit(p).shape == (10, 52)
    bad = dict(arrays)
    bad["arkit_matrix"] = arrays["arkit_matrix"][:, :5]
    with pytest.raises(ValueError, match="arkit_matrix"):
        RigMaps.from_bundle(section, bad)
    with pytest.raises(ValueError, match="format"):
        RigMaps.from_bundle({**section, "format": "x"}, arrays)
    with pytest.raises(KeyError):
        RigMaps.from_bundle(section, {k: v for k, v in arrays.items() if k != "arkit_bias"})


def test_clone_saves_and_loads_rigs(tmp_path: Any, rigs: RigMaps) -> None:
    from lipsync.bundle import read_bundle, write_bundle

    section, arrays = rigs.to_bundle()
    write_bundle(tmp_path / "c", {"rigs": section}, {"rigs": arrays})
    manifest, files = read_bundle(tmp_path / "c")
    back = RigMaps.from_bundle(manifest["rigs"], files["rigs"])
    np.testing.assert_array_equal(back.arkit_matrix, rigs.arkit_matrix)


def test_viseme_activation_sums_to_one_and_crossfades() -> None:
    segs = from_durations([("pau", 0.2), ("m", 0.08), ("aa", 0.15), ("pau", 0.2)])
    t = np.arange(0, 0.7, 0.01)
    a = viseme_activation(t, segs, crossfade_s=0.06)
    assert a.shape == (len(t), 15)
    np.testing.assert_allclose(a.sum(axis=1), 1.0)
    pp, aa = OCULUS_NAMES.index("PP"), OCULUS_NAMES.index("aa")
    assert a[np.searchsorted(t, 0.24), pp] == pytest.approx(1.0)
    assert a[np.searchsorted(t, 0.35), aa] == pytest.approx(1.0)
    # half-way through the boundary at 0.28 s the two visemes share the frame
    mid = viseme_activation(np.array([0.28]), segs, 0.06)[0]
    assert mid[pp] == pytest.approx(0.5) and mid[aa] == pytest.approx(0.5)


def test_oculus_bilabial_and_open_vowel(rigs: RigMaps) -> None:
    segs = from_durations([("pau", 0.1), ("b", 0.1), ("aa", 0.1), ("m", 0.1), ("pau", 0.1)])
    t = np.array([0.15, 0.25, 0.35])
    closed = _frames(jaw1=0.3, lips3=_closing_lips3(rigs, 0.3))[0]
    open_ = _frames(jaw1=2.0, lips3=2.0)[0]
    p = np.stack([closed, open_, closed])
    w = rigs.oculus(p, t, segs)
    assert w.shape == (3, 15) and w.min() >= 0 and w.max() <= 1
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    pp, aa, sil = (OCULUS_NAMES.index(n) for n in ("PP", "aa", "sil"))
    assert w[0, pp] > 0.95 and w[2, pp] > 0.95 and w[1, pp] == 0
    assert w[1, aa] > 0.7 and w[0, aa] == 0
    # a /b/ whose lips do not close is a weaker PP (the rest goes to sil), still the phone's viseme
    w_open_b = rigs.oculus(open_[None], t[:1], segs)
    assert 0.6 <= w_open_b[0, pp] < w[0, pp] - 0.3 and w_open_b[0, sil] == pytest.approx(1 - w_open_b[0, pp])


def test_azure_events() -> None:
    segs = from_durations([("pau", 0.1), ("m", 0.05), ("b", 0.05), ("aa", 0.1), ("pau", 0.1)])
    ev = azure_events(segs)
    assert [e.viseme_id for e in ev] == [0, 21, 2, 0]
    assert [round(e.offset, 3) for e in ev] == [0.0, 0.1, 0.2, 0.3]
    assert all(0 <= e.viseme_id <= 21 for e in ev) and ev[1].audio_offset_ticks == 1_000_000


def test_fit_on_a_guided_pca_shape_model() -> None:
    """The real ShapeModel (guided PCA fitted on frames of the test double plus noise): its ranges
    (1st-99th percentiles) set the box, and the directions survive the refit."""
    from avatar_support import guided_pca_model

    model = guided_pca_model()
    rigs = fit_rig_maps(model)
    assert rigs.parameters == model.parameters
    box = np.array([model.ranges[n] for n in model.parameters])
    np.testing.assert_allclose(rigs.report["box"], box)
    assert rigs.report["r2"]["jaw_drop"] > 0.999

    def w(name: str, **kw: float) -> float:
        p = np.zeros((1, 6))
        for k, v in kw.items():
            p[0, model.parameters.index(k)] = v
        return float(rigs.arkit(p)[0, ARKIT_NAMES.index(name)])

    hi = {n: float(model.ranges[n][1]) for n in model.parameters}
    assert w("jawOpen", jaw1=hi["jaw1"]) > w("jawOpen") + 0.05
    assert w("mouthPucker", lips1=hi["lips1"]) > 0.5
    assert w("mouthUpperUpLeft", lips2=hi["lips2"]) > 0.5
    assert w("mouthLowerDownRight", lips3=hi["lips3"]) > 0.5
    assert w("jawForward", jaw2=hi["jaw2"]) > 0.2


def test_clone_with_rigs_saves_checks_and_loads(tmp_path: Any) -> None:
    from avatar_support import build_face_clone
    from lipsync.clone import check_clone, load_clone
    from lipsync.rigs import rigs_for

    path = build_face_clone(tmp_path / "face")
    assert check_clone(path) == []
    clone = load_clone(path)
    assert isinstance(clone.rigs, RigMaps) and clone.rigs.parameters == clone.shape.parameters
    with_mesh = rigs_for(clone)
    assert with_mesh is not None and with_mesh.geometry is not None and rigs_for(clone) is with_mesh
    np.testing.assert_array_equal(with_mesh.measure_matrix, clone.rigs.measure_matrix)
    # a clone without stored rigs gets them fitted from its shape model, once
    bare = load_clone(build_face_clone(tmp_path / "bare", with_rigs=False))
    assert bare.rigs is None
    fitted = rigs_for(bare)
    assert fitted is not None and rigs_for(bare) is fitted
    np.testing.assert_allclose(fitted.arkit_matrix, clone.rigs.arkit_matrix, atol=1e-5)
    p = np.random.default_rng(4).normal(size=(20, 6))
    np.testing.assert_allclose(fitted.arkit(p), with_mesh.arkit(p), atol=1e-5)


def test_default_clone_bilabials_close_and_open_vowels_open() -> None:
    """On the default clone (models/jd3, its control model's PHMM trajectories): mid-phone frames of
    /m p b/ have the lips nearer together than /aa/ and are PP (Oculus); those of /aa/ open the jaw
    more, press nothing and are aa."""
    from pathlib import Path

    import lipsync
    from lipsync.clone import load_clone
    from lipsync.rigs import convert_trajectory

    path = Path(lipsync.__file__).resolve().parents[2] / "models" / "jd3"
    if not (path / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    clone = load_clone(path)
    segs = from_durations([("pau", 0.3), ("m", 0.09), ("aa", 0.2), ("p", 0.09), ("aa", 0.2), ("b", 0.09),
                           ("aa", 0.2), ("pau", 0.3)])
    syn = clone.control.synthesize(segs, "phmm")
    end = segs[-1].end
    ark = convert_trajectory(clone, "arkit", syn.frames, syn.frame_rate, 60.0, end, syn.gestures)
    ocu = convert_trajectory(clone, "oculus", syn.frames, syn.frame_rate, 60.0, end, syn.gestures)

    def mid(k: int, out: Any, name: str) -> float:
        g = syn.gestures[k]
        q = 0.25 * (g.end - g.start)
        sel = (out.times >= g.start + q) & (out.times <= g.end - q)
        return float(out.frames[sel, out.names.index(name)].mean())

    mouth = convert_trajectory(clone, "mouth", syn.frames, syn.frame_rate, 60.0, end, syn.gestures)
    for b in (1, 3, 5):  # m p b
        for v in (2, 4, 6):  # aa
            assert mid(v, mouth, "lip_aperture") > mid(b, mouth, "lip_aperture") + 2.0
            assert mid(v, ark, "jawOpen") > mid(b, ark, "jawOpen")
            assert mid(v, ark, "mouthPressLeft") == 0.0
            assert mid(v, ark, "mouthClose") <= mid(v, ark, "jawOpen")
            assert mid(b, ocu, "PP") > 0.6 and mid(v, ocu, "PP") == 0.0
            assert mid(v, ocu, "aa") > 0.6 and mid(b, ocu, "aa") < 0.1


def test_visible_segments_follow_the_face_near_the_acoustic_boundaries() -> None:
    from lipsync.phones import info
    from lipsync.rigs import visible_segments
    from lipsync.rigs.calibration import VISEME_FLOOR

    rng = np.random.default_rng(0)
    phones = ["m", "aa", "f", "uw", "s", "iy", "k", "ow", "b", "w"]
    for _ in range(100):
        names = ["pau"] + [phones[i] for i in rng.integers(0, len(phones), 10)] + ["pau"]
        acoustic = from_durations(list(zip(names, rng.uniform(0.03, 0.2, 12), strict=True)))
        # gestures up to 120 ms early or 50 ms late, in order
        shifts = rng.uniform(-0.12, 0.05, 12)
        starts = np.maximum.accumulate(np.maximum(0.0, [a.start + d for a, d in
                                                        zip(acoustic, shifts, strict=True)]))
        ends = list(starts[1:]) + [acoustic[-1].end]
        ges = [Segment(a.phone, float(s), float(e)) for a, s, e in zip(acoustic, starts, ends, strict=True)]
        shown = visible_segments(acoustic, ges)
        assert [s.phone for s in shown] == names
        for k in range(1, len(shown)):  # at most a quarter of the neighbouring phone's duration away
            a, prev = acoustic[k], acoustic[k - 1]
            lo, hi = a.start - 0.25 * (prev.end - prev.start), a.start + 0.25 * (a.end - a.start)
            assert lo - 1e-12 <= shown[k].start <= hi + 1e-12
            assert shown[k].start == pytest.approx(min(max(ges[k].start, lo), hi))
        # at each acoustic midpoint the phone's viseme outweighs the rest even at the least gain
        t = np.array([0.5 * (a.start + a.end) for a in acoustic])
        act = viseme_activation(t, shown, 0.06)
        for row, a in zip(act, acoustic, strict=True):
            own = row[OCULUS_NAMES.index(info(a.phone).oculus)]
            assert VISEME_FLOOR * own > 1.0 - own
    # gaps are the control models' pauses; a list that does not pair up is left alone
    gap = [Segment("m", 0.1, 0.2), Segment("aa", 0.2, 0.4)]
    ges = [Segment("pau", 0.0, 0.08), Segment("m", 0.08, 0.19), Segment("aa", 0.19, 0.4)]
    assert [s.phone for s in visible_segments(gap, ges)] == ["pau", "m", "aa"]
    assert visible_segments(gap, ges[1:]) == ges[1:]
