"""The paper's Adaptive Kalman Filter: a KF plus an adaptive transversal weight layer.

The weight layer (paper, "Weight Prediction" .. "Covariance Update for
Weights") treats the KF's own estimates as the desired signal of an
order-M transversal filter with weight vector W (shared by the three state
components, so that B_k is the M x 3 matrix whose row j is
X_{k-j|k-j}^T):

.. math::

    \\hat W_{k|k-1} &= \\hat W_{k-1|k-1},\\qquad
    P^w_{k|k-1} = P^w_{k-1} / \\lambda \\\\
    \\nu_k &= \\hat X_{k|k} - B_k^T \\hat W_{k|k-1} \\\\
    K^w_k &= P^w_{k|k-1} B_k (B_k^T P^w_{k|k-1} B_k + \\xi_{min} I)^{-1} \\\\
    \\hat W_{k|k} &= \\hat W_{k|k-1} + K^w_k \\nu_k \\\\
    P^w_k &= P^w_{k|k-1} - K^w_k B_k^T P^w_{k|k-1}

With lambda = 1 this is the paper's recursion exactly; lambda < 1 is the
forgetting factor that keeps the layer adapting (with lambda = 1 the
weight covariance collapses and the layer freezes; docs/akf.md shows it).

Because xi_min I is diagonal, the 3-vector update is computed as three
sequential scalar updates, which is algebraically identical to the batch
form above (and tested against it) and avoids a 3x3 inverse per step.

How the layer feeds back into the primary filter is the paper's open
question; ``coupling`` selects one reading (see docs/akf.md for the
ablation that chose the default):

``none``     the layer runs but nothing is fed back (equals the KF).
``output``   the layer's output y_k = B_k^T W_{k|k} is reported as the estimate.
``qscale``   its normalized innovation detects maneuvers and scales Q.
``fading``   the same detector sets a fading factor on Phi P Phi^T.
``predict``  the layer's one-step prediction B_{k+1}^T W is blended into
             the primary filter's state prediction.
"""

from __future__ import annotations

import math
from typing import Any

from .kf import KalmanFilter, singer_predict, singer_setup

__all__ = ["WeightLayer", "AdaptiveKalmanFilter", "COUPLINGS"]

COUPLINGS = ("none", "output", "qscale", "fading", "predict")
# the default coupling, as a name: mypyc 2.5 fails building a text signature for this __init__ (its **kf comes
# out positional); a default that is not a literal makes it leave the signature out
_QSCALE = COUPLINGS[2]
# the packed hot-path state (_after_update_fast): B (3), W (3), P^w (6), nu-bar, E[nu^2], nu, eps; and its constants
_Packed = tuple[float, float, float, float, float, float, float, float, float, float, float, float, float, float, float,
                float]
_Consts = tuple[float, float, float, float, float, float, float, float, float]


