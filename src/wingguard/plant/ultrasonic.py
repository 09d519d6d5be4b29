"""HC-SR04-type ultrasonic ranger: true geometry in, quantized echo out.

The sensor sits on the wingman, its axis along the wingman's heading. One
call of :meth:`UltrasonicSensor.measure` is one trigger-and-wait cycle: it
returns what the microcontroller's timer would read (an :class:`Echo` in
ticks, or no echo), never a range. The firmware converts the echo to a range
with :func:`wingguard.acoustics.range_from_echo`.
"""

from __future__ import annotations

import math

import numpy as np

from wingguard.acoustics import speed_of_sound
from wingguard.config import SensorConfig
from wingguard.types import Echo

__all__ = ["speed_of_sound", "UltrasonicSensor"]

_CHUNK = 4096  # random draws per refill; one draw of each stream per call


class UltrasonicSensor:
    """Time-of-flight ranger with a beam cone, dropouts, outliers and a timeout.

    One ranging cycle, in order:

    1. with probability ``outlier_prob`` a spurious echo comes back from
       ``r_m ~ U(outlier_min, outlier_max)``, whether or not the leader is in
       view;
    2. otherwise no echo if the leader is outside the cone
       (``|off_axis| > cone_full_angle / 2``), outside
       ``[min_range, max_range]``, or the echo is missed (probability
       ``dropout_prob``);
    3. otherwise ``r_m = r_true + v`` with :math:`v \\sim N(0, R)`,
       ``R = noise_var``;
    4. the echo time is quantized to the timer tick and refused past the
       timeout:

    .. math::

        n = \\max\\left(1, \\operatorname{round}\\frac{2 r_m}{c\\,\\Delta t}\\right),
        \\qquad \\text{no echo if } n\\,\\Delta t > t_\\text{timeout}

    with :math:`c` from :func:`speed_of_sound` at ``air_temperature``.

    Every call consumes exactly one draw of each random stream (outlier
    test, outlier range, dropout test, noise), whichever branch it takes, so
    the draws of cycle k do not depend on what happened before it. Draws
    are taken from ``rng`` in blocks of 4096 for speed: give the sensor its
    own Generator (e.g. ``np.random.default_rng(seed).spawn(n)``) so that the
    block draws do not interleave with other users of a shared one.

    Parameters
    ----------
    cfg : SensorConfig
        Sensor parameters (units in :class:`wingguard.config.SensorConfig`).
    rng : numpy.random.Generator
        Source of all randomness of this sensor.
    """

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._rng = rng
        self._c = speed_of_sound(cfg.air_temperature)  # m/s
        self._tick = cfg.timer_tick  # s
        self._timeout = cfg.echo_timeout  # s
        self._half_cone = math.radians(cfg.cone_full_angle) / 2.0  # rad
        self._sigma = math.sqrt(cfg.noise_var)  # m
        self._no_echo = Echo(ticks=None, tick=cfg.timer_tick)
        # the thresholds as plain attributes (read each cycle)
        self._p_outlier, self._p_dropout = cfg.outlier_prob, cfg.dropout_prob
        self._r_max, self._r_min = cfg.max_range, cfg.min_range
        self._i = _CHUNK
        self._u_outlier: list[float] = []
        self._r_outlier: list[float] = []  # m
        self._u_dropout: list[float] = []
        self._noise: list[float] = []  # m

    @property
    def speed_of_sound(self) -> float:
        """Speed of sound at the configured air temperature, m/s."""
        return self._c

    def _refill(self) -> None:
        u = self._rng.random((3, _CHUNK))
        v = self._rng.standard_normal(_CHUNK)
        lo, hi = self.cfg.outlier_min, self.cfg.outlier_max
        self._u_outlier = u[0].tolist()
        self._r_outlier = (lo + (hi - lo) * u[1]).tolist()
        self._u_dropout = u[2].tolist()
        self._noise = (self._sigma * v).tolist()
        self._i = 0

    def drop_drawn(self) -> None:
        """Forget the draws fetched ahead: the next measurement refills from the generator."""
        self._i = _CHUNK

    def measure(self, r_true: float, off_axis: float) -> Echo:
        """Run one trigger-and-wait cycle.

        Parameters
        ----------
        r_true : float
            True distance between the two robots' reference points, m.
        off_axis : float
            Angle between the sensor axis (wingman heading) and the line of
            sight to the leader, rad.

        Returns
        -------
        Echo
            The echo pulse width in timer ticks, or ``Echo(ticks=None)``
            when nothing came back before the timeout.
        """
        if self._i >= _CHUNK:
            self._refill()
        i = self._i
        self._i = i + 1
        if self._u_outlier[i] < self._p_outlier:
            r_m = self._r_outlier[i]  # m, spurious echo
        elif (
            abs(off_axis) > self._half_cone
            or r_true > self._r_max
            or r_true < self._r_min
            or self._u_dropout[i] < self._p_dropout
        ):
            return self._no_echo
        else:
            # z = r + v, v ~ N(0, R)
            r_m = r_true + self._noise[i]
        # n = round(2 r_m / (c dt)), at least one tick
        tick = self._tick
        ticks = round(2.0 * r_m / self._c / tick)
        if ticks < 1:
            ticks = 1
        if ticks * tick > self._timeout:
            return self._no_echo
        return Echo(ticks, tick)

    def echo_duration(self, echo: Echo) -> float:
        """Time the ranging cycle occupies in the cyclic executive.

        Parameters
        ----------
        echo : Echo
            The result of :meth:`measure`.

        Returns
        -------
        float
            The echo time when an echo came back, else ``echo_timeout``, s.
        """
        t = echo.echo_time
        return self._timeout if t is None else t
