"""The wingman's autopilot: formation keeping, evasion and the failsafe slow-down.

Formation keeping has comfortable authority (``formation_max_accel`` /
``formation_max_decel``, ``formation_max_yaw_rate``): it holds the desired
separation with the leader's broadcast speed as feed-forward,

.. math::

    v^* = v_L + k_p(\\hat r - D) + k_d \\hat u,

and steers towards the leader's broadcast position. The evasion uses the
robot's full authority: brake at ``evade_decel`` to a stop and turn away
from the leader by ``evade_heading_offset``. All modes share one speed
reference, so a mode switch never makes the speed command jump.

FAILSAFE slows to ``failsafe_speed`` (docs/outage.md). RECOVER closes in
on the radio range r_radio (the range was lost, the radio is fresh): the
formation law on r_radio and the radio-aided u, kp (r_radio - D) + kd u,
its closing term capped at ``recover_closing`` (the law alone tapers the
closing to kp e / (1 + kd) as the gap e shrinks: a 4.5 s approach to D),
braking at least as hard as the leader's broadcast command. Once the broadcast is older than the radio
aid's timeout, the steering holds the line of sight of the last fresh fix
instead of extrapolating a stale position (in an S-curve that extrapolation
took the leader out of the ranger's cone).
"""

from __future__ import annotations

import math

from ..config import ControlConfig, RobotConfig
from ..types import LeaderState, Mode

__all__ = ["Autopilot", "wrap"]


_PI, _TWO_PI = math.pi, 2.0 * math.pi


def wrap(angle: float) -> float:
    """Angle wrapped to [-pi, pi), rad."""
    return (angle + _PI) % _TWO_PI - _PI


