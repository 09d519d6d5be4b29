"""Command-line interface: wingguard COMMAND ..."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import sys
import tempfile
from pathlib import Path

from . import __version__
from .config import ScenarioError, list_scenarios, load_scenario
from .argtypes import RUNS, SEED, WORKERS, branch_point, check_duration, finite_float, int_range, positive_float  # noqa: F401 (re-exported)
from .errors import UsageError

__all__ = ["main", "UsageError"]

# blocks that bring their own subcommands: each has a module with add_commands(subparsers)
PLUGIN_COMMANDS = ("campaign.cli", "hil.cli", "mcu.cli", "mcu.pil_cli", "hardware.cli")


def _cmd_scenarios(args) -> int:
    for name, path in list_scenarios().items():
        scn = load_scenario(path)
        print(f"{name:10s} {scn.duration:6.0f} s  {scn.description}")
        if args.verbose:
            print(f"{'':10s} {path}")
    return 0


def _progress(total: int, desc: str):
    from .progress import Progress

    return Progress(total, desc)


def _cmd_filters(args) -> int:
    from .estimation.registry import ABLATION_ROWS
    from .report.filters import MAIN_ROWS, ROW_LABELS, run_filter_benchmark
    from .report.tables import fmt_ci, format_table
    from .sim.output import check_out_file

    scn = load_scenario(args.scenario)
    if args.json:
        check_out_file(args.json, "--json", "json")
    if args.plot:
        check_out_file(args.plot, "--plot", "png")
    replay = None
    if args.replay:
        from .sim.streams import load_stream

        replay = []
        for d in args.replay:
            f = Path(d) / "timeseries.csv" if Path(d).is_dir() else Path(d)
            if not f.is_file():
                raise UsageError(f"--replay {d}: no timeseries.csv (expected a run directory from 'wingguard run')")
            try:
                replay.append(load_stream(f))
            except (ValueError, OSError, UnicodeDecodeError) as exc:
                raise UsageError(f"--replay {d}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    runs = len(replay) if replay is not None else (args.runs or scn.runs)
    rows = list(MAIN_ROWS) + ([] if args.no_ablation else list(ABLATION_ROWS))
    workers = args.workers or min(2, os.cpu_count() or 1)
    with _progress(runs, f"filters {scn.name}") as bar:
        bench, q, qr = run_filter_benchmark(scn, runs, args.seed, rows, workers=workers,
                                            replay=replay, progress=lambda: bar.update(1))
    if not all(math.isfinite(v) for v in (q, qr)):
        raise UsageError(f"{scn.name}: the filter tuning diverged (q = {q}, {qr})")
    summ = bench.summary()
    src = f"{runs} replayed runs" if replay is not None else f"{runs} runs, seeds {args.seed}..{args.seed + runs - 1}"
    print(f"\nScenario {scn.name}: {src}, R = {scn.sensor.noise_var} m^2, T = {scn.period} s "
          f"(mean [95% CI] over runs)\n")
    hdr = ["Estimation Method", "row", "Distance RMSE (m)", "Velocity RMSE (m/s)", "Acceleration RMSE (m/s²)"]
    body = [[ROW_LABELS.get(n, "ablation: " + n if n in ABLATION_ROWS else n), n,
             fmt_ci(summ[n]["rmse_r"], summ[n]["ci95_r"]), fmt_ci(summ[n]["rmse_u"], summ[n]["ci95_u"]),
             fmt_ci(summ[n]["rmse_a"], summ[n]["ci95_a"])] for n in rows]
    print(format_table(hdr, body))
    pct = lambda v: "N/A" if v is None else f"{100 * v:.0f}%"
    num = lambda v: "N/A" if v is None else f"{v:.3f}"
    print("\nConsistency (share of steps whose run-averaged NEES / NIS lies in the 95% chi-square band; NIS of "
          "accepted echoes only; r 2σ cover = share of steps with |r̂ - r| <= 2σ_r, 95.4% if consistent) "
          "and RMSE by phase (maneuvering = leader maneuver + 3 s)\n")
    hdr2 = ["row", "NEES pass", "NIS pass", "r 2σ cover", "gated", "r steady", "r man.", "u steady", "u man.", "a steady", "a man."]
    body2 = [[n, pct(summ[n]["nees_pass"]), pct(summ[n]["nis_pass"]),
              "N/A" if summ[n]["cov2_r"] is None else f"{100 * summ[n]['cov2_r']:.1f}%", str(summ[n]["gated"]),
              num(summ[n]["steady_r"]), num(summ[n]["man_r"]), num(summ[n]["steady_u"]),
              num(summ[n]["man_u"]), num(summ[n]["steady_a"]), num(summ[n]["man_a"])] for n in rows]
    print(format_table(hdr2, body2))
    print(f"\nkf-tuned: q = {q:.4g} m^2/s^5 (white-jerk, grid search on 4 training seeds); "
          f"kf-radio/reference: q = {qr:.4g} m^2/s^5")
    if args.json:
        doc = {"scenario": scn.name, "runs": runs, "seed": args.seed, "tuned_q": q, "radio_q": qr,
               "filters": {n: {k: summ[n][k] for k in ("rmse_r", "rmse_u", "rmse_a", "ci95_r", "ci95_u",
                                                       "ci95_a", "nees_pass", "nis_pass", "cov2_r")}
                           | {"phases": {k: summ[n][k] for k in summ[n] if k.startswith(("steady_", "man_"))},
                              "gated": summ[n]["gated"]} for n in rows}}
        try:
            _write_atomic(Path(args.json), json.dumps(doc, indent=2))
        except OSError as exc:
            raise UsageError(f"--json {args.json}: cannot write ({exc.strerror or exc})") from None
        print(f"wrote {args.json}")
    if args.plot:
        from .report.filters import trace_row
        from .report.plots import plot_estimates
        from .sim.streams import generate_stream

        s = replay[0] if replay is not None else generate_stream(scn, args.seed)
        traces = {n: trace_row(n, scn, s, q, qr) for n in ("kf-paper", "akf", "akf-radio")}
        try:
            _write_plot_atomic(Path(args.plot), lambda tmp: plot_estimates(s, traces, tmp))
        except OSError as exc:
            raise UsageError(f"--plot {args.plot}: cannot write ({exc.strerror or exc})") from None
        print(f"wrote {args.plot}")
    return 0


def _cmd_run(args) -> int:
    from .estimation.registry import UnknownEstimator
    from .firmware.wingman import InLoopFilterError
    from .report.tables import format_table, run_summary_rows
    from .sim.output import run_files, run_out_dir, write_run
    from .sim.runner import run_closed_loop
    from .sim.summary import host_timing, summarize

    scn = load_scenario(args.scenario)
    if args.filter is not None and args.filter not in _filter_names().split(", ") and args.filter != "reference":
        raise UsageError(f"--filter {args.filter}: unknown estimator; expected one of: {_filter_names()}")
    if args.wingmen is not None:
        scn = scn.with_overrides(**{"formation.wingmen": args.wingmen})
    check_duration(scn, args.duration)
    n_cycles = int(round((args.duration or scn.duration) / scn.period))
    for c, b in args.branch or ():
        if c >= n_cycles - 1:
            raise UsageError(f"--branch {c}:{b}: cycle {c} leaves nothing to branch; the run's cycles are "
                             f"0..{n_cycles - 1}")
    out = run_out_dir(args.out, scn.name, args.seed, not args.no_guard)  # refuse before minutes of work, not after
    try:
        rec = run_closed_loop(scn, args.seed, filter_name=args.filter, guard_enabled=not args.no_guard,
                              duration=args.duration, branches=[(1, c, b) for c, b in args.branch or ()])
    except (UnknownEstimator, InLoopFilterError) as exc:
        where = f"--filter {args.filter}" if args.filter else f"{args.scenario}: filter.name {scn.filter.name!r}"
        raise UsageError(f"{where}: {exc}") from None
    summary = summarize(rec)
    write_run(rec, summary, out, plots=not args.no_plots, timing=host_timing(rec))
    rows = run_summary_rows(summary, scn, rec)
    print(format_table(["run", "result"], rows))
    print(f"wrote {out}/ ({', '.join(run_files(out))})")  # a chain's run adds its chain_*.png
    return 0


def _write_atomic(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file beside it (removed on any failure); never creates directories."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _write_plot_atomic(path: Path, render) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        render(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``wingguard COMMAND: error: ...`` and exit 2, no usage dump."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _filter_names() -> str:
    from .estimation.registry import estimator_names

    return ", ".join(estimator_names())


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="wingguard", description="wingguard: leader/wingman anti-collision with an Adaptive Kalman "
               "Filter, and its HIL platform. Run 'wingguard COMMAND --help' for a command's options.")
    p.add_argument("--version", action=_Version, nargs=0, help="show the version and whether the build is compiled")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    names = _filter_names()

    s = sub.add_parser("scenarios", help="list the shipped scenarios",
                       description="List the shipped scenarios with their duration and description.")
    s.add_argument("-v", "--verbose", action="store_true", help="also print file paths")
    s.set_defaults(func=_cmd_scenarios)

    f = sub.add_parser("filters", help="filter benchmark: RMSE table over Monte Carlo runs",
                       description="Score every estimator on the same open-loop measurement streams (Monte "
                                   "Carlo over seeds, or recorded runs with --replay): RMSE of range, range rate "
                                   "and acceleration with 95%% confidence intervals, NEES/NIS consistency and "
                                   "RMSE by phase. Progress goes to stderr.")
    f.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    f.add_argument("--runs", type=RUNS, help="Monte Carlo runs, 1..100000 (default: the scenario's 'runs')")
    f.add_argument("--seed", type=SEED, default=0, help="first seed, >= 0 (default 0)")
    f.add_argument("--json", metavar="FILE", help="write the results as JSON (its directory must exist)")
    f.add_argument("--plot", metavar="FILE", help="render estimates vs truth of the first run to PNG")
    f.add_argument("--replay", nargs="+", metavar="RUN_DIR", help="score recorded runs instead of generated ones")
    f.add_argument("--workers", type=WORKERS, help="processes (default: up to 2)")
    f.add_argument("--no-ablation", action="store_true", help="only the main rows")
    f.set_defaults(func=_cmd_filters)

    r = sub.add_parser("run", help="one closed-loop run: plant + firmware + guard; writes a run directory",
                       description="Run one scenario in closed loop (plant, wingman firmware, guard) and write "
                                   "a run directory: timeseries.csv, summary.json (a pure function of scenario "
                                   "and seed), host_timing.json (this machine's timing), events.log and PNG "
                                   "plots. --out must be new, empty or an earlier run directory.")
    r.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    r.add_argument("--seed", type=SEED, default=0, help="run seed, >= 0 (default 0)")
    r.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>-<seed>/)")
    r.add_argument("--filter", metavar="NAME", help=f"estimator in the loop (default: the scenario's): {names}")
    r.add_argument("--no-guard", action="store_true", help="formation keeping only (the unmitigated twin)")
    r.add_argument("--duration", type=positive_float, help="override the scenario duration, s")
    r.add_argument("--wingmen", type=int_range(1, 16), metavar="N",
                   help="a chain of N wingmen, 1..16 (default: the scenario's formation.wingmen)")
    r.add_argument("--branch", type=branch_point, action="append", metavar="CYCLE:SEED",
                   help="after wingman 1's cycle CYCLE, draw the noise from SEED (repeatable): replays a run of "
                   "'campaign --splitting' or 'falsify' (their samples.csv/evaluations.csv list these)")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.set_defaults(func=_cmd_run)

    for mod in PLUGIN_COMMANDS:
        try:
            module = importlib.import_module(f"{__package__}.{mod}")
        except ModuleNotFoundError as exc:
            target = f"{__package__}.{mod}"
            if exc.name and (target == exc.name or target.startswith(exc.name + ".")):
                continue  # that block is not built (yet)
            raise
        module.add_commands(sub)
    return p


class _Version(argparse.Action):
    """``--version``: the build is looked up only when asked (not on every command's parser)."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"wingguard {__version__} ({_build()})")
        parser.exit()


def _build() -> str:
    """How the per-cycle modules run here: compiled (mypyc) or from their Python source."""
    from ._compiled import MODULES, compiled

    n = len(compiled())
    return f"{n} of {len(MODULES)} per-cycle modules compiled" if n else "pure Python"


def _warn_stale() -> None:
    """One line on stderr when an editable checkout's compiled modules were built from another source."""
    from ._compiled import PURE_ENV, stale

    old = stale()
    if old:
        print(f"wingguard: warning: the compiled {', '.join(m.rsplit('.', 1)[1] for m in old)} "
              f"{'was' if len(old) == 1 else 'were'} built from another version of the source, and the edited "
              f"source does not run: pip install -e . rebuilds; {PURE_ENV}=1 runs the source", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help, --version, or a one-line usage error (exit 2)
            return exc.code if isinstance(exc.code, int) else 2
        _warn_stale()
        return args.func(args)
    except (ScenarioError, UsageError) as exc:
        print(f"wingguard: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wingguard: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
