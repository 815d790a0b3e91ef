"""Hand-checkable references for the control model's math: HMM inference, MLPG, durations, deltas."""

from __future__ import annotations

import numpy as np
import pytest
from lipsync.control.durations import fit_real, fit_state_durations, round_preserving_sum
from lipsync.control.features import WINDOWS, dynamic_features
from lipsync.control.hmm import (
    forward_backward,
    gaussian_loglik,
    left_to_right_viterbi,
    viterbi,
)
from lipsync.control.mlpg import mlpg, mlpg_dense
from scipy.optimize import minimize

# Toy HMM worked out by hand (see the comments for each number).
PI = np.array([0.6, 0.4])
A = np.array([[0.7, 0.3], [0.4, 0.6]])
B = np.array([[0.5, 0.1], [0.4, 0.3], [0.1, 0.6]])  # b_j(o_t): rows t, columns j


def test_forward_backward_toy() -> None:
    loglik, la, lb, gamma = forward_backward(np.log(PI), np.log(A), np.log(B))
    # α1 = [.6*.5, .4*.1]; α2 = [(.30*.7+.04*.4)*.4, (.30*.3+.04*.6)*.3]; α3 likewise
    np.testing.assert_allclose(np.exp(la), [[0.30, 0.04], [0.0904, 0.0342], [0.007696, 0.028584]])
    # β2 = [.7*.1+.3*.6, .4*.1+.6*.6]; β1 = [.7*.4*.25+.3*.3*.40, .4*.4*.25+.6*.3*.40]
    np.testing.assert_allclose(np.exp(lb), [[0.106, 0.112], [0.25, 0.40], [1.0, 1.0]])
    assert loglik == pytest.approx(np.log(0.03628))
    np.testing.assert_allclose(gamma[0], [0.0318 / 0.03628, 0.00448 / 0.03628])
    np.testing.assert_allclose(gamma.sum(1), 1.0)


def test_viterbi_toy() -> None:
    # δ2 = [.30*.7*.4, .30*.3*.3] = [.084, .027]; δ3 = [.084*.7*.1, .084*.3*.6] = [.00588, .01512]
    logp, path = viterbi(np.log(PI), np.log(A), np.log(B))
    assert logp == pytest.approx(np.log(0.01512))
    assert path.tolist() == [0, 0, 1]


def _chain_trans(stay: np.ndarray, nxt: np.ndarray, skip: np.ndarray | None) -> np.ndarray:
    N = len(stay)
    T = np.zeros((N, N))
    for j in range(N):
        T[j, j] = stay[j]
        if j + 1 < N:
            T[j, j + 1] = nxt[j]
        if skip is not None and j + 2 < N:
            T[j, j + 2] = skip[j]
    with np.errstate(divide="ignore"):
        return np.log(T)


@pytest.mark.parametrize("use_skip", [False, True])
def test_left_to_right_viterbi_matches_generic(use_skip: bool) -> None:
    rng = np.random.default_rng(0)
    Bn, T, N = 5, 12, 6
    lengths = np.array([12, 9, 6, 7, 3])
    n_states = np.array([6, 4, 6, 3, 3])
    emit = rng.normal(size=(Bn, T, N))
    stay = rng.uniform(0.3, 0.8, size=(Bn, N))
    skip = rng.uniform(0.0, 0.1, size=(Bn, N)) if use_skip else None
    nxt = 1 - stay - (skip if skip is not None else 0)
    for b in range(Bn):
        emit[b, :, n_states[b]:] = -np.inf
    logp, path = left_to_right_viterbi(emit, lengths, n_states, np.log(stay), np.log(nxt),
                                       None if skip is None else np.log(skip))
    for b in range(Bn):
        n, L = n_states[b], lengths[b]
        e = emit[b, :L, :n].copy()
        e[-1, : n - 1] = -np.inf  # must end in the last state
        start = np.full(n, -np.inf)
        start[0] = 0.0
        ref_p, ref_path = viterbi(start, _chain_trans(stay[b, :n], nxt[b, :n],
                                                      None if skip is None else skip[b, :n]), e)
        if np.isfinite(ref_p):
            assert logp[b] == pytest.approx(ref_p)
            assert path[b, :L].tolist() == ref_path.tolist()
            assert (path[b, L:] == -1).all()
        else:
            assert not np.isfinite(logp[b])


