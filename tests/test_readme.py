"""The README's Python API example runs as written."""

import re
from pathlib import Path

import pytest


def test_readme_python_example_runs(capsys):
    pytest.importorskip("pandas")
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1
    ns: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)
    out = capsys.readouterr().out
    df, summary, rec = ns["df"], ns["summary"], ns["rec"]
    assert len(df) == 300 and df.index.name == "t"
    assert summary["breaches"] == 0 and "s in EVADE" in out
    # the DataFrame is the run's time series: same values as the record
    assert (df["r_true"].to_numpy() == rec.data["r_true"]).all()
    assert set(df["mode"].cat.categories) == {"FORMATION", "EVADE", "FAILSAFE", "RECOVER"}
