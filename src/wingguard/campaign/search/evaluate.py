"""Evaluate points of a scenario's search space: closed-loop runs in the campaign's Dask batches.

A point is a dict of [search] keys to values; the unit cube ``u`` in
``[0, 1]^d`` maps onto the declared box. Each evaluation is one guarded
run of (scenario at the point, seed), reduced to a row with its minimum
separation, breach flag and the robustness of both specifications.
"""

from __future__ import annotations

import json
import math
import os
import traceback
from contextlib import contextmanager

import numpy as np

from ...config import Scenario, SearchConfig, apply_search_point
from ...errors import UsageError
from ...sim.runner import run_closed_loop
from ...sim.summary import summarize
from ...types import Mode
from .robustness import SCORES, robustness

__all__ = ["SCORES", "Space", "branch_spec", "branched", "descent", "evaluate_batch", "Evaluator", "score_series"]


class Space:
    """The declared box of a ``[search]`` table and its map from the unit cube."""

    def __init__(self, search: SearchConfig | None) -> None:
        """``None``: no [search] table, an empty space (the scenario's own point; only the noise varies)."""
        ranges = search.ranges if search is not None else {}
        self.keys = list(ranges)
        self.lo = np.array([ranges[k][0] for k in self.keys], float)
        self.hi = np.array([ranges[k][1] for k in self.keys], float)
        self.evasion_limit = search.evasion_limit if search is not None else \
            SearchConfig.model_fields["evasion_limit"].default

    @property
    def dim(self) -> int:
        return len(self.keys)

    def point(self, u) -> dict[str, float]:
        """The scenario values at unit-cube coordinates ``u`` (clipped to the box)."""
        u = np.clip(np.asarray(u, float), 0.0, 1.0)
        x = self.lo + u * (self.hi - self.lo)
        return {k: float(v) for k, v in zip(self.keys, x)}


def descent(r: np.ndarray, r_safe: float) -> list[tuple[float, int]]:
    """The running minimum of ``r - r_safe`` where it falls: (value, cycle) at each new minimum, in order."""
    out, low = [], math.inf
    for k, x in enumerate((np.asarray(r, float) - r_safe).tolist()):
        if x < low:
            low = x
            out.append((x, k))
    return out


ERROR_MEMORY = 1.0  # s, how long an estimate's error outlives itself in the braking score (score_series)


def score_series(scn: Scenario, d: dict, kind: str) -> np.ndarray:
    """A run's importance function per cycle, for multilevel splitting: how close the run can still get.

    ``margin``: r_true - r_safe, the separation margin itself.

    ``braking``: the margin the run would keep if the wingman braked at
    a_stop = control.evade_decel * guard.stop_share from where its trigger
    will fire, at its current closing speed u < 0::

        evading:      r - u^2 / (2 a_stop) - r_safe
        otherwise:    min(r, r_warn - w e) - u^2 / (2 a_stop) - r_safe

    with e = r_hat - r (an estimate that reads long fires the trigger e
    late) weighted by w = exp(-t_trig / ERROR_MEMORY), t_trig = (r_hat -
    r_warn) / -u the time until the estimate reaches r_warn: today's error
    matters only if the trigger is near (w = 0 when not closing, so the
    first echoes' scatter before the track settles does not count).
    Both scores are at most the margin, so a breach (margin < 0 at some
    cycle) always scores below 0, which is what splitting needs; they
    differ in how early a run heading for a close approach scores low:
    ``braking`` as soon as the gap closes fast with an estimate reading
    long, ``margin`` only once the gap is small, often after the outcome
    is decided.
    """
    r = np.asarray(d["r_true"], float)
    g = scn.guard
    if kind == "margin":
        return r - g.r_safe
    if kind != "braking":
        raise ValueError(f"unknown score {kind!r}; expected one of {SCORES}")
    a_stop = scn.control.evade_decel * g.stop_share
    closing = np.maximum(0.0, -np.asarray(d["u_true"], float))
    r_hat = np.asarray(d["r_hat"], float)
    e = np.nan_to_num(r_hat - r)  # no estimate yet: no error counted
    with np.errstate(divide="ignore", invalid="ignore"):
        t_trig = np.maximum(0.0, np.nan_to_num(r_hat - g.r_warn)) / closing
        w = np.where(closing > 0.0, np.exp(-t_trig / ERROR_MEMORY), 0.0)
    evading = np.asarray(d["mode"]).astype(int) == int(Mode.EVADE)
    start = np.where(evading, r, np.minimum(r, g.r_warn - w * e))
    return start - closing**2 / (2.0 * a_stop) - g.r_safe


def branch_spec(branches) -> str:
    """Branch points as ``wingguard run --branch`` takes them: 'CYCLE:SEED' joined by spaces."""
    return " ".join(f"{int(c)}:{int(b)}" for _, c, b in branches)


