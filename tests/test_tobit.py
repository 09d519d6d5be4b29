"""The censored (Tobit) range update against numerical integration of the exact posterior."""

import math

import numpy as np
import pytest
from scipy import stats

from wingguard.estimation.kf import KalmanFilter
from wingguard.estimation.models import q_white_jerk


def _filter(m, P, R, reach, p_drop):
    kf = KalmanFilter(0.1, q_white_jerk(0.5, 0.1), R, censor_reach=reach, censor_half_tof=0.0, censor_dropout=p_drop)
    kf.initialized = True
    kf.x = list(m)
    kf.P = [P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]]
    return kf


@pytest.mark.parametrize("m0, R, p_drop", [(15.0, 1.0, 0.02), (16.0, 2.0, 0.02), (14.0, 0.5, 0.1), (17.5, 1.0, 0.02)])
def test_censored_update_matches_the_moments_of_the_exact_posterior(m0, R, p_drop):
    reach = 16.8
    m = np.array([m0, -0.2, 0.1])
    A = np.array([[0.3, 0.0, 0.0], [0.1, 0.2, 0.0], [0.05, 0.02, 0.3]])
    P = A @ A.T
    kf = _filter(m, P, R, reach, p_drop)
    assert kf._censored_update() or m0 > 20
    # exact posterior: prior N(m, P) times the likelihood of a timeout, which depends on r only:
    # L(r) = p + (1 - p) P(r + v > reach) = p + (1 - p) norm.sf(reach, r, sqrt(R)); 1-D quadrature on r
    sr = math.sqrt(P[0, 0])
    r = np.linspace(m0 - 12 * sr, m0 + 12 * sr, 200_001)
    w = stats.norm.pdf(r, m0, sr) * (p_drop + (1 - p_drop) * stats.norm.sf(reach, r, math.sqrt(R)))
    w /= w.sum()
    Er = float(np.sum(w * r))
    Vr = float(np.sum(w * (r - Er) ** 2))
    # the other states are linear-Gaussian given r: E[x_j | r] = m_j + P_j0 / P_00 (r - m_0)
    b = P[:, 0] / P[0, 0]
    Ex = m + b * (Er - m0)
    Cx = P - np.outer(b, b) * P[0, 0] + np.outer(b, b) * Vr
    assert np.allclose(kf.x, Ex, atol=1e-6)
    assert np.allclose(kf.covariance(), Cx, atol=1e-6)
    assert kf.x[0] > m0  # a timeout is evidence of a longer range


def test_timeout_far_inside_reach_is_a_dropout_and_moves_nothing():
    m = np.array([8.0, 0.0, 0.0])
    P = np.diag([0.04, 0.01, 0.1])
    kf = _filter(m, P, 1.0, 16.8, 0.02)
    kf._censored_update()
    assert np.allclose(kf.x, m, atol=1e-9) and np.allclose(kf.covariance(), P, atol=1e-9)


def test_step_uses_the_timeout_flag_and_refers_the_reach_with_the_predicted_rate():
    kf = KalmanFilter(0.1, q_white_jerk(0.5, 0.1), 1.0, censor_reach=16.8, censor_half_tof=0.049)
    kf.step(16.0)
    kf.step(None, timeout=False)  # refused echo (crosstalk): no information
    assert kf.censored == 0
    kf.step(None)  # default: a missing echo is a timeout
    assert kf.censored == 1


def test_closed_loop_timeouts_no_longer_pull_the_range_low():
    """Short version of benchmarks/steady_bias.py: R = 2 m², three 60 s runs of paper, steady formation."""
    from wingguard.config import load_scenario
    from wingguard.sim.runner import run_closed_loop

    scn = load_scenario("paper").with_overrides(**{"sensor.noise_var": 2.0, "duration": 60.0})

    def steady_bias(name, seed):
        d = run_closed_loop(scn, seed, filter_name=name).data
        man = d["maneuver"] != 0
        recent = np.convolve(man.astype(float), np.ones(31), mode="full")[: len(man)] > 0  # 3 s tail
        m = (d["mode"] == 0) & ~recent & (d["t"] >= 5.0) & np.isfinite(d["r_hat"])
        return float(np.mean((d["r_hat"] - d["r_true"])[m]))

    plain = [steady_bias("akf-radio", s) for s in range(3)]
    tobit = [steady_bias("akf-radio-tobit", s) for s in range(3)]
    assert np.mean(plain) < -0.1  # the bias issue 12 found: timeouts ignored, r-hat low at the edge of reach
    assert np.mean(tobit) - np.mean(plain) > 0.1
    assert abs(np.mean(tobit)) < abs(np.mean(plain)) / 2


@pytest.mark.parametrize("p_drop", [0.02, 0.1, 1e-3])
def test_the_chips_form_of_the_gain_against_scipy(p_drop):
    """kf.tobit_ell (the rational tail and Pade exponential the 8051 computes) against
    ell = (1 - p) phi(a) / (p + (1 - p) Q(a)) from scipy.stats.norm: relative error < 5e-5 for
    |a| <= 3 (where a timeout moves the estimate most), < 2e-4 for |a| <= 6, < 3e-3 up to the cut
    at |a| = 8 (the Pade error, raised to the 64th power); absolute < 1e-4, and < 3e-6 at the
    default p = 0.02 (docs/akf.md section 9). Measured: 3.0e-6 / 1.6e-4 / 2.8e-3, 2.0e-6 at p = 0.02."""
    from wingguard.estimation.kf import tobit_constants, tobit_ell

    k = tobit_constants(p_drop)
    a = np.linspace(-8.0, 8.0, 1601)
    exact = (1 - p_drop) * stats.norm.pdf(a) / (p_drop + (1 - p_drop) * stats.norm.sf(a))
    got = np.array([tobit_ell(x, *k) for x in a])
    rel = np.abs(got - exact) / exact
    assert rel[np.abs(a) <= 3].max() < 5e-5
    assert rel[np.abs(a) <= 6].max() < 2e-4
    assert rel.max() < 3e-3 and np.abs(got - exact).max() < (3e-6 if p_drop == 0.02 else 1e-4)
    assert math.isnan(tobit_ell(8.01, *k)) and math.isnan(tobit_ell(-8.01, *k))  # beyond the cut: no update
