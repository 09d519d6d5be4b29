"""The benchmark's consistency columns against independent computations (SciPy, hand algebra)."""

import math

import numpy as np
import pytest
from scipy import stats

from wingguard.estimation.kf import KalmanFilter
from wingguard.estimation.models import q_white_jerk, transition
from wingguard.report.filters import FilterTrace, coverage2, run_estimator
from wingguard.sim.streams import Stream

T = 0.1


def _stream(r, z):
    n = len(r)
    nan = np.full(n, np.nan)
    return Stream("t", 0, T, np.arange(n) * T, np.asarray(r, float), np.zeros(n), np.zeros(n),
                  np.asarray(z, float), nan, nan, np.zeros(n, int))


def test_coverage_of_gaussian_errors_with_their_true_variance_is_the_normal_2_sigma_mass():
    rng = np.random.default_rng(3)
    n, sigma = 200_000, 0.7
    r = np.full(n, 15.0)
    x = np.zeros((n, 3))
    x[:, 0] = r + sigma * rng.standard_normal(n)
    P = np.zeros((n, 3, 3))
    P[:, 0, 0] = sigma ** 2
    got = coverage2(FilterTrace(x, P, np.full(n, np.nan)), _stream(r, r), warmup=0.0)
    want = stats.norm.cdf(2.0) - stats.norm.cdf(-2.0)  # 0.9545
    tol = 4.0 * math.sqrt(want * (1 - want) / n)
    assert abs(got - want) < tol
    # a variance 4x too small (sigma/2 claimed) covers only the +-1 sigma mass
    P[:, 0, 0] = (sigma / 2) ** 2
    got = coverage2(FilterTrace(x, P, np.full(n, np.nan)), _stream(r, r), warmup=0.0)
    assert abs(got - (stats.norm.cdf(1.0) - stats.norm.cdf(-1.0))) < tol


def test_nis_is_recorded_for_accepted_echoes_and_not_for_gated_ones():
    R, q = 1.0, 0.5
    z = [15.0, 15.1, 14.9, 15.05, 40.0, 15.0]  # the 40 m echo is an outlier the gate rejects
    kf = KalmanFilter(T, q_white_jerk(q, T), R, gate_prob=0.9999, P0_diag=(4.0, 4.0))
    tr = run_estimator(kf, _stream([15.0] * len(z), z))
    assert math.isnan(tr.nis[4]) and tr.rejects == 1
    # step 1 by hand: P0 = diag(R, 4, 4), P- = F P0 F' + Q, NIS = (z1 - z0)^2 / (P-_00 + R)
    F = transition(T)
    Pm = F @ np.diag([R, 4.0, 4.0]) @ F.T + q_white_jerk(q, T)
    assert tr.nis[1] == pytest.approx((z[1] - z[0]) ** 2 / (Pm[0, 0] + R), rel=1e-12)
    assert np.isfinite(tr.nis[[1, 2, 3, 5]]).all()
    # and the gate threshold is the chi2(1) quantile from SciPy
    assert kf.gate == pytest.approx(stats.chi2.ppf(0.9999, 1))
