"""Estimators by stable row name: the same names in the benchmark, the CLI and the loop."""

from __future__ import annotations

from ..acoustics import speed_of_sound
from ..config import Scenario
from .akf import COUPLINGS, AdaptiveKalmanFilter, SingerAKF
from .baselines import IMM, RawRange, SageHusaKF
from .kf import KalmanFilter, SingerKF
from .models import q_paper, q_white_jerk, singer, singer_input

__all__ = ["CAUSAL_ROWS", "ABLATION_ROWS", "make_estimator", "estimator_names", "UnknownEstimator"]

CAUSAL_ROWS = ("raw", "kf-paper", "kf-tuned", "singer", "akf", "akf-singer", "akf-radio", "imm", "sage-husa")
ABLATION_ROWS = tuple(f"akf-{c}" for c in COUPLINGS) + (
    "akf-qscale-raw", "akf-qscale-lambda1", "akf-qscale-full", "akf-radio-paperq", "kf-radio",
    "akf-tobit", "akf-radio-tobit")
FINAL_COUPLING = "qscale"


class UnknownEstimator(ValueError):
    """An estimator name that is not a row of the benchmark."""


def estimator_names() -> tuple[str, ...]:
    """Every name make_estimator accepts (the non-causal ``reference`` is benchmark-only)."""
    return CAUSAL_ROWS + ABLATION_ROWS


def make_estimator(name: str, scn: Scenario, *, tuned_q: float | None = None):
    """Build the estimator called ``name`` for scenario ``scn``.

    Parameters
    ----------
    name : str
        A row name (see :func:`estimator_names`).
    scn : Scenario
        Supplies T, R, Q and the AKF parameters.
    tuned_q : float, optional
        Jerk intensity (m^2/s^5) for ``kf-tuned``; default ``scn.filter.tuned_q``.
    """
    f = scn.filter
    T, R = scn.period, scn.filter_r
    common = dict(gate_prob=f.gate_prob)
    # the echo timeout as a censored measurement (Tobit): on with filter.censor, always for the *-tobit rows
    tobit = dict(censor_reach=0.5 * speed_of_sound(scn.sensor.air_temperature) * scn.sensor.echo_timeout,
                 censor_half_tof=0.5 * scn.sensor.echo_timeout, censor_dropout=f.censor_dropout)
    if f.censor:
        common |= tobit
    if name.endswith("-tobit"):
        # a copy with censor on, not validated again (a bool the schema takes; validating the whole scenario cost
        # ~2% of a run's time, every run)
        censored = scn.model_copy(update={"filter": scn.filter.model_copy(update={"censor": True})})
        return make_estimator(name[: -len("-tobit")], censored, tuned_q=tuned_q)
    radio = dict(use_input=True, use_speed=True, R_u=f.speed_var, input_var=f.input_var,
                 range_walk=f.range_walk, input_jump=f.input_jump, stale_input_var=f.stale_input_var)
    Qp = q_paper(f.q_diag)
    akf = dict(order=f.order, xi_min=f.xi_min, forgetting=f.forgetting,
               s_min=f.s_min, s_max=f.s_max, memory=f.memory, rise=f.rise, window=f.window,
               layer_states=f.layer_states)
    q_t = tuned_q if tuned_q is not None else f.tuned_q
    # filter.range_own_input: the range-only rows take the wingman's own acceleration as their known input (the
    # firmware gives them its own term only), the leader's as a white input of variance range_input_var
    own = dict(use_input=True, input_var=f.range_input_var) if f.range_own_input else {}
    if name == "raw":
        return RawRange(R)
    if name == "kf-paper":
        return KalmanFilter(T, Qp, R, **common)
    if name == "kf-tuned":
        return KalmanFilter(T, q_white_jerk(q_t, T), R, **common, **own)
    gamma = dict(Gamma=singer_input(f.singer_tau_u, f.singer_tau_a, T)) if own else {}
    if name == "singer":
        Phi, Qs = singer(f.singer_tau_u, f.singer_tau_a, f.singer_q, T)
        return SingerKF(T, Qs, R, Phi=Phi, **gamma, **common, **own)
    if name == "akf-singer":
        Phi, Qs = singer(f.singer_tau_u, f.singer_tau_a, f.singer_q_max, T)
        return SingerAKF(T, Qs, R, Phi=Phi, coupling=FINAL_COUPLING, **{**akf, "s_min": f.singer_s_min}, **gamma,
                         **common, **own)
    if name == "kf-radio":
        return KalmanFilter(T, q_white_jerk(f.radio_q, T), R, **common, **radio)
    if name == "akf":
        return AdaptiveKalmanFilter(T, Qp, R, coupling=FINAL_COUPLING, **akf, **common, **own)
    if name == "akf-radio":
        # with the speed measured, the paper's diagonal Q (0.1 m^2 per step on r itself) would
        # throw the integrated speed away: the radio-aided AKF scales a white-jerk Q instead
        return AdaptiveKalmanFilter(T, q_white_jerk(f.radio_q_max, T), R, coupling=FINAL_COUPLING,
                                    **{**akf, "s_min": f.radio_s_min}, **common, **radio)
    if name == "akf-radio-paperq":
        return AdaptiveKalmanFilter(T, Qp, R, coupling=FINAL_COUPLING, **akf, **common, **radio)
    if name == "akf-qscale-lambda1":
        return AdaptiveKalmanFilter(T, Qp, R, coupling="qscale", **{**akf, "forgetting": 1.0}, **common)
    if name == "akf-qscale-full":
        return AdaptiveKalmanFilter(T, Qp, R, coupling="qscale", **{**akf, "layer_states": 3}, **common)
    if name == "akf-qscale-raw":
        return AdaptiveKalmanFilter(T, Qp, R, coupling="qscale", detector="raw", **akf, **common)
    if name.startswith("akf-") and name[4:] in COUPLINGS:
        return AdaptiveKalmanFilter(T, Qp, R, coupling=name[4:], **akf, **common)
    if name == "imm":
        lo = KalmanFilter(T, q_white_jerk(f.imm_q[0], T), R, gate_prob=f.gate_prob)  # no Tobit inside the mixture
        hi = KalmanFilter(T, q_white_jerk(f.imm_q[1], T), R, gate_prob=f.gate_prob)
        p = f.imm_switch
        return IMM([lo, hi], [[1 - p, p], [p, 1 - p]])
    if name == "sage-husa":
        return SageHusaKF(T, q_white_jerk(q_t, T), R, **common)
    raise UnknownEstimator(f"unknown filter {name!r}; expected one of: {', '.join(estimator_names())}")
