"""Closed loop: plant closed forms, determinism, faults, shipped scenarios, and the port boundary."""

import ast
import json
import math
from pathlib import Path

import numpy as np
import pytest

import wingguard
from wingguard.cli import main
from wingguard.config import RobotConfig, load_scenario
from wingguard.plant.robot import DiffDriveRobot
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize
from wingguard.sim.world import relative_truth
from wingguard.types import Mode


def test_diff_drive_constant_wheels_follow_the_circle():
    cfg = RobotConfig(wheel_base=0.5, wheel_tau=0.1, max_wheel_speed=5, max_wheel_accel=100)
    rob = DiffDriveRobot(cfg, speed=0.0)
    vl, vr = 1.0, 1.5
    rob.vl, rob.vr = vl, vr
    rob.command(vl, vr)
    t = 4.0
    for _ in range(400):
        rob.advance(0.01)
    # closed form: v = (vl + vr)/2, w = (vr - vl)/b, x = v/w sin(w t), y = v/w (1 - cos(w t))
    v, w = 0.5 * (vl + vr), (vr - vl) / cfg.wheel_base
    assert rob.theta == pytest.approx(w * t, abs=1e-9)
    assert rob.x == pytest.approx(v / w * math.sin(w * t), abs=1e-6)
    assert rob.y == pytest.approx(v / w * (1 - math.cos(w * t)), abs=1e-6)


def test_wheel_lag_is_first_order_with_the_configured_tau():
    cfg = RobotConfig(wheel_tau=0.2, max_wheel_accel=100.0, max_wheel_speed=5.0)
    rob = DiffDriveRobot(cfg, speed=0.0)
    rob.command(1.0, 1.0)
    for _ in range(200):
        rob.advance(0.001, substeps=1)
    # v(t) = 1 - exp(-t / tau) at t = tau: 0.632 (Euler at dt = tau/200 is within 0.3%)
    assert rob.v == pytest.approx(1 - math.exp(-1), rel=3e-3)


def test_relative_truth_derivatives_match_finite_differences_of_exact_geometry():
    cfg = RobotConfig(max_wheel_accel=100.0)
    L, W = DiffDriveRobot(cfg, x=15.0, speed=2.0), DiffDriveRobot(cfg, x=0.0, y=1.0, speed=1.0)
    L.command(1.5, 2.5)  # turning and accelerating: every term of a = du/dt is exercised
    W.command(2.0, 2.0)
    dt = 1e-4
    samples = []
    for _ in range(3):
        samples.append(relative_truth(L, W))
        L.advance(dt, 1)
        W.advance(dt, 1)
    (r0, u0, a0, _), (r1, u1, a1, _), (r2, u2, _, _) = samples
    assert u1 == pytest.approx((r2 - r0) / (2 * dt), rel=1e-4)
    assert a1 == pytest.approx((u2 - u0) / (2 * dt), rel=2e-3)


def test_same_seed_gives_identical_summary():
    # the summary is a pure function of (scenario, seed); the host's timing is host_timing()'s
    scn = load_scenario("paper")
    a = summarize(run_closed_loop(scn, 7, duration=40.0))
    b = summarize(run_closed_loop(scn, 7, duration=40.0))
    assert "deadline_overruns" not in a
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c = summarize(run_closed_loop(scn, 8, duration=40.0))
    assert json.dumps(a, sort_keys=True) != json.dumps(c, sort_keys=True)


FAULTS = {
    "bursty-50%-loss": {"radio.p_good_to_bad": 0.2, "radio.p_bad_to_good": 0.2, "radio.loss_bad": 0.95,
                        "radio.loss_good": 0.05},
    "20%-missing-echoes": {"sensor.dropout_prob": 0.2},
    "5%-outliers": {"sensor.outlier_prob": 0.05},
    "radio-silent-10s": {"radio.outages": [(40.0, 10.0)]},
    "corrupt-bytes": {"radio.corrupt_prob": 0.3},
}


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_faults_never_crash_and_are_counted(fault):
    scn = load_scenario("paper").with_overrides(**FAULTS[fault])
    rec = run_closed_loop(scn, 3, duration=60.0)
    s = summarize(rec)
    assert s["breaches"] == 0
    if fault == "radio-silent-10s":
        fs = [e for e in rec.events if e.new == Mode.FAILSAFE and "no radio" in e.reason]
        assert fs and 41.3 < fs[0].t < 41.8  # radio_timeout 1.5 s after the last frame at 39.9 s
        assert not any("no radio" in e.reason and e.t > 50.5 for e in rec.events)  # frames are back
    if fault == "bursty-50%-loss":
        assert s["radio_frames_lost"] > 0.3 * s["radio_frames_sent"]
    if fault == "20%-missing-echoes":
        assert s["echo_dropouts"] > 0.15 * len(rec.data["t"])
    if fault == "5%-outliers":
        assert s["gated_outliers"] > 0
    if fault == "corrupt-bytes":
        assert s["radio_frames_corrupt"] > 0.2 * s["radio_frames_sent"]


