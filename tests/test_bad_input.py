"""Issue 13: every entry point refuses bad input with one line and exit 2, loses nothing, touches nothing else.

Each test names the item of the issue it covers. The contract checked by ``_refused``: exit code 2, stderr
one line that names the flag / file / key and what was expected, no traceback, and the directory around
the output unchanged.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wingguard.cli import main
from wingguard.config import MAX_CYCLES, ScenarioError, load_scenario
from wingguard.sim.output import MARKER

SHORT = ["--duration", "3", "--no-plots"]
BASE = 'name = "t"\n'


def _tree(d: Path) -> dict:
    """Every path under d with its content (files) -> the state to compare before/after."""
    out = {}
    for p in sorted(d.rglob("*")):
        out[str(p.relative_to(d))] = p.read_bytes() if p.is_file() else None
    return out


def _refused(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, (rc, err)
    assert "\n" not in err, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
    return err


def _scn(tmp_path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(BASE + ("" if text.startswith("duration") else "duration = 5.0\n") + text)
    return p


# -- 1. data loss and paths ---------------------------------------------------------------
def test_out_with_a_users_file_is_refused_and_the_file_kept(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = tmp_path / "d"
    d.mkdir()
    (d / "notes.txt").write_text("x\n")
    before = _tree(tmp_path)
    _refused(capsys, ["run", *SHORT, "--out", "d"], "--out d", "not empty", MARKER)
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("target", ["..", ".", "../.."])
def test_out_dot_or_a_parent_is_refused(tmp_path, capsys, monkeypatch, target):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (tmp_path / "keep.txt").write_text("k")
    monkeypatch.chdir(work)
    before = _tree(tmp_path)
    _refused(capsys, ["run", *SHORT, "--out", target], f"--out {target}", "current directory")
    assert _tree(tmp_path) == before


def test_out_existing_file_is_refused_and_nothing_left(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("precious")
    before = _tree(tmp_path)
    _refused(capsys, ["run", *SHORT, "--out", str(f)], "afile", "not a directory")
    assert _tree(tmp_path) == before  # no afile.tmp/ either


def test_out_new_empty_and_previous_run_dirs_are_fine_and_the_parent_is_untouched(tmp_path, capsys):
    (tmp_path / "other.txt").write_text("o")
    out = tmp_path / "r"
    assert main(["run", *SHORT, "--out", str(out)]) == 0
    files = json.loads((out / MARKER).read_text())
    assert set(files) == {p.name for p in out.iterdir()} - {MARKER}
    first = (out / "summary.json").read_bytes()
    assert main(["run", *SHORT, "--seed", "1", "--out", str(out)]) == 0  # a previous run: replaced
    assert (out / "summary.json").read_bytes() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.txt", "r"]  # no temp dirs left beside it
    empty = tmp_path / "e"
    empty.mkdir()
    assert main(["run", *SHORT, "--out", str(empty)]) == 0
    assert (empty / "summary.json").is_file()
    capsys.readouterr()
    # a previous run dir to which the user added a file is no longer ours to replace
    (out / "my-notes.md").write_text("mine")
    _refused(capsys, ["run", *SHORT, "--out", str(out)], "my-notes.md", "did not write")
    assert (out / "my-notes.md").read_text() == "mine"


def test_out_symlink_is_refused(tmp_path, capsys):
    target = tmp_path / "elsewhere"
    target.mkdir()
    (tmp_path / "link").symlink_to(target)
    _refused(capsys, ["run", *SHORT, "--out", str(tmp_path / "link")], "symbolic link")
    assert list(target.iterdir()) == []


def test_out_parent_missing_is_refused_not_created(tmp_path, capsys):
    _refused(capsys, ["run", *SHORT, "--out", str(tmp_path / "no" / "such" / "r")], "does not exist")
    assert not (tmp_path / "no").exists()


def test_unwritable_out_is_refused(capsys):
    # /proc refuses new directories even to root (the tests may run as root, so chmod would prove nothing)
    _refused(capsys, ["run", *SHORT, "--out", "/proc/wingguard-test-out"], "--out /proc/wingguard-test-out")


# -- 2. scenario names --------------------------------------------------------------------------
def test_scenario_name_cannot_leave_runs(tmp_path, capsys, monkeypatch):
    work = tmp_path / "w"
    work.mkdir()
    monkeypatch.chdir(work)
    scn = tmp_path / "evil.toml"
    scn.write_text('name = "../../x"\nduration = 3.0\n')
    assert main(["run", str(scn), "--no-plots"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.toml", "w"]
    assert [p.name for p in (work / "runs").iterdir()] == ["x-0"]


# -- 3. interrupted and refused commands leave nothing --------------------------------------
def test_interrupted_write_leaves_no_temp_dir(tmp_path, monkeypatch):
    from wingguard.report import run_plots
    from wingguard.sim.output import write_run
    from wingguard.sim.runner import run_closed_loop
    from wingguard.sim.summary import summarize

    rec = run_closed_loop(load_scenario("paper"), 0, duration=3.0)

    def ctrl_c(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(run_plots, "plot_run", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        write_run(rec, summarize(rec), tmp_path / "r", plots=True)
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_of_a_run_subprocess_leaves_nothing(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "wingguard.cli", "run", "paper", "--duration", "3000",
                             "--out", str(tmp_path / "r")], stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(5.0)  # inside the 30,000-cycle run
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err
    names = sorted(p.name for p in tmp_path.iterdir())
    if proc.returncode == 130:
        assert names == [] and "interrupted" in err
    else:  # the machine was fast enough to finish first
        assert proc.returncode == 0 and names == ["r"]


def test_refused_sweep_leaves_no_campaign_dir(tmp_path, capsys):
    out = tmp_path / "c"
    _refused(capsys, ["campaign", "--runs", "1", "--sweep", "sensor.noise_var=-1", "--out", str(out)],
             "noise_var")
    assert not out.exists()


def test_filters_plot_into_a_missing_dir_is_refused_not_created(tmp_path, capsys):
    _refused(capsys, ["filters", "--runs", "1", "--plot", str(tmp_path / "nonexistent" / "x.png")],
             "--plot", "does not exist")
    assert not (tmp_path / "nonexistent").exists()


def test_filters_json_to_an_unwritable_path_or_over_a_users_file(tmp_path, capsys):
    _refused(capsys, ["filters", "--runs", "1", "--json", "/proc/wingguard.json"], "--json", "not writable")
    mine = tmp_path / "notes.json"
    mine.write_text('{"mine": 1}')
    _refused(capsys, ["filters", "--runs", "1", "--json", str(mine)], "--json", "refusing to overwrite")
    assert mine.read_text() == '{"mine": 1}'


def test_filters_plot_over_a_users_png_is_refused(tmp_path, capsys):
    photo = tmp_path / "photo.png"
    photo.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 100)  # a PNG, but not one matplotlib wrote
    _refused(capsys, ["filters", "--runs", "1", "--plot", str(photo)], "--plot", "refusing to overwrite")
    assert photo.read_bytes().endswith(b"\x00" * 100)


# -- 4. flags ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv,needles",
    [
        (["run", "--duration", "-3"], ["--duration", "above 0"]),
        (["run", "--duration", "0"], ["--duration", "above 0"]),
        (["run", "--duration", "1e9"], ["--duration", "86400"]),
        (["run", "--duration", "nan"], ["--duration", "finite"]),
        (["run", "--duration", "inf"], ["--duration", "finite"]),
        (["run", "--duration", "abc"], ["--duration", "expected a number"]),
        (["run", "--seed", "-1"], ["--seed", "0.."]),
        (["run", "--seed", "1.5"], ["--seed", "integer"]),
        (["run", "--seed", "9" * 40], ["--seed"]),
        (["run", "--filter", "nope"], ["--filter nope", "expected one of", "akf-radio"]),
        (["run", "--bogus"], ["unrecognized arguments: --bogus"]),
        (["run", "--wingmen", "0"], ["--wingmen", "1..16"]),
        (["run", "--wingmen", "17"], ["--wingmen", "1..16"]),
        (["hil", "--wingmen", "3"], ["--wingmen 3", "in process"]),
        (["filters", "--runs", "0"], ["--runs", "1..100000"]),
        (["filters", "--workers", "0"], ["--workers"]),
        (["campaign", "--runs", "1", "--batch", "0"], ["--batch", "1.."]),
        (["campaign", "--runs", "0"], ["--runs"]),
        (["campaign", "--runs", "1", "--workers", "-2"], ["--workers"]),
        (["campaign"], ["--runs"]),
        (["hil", "--duration", "nan"], ["--duration", "finite"]),
        (["hil", "--timeout", "0"], ["--timeout"]),
        (["hil", "--baud", "0"], ["--baud"]),
        (["hil", "--seed", "-5"], ["--seed"]),
        (["hil", "convoy"], ["formation.wingmen = 4", "in process"]),
        (["pil", "--wingmen", "2"], ["--wingmen 2", "in process"]),
        (["pil", "convoy"], ["formation.wingmen = 4", "in process"]),  # was a ChainUnsupported traceback
        (["pil", "--seed", "-1"], ["--seed", "0.."]),  # these five were numpy tracebacks from the seed
        (["mcu-check", "--seed", "-1"], ["--seed", "0.."]),
        (["mcu-budget", "--seed", "-1"], ["--seed", "0.."]),
        (["falsify", "--budget", "2", "--seed", "-1"], ["--seed", "0.."]),
        (["fly", "--board", "mock", "--seed", "-1"], ["--seed", "0.."]),
        (["fly", "convoy", "--board", str(Path(__file__).resolve().parent.parent / "examples" / "board.toml"),
          "--dry-run"], ["formation.wingmen = 4", "in process"]),  # was "no cycle completed", exit 1
        (["campaign", "--importance", "--runs", "4", "--seed", "-1"], ["--seed", "0.."]),
        (["firmware"], ["--port", "--tcp", "required"]),
        (["firmware", "--tcp", "x:1", "--timeout", "-1"], ["--timeout"]),
        ([], ["COMMAND"]),
    ],
)
def test_bad_flags_one_line_exit_2(tmp_path, capsys, monkeypatch, argv, needles):
    monkeypatch.chdir(tmp_path)
    _refused(capsys, argv, *needles)
    assert list(tmp_path.iterdir()) == []  # nothing created (no runs/, campaigns/)


def test_campaign_out_an_existing_file_or_a_foreign_dir(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    _refused(capsys, ["campaign", "--runs", "1", "--out", str(f)], "afile", "not a directory")
    d = tmp_path / "d"
    d.mkdir()
    (d / "x.txt").write_text("x")
    _refused(capsys, ["campaign", "--runs", "1", "--out", str(d)], "campaign.json")
    assert f.read_text() == "x" and sorted(p.name for p in d.iterdir()) == ["x.txt"]


def test_a_period_too_short_for_the_echo_wait_and_too_many_cycles(tmp_path, capsys):
    p = _scn(tmp_path, "duration = 100.0\nperiod = 0.0001\n")
    _refused(capsys, ["run", str(p)], str(p), "cycles exceeds")
    p = _scn(tmp_path, "period = 0.05\n", "p.toml")
    _refused(capsys, ["run", str(p)], str(p), "echo_timeout")
    _refused(capsys, ["run", "--duration", "30000"], "--duration 30000", f"exceeds {MAX_CYCLES}")


# -- 5. and 8. scenario values -----------------------------------------------------------------
BAD_VALUES = [
    ("runs = " + "9" * 5000, "runs (line 3)", "integer too large"),  # 5,000 digits: beyond Python's int limit
    ("runs = " + "9" * 30, "runs", "out of range"),
    ("[radio]\noutages = " + "[" * 500 + "]" * 500, "", "nested"),
    ("[radio]\noutages = [[[[[1.0]]]]]", "radio", "nested more than"),
    ("runs = true", "runs", "valid integer"),
    ('duration = "120"', "duration", "valid number"),
    ("duration = nan", "duration", "finite"),
    ("duration = inf", "duration", "finite"),
    ("duration = 1e9", "duration", "86400"),
    ("[sensor]\nmax_range = inf", "sensor.max_range", "finite"),
    ("[sensor]\noutlier_max = nan", "sensor.outlier_max", "finite"),
    ("[sensor]\nair_temperature = nan", "sensor.air_temperature", "finite"),
    ("[sensor]\nair_temperature = -300", "sensor.air_temperature", "greater than or equal to -50"),
    ("[sensor]\nair_temperature = inf", "sensor.air_temperature", "finite"),
    ("[sensor]\ntimer_tick = 1e300", "sensor.timer_tick", "less than or equal to 0.001"),
    ("[sensor]\necho_timeout = 1e9", "sensor.echo_timeout", "less than or equal to 1"),
    ("[sensor]\nnoise_var = true", "sensor.noise_var", "valid number"),
    ("[leader]\ncruise_speed = 1e300", "leader.cruise_speed", "less than or equal to 30"),
    ("[filter]\nq_diag = [0.1, inf, 0.2]", "filter.q_diag.1", "finite"),
    ("[filter]\nq_diag = [0.1, 0.2]", "filter.q_diag", ""),
    ("[filter]\nname = \"nope\"", "filter.name 'nope'", "expected one of"),  # refused when the run starts
    ("[filter]\norder = 3.0", "filter.order", "valid integer"),
    ("[guard]\nrelease_rate = nan", "guard.release_rate", "finite"),
    ("[control]\nevade_heading_offset = inf", "control.evade_heading_offset", "finite"),
    ("[control]\nevade_heading_offset = 4.0", "control.evade_heading_offset", "less than or equal to 1.57"),
    ("[radio]\noutages = [[nan, 1.0]]", "radio.outages.0.0", "finite"),
    ("[radio]\noutages = [[1.0, inf]]", "radio.outages.0.1", "finite"),
    ("[radio]\nbaud = 1234", "radio.baud", "115200"),
    ("[leader]\nmaneuvers = [{kind = \"turn\", at = 5.0, yaw_rate = nan}]", "leader.maneuvers.0.yaw_rate", "finite"),
    ("[leader]\nmaneuvers = [{kind = \"turn\", at = 5.0, angle = inf}]", "leader.maneuvers.0.angle", "finite"),
    ("[leader]\nmaneuvers = [{kind = \"turn\", at = 5.0, angle = 1e6}]", "leader.maneuvers.0.angle", "less than"),
    ("[leader]\nmaneuvers = [{kind = \"turn\", at = 5.0, yaw_rate = 0.0}]", "leader.maneuvers.0", "never ends"),
    ("[leader]\nmaneuvers = [{kind = \"stop_and_go\", at = 1.0, cycles = 1000000000}]",
     "leader.maneuvers.0.cycles", "less than or equal to 1000"),
    ("[leader]\nmaneuvers = [{kind = \"scurve\", at = 1.0, period = 0.0}]", "leader.maneuvers.0.period", ""),
    ("[leader]\nmaneuvers = [{kind = \"brake\", at = 1.0, bogus = 1}]", "leader.maneuvers.0.bogus", "unknown key"),
    ("when = 1979-05-27T07:32:00Z", "when", "unknown key"),
]


@pytest.mark.parametrize("text,key,expect", BAD_VALUES, ids=[f"v{i}" for i in range(len(BAD_VALUES))])
def test_scenario_values_refused_on_load_with_the_key(tmp_path, capsys, text, key, expect):
    p = _scn(tmp_path, text + "\n")
    before = _tree(tmp_path)
    err = _refused(capsys, ["run", str(p), "--out", str(tmp_path / "r")], str(p), key, expect)
    assert len(err) < 600
    assert _tree(tmp_path) == before


def test_the_python_api_gets_the_same_refusals():
    from wingguard.config import validate_scenario

    for bad in ({"name": "t", "duration": float("nan")}, {"name": "t", "duration": True},
                {"name": "t", "duration": 5.0, "runs": 10**400}, {"name": "t", "duration": "5"}):
        with pytest.raises(ScenarioError):
            validate_scenario(bad)
    with pytest.raises(ScenarioError, match="air_temperature"):
        load_scenario("paper").with_overrides(**{"sensor.air_temperature": float("inf")})


def test_strictness_is_inherited_by_a_section_added_later():
    """The mechanism, not a list of fields: a new section on the shared base refuses the same things."""
    from pydantic import ValidationError

    from wingguard.config import StrictSection

    class Later(StrictSection):
        gain: float = 1.0
        count: int = 1

    for bad in ({"gain": float("nan")}, {"gain": float("inf")}, {"gain": True}, {"gain": "1"},
                {"count": 1.0}, {"count": 2**60}, {"gain": [[[[[1.0]]]]]}, {"other": 1}):
        with pytest.raises(ValidationError):
            Later.model_validate(bad)
    assert Later.model_validate({"gain": 2, "count": 3}).gain == 2.0


def test_bounded_values_run_without_crash_or_silent_nonsense():
    """Item 8: at the edges of the accepted ranges a run completes and its estimates stay finite."""
    import numpy as np

    from wingguard.sim.runner import run_closed_loop

    scn = load_scenario("paper")
    for ov in ({"sensor.air_temperature": -50.0}, {"sensor.air_temperature": 70.0}, {"sensor.timer_tick": 1e-3},
               {"leader.cruise_speed": 30.0}):
        rec = run_closed_loop(scn.with_overrides(**ov), 0, duration=10.0)
        assert np.isfinite(rec.data["r_hat"][20:]).mean() > 0.5, ov


# -- 9. determinism ------------------------------------------------------------------------------
def test_same_seed_gives_byte_identical_summary_json(tmp_path, capsys):
    for d in ("a", "b"):
        assert main(["run", "paper", "--seed", "0", "--duration", "40", "--no-plots", "--out", str(tmp_path / d)]) == 0
    a, b = ((tmp_path / d / "summary.json").read_bytes() for d in ("a", "b"))
    assert a == b
    s = json.loads(a)
    assert "deadline_overruns" not in s  # the host's clock: host_timing.json
    assert "deadline_overruns" in json.loads((tmp_path / "a" / "host_timing.json").read_text())
    assert main(["run", "paper", "--seed", "1", "--duration", "40", "--no-plots", "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "summary.json").read_bytes() != a
    # a chain: every wingman's own counters are in summary.json, its host timing is not
    for d in ("ca", "cb"):
        assert main(["run", "paper", "--wingmen", "3", "--duration", "20", "--no-plots", "--out", str(tmp_path / d)]) == 0
    ca, cb = ((tmp_path / d / "summary.json").read_bytes() for d in ("ca", "cb"))
    assert ca == cb and b"deadline_overruns" not in ca
    assert len(json.loads((tmp_path / "ca" / "host_timing.json").read_text())["agents"]) == 3


# -- 13. help and output labels ------------------------------------------------------------------
def test_help_is_plain_and_every_command_has_a_description(capsys):
    assert main(["--help"]) == 0
    top = capsys.readouterr().out
    assert "``" not in top
    for cmd in ("scenarios", "run", "filters", "campaign", "hil", "firmware"):
        assert main([cmd, "--help"]) == 0
        text = capsys.readouterr().out
        body = text.split("\n\n", 2)
        assert len(body) >= 3 and not body[1].startswith(("positional", "options")), cmd
    assert main(["run", "--help"]) == 0
    assert "akf-radio" in capsys.readouterr().out  # --filter lists the names
    assert main(["firmware", "--help"]) == 0
    assert "(--port DEVICE | --tcp HOST:PORT)" in capsys.readouterr().out  # one of them is required


def test_csv_mode_is_labelled(tmp_path, capsys):
    import csv

    assert main(["run", *SHORT, "--out", str(tmp_path / "r")]) == 0
    rows = list(csv.DictReader((tmp_path / "r" / "timeseries.csv").open()))
    names = {"0": "FORMATION", "1": "EVADE", "2": "FAILSAFE"}
    assert all(r["mode_name"] == names[r["mode"]] for r in rows)


# -- 12. progress -------------------------------------------------------------------------------
def test_progress_in_a_log_is_plain_lines_per_run():
    import io

    from wingguard.progress import Progress

    buf = io.StringIO()
    with Progress(5, "filters t", file=buf, interval=0.0, tty=False) as bar:
        for _ in range(5):
            bar.update(1)
    lines = buf.getvalue().splitlines()
    assert "\r" not in buf.getvalue()
    assert lines[0] == "filters t: 0/5 runs" and lines[-1].startswith("filters t: 5/5 runs done")
    assert [ln.split(":")[1].split()[0] for ln in lines[1:-1]] == ["1/5", "2/5", "3/5", "4/5"]


def test_filters_redirected_prints_progress_lines(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "wingguard.cli", "filters", "--runs", "2", "--workers", "1",
                           "--no-ablation"], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "filters paper: 0/2 runs" in proc.stderr and "filters paper: 2/2 runs done" in proc.stderr
    assert "\r" not in proc.stderr


# -- 15. Ctrl-C of a campaign ----------------------------------------------------------------------
@pytest.mark.slow
def test_ctrl_c_of_a_campaign_is_one_quiet_line(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "wingguard.cli", "campaign", "--runs", "30", "--workers", "2",
                             "--out", str(tmp_path / "c")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path, env=env, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:  # wait until the first runs are done (cluster start-up varies)
        if list((tmp_path / "c" / "results").glob("*")) or proc.poll() is not None:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (130, 0), err
    bad = [ln for ln in err.splitlines() if not ln.startswith(("campaign paper:", "wingguard: interrupted"))]
    assert bad == [], err


def test_mcu_outputs_keep_users_files_and_make_no_directories(tmp_path, capsys):
    """mcu-image made a missing --out directory and replaced any file; mcu-budget --json did both after
    minutes of s51. Both are refused before anything is built or simulated now."""
    _refused(capsys, ["mcu-image", "--out", str(tmp_path / "nonexistent" / "x.hex")], "--out", "does not exist")
    assert not (tmp_path / "nonexistent").exists()
    notes = tmp_path / "notes.hex"
    notes.write_text("my notes\n")
    _refused(capsys, ["mcu-image", "--out", str(notes)], "--out", "refusing to overwrite")
    assert notes.read_text() == "my notes\n"
    mine = tmp_path / "mine.json"
    mine.write_text('{"mine": 1}')
    _refused(capsys, ["mcu-budget", "--json", str(mine)], "--json", "refusing to overwrite")
    assert mine.read_text() == '{"mine": 1}'
    _refused(capsys, ["mcu-budget", "--json", str(tmp_path / "nodir" / "b.json")], "--json", "does not exist")
    assert not (tmp_path / "nodir").exists()
