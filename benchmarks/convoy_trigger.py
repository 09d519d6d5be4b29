"""Nuisance evasions and safety of the convoy per link, by trigger (guarded runs only).

Run: nice -n 10 python benchmarks/convoy_trigger.py [--seeds 100] [--triggers threshold,probabilistic]
     [--loss 0.02,0.2] [--workers 2] [--scenario convoy]

For each trigger and each radio loss in the good state, every seed of SCENARIO runs once with the guard on
and prints per link: runs with a breach of r_safe, the worst minimum separation, runs with a nuisance
evasion (an evasion during which the true separation stayed above r_warn), and over runs the share with
string_gain <= 1 and its median. (``wingguard campaign convoy`` adds the unguarded twins, the exact
bounds and the report; this is the side-by-side of the triggers the campaign cannot sweep.)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from wingguard.config import load_scenario
from wingguard.progress import Progress
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize


def _one(job):
    name, trigger, loss, seed = job
    scn = load_scenario(name).with_overrides(**{"guard.trigger": trigger, "radio.loss_good": loss})
    s = summarize(run_closed_loop(scn, seed))
    links = [(p["link"], p["breaches"] > 0, p["min_separation"], p["nuisance_evasions"] > 0) for p in s["pairs"]]
    return trigger, loss, seed, links, s["string_gain"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="convoy")
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--triggers", default="threshold,probabilistic")
    ap.add_argument("--loss", default="0.02,0.2")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = ap.parse_args()
    triggers = args.triggers.split(",")
    losses = [float(x) for x in args.loss.split(",")]
    print("command: python benchmarks/convoy_trigger.py " + " ".join(sys.argv[1:]))
    jobs = [(args.scenario, tr, lo, s) for tr in triggers for lo in losses for s in range(args.seeds)]
    res = {}
    t0 = time.monotonic()
    prog = Progress(len(jobs), f"convoy_trigger {args.scenario}")
    with ProcessPoolExecutor(args.workers) as pool:
        for fut in as_completed([pool.submit(_one, j) for j in jobs]):
            tr, lo, seed, links, gain = fut.result()
            res.setdefault((tr, lo), []).append((seed, links, gain))
            prog.update(1)
    prog.close()
    print(f"{len(jobs)} guarded runs in {time.monotonic() - t0:.0f} s on {args.workers} workers")
    print("| trigger | loss (good state) | link | runs breaching | worst min separation "
          "| runs with a nuisance evasion |")
    print("|---|---|---|---|---|---|")
    gains = []
    for (tr, lo), v in sorted(res.items()):
        n = len(v)
        for i in range(len(v[0][1])):
            col = [x[1][i] for x in v]
            print(f"| {tr} | {lo:g} | {col[0][0]} | {sum(c[1] for c in col)}/{n} | {min(c[2] for c in col):.2f} m | "
                  f"{sum(c[3] for c in col) / n:.0%} |")
        g = np.array([x[2] for x in v if x[2] is not None])
        gains.append(f"{tr}, loss {lo:g}: string gain <= 1 in {np.mean(g <= 1.0):.0%} of runs, "
                     f"median {np.median(g):.2f}, 95% quantile {np.quantile(g, 0.95):.2f}, max {g.max():.2f}")
    print("\n".join(gains))
    return 0


if __name__ == "__main__":
    sys.exit(main())
