"""Standard Kalman filter for the 3-state relative-motion model.

The recursion is the paper's, written out in scalars because the state is
tiny and the step is a hot path (thousands of closed-loop runs). The
covariance is kept as its six unique entries.

.. math::

    \\hat X_{k|k-1} &= \\Phi \\hat X_{k-1|k-1} + G c_k \\\\
    P_{k|k-1} &= \\lambda_k \\Phi P_{k-1|k-1} \\Phi^T + s_k Q \\\\
    K_k &= P_{k|k-1} H^T (H P_{k|k-1} H^T + R)^{-1} \\\\
    \\hat X_{k|k} &= \\hat X_{k|k-1} + K_k (z_k - H \\hat X_{k|k-1}) \\\\
    P_{k|k} &= (I - K_k H) P_{k|k-1} (I - K_k H)^T + K_k R K_k^T

``lambda_k`` (fading factor) and ``s_k`` (process-noise scale) are 1 for the
plain KF; adaptive variants set them in the ``_after_update`` hook.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from mypy_extensions import mypyc_attr

__all__ = ["KalmanFilter", "SingerKF", "gate_threshold", "TOBIT_P", "TOBIT_B", "tobit_constants", "tobit_ell"]

# The censored update's normal tail, in the form the 8051 computes it (firmware/c/wg_akf.c): the upper
# tail Q(a) = 1 - Phi(a), a >= 0, as phi(a) t (b1 + t (b2 + ... + t b5)), t = 1/(1 + TOBIT_P a)
# (Abramowitz & Stegun 26.2.17, |error| < 7.5e-8), and phi from exp(-a^2/2) = Pade(-a^2/128)^64
TOBIT_P = 0.2316419
TOBIT_B = (0.319381530, -0.356563782, 1.781477937, -1.821255978, 1.330274429)
TOBIT_A2_MAX = 64.0  # |a| > 8: the timeout says nothing the prior does not (ell < 1e-8 for p >= 1e-6)
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def tobit_constants(p: float) -> tuple[float, float]:
    """(K, K2) = (sqrt(2 pi) p / (1 - p), K + sqrt(2 pi)) for the dropout probability ``p``."""
    k = _SQRT_2PI * p / (1.0 - p)
    return k, k + _SQRT_2PI


def _pade_exp(x: float) -> float:
    """e^x, (2,2) Pade approximant (firmware.aids.exp_lag; the C's wg_pade)."""
    d = x * x + 12.0
    x = 6.0 * x
    return (d + x) / (d - x)


def tobit_ell(alpha: float, k: float, k2: float) -> float:
    """ell = (1 - p) phi(a) / (p + (1 - p) Q(a)), the censored update's gain factor, as the C computes it.

    ``k, k2`` from :func:`tobit_constants`; NaN for a^2 > TOBIT_A2_MAX (no update).
    Against the exact formula (tests/test_tobit.py, reference scipy.stats.norm), p = 0.02: relative
    error <= 3.0e-6 for |a| <= 3, 1.6e-4 for |a| <= 6, 2.8e-3 at the cut |a| = 8 (the Pade error
    raised to the 64th power), absolute <= 2.0e-6 (docs/akf.md section 9).
    """
    a2 = alpha * alpha
    if a2 > TOBIT_A2_MAX:  # the C: -a^2/128 < -0.5
        return math.nan
    e = _pade_exp(a2 * -0.0078125)
    for _ in range(6):
        e = e * e  # exp(-a^2/128)^64 = exp(-a^2/2)
    t = 1.0 / (1.0 + TOBIT_P * abs(alpha))
    b1, b2, b3, b4, b5 = TOBIT_B
    m = e * (((((b5 * t + b4) * t + b3) * t + b2) * t + b1) * t)  # sqrt(2 pi) Q(|a|)
    return e / (k2 - m if alpha < 0.0 else k + m)


def gate_threshold(prob: float, dof: int = 1) -> float:
    """Chi-square quantile used to gate the normalized innovation squared.

    scipy.stats.chi2.ppf(prob, dof) computes 2 gammaincinv(dof / 2, prob) for
    0 < prob < 1: that is taken from scipy.special, imported here (importing
    scipy.stats took two thirds of a ``wingguard run`` process's start-up);
    the same values bit for bit (tests/test_kf.py compares the two).
    """
    if 0.0 < prob < 1.0:
        from scipy.special import gammaincinv

        return float(2 * gammaincinv(dof / 2, prob))
    from scipy.stats import chi2

    return float(chi2.ppf(prob, dof))


def _joseph(P: list, c0: float, c1: float, c2: float, S: float, k0: float, k1: float, k2: float) -> list:
    """Joseph-form covariance update for a scalar measurement z = H x + v with H a unit row.

    .. math::

        P^+ = (I - K H) P (I - K H)^T + K R K^T = P - K c^T - c K^T + S K K^T

    with c = P H^T, S = H P H^T + R, K = c / S. Unlike (I - K H) P it stays
    symmetric positive semi-definite under rounding.
    """
    p00, p01, p02, p11, p12, p22 = P
    return [
        p00 - 2.0 * k0 * c0 + S * k0 * k0,
        p01 - k0 * c1 - c0 * k1 + S * k0 * k1,
        p02 - k0 * c2 - c0 * k2 + S * k0 * k2,
        p11 - 2.0 * k1 * c1 + S * k1 * k1,
        p12 - k1 * c2 - c1 * k2 + S * k1 * k2,
        p22 - 2.0 * k2 * c2 + S * k2 * k2,
    ]


@mypyc_attr(allow_interpreted_subclasses=True)  # subclassed by interpreted code (see wingguard/_compiled.py)
class KalmanFilter:
    """Kalman filter on X = [r, u, a] with range (and optional speed) updates.

    Parameters
    ----------
    T : float
        Sampling period, s.
    Q : array_like, shape (3, 3)
        Process noise covariance per step.
    R : float
        Range measurement variance, m^2.
    gate_prob : float or None
        Gate the range update at this chi-square(1) quantile of the NIS;
        None disables the gate.
    max_rejects : int
        After this many consecutive gated measurements the next one is
        accepted anyway, so a real jump cannot lock the filter out.
    use_input : bool
        Use the known relative acceleration ``c`` as a control input; the
        third state is then the unknown residual and ``a = x[2] + c``.
    use_speed : bool
        Fuse a relative speed measurement ``zu`` with variance ``R_u``.
    R_u : float
        Relative speed measurement variance, (m/s)^2.
    P0_diag : tuple
        Initial variances of u and a, set at the first measurement.
    censor_reach : float or None
        Ranger reach, m (the range at the echo timeout). When set, a step
        flagged ``timeout`` is a censored measurement, "z > reach", and gets
        the Tobit update of :meth:`_censored_update`; None treats a timeout
        as no measurement (the paper's filter).
    censor_half_tof : float
        Half the echo timeout, s: the reach is referred to the trigger time
        with the predicted range rate, like an echo (firmware.aids.refer_to_trigger).
    censor_dropout : float
        Probability that an echo is missing for another reason (dropout,
        out of the cone) with the leader within reach.
    input_var : float
        Variance of the known input's white error, (m/s^2)^2 (used if
        ``use_input``): c enters through G = [T^2/2, T, 0], so its error adds
        input_var G G^T to every step's process noise, unscaled by q_scale
        (0: c taken as exact, the former filter).
    range_walk : float
        Variance added to r each step, m^2, unscaled by q_scale (0: none):
        what integrating a speed measurement whose error is correlated over
        seconds costs the range, which a white R_u does not say.
    stale_input_var : float
        Variance of the leader's unknown acceleration, (m/s^2)^2, added as
        stale_input_var G G^T to a step's P when no speed measurement
        arrives (used if ``use_input`` and ``use_speed``: the radio aid is
        stale, so c holds only the own acceleration; 0: none).
    own_input_var : float (attribute)
        Variance of the white error of the input c just given (its own
        term), (m/s^2)^2, added as own_input_var G G' at the next step's
        prediction, which holds that c (used if ``use_input``; 0 at
        construction: the firmware sets it after each step,
        ``filter.own_input_noise``).
    input_jump : float
        kappa (used if ``use_input``): the prediction over the period just
        ended adds kappa (c_k - c_{k-1})^2 G G^T to its Q, unscaled, where
        c_{k-1} is the input it propagates with and c_k the one given now
        (0: none). A held input is wrong when the acceleration changes
        within the period (a leader that starts or ends a ramp), and its
        change is what the filter can see of that (docs/akf.md section 10.5).
    """

    name = "kf"

    def __init__(
        self,
        T: float,
        Q,
        R: float,
        *,
        gate_prob: float | None = 0.9999,
        max_rejects: int = 5,
        use_input: bool = False,
        use_speed: bool = False,
        R_u: float = 0.01,
        P0_diag: tuple[float, float] = (4.0, 4.0),
        censor_reach: float | None = None,
        censor_half_tof: float = 0.0,
        censor_dropout: float = 0.02,
        input_var: float = 0.0,
        range_walk: float = 0.0,
        input_jump: float = 0.0,
        stale_input_var: float = 0.0,
    ) -> None:
        Q = np.asarray(Q, dtype=float)
        if Q.shape != (3, 3):
            raise ValueError(f"Q must be 3x3, got shape {Q.shape}")
        self.T = float(T)
        self.h = 0.5 * self.T * self.T
        # plain floats: numpy scalars would make every step's arithmetic ~5x slower
        self.Q = tuple(float(Q[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
        self.R = float(R)
        self.R_u = float(R_u)
        self._input_var, self._range_walk = (float(input_var) if use_input else 0.0), float(range_walk)
        self._set_input_vector(self.h, self.T)
        self.input_jump = float(input_jump) if use_input else 0.0
        self.stale_input_var = float(stale_input_var) if (use_input and use_speed) else 0.0
        # (m/s^2)^2, the white error of the c held over the coming period, added as own_input_var G G' at the next
        # step; the firmware sets it each cycle after the step (filter.own_input_noise: the encoder noise over the
        # echo wait, firmware.aids.own_accel_noise_excess); 0: none
        self.own_input_var = 0.0
        # (var, cov, aa): the variance of the own-term error of c_out (the input a-hat adds to the residual) and its
        # covariance with the speed measurement's error (the same encoder reading), (m/s^2)^2 and m^2/s^3, and
        # whether a-hat's own variance takes them too (else only its covariances with r-hat and u-hat); the firmware
        # sets them each cycle before the step (filter.own_output_noise); None: the estimate's covariance is P
        self.out_noise: Any = None
        self.F: Any = None  # the Singer model's upper-triangular Phi (singer_setup); None: the CA model
        self.gate = math.inf if gate_prob is None else gate_threshold(gate_prob)
        self.max_rejects = int(max_rejects)
        self.use_input = use_input
        self.use_speed = use_speed
        self.P0_diag = P0_diag
        self.censor_reach: Any = None if censor_reach is None else float(censor_reach)
        self.censor_half_tof = float(censor_half_tof)
        self.censor_dropout = float(censor_dropout)
        self._tobit_k = tobit_constants(self.censor_dropout)
        self.reset()

    # -- state ----------------------------------------------------------
    def reset(self) -> None:
        """Forget everything; the next measurement initializes the filter."""
        self.initialized = False
        self.x = [math.nan, 0.0, 0.0]  # r (m), u (m/s), a or residual a (m/s^2)
        self.P = [0.0] * 6  # P00 P01 P02 P11 P12 P22
        self.c = 0.0  # m/s^2, known acceleration input of this step
        self.c_out = 0.0  # m/s^2, the known acceleration now (= c unless step() is given c_out)
        self.y = math.nan  # m, last range innovation
        self.S = math.nan  # m^2, last innovation variance
        self.nis = math.nan  # last normalized innovation squared
        self.rejected = False  # last range measurement gated out
        self.rejects = 0  # total gated range measurements
        self.censored = 0  # timeouts used as censored measurements
        self._consecutive = 0
        self.rejects_speed = 0  # total gated speed measurements
        self._consecutive_u = 0
        self.q_scale = 1.0  # s_k
        self._sQ_scale = math.nan  # s of the cached s * Q
        self._sQ = self.Q
        self.fading = 1.0  # lambda_k
        self.out_cov: Any = None  # (d02, d12, d22) the output's covariance adds to P (out_noise), None: none

    @property
    def estimate(self) -> tuple[float, float, float]:
        """(r, u, a) estimate: m, m/s, m/s^2."""
        r, u, a = self.x
        return (r, u, a + self.c_out) if self.use_input else (r, u, a)

    @property
    def variances(self) -> tuple[float, float, float]:
        """Marginal variances of (r, u, a) (of the estimate: with :attr:`out_cov` when set)."""
        P = self.P
        d = self.out_cov
        return (P[0], P[3], P[5]) if d is None else (P[0], P[3], P[5] + d[2])

    def output_P(self) -> list:
        """The estimate's covariance as P00 P01 P02 P11 P12 P22: P, plus :attr:`out_cov` when set."""
        d = self.out_cov
        if d is None:
            return self.P
        p00, p01, p02, p11, p12, p22 = self.P
        return [p00, p01, p02 + d[0], p11, p12 + d[1], p22 + d[2]]

    def covariance(self) -> np.ndarray:
        """Full 3x3 covariance of the estimate (allocates; not for the hot path)."""
        p00, p01, p02, p11, p12, p22 = self.output_P()
        return np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])

    def covariance_q(self) -> np.ndarray:
        """Process noise Q (unscaled) as a 3x3 array."""
        q00, q01, q02, q11, q12, q22 = self.Q
        return np.array([[q00, q01, q02], [q01, q11, q12], [q02, q12, q22]])

    def _initialize(self, z: float, zu: float | None) -> None:
        self.x = [z, zu if (zu is not None and self.use_speed) else 0.0, 0.0]
        var_u = self.R_u if (zu is not None and self.use_speed) else self.P0_diag[0]
        self.P = [self.R, 0.0, 0.0, var_u, 0.0, self.P0_diag[1]]
        self.initialized = True

    # -- recursion --------------------------------------------------------
    def step(self, z: float | None, c: float | None = None, zu: float | None = None,
             timeout: bool | None = None, c_out: float | None = None) -> None:
        """One cycle: predict, then update with whatever arrived.

        Parameters
        ----------
        z : float or None
            Range measurement, m; None when there was no echo.
        c : float or None
            Known relative acceleration now, m/s^2 (used if ``use_input``);
            the prediction uses the previous step's value, held over the period.
        zu : float or None
            Measured relative speed, m/s (used if ``use_speed``).
        timeout : bool or None
            The echo wait ran to its timeout (used if ``censor_reach`` is
            set); None means: whenever ``z`` is None.
        c_out : float or None
            The known acceleration at this instant, added to the residual in
            :attr:`estimate` when it differs from the ``c`` held over the next
            period (``filter.input_split``); None: ``c``.
        """
        c = c if (c is not None and self.use_input) else 0.0
        self.c_out = c_out if (c_out is not None and self.use_input) else c
        if not self.initialized:
            if z is None:
                return
            self._initialize(z, zu)
            self.c = c
            if self.out_noise is not None:
                self._output_cov(None)
            self._after_update(True)
            return
        self.predict(self.c)  # the known acceleration held over the last period
        # input errors that enter like c itself, through G = [T^2/2, T, 0]: the own term's encoder noise the firmware
        # gives for the c held over the period (own_input_var), the held input's, kappa (c_k - c_{k-1})^2
        # (input_jump), and with no fresh leader message (the speed aid is missing with it) the leader's unknown
        # acceleration (stale_input_var), c then holding the own acceleration only
        v = self.own_input_var  # set by the firmware for the c it held (filter.own_input_noise), 0 otherwise
        if self.input_jump:
            d = c - self.c
            v += self.input_jump * d * d
        if zu is None:
            v += self.stale_input_var
        if v:
            h, T = self._G  # G = [T^2/2, T, 0] (the Singer rows: their Gamma)
            P = self.P
            P[0] += v * h * h
            P[1] += v * h * T
            P[3] += v * T * T
        self.c = c
        updated = False
        if z is not None:
            # range update, inline (hot path): y = z - H x ; S = H P H' + R
            p00, p01, p02, p11, p12, p22 = self.P
            x0, x1, x2 = self.x
            y = z - x0
            S = p00 + self.R
            nis = y * y / S
            self.y, self.S, self.nis = y, S, nis
            if nis > self.gate and self._consecutive < self.max_rejects:
                self._consecutive += 1  # gated out as an outlier
                self.rejects += 1
                self.rejected = True
            else:
                self._consecutive = 0
                self.rejected = False
                updated = True
                # K = P H' / S ; x = x + K y  (H = e_0, so P H' is P's first column)
                k0, k1, k2 = p00 / S, p01 / S, p02 / S
                self.x = [x0 + k0 * y, x1 + k1 * y, x2 + k2 * y]
                self.P = _joseph(self.P, p00, p01, p02, S, k0, k1, k2)
        elif (self.censor_reach is not None and (timeout if timeout is not None else True)
              and (zu is not None or not self.use_speed)):
            # a radio-aided filter censors only with the radio fresh: without it (an outage) a timeout
            # is as likely the leader out of the cone in a turn as beyond reach (docs/akf.md section 9)
            self.rejected = False
            self.nis = math.nan
            updated = self._censored_update()
        k_u = None
        if zu is not None and self.use_speed:
            if self.out_noise is not None:
                P, n_rej = self.P, self.rejects_speed
                S = P[3] + self.R_u
                k_u = (P[1] / S, P[3] / S, P[4] / S)  # the speed update's gain P H' / S
            self._speed_update(zu, self.R_u)
            if self.out_noise is not None and self.rejects_speed != n_rej:
                k_u = None  # gated out: the speed's error did not enter
            updated = True
        if self.out_noise is not None:
            self._output_cov(k_u)
        self._after_update(updated)

    def _output_cov(self, k_u) -> None:
        r"""The estimate's covariance beyond P from c_out's own-term error d (filter.own_output_noise).

        a-hat = x2 + c_out, and c_out's own term and the speed measurement share one encoder reading, so
        d is correlated with the speed's error w (cov(d, w) = ``out_noise[1]``), which entered x through
        the speed update's gain K (``k_u``; None: no speed update this step):

        .. math:: \Delta P_{a a} = var(d) + 2 K_2 cov(d, w),\quad \Delta P_{u a} = K_1 cov(d, w),\quad
                  \Delta P_{r a} = K_0 cov(d, w)

        With ``out_noise[2]`` False, Delta P_aa = 0: a Q chosen on data that held d (the open-loop
        streams, the calibration) has matched a-hat's variance already, but no Q gives it the
        covariance with the speed's error (docs/akf.md section 14).
        """
        v, cw, aa = self.out_noise
        if k_u is None:
            self.out_cov = (0.0, 0.0, v if aa else 0.0)
        else:
            self.out_cov = (k_u[0] * cw, k_u[1] * cw, (v + 2.0 * k_u[2] * cw) if aa else 0.0)

    def _censored_update(self) -> bool:
        r"""Tobit update on an echo timeout: the measurement z = r + v exceeded the reach.

        With the prior r ~ N(m, P00), c = P H' and S = P00 + R, s = sqrt(S),
        the timeout is "z > b" (b the reach referred to the trigger) with
        probability Q = 1 - Phi(alpha), alpha = (b - m)/s, or a dropout
        (probability p) whatever the range. The posterior is the two-part
        mixture of the prior (dropout) and the Gaussian conditioned on
        z > b, moment-matched to one Gaussian:

        .. math::

            \ell = \frac{(1-p) \varphi(\alpha)}{p + (1-p) Q},\qquad
            x^+ = x + c \ell / s,\quad P^+ = P - c c^T \ell (\ell - \alpha) / S

        (the truncated normal's mean m + s lambda and variance
        S (1 - lambda (lambda - alpha)), lambda = phi/Q, mixed with the prior
        with weight w = (1-p)Q / (p + (1-p)Q); ell = w lambda). phi and Q
        are computed as the 8051 does (:func:`tobit_ell`: a rational tail
        approximation and a Pade exponential, absolute error <= 2e-6 at p = 0.02); the
        first two moments of the true posterior are tested against numerical
        integration. Ignoring the timeout instead biases r-hat low near the
        edge of reach, where the echoes that do come are the short ones.
        Returns True if the state moved (nothing for |alpha| > 8).
        """
        p00, p01, p02 = self.P[0], self.P[1], self.P[2]
        S = p00 + self.R
        s = math.sqrt(S)
        alpha = (self.censor_reach - self.x[1] * self.censor_half_tof - self.x[0]) / s
        ell = tobit_ell(alpha, *self._tobit_k)
        if ell != ell:
            return False
        self.censored += 1
        g = ell / s
        x0, x1, x2 = self.x
        self.x = [x0 + p00 * g, x1 + p01 * g, x2 + p02 * g]
        beta = ell * (ell - alpha) / S
        q00, q01, q02, q11, q12, q22 = self.P
        self.P = [q00 - beta * p00 * p00, q01 - beta * p00 * p01, q02 - beta * p00 * p02,
                  q11 - beta * p01 * p01, q12 - beta * p01 * p02, q22 - beta * p02 * p02]
        return True

    def _set_input_vector(self, g0: float, g1: float) -> None:
        """The input vector G = [g0, g1, 0] of a known acceleration held over the period ([T^2/2, T, 0]; a Singer
        row's Gamma) and the unscaled floor of Q_k it sets: input_var G G' + range_walk e0 e0'."""
        v = self._input_var
        self._G = (g0, g1)
        self.Q_input = (v * g0 * g0 + self._range_walk, v * g0 * g1, 0.0, v * g1 * g1, 0.0, 0.0)

    def predict(self, c: float = 0.0) -> None:
        """Time update with the known acceleration ``c`` (m/s^2) held over the period."""
        T, h = self.T, self.h
        x0, x1, x2 = self.x
        # x = Phi x + G c
        self.x = [x0 + T * x1 + h * (x2 + c), x1 + T * (x2 + c), x2]
        p00, p01, p02, p11, p12, p22 = self.P
        # A = Phi P
        a00 = p00 + T * p01 + h * p02
        a01 = p01 + T * p11 + h * p12
        a02 = p02 + T * p12 + h * p22
        a11 = p11 + T * p12
        a12 = p12 + T * p22
        # P = lambda * A Phi' + s * Q
        q = self._sQ if self._sQ_scale == self.q_scale else self._scale_q()
        lam = self.fading
        if lam == 1.0:
            self.P = [a00 + T * a01 + h * a02 + q[0], a01 + T * a02 + q[1], a02 + q[2],
                      a11 + T * a12 + q[3], a12 + q[4], p22 + q[5]]
        else:
            self.P = [lam * (a00 + T * a01 + h * a02) + q[0], lam * (a01 + T * a02) + q[1], lam * a02 + q[2],
                      lam * (a11 + T * a12) + q[3], lam * a12 + q[4], lam * p22 + q[5]]

    def _scale_q(self) -> tuple[float, ...]:
        """Cache s * Q for the current process-noise scale s."""
        s = self.q_scale
        self._sQ = tuple(s * q + f for q, f in zip(self.Q, self.Q_input))
        self._sQ_scale = s
        return self._sQ

    def _speed_update(self, z: float, R: float) -> None:
        """Update with a relative speed z = x[1] + v, v ~ N(0, R) (H = e_1), Joseph form."""
        p00, p01, p02, p11, p12, p22 = self.P
        c0, c1, c2 = p01, p11, p12  # P H'
        S = p11 + R
        y = z - self.x[1]
        if y * y / S > self.gate and self._consecutive_u < self.max_rejects:
            self._consecutive_u += 1  # gated out, like a range outlier
            self.rejects_speed += 1
            return
        self._consecutive_u = 0
        # K = P H' / S
        k0, k1, k2 = c0 / S, c1 / S, c2 / S
        x = self.x
        self.x = [x[0] + k0 * y, x[1] + k1 * y, x[2] + k2 * y]
        self.P = _joseph(self.P, c0, c1, c2, S, k0, k1, k2)

    # -- hooks for adaptive variants -------------------------------------
    def _after_update(self, updated: bool) -> None:
        """Called after each step's update; adaptive variants set next step's
        ``q_scale`` / ``fading`` here."""


class SingerKF(KalmanFilter):
    """The Kalman filter on a mean-reverting (Singer-type) model: a general upper-triangular Phi.

    Parameters
    ----------
    T : float
        Sampling period, s.
    Q : array_like, shape (3, 3)
        Process noise per step (from :func:`~wingguard.estimation.models.singer`).
    R : float
        Range measurement variance, m^2.
    Phi : array_like, shape (3, 3)
        Transition, upper triangular (from :func:`~wingguard.estimation.models.singer`).
    Gamma : array_like, shape (3,), optional
        Input vector of a known acceleration c held over the period (from
        :func:`~wingguard.estimation.models.singer_input`; used if ``use_input``:
        x = Phi x + Gamma c, and ``input_var`` adds input_var Gamma Gamma'); None: [T^2/2, T, 0].
    **kw
        As for :class:`KalmanFilter` (no speed; an input only with ``filter.range_own_input``).
    """

    name = "singer"

    def __init__(self, T: float, Q, R: float, *, Phi=None, Gamma=None, **kw) -> None:
        super().__init__(T, Q, R, **kw)
        singer_setup(self, Phi, Gamma)

    def predict(self, c: float = 0.0) -> None:
        """Time update x = Phi x + Gamma c, P = Phi P Phi' + s Q (:func:`singer_predict`)."""
        singer_predict(self, c)


def singer_setup(kf: KalmanFilter, Phi, Gamma) -> None:
    """Give ``kf`` the Singer model's transition ``Phi`` (3x3 upper triangular) and input vector ``Gamma``
    (None: [T^2/2, T, 0]); a function, not a method, so that :class:`SingerKF` and
    :class:`~wingguard.estimation.akf.SingerAKF` share it without multiple inheritance."""
    F = np.asarray(Phi, dtype=float)
    if F.shape != (3, 3) or F[1, 0] != 0.0 or F[2, 0] != 0.0 or F[2, 1] != 0.0:
        raise ValueError("Phi must be 3x3 upper triangular")
    kf.F = tuple(float(F[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    if Gamma is not None:
        g = np.asarray(Gamma, dtype=float)
        if g.shape != (3,) or g[2] != 0.0:
            raise ValueError("Gamma must be a 3-vector with Gamma[2] = 0 (c enters the speed)")
        kf._set_input_vector(float(g[0]), float(g[1]))


def singer_predict(kf: KalmanFilter, c: float = 0.0) -> None:
    """Time update x = Phi x + Gamma c, P = Phi P Phi' + s Q (Phi upper triangular; c = 0 without input)."""
    f00, f01, f02, f11, f12, f22 = kf.F
    x0, x1, x2 = kf.x
    if c:
        g0, g1 = kf._G
        kf.x = [f00 * x0 + f01 * x1 + f02 * x2 + g0 * c, f11 * x1 + f12 * x2 + g1 * c, f22 * x2]
    else:
        kf.x = [f00 * x0 + f01 * x1 + f02 * x2, f11 * x1 + f12 * x2, f22 * x2]
    p00, p01, p02, p11, p12, p22 = kf.P
    # A = Phi P (rows of Phi times the symmetric P)
    a00 = f00 * p00 + f01 * p01 + f02 * p02
    a01 = f00 * p01 + f01 * p11 + f02 * p12
    a02 = f00 * p02 + f01 * p12 + f02 * p22
    a12 = f11 * p12 + f12 * p22
    a22 = f22 * p22
    # P = A Phi' + s Q
    q = kf._sQ if kf._sQ_scale == kf.q_scale else kf._scale_q()
    kf.P = [a00 * f00 + a01 * f01 + a02 * f02 + q[0], a01 * f11 + a02 * f12 + q[1], a02 * f22 + q[2],
            (f11 * p11 + f12 * p12) * f11 + a12 * f12 + q[3], a12 * f22 + q[4], a22 * f22 + q[5]]
