"""(v, omega) -> wheel speed targets -> motor duties."""

from __future__ import annotations

from math import copysign

from ..config import MotorConfig

__all__ = ["mix"]


def mix(v: float, omega: float, wheel_base: float, v_max: float, motor: MotorConfig) -> tuple[float, float, float, float]:
    """Differential-drive mixing with yaw priority, then the inverse motor map.

    .. math:: v_{l,r} = v \\mp \\omega b / 2

    When a wheel would exceed ``v_max`` (m/s) the forward speed gives way
    first, so the commanded turn rate survives saturation.

    Returns
    -------
    v_left, v_right, duty_left, duty_right
    """
    half = 0.5 * omega * wheel_base
    if half > v_max:
        half = v_max
    elif half < -v_max:
        half = -v_max
    room = v_max - abs(half)
    v = room if v > room else (-room if v < -room else v)
    vl, vr = v - half, v + half
    # duty_for_speed(vl, motor), duty_for_speed(vr, motor), inline (the same operations)
    spv, dead, span = motor.speed_per_volt, motor.deadband_voltage, motor.supply_voltage - motor.drop_voltage
    if vl == 0.0:
        dl = 0.0
    else:
        d = (abs(vl) / spv + dead) / span
        dl = copysign(1.0 if 1.0 < d else d, vl)
    if vr == 0.0:
        dr = 0.0
    else:
        d = (abs(vr) / spv + dead) / span
        dr = copysign(1.0 if 1.0 < d else d, vr)
    return vl, vr, dl, dr
