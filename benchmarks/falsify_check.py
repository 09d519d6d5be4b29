"""Falsifier acceptance: evaluations to the first breach over several seeds, against plain Monte Carlo.

    nice -n 10 python benchmarks/falsify_check.py benchmarks/scenarios/search_akf.toml --seeds 1,2,3,4,5
    nice -n 10 python benchmarks/falsify_check.py paper --filter akf

Each seed runs the search of ``wingguard falsify SCENARIO --budget B --seed S --until-breach`` once per
variant (``--variants``, default both):

* ``cma``: the first falsifier, CMA-ES from the centre, step 0.3, no initial design, no neighbours
  (``wingguard falsify --init 0 --neighbours 0 --sigma0 0.3``);
* ``default``: what ``wingguard falsify`` does now: a Sobol design of 8, CMA-ES from its best with step
  0.2, and 8 neighbours of the incumbent per generation that keep its run seed (step 0.1);
* ``n4s05``, ``i16``: the same with 4 neighbours at step 0.05, or a design of 16 (measured, not kept).

It prints the evaluations each needed, their median per variant, next to 1/p, the mean number of plain
Monte Carlo runs to the first breach at a per-run breach probability p (``--p``, default 0.03: the
README's 6/200 for akf), and the commit it measured.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from wingguard.campaign.search.falsify import falsify
from wingguard.config import load_scenario

VARIANTS = {
    "cma": {"init": 0, "neighbours": 0, "sigma0": 0.3},
    "default": {},
    # measured and not kept (docs/campaign.md): fewer neighbours, a shorter step, a longer design
    "n4s05": {"neighbours": 4, "neighbour_step": 0.05},
    "i16": {"init": 16},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--filter", help="estimator in the loop (default: the scenario's)")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--budget", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", default="cma,default", help=f"comma-separated, from {', '.join(VARIANTS)}")
    ap.add_argument("--p", type=float, default=0.03, help="plain Monte Carlo's per-run breach probability")
    args = ap.parse_args()
    scn = load_scenario(args.scenario)
    if args.filter:
        scn = scn.with_overrides(**{"filter.name": args.filter})
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                         cwd=Path(__file__).parent).stdout.strip() or "unknown"
    print(f"{scn.name} ({scn.filter.name}, {scn.guard.trigger} trigger), budget {args.budget}, commit {rev}")
    seeds = [int(x) for x in args.seeds.split(",")]
    medians = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variants.split(","):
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
