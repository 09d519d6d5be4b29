"""The probabilistic trigger: its closed forms against SciPy / brute force, and the guard around it."""

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.stats import norm

from wingguard.config import GuardConfig, load_scenario
from wingguard.guard import Guard
from wingguard.guard.logic import breach_probability, stopping_minimum
from wingguard.types import Mode

CFG = GuardConfig(r_safe=10.0, r_warn=12.0, min_dwell=1.0, release_rate=0.1, release_margin=0.5,
                  range_timeout=3.0, radio_timeout=1.5, var_bound=4.0, trigger="probabilistic",
                  p_alert=1e-3, stop_share=6.0 / 7.0, stop_latency=0.3, age_q=0.5, track_settle=1.0)
SMALL = (0.01, 0.0, 0.0, 0.0025, 0.0, 0.01)  # P00 P01 P02 P11 P12 P22: sigma_r 0.1 m, u 0.05 m/s, a 0.1 m/s^2


def brute_minimum(r, u, a, v_own, decel, latency, dt=1e-5):
    """Integrate both speeds on a fine grid: an independent check of the piecewise closed form."""
    t = np.arange(0.0, latency + v_own / decel + 1.0, dt)
    v_l = np.maximum(v_own + u + a * t, 0.0) if v_own + u > 0 else np.maximum(a * t, 0.0) * (a > 0)
    v_w = np.where(t < latency, v_own, np.maximum(v_own - decel * (t - latency), 0.0))
    rr = r + np.concatenate(([0.0], np.cumsum(0.5 * ((v_l - v_w)[1:] + (v_l - v_w)[:-1]) * dt)))
    k = int(np.argmin(rr))
    return float(rr[k]), float(t[k])


@pytest.mark.parametrize("r_min,sigma", [(10.0, 0.5), (11.0, 0.5), (12.0, 0.7), (9.5, 0.2), (13.1, 1.0)])
def test_breach_probability_is_the_normal_tail(r_min, sigma):
    assert breach_probability(r_min, sigma, 10.0) == pytest.approx(norm.cdf(10.0, loc=r_min, scale=sigma), rel=1e-12,
                                                                   abs=1e-300)


def test_breach_probability_hand_values():
    assert breach_probability(10.0, 0.3, 10.0) == pytest.approx(0.5)  # at r_safe: even odds
    assert breach_probability(11.0, 0.5, 10.0) == pytest.approx(0.0227501, rel=1e-5)  # 2 sigma: 2.275%
    assert breach_probability(10.5, 0.0, 10.0) == 0.0 and breach_probability(9.5, 0.0, 10.0) == 1.0


def test_stopping_minimum_leader_stopped_by_hand():
    # leader standing (u = -v), wingman 2 m/s: 0.3 s at 2 m/s then 2^2 / (2 * 3) m of braking
    r_min, t_min, te = stopping_minimum(15.0, -2.0, 0.0, 2.0, 3.0, 0.3)
    assert r_min == pytest.approx(15.0 - 0.6 - 4.0 / 6.0, abs=1e-12)
    assert t_min == pytest.approx(0.3 + 2.0 / 3.0, abs=1e-12) and te == pytest.approx(t_min)


def test_stopping_minimum_leader_braking_by_hand():
    # both at 2 m/s, leader brakes at 2 m/s^2 (stops at 1 s); rate = t - 0.9 on the braking piece
    r_min, t_min, te = stopping_minimum(13.0, 0.0, -2.0, 2.0, 3.0, 0.3)
    assert t_min == pytest.approx(0.9, abs=1e-12) and r_min == pytest.approx(13.0 - 0.27, abs=1e-12)
    assert te == pytest.approx(0.9)


@pytest.mark.parametrize("r,u,a,v", [(14.0, -0.5, -1.5, 2.0), (13.0, 0.0, -4.0, 2.0), (12.0, -1.0, 0.5, 2.5),
                                     (15.0, 0.3, -2.5, 1.0), (12.0, 0.5, 0.0, 2.0), (11.0, -2.0, -2.0, 3.0)])
