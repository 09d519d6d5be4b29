"""Robustness of the safety specifications, from a run's time series, with rtamt's STL monitor.

Two specifications, both in discrete-time STL over the cycle samples:

* separation: ``always (r >= r_safe)``; robustness ``min_t r(t) - r_safe``
  (negative exactly when some sample of the true separation is below r_safe);
* evasion: ``always (evade_age <= limit)``, "every evasion ends within
  ``limit`` s", where ``evade_age`` is how long the current evasion has
  lasted (one period at its first EVADE sample, 0 outside EVADE);
  robustness ``limit - longest evasion``.

:func:`robustness_closed_form` is the same arithmetic written out; the tests
check rtamt against it and against hand calculations.
"""

from __future__ import annotations

import numpy as np

from ...types import Mode

__all__ = ["evade_age", "robustness", "robustness_closed_form", "SPEC_SEPARATION", "SPEC_EVASION"]

SPEC_SEPARATION = "always (r >= {r_safe!r})"
SPEC_EVASION = "always (evade_age <= {limit!r})"

SCORES = ("margin", "braking")  # multilevel splitting's importance functions (evaluate.score_series)

_SPECS: dict = {}


def evade_age(mode: np.ndarray, T: float) -> np.ndarray:
    """Seconds the current EVADE span has lasted at each sample (k - start + 1) * T; 0 outside EVADE."""
    ev = np.asarray(mode).astype(int) == int(Mode.EVADE)
    age = np.zeros(len(ev))
    run = 0
    for k, e in enumerate(ev):
        run = run + 1 if e else 0
        age[k] = run * T
    return age


def _spec(text: str, var: str, T: float):
    key = (text, var, T)
    spec = _SPECS.get(key)
    if spec is None:
        import rtamt

        spec = rtamt.StlDiscreteTimeSpecification()
        spec.declare_var(var, "float")
        spec.set_sampling_period(T, "s", 0.1)
        spec.spec = text
        spec.parse()
        _SPECS[key] = spec
    return spec


def _rho(text: str, var: str, t: np.ndarray, x: np.ndarray, T: float) -> float:
    spec = _spec(text, var, T)
    out = spec.evaluate({"time": [float(v) for v in t], var: [float(v) for v in x]})
    return float(out[0][1])  # robustness of the formula at the first sample


def robustness(t: np.ndarray, r: np.ndarray, mode: np.ndarray, r_safe: float, limit: float,
               T: float) -> tuple[float, float]:
    """(separation robustness, evasion robustness) by rtamt's discrete-time STL monitor."""
    ts = np.round(np.asarray(t, float) - float(t[0]), 9)
    rho_sep = _rho(SPEC_SEPARATION.format(r_safe=float(r_safe)), "r", ts, np.asarray(r, float), T)
    rho_ev = _rho(SPEC_EVASION.format(limit=float(limit)), "evade_age", ts, evade_age(mode, T), T)
    return rho_sep, rho_ev


def robustness_closed_form(r: np.ndarray, mode: np.ndarray, r_safe: float, limit: float,
                           T: float) -> tuple[float, float]:
    """The same two robustness values without rtamt: min(r) - r_safe, limit - max(evade_age)."""
    return float(np.min(r) - r_safe), float(limit - np.max(evade_age(mode, T), initial=0.0))
