"""Consistency of the in-loop estimate in the closed loop, where the guard uses its variances: NEES and 2σ coverage.

Run: python benchmarks/closed_loop_nees.py [--scenario paper[,FILE.toml ...]] [--seeds 0-99] [--R 1,2]
     [--filter NAME] [--set KEY=VALUE ...] [--corr] [--speed-fit] [--open-loop] [--jobs 1]

Each configuration (scenario x R, with the ``--set`` overrides) flies the
closed loop in process (``wingguard.run``'s loop, the Python firmware) on
every seed. A backend that is the in-process one plus a recorder keeps the
filter's full covariance after each cycle (the run record holds only its
diagonal, var_r, var_u, var_a; nothing of the run changes: the script checks
that the diagonal it recorded is the record's). Against the truth at the
trigger (r_true, u_true, a_true) it prints:

- ``ens``: the ensemble NEES pass of ``wingguard filters`` (report.filters.nees
  and pass_rate, reused): the share of steps at which the mean of the M runs'
  NEES lies in the 95% band of chi-square(3 M) / M ([2.54, 3.50] for M = 100).
  In the closed loop the runs share the leader's script (its maneuvers start
  at the same times) but not the wingman's path (the guard evades at different
  times, the track may be lost and restarted), so the ensemble at step k is a
  sample of the closed-loop error at time k over seeds, the runs independent:
  the test stays well defined, but it mixes modes (a step where 5 of 100 runs
  evade has 95 formation runs in its mean). The next columns do not need the
  alignment.
- ``run``: the per-run NEES pass, the share of all (run, step) pairs whose NEES
  lies in the chi-square(3) 95% interval [0.216, 9.35] (95% if consistent).
- ``mean NEES``: the time-averaged NEES, averaged over runs, with a Student-t
  95% interval over the runs (3 if consistent). A pooled band chi-square(3 N)/N
  over all N steps of all runs is NOT used: it assumes independent steps, and
  a filter's errors are correlated over seconds, so that band would be far too
  narrow (it would fail a consistent filter); the runs are independent.
- ``cov r/u/a``: 2σ coverage of each state (95.4% if consistent).
- ``e²/σ² r/u/a``: the mean normalized squared error of each state (1 if
  consistent), on the leader's steady (no maneuver for report.filters'
  MANEUVER_TAIL = 3 s) and maneuvering steps.
- the RMSE of r, u and a over the same steps (each run's, averaged over the runs, as
  ``wingguard filters``);
- with ``--corr``, a further line: the errors' normalized cross moments
  mean(e_i e_j / (σ_i σ_j)) for (r, u), (r, a), (u, a) against the model's
  mean correlation P_ij / (σ_i σ_j) (equal if consistent): what the NEES
  scores beyond the marginals.

``--speed-fit`` adds a least-squares fit of the radio speed's squared error on
[1, v_perp²/r²] (from the R_u the filter took, speed_var_model = "bearing").
``--open-loop`` scores ``wingguard filters``' streams (report.filters.run_estimator)
with the same statistics instead (steady formation then: the leader's steady
steps from 5 s on).

Each configuration prints two lines: the whole run (after 2 s, as coverage2's
warm-up) and steady formation (the guard in FORMATION, no leader maneuver for
3 s, t >= 5 s: benchmarks/steady_bias.py's mask).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy import stats

from _machine import cpu_model
from wingguard.campaign.spec import parse_overrides
from wingguard.config import ScenarioError, load_scenario
from wingguard.errors import UsageError
from wingguard.report.filters import MANEUVER_TAIL, FilterTrace, maneuver_mask, nees, pass_rate
from wingguard.sim.loop import InProcessBackend, run_loop
from wingguard.sim.streams import Stream

WARMUP = 2.0  # s, as report.filters.coverage2
STEADY_T0 = 5.0  # s, as benchmarks/steady_bias.py
NEES_LO, NEES_HI = (float(stats.chi2.ppf(p, 3)) for p in (0.025, 0.975))


class CovarianceRecorder(InProcessBackend):
    """The in-process firmware, keeping its filter's full covariance after each cycle (NaN before it starts).

    Not the exact type :class:`InProcessBackend`, so run_loop drives it through Sensed and Actuation (its
    generic path): the same firmware calls on the same readings.
    """

    def open(self, *a, **kw) -> str:
        self.P, self.R_u = [], []
        return super().open(*a, **kw)

    def cycle(self, s):
        act = super().cycle(s)
        f = self.fw.filter
        self.P.append(self.fw._cov() if f.initialized else (math.nan,) * 6)
        self.R_u.append(getattr(f, "R_u", math.nan))  # the speed's variance the filter took this cycle
        return act


def steady_mask(d: dict, T: float) -> np.ndarray:
    """Steady formation: FORMATION, no leader maneuver in the last MANEUVER_TAIL s, t >= 5 s (steady_bias.py)."""
    from steady_bias import steady_mask as sm
    return sm(d, T)


def fly(scn, seed: int, filter_name: str | None = None) -> dict:
    """One closed-loop run: its truth, estimate, full covariance and masks, as arrays."""
    b = CovarianceRecorder()
    rec = run_loop(scn, seed, [b], filter_name=filter_name)
    d = rec.data
    p = np.asarray(b.P, dtype=float)
    P = p[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    diag = np.column_stack([d["var_r"], d["var_u"], d["var_a"]])
    fin = np.isfinite(p[:, 0])
    if not np.array_equal(P[fin][:, [0, 1, 2], [0, 1, 2]], diag[fin]):
        raise AssertionError(f"seed {seed}: the recorded covariance is not the run's var_r/var_u/var_a")
    s = Stream(scn.name, seed, scn.period, d["t"], d["r_true"], d["u_true"], d["a_true"], d["z"], d["c"], d["zu"],
               d["maneuver"])
    x = np.column_stack([d["r_hat"], d["u_hat"], d["a_hat"]])
    return {"e": np.column_stack([s.r, s.u, s.a]) - x, "P": P, "nees": nees(FilterTrace(x, P, np.full(len(s), np.nan)), s),
            "man": maneuver_mask(s), "steady": steady_mask(d, scn.period), "t": d["t"], "filter": rec.filter_name,
            "min_r": float(np.nanmin(d["r_true"])), "zu_err": d["zu"] - d["u_true"], "R_u": np.asarray(b.R_u)}


def fly_open(scn, seed: int, filter_name: str | None = None) -> dict:
    """:func:`fly` on ``wingguard filters``' open-loop stream of the seed (report.filters.run_estimator); steady
    formation is then the leader's steady steps from 5 s on (no guard)."""
    from wingguard.estimation.registry import make_estimator
    from wingguard.report.filters import run_estimator
    from wingguard.sim.streams import generate_stream

    s = generate_stream(scn, seed)
    name = filter_name or scn.filter.name
    tr = run_estimator(make_estimator(name, scn), s)
    man = maneuver_mask(s)
    R_u = s.zu_var if s.zu_var is not None else np.full(len(s), scn.filter.speed_var)
    return {"e": np.column_stack([s.r, s.u, s.a]) - tr.x, "P": tr.P, "nees": nees(tr, s), "man": man,
            "steady": ~man & (s.t >= STEADY_T0), "t": s.t, "filter": name + " (open loop)",
            "min_r": float(np.nanmin(s.r)), "zu_err": s.zu - s.u, "R_u": np.asarray(R_u, dtype=float)}


