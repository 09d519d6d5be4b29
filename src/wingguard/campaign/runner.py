"""Plan, distribute and resume a campaign on Dask distributed."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

from ..config import Scenario
from ..errors import UsageError, probe_writable
from .spec import Point, build_points
from .stats import chain_stats, point_stats
from .store import ResultStore
from .worker import run_batch

__all__ = ["plan", "run_campaign", "campaign_summary", "check_campaign_out", "check_search_out"]


def plan(points: list[tuple[Point, Scenario]], filters: list[str], runs: int, done: set,
         batch_size: int) -> list[tuple[int, list]]:
    """Batches (point index, [(filter, seed, guard), ...]) of the runs not yet done; twins stay together."""
    batches = []
    for i, (pt, _) in enumerate(points):
        todo = [(f, s, g) for f in filters for s in range(runs) for g in (True, False)
                if (pt.id, f, s, g) not in done]
        for j in range(0, len(todo), batch_size):
            batches.append((i, todo[j : j + batch_size]))
    return batches


def _quiet_dask() -> None:
    """After a Ctrl-C, tearing the cluster down makes Dask log errors about the tasks it drops: not ours to show."""
    for name in ("distributed", "distributed.scheduler", "distributed.worker", "distributed.nanny",
                 "distributed.core", "distributed.client", "distributed.comm", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


@contextmanager
def dask_client(workers: int, scheduler: str | None):
    """A client on an existing scheduler, or on a local cluster of single-threaded worker processes."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.CRITICAL)  # a Ctrl-C makes workers log teardown errors
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def check_scheduler(scheduler: str | None) -> None:
    """Connect to ``--scheduler`` once and let go, before any output directory is made (a scheduler that
    cannot be reached left an empty campaign behind)."""
    if scheduler:
        with dask_client(1, scheduler):
            pass


def check_campaign_out(out: Path) -> Path:
    """``--out`` of a campaign: new (its parent exists), empty, or an earlier campaign (campaign.json) to resume."""
    out = Path(out)
    if not out.resolve().parent.is_dir():
        raise UsageError(f"--out {out}: parent directory {out.resolve().parent} does not exist")
    if os.path.lexists(out):
        if not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a directory; expected a new, empty or campaign "
                             "directory")
        if any(out.iterdir()) and not (out / "campaign.json").is_file():
            raise UsageError(f"--out {out}: directory is not empty and holds no campaign (no campaign.json); "
                             "refusing to write into it")
    else:
        probe_writable(out.resolve().parent, f"--out {out}")
    return out


def check_search_out(out: Path, owned: tuple[str, ...]) -> Path:
    """``--out`` of falsify / importance / splitting: new (its parent exists), empty, or an earlier output of
    the same command (``owned[0]``, its JSON, there and nothing but ``owned``), which is replaced."""
    out = Path(out)
    if not out.resolve().parent.is_dir():
        raise UsageError(f"--out {out}: parent directory {out.resolve().parent} does not exist")
    if os.path.lexists(out):
        if not out.is_dir() or out.is_symlink():
            raise UsageError(f"--out {out}: exists and is not a directory; expected a new or empty directory")
        names = [p.name for p in out.iterdir()]
        foreign = sorted(n for n in names if n not in owned and not n.endswith(".tmp"))
        if names and not foreign and owned[0] not in names:  # our file names, but not our output: a user's
            raise UsageError(f"--out {out}: holds {', '.join(sorted(names)[:5])} but no {owned[0]}, so not an "
                             "earlier output of this command; refusing to overwrite it")
        if foreign:
            raise UsageError(f"--out {out}: holds files this command did not write ({', '.join(foreign[:5])}); "
                             f"refusing to write into it (expected a new or empty directory, or one with only "
                             f"{', '.join(owned)})")
    else:
        probe_writable(out.resolve().parent, f"--out {out}")
    return out


def _spec(scn: Scenario, filters, sweeps) -> dict:
    return {"scenario": scn.model_dump(mode="json"), "filters": list(filters),
            "sweeps": [[k, list(v)] for k, v in sweeps]}


