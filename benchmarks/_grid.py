"""The grid search shared by calibration_study.py and range_nees.py: every setting of a grid of scenario keys on
the training seeds of ``paper``, scored against a reference, ranked by NEES pass among the settings within 5% of
the reference's RMSE on every state with 2-sigma coverage of r >= 93%."""

from __future__ import annotations

import itertools
import json
from pathlib import Path


def grid_search(evaluate, fmt, row: str, seeds: list[int], grid: dict, base: dict, workers: int,
                reference: str, json_path: str | None = None) -> list:
    """Run ``evaluate("paper", base | setting, seeds, (row,), workers)`` for every setting of ``grid``
    (key -> values), print each with ``fmt`` and the ranking; return [(overrides, result, worst RMSE ratio)]."""
    ref = evaluate("paper", {}, seeds, (row,), workers)[row]
    print(f"{reference}:")
    print(fmt(row, ref), flush=True)
    keys = list(grid)
    out = []
    for vals in itertools.product(*(grid[k] for k in keys)):
        ov = base | dict(zip(keys, vals))
        d = evaluate("paper", ov, seeds, (row,), workers)[row]
        worst = max(d[f"rmse_{k}"] / ref[f"rmse_{k}"] for k in "rua")
        out.append((ov, d, worst))
        print(" ".join(f"{k.split('.')[-1]}={v:g}" for k, v in zip(keys, vals)), f"worst RMSE ratio {worst:.3f}")
        print(fmt(row, d), flush=True)
    ok = [o for o in out if o[2] <= 1.05 and o[1]["cov2_r"] >= 0.93]
    print(f"\n{len(ok)} of {len(out)} settings within 5% RMSE and >= 93% coverage; best by NEES pass:")
    for ov, d, worst in sorted(ok, key=lambda o: -o[1]["anees_pass"])[:5]:
        print(" ", {k: ov[k] for k in keys}, f"worst RMSE ratio {worst:.3f}")
        print(fmt(row, d))
    print("best by NEES pass at any RMSE:")
    for ov, d, worst in sorted(out, key=lambda o: -o[1]["anees_pass"])[:3]:
        print(" ", {k: ov[k] for k in keys}, f"worst RMSE ratio {worst:.3f}")
        print(fmt(row, d))
    if json_path:
        Path(json_path).write_text(json.dumps([{"overrides": ov, "result": d, "worst_rmse_ratio": w}
                                               for ov, d, w in out], indent=1))
        print(f"wrote {json_path}")
    return out


def map_jobs(job, jobs: list, workers: int) -> list:
    """``[job(j) for j in jobs]``, in a process pool when ``workers`` > 1 (the seeds' runs are independent)."""
    if workers <= 1:
        return [job(j) for j in jobs]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(job, jobs, chunksize=max(1, len(jobs) // (4 * workers))))


def ensemble_scores(scs: list[dict], ne, ratio, man, warmup_steps: int) -> dict:
    """What both studies report of one row over the runs: the runs' mean RMSE, the ensemble NEES band pass, the
    per-run 95% band pass, the mean NEES after the warm-up, r's 2-sigma coverage, e^2/sigma^2 per state steady
    and maneuvering. ``ne`` (runs x steps), ``ratio`` (runs x steps x 3), ``man`` (runs x steps, bool)."""
    import numpy as np
    from scipy import stats

    from wingguard.report.filters import pass_rate

    lo1, hi1 = stats.chi2.ppf(0.025, 3), stats.chi2.ppf(0.975, 3)
    d = {f"rmse_{k}": float(np.mean([s[f"rmse_{k}"] for s in scs])) for k in "rua"}
    d["anees_pass"] = pass_rate(ne, 3)
    fin = np.isfinite(ne)
    d["perrun_pass"] = float(np.mean((ne[fin] >= lo1) & (ne[fin] <= hi1)))
    d["anees"] = float(np.nanmean(ne[:, warmup_steps:]))
    d["cov2_r"] = float(np.mean([s["cov2_r"] for s in scs]))
    for ph, m in (("steady", ~man), ("man", man)):
        d[f"ratio_{ph}"] = [float(np.nanmean(ratio[..., j][m])) for j in range(3)]
    return d


def run_study(prog: str, evaluate, fmt, seeds_of, scenarios: dict, variants: dict, names: list[str],
              scens: list[str], rows: tuple[str, ...], train: str, score: str, workers: int,
              json_path: str | None) -> int:
    """Each variant on the training seeds of ``paper`` (``train``) and on the held-out seeds (``score``) of every
    scenario in ``scens``; printed row by row with ``fmt``, and written to ``json_path`` if given. Exit status 2
    (one line naming the variant) when a variant's keys do not load."""
    import sys
    import time

    from wingguard.config import ScenarioError

    doc = {}
    for phase, text in (("train", train), ("score", score)):
        if text == "none":
            continue
        seeds = seeds_of(text)
        for scen in scens if phase == "score" else ["paper"]:
            for v in names:
                t0 = time.time()
                try:
                    res = evaluate(scenarios[scen], variants[v], seeds, rows, workers)
                except ScenarioError as exc:
                    print(f"{prog}: variant {v}: {exc}".splitlines()[0], file=sys.stderr)
                    return 2
                print(f"[{phase} seeds {text}] {scen} / {v} ({time.time() - t0:.0f} s)", flush=True)
                for row in rows:
                    print(fmt(row, res[row]), flush=True)
                doc.setdefault(phase, {}).setdefault(scen, {})[v] = res
    if json_path:
        Path(json_path).write_text(json.dumps(doc, indent=1))
        print(f"wrote {json_path}")
    return 0
