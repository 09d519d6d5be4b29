"""Standard KF against FilterPy, the Riccati equation and its invariants."""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FPKalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_discrete_are

from wingguard.estimation.kf import KalmanFilter, gate_threshold
from wingguard.estimation.models import H, input_matrix, q_paper, q_white_jerk, transition

T = 0.1


def _filterpy(Q, R, x0, P0):
    f = FPKalmanFilter(dim_x=3, dim_z=1)
    f.F = transition(T)
    f.H = H.copy()
    f.Q = Q.copy()
    f.R = np.array([[R]])
    f.x = np.array(x0, dtype=float).reshape(3, 1)
    f.P = P0.copy()
    return f


@pytest.mark.parametrize("Q", [q_paper(), q_white_jerk(0.5, T)], ids=["paper-Q", "white-jerk-Q"])
def test_matches_filterpy_with_gaps(Q):
    rng = np.random.default_rng(1)
    R = 1.3
    kf = KalmanFilter(T, Q, R, gate_prob=None)
    zs = 15.0 + np.cumsum(rng.normal(0, 0.1, 400)) + rng.normal(0, 1, 400)
    zs[rng.random(400) < 0.2] = np.nan  # missing echoes: predict only
    kf.step(float(zs[0]))
    fp = _filterpy(Q, R, kf.x, kf.covariance())
    for z in zs[1:]:
        zk = None if math.isnan(z) else float(z)
        kf.step(zk)
        fp.predict()
        if zk is not None:
            fp.update(np.array([[zk]]))
        np.testing.assert_allclose(kf.x, fp.x.ravel(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(kf.covariance(), fp.P, rtol=0, atol=1e-9)


def test_control_input_matches_filterpy():
    rng = np.random.default_rng(2)
    Q, R = q_white_jerk(1.0, T), 0.8
    kf = KalmanFilter(T, Q, R, gate_prob=None, use_input=True)
    cs = rng.normal(0, 1, 200)
    zs = 15 + rng.normal(0, 1, 200)
    kf.step(float(zs[0]), float(cs[0]))
    fp = _filterpy(Q, R, kf.x, kf.covariance())
    fp.B = input_matrix(T).reshape(3, 1)
    for k in range(1, 200):
        fp.predict(u=np.array([[cs[k - 1]]]))  # the input held over the past period
        fp.update(np.array([[zs[k]]]))
        kf.step(float(zs[k]), float(cs[k]))
        np.testing.assert_allclose(kf.x, fp.x.ravel(), atol=1e-9)
        assert kf.estimate[2] == pytest.approx(kf.x[2] + cs[k])


def test_steady_state_equals_dare():
    Q, R = q_white_jerk(0.3, T), 1.0
    F = transition(T)
    # prior covariance of the steady state: P = F P F' - F P H'(H P H' + R)^-1 H P F' + Q
    P_dare = solve_discrete_are(F.T, H.T, Q, np.array([[R]]))
    K_dare = P_dare @ H.T / (H @ P_dare @ H.T + R)
    P_post_dare = (np.eye(3) - K_dare @ H) @ P_dare
    kf = KalmanFilter(T, Q, R, gate_prob=None)
    for _ in range(3000):
        kf.step(10.0)
    np.testing.assert_allclose(kf.covariance(), P_post_dare, rtol=1e-8)
    assert kf.S == pytest.approx(P_dare[0, 0] + R, rel=1e-10)  # innovation variance of the prior
    kf.predict()
    P_prior = kf.covariance()
    np.testing.assert_allclose(P_prior, P_dare, rtol=1e-8)
    K = P_prior[:, 0] / (P_prior[0, 0] + R)
    np.testing.assert_allclose(K, K_dare.ravel(), rtol=1e-8)


def test_gate_rejects_outlier_and_counts_it():
    kf = KalmanFilter(T, q_white_jerk(0.1, T), 1.0, gate_prob=0.9999)
    for _ in range(50):
        kf.step(15.0)
    x_before = list(kf.x)
    kf.step(3.0)  # 12 m off with S ~ 1: NIS ~ 140 >> chi2(1) 99.99% = 15.1
    assert kf.rejected and kf.rejects == 1
    assert kf.nis > gate_threshold(0.9999)
    assert kf.x[0] == pytest.approx(x_before[0] + T * x_before[1] + 0.5 * T * T * x_before[2])


def test_gate_cannot_lock_out_a_real_jump():
    kf = KalmanFilter(T, q_white_jerk(0.1, T), 1.0, gate_prob=0.9999, max_rejects=5)
    for _ in range(50):
        kf.step(15.0)
    for _ in range(30):
        kf.step(8.0)
    assert kf.rejects == 5
    assert abs(kf.x[0] - 8.0) < 1.0


@settings(max_examples=400, deadline=None)
@given(prob=st.one_of(st.floats(1e-12, 1.0 - 1e-12), st.sampled_from([0.9999, 0.999, 0.99, 0.95])),
       dof=st.integers(1, 4))
def test_gate_threshold_is_scipy_stats_chi2_ppf_bit_for_bit(prob, dof):
    from scipy.stats import chi2

    assert gate_threshold(prob, dof) == float(chi2.ppf(prob, dof))


def test_gate_threshold_is_chi_square_quantile():
    # chi-square(1) 95% quantile = 1.959964^2 = 3.841459 (normal quantile squared)
    assert gate_threshold(0.95) == pytest.approx(1.959963984540054**2, rel=1e-9)


def _is_psd(P):
    return np.allclose(P, P.T, atol=1e-9) and np.linalg.eigvalsh(P).min() > -1e-9 * max(1.0, np.abs(P).max())


measurement = st.one_of(st.none(), st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False))


@settings(max_examples=80, deadline=None)
@given(
    zs=st.lists(measurement, min_size=1, max_size=300),
    R=st.floats(1e-6, 1e6),
    q=st.floats(1e-6, 1e3),
    gap=st.integers(0, 2000),
)
def test_covariance_psd_and_finite(zs, R, q, gap):
    kf = KalmanFilter(T, q_white_jerk(q, T), R, gate_prob=0.999)
    for z in [15.0] + zs + [None] * gap + [15.0, 40.0, -20.0, 15.0]:
        kf.step(z)
        assert all(math.isfinite(v) for v in kf.x)
        assert _is_psd(kf.covariance())


def test_speed_measurement_is_gated_too():
    kf = KalmanFilter(T, q_white_jerk(0.5, T), 1.0, use_speed=True, use_input=True, R_u=0.01)
    for _ in range(50):
        kf.step(15.0, 0.0, 0.0)
    kf.step(15.0, 0.0, 1e6)  # a wild radio speed
    assert kf.rejects_speed == 1 and abs(kf.x[1]) < 0.1 and abs(kf.x[0] - 15.0) < 0.5
