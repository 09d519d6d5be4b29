"""Issue 12 item 4: the NEES test and the two model terms of docs/akf.md section 10.5, on cases with a known answer.

The reference is the generative model itself (a linear-Gaussian system simulated with numpy) and the
chi-square band from SciPy: a filter whose model is the truth's must pass the 100-run band at about
95% of steps, one with a model error must not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from wingguard import load_scenario
from wingguard.estimation.kf import KalmanFilter
from wingguard.estimation.models import q_white_jerk
from wingguard.firmware.aids import own_mean_accel
from wingguard.report.filters import pass_rate

T, R, R_U, Q_J = 0.1, 1.0, 0.01, 0.5  # s, m^2, (m/s)^2, m^2/s^5
PHI = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
G = np.array([T * T / 2, T, 0.0])


def _simulate(runs: int, steps: int, kappa_true: float, seed: int):
    """Truth of the CA model with white-jerk Q, a known input c that steps now and then, and an input
    error of variance kappa (c_k - c_{k-1})^2 over the period after each change (the held input's error)."""
    rng = np.random.default_rng(seed)
    Q = q_white_jerk(Q_J, T)
    L = np.linalg.cholesky(Q)
    c = np.where((np.arange(steps) // 40) % 2 == 0, 0.0, 1.5)  # a square wave of 1.5 m/s^2, 4 s half period
    X = np.zeros((runs, steps, 3))
    X[:, 0] = [15.0, 0.0, 0.0]
    for k in range(1, steps):
        d = c[k] - c[k - 1]
        w = rng.standard_normal((runs, 3)) @ L.T
        e = math.sqrt(kappa_true) * abs(d) * rng.standard_normal(runs)  # the held c's error this period
        X[:, k] = X[:, k - 1] @ PHI.T + np.outer(c[k - 1] + e, G) + w
    z = X[:, :, 0] + math.sqrt(R) * rng.standard_normal((runs, steps))
    zu = X[:, :, 1] + math.sqrt(R_U) * rng.standard_normal((runs, steps))
    return X, z, zu, c


def _nees(X, z, zu, c, kappa_filter: float, q: float = Q_J) -> np.ndarray:
    runs, steps, _ = X.shape
    out = np.full((runs, steps), np.nan)
    for i in range(runs):
        f = KalmanFilter(T, q_white_jerk(q, T), R, gate_prob=None, use_input=True, use_speed=True, R_u=R_U,
                         input_jump=kappa_filter)
        for k in range(steps):
            f.step(float(z[i, k]), float(c[k]), float(zu[i, k]))
            if k >= 10:  # past the start-up (initial u, a variances are not the truth's)
                x = np.array(f.x)  # x[2] is the residual: the truth's third state (a with c held out)
                e = X[i, k] - x
                out[i, k] = float(e @ np.linalg.solve(f.covariance(), e))
    return out


def test_the_band_is_the_chi_square_quantiles_of_the_mean():
    """[chi2(0.025, 3m)/m, chi2(0.975, 3m)/m] for m = 100 is [2.54, 3.50] (the figures docs/akf.md quotes), and it is the
    95% interval of the mean of m chi2(3) draws (checked by sampling)."""
    m = 100
    lo, hi = stats.chi2.ppf(0.025, 3 * m) / m, stats.chi2.ppf(0.975, 3 * m) / m
    assert (round(lo, 2), round(hi, 2)) == (2.54, 3.50)
    draws = np.random.default_rng(1).chisquare(3, size=(m, 20000))  # 20000 "steps" of a consistent filter
    assert pass_rate(draws, 3) == pytest.approx(0.95, abs=0.01)


def test_a_filter_with_the_true_model_passes_the_band():
    """No input error: the KF with the truth's Q and R passes the 100-run NEES band on ~95% of steps."""
    X, z, zu, c = _simulate(100, 200, 0.0, seed=2)
    p = pass_rate(_nees(X, z, zu, c, 0.0), 3)
    assert p >= 0.88  # 95% expected; the steps are correlated, so the realized share scatters


def test_input_jump_makes_the_held_input_error_consistent():
    """With the held input wrong by kappa (dc)^2 over the period after each change, the plain KF leaves the band
    (over-confident) right after every change; input_jump = kappa (the truth's) keeps it in the band there."""
    kappa = 2.0
    X, z, zu, c = _simulate(100, 240, kappa, seed=3)
    first = np.flatnonzero(np.diff(c) != 0) + 1  # the steps whose prediction held the wrong input
    m = 100
    lo, hi = stats.chi2.ppf(0.025, 3 * m) / m, stats.chi2.ppf(0.975, 3 * m) / m
    with np.errstate(all="ignore"):
        plain = np.nanmean(_nees(X, z, zu, c, 0.0), axis=0)
        right = np.nanmean(_nees(X, z, zu, c, kappa), axis=0)
    assert np.all(plain[first] > hi)  # over-confident after every change
    ok = (right >= lo) & (right <= hi)
    assert np.mean(ok[first]) >= 0.8
    assert np.mean(ok[10:]) >= 0.9 > np.mean(((plain >= lo) & (plain <= hi))[10:])


def test_input_jump_adds_kappa_dc2_g_gt():
    """One prediction by hand: P^- = Phi P Phi' + Q + kappa (c_k - c_{k-1})^2 G G'."""
    Q = q_white_jerk(0.2, T)
    f = KalmanFilter(T, Q, 1.0, use_input=True, input_jump=0.7)
    g = KalmanFilter(T, Q, 1.0, use_input=True)
    for k in (f, g):
        k.step(15.0, 0.3)
        P0 = k.covariance()
        k.step(None, 1.1)  # the held c was 0.3, the new one 1.1: dc = 0.8
    expected = PHI @ P0 @ PHI.T + Q + 0.7 * 0.8 ** 2 * np.outer(G, G)
    assert np.allclose(f.covariance(), expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(g.covariance(), PHI @ P0 @ PHI.T + Q, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("v_t,cmd,delay", [(1.0, 1.5, 0.0), (2.0, 1.2, 0.0), (0.5, 0.8, 0.087), (1.8, 1.8, 0.05)])
def test_own_mean_accel_against_a_fine_integration_of_the_lag(v_t, cmd, delay):
    """The mean acceleration over the period (Delta v / T) of v' = (target - v)/tau, integrated with 1 us Euler steps,
    the old target acting until the read at ``delay`` and ``cmd`` after."""
    tau, old = 0.15, v_t + 0.3  # the old target: the wheels were 0.3 m/s short of it at the trigger
    h, v = 1e-6, v_t
    n_read, n = int(round(delay / h)), int(round(T / h))
    v_read = v_t
    for i in range(n):
        if i == n_read:
            v_read = v
        v += h * ((old if i < n_read else cmd) - v) / tau
    if n_read >= n:
        v_read = v
    a = own_mean_accel(v_t, v_read, cmd, delay, T, tau, 4.0)
    assert a == pytest.approx((v - v_t) / T, abs=2e-3 * max(1.0, abs(cmd - v_t) / tau))


def test_own_mean_accel_clips():
    assert own_mean_accel(0.0, 0.0, 3.0, 0.0, T, 0.15, 4.0) == 4.0
    assert own_mean_accel(3.0, 3.0, 0.0, 0.0, T, 0.15, 4.0) == -4.0


@pytest.mark.parametrize("key,value,define", [("filter.own_accel", "period-mean", "WG_OWN_MEAN"),
                                              ("filter.input_jump", 2.0, "WG_JUMP")])
def test_the_keys_default_off_and_the_8051_image_has_them(key, value, define):
    # (refused by the image before the C port of docs/akf.md section 10.4; tests/test_mcu.py checks the port)
    from wingguard.mcu.params import firmware_params

    scn = load_scenario("paper")
    assert scn.filter.own_accel == "trigger" and scn.filter.input_jump == 0.0
    assert firmware_params(scn, "akf-radio").defines[define] == "0"
    assert firmware_params(scn.with_overrides(**{key: value}), "akf-radio").defines[define] == "1"


def _calibrated():
    from pathlib import Path

    return load_scenario(str(Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "paper_calibrated.toml"))


def test_own_period_mean_is_closer_to_the_truths_period_mean():
    """The c the filter propagates with over [t_k, t_k+1] against the plant's own period mean (u_k+1 - u_k)/T:
    with own_accel = "period-mean" it is nearer than with the own acceleration at the trigger, and the reported
    c_out (a-hat's input) is the same in both."""
    from wingguard.sim.streams import generate_stream

    scn = _calibrated()
    assert scn.filter.own_accel == "period-mean"
    on = generate_stream(scn, 3)
    off = generate_stream(scn.with_overrides(**{"filter.own_accel": "trigger"}), 3)
    mean_truth = np.diff(on.u) / on.T
    ok = np.isfinite(on.c[:-1]) & np.isfinite(off.c[:-1])
    rms = lambda x: float(np.sqrt(np.mean(x * x)))
    e_on, e_off = rms(on.c[:-1][ok] - mean_truth[ok]), rms(off.c[:-1][ok] - mean_truth[ok])
    assert e_on < 0.8 * e_off
    np.testing.assert_array_equal(on.c_out, off.c_out)


def test_closed_loop_with_the_calibrated_keys_is_deterministic_and_safe():
    from wingguard.sim.runner import run_closed_loop
    from wingguard.sim.summary import summarize

    scn = _calibrated()
    a = summarize(run_closed_loop(scn, 0, duration=30.0))
    b = summarize(run_closed_loop(scn, 0, duration=30.0))
    assert a == b
    assert a["breaches"] == 0 and a["complete"]
    assert a["rmse_r"] < 0.2 and a["rmse_u"] < 0.06
