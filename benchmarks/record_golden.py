"""Record (or check) the speed golden: the summaries of 20 seeds of `paper` and `bench`, guard on and off.

Run:
    python benchmarks/record_golden.py            # (re-)write tests/golden/speed_summaries.json
    python benchmarks/record_golden.py --check    # compare every recorded run with the code as it is now

Each entry is one run's summary.json content (what ``wingguard run`` writes,
``json.dumps(summary, indent=2)``; it holds no wall-clock figure, those are in
host_timing.json) plus a SHA-256 of its time series (every column but the
host-timed ``compute_us``, as float64 bytes), so a change that moves any
sample, not only a summary figure, shows. The file is keyed
``<scenario>-<seed>-guard|noguard``; ``tests/test_speed_golden.py`` re-runs a
few of them in CI and this script's ``--check`` all of them.

The golden describes the results of the code it was recorded on; a
deliberate change of results (a model or firmware change) re-records it with
this script, a speed change must leave it byte-identical. The file holds
nothing but results (no commit, no date), so re-running the recorder on
unchanged code rewrites the same bytes; git log says when it was recorded.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from wingguard.config import load_scenario
from wingguard.sim.loop import TIMESERIES_COLUMNS
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "speed_summaries.json"
SCENARIOS = ("paper", "bench")
SEEDS = tuple(range(20))
GUARDS = (True, False)
DURATION = 60.0  # s simulated per run (the scenarios' own 120 s would double the cost for the same code paths)
DIGEST_COLUMNS = tuple(c for c in TIMESERIES_COLUMNS if c != "compute_us")  # compute_us: the host's clock


def key(scenario: str, seed: int, guard: bool) -> str:
    return f"{scenario}-{seed}-{'guard' if guard else 'noguard'}"


def summary_text(summary: dict) -> str:
    """summary.json's bytes as ``wingguard run`` writes them (sim/output.py write_run)."""
    return json.dumps(summary, indent=2) + "\n"


def timeseries_digest(data: dict) -> str:
    h = hashlib.sha256()
    for c in DIGEST_COLUMNS:
        h.update(c.encode())
        h.update(np.ascontiguousarray(data[c], dtype=np.float64).tobytes())
    return h.hexdigest()


def record_one(scenario: str, seed: int, guard: bool, duration: float = DURATION) -> dict:
    """One golden entry: the run's summary (a dict) and its time series digest."""
    rec = run_closed_loop(load_scenario(scenario), seed, guard_enabled=guard, duration=duration)
    return {"summary": summarize(rec), "timeseries_sha256": timeseries_digest(rec.data)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the recorded file instead of writing it")
    ap.add_argument("--out", type=Path, default=GOLDEN, help=f"golden file (default {GOLDEN.relative_to(ROOT)})")
    args = ap.parse_args(argv)
    jobs = [(s, seed, g) for s in SCENARIOS for seed in SEEDS for g in GUARDS]
    if args.check:
        try:
            golden = json.loads(args.out.read_text())
        except (OSError, ValueError) as exc:
            print(f"--out {args.out}: cannot read the golden ({exc})", file=sys.stderr)
            return 2
        runs = golden.get("runs", {})
        bad = 0
        t0 = time.perf_counter()
        for i, (s, seed, g) in enumerate(jobs, 1):
            k = key(s, seed, g)
            if k not in runs:
                print(f"{k}: not in {args.out}", file=sys.stderr)
                bad += 1
                continue
            got = record_one(s, seed, g, golden["duration"])
            same_summary = summary_text(got["summary"]) == summary_text(runs[k]["summary"])
            same_series = got["timeseries_sha256"] == runs[k]["timeseries_sha256"]
            if not (same_summary and same_series):
                bad += 1
                what = [w for w, ok in (("summary.json bytes", same_summary), ("time series", same_series)) if not ok]
                print(f"{k}: DIFFERS ({', '.join(what)})")
            if i % 10 == 0:
                print(f"checked {i}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        print(f"{len(jobs) - bad}/{len(jobs)} runs identical to {args.out.name}")
        return 1 if bad else 0
    runs = {}
    t0 = time.perf_counter()
    for i, (s, seed, g) in enumerate(jobs, 1):
        runs[key(s, seed, g)] = record_one(s, seed, g)
        if i % 10 == 0:
            print(f"recorded {i}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    doc = {"about": "wingguard run summaries (summary.json content) and time series digests; "
                    "written by benchmarks/record_golden.py, checked by tests/test_speed_golden.py",
           "duration": DURATION, "scenarios": list(SCENARIOS), "seeds": list(SEEDS),
           "digest_columns": list(DIGEST_COLUMNS), "runs": runs}
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out} ({len(runs)} runs, {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