def run_campaign(scn: Scenario, runs: int, filters: list[str], sweeps: list, out: Path, *,
                 workers: int | None = None, scheduler: str | None = None, batch_size: int | None = None,
                 progress: bool = True, stop_after: int | None = None) -> dict:
    """Run (or resume) a campaign; returns its summary (also written to out/summary.json).

    ``stop_after`` stops after that many batches, as an interruption would
    (used by the tests).
    """
    out = Path(out)
    points = build_points(scn, sweeps)  # a refused sweep leaves nothing behind
    spec = _spec(scn, filters, sweeps)
    spec_path = check_campaign_out(out) / "campaign.json"
    out.mkdir(exist_ok=True)
    if spec_path.exists():
        try:
            old = json.loads(spec_path.read_text())
        except (OSError, ValueError) as exc:
            raise UsageError(f"--out {out}: unreadable campaign.json ({exc})") from None
        if old != spec:
            raise UsageError(f"{out}: holds a campaign with another scenario, sweep or filter list; "
                             "use another --out (or delete it)")
    else:
        spec_path.write_text(json.dumps(spec, indent=1))
    store = ResultStore(out)
    done = store.done()
    workers = workers or os.cpu_count() or 1
    total = len(points) * len(filters) * runs * 2
    todo_n = total - sum(1 for k in done if k[2] < runs and k[1] in filters)
    if batch_size is None:
        batch_size = max(4, min(60, todo_n // (workers * 8) or 4))
    batches = plan(points, filters, runs, done, batch_size)
    t0 = time.perf_counter()
    exec_s = 0.0  # from the first submission to the last result: throughput without cluster start-up
    if batches:
        from dask.distributed import as_completed

        from ..progress import Progress

        bar = Progress(total, f"campaign {scn.name}", initial=total - todo_n, enabled=progress)
        lock = threading.Lock()
        ticks: dict[int, int] = {}  # batch -> runs reported done by its worker, not yet collected
        collected: set[int] = set()
        state = {"rows": total - todo_n}

        def shown() -> int:
            return state["rows"] + sum(ticks.values())

        def on_tick(event) -> None:  # on the client's event loop thread
            _, key = event
            with lock:
                if key not in collected:
                    ticks[key] = ticks.get(key, 0) + 1
                    bar.update_to(shown())

        topic = f"wingguard-progress-{uuid.uuid4().hex[:8]}"
        with dask_client(workers, scheduler) as client:
            if progress:
                client.subscribe_topic(topic, on_tick)
            scns = [client.scatter(s, broadcast=True) for _, s in points]
            t_exec = time.perf_counter()
            futures = [client.submit(run_batch, scns[i], points[i][0].id, points[i][0].as_json(), jobs,
                                     topic if progress else None, b, pure=False)
                       for b, (i, jobs) in enumerate(batches)]
            key_of = {f.key: b for b, f in enumerate(futures)}
            finished = 0
            try:
                for fut in as_completed(futures):
                    rows = fut.result()
                    store.append(rows)
                    with lock:
                        b = key_of[fut.key]
                        collected.add(b)
                        ticks.pop(b, None)
                        state["rows"] += len(rows)
                        bar.update_to(shown())
                    finished += 1
                    if stop_after is not None and finished >= stop_after:
                        raise KeyboardInterrupt
            except KeyboardInterrupt:
                for f in futures:
                    f.cancel()
                bar.close()
                _quiet_dask()
                raise
            finally:
                if progress:
                    with contextlib.suppress(Exception):
                        client.unsubscribe_topic(topic)
            exec_s = time.perf_counter() - t_exec
        bar.close()
    summary = campaign_summary(scn, points, filters, runs, sweeps, store.load())
    summary["elapsed_s"] = round(time.perf_counter() - t0, 2)
    summary["exec_s"] = round(exec_s, 2)
    summary["runs_executed"] = todo_n if batches else 0
    summary["workers"] = workers if not scheduler else scheduler
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def campaign_summary(scn: Scenario, points, filters, runs: int, sweeps, rows: list[dict]) -> dict:
    """Statistics per point and filter, over seeds < runs."""
    by = {}
    for r in rows:
        if r["seed"] < runs and r["filter"] in filters:
            by.setdefault((r["point_id"], r["filter"]), []).append(r)
    pts = []
    for pt, s in points:
        entry = {"id": pt.id, "overrides": dict(pt.overrides), "label": pt.label, "filters": {}}
        for f in filters:
            entry["filters"][f] = point_stats(by.get((pt.id, f), []), s.control.evade_decel, s.period,
                                              s.guard.r_warn)
            chain = chain_stats(by.get((pt.id, f), []))
            if chain is not None:
                entry["filters"][f]["chain"] = chain
        pts.append(entry)
    errors = [r for r in rows if not r["ok"] and r["seed"] < runs]
    return {"scenario": scn.name, "runs": runs, "filters": list(filters),
            "sweeps": {k: list(v) for k, v in sweeps}, "total_runs": len(points) * len(filters) * runs * 2,
            "errors": [{"point_id": r["point_id"], "filter": r["filter"], "seed": r["seed"], "guard": r["guard"],
                        "error": r["error"]} for r in errors[:50]],
            "n_errors": len(errors), "points": pts}
