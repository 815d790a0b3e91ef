"""Recipe v2 of the virtual speaker: visible-articulation targets and dynamics, between-token
variability (seeded), the shape model's closure component. Pure parts; one VTL check where the
record extra is installed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from lipsync.clone import articulation as A
from lipsync.clone import variability as V
from lipsync.segments import Segment

HAVE_VTL = importlib.util.find_spec("vocaltractlab_cython") is not None

SCORE = """<gestural_score>
  <gesture_sequence type="vowel-gestures" unit="">
    <gesture value="a" slope="0" duration_s="0.23" time_constant_s="0.012" neutral="0" />
    <gesture value="u" slope="0" duration_s="0.25" time_constant_s="0.012" neutral="0" />
  </gesture_sequence>
  <gesture_sequence type="lip-gestures" unit="">
    <gesture value="" slope="0" duration_s="0.163" time_constant_s="0.012" neutral="1" />
    <gesture value="ll-labial-closure" slope="0" duration_s="0.135" time_constant_s="0.012" neutral="0" />
    <gesture value="" slope="0" duration_s="0.182" time_constant_s="0.012" neutral="1" />
  </gesture_sequence>
  <gesture_sequence type="f0-gestures" unit="st">
    <gesture value="83" slope="0" duration_s="0.48" time_constant_s="0.03" neutral="0" />
  </gesture_sequence>
