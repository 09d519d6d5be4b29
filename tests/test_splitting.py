"""Multilevel splitting: the noise restart of a run, the AMS estimator against a probability computed
independently (a Gaussian random walk's exceedance, by density propagation on a grid), the tail
estimate at intermediate levels, the replicate interval against SciPy, and one campaign end to end
whose recorded clones replay."""

import csv
import json
import math

import numpy as np
import pytest
from scipy import signal, stats

from wingguard.campaign.search.evaluate import descent, score_series
from wingguard.campaign.search.falsify import scenario_toml
from wingguard.campaign.search.splitting import ams, clone_job, combine_replicates, p_below
from wingguard.cli import main
from wingguard.config import load_scenario
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize

# --- a toy process with the simulator's branching semantics -------------------------------------------

STEPS, B = 12, 13.5  # a 12-step standard Gaussian random walk from 0; "breach" when it exceeds B (P ~ 1e-4)


def _walk(seed: int, branches: tuple) -> np.ndarray:
    """X_1..X_STEPS: steps from default_rng(seed), and after cycle c of a branch (c, s) from a fresh stream."""
    steps = np.random.default_rng(seed).standard_normal(STEPS)
    for _, c, s in sorted(branches, key=lambda b: b[1]):
        steps[c + 1:] = np.random.default_rng([s, 0x5B1]).standard_normal(STEPS - c - 1)
    return np.cumsum(steps)


def _toy_run(jobs, lookahead: bool = False):
    """Rows of toy runs. The score is the margin, or with ``lookahead`` the margin less the last step's
    rise (a run that just climbed fast scores lower, as splitting's ``braking`` score does): below the
    margin, so every breach still scores below 0, but not every run scoring below 0 breaches."""
    rows = []
    for point, seed, branches in jobs:
        x = _walk(seed, branches)
        margin = B - x  # the "separation margin": r - r_safe with r_safe = 0
        score = margin - np.maximum(0.0, np.diff(x, prepend=0.0)) if lookahead else margin
        rows.append({"ok": True, "error": None, "point": point, "seed": seed, "branches": [list(b) for b in branches],
                     "rho": float(margin.min()), "score": float(score.min()), "descent": descent(score, 0.0),
                     "breached": bool(margin.min() < 0)})
    return rows


def _exceedance(b: float, dx: float = 0.005) -> float:
    """P(max_k X_k > b) for the walk, by propagating the density of the walk killed above b on a grid.

    Midpoint rule on cells that end at b (so the killing is exact at the cell edge) and a kernel on the
    same spacing: the error falls as dx^2."""
    m = int(round(70.0 / dx))
    x = b - dx * (np.arange(m)[::-1] + 0.5)  # cell centres from b - 70 up to b - dx/2
    j = int(round(8.0 / dx))
    kern = stats.norm.pdf(dx * np.arange(-j, j + 1)) * dx
    dens = stats.norm.pdf(x)  # X_1 below b; the mass above b is killed at once
    for _ in range(STEPS - 1):
        dens = signal.fftconvolve(dens, kern, mode="full")[j:j + m]  # mass moved above b leaves the grid
    return 1.0 - dens.sum() * dx


def _toy_ams(rep: int, n: int = 40, k: int = 4, budget: int = 2000, lookahead: bool = False):
    rng = np.random.default_rng([99, rep])
    counter = iter(range(10**6))
    initial = [({}, 10_000 * rep + i, ()) for i in range(n)]
    return ams(initial, lambda jobs: _toy_run(jobs, lookahead), n, k, budget, rng,
               lambda: 10**7 * (rep + 1) + next(counter))


def test_grid_reference_is_converged_and_sane():
    p = _exceedance(B)
    assert _exceedance(B, dx=0.0025) == pytest.approx(p, rel=1e-4)
    # bounds: P(X_12 > B) <= P(max > B) <= 2 P(X_12 > B) (reflection principle, continuous-time upper bound)
    end = stats.norm.sf(B / math.sqrt(STEPS))
    assert end < p < 2 * end
    assert 1e-5 < p < 1e-3


def test_ams_is_unbiased_for_the_walk_and_its_tail_curve_too():
    truth = _exceedance(B)
    reps = [_toy_ams(r) for r in range(150)]
    # a clone branched at the walk's last steps often keeps its parent's score: ties, and now and then all n
    # runs tie at the level (extinction, estimate 0); the generalized estimator stays unbiased through both
    assert {r["status"] for r in reps} <= {"reached", "extinct"}
    est = np.array([r["estimate"] for r in reps])
    se = est.std(ddof=1) / math.sqrt(len(est))
    assert abs(est.mean() - truth) < 3.5 * se, (est.mean(), truth, se)
    # each replicate used far fewer runs than plain Monte Carlo would need to see one exceedance on average
    assert np.mean([r["runs"] for r in reps]) < 0.5 / truth
    # the tail estimate at a level above 0: P(margin < 3) = P(max X > B - 3)
    y = 3.0
    tail = np.array([p_below(r, y) for r in reps])
    ref = _exceedance(B - y)
    assert abs(tail.mean() - ref) < 3.5 * tail.std(ddof=1) / math.sqrt(len(tail)), (tail.mean(), ref)


