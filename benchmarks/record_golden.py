"""Record (or check) a results golden: the speed golden (the pair) or the convoy golden (the chain).

Run:
    python benchmarks/record_golden.py            # (re-)write tests/golden/speed_summaries.json
    python benchmarks/record_golden.py --check    # compare every recorded run with the code as it is now
    python benchmarks/record_golden.py --set convoy [--check]   # tests/golden/convoy_summaries.json
    python benchmarks/record_golden.py --set features [--check] # tests/golden/features_summaries.json

The speed golden (``--set speed``, the default) holds 20 seeds of `paper` and
`bench`, guard on and off; the convoy golden (``--set convoy``) the `convoy`
scenario with formation.wingmen = 1, 2, 4, 8, seeds 0..4, guard on and off,
and a few variants (N = 4 with 20 % radio loss, a scheduled outage, splitting
branch points; N = 1 with branch points), so that the chain's event loop, shared channel
and noise restarts are held as the pair's are; the features golden (``--set
features``) `paper` with each switchable feature on (the other filter rows and
triggers, outages, blind ranging, the calibration keys), seeds 0 and 1, guard on
and off, so that no path a user can switch on is left to speed work unguarded.

Each entry is one run's summary.json content (what ``wingguard run`` writes,
``json.dumps(summary, indent=2)``; it holds no wall-clock figure, those are in
host_timing.json) plus a SHA-256 of its time series (every column but the
host-timed ``compute_us``, as float64 bytes), so a change that moves any
sample, not only a summary figure, shows; in a chain the digest covers every
wingman's columns and its guard events. The speed file is keyed
``<scenario>-<seed>-guard|noguard``, the convoy file
``convoy-N<n>[-<variant>]-<seed>-guard|noguard``; ``tests/test_speed_golden.py``
re-runs a few of each in CI and this script's ``--check`` all of them.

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
CONVOY_GOLDEN = ROOT / "tests" / "golden" / "convoy_summaries.json"
SCENARIOS = ("paper", "bench")
SEEDS = tuple(range(20))
GUARDS = (True, False)
DURATION = 60.0  # s simulated per run (the scenarios' own 120 s would double the cost for the same code paths)
DIGEST_COLUMNS = tuple(c for c in TIMESERIES_COLUMNS if c != "compute_us")  # compute_us: the host's clock
CONVOY_SIZES = (1, 2, 4, 8)
CONVOY_SEEDS = tuple(range(5))
# variant name -> (N, scenario overrides, splitting branch points (agent, cycle, seed)), run with seeds 0, 1
CONVOY_VARIANTS = {
    "loss20": (4, {"radio.loss_good": 0.2}, ()),
    "outage": (4, {"radio.outages": [(20.0, 3.0)]}, ()),
    "branch": (4, {}, ((2, 150, 77), (3, 300, 5))),
    "pairbranch": (1, {}, ((1, 150, 77), (1, 300, 5))),
}


def key(scenario: str, seed: int, guard: bool, wingmen: int | None = None, variant: str = "") -> str:
    """A run's key: ``<scenario>-<seed>-guard|noguard``, or with the chain's size (and variant) after the name."""
    name = scenario if wingmen is None else f"{scenario}-N{wingmen}" + (f"-{variant}" if variant else "")
    return f"{name}-{seed}-{'guard' if guard else 'noguard'}"


def convoy_jobs() -> list[tuple]:
    """The convoy golden's runs: (key, scenario, seed, guard, overrides, branches)."""
    jobs = [(key("convoy", seed, g, N), "convoy", seed, g, {"formation.wingmen": N}, ())
            for N in CONVOY_SIZES for seed in CONVOY_SEEDS for g in GUARDS]
    for name, (N, over, branches) in CONVOY_VARIANTS.items():
        jobs += [(key("convoy", seed, g, N, name), "convoy", seed, g, {"formation.wingmen": N, **over}, branches)
                 for seed in (0, 1) for g in GUARDS]
    return jobs


# the features golden: `paper` with each feature the speed and convoy goldens do not fly (other filter rows, the
# other triggers, outages, blind ranging, the calibration keys of docs/akf.md 10), so that speed work on any path
# a user can switch on is held to its results as the default's is; variant name -> overrides, seeds 0 and 1
FEATURE_VARIANTS = {
    "akf": {"filter.name": "akf"},  # the paper's range-only AKF in the loop
    "akf-tobit": {"filter.name": "akf-tobit"},
    "akf-radio": {"filter.name": "akf-radio"},
    "kf-radio": {"filter.name": "kf-radio"},
    "singer": {"filter.name": "akf-singer"},
    "imm": {"filter.name": "imm"},
    "predictive": {"guard.trigger": "predictive"},
    "probabilistic": {"guard.trigger": "probabilistic"},
    "outage": {"radio.outages": [(20.0, 10.0)]},  # FAILSAFE, RECOVER, the stale input variance, stale steering
    "blind": {"sensor.dropout_prob": 0.95},  # the track lost and regained again and again
    "stale0": {"filter.stale_input_var": 0.0, "radio.outages": [(23.99, 6.95)]},  # silent just before a stop
    "calibrated": {"filter.leader_accel": "zoh-turn", "filter.input_split": True, "filter.speed_var_model": "bearing",
                   "filter.speed_var": 0.001, "filter.censor": True, "filter.own_accel": "period-mean",
                   "filter.input_jump": 2.0, "filter.radio_s_min": 0.02, "filter.radio_q_max": 2.0},
}
# docs/akf.md section 14: the calibrated keys and the three closed-loop ones
FEATURE_VARIANTS["closed-loop"] = {**FEATURE_VARIANTS["calibrated"], "filter.zoh_pre_step": True,
                                   "filter.own_input_noise": True, "filter.own_output_noise": "cross"}
