"""Closed-loop steady-formation bias of the in-loop estimate: mean(r̂ - r), mean(zu - u), mean(ĉ... ) per R.

Run: python benchmarks/steady_bias.py [--scenario paper] [--seeds 0-19] [--R 1,2]
     [--filters akf-radio,akf-radio-tobit] [--jobs 2]

Each filter runs in the loop (``-tobit``: the same row with the echo timeout
as a censored measurement, filter.censor).

Steady formation: the guard in FORMATION, no leader maneuver for the last
3 s (the filter benchmark's maneuver tail) and t >= 5 s. Per R the
script prints, pooled over all steady steps of all seeds, the mean and a
95% interval (over seeds) of r̂ - r, of the radio-aided speed zu - u, of
c - a over the steps with a fresh speed (the known input against the true
relative acceleration) and the 2σ coverage of r̂. Target (issue 12):
|mean(r̂ - r)| <= 0.03 m at R = 1 and R = 2.
"""

from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy import stats

from wingguard.config import load_scenario
from wingguard.sim.runner import run_closed_loop

TAIL = 3.0  # s, as report/filters.MANEUVER_TAIL


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def steady_mask(d: dict, T: float) -> np.ndarray:
    man = d["maneuver"] != 0
    tail = int(round(TAIL / T))
    recent = np.convolve(man.astype(float), np.ones(tail + 1), mode="full")[: len(man)] > 0
    return (d["mode"] == 0) & ~recent & (d["t"] >= 5.0)


def one(args):
    scn, seed, filt = args
    rec = run_closed_loop(scn, seed, filter_name=filt)
    d = rec.data
    m = steady_mask(d, scn.period)
    er = (d["r_hat"] - d["r_true"])[m]
    eu = (d["zu"] - d["u_true"])[m]
    ec = (d["c"] - d["a_true"])[m & np.isfinite(d["zu"])]
    var = d["var_r"][m]
    ok = np.isfinite(er) & np.isfinite(var)
    cover = float(np.mean(er[ok] ** 2 <= 4.0 * var[ok])) if ok.any() else math.nan
    fin = lambda x: x[np.isfinite(x)]
    return seed, fin(er), fin(eu), fin(ec), cover


def ci(per_seed: list[float]) -> str:
    v = np.asarray(per_seed)
    h = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)) if len(v) > 1 else 0.0
    return f"[{v.mean() - h:+.4f}, {v.mean() + h:+.4f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--R", default="1,2", help="comma-separated sensor noise variances, m^2")
    ap.add_argument("--filters", default="akf-radio,akf-radio-tobit", help="comma-separated in-loop filter rows")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    base = load_scenario(args.scenario)
    seeds = _seeds(args.seeds)
    print(f"{args.scenario}, seeds {seeds[0]}..{seeds[-1]}; "
          f"steady formation = FORMATION, no maneuver for {TAIL} s, t >= 5 s")
    print(f"{'filter':>16}  {'R':>4}  {'steps':>6}  {'mean(r̂-r) m':>13} {'95% CI (seeds)':>20}  {'mean(zu-u) m/s':>14}  "
          f"{'mean(c-a) m/s²':>14}  {'rms(c-a)':>8}  {'2σ cover':>8}")
    for filt, R in [(f, float(x)) for f in args.filters.split(",") for x in args.R.split(",")]:
        scn = base.with_overrides(**{"sensor.noise_var": R})
        jobs = [(scn, s, filt) for s in seeds]
        if args.jobs > 1:
            with ProcessPoolExecutor(args.jobs) as pool:
                res = list(pool.map(one, jobs))
        else:
            res = [one(j) for j in jobs]
        er = np.concatenate([r[1] for r in res])
        eu = np.concatenate([r[2] for r in res])
        ec = np.concatenate([r[3] for r in res])
        cov = np.mean([r[4] for r in res])
        per = [float(np.mean(r[1])) for r in res if r[1].size]
        print(f"{filt:>16}  {R:4.1f}  {er.size:6d}  {er.mean():+13.4f} {ci(per):>20}  {eu.mean():+14.4f}  "
              f"{ec.mean():+14.4f}  {math.sqrt(np.mean(ec ** 2)):8.4f}  {100 * cov:7.1f}%", flush=True)


if __name__ == "__main__":
    main()
