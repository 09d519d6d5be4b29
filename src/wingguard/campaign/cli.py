"""``wingguard campaign``: Monte Carlo over seeds, sweeps and filters, guarded vs unguarded twins."""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

from ..argtypes import RUNS, SEED, WORKERS, int_range, scheduler_address
from ..config import load_scenario
from ..errors import UsageError
from .search.robustness import SCORES

__all__ = ["add_commands"]


def _cmd_campaign(args) -> int:
    from ..estimation.registry import estimator_names
    from ..report.campaign import write_report
    from .runner import run_campaign
    from .spec import parse_sweeps
    from .store import ResultStore

    from ..sim.output import safe_name
    from .runner import check_campaign_out, check_scheduler
    from .spec import build_points

    scn = load_scenario(args.scenario)
    check_scheduler(args.scheduler)
    if args.importance and args.splitting:
        raise UsageError("--importance and --splitting are two estimators; choose one")
    if args.score != "margin" and not args.splitting:
        raise UsageError(f"--score {args.score}: the importance function is for --splitting only")
    if args.importance:
        return _cmd_importance(args, scn)
    if args.splitting:
        return _cmd_splitting(args, scn)
    filters = args.filters.split(",") if args.filters else [scn.filter.name]
    known = set(estimator_names())
    bad = [f for f in filters if f not in known]
    if bad and not args.allow_unknown_filters:
        raise UsageError(f"--filters: unknown {', '.join(bad)}; expected from: {', '.join(sorted(known))}")
    sweeps = parse_sweeps(args.sweep)
    build_points(scn, sweeps)  # refuse a bad sweep before anything is created
    if args.out:
        out = Path(args.out)
    else:
        out = Path("campaigns") / f"{safe_name(scn.name)}-{args.runs}"
        if not out.parent.exists():
            out.parent.mkdir()
    check_campaign_out(out)
    summary = run_campaign(scn, args.runs, filters, sweeps, out, workers=args.workers, scheduler=args.scheduler,
                           batch_size=args.batch)
    cmd = "wingguard " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "wingguard campaign"
    write_report(summary, ResultStore(out).load(), scn, out, cmd)
    for pt in summary["points"]:
        for f, st in pt["filters"].items():
            lo, hi = st["ci95_breach_guarded"]
            print(f"{pt['label']} | {f}: P(breach) guard on {st['breaches_guarded']}/{st['runs_guarded']} "
                  f"(two-sided 95% CI {lo:.2e}..{hi:.2e}; one-sided 95% upper bound "
                  f"{st['upper95_breach_guarded']:.2e}), guard off {st['breaches_unguarded']}/{st['runs_unguarded']}; "
                  f"min separation {st['min_separation_guarded']['min']:.2f} m; "
                  f"nuisance/run {st['nuisance_evasions_per_run']:.2f}")
    print(f"{summary['n_errors']} failed runs; {summary['elapsed_s']:.1f} s; wrote {out}/ (results/, summary.json, "
          f"report.md, plots)")
    return 0


def _command_line(default: str) -> str:
    return "wingguard " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else default


def _search_out(out: str | None, stem: str) -> Path:
    """``--out`` as given, or ``campaigns/<stem>`` (``campaigns/`` made if missing)."""
    if out:
        return Path(out)
    path = Path("campaigns") / stem
    if not path.parent.exists():
        path.parent.mkdir()
    return path


def _with_filter(scn, name: str | None):
    from ..estimation.registry import estimator_names

    if name is None:
        return scn
    known = set(estimator_names())
    if name not in known:
        raise UsageError(f"--filter(s): unknown {name}; expected from: {', '.join(sorted(known))}")
    return scn.with_overrides(**{"filter.name": name})


def _check_estimator_args(args, flag: str) -> None:
    """What --importance and --splitting refuse alike: a sweep (their space is [search]) and several filters."""
    if args.sweep:
        raise UsageError(f"--sweep cannot be combined with {flag} (the space is the scenario's [search])")
    if args.filters and "," in args.filters:
        raise UsageError(f"--filters {args.filters}: {flag} takes one filter")


