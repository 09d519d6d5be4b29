"""Baselines for the filter benchmark: raw range, Sage-Husa, IMM, RTS reference."""

from __future__ import annotations

import math

import numpy as np

from .kf import KalmanFilter
from .models import input_matrix, transition

__all__ = ["RawRange", "SageHusaKF", "IMM", "rts_smooth"]


class RawRange:
    """The raw ultrasonic range, held over missing echoes; no speed or acceleration."""

    name = "raw"
    use_input = use_speed = False

    def __init__(self, R: float) -> None:
        self.R = R
        self.reset()

    def reset(self) -> None:
        self.r = math.nan
        self.nis = math.nan
        self.rejects = 0
        self.initialized = False

    def step(self, z: float | None, c: float | None = None, zu: float | None = None) -> None:
        if z is not None:
            self.r = z
            self.initialized = True

    @property
    def estimate(self) -> tuple[float, float, float]:
        return self.r, math.nan, math.nan

    @property
    def variances(self) -> tuple[float, float, float]:
        return self.R, math.inf, math.inf

    def covariance(self) -> np.ndarray:
        return np.diag([self.R, math.inf, math.inf])


class SageHusaKF(KalmanFilter):
    """Sage-Husa adaptive KF: the measurement noise R is estimated online.

    .. math::

        d_k = (1-b)/(1-b^{k+1}),\\quad
        \\hat R_k = (1-d_k)\\hat R_{k-1} + d_k (y_k^2 - H P_{k|k-1} H^T)

    (Sage & Husa 1969, with the usual fading weight b), floored at
    ``r_floor`` so that a run of small innovations cannot drive R negative.
    Outliers rejected by the gate do not enter the estimate; the estimate
    made from step k's innovation is used from step k+1 on.
    """

    name = "sage-husa"

    def __init__(self, T: float, Q, R: float, *, b: float = 0.98, r_floor: float = 0.05, **kf) -> None:
        self.b = float(b)
        self.r_floor = float(r_floor)
        super().__init__(T, Q, R, **kf)
        self._R0 = self.R

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "_R0"):
            self.R = self._R0
        self._k = 0

    def _after_update(self, updated: bool) -> None:
        # S = P00_prior + R, so y^2 - H P_{k|k-1} H' = y^2 - (S - R); the new R serves the next step
        if updated and not self.rejected and self.y == self.y:
            self._k += 1
            d = (1.0 - self.b) / (1.0 - self.b ** (self._k + 1))
            self.R = max(self.r_floor, (1.0 - d) * self.R + d * (self.y * self.y - (self.S - self.R)))


