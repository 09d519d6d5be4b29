"""Consistency of the range-only filters (issue 12 item 4): the wingman's own acceleration as input, leader models.

Run (from the repository root, venv active):

    python benchmarks/range_nees.py [--train 1000-1099] [--score 0-99] [--variants shipped,own,...]
                                    [--scenarios paper,val_timing,...] [--rows akf,akf-singer] [--workers 1]
                                    [--grid NAME --grid-base VARIANT] [--oracle] [--json out.json]

The range-only ``akf`` takes no input: its relative acceleration state holds
the leader's acceleration, which it cannot see, and the wingman's own, which
the wingman knows without any radio (its wheel targets through the wheel lag,
its encoders). ``filter.range_own_input`` gives the range-only rows that own
term as their known input c (``filter.own_accel``: at the trigger, or its
period mean with a-hat reported at the trigger), and ``filter.range_input_var``
the leader's unknown acceleration as a white input. This script scores
variants of those keys and of the leader model on the open-loop streams of
``wingguard filters``: every variant's rows see the same echoes (the stream of
:func:`~wingguard.sim.streams.generate_stream`) and, as c, the own term only
(the same generator with ``filter.aid_timeout`` below one period, so that no
leader frame is fresh and radio_aids returns the own term: c = -a_W, c_out
likewise; the plant's draws do not depend on it, which the script checks on
the truth; the echoes are the first stream's, referred to the trigger with
the radio speed as every row of ``wingguard filters`` gets them).

Printed per (scenario, variant, row), as benchmarks/calibration_study.py:
RMSE r / u / a (mean over runs after a 2 s warm-up), the ensemble NEES pass
(the share of steps whose mean NEES over the m runs lies in
[chi2(0.025, 3m)/m, chi2(0.975, 3m)/m], [2.54, 3.50] for m = 100: the test of
``wingguard filters`` and issue 12), the per-run pass, the time-averaged NEES,
r's 2 sigma coverage and the per-state e^2/sigma^2 on the leader's steady and
maneuvering steps (report.filters.maneuver_mask), and the pass by phase of the
leader's script (:func:`phases`: start-up, transitions, maneuvering, steady; the
transitions, when a ramp starts or ends, are what a range-only filter cannot
see coming). Issue 12's target: pass >= 70%,
coverage >= 93%, RMSE no more than 5% worse than the shipped row.

Choose on the training seeds (1000..1099 gives the 100-run band), score on the
held-out seeds 0..99 (those of ``wingguard filters``). ``--oracle`` bounds what
any maneuver detector could do: a KF whose Q scale follows the plant's own
maneuver flag (:func:`oracle`).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _grid import ensemble_scores, grid_search, map_jobs, run_study  # noqa: E402
from _machine import cpu_model  # noqa: E402
from _scenarios import SCENARIOS  # noqa: E402

from wingguard.config import load_scenario  # noqa: E402
from wingguard.estimation.registry import make_estimator  # noqa: E402
from wingguard.report.filters import coverage2, maneuver_mask, nees, pass_rate, run_estimator, score  # noqa: E402
from wingguard.sim.streams import generate_stream  # noqa: E402

ROWS = ("akf", "akf-singer")
OWN = {"filter.range_own_input": True}
# variant name -> scenario overrides (docs/akf.md section 15)
VARIANTS: dict[str, dict] = {
    "shipped": {},
    # 1. the own acceleration as the known input, the rest as shipped
    "own": OWN,
    "own-mean": OWN | {"filter.own_accel": "period-mean"},
    # 2. the leader's unknown acceleration as a white input (alone it needs the input: the key refuses otherwise)
    "own-var0.01": OWN | {"filter.range_input_var": 0.01},
    "own-var0.05": OWN | {"filter.range_input_var": 0.05},
    # 3. the steady Q lower and the detector's window shorter: the best of --grid akf (paper's Q) and of --grid akf-q
    # (a diagonal Q with a white jerk's u : a ratio) within 5% RMSE, training seeds 1000..1039
    "own-fast": OWN | {"filter.s_min": 0.001, "filter.rise": 30.0, "filter.window": 1.0},
    "own-jerk": OWN | {"filter.q_diag": (5e-5, 0.0033, 1.0), "filter.s_min": 0.001, "filter.window": 1.0},
    "fast": {"filter.s_min": 0.001, "filter.rise": 30.0, "filter.window": 1.0},
}
# the closed loop is flown by benchmarks/closed_loop_nees.py --filter akf with these as --set KEY=VALUE: the own
# period mean, a detector that raises Q three times higher, sooner, and the leader's input variance (the best
# ensemble pass of a 16-setting grid on training seeds 1000..1039, R = 1; docs/akf.md section 15)
CLOSED_LOOP = OWN | {"filter.own_accel": "period-mean", "filter.s_max": 3.0, "filter.rise": 10.0,
                     "filter.range_input_var": 0.2}
# --grid NAME: the parameters searched on the training seeds of paper (on top of --grid-base)
GRIDS = {
    "akf": {"filter.s_min": (0.001, 0.003, 0.01), "filter.s_max": (1.0, 3.0), "filter.rise": (10.0, 30.0),
            "filter.window": (1.0, 3.0)},
    # the paper's diagonal Q against diagonals whose u : a ratio is a white jerk's (q T^3/3 : q T, q = 10 and 3)
    "akf-q": {"filter.q_diag": ((0.1, 0.5, 0.2), (5e-5, 3.3e-3, 1.0), (1.5e-5, 1e-3, 0.3)),
              "filter.s_min": (0.001, 0.003, 0.01), "filter.window": (1.0, 3.0)},
    "akf-var": {"filter.range_input_var": (0.003, 0.01, 0.03, 0.1), "filter.s_min": (0.001, 0.003)},
    "akf-singer": {"filter.singer_tau_a": (0.35, 0.7, 1.4), "filter.singer_s_min": (0.1, 0.3),
                   "filter.singer_q_max": (3.0, 10.0)},
}
WARMUP = 2.0  # s, as wingguard filters
BLIND = 1e-3  # s: filter.aid_timeout of the own-term stream (below one period: no leader frame is ever fresh)


def own_stream(scn, seed: int):
    """The seed's stream with the own term alone as c (and c_out) and no radio speed (see the module docstring)."""
    s = generate_stream(scn, seed)
    o = generate_stream(scn.with_overrides(**{"filter.aid_timeout": BLIND}), seed)
    for k in ("r", "u", "a", "maneuver"):  # (z is referred to the trigger with the radio speed, so it differs)
        if not np.array_equal(getattr(s, k), getattr(o, k), equal_nan=True):
            raise AssertionError(f"seed {seed}: the own-term stream's {k} differs (the plant's draws moved)")
    nan = np.full(len(s), math.nan)
    return replace(s, c=o.c, c_out=o.c_out, zu=nan, zu_var=None, c_imu=None)


