"""Campaign statistics against scipy, resume without duplicates, failures recorded, Dask on two workers."""

import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest

from wingguard.campaign.runner import run_campaign
from wingguard.campaign.spec import apply_point, build_points, parse_overrides, parse_sweeps
from wingguard.campaign.stats import bootstrap_risk_ratio, classify_alert, clopper_pearson, clopper_pearson_upper
from wingguard.campaign.store import ResultStore
from wingguard.cli import main
from wingguard.config import load_scenario


@pytest.mark.parametrize("k,n", [(0, 3000), (1, 3000), (7, 200), (50, 100), (200, 200), (0, 1)])
def test_clopper_pearson_matches_scipy_exact_interval(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    lo, hi = clopper_pearson(k, n)
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, rel=1e-9)


@pytest.mark.parametrize("k,n", [(0, 3000), (3, 3000), (10, 20)])
def test_one_sided_upper_bound_matches_scipy(k, n):
    ci = binomtest(k, n, alternative="less").proportion_ci(confidence_level=0.95, method="exact")
    assert clopper_pearson_upper(k, n) == pytest.approx(ci.high, rel=1e-9)


def test_zero_breaches_in_3000_bound_below_1e3():
    # 0 of 3000: the one-sided exact 95% bound is 1 - 0.05^(1/3000) = 9.98e-4 < 1e-3 (rule of three);
    # the two-sided interval's upper end is 1 - 0.025^(1/3000) = 1.23e-3
    assert clopper_pearson_upper(0, 3000) == pytest.approx(1 - 0.05 ** (1 / 3000), rel=1e-9)
    assert clopper_pearson_upper(0, 3000) < 1e-3 < clopper_pearson(0, 3000)[1]


def test_bootstrap_is_deterministic_and_brackets_the_estimate():
    rng = np.random.default_rng(0)
    u = (rng.random(300) < 0.5).astype(int)
    g = u * (rng.random(300) < 0.2)
    a = bootstrap_risk_ratio(g, u, seed=7)
    b = bootstrap_risk_ratio(g, u, seed=7)
    assert a == b
    rr, lo, hi = a
    assert rr == pytest.approx(g.mean() / u.mean()) and lo < rr < hi
    assert bootstrap_risk_ratio(g, u, seed=8) != a
    assert all(math.isnan(x) for x in bootstrap_risk_ratio(g, np.zeros(300)))


def test_alert_classification_by_hand():
    u = {"first_breach_t": 30.0}
    # closing at 1.4 m/s, 3.5 m/s^2 braking: needs 0.4 s + T 0.1 s = 0.5 s of lead
    timely = {"evade_starts": [12.0, 28.0], "evade_ends": [15.0, 33.0], "evade_u_true": [-1.0, -1.4]}
    late = {"evade_starts": [29.7], "evade_ends": [31.0], "evade_u_true": [-1.4]}
    missed = {"evade_starts": [12.0], "evade_ends": [15.0], "evade_u_true": [-1.0]}
    long_on = {"evade_starts": [12.0], "evade_ends": [40.0], "evade_u_true": [-1.0]}  # on since 18 s before
    assert classify_alert(timely, u, 3.5, 0.1) == ("timely", pytest.approx(2.0))
    assert classify_alert(late, u, 3.5, 0.1)[0] == "late"
    assert classify_alert(missed, u, 3.5, 0.1) == ("missed", pytest.approx(math.nan, nan_ok=True))
    assert classify_alert(long_on, u, 3.5, 0.1) == ("timely", pytest.approx(18.0))
    assert classify_alert(timely, {"first_breach_t": math.nan}, 3.5, 0.1)[0] == "none"


def test_sweep_parsing_and_maneuver_shorthand():
    scn = load_scenario("paper")
    sweeps = parse_sweeps(["sensor.noise_var=0.5,2", "leader.decel=1.5"])
    pts = build_points(scn, sweeps)
    assert len(pts) == 2
    s = pts[1][1]
    assert s.sensor.noise_var == 2 and all(m.decel == 1.5 for m in s.leader.maneuvers if m.kind == "stop")
    with pytest.raises(Exception, match="noise_var"):
        apply_point(scn, (("sensor.noise_var", -1.0),))


def test_set_overrides_are_typed_as_sweep_values():
    from wingguard.errors import UsageError

    got = parse_overrides(["guard.trigger=predictive", "formation.wingmen=8", "filter.censor=false", "x.y= 0.5 "])
    assert got == {"guard.trigger": "predictive", "formation.wingmen": 8, "filter.censor": False, "x.y": 0.5}
    assert type(got["formation.wingmen"]) is int
    for bad in ("bogus", "=3", "guard.trigger="):
        with pytest.raises(UsageError, match="expected KEY=VALUE"):
            parse_overrides([bad])


