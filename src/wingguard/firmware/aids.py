"""What the wingman knows besides its range: radio-aided relative speed and acceleration.

The line of sight from wingman to leader has bearing beta, taken from the
leader's broadcast position (extrapolated over the message age) and the
wingman's own position fix; the wingman's heading theta_W comes from its
heading sensor. With the leader's broadcast speed v_L, heading theta_L and
commanded acceleration a_L, and the wingman's wheel odometry v_W and
predicted acceleration a_W:

.. math::

    u_{radio} &= v_L \\cos(\\theta_L - \\beta) - v_W \\cos(\\theta_W - \\beta) \\\\
    c &= a_L \\cos(\\theta_L - \\beta) - a_W \\cos(\\theta_W - \\beta) + v_\\perp^2 / \\hat r

with v_perp = v_L sin(theta_L - beta) - v_W sin(theta_W - beta) the
transverse relative speed (the centripetal part of d^2r/dt^2). Position
fixes are metre-level, but beta enters through cosines of small angles, so
its noise costs little, while assuming beta = theta_W (the sensor axis)
would bias u whenever the leader sits off the axis. With no fresh radio
data only the wingman's own term remains and no speed is measured.
"""

from __future__ import annotations

import math
from typing import Any

from ..types import LeaderState

__all__ = ["radio_aids", "radio_range", "refer_to_trigger", "own_motion", "own_mean_accel", "own_accel_noise_excess", "exp_lag", "lag_decay", "LeaderLag", "speed_variance"]


def radio_aids(leader: LeaderState | None, age: float, own_heading: float, own_x: float, own_y: float,
               own_speed: float, own_accel: float, r_hat: float, timeout: float,
               lead: tuple[float, float, float] | None = None, transverse: bool = False):
    """Known relative acceleration c (m/s^2) and measured relative speed (m/s or None).

    Parameters
    ----------
    leader : LeaderState or None
        Last leader message received.
    age : float
        Its age, s (now minus the leader's time stamp; may be slightly
        negative when the frame arrived during the echo wait).
    own_heading : float
        Wingman heading from its heading sensor, rad.
    own_x, own_y : float
        Wingman position fix, m.
    own_speed : float
        Wingman forward speed from wheel odometry, m/s.
    own_accel : float
        Wingman predicted forward acceleration (command through wheel lag), m/s^2.
    r_hat : float
        Current range estimate, m (for the geometric term).
    timeout : float
        Radio data older than this is not used, s.
    lead : (float, float, float) or None
        The leader's acceleration now (m/s^2), its speed change since the
        message's stamp (m/s) and its yaw rate (rad/s), from :class:`LeaderLag`
        (``filter.leader_accel = "lagged"``): its heading is then extrapolated
        over the age and c gets its normal acceleration's share
        -v_L omega_L sin(theta_L - beta). None takes its broadcast commanded
        acceleration for both (held over the age, which its wheels only follow
        with their lag) and no turn.
    transverse : bool
        Also return the transverse relative speed v_perp (m/s; NaN without
        fresh radio data), which scales the speed's error from the bearing
        (:func:`speed_variance`).

    Returns
    -------
    (c, zu) or, with ``transverse``, (c, zu, v_perp).
    """
    if leader is None or age > timeout:
        return (-own_accel, None, math.nan) if transverse else (-own_accel, None)
    h = leader.heading
    if lead is None:
        a_lead, vl, w = leader.accel_cmd, leader.speed + leader.accel_cmd * age, 0.0
    else:
        a_lead, vl, w = lead[0], leader.speed + lead[1], lead[2]
    if vl < 0.0 <= leader.speed:
        vl = 0.0
    dx = leader.x + leader.speed * math.cos(h) * age - own_x
    dy = leader.y + leader.speed * math.sin(h) * age - own_y
    beta = math.atan2(dy, dx) if dx * dx + dy * dy > 1.0 else own_heading
    if w != 0.0:
        h += w * age  # its heading now
    cl, sl = math.cos(h - beta), math.sin(h - beta)
    cw, sw = math.cos(own_heading - beta), math.sin(own_heading - beta)
    zu = vl * cl - own_speed * cw
    vt = vl * sl - own_speed * sw
    geo = vt * vt / r_hat if r_hat > 1.0 else 0.0
    c = a_lead * cl - own_accel * cw + geo - (vl * w * sl if w != 0.0 else 0.0)
    return (c, zu, vt) if transverse else (c, zu)


