"""The range-only rows with the wingman's own acceleration as input (filter.range_own_input, docs/akf.md section 15).

References independent of the code under test: the Singer model's input vector against an ODE integration
(scipy.integrate.solve_ivp), its prediction against numpy, the filter's consistency against a Monte Carlo of a
linear-Gaussian system simulated with numpy (the 100-run band from scipy.stats.chi2), the firmware's input against
the own-motion formula written out with math.exp on the cycle's own readings.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.integrate import solve_ivp

from wingguard.config import ScenarioError, load_scenario
from wingguard.errors import UsageError
from wingguard.estimation.models import singer, singer_input
from wingguard.estimation.registry import make_estimator
from wingguard.sim.loop import InProcessBackend, run_loop

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))

T = 0.1
OWN = {"filter.range_own_input": True}


@pytest.mark.parametrize("tau_u,tau_a", [(8.0, 0.7), (2.0, 0.35), (1e9, 0.7)])
def test_singer_input_is_the_integral_of_the_held_input(tau_u, tau_a):
    A = np.array([[0.0, 1.0, 0.0], [0.0, -1.0 / tau_u, 1.0], [0.0, 0.0, -1.0 / tau_a]])
    sol = solve_ivp(lambda t, x: A @ x + np.array([0.0, 1.0, 0.0]), (0.0, T), np.zeros(3), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(singer_input(tau_u, tau_a, T), sol.y[:, -1], rtol=1e-9, atol=1e-14)
    if tau_u > 1e8:  # no reversion of the speed: the CA model's G
        np.testing.assert_allclose(singer_input(tau_u, tau_a, T), [T * T / 2, T, 0.0], rtol=1e-7)


def test_singer_row_with_the_own_input_predicts_phi_x_plus_gamma_c():
    scn = load_scenario("paper").with_overrides(**OWN, **{"filter.range_input_var": 0.2})
    f = scn.filter
    kf = make_estimator("singer", scn)
    Phi, Q = singer(f.singer_tau_u, f.singer_tau_a, f.singer_q, T)
    G = singer_input(f.singer_tau_u, f.singer_tau_a, T)
    x = np.array([14.0, -0.3, 0.4])
    L = np.array([[0.3, 0.0, 0.0], [0.05, 0.2, 0.0], [0.01, 0.03, 0.4]])
    P = L @ L.T
    kf.x = list(x)
    kf.P = [P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]]
    kf.predict(-0.8)
    np.testing.assert_allclose(kf.x, Phi @ x + G * -0.8, rtol=1e-12)
    np.testing.assert_allclose(kf.covariance(), Phi @ P @ Phi.T + Q + 0.2 * np.outer(G, G), rtol=1e-10, atol=1e-15)


def test_the_keys_default_off_the_range_rows_as_before():
    scn = load_scenario("paper")
    assert scn.filter.range_own_input is False and scn.filter.range_input_var == 0.0
    for row in ("akf", "akf-singer", "singer", "kf-tuned"):
        assert make_estimator(row, scn).use_input is False
        assert make_estimator(row, scn.with_overrides(**OWN)).use_input is True
        assert make_estimator(row, scn.with_overrides(**OWN)).use_speed is False


def test_range_input_var_without_the_own_input_is_refused_and_the_8051_refuses_the_key():
    with pytest.raises(ScenarioError, match="range_input_var"):
        load_scenario("paper").with_overrides(**{"filter.range_input_var": 0.1})
    from wingguard.mcu.params import firmware_params

    with pytest.raises(UsageError, match="filter.range_own_input"):
        firmware_params(load_scenario("paper").with_overrides(**OWN), "akf-radio-tobit")


def _simulate(rng, n_runs: int, n_steps: int, q: float, v: float, R: float):
    """A linear-Gaussian CA system: a known input c (the own acceleration: steps and a sinusoid) and an unknown white
    input of variance v (the leader's), both through G = [T^2/2, T, 0]; white jerk q; range noise R."""
    Phi = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    G = np.array([T * T / 2, T, 0.0])
    Qj = q * np.array([[T ** 5 / 20, T ** 4 / 8, T ** 3 / 6], [T ** 4 / 8, T ** 3 / 3, T ** 2 / 2],
                       [T ** 3 / 6, T ** 2 / 2, T]])
    Lj = np.linalg.cholesky(Qj)
    k = np.arange(n_steps)
    c = 0.6 * np.sin(2 * np.pi * k * T / 7.0) + np.where((k // 60) % 2 == 1, -0.8, 0.0)
    out = []
    for _ in range(n_runs):
        x = np.array([15.0, 0.0, 0.0])
        xs, zs = [], []
        for i in range(n_steps):
            xs.append(x.copy())
            zs.append(x[0] + math.sqrt(R) * rng.standard_normal())
            x = Phi @ x + G * (c[i] + math.sqrt(v) * rng.standard_normal()) + Lj @ rng.standard_normal(3)
        out.append((np.array(xs), np.array(zs)))
    return c, out


def _pass_share(scn, c, runs) -> float:
    m = len(runs)
    lo, hi = stats.chi2.ppf(0.025, 3 * m) / m, stats.chi2.ppf(0.975, 3 * m) / m
    ne = []
    for xs, zs in runs:
        kf = make_estimator("kf-tuned", scn)
        row = []
        for i in range(len(zs)):
            kf.step(float(zs[i]), float(c[i]))
            # the truth's acceleration is the residual state plus the known input now (what the filter reports)
            e = np.array([xs[i, 0], xs[i, 1], xs[i, 2] + (c[i] if kf.use_input else 0.0)]) - np.array(kf.estimate)
            row.append(e @ np.linalg.solve(kf.covariance(), e))
        ne.append(row)
    mean = np.mean(np.array(ne)[:, 20:], axis=0)
    return float(np.mean((mean >= lo) & (mean <= hi)))


def test_a_range_only_filter_with_the_own_input_and_its_variance_is_consistent():
    """Monte Carlo, 100 runs: with the known input and the unknown one's variance the filter passes the 100-run band
    on >= 85% of steps (95% if exact); without the variance, or without the input, it fails."""
    q, v, R = 0.01, 0.3, 1.0
    c, runs = _simulate(np.random.default_rng(12), 100, 200, q, v, R)
    base = load_scenario("paper").with_overrides(**{"filter.tuned_q": q, "filter.r": R, "filter.gate_prob": 0.999999})
    good = _pass_share(base.with_overrides(**OWN, **{"filter.range_input_var": v}), c, runs)
    no_var = _pass_share(base.with_overrides(**OWN), c, runs)
    no_input = _pass_share(base, c, [(np.column_stack([xs[:, 0], xs[:, 1], xs[:, 2] + c]), zs) for xs, zs in runs])
    assert good >= 0.85
    assert no_var < 0.5 and no_input < 0.5


class _InputRecorder(InProcessBackend):
    """The in-process firmware, keeping per cycle: its readings, the wheel targets in effect before the cycle, the
    filter's reported input c_out and the input it holds over the next period."""

    def open(self, *a, **kw):
        self.rows = []
        return super().open(*a, **kw)

    def cycle(self, s):
        cmd = 0.5 * sum(self.fw.cmd)
        act = super().cycle(s)
        f = self.fw.filter
        self.rows.append((0.5 * sum(s.encoders), cmd, 0.5 * sum(self.fw.cmd), s.echo_time, f.c_out, f.c))
        return act


@pytest.mark.parametrize("mode", ["trigger", "period-mean"])
def test_the_firmware_gives_the_range_only_filter_its_own_acceleration_only(mode):
    """Closed loop, paper, 14 s (the leader's first brake at 10.2 s): c_out is -a_W at the trigger and the held c
    -mean(a_W) over the next period, from the cycle's encoder reading referred back over the echo wait, with no
    leader term (the leader brakes at -2 m/s^2 in this window)."""
    scn = load_scenario("paper").with_overrides(**OWN, **{"filter.own_accel": mode})
    b = _InputRecorder()
    run_loop(scn, 3, [b], filter_name="akf", duration=14.0)
    tau, a_max = scn.robot.wheel_tau, scn.robot.max_wheel_accel
    clip = lambda a: max(-a_max, min(a_max, a))
    n = 0
    for v_read, cmd, cmd_new, tof, c_out, c_held in b.rows[1:]:
        e = (v_read - cmd) * math.exp(tof / tau)  # wheel speed minus target at the trigger, referred back
        assert c_out == pytest.approx(-clip(-e / tau), rel=1e-3, abs=1e-4)
        if mode == "period-mean":
            v_t = cmd + e
            mean = ((v_read - v_t) + (cmd_new - v_read) * (1.0 - math.exp(-(T - tof) / tau))) / T
            assert c_held == pytest.approx(-clip(mean), rel=1e-3, abs=1e-4)
        else:
            assert c_held == c_out
        n += 1
    assert n > 100


def test_the_benchmark_runs_and_refuses_bad_input(capsys):
    import range_nees

    assert range_nees.main(["--train", "1000-1001", "--score", "none", "--variants", "shipped,own",
                            "--rows", "akf"]) == 0
    assert "paper / own" in capsys.readouterr().out
    assert range_nees.main(["--variants", "nope"]) == 2
    assert "--variants: unknown nope" in capsys.readouterr().err


def test_the_oracle_bound_scores_every_setting(capsys):
    import range_nees

    assert range_nees.main(["--oracle", "--train", "1000-1000"]) == 0
    out = capsys.readouterr().out
    assert out.count("NEES pass") == 54 and "by phase start-up" in out
