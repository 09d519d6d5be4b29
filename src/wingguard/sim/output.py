"""Writing a run directory: timeseries.csv, summary.json, host_timing.json, events.log, plots.

The output contract (the same for ``run``, ``hil`` and the Python API):

* ``out`` must be a new directory (its parent must exist), an empty
  directory, or a directory an earlier wingguard run wrote (it holds the
  marker file ``.wingguard-run`` listing the files written, and nothing
  else). Anything else (a file, a directory with other content, the current
  directory or one of its ancestors) is refused with :class:`OutputError`
  before anything is written: a user's file is never deleted.
* Everything is written into a temporary directory beside ``out`` and
  renamed into place, so ``out`` is never half written; on any error or
  Ctrl-C the temporary directory is removed again. Nothing else in the
  parent directory is touched.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

from ..errors import UsageError, probe_writable
from ..types import Mode
from .loop import TIMESERIES_COLUMNS, RunRecord

__all__ = ["run_out_dir", "out_dir", "MARKER", "OutputError", "check_out_dir", "safe_name", "write_run", "write_timeseries",
           "CSV_COLUMNS"]

MARKER = ".wingguard-run"  # marker file of a run directory: JSON list of the files wingguard wrote
CSV_COLUMNS = TIMESERIES_COLUMNS[: TIMESERIES_COLUMNS.index("mode") + 1] + ("mode_name",) + \
    TIMESERIES_COLUMNS[TIMESERIES_COLUMNS.index("mode") + 1:]
_MODE_NAMES = {int(m): m.name for m in Mode}


class OutputError(UsageError):
    """An output path that would lose or overwrite something that is not ours."""


def safe_name(name: str) -> str:
    """A scenario name made safe as one path component (no separators, no '..', no hidden file)."""
    s = re.sub(r"[^A-Za-z0-9._+-]+", "_", name).strip("._") or "scenario"
    return s[:100]


def _listing(out: Path) -> list[str] | None:
    """Files of an earlier run in ``out`` per its marker, or None if ``out`` is not a run directory."""
    try:
        files = json.loads((out / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(files, list) or not all(isinstance(f, str) and safe_name(f) == f for f in files):
        return None
    return files


def run_out_dir(out: str | None, scn_name: str, seed: int, guard: bool, suffix: str = "") -> Path:
    """``--out`` as given, or ``runs/<scenario>-<seed>[-noguard]<suffix>`` (``runs/`` made if missing); checked.

    Every command that writes a run directory (run, hil, pil, fly) names and
    checks it here, before any work is done.
    """
    return out_dir(out, f"{safe_name(scn_name)}-{seed}{'' if guard else '-noguard'}{suffix}")


def out_dir(out: str | None, stem: str) -> Path:
    """``--out`` as given, or ``runs/<stem>`` (``runs/`` made if missing); checked before any work."""
    if out:
        path = Path(out)
    else:
        path = Path("runs") / stem
        if not path.parent.exists():
            path.parent.mkdir()
    check_out_dir(path)
    return path


def check_out_dir(out: Path, flag: str = "--out") -> Path:
    """Refuse an output directory that is not new, empty or an earlier run's; return it resolved.

    Raises
    ------
    OutputError
        With one line naming the flag, the path and what was expected.
    """
    out = Path(out)
    where = f"{flag} {out}"
    if out.is_symlink():
        raise OutputError(f"{where}: is a symbolic link; expected a new, empty or earlier run directory")
    try:
        res = out.resolve()
        cwd = Path.cwd().resolve()
    except (OSError, RuntimeError) as exc:
        raise OutputError(f"{where}: cannot resolve the path ({exc})") from None
    if res == cwd or res in cwd.parents:
        raise OutputError(f"{where}: is the current directory or one of its parents; "
                          "expected a new, empty or earlier run directory")
    if not res.parent.is_dir():
        raise OutputError(f"{where}: parent directory {res.parent} does not exist")
    if os.path.lexists(res):
        if not res.is_dir() or res.is_symlink():
            raise OutputError(f"{where}: exists and is not a directory; expected a new, empty or earlier run "
                              "directory")
        try:
            content = sorted(p.name for p in res.iterdir())
        except OSError as exc:
            raise OutputError(f"{where}: cannot list it ({exc.strerror})") from None
        if content:
            files = _listing(res)
            if files is None:
                raise OutputError(f"{where}: directory is not empty and not a wingguard run directory "
                                  f"(no {MARKER}); refusing to overwrite it, expected a new or empty directory")
            foreign = [n for n in content if n != MARKER and n not in files]
            if foreign:
                raise OutputError(f"{where}: holds files wingguard did not write ({', '.join(foreign[:5])}); "
                                  "refusing to overwrite it")
    try:
        probe_writable(res.parent, where)
    except UsageError as exc:
        raise OutputError(str(exc)) from None
    return res


def check_out_file(path: str, flag: str, kind: str, json_keys: frozenset = frozenset({"scenario", "runs", "filters"})
                    ) -> Path:
    """An output file: its directory must exist and be writable; an existing file is replaced only if it is
    one we could have written (``kind``: "json" with ``json_keys`` among its keys, "hex" an Intel HEX file, or
    "png" a PNG that matplotlib wrote), so no user file is lost."""
    p = Path(path)
    if p.name in ("", ".", ".."):
        raise UsageError(f"{flag} {path}: expected a file name")
    parent = p.parent.resolve()
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: directory {parent} does not exist")
    probe_writable(parent, f"{flag} {path}")
    if os.path.lexists(p):
        if p.is_dir() or not p.is_file():
            raise UsageError(f"{flag} {path}: exists and is not a regular file")
        ours = False
        try:
            if kind == "json":
                doc = json.loads(p.read_text(encoding="utf-8"))
                ours = isinstance(doc, dict) and json_keys <= doc.keys()
            elif kind == "hex":  # an image (Intel HEX records only, ending in the end-of-file record)
                lines = p.read_text(encoding="ascii").split()
                ours = bool(lines) and lines[-1].upper() == ":00000001FF" and all(
                    ln.startswith(":") and len(ln) >= 11 and all(c in "0123456789abcdefABCDEF" for c in ln[1:])
                    for ln in lines)
            else:
                with p.open("rb") as fh:
                    head = fh.read(4096)
                ours = head.startswith(b"\x89PNG\r\n\x1a\n") and b"Matplotlib" in head  # its tEXt Software chunk
        except (OSError, ValueError):
            ours = False
        if not ours:
            raise UsageError(f"{flag} {path}: exists and is not a {kind.upper()} file wingguard wrote; "
                             "refusing to overwrite it")
    return p


def write_timeseries(path: Path, data: dict) -> None:
    """CSV, one row per cycle, empty cells for missing values; ``mode_name`` spells ``mode`` out."""
    n = len(data["t"])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for i in range(n):
            row = []
            for c in CSV_COLUMNS:
                if c == "mode_name":
                    m = float(data["mode"][i])
                    row.append(_MODE_NAMES.get(int(m), "") if math.isfinite(m) else "")
                    continue
                v = float(data[c][i])
                row.append("" if not math.isfinite(v) else f"{v:.6g}")
            w.writerow(row)


def _replace_dir(tmp: Path, out: Path) -> None:
    """Rename ``tmp`` to ``out``; an earlier run in ``out`` (checked) is removed file by file."""
    if not os.path.lexists(out):
        tmp.rename(out)
        return
    files = _listing(out)
    if files is None:  # empty: rename(2) replaces an empty directory
        os.replace(tmp, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    old.rmdir()
    out.rename(old)
    try:
        tmp.rename(out)
    except BaseException:
        old.rename(out)
        raise
    for name in files + [MARKER]:
        try:
            (old / name).unlink()
        except FileNotFoundError:
            pass
    old.rmdir()


def run_files(out: Path) -> list[str]:
    """The files wingguard wrote into the run directory ``out``, in the order written (its marker's list)."""
    return json.loads((Path(out) / MARKER).read_text())


def write_run(rec: RunRecord, summary: dict, out: Path, plots: bool = True, timing: dict | None = None,
              flag: str = "--out") -> Path:
    """Write the run directory ``out`` atomically (see the module docstring for what ``out`` may be).

    Parameters
    ----------
    rec, summary
        The run and its :func:`~wingguard.sim.summary.summarize` dict (summary.json).
    out : Path
    plots : bool
        Render separation.png, estimates.png and paths.png.
    timing : dict, optional
        The host's timing (:func:`~wingguard.sim.summary.host_timing`), written to host_timing.json.

    Raises
    ------
    OutputError
        If ``out`` may not be written (nothing is written then).
    """
    out = check_out_dir(Path(out), flag)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # mkdtemp's 0700 would outlive the rename
    except OSError as exc:
        raise OutputError(f"{flag} {out}: cannot create a directory beside it ({exc.strerror})") from None
    try:
        files = ["timeseries.csv", "summary.json", "events.log"]
        write_timeseries(tmp / "timeseries.csv", rec.data)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        lines = [f"# {rec.scenario.name} seed {rec.seed} filter {rec.filter_name} "
                 f"guard {'on' if rec.guard_enabled else 'off'}"]
        if rec.chain:  # every wingman's transitions in time order, each naming its agent
            timed = sorted(((e.t, a.agent, j, e) for a in rec.chain for j, e in enumerate(a.events)),
                           key=lambda x: x[:3])
            lines += [f"wingman {agent:2d}  {e.line()}" for _, agent, _, e in timed]
        else:
            lines += [e.line() for e in rec.events]
        (tmp / "events.log").write_text("\n".join(lines) + "\n")
        if timing is not None:
            (tmp / "host_timing.json").write_text(json.dumps(timing, indent=2) + "\n")
            files.append("host_timing.json")
        if plots:
            from ..report.run_plots import plot_run

            files += [p.name for p in plot_run(rec, summary, tmp)]
        (tmp / MARKER).write_text(json.dumps(files) + "\n")
        check_out_dir(out, flag)  # nothing appeared in the meantime
        _replace_dir(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"{flag} {out}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
