"""The recording recipe's pure parts (VTL file parsers, gestural boundaries, fleshpoint rig,
sentence selection); one end-to-end VocalTractLab check where the record extra is installed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from lipsync.clone import record as R
from lipsync.clone.rig import FleshpointRig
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


def _channels(t: int, **changes: np.ndarray) -> dict[str, np.ndarray]:
    """Visible channels (mm) at the rig's neutral posture, with ``changes``."""
    from lipsync.clone.rig import JAW_NEUTRAL_MM

    ch = {"jaw": np.full(t, JAW_NEUTRAL_MM), "aperture": np.full(t, 3.408), "spread": np.zeros(t),
          "labiodental": np.zeros(t), "protrusion": np.zeros(t)}
    ch.update({k: np.asarray(v, dtype=np.float64) for k, v in changes.items()})
    return ch


@pytest.fixture(scope="module")
def rig() -> FleshpointRig:
    r = FleshpointRig({"HY": -4.5, "incisor": np.array([0.0, -0.8, 1.8])})
    return r


def _gap(rig: FleshpointRig, m: np.ndarray) -> np.ndarray:
    inner = rig.mesh.mouth_opening
    n = len(inner)
    return m[:, inner[n // 4], 1] - m[:, inner[3 * n // 4], 1]


def test_rig_neutral_channels_give_the_neutral_mesh(rig: FleshpointRig) -> None:
    ch = _channels(3, aperture=np.full(3, rig.aperture_neutral))
    m = rig.markers(ch, np.full(3, -4.5))
    assert m.shape == (3, rig.mesh.n_vertices, 3)
    assert np.allclose(m, rig.mesh.vertices[None], atol=1e-6)


def test_rig_jaw_opening_in_mm_lowers_chin_keeps_nose(rig: FleshpointRig) -> None:
    jaw = np.array([2.0, 6.0, 10.0, 14.0])
    m = rig.markers(_channels(4, jaw=jaw, aperture=jaw + 1.4), np.full(4, -4.5))
    chin = rig.mesh.regions["chin"]
    dy = (m[:, chin, 1] - rig.mesh.vertices[chin, 1]).mean(axis=1)
    # 12 mm at the incisors: the chin (behind them, nearer the condyle) drops a little less
    assert dy[0] == pytest.approx(0, abs=1e-6) and np.all(np.diff(dy) < 0) and -12 < dy[-1] < -10
    nose = rig.mesh.regions["nose"]
    assert np.abs(m[:, nose] - rig.mesh.vertices[nose]).max() < 1e-6
    assert np.all(projected_areas(m[-1], rig.mesh.triangles) > 0)  # no fold-over
    assert _gap(rig, m) == pytest.approx(jaw + 1.4, abs=1e-6)  # the aperture is what was asked


def test_rig_lips_compress_in_the_virtual_markers_but_never_cross(rig: FleshpointRig) -> None:
    ch = _channels(3, aperture=np.array([3.0, 0.0, -3.0]))
    virtual = rig.markers(ch, np.full(3, -4.5), physical=False)
    physical = rig.markers(ch, np.full(3, -4.5))
    assert _gap(rig, virtual) == pytest.approx([3.0, 0.0, -3.0], abs=1e-6)
    assert _gap(rig, physical) == pytest.approx([3.0, 0.0, 0.0], abs=1e-6)
    # no inner-contour pair crosses, and the physical lips are the virtual plus w x closure
    v = physical[:, rig.inner]
    assert np.all(v[:, rig.pairs[:, 0], 1] - v[:, rig.pairs[:, 1], 1] >= -1e-9)
    np.testing.assert_allclose(physical[2] - virtual[2], 3.0 * rig.closure_basis(), atol=1e-6)


def test_rig_spreading_widens_protrusion_narrows_and_advances(rig: FleshpointRig) -> None:
    from lipsync.clone.rig import LARYNX_GAIN, WIDTH_PER_PROTRUSION, WIDTH_PER_SPREAD

    ch = _channels(3, spread=np.array([0.0, 1.0, 0.0]), protrusion=np.array([0.0, 0.0, 5.0]))
    m = rig.markers(ch, np.full(3, -4.5))
    corners = rig.mesh.regions["lip_corners"]
    left, right = corners[rig.mesh.vertices[corners, 0] > 0], corners[rig.mesh.vertices[corners, 0] < 0]
    width = m[:, left, 0].mean(axis=1) - m[:, right, 0].mean(axis=1)
    assert width[1] - width[0] == pytest.approx(WIDTH_PER_SPREAD, rel=0.05)
    assert width[0] - width[2] == pytest.approx(5 * WIDTH_PER_PROTRUSION, rel=0.05)
    ul = rig.mesh.regions["upper_lip_outer"]
    assert (m[2, ul, 2] - m[0, ul, 2]).max() == pytest.approx(5.0, abs=0.01)
    lar = rig.mesh.regions["larynx"]
    m2 = rig.markers(_channels(2), np.array([-4.5, -3.5]))
    assert (m2[1, lar, 1] - m2[0, lar, 1]).mean() == pytest.approx(10 * LARYNX_GAIN, rel=1e-6)


def test_rig_labiodental_puts_the_lower_lip_on_the_incisors(rig: FleshpointRig) -> None:
    ch = _channels(2, labiodental=np.array([0.0, 1.0]), jaw=np.full(2, 2.5), aperture=np.full(2, 3.0))
    m = rig.markers(ch, np.full(2, -4.5))
    lo = rig.inner[rig.mid_lo]
    edge = np.asarray(rig.ref["incisor"])
    assert np.linalg.norm(m[0, lo] - edge) > 5
    assert np.linalg.norm(m[1, lo] - edge) < 0.5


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
