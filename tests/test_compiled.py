"""The mypyc-compiled per-cycle modules against their Python source: the same bytes, and no stale build.

The golden files (tests/test_speed_golden.py, tests/test_convoy.py) were recorded from the pure-Python
code, so the compiled install is held to them already; here a run is made both ways in one test and
compared column by column, and the switch and the staleness check that keep a developer from running
an old extension are checked themselves.
"""

from __future__ import annotations

import importlib.machinery
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from wingguard import _compiled
from wingguard.config import load_scenario
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize

_CHILD = r"""
import json, sys
import numpy as np
from wingguard.config import load_scenario
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize
import wingguard.plant.robot as robot
scn = load_scenario(sys.argv[1])
rec = run_closed_loop(scn, int(sys.argv[2]), duration=float(sys.argv[3]), filter_name=sys.argv[4] or None)
cols = {k: np.asarray(v, dtype=np.float64).tobytes().hex() for k, v in rec.data.items() if k != "compute_us"}
print(json.dumps({"robot": robot.__file__, "summary": summarize(rec), "cols": cols}))
"""


def _pure_run(scn: str, seed: int, duration: float, filt: str = "") -> dict:
    env = {**os.environ, _compiled.PURE_ENV: "1"}
    out = subprocess.run([sys.executable, "-c", _CHILD, scn, str(seed), str(duration), filt], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


needs_build = pytest.mark.skipif(not _compiled.compiled(), reason="pure-Python install: nothing compiled to compare")


@needs_build
@pytest.mark.parametrize("scn, seed, filt", [("paper", 3, ""), ("bench", 5, ""), ("paper", 11, "akf"),
                                             ("paper", 2, "akf-singer")])
def test_a_compiled_run_writes_the_bytes_the_python_source_writes(scn, seed, filt):
    ref = _pure_run(scn, seed, 30.0, filt)
    assert ref["robot"].endswith(".py")  # the child really ran the source
    rec = run_closed_loop(load_scenario(scn), seed, duration=30.0, filter_name=filt or None)
    assert summarize(rec) == ref["summary"]
    for key, hexed in ref["cols"].items():
        assert np.asarray(rec.data[key], dtype=np.float64).tobytes().hex() == hexed, key


@needs_build
def test_every_listed_module_is_the_compiled_one():
    assert _compiled.compiled() == list(_compiled.MODULES)
    assert _compiled.stale() == [], "rebuild: pip install -e ."


def test_the_pure_switch_loads_every_listed_module_from_source():
    code = ("import importlib, wingguard._compiled as c, json; "
            "print(json.dumps([importlib.import_module(m).__file__ for m in c.MODULES]))")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, _compiled.PURE_ENV: "1"},
                         capture_output=True, text=True, check=True)
    files = json.loads(out.stdout)
    assert len(files) == len(_compiled.MODULES) and all(f.endswith(".py") for f in files)


def test_an_extension_built_from_another_source_is_named_stale(tmp_path, monkeypatch):
    pkg = tmp_path / "wingguard"
    (pkg / "plant").mkdir(parents=True)
    for name in ("robot", "motor"):
        (pkg / "plant" / f"{name}.py").write_text(f"# {name}\n")
    (pkg / "plant" / ("robot" + importlib.machinery.EXTENSION_SUFFIXES[0])).write_bytes(b"")
    record = {m: _compiled.source_digest(pkg / "plant" / f"{m.rsplit('.', 1)[1]}.py")
              for m in ("wingguard.plant.robot", "wingguard.plant.motor")}
    (pkg / _compiled.SOURCES_FILE).write_text(json.dumps(record))
    monkeypatch.setattr(_compiled, "_PKG", pkg)
    monkeypatch.setattr(_compiled, "MODULES", tuple(record))
    monkeypatch.delenv(_compiled.PURE_ENV, raising=False)
    assert _compiled.stale() == []  # built from these very sources
    (pkg / "plant" / "robot.py").write_text("# robot, edited\n")
    (pkg / "plant" / "motor.py").write_text("# motor, edited\n")
    assert _compiled.stale() == ["wingguard.plant.robot"]  # motor has no extension: its source is what runs
    monkeypatch.setenv(_compiled.PURE_ENV, "1")  # the source runs: nothing stale to warn about
    assert _compiled.stale() == []
    monkeypatch.delenv(_compiled.PURE_ENV)
    (pkg / _compiled.SOURCES_FILE).unlink()  # no record: nothing to compare, no warning
    assert _compiled.stale() == []


def test_wingguard_warns_in_one_line_when_the_build_is_stale(tmp_path, monkeypatch, capsys):
    from wingguard import cli

    monkeypatch.setattr(_compiled, "stale", lambda: ["wingguard.plant.robot", "wingguard.sim.loop"])
    assert cli.main(["--version"]) == 0
    err = capsys.readouterr().err
    assert err == ""  # --version exits in the parser, before any command runs
    assert cli.main(["scenarios"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "robot, loop were built from another version" in err[0] and "WINGGUARD_PURE=1" in err[0]