class Autopilot:
    """Speed and yaw-rate commands for each mode.

    Parameters
    ----------
    cfg : ControlConfig
        Gains and authority limits.
    robot : RobotConfig
        Speed limit of the wheels, m/s.
    desired : float
        Desired separation D, m.
    T : float
        Control period, s.
    v0 : float
        Initial speed reference, m/s.
    """

    def __init__(self, cfg: ControlConfig, robot: RobotConfig, desired: float, T: float, v0: float,
                 fresh: float = math.inf) -> None:
        self.cfg = cfg
        self.fresh = fresh  # s: a broadcast is extrapolated for steering over this at most (filter.aid_timeout)
        self.D = desired
        self.T = T
        self.v_max = robot.max_wheel_speed
        self.v_ref = v0  # m/s
        self._evade_heading = 0.0  # rad, heading to hold while evading
        self._bearing_err = 0.0  # rad, low-passed bearing error to the leader
        self._bearing_now = 0.0  # rad, this cycle's bearing error (bearing())

    def _ramp(self, target: float, up: float, down: float) -> float:
        dv = target - self.v_ref
        lim_up, lim_dn = up * self.T, down * self.T
        dv = lim_up if dv > lim_up else (-lim_dn if dv < -lim_dn else dv)
        v = self.v_ref + dv
        self.v_ref = 0.0 if v < 0.0 else (self.v_max if v > self.v_max else v)
        return self.v_ref

    def bearing(self, leader: LeaderState | None, age: float, x: float, y: float, heading: float) -> None:
        """This cycle's bearing error to the leader (once per cycle, as the 8051's ``wg_ap_bearing``).

        The line of sight to the broadcast position extrapolated along its heading over ``age`` (0 within
        1 m, as the radio aids' bearing), minus the own heading; a stale broadcast is extrapolated over
        ``fresh`` (``filter.aid_timeout``) only, the furthest the aids ever take it. Extrapolated over its
        whole age, a stale broadcast pointed the ranger away from a leader turning in an S-curve;
        holding the last fresh line of sight instead turned it 10-14 deg off a leader that had stopped
        with the radio out, from a wingman off its line (docs/campaign.md, the second boundary). A point
        on the leader's line just past its last fix does neither.
        """
        if leader is None:
            return
        t = age if age < self.fresh else self.fresh
        dx = leader.x + leader.speed * math.cos(leader.heading) * t - x
        dy = leader.y + leader.speed * math.sin(leader.heading) * t - y
        self._bearing_now = wrap(math.atan2(dy, dx) - heading) if dx * dx + dy * dy > 1.0 else 0.0

    def _steer(self, leader: LeaderState | None, age: float, x: float, y: float, heading: float,
               limit: float) -> float:
        if leader is None:
            return 0.0
        self._bearing_err += 0.4 * (self._bearing_now - self._bearing_err)  # ~0.25 s low-pass on position noise
        w = self.cfg.k_heading * self._bearing_err
        return limit if w > limit else (-limit if w < -limit else w)

    def formation(self, r_hat: float, u_hat: float, leader: LeaderState | None, age: float,
                  x: float, y: float, heading: float) -> tuple[float, float]:
        """(v, omega) holding the desired separation behind the leader."""
        c = self.cfg
        v_lead = self.v_ref if leader is None else max(0.0, leader.speed + leader.accel_cmd * age)
        u = 0.0 if u_hat != u_hat else u_hat
        e = 0.0 if r_hat != r_hat else r_hat - self.D  # no estimate yet: feed-forward only
        target = v_lead + c.kp_sep * e + c.kd_sep * u
        v = self._ramp(target, c.formation_max_accel, c.formation_max_decel)
        return v, self._steer(leader, age, x, y, heading, c.formation_max_yaw_rate)

    def start_evasion(self, leader: LeaderState | None, age: float, x: float, y: float, heading: float) -> None:
        """Choose the evasion heading: turn away from the side the leader is on."""
        side = 1.0
        if leader is not None:
            side = 1.0 if self._bearing_now < 0.0 else -1.0
        self._evade_heading = heading + side * self.cfg.evade_heading_offset

    def evade(self, leader: LeaderState | None, age: float, x: float, y: float,
              heading: float) -> tuple[float, float]:
        """(v, omega): brake at full authority while turning to the evasion heading;
        once stopped, turn in place to point the ranger at the leader again."""
        c = self.cfg
        v = self._ramp(0.0, 0.0, c.evade_decel)
        if v == 0.0 and leader is not None:
            return 0.0, self._steer(leader, age, x, y, heading, c.formation_max_yaw_rate)
        w = 2.0 * wrap(self._evade_heading - heading)
        lim = c.evade_yaw_rate
        return v, (lim if w > lim else (-lim if w < -lim else w))

    def failsafe(self, leader: LeaderState | None, age: float, x: float, y: float,
                 heading: float) -> tuple[float, float]:
        """(v, omega): slow to ``failsafe_speed`` with formation authority, keep steering if possible."""
        c = self.cfg
        target = min(self.v_ref, c.failsafe_speed)
        v = self._ramp(target, c.formation_max_accel, c.formation_max_decel)
        return v, self._steer(leader, age, x, y, heading, c.formation_max_yaw_rate)

    def recover(self, radio_r: float, zu: float, leader: LeaderState | None, age: float, x: float, y: float,
                heading: float) -> tuple[float, float]:
        """(v, omega): close in on the radio range, at most ``recover_closing`` and never past D."""
        c = self.cfg
        v_lead = self.v_ref if leader is None else max(0.0, leader.speed + leader.accel_cmd * age)
        e = radio_r - self.D
        closing = c.recover_closing
        law = c.kp_sep * e + c.kd_sep * (0.0 if zu != zu else zu)
        # brake at least as hard as the leader does (its broadcast command), so the cap on closing holds
        down = c.formation_max_decel
        if leader is not None and -leader.accel_cmd > down:
            down = -leader.accel_cmd if -leader.accel_cmd < c.evade_decel else c.evade_decel
        v = self._ramp(v_lead + (law if law < closing else closing), c.formation_max_accel, down)
        return v, self._steer(leader, age, x, y, heading, c.formation_max_yaw_rate)

    def command(self, mode: Mode, evasion_starts: bool, r_hat: float, u_hat: float, leader: LeaderState | None,
                age: float, x: float, y: float, heading: float, radio_r: float = math.nan,
                zu: float = math.nan) -> tuple[float, float]:
        """(v, omega) for the guard's mode; ``evasion_starts`` on the cycle EVADE was entered;
        ``radio_r`` and ``zu`` (radio range and speed, NaN = none) steer RECOVER."""
        self.bearing(leader, age, x, y, heading)
        if mode == Mode.FORMATION:
            return self.formation(r_hat, u_hat, leader, age, x, y, heading)
        if mode == Mode.EVADE:
            if evasion_starts:
                self.start_evasion(leader, age, x, y, heading)
            return self.evade(leader, age, x, y, heading)
        if mode == Mode.RECOVER and radio_r == radio_r:
            return self.recover(radio_r, zu, leader, age, x, y, heading)
        return self.failsafe(leader, age, x, y, heading)
