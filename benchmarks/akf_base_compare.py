"""Where the paper's adaptive layer should sit: the CA base (`akf`) or the Singer base (`akf-singer`), against every fixed range-only row.

Run: python benchmarks/akf_base_compare.py [--runs 20] [--seed 0] [--workers 2]

Scores kf-paper, kf-tuned, singer, imm, sage-husa (the fixed or
non-layer range-only rows), akf and akf-singer on `paper` and the three
validation scenarios (benchmarks/scenarios/val_*.toml) with the filter
benchmark (report/filters.py; kf-tuned tuned on its own training seeds),
and says per scenario and state whether each adaptive row beats every
fixed row (lower mean RMSE) and by how much against the best of them.
"""

from __future__ import annotations

import argparse

from wingguard.config import load_scenario
from wingguard.report.filters import run_filter_benchmark

FIXED = ("kf-paper", "kf-tuned", "singer", "imm", "sage-husa")
ADAPTIVE = ("akf", "akf-singer")
SCENARIOS = ("paper", "benchmarks/scenarios/val_timing.toml", "benchmarks/scenarios/val_noisy.toml",
             "benchmarks/scenarios/val_quiet.toml")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"RMSE r (m) / u (m/s) / a (m/s²), {args.runs} runs from seed {args.seed}")
    for path in SCENARIOS:
        scn = load_scenario(path)
        s = run_filter_benchmark(scn, args.runs, args.seed, FIXED + ADAPTIVE, workers=args.workers)[0].summary()
        print(f"\n{scn.name}")
        for n in FIXED + ADAPTIVE:
            print(f"  {n:11s} " + " / ".join(f"{s[n][f'rmse_{k}']:.3f}" for k in "rua"))
        for n in ADAPTIVE:
            verdict = []
            for k in "rua":
                best = min(FIXED, key=lambda f: s[f][f"rmse_{k}"])
                d = s[n][f"rmse_{k}"] / s[best][f"rmse_{k}"] - 1.0
                verdict.append(f"{k}: {'beats' if d < 0 else 'LOSES to'} best fixed ({best}) by {abs(100 * d):.1f}%")
            print(f"  {n}: " + "; ".join(verdict))


if __name__ == "__main__":
    main()
