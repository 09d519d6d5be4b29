"""How the cost of a closed-loop run grows with the chain's length N (it should be linear).

Run: python benchmarks/convoy_speed.py [--runs R] [--sizes 1,2,4,8] [--duration 60]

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
    ap.add_argument("--runs", type=int, default=3, help="runs per size (median taken)")
    ap.add_argument("--sizes", default="1,2,4,8")
    ap.add_argument("--duration", type=float, default=60.0, help="s simulated per run")
    args = ap.parse_args()
    base = load_scenario("convoy")
    sizes = [int(x) for x in args.sizes.split(",")]
    run_closed_loop(base.with_overrides(**{"formation.wingmen": 2}), 0, duration=3.0)  # warm imports
    print(f"wingguard: {Path(wingguard.__file__).parent}")
    print(f"machine: {_machine()}")
    print(f"convoy, {args.duration:g} s simulated, median of {args.runs} runs per size\n")
    print(f"{'N':>3} {'wall/run (s)':>13} {'us/agent-cycle':>15} {'vs N=1':>7} {'CPU us/agent-cycle':>19} {'vs N=1':>7}")
    ref = ref_cpu = None
    for N in sizes:
        scn = base.with_overrides(**{"formation.wingmen": N})
        walls, cpus = [], []
        for seed in range(args.runs):
            t0, c0 = time.perf_counter(), time.process_time()
            rec = run_closed_loop(scn, seed, duration=args.duration)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        cycles = sum(len(a.data["t"]) for a in rec.chain) if rec.chain else len(rec.data["t"])
        per = float(np.median(walls)) / cycles * 1e6
        per_cpu = float(np.median(cpus)) / cycles * 1e6
        ref, ref_cpu = ref or per, ref_cpu or per_cpu
        print(f"{N:3d} {np.median(walls):13.2f} {per:15.1f} {per / ref:7.2f} {per_cpu:19.1f} {per_cpu / ref_cpu:7.2f}")
    print("\ntarget: per agent-cycle at N = 8 within 1.3x of N = 1")


if __name__ == "__main__":
    main()
