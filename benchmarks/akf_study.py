"""AKF parameter study: grid search on training seeds of `paper`, validation on four scenarios.

Run (from the repository root, venv active):

    python benchmarks/akf_study.py [--workers 2] [--json benchmarks/akf_study.json]

1. Grid over the AKF's FilterConfig parameters (s_min, rise, window,
   forgetting, memory, order) for the range-only ``akf`` row and the
   radio-aided ``akf-radio`` row on TRAINING seeds (default 1000-1005) of the
   shipped ``paper`` scenario. Objective (unit-free, lower is better):

       J = mean over runs of (rmse_r / rmse_r[kf-paper] + rmse_u / rmse_u[kf-paper]
                              + rmse_a / rmse_a[kf-paper])

   with kf-paper = make_estimator("kf-paper", scn) on the same stream (so a
   filter equal to kf-paper scores 3).
2. The top settings (top N for akf, top N for akf-radio, top N by the
   combined score J_akf/J_akf(default) + J_radio/J_radio(default)) plus the
   current defaults are scored on EVALUATION seeds (default 0-19) of paper
   and of benchmarks/scenarios/val_*.toml, next to raw, kf-paper, and
   tuned fixed-Q KFs (``tune_q`` on the same training seeds of each scenario,
   range-only = kf-tuned, radio-aided = kf-radio).

Every stream is generated once and shared by all settings (streams do not
depend on the filter). Seeds used here are disjoint from those used by
``wingguard filters`` for tuning (100000+).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

from wingguard.config import load_scenario
from wingguard.estimation.kf import KalmanFilter
from wingguard.estimation.models import q_white_jerk
from wingguard.estimation.registry import make_estimator
from wingguard.report.filters import ci95, run_estimator, score, tune_q
from wingguard.sim.streams import generate_stream

from _scenarios import SCENARIOS  # noqa: E402 (benchmarks/ is on the path when a benchmark runs)
GRID = {
    "s_min": (0.003, 0.01, 0.03, 0.1),
    "rise": (3.0, 10.0, 30.0),
    "window": (0.5, 1.5, 3.0),
    "forgetting": (0.95, 0.98, 1.0),
    "memory": (5.0, 10.0, 20.0),
    "order": (2, 3, 4),
}
QUICK_GRID = {**GRID, "memory": (10.0,), "order": (3,)}
# beyond the edges the default grid's winners sit on (rise 30, lambda 0.95, memory 5)
EXTENDED_GRID = {**GRID, "rise": GRID["rise"] + (60.0,), "forgetting": (0.9,) + GRID["forgetting"],
                 "memory": (2.5,) + GRID["memory"]}
KEYS = tuple(GRID)
ROWS = ("akf", "akf-radio")
WARMUP = 2.0  # s, as report.filters.score

# ---------------------------------------------------------------- helpers
def provenance() -> str:
    """git commit of the checkout plus a hash of the wingguard sources actually imported."""
    import hashlib
    import subprocess

    import wingguard

    src = Path(wingguard.__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted(src.rglob("*.py")) + sorted(src.rglob("*.toml")):
        h.update(f.read_bytes())
    try:
        rev = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--", "."], capture_output=True,
                               text=True, check=True).stdout.strip()
        rev += " (src modified)" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        rev = "unknown"
    return f"commit {rev}, src sha1 {h.hexdigest()[:12]}"



_SCN: dict = {}
_STREAMS: dict = {}  # (scenario, seed) -> Stream, inherited by forked workers


def scenario(name: str):
    if name not in _SCN:
        _SCN[name] = load_scenario(SCENARIOS[name])
    return _SCN[name]


def defaults() -> dict:
    f = scenario("paper").filter
    return {k: getattr(f, k) for k in KEYS}


def label(p: dict) -> str:
    return (f"s_min={p['s_min']:g} rise={p['rise']:g} win={p['window']:g} "
            f"lam={p['forgetting']:g} mem={p['memory']:g} M={p['order']}")


def fast_rmse(tr, s) -> tuple[float, float, float]:
    """rmse_r, rmse_u, rmse_a exactly as report.filters.score (without the phase split)."""
    k0 = int(round(WARMUP / s.T))
    err = np.column_stack([s.r, s.u, s.a])[k0:] - tr.x[k0:]
    out = []
    for j in range(3):
        e = err[:, j]
        e = e[np.isfinite(e)]
        out.append(float(np.sqrt(np.mean(e * e))) if e.size else math.nan)
    return tuple(out)


def run_rmse(est, s) -> tuple[float, float, float]:
    return fast_rmse(run_estimator(est, s, want_cov=False), s)


def J_of(rm: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Per-run J = sum_k rmse_k / rmse_k[kf-paper]; rm, base (runs, 3)."""
    return (rm / base).sum(axis=1)


