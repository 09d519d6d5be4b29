"""The firmware's AKF re-run in float32, operation for operation.

It executes the C's arithmetic (``firmware/c/wg_akf.c``: the constants of
:func:`~wingguard.mcu.params.firmware_params`, the same expressions in the
same order, reciprocal-multiply for the gains) on float32 numbers of one
of two kinds:

* ``sdcc=True``: :class:`Sdcc32`, whose + - * / are SDCC's mcs51 float
  routines bit for bit (:mod:`.sdccfloat`): the re-run must equal the 8051
  exactly, which checks the C port operation by operation;
* ``sdcc=False``: numpy float32 (IEEE round-to-nearest): its distance to
  the float64 reference is what float32 itself costs the algorithm.

Python's operator precedence and left-to-right evaluation are C's, so the
expressions below are the C's, character for character where possible.
"""

from __future__ import annotations

import math

import numpy as np

from .params import FirmwareParams
from .sdccfloat import fsadd, fsdiv, fsmul, fssub
from .vectors import CycleVectors

__all__ = ["Sdcc32", "akf_float32"]


class Sdcc32:
    """A float32 whose arithmetic is SDCC's (see :mod:`.sdccfloat`)."""

    __slots__ = ("v",)

    def __init__(self, v) -> None:
        self.v = np.float32(v.v if isinstance(v, Sdcc32) else v)

    @staticmethod
    def _f(o) -> np.float32:
        return o.v if isinstance(o, Sdcc32) else np.float32(o)

    def __add__(self, o): return Sdcc32(fsadd(self.v, self._f(o)))
    def __radd__(self, o): return Sdcc32(fsadd(self._f(o), self.v))
    def __sub__(self, o): return Sdcc32(fssub(self.v, self._f(o)))
    def __rsub__(self, o): return Sdcc32(fssub(self._f(o), self.v))
    def __mul__(self, o): return Sdcc32(fsmul(self.v, self._f(o)))
    def __rmul__(self, o): return Sdcc32(fsmul(self._f(o), self.v))
    def __truediv__(self, o): return Sdcc32(fsdiv(self.v, self._f(o)))
    def __rtruediv__(self, o): return Sdcc32(fsdiv(self._f(o), self.v))
    def __neg__(self): return Sdcc32(-self.v)
    def __lt__(self, o): return bool(self.v < self._f(o))
    def __le__(self, o): return bool(self.v <= self._f(o))
    def __gt__(self, o): return bool(self.v > self._f(o))
    def __ge__(self, o): return bool(self.v >= self._f(o))
    def __float__(self): return float(self.v)
    def __repr__(self): return f"Sdcc32({self.v!r})"


