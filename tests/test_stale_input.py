"""filter.stale_input_var: the leader's unknown acceleration while the radio aid is stale.

The covariance step is checked by hand (P^- = Phi P Phi' + Q + v G G' only on a step without a speed
measurement), and the two breaching runs of the envelope's boundary point
(benchmarks/scenarios/paper_worst_point.toml, docs/campaign.md; found when paper flew without it) keep
r_safe with it.
"""

import numpy as np
import pytest

from wingguard.config import load_scenario
from wingguard.estimation.kf import KalmanFilter
from wingguard.sim.runner import run_closed_loop

T = 0.1
PHI = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
G = np.array([T * T / 2, T, 0.0])
Q = np.diag([1e-4, 1e-3, 2e-2])


def _pair(v: float):
    f = KalmanFilter(T, Q, 1.0, use_input=True, use_speed=True, stale_input_var=v)
    g = KalmanFilter(T, Q, 1.0, use_input=True, use_speed=True)
    return f, g


def test_stale_step_adds_v_g_gt_and_a_fresh_one_nothing():
    f, g = _pair(2.5)
    for k in (f, g):
        k.step(15.0, 0.2, zu=-0.1)
    P0 = f.covariance()
    assert np.array_equal(P0, g.covariance())
    for k in (f, g):
        k.step(None, 0.2, zu=None)  # no echo, and the radio aid stale
    assert np.allclose(f.covariance(), PHI @ P0 @ PHI.T + Q + 2.5 * np.outer(G, G), rtol=1e-12, atol=1e-15)
    assert np.allclose(g.covariance(), PHI @ P0 @ PHI.T + Q, rtol=1e-12, atol=1e-15)
    f2, g2 = _pair(2.5)
    for k in (f2, g2):
        k.step(15.0, 0.2, zu=-0.1)
        k.step(14.9, 0.2, zu=-0.1)  # the radio fresh: the same filter as without the key
    assert np.array_equal(f2.covariance(), g2.covariance()) and f2.x == g2.x


def test_range_only_filters_ignore_it():
    f = KalmanFilter(T, Q, 1.0, stale_input_var=2.5)
    g = KalmanFilter(T, Q, 1.0)
    for k in (f, g):
        k.step(15.0)
        k.step(None)
    assert np.array_equal(f.covariance(), g.covariance())


@pytest.mark.parametrize("seed", [283, 394])
def test_the_boundary_points_breaches_keep_r_safe_with_it(seed):
    scn = load_scenario("benchmarks/scenarios/paper_worst_point.toml")  # paper's stale_input_var = 4
    assert scn.filter.stale_input_var == load_scenario("paper").filter.stale_input_var == 4.0
    without = run_closed_loop(scn.with_overrides(**{"filter.stale_input_var": 0.0}), seed,
                              duration=40.0).data["r_true"].min()
    with_it = run_closed_loop(scn, seed, duration=40.0).data["r_true"].min()
    assert without < scn.guard.r_safe < with_it
