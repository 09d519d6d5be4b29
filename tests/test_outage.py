"""Outage survival and recovery (issue 12 item 1, docs/outage.md).

The guard's RECOVER transitions and the echo-timeout censoring, table by table; the recovery law's closing
cap against a hand calculation; formation_regained_s on hand-made series; and a short closed-loop version of
benchmarks/outage_recovery.py (paper, 10 s outage at 50 s, a few seeds) that fails when the wingman loses its
leader for good, breaches, or takes more than 15 s to regain the formation.
"""

import math

import numpy as np
import pytest

from wingguard import load_scenario, run, summarize
from wingguard.config import ControlConfig, GuardConfig, RobotConfig
from wingguard.control.autopilot import Autopilot
from wingguard.guard import Guard
from wingguard.guard.logic import CENSOR_PINGS
from wingguard.mcu.reference import event_code
from wingguard.sim.summary import formation_regained
from wingguard.types import LeaderState, Mode

CFG = GuardConfig(r_safe=10.0, r_warn=12.0, min_dwell=1.0, release_rate=0.1, release_margin=0.5,
                  range_timeout=3.0, radio_timeout=1.5, var_bound=4.0, horizon=1.0)
REACH = 16.8


def _guard(mode=Mode.FORMATION, entered=0.0, recover=True):
    g = Guard(CFG, reach=REACH, recover=recover)
    g.mode, g.entered = mode, entered
    return g


def _update(g, t=10.0, r=14.0, u=0.0, var_r=0.1, range_age=0.0, radio_age=0.1, radio_r=math.nan, timeouts=0):
    return g.update(t, r, u, 0.0, var_r, range_age, radio_age, None, math.nan, radio_r, timeouts)


@pytest.mark.parametrize(
    "start,kw,expect,reason",
    [
        # range lost, radio fresh with a radio range: close in on it
        (Mode.FORMATION, dict(range_age=3.5, radio_r=23.4), Mode.RECOVER, "recovering on radio range 23.4 m"),
        (Mode.FAILSAFE, dict(range_age=9.0, radio_r=23.4), Mode.RECOVER, "recovering on radio range 23.4 m"),
        (Mode.FORMATION, dict(var_r=5.0, radio_r=20.0), Mode.RECOVER, "(range variance"),
        # range lost and no radio range (stale radio): hold in FAILSAFE
        (Mode.FORMATION, dict(range_age=3.5, radio_age=2.0), Mode.FAILSAFE, "no range for 3.5 s"),
        (Mode.RECOVER, dict(range_age=9.0, radio_age=2.0), Mode.FAILSAFE, "no range for 9.0 s"),
        # still recovering: no event
        (Mode.RECOVER, dict(range_age=9.0, radio_r=20.0), Mode.RECOVER, None),
        # the echoes are back: formation
        (Mode.RECOVER, dict(r=16.2, radio_r=16.5), Mode.FORMATION, "echoes back: r_hat 16.2 m, radio range 16.5 m"),
        # the radio only is lost, the range is fresh: FAILSAFE as before (no RECOVER without a range loss)
        (Mode.FORMATION, dict(radio_age=2.0), Mode.FAILSAFE, "no radio for 2.0 s"),
        # while the track is lost, the radio range (carried over the horizon at u) decides, not r_hat
        (Mode.RECOVER, dict(range_age=9.0, r=5.0, radio_r=20.0), Mode.RECOVER, None),
        (Mode.RECOVER, dict(range_age=9.0, r=20.0, u=-1.5, radio_r=13.4), Mode.EVADE,
         "closing on radio range 13.40 m: 11.90 m in 1 s"),
        (Mode.RECOVER, dict(range_age=9.0, r=20.0, u=-1.0, radio_r=13.1), Mode.RECOVER, None),  # 12.1 m > 12
        (Mode.FORMATION, dict(range_age=3.5, r=9.0, radio_r=22.0), Mode.RECOVER, "recovering"),
        # censoring: outside FORMATION, CENSOR_PINGS timeouts in a row lift a drifted r_hat to the reach
        (Mode.FAILSAFE, dict(r=11.0, radio_age=5.0, timeouts=CENSOR_PINGS), Mode.FAILSAFE, None),
        (Mode.FAILSAFE, dict(r=11.0, radio_age=5.0, timeouts=CENSOR_PINGS - 1), Mode.EVADE, "r_hat <= r_warn"),
        (Mode.FORMATION, dict(r=11.0, timeouts=CENSOR_PINGS), Mode.EVADE, "r_hat <= r_warn"),  # fresh track
    ],
)
def test_recovery_transitions(start, kw, expect, reason):
    g = _guard(start)
    ev = _update(g, **kw)
    assert g.mode == expect
    if reason is None:
        assert ev is None
    else:
        assert ev is not None and reason in ev.reason and ev.old == start and ev.new == expect
        assert event_code(ev.reason) > 0  # every reason has the 8051's event code