def test_gaussian_loglik_matches_direct() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(7, 4))
    mean = rng.normal(size=(3, 4))
    var = rng.uniform(0.5, 2, size=(3, 4))
    direct = -0.5 * (((x[:, None] - mean[None]) ** 2 / var[None]) + np.log(2 * np.pi * var)[None]).sum(2)
    np.testing.assert_allclose(gaussian_loglik(x, mean, var), direct)


def test_banded_mlpg_matches_dense() -> None:
    rng = np.random.default_rng(2)
    T, D = 40, 3
    mean = rng.normal(size=(T, 3 * D))
    prec = rng.uniform(0.2, 5.0, size=(T, 3 * D))
    np.testing.assert_allclose(mlpg(mean, prec), mlpg_dense(mean, prec), rtol=1e-9, atol=1e-9)


def _tokuda_solve(mean: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """The full Tokuda et al. 2000 system (eq. (15)-(16)) of one dimension written out by hand:
    ``mean``/``prec`` (T, 3) -> c (T,). Every frame has its static row; the Δ and ΔΔ rows of the
    first and last frame would reach frames -1 and T and are left out."""
    T = len(mean)
    rows, m, p = [], [], []
    for t in range(T):
        r = np.zeros(T)
        r[t] = 1.0
        rows.append(r)
        m.append(mean[t, 0])
        p.append(prec[t, 0])
    for t in range(1, T - 1):
        r = np.zeros(T)
        r[t - 1], r[t + 1] = -0.5, 0.5
        rows.append(r)
        m.append(mean[t, 1])
        p.append(prec[t, 1])
        r = np.zeros(T)
        r[t - 1], r[t], r[t + 1] = 1.0, -2.0, 1.0
        rows.append(r)
        m.append(mean[t, 2])
        p.append(prec[t, 2])
    W, mv, pv = np.array(rows), np.array(m), np.array(p)
    return np.linalg.solve(W.T @ (pv[:, None] * W), W.T @ (pv * mv))


def test_mlpg_keeps_the_static_target_of_the_edge_frames() -> None:
    # 10 frames, static target +5 at the first frame and -5 at the last, 0 elsewhere; zero-mean
    # dynamics. Dropping the edge frames' static rows gave 0 there.
    T = 10
    mean = np.zeros((T, 3))
    mean[0, 0], mean[-1, 0] = 5.0, -5.0
    prec = np.tile([4.0, 1.0, 0.5], (T, 1))
    prec[-1, 0] = 2.0
    want = _tokuda_solve(mean, prec)
    np.testing.assert_allclose(mlpg(mean, prec)[:, 0], want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(mlpg_dense(mean, prec)[:, 0], want, rtol=1e-12, atol=1e-12)
    assert want[0] > 4.0 and want[-1] < -3.0


def test_mlpg_of_random_statistics_equals_the_hand_built_system() -> None:
    rng = np.random.default_rng(7)
    for T in (1, 2, 3, 4, 5, 11):
        mean = rng.normal(size=(T, 3))
        prec = rng.uniform(0.2, 5.0, size=(T, 3))
        np.testing.assert_allclose(mlpg(mean, prec)[:, 0], _tokuda_solve(mean, prec), rtol=1e-10, atol=1e-10)


def test_one_and_two_frames_are_their_static_means() -> None:
    # T <= 2: no Δ/ΔΔ row fits inside the utterance, so R = diag(static precisions).
    for T in (1, 2):
        mean = np.arange(1.0, 1.0 + 6 * T).reshape(T, 6)
        prec = np.full((T, 6), 3.0)
        np.testing.assert_allclose(mlpg(mean, prec), mean[:, :2], rtol=1e-12)
        np.testing.assert_allclose(mlpg_dense(mean, prec), mean[:, :2], rtol=1e-12)


def test_constant_means_zero_deltas_give_means() -> None:
    T, D = 25, 2
    target = np.array([1.5, -0.25])
    mean = np.concatenate([np.tile(target, (T, 1)), np.zeros((T, 2 * D))], axis=1)
    prec = np.random.default_rng(3).uniform(0.5, 3.0, size=(T, 3 * D))
    np.testing.assert_allclose(mlpg(mean, prec), np.tile(target, (T, 1)), atol=1e-10)


def test_mlpg_inverts_deltas_of_a_smooth_trajectory() -> None:
    # With o = W c exactly, every window agrees, so the ML solution is c itself.
    t = np.linspace(0, 1, 30)
    c = np.stack([np.sin(6 * t), t**2], axis=1)
    o = dynamic_features(c)
    prec = np.ones_like(o)
    prec[[0, -1], 2:] = 0.0  # the edge rows are dropped by the solver anyway
    np.testing.assert_allclose(mlpg(o, prec), c, atol=1e-9)


def test_dynamic_features_windows() -> None:
    x = np.array([[0.0], [1.0], [4.0], [9.0]])
    o = dynamic_features(x, WINDOWS)
    np.testing.assert_allclose(o[:, 0], [0, 1, 4, 9])
    np.testing.assert_allclose(o[:, 1], [0.5, 2.0, 4.0, 2.5])  # 0.5*(x[t+1]-x[t-1]), edges repeated
    np.testing.assert_allclose(o[:, 2], [1.0, 2.0, 2.0, -5.0])


def test_fitted_durations_sum_to_segment() -> None:
    rng = np.random.default_rng(4)
    P, S = 200, 3
    mean = rng.uniform(0.5, 8, size=(P, S))
    var = rng.uniform(0.1, 6, size=(P, S))
    n = rng.integers(0, 30, size=P)
    d = fit_state_durations(mean, var, n)
    np.testing.assert_array_equal(d.sum(1), n)
    assert (d[n >= S] >= 1).all() and (d >= 0).all()


def test_unconstrained_durations_are_z_scored() -> None:
    mean = np.array([[2.0, 4.0, 3.0]])
    var = np.array([[1.0, 2.0, 1.0]])
    # ρ = (13 - 9) / 4 = 1 -> d = μ + σ² = [3, 6, 4]
    np.testing.assert_allclose(fit_real(mean, var, np.array([13])), [[3.0, 6.0, 4.0]])
    np.testing.assert_array_equal(fit_state_durations(mean, var, np.array([13])), [[3, 6, 4]])


def test_constrained_durations_are_ml() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        mean = rng.uniform(0.2, 6, size=(1, 3))
        var = rng.uniform(0.2, 5, size=(1, 3))
        n = int(rng.integers(3, 8))
        d = fit_real(mean, var, np.array([n]))[0]
        res = minimize(lambda x, m=mean[0], v=var[0]: (((x - m) ** 2) / v).sum(), x0=np.full(3, n / 3),
                       constraints=[{"type": "eq", "fun": lambda x, n=n: x.sum() - n}],
                       bounds=[(1, None)] * 3, method="SLSQP", options={"ftol": 1e-14})
        np.testing.assert_allclose(d, res.x, atol=1e-4)


def test_round_preserving_sum() -> None:
    d = np.array([[1.0, 1.4, 1.6], [1.5, 1.5, 2.0]])
    r = round_preserving_sum(d)
    np.testing.assert_array_equal(r.sum(1), [4, 5])
    assert (r >= 1).all()


def test_mlpg_singular_system_raises_linalg_error() -> None:
    mean = np.zeros((4, 3))
    prec = np.zeros((4, 3))  # no static precision: not positive definite
    with pytest.raises(np.linalg.LinAlgError):
        mlpg(mean, prec)