class IMM:
    """Interacting multiple models over constant-acceleration KFs of different Q.

    Standard IMM cycle (Bar-Shalom, Li & Kirubarajan 2001, ch. 11): mixing
    with the Markov transition matrix, model-matched filtering, mode
    probability update from the innovation likelihoods, combination.

    Parameters
    ----------
    filters : list of KalmanFilter
        One per model (same state, different Q).
    transition_matrix : array_like
        pi[i, j] = P(model j at k | model i at k-1).
    """

    name = "imm"

    def __init__(self, filters: list[KalmanFilter], transition_matrix) -> None:
        self.filters = filters
        self.pi = np.asarray(transition_matrix, dtype=float)
        self.use_input = filters[0].use_input
        self.use_speed = filters[0].use_speed
        self.reset()

    def reset(self) -> None:
        for f in self.filters:
            f.reset()
        n = len(self.filters)
        self.mu = np.full(n, 1.0 / n)
        self.initialized = False
        self.nis = math.nan
        self.x = np.full(3, math.nan)
        self.Pc = np.eye(3)

    @property
    def rejects(self) -> int:
        return self.filters[0].rejects

    @rejects.setter
    def rejects(self, value: int) -> None:
        # the firmware carries the run's count over a track restart (reset() zeroes every model's)
        for f in self.filters:
            f.rejects = value

    def step(self, z: float | None, c: float | None = None, zu: float | None = None) -> None:
        fs = self.filters
        if not self.initialized:
            for f in fs:
                f.step(z, c, zu)
            self.initialized = fs[0].initialized
            if self.initialized:
                self._combine()
            return
        # mixing: c_j = sum_i pi_ij mu_i ; mu_{i|j} = pi_ij mu_i / c_j
        cbar = self.pi.T @ self.mu
        mix = (self.pi * self.mu[:, None]) / cbar[None, :]
        xs = [np.array(f.x) for f in fs]
        Ps = [f.covariance() for f in fs]
        for j, f in enumerate(fs):
            x0 = sum(mix[i, j] * xs[i] for i in range(len(fs)))
            P0 = sum(mix[i, j] * (Ps[i] + np.outer(xs[i] - x0, xs[i] - x0)) for i in range(len(fs)))
            f.x = list(x0)
            f.P = [P0[0, 0], P0[0, 1], P0[0, 2], P0[1, 1], P0[1, 2], P0[2, 2]]
        # model-matched filtering and likelihoods
        lik = np.ones(len(fs))
        for j, f in enumerate(fs):
            f.step(z, c, zu)
            if z is not None and not f.rejected:
                lik[j] = math.exp(-0.5 * f.y * f.y / f.S) / math.sqrt(2.0 * math.pi * f.S)
        mu = lik * cbar
        s = mu.sum()
        self.mu = mu / s if s > 0.0 and np.isfinite(s) else cbar
        self.nis = fs[int(np.argmax(self.mu))].nis if z is not None else math.nan
        self._combine()

    def _combine(self) -> None:
        xs = [np.array(f.x) for f in self.filters]
        x = sum(m * xi for m, xi in zip(self.mu, xs))
        self.Pc = sum(m * (f.covariance() + np.outer(xi - x, xi - x)) for m, f, xi in zip(self.mu, self.filters, xs))
        self.x = x

    @property
    def estimate(self) -> tuple[float, float, float]:
        c = self.filters[0].c if self.use_input else 0.0
        return float(self.x[0]), float(self.x[1]), float(self.x[2] + c)

    @property
    def variances(self) -> tuple[float, float, float]:
        return float(self.Pc[0, 0]), float(self.Pc[1, 1]), float(self.Pc[2, 2])

    def covariance(self) -> np.ndarray:
        return self.Pc


def rts_smooth(kf: KalmanFilter, z, c, zu) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel smoother over a whole stream (non-causal reference).

    Runs ``kf`` forward, then
    :math:`C_k = P_{k|k}\\Phi^T P_{k+1|k}^{-1}`,
    :math:`x_{k|N} = x_{k|k} + C_k (x_{k+1|N} - x_{k+1|k})`,
    :math:`P_{k|N} = P_{k|k} + C_k (P_{k+1|N} - P_{k+1|k}) C_k^T`.

    Returns the smoothed estimates (n, 3) with a = x[2] + c when the filter
    uses the input, and the smoothed covariances (n, 3, 3).
    """
    n = len(z)
    F = transition(kf.T)
    G = input_matrix(kf.T)
    xf = np.full((n, 3), np.nan)
    Pf = np.zeros((n, 3, 3))
    xp = np.full((n, 3), np.nan)
    Pp = np.zeros((n, 3, 3))
    cs = np.zeros(n)
    kf.reset()
    for k in range(n):
        was = kf.initialized
        if was:
            xp[k] = F @ np.array(kf.x) + G * kf.c
        zk = None if math.isnan(z[k]) else float(z[k])
        ck = None if math.isnan(c[k]) else float(c[k])
        uk = None if math.isnan(zu[k]) else float(zu[k])
        kf.step(zk, ck, uk)
        if not kf.initialized:
            continue
        if was:
            Pp[k] = F @ Pf[k - 1] @ F.T + kf.q_scale * kf.covariance_q()
        xf[k] = kf.x
        Pf[k] = kf.covariance()
        cs[k] = kf.c
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(n - 2, -1, -1):
        if np.isnan(xf[k, 0]) or np.isnan(xp[k + 1, 0]):
            continue
        C = Pf[k] @ F.T @ np.linalg.inv(Pp[k + 1])
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T
    out = xs.copy()
    if kf.use_input:
        out[:, 2] += cs
    return out, Ps