def branched(row: dict, cycle: int, branch_seed: int) -> tuple:
    """The branch points of ``row``'s run replayed to the end of ``cycle``, then fresh noise from ``branch_seed``:
    its own branch points up to there (later ones belong to the future being replaced) and the new one."""
    kept = tuple(tuple(b) for b in row.get("branches", ()) if b[1] <= cycle)
    return kept + ((1, int(cycle), int(branch_seed)),)


def _evaluate_one(scn: Scenario, point: dict, seed: int, limit: float, branches: tuple = (),
                  score: str = "margin") -> dict:
    s = apply_search_point(scn, point)
    rec = run_closed_loop(s, seed, branches=branches)
    summ = summarize(rec)
    d = rec.data
    rho_sep, rho_ev = robustness(d["t"], d["r_true"], d["mode"], s.guard.r_safe, limit, s.period)
    longest = max((e["end"] - e["start"] for e in summ["evasions"]), default=0.0)
    row = {"seed": seed, "point": point, "ok": True, "error": None,
           "min_separation": float(summ["min_separation"]), "breached": summ["breaches"] > 0,
           "first_breach": summ["first_breach"], "rho": rho_sep, "rho_evasion": rho_ev,
           "n_evasions": len(summ["evasions"]), "longest_evasion": round(float(longest), 3)}
    if branches:
        row["branches"] = [list(b) for b in branches]
    if score == "margin":  # the score is the separation robustness itself
        row["score"], row["descent"] = rho_sep, descent(d["r_true"], s.guard.r_safe)
    else:
        x = score_series(s, d, score)
        row["score"], row["descent"] = float(x.min()), descent(x, 0.0)
    return row


def evaluate_batch(scn: Scenario, jobs: list[tuple], limit: float, score: str = "margin") -> list[dict]:
    """Run (index, point, seed[, branches]) jobs, guard on; a run that raises becomes a row with its error
    (rho = nan). ``branches``: the noise restarts of multilevel splitting, ((agent, cycle, seed), ...);
    ``score``: the row's ``score`` and ``descent`` (:func:`score_series`)."""
    rows = []
    for idx, point, seed, *more in jobs:
        try:
            row = _evaluate_one(scn, point, seed, limit, tuple(more[0]) if more else (), score)
        except Exception as exc:  # recorded, and the search goes on
            tb = traceback.extract_tb(exc.__traceback__)
            where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
            row = {"seed": seed, "point": point, "ok": False, "error": f"{type(exc).__name__}: {exc}{where}",
                   "min_separation": math.nan, "breached": False, "first_breach": None, "rho": math.nan,
                   "rho_evasion": math.nan, "n_evasions": 0, "longest_evasion": math.nan, "score": math.nan,
                   "descent": []}
        row["index"] = idx
        rows.append(row)
    return rows


class Evaluator:
    """Submits evaluations to a Dask cluster (the campaign's) in batches and returns rows in job order.

    Use as a context manager; ``evaluate`` may be called many times (one
    optimizer generation or sampling level each).
    """

    def __init__(self, scn: Scenario, workers: int | None = None, scheduler: str | None = None,
                 progress=None, score: str = "margin", need_space: bool = True) -> None:
        if need_space and scn.search is None:
            raise UsageError(f"{scn.name}: the scenario has no [search] table (see docs/campaign.md)")
        self.scn = scn
        self.space = Space(scn.search)
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.progress = progress  # callable(n_done) or None
        self.score = score  # what each row's "score" and "descent" follow (score_series)
        self._cm = None

    def __enter__(self) -> "Evaluator":
        from ..runner import dask_client

        self._cm = dask_client(self.workers, self.scheduler)
        self.client = self._cm.__enter__()
        self._scn = self.client.scatter(self.scn, broadcast=True)
        return self

    def __exit__(self, *exc) -> None:
        self._cm.__exit__(*exc)

    def evaluate(self, jobs: list[tuple[int, dict, int]]) -> list[dict]:
        """Rows for (index, point, seed) jobs, in the order given."""
        from dask.distributed import as_completed

        if not jobs:
            return []
        n_batches = max(self.workers, math.ceil(len(jobs) / 20))
        size = math.ceil(len(jobs) / n_batches)
        batches = [jobs[i : i + size] for i in range(0, len(jobs), size)]
        futures = [self.client.submit(evaluate_batch, self._scn, b, self.space.evasion_limit, self.score, pure=False)
                   for b in batches]
        got = {}
        for fut in as_completed(futures):
            rows = fut.result()
            for r in rows:
                got[r["index"]] = r
            if self.progress is not None:
                self.progress(len(rows))
        return [got[job[0]] for job in jobs]


def point_json(point: dict) -> str:
    return json.dumps(point, sort_keys=True)