def akf_float32(params: FirmwareParams, vec: CycleVectors, sdcc: bool = True) -> dict[str, np.ndarray]:
    """r, u, a, var_r, q_scale, validity and gating per cycle, as the firmware computes them."""
    F = Sdcc32 if sdcc else np.float32
    d = params.defines

    def const(name: str):
        return F(float(d[name].rstrip("fUL")))

    T, H, R, RU, GATE = (const(k) for k in ("WG_T", "WG_H", "WG_R", "WG_R_U", "WG_GATE"))
    Q00, Q01, Q02, Q11, Q12, Q22 = (const(f"WG_Q{i}") for i in ("00", "01", "02", "11", "12", "22"))
    IL, PMAX, XI, BETA, ALPHA, G = (const(k) for k in ("WG_INV_LAMBDA", "WG_P_MAX", "WG_XI", "WG_BETA",
                                                     "WG_ALPHA", "WG_VAR_GAIN"))
    SMIN, SMAX, SLOPE, P0_U, P0_A, LP0 = (const(k) for k in ("WG_S_MIN", "WG_S_MAX", "WG_SLOPE", "WG_P0_U",
                                                           "WG_P0_A", "WG_LAYER_P0"))
    use_input, use_speed, max_rej = d["WG_USE_INPUT"] == "1", d["WG_USE_SPEED"] == "1", int(d["WG_MAX_REJECTS"])
    censor = d.get("WG_CENSOR") == "1"
    if censor:
        REACH, HALF, TP, TK, TK2 = (const(k) for k in ("WG_CENSOR_REACH", "WG_CENSOR_HALF_TOF", "WG_TOBIT_P",
                                                     "WG_TOBIT_K", "WG_TOBIT_K2"))
        TB = [const(f"WG_TOBIT_B{i}") for i in range(1, 6)]
    stale = d.get("WG_STALE_VAR") == "1" and use_speed
    if stale:
        SV_HH, SV_HT, SV_TT = (const(k) for k in ("WG_SV_HH", "WG_SV_HT", "WG_SV_TT"))
    # the calibrated inputs (docs/akf.md section 10.4): a-hat with c at the trigger, R_u per cycle, input_jump
    c_out_on = d.get("WG_C_OUT") == "1" and use_input and vec.stream.c_out is not None
    bearing = d.get("WG_BEARING") == "1"
    jump = d.get("WG_JUMP") == "1"
    if jump:
        KJ, KSV = const("WG_JUMP_K"), const("WG_SV")
    zero, one, two = F(0.0), F(1.0), F(2.0)
    s, n = vec.stream, len(vec)
    out = {k: np.full(n, math.nan, dtype=np.float32) for k in ("r", "u", "a", "var_r", "q_scale")}
    out["valid"] = np.zeros(n, dtype=np.int64)
    out["rejected"] = np.zeros(n, dtype=np.int64)
    out["rejected_u"] = np.zeros(n, dtype=np.int64)

    st = dict(x0=zero, x1=zero, x2=zero, p00=zero, p01=zero, p02=zero, p11=zero, p12=zero, p22=zero,
              c=zero, q_scale=SMIN, ratio=one, b0=zero, b1=zero, b2=zero, w0=one, w1=zero, w2=zero,
              nb=zero, m=zero,
              **{f"q{ij}": const(f"WG_LAYER_P0_{ij}") for ij in ("00", "01", "02", "11", "12", "22")})
    m_valid, hist, initialized, consecutive, consecutive_u = False, 0, False, 0, 0

    def joseph(c0, c1, c2, S, y):
        # wg_akf.c: joseph()
        iS = one / S
        k0, k1, k2 = c0 * iS, c1 * iS, c2 * iS
        st["x0"] = st["x0"] + k0 * y
        st["x1"] = st["x1"] + k1 * y
        st["x2"] = st["x2"] + k2 * y
        st["p00"] = st["p00"] - k0 * c0 - c0 * k0 + S * k0 * k0
        st["p01"] = st["p01"] - k0 * c1 - c0 * k1 + S * k0 * k1
        st["p02"] = st["p02"] - k0 * c2 - c0 * k2 + S * k0 * k2
        st["p11"] = st["p11"] - k1 * c1 - c1 * k1 + S * k1 * k1
        st["p12"] = st["p12"] - k1 * c2 - c1 * k2 + S * k1 * k2
        st["p22"] = st["p22"] - k2 * c2 - c2 * k2 + S * k2 * k2

    def root(x):
        # wg_control.c: wg_root (halved exponent, three Newton steps)
        if x <= zero:
            return zero
        u = np.float32(float(x)).view(np.uint32)
        g = F(np.uint32((int(u) >> 1) + 0x1FC00000).view(np.float32))
        for _ in range(3):
            g = F(0.5) * (g + x / g)
        return g

    def pade(x):
        # wg_akf.c: wg_pade
        dd = x * x + F(12.0)
        x = F(6.0) * x
        return (dd + x) / (dd - x)

    def censored():
        # wg_akf.c: censored_update (the float machine's programs TOBIT_S .. TOBIT_UPD, in order)
        S = st["p00"] + R
        sq = root(S)
        a = (REACH - st["x1"] * HALF - st["x0"]) / sq
        e = a * a * F(-0.0078125)
        if e < F(-0.5):
            return
        e = pade(e)
        t = F(abs(float(a)))
        for _ in range(6):
            e = e * e
        t = one / (one + TP * t)
        m = TB[4] * t
        for b in (TB[3], TB[2], TB[1], TB[0]):
            m = (m + b) * t
        m = e * m
        m = TK2 - m if a < zero else TK + m
        ell = e / m
        g = ell / sq
        kap = ell * (ell - a) / S
        p00, p01, p02 = st["p00"], st["p01"], st["p02"]
        st["x0"] = st["x0"] + p00 * g
        st["x1"] = st["x1"] + p01 * g
        st["x2"] = st["x2"] + p02 * g
        for key, ci, cj in (("p22", p02, p02), ("p12", p01, p02), ("p11", p01, p01),
                            ("p02", p00, p02), ("p01", p00, p01), ("p00", p00, p00)):
            st[key] = st[key] - kap * ci * cj

    for k in range(n):
        have_z = s.z[k] == s.z[k]
        have_zu = use_speed and s.zu[k] == s.zu[k]
        z = F(s.z[k]) if have_z else zero
        zu = F(s.zu[k]) if have_zu else zero
        c = F(s.c[k]) if use_input else zero
        co = F(s.c_out[k]) if c_out_on else c
        ru = (F(s.zu_var[k]) if s.zu_var is not None and s.zu_var[k] == s.zu_var[k] else zero) if bearing else RU
        # wg_akf_update()
        rejected, rejected_u, run_layer = False, False, True
        if not initialized:
            if not have_z:
                run_layer = False
            else:
                st.update(x0=z, x1=zu if have_zu else zero, x2=zero, p00=R, p01=zero, p02=zero,
                          p11=ru if have_zu else P0_U, p12=zero, p22=P0_A, c=c)
                initialized = True
        else:
            if jump:  # wg_akf.c: JUMP1, JSTALE, JUMP2 (the float machine's programs, in order)
                dc = c - st["c"]
                v = KJ * dc
                v = v * dc
                if stale and not have_zu:
                    v = v + KSV
                st["p00"] = st["p00"] + v * H * H
                st["p01"] = st["p01"] + v * H * T
                st["p11"] = st["p11"] + v * T * T
            st["c"] = c
            if stale and not have_zu and not jump:  # wg_akf.c: the leader's unknown acceleration while the radio aid is stale
                st["p00"] = st["p00"] + SV_HH
                st["p01"] = st["p01"] + SV_HT
                st["p11"] = st["p11"] + SV_TT
            if have_z:
                y = z - st["x0"]
                S = st["p00"] + R
                if y * y / S > GATE and consecutive < max_rej:
                    consecutive += 1
                    rejected = True
                else:
                    consecutive = 0
                    joseph(st["p00"], st["p01"], st["p02"], S, y)
            elif censor and (have_zu or not use_speed):  # a stream's missing echo is a timeout (vectors.FLAG_TIMEOUT)
                censored()
            if have_zu:  # gated like a range outlier (kf._speed_update)
                y = zu - st["x1"]
                S = st["p11"] + ru
                if y * y / S > GATE and consecutive_u < max_rej:
                    consecutive_u += 1
                    rejected_u = True
                else:
                    consecutive_u = 0
                    joseph(st["p01"], st["p11"], st["p12"], S, y)
        if initialized:  # wg_akf_estimate()
            out["r"][k], out["u"][k], out["var_r"][k] = float(st["x0"]), float(st["x1"]), float(st["p00"])
            out["a"][k] = float(st["x2"] + (co if c_out_on else st["c"])) if use_input else float(st["x2"])
        out["valid"][k], out["rejected"][k], out["rejected_u"][k] = initialized, rejected, rejected_u
        # wg_akf_layer()
        if run_layer:
            if hist < 3:
                st.update(b2=st["b1"], b1=st["b0"], b0=st["x0"])
                hist += 1
                q = SMIN + SLOPE * (st["ratio"] - one)
            else:
                if st["q00"] + two * (st["q11"] + st["q22"] + st["q01"] - st["q12"]) < PMAX:
                    for key in ("q00", "q01", "q02", "q11", "q12", "q22"):
                        st[key] = st[key] * IL
                b0, b1, b2, w0, w1, w2 = (st[key] for key in ("b0", "b1", "b2", "w0", "w1", "w2"))
                q00, q01, q02, q11, q12, q22 = (st[key] for key in ("q00", "q01", "q02", "q11", "q12", "q22"))
                r = st["x0"]
                d1 = b0 - b1  # difference coordinates (wg_akf.c: wg_akf_layer)
                d2 = b1 - b2
                nu = r - (b0 * w0 + d1 * w1 + d2 * w2)
                g0 = q00 * b0 + q01 * d1 + q02 * d2
                g1 = q01 * b0 + q11 * d1 + q12 * d2
                g2 = q02 * b0 + q12 * d1 + q22 * d2
                sw = b0 * g0 + d1 * g1 + d2 * g2 + XI
                isw = one / sw
                k0, k1, k2 = g0 * isw, g1 * isw, g2 * isw
                st["nb"] = st["nb"] + BETA * (nu - st["nb"])
                if m_valid:
                    st["m"] = st["m"] + ALPHA * (nu * nu - st["m"])
                else:
                    st["m"], m_valid = nu * nu, True
                st["ratio"] = st["nb"] * st["nb"] / (G * st["m"]) if st["m"] > zero else zero
                st.update(w0=w0 + k0 * nu, w1=w1 + k1 * nu, w2=w2 + k2 * nu,
                          q00=q00 - k0 * g0, q01=q01 - k0 * g1, q02=q02 - k0 * g2,
                          q11=q11 - k1 * g1, q12=q12 - k1 * g2, q22=q22 - k2 * g2,
                          b2=b1, b1=b0, b0=r)
                q = SMIN + SLOPE * (st["ratio"] - one)
            st["q_scale"] = SMIN if q < SMIN else (SMAX if q > SMAX else q)
        out["q_scale"][k] = float(st["q_scale"])
        # wg_akf_predict() for the next cycle
        if initialized:
            ca = st["x2"] + st["c"]
            st["x0"] = st["x0"] + T * st["x1"] + H * ca
            st["x1"] = st["x1"] + T * ca
            p00, p01, p02, p11, p12, p22 = (st[key] for key in ("p00", "p01", "p02", "p11", "p12", "p22"))
            a00 = p00 + T * p01 + H * p02
            a01 = p01 + T * p11 + H * p12
            a02 = p02 + T * p12 + H * p22
            a11 = p11 + T * p12
            a12 = p12 + T * p22
            qs = st["q_scale"]
            st.update(p00=a00 + T * a01 + H * a02 + qs * Q00, p01=a01 + T * a02 + qs * Q01, p02=a02 + qs * Q02,
                      p11=a11 + T * a12 + qs * Q11, p12=a12 + qs * Q12, p22=p22 + qs * Q22)
    return out
