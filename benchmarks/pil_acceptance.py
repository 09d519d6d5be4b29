"""Issue 9's PIL acceptance: ``wingguard pil`` against ``wingguard run`` on the same seeds.

Usage::

    python benchmarks/pil_acceptance.py --seeds 0-9 --duration 60 --out campaigns/pil-acceptance [--jobs 1]

For each seed: the in-process run (``wingguard run``'s loop, float64 Python firmware) and the PIL
run (the C image on s51, float32) of the same scenario and seed. Reported per seed: breaches of
both, whether the guard's transitions (events.log: cycle, old mode, new mode) are identical, and
where they are not, the first difference, its cycle offset and both runs' r_hat and u_hat there,
plus the largest |r_hat(pil) - r_hat(run)| over the cycles both estimate. PIL runs go through
the CLI (one s51 each, ``nice -n 10``); finished PIL run directories are reused.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from wingguard.config import load_scenario
from wingguard.sim.output import write_run
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize

_EV = re.compile(r"t=\s*([\d.]+) s .*?(FORMATION|EVADE|FAILSAFE|RECOVER) -> (FORMATION|EVADE|FAILSAFE|RECOVER)")


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def events(run_dir: Path, T: float) -> list[tuple[int, str, str]]:
    out = []
    for line in (run_dir / "events.log").read_text().splitlines():
        m = _EV.search(line)
        if m:
            out.append((int(round(float(m.group(1)) / T)), m.group(2), m.group(3)))
    return out


def column(run_dir: Path, name: str) -> list[float]:
    with open(run_dir / "timeseries.csv") as f:
        return [float(row[name]) if row[name] not in ("", "nan") else math.nan for row in csv.DictReader(f)]


def pil_run(scenario: str, seed: int, duration: float, out: Path) -> Path:
    d = out / f"pil-{seed}"
    if (d / "summary.json").exists():
        return d
    log = out / f"pil-{seed}.log"
    with open(log, "w") as f:
        cli = "import sys; from wingguard.cli import main; sys.exit(main(sys.argv[1:]))"
        subprocess.run(["nice", "-n", "10", sys.executable, "-c", cli, "pil", scenario, "--seed", str(seed),
                        "--duration", str(duration), "--out", str(d), "--no-plots"], stdout=f, stderr=subprocess.STDOUT,
                       check=False)
    return d


def compare(scenario: str, seed: int, duration: float, out: Path) -> dict:
    scn = load_scenario(scenario)
    T = scn.period
    ref = out / f"run-{seed}"
    if not (ref / "summary.json").exists():
        rec = run_closed_loop(scn, seed, duration=duration)
        write_run(rec, summarize(rec), ref, plots=False)
    pil = pil_run(scenario, seed, duration, out)
    if not (pil / "summary.json").exists():
        return {"seed": seed, "error": f"no PIL run directory (see {out}/pil-{seed}.log)"}
    s_ref = json.loads((ref / "summary.json").read_text())
    s_pil = json.loads((pil / "summary.json").read_text())
    e_ref, e_pil = events(ref, T), events(pil, T)
    r_ref, r_pil = column(ref, "r_hat"), column(pil, "r_hat")
    u_ref, u_pil = column(ref, "u_hat"), column(pil, "u_hat")
    both = [abs(a - b) for a, b in zip(r_ref, r_pil) if a == a and b == b]
    res = {"seed": seed, "breaches_run": s_ref["breaches"], "breaches_pil": s_pil["breaches"],
           "complete_pil": s_pil["complete"], "events_run": len(e_ref), "events_pil": len(e_pil),
           "identical": e_ref == e_pil, "max_abs_dr_hat": round(max(both), 6) if both else None,
           "deadline_overruns_pil": s_pil.get("pil", {}).get("status", {}).get("deadline_overruns"), "pil_harness": s_pil.get("pil", {}).get("harness")}
    if e_ref != e_pil:
        i = next((i for i, (a, b) in enumerate(zip(e_ref, e_pil)) if a != b), min(len(e_ref), len(e_pil)))
        a = e_ref[i] if i < len(e_ref) else None
        b = e_pil[i] if i < len(e_pil) else None
        k = (a or b)[0]
        res["first_difference"] = {
            "index": i, "run": a, "pil": b, "cycle_offset": (b[0] - a[0]) if a and b else None,
            "r_hat_run": r_ref[k] if k < len(r_ref) else None, "r_hat_pil": r_pil[k] if k < len(r_pil) else None,
            "u_hat_run": u_ref[k] if k < len(u_ref) else None, "u_hat_pil": u_pil[k] if k < len(u_pil) else None}
        res["plot"] = str(plot_difference(ref, pil, k, T, out / f"difference-{seed}.png"))
    return res


def plot_difference(ref: Path, pil: Path, k: int, T: float, png: Path) -> Path:
    """True range, estimate and the leader's radio aid c of both runs around cycle k, and the guard's mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = max(0, k - 40), k + 40
    t = [i * T for i in range(lo, hi)]
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for d, name, style in ((ref, "run (Python, float64)", "-"), (pil, "pil (C on s51, float32)", "--")):
        cols = {c: column(d, c)[lo:hi] for c in ("r_true", "r_hat", "c", "mode")}
        n = min(len(t), len(cols["r_true"]))
        ax[0].plot(t[:n], cols["r_true"][:n], style, label=f"true r, {name}")
        ax[0].plot(t[:n], cols["r_hat"][:n], style, alpha=0.7, label=f"r_hat, {name}")
        ax[1].plot(t[:n], cols["c"][:n], style, label=name)
        ax[2].step(t[:n], cols["mode"][:n], style, where="post", label=name)
    ax[0].axhline(12.0, color="k", lw=0.8, ls=":")
    ax[0].set_ylabel("range, m (r_warn dotted)")
    ax[0].legend(fontsize=7)
    ax[1].set_ylabel("radio aid c, m/s^2")
    ax[1].legend(fontsize=7)
    ax[2].set_ylabel("mode (0 F, 1 E, 2 FS)")
    ax[2].set_xlabel("t, s")
    ax[2].legend(fontsize=7)
    fig.suptitle(f"{png.stem}: first differing transition at cycle {k}")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--out", default="campaigns/pil-acceptance")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = _seeds(args.seeds)
    with ThreadPoolExecutor(args.jobs) as ex:
        results = list(ex.map(lambda s: compare(args.scenario, s, args.duration, out), seeds))
    (out / "acceptance.json").write_text(json.dumps(results, indent=2) + "\n")
    ok = 0
    print(f"{'seed':>4} {'breaches run/pil':>16} {'events run/pil':>14} {'identical':>9} {'max |dr_hat| m':>14} {'overruns':>8}  first difference")
    for r in results:
        if "error" in r:
            print(f"{r['seed']:>4} {r['error']}")
            continue
        ok += r["identical"]
        fd = r.get("first_difference")
        note = "" if not fd else (f"#{fd['index']}: run {fd['run']} pil {fd['pil']}; r_hat {fd['r_hat_run']:.5f} / "
                                  f"{fd['r_hat_pil']:.5f}, u_hat {fd['u_hat_run']:.5f} / {fd['u_hat_pil']:.5f}")
        print(f"{r['seed']:>4} {r['breaches_run']:>7} / {r['breaches_pil']:<6} {r['events_run']:>6} / {r['events_pil']:<5} "
              f"{str(r['identical']):>9} {r['max_abs_dr_hat']!s:>14} {r['deadline_overruns_pil']!s:>8}  {note}")
    print(f"identical transitions on {ok} of {len(results)} seeds; wrote {out}/acceptance.json")


if __name__ == "__main__":
    main()