def test_stopping_minimum_against_brute_force(r, u, a, v):
    r_min, t_min, _ = stopping_minimum(r, u, a, v, 3.0, 0.3)
    rb, tb = brute_minimum(r, u, a, v, 3.0, 0.3)
    assert r_min == pytest.approx(rb, abs=1e-4)
    if r_min < r - 1e-6:
        assert t_min == pytest.approx(tb, abs=1e-3)


@pytest.mark.parametrize("r,u,a,v", [(14.0, -0.5, -1.5, 2.0), (13.0, 0.0, -4.0, 2.0), (12.0, -1.0, 0.5, 2.5)])
def test_sensitivities_are_t_and_half_t_squared(r, u, a, v):
    """dr_min/du = t_lead, dr_min/da = t_lead^2 / 2 (what carries the covariance), by finite differences."""
    _, _, te = stopping_minimum(r, u, a, v, 3.0, 0.3)
    h = 1e-6
    du = (stopping_minimum(r, u + h, a, v, 3.0, 0.3)[0] - stopping_minimum(r, u - h, a, v, 3.0, 0.3)[0]) / (2 * h)
    da = (stopping_minimum(r, u, a + h, v, 3.0, 0.3)[0] - stopping_minimum(r, u, a - h, v, 3.0, 0.3)[0]) / (2 * h)
    assert du == pytest.approx(te, abs=1e-5) and da == pytest.approx(0.5 * te * te, abs=1e-5)


def _armed(cfg=CFG):
    g = Guard(cfg, evade_decel=3.5)
    g.update(0.0, 20.0, 0.0, 0.0, 0.01, 0.0, 0.0, SMALL, 2.0)  # first estimate; armed track_settle later
    return g


def test_decision_is_p_against_p_alert_with_scipy():
    """Alert iff the normal tail of the predicted minimum (sigma from J P J^T, numpy) reaches p_alert."""
    r, u, a, v = 11.5, -1.0, -0.5, 2.0
    P = np.array([[0.05, 0.01, 0.002], [0.01, 0.02, 0.004], [0.002, 0.004, 0.3]])
    cov = (P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2])
    r_min, _, te = stopping_minimum(r, u, a, v, 3.0, 0.3)
    J = np.array([1.0, te, 0.5 * te * te])
    p = norm.cdf(10.0, loc=r_min, scale=math.sqrt(J @ P @ J))
    assert 1e-9 < p < 0.4
    for p_alert, fires in ((p * 1.01, False), (p * 0.99, True)):
        g = _armed(CFG.model_copy(update={"p_alert": p_alert}))
        ev = g.update(2.0, r, u, a, P[0, 0], 0.0, 0.0, cov, v)
        assert (g.mode == Mode.EVADE) == fires
        if fires:
            assert ev.reason.startswith("P(r < r_safe)") and f"{p:.1e}" in ev.reason


def test_radio_age_inflates_the_probability():
    # a state the rule lets pass with fresh radio (7 sigma) alerts once the aid is 1 s old (2 sigma)
    r, u, a, v = 11.27, -1.0, 0.0, 2.0
    g = _armed()
    assert g.update(2.0, r, u, a, 0.01, 0.0, 0.05, SMALL, v) is None
    g = _armed()
    assert g.update(2.0, r, u, a, 0.01, 0.0, 1.0, SMALL, v) is not None and g.mode == Mode.EVADE