def speed_variance(base: float, pos_var: float, v_perp: float, r_hat: float) -> float:
    r"""Variance of the radio-aided relative speed, (m/s)^2: the speed sensors' plus the bearing's share.

    The bearing beta comes from two position fixes (leader and own, variances
    summing to ``pos_var`` m^2), so its error is about sqrt(pos_var)/r, and
    zu's derivative with respect to beta is the transverse relative speed
    v_perp:

    .. math:: R_u = base + pos\_var\,v_\perp^2 / \hat r^2

    On ``paper`` (training seeds 1000-1009, docs/akf.md section 10) a least-squares fit of
    (zu - u)^2 gave 0.0013 + 0.57 v_perp^2/r^2 against 0.5 from the two 0.5 m fixes: in turns
    and weaves zu's error grows to 0.1 m/s (|v_perp| > 1 m/s) from 0.036 on the straight,
    which a single speed_var cannot describe (the heavy tail, kurtosis 6.8; 3.7 once normalized).
    ``r_hat`` below 1 m or a NaN ``v_perp`` leave only ``base``.
    """
    if r_hat > 1.0 and v_perp == v_perp:
        return base + pos_var * v_perp * v_perp / (r_hat * r_hat)
    return base


def radio_range(leader: LeaderState, age: float, own_x: float, own_y: float) -> float:
    """Distance to the agent ahead from its broadcast position (extrapolated over ``age`` s) and the own fix, m."""
    h = leader.heading
    return math.hypot(leader.x + leader.speed * math.cos(h) * age - own_x,
                      leader.y + leader.speed * math.sin(h) * age - own_y)


def refer_to_trigger(z: float, tof: float, u: float) -> float:
    """Refer a range that reflected at t + tof/2 back to the trigger time t (u in m/s; NaN counts as 0)."""
    return z - (0.0 if u != u else u) * 0.5 * tof


def exp_lag(x: float) -> float:
    """e^x for the wheel lag's |x| <= ~0.7 (x = time / wheel_tau): the (2,2) Pade approximant.

    .. math:: e^x \approx \frac{12 + 6x + x^2}{12 - 6x + x^2}

    The 8051 image links no expf (and has ~1 KB of flash to spare); this is
    what it computes (wg_fw.c), in 6 float operations. Relative error
    x^5/720 e^x to leading order: 1.7e-4 at x = 0.65 (an echo at 16.8 m
    over tau = 0.15 s), 1.9e-4 at x = -0.67 (one period), below the lag
    model's own error (duty quantization, per-wheel clipping) and far below
    the encoder noise it is applied to. Only for |x| < ~1.
    """
    x2 = x * x + 12.0
    x6 = 6.0 * x
    return (x2 + x6) / (x2 - x6)


def own_motion(v_read: float, cmd: float, delay: float, tau: float, a_max: float) -> tuple[float, float]:
    r"""The wingman's own forward speed (m/s) and acceleration (m/s^2) at the trigger time t_k.

    The encoders are read ``delay`` s after the trigger (after the echo wait
    in the closed loop; 0 in the open-loop stream generator), and the mean
    wheel target ``cmd`` set at the previous read has acted since (the new
    targets act only from this read on). The mean wheel speed follows the
    first-order lag v' = (cmd - v)/tau, so referred back over the delay

    .. math::

        v(t_k) = cmd + (v_{read} - cmd) e^{\delta/\tau},\qquad
        a(t_k) = \mathrm{clip}((cmd - v(t_k))/\tau, \pm a_{max})

    which is the acceleration at the instant the filter estimates and that
    then acts over the period it propagates. The former ``own_accel`` took the
    encoder reading as if at t_k and applied the new targets, which only act
    after it. (Per-wheel clipping is applied to the mean: the formation
    commands stay far inside a_max tau = 0.6 m/s of a wheel's speed.)
    The C twin is wg_fw.c.
    """
    e = (v_read - cmd) * exp_lag(delay / tau)
    a = -e / tau
    return cmd + e, (a_max if a > a_max else (-a_max if a < -a_max else a))


