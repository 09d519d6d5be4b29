"""Closed-loop consistency (benchmarks/closed_loop_nees.py, docs/akf.md section 14).

The benchmark's statistics are checked on synthetic errors drawn from known covariances (scipy's
distributions give what a consistent and an over-confident estimate must score), the two keys it
led to against independent computations: filter.own_input_noise's variance against a Monte Carlo
of the firmware's own functions, its v G G' against numpy, filter.zoh_pre_step against a direct
simulation of a leader whose speed target steps once per period.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from closed_loop_nees import CovarianceRecorder, consistency, fly  # noqa: E402

from wingguard.config import load_scenario  # noqa: E402
from wingguard.estimation.kf import KalmanFilter  # noqa: E402
from wingguard.firmware.aids import LeaderZOH, own_accel_noise_excess, own_mean_accel, own_motion  # noqa: E402
from wingguard.sim.loop import run_loop  # noqa: E402
from wingguard.sim.runner import run_closed_loop  # noqa: E402

T = 0.1
CALIBRATED = str(Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "paper_calibrated.toml")


def _synthetic_runs(n_runs: int, n_steps: int, scale: float, seed: int = 5) -> list[dict]:
    """Runs whose errors are N(0, C) while the filter reports P = C / scale (scale 1: consistent)."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.3, 0.0, 0.0], [0.05, 0.04, 0.0], [0.02, 0.03, 0.15]])
    C = A @ A.T  # correlated states, as a filter's covariance is
    runs = []
    for _ in range(n_runs):
        e = rng.multivariate_normal(np.zeros(3), C, size=n_steps)
        P = np.broadcast_to(C / scale, (n_steps, 3, 3)).copy()
        ne = np.einsum("ki,ij,kj->k", e, np.linalg.inv(C / scale), e)  # independent of report.filters.nees
        t = np.arange(n_steps) * T
        man = (np.arange(n_steps) // 50) % 2 == 1
        runs.append({"e": e, "P": P, "nees": ne, "man": man, "steady": ~man, "t": t})
    return runs


def test_statistics_of_a_consistent_estimate():
    runs = _synthetic_runs(40, 400, 1.0)
    o = consistency(runs, None)
    k0 = int(round(2.0 / T))  # the benchmark's warm-up
    assert o["steps"] == 40 * (400 - k0)
    n = o["steps"]
    sd = lambda p: 4.0 * math.sqrt(p * (1 - p) / n)  # 4 sigma of a binomial share
    assert o["run"] == pytest.approx(0.95, abs=sd(0.95))
    p2 = stats.norm.cdf(2.0) - stats.norm.cdf(-2.0)
    for c in o["cov"]:
        assert c == pytest.approx(p2, abs=sd(p2))
    for z in o["z2_steady"] + o["z2_man"]:
        assert z == pytest.approx(1.0, abs=4.0 * math.sqrt(2.0 / (n / 2)))  # chi2(1)/m: var 2/m
    per = [float(np.mean(r["nees"][k0:])) for r in runs]
    lo, hi = stats.t.interval(0.95, len(per) - 1, loc=np.mean(per), scale=stats.sem(per))
    assert o["mean"] == pytest.approx(np.mean(per), rel=1e-12)
    assert o["mean_ci"] == pytest.approx(0.5 * (hi - lo), rel=1e-9)
    assert lo < 3.0 < hi
    rho = (lambda C: C / np.sqrt(np.outer(np.diag(C), np.diag(C))))(runs[0]["P"][0])
    model = [rho[0, 1], rho[0, 2], rho[1, 2]]
    assert o["corr_model"] == pytest.approx(model, rel=1e-12)
    # the sample correlation of n pairs has sd (1 - rho^2) / sqrt(n)
    for got, want in zip(o["corr_err"], model):
        assert got == pytest.approx(want, abs=4.0 * (1 - want * want) / math.sqrt(n) + 4.0 * math.sqrt(2.0 / n))
    # the ensemble test: 40 runs per step, each step's mean in the chi2(120)/40 band with probability 0.95
    assert o["ens"] == pytest.approx(0.95, abs=4.0 * math.sqrt(0.95 * 0.05 / (400 - k0)))


def test_statistics_of_an_overconfident_estimate():
    """P half the true covariance: NEES doubles, each state's e^2/sigma^2 is 2, coverage P(|N| < 2/sqrt 2)."""
    runs = _synthetic_runs(30, 300, 2.0)
    o = consistency(runs, "steady")
    n = o["steps"]
    assert n == sum(int((r["steady"] & (r["t"] >= 2.0)).sum()) for r in runs)
    assert o["mean"] == pytest.approx(6.0, abs=4.0 * math.sqrt(2 * 3 * 4 / n) * 3)
    p = stats.chi2.cdf(stats.chi2.ppf(0.975, 3) / 2, 3) - stats.chi2.cdf(stats.chi2.ppf(0.025, 3) / 2, 3)
    assert o["run"] == pytest.approx(p, abs=4.0 * math.sqrt(p * (1 - p) / n))
    pc = stats.norm.cdf(math.sqrt(2.0)) - stats.norm.cdf(-math.sqrt(2.0))
    for c in o["cov"]:
        assert c == pytest.approx(pc, abs=4.0 * math.sqrt(pc * (1 - pc) / n))
    assert all(math.isnan(z) for z in o["z2_man"])  # the steady mask holds no maneuvering step
    assert o["ens"] < 0.05  # a mean of ~6 is far outside [2.4, 3.7]


def test_the_recorder_changes_nothing_of_the_run_and_its_diagonal_is_the_records():
    scn = load_scenario("paper")
    ref = run_closed_loop(scn, 4, duration=20.0).data
    b = CovarianceRecorder()
    rec = run_loop(scn, 4, [b], duration=20.0).data
    for key in ref:
        if key != "compute_us":
            assert np.array_equal(ref[key], rec[key], equal_nan=True), key
    P = np.array(b.P)
    ok = np.isfinite(P[:, 0])
    assert ok.sum() > 150
    assert np.array_equal(P[ok][:, [0, 3, 5]], np.column_stack([rec["var_r"], rec["var_u"], rec["var_a"]])[ok])


@pytest.mark.parametrize("period_mean", [False, True])
@pytest.mark.parametrize("delay", [0.0, 0.05, 0.0876])
def test_own_input_noise_is_the_variance_the_encoder_noise_gives_the_firmwares_own_term(delay, period_mean):
    """Monte Carlo of the firmware's own functions on a noisy mean encoder reading, at the delay and at 0."""
    tau, a_max, sd = 0.15, 4.0, 0.02 / math.sqrt(2.0)
    rng = np.random.default_rng(11)
    noise = rng.standard_normal(40000) * sd
    v_true, cmd, cmd_new = 1.9, 2.0, 2.03  # far from the clip

    def own_var(d: float) -> float:
        out = []
        for n in noise:
            v_read = v_true + n
            v_t, a_t = own_motion(v_read, cmd, d, tau, a_max)
            out.append(own_mean_accel(v_t, v_read, cmd_new, d, T, tau, a_max) if period_mean else a_t)
        return float(np.var(out))

    mc = own_var(delay) - own_var(0.0)
    model = own_accel_noise_excess(sd * sd, delay, T, tau, period_mean)
    if delay == 0.0:
        assert model == 0.0 and abs(mc) < 1e-12
    else:
        # the two variances are estimated on the same draws: their difference is close to exact
        assert model == pytest.approx(mc, rel=0.01)


def test_own_input_var_adds_v_g_gt_at_the_next_prediction():
    Q = np.diag([1e-4, 1e-3, 2e-2])
    PHI = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    G = np.array([T * T / 2, T, 0.0])
    f = KalmanFilter(T, Q, 1.0, use_input=True, use_speed=True)
    g = KalmanFilter(T, Q, 1.0, use_input=True, use_speed=True)
    for k in (f, g):
        k.step(15.0, 0.2, zu=-0.1)
        k.step(None, 0.3, zu=-0.1)
    f.own_input_var = 0.0104  # the error of the c just given, held over the coming period
    P0, x0 = f.covariance(), list(f.x)
    assert np.array_equal(P0, g.covariance())
    f.step(None, 0.1, zu=None)
    g.step(None, 0.1, zu=None)
    assert np.allclose(f.covariance(), PHI @ P0 @ PHI.T + Q + 0.0104 * np.outer(G, G), rtol=1e-12, atol=1e-15)
    assert np.allclose(g.covariance(), PHI @ P0 @ PHI.T + Q, rtol=1e-12, atol=1e-15)
    assert f.x == g.x != x0  # the mean is the same: only the variance changes


def test_zoh_pre_step_gives_the_acceleration_before_the_stamps_step():
    """A leader whose speed target steps by a_c T at each stamp, its speed following the lag exactly (1e-5 s
    Euler steps): at a stamp, before its step, its acceleration is (target - v) / tau with the old target."""
    tau = 0.15
    z0 = LeaderZOH(tau, T, turn=False)
    z1 = LeaderZOH(tau, T, turn=False, pre_step=True)
    cmds = [0.0, -2.0, -2.0, -2.0, -2.0, 0.0, 0.0, 1.0, 1.0, 0.0]
    v = target = 2.0
    dt = 1e-5
    for j, a_c in enumerate(cmds):
        a_before = (target - v) / tau
        target += a_c * T
        a_after = (target - v) / tau
        for zz in (z0, z1):
            zz.observe(j * T, a_c)
        assert z1.at(0.0)[0] == pytest.approx(a_before, abs=2e-3)
        assert z1.at(1e-15)[0] == pytest.approx(z1.at(0.0)[0], abs=1e-9)  # a frame stamped at the trigger to within rounding
        assert z0.at(0.0)[0] == pytest.approx(a_after, abs=2e-3)
        assert z1.at(0.0)[1:] == z0.at(0.0)[1:]  # speed change, yaw rate and the period's mean: unchanged
        assert z1.at(0.04) == z0.at(0.04)
        for _ in range(round(T / dt)):
            v += (target - v) / tau * dt


def test_zoh_pre_step_takes_the_brake_error_out_of_a_hat_in_the_closed_loop():
    """The leader's first brake (10 s) on paper_calibrated: a-hat's error while it brakes."""
    scn = load_scenario(CALIBRATED)
    errs = []
    for on in (False, True):
        d = run_closed_loop(scn.with_overrides(**{"filter.zoh_pre_step": on}), 0, duration=13.0).data
        m = (d["t"] >= 10.2) & (d["t"] < 11.5)
        errs.append(float(np.sqrt(np.nanmean((d["a_hat"][m] - d["a_true"][m]) ** 2))))
    assert errs[0] > 0.8 and errs[1] < 0.4 * errs[0]


def test_fly_counts_nees_on_the_steps_the_filter_runs():
    r = fly(load_scenario(CALIBRATED), 2)
    ok = np.isfinite(r["nees"])
    assert ok.mean() > 0.95
    assert np.nanmean(r["nees"]) > 0.5


@pytest.mark.parametrize("key,value", [("filter.zoh_pre_step", True), ("filter.own_input_noise", True),
                                       ("filter.own_output_noise", "cross")])
def test_the_keys_default_off_and_the_8051_refuses_them(key, value):
    from wingguard.errors import UsageError
    from wingguard.mcu.params import firmware_params

    scn = load_scenario("paper")
    assert scn.filter.zoh_pre_step is False and scn.filter.own_input_noise is False
    assert scn.filter.own_output_noise == "none"
    with pytest.raises(UsageError, match=key):
        firmware_params(scn.with_overrides(**{key: value}), "akf-radio")


@pytest.mark.parametrize("full", [True, False])
def test_own_output_noise_is_the_covariance_of_the_reported_estimate(full):
    """One speed update by linear algebra on the joint Gaussian: the prior error e (covariance P-), the speed
    aid's other error w0 and the encoder error n; the speed's error is w0 - E n, c_out's is d = g n, and the
    reported error is e+ + d e_2 with e+ = (I - K H) e + K (w0 - E n)."""
    Q = np.diag([1e-4, 1e-3, 2e-2])
    vn, E, tau, var_w0 = 2e-4, 1.79, 0.15, 8e-4
    g = E / tau
    f = KalmanFilter(T, Q, 1.0, use_input=True, use_speed=True, R_u=var_w0 + E * E * vn)
    f.step(15.0, 0.2, zu=-0.1)
    f.step(None, 0.3, zu=-0.1)
    f.step(None, 0.3, zu=None)  # P- of the next step: predicted, no range update
    Pm = f.covariance()
    PHI = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    Pm = PHI @ Pm @ PHI.T + Q
    f.out_noise = (vn * g * g, -vn * E * g, full)
    f.step(None, 0.3, zu=-0.12)
    # the joint covariance of (e, w0, n) and the linear map to the reported error
    J = np.zeros((5, 5))
    J[:3, :3], J[3, 3], J[4, 4] = Pm, var_w0, vn
    H = np.array([0.0, 1.0, 0.0])
    K = Pm @ H / (H @ Pm @ H + var_w0 + E * E * vn)
    A = np.zeros((3, 5))
    A[:, :3] = np.eye(3) - np.outer(K, H)
    A[:, 3] = K
    A[:, 4] = -E * K + g * np.array([0.0, 0.0, 1.0])
    want = A @ J @ A.T
    A[:, 4] = -E * K  # without c_out's error: the filter's own P
    own = A @ J @ A.T
    got = f.covariance()
    assert np.allclose(f.P, own[np.triu_indices(3)], rtol=1e-9, atol=1e-15)
    if full:
        assert np.allclose(got, want, rtol=1e-9, atol=1e-15)
    else:  # the cross terms, and a's variance as P has it
        assert np.allclose(got[:2, :], want[:2, :], rtol=1e-9, atol=1e-15)
        assert got[2, 2] == pytest.approx(own[2, 2], rel=1e-12)
    assert f.variances[2] == got[2, 2]
    f.step(None, 0.3, zu=None)  # no speed: only c_out's variance, no cross term
    got = f.covariance() - np.array(f.P)[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
    assert np.allclose(got, np.diag([0.0, 0.0, vn * g * g if full else 0.0]), atol=1e-15)


def test_own_output_noise_off_is_the_filter_as_before():
    f = KalmanFilter(T, np.diag([1e-4, 1e-3, 2e-2]), 1.0, use_input=True, use_speed=True)
    f.step(15.0, 0.2, zu=-0.1)
    f.step(14.9, 0.2, zu=-0.1)
    assert f.out_cov is None and f.output_P() is f.P
    assert np.array_equal(f.covariance(), np.array(f.P)[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3))


def test_speed_fit_recovers_a_known_variance_model():
    from types import SimpleNamespace

    from closed_loop_nees import speed_fit

    rng = np.random.default_rng(3)
    scn = SimpleNamespace(radio=SimpleNamespace(position_noise_std=0.5), robot=SimpleNamespace(position_noise_std=0.5),
                          filter=SimpleNamespace(speed_var=0.001))
    runs = []
    for _ in range(4):
        x = np.where(rng.random(5000) < 0.5, 0.0, rng.uniform(0.0, 0.01, 5000))  # v_perp^2 / r^2
        e = rng.standard_normal(5000) * np.sqrt(0.0015 + 0.3 * x)
        runs.append({"t": np.arange(5000) * T, "R_u": 0.001 + 0.5 * x, "zu_err": e})
    text = speed_fit(runs, scn)
    xs = np.concatenate([(r["R_u"] - 0.001)[r["t"] >= 2.0] / 0.5 for r in runs])
    ys = np.concatenate([r["zu_err"][r["t"] >= 2.0] ** 2 for r in runs])
    c1, c0 = np.polyfit(xs, ys, 1)  # numpy's own least squares
    assert f"{c0:.5f} + {c1:.3f}" in text
    assert abs(c0 - 0.0015) < 1e-4 and abs(c1 - 0.3) < 0.05