def test_ams_with_a_score_below_the_margin_counts_breaches_and_stays_unbiased():
    truth = _exceedance(B)
    reps = [_toy_ams(r, lookahead=True) for r in range(150)]
    assert {r["status"] for r in reps} <= {"reached", "extinct"}
    est = np.array([r["estimate"] for r in reps])
    se = est.std(ddof=1) / math.sqrt(len(est))
    assert abs(est.mean() - truth) < 3.5 * se, (est.mean(), truth, se)
    # the final runs score below 0 more often than they breach, so counting S < 0 instead of breaches
    # would overestimate: the estimator must count the target event
    reached = [r for r in reps if r["status"] == "reached"]
    n = 40
    by_score = np.array([math.exp(r["log_p_level"]) * (r["snapshots"][-1][2] < 0).sum() / n for r in reached])
    assert all((r["snapshots"][-1][2] < 0).sum() >= r["hits"] for r in reached)
    assert by_score.mean() > truth + 3.5 * by_score.std(ddof=1) / math.sqrt(len(by_score))


def test_lineages_count_the_first_runs_the_kept_ones_descend_from():
    # a clone keeps its parent's run seed and every first run has its own, so the lineages left are the
    # distinct seeds among the kept runs
    for rep in range(5):
        r = _toy_ams(rep)
        assert len(r["kept"]) == 40
        assert r["lineages"] == len({p["seed"] for p in r["kept"]})
        assert 1 <= r["lineages"] < 40  # levels were passed, so some first runs left no descendant
    untouched = _toy_ams(0, budget=40)  # no budget for a single clone
    assert untouched["lineages"] == 40 and not untouched["levels"]


def test_ams_stops_on_its_budget_with_a_bound_not_an_estimate():
    r = _toy_ams(0, n=40, k=4, budget=80)
    assert r["status"] == "budget" and r["estimate"] is None and r["level"] > 0
    assert r["runs"] <= 80
    assert p_below(r, r["level"]) == pytest.approx(math.exp(r["log_p_level"]))
    with pytest.raises(ValueError):
        p_below(r, r["level"] - 1.0)


def test_clone_replays_the_parent_to_its_first_fall_below_the_level():
    parent = _toy_run([({}, 5, ())])[0]
    level = parent["descent"][2][0] + 1e-9  # just above the third new minimum
    point, seed, branches = clone_job(parent, level, 77)
    cycle = parent["descent"][2][1]
    assert branches == ((1, cycle, 77),)
    child = _toy_run([(point, seed, branches)])[0]
    a, b = _walk(5, ()), _walk(seed, branches)
    assert np.array_equal(a[:cycle + 1], b[:cycle + 1]) and not np.any(a[cycle + 1:] == b[cycle + 1:])
    assert child["rho"] < level


def test_replicate_interval_is_students_t():
    x = [1e-4, 3e-4, 2e-4, 6e-4]
    c = combine_replicates(x)
    lo, hi = stats.t.interval(0.95, 3, loc=np.mean(x), scale=stats.sem(x))
    assert c["mean"] == pytest.approx(np.mean(x))
    assert c["ci95"] == pytest.approx([max(0.0, lo), hi])


def test_braking_score_by_hand():
    """paper: r_safe 10, r_warn 12, a_stop = 3.5 * 6/7 = 3 m/s^2, so a closing speed u costs u^2 / 6 m."""
    scn = load_scenario("paper")
    d = {"r_true": np.array([14.0, 11.0, 13.0, 9.5, 15.0, 13.0]),
         "u_true": np.array([-2.0, -1.5, 1.0, 0.0, 0.0, -1.0]),
         "r_hat": np.array([15.0, 10.5, np.nan, 9.0, 16.5, 14.0]), "mode": np.array([0, 1, 0, 1, 0, 0])}
    want = [
        # reads 1 m long and reaches r_warn in (15 - 12) / 2 = 1.5 s: the trigger fires ~e^-1.5 m late
        min(14.0, 12.0 - math.exp(-1.5) * 1.0) - 4.0 / 6.0 - 10.0,
        11.0 - 2.25 / 6.0 - 10.0,  # evading: brakes from where it is
        12.0 - 10.0,  # opening, no estimate yet: the trigger starts at r_warn, no closing speed
        -0.5,  # a breach scores below 0
        2.0,  # steady formation with an estimate 1.5 m long: not closing, so the error does not count
        min(13.0, 12.0 - math.exp(-2.0) * 1.0) - 1.0 / 6.0 - 10.0,  # 2 s to the trigger
    ]
    assert score_series(scn, d, "braking") == pytest.approx(want, abs=1e-12)
    assert np.all(score_series(scn, d, "braking") <= score_series(scn, d, "margin"))
    assert score_series(scn, d, "margin") == pytest.approx(d["r_true"] - 10.0, abs=1e-12)
    with pytest.raises(ValueError):
        score_series(scn, d, "nearest")


