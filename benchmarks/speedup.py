"""Run and campaign throughput of this checkout against commit ac86e71, side by side in one run.

Run: nice -n 10 python benchmarks/speedup.py [--runs 6] [--rounds 3] [--campaign-seeds 60] [--workers 2]
                                             [--ref ac86e71] [--no-golden]

The reference commit is checked out into a temporary git worktree and imported
from its own src/ (PYTHONPATH; the same interpreter and installed packages as
this checkout). This checkout runs twice: as installed ("new": the per-cycle
modules compiled with mypyc, wingguard/_compiled.py) and from its Python source
("pure": ``WINGGUARD_PURE=1``), so the table shows what the code changes bought
and what the compilation bought apart. Every measurement is a fresh child
process, and the sides take turns (ref, pure, new, new, pure, ref, ...), so a
load change on a shared machine hits all alike. Workloads:

* run: ``--runs`` full runs of ``paper`` (120 s simulated, guarded and
  unguarded alternately), each ``run_closed_loop`` + ``summarize`` in
  process, what ``wingguard run`` does before it writes files; timed after
  the imports;
* cli: one ``wingguard run paper --no-plots`` as a process, start-up and
  imports included;
* campaign: ``run_campaign`` of ``paper`` over ``--campaign-seeds`` seeds
  guarded and unguarded on a local Dask cluster of ``--workers`` workers
  whose processes have imported wingguard before the clock starts (in a long
  campaign that import is paid once; in a short one it would weigh like
  dozens of runs); throughput = runs / the campaign's ``exec_s`` (first
  submission to last result; start-up and imports are printed apart).

Wall-clock throughput is what a user sees, but on a shared machine it
moves with everyone else's load; the CPU seconds per run (``process_time``
of the run process, of the campaign's workers and client) are what the
code costs, and both are printed with their ratios.

Then (unless ``--no-golden``) all 80 runs of tests/golden/speed_summaries.json
are re-run on this checkout and compared byte for byte
(benchmarks/record_golden.py --check). Prints the machine, its load before
and after, the medians and the ratios; target >= 3x for run and campaign.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from _machine import cpu_model  # benchmarks/ is on the path when a benchmark runs as a script

ROOT = Path(__file__).resolve().parent.parent
TARGET = 3.0

RUN_CHILD = r"""
import json, sys, time
from wingguard.config import load_scenario
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize
seeds = json.loads(sys.argv[1])
scn = load_scenario("paper")
run_closed_loop(scn, 0, duration=2.0)  # warm caches (scenario, filter tables)
t0, c0 = time.perf_counter(), time.process_time()
for i, seed in enumerate(seeds):
    summarize(run_closed_loop(scn, seed, guard_enabled=i % 2 == 0))
print(json.dumps({"s": time.perf_counter() - t0, "cpu": time.process_time() - c0, "n": len(seeds)}))
"""

CLI_CHILD = r"""
import sys
from wingguard.cli import main
sys.exit(main(["run", "paper", "--seed", sys.argv[1], "--no-plots", "--out", sys.argv[2]]))
"""

CAMPAIGN_CHILD = r"""
import json, logging, sys, time
from pathlib import Path
from dask.distributed import Client, LocalCluster
from wingguard.campaign.runner import run_campaign
from wingguard.config import load_scenario
if __name__ == "__main__":
    seeds, workers, out = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    scn = load_scenario("paper")
    t0 = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        # the workers import wingguard before the clock starts: steady-state throughput, as in a long campaign
        client.run(lambda: __import__("wingguard.campaign.worker") and None)
        warm = time.perf_counter() - t0
        cpu = lambda: sum(client.run(time.process_time).values()) + time.process_time()  # workers + client
        c0 = cpu()
        s = run_campaign(scn, seeds, [scn.filter.name], [], out, scheduler=cluster.scheduler_address,
                         progress=False)
        c1 = cpu()
    print(json.dumps({"exec_s": s["exec_s"], "elapsed_s": s["elapsed_s"], "n": s["runs_executed"],
                      "n_errors": s["n_errors"], "warm_s": warm, "cpu": c1 - c0}))
