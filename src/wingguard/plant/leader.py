"""The leader's scripted speed profile and path, flown through its own wheels.

Two independent channels, each a queue of maneuvers from the scenario:
speed (brake, stop, accelerate, stop_and_go) and yaw (turn, scurve).
Between maneuvers the leader cruises straight at its cruise speed. The
autopilot turns the speed reference and yaw rate into wheel speed targets;
the robot's wheels lag behind them, so the leader is never teleported.
"""

from __future__ import annotations

import math
from typing import Any

from ..config import LeaderConfig, Maneuver

__all__ = ["LeaderAutopilot", "MANEUVER_CODES"]

MANEUVER_CODES = {"cruise": 0, "brake": 1, "stop": 2, "accelerate": 3,
                  "turn": 4, "scurve": 5, "stop_and_go": 6}
SPEED_KINDS = ("brake", "stop", "accelerate", "stop_and_go")


def _speed_phases(m: Maneuver, cruise: float, cruise_accel: float) -> list[tuple]:
    """("ramp", target m/s, rate m/s^2) and ("hold", s) phases of a speed maneuver."""
    back = ("ramp", cruise, cruise_accel)
    if m.kind == "brake":
        return [("ramp", m.speed, m.decel), ("hold", m.hold), back]
    if m.kind == "stop":
        return [("ramp", 0.0, m.decel), ("hold", m.hold), back]
    if m.kind == "accelerate":
        return [("ramp", m.speed, m.accel), ("hold", m.hold), back]
    phases = []  # stop_and_go
    for _ in range(m.cycles):
        phases += [("ramp", 0.0, m.decel), ("hold", m.hold), ("ramp", cruise, m.accel)]
    return phases


class LeaderAutopilot:
    """Runs the leader's script and drives its wheels.

    Parameters
    ----------
    cfg : LeaderConfig
        Cruise speed and maneuver list.
    robot : DiffDriveRobot
        The leader robot to command.
    """

    def __init__(self, cfg: LeaderConfig, robot: Any) -> None:  # a DiffDriveRobot, or what has command() and b, v
        self.robot = robot
        self.cruise = cfg.cruise_speed
        self.cruise_accel = cfg.cruise_accel
        ms = sorted(cfg.maneuvers, key=lambda m: m.at)
        self._speed_queue = [m for m in ms if m.kind in SPEED_KINDS]
        self._yaw_queue = [m for m in ms if m.kind not in SPEED_KINDS]
        self.v_ref = robot.v  # m/s
        self.accel_cmd = 0.0  # m/s^2
        self.omega_cmd = 0.0  # rad/s
        self._phases: list[tuple] = []
        self._hold_until = -1.0
        self._speed_kind = "cruise"
        self._yaw: Maneuver | None = None
        self._yaw_t0 = 0.0
        self._turned = 0.0

    @property
    def maneuver(self) -> int:
        """Maneuver flag of what is active now (speed maneuvers win)."""
        if self._speed_kind != "cruise":
            return MANEUVER_CODES[self._speed_kind]
        return MANEUVER_CODES[self._yaw.kind] if self._yaw is not None else 0

    def _speed_target(self, t: float) -> tuple[float, float]:
        while True:
            if not self._phases:
                if self._speed_queue and t >= self._speed_queue[0].at:
                    m = self._speed_queue.pop(0)
                    self._phases = _speed_phases(m, self.cruise, self.cruise_accel)
                    self._speed_kind = m.kind
                    self._hold_until = -1.0
                    continue
                self._speed_kind = "cruise"
                return self.cruise, self.cruise_accel
            phase = self._phases[0]
            if phase[0] == "ramp":
                if abs(self.v_ref - phase[1]) < 1e-9:
                    self._phases.pop(0)
                    continue
                return phase[1], phase[2]
            if self._hold_until < 0.0:
                self._hold_until = t + phase[1]
            if t >= self._hold_until:
                self._hold_until = -1.0
                self._phases.pop(0)
                continue
            return self.v_ref, 1.0

    def _yaw_rate(self, t: float, dt: float) -> float:
        if self._yaw is None and self._yaw_queue and t >= self._yaw_queue[0].at:
            self._yaw = self._yaw_queue.pop(0)
            self._yaw_t0, self._turned = t, 0.0
        m = self._yaw
        if m is None:
            return 0.0
        if m.kind == "turn":
            rate = math.copysign(abs(m.yaw_rate), m.angle)
            left = abs(m.angle) - self._turned
            if left <= 1e-9:
                self._yaw = None
                return 0.0
            step = min(abs(rate) * dt, left)
            self._turned += step
            return math.copysign(step / dt, rate)
        tau = t - self._yaw_t0  # scurve
        if tau >= m.cycles * m.period:
            self._yaw = None
            return 0.0
        return m.yaw_rate * math.sin(2.0 * math.pi * tau / m.period)

    def step(self, t: float, dt: float) -> None:
        """Update the references for the interval [t, t + dt) and command the wheels."""
        target, rate = self._speed_target(t)
        dv = target - self.v_ref
        lim = rate * dt
        dv = lim if dv > lim else (-lim if dv < -lim else dv)
        self.accel_cmd = dv / dt
        self.v_ref += dv
        self.omega_cmd = self._yaw_rate(t, dt)
        half = 0.5 * self.omega_cmd * self.robot.b
        self.robot.command(self.v_ref - half, self.v_ref + half)