FEATURE_GOLDEN = ROOT / "tests" / "golden" / "features_summaries.json"


def feature_jobs() -> list[tuple]:
    """The features golden's runs, as :func:`convoy_jobs` gives them (keys ``paper-<variant>-<seed>-...``)."""
    return [(f"paper-{name}-{seed}-{'guard' if g else 'noguard'}", "paper", seed, g, over, ())
            for name, over in FEATURE_VARIANTS.items() for seed in (0, 1) for g in GUARDS]


def speed_jobs() -> list[tuple]:
    """The speed golden's runs, as :func:`convoy_jobs` gives them."""
    return [(key(s, seed, g), s, seed, g, {}, ()) for s in SCENARIOS for seed in SEEDS for g in GUARDS]


# --set NAME -> (default golden file, its runs, about)
SETS = {
    "speed": (GOLDEN, speed_jobs, "wingguard run summaries (summary.json content) and time series digests; "
                                  "written by benchmarks/record_golden.py, checked by tests/test_speed_golden.py"),
    "convoy": (CONVOY_GOLDEN, convoy_jobs, "convoy chain run summaries (summary.json content) and digests of every "
                                           "wingman's time series and events; written by benchmarks/record_golden.py "
                                           "--set convoy, checked by tests/test_speed_golden.py"),
    "features": (FEATURE_GOLDEN, feature_jobs, "paper run summaries (summary.json content) and time series digests "
                                               "with each switchable feature on; written by "
                                               "benchmarks/record_golden.py --set features, checked by "
                                               "tests/test_speed_golden.py"),
}


def summary_text(summary: dict) -> str:
    """summary.json's bytes as ``wingguard run`` writes them (sim/output.py write_run)."""
    return json.dumps(summary, indent=2) + "\n"


def timeseries_digest(data: dict, h=None) -> str:
    h = h or hashlib.sha256()
    for c in DIGEST_COLUMNS:
        h.update(c.encode())
        h.update(np.ascontiguousarray(data[c], dtype=np.float64).tobytes())
    return h.hexdigest()


def chain_digest(rec) -> str:
    """SHA-256 over every wingman's time series (as :func:`timeseries_digest`) and its guard events."""
    h = hashlib.sha256()
    for a in rec.chain:
        h.update(f"agent {a.agent}".encode())
        timeseries_digest(a.data, h)
        for e in a.events:
            h.update(repr(e).encode())
    return h.hexdigest()


def record_one(scenario: str, seed: int, guard: bool, duration: float = DURATION, overrides: dict | None = None,
               branches: tuple = ()) -> dict:
    """One golden entry: the run's summary (a dict) and its time series digest (a chain's: every wingman's)."""
    scn = load_scenario(scenario)
    if overrides:
        scn = scn.with_overrides(**overrides)
    rec = run_closed_loop(scn, seed, guard_enabled=guard, duration=duration, branches=branches)
    digest = chain_digest(rec) if rec.chain else timeseries_digest(rec.data)
    return {"summary": summarize(rec), "timeseries_sha256": digest}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=sorted(SETS), default="speed", help="which golden (default speed)")
    ap.add_argument("--check", action="store_true", help="compare with the recorded file instead of writing it")
    ap.add_argument("--out", type=Path, help="golden file (default tests/golden/<set>_summaries.json)")
    args = ap.parse_args(argv)
    default_out, make_jobs, about = SETS[args.set]
    args.out = args.out or default_out
    jobs = make_jobs()
    if args.check:
        try:
            golden = json.loads(args.out.read_text())
        except (OSError, ValueError) as exc:
            print(f"--out {args.out}: cannot read the golden ({exc})", file=sys.stderr)
            return 2
        runs = golden.get("runs", {})
        bad = 0
        t0 = time.perf_counter()
        for i, (k, s, seed, g, over, branches) in enumerate(jobs, 1):
            if k not in runs:
                print(f"{k}: not in {args.out}", file=sys.stderr)
                bad += 1
                continue
            got = record_one(s, seed, g, golden["duration"], over, branches)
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
    for i, (k, s, seed, g, over, branches) in enumerate(jobs, 1):
        runs[k] = record_one(s, seed, g, DURATION, over, branches)
        if i % 10 == 0:
            print(f"recorded {i}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.set == "speed":
        doc = {"about": about, "duration": DURATION, "scenarios": list(SCENARIOS), "seeds": list(SEEDS),
               "digest_columns": list(DIGEST_COLUMNS), "runs": runs}
    elif args.set == "features":
        doc = {"about": about, "duration": DURATION, "scenarios": ["paper"], "seeds": [0, 1],
               "variants": FEATURE_VARIANTS, "digest_columns": list(DIGEST_COLUMNS), "runs": runs}
    else:
        doc = {"about": about, "duration": DURATION, "scenarios": ["convoy"], "wingmen": list(CONVOY_SIZES),
               "seeds": list(CONVOY_SEEDS), "variants": {k: [v[0], v[1], [list(b) for b in v[2]]]
                                                          for k, v in CONVOY_VARIANTS.items()},
               "digest_columns": list(DIGEST_COLUMNS), "runs": runs}
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out} ({len(runs)} runs, {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