"""


def machine() -> str:
    cpu = cpu_model()
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()} {platform.release()}"


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f}"


def child(side: tuple[Path, dict], code: str, *args: str, timeout: float = 3600.0) -> tuple[dict | None, float]:
    """Run ``code`` in a fresh interpreter importing wingguard from ``side``'s src/ with its environment
    (``WINGGUARD_PURE=1`` for this checkout's Python source); (its JSON line, wall s)."""
    src, extra = side
    env = dict(os.environ, PYTHONPATH=str(src), PYTHONHASHSEED="0")
    env.pop("WINGGUARD_PURE", None)  # only the side that asks for the source gets it
    env.update(extra)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True,
                       timeout=timeout, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"child for {src} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    return (json.loads(lines[-1]) if lines else None), wall


def check_import(src: Path) -> None:
    out = subprocess.run([sys.executable, "-c", "import wingguard, sys; print(wingguard.__file__)"],
                         env=dict(os.environ, PYTHONPATH=str(src)), capture_output=True, text=True, check=True,
                         cwd=tempfile.gettempdir())
    got = Path(out.stdout.strip()).resolve()
    if not str(got).startswith(str(src.resolve())):
        raise RuntimeError(f"PYTHONPATH={src} imports wingguard from {got}, not from that checkout")


def interleaved(rounds: int, sides: dict, measure) -> dict[str, list]:
    """``measure(name, src, i)`` for each side, alternating which goes first."""
    res = {name: [] for name in sides}
    names = list(sides)
    for i in range(rounds):
        for name in (names if i % 2 == 0 else names[::-1]):  # ref, pure, new, new, pure, ref, ...
            res[name].append(measure(name, sides[name], i))
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="ac86e71", help="reference commit (default ac86e71)")
    ap.add_argument("--runs", type=int, default=6, help="runs per run-workload process (default 6)")
    ap.add_argument("--rounds", type=int, default=3, help="measurements per side and workload (default 3)")
    ap.add_argument("--campaign-seeds", type=int, default=60, help="seeds per campaign, x2 runs (default 60)")
    ap.add_argument("--campaign-rounds", type=int, default=2, help="campaigns per side (default 2)")
    ap.add_argument("--workers", type=int, default=2, help="Dask workers of the campaign (default 2)")
    ap.add_argument("--no-golden", action="store_true", help="skip the byte-for-byte golden check")
    args = ap.parse_args(argv)
    for flag in ("runs", "rounds", "campaign_seeds", "campaign_rounds", "workers"):
        if getattr(args, flag) < 1:
            print(f"--{flag.replace('_', '-')} {getattr(args, flag)}: expected an integer >= 1", file=sys.stderr)
            return 2
    try:
        ref_sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{args.ref}^{{commit}}"],
                                 capture_output=True, text=True, check=True).stdout.strip()
    except subprocess.CalledProcessError:
        print(f"--ref {args.ref}: not a commit of {ROOT}", file=sys.stderr)
        return 2
    head = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True,
                          text=True).stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="wingguard-speedup-"))
    wt = tmp / "ref"
    try:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), ref_sha], check=True,
                       capture_output=True)
        # ref: that commit (pure Python); pure: this checkout from its .py source (WINGGUARD_PURE=1); new: this
        # checkout as installed (its per-cycle modules compiled with mypyc when the install built them)
        sides = {"ref": (wt / "src", {}), "pure": (ROOT / "src", {"WINGGUARD_PURE": "1"}), "new": (ROOT / "src", {})}
        for src, _ in sides.values():
            check_import(src)
        built = subprocess.run([sys.executable, "-c", "from wingguard._compiled import compiled; print(len(compiled()))"],
                               env=dict(os.environ, PYTHONPATH=str(ROOT / "src")), capture_output=True, text=True,
                               check=True).stdout.strip()
        print(f"machine: {machine()}")
        print(f"ref = {args.ref} ({ref_sha[:10]}, temporary worktree), new = {head} ({ROOT}; {built} modules "
              f"compiled), pure = the same checkout from its Python source")
        print(f"start: {load()}\n", flush=True)

        def run_measure(name, src, i):
            seeds = list(range(100 + i * args.runs, 100 + (i + 1) * args.runs))
            r, _ = child(src, RUN_CHILD, json.dumps(seeds))
            print(f"  run      {name}: {r['n']} runs in {r['s']:.2f} s ({r['cpu']:.2f} s CPU)", flush=True)
            return r

        def cli_measure(name, src, i):
            _, wall = child(src, CLI_CHILD, str(i), str(tmp / f"cli-{name}-{i}"))
            print(f"  cli      {name}: wingguard run paper --no-plots in {wall:.2f} s", flush=True)
            return wall

        def campaign_measure(name, src, i):
            r, wall = child(src, CAMPAIGN_CHILD, str(args.campaign_seeds), str(args.workers),
                            str(tmp / f"camp-{name}-{i}"))
            print(f"  campaign {name}: {r['n']} runs in {r['exec_s']:.1f} s exec ({r['elapsed_s']:.1f} s with "
                  f"statistics; {r['cpu']:.1f} s CPU in the workers and client; cluster start-up and worker "
                  f"imports {r['warm_s']:.1f} s, {wall:.1f} s process), {r['n_errors']} errors", flush=True)
            return r

        print("run workload (in process, 120 s of paper per run):")
        runs = interleaved(args.rounds, sides, run_measure)
        print("cli workload (one process each):")
        clis = interleaved(args.rounds, sides, cli_measure)
        print(f"campaign workload ({args.campaign_seeds} seeds x guard on/off, {args.workers} workers):")
        camps = interleaved(args.campaign_rounds, sides, campaign_measure)
        print(f"\nend: {load()}\n")

        med = statistics.median
        run_rate = {k: med(r["n"] / r["s"] for r in v) for k, v in runs.items()}
        run_cpu = {k: med(r["cpu"] / r["n"] for r in v) for k, v in runs.items()}
        cli_wall = {k: med(v) for k, v in clis.items()}
        camp_rate = {k: med(r["n"] / r["exec_s"] for r in v) for k, v in camps.items()}
        camp_cpu = {k: med(r["cpu"] / r["n"] for r in v) for k, v in camps.items()}
        ratios = {"run": run_rate["new"] / run_rate["ref"], "run_cpu": run_cpu["ref"] / run_cpu["new"],
                  "cli": cli_wall["ref"] / cli_wall["new"], "campaign": camp_rate["new"] / camp_rate["ref"],
                  "campaign_cpu": camp_cpu["ref"] / camp_cpu["new"]}
        pure = {"run": run_rate["new"] / run_rate["pure"], "run_cpu": run_cpu["pure"] / run_cpu["new"],
                "cli": cli_wall["pure"] / cli_wall["new"], "campaign": camp_rate["new"] / camp_rate["pure"],
                "campaign_cpu": camp_cpu["pure"] / camp_cpu["new"]}
        print(f"{'':40s}{'ref':>10s}{'pure':>10s}{'new':>10s}{'new/ref':>9s}{'new/pure':>9s}")
        rows = [("run throughput, runs/s (wall)", run_rate, "run", "{:10.2f}"),
                ("run CPU per run, ms", {k: 1e3 * v for k, v in run_cpu.items()}, "run_cpu", "{:10.1f}"),
                ("wingguard run --no-plots, s (wall)", cli_wall, "cli", "{:10.2f}"),
                ("campaign throughput, runs/s (wall)", camp_rate, "campaign", "{:10.2f}"),
                ("campaign CPU per run, ms", {k: 1e3 * v for k, v in camp_cpu.items()}, "campaign_cpu", "{:10.1f}")]
        for label, vals, key, fmt in rows:
            print(f"{label:40s}{fmt.format(vals['ref'])}{fmt.format(vals['pure'])}{fmt.format(vals['new'])}"
                  f"{ratios[key]:8.2f}x{pure[key]:8.2f}x")
        print(f"\na 6,000-run campaign at the measured new rate: {6000 / camp_rate['new'] / 60:.1f} min on "
              f"{args.workers} workers at this load; its CPU, {6000 * camp_cpu['new'] / 60:.1f} CPU-min, is "
              f"{6000 * camp_cpu['new'] / args.workers / 60:.1f} min on {args.workers} idle cores")
        for key in ("run", "run_cpu", "campaign", "campaign_cpu"):
            print(f"{key} >= {TARGET:g}x: {'met' if ratios[key] >= TARGET else 'NOT met'} ({ratios[key]:.2f}x)")
        if not args.no_golden:
            print("\ngolden (benchmarks/record_golden.py --check, this checkout):", flush=True)
            rc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "record_golden.py"), "--check"],
                                env=dict(os.environ, PYTHONPATH=str(ROOT / "src"))).returncode
            if rc != 0:
                print("golden: NOT identical")
                return 1
        return 0
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
