"""CPython bytecode executed per closed-loop cycle, by function and by block (a load-independent cost measure).

Run: python benchmarks/opcode_count.py [--scenario paper] [--seed 5] [--duration 30] [--top 15] [--wingmen N]
     PYTHONPATH=<other checkout>/src python benchmarks/opcode_count.py   # the same count for another commit

Traces one run with ``sys.settrace`` opcode events (slow: ~1 min for 30 s of
``paper``) and counts the opcodes each code object executes. Unlike CPU time
it does not move with a shared machine's load, so two commits compare
exactly; it weighs every opcode alike (a float multiply as much as a call),
so it is a proxy for where the interpreter spends its time, not a timing.
It counts this checkout's Python source (``WINGGUARD_PURE=1``, set below): the
compiled install runs no bytecode in those modules.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

# sys.settrace sees Python bytecode only: count the per-cycle modules from their source, not the compiled build
os.environ["WINGGUARD_PURE"] = "1"

from wingguard.config import load_scenario  # noqa: E402  (after the switch above)
from wingguard.sim.runner import run_closed_loop

BLOCKS = (("firmware/", "firmware side"), ("estimation/", "firmware side"), ("guard/", "firmware side"),
          ("control/", "firmware side"), ("plant/", "plant"), ("radio/", "radio (both ends)"),
          ("sim/", "loop and world"))


def block(filename: str) -> str:
    path = filename.replace("\\", "/")
    if "wingguard/" not in path:
        return "outside wingguard"
    rel = path.split("wingguard/", 1)[1]
    return next((name for prefix, name in BLOCKS if rel.startswith(prefix)), "other wingguard")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s (default 30)")
    ap.add_argument("--top", type=int, default=15, help="functions listed (default 15)")
    ap.add_argument("--wingmen", type=int, help="formation.wingmen (a chain; counts per agent-cycle)")
    args = ap.parse_args(argv)
    if args.duration <= 0.0:
        print(f"--duration {args.duration}: expected a positive number of seconds", file=sys.stderr)
        return 2
    if args.wingmen is not None and not 1 <= args.wingmen <= 16:
        print(f"--wingmen {args.wingmen}: expected 1..16", file=sys.stderr)
        return 2
    scn = load_scenario(args.scenario)
    if args.wingmen is not None:
        scn = scn.with_overrides(**{"formation.wingmen": args.wingmen})
    run_closed_loop(scn, 0, duration=1.0)  # warm: first-call imports and caches are not counted
    counts: collections.Counter = collections.Counter()

    def tracer(frame, event, arg):
        frame.f_trace_opcodes = True
        if event == "opcode":
            counts[frame.f_code] += 1
        return tracer

    sys.settrace(tracer)
    try:
        run_closed_loop(scn, args.seed, duration=args.duration)
    finally:
        sys.settrace(None)
    N = scn.formation.wingmen
    cycles = round(args.duration / scn.period) * N  # agent-cycles: one wingman's cycle each
    total = sum(counts.values())
    print(f"{args.scenario}, {N} wingm{'a' if N == 1 else 'e'}n, seed {args.seed}, {args.duration:g} s: "
          f"{total / cycles:,.0f} opcodes per {'cycle' if N == 1 else 'agent-cycle'}")
    blocks: collections.Counter = collections.Counter()
    for code, n in counts.items():
        blocks[block(code.co_filename)] += n
    for name, n in blocks.most_common():
        print(f"  {n / cycles:8,.0f}  {100 * n / total:5.1f}%  {name}")
    print("functions:")
    for code, n in counts.most_common(args.top):
        where = code.co_filename.replace("\\", "/").split("wingguard/", 1)[-1]
        print(f"  {n / cycles:8,.0f}  {100 * n / total:5.1f}%  {code.co_qualname} ({where})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
