"""Differential-drive robot: wheel speed lag, limits, unicycle kinematics.

State (x, y, theta, v_left, v_right) in the world frame. Each wheel follows
its commanded speed with a first-order lag tau, bounded by the wheel's
acceleration and speed limits:

.. math::

    \\dot v_i = \\mathrm{clip}((v_{i,cmd} - v_i)/\\tau, -a_{max}, a_{max}),\\quad
    v = (v_l + v_r)/2,\\quad \\omega = (v_r - v_l)/b,\\quad
    \\dot x = v\\cos\\theta,\\ \\dot y = v\\sin\\theta,\\ \\dot\\theta = \\omega
"""

from __future__ import annotations

import math

from mypy_extensions import mypyc_attr

from ..config import RobotConfig

__all__ = ["DiffDriveRobot"]


@mypyc_attr(allow_interpreted_subclasses=True)  # subclassed by interpreted code (see wingguard/_compiled.py)
class DiffDriveRobot:
    """A differential-drive robot integrated with fixed sub-steps.

    Parameters
    ----------
    cfg : RobotConfig
        Wheel base (m), wheel lag (s), speed (m/s) and acceleration (m/s^2) limits.
    x, y : float
        Initial position, m.
    theta : float
        Initial heading, rad.
    speed : float
        Initial forward speed of both wheels, m/s.
    """

    def __init__(self, cfg: RobotConfig, x: float = 0.0, y: float = 0.0,
                 theta: float = 0.0, speed: float = 0.0) -> None:
        self.b = cfg.wheel_base
        self.tau = cfg.wheel_tau
        self.v_max = cfg.max_wheel_speed
        self.a_max = cfg.max_wheel_accel
        self.x, self.y, self.theta = float(x), float(y), float(theta)
        self.vl = self.vr = float(speed)
        self.cmd_l = self.cmd_r = float(speed)
        self.odometer = 0.0  # m travelled (for the wingman's odometry)

    @property
    def v(self) -> float:
        """Forward speed, m/s."""
        return 0.5 * (self.vl + self.vr)

    @property
    def omega(self) -> float:
        """Yaw rate, rad/s."""
        return (self.vr - self.vl) / self.b

    def command(self, v_left: float, v_right: float) -> None:
        """Set the wheel speed targets (m/s), clipped to the speed limit."""
        vm = self.v_max
        self.cmd_l = vm if v_left > vm else (-vm if v_left < -vm else v_left)
        self.cmd_r = vm if v_right > vm else (-vm if v_right < -vm else v_right)

    def _wheel_accel(self, cmd: float, v: float) -> float:
        a = (cmd - v) / self.tau
        am = self.a_max
        return am if a > am else (-am if a < -am else a)

    def accel(self) -> tuple[float, float]:
        """Forward acceleration (m/s^2) and yaw acceleration (rad/s^2) now."""
        al = self._wheel_accel(self.cmd_l, self.vl)
        ar = self._wheel_accel(self.cmd_r, self.vr)
        return 0.5 * (al + ar), (ar - al) / self.b

    def kinematics(self) -> tuple[float, float, float, float]:
        """World-frame velocity (vx, vy) and acceleration (ax, ay) now, analytic.

        ``v``, ``omega`` and :meth:`accel` evaluated inline (same operations, same order).
        """
        th = self.theta
        c, s = math.cos(th), math.sin(th)
        vl, vr, tau, am = self.vl, self.vr, self.tau, self.a_max
        al = (self.cmd_l - vl) / tau
        al = am if al > am else (-am if al < -am else al)
        ar = (self.cmd_r - vr) / tau
        ar = am if ar > am else (-am if ar < -am else ar)
        v, w = 0.5 * (vl + vr), (vr - vl) / self.b
        vdot = 0.5 * (al + ar)
        return v * c, v * s, vdot * c - v * w * s, vdot * s + v * w * c

    def advance(self, dt: float, substeps: int = 4) -> None:
        """Integrate the dynamics over dt seconds.

        Each sub-step: both wheels follow their clipped lag for h = dt / substeps
        (explicit Euler), then the pose moves by the midpoint rule. The body is the
        straightforward per-step evaluation with attribute look-ups hoisted into
        locals; every float operation is the same, in the same order, so the results
        are bit for bit those of computing ``v``, ``omega`` and ``_wheel_accel`` anew
        at each sub-step (tests/test_fast_paths.py checks it against that form); a
        sub-step's end speeds (``v``, ``omega``) are reused as the next one's start:
        the same values.
        """
        h = dt / substeps
        cmd_l, cmd_r, tau, am, b = self.cmd_l, self.cmd_r, self.tau, self.a_max, self.b
        nam = -am
        vl, vr, x, y, th0, odo = self.vl, self.vr, self.x, self.y, self.theta, self.odometer
        v0, w0 = 0.5 * (vl + vr), (vr - vl) / b
        al = (cmd_l - vl) / tau
        al = am if al > am else (nam if al < nam else al)
        ar = (cmd_r - vr) / tau
        ar = am if ar > am else (nam if ar < nam else ar)
        if vl + al * h == vl and vr + ar * h == vr and vl != 0.0 and vr != 0.0:
            # the wheels hold (their lag steps round to nothing; non-zero, so equal means the same bits): every
            # sub-step has these v and omega, and only the pose moves, by the same operations
            vm, wm = 0.5 * (v0 + v0), 0.5 * (w0 + w0)
            hw, dth, dodo = 0.5 * wm * h, wm * h, (vm if vm > 0.0 else -vm) * h
            if hw == 0.0:  # straight: th0 + (+-0) is the same angle at every sub-step
                th = th0 + hw
                dx, dy = vm * math.cos(th) * h, vm * math.sin(th) * h
                for _ in range(substeps):
                    x += dx
                    y += dy
                    th0 += dth
                    odo += dodo
            else:
                for _ in range(substeps):
                    th = th0 + hw
                    x += vm * math.cos(th) * h
                    y += vm * math.sin(th) * h
                    th0 += dth
                    odo += dodo
            self.x, self.y, self.theta, self.odometer = x, y, th0, odo
            return
        k = 0
        while True:  # a sub-step's end speeds (v, omega) start the next one: the same values as computed anew
            vl += al * h
            vr += ar * h
            v1, w1 = 0.5 * (vl + vr), (vr - vl) / b
            vm, wm = 0.5 * (v0 + v1), 0.5 * (w0 + w1)  # midpoint rule for the pose
            th = th0 + 0.5 * wm * h
            x += vm * math.cos(th) * h
            y += vm * math.sin(th) * h
            th0 += wm * h
            odo += (vm if vm > 0.0 else -vm) * h
            k += 1
            if k == substeps:
                break
            v0, w0 = v1, w1
            al = (cmd_l - vl) / tau
            al = am if al > am else (nam if al < nam else al)
            ar = (cmd_r - vr) / tau
            ar = am if ar > am else (nam if ar < nam else ar)
        self.vl, self.vr, self.x, self.y, self.theta, self.odometer = vl, vr, x, y, th0, odo