def test_scripted_closing_fires_in_time_and_steady_formation_does_not():
    """Leader stops at 2 m/s^2 ahead of a wingman holding 2 m/s: the rule must fire while braking at the
    evasion's 3.5 m/s^2 (after one period and the wheel lag) still keeps r_safe; steady formation never fires."""
    g = _armed()
    T, r, vl, vw = 0.1, 15.0, 2.0, 2.0
    fired = None
    for k in range(20, 200):
        t = k * T
        al = -2.0 if vl > 0 else 0.0
        if g.update(t, r, vl - vw, al, 0.01, 0.0, 0.05, SMALL, vw) is not None:
            fired = (t, r, vl)
            break
        r += (vl - vw) * T
        vl = max(vl + al * T, 0.0)
    assert fired is not None, "the rule never fired on a closing to a standing leader"
    _, r0, vl0 = fired
    # true outcome of braking at 3.5 m/s^2 after 0.25 s, by brute force: above r_safe, and not absurdly early
    rb, _ = brute_minimum(r0, vl0 - 2.0, -2.0 if vl0 > 0 else 0.0, 2.0, 3.5, 0.25)
    assert 10.0 < rb < 11.0
    g = _armed()
    for k in range(20, 600):  # 15 m, noise-free steady formation: nothing to evade
        assert g.update(k * 0.1, 15.0 + 0.3 * math.sin(k), 0.02 * math.cos(k), 0.0, 0.01, 0.0, 0.05, SMALL, 2.0) is None


def test_dwell_and_hysteresis_still_hold():
    g = _armed()
    assert g.update(2.0, 11.0, -1.5, -1.0, 0.01, 0.0, 0.0, SMALL, 2.0) is not None and g.mode == Mode.EVADE
    # the threat is gone at once, but the dwell holds EVADE for 1 s
    assert g.update(2.5, 14.0, +0.5, 0.0, 0.01, 0.0, 0.0, SMALL, 0.0) is None and g.mode == Mode.EVADE
    # after the dwell: inside the hysteresis band (<= r_warn + margin) stays, opening above it releases
    assert g.update(3.0, 12.4, +0.5, 0.0, 0.01, 0.0, 0.0, SMALL, 0.0) is None and g.mode == Mode.EVADE
    assert g.update(3.1, 12.6, +0.05, 0.0, 0.01, 0.0, 0.0, SMALL, 0.0) is None and g.mode == Mode.EVADE
    ev = g.update(3.2, 12.6, +0.5, 0.0, 0.01, 0.0, 0.0, SMALL, 0.0)
    assert ev is not None and g.mode == Mode.FORMATION and "r_hat > 12.5 m" in ev.reason


def test_track_settles_before_the_rule_arms():
    big = (2.0, 0.0, 0.0, 0.01, 0.0, 4.0)  # the filter's start-up prior: var_a 4 (m/s^2)^2
    g = Guard(CFG, evade_decel=3.5)
    assert g.update(0.2, 14.0, 0.0, 0.0, 2.0, 0.0, 0.1, big, 2.0) is None  # first estimate: not armed
    assert g.update(1.1, 14.0, 0.0, 0.0, 2.0, 0.0, 0.1, big, 2.0) is None
    ev = g.update(1.2, 14.0, 0.0, 0.0, 2.0, 0.0, 0.1, big, 2.0)  # 1 s after it: armed, and the prior alarms
    assert ev is not None and ev.reason.startswith("P(r < r_safe)")
    g = Guard(CFG, evade_decel=3.5)  # while settling, one echo below r_warn (a spurious one?) does not alert,
    assert g.update(0.2, 11.9, -1.0, 0.0, 2.0, 0.0, 0.1, big, 2.0) is None
    ev = g.update(0.3, 9.9, -1.0, 0.0, 2.0, 0.0, 0.1, big, 2.0)  # but a range inside r_safe does
    assert ev is not None and ev.reason.startswith("r_hat <= r_safe 10 m (track settling)")


def test_track_settles_on_echoes_not_on_the_clock():
    """A track whose echoes stop after its first one (masked by cross-talk, or lost) still rests on that echo
    and the start-up prior: the rule arms only after track_settle (1 s) of cycles that took an echo."""
    big = (2.0, 0.0, 0.0, 0.01, 0.0, 4.0)  # the prior alarms once armed (test above)
    g = Guard(CFG, evade_decel=3.5)
    assert g.update(0.2, 14.0, 0.0, 0.0, 2.0, 0.0, 0.1, big, 2.0) is None  # first estimate, on an echo
    for k in range(3, 23):  # 2 s of cycles without an echo: range_age grows from 0.1 s
        t = round(0.1 * k, 1)
        assert g.update(t, 14.0, 0.0, 0.0, 2.0, round(t - 0.2, 1), 0.1, big, 2.0) is None, t
    for k in range(23, 32):  # echoes again: 9 cycles with one are 0.9 s of settling, not yet 1 s
        assert g.update(round(0.1 * k, 1), 14.0, 0.0, 0.0, 2.0, 0.0, 0.1, big, 2.0) is None, k
    ev = g.update(3.2, 14.0, 0.0, 0.0, 2.0, 0.0, 0.1, big, 2.0)  # the 10th: armed, and the prior alarms
    assert ev is not None and ev.reason.startswith("P(r < r_safe)")


