"""The falsifier: [search] validation, STL robustness against hand calculations, reproducible search,
worst.toml replayed by ``wingguard run`` to the same minimum separation."""

import csv
import json

import numpy as np
import pytest

from wingguard.campaign.search.falsify import scenario_toml
from wingguard.campaign.search.robustness import evade_age, robustness, robustness_closed_form
from wingguard.cli import main
from wingguard.config import ScenarioError, apply_search_point, load_scenario
from wingguard.sim.runner import run_closed_loop

GOOD = """
name = "t"
duration = 5.0
[leader]
maneuvers = [
  { kind = "brake", at = 1.0, decel = 2.0, speed = 0.5 },
  { kind = "turn", at = 2.0 },
  { kind = "stop", at = 3.0, decel = 1.5 },
]
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# -- robustness: rtamt's monitor against hand calculations ---------------------------------------

def test_robustness_matches_hand_calculation():
    T = 0.1
    t = np.arange(10) * T
    r = np.array([12.0, 11.0, 10.5, 9.8, 10.2, 11.0, 12.0, 13.0, 13.0, 13.0])
    mode = np.array([0, 1, 1, 1, 0, 1, 1, 0, 0, 2])  # EVADE = 1: spans of 3 and 2 samples
    # by hand: min r = 9.8 -> 9.8 - 10 = -0.2; longest evasion 3 samples = 0.3 s -> 0.25 - 0.3 = -0.05
    assert evade_age(mode, T) == pytest.approx([0, 0.1, 0.2, 0.3, 0, 0.1, 0.2, 0, 0, 0])
    rho_sep, rho_ev = robustness(t, r, mode, r_safe=10.0, limit=0.25, T=T)
    assert rho_sep == pytest.approx(-0.2, abs=1e-12) and rho_ev == pytest.approx(-0.05, abs=1e-12)
    # a safe run: min r = 10.5 -> +0.5; no evasion -> the whole limit, +4
    rho_sep, rho_ev = robustness(t, r + 0.7, np.zeros(10), 10.0, 4.0, T)
    assert rho_sep == pytest.approx(0.5, abs=1e-12) and rho_ev == pytest.approx(4.0)


def test_rtamt_and_closed_form_agree_on_a_long_series():
    rng = np.random.default_rng(4)
    T = 0.1
    t = np.arange(1200) * T
    r = 13 + 2.5 * np.sin(t / 7) + rng.normal(0, 0.3, t.size)
    mode = (r < 12.2).astype(int)
    a = robustness(t, r, mode, 10.0, 6.0, T)
    b = robustness_closed_form(r, mode, 10.0, 6.0, T)
    assert a == pytest.approx(b, abs=1e-9)


# -- the [search] table ----------------------------------------------------------------------------

@pytest.mark.parametrize(
    "ranges,expect",
    [
        ('"leader.nosuch" = [0.0, 1.0]', "ranges.leader.nosuch = [0, 1]: at 0: unknown key"),
        ('"radio.loss_good" = [0.0, 1.4]', "at 1.4: radio.loss_good: Input should be less than or equal to 1"),
        ('"sensor.noise_var" = [-1.0, 2.0]', "at -1: sensor.noise_var: Input should be greater than 0"),
        ('"guard.r_safe" = [8.0, 12.5]', "at 12.5: guard: r_safe (12.5) must be below r_warn"),
        ('"leader.maneuvers.7.at" = [1.0, 2.0]', "no list element 7"),
        ('"leader.maneuvers.0.kind" = [1.0, 2.0]', "not a numeric key"),
        ('"radio.outage_start" = [1.0, 2.0]', "needs ranges.radio.outage_length"),
        ('"radio.loss_good" = [0.3, 0.1]', "low < high"),
        ("", "at least one"),
    ],
    ids=["unknown", "above-1", "negative", "cross-check", "no-maneuver", "not-numeric", "outage-half",
         "reversed", "empty"],
)
def test_bad_search_table_refused_on_load_one_line_exit_2(tmp_path, capsys, ranges, expect):
    path = _write(tmp_path, GOOD + f"[search]\n[search.ranges]\n{ranges}\n")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    assert str(path) in str(exc.value) and "search" in str(exc.value) and expect in str(exc.value)
    out = tmp_path / "out"
    assert main(["falsify", str(path), "--budget", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and expect in err and "Traceback" not in err
    assert not out.exists()  # refused before anything ran


def test_budget_zero_and_missing_search_are_refused(tmp_path, capsys):
    path = _write(tmp_path, GOOD + '[search.ranges]\n"leader.decel" = [1.0, 3.0]\n')
    out = tmp_path / "out"
    assert main(["falsify", str(path), "--budget", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "wingguard: error: --budget must be at least 1, got 0"
    plain = _write(tmp_path, GOOD, "plain.toml")
    assert main(["falsify", str(plain), "--budget", "3", "--out", str(out)]) == 2
    assert "no [search] table" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("flag,value,expect", [("--init", "-1", "--init must be at least 0, got -1"),
                                               ("--neighbours", "-2", "--neighbours must be at least 0, got -2"),
                                               ("--sigma0", "0", "--sigma0 must be in (0, 1]")])
def test_bad_search_settings_are_refused(tmp_path, capsys, flag, value, expect):
    path = _write(tmp_path, GOOD + '[search.ranges]\n"leader.decel" = [1.0, 3.0]\n')
    out = tmp_path / "out"
    assert main(["falsify", str(path), "--budget", "5", flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and expect in err
    assert not out.exists()


def test_search_point_sets_maneuvers_outage_and_keys(tmp_path):
    scn = load_scenario(_write(tmp_path, GOOD + '[search.ranges]\n"leader.decel" = [1.0, 3.0]\n'))
    s = apply_search_point(scn, {"leader.decel": 2.7, "radio.outage_start": 1.5, "radio.outage_length": 0.8,
                                 "leader.maneuvers.1.at": 2.25})
    decels = {m.kind: m.decel for m in s.leader.maneuvers}
    assert decels["brake"] == 2.7 and decels["stop"] == 2.7
    assert s.leader.maneuvers[1].at == 2.25
    assert list(s.radio.outages) == [(1.5, 0.8)]
    assert s.search is None
    s = apply_search_point(scn, {"leader.brake_decel": 2.9, "radio.outage_start": 1.0, "radio.outage_length": 0.0})
    decels = {m.kind: m.decel for m in s.leader.maneuvers}
    assert decels == {"brake": 2.9, "turn": 2.0, "stop": 2.9}  # the turn's default decel is untouched
    assert list(s.radio.outages) == []  # length 0: no outage


def test_int_key_is_rounded_and_validated(tmp_path):
    scn = load_scenario(_write(tmp_path, GOOD + '[search.ranges]\n"leader.decel" = [1.0, 3.0]\n'))
    assert apply_search_point(scn, {"filter.order": 4.4}).filter.order == 4
    with pytest.raises(ScenarioError, match="radio.baud"):
        apply_search_point(scn, {"radio.baud": 9601.2})


def test_shipped_paper_declares_the_envelope():
    sp = load_scenario("paper").search
    assert sp.ranges["leader.decel"] == (1.0, 3.0) and sp.ranges["radio.loss_good"] == (0.0, 0.4)
    assert sp.ranges["radio.outage_length"] == (0.0, 10.0)


# -- the search itself (two workers, a short scenario) ------------------------------------------

@pytest.fixture(scope="module")
def short_search(tmp_path_factory):
    d = tmp_path_factory.mktemp("falsify")
    scn = load_scenario("paper").with_overrides(duration=30.0, **{"filter.name": "akf"})
    text = scenario_toml(scn) + (
        '\n[search]\nevasion_limit = 4.0\n[search.ranges]\n"leader.decel" = [1.0, 3.0]\n'
        '"radio.outage_start" = [5.0, 25.0]\n"radio.outage_length" = [0.0, 5.0]\n')
    path = d / "short.toml"
    path.write_text(text)
    outs = []
    for name in ("a", "b"):
        assert main(["falsify", str(path), "--budget", "14", "--seed", "3", "--popsize", "4", "--workers", "2",
                     "--init", "4", "--neighbours", "2", "--branches", "4", "--out", str(d / name)]) == 0
        outs.append(d / name)
    return path, outs


def test_search_is_reproducible_and_writes_its_outputs(short_search):
    _, (a, b) = short_search
    for f in ("falsify.json", "evaluations.csv", "worst.toml", "robustness.png"):
        assert (a / f).is_file()
    assert (a / "evaluations.csv").read_text() == (b / "evaluations.csv").read_text()
    assert (a / "worst.toml").read_text().split("\n", 1)[1] == (b / "worst.toml").read_text().split("\n", 1)[1]
    s = json.loads((a / "falsify.json").read_text())
    assert s["evaluations"] == 14 and s["failed_evaluations"] == 0
    rows = list(csv.DictReader((a / "evaluations.csv").open()))
    rho = [float(r["rho"]) for r in rows]
    assert s["best_robustness"] == min(rho)
    for r in rows:  # separation robustness = min separation - r_safe; breach exactly when negative
        assert float(r["rho"]) == pytest.approx(float(r["min_separation"]) - 10.0, abs=1e-9)
        assert (r["breached"] == "True") == (float(r["rho"]) < 0)
        assert float(r["rho_evasion"]) == pytest.approx(4.0 - float(r["longest_evasion"]), abs=1e-6)
    # 4 design points, then a generation of 4 CMA-ES points, 2 neighbours and 4 branches (the budget)
    assert [r["source"] for r in rows] == ["init"] * 4 + ["cma"] * 4 + ["neighbour"] * 2 + ["branch"] * 4
    # every other evaluation is at a point of its own (CMA-ES moved, the neighbours stepped off the incumbent)
    assert len({r["leader.decel"] for r in rows[:10]}) == 10
    for i, r in enumerate(rows):
        if r["source"] in ("init", "cma"):  # fresh noise: evaluation i (0-based) runs with seed S * 1e6 + i
            assert int(r["seed"]) == 3 * 1_000_000 + i and r["branches"] == ""
    # a neighbour keeps the run seed of the lowest robustness found before its generation (the design, rows 0-3)
    inc = min(rows[:4], key=lambda r: float(r["rho"]))
    assert {r["seed"] for r in rows[8:10]} == {inc["seed"]}
    span = {"leader.decel": 2.0, "radio.outage_start": 20.0, "radio.outage_length": 5.0}
    for r in rows[8:10]:  # and steps off the incumbent's point by about 0.05 of each range
        steps = [abs(float(r[k]) - float(inc[k])) / v for k, v in span.items()]
        assert max(steps) > 0 and max(steps) < 0.3


def test_branches_replay_the_incumbent_to_before_its_closest_approach(short_search):
    path, (a, _) = short_search
    rows = list(csv.DictReader((a / "evaluations.csv").open()))
    inc = min(rows[:4], key=lambda r: float(r["rho"]))  # the lowest robustness before the branches' generation
    point = {k: float(inc[k]) for k in ("leader.decel", "radio.outage_start", "radio.outage_length")}
    rec = run_closed_loop(apply_search_point(load_scenario(path), point), int(inc["seed"]))
    closest = int(np.argmin(rec.data["r_true"]))  # its closest approach, from its own time series
    branches = [r for r in rows if r["source"] == "branch"]
    assert {r["seed"] for r in branches} == {inc["seed"]}
    assert all(all(r[k] == inc[k] for k in point) for r in branches)
    cycles = [int(r["branches"].split(":")[0]) for r in branches]
    assert cycles == [max(0, closest - lead) for lead in (5, 10, 20, 40)]
    assert len({r["branches"] for r in branches}) == 4


def test_initial_design_is_a_stratified_sobol_net(short_search):
    # 2^m scrambled Sobol points put exactly one point in each of the 2^m equal slices of every axis
    _, (a, _) = short_search
    rows = [r for r in csv.DictReader((a / "evaluations.csv").open()) if r["source"] == "init"]
    ranges = {"leader.decel": (1.0, 3.0), "radio.outage_start": (5.0, 25.0), "radio.outage_length": (0.0, 5.0)}
    for k, (lo, hi) in ranges.items():
        cells = sorted(int((float(r[k]) - lo) / (hi - lo) * 4) for r in rows)
        assert cells == [0, 1, 2, 3], k


def test_worst_toml_is_a_plain_scenario_that_run_replays(short_search, tmp_path):
    _, (a, _) = short_search
    s = json.loads((a / "falsify.json").read_text())
    worst = load_scenario(a / "worst.toml")
    assert worst.search is None
    rows = list(csv.DictReader((a / "evaluations.csv").open()))
    assert s["worst_seed"] == int(rows[s["worst_evaluation"] - 1]["seed"])
    branch = [x for _, c, b in s["worst_branches"] for x in ("--branch", f"{c}:{b}")]
    assert main(["run", str(a / "worst.toml"), "--seed", str(s["worst_seed"]), *branch, "--no-plots",
                 "--out", str(tmp_path / "r")]) == 0
    replay = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert replay["min_separation"] == s["worst_min_separation"]
    pt = s["worst_point"]
    assert {m.decel for m in worst.leader.maneuvers if m.kind in ("brake", "stop", "stop_and_go")} == {pt["leader.decel"]}


def test_unquoted_dotted_keys_are_the_same_as_quoted(tmp_path):
    a = load_scenario(_write(tmp_path, GOOD + '[search.ranges]\nleader.decel = [1.0, 3.0]\n', "a.toml"))
    b = load_scenario(_write(tmp_path, GOOD + '[search.ranges]\n"leader.decel" = [1.0, 3.0]\n', "b.toml"))
    assert a.search.ranges == b.search.ranges == {"leader.decel": (1.0, 3.0)}