def _strip(summary):
    # wall-clock fields; deadline_overruns compares host compute time with the echo's leftover budget
    out = {k: v for k, v in summary.items() if k not in ("elapsed_s", "exec_s", "runs_executed", "workers")}
    for pt in out["points"]:
        for st in pt["filters"].values():
            st.pop("deadline_overruns")
    return out


def test_resume_after_interrupt_gives_the_same_statistics_without_duplicates(tmp_path):
    scn = load_scenario("paper")
    with pytest.raises(KeyboardInterrupt):
        run_campaign(scn, 4, ["akf-radio"], [], tmp_path / "a", workers=2, batch_size=2, progress=False,
                     stop_after=2)
    partial = ResultStore(tmp_path / "a").load()
    assert 0 < len(partial) < 8
    resumed = run_campaign(scn, 4, ["akf-radio"], [], tmp_path / "a", workers=2, batch_size=2, progress=False)
    rows = ResultStore(tmp_path / "a").load()
    keys = [(r["point_id"], r["filter"], r["seed"], r["guard"]) for r in rows]
    assert len(keys) == len(set(keys)) == 8
    fresh = run_campaign(scn, 4, ["akf-radio"], [], tmp_path / "b", workers=2, batch_size=8, progress=False)
    assert json.dumps(_strip(resumed), sort_keys=True) == json.dumps(_strip(fresh), sort_keys=True)
    st = fresh["points"][0]["filters"]["akf-radio"]
    assert st["runs_guarded"] == 4 and st["breaches_guarded"] == 0 and st["breaches_unguarded"] == 4


def test_a_failing_run_is_recorded_and_the_campaign_goes_on(tmp_path):
    scn = load_scenario("paper")
    s = run_campaign(scn, 2, ["akf-radio", "no-such-filter"], [], tmp_path, workers=2, progress=False)
    assert s["n_errors"] == 4
    assert "unknown filter 'no-such-filter'" in s["errors"][0]["error"]
    assert s["points"][0]["filters"]["akf-radio"]["runs_guarded"] == 2


def test_campaign_cli_writes_report_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", "--runs", "2", "--workers", "2", "--out", str(out),
                 "--sweep", "guard.r_warn=11.5,12.5"]) == 0
    for f in ("summary.json", "report.md", "min_separation.png", "breach_vs_guard_r_warn.png", "soc.png"):
        assert (out / f).stat().st_size > 0, f
    assert "Clopper-Pearson" in (out / "report.md").read_text()
    assert main(["campaign", "--runs", "2", "--sweep", "sensor.bogus=1", "--out", str(tmp_path / "d")]) == 2
    assert "sensor.bogus" in capsys.readouterr().err
    assert main(["campaign", "--runs", "2", "--sweep", "guard.r_warn", "--out", str(tmp_path / "e")]) == 2
    assert main(["campaign", "--runs", "2", "--filters", "nope", "--out", str(tmp_path / "f")]) == 2
    assert main(["campaign", "--runs", "3", "--out", str(out), "--sweep", "guard.r_warn=11"]) == 2
    assert "another scenario, sweep or filter list" in capsys.readouterr().err


def test_campaign_on_an_existing_scheduler_and_refusals_that_leave_nothing(tmp_path, capsys):
    """--scheduler: a reachable Dask scheduler runs the campaign; a malformed address is a usage error, and an
    unreachable one is refused before the output directory is made (it used to leave campaign.json behind)."""
    from dask.distributed import LocalCluster

    from wingguard.cli import main

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=":0") as cluster:
        out = tmp_path / "c"
        assert main(["campaign", "bench", "--runs", "2", "--scheduler", cluster.scheduler_address,
                     "--out", str(out)]) == 0
        assert (out / "summary.json").exists()
    capsys.readouterr()
    assert main(["campaign", "bench", "--runs", "2", "--scheduler", "nonsense", "--out", str(tmp_path / "d")]) == 2
    assert "tcp://HOST:PORT" in capsys.readouterr().err
    assert main(["campaign", "bench", "--runs", "2", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(tmp_path / "e")]) == 2
    assert "cannot connect" in capsys.readouterr().err
    assert not (tmp_path / "d").exists() and not (tmp_path / "e").exists()
