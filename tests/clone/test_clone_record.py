"""The recording recipe's pure parts (VTL file parsers, gestural boundaries, fleshpoint rig,
sentence selection); one end-to-end VocalTractLab check where the record extra is installed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from lipsync.clone import record as R
from lipsync.clone.sentences import FIGURE7, candidate_pool, coverage, greedy_select, units
from lipsync.segments import Segment
from lipsync.shape.facemesh import projected_areas

HAVE_VTL = importlib.util.find_spec("vocaltractlab_cython") is not None


def test_vtl_segment_file_and_mapping() -> None:
    segs = [Segment("pau", 0, 0.2), Segment("er", 0.2, 0.3), Segment("m", 0.3, 0.4)]
    vt = R.to_vtl(segs)
    assert [s for s, _ in vt] == ["", "96", "m"]
    text = R.vtl_segment_file(vt)
    assert text.splitlines()[1] == "name = 96; duration_s = 0.100000;"


def test_parse_tract_sequence_and_ema() -> None:
    tract_line = " ".join(str(float(i)) for i in range(19))
    text = "# c\n# c\nGeometric glottis\n2\n1 2 3\n" + tract_line + "\n1 2 3\n" + tract_line + "\n"
    arr = R.parse_tract_sequence(text)
    assert arr.shape == (2, 19) and arr[1, 3] == 3.0
    ema = "#comment\ntime[s] a b\n0 " + " ".join(["1"] * 18) + "\n0.005 " + " ".join(["2"] * 18) + "\n"
    t, pts = R.parse_ema(ema)
    assert t.tolist() == [0.0, 0.005] and pts.shape == (2, 18) and pts[1, 0] == 2.0


SCORE = """<gestural_score>
  <gesture_sequence type="vowel-gestures" unit="">
    <gesture value="a" slope="0" duration_s="0.23" time_constant_s="0.012" neutral="0" />
    <gesture value="a" slope="0" duration_s="0.25" time_constant_s="0.012" neutral="0" />
  </gesture_sequence>
  <gesture_sequence type="lip-gestures" unit="">
    <gesture value="" slope="0" duration_s="0.163" time_constant_s="0.012" neutral="1" />
    <gesture value="ll-labial-closure" slope="0" duration_s="0.135" time_constant_s="0.012" neutral="0" />
  </gesture_sequence>