def own_mean_accel(v_t: float, v_read: float, cmd: float, delay: float, T: float, tau: float,
                   a_max: float) -> float:
    r"""The wingman's mean forward acceleration (m/s^2) over the period [t_k, t_k + T] that follows a trigger.

    The mean wheel speed is ``v_t`` at the trigger (:func:`own_motion`) and ``v_read`` at the read
    ``delay`` s later, where the new mean target ``cmd`` starts to act; from there it follows the
    first-order lag for the rest of the period, so

    .. math::

        \bar a = \frac{(v_{read} - v_t) + (cmd - v_{read})(1 - e^{-(T - \delta)/\tau})}{T}

    clipped to +-a_max. This is the own share of the acceleration the filter's prediction holds over
    the period (``filter.own_accel = "period-mean"``); the wheel targets step once per period, so the
    acceleration at the trigger (the truth the benchmark logs, and :func:`own_motion`'s) is the
    bottom of a sawtooth whose mean this is. The targets are set after the filter step, so the
    firmware computes it then and the filter uses it at the next step's prediction.
    """
    a = ((v_read - v_t) + (cmd - v_read) * (1.0 - lag_decay(T - delay, tau))) / T
    return a_max if a > a_max else (-a_max if a < -a_max else a)


def own_accel_noise_excess(enc_var: float, delay: float, T: float, tau: float, period_mean: bool) -> float:
    r"""(m/s^2)^2: what reading the encoders ``delay`` s after the trigger adds to the variance of the own term of c.

    The own acceleration is linear in the mean encoder reading v_read (variance ``enc_var``: the two wheels'
    noise variance / 2), with the gain g(delay): E / tau at the trigger (:func:`own_motion`, E = e^{delay/tau},
    the reading referred back over the echo wait) and (L - E) / T for the period's mean
    (:func:`own_mean_accel`, ``period_mean``; L = e^{-(T - delay)/tau}). The open-loop streams read the
    encoders at the trigger (delay 0), and the calibration chosen on them holds that level already, so the
    excess is

    .. math:: \Delta v = enc\_var\,(g(\delta)^2 - g(0)^2)

    (``filter.own_input_noise``; docs/akf.md section 14). On ``paper`` at 15 m (delay ~0.088 s,
    tau = 0.15 s, T = 0.1 s, encoder noise 0.02 m/s): 0.0104 for the period mean, 0.019 at the trigger.
    The clip at +-a_max (which stops the noise) and the cosine of the own heading off the line of
    sight (<= 1) are left out.
    """
    E = exp_lag(delay / tau)
    if period_mean:
        g, g0 = (lag_decay(T - delay, tau) - E) / T, (lag_decay(T, tau) - 1.0) / T
    else:
        g, g0 = E / tau, 1.0 / tau
    return enc_var * (g * g - g0 * g0)


def lag_decay(dt: float, tau: float) -> float:
    """e^(-dt/tau) for 0 <= dt, as the firmware computes it: the Pade approximant of e^(-dt/(2 tau)), squared.

    Within 2.1e-3 of e^(-dt/tau) on [0, 4 tau) (relative error below 9e-5 up to dt = tau); 0 from
    dt >= 4 tau on (the true value is below 0.019 there, and the approximant would turn back up
    towards 1). Negative dt counts as 0.
    """
    if dt <= 0.0:
        return 1.0
    if dt >= 4.0 * tau:
        return 0.0
    e = exp_lag(-0.5 * dt / tau)
    return e * e