def test_descent_lists_each_new_minimum():
    assert descent(np.array([12.0, 11.5, 11.7, 11.0, 11.0, 10.5]), 10.0) == [(2.0, 0), (1.5, 1), (1.0, 3), (0.5, 5)]


# --- the simulator's noise restart ---------------------------------------------------------------------


def test_reseed_keeps_the_past_and_draws_a_new_future():
    scn = load_scenario("paper").with_overrides(duration=30.0)
    base = run_closed_loop(scn, 3)
    a = run_closed_loop(scn, 3, branches=[(1, 120, 11)])
    again = run_closed_loop(scn, 3, branches=[(1, 120, 11)])
    other = run_closed_loop(scn, 3, branches=[(1, 120, 12)])
    for key in ("r_true", "z", "r_hat", "duty_left"):
        assert np.array_equal(base.data[key][:121], a.data[key][:121], equal_nan=True), key
        assert np.array_equal(a.data[key], again.data[key], equal_nan=True), key  # a pure function
    za, zb, zo = (np.asarray(x.data["z"][121:]) for x in (a, base, other))
    ok = np.isfinite(za) & np.isfinite(zb)
    assert ok.sum() > 50 and not np.any(za[ok] == zb[ok])  # no draw of the parent's stream reappears
    ok = np.isfinite(za) & np.isfinite(zo)
    assert not np.any(za[ok] == zo[ok])
    assert a.data["r_true"][-1] != base.data["r_true"][-1]


def test_a_chain_branches_too():
    scn = load_scenario("convoy").with_overrides(duration=15.0)
    base = run_closed_loop(scn, 1)
    a = run_closed_loop(scn, 1, branches=[(2, 70, 9)])
    r0, r1 = base.chain[1].data["r_true"], a.chain[1].data["r_true"]
    assert np.array_equal(r0[:71], r1[:71]) and not np.array_equal(r0, r1)


# --- the campaign --------------------------------------------------------------------------------------


def test_splitting_campaign_end_to_end(tmp_path, capsys):
    scn = load_scenario("paper").with_overrides(duration=25.0, **{"filter.name": "akf", "guard.trigger": "threshold"})
    path = tmp_path / "short.toml"
    path.write_text(scenario_toml(scn) + '\n[search.ranges]\n"leader.decel" = [1.5, 3.0]\n')
    out = tmp_path / "ams"
    assert main(["campaign", str(path), "--splitting", "--runs", "10", "--replicates", "2", "--budget", "30",
                 "--workers", "2", "--seed", "1", "--score", "braking", "--out", str(out)]) == 0
    s = json.loads((out / "splitting.json").read_text())
    rows = list(csv.DictReader((out / "samples.csv").open()))
    assert s["score"] == "braking"
    printed = capsys.readouterr().out
    for r in s["replicates"]:
        assert f"{r['lineages']} of 10 lineages left" in printed
    assert all(1 <= r["lineages"] <= 10 for r in s["replicates"])
    assert {r["lineage"] for r in rows} <= {str(i) for i in range(10)}
    assert all(float(r["score"]) <= float(r["rho"]) for r in rows)  # the braking margin never exceeds the margin
    assert len(rows) == s["runs_total"] == sum(r["runs"] for r in s["replicates"])
    assert all(r["runs"] <= 30 for r in s["replicates"]) and s["k"] == 1
    assert (out / "splitting.png").is_file()
    clones = [r for r in rows if r["branches"]]
    assert clones
    r = clones[-1]  # a clone replays from what samples.csv records
    branches = [(1, int(c), int(b)) for c, b in (x.split(":") for x in r["branches"].split())]
    rec = run_closed_loop(_at(load_scenario(str(path)), float(r["leader.decel"])), int(r["seed"]),
                          branches=branches)
    assert float(rec.data["r_true"].min()) == pytest.approx(float(r["min_separation"]), abs=0)


