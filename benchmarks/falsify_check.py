"""Falsifier acceptance: evaluations to the first breach over several seeds, against plain Monte Carlo.

    nice -n 10 python benchmarks/falsify_check.py benchmarks/scenarios/search_akf.toml --seeds 1,2,3,4,5
    nice -n 10 python benchmarks/falsify_check.py paper --filter akf

Each seed runs the search of ``wingguard falsify SCENARIO --budget B --seed S --until-breach`` once per
variant (``--variants``, default both):

* ``cma``: the first falsifier, CMA-ES from the centre, step 0.3, no initial design, no neighbours
  (``wingguard falsify --init 0 --neighbours 0 --sigma0 0.3``);
* ``default``: what ``wingguard falsify`` does now: a Sobol design of 8, CMA-ES from its best with step
  0.2, and 8 neighbours of the incumbent per generation that keep its run seed (step 0.1);
* ``branch``: the same with 4 branches of the incumbent's run per generation (``--branches 4``: its
  noise up to 5, 10, 20 or 40 cycles before its closest approach, new noise from there; measured, not
  kept);
* ``n4s05``, ``i16``: the same with 4 neighbours at step 0.05, or a design of 16 (measured, not kept).

It prints the evaluations each needed, their median per variant, next to 1/p, the mean number of plain
Monte Carlo runs to the first breach at a per-run breach probability p (``--p``, default 0.03: the
README's 6/200 for akf), and the commit it measured.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from wingguard.campaign.search.evaluate import Evaluator
from wingguard.campaign.search.falsify import falsify
from wingguard.campaign.stats import clopper_pearson
from wingguard.config import load_scenario

VARIANTS = {
    "cma": {"init": 0, "neighbours": 0, "sigma0": 0.3},
    "default": {},
    "branch": {"branches": 4},  # measured, not kept (docs/campaign.md)
    # measured and not kept (docs/campaign.md): fewer neighbours, a shorter step, a longer design
    "n4s05": {"neighbours": 4, "neighbour_step": 0.05},
    "i16": {"init": 16},
}


MC_SEED_BASE = 500_000


def plain_mc(scn, n: int, point: dict, workers: int) -> None:
    """Guarded runs at one point with fresh seeds: the breach rate a search is compared with."""
    t0 = time.perf_counter()
    with Evaluator(scn, workers) as ev:
        rows = ev.evaluate([(k, point, MC_SEED_BASE + k) for k in range(n)])
    rho = np.array([r["rho"] for r in rows])
    k = int((rho < 0).sum())
    lo, hi = clopper_pearson(k, n, 0.95)
    print(f"plain Monte Carlo at {point or 'the nominal point'}, seeds {MC_SEED_BASE}..{MC_SEED_BASE + n - 1}: "
          f"{k}/{n} breaches = {k / n:.2%} [{lo:.2%}, {hi:.2%}]; robustness {rho.mean():.3f} +- {rho.std():.3f} m, "
          f"min {rho.min():+.3f} m; {time.perf_counter() - t0:.0f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--filter", help="estimator in the loop (default: the scenario's)")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--budget", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", default="cma,default", help=f"comma-separated, from {', '.join(VARIANTS)}")
    ap.add_argument("--p", type=float, default=0.03, help="plain Monte Carlo's per-run breach probability")
    ap.add_argument("--mc", type=int, default=0, metavar="N",
                    help="also run plain Monte Carlo: N guarded runs at --mc-point, run seeds 500000 + k")
    ap.add_argument("--mc-point", default="{}", metavar="JSON",
                    help='[search] keys to set for --mc, e.g. \'{"leader.decel": 3.0}\' (default: the nominal point)')
    args = ap.parse_args()
    scn = load_scenario(args.scenario)
    if args.filter:
        scn = scn.with_overrides(**{"filter.name": args.filter})
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                         cwd=Path(__file__).parent).stdout.strip() or "unknown"
    if subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                      cwd=Path(__file__).parent).stdout.strip():
        rev += " with uncommitted changes"
    print(f"{scn.name} ({scn.filter.name}, {scn.guard.trigger} trigger), budget {args.budget}, commit {rev}")
    seeds = [int(x) for x in args.seeds.split(",")]
    if args.mc:
        plain_mc(scn, args.mc, json.loads(args.mc_point), args.workers)
    medians = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in filter(None, args.variants.split(",")):
            needed, runs, t0 = [], 0, time.perf_counter()
            for s in seeds:
                summ = falsify(scn, args.budget, s, Path(tmp) / f"{name}-s{s}", workers=args.workers,
                               until_breach=True, progress=False, **VARIANTS[name])
                n = summ["first_breach_evaluation"]
                needed.append(n)
                runs += summ["evaluations"]
                print(f"  {name:8s} seed {s}: {'breach at evaluation ' + str(n) if n else 'no breach in ' + str(args.budget)}; "
                      f"best robustness {summ['best_robustness']:+.3f} m, by {summ['evaluations_by_source']}", flush=True)
            found = [n for n in needed if n is not None]
            medians[name] = statistics.median(n if n is not None else float("inf") for n in needed)
            print(f"{name}: breach found in {len(found)}/{len(needed)} seeds; evaluations {needed}; median "
                  f"{medians[name]}; {runs} runs in {time.perf_counter() - t0:.0f} s", flush=True)
    print(f"plain Monte Carlo at p = {args.p:g} needs 1/p = {1 / args.p:.1f} runs on average; medians: "
          + ", ".join(f"{k} {v}" for k, v in medians.items()))


if __name__ == "__main__":
    main()