def test_recover_off_holds_failsafe():
    g = _guard(recover=False)
    ev = _update(g, range_age=3.5, radio_r=23.4)
    assert g.mode == Mode.FAILSAFE and ev.reason.startswith("no range")


def test_evade_released_on_radio_range_when_track_lost():
    g = _guard(Mode.EVADE, entered=5.0)
    # r_hat drifted to 3 m with nothing measuring it; the radio range says 20 m and opening
    ev = _update(g, t=7.0, r=3.0, u=0.5, range_age=4.0, radio_r=20.0)
    assert g.mode == Mode.FORMATION and ev.reason.startswith("radio range 20.0 m > 12.5 m")
    g = _guard(Mode.EVADE, entered=5.0)
    assert _update(g, t=7.0, r=3.0, u=0.5, range_age=1.0, radio_r=20.0) is None  # fresh track: r_hat decides


def _leader(speed=2.0, accel=0.0):
    return LeaderState(0.0, 100.0, 0.0, 0.0, speed, accel, 0, 0)


def test_recover_law_caps_closing_by_hand():
    """v* = v_L + min(kp e + kd zu, recover_closing), e = r_radio - D."""
    cfg = ControlConfig(recover_closing=2.0, kp_sep=0.4, kd_sep=0.8, formation_max_accel=100.0,
                        formation_max_decel=0.3)
    robot = RobotConfig(max_wheel_speed=30.0)
    cases = [  # (r_radio, zu, v): by hand, v_L = 2 m/s, D = 15 m, from v_ref = 2 m/s
        (25.0, 0.0, 4.0),  # law 4.0, capped at 2.0
        (19.0, 0.0, 3.6),  # law 1.6
        (19.0, -1.5, 2.4),  # law 1.6 - 1.2
        (17.0, -1.0, 2.0),  # law 0.8 - 0.8 = 0
        (14.0, 0.0, 2.0 - 0.03),  # inside D: target 1.6, braking limited to 0.3 m/s^2 over 0.1 s
    ]
    for r_radio, zu, want in cases:
        ap = Autopilot(cfg, robot, 15.0, 0.1, v0=2.0)
        v, _ = ap.recover(r_radio, zu, _leader(), 0.0, 0.0, 0.0, 0.0)
        assert v == pytest.approx(want, abs=1e-12), (r_radio, zu)


def test_recover_brakes_with_the_leader():
    cfg = ControlConfig(formation_max_decel=0.3, evade_decel=3.5)
    ap = Autopilot(cfg, RobotConfig(), 15.0, 0.1, v0=3.0)
    v, _ = ap.recover(20.0, 0.0, _leader(speed=0.0, accel=-2.0), 0.0, 0.0, 0.0, 0.0)
    assert v == pytest.approx(3.0 - 2.0 * 0.1)  # the leader's 2 m/s^2, not the comfortable 0.3
    ap = Autopilot(cfg, RobotConfig(), 15.0, 0.1, v0=3.0)
    v, _ = ap.recover(20.0, 0.0, _leader(speed=0.0, accel=-9.0), 0.0, 0.0, 0.0, 0.0)
    assert v == pytest.approx(3.0 - 3.5 * 0.1)  # never beyond the evasion's authority


def test_stale_steering_extrapolates_over_the_aid_timeout_only():
    fresh = 0.5
    ap = Autopilot(ControlConfig(), RobotConfig(), 15.0, 0.1, v0=2.0, fresh=fresh)
    ld = LeaderState(0.0, 10.0, 10.0, 0.0, 2.0, 0.0, 0, 0)  # heading east at 2 m/s from (10, 10)
    # fresh, 0.3 s old: the line of sight to (10.6, 10)
    ap.bearing(ld, 0.3, 0.0, 0.0, 0.0)
    assert ap._bearing_now == pytest.approx(math.atan2(10.0, 10.6), abs=1e-12)
    # 20 s stale: extrapolated over 0.5 s only, to (11, 10), not to (50, 10) along the old heading
    ap.bearing(ld, 20.0, 0.0, 0.0, 0.0)
    assert ap._bearing_now == pytest.approx(math.atan2(10.0, 11.0), abs=1e-12)
    ap.bearing(ld, 20.0, 0.0, 0.0, 0.3)  # less the own heading
    assert ap._bearing_now == pytest.approx(math.atan2(10.0, 11.0) - 0.3, abs=1e-12)


def test_the_second_boundarys_run_keeps_the_leader_in_the_cone():
    """Run 11002993 over paper's envelope (docs/campaign.md): with the last fresh line of sight held, the stopped
    leader left the ranger's cone with the radio out and the wingman breached by 2 m; steering onto the leader's
    line, its echoes return and it keeps r_safe."""
    from wingguard.config import apply_search_point, load_scenario
    from wingguard.sim.runner import run_closed_loop

    point = {"leader.decel": 1.9599750046911963, "radio.loss_good": 0.25303410753203875,
             "radio.outage_start": 22.359141752624605, "radio.outage_length": 7.369903292298153}
    scn = apply_search_point(load_scenario("paper"), point)
    assert run_closed_loop(scn, 11002993, duration=40.0).data["r_true"].min() > scn.guard.r_safe


