"""Re-record tests/golden/pair_summaries.json (the regression golden of tests/test_convoy.py).

Run: python tests/golden/record_pair_summaries.py

Each entry is what the test computes: summarize(run_closed_loop(scenario, seed, guard, duration=60)) without
``backend``, for paper and bench, seeds 0..2, guard on and off. Re-record only for a deliberate change of
results, and say in the commit why they changed.
"""

import json
from pathlib import Path

from wingguard.config import load_scenario
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize

OUT = Path(__file__).parent / "pair_summaries.json"


def main() -> None:
    golden = {}
    for name in ("bench", "paper"):
        for seed in range(3):
            for guard in (False, True):
                s = summarize(run_closed_loop(load_scenario(name), seed, guard_enabled=guard, duration=60.0))
                s.pop("backend")
                golden[f"{name}-{seed}-{guard}"] = s
    OUT.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {OUT} ({len(golden)} runs)")


if __name__ == "__main__":
    main()