def _job(args):
    path, overrides, seed, rows = args
    scn = load_scenario(path).with_overrides(**overrides)
    s = own_stream(scn, seed)
    man = maneuver_mask(s)
    k0 = int(round(WARMUP / s.T))
    truth = np.column_stack([s.r, s.u, s.a])
    out = {}
    for row in rows:
        tr = run_estimator(make_estimator(row, scn), s)
        sc = score(tr, s)
        sc["cov2_r"] = coverage2(tr, s)
        ratio = (truth - tr.x) ** 2 / np.stack([tr.P[:, i, i] for i in range(3)], axis=1)
        ratio[:k0] = np.nan
        out[row] = (sc, nees(tr, s), ratio, man, s.maneuver)
    return out


def evaluate(path: str, overrides: dict, seeds: list[int], rows=ROWS, workers: int = 1) -> dict[str, dict]:
    """Score ``rows`` on ``seeds`` of the scenario at ``path`` with ``overrides``."""
    res = map_jobs(_job, [(path, overrides, s, rows) for s in seeds], workers)
    out = {}
    for row in rows:
        ne = np.vstack([r[row][1] for r in res])
        d = ensemble_scores([r[row][0] for r in res], ne, np.stack([r[row][2] for r in res]),
                            np.vstack([r[row][3] for r in res]), int(round(WARMUP / 0.1)))
        d["phases"] = phases(ne, res[0][row][4])
        out[row] = d
    return out


