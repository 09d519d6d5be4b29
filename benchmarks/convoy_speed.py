"""How the cost of a closed-loop run grows with the chain's length N (it should be linear).

Run: python benchmarks/convoy_speed.py [--runs R] [--rounds K] [--sizes 1,2,4,8] [--duration 60]

Runs the `convoy` scenario with formation.wingmen = N, guard on, and prints
the wall time per run and per agent-cycle (one wingman's cycle: plant share,
radio channel, firmware, recording), with the ratio to N = 1 measured in the
same run; and the same from the process's CPU time (time.process_time), which
other jobs on a shared machine disturb less than the wall clock. Target: per
agent-cycle at N = 8 within 1.3x of N = 1.

To measure another tree's code with the same script (e.g. a checkout of an
older commit), put its src first: PYTHONPATH=OTHER/src python benchmarks/convoy_speed.py;
the first line names the wingguard package in use.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from filter_speed import _machine  # noqa: E402

import wingguard  # noqa: E402
from wingguard.config import load_scenario  # noqa: E402
from wingguard.sim.runner import run_closed_loop  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="seeds per size and round (median taken)")
    ap.add_argument("--rounds", type=int, default=1, help="times over the seeds (default 1)")
    ap.add_argument("--sizes", default="1,2,4,8")
    ap.add_argument("--duration", type=float, default=60.0, help="s simulated per run")
    args = ap.parse_args()
    base = load_scenario("convoy")
    sizes = [int(x) for x in args.sizes.split(",")]
    run_closed_loop(base.with_overrides(**{"formation.wingmen": 2}), 0, duration=3.0)  # warm imports
    print(f"wingguard: {Path(wingguard.__file__).parent}")
    print(f"machine: {_machine()}")
    print(f"convoy, {args.duration:g} s simulated, {args.runs} seeds x {args.rounds} rounds per size, the sizes "
          f"interleaved (each seed's runs of every N back to back); medians\n")
    print(f"{'N':>3} {'wall/run (s)':>13} {'us/agent-cycle':>15} {'vs N=1':>7} {'CPU us/agent-cycle':>19} {'vs N=1':>7}"
          f" {'paired CPU ratio (range)':>26}")
    scns = {N: base.with_overrides(**{"formation.wingmen": N}) for N in sizes}
    walls = {N: [] for N in sizes}
    cpus = {N: [] for N in sizes}
    cycles = {}
    for _ in range(args.rounds):
        for seed in range(args.runs):
            for N in sizes:  # back to back: a load that comes and goes weighs on every N alike
                t0, c0 = time.perf_counter(), time.process_time()
                rec = run_closed_loop(scns[N], seed, duration=args.duration)
                walls[N].append(time.perf_counter() - t0)
                cpus[N].append(time.process_time() - c0)
                cycles[N] = sum(len(a.data["t"]) for a in rec.chain) if rec.chain else len(rec.data["t"])
    n0 = sizes[0]
    ref = float(np.median(walls[n0])) / cycles[n0] * 1e6
    ref_cpu = float(np.median(cpus[n0])) / cycles[n0] * 1e6
    for N in sizes:
        per = float(np.median(walls[N])) / cycles[N] * 1e6
        per_cpu = float(np.median(cpus[N])) / cycles[N] * 1e6
        # the same seed and round at N and at the first size, run one after the other
        paired = [(c / cycles[N]) / (c0 / cycles[n0]) for c, c0 in zip(cpus[N], cpus[n0])]
        rng = f"{np.median(paired):.3f} ({min(paired):.2f}-{max(paired):.2f})"
        print(f"{N:3d} {np.median(walls[N]):13.2f} {per:15.1f} {per / ref:7.2f} {per_cpu:19.1f} {per_cpu / ref_cpu:7.2f}"
              f" {rng:>26}")
    print("\ntarget: per agent-cycle at N = 8 within 1.3x of N = 1")


if __name__ == "__main__":
    main()