def _series(r, T=0.1, mode=None, man=None):
    r = np.asarray(r, float)
    t = np.arange(len(r)) * T
    return t, r, np.zeros(len(r), int) if mode is None else np.asarray(mode), man


def test_formation_regained_by_hand():
    T = 0.1
    # 10 s at 25 m, then within the band from t = 10.0 s on for good: regained 10.0 - 4.0 = 6.0 s after t_ret
    r = [25.0] * 100 + [16.5] * 100
    t, r_, m, _ = _series(r)
    assert formation_regained(t, r_, m, None, 15.0, 4.0, T) == pytest.approx(6.0)
    # in the band from 10 s, out again at 12 s (< 5 s hold), back for good from 13 s: 9.0
    r = [25.0] * 100 + [16.0] * 20 + [18.0] * 10 + [15.0] * 100
    t, r_, m, _ = _series(r)
    assert formation_regained(t, r_, m, None, 15.0, 4.0, T) == pytest.approx(9.0)
    # the same, but an evasion starts at 12 s (the guard answering the leader): regained at 10 s
    mode = np.zeros(len(r), int)
    mode[120:125] = int(Mode.EVADE)
    assert formation_regained(t, r_, mode, None, 15.0, 4.0, T) == pytest.approx(6.0)
    # or the leader starts a manoeuvre at 11.5 s
    man = np.zeros(len(r), int)
    man[115:] = 3
    assert formation_regained(t, r_, np.zeros(len(r), int), man, 15.0, 4.0, T) == pytest.approx(6.0)
    # never back within 2 m
    t, r_, m, _ = _series([25.0] * 200)
    assert formation_regained(t, r_, m, None, 15.0, 4.0, T) is None
    # already in the band at the return: 0
    t, r_, m, _ = _series([15.5] * 200)
    assert formation_regained(t, r_, m, None, 15.0, 4.0, T) == 0.0
    # the outage outlasts the run
    assert formation_regained(t, r_, m, None, 15.0, 30.0, T) is None


def test_summary_key_only_with_an_outage():
    scn = load_scenario("paper")
    s = summarize(run(scn, seed=0, duration=5.0))
    assert "formation_regained_s" not in s and s["recoveries"] == 0 and s["time_in_recover"] == 0.0


OUTAGE = [[50.0, 10.0]]


@pytest.mark.parametrize("seed", [0, 3])
def test_paper_outage_recovers(seed):
    """Short acceptance (benchmarks/outage_recovery.py has 200 seeds): paper with a 10 s outage at 50 s."""
    scn = load_scenario("paper").with_overrides(**{"radio.outages": OUTAGE})
    rec = run(scn, seed=seed, duration=80.0)
    s = summarize(rec)
    assert s["breaches"] == 0
    assert s["formation_regained_s"] is not None and s["formation_regained_s"] <= 15.0
    assert s["recoveries"] >= 1  # the ranger lost the leader in the S-curve; RECOVER brought it back
    lines = [e.line() for e in rec.events]
    assert any("recovering on radio range" in ln for ln in lines)
    assert any("RECOVER -> FORMATION  (echoes back" in ln for ln in lines)
    # without the recovery the same seed never regains (the behaviour issue 12 reported)
    off = summarize(run(scn.with_overrides(**{"control.recover_closing": 0.0}), seed=seed, duration=80.0))
    assert off["formation_regained_s"] is None


def test_a_range_only_lost_track_leaves_evade_on_the_radio_speed():
    """paper at R = 2 m^2, the range-only akf with its own acceleration (docs/akf.md 15), seed 23: two short echoes
    at the start, an evasion, the wingman falls back beyond reach and its track is lost. A range-only u-hat is a
    coast then; held as the closing rate it kept EVADE from releasing on the radio range (EVADE from 6.1 s to the
    end, the wingman stopped 15 m back). With the radio's relative speed for the guard the wingman closes in
    again and holds the formation."""
    scn = load_scenario("paper").with_overrides(**{"sensor.noise_var": 2.0, "filter.name": "akf",
                                                   "filter.range_own_input": True,
                                                   "filter.own_accel": "period-mean"})
    rec = run(scn, seed=23, duration=30.0)
    s = summarize(rec)
    lines = [e.line() for e in rec.events]
    assert any("RECOVER -> FORMATION  (echoes back" in ln for ln in lines)
    assert s["breaches"] == 0 and s["time_in_evade"] < 10.0  # 24.9 s of 30 with the coasted u-hat
    d = rec.data
    after = d["t"] >= 8.0  # past the recovery: the leader within the ranger's reach, mostly in formation
    assert d["r_true"][after].max() < REACH  # 42.8 m with the coasted u-hat
    assert np.mean(d["mode"][after] == int(Mode.FORMATION)) > 0.6  # 0.74; 0.0 with the coasted u-hat