def _cmd_importance(args, scn) -> int:
    from .search.importance import importance_campaign

    _check_estimator_args(args, "--importance")
    if args.runs < 2:
        raise UsageError(f"--runs must be at least 2 with --importance, got {args.runs}")
    if args.ce_runs < 10:
        raise UsageError(f"--ce-runs must be at least 10, got {args.ce_runs}")
    if args.ce_levels < 0:
        raise UsageError(f"--ce-levels must be 0 or more, got {args.ce_levels}")
    if scn.search is None:
        raise UsageError(f"{args.scenario}: no [search] table, nothing to sample (see docs/campaign.md)")
    scn = _with_filter(scn, args.filters)
    out = _search_out(args.out, f"{scn.name}-importance-{args.runs}-s{args.seed}")
    s = importance_campaign(scn, args.runs, out, seed=args.seed, ce_runs=args.ce_runs, ce_levels=args.ce_levels,
                            workers=args.workers, scheduler=args.scheduler,
                            cmd=_command_line("wingguard campaign --importance"))
    lo, hi = s["ci95"]
    print(f"{scn.name} | {scn.filter.name}: {s['method']}")
    for lev in s["ce_levels"]:
        print(f"  CE level {lev['level']}: {lev['n']} runs, level {lev['gamma']:.3f} m, "
              f"{lev['elite']} elite, {lev['breaches']} breaches")
    print(f"P(breach) = {s['p_breach']:.3e} (95% CI {lo:.3e}..{hi:.3e}, {s['interval']}); "
          f"{s['breaches']} breaches in {s['n']} final runs, ESS {s['ess']:.0f} (breaches: {s['ess_breaches']:.1f}), "
          f"max weight {s['max_weight']:.2f}")
    print(f"{s['runs_total']} runs; {s['elapsed_s']:.1f} s; wrote {out}/ (importance.json, samples.csv, importance.png)")
    return 0


FEW_LINEAGES = 0.05  # --splitting warns when a replicate's final runs descend from fewer of its first runs


def _cmd_splitting(args, scn) -> int:
    from .search.splitting import splitting_campaign

    _check_estimator_args(args, "--splitting")
    if args.runs < 10:
        raise UsageError(f"--runs must be at least 10 with --splitting (runs kept per replicate), got {args.runs}")
    if args.replicates < 2:
        raise UsageError(f"--replicates must be at least 2 (the interval is over replicates), got {args.replicates}")
    budget = args.budget if args.budget is not None else 20 * args.runs
    scn = _with_filter(scn, args.filters)
    out = _search_out(args.out, f"{scn.name}-splitting-{args.runs}-s{args.seed}")
    s = splitting_campaign(scn, args.runs, out, replicates=args.replicates, k=args.split_k, budget=budget,
                           seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                           cmd=_command_line("wingguard campaign --splitting"), score=args.score)
    lo, hi = s["ci95"]
    print(f"{scn.name} | {scn.filter.name}, {s['trigger']} trigger: {s['method']}, "
          f"{s['runs_kept']} runs kept, k = {s['k']}, {s['score']} score")
    for r in s["replicates"]:
        est = f"P(breach) = {r['estimate']:.3e}" if r["estimate"] is not None else \
            f"stopped at level {r['level']:.3f} m, P({s['score']} < level) = {math.exp(r['log_p_level']):.3e}"
        print(f"  replicate {r['replicate'] + 1}: {r['status']}, {r['runs']} runs, {len(r['levels'])} levels, "
              f"{r['lineages']} of {s['runs_kept']} lineages left; {est}")
    few = [r["replicate"] + 1 for r in s["replicates"] if r["lineages"] < FEW_LINEAGES * s["runs_kept"]]
    if few:
        print(f"warning: replicate{'s' if len(few) > 1 else ''} {', '.join(map(str, few))} ended with its kept runs "
              f"descended from fewer than {FEW_LINEAGES:.0%} of its first runs: the estimate rests on a few "
              "histories and the interval is not to be trusted (try --score braking, more --runs; docs/campaign.md)")
    value = s.get("p_breach", s.get("p_bound"))
    print(f"{s['quantity']} = {value:.3e} (95% CI {lo:.3e}..{hi:.3e}, {s['interval']}); "
          f"{s['breaching_runs']} breaching runs of {s['runs_total']}; min separation {s['min_separation']:.3f} m")
    print(f"{s['runs_total']} runs; {s['elapsed_s']:.1f} s; wrote {out}/ (splitting.json, samples.csv, splitting.png)")
    return 0


