"""Where the shipped default's envelope has a boundary: P(breach) on a grid of leader deceleration and outage start.

    nice -n 10 python benchmarks/envelope_boundary.py [--runs 200] [--decel 2.0,2.5,2.85,3.0]
        [--start 23.0,23.5,23.8,23.99,24.2] [--length 6.95] [--loss 0.2] [--set guard.trigger=probabilistic]

Multilevel splitting over `paper`'s declared envelope collapsed onto one
point (docs/campaign.md): the radio drops out 0.01 s before the leader's
hard stop at 24 s, at 2.85 m/s^2, and there plain Monte Carlo breached 2 of
1,000 runs of the default as it was (``--set filter.stale_input_var=0``; the
default now flies 4 and breached none of the same 1,000). This maps the
neighbourhood of that point: for each cell, guarded
runs with fresh seeds (run seeds 700000 + k, the same in every cell), the
breach count with its exact (Clopper-Pearson) 95% interval, and the margin
min r - r_safe (median, 1st percentile, minimum). ``--set KEY=VALUE`` changes
the scenario first (e.g. the trigger), so two rules compare on the same seeds.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from wingguard.campaign.search.evaluate import Evaluator
from wingguard.campaign.spec import parse_overrides
from wingguard.campaign.stats import clopper_pearson
from wingguard.config import ScenarioError, load_scenario
from wingguard.errors import UsageError

SEED_BASE = 700_000


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--runs", type=int, default=200, help="guarded runs per cell (default 200)")
    ap.add_argument("--decel", type=_floats, default=[2.0, 2.5, 2.85, 3.0], help="leader.decel values (m/s^2)")
    ap.add_argument("--start", type=_floats, default=[23.0, 23.5, 23.8, 23.99, 24.2],
                    help="radio.outage_start values (s); the leader's first stop is at 24 s")
    ap.add_argument("--length", type=float, default=6.95, help="radio.outage_length (s)")
    ap.add_argument("--loss", type=float, default=0.2, help="radio.loss_good")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario override applied first (repeatable), e.g. guard.trigger=probabilistic")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    try:
        over = parse_overrides(args.set)
        scn = load_scenario(args.scenario).with_overrides(**over)
    except (UsageError, ScenarioError) as exc:  # one line naming what was wrong, never a traceback
        print(f"envelope_boundary: {exc}".splitlines()[0], file=sys.stderr)
        sys.exit(2)
    cells = [(d, s) for d in args.decel for s in args.start]
    jobs = [(i * args.runs + k, {"leader.decel": d, "radio.loss_good": args.loss, "radio.outage_start": s,
                                 "radio.outage_length": args.length}, SEED_BASE + k)
            for i, (d, s) in enumerate(cells) for k in range(args.runs)]
    t0 = time.perf_counter()
    with Evaluator(scn, args.workers) as ev:
        rows = ev.evaluate(jobs)
    print(f"{scn.name} ({scn.filter.name}, {scn.guard.trigger} trigger){' ' + str(over) if over else ''}: "
          f"loss {args.loss:g}, outage {args.length:g} s; {args.runs} guarded runs per cell, seeds "
          f"{SEED_BASE}..{SEED_BASE + args.runs - 1}; {time.perf_counter() - t0:.0f} s")
    print(f"{'decel':>6} {'outage at':>9} {'breaches':>9} {'P(breach) 95% CI':>22} {'median':>7} {'1%':>6} {'min':>7}")
    for i, (d, s) in enumerate(cells):
        rr = rows[i * args.runs:(i + 1) * args.runs]
        bad = [r for r in rr if not r["ok"]]
        if bad:
            print(f"{d:6.2f} {s:9.2f} {len(bad)} runs failed (first: {bad[0]['error']})")
            continue
        m = np.array([r["rho"] for r in rr])
        k = int((m < 0).sum())
        lo, hi = clopper_pearson(k, len(m), 0.95)
        print(f"{d:6.2f} {s:9.2f} {k:5d}/{len(m):<3d} {f'[{lo:.1e}, {hi:.1e}]':>22} {np.median(m):7.3f} "
              f"{np.quantile(m, 0.01):6.3f} {m.min():+7.3f}")


if __name__ == "__main__":
    main()
