"""wingguard: leader/wingman anti-collision with an Adaptive Kalman Filter, and its HIL platform.

The Python API (the same code paths as the ``wingguard`` command)::

    from wingguard import load_scenario, run, summarize, timeseries

    scn = load_scenario("paper").with_overrides(**{"sensor.noise_var": 2.0})
    rec = run(scn, seed=3, duration=30.0)    # one closed-loop run (a RunRecord)
    summary = summarize(rec)                 # the dict written as summary.json
    df = timeseries(rec)                     # pandas DataFrame, one row per cycle (pip install 'wingguard[pandas]')

Bad input raises :class:`ScenarioError` (a scenario) or :class:`UsageError`
(an argument), both ``ValueError`` subclasses with a one-line message.
"""

from __future__ import annotations

__version__ = "0.1.0"

import os as _os

if _os.environ.get("WINGGUARD_PURE"):  # the per-cycle modules from their .py source, not the compiled extensions
    from ._compiled import use_pure_source as _use_pure_source

    _use_pure_source()

__all__ = ["load_scenario", "run", "summarize", "host_timing", "timeseries", "write_run", "Scenario",
           "ScenarioError", "UsageError", "__version__"]


def load_scenario(name_or_path):
    """A shipped scenario by name (``"paper"``, ``"bench"``) or a TOML file, validated."""
    from .config import load_scenario as _load

    return _load(name_or_path)


def run(scenario, seed: int = 0, *, filter: str | None = None, guard: bool = True, duration: float | None = None):
    """One closed-loop run (plant, firmware, guard) in process, as ``wingguard run``.

    Parameters
    ----------
    scenario : Scenario or str or path
        A scenario, or what :func:`load_scenario` accepts.
    seed : int
        Run seed, >= 0: the run is a pure function of (scenario, seed).
    filter : str, optional
        Estimator in the loop (default: the scenario's).
    guard : bool
        False runs the unmitigated twin.
    duration : float, optional
        Override the scenario's duration, s (validated like the scenario's own).

    Returns
    -------
    wingguard.sim.runner.RunRecord
        ``.data`` (the time series as numpy arrays), ``.events``, ``.stats``.
    """
    from .config import Scenario, ScenarioError
    from .errors import UsageError
    from .estimation.registry import UnknownEstimator
    from .firmware.wingman import InLoopFilterError
    from .sim.runner import run_closed_loop

    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise UsageError(f"seed: expected an integer in 0..2**63-1, got {seed!r}")
    if duration is not None:
        try:
            scn.with_overrides(duration=duration)
        except ScenarioError as exc:
            raise UsageError(f"duration {duration!r}: {str(exc).split(': ', 1)[1]}") from None
    try:
        return run_closed_loop(scn, seed, filter_name=filter, guard_enabled=bool(guard), duration=duration)
    except (UnknownEstimator, InLoopFilterError) as exc:
        raise UsageError(f"filter {filter!r}: {exc}") from None


def summarize(rec) -> dict:
    """The run's summary (summary.json): separation, breaches, evasions, RMSE, link health."""
    from .sim.summary import summarize as _summarize

    return _summarize(rec)


def host_timing(rec) -> dict:
    """What this host's wall clock decided in the run (host_timing.json): deadline overruns, compute time."""
    from .sim.summary import host_timing as _host_timing

    return _host_timing(rec)


def timeseries(rec):
    """The run's time series as a pandas DataFrame indexed by ``t`` (s), ``mode`` as FORMATION/EVADE/FAILSAFE/RECOVER.

    Needs pandas: ``pip install 'wingguard[pandas]'``.
    """
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("wingguard.timeseries needs pandas: pip install 'wingguard[pandas]'") from None
    from .types import Mode

    df = pd.DataFrame({k: v for k, v in rec.data.items()})
    names = [m.name for m in Mode]
    codes = df["mode"].to_numpy()
    df["mode"] = pd.Categorical.from_codes([int(c) if c == c else -1 for c in codes], categories=names)
    return df.set_index("t")


def write_run(rec, out, plots: bool = True):
    """Write ``rec`` as a run directory (the same files and the same safety rules as ``wingguard run --out``)."""
    from pathlib import Path

    from .sim.output import write_run as _write
    from .sim.summary import host_timing as _host_timing
    from .sim.summary import summarize as _summarize

    return _write(rec, _summarize(rec), Path(out), plots=plots, timing=_host_timing(rec), flag="out")


def __getattr__(name: str):
    if name == "Scenario":
        from .config import Scenario

        return Scenario
    if name == "ScenarioError":
        from .config import ScenarioError

        return ScenarioError
    if name == "UsageError":
        from .errors import UsageError

        return UsageError
    raise AttributeError(f"module 'wingguard' has no attribute {name!r}")