def _cmd_falsify(args) -> int:
    from ..sim.runner import run_closed_loop
    from .runner import check_scheduler
    from .search.falsify import falsify

    scn = load_scenario(args.scenario)
    if args.budget < 1:
        raise UsageError(f"--budget must be at least 1, got {args.budget}")
    check_scheduler(args.scheduler)
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.popsize is not None and args.popsize < 2:
        raise UsageError(f"--popsize must be at least 2, got {args.popsize}")
    if args.init < 0:
        raise UsageError(f"--init must be at least 0, got {args.init}")
    if args.neighbours < 0:
        raise UsageError(f"--neighbours must be at least 0, got {args.neighbours}")
    if args.branches < 0:
        raise UsageError(f"--branches must be at least 0, got {args.branches}")
    if not 0.0 < args.sigma0 <= 1.0:
        raise UsageError(f"--sigma0 must be in (0, 1] (units of each range), got {args.sigma0}")
    if scn.search is None:
        raise UsageError(f"{args.scenario}: no [search] table, nothing to search (see docs/campaign.md)")
    scn = _with_filter(scn, args.filter)
    out = _search_out(args.out, f"{scn.name}-falsify-s{args.seed}")
    s = falsify(scn, args.budget, args.seed, out, workers=args.workers, scheduler=args.scheduler,
                popsize=args.popsize, until_breach=args.until_breach, fixed_noise=args.fixed_noise,
                init=args.init, neighbours=args.neighbours, sigma0=args.sigma0, branches=args.branches,
                cmd=_command_line("wingguard falsify"))
    rec = run_closed_loop(s["_worst_scenario"], s["worst_seed"], branches=[tuple(b) for b in s["worst_branches"]])
    replayed = float(rec.data["r_true"].min())
    point = ", ".join(f"{k} = {v:.4g}" for k, v in s["worst_point"].items())
    verdict = (f"BREACH found at evaluation {s['first_breach_evaluation']}" if s["breach_found"]
               else "no breach found")
    print(f"{scn.name} | {scn.filter.name}, {scn.guard.trigger} trigger, seed {args.seed}"
          f"{' (fixed noise)' if args.fixed_noise else ''}: {verdict}; "
          f"{s['evaluations']} evaluations, best robustness {s['best_robustness']:+.3f} m "
          f"(min separation {s['worst_min_separation']:.3f} m, r_safe {scn.guard.r_safe:g} m)")
    print(f"worst point: {point}; longest evasion there {s['worst_longest_evasion']:.1f} s "
          f"(evasion spec robustness {s['worst_rho_evasion']:+.1f} s; min over the search {s['min_rho_evasion']:+.1f} s)")
    print(f"replayed: {s['replay']}: min separation {replayed:.3f} m "
          f"({'identical' if replayed == s['worst_min_separation'] else 'DIFFERENT'})")
    print(f"{s['failed_evaluations']} failed evaluations; {s['elapsed_s']:.1f} s; wrote {out}/ "
          "(falsify.json, evaluations.csv, worst.toml, robustness.png)")
    return 0 if replayed == s["worst_min_separation"] else 1