class LeaderLag:
    r"""The leader's actual acceleration from its broadcast commanded one, through the wheel lag.

    The leader's wheels follow its speed reference with the first-order lag
    tau (the robots are identical: the wingman's own ``robot.wheel_tau``), so
    with the commanded acceleration a_c held from a message's stamp t_m on,
    its acceleration relaxes towards a_c:

    .. math::

        a(t) = a_c + (a(t_m) - a_c) e^{-(t - t_m)/\tau},\qquad
        v(t) - v(t_m) = a_c (t - t_m) + (a(t_m) - a_c)\,\tau\,(1 - e^{-(t - t_m)/\tau})

    :meth:`observe` carries a(t_m) from one message stamp to the next under
    the command in effect between them; :meth:`at` evaluates both lines at
    the cycle's time. The broadcast command itself steps (brake: 0 to -2
    m/s^2 within a period) while the leader's acceleration lags it by tau, a
    0.22 m/s^2 rms error of the known input c on ``paper`` (docs/akf.md
    section 12). A lost frame leaves the last command in effect.

    With ``turn``, the yaw rate is the change of the broadcast heading
    between consecutive stamps (at most ``turn_gap`` s apart; else 0).
    """

    __slots__ = ("tau", "turn", "turn_gap", "t", "a", "cmd", "heading", "w")

    def __init__(self, tau: float, turn: bool = False, turn_gap: float = 0.5) -> None:
        self.tau = float(tau)
        self.turn, self.turn_gap = bool(turn), float(turn_gap)
        self.reset()

    def reset(self) -> None:
        self.t: Any = None  # s, stamp of the newest message
        self.a = 0.0  # m/s^2, the leader's acceleration at that stamp
        self.cmd = 0.0  # m/s^2, the commanded acceleration in effect from that stamp
        self.heading = 0.0  # rad, its broadcast heading
        self.w = 0.0  # rad/s, its yaw rate (turn only)

    def observe(self, t_msg: float, accel_cmd: float, heading: float = 0.0) -> None:
        """A new (newer) leader message stamped ``t_msg`` s with commanded acceleration ``accel_cmd``."""
        if self.t is not None:
            dt = t_msg - self.t
            self.a = self.cmd + (self.a - self.cmd) * lag_decay(dt, self.tau)
            if self.turn:
                dh = (heading - self.heading + math.pi) % (2.0 * math.pi) - math.pi
                self.w = dh / dt if 0.0 < dt <= self.turn_gap else 0.0
        self.t, self.cmd, self.heading = t_msg, accel_cmd, heading

    def at(self, age: float) -> tuple[float, float, float]:
        """The leader's acceleration (m/s^2) ``age`` s after the newest stamp, its speed change since (m/s)
        and its yaw rate (rad/s; 0 without ``turn``)."""
        d = lag_decay(age, self.tau)
        e = self.a - self.cmd
        return self.cmd + e * d, self.cmd * age + e * self.tau * (1.0 - d), self.w