@pytest.mark.parametrize("name", ["paper", "bench"])
def test_shipped_scenarios_run_short_with_and_without_guard(tmp_path, name, capsys):
    out = tmp_path / name
    assert main(["run", name, "--seed", "1", "--duration", "35", "--out", str(out)]) == 0
    for f in ("timeseries.csv", "summary.json", "events.log", "separation.png", "estimates.png", "paths.png"):
        assert (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    for key in ("min_separation", "breaches", "evasions", "nuisance_evasions", "time_in_evade", "formation_rmse",
                "rmse_r", "rmse_u", "rmse_a", "radio_frames_lost", "radio_frames_corrupt",
                "seed", "scenario"):
        assert key in s
    assert s["breaches"] == 0 and len(s["evasions"]) >= 1
    assert "deadline_overruns" in json.loads((out / "host_timing.json").read_text())
    log = (out / "events.log").read_text()
    assert "FORMATION -> EVADE" in log and "EVADE -> FORMATION" in log
    assert main(["run", name, "--seed", "1", "--duration", "35", "--no-guard", "--no-plots",
                 "--out", str(tmp_path / "ng")]) == 0
    assert json.loads((tmp_path / "ng" / "summary.json").read_text())["breaches"] > 0


def test_any_causal_filter_runs_in_the_loop_and_reference_is_refused(tmp_path, capsys):
    for name in ("raw", "kf-paper", "akf", "imm"):
        assert main(["run", "--filter", name, "--duration", "15", "--no-plots", "--out", str(tmp_path / name)]) == 0
    assert main(["run", "--filter", "reference", "--out", str(tmp_path / "x")]) == 2
    assert "non-causal" in capsys.readouterr().err
    assert main(["run", "--filter", "nope", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_replayed_run_scores_in_the_filter_benchmark(tmp_path, capsys):
    assert main(["run", "--duration", "30", "--no-plots", "--out", str(tmp_path / "r")]) == 0
    assert main(["filters", "--replay", str(tmp_path / "r"), "--no-ablation", "--workers", "1",
                 "--json", str(tmp_path / "f.json")]) == 0
    doc = json.loads((tmp_path / "f.json").read_text())
    assert doc["runs"] == 1 and doc["filters"]["akf-radio"]["rmse_r"] > 0
    assert main(["filters", "--replay", str(tmp_path / "missing")]) == 2


def test_firmware_and_estimation_never_import_the_plant():
    root = Path(wingguard.__file__).parent
    for block in ("firmware", "estimation", "guard", "control"):
        for f in (root / block).glob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom):
                    mod = node.module or ""
                    assert not any(p in mod.split(".") for p in ("plant", "sim", "hil", "hardware")), f"{f.name} imports {mod}"


def test_a_spurious_first_echo_does_not_start_the_filter():
    # seed 61 of paper: the first echo is an outlier at 3.9 m; the filter used to start on it,
    # the guard evaded at t = 0 and the wingman fell out of sensor reach for the whole run
    rec = run_closed_loop(load_scenario("paper"), 61, duration=30.0)
    assert not any(e.t < 1.0 for e in rec.events)
    assert abs(rec.data["r_hat"][5] - rec.data["r_true"][5]) < 1.5
    assert summarize(rec)["time_in_failsafe"] == 0.0


@pytest.mark.parametrize("name", __import__("wingguard.estimation.registry", fromlist=["x"]).estimator_names())
def test_every_loop_filter_survives_a_lost_and_restarted_track(name):
    """Every row `wingguard run --filter` offers flies a run whose track is lost and restarted (97% of echoes
    dropped): the firmware's restart carries the run's counters over (the IMM had no setter for them and
    crashed on its first restart, 60 s into paper seed 0)."""
    from wingguard.sim.loop import InProcessBackend, run_loop

    scn = load_scenario("paper").with_overrides(**{"sensor.dropout_prob": 0.8})
    backend = InProcessBackend()
    rec = run_loop(scn, 0, [backend], filter_name=name, duration=60.0)
    assert rec.outcome == "complete" and len(rec.data["t"]) == 600
    assert backend.fw.reacquisitions > 0  # the restart ran