class WeightLayer:
    """Adaptive transversal filter over the last M state estimates.

    Parameters
    ----------
    order : int
        M, the number of past estimates in B_k.
    xi_min : float
        Minimum mean-square error added to B^T P^w B.
    forgetting : float
        lambda in (0, 1]; 1 is the paper's recursion.
    p0 : float
        Initial weight covariance P^w_0 = p0 I.
    dim : int
        Components of the state vector that are regressed.
    p_max : float
        Forgetting divides P^w by lambda only while trace(P^w) < p_max;
        without that bound a stationary formation (no excitation) winds
        P^w up geometrically until it overflows.
    """

    def __init__(self, order: int = 3, xi_min: float = 1e-3, forgetting: float = 1.0,
                 p0: float = 1.0, dim: int = 3, p_max: float = 1e4) -> None:
        self.M = int(order)
        self.xi = float(xi_min)
        self.lam = float(forgetting)
        self.dim = int(dim)
        self.p0 = float(p0)
        self.p_max = float(p_max)  # trace(P^w) above which forgetting pauses (no wind-up)
        self.reset()

    def reset(self) -> None:
        """Initial weights: persistence (w_1 = 1), P^w = p0 I, empty history."""
        M = self.M
        self.w = [1.0] + [0.0] * (M - 1)
        p0 = self.p0
        # M = 3 keeps the six unique entries of P^w flat (hot path); other M a nested list
        self._P: Any = (p0, 0.0, 0.0, p0, 0.0, p0) if M == 3 else [[p0 if i == j else 0.0 for j in range(M)] for i in range(M)]
        self.hist: list[tuple[float, ...]] = []  # most recent first
        self._B: list[tuple[float, ...]] | None = None  # B_k of the last update
        self.nu = (0.0,) * self.dim  # weight innovation nu_k
        self.eps = math.nan  # nu^T (B^T P^w B + xi I)^-1 nu

    @property
    def Pw(self) -> list[list[float]]:
        """The weight covariance P^w as an M x M nested list."""
        if self.M == 3:
            p00, p01, p02, p11, p12, p22 = self._P
            return [[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]]
        return [row[:] for row in self._P]

    @property
    def ready(self) -> bool:
        """True once B_k holds M past estimates."""
        return len(self.hist) == self.M

    def update(self, xhat) -> float:
        """Run one weight-layer step on X_{k|k}; returns the normalized innovation.

        Returns NaN while the history is still filling.
        """
        x = (xhat[0],) if self.dim == 1 else tuple(xhat[: self.dim])
        hist = self.hist
        if len(hist) < self.M:
            hist.insert(0, x)
            return math.nan
        eps = self._update_m3(x) if self.M == 3 else self._update_generic(x)
        self._B = hist[:]  # B_k, kept for output()
        hist.insert(0, x)
        hist.pop()
        self.eps = eps
        return eps

    def _update_generic(self, x: tuple) -> float:
        M, w, Pw, hist = self.M, self.w, self._P, self.hist
        if self.lam != 1.0 and sum(Pw[i][i] for i in range(M)) < self.p_max:
            inv = 1.0 / self.lam
            for row in Pw:
                for j in range(M):
                    row[j] *= inv
        # nu = X - B^T W_{k|k-1}  (reported with the prior weights)
        self.nu = tuple(x[i] - sum(hist[j][i] * w[j] for j in range(M)) for i in range(self.dim))
        eps = 0.0
        for i in range(self.dim):
            b = [hist[j][i] for j in range(M)]
            Pb = [sum(Pw[r][j] * b[j] for j in range(M)) for r in range(M)]
            s = sum(b[j] * Pb[j] for j in range(M)) + self.xi  # b' P b + xi
            nu = x[i] - sum(b[j] * w[j] for j in range(M))
            eps += nu * nu / s
            k = [p / s for p in Pb]  # K = P b / s
            for j in range(M):
                w[j] += k[j] * nu  # W = W + K nu
            for r in range(M):  # P = P - K b' P  (P symmetric: b'P = (Pb)')
                kr, row = k[r], Pw[r]
                for j in range(M):
                    row[j] -= kr * Pb[j]
        return eps

    def _update_m3(self, x: tuple) -> float:
        """The same recursion unrolled for M = 3 (the hot path); P^w kept symmetric."""
        h0, h1, h2 = self.hist
        w0, w1, w2 = self.w
        p00, p01, p02, p11, p12, p22 = self._P
        if self.lam != 1.0 and p00 + p11 + p22 < self.p_max:  # P^w_{k|k-1} = P^w_{k-1} / lambda
            il = 1.0 / self.lam
            p00, p01, p02, p11, p12, p22 = p00 * il, p01 * il, p02 * il, p11 * il, p12 * il, p22 * il
        xi = self.xi
        if self.dim == 1:  # the range-only layer: B_k = [r_{k-1}, r_{k-2}, r_{k-3}]
            b0, b1, b2 = h0[0], h1[0], h2[0]
            nu = x[0] - (b0 * w0 + b1 * w1 + b2 * w2)
            self.nu = (nu,)
            g0 = p00 * b0 + p01 * b1 + p02 * b2
            g1 = p01 * b0 + p11 * b1 + p12 * b2
            g2 = p02 * b0 + p12 * b1 + p22 * b2
            s = b0 * g0 + b1 * g1 + b2 * g2 + xi
            k0, k1, k2 = g0 / s, g1 / s, g2 / s
            self.w = [w0 + k0 * nu, w1 + k1 * nu, w2 + k2 * nu]
            self._P = (p00 - k0 * g0, p01 - k0 * g1, p02 - k0 * g2, p11 - k1 * g1, p12 - k1 * g2, p22 - k2 * g2)
            return nu * nu / s
        # nu = X - B^T W_{k|k-1}  (reported with the prior weights)
        self.nu = tuple(x[i] - (h0[i] * w0 + h1[i] * w1 + h2[i] * w2) for i in range(self.dim))
        eps = 0.0
        for i in range(self.dim):
            b0, b1, b2 = h0[i], h1[i], h2[i]
            # g = P b ; s = b' P b + xi ; K = g / s
            g0 = p00 * b0 + p01 * b1 + p02 * b2
            g1 = p01 * b0 + p11 * b1 + p12 * b2
            g2 = p02 * b0 + p12 * b1 + p22 * b2
            s = b0 * g0 + b1 * g1 + b2 * g2 + xi
            nu = x[i] - (b0 * w0 + b1 * w1 + b2 * w2)
            eps += nu * nu / s
            k0, k1, k2 = g0 / s, g1 / s, g2 / s
            # W = W + K nu ; P = P - K g'
            w0, w1, w2 = w0 + k0 * nu, w1 + k1 * nu, w2 + k2 * nu
            p00, p01, p02 = p00 - k0 * g0, p01 - k0 * g1, p02 - k0 * g2
            p11, p12, p22 = p11 - k1 * g1, p12 - k1 * g2, p22 - k2 * g2
        self.w = [w0, w1, w2]
        self._P = (p00, p01, p02, p11, p12, p22)
        return eps

    def output(self) -> tuple[float, ...]:
        """y_k = B_k^T W_{k|k}: the layer's reconstruction of X_{k|k}."""
        B = self._B
        if B is None:
            return self.hist[0]
        return tuple(sum(B[j][i] * self.w[j] for j in range(self.M)) for i in range(self.dim))

    def predict_next(self) -> tuple[float, ...]:
        """B_{k+1}^T W_{k|k}: the layer's prediction of X_{k+1|k+1}."""
        h = self.hist
        return tuple(sum(h[j][i] * self.w[j] for j in range(self.M)) for i in range(self.dim))


