"""``wingguard campaign --splitting``: P(breach) by adaptive multilevel splitting over the runs' noise.

Importance sampling over the declared ``[search]`` box (``--importance``)
can only move the parameters; where no point of the box breaches (the
shipped default), every weight is bounded and with no breach among n
samples its interval cannot go below what plain Monte Carlo gives. What
makes a breach there is the noise of one run: a few echoes in a row that
read long while the leader brakes. Multilevel splitting goes after that.

The score of a run is the running minimum of an importance function
``xi`` (``--score``, :func:`~.evaluate.score_series`): ``S_k = min_{j<=k}
xi(j)``. ``margin`` is the separation margin ``r_true - r_safe`` itself;
``braking`` the margin left if the wingman braked once its estimate reached
r_warn. Each is at most the margin, so a breach has ``S < 0``, and the
estimate counts the breaches among the final runs (for ``margin`` the same
as ``S < 0``). Adaptive multilevel splitting (generalized AMS, Brehier,
Guyader, Lelievre et al., *Ann. Appl. Probab.* 26(6), 2016) keeps ``n``
runs and repeats:

1. the level ``L`` is the k-th largest final score; if ``L <= 0`` stop;
2. every run with a score ``>= L`` (``K >= k`` of them) is killed, and the
   estimate is multiplied by ``1 - K/n``;
3. each killed run is replaced by a clone of a survivor drawn uniformly:
   the survivor's parameters and seed, replayed to the first cycle where
   its margin fell below ``L``, and from the end of that cycle on fresh
   noise (:meth:`wingguard.sim.world.World.reseed`, a new branch seed).

At the end ``P_hat = prod_t (1 - K_t/n) * #{breach}/n``, unbiased for
P(breach) with the parameters drawn from the declared box (uniform, as
``--importance`` and ``--ce-levels 0``) and the noise of each run; for a
scenario without a ``[search]`` table, P(breach) of the scenario as written
(only the noise varies: a conditional probability at one point). A clone
is a replay, not a copy of state: a run is a pure function of (scenario,
point, seed, branch points), so every run stays reproducible
(``samples.csv`` records them all).

The interval is over ``R`` independent replicates (``--replicates``):
their mean, its standard error and a Student-t 95% interval. A replicate
whose budget (``--budget`` runs) ends before its level reaches 0 gives no
estimate of P(breach); it gives ``prod (1 - K_t/n)``, an unbiased estimate
of P(S < L) for its last level ``L > 0``, which bounds P(breach) from above;
the summary then reports that bound instead (``status`` ``budget``).
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
import time
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import stats

from ...config import Scenario
from ...errors import UsageError
from .evaluate import Evaluator, branch_spec, branched

__all__ = ["ams", "clone_job", "combine_replicates", "p_below", "splitting_campaign"]

OUTPUTS = ("splitting.json", "samples.csv", "splitting.png")  # written into --out: all it accepts there

SEED_STRIDE = 1_000_000  # run seeds of --seed S: S * SEED_STRIDE + replicate * n + i, as --importance's
BRANCH_BASE = 10**9  # branch seeds: a separate range, S * BRANCH_BASE + replicate * 10**7 + clone number


def first_below(descent: list, level: float) -> int:
    """The cycle of the first new minimum strictly below ``level`` (the run's ``descent``)."""
    for value, cycle in descent:
        if value < level:
            return int(cycle)
    raise ValueError(f"the run never falls below {level}")


def clone_job(parent: dict, level: float, branch_seed: int) -> tuple:
    """(point, seed, branches) of a clone of ``parent``: its run up to its first fall below ``level``, then new noise."""
    return parent["point"], parent["seed"], branched(parent, first_below(parent["descent"], level), branch_seed)


def ams(initial: list[tuple], run: Callable[[list[tuple]], list[dict]], n: int, k: int, budget: int,
        rng: np.random.Generator, next_branch_seed: Callable[[], int], on_level=None) -> dict:
    """One replicate of adaptive multilevel splitting.

    Parameters
    ----------
    initial : list of (point, seed, branches)
        The ``n`` first runs.
    run : callable
        Runs a list of (point, seed, branches) jobs, returns rows with
        ``score`` (the final S), ``descent`` (list of (value, cycle) where
        the running minimum fell), ``breached`` (implies score < 0) and ``ok``.
    n, k : int
        Runs kept, and the rank of the level (k-th largest score): at least
        k runs are killed per iteration.
    budget : int
        Runs at most, the first n included.
    rng : Generator
        Picks the survivors that are cloned.
    next_branch_seed : callable
        A new branch seed per clone.
    on_level : callable, optional
        Called with each iteration's record.

    Returns
    -------
    dict
        ``status`` (``reached``: the level got to 0; ``budget``; ``extinct``:
        every run tied), ``estimate`` (P(breach), None unless reached),
        ``log_p_level`` (log of prod (1 - K_t/n)), ``level`` (the last L),
        ``lineages`` (how many of the first n runs the final n descend from:
        a handful means the estimate rests on a few histories and its
        spread over replicates is not to be trusted),
        ``levels`` (one record per iteration), ``runs``, ``rows`` (every run), ``kept`` (the final n).
    """
    rows = run(initial)
    bad = [r for r in rows if not r["ok"]]
    if bad:
        raise UsageError(f"{len(bad)} runs failed (first: {bad[0]['error']}); no estimate")
    parts = list(rows)
    for i, p in enumerate(parts):
        p["root"] = i  # the first run a kept run descends from (its lineage)
    log_p, levels, runs, status, level = 0.0, [], len(rows), "budget", math.inf
    snapshots = [(math.inf, 0.0, np.array([p["score"] for p in parts]))]  # (level that made it, log_p, scores)
    while True:
        rho = np.array([p["score"] for p in parts])
        L = float(np.sort(rho)[n - k])
        if L <= 0.0:
            status = "reached"
            break
        killed = np.flatnonzero(rho >= L)
        K = len(killed)
        if K == n:
            status, log_p = "extinct", -math.inf
            break
        if runs + K > budget:
            break
        survivors = np.flatnonzero(rho < L)
        picks = survivors[rng.integers(0, len(survivors), K)]
        jobs = [clone_job(parts[j], L, next_branch_seed()) for j in picks]
        new = run(jobs)
        bad = [r for r in new if not r["ok"]]
        if bad:
            raise UsageError(f"{len(bad)} clone runs failed (first: {bad[0]['error']}); no estimate")
        for slot, j, r in zip(killed, picks, new):
            r["root"] = parts[j]["root"]
            parts[slot] = r
        rows.extend(new)
        runs += K
        log_p += math.log1p(-K / n)
        level = L
        snapshots.append((L, log_p, np.array([p["score"] for p in parts])))
        rec = {"iteration": len(levels), "level": L, "killed": K, "log_p": log_p, "runs": runs}
        levels.append(rec)
        if on_level is not None:
            on_level(rec)
    hits = sum(1 for p in parts if p["breached"])
    estimate = math.exp(log_p) * hits / n if status == "reached" else (0.0 if status == "extinct" else None)
    lineages = len({p["root"] for p in parts})
    return {"status": status, "estimate": estimate, "hits": hits, "log_p_level": log_p, "level": level,
            "lineages": lineages, "kept": parts,
            "levels": levels, "runs": runs, "rows": rows, "snapshots": snapshots}


def p_below(rep: dict, y: float) -> float:
    """A replicate's estimate of P(S < y): for any y of a replicate that reached 0, for y at or above
    the last level of one that ran out of budget.

    After the iteration at level L_t the kept runs are n draws whose
    scores all lie below L_t, and prod (1 - K/n) up to there estimates
    P(S < L_t); so for y between the next level and L_t, P(S < y) = that
    product times the share of those runs below y (the generalized AMS
    estimator with target y).
    """
    if rep["status"] == "budget" and y < rep["level"]:
        raise ValueError(f"level {y} is below the last level {rep['level']} of a replicate that ran out of budget")
    log_p, rho = next((lp, r) for lev, lp, r in reversed(rep["snapshots"]) if lev >= y)
    return math.exp(log_p) * float((rho < y).mean()) if log_p > -math.inf else 0.0


def combine_replicates(values: list[float], conf: float = 0.95) -> dict:
    """Mean of independent replicate estimates, its standard error and a Student-t interval (floored at 0)."""
    x = np.asarray(values, float)
    m = float(x.mean())
    if len(x) < 2:
        return {"mean": m, "std_error": math.nan, "ci95": [math.nan, math.nan], "replicates": len(x)}
    se = float(x.std(ddof=1) / math.sqrt(len(x)))
    t = float(stats.t.ppf(0.5 + conf / 2, len(x) - 1))
    return {"mean": m, "std_error": se, "ci95": [max(0.0, m - t * se), m + t * se], "replicates": len(x)}


def splitting_campaign(scn: Scenario, runs: int, out: Path, *, replicates: int = 4, k: int | None = None,
                       budget: int = 2000, seed: int = 0, workers: int | None = None, scheduler: str | None = None,
                       progress: bool = True, cmd: str = "wingguard campaign --splitting", score: str = "margin") -> dict:
    """``replicates`` independent AMS estimates of P(breach) over the declared space, ``runs`` runs kept each;
    ``score``: the importance function (:func:`~.evaluate.score_series`)."""
    from tqdm import tqdm

    if scn.formation.wingmen != 1:
        raise UsageError(f"--splitting: {scn.name} has formation.wingmen = {scn.formation.wingmen}; "
                         "splitting runs a pair (formation.wingmen = 1)")
    ranges = scn.search.ranges if scn.search is not None else {}  # none: P(breach) of the scenario as written
    k = max(1, runs // 10) if k is None else k
    if not 1 <= k < runs:
        raise UsageError(f"--split-k must be in 1..{runs - 1} (below --runs), got {k}")
    if budget < runs:
        raise UsageError(f"--budget ({budget}) must be at least --runs ({runs}): the first runs are part of it")
    out = Path(out)
    from ..runner import check_search_out

    check_search_out(out, OUTPUTS)
    out.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    bar = tqdm(total=budget * replicates, unit="run", desc=f"splitting {scn.name}", disable=not progress,
               dynamic_ncols=True)
    reps = []
    with Evaluator(scn, workers, scheduler, progress=bar.update, score=score, need_space=False) as ev:
        for rep in range(replicates):
            rng = np.random.default_rng([seed, 13, rep])
            U = rng.random((runs, ev.space.dim))
            base = rep * runs
            initial = [(ev.space.point(u), seed * SEED_STRIDE + base + i, ()) for i, u in enumerate(U)]
            counter = iter(range(10**7))

            def next_branch_seed(rep=rep) -> int:
                return seed * BRANCH_BASE + rep * 10**7 + next(counter)

            def run(jobs: list[tuple]) -> list[dict]:
                return ev.evaluate([(i, p, s, b) for i, (p, s, b) in enumerate(jobs)])

            def on_level(rec, rep=rep) -> None:
                bar.set_postfix_str(f"replicate {rep + 1}/{replicates}: level {rec['level']:.3f} m, "
                                    f"P({score} < level) ~ {math.exp(rec['log_p']):.1e}")

            res = ams(initial, run, runs, k, budget, rng, next_branch_seed, on_level)
            bar.update(budget - res["runs"])  # a replicate that stops early gives its remaining budget back
            res["replicate"] = rep
            reps.append(res)
    bar.close()
    reached = all(r["status"] in ("reached", "extinct") for r in reps)
    if reached:
        comb = combine_replicates([r["estimate"] for r in reps])
        quantity = "P(breach)"
    else:  # some replicate ran out of budget above 0: bound P(breach) by P(margin < the highest last level)
        top = max(r["level"] for r in reps)
        comb = combine_replicates([p_below(r, top) for r in reps])
        quantity = f"P({score} score < {top:.3f} m), an upper bound on P(breach)"
    rows = [dict(r, replicate=rep["replicate"]) for rep in reps for r in rep["rows"]]
    summary = {
        "scenario": scn.name, "filter": scn.filter.name, "trigger": scn.guard.trigger, "seed": seed,
        "method": "adaptive multilevel splitting over the runs' noise (generalized AMS)", "score": score,
        "space": {kk: list(v) for kk, v in ranges.items()},
        "nominal": "uniform on the declared box" if ranges else "the scenario as written (no [search]): noise only",
        "runs_kept": runs, "k": k, "budget_per_replicate": budget, "status": "reached" if reached else "budget",
        "quantity": quantity, "p_breach" if reached else "p_bound": comb["mean"],
        "std_error": comb["std_error"], "ci95": comb["ci95"], "interval":
        f"Student-t over {len(reps)} independent replicates", "runs_total": len(rows),
        "breaching_runs": sum(1 for r in rows if r["breached"]),
        "min_separation": min(r["min_separation"] for r in rows),
        "replicates": [{kk: v for kk, v in r.items() if kk not in ("rows", "snapshots", "kept")} for r in reps],
        "elapsed_s": round(time.perf_counter() - t0, 1), "command": cmd,
    }
    keys = list(ranges)
    with open(out / "samples.csv.tmp", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["replicate", "run", "lineage", "seed", "branches", *keys, "rho", "score", "min_separation",
                     "breached"])
        for i, r in enumerate(rows):
            wr.writerow([r["replicate"], i, r["root"], r["seed"], branch_spec(r.get("branches", [])), *[repr(r["point"][kk]) for kk in keys], r["rho"],
                         r["score"], r["min_separation"], r["breached"]])
    (out / "samples.csv.tmp").replace(out / "samples.csv")
    lo, hi = comb["ci95"]
    _plot(reps, out / "splitting.png", scn, score, f"{quantity} = {comb['mean']:.2e} (95% CI {lo:.1e} to {hi:.1e}, "
          f"{len(reps)} replicates, {len(rows)} runs)")
    (out / "splitting.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _plot(reps: list[dict], path: Path, scn: Scenario, score: str, result: str) -> None:
    """P(S < L) against L for each replicate: the tail of the score the splitting walked down."""
    from ...report.plots import plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    for rep in reps:
        lo = max(rep["level"] if rep["status"] == "budget" else 0.0, float(np.min(rep["snapshots"][-1][2])))
        hi = float(np.quantile(rep["snapshots"][0][2], 0.99))  # the first runs' spread, without the far tail
        ys = np.linspace(lo, hi, 400)
        ps = np.array([p_below(rep, y) for y in ys])
        line, = ax.plot(ys, np.where(ps > 0, ps, np.nan), lw=1.2,
                        label=f"replicate {rep['replicate'] + 1}: {rep['status']}, {rep['runs']} runs, "
                              f"{rep['lineages']} lineage{'s' if rep['lineages'] != 1 else ''}")
        if rep["status"] == "reached" and rep["estimate"]:
            ax.plot([0.0], [rep["estimate"]], "o", color=line.get_color())
    ax.axvline(0.0, color="k", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("level L (m): a run's min r - r_safe below L" if score == "margin" else
                  f"level L (m): a run's min {score} score (braking margin) below L")
    ax.set_ylabel(f"P({score} < L)")
    ax.set_title(f"{scn.name} ({scn.filter.name}, {scn.guard.trigger} trigger): multilevel splitting, "
                 f"{score} score; dot: P(breach)\n" + "\n".join(textwrap.wrap(result, 75)), fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
