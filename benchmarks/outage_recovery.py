"""Acceptance of outage survival and recovery (issue 12 item 1, docs/outage.md).

Run: nice -n 10 python benchmarks/outage_recovery.py [SCENARIO] [--seeds 200] [--start 50] [--length 10]
     [--duration S] [--workers K] [--rows outage,off,none]

Each seed of SCENARIO (default ``paper``) runs in closed loop, guard on, with one radio outage
``[start, length]`` added to ``radio.outages``. Per row it prints: runs with a breach of r_safe, the worst
minimum separation, ``formation_regained_s`` (s from the radio's return until the separation is back
within 2 m of desired and held there, summary.json) as quantiles and the share of seeds regained within
15 s, nuisance evasions per run, time in RECOVER, and how well the estimate's 2 sigma band of r covered
the truth during the outage and the 15 s after it (where the guard depends on the variance).

Rows: ``outage`` (the shipped firmware), ``off`` (the same with ``control.recover_closing = 0``: no
RECOVER, FAILSAFE holds as before), ``none`` (no outage at all: the nuisance baseline on the same seeds).
Acceptance (issue 12): 0 breaches, and regained within 15 s in >= 95% of seeds, on ``outage``.
Exit code 1 when the acceptance is not met.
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

TARGET_S = 15.0  # s after the radio's return
TARGET_SHARE = 0.95


def _scenario(name: str, row: str, start: float, length: float):
    scn = load_scenario(name)
    if row == "none":
        return scn
    over = {"radio.outages": [*map(list, scn.radio.outages), [start, length]]}
    if row == "off":
        over["control.recover_closing"] = 0.0
    return scn.with_overrides(**over)


def _one(job):
    name, row, seed, start, length, duration = job
    scn = _scenario(name, row, start, length)
    rec = run_closed_loop(scn, seed, duration=duration)
    s = summarize(rec)
    d = rec.data
    t, r, rh, vr = d["t"], d["r_true"], d["r_hat"], d["var_r"]
    win = (t >= start) & (t < start + length + TARGET_S) & np.isfinite(rh) & np.isfinite(vr)
    cover = np.abs(rh[win] - r[win]) <= 2.0 * np.sqrt(vr[win])
    return (row, seed, s["breaches"], s["min_separation"], s.get("formation_regained_s"), s["nuisance_evasions"],
            s["time_in_recover"], int(cover.sum()), int(win.sum()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="paper")
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--start", type=float, default=50.0, help="s, the outage's start")
    ap.add_argument("--length", type=float, default=10.0, help="s, the outage's length")
    ap.add_argument("--duration", type=float, default=None, help="s, shorter runs (default: the scenario's)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--rows", default="outage", help="comma list of outage, off, none")
    args = ap.parse_args()
    rows = args.rows.split(",")
    bad = [r for r in rows if r not in ("outage", "off", "none")]
    if bad or args.seeds < 1 or args.workers < 1:
        print(f"outage_recovery: error: --rows {args.rows!r} must be a comma list of outage, off, none; "
              f"--seeds and --workers >= 1", file=sys.stderr)
        return 2
    print("command: python benchmarks/outage_recovery.py " + " ".join(sys.argv[1:]))
    jobs = [(args.scenario, row, s, args.start, args.length, args.duration) for row in rows for s in range(args.seeds)]
    res: dict[str, list] = {row: [] for row in rows}
    t0 = time.monotonic()
    prog = Progress(len(jobs), f"outage_recovery {args.scenario}")
    with ProcessPoolExecutor(args.workers) as pool:
        for fut in as_completed([pool.submit(_one, j) for j in jobs]):
            out = fut.result()
            res[out[0]].append(out)
            prog.update(1)
    prog.close()
    print(f"{len(jobs)} runs in {time.monotonic() - t0:.0f} s on {args.workers} workers; outage "
          f"[{args.start:g}, {args.length:g}] s, seeds 0..{args.seeds - 1}")
    print("| row | runs breaching | worst min separation | regained within 15 s | formation_regained_s "
          "median / 95% / max | never | nuisance evasions per run | time in RECOVER per run | "
          "2-sigma coverage of r (outage + 15 s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    ok = True
    for row in rows:
        v = sorted(res[row], key=lambda x: x[1])
        n = len(v)
        breach = sum(x[2] > 0 for x in v)
        worst = min(x[3] for x in v)
        reg = [x[4] for x in v]
        nuis = sum(x[5] for x in v) / n
        rec = sum(x[6] for x in v) / n
        cov = sum(x[7] for x in v) / max(1, sum(x[8] for x in v))
        if row == "none":
            within, qs, never = "—", "—", "—"
        else:
            got = np.array([x for x in reg if x is not None])
            share = float(np.sum(got <= TARGET_S)) / n
            within = f"{share:.1%} ({int(np.sum(got <= TARGET_S))}/{n})"
            qs = (f"{np.median(got):.1f} / {np.quantile(got, 0.95):.1f} / {got.max():.1f} s" if got.size else "—")
            never = str(sum(x is None for x in reg))
            if row == "outage":
                ok = ok and breach == 0 and share >= TARGET_SHARE
        print(f"| {row} | {breach}/{n} | {worst:.2f} m | {within} | {qs} | {never} | {nuis:.3f} | {rec:.1f} s | "
              f"{cov:.1%} |")
        if row != "none":
            late = [(x[1], x[4]) for x in v if x[4] is None or x[4] > TARGET_S]
            if late:
                print(f"  {row}: seeds not regained within {TARGET_S:g} s (seed, s): {late[:20]}"
                      + (" ..." if len(late) > 20 else ""))
    if "outage" in rows:
        print(f"acceptance (0 breaches, >= {TARGET_SHARE:.0%} regained within {TARGET_S:g} s): "
              + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
