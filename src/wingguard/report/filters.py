"""The filter benchmark: every estimator on the same measurement streams.

Scores are the paper's RMSE of r, u and a (with 95% confidence intervals
over Monte Carlo runs), split into steady and maneuvering phases, and
consistency (NEES, NIS) against chi-square bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import stats

from ..config import Scenario
from ..estimation.baselines import rts_smooth
from ..estimation.kf import KalmanFilter
from ..estimation.models import q_white_jerk
from ..estimation.registry import make_estimator
from ..sim.streams import Stream

__all__ = ["FilterTrace", "run_estimator", "score", "Benchmark", "tune_q", "maneuver_mask", "TUNE_GRID"]

TUNE_GRID = tuple(float(q) for q in np.logspace(-2, 2.5, 19))  # m^2/s^5
MANEUVER_TAIL = 3.0  # s after a leader maneuver still counted as maneuvering


@dataclass
class FilterTrace:
    """One estimator's output over one stream."""

    x: np.ndarray  # (n, 3) estimates r, u, a
    P: np.ndarray  # (n, 3, 3) covariances (NaN where undefined)
    nis: np.ndarray  # (n,) NIS of accepted range updates (NaN = none, or gated out as an outlier)
    rejects: int = 0


def run_estimator(est, s: Stream, want_cov: bool = True) -> FilterTrace:
    """Feed a stream to an estimator; record estimate, covariance and NIS each step."""
    n = len(s)
    x = np.full((n, 3), np.nan)
    P = np.full((n, 3, 3), np.nan) if want_cov else np.empty((0, 3, 3))
    nis = np.full(n, np.nan)
    est.reset()
    z, c, zu = s.z.tolist(), s.c.tolist(), s.zu.tolist()
    # filter.speed_var_model = "bearing": the firmware sets the speed's variance each step (as the loop does)
    ru = s.zu_var.tolist() if (s.zu_var is not None and getattr(est, "use_speed", False)) else None
    co = s.c_out.tolist() if (s.c_out is not None and isinstance(est, KalmanFilter) and est.use_input) else None
    for k in range(n):
        zk, ck, uk = z[k], c[k], zu[k]
        if ru is not None and ru[k] == ru[k]:
            est.R_u = ru[k]
        if co is not None:
            est.step(None if zk != zk else zk, None if ck != ck else ck, None if uk != uk else uk,
                     c_out=None if co[k] != co[k] else co[k])
        else:
            est.step(None if zk != zk else zk, None if ck != ck else ck, None if uk != uk else uk)
        if not est.initialized:
            continue
        x[k] = est.estimate
        if zk == zk and not getattr(est, "rejected", False):
            # a gated echo never entered the estimate: scoring its NIS would count the outliers
            # the gate exists to reject against the filter's consistency
            nis[k] = est.nis
        if want_cov:
            P[k] = est.covariance()
    return FilterTrace(x, P, nis, getattr(est, "rejects", 0))


def maneuver_mask(s: Stream) -> np.ndarray:
    """True while the leader maneuvers and for MANEUVER_TAIL seconds after."""
    active = s.maneuver != 0
    tail = int(round(MANEUVER_TAIL / s.T))
    out = active.copy()
    idx = np.flatnonzero(active)
    for i in idx:
        out[i : i + tail + 1] = True
    return out


def _rmse(e: np.ndarray) -> float:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def score(tr: FilterTrace, s: Stream, warmup: float = 2.0) -> dict[str, float]:
    """RMSE of r, u, a overall and per phase (after a warm-up, s)."""
    k0 = int(round(warmup / s.T))
    truth = np.column_stack([s.r, s.u, s.a])[k0:]
    err = truth - tr.x[k0:]
    man = maneuver_mask(s)[k0:]
    out = {}
    for j, key in enumerate("rua"):
        out[f"rmse_{key}"] = _rmse(err[:, j])
        out[f"man_{key}"] = _rmse(err[man, j])
        out[f"steady_{key}"] = _rmse(err[~man, j])
    return out


def nees(tr: FilterTrace, s: Stream) -> np.ndarray:
    """Normalized estimation error squared e^T P^-1 e per step (3 dof)."""
    e = np.column_stack([s.r, s.u, s.a]) - tr.x
    out = np.full(len(s), np.nan)
    ok = np.isfinite(e).all(axis=1) & np.isfinite(tr.P).all(axis=(1, 2))
    if ok.any():
        sol = np.linalg.solve(tr.P[ok], e[ok][..., None])[..., 0]
        out[ok] = np.einsum("ij,ij->i", e[ok], sol)
    return out