# ---------------------------------------------------------------- worker jobs
def _gen_job(key):
    name, seed = key
    return key, generate_stream(scenario(name), seed)


def _grid_job(args):
    """Both AKF rows for one setting over the training streams of `paper`."""
    params, seeds = args
    scn = scenario("paper").with_overrides(**{f"filter.{k}": v for k, v in params.items()})
    out = {}
    for row in ROWS:
        est = make_estimator(row, scn)
        out[row] = [run_rmse(est, _STREAMS[("paper", sd)]) for sd in seeds]
    return out


def _eval_job(args):
    """Both AKF rows for one setting over the evaluation streams of one scenario (full score)."""
    name, params, seeds = args
    scn = scenario(name).with_overrides(**{f"filter.{k}": v for k, v in params.items()})
    out = {}
    for row in ROWS:
        est = make_estimator(row, scn)
        out[row] = [score(run_estimator(est, _STREAMS[(name, sd)], want_cov=False), _STREAMS[(name, sd)])
                    for sd in seeds]
    return out


def _baseline_job(args):
    """raw, kf-paper, kf-tuned, kf-radio (tuned) on one scenario: tune on train, score on eval."""
    name, train, evals = args
    scn = _SCN.get(name) or scenario(name)
    tr_streams = [_STREAMS[(name, sd)] for sd in train]
    q = tune_q(scn, tr_streams)
    qr = tune_q(scn, tr_streams, use_radio=True)
    f, T, R = scn.filter, scn.period, scn.filter_r
    ests = {
        "raw": make_estimator("raw", scn),
        "kf-paper": make_estimator("kf-paper", scn),
        "kf-tuned": KalmanFilter(T, q_white_jerk(q, T), R, gate_prob=f.gate_prob),
        "kf-radio": KalmanFilter(T, q_white_jerk(qr, T), R, gate_prob=f.gate_prob, use_input=True,
                                 use_speed=True, R_u=f.speed_var),
    }
    out = {k: [score(run_estimator(e, _STREAMS[(name, sd)], want_cov=False), _STREAMS[(name, sd)])
               for sd in evals] for k, e in ests.items()}
    return name, q, qr, out


def _pool(workers):
    return mp.get_context("fork").Pool(workers)