def phases(ne: np.ndarray, flag: np.ndarray, T: float = 0.1) -> dict:
    """Where the ensemble NEES leaves the band, by phase of the leader's script (the same in every run): start-up
    (t < 2 s), transitions (the 1.5 s after its maneuver flag changes: a ramp starts or ends, unseen by a range-only
    filter), maneuvering (the rest of a maneuver and 3 s after), steady. Per phase: steps, pass, below, above."""
    m = ne.shape[0]
    lo, hi = stats.chi2.ppf(0.025, 3 * m) / m, stats.chi2.ppf(0.975, 3 * m) / m
    mean = np.nanmean(ne, axis=0)
    n = len(flag)
    start = np.arange(n) * T < WARMUP
    trans = np.zeros(n, dtype=bool)
    for i in np.flatnonzero(np.diff(flag) != 0) + 1:
        trans[i: i + int(round(1.5 / T))] = True
    man = np.zeros(n, dtype=bool)
    for i in np.flatnonzero(flag != 0):
        man[i: i + int(round(3.0 / T)) + 1] = True
    out = {}
    for name, msk in (("start-up", start), ("transitions", trans & ~start), ("maneuvering", man & ~trans & ~start),
                      ("steady", ~man & ~trans & ~start)):
        mm = mean[msk]
        out[name] = {"steps": int(msk.sum()), "pass": float(np.mean((mm >= lo) & (mm <= hi))),
                     "below": float(np.mean(mm < lo)), "above": float(np.mean(mm > hi))}
    return out


def fmt(row: str, d: dict) -> str:
    rs, rm = d["ratio_steady"], d["ratio_man"]
    return (f"  {row:10s} r {d['rmse_r']:.3f} u {d['rmse_u']:.3f} a {d['rmse_a']:.3f} | NEES pass "
            f"{100 * d['anees_pass']:5.1f}% per-run {100 * d['perrun_pass']:5.1f}% mean {d['anees']:5.2f} | "
            f"cov2 {100 * d['cov2_r']:5.1f}% | e2/s2 steady {rs[0]:.2f}/{rs[1]:.2f}/{rs[2]:.2f} "
            f"man {rm[0]:.2f}/{rm[1]:.2f}/{rm[2]:.2f}\n             pass by phase (steps: pass, below, above): "
            + "; ".join(f"{k} ({v['steps']}: {100 * v['pass']:.0f}%, {100 * v['below']:.0f}, {100 * v['above']:.0f})"
                        for k, v in d["phases"].items()))


def _seeds(text: str) -> list[int]:
    try:
        a, _, b = text.partition("-")
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise SystemExit(f"range_nees: seed range {text!r}: expected N or N-M") from None
    if lo < 0 or hi < lo:
        raise SystemExit(f"range_nees: seed range {text!r}: expected 0 <= N <= M")
    return list(range(lo, hi + 1))


def grid(args, rows: tuple[str, ...]) -> int:
    """Every GRIDS setting on the training seeds of paper, ranked by NEES pass among those within 5% of the
    shipped row's RMSE with coverage >= 93%."""
    seeds = _seeds(args.train)
    row = rows[0]
    print(f"machine: {cpu_model()}; python {sys.version.split()[0]}; grid {args.grid} on {args.grid_base}, row {row}, "
          f"seeds {args.train}")
    grid_search(evaluate, fmt, row, seeds, GRIDS[args.grid], VARIANTS[args.grid_base], args.workers, "shipped",
                args.json)
    return 0


def _oracle_job(args):
    """One seed of :func:`oracle`: the KF's NEES per step and RMSE for every (q_lo, q_hi, tail, lead) setting."""
    seed, settings = args
    from wingguard.estimation.kf import KalmanFilter
    from wingguard.estimation.models import q_white_jerk
    from wingguard.report.filters import FilterTrace

    scn = load_scenario("paper").with_overrides(**OWN)
    s = own_stream(scn, seed)
    T, n = s.T, len(s)
    flag = s.maneuver != 0
    z, c = s.z.tolist(), s.c.tolist()
    out = []
    for q_lo, q_hi, tail, lead in settings:
        m = flag.copy()
        for i in np.flatnonzero(flag):
            m[i: i + int(round(tail / T)) + 1] = True
        if lead:
            m = m | np.roll(m, -lead)
        kf = KalmanFilter(T, q_white_jerk(1.0, T), scn.filter_r, gate_prob=scn.filter.gate_prob, use_input=True)
        x = np.full((n, 3), np.nan)
        P = np.full((n, 3, 3), np.nan)
        for k in range(n):
            kf.q_scale = q_hi if m[k] else q_lo  # the oracle: the plant's maneuver flag, which no filter has
            kf.step(None if z[k] != z[k] else z[k], c[k])
            if kf.initialized:
                x[k], P[k] = kf.estimate, kf.covariance()
        tr = FilterTrace(x, P, np.full(n, np.nan))
        sc = score(tr, s)
        out.append((nees(tr, s), [sc[f"rmse_{k}"] for k in "rua"]))
    return out, s.maneuver


