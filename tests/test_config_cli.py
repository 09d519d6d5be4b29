"""Scenario validation and the CLI's error contract."""

import json
import subprocess
import sys

import pytest

from wingguard.cli import main
from wingguard.config import ScenarioError, list_scenarios, load_scenario

GOOD = """
name = "t"
duration = 5.0
[guard]
r_safe = 10.0
r_warn = 12.0
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_scenarios_load_by_name_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    names = list_scenarios()
    assert "paper" in names
    for name in names:
        assert load_scenario(name).name == name


@pytest.mark.parametrize(
    "text,key,expect",
    [
        (GOOD + "bogus = 1\n", "bogus", "unknown key"),
        (GOOD.replace("duration = 5.0", 'duration = "long"'), "duration", "valid number"),
        (GOOD.replace("r_safe = 10.0", "r_safe = 13.0"), "guard", "r_safe (13.0) must be below r_warn"),
        ("period = -0.1\n" + GOOD, "period", "greater than 0"),
        ("period = 0\n" + GOOD, "period", "greater than 0"),
        (GOOD + "[sensor]\nnoise_var = -1\n", "sensor.noise_var", "greater than 0"),
        (GOOD + "[filter]\ngate_prob = 2\n", "filter.gate_prob", "less than 1"),
        (GOOD.replace("duration = 5.0", ""), "duration", "required key is missing"),
        (GOOD + "[control]\nrecover_closing = -0.5\n", "control.recover_closing", "greater than or equal to 0"),
        (GOOD + "[control]\nrecover_closing = 99.0\n", "control.recover_closing", "less than or equal to 30"),
    ],
    ids=["unknown-key", "wrong-type", "r_safe>=r_warn", "negative-T", "zero-T", "negative-R", "bad-gate", "missing",
         "recover-negative", "recover-too-fast"],
)
def test_malformed_scenario_exits_2_with_one_line(tmp_path, capsys, text, key, expect):
    path = _write(tmp_path, text)
    assert main(["filters", str(path), "--runs", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert str(path) in err and key in err and expect in err


def test_not_toml_and_missing_file(tmp_path, capsys):
    bad = _write(tmp_path, "this is = = not toml")
    assert main(["filters", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["filters", str(tmp_path / "nope.toml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    assert main(["filters", "no-such-name"]) == 2
    assert "not a file and not a shipped scenario" in capsys.readouterr().err


def test_bad_runs_value(capsys):
    assert main(["filters", "--runs", "0"]) == 2
    assert "argument --runs: expected an integer in 1..100000, got 0" in capsys.readouterr().err


def test_console_script_error_has_no_traceback(tmp_path):
    path = _write(tmp_path, GOOD + "bogus = 1\n")
    proc = subprocess.run([sys.executable, "-m", "wingguard.cli", "filters", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "bogus" in proc.stderr


def test_scenarios_command_lists_paper(capsys):
    assert main(["scenarios"]) == 0
    assert "paper" in capsys.readouterr().out


def test_filters_short_run_writes_json_and_plot(tmp_path, capsys):
    js, png = tmp_path / "f.json", tmp_path / "f.png"
    assert main(["filters", "paper", "--runs", "2", "--workers", "1", "--json", str(js), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "Distance RMSE (m)" in out and "akf-radio" in out
    doc = json.loads(js.read_text())
    assert doc["runs"] == 2 and doc["scenario"] == "paper"
    for name in ("raw", "kf-paper", "kf-tuned", "akf", "akf-radio", "imm", "sage-husa", "reference", "akf-none"):
        row = doc["filters"][name]
        assert row["rmse_r"] > 0 and len(row["ci95_r"]) == 2
    assert doc["filters"]["raw"]["rmse_u"] is None and doc["filters"]["raw"]["rmse_a"] is None
    assert png.stat().st_size > 10_000
