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

from ..types import LeaderState

__all__ = ["radio_aids", "radio_range", "own_accel", "refer_to_trigger", "OwnMotion", "exp_lag"]


def radio_aids(leader: LeaderState | None, age: float, own_heading: float, own_x: float, own_y: float,
               own_speed: float, own_accel: float, r_hat: float, timeout: float) -> tuple[float, float | None]:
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
    """
    if leader is None or age > timeout:
        return -own_accel, None
    vl = leader.speed + leader.accel_cmd * age
    if vl < 0.0 <= leader.speed:
        vl = 0.0
    h = leader.heading
    dx = leader.x + leader.speed * math.cos(h) * age - own_x
    dy = leader.y + leader.speed * math.sin(h) * age - own_y
    beta = math.atan2(dy, dx) if dx * dx + dy * dy > 1.0 else own_heading
    cl, sl = math.cos(h - beta), math.sin(h - beta)
    cw, sw = math.cos(own_heading - beta), math.sin(own_heading - beta)
    zu = vl * cl - own_speed * cw
    vt = vl * sl - own_speed * sw
    geo = vt * vt / r_hat if r_hat > 1.0 else 0.0
    return leader.accel_cmd * cl - own_accel * cw + geo, zu


def radio_range(leader: LeaderState, age: float, own_x: float, own_y: float) -> float:
    """Distance to the agent ahead from its broadcast position (extrapolated over ``age`` s) and the own fix, m."""
    h = leader.heading
    return math.hypot(leader.x + leader.speed * math.cos(h) * age - own_x,
                      leader.y + leader.speed * math.sin(h) * age - own_y)


def own_accel(cmd_left: float, cmd_right: float, v_left: float, v_right: float, tau: float, a_max: float) -> float:
    """The wingman's predicted forward acceleration (m/s^2): its wheel targets through the wheel lag."""
    al = max(-a_max, min(a_max, (cmd_left - v_left) / tau))
    ar = max(-a_max, min(a_max, (cmd_right - v_right) / tau))
    return 0.5 * (al + ar)


def refer_to_trigger(z: float, tof: float, u: float) -> float:
    """Refer a range that reflected at t + tof/2 back to the trigger time t (u in m/s; NaN counts as 0)."""
    return z - (0.0 if u != u else u) * 0.5 * tof


def exp_lag(x: float) -> float:
    """e^x for the wheel lag's |x| <= ~0.7 (x = time / wheel_tau): degree-5 Taylor polynomial.

    The 8051 image links no expf; this is what it computes (wg_fw.c). Relative
    error below x^6/720 e^|x|: 3e-4 at |x| = 0.7, where the lag's own model error
    (duty quantization, per-wheel clipping) is larger. Beyond |x| = 1 it is only
    an approximation (the caller never goes there: delays are within one period).
    """
    return 1.0 + x * (1.0 + x * (0.5 + x * (1.0 / 6.0 + x * (1.0 / 24.0 + x * (1.0 / 120.0)))))


class OwnMotion:
    """The wingman's own forward speed and acceleration at the trigger time t_k.

    The encoders are read ``delay`` s after the trigger (after the echo wait
    in the closed loop), and the wheel targets ``cmd`` set at the previous
    read have acted since. The mean wheel speed follows the first-order lag
    v' = (cmd - v)/tau, so between two reads (Δ = T + delay_k - delay_{k-1})

    .. math::

        \hat v^-   &= cmd + (\hat v - cmd) e^{-\Delta/\tau},\qquad
        \hat v = \hat v^- + g (v_{read} - \hat v^-) \\
        v(t_k)     &= cmd + (\hat v - cmd) e^{\delta/\tau},\qquad
        a(t_k) = \mathrm{clip}((cmd - v(t_k))/\tau, \pm a_{max})

    a fixed-gain observer (g) on the wheel model that averages the encoder
    noise, referred back over the read delay to t_k: the instant whose range,
    speed and acceleration the filter estimates, and the acceleration that then
    acts (the new targets only act from the read on). The previous
    ``own_accel`` read the encoders as if at t_k and applied the new targets.
    """

    def __init__(self, tau: float, a_max: float, T: float, gain: float) -> None:
        self.tau, self.a_max, self.T, self.g = float(tau), float(a_max), float(T), float(gain)
        self.inv_tau = 1.0 / self.tau
        self.v = math.nan  # m/s, observer estimate at the last read
        self.delay = 0.0  # s, the last read's delay after its trigger

    def update(self, v_read: float, cmd: float, delay: float) -> tuple[float, float]:
        """Fold in this cycle's mean encoder speed (m/s) read ``delay`` s after the trigger,
        with ``cmd`` the mean wheel target in effect since the last read; returns (v, a) at the trigger."""
        it = self.inv_tau
        if self.v != self.v:
            v = v_read
        else:
            vp = cmd + (self.v - cmd) * exp_lag(-(self.T + delay - self.delay) * it)
            v = vp + self.g * (v_read - vp)
        self.v, self.delay = v, delay
        v0 = cmd + (v - cmd) * exp_lag(delay * it)
        a = (cmd - v0) * it
        am = self.a_max
        return v0, (am if a > am else (-am if a < -am else a))