</gestural_score>"""


def test_gestural_boundaries_lead_the_acoustics() -> None:
    g = R.parse_gestural_score(SCORE)
    assert [(x.tier, x.value) for x in g] == [
        ("vowel-gestures", "a"),
        ("vowel-gestures", "a"),
        ("lip-gestures", "ll-labial-closure"),
    ]
    assert g[2].start == pytest.approx(0.163) and g[2].end == pytest.approx(0.298)
    segs = [
        Segment("pau", 0, 0.1),
        Segment("aa", 0.1, 0.25),
        Segment("m", 0.25, 0.35),
        Segment("aa", 0.35, 0.5),
        Segment("pau", 0.5, 0.6),
    ]
    out = R.gestural_boundaries(segs, ["", "a:", "m", "a:", ""], g)
    assert [s.phone for s in out] == [s.phone for s in segs]
    starts = [s.start for s in out]
    assert starts[2] == pytest.approx(0.163)  # the closure gesture, 87 ms before /m/
    assert starts[3] == pytest.approx(0.298)  # the vowel takes over at the release
    assert starts[4] == pytest.approx(0.5)  # pauses keep their acoustic onset
    assert all(b.start >= a.start + 0.02 - 1e-9 for a, b in zip(out, out[1:], strict=False))
    assert out[-1].end == 0.6 and out[0].start == 0.0


def test_resample_frames_at_k_over_rate() -> None:
    t = np.arange(0, 1.0, 0.005)
    v = np.stack([t, 2 * t], axis=1)
    out = R.resample(t, v, 50)
    assert out.shape == (50, 2)
    assert np.allclose(out[:, 0], np.arange(50) / 50)


def _frames(t: int, **changes: np.ndarray) -> R.ArticulatoryFrames:
    tract = np.zeros((t, 19))
    ema = np.zeros((t, 18))
    tract[:, R.TRACT_PARAMS.index("JA")] = -3.0
    tract[:, R.TRACT_PARAMS.index("LD")] = 0.3
    tract[:, R.TRACT_PARAMS.index("HY")] = -4.5
    ema[:, 9:11] = [7.0, 0.2]  # UL x, y
    ema[:, 12:14] = [6.7, -2.0]  # LL x, y
    for k, v in changes.items():
        if k in R.TRACT_PARAMS:
            tract[:, R.TRACT_PARAMS.index(k)] = v
        else:
            j, ax = R.EMA_POINTS.index(k[:-1]), "xyz".index(k[-1])
            ema[:, 3 * j + ax] = v
    return R.ArticulatoryFrames(tract, ema)


@pytest.fixture(scope="module")
def rig() -> R.FleshpointRig:
    ref = R.reference_posture([_frames(5)])
    return R.FleshpointRig(ref)


def test_rig_reference_posture_is_the_neutral_mesh(rig: R.FleshpointRig) -> None:
    m = rig.markers(_frames(3))
    assert m.shape == (3, rig.mesh.n_vertices, 3)
    assert np.allclose(m, rig.mesh.vertices[None], atol=1e-6)


def test_rig_jaw_opening_lowers_chin_keeps_nose(rig: R.FleshpointRig) -> None:
    ja = np.linspace(-3.0, -8.0, 4)  # more negative jaw angle = more open
    m = rig.markers(_frames(4, JA=ja))
    chin = rig.mesh.regions["chin"]
    dy = (m[:, chin, 1] - rig.mesh.vertices[chin, 1]).mean(axis=1)
    assert dy[0] == pytest.approx(0, abs=1e-6) and np.all(np.diff(dy) < 0) and dy[-1] < -5
    nose = rig.mesh.regions["nose"]
    assert np.abs(m[:, nose] - rig.mesh.vertices[nose]).max() < 1e-6
    # the deformed mesh stays a valid front-facing mesh (no fold-over)
    assert np.all(projected_areas(m[-1], rig.mesh.triangles) > 0)


def test_rig_lips_compress_but_never_cross(rig: R.FleshpointRig) -> None:
    m = rig.markers(
        _frames(2, LD=np.array([0.3, -0.4]), ULy=np.array([0.2, -0.3]), LLy=np.array([-2.0, -1.2]))
    )
    inner = rig.mesh.mouth_opening
    n = len(inner)
    gap = m[:, inner[n // 4], 1] - m[:, inner[3 * n // 4], 1]
    assert gap[0] == pytest.approx(rig.ref["inner_gap"], abs=1e-6)
    assert gap[1] == pytest.approx(0.0, abs=1e-6)


def test_rig_protrusion_narrows_and_advances(rig: R.FleshpointRig) -> None:
    m = rig.markers(_frames(2, LP=np.array([0.0, 0.6]), ULx=np.array([7.0, 7.6]), LLx=np.array([6.7, 7.3])))
    inner = rig.mesh.mouth_opening
    width = m[:, inner[0], 0] - m[:, inner[len(inner) // 2], 0]
    assert width[1] < width[0] - 5  # rounding: corners come in
    ul = rig.mesh.regions["upper_lip_outer"]
    assert (m[1, ul, 2] - m[0, ul, 2]).max() > 5  # lips move forward
    lar = rig.mesh.regions["larynx"]
    m2 = rig.markers(_frames(2, HY=np.array([-4.5, -3.5])))
    assert (m2[1, lar, 1] - m2[0, lar, 1]).mean() == pytest.approx(10 * R.LARYNX_GAIN, rel=1e-6)


def test_sentence_pool_is_deterministic() -> None:
    a, b = candidate_pool(300, seed=1), candidate_pool(300, seed=1)
    assert a == b and len(set(a)) == 300 and a[0] == FIGURE7
    assert candidate_pool(300, seed=2) != a


def test_greedy_selection_beats_the_first_n() -> None:
    rng = np.random.default_rng(0)
    inv = [f"p{i}" for i in range(15)]
    cands = [["pau"] + list(rng.choice(inv, size=rng.integers(4, 12))) + ["pau"] for _ in range(400)]
    sel = greedy_select(cands, 20, forced=())
    chosen = coverage([cands[i] for i in sel.indices])
    first = coverage(cands[:20])
    assert chosen["diphones"] > first["diphones"]
    assert sel.diphones == chosen["diphones"] and len(sel.indices) == 20
    assert greedy_select(cands, 20, forced=()).indices == sel.indices  # deterministic
    di, tri = units(["pau", "a", "b", "pau"])
    assert ("a", "b") in di and ("pau", "a", "b") in tri and len(tri) == 2


@pytest.mark.skipif(not HAVE_VTL, reason="the record extra (vocaltractlab-cython) is not installed")
def test_vtl_end_to_end(tmp_path: Path) -> None:
    segs = [
        Segment("pau", 0, 0.15),
        Segment("m", 0.15, 0.23),
        Segment("aa", 0.23, 0.4),
        Segment("p", 0.4, 0.48),
        Segment("uw", 0.48, 0.65),
        Segment("pau", 0.65, 0.8),
    ]
    vt = R.to_vtl(segs)
    xml, tract, ema_t, ema = R.Vtl().articulate(vt, tmp_path)
    assert tract.shape[1] == 19 and ema.shape[1] == 18
    assert abs(ema_t[-1] - 0.8) < 0.02
    gest = R.gestural_boundaries(segs, [s for s, _ in vt], R.parse_gestural_score(xml))
    # the consonant gestures lead their acoustic onsets (VTL's rule; the note measured ~75 ms)
    assert gest[1].start < segs[1].start - 0.02 and gest[3].start < segs[3].start - 0.02
    art = R.ArticulatoryFrames(
        R.resample(np.arange(len(tract)) * R.VTL_STATE_STEP, tract, 40), R.resample(ema_t, ema, 40)
    )
    # lip aperture closes for /m/ and /p/: LD small at their middles, large in /aa/
    ld = art.param("LD")
    assert ld[int(0.19 * 50)] < ld[int(0.33 * 50)] and ld[int(0.44 * 50)] < ld[int(0.33 * 50)]
