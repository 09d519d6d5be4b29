"""L298N H-bridge driving a DC gear motor, in steady state.

The firmware commands a PWM duty; this block turns it into the motor's
terminal voltage and the wheel speed it settles to. The wheel's transient
(first-order lag, acceleration limit) belongs to the robot model; the
firmware's inverse of this map is :func:`wingguard.control.motor_map.duty_for_speed`.
"""

from __future__ import annotations

import math

from wingguard.config import MotorConfig

__all__ = ["L298N"]


class L298N:
    """L298N bridge and DC motor: duty to terminal voltage to wheel speed.

    .. math::

        V = d\\,(V_\\text{supply} - V_\\text{drop}), \\qquad d \\in [-1, 1]

        v = \\operatorname{sign}(V)\\,\\max(|V| - V_\\text{dead}, 0)\\,k_v

    The bipolar output stage loses ``V_drop`` (about 2 V) at any duty; below
    the deadband voltage the motor does not turn.

    Parameters
    ----------
    cfg : MotorConfig
        Supply, drop and deadband voltages (V) and the speed constant
        ``speed_per_volt`` (m/s per V above the deadband).
    """

    def __init__(self, cfg: MotorConfig) -> None:
        self.cfg = cfg
        self._v_full = cfg.supply_voltage - cfg.drop_voltage  # V at |d| = 1

    def voltage(self, duty: float) -> float:
        """Mean motor terminal voltage for a PWM duty.

        Parameters
        ----------
        duty : float
            Signed PWM duty, 1; clipped to [-1, 1].

        Returns
        -------
        float
            Terminal voltage, V, signed like the duty.
        """
        d = min(max(duty, -1.0), 1.0)
        # V = d (V_supply - V_drop)
        return d * self._v_full

    def steady_speed(self, duty: float) -> float:
        """Wheel surface speed the motor settles to at a PWM duty.

        Parameters
        ----------
        duty : float
            Signed PWM duty, 1; clipped to [-1, 1].

        Returns
        -------
        float
            Steady-state wheel speed, m/s; zero inside the deadband.
        """
        d = -1.0 if -1.0 > duty else duty  # self.voltage(duty), inline: min(max(duty, -1), 1) (d (V_s - V_d))
        v = (1.0 if 1.0 < d else d) * self._v_full
        # v = sign(V) max(|V| - V_dead, 0) k_v
        above = abs(v) - self.cfg.deadband_voltage
        if above <= 0.0:
            return 0.0
        return math.copysign(above * self.cfg.speed_per_volt, v)