def test_without_covariance_or_rate_it_is_the_threshold_rule():
    g = Guard(CFG)  # no braking authority given: the threshold rule, even with a covariance
    g.update(0.0, 20.0, 0.0, 0.0, 0.01, 0.0, 0.0, SMALL, 2.0)
    assert g.update(2.0, 12.5, -2.0, -2.0, 0.01, 0.0, 0.0, SMALL, 2.0) is None
    g = _armed()
    assert g.update(2.0, 12.5, -2.0, -2.0, 0.01, 0.0, 0.0) is None  # no cov / own speed: r_warn rule
    assert g.update(2.1, 12.0, -2.0, -2.0, 0.01, 0.0, 0.0).reason.startswith("r_hat <= r_warn")
    g = _armed()
    assert g.update(2.0, 12.5, math.nan, math.nan, 0.01, 0.0, 0.0, SMALL, 2.0) is None  # raw row


def test_failsafes_still_apply():
    g = _armed()
    ev = g.update(2.0, 15.0, 0.0, 0.0, 0.01, 0.0, 2.0, SMALL, 2.0)
    assert g.mode == Mode.FAILSAFE and "no radio" in ev.reason


@pytest.mark.parametrize("bad", [0.0, 0.5, 0.9])
def test_p_alert_out_of_range_is_refused(bad):
    with pytest.raises(ValidationError, match="p_alert"):
        GuardConfig(trigger="probabilistic", p_alert=bad)


def test_campaign_reports_the_rules_side_by_side(tmp_path):
    """A sweep over the trigger gives the alerting table (per rule) and the SOC plot in report.md."""
    from wingguard.cli import main

    out = tmp_path / "c"
    assert main(["campaign", "--runs", "2", "--workers", "1", "--out", str(out),
                 "--sweep", "guard.trigger=threshold,probabilistic"]) == 0
    text = (out / "report.md").read_text()
    assert "## Alerting" in text and "![soc.png](soc.png)" in text and (out / "soc.png").stat().st_size > 0
    rows = [ln for ln in text.splitlines() if ln.startswith("| paper | ")]
    assert [ln.split(" | ")[1] for ln in rows] == ["threshold", "probabilistic"]
    summary = json.loads((out / "summary.json").read_text())
    for pt in summary["points"]:
        st = pt["filters"][load_scenario("paper").filter.name]  # the scenario's in-loop filter
        assert st["runs_with_nuisance"] <= st["runs_guarded"] == 2
        assert st["timely_alerts"] + st["missed_alerts"] + st["late_alerts"] == st["dangerous_twins"]
        assert st["correct_alerts"] <= st["timely_alerts"]


def test_model_error_adds_in_quadrature():
    """With a zero covariance the tail is that of sigma_model alone: alert iff norm.cdf(r_safe; r_min, s) >= p."""
    r, u, a, v = 11.8, -1.0, 0.0, 2.0
    r_min, _, _ = stopping_minimum(r, u, a, v, 3.0, 0.3)
    p = norm.cdf(10.0, loc=r_min, scale=0.4)
    zero = (0.0,) * 6
    for p_alert, fires in ((p * 1.02, False), (p * 0.98, True)):
        g = _armed(CFG.model_copy(update={"p_alert": p_alert, "sigma_model": 0.4}))
        assert (g.update(2.0, r, u, a, 0.0, 0.0, 0.0, zero, v) is not None) == fires
