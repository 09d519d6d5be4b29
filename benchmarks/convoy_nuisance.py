"""Where the convoy's nuisance evasions come from: every one of them, per link, with what the wingman saw.

Run: nice -n 10 python benchmarks/convoy_nuisance.py [--seeds 150] [--scenario convoy]
     [--set guard.trigger=probabilistic --set formation.wingmen=8 ...] [--workers 2]

Every seed runs once with the guard on. For each nuisance evasion (an evasion during which the true separation
stayed above r_warn, as summary.json counts it) it prints the link, the time, the trigger's reason, the true and
estimated range, the estimate's variance, the radio age, what the leader was doing (its maneuver code, 0 =
cruising) and whether the predecessor was evading at the time. They are classed as

* ``start-up``: within the first 3 s (the track's first echoes and the phase lock settling);
* ``manoeuvre``: while the leader runs a manoeuvre, or while the predecessor is evading;
* ``other``.

A table counts runs with a nuisance evasion per link and class; the per-wingman cross-talk counters (echoes the
world made early, echoes refused as disagreeing with the radio range, refused as masked) are summed over runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from wingguard.campaign.spec import parse_overrides
from wingguard.config import load_scenario
from wingguard.progress import Progress
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize
from wingguard.types import Mode

START_UP = 3.0  # s


def _one(job):
    name, overrides, seed = job
    scn = load_scenario(name).with_overrides(**overrides)
    rec = run_closed_loop(scn, seed)
    s = summarize(rec)
    found = []
    for i, p in enumerate(s["pairs"]):
        d = rec.chain[i].data
        pred = rec.chain[i - 1].data if i > 0 else None
        for ev in p["evasions"]:
            if not ev["nuisance"]:
                continue
            k = int(np.argmin(np.abs(d["t"] - ev["start"])))
            reason = next((e.reason for e in rec.chain[i].events
                           if e.new == Mode.EVADE and abs(e.t - ev["start"]) < 1e-3), "?")  # starts are rounded to ms
            pred_evading = False
            if pred is not None:
                kp = int(np.searchsorted(pred["t"], ev["start"]))
                pred_evading = bool((pred["mode"][max(0, kp - 10):kp + 1] == int(Mode.EVADE)).any())
            man = int(d["maneuver"][k]) if np.isfinite(d["maneuver"][k]) else 0
            cls = ("start-up" if ev["start"] < START_UP else
                   "manoeuvre" if man != 0 or pred_evading else "other")
            found.append((p["link"], cls, ev["start"], ev["min_true_separation"], reason, float(d["r_true"][k]),
                          float(d["r_hat"][k]), float(d["var_r"][k]), float(d["radio_age"][k]), man, pred_evading))
    counters = [(a["stats"].get("crosstalk_echoes", 0), a["stats"].get("echoes_refused", 0),
                 a["stats"].get("echoes_masked", 0)) for a in s["agents"]]
    return seed, len(s["pairs"]), found, counters, [p["min_separation"] for p in s["pairs"]], \
        [p["breaches"] > 0 for p in s["pairs"]]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="convoy")
    ap.add_argument("--seeds", type=int, default=150)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override, e.g. guard.trigger=probabilistic (repeatable)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = ap.parse_args()
    try:
        overrides = parse_overrides(args.set)
        load_scenario(args.scenario).with_overrides(**overrides)
    except Exception as exc:  # one line naming what was wrong, never a traceback
        print(f"convoy_nuisance: {args.scenario} with {' '.join(args.set)}: {exc}".splitlines()[0],
              file=sys.stderr)
        return 2
    print("command: python benchmarks/convoy_nuisance.py " + " ".join(sys.argv[1:]))
    jobs = [(args.scenario, overrides, s) for s in range(args.seeds)]
    t0 = time.monotonic()
    prog = Progress(len(jobs), f"convoy_nuisance {args.scenario}")
    results = []
    with ProcessPoolExecutor(args.workers) as pool:
        for fut in as_completed([pool.submit(_one, j) for j in jobs]):
            results.append(fut.result())
            prog.update(1)
    prog.close()
    results.sort()
    n = len(results)
    links = results[0][1]
    print(f"{n} guarded runs in {time.monotonic() - t0:.0f} s on {args.workers} workers")
    print("\n| seed | link | class | start | min true r | reason | r_true | r_hat | var_r | radio age | "
          "maneuver | predecessor evading |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for seed, _, found, _, _, _ in results:
        for (link, cls, t, minr, reason, rt, rh, vr, age, man, pe) in found:
            print(f"| {seed} | {link} | {cls} | {t:.2f} s | {minr:.2f} m | {reason} | {rt:.2f} m | {rh:.2f} m | "
                  f"{vr:.3f} m² | {age:.2f} s | {man} | {'yes' if pe else 'no'} |")
    print("\n| link | runs with a nuisance evasion | start-up | manoeuvre | other | runs breaching | "
          "min separation | cross-talk echoes | refused (radio range) | refused (masked) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for i in range(links):
        runs = {c: 0 for c in ("any", "start-up", "manoeuvre", "other")}
        for _, _, found, _, _, _ in results:
            mine = [f for f in found if f[0] == i + 1]
            runs["any"] += bool(mine)
            for c in ("start-up", "manoeuvre", "other"):
                runs[c] += any(f[1] == c for f in mine)
        xt = [sum(r[3][i][j] for r in results) for j in range(3)]
        br = sum(r[5][i] for r in results)
        mn = min(r[4][i] for r in results)
        print(f"| {i + 1} | {runs['any']}/{n} ({runs['any'] / n:.1%}) | {runs['start-up']} | {runs['manoeuvre']} | "
              f"{runs['other']} | {br}/{n} | {mn:.2f} m | {xt[0]} | {xt[1]} | {xt[2]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
