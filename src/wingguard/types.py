"""Frozen data types that flow between the blocks of the system diagram."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["LeaderState", "Echo", "Estimate", "Mode", "Decision", "WheelCommand"]


@dataclass(frozen=True, slots=True)
class LeaderState:
    """The leader's broadcast state (one radio message).

    Attributes
    ----------
    t : float
        Leader time stamp, s from scenario start.
    x, y : float
        Leader position in the world frame, m.
    heading : float
        Leader heading, rad, counter-clockwise from +x.
    speed : float
        Leader forward speed, m/s.
    accel_cmd : float
        Leader commanded forward acceleration, m/s^2.
    maneuver : int
        Maneuver flag (0 = cruise; see ``plant.leader.MANEUVER_CODES``).
    seq : int
        Sequence number, modulo 2**16.
    """

    t: float
    x: float
    y: float
    heading: float
    speed: float
    accel_cmd: float
    maneuver: int
    seq: int


@dataclass(frozen=True, slots=True)
class Echo:
    """One ultrasonic ranging cycle as the microcontroller's timer sees it.

    ``ticks`` is the echo pulse width in timer ticks of ``tick`` seconds, or
    ``None`` when no echo came back before the timeout.
    """

    ticks: int | None
    tick: float  # s per tick

    @property
    def echo_time(self) -> float | None:
        """Echo pulse width in seconds, or None."""
        return None if self.ticks is None else self.ticks * self.tick


@dataclass(frozen=True, slots=True)
class Estimate:
    """Relative state estimate X = [r, u, a] with its marginal variances."""

    t: float  # s
    r: float  # m
    u: float  # m/s, negative = closing
    a: float  # m/s^2
    var_r: float  # m^2
    var_u: float  # (m/s)^2
    var_a: float  # (m/s^2)^2


class Mode(IntEnum):
    """Guard modes."""

    FORMATION = 0
    EVADE = 1
    FAILSAFE = 2
    RECOVER = 3  # range lost, radio fresh: closing in slowly on the radio range until echoes return


@dataclass(frozen=True, slots=True)
class Decision:
    """Output of the collision logic for one cycle."""

    mode: Mode
    reason: str  # why the mode is what it is ("" when unchanged)
    changed: bool


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """Wheel speed targets and motor duties for one cycle."""

    v: float  # m/s, body forward speed command
    omega: float  # rad/s, yaw rate command
    v_left: float  # m/s
    v_right: float  # m/s
    duty_left: float  # [-1, 1]
    duty_right: float  # [-1, 1]
