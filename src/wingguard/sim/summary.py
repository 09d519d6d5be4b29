"""A closed-loop run's summary: separation, breaches, evasions, errors, link health.

:func:`summarize` is a pure function of (scenario, seed): the same bytes of
summary.json on every machine and every time. What the host's wall clock
decides (the firmware's deadline overruns, its compute time, and a HIL run's
round trips and pacing) is kept apart by :func:`host_timing` and written to
host_timing.json.
"""

from __future__ import annotations

import math

import numpy as np

from ..types import Mode
from .loop import RunRecord

__all__ = ["summarize", "host_timing", "mode_spans", "formation_regained", "radio_return", "HOST_TIMING_KEYS",
           "HOST_TIMING_LINK_KEYS"]

# run statistics measured on the host's wall clock: host_timing.json, never summary.json
HOST_TIMING_KEYS = ("deadline_overruns",)
HOST_TIMING_LINK_KEYS = ("wall_time_s", "realtime_factor", "handshake_s", "rtt_ms", "realtime")


def mode_spans(mode: np.ndarray, which: Mode) -> list[tuple[int, int]]:
    """Index spans [start, end) where mode == which."""
    m = np.concatenate([[0], (mode == int(which)).astype(int), [0]])
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _rmse(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else None


def _f(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _link(d: dict, scn, T: float, warmup: float) -> dict:
    """Safety and accuracy of one link (a wingman and the agent ahead of it) from its time series."""
    g = scn.guard
    r = d["r_true"]
    mode = d["mode"].astype(int)
    spans = mode_spans(mode, Mode.EVADE)
    evasions, nuisance = [], 0
    for a, b in spans:
        min_r = float(np.min(r[a:b]))
        is_nuisance = min_r > g.r_warn
        nuisance += is_nuisance
        evasions.append({"start": round(float(d["t"][a]), 3), "end": round(float(d["t"][b - 1]) + T, 3),
                         "min_true_separation": round(min_r, 3), "nuisance": bool(is_nuisance)})
    fs = mode_spans(mode, Mode.FAILSAFE)
    k0 = int(round(warmup / T))
    form = (mode == int(Mode.FORMATION))
    form[:k0] = False
    below = r < g.r_safe
    out = {
        "min_separation": _f(float(np.min(r))) if r.size else None,
        "breaches": int(below.sum()),
        "first_breach": float(d["t"][np.argmax(below)]) if below.any() else None,
        "evasions": evasions,
        "nuisance_evasions": int(nuisance),
        "time_in_evade": round(sum(b - a for a, b in spans) * T, 3),
        "failsafes": len(fs),
        "time_in_failsafe": round(sum(b - a for a, b in fs) * T, 3),
        "time_below_r_warn": round(float((r < g.r_warn).sum()) * T, 3),
        "formation_rmse": _rmse(r[form] - scn.desired_separation),
        "rmse_r": _rmse((d["r_hat"] - r)[k0:]),
        "rmse_u": _rmse((d["u_hat"] - d["u_true"])[k0:]),
        "rmse_a": _rmse((d["a_hat"] - d["a_true"])[k0:]),
        "echo_dropouts": int(np.isnan(d["z"]).sum()),
        "peak_spacing_error": _f(float(np.max(np.abs(r[k0:] - scn.desired_separation)))) if r.size > k0 else None,
    }
    rec_spans = mode_spans(mode, Mode.RECOVER)
    out["recoveries"] = len(rec_spans)
    out["time_in_recover"] = round(sum(b - a for a, b in rec_spans) * T, 3)
    t_ret = radio_return(scn)
    if t_ret is not None:  # only a scenario with an outage has the key
        out["formation_regained_s"] = formation_regained(d["t"], r, mode, d.get("maneuver"), scn.desired_separation,
                                                          t_ret, T)
    return out


# formation_regained_s: back within this of the desired separation, and held there for REGAIN_HOLD s
REGAIN_BAND = 2.0  # m
REGAIN_HOLD = 5.0  # s, cut short by the run's end, an evasion's start or the start of a leader manoeuvre


def radio_return(scn) -> float | None:
    """s, the end of the scenario's last radio outage (None: the scenario has none)."""
    outages = scn.radio.outages
    return max(a + b for a, b in outages) if outages else None


def formation_regained(t: np.ndarray, r: np.ndarray, mode: np.ndarray, maneuver: np.ndarray | None, D: float,
                       t_ret: float, T: float) -> float | None:
    """s from the radio's return ``t_ret`` to the first cycle from which |r - D| <= REGAIN_BAND holds for
    REGAIN_HOLD s, or until the run ends, an evasion starts or the leader starts a manoeuvre (a brake the
    guard answers is not a formation lost), whichever is first; None if never (or the outage outlasts the run)."""
    n = len(t)
    k0 = int(np.searchsorted(t, t_ret - 1e-9))
    if k0 >= n:
        return None
    ok = np.abs(r - D) <= REGAIN_BAND
    ev = mode == int(Mode.EVADE)
    cut = np.zeros(n, bool)
    cut[1:] = ev[1:] & ~ev[:-1]
    if maneuver is not None:
        busy = np.asarray(maneuver) != 0
        cut[1:] |= busy[1:] & ~busy[:-1]
    hold = int(round(REGAIN_HOLD / T))
    for k in np.flatnonzero(ok[k0:]) + k0:
        end = min(n, k + hold)
        starts = np.flatnonzero(cut[k + 1:end])
        if starts.size:
            end = k + 1 + int(starts[0])
        if ok[k:end].all():
            return round(max(0.0, float(t[k]) - t_ret), 3)
    return None


def string_gain(pairs: list[dict]) -> float | None:
    """Largest ratio, over links i >= 2, of link i's peak spacing error to link i-1's (<= 1: string stable)."""
    gains = []
    for prev, cur in zip(pairs, pairs[1:]):
        a, b = prev["peak_spacing_error"], cur["peak_spacing_error"]
        if a is not None and b is not None and a > 0:
            gains.append(b / a)
    return round(max(gains), 4) if gains else None


def summarize(rec: RunRecord, warmup: float = 2.0) -> dict:
    """The run's summary.json content (deterministic for a given scenario and seed).

    The pair's keys describe wingman 1's link; a chain (``formation.wingmen``
    > 1) adds ``agents`` and ``pairs`` (one entry per link i: wingman i
    behind agent i-1) and ``string_gain``, and its top-level
    ``min_separation``, ``breaches`` and ``first_breach`` are the worst over
    links.
    """
    scn = rec.scenario
    g = scn.guard
    T = scn.period
    link = _link(rec.data, scn, T, warmup)
    out = {
        "scenario": scn.name,
        "seed": rec.seed,
        **({"branches": [list(b) for b in rec.branches]} if getattr(rec, "branches", ()) else {}),
        "filter": rec.filter_name,
        "guard": rec.guard_enabled,
        "complete": rec.complete,
        "backend": rec.backend,
        "duration": round(len(rec.data["r_true"]) * T, 3),
        "min_separation": link["min_separation"],
        "breaches": link["breaches"],
        "first_breach": link["first_breach"],
        "r_safe": g.r_safe,
        "r_warn": g.r_warn,
        **{k: v for k, v in link.items() if k not in ("min_separation", "breaches", "first_breach",
                                                    "peak_spacing_error")},
        **_deterministic_stats(rec.stats),
    }
    if rec.chain:
        pairs = []
        for a in rec.chain:
            p = _link(a.data, scn, T, warmup)
            pairs.append({"link": a.agent, "ahead": a.agent - 1, **p, **{k: a.stats[k] for k in (
                "radio_frames_received", "radio_frames_lost", "radio_frames_refused", "crosstalk_echoes")}})
        out["agents"] = [{"agent": a.agent, "follows": a.agent - 1, "filter": a.filter_name,
                          "phase": round(a.phase, 6), "stats": _deterministic_stats(a.stats)} for a in rec.chain]
        out["pairs"] = pairs
        mins = [p["min_separation"] for p in pairs if p["min_separation"] is not None]
        out["min_separation"] = min(mins) if mins else None
        out["breaches"] = sum(p["breaches"] for p in pairs)
        firsts = [p["first_breach"] for p in pairs if p["first_breach"] is not None]
        out["first_breach"] = min(firsts) if firsts else None
        out["worst_link"] = min(pairs, key=lambda p: p["min_separation"] if p["min_separation"] is not None
                                else math.inf)["link"]
        out["string_gain"] = string_gain(pairs)
    return out


def _deterministic_stats(stats: dict) -> dict:
    out = {k: v for k, v in stats.items() if k not in HOST_TIMING_KEYS}
    if isinstance(out.get("link"), dict):
        out["link"] = {k: v for k, v in out["link"].items() if k not in HOST_TIMING_LINK_KEYS}
    return out


def host_timing(rec: RunRecord) -> dict:
    """What the host's wall clock decided in this run (host_timing.json; not a property of the firmware).

    ``deadline_overruns``: cycles whose measured compute time on this host
    exceeded what the echo wait left of the period; ``compute_us``: that
    compute time's percentiles; for a HIL run, ``link`` holds the round
    trips, the wall time and the real-time pacing.
    """
    c = np.asarray(rec.data.get("compute_us", np.array([])), dtype=float)
    c = c[np.isfinite(c)]
    pct = lambda q: round(float(np.percentile(c, q)), 1) if c.size else None
    out = {k: rec.stats[k] for k in HOST_TIMING_KEYS if k in rec.stats}
    out["compute_us"] = {"p50": pct(50), "p99": pct(99), "max": pct(100)}
    link = rec.stats.get("link")
    if isinstance(link, dict):
        out["link"] = {k: link[k] for k in HOST_TIMING_LINK_KEYS if k in link}
    if getattr(rec, "chain", None):  # a chain: every wingman's own count
        out["agents"] = [{"agent": a.agent, **{k: a.stats[k] for k in HOST_TIMING_KEYS if k in a.stats}}
                         for a in rec.chain]
    return out
