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

__all__ = ["radio_aids", "radio_range", "refer_to_trigger", "own_motion", "exp_lag"]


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
