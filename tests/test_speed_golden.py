"""Speed work leaves results alone: a few runs of each results golden, re-run and compared byte for byte.

tests/golden/speed_summaries.json holds 80 runs (20 seeds of paper and bench, guard on and off, 60 s)
recorded by benchmarks/record_golden.py, which also checks all of them (``--check``);
tests/golden/convoy_summaries.json holds 56 runs of the chain (convoy with 1, 2, 4, 8 wingmen, seeds 0..4,
guard on and off, radio loss, outage and branch-point variants of N = 4 and branch points of N = 1), recorded and checked by the
same script with ``--set convoy``; tests/golden/features_summaries.json holds 52 runs of paper with each
switchable feature on (other filter rows and triggers, outages, blind ranging, the calibration keys), with
``--set features``. A deliberate change of results re-records a file; an optimisation must not change one
byte of any.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from wingguard.cli import main

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("record_golden", ROOT / "benchmarks" / "record_golden.py")
golden_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden_mod)
GOLDEN = json.loads(golden_mod.GOLDEN.read_text())
CONVOY = json.loads(golden_mod.CONVOY_GOLDEN.read_text())

# four of the 80: both scenarios, guard on and off, seeds spread over the recorded range
SUBSET = [("paper", 0, True), ("paper", 7, False), ("bench", 13, True), ("bench", 19, False)]


def test_the_golden_covers_what_it_says():
    runs = GOLDEN["runs"]
    assert len(runs) == 80
    for s in ("paper", "bench"):
        for seed in range(20):
            for g in (True, False):
                entry = runs[golden_mod.key(s, seed, g)]
                assert entry["summary"]["scenario"] == s and entry["summary"]["seed"] == seed
                assert entry["summary"]["guard"] is g and entry["summary"]["duration"] == GOLDEN["duration"]
                # summary.json holds no wall-clock figure: those are in host_timing.json
                assert "deadline_overruns" not in entry["summary"]
    # the recorded runs do exercise the guard: some guarded runs evade, some unguarded ones breach
    assert any(e["summary"]["evasions"] for k, e in runs.items() if k.endswith("-guard"))
    assert any(e["summary"]["breaches"] for k, e in runs.items() if k.endswith("-noguard"))


@pytest.mark.parametrize("scenario,seed,guard", SUBSET)
def test_runs_are_byte_identical_to_the_golden(scenario, seed, guard):
    entry = GOLDEN["runs"][golden_mod.key(scenario, seed, guard)]
    got = golden_mod.record_one(scenario, seed, guard, GOLDEN["duration"])
    assert golden_mod.summary_text(got["summary"]) == golden_mod.summary_text(entry["summary"])
    assert got["timeseries_sha256"] == entry["timeseries_sha256"]


def test_wingguard_run_writes_the_golden_summary_bytes(tmp_path):
    """The CLI's own summary.json file, not only summarize(): the bytes a user gets."""
    out = tmp_path / "r"
    assert main(["run", "bench", "--seed", "5", "--duration", str(GOLDEN["duration"]), "--no-plots",
                 "--out", str(out)]) == 0
    written = (out / "summary.json").read_bytes()
    assert written == golden_mod.summary_text(GOLDEN["runs"]["bench-5-guard"]["summary"]).encode()


# a few of the convoy's 56: every chain length above 1, guard on and off, and each variant once
CONVOY_SUBSET = ["convoy-N2-1-noguard", "convoy-N4-3-guard", "convoy-N8-0-guard", "convoy-N8-4-noguard",
                 "convoy-N4-loss20-1-guard", "convoy-N4-outage-0-noguard", "convoy-N4-branch-1-guard",
                 "convoy-N1-pairbranch-0-guard"]
CONVOY_JOBS = {job[0]: job for job in golden_mod.convoy_jobs()}