# ---------------------------------------------------------------- study
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--train-seeds", type=int, nargs=2, default=(1000, 1005), metavar=("FIRST", "LAST"))
    ap.add_argument("--eval-runs", type=int, default=20, help="evaluation seeds 0 .. N-1")
    ap.add_argument("--top", type=int, default=5)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="memory = 10 and M = 3 only (108 settings)")
    g.add_argument("--extended", action="store_true",
                   help="also rise 60, forgetting 0.9, memory 2.5 (2304 settings, ~2.5 min more)")
    ap.add_argument("--json", metavar="FILE", help="write all results as JSON")
    a = ap.parse_args(argv)
    t_start = time.time()
    train = list(range(a.train_seeds[0], a.train_seeds[1] + 1))
    evals = list(range(a.eval_runs))
    grid = QUICK_GRID if a.quick else (EXTENDED_GRID if a.extended else GRID)
    prov = provenance()
    print(f"# wingguard {prov}")
    settings = [dict(zip(KEYS, v)) for v in itertools.product(*(grid[k] for k in KEYS))]
    dflt = defaults()
    if dflt not in settings:
        settings.append(dflt)
    for n in SCENARIOS:
        scenario(n)

    # 1. every stream once
    keys = [(n, sd) for n in SCENARIOS for sd in train + evals]
    with _pool(a.workers) as pool:
        for key, s in pool.imap_unordered(_gen_job, keys, chunksize=4):
            _STREAMS[key] = s
    print(f"# {len(keys)} streams generated in {time.time() - t_start:.0f} s", file=sys.stderr)

    # 2. grid on paper training seeds
    base_tr = np.array([run_rmse(make_estimator("kf-paper", scenario("paper")), _STREAMS[("paper", sd)])
                        for sd in train])
    t0 = time.time()
    with _pool(a.workers) as pool:
        res = pool.map(_grid_job, [(p, train) for p in settings], chunksize=8)
    print(f"# grid: {len(settings)} settings x {len(ROWS)} rows x {len(train)} seeds in "
          f"{time.time() - t0:.0f} s", file=sys.stderr)
    Jtr = {row: np.array([J_of(np.array(r[row]), base_tr).mean() for r in res]) for row in ROWS}
    idef = settings.index(dflt)
    comb = Jtr["akf"] / Jtr["akf"][idef] + Jtr["akf-radio"] / Jtr["akf-radio"][idef]
    chosen = []
    for arr in (Jtr["akf"], Jtr["akf-radio"], comb):
        for i in np.argsort(arr, kind="stable")[: a.top]:
            if int(i) not in chosen:
                chosen.append(int(i))
    if idef not in chosen:
        chosen.append(idef)
    rank = {row: {int(i): r + 1 for r, i in enumerate(np.argsort(Jtr[row], kind="stable"))} for row in ROWS}
    rank["comb"] = {int(i): r + 1 for r, i in enumerate(np.argsort(comb, kind="stable"))}
    tag = {i: f"S{j}" for j, i in enumerate(chosen)}
    tag[idef] = "DEF"

    print(f"\n## Training grid on paper, seeds {train[0]}-{train[-1]} ({len(settings)} settings; "
          f"J = sum of RMSE ratios to kf-paper, kf-paper = 3)\n")
    print("| id | setting | J akf (rank) | J akf-radio (rank) | combined (rank) |")
    print("|---|---|---|---|---|")
    for i in chosen:
        print(f"| {tag[i]} | {label(settings[i])} | {Jtr['akf'][i]:.4f} ({rank['akf'][i]}) | "
              f"{Jtr['akf-radio'][i]:.4f} ({rank['akf-radio'][i]}) | {comb[i]:.4f} ({rank['comb'][i]}) |")
    # marginal effect of each parameter (best J over the rest of the grid)
    print("\nBest training J with one parameter fixed (akf / akf-radio):")
    for k in KEYS:
        cells = []
        for v in grid[k]:
            m = [i for i, p in enumerate(settings) if p[k] == v]
            cells.append(f"{v:g}: {Jtr['akf'][m].min():.3f}/{Jtr['akf-radio'][m].min():.3f}")
        print(f"  {k:10s} " + "  ".join(cells))

    # 3. evaluation on all scenarios
    t0 = time.time()
    jobs = [(n, settings[i], evals) for n in SCENARIOS for i in chosen]
    with _pool(a.workers) as pool:
        base_async = pool.map_async(_baseline_job, [(n, train, evals) for n in SCENARIOS])
        ev = pool.map(_eval_job, jobs, chunksize=2)
        base = {n: (q, qr, out) for n, q, qr, out in base_async.get()}
    print(f"# evaluation: {len(jobs)} (scenario, setting) jobs + baselines in {time.time() - t0:.0f} s",
          file=sys.stderr)
    evres = {(n, i): ev[j] for j, (n, i) in enumerate((n, i) for n in SCENARIOS for i in chosen)}

    def arr(scores):  # (runs, 3)
        return np.array([[s[f"rmse_{k}"] for k in "rua"] for s in scores])

    def stat(scores):
        x = arr(scores)
        return [ci95(list(x[:, j])) for j in range(3)]

    summary = {"train_seeds": train, "eval_seeds": evals, "settings": {}, "scenarios": {}}
    Jev = {}  # (scenario, row, i or baseline) -> mean J
    for n in SCENARIOS:
        q, qr, bl = base[n]
        kfp = arr(bl["kf-paper"])
        print(f"\n## {n}: eval seeds {evals[0]}-{evals[-1]}, R = {scenario(n).filter_r} m^2, "
              f"kf-tuned q = {q:.4g}, kf-radio q = {qr:.4g} m^2/s^5 (tuned on seeds {train[0]}-{train[-1]})\n")
        print("| row | setting | J | RMSE r (m) [95% CI] | RMSE u (m/s) [95% CI] | RMSE a (m/s²) [95% CI] |")
        print("|---|---|---|---|---|---|")
        sc_out = {"tuned_q": q, "radio_q": qr, "rows": {}}

        def line(row, setting, scores, key):
            st = stat(scores)
            Jm = float(J_of(arr(scores), kfp).mean()) if row != "raw" else math.nan
            Jev[(n, key)] = Jm
            cells = " | ".join("N/A" if math.isnan(m) else f"{m:.3f} [{lo:.3f}, {hi:.3f}]" for m, lo, hi in st)
            print(f"| {row} | {setting} | {'' if math.isnan(Jm) else f'{Jm:.3f}'} | {cells} |")
            sc_out["rows"][f"{row}:{setting}"] = {"J": None if math.isnan(Jm) else Jm,
                                                  **{f"rmse_{k}": st[j][0] for j, k in enumerate("rua")},
                                                  **{f"ci95_{k}": st[j][1:] for j, k in enumerate("rua")}}

        for b in ("raw", "kf-paper", "kf-tuned", "kf-radio"):
            line(b, "-", bl[b], b)
        for row in ROWS:
            for i in chosen:
                line(row, tag[i], evres[(n, i)][row], (row, i))
        summary["scenarios"][n] = sc_out

    # 4. robustness across scenarios
    print("\n## Evaluation J per scenario (lower is better; in parentheses: J / J(DEF) of the same row)\n")
    hdr = " | ".join(f"{n} akf | {n} radio" for n in SCENARIOS)
    print(f"| id | {hdr} | mean rel | worst rel |")
    print("|---|" + "---|" * (2 * len(SCENARIOS) + 2))
    rel = {}
    for i in chosen:
        cells, rs = [], []
        for n in SCENARIOS:
            for row in ROWS:
                r = Jev[(n, (row, i))] / Jev[(n, (row, idef))]
                rs.append(r)
                cells.append(f"{Jev[(n, (row, i))]:.3f} ({r:.3f})")
        rel[i] = (float(np.mean(rs)), float(np.max(rs)))
        print(f"| {tag[i]} | " + " | ".join(cells) + f" | {rel[i][0]:.3f} | {rel[i][1]:.3f} |")
    for n in SCENARIOS:
        print(f"  {n}: J kf-tuned = {Jev[(n, 'kf-tuned')]:.3f}, J kf-radio = {Jev[(n, 'kf-radio')]:.3f}")
    pick = min(chosen, key=lambda i: (rel[i][1] > 1.0 + 1e-9, rel[i][0]))
    print(f"\nAutomatic pick (lowest mean J/J(DEF) over 4 scenarios x 2 rows, never worse than DEF "
          f"if possible): {tag[pick]} = {label(settings[pick])}")

    # 5. improvement tables and the ordering check
    def pct(new, old):
        return 100.0 * (new / old - 1.0)

    for who in sorted({pick, idef}, key=lambda i: i != pick):
        print(f"\n## {tag[who]} ({label(settings[who])}) against DEF and tuned KFs (RMSE change, %; J change, %)\n")
        print("| scenario | row | vs | Δr % | Δu % | Δa % | ΔJ % |")
        print("|---|---|---|---|---|---|---|")
        for n in SCENARIOS:
            rows = summary["scenarios"][n]["rows"]
            for row, ref in (("akf", "kf-tuned"), ("akf-radio", "kf-radio")):
                me = rows[f"{row}:{tag[who]}"]
                for vs, other in (("DEF", rows[f"{row}:DEF"]), (ref, rows[f"{ref}:-"])):
                    if vs == "DEF" and who == idef:
                        continue
                    d = [pct(me[f"rmse_{k}"], other[f"rmse_{k}"]) for k in "rua"]
                    print(f"| {n} | {row} | {vs} | {d[0]:+.1f} | {d[1]:+.1f} | {d[2]:+.1f} | "
                          f"{pct(me['J'], other['J']):+.1f} |")

        print(f"\nOrdering check for {tag[who]} (non-overlapping 95% t-intervals, {len(evals)} runs): "
              "raw > kf-paper > AKF on r; AKF < kf-paper on u and a")
        print("| scenario | row | raw>kfp (r) | kfp>akf (r) | akf<kfp (u) | akf<kfp (a) | all |")
        print("|---|---|---|---|---|---|---|")
        for n in SCENARIOS:
            rows = summary["scenarios"][n]["rows"]
            raw, kfp = rows["raw:-"], rows["kf-paper:-"]
            for row in ROWS:
                me = rows[f"{row}:{tag[who]}"]
                c = [raw["ci95_r"][0] > kfp["ci95_r"][1], kfp["ci95_r"][0] > me["ci95_r"][1],
                     me["ci95_u"][1] < kfp["ci95_u"][0], me["ci95_a"][1] < kfp["ci95_a"][0]]
                print(f"| {n} | {row} | " + " | ".join("yes" if x else "NO" for x in c)
                      + f" | {'yes' if all(c) else 'NO'} |")

    summary["settings"] = {tag[i]: {"params": settings[i], "train_J": {r: float(Jtr[r][i]) for r in ROWS},
                                    "train_rank": {r: rank[r][i] for r in (*ROWS, "comb")},
                                    "eval_mean_rel": rel[i][0], "eval_worst_rel": rel[i][1]} for i in chosen}
    summary["pick"] = tag[pick]
    summary["provenance"] = prov
    if provenance() != prov:
        print("\nWARNING: wingguard sources changed while the study ran; results may mix versions",
              file=sys.stderr)
        summary["provenance"] += " (CHANGED DURING RUN)"
    summary["grid_size"] = len(settings)
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=1, default=float))
    print(f"\n# total {time.time() - t_start:.0f} s on {a.workers} processes ({os.cpu_count()} CPUs)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