def coverage2(tr: FilterTrace, s: Stream, warmup: float = 2.0) -> float:
    """Share of steps (after the warm-up, s) whose range truth lies within 2 sigma of r-hat.

    A consistent Gaussian estimate covers the truth on 95.4% of steps.
    """
    k0 = int(round(warmup / s.T))
    e = (s.r - tr.x[:, 0])[k0:]
    var = tr.P[k0:, 0, 0] if tr.P.size else np.full(len(e), np.nan)
    ok = np.isfinite(e) & np.isfinite(var)
    if not ok.any():
        return math.nan
    return float(np.mean(e[ok] * e[ok] <= 4.0 * var[ok]))


def pass_rate(values: np.ndarray, dof: int) -> float:
    """Share of time steps whose Monte Carlo mean lies in the 95% chi-square band.

    ``values`` is (runs, steps); at each step with m finite values the mean
    of m chi-square(dof) variables must lie in
    [chi2.ppf(0.025, m dof) / m, chi2.ppf(0.975, m dof) / m].
    """
    m = np.isfinite(values).sum(axis=0)
    ok = m > 0
    if not ok.any():
        return math.nan
    mean = np.nanmean(values[:, ok], axis=0)
    mm = m[ok]
    lo = stats.chi2.ppf(0.025, mm * dof) / mm
    hi = stats.chi2.ppf(0.975, mm * dof) / mm
    return float(np.mean((mean >= lo) & (mean <= hi)))


def ci95(values: list[float]) -> tuple[float, float, float]:
    """Mean and Student-t 95% interval over runs."""
    v = np.asarray([x for x in values if np.isfinite(x)])
    if v.size == 0:
        return math.nan, math.nan, math.nan
    m = float(v.mean())
    if v.size < 2:
        return m, m, m
    h = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, m - h, m + h


def tune_q(scn: Scenario, streams: list[Stream], grid=TUNE_GRID, use_radio: bool = False) -> float:
    """Best fixed white-jerk intensity q by grid search on training streams.

    The objective is the sum of the r, u and a RMSEs, each normalized by
    that of the first grid point, so no unit dominates.
    """
    scores = []
    for q in grid:
        kw = dict(use_input=True, use_speed=True, R_u=scn.filter.speed_var) if use_radio else {}
        kf = KalmanFilter(scn.period, q_white_jerk(q, scn.period), scn.filter_r, gate_prob=scn.filter.gate_prob, **kw)
        rs = [score(run_estimator(kf, s, want_cov=False), s) for s in streams]
        scores.append([np.mean([r[f"rmse_{k}"] for r in rs]) for k in "rua"])
    a = np.asarray(scores)
    j = np.argmin((a / a[0]).sum(axis=1))
    return float(grid[j])


def build_row(name: str, scn: Scenario, tuned_q: float, radio_q: float):
    """The estimator behind a benchmark row (``reference`` is handled by the caller)."""
    if name == "kf-radio":
        return KalmanFilter(scn.period, q_white_jerk(radio_q, scn.period), scn.filter_r,
                            gate_prob=scn.filter.gate_prob, use_input=True, use_speed=True,
                            R_u=scn.filter.speed_var)
    return make_estimator(name, scn, tuned_q=tuned_q)


def trace_row(name: str, scn: Scenario, s: Stream, tuned_q: float, radio_q: float) -> FilterTrace:
    """Run one benchmark row over one stream.

    ``<row>-imu`` is ``<row>`` fed the stream's ``c_imu`` (the own acceleration from the
    accelerometer, scn.imu) in place of ``c``; all NaN on a stream without one.
    """
    if name.endswith("-imu"):
        if s.c_imu is None:
            n = len(s)
            return FilterTrace(np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan), np.full(n, np.nan))
        c_out = None if s.c_out is None else s.c_out - s.c + s.c_imu  # the same own term in both
        return trace_row(name[: -len("-imu")], scn, replace(s, c=s.c_imu, c_out=c_out), tuned_q, radio_q)
    if name in ("reference", "reference-range"):
        kf = build_row("kf-radio" if name == "reference" else "kf-tuned", scn, tuned_q, radio_q)
        xs, Ps = rts_smooth(kf, s.z, s.c, s.zu)
        return FilterTrace(xs, Ps, np.full(len(s), np.nan), kf.rejects)
    return run_estimator(build_row(name, scn, tuned_q, radio_q), s)


def bench_stream(scn: Scenario, s: Stream, rows, tuned_q: float, radio_q: float) -> dict[str, tuple]:
    """Score every row on one stream: name -> (scores, nees per step, nis per step, gated).

    ``scores`` also holds ``cov2_r``, the stream's 2-sigma coverage of the range.
    """
    out = {}
    for name in rows:
        tr = trace_row(name, scn, s, tuned_q, radio_q)
        sc = score(tr, s)
        sc["cov2_r"] = coverage2(tr, s)
        out[name] = (sc, nees(tr, s), tr.nis, tr.rejects)
    return out