def test_the_convoy_golden_covers_what_it_says():
    runs = CONVOY["runs"]
    assert sorted(runs) == sorted(CONVOY_JOBS) and len(runs) == 56
    for k, (_, scenario, seed, guard, over, branches) in CONVOY_JOBS.items():
        s = runs[k]["summary"]
        assert (s["scenario"], s["seed"], s["guard"], s["duration"]) == (scenario, seed, guard, CONVOY["duration"])
        N = over["formation.wingmen"]
        assert len(s.get("pairs", [None])) == N  # a chain of N reports N links (the pair: no "pairs")
        assert s.get("branches", []) == [list(b) for b in branches]
        assert "deadline_overruns" not in s and all("deadline_overruns" not in a["stats"] for a in s.get("agents", []))
    # the recorded chains exercise what the chain adds: collisions on the shared air, cross-talk echoes,
    # corrupted frames, evasions with the guard on and breaches without it
    chains = [e["summary"] for e in runs.values() if "pairs" in e["summary"]]
    assert all(s["radio_collisions"] > 0 for s in chains)
    assert all(sum(p["crosstalk_echoes"] for p in s["pairs"]) > 0 for s in chains)
    assert sum(s["radio_frames_corrupt"] for s in chains) > 0
    assert all(s["evasions"] for s in chains if s["guard"]) and all(s["breaches"] for s in chains if not s["guard"])


def _rerun_matches(golden: dict, jobs: dict, name: str) -> None:
    """Re-run job ``name`` and compare its summary bytes and time series digest with the golden's entry."""
    _, scenario, seed, guard, over, branches = jobs[name]
    entry = golden["runs"][name]
    got = golden_mod.record_one(scenario, seed, guard, golden["duration"], over, branches)
    assert golden_mod.summary_text(got["summary"]) == golden_mod.summary_text(entry["summary"])
    assert got["timeseries_sha256"] == entry["timeseries_sha256"]


@pytest.mark.parametrize("name", CONVOY_SUBSET)
def test_chain_runs_are_byte_identical_to_the_convoy_golden(name):
    _rerun_matches(CONVOY, CONVOY_JOBS, name)


FEATURES = json.loads(golden_mod.FEATURE_GOLDEN.read_text())
FEATURE_JOBS = {job[0]: job for job in golden_mod.feature_jobs()}


def test_the_features_golden_covers_what_it_says():
    runs = FEATURES["runs"]
    assert sorted(runs) == sorted(FEATURE_JOBS) and len(runs) == 4 * len(golden_mod.FEATURE_VARIANTS)
    for k, (_, scenario, seed, guard, over, _) in FEATURE_JOBS.items():
        s = runs[k]["summary"]
        assert (s["scenario"], s["seed"], s["guard"], s["duration"]) == (scenario, seed, guard, FEATURES["duration"])
        if "filter.name" in over:
            assert s["filter"] == over["filter.name"]
    # the recorded runs take the paths they are there for: the outage and blind runs lose the track or the radio
    # (FAILSAFE), the blind ones re-acquire it (RECOVER), the guarded ones evade and the unguarded paper ones breach
    for name in ("outage", "stale0"):
        assert all(runs[f"paper-{name}-{seed}-guard"]["summary"]["failsafes"] > 0 for seed in (0, 1))
    assert all(runs[f"paper-blind-{seed}-guard"]["summary"]["recoveries"] > 0 for seed in (0, 1))
    assert all(e["summary"]["evasions"] for k, e in runs.items() if k.endswith("-guard"))
    assert any(e["summary"]["breaches"] for k, e in runs.items() if k.endswith("-noguard"))


# one of each feature, guard on and off alternately (all 52: record_golden.py --set features --check, ~8 s)
FEATURE_SUBSET = [f"paper-{name}-{i % 2}-{'guard' if i % 3 else 'noguard'}"
                  for i, name in enumerate(golden_mod.FEATURE_VARIANTS)]


@pytest.mark.parametrize("name", FEATURE_SUBSET)
def test_feature_runs_are_byte_identical_to_the_features_golden(name):
    _rerun_matches(FEATURES, FEATURE_JOBS, name)