def speed_fit(runs: list[dict], scn) -> str:
    """Least squares of the radio speed's squared error on [1, v_perp^2 / r^2] (from the R_u the filter took:
    (R_u - speed_var) / pos_var, filter.speed_var_model = "bearing"), steps t >= 2 s with a speed."""
    pos_var = scn.radio.position_noise_std ** 2 + scn.robot.position_noise_std ** 2
    x = np.concatenate([(r["R_u"] - scn.filter.speed_var)[r["t"] >= WARMUP] / pos_var for r in runs])
    y = np.concatenate([r["zu_err"][r["t"] >= WARMUP] ** 2 for r in runs])
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    c0, c1 = np.linalg.lstsq(np.column_stack([np.ones_like(x), x]), y, rcond=None)[0]
    return (f"(zu - u)^2 = {c0:.5f} + {c1:.3f} v_perp^2/r^2 over {x.size} steps (the filter's: {scn.filter.speed_var:g} + "
            f"{pos_var:g}); on straight legs (v_perp^2/r^2 < 1e-4) mean {y[x < 1e-4].mean():.5f}")


def _job(args):
    *a, open_loop = args
    return fly_open(*a) if open_loop else fly(*a)


def consistency(runs: list[dict], mask_key: str | None) -> dict:
    """The statistics of the module docstring over ``runs`` (from :func:`fly`) on the steps after the warm-up,
    restricted to ``runs[i][mask_key]`` if given."""
    L = max(len(r["t"]) for r in runs)
    ne = np.full((len(runs), L), np.nan)
    sel = []
    for i, r in enumerate(runs):
        m = r["t"] >= WARMUP
        if mask_key is not None:
            m &= r[mask_key]
        m &= np.isfinite(r["nees"])
        ne[i, : len(m)][m] = r["nees"][m]
        sel.append(m)
    out = {"steps": int(np.isfinite(ne).sum())}
    out["ens"] = pass_rate(ne, 3)
    v = ne[np.isfinite(ne)]
    out["run"] = float(np.mean((v >= NEES_LO) & (v <= NEES_HI))) if v.size else math.nan
    per = np.array([np.nanmean(row) for row in ne if np.isfinite(row).any()])
    out["mean"] = float(per.mean()) if per.size else math.nan
    out["mean_ci"] = (float(stats.t.ppf(0.975, per.size - 1) * per.std(ddof=1) / math.sqrt(per.size))
                      if per.size > 1 else math.nan)
    e = np.concatenate([r["e"][m] for r, m in zip(runs, sel)])
    var = np.concatenate([r["P"][m][:, [0, 1, 2], [0, 1, 2]] for r, m in zip(runs, sel)])
    man = np.concatenate([r["man"][m] for r, m in zip(runs, sel)])
    z2 = e * e / var
    out["cov"] = [float(np.mean(z2[:, j] <= 4.0)) for j in range(3)]
    out["z2_steady"] = [float(np.mean(z2[~man, j])) if (~man).any() else math.nan for j in range(3)]
    out["z2_man"] = [float(np.mean(z2[man, j])) if man.any() else math.nan for j in range(3)]
    # the off-diagonal terms the NEES also scores: mean e_i e_j / (sigma_i sigma_j) against the model's mean
    # correlation P_ij / (sigma_i sigma_j), for (r, u), (r, a), (u, a) (equal if consistent)
    P = np.concatenate([r["P"][m] for r, m in zip(runs, sel)])
    sd = np.sqrt(var)
    pairs = ((0, 1), (0, 2), (1, 2))
    out["corr_err"] = [float(np.mean(e[:, i] * e[:, j] / (sd[:, i] * sd[:, j]))) for i, j in pairs]
    out["corr_model"] = [float(np.mean(P[:, i, j] / (sd[:, i] * sd[:, j]))) for i, j in pairs]
    # RMSE of r, u, a as wingguard filters scores it: each run's over its selected steps, averaged over the runs
    out["rmse"] = [float(np.mean([np.sqrt(np.nanmean(r["e"][m, j] ** 2)) for r, m in zip(runs, sel) if m.any()]))
                   for j in range(3)]
    return out


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def _fmt(x: float, f: str = ".3f") -> str:
    return "   nan" if x != x else format(x, f)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper", help="comma-separated scenario names or files (default paper)")
    ap.add_argument("--seeds", default="0-99", help="seed range A-B (default 0-99)")
    ap.add_argument("--R", default="1,2", help="comma-separated sensor.noise_var values, m^2 (default 1,2)")
    ap.add_argument("--filter", default=None, help="in-loop filter row (default: the scenario's filter.name)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario override applied to every configuration (repeatable)")
    ap.add_argument("--corr", action="store_true", help="also print the errors' cross moments against the model's")
    ap.add_argument("--speed-fit", action="store_true",
                    help="also fit the radio speed's squared error on [1, v_perp^2/r^2] (speed_var_model = bearing)")
    ap.add_argument("--open-loop", action="store_true",
                    help="score wingguard filters' open-loop streams instead of the closed loop (the same statistics)")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    try:
        seeds = _seeds(args.seeds)
        Rs = [float(x) for x in args.R.split(",")]
        over = parse_overrides(args.set)
        bases = [load_scenario(name).with_overrides(**over) for name in args.scenario.split(",")]
        cfgs = [(b, R, b.with_overrides(**{"sensor.noise_var": R})) for b in bases for R in Rs]
    except (UsageError, ScenarioError) as exc:  # one line naming what was wrong, never a traceback
        print(f"closed_loop_nees: {exc}".splitlines()[0], file=sys.stderr)
        sys.exit(2)
    except ValueError as exc:  # int() / float() of --seeds or --R
        print(f"closed_loop_nees: --seeds {args.seeds!r} / --R {args.R!r}: {exc}", file=sys.stderr)
        sys.exit(2)
    print(f"{'open loop (wingguard filters streams)' if args.open_loop else 'closed loop, in process'}; seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} runs per configuration)"
          f"{'; --set ' + ' '.join(args.set) if args.set else ''}; {cpu_model()}")
    print(f"ens: ensemble NEES pass (band of chi2(3M)/M per step); run: per-run NEES in [{NEES_LO:.3f}, "
          f"{NEES_HI:.2f}]; mean NEES (3) +- 95% CI over runs; cov: 2σ coverage (95.4%); e²/σ² (1) on the "
          f"leader's steady | maneuvering (<= {MANEUVER_TAIL:g} s after) steps")
    print(f"{'scenario':>18} {'filter':>16} {'R':>4} {'steps':>9} {'phase':>6} {'ens':>6} {'run':>6} {'mean NEES':>14} "
          f"{'cov r':>6} {'cov u':>6} {'cov a':>6}   {'e²/σ² r, u, a steady':>20} | {'maneuvering':>17}")
    for base, R, scn in cfgs:
        t0 = time.perf_counter()
        jobs = [(scn, s, args.filter, args.open_loop) for s in seeds]
        if args.jobs > 1:
            with ProcessPoolExecutor(args.jobs) as pool:
                runs = list(pool.map(_job, jobs))
        else:
            runs = [_job(j) for j in jobs]
        for label, key in (("run", None), ("steady", "steady")):
            o = consistency(runs, key)
            print(f"{base.name:>18} {runs[0]['filter']:>16} {R:4.1f} {o['steps']:9d} {label:>6} {100 * o['ens']:5.1f}% "
                  f"{100 * o['run']:5.1f}% {_fmt(o['mean'], '6.2f')} ± {_fmt(o['mean_ci'], '5.2f')} "
                  + " ".join(f"{100 * c:5.1f}%" for c in o["cov"])
                  + "   " + " ".join(f"{_fmt(v, '6.2f')}" for v in o["z2_steady"])
                  + " | " + " ".join(f"{_fmt(v, '5.2f')}" for v in o["z2_man"]), flush=True)
            if key is None:
                print(f"{'':>18} RMSE r / u / a (mean of the runs'): " + " / ".join(f"{v:.3f}" for v in o["rmse"]),
                      flush=True)
            if args.corr and key is None:
                print(f"{'':>18} cross moments (r,u) (r,a) (u,a): errors "
                      + " ".join(f"{v:+.3f}" for v in o["corr_err"]) + ", model "
                      + " ".join(f"{v:+.3f}" for v in o["corr_model"]), flush=True)
        if args.speed_fit:
            print(f"{'':>18} radio speed: {speed_fit(runs, scn)}", flush=True)
        mins = np.array([r["min_r"] for r in runs])
        print(f"{'':>18} the plant's station keeper (no guard): {time.perf_counter() - t0:.0f} s" if args.open_loop else
              f"{'':>18} the guard: min separation {mins.min():.2f} m (median of runs {np.median(mins):.2f}), "
              f"{int((mins < scn.guard.r_safe).sum())} of {len(runs)} runs below r_safe = {scn.guard.r_safe:g} m; "
              f"{time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
