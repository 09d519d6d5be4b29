"""``wingguard falsify``: CMA-ES over the declared [search] space, minimizing the separation robustness.

Every evaluation is one guarded run at a point of the space. By default
each evaluation gets its own run seed (``S * 1e6 + evaluation``): the
noise realization is part of the disturbance searched, as in adaptive
stress testing, and CMA-ES moves towards parameters where low robustness
is likely. With ``fixed_noise`` every evaluation uses run seed ``S``, so the
objective is a deterministic function of the point. Either way the search
is reproducible: the optimizer is seeded and results are gathered in
evaluation order. The search stops at the budget (or, with
``until_breach``, after the generation that found the first breach).
Outputs: ``falsify.json`` (evaluations, best robustness, breach found,
the worst point, the first breach's evaluation number), ``evaluations.csv``,
``worst.toml`` (a plain scenario: ``wingguard run worst.toml --seed W``, W the worst run's seed,
replays the worst run) and ``robustness.png``.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from ...config import Scenario, apply_search_point
from ...errors import UsageError
from .evaluate import Evaluator, branch_spec, branched

__all__ = ["falsify", "scenario_toml", "write_worst"]

OUTPUTS = ("falsify.json", "evaluations.csv", "worst.toml", "robustness.png")  # written into --out: all it accepts there

SIGMA0 = 0.2  # initial CMA-ES step size, in units of each range
INIT = 8  # points of the initial Sobol design
NEIGHBOURS = 8  # evaluations per generation around the incumbent, with its run seed
NEIGHBOUR_STEP = 0.1  # their step, in units of each range
BRANCHES = 0  # evaluations per generation that replay the incumbent and draw new noise before its closest approach
# (4 measured no better than none on search_akf: median 31.5 against 27 evaluations to a breach, docs/campaign.md)
BRANCH_LEADS = (5, 10, 20, 40)  # cycles before the incumbent's closest approach where they branch, in turn
BRANCH_BASE = 10**9  # branch seeds of --seed S: S * BRANCH_BASE + evaluation (a stream apart from run seeds)


SEED_STRIDE = 1_000_000


def run_seed(seed: int, evaluation: int, fixed_noise: bool) -> int:
    """The run seed of one evaluation (0-based)."""
    return seed if fixed_noise else seed * SEED_STRIDE + evaluation


def _fitness(row: dict) -> float:
    # a run that failed cannot be scored: worst fitness, so the search moves away (it is reported)
    return row["rho"] if row["ok"] and math.isfinite(row["rho"]) else 1e9


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def scenario_toml(scn: Scenario, header: str = "") -> str:
    """A scenario as TOML that ``load_scenario`` reads back to the same scenario (None keys omitted)."""
    import tomli_w

    data = _clean(scn.model_dump(mode="json"))
    data.pop("search", None)
    return header + tomli_w.dumps(data)


def write_worst(scn: Scenario, point: dict, seed: int, path: Path, cmd: str, branches=()) -> Scenario:
    """Write the scenario at ``point`` as a plain scenario file; returns that scenario."""
    worst = apply_search_point(scn, point).model_copy(update={"name": f"{scn.name}-worst"})
    shown = ", ".join(f"{k} = {v:.6g}" for k, v in point.items())
    extra = "".join(f" --branch {c}:{b}" for _, c, b in branches)
    header = (f"# The worst case found by: {cmd}\n# point: {shown}\n"
              f"# replay: wingguard run {path.name} --seed {seed}{extra}\n")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(scenario_toml(worst, header))
    tmp.replace(path)
    return worst


def _plot(rows: list[dict], r_safe_hit: int | None, path: Path, title: str) -> None:
    from ...report.plots import plt

    rho = np.array([r["rho"] for r in rows], float)
    n = np.arange(1, len(rho) + 1)
    best = np.fmin.accumulate(np.where(np.isfinite(rho), rho, np.inf))
    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    src = np.array([r.get("source", "cma") for r in rows])
    for name, color, label in (("init", "tab:green", "Sobol design (fresh noise)"),
                               ("cma", "tab:blue", "CMA-ES (fresh noise)"),
                               ("neighbour", "tab:orange", "neighbour of the closest miss (its run seed)"),
                               ("branch", "tab:purple", "closest miss replayed, new noise before its approach")):
        m = src == name
        if m.any():
            ax.scatter(n[m], rho[m], s=10, color=color, alpha=0.7, label=label)
    ax.step(n, best, where="post", color="k", label="best so far")
    ax.axhline(0.0, color="tab:red", ls="--", label="r = r_safe (breach below)")
    if r_safe_hit is not None:
        ax.axvline(r_safe_hit, color="tab:red", alpha=0.4, label=f"first breach: evaluation {r_safe_hit}")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("robustness of always (r >= r_safe), m")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _branch_of(inc: dict, lead: int, branch_seed: int) -> tuple:
    """The incumbent's noise up to ``lead`` cycles before its closest approach, fresh noise from there."""
    return branched(inc, max(0, int(inc["descent"][-1][1]) - lead), branch_seed)