def oracle(args) -> int:
    """A bound for any maneuver detector: a white-jerk KF with the own input whose Q scale is set from the plant's
    maneuver flag (q_hi while the leader maneuvers and ``tail`` s after, from ``lead`` steps before it; q_lo
    otherwise), which no causal filter has. Training seeds of paper; the settings ranked by NEES pass."""
    seeds = _seeds(args.train)
    settings = list(itertools.product((0.01, 0.03, 0.1), (0.3, 1.0, 3.0), (0.0, 1.5, 3.0), (0, 5)))
    print(f"machine: {cpu_model()}; python {sys.version.split()[0]}; oracle detector on paper, seeds {args.train}, "
          f"{len(settings)} settings (m^2/s^5, s, steps)", flush=True)
    jobs = [(sd, settings) for sd in seeds]
    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            res = list(pool.map(_oracle_job, jobs))
    else:
        res = [_oracle_job(j) for j in jobs]
    flag = res[0][1]
    rows = []
    for j, st in enumerate(settings):
        ne = np.vstack([r[0][j][0] for r in res])
        rm = np.mean([r[0][j][1] for r in res], axis=0)
        ph = phases(ne, flag)
        rows.append((pass_rate(ne, 3), st, rm, ph))
    for p, (q_lo, q_hi, tail, lead), rm, ph in sorted(rows, key=lambda r: -r[0]):
        print(f"  q_lo {q_lo:g} q_hi {q_hi:g} tail {tail:g} lead {lead}: NEES pass {100 * p:5.1f}% | RMSE "
              f"{rm[0]:.3f} / {rm[1]:.3f} / {rm[2]:.3f} | by phase "
              + ", ".join(f"{k} {100 * v['pass']:.0f}%" for k, v in ph.items()), flush=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", default="1000-1099", help="training seeds N-M (default 1000-1099); 'none' to skip")
    ap.add_argument("--score", default="0-99", help="held-out scoring seeds N-M (default 0-99); 'none' to skip")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variant names")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated scenario names (scoring)")
    ap.add_argument("--rows", default=",".join(ROWS), help="comma-separated range-only rows")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--grid", choices=sorted(GRIDS), help="grid search GRIDS[NAME] on the training seeds of paper "
                    "(the first --rows row)")
    ap.add_argument("--grid-base", default="own", help="variant the grid starts from (default own)")
    ap.add_argument("--oracle", action="store_true", help="the oracle-detector bound on the --train seeds of paper")
    args = ap.parse_args(argv)
    if args.oracle:
        return oracle(args)
    names = args.variants.split(",")
    scens = args.scenarios.split(",")
    rows = tuple(args.rows.split(","))
    for flag, given, known in (("--variants", names, VARIANTS), ("--scenarios", scens, SCENARIOS),
                               ("--grid-base", [args.grid_base], VARIANTS)):
        bad = [n for n in given if n not in known]
        if bad:
            print(f"range_nees: {flag}: unknown {', '.join(bad)}; expected some of {', '.join(known)}", file=sys.stderr)
            return 2
    try:
        for r in rows:
            make_estimator(r, load_scenario("paper"))
    except ValueError as exc:
        print(f"range_nees: --rows: {exc}", file=sys.stderr)
        return 2
    if args.grid:
        return grid(args, rows)
    print(f"machine: {cpu_model()}; python {sys.version.split()[0]}")
    return run_study("range_nees", evaluate, fmt, _seeds, SCENARIOS, VARIANTS, names, scens, rows, args.train, args.score,
                     args.workers, args.json)


if __name__ == "__main__":
    raise SystemExit(main())