def test_splitting_without_a_search_table_varies_only_the_noise(tmp_path):
    scn = load_scenario("paper").with_overrides(duration=15.0)
    path = tmp_path / "plain.toml"
    path.write_text(scenario_toml(scn))  # no [search] table
    out = tmp_path / "noise"
    assert main(["campaign", str(path), "--splitting", "--runs", "10", "--replicates", "2", "--budget", "25",
                 "--workers", "1", "--seed", "2", "--out", str(out)]) == 0
    s = json.loads((out / "splitting.json").read_text())
    assert s["space"] == {} and "noise only" in s["nominal"]
    rows = list(csv.DictReader((out / "samples.csv").open()))
    assert len({r["seed"] for r in rows if not r["branches"]}) == 20  # 2 x 10 first runs, each its own seed
    r = next(r for r in rows if r["branches"])  # a clone of the scenario as written replays
    branches = [(1, int(c), int(b)) for c, b in (x.split(":") for x in r["branches"].split())]
    rec = run_closed_loop(load_scenario(str(path)), int(r["seed"]), branches=branches)
    assert float(rec.data["r_true"].min()) == pytest.approx(float(r["min_separation"]), abs=0)


def _at(scn, decel):
    from wingguard.config import apply_search_point

    return apply_search_point(scn, {"leader.decel": decel})


def test_splitting_refuses_bad_input(capsys):
    assert main(["campaign", "paper", "--splitting", "--importance", "--runs", "20"]) == 2
    assert "choose one" in capsys.readouterr().err
    assert main(["campaign", "paper", "--splitting", "--runs", "20", "--replicates", "1"]) == 2
    assert "--replicates must be at least 2" in capsys.readouterr().err
    assert main(["campaign", "paper", "--score", "braking", "--runs", "20"]) == 2
    assert "--score braking: the importance function is for --splitting only" in capsys.readouterr().err
    assert main(["campaign", "paper", "--splitting", "--runs", "5"]) == 2
    assert "--runs must be at least 10" in capsys.readouterr().err
    assert main(["campaign", "paper", "--splitting", "--runs", "20", "--split-k", "0"]) == 2
    assert "--split-k must be in 1..19" in capsys.readouterr().err
    assert main(["campaign", "paper", "--splitting", "--runs", "20", "--split-k", "20"]) == 2
    assert "--split-k must be in 1..19" in capsys.readouterr().err
    assert main(["campaign", "paper", "--splitting", "--runs", "20", "--budget", "10"]) == 2
    assert "--budget (10) must be at least --runs (20)" in capsys.readouterr().err
    assert main(["campaign", "convoy", "--splitting", "--runs", "20"]) == 2
    err = capsys.readouterr().err
    assert "formation.wingmen = 4" in err and len(err.strip().splitlines()) == 1


def test_run_branch_replays_and_is_recorded_and_bad_values_are_refused(tmp_path, capsys):
    scn = load_scenario("paper").with_overrides(duration=20.0)
    assert main(["run", "paper", "--duration", "20", "--seed", "2", "--branch", "50:7", "--branch", "120:8",
                 "--no-plots", "--out", str(tmp_path / "r")]) == 0
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["branches"] == [[1, 50, 7], [1, 120, 8]]
    rec = run_closed_loop(scn, 2, branches=[(1, 50, 7), (1, 120, 8)])
    assert s["min_separation"] == pytest.approx(float(rec.data["r_true"].min()), abs=1e-9)
    assert "branches" not in summarize(run_closed_loop(scn, 2))  # a seed's own run keeps its summary as it was
    for bad, expect in (("50", "expected CYCLE:SEED"), ("a:1", "expected CYCLE:SEED"), ("-3:1", "expected CYCLE:SEED"),
                        ("199:1", "cycle 199 leaves nothing to branch")):
        assert main(["run", "paper", "--duration", "20", f"--branch={bad}", "--no-plots",
                     "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert expect in err and "\n" not in err, err
        assert not (tmp_path / "x").exists()


def test_search_commands_never_write_into_a_directory_of_other_files(tmp_path, capsys):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("keep")
    (d / "samples.csv").write_text("a user's own table")
    for cmd in (["falsify", "paper", "--budget", "3"], ["campaign", "paper", "--importance", "--runs", "10"],
                ["campaign", "paper", "--splitting", "--runs", "10"]):
        assert main(cmd + ["--out", str(d)]) == 2
        err = capsys.readouterr().err.strip()
        assert "holds files this command did not write (notes.txt" in err and "\n" not in err, err
    assert (d / "notes.txt").read_text() == "keep" and (d / "samples.csv").read_text() == "a user's own table"
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt", "samples.csv"]
    (d / "notes.txt").unlink()  # only a file of the command's names, but not its output: still refused
    assert main(["campaign", "paper", "--splitting", "--runs", "10", "--out", str(d)]) == 2
    assert "no splitting.json, so not an earlier output" in capsys.readouterr().err
    assert (d / "samples.csv").read_text() == "a user's own table"
    gone = tmp_path / "no" / "such"
    assert main(["campaign", "paper", "--splitting", "--runs", "10", "--out", str(gone)]) == 2
    assert "parent directory" in capsys.readouterr().err and not gone.parent.exists()