class LeaderZOH:
    r"""The leader's acceleration from its broadcast command, with its speed reference as it is flown.

    The leader's autopilot (like the wingman's executive) runs once per
    period T at its broadcast stamps: each cycle it raises its wheel speed
    target by a_c T (a_c the commanded acceleration it broadcasts) and holds
    it until the next, and its wheels follow with the first-order lag tau.
    So the target-minus-speed gap e jumps by a_c T at each of its cycles and
    decays with tau in between; the acceleration e / tau is a sawtooth
    between about 0.70 a_c (just before a step) and 1.37 a_c (just after)
    around its period mean a_c (paper: T = 0.1 s, tau = 0.15 s), where
    :class:`LeaderLag` has the smooth a_c (1 - e^{-t/tau}).

    :meth:`observe` carries e from one stamp to the next (a lost frame's
    step is taken with the last command); :meth:`at` evaluates it at the
    cycle's time, a step exactly at that time not yet taken (the plant logs
    its truth before the leader's cycle acts), and also returns the mean
    acceleration over the period that follows, the one step in it taken with
    the last command. With ``turn``, the yaw rate as in :class:`LeaderLag`.

    With ``pre_step`` (``filter.zoh_pre_step``), a message stamped at the
    cycle's time (``age`` within 1 us of 0 or below: in the closed loop the
    leader's frame of its cycle at the trigger arrives during the echo wait)
    gives the acceleration *before* that stamp's own step, the leader's at the
    trigger (whose truth is logged before the leader's cycle acts); without
    it the stamp's step counts as taken, and the acceleration "now" is the top
    of the sawtooth, ~1.37 a_c where the truth is ~0.70 a_c (docs/akf.md
    section 14). The speed change and the period's mean are the same either way.
    """

    __slots__ = ("tau", "T", "turn", "turn_gap", "pre_step", "t", "e", "cmd", "heading", "w")
    MAX_STEPS = 8  # steps carried over a gap; e has settled to its ramp value by then
    FRESH = 1e-6  # s: a message this close to the cycle's time (or after it) is stamped at it

    def __init__(self, tau: float, T: float, turn: bool = True, turn_gap: float = 0.5,
                 pre_step: bool = False) -> None:
        self.tau, self.T = float(tau), float(T)
        self.turn, self.turn_gap = bool(turn), float(turn_gap)
        self.pre_step = bool(pre_step)
        self.reset()

    def reset(self) -> None:
        self.t: Any = None  # s, stamp of the newest message
        self.e = 0.0  # m/s, target minus speed just after the leader's step at that stamp
        self.cmd = 0.0  # m/s^2, its commanded acceleration from that stamp on
        self.heading = 0.0  # rad
        self.w = 0.0  # rad/s

    def _carry(self, e: float, span: float, cmd: float) -> tuple[float, int]:
        """e after ``span`` s from a step, with the steps strictly inside (0, span) taken at ``cmd``."""
        T, tau = self.T, self.tau
        n = 0
        while (n + 1) * T < span - 1e-6 and n < self.MAX_STEPS:
            e = e * lag_decay(T, tau) + cmd * T
            n += 1
        return e * lag_decay(span - n * T, tau), n

    def observe(self, t_msg: float, accel_cmd: float, heading: float = 0.0) -> None:
        """A new (newer) leader message stamped ``t_msg`` s with commanded acceleration ``accel_cmd``."""
        if self.t is None:
            self.e = accel_cmd * self.T
        else:
            dt = t_msg - self.t
            e, _ = self._carry(self.e, dt, self.cmd)
            self.e = e + accel_cmd * self.T  # this stamp's own step
            if self.turn:
                dh = (heading - self.heading + math.pi) % (2.0 * math.pi) - math.pi
                self.w = dh / dt if 0.0 < dt <= self.turn_gap else 0.0
        self.t, self.cmd, self.heading = t_msg, accel_cmd, heading

    def at(self, age: float) -> tuple[float, float, float, float]:
        """At ``age`` s after the newest stamp: the leader's acceleration (m/s^2), its speed change since the
        stamp (m/s), its yaw rate (rad/s) and its mean acceleration over the next period T (m/s^2)."""
        T, tau, cmd = self.T, self.tau, self.cmd
        age = age if age > 0.0 else 0.0
        e_now, n = self._carry(self.e, age, cmd)
        dv = n * cmd * T - (e_now - self.e)  # v = target - e
        # the next period [age, age + T]: one step, at (n + 1) T after the stamp (or right now)
        to_step = (n + 1) * T - age
        to_step = to_step if to_step > 0.0 else 0.0
        e_end = (e_now * lag_decay(to_step, tau) + cmd * T) * lag_decay(T - to_step, tau)
        mean = (cmd * T - (e_end - e_now)) / T
        if self.pre_step and age < self.FRESH:
            e_now -= cmd * T  # the stamp's own step, not yet taken at the trigger
        return e_now / tau, dv, self.w, mean
