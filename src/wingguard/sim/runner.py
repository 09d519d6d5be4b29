"""In-process closed loop: the plant and the Python wingman firmware, cycle by cycle.

Time within one cycle follows the hardware: the firmware triggers the
ranger at t_k and blocks until the echo (the plant advances by the echo
time with the previous motor duties), then reads the UART, computes and
sets new duties, which hold for the rest of the period. The loop itself
is :func:`wingguard.sim.loop.run_loop`, shared with the HIL and PIL
backends; this module is its in-process entry point.
"""

from __future__ import annotations

from ..config import Scenario
from .loop import TIMESERIES_COLUMNS, InProcessBackend, RunRecord, run_loop, truth_columns

__all__ = ["RunRecord", "run_closed_loop", "truth_columns", "TIMESERIES_COLUMNS"]


def run_closed_loop(scn: Scenario, seed: int, filter_name: str | None = None, guard_enabled: bool = True,
                    duration: float | None = None, progress=None, branches: tuple = ()) -> RunRecord:
    """Run one closed-loop scenario in process.

    Parameters
    ----------
    scn : Scenario
    seed : int
        Run seed (plant noise, sensor, radio).
    filter_name : str, optional
        Estimator in the loop; default the scenario's.
    guard_enabled : bool
        False runs the unmitigated twin.
    duration : float, optional
        Override the scenario duration (short mode), s.
    progress : callable, optional
        Called with the cycle index every 100 cycles.
    branches : sequence of (agent, cycle, seed)
        Noise restarts of multilevel splitting (:func:`~wingguard.sim.loop.run_loop`).

    Raises
    ------
    KeyboardInterrupt
        When the user interrupts: an in-process run has no partial result.
    """
    backends = [InProcessBackend() for _ in range(scn.formation.wingmen)]
    rec = run_loop(scn, seed, backends, filter_name=filter_name, guard_enabled=guard_enabled,
                   duration=duration, progress=progress, branches=branches)
    if rec.outcome == "interrupted":
        raise KeyboardInterrupt
    return rec
