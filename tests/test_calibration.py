"""Issue 12 item 4: the leader-lag input, the bearing share of the speed variance, the input-noise floor of Q."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wingguard import load_scenario
from wingguard.estimation.kf import KalmanFilter
from wingguard.estimation.models import q_white_jerk
from wingguard.firmware.aids import LeaderLag, lag_decay, radio_aids, speed_variance
from wingguard.types import LeaderState


@pytest.mark.parametrize("dt", [0.0, 0.01, 0.05, 0.1, 0.15, 0.3, 0.5, 0.59])
def test_lag_decay_against_exp(dt):
    tau = 0.15
    assert lag_decay(dt, tau) == pytest.approx(math.exp(-dt / tau), abs=2.2e-3)
    if dt <= tau:
        assert lag_decay(dt, tau) == pytest.approx(math.exp(-dt / tau), rel=1e-4)


def test_lag_decay_cut_off_and_negative():
    assert lag_decay(0.6, 0.15) == 0.0  # 4 tau: the approximant would turn back up
    assert lag_decay(100.0, 0.15) == 0.0
    assert lag_decay(-0.02, 0.15) == 1.0


def test_leader_lag_matches_the_first_order_lag_by_hand():
    """A command stepping 0 -> -2 m/s^2 at t = 0, held: a(t) = -2 (1 - e^{-t/tau}),
    v(t) - v(0) = -2 (t - tau (1 - e^{-t/tau})) (closed form of v' = a, a' = (a_c - a)/tau)."""
    tau = 0.15
    lag = LeaderLag(tau)
    lag.observe(0.0, -2.0)
    for k in range(1, 5):  # messages every 0.1 s, same command
        t = 0.1 * k
        lag.observe(t, -2.0)
        a_exact = -2.0 * (1.0 - math.exp(-t / tau))
        assert lag.a == pytest.approx(a_exact, abs=2e-3)
    # between messages: 0.04 s after the stamp at 0.4 s
    a_now, dv, w = lag.at(0.04)
    assert w == 0.0  # no turn tracking asked for
    t0, t1 = 0.4, 0.44
    assert a_now == pytest.approx(-2.0 * (1.0 - math.exp(-t1 / tau)), abs=2e-3)
    v = lambda t: -2.0 * (t - tau * (1.0 - math.exp(-t / tau)))
    assert dv == pytest.approx(v(t1) - v(t0), abs=2e-4)


def test_radio_aids_lead_replaces_the_command():
    msg = LeaderState(t=0.0, x=15.0, y=0.0, heading=0.0, speed=2.0, accel_cmd=-2.0, maneuver=1, seq=0)
    c0, zu0 = radio_aids(msg, 0.1, 0.0, 0.0, 0.0, 2.0, 0.0, 15.0, 0.5)
    assert c0 == pytest.approx(-2.0) and zu0 == pytest.approx(2.0 - 0.2 - 2.0)
    c1, zu1, vt = radio_aids(msg, 0.1, 0.0, 0.0, 0.0, 2.0, 0.0, 15.0, 0.5, (-0.5, -0.03, 0.0), True)
    assert c1 == pytest.approx(-0.5) and zu1 == pytest.approx(-0.03) and vt == pytest.approx(0.0, abs=1e-12)


def test_speed_variance_by_hand():
    # 0.5 m fixes on both: pos_var 0.5 m^2; 1.2 m/s across the line of sight at 15 m
    assert speed_variance(0.0013, 0.5, 1.2, 15.0) == pytest.approx(0.0013 + 0.5 * 1.44 / 225.0)
    assert speed_variance(0.0013, 0.5, math.nan, 15.0) == 0.0013
    assert speed_variance(0.0013, 0.5, 1.2, 0.5) == 0.0013


def test_input_var_adds_g_gt_to_the_prediction():
    """P- = Phi P Phi' + s Q + input_var G G', written out with numpy."""
    T, var, s = 0.1, 0.02, 0.3
    Q = q_white_jerk(0.5, T)
    walk = 3e-5
    kf = KalmanFilter(T, Q, 1.0, use_input=True, use_speed=True, input_var=var, range_walk=walk)
    kf.step(15.0, 0.1, -0.2)
    kf.q_scale = s
    P0 = kf.covariance()
    kf.predict(0.1)
    Phi = np.array([[1, T, T * T / 2], [0, 1, T], [0, 0, 1]])
    G = np.array([[T * T / 2], [T], [0.0]])
    want = Phi @ P0 @ Phi.T + s * Q + var * (G @ G.T) + np.diag([walk, 0.0, 0.0])
    np.testing.assert_allclose(kf.covariance(), want, rtol=1e-12, atol=1e-15)
    # and none without the input
    kf2 = KalmanFilter(T, Q, 1.0, input_var=var)
    assert kf2.Q_input == (0.0,) * 6


def test_defaults_keep_the_stream():
    """The new keys at their defaults generate the stream they did (no lag, fixed speed variance)."""
    from wingguard.sim.streams import generate_stream

    scn = load_scenario("paper").with_overrides(duration=5.0)
    a = generate_stream(scn, 3)
    b = generate_stream(scn.with_overrides(**{"filter.leader_accel": "command", "filter.speed_var_model": "fixed"}), 3)
    assert a.zu_var is None
    np.testing.assert_array_equal(a.c, b.c)
    lagged = generate_stream(scn.with_overrides(**{"filter.leader_accel": "lagged",
                                                   "filter.speed_var_model": "bearing"}), 3)
    assert lagged.zu_var is not None and np.all(lagged.zu_var[np.isfinite(lagged.zu)] >= scn.filter.speed_var)


def test_leader_lag_yaw_rate_from_headings():
    lag = LeaderLag(0.15, turn=True)
    lag.observe(0.0, 0.0, 3.1)
    lag.observe(0.1, 0.0, 3.1 + 0.04)  # 0.4 rad/s
    assert lag.at(0.05)[2] == pytest.approx(0.4)
    lag.observe(0.2, 0.0, 3.1 + 0.08 - 2.0 * math.pi)  # the same turn, heading reported across the +-pi wrap
    assert lag.at(0.0)[2] == pytest.approx(0.4)
    lag.observe(1.0, 0.0, 0.0)  # a gap longer than turn_gap: no rate
    assert lag.at(0.0)[2] == 0.0


def test_radio_aids_turn_terms_by_hand():
    """Leader 15 m ahead on +x, heading 0.3 rad, turning at 0.4 rad/s, 2 m/s; wingman on +x at 2 m/s."""
    msg = LeaderState(t=0.0, x=15.0, y=0.0, heading=0.3, speed=2.0, accel_cmd=0.0, maneuver=4, seq=0)
    age = 0.1
    c, zu, vt = radio_aids(msg, age, 0.0, 0.0, 0.0, 2.0, 0.0, 15.0, 0.5, (0.0, 0.0, 0.4), True)
    dx, dy = 15.0 + 2.0 * math.cos(0.3) * age, 2.0 * math.sin(0.3) * age
    beta = math.atan2(dy, dx)
    h = 0.3 + 0.4 * age
    vt_hand = 2.0 * math.sin(h - beta) - 2.0 * math.sin(-beta)
    assert zu == pytest.approx(2.0 * math.cos(h - beta) - 2.0 * math.cos(-beta))
    assert vt == pytest.approx(vt_hand)
    assert c == pytest.approx(vt_hand ** 2 / 15.0 - 2.0 * 0.4 * math.sin(h - beta))


@pytest.mark.parametrize("key,value", [("filter.input_var", 0.01), ("filter.range_walk", 3e-5),
                                       ("filter.leader_accel", "lagged")])
def test_the_8051_image_refuses_the_python_only_keys(key, value):
    # (leader_accel "zoh-turn", input_split and speed_var_model "bearing" are in the image since the C port of
    # docs/akf.md section 10.4: tests/test_mcu.py)
    from wingguard.errors import UsageError
    from wingguard.mcu.params import firmware_params

    scn = load_scenario("paper")
    firmware_params(scn, "akf-radio")  # the shipped defaults build
    with pytest.raises(UsageError, match=key):
        firmware_params(scn.with_overrides(**{key: value}), "akf-radio")


def test_split_input_reports_c_out_and_propagates_c():
    """step(c_out=...) changes only the reported a, not the recursion."""
    Q = q_white_jerk(0.5, 0.1)
    a = KalmanFilter(0.1, Q, 1.0, use_input=True, use_speed=True)
    b = KalmanFilter(0.1, Q, 1.0, use_input=True, use_speed=True)
    for k, (z, c, zu) in enumerate([(15.0, -0.5, -0.1), (14.9, -1.0, -0.2), (14.8, -1.2, -0.3)]):
        a.step(z, c, zu)
        b.step(z, c, zu, c_out=c - 0.3)
        assert b.x == a.x and b.P == a.P
        assert b.estimate[2] == pytest.approx(a.estimate[2] - 0.3)


def test_radio_aids_turn_against_the_plants_relative_truth():
    """A leader turning at a steady 0.4 rad/s: c and zu from exact inputs equal the plant's analytic
    r'' and r' (wingguard.sim.world.relative_truth, from both robots' kinematics)."""
    from wingguard.plant.robot import DiffDriveRobot
    from wingguard.sim.world import relative_truth

    cfg = load_scenario("paper").robot
    w, v = 0.4, 2.0
    L = DiffDriveRobot(cfg, x=15.0, y=2.0, theta=0.3, speed=v)
    half = 0.5 * w * cfg.wheel_base
    L.vl, L.vr = v - half, v + half
    L.command(v - half, v + half)  # steady: no tangential acceleration
    W = DiffDriveRobot(cfg, x=0.0, y=0.0, theta=0.05, speed=1.8)
    r, u, a, _ = relative_truth(L, W)
    msg = LeaderState(t=0.0, x=L.x, y=L.y, heading=L.theta, speed=v, accel_cmd=0.0, maneuver=4, seq=0)
    c, zu = radio_aids(msg, 0.0, W.theta, W.x, W.y, 1.8, 0.0, r, 0.5, (0.0, 0.0, w))
    assert zu == pytest.approx(u, abs=1e-12)
    assert c == pytest.approx(a, abs=1e-12)
    c_no_turn, _ = radio_aids(msg, 0.0, W.theta, W.x, W.y, 1.8, 0.0, r, 0.5)
    assert abs(c_no_turn - a) > 0.05  # without the turn, c misses the leader's normal acceleration


def test_leader_zoh_against_a_fine_integration_of_the_lag():
    """LeaderZOH against a 0.1 ms Euler integration of the leader's wheels: a speed target stepped by
    a_c T at each stamp, followed with the first-order lag tau. Checked: the acceleration just before
    the next stamp, 40 ms after a stamp, the speed change since the stamp, and the mean acceleration
    over the period after a stamp. (The plant integrates the same lag with 4 Euler sub-steps per
    period, which decays 6% faster per period than e^(-T/tau): its sawtooth bottoms at 0.62 a_c,
    not 0.70; LeaderZOH keeps the continuous lag.)"""
    from wingguard.firmware.aids import LeaderZOH

    T, tau, dt = 0.1, 0.15, 1e-4
    z = LeaderZOH(tau, T, turn=False)
    cmds = [0.0, 0.0, -2.0, -2.0, -2.0, -2.0, -2.0, -2.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]
    v = target = 2.0
    n, n40 = round(T / dt), round(0.04 / dt)
    for j, a_c in enumerate(cmds):
        target += a_c * T
        z.observe(j * T, a_c)
        v_start = v
        for i in range(n):
            if i == n40:
                a40, v40 = (target - v) / tau, v
            v += (target - v) / tau * dt
        a_end = (target - v) / tau  # just before the next stamp's step
        a_now, dv, _, a_mean = z.at(0.04)
        assert a_now == pytest.approx(a40, abs=2e-3)
        assert dv == pytest.approx(v40 - v_start, abs=2e-4)
        assert z.at(T)[0] == pytest.approx(a_end, abs=2e-3)
        assert z.at(0.0)[3] == pytest.approx((v - v_start) / T, abs=3e-3)  # the next step holds a_c: true here