</gestural_score>"""


def _segs(spec: list[tuple[str, float]]) -> list[Segment]:
    out, t = [], 0.0
    for p, d in spec:
        out.append(Segment(p, t, t + d))
        t += d
    return out


def test_target_approximation_reaches_its_targets_and_short_ones_undershoot() -> None:
    t = np.arange(0, 0.6, A.STEP)
    x = A.target_approximation(t, np.array([0.0, 0.1, 0.4]), np.array([0.0, 10.0, 0.0]),
                               np.full(3, 0.012), 0.0)
    assert x[np.searchsorted(t, 0.39)] == pytest.approx(10.0, abs=0.05)  # reached
    assert abs(x[-1]) < 0.1 and np.all(np.abs(np.diff(x)) < 1.0)  # back, continuously
    short = A.target_approximation(t, np.array([0.0, 0.1, 0.14]), np.array([0.0, 10.0, 0.0]),
                                   np.full(3, 0.012), 0.0)
    assert 2.0 < short.max() < 8.0  # a 40-ms target is not reached (Lindblom's undershoot)
    slow = A.target_approximation(t, np.array([0.0, 0.1, 0.14]), np.array([0.0, 10.0, 0.0]),
                                  np.full(3, 0.024), 0.0)
    assert slow.max() < short.max()  # slower articulation undershoots more


def test_target_score_mixes_consonants_with_their_context() -> None:
    segs = _segs([("pau", 0.2), ("aa", 0.15), ("hh", 0.08), ("aa", 0.15), ("s", 0.1), ("iy", 0.15),
                  ("ay", 0.2), ("pau", 0.2)])
    onsets = [s.start for s in segs]
    sc = A.target_score(segs, onsets)
    aa = A.VOWELS["aa"][0]
    # /h/ (alpha 0) takes its vowels' jaw; /s/ (alpha 0.9) holds the jaw near its own 2 mm
    assert sc.jaw[2] == pytest.approx(aa[0])
    s_own, s_alpha = A.CONSONANTS["s"][0], A.CONSONANTS["s"][1]
    ctx = 0.5 * (aa[0] + A.VOWELS["iy"][0][0])
    assert sc.jaw[4] == pytest.approx(s_alpha * s_own + (1 - s_alpha) * ctx)
    # a diphthong switches halfway; the pause is the rest posture
    assert len(sc.switch) == len(segs) + 1
    assert sc.switch[7] == pytest.approx(segs[6].start + 0.1)
    assert (sc.jaw[0], sc.aperture[0]) == (A.REST[0], A.REST[1])
    # a token gain scales the target about the neutral posture
    g = np.ones(len(segs))
    g[1] = 0.5
    sc2 = A.target_score(segs, onsets, gains=g)
    assert sc2.aperture[1] == pytest.approx(A.NEUTRAL[1] + 0.5 * (aa[1] - A.NEUTRAL[1]))


def test_visible_channels_close_the_lips_and_reach_the_teeth_on_vtl_lip_gestures() -> None:
    segs = _segs([("pau", 0.2), ("aa", 0.2), ("m", 0.08), ("aa", 0.2), ("f", 0.1), ("aa", 0.2), ("pau", 0.2)])
    sc = A.target_score(segs, [s.start for s in segs])
    n = int(segs[-1].end * 50)
    gestures = [("ll-labial-closure", segs[2].start - 0.11, segs[2].end - 0.03),  # VTL leads ~0.1 s
                ("ll-dental-fricative", segs[4].start - 0.07, segs[4].end - 0.04)]
    ch = A.visible_channels(sc, n, np.full(n, 0.9), np.full(n, 0.1), 0.1, 50.0, gestures, segs)
    t = np.arange(n) / 50

    def during(k: int) -> np.ndarray:
        return (t >= segs[k].start) & (t < segs[k].end)

    assert ch["aperture"][during(2)].max() < 0.0  # compressed through the acoustic closure
    assert ch["aperture"][during(1)].max() > 10.0  # /aa/ open
    assert ch["labiodental"][during(4)].min() > 0.99  # held through the frication
    assert ch["labiodental"][during(1)].max() < 0.01
    assert ch["jaw"][during(4)].min() < 3.0 and ch["jaw"][during(3)].max() > 8.0  # jaw up for /f/


def test_perturbed_boundaries_keep_the_total_and_a_minimum_duration() -> None:
    d = np.array([0.1, 0.02, 0.2, 0.05])
    nd = V.perturb_boundaries(d, np.array([0.05, -0.1, 0.3]))
    assert nd.sum() == pytest.approx(d.sum())
    assert np.all(nd >= np.minimum(d, V.MIN_GESTURE_S) - 1e-12)
    assert V.perturb_boundaries(d, np.zeros(3)) == pytest.approx(d)


def _durations(xml: str, tier: str) -> list[float]:
    import xml.etree.ElementTree as ET

    seq = next(s for s in ET.fromstring(xml).iter("gesture_sequence") if s.get("type") == tier)
    return [float(g.get("duration_s", "0")) for g in seq.iter("gesture")]


def test_perturbed_scores_are_seeded_and_differ_between_seeds() -> None:
    var = V.Variability()
    a1 = V.perturb_score(SCORE, V.draw_utterance(1, "u1", var), var)
    a2 = V.perturb_score(SCORE, V.draw_utterance(1, "u1", var), var)
    b = V.perturb_score(SCORE, V.draw_utterance(2, "u1", var), var)
    assert a1 == a2  # reproducible
    assert _durations(a1, "lip-gestures") != _durations(b, "lip-gestures")
    assert sum(_durations(b, "lip-gestures")) == pytest.approx(0.48, abs=1e-5)
    assert _durations(b, "f0-gestures") == [0.48]  # tiers that drive only VTL's audio are left alone
    none = V.Variability.none()
    same = V.perturb_score(SCORE, V.draw_utterance(3, "u1", none), none)
    assert _durations(same, "lip-gestures") == pytest.approx(_durations(SCORE, "lip-gestures"))
    rates = [V.draw_utterance(7, f"u{i}", var).rate for i in range(200)]
    assert 0.04 < float(np.std(np.log(rates))) < 0.1  # about the documented 0.07


def test_same_phones_with_two_seeds_give_different_channels() -> None:
    from lipsync.clone.record import ArticulatoryFrames, Recipe, channels_for, parse_gestural_score

    segs = _segs([("pau", 0.163), ("aa", 0.1), ("m", 0.08), ("uw", 0.137)])
    n = int(segs[-1].end * 50)
    art = ArticulatoryFrames(np.zeros((n, 19)) + 0.5, np.zeros((n, 18)))
    out = []
    for seed in (1, 1, 2):
        rc = Recipe(seed=seed)
        draw = rc.draw("same")
        g = parse_gestural_score(V.perturb_score(SCORE, draw, rc.variability))
        out.append(channels_for(art, segs, [s.start for s in segs], 0.1, draw, rc.variability, g))
    for k in ("jaw", "aperture"):
        np.testing.assert_array_equal(out[0][k], out[1][k])
        assert np.sqrt(np.mean((out[0][k] - out[2][k]) ** 2)) > 0.05


def _closure_model() -> object:
    from lipsync.clone.rig import FleshpointRig
    from lipsync.shape.model import fit_guided_pca

    rig = FleshpointRig({"HY": 0.0, "incisor": np.array([0.0, -0.8, 1.8])})
    rng = np.random.default_rng(0)
    t = 120
    ch = {"jaw": 2 + 10 * rng.random(t), "aperture": -3 + 18 * rng.random(t), "spread": rng.random(t),
          "labiodental": np.zeros(t), "protrusion": 5 * rng.random(t)}
    model, _ = fit_guided_pca(rig.markers(ch, np.zeros(t), physical=False), mesh=rig.mesh)
    model.closure = rig.closure_basis()
    model.contact = rig.inner[rig.pairs]
    model.anatomy = {"jaw_mean_mm": 7.0}
    return model


def test_closure_component_keeps_the_lips_from_crossing(tmp_path: Path) -> None:
    from lipsync.bundle import read_bundle, write_bundle
    from lipsync.shape.model import ShapeModel

    model = _closure_model()
    assert isinstance(model, ShapeModel)
    p = np.random.default_rng(1).normal(0, 2.0, (400, len(model.parameters)))
    lin = model.mean[None] + np.einsum("tk,kvd->tvd", p, model.basis)
    up, lo = model.contact[:, 0], model.contact[:, 1]
    assert (lin[:, up, 1] - lin[:, lo, 1]).min() < -1.0  # the linear model alone crosses
    v = model.reconstruct(p)
    gap = v[:, up, 1] - v[:, lo, 1]
    assert gap.min() >= -1e-9
    # where the linear lips are apart nothing changes
    apart = (lin[:, up, 1] - lin[:, lo, 1]).min(axis=1) > 0
    np.testing.assert_allclose(v[apart], lin[apart], atol=1e-9)
    section, arrays = model.to_bundle()
    write_bundle(tmp_path / "s", {"shape": section}, {"shape": arrays})
    manifest, files = read_bundle(tmp_path / "s")
    back = ShapeModel.from_bundle(manifest["shape"], files["shape"])
    np.testing.assert_allclose(back.reconstruct(p[:5]), v[:5], atol=1e-3)
    assert back.anatomy == {"jaw_mean_mm": 7.0}
    with pytest.raises(ValueError, match="closure"):
        ShapeModel(parameters=model.parameters, mean=model.mean, basis=model.basis,
                   triangles=model.triangles, uv=model.uv, closure=np.zeros((3, 3)))


@pytest.mark.skipif(not HAVE_VTL, reason="the record extra (vocaltractlab-cython) is not installed")
def test_vtl_recordings_with_two_seeds_differ(tmp_path: Path) -> None:
    from lipsync.clone import record as R

    segs = _segs([("pau", 0.15), ("m", 0.08), ("aa", 0.17), ("p", 0.08), ("uw", 0.17), ("pau", 0.15)])
    vtl = R.Vtl()
    tracts = []
    for seed in (1, 2):
        rc = R.Recipe(seed=seed)
        draw = rc.draw("x")
        def vary(x: str, d: V.UtteranceDraw = draw, r: R.Recipe = rc) -> str:
            return V.perturb_score(x, d, r.variability)

        _, tract, _, _ = vtl.articulate(R.to_vtl(segs), tmp_path / str(seed), vary, ema=False)
        tracts.append(tract)
    n = min(len(a) for a in tracts)
    ld = [a[:n, R.TRACT_PARAMS.index("LD")] for a in tracts]
    assert float(np.sqrt(np.mean((ld[0] - ld[1]) ** 2))) > 0.005  # cm


#: The tests' own sentences (not in the recording's grammar, not the benchmark's).
OWN_SENTENCES = [
    "Mom baked a fine apple pie.",
    "Five brave boys have a map.",
    "Pat saw the blue moon above the farm.",
    "We need cheap food for the zoo.",
]


@pytest.fixture(scope="module")
def default_clone_figures() -> dict[str, object]:
    import lipsync
    from lipsync.clone import load_clone
    from lipsync.clone.visible import figures, synthesize_and_measure
    from lipsync.tts import available, festival_batch

    path = Path(lipsync.__file__).resolve().parents[2] / "models" / "jd3"
    if not (path / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    if not available()["festival"]:
        pytest.skip("Festival is not installed")
    clone = load_clone(path)
    if getattr(clone.shape, "closure", None) is None:
        pytest.skip("models/jd3 predates recipe v2 (no closure component)")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        segs = [s.segments for s in festival_batch(OWN_SENTENCES, tmp)]
    return figures(synthesize_and_measure(clone, segs))


def test_default_clone_open_vowels_open_with_the_teeth_apart(default_clone_figures: dict) -> None:
    f = default_clone_figures
    assert f["open_vowel_tokens"] >= 5
    assert f["open_vowel_peak_aperture_mm"] >= 10.0
    assert f["open_vowel_teeth_gap_mm"] > 0.0
    classes = f["classes"]
    assert isinstance(classes, dict)
    assert classes["open vowels"]["jaw"] > classes["bilabials"]["jaw"] + 1.0  # mm


def test_default_clone_bilabials_close_and_lips_never_cross(default_clone_figures: dict) -> None:
    f = default_clone_figures
    assert f["bilabial_tokens"] >= 5 and f["bilabials_closed"] == f["bilabial_tokens"]
    assert f["min_aperture_mm"] >= -0.2
    # the lips close before the bilabial's acoustic onset, as a person's do
    assert -80.0 < f["closure_timing_median_ms"] < 0.0


def test_default_clone_spreads_iy_and_protrudes_uw(default_clone_figures: dict) -> None:
    f = default_clone_figures
    assert f["iy_width_minus_rest_mm"] >= 2.0
    assert f["uw_minus_iy_protrusion_mm"] >= 3.0


def test_default_clone_labiodentals_touch_the_upper_incisors(default_clone_figures: dict) -> None:
    f = default_clone_figures
    assert f["labiodental_tokens"] >= 3
    assert f["labiodental_lip_teeth_mm"] <= 1.0