@dataclass
class Benchmark:
    """Accumulates per-run scores and consistency statistics for each filter row."""

    rows: list[str]
    scores: dict[str, list[dict]] = field(default_factory=dict)
    nees: dict[str, list[np.ndarray]] = field(default_factory=dict)
    nis: dict[str, list[np.ndarray]] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)
    runs: int = 0

    def add(self, result: dict[str, tuple]) -> None:
        """Add one stream's :func:`bench_stream` result."""
        self.runs += 1
        for name, (sc, ne, ni, rej) in result.items():
            self.scores.setdefault(name, []).append(sc)
            self.nees.setdefault(name, []).append(ne)
            self.nis.setdefault(name, []).append(ni)
            self.rejects[name] = self.rejects.get(name, 0) + rej

    def summary(self) -> dict[str, dict]:
        """Per row: mean RMSEs with 95% CIs, phase split, NEES/NIS pass rates."""
        out = {}
        for name in self.rows:
            sc = self.scores[name]
            row: dict = {}
            for key in "rua":
                m, lo, hi = ci95([r[f"rmse_{key}"] for r in sc])
                row[f"rmse_{key}"] = None if math.isnan(m) else m
                row[f"ci95_{key}"] = None if math.isnan(m) else [lo, hi]
                for ph in ("steady", "man"):
                    v = ci95([r[f"{ph}_{key}"] for r in sc])[0]
                    row[f"{ph}_{key}"] = None if math.isnan(v) else v
            L = max(len(a) for a in self.nees[name])
            nees_a = np.vstack([np.pad(a, (0, L - len(a)), constant_values=np.nan) for a in self.nees[name]])
            nis_a = np.vstack([np.pad(a, (0, L - len(a)), constant_values=np.nan) for a in self.nis[name]])
            pr = pass_rate(nees_a, 3)
            ps = pass_rate(nis_a, 1)
            row["nees_pass"] = None if math.isnan(pr) else pr
            row["nis_pass"] = None if math.isnan(ps) else ps
            cov = [r["cov2_r"] for r in sc if np.isfinite(r.get("cov2_r", math.nan))]
            row["cov2_r"] = float(np.mean(cov)) if cov else None
            row["gated"] = self.rejects[name]
            out[name] = row
        return out


MAIN_ROWS = ("raw", "kf-paper", "kf-tuned", "singer", "akf", "akf-singer", "akf-radio", "akf-radio-imu", "kf-radio-imu",
             "imm", "sage-husa", "reference-range", "reference")
ROW_LABELS = {
    "raw": "Raw Ultrasonic Measurement",
    "kf-paper": "Standard KF (paper Q)",
    "kf-tuned": "Standard KF (tuned Q)",
    "singer": "Mean-reverting (Singer) KF, fixed",
    "akf": "Adaptive KF (range only, paper's CA base)",
    "akf-singer": "Adaptive KF (range only, Singer base)",
    "akf-radio": "Adaptive KF (radio-aided)",
    "akf-radio-imu": "Adaptive KF (radio-aided + IMU)",
    "kf-radio-imu": "KF, fixed Q (radio-aided + IMU)",
    "imm": "IMM (2 models)",
    "sage-husa": "Sage-Husa adaptive KF",
    "reference-range": "RTS smoother, range only (non-causal)",
    "reference": "RTS smoother, all data (non-causal)",
}


def _stream_job(args):
    scn, seed, rows, q, qr = args
    from ..sim.streams import generate_stream

    return bench_stream(scn, generate_stream(scn, seed), rows, q, qr)


def _replay_job(args):
    scn, s, rows, q, qr = args
    return bench_stream(scn, s, rows, q, qr)


def run_filter_benchmark(scn: Scenario, runs: int, seed: int, rows, *, workers: int = 1,
                         replay: list[Stream] | None = None, progress=None) -> tuple[Benchmark, float, float]:
    """Tune the fixed-Q rows on training seeds, then score every row over ``runs`` seeds.

    Training streams use seeds ``seed + 100000 ...`` so the tuned rows never
    see the evaluation noise. With ``replay`` the given recorded streams are
    scored instead of generated ones. Returns the benchmark and the tuned
    q of ``kf-tuned`` and of ``kf-radio``/``reference`` (m^2/s^5).
    """
    from ..sim.streams import generate_stream

    train = [generate_stream(scn, seed + 100_000 + i) for i in range(4)]
    q = tune_q(scn, train)
    qr = tune_q(scn, train, use_radio=True)
    bench = Benchmark(list(rows))
    if replay is not None:
        jobs, fn = [(scn, s, rows, q, qr) for s in replay], _replay_job
    else:
        jobs, fn = [(scn, seed + i, rows, q, qr) for i in range(runs)], _stream_job
    if workers > 1 and len(jobs) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            for res in pool.map(fn, jobs, chunksize=max(1, len(jobs) // (4 * workers))):
                bench.add(res)
                if progress:
                    progress()
    else:
        for job in jobs:
            bench.add(fn(job))
            if progress:
                progress()
    return bench, q, qr