def add_commands(sub) -> None:
    """Register ``campaign`` on the CLI's subparsers."""
    from .search.falsify import BRANCHES, INIT, NEIGHBOURS, SIGMA0

    c = sub.add_parser("campaign", help="Monte Carlo safety campaign on Dask (guarded vs unguarded twins)",
                       description="Run every seed twice, with the guard and without, for each sweep point and "
                                   "filter, on a local Dask cluster (or --scheduler); write results/ (Parquet), "
                                   "summary.json, report.md and plots to --out. An interrupted campaign resumes "
                                   "where it stopped when run again with the same --out. Progress moves per run.")
    c.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    c.add_argument("--runs", type=RUNS, required=True, help="seeds per point and filter (each run twice)")
    c.add_argument("--workers", type=WORKERS, help="local Dask workers (default: the core count)")
    c.add_argument("--scheduler", type=scheduler_address, metavar="tcp://HOST:PORT",
                   help="use an existing Dask scheduler")
    c.add_argument("--out", metavar="DIR", help="results directory (default campaigns/<scenario>-<runs>/): new, "
                   "empty, or an earlier campaign's, which is resumed")
    c.add_argument("--sweep", action="append", metavar="KEY=V1,V2,...",
                   help="sweep a scenario key, e.g. sensor.noise_var=0.5,1,2 (repeatable: a grid)")
    c.add_argument("--filters", metavar="NAME,...", help="comma-separated filters in the loop (default: the "
                   "scenario's); see 'wingguard run --help' for the names")
    c.add_argument("--batch", type=int_range(1, 100_000), help="runs per Dask task (default: automatic)")
    c.add_argument("--allow-unknown-filters", action="store_true", help=argparse.SUPPRESS)  # tests: a failing run
    c.add_argument("--importance", action="store_true",
                   help="estimate P(breach) over the scenario's [search] space by importance sampling "
                   "(--runs final samples)")
    c.add_argument("--ce-runs", type=int, default=200, help="--importance: runs per cross-entropy level (default 200)")
    c.add_argument("--ce-levels", type=int, default=5,
                   help="--importance: at most this many cross-entropy levels; 0 = plain Monte Carlo over the space")
    c.add_argument("--seed", type=SEED, default=0,
                   help="--importance/--splitting: sampling and run seed, >= 0 (default 0)")
    c.add_argument("--splitting", action="store_true",
                   help="estimate P(breach) over the scenario's [search] space by adaptive multilevel splitting "
                   "over the runs' noise (--runs runs kept per replicate)")
    c.add_argument("--replicates", type=int, default=4,
                   help="--splitting: independent replicates; the interval is over them (default 4)")
    c.add_argument("--split-k", type=int, default=None,
                   help="--splitting: runs killed per level at least (default --runs / 10)")
    c.add_argument("--budget", type=int, default=None,
                   help="--splitting: runs per replicate at most, the first --runs included (default 20 x --runs)")
    c.add_argument("--score", choices=SCORES, default="margin",
                   help="--splitting: the importance function: margin (r - r_safe) or braking (the margin left "
                   "if the wingman braked once its estimate reached r_warn; docs/campaign.md) (default margin)")
    c.set_defaults(func=_cmd_campaign)

    f = sub.add_parser("falsify", help="search the scenario's [search] space for the worst case (CMA-ES, STL robustness)")
    f.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    f.add_argument("--budget", type=int, required=True, help="closed-loop runs (evaluations) at most")
    f.add_argument("--seed", type=SEED, default=0,
                   help="optimizer seed, >= 0; evaluation i runs with seed S*1e6+i (default 0)")
    f.add_argument("--fixed-noise", action="store_true",
                   help="every evaluation runs with seed S: the noise realization is held fixed")
    f.add_argument("--out", metavar="DIR", help="output directory (default campaigns/<scenario>-falsify-s<seed>/)")
    f.add_argument("--filter", metavar="NAME", help="estimator in the loop (default: the scenario's)")
    f.add_argument("--workers", type=int, help="local Dask workers (default: the core count)")
    f.add_argument("--scheduler", type=scheduler_address, metavar="tcp://HOST:PORT",
                   help="use an existing Dask scheduler")
    f.add_argument("--popsize", type=int, help="CMA-ES population (default 4 + 3 ln d)")
    f.add_argument("--init", type=int, default=INIT,
                   help=f"points of the initial Sobol design, each with its own run seed (default {INIT}; 0 = none)")
    f.add_argument("--sigma0", type=float, default=SIGMA0,
                   help=f"CMA-ES initial step, in units of each range (default {SIGMA0})")
    f.add_argument("--neighbours", type=int, default=NEIGHBOURS,
                   help=f"evaluations per generation near the incumbent, with its run seed (default {NEIGHBOURS})")
    f.add_argument("--branches", type=int, default=BRANCHES,
                   help=f"evaluations per generation that replay the closest miss and draw new noise shortly "
                   f"before its closest approach (default {BRANCHES}; 0 = none)")
    f.add_argument("--until-breach", action="store_true", help="stop after the generation with the first breach")
    f.set_defaults(func=_cmd_falsify)

