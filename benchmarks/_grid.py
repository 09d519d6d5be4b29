"""The grid search shared by calibration_study.py and range_nees.py: every setting of a grid of scenario keys on
the training seeds of ``paper``, scored against a reference, ranked by NEES pass among the settings within 5% of
the reference's RMSE on every state with 2-sigma coverage of r >= 93%."""

from __future__ import annotations

import itertools
import json
from pathlib import Path


def grid_search(evaluate, fmt, row: str, seeds: list[int], grid: dict, base: dict, workers: int,
                reference: str, json_path: str | None = None) -> list:
    """Run ``evaluate("paper", base | setting, seeds, (row,), workers)`` for every setting of ``grid``
    (key -> values), print each with ``fmt`` and the ranking; return [(overrides, result, worst RMSE ratio)]."""
    ref = evaluate("paper", {}, seeds, (row,), workers)[row]
    print(f"{reference}:")
    print(fmt(row, ref), flush=True)
    keys = list(grid)
    out = []
    for vals in itertools.product(*(grid[k] for k in keys)):
        ov = base | dict(zip(keys, vals))
        d = evaluate("paper", ov, seeds, (row,), workers)[row]
        worst = max(d[f"rmse_{k}"] / ref[f"rmse_{k}"] for k in "rua")
        out.append((ov, d, worst))
        print(" ".join(f"{k.split('.')[-1]}={v:g}" for k, v in zip(keys, vals)), f"worst RMSE ratio {worst:.3f}")
        print(fmt(row, d), flush=True)
    ok = [o for o in out if o[2] <= 1.05 and o[1]["cov2_r"] >= 0.93]
    print(f"\n{len(ok)} of {len(out)} settings within 5% RMSE and >= 93% coverage; best by NEES pass:")
    for ov, d, worst in sorted(ok, key=lambda o: -o[1]["anees_pass"])[:5]:
        print(" ", {k: ov[k] for k in keys}, f"worst RMSE ratio {worst:.3f}")
        print(fmt(row, d))
    print("best by NEES pass at any RMSE:")
    for ov, d, worst in sorted(out, key=lambda o: -o[1]["anees_pass"])[:3]:
        print(" ", {k: ov[k] for k in keys}, f"worst RMSE ratio {worst:.3f}")
        print(fmt(row, d))
    if json_path:
        Path(json_path).write_text(json.dumps([{"overrides": ov, "result": d, "worst_rmse_ratio": w}
                                               for ov, d, w in out], indent=1))
        print(f"wrote {json_path}")
    return out