def _neighbours(inc: dict, k: int, step: float, rng: np.random.Generator) -> list[np.ndarray]:
    """``k`` points around the incumbent's: Gaussian steps of ``step`` (unit-cube units), clipped to the box."""
    u0 = np.asarray(inc["u"], float)
    return [np.clip(u0 + rng.normal(0.0, step, u0.size), 0.0, 1.0) for _ in range(k)]


def falsify(scn: Scenario, budget: int, seed: int, out: Path, *, workers: int | None = None,
            scheduler: str | None = None, popsize: int | None = None, until_breach: bool = False,
            progress: bool = True, fixed_noise: bool = False, init: int = INIT, neighbours: int = NEIGHBOURS,
            sigma0: float = SIGMA0, neighbour_step: float = NEIGHBOUR_STEP, branches: int = BRANCHES,
            cmd: str = "wingguard falsify") -> dict:
    """Search for the minimum separation robustness; writes the outputs to ``out`` and returns the summary.

    ``init`` points of a scrambled Sobol design come first (fresh seeds); CMA-ES then starts at the
    best of them (the centre without a design) with step ``sigma0``. Each generation adds
    ``neighbours`` evaluations around the incumbent (the lowest robustness so far) that keep its run
    seed: the noise realization that brought it close is kept while the point moves a little. And
    ``branches`` evaluations at the incumbent's point that replay its run to 5, 10, 20 or 40 cycles
    before its closest approach and draw new noise from there (multilevel splitting's branch,
    :meth:`wingguard.sim.world.World.reseed`): where a breach is a matter of a few unlucky echoes,
    the search keeps the approach that brought the incumbent close and tries new echoes on it.
    """
    import cma
    from scipy.stats import qmc
    from tqdm import tqdm

    if budget < 1:
        raise UsageError(f"--budget must be at least 1, got {budget}")
    if init < 0 or neighbours < 0 or branches < 0:
        raise UsageError(f"--init, --neighbours and --branches must be at least 0, got {init}, {neighbours} "
                         f"and {branches}")
    out = Path(out)
    from ..runner import check_search_out

    check_search_out(out, OUTPUTS)
    out.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    bar = tqdm(total=budget, unit="run", desc=f"falsify {scn.name}", disable=not progress, dynamic_ncols=True)
    rows: list[dict] = []
    rng = np.random.default_rng([seed, 5])

    def breached() -> bool:
        return any(r["ok"] and r["rho"] < 0 for r in rows)

    def run(points: list, sources: list[str], seeds: list[int | None], ev: Evaluator,
            brs: list[tuple] | None = None) -> list[dict]:
        room = budget - len(rows)
        brs = brs or [()] * len(points)
        points, sources, seeds, brs = points[:room], sources[:room], seeds[:room], brs[:room]
        jobs = [(len(rows) + i, ev.space.point(u), run_seed(seed, len(rows) + i, fixed_noise) if sd is None else sd,
                 br) for i, (u, sd, br) in enumerate(zip(points, seeds, brs))]
        got = ev.evaluate(jobs)
        for u, src, r in zip(points, sources, got):
            r["u"] = [float(x) for x in u]
            r["source"] = src
        rows.extend(got)
        return got

    with Evaluator(scn, workers, scheduler, progress=bar.update) as ev:
        space = ev.space
        x0 = [0.5] * space.dim
        sobol = qmc.Sobol(space.dim, scramble=True, seed=np.random.default_rng([seed, 3]))
        if init > 0:
            design = sobol.random(init)
            got = run(list(design), ["init"] * len(design), [None] * len(design), ev)
            ok0 = [r for r in got if r["ok"]]
            if ok0:
                x0 = min(ok0, key=lambda r: r["rho"])["u"]
        opts = {"bounds": [0.0, 1.0], "seed": seed + 1, "verbose": -9}  # cma: seed 0 would mean "from the clock"
        if popsize:
            opts["popsize"] = popsize
        es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
        while len(rows) < budget and not (until_breach and breached()):
            U = es.ask()
            pts, src, sds = list(U), ["cma"] * len(U), [None] * len(U)
            brs = [()] * len(U)
            ok = [r for r in rows if r["ok"]]
            if ok:
                inc = min(ok, key=lambda r: r["rho"])
                inc_br = tuple(tuple(b) for b in inc.get("branches", ()))
                if neighbours:
                    pts += _neighbours(inc, neighbours, neighbour_step, rng)
                    src += ["neighbour"] * neighbours
                    sds += [inc["seed"]] * neighbours
                    brs += [inc_br] * neighbours
                for j in range(branches):
                    e = len(rows) + len(pts)  # the evaluation number this one gets
                    pts.append(np.asarray(inc["u"], float))
                    src.append("branch")
                    sds.append(inc["seed"])
                    brs.append(_branch_of(inc, BRANCH_LEADS[j % len(BRANCH_LEADS)], seed * BRANCH_BASE + e))
            got = run(pts, src, sds, ev, brs)
            if len(got) >= len(U):
                es.tell(U, [_fitness(r) for r in got[: len(U)]])
    bar.close()
    ok = [r for r in rows if r["ok"]]
    if not ok:
        raise UsageError(f"{scn.name}: every evaluation failed (first: {rows[0]['error']})")
    worst = min(ok, key=lambda r: r["rho"])
    first = next((i + 1 for i, r in enumerate(rows) if r["ok"] and r["rho"] < 0), None)
    worst_scn = write_worst(scn, worst["point"], worst["seed"], out / "worst.toml", cmd, worst.get("branches", ()))
    summary = {
        "scenario": scn.name, "filter": scn.filter.name, "trigger": scn.guard.trigger, "seed": seed,
        "noise": "fixed: run seed S" if fixed_noise else
        "searched: run seed S * 1e6 + evaluation; neighbours keep the incumbent's",
        "worst_seed": worst["seed"], "worst_evaluation": worst["index"] + 1, "budget": budget, "evaluations": len(rows), "failed_evaluations": len(rows) - len(ok),
        "optimizer": (f"Sobol design of {init}, then CMA-ES (cma {cma.__version__}), popsize {popsize or 'default'}, "
                      f"sigma0 {sigma0} of each range, from the design's best; {neighbours} neighbours per "
                      f"generation (step {neighbour_step}, the incumbent's run seed); {branches} branches of the "
                      f"incumbent's run per generation ({', '.join(map(str, BRANCH_LEADS))} cycles before its "
                      "closest approach, new noise from there)"),
        "evaluations_by_source": {k: sum(r["source"] == k for r in rows)
                                  for k in ("init", "cma", "neighbour", "branch")},
        "worst_branches": [list(b) for b in worst.get("branches", [])],
        "space": {k: list(v) for k, v in scn.search.ranges.items()},
        "specification": f"always (r >= {scn.guard.r_safe:g}); always (evade_age <= {space.evasion_limit:g})",
        "best_robustness": worst["rho"], "breach_found": worst["rho"] < 0, "first_breach_evaluation": first,
        "worst_point": worst["point"], "worst_min_separation": worst["min_separation"],
        "worst_rho_evasion": worst["rho_evasion"], "worst_longest_evasion": worst["longest_evasion"],
        "min_rho_evasion": min(r["rho_evasion"] for r in ok),
        "evasion_spec_violated": any(r["rho_evasion"] < 0 for r in ok),
        "worst_scenario": "worst.toml", "replay": f"wingguard run {out / 'worst.toml'} --seed {worst['seed']}"
        + "".join(f" --branch {c}:{b}" for _, c, b in worst.get("branches", [])),
        "elapsed_s": round(time.perf_counter() - t0, 1),
    }
    keys = list(scn.search.ranges)
    with open(out / "evaluations.csv.tmp", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["evaluation", "source", "seed", "branches", *keys, "rho", "rho_evasion", "min_separation",
                    "breached", "n_evasions", "longest_evasion", "error"])
        for i, r in enumerate(rows):
            w.writerow([i + 1, r["source"], r["seed"], branch_spec(r.get("branches", [])),
                        *[repr(r["point"][k]) for k in keys], r["rho"], r["rho_evasion"],
                        r["min_separation"], r["breached"], r["n_evasions"], r["longest_evasion"], r["error"] or ""])
    (out / "evaluations.csv.tmp").replace(out / "evaluations.csv")
    title = (f"{scn.name} ({scn.filter.name}, {scn.guard.trigger}), seed {seed}: best robustness "
             f"{worst['rho']:+.3f} m after {len(rows)} evaluations")
    _plot(rows, first, out / "robustness.png", title)
    (out / "falsify.json").write_text(json.dumps(summary, indent=2) + "\n")
    summary["_worst_scenario"] = worst_scn
    return summary