class AdaptiveKalmanFilter(KalmanFilter):
    """KF + weight layer, coupled back by ``coupling`` (see module docstring).

    Parameters
    ----------
    coupling : str
        One of ``COUPLINGS``.
    order, xi_min, forgetting : see :class:`WeightLayer`.
    s_min, s_max : float
        Range of the process-noise scale (``qscale``) or fading factor
        (``fading``, where the lower end is 1).
    memory : float
        Time constant of the detector's running mean of the normalized
        weight innovation, s.
    rise : float
        Detector ratio at which the scale reaches s_max.
    blend : float
        Weight of the layer's prediction in ``predict`` coupling.
    **kf : passed to :class:`KalmanFilter`.
    """

    name = "akf"

    def __init__(self, T: float, Q, R: float, *, coupling: str = _QSCALE, order: int = 3,
                 xi_min: float = 1e-3, forgetting: float = 0.98, s_min: float = 0.1,
                 s_max: float = 1.0, memory: float = 10.0, rise: float = 4.0,
                 window: float = 1.0, detector: str = "smoothed", fade_max: float = 1.3,
                 blend: float = 0.3, layer_states: int = 3, **kf) -> None:
        if coupling not in COUPLINGS:
            raise ValueError(f"coupling must be one of {COUPLINGS}, got {coupling!r}")
        if detector not in ("smoothed", "raw"):
            raise ValueError(f"detector must be 'smoothed' or 'raw', got {detector!r}")
        self.coupling = coupling
        self.detector = detector
        if layer_states not in (1, 3):
            raise ValueError(f"layer_states must be 1 (range only) or 3 (full state), got {layer_states}")
        self._layer = WeightLayer(order, xi_min, forgetting, dim=layer_states)
        self._fast = (order == 3 and layer_states == 1 and detector == "smoothed" and coupling == "qscale")
        self.s_min, self.s_max = float(s_min), float(s_max)
        self.fade_max = float(fade_max)
        self.alpha = min(1.0, T / memory)  # long-memory mean weight
        self.beta = min(1.0, T / window)  # detection window weight
        self._var_gain = self.beta / (2.0 - self.beta)  # var(EWMA) / var(input) for white input
        self.rise = float(rise)
        self._slope = (self.s_max - self.s_min) / (self.rise - 1.0)
        L = self._layer
        self._consts: _Consts = (1.0 / L.lam, L.p_max if L.lam != 1.0 else -1.0, L.xi, self.beta, self.alpha,
                        self._var_gain, self.s_min, self.s_max, self._slope)
        self.blend = float(blend)
        super().__init__(T, Q, R, **kf)
        self._output = coupling == "output"

    def reset(self) -> None:
        super().reset()
        self._st: Any = None  # packed hot-path state (see _after_update_fast)
        self._layer.reset()
        self.eps_mean = math.nan  # long-memory mean of the normalized innovation (raw detector)
        n = self._layer.dim
        self._nu_bar = [0.0] * n  # EWMA of the signed weight innovation
        self._nu_sq = [math.nan] * n  # long-memory mean of nu^2 per component
        self.ratio = 1.0  # detector statistic, about 1 without a maneuver
        if self.coupling in ("qscale", "fading"):
            self.q_scale = self.s_min  # both start from the quiet-flight Q

    @property
    def layer(self) -> WeightLayer:
        """The weight layer, brought up to date with the packed hot-path state."""
        st = self._st
        if st is not None:
            L = self._layer
            b0, b1, b2, w0, w1, w2, p00, p01, p02, p11, p12, p22, nb, m, nu, eps = st
            L.hist = [(b0,), (b1,), (b2,)]
            L.w = [w0, w1, w2]
            L._P = (p00, p01, p02, p11, p12, p22)
            L.nu, L.eps = (nu,), eps
            self._nu_bar[0], self._nu_sq[0] = nb, m
        return self._layer

    @property
    def estimate(self) -> tuple[float, float, float]:
        if self._output and self.layer.ready:
            y = self.layer.output()
            r, u, a = (y[0], self.x[1], self.x[2]) if len(y) == 1 else y
            return (r, u, a + self.c_out) if self.use_input else (r, u, a)
        r, u, a = self.x  # KalmanFilter.estimate
        return (r, u, a + self.c_out) if self.use_input else (r, u, a)

    def _after_update(self, updated: bool) -> None:
        if self._st is not None:
            self._after_update_fast()
            return
        if self._fast and len(self._layer.hist) == 3:
            L = self._layer
            (b0,), (b1,), (b2,) = L.hist
            self._st = (b0, b1, b2, *L.w, *L._P, self._nu_bar[0], self._nu_sq[0], L.nu[0], L.eps)
            self._after_update_fast()
            return
        layer = self.layer
        eps = layer.update(self.x)
        if eps != eps:  # NaN: history still filling
            pass
        elif self.detector == "raw":
            self.ratio = self._detect_raw(eps)
        elif layer.dim == 1:  # _detect_smoothed for one component, inlined (hot path)
            nu = layer.nu[0]
            nb = self._nu_bar[0] + self.beta * (nu - self._nu_bar[0])
            self._nu_bar[0] = nb
            m = self._nu_sq[0]
            m = nu * nu if m != m else m + self.alpha * (nu * nu - m)
            self._nu_sq[0] = m
            self.ratio = nb * nb / (self._var_gain * m) if m > 0.0 else 0.0
        else:
            self.ratio = self._detect_smoothed()
        # set next step's Q scale / fading factor from the detector
        coupling = self.coupling
        if coupling == "qscale":
            # s rises linearly from s_min at ratio 1 to s_max at ratio `rise`
            q = self.s_min + self._slope * (self.ratio - 1.0)
            self.q_scale = self.s_min if q < self.s_min else (self.s_max if q > self.s_max else q)
        elif coupling == "fading":
            if not updated:
                self.fading = 1.0  # no measurement, no evidence: never inflate P geometrically in a gap
                return
            f = (self.ratio - 1.0) / (self.rise - 1.0)
            f = 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)
            self.fading = 1.0 + (self.fade_max - 1.0) * f

    def _after_update_fast(self) -> None:
        """The default configuration (range-only layer, M = 3, smoothed detector, Q scaling)
        with WeightLayer._update_m3 and the detector inlined on one packed state tuple:
        the per-cycle hot path. Tested bit for bit against the general path."""
        st: _Packed = self._st  # typed: compiled, the floats unpack unboxed
        b0, b1, b2, w0, w1, w2, p00, p01, p02, p11, p12, p22, nb, m, _, _ = st
        il, p_max, xi, beta, alpha, g, s_min, s_max, slope = self._consts
        if p00 + p11 + p22 < p_max:  # P^w_{k|k-1} = P^w_{k-1} / lambda
            p00, p01, p02, p11, p12, p22 = p00 * il, p01 * il, p02 * il, p11 * il, p12 * il, p22 * il
        r = self.x[0]
        nu = r - (b0 * w0 + b1 * w1 + b2 * w2)  # nu = X - B' W
        g0 = p00 * b0 + p01 * b1 + p02 * b2  # g = P B
        g1 = p01 * b0 + p11 * b1 + p12 * b2
        g2 = p02 * b0 + p12 * b1 + p22 * b2
        s = b0 * g0 + b1 * g1 + b2 * g2 + xi  # B' P B + xi
        k0, k1, k2 = g0 / s, g1 / s, g2 / s  # K = P B / s
        # smoothed detector
        nb = nb + beta * (nu - nb)
        m = nu * nu if m != m else m + alpha * (nu * nu - m)
        ratio = nb * nb / (g * m) if m > 0.0 else 0.0
        # W = W + K nu ; P = P - K (P B)' ; B <- [r, b0, b1]
        self._st = (r, b0, b1, w0 + k0 * nu, w1 + k1 * nu, w2 + k2 * nu,
                    p00 - k0 * g0, p01 - k0 * g1, p02 - k0 * g2, p11 - k1 * g1, p12 - k1 * g2, p22 - k2 * g2,
                    nb, m, nu, nu * nu / s)
        self.ratio = ratio
        q = s_min + slope * (ratio - 1.0)  # next step's Q scale
        self.q_scale = s_min if q < s_min else (s_max if q > s_max else q)

    def _detect_raw(self, eps: float) -> float:
        """The paper-literal statistic: this step's normalized weight innovation over its mean."""
        m = self.eps_mean
        if m != m:
            self.eps_mean = eps
            return 1.0
        self.eps_mean = m + self.alpha * (eps - m)
        return eps / m if m > 0.0 else 1.0

    def _detect_smoothed(self) -> float:
        """Smoothed statistic: a maneuver makes the weight innovations persist in sign, noise does not.

        d = mean_i nubar_i^2 / (g E[nu_i^2]) is about 1 on white innovations,
        with nubar the EWMA of nu over the detection window and g its
        variance reduction for white input.
        """
        a, b, g = self.alpha, self.beta, self._var_gain
        nu_bar, nu_sq = self._nu_bar, self._nu_sq
        d = 0.0
        for i, nu in enumerate(self.layer.nu):
            nb = nu_bar[i] + b * (nu - nu_bar[i])
            nu_bar[i] = nb
            m = nu_sq[i]
            m = nu * nu if m != m else m + a * (nu * nu - m)
            nu_sq[i] = m
            d += nb * nb / (g * m) if m > 0.0 else 0.0
        return d / len(nu_bar)

    def predict(self, c: float = 0.0) -> None:
        if self.coupling == "predict" and self.layer.ready:
            prior = self.layer.predict_next()
            self._base_predict(c)
            b = self.blend  # blend the components the layer regresses (r, or r, u, a)
            self.x = [(1.0 - b) * xi + b * pi for xi, pi in zip(self.x, prior)] + self.x[len(prior):]
            return
        self._base_predict(c)

    def _base_predict(self, c: float) -> None:
        """The primary filter's time update: the CA model's (:class:`SingerAKF`: the Singer model's)."""
        KalmanFilter.predict(self, c)


class SingerAKF(AdaptiveKalmanFilter):
    """The paper's adaptive layer on the mean-reverting base model (:class:`~wingguard.estimation.kf.SingerKF`).

    The weight layer and its Q-scaling coupling are :class:`AdaptiveKalmanFilter`'s;
    only the primary filter's transition is the Singer model's (pass ``Phi=``).
    """

    name = "akf-singer"

    def __init__(self, T: float, Q, R: float, *, Phi=None, Gamma=None, **kw) -> None:
        super().__init__(T, Q, R, **kw)
        singer_setup(self, Phi, Gamma)

    def _base_predict(self, c: float) -> None:
        singer_predict(self, c)
