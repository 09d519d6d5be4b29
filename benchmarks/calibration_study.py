"""Calibration study (issue 12 item 4): are the in-loop filters' variances right, and what makes them so?

Run (from the repository root, venv active):

    python benchmarks/calibration_study.py [--train 1000-1019] [--score 0-99] [--workers 2]
                                           [--variants base,lagged,...] [--json out.json]

For every variant (a set of scenario overrides; the filter rows ``akf`` and
``akf-radio`` as the loop flies them) and every scenario (``paper`` and
benchmarks/scenarios/val_*.toml), on the open-loop streams of
:func:`~wingguard.sim.streams.generate_stream`:

- RMSE of r, u, a (mean over runs of each run's RMSE after a 2 s warm-up,
  as ``wingguard filters``);
- **ANEES pass**: share of steps whose mean NEES over the runs lies in the
  95% chi-square band [chi2(0.025, 3m)/m, chi2(0.975, 3m)/m] (m runs):
  Bar-Shalom's Monte Carlo test, what ``wingguard filters`` prints as
  "NEES pass". With m = 100 the band is [2.54, 3.50]: the variances must be
  right to about 15% at every step;
- **per-run pass**: share of (run, step) pairs whose own NEES lies in the
  single-run 95% band [chi2(0.025, 3), chi2(0.975, 3)] = [0.216, 9.35]
  (95% for a consistent filter, but a filter whose variances are all 2x too
  large still scores 93%);
- 2 sigma coverage of r-hat; NIS pass of accepted echoes;
- per-state e^2 / sigma^2 (mean over steps and runs) in steady flight and
  in maneuvers (leader maneuver + 3 s).

Choose on the training seeds (default 1000-1019), score on the held-out
seeds (default 0-99, those of ``wingguard filters``). Streams depend on the
scenario (``filter.leader_accel`` changes c and zu), so each variant's
scenario generates its own.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from wingguard.config import load_scenario
from wingguard.estimation.registry import make_estimator
from wingguard.report.filters import coverage2, maneuver_mask, nees, pass_rate, run_estimator, score
from wingguard.firmware.aids import LeaderLag
from wingguard.sim.streams import generate_stream

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _grid import ensemble_scores, grid_search, map_jobs, run_study  # noqa: E402
from _machine import cpu_model  # noqa: E402

from _scenarios import SCENARIOS  # noqa: E402 (benchmarks/ is on the path when a benchmark runs)
ROWS = ("akf", "akf-radio", "akf-radio-tobit")
# variant name -> scenario overrides
VARIANTS: dict[str, dict] = {
    "base": {},
    "lagged": {"filter.leader_accel": "lagged"},
    "bearing": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013},
    "bearing-lagged": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "lagged"},
    "sv0.0032": {"filter.speed_var": 0.0032},
    "turn": {"filter.leader_accel": "lagged-turn"},
    "bearing-turn": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "lagged-turn"},
    "bearing-zoh": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "zoh-turn"},
    "bearing-zoh-split": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "zoh-turn",
                          "filter.input_split": True},
    "split-walk3e-5": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "zoh-turn",
                       "filter.input_split": True, "filter.range_walk": 3e-5},
    "split-walk1e-4": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "zoh-turn",
                       "filter.input_split": True, "filter.range_walk": 1e-4},
    "walk-a": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0008, "filter.leader_accel": "zoh-turn",
               "filter.input_split": True, "filter.range_walk": 3e-5, "filter.radio_s_min": 0.01},
    "walk-b": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0008, "filter.leader_accel": "zoh-turn",
               "filter.input_split": True, "filter.range_walk": 3e-5, "filter.radio_s_min": 0.01, "filter.radio_q_max": 10.0},
    "walk-c": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0005, "filter.leader_accel": "zoh-turn",
               "filter.input_split": True, "filter.range_walk": 5e-5, "filter.radio_s_min": 0.01, "filter.radio_q_max": 10.0},
    "tobit": {"filter.censor": True},
    "split-tobit": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0013, "filter.leader_accel": "zoh-turn",
                    "filter.input_split": True, "filter.censor": True},
    "split-tobit-sv001": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.001, "filter.leader_accel": "zoh-turn",
                          "filter.input_split": True, "filter.censor": True},
    # docs/akf.md section 10.5: split-tobit-sv001 + the own period-mean input + the input-jump noise, Q re-chosen
    "own-jump": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.001, "filter.leader_accel": "zoh-turn",
                 "filter.input_split": True, "filter.censor": True, "filter.own_accel": "period-mean",
                 "filter.input_jump": 2.0, "filter.radio_s_min": 0.02, "filter.radio_q_max": 2.0},
    "own": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.001, "filter.leader_accel": "zoh-turn",
            "filter.input_split": True, "filter.censor": True, "filter.own_accel": "period-mean"},
    "walk-b-tobit": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.0008, "filter.leader_accel": "zoh-turn",
                     "filter.input_split": True, "filter.range_walk": 3e-5, "filter.radio_s_min": 0.01,
                     "filter.radio_q_max": 10.0, "filter.censor": True},
    # an early candidate (training seeds 1000-1039, before the turn and the ZOH model)
    "bearing-tuned": {"filter.speed_var_model": "bearing", "filter.speed_var": 0.003, "filter.leader_accel": "lagged",
                      "filter.radio_s_min": 0.01, "filter.radio_q_max": 10.0},
}
# --grid ROW: the parameters searched on the training seeds (on top of the variant given by --grid-base)
GRIDS = {
    "akf-radio": {"filter.speed_var": (0.0008, 0.001, 0.0013), "filter.radio_s_min": (0.01, 0.03),
                  "filter.radio_q_max": (5.0, 10.0)},
    "akf": {"filter.s_min": (0.003, 0.01), "filter.s_max": (1.0, 3.0), "filter.rise": (10.0, 30.0)},
    # docs/akf.md section 10.5 (--grid akf-radio-own --grid-base own --train 1000-1099)
    "akf-radio-own": {"filter.input_jump": (1.0, 2.0, 4.0), "filter.radio_s_min": (0.005, 0.01, 0.02),
                      "filter.radio_q_max": (1.0, 2.0, 5.0)},
}
WARMUP = 2.0  # s, as wingguard filters


def _seeds(text: str) -> list[int]:
    try:
        a, _, b = text.partition("-")
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise SystemExit(f"seed range {text!r}: expected N or N-M") from None
    if lo < 0 or hi < lo:
        raise SystemExit(f"seed range {text!r}: expected 0 <= N <= M")
    return list(range(lo, hi + 1))


def _job(args):
    """One (scenario, variant, seed): per-row scores and per-step arrays."""
    path, overrides, seed, rows = args
    scn = load_scenario(path).with_overrides(**overrides)
    s = generate_stream(scn, seed)
    man = maneuver_mask(s)
    k0 = int(round(WARMUP / s.T))
    truth = np.column_stack([s.r, s.u, s.a])
    out = {}
    for row in rows:
        if row.endswith("-imu"):  # the row fed the accelerometer's c (as wingguard filters' <row>-imu)
            c_out = None if s.c_out is None else s.c_out - s.c + s.c_imu
            tr = run_estimator(make_estimator(row[: -len("-imu")], scn), replace(s, c=s.c_imu, c_out=c_out))
        else:
            tr = run_estimator(make_estimator(row, scn), s)
        sc = score(tr, s)
        sc["cov2_r"] = coverage2(tr, s)
        e2 = (truth - tr.x) ** 2
        var = np.stack([tr.P[:, i, i] for i in range(3)], axis=1)
        ratio = e2 / var
        ratio[:k0] = np.nan
        out[row] = (sc, nees(tr, s), tr.nis, ratio, man)
    return out


def evaluate(path: str, overrides: dict, seeds: list[int], rows=ROWS, workers: int = 1) -> dict[str, dict]:
    """Score ``rows`` on ``seeds`` of the scenario at ``path`` with ``overrides``."""
    res = map_jobs(_job, [(path, overrides, s, rows) for s in seeds], workers)
    out = {}
    for row in rows:
        d = ensemble_scores([r[row][0] for r in res], np.vstack([r[row][1] for r in res]),
                            np.stack([r[row][3] for r in res]), np.vstack([r[row][4] for r in res]),
                            int(round(WARMUP * 10)))
        d["nis_pass"] = pass_rate(np.vstack([r[row][2] for r in res]), 1)
        out[row] = d
    return out


def fmt(row: str, d: dict) -> str:
    rs, rm = d["ratio_steady"], d["ratio_man"]
    return (f"  {row:10s} r {d['rmse_r']:.3f} u {d['rmse_u']:.3f} a {d['rmse_a']:.3f} | ANEES pass "
            f"{100 * d['anees_pass']:5.1f}% per-run {100 * d['perrun_pass']:5.1f}% mean {d['anees']:.2f} | "
            f"NIS {100 * d['nis_pass']:3.0f}% cov2 {100 * d['cov2_r']:5.1f}% | e2/s2 steady "
            f"{rs[0]:.2f}/{rs[1]:.2f}/{rs[2]:.2f} man {rm[0]:.2f}/{rm[1]:.2f}/{rm[2]:.2f}")


def diagnose(seeds: list[int]) -> None:
    """Where c's and zu's errors come from (reads the plant's truth: benchmark side only).

    The stream generator's loop, with the truth decomposed along the line of sight:
    the leader's tangential acceleration (against the lagged command), its normal
    acceleration v_L omega_L sin(theta_L - beta) that c does not hold, and the
    wingman's own terms; and zu's error against the transverse relative speed.
    """
    from wingguard.firmware.aids import own_motion, radio_aids
    from wingguard.radio.link import WingmanRadio
    from wingguard.sim.kinematic import StationKeeper
    from wingguard.sim.world import World

    scn = load_scenario("paper")
    T, tau, amax = scn.period, scn.robot.wheel_tau, scn.robot.max_wheel_accel
    rows, acs = [], []
    for seed in seeds:
        world, keeper, radio = World(scn, seed), StationKeeper(scn), WingmanRadio()
        cmd = 0.5 * (world.wingman.cmd_l + world.wingman.cmd_r)
        last, lag, err = None, LeaderLag(tau, turn=True), []
        for k in range(int(round(scn.duration / T))):
            t = k * T
            r, u, a, _ = world.truth()
            L, W = world.leader, world.wingman
            aLt, aWt = L.accel()[0], W.accel()[0]
            world.ping()
            for msg in radio.feed(world.uart_bytes(t + world.last_echo_time)):
                last = msg
                lag.observe(msg.t, msg.accel_cmd, msg.heading)
            vl, vr = world.encoders()
            v_own, a_own = own_motion(0.5 * (vl + vr), cmd, 0.0, tau, amax)
            v_l, v_r = keeper.command(world)
            cmd = 0.5 * (v_l + v_r)
            px, py = world.position()
            hd = world.heading()
            if last is not None and t - last.t <= scn.filter.aid_timeout:
                age = t - last.t
                c, _ = radio_aids(last, age, hd, px, py, v_own, a_own, r, scn.filter.aid_timeout)
                _, zu = radio_aids(last, age, hd, px, py, v_own, a_own, r, scn.filter.aid_timeout, lag.at(age))
                beta = math.atan2(L.y - W.y, L.x - W.x)
                vt = L.v * math.sin(L.theta - beta) - W.v * math.sin(W.theta - beta)
                rows.append((a - c, aLt * math.cos(L.theta - beta), -L.v * L.omega * math.sin(L.theta - beta),
                             last.accel_cmd * math.cos(last.heading - beta), lag.at(age)[0] * math.cos(last.heading - beta),
                             a_own * math.cos(hd - beta) - aWt * math.cos(W.theta - beta),
                             zu - u, vt, r, world.autopilot.maneuver != 0))
                err.append(zu - u)
            else:
                err.append(0.0)
            world.set_wheel_speeds(v_l, v_r)
            world.advance(T)
        e = np.asarray(err) - np.mean(err)
        acs.append([np.mean(e[: len(e) - j] * e[j:]) for j in range(11)])
    A = np.array(rows, dtype=float)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))
    man = A[:, 9] > 0
    print(f"diagnosis on paper seeds {seeds[0]}-{seeds[-1]} ({len(A)} steps with fresh radio data), rms m/s^2:")
    for name, m in (("steady", ~man), ("maneuvering", man)):
        B = A[m]
        print(f"  {name:11s} a - c {rms(B[:, 0]):.3f} | leader tangential: command {rms(B[:, 3] - B[:, 1]):.3f}, "
              f"lagged {rms(B[:, 4] - B[:, 1]):.3f} | leader normal (not in c) {rms(B[:, 2]):.3f} | "
              f"own {rms(B[:, 5]):.3f}")
    e, vt, r = A[:, 6], A[:, 7], A[:, 8]
    X = np.column_stack([np.ones_like(e), vt * vt / (r * r)])
    coef = np.linalg.lstsq(X, e * e, rcond=None)[0]
    z = e / np.sqrt(np.maximum(X @ coef, 1e-9))
    print(f"  zu - u (lagged): rms {rms(e):.4f} m/s; |v_perp| < 0.1: {rms(e[abs(vt) < 0.1]):.4f}, "
          f"> 1 m/s: {rms(e[abs(vt) > 1.0]):.4f}; fit (zu - u)^2 = {coef[0]:.4f} + {coef[1]:.3f} v_perp^2/r^2; "
          f"kurtosis {np.mean(e ** 4) / np.mean(e ** 2) ** 2:.1f}, normalized by the fit {np.mean(z ** 4) / np.mean(z ** 2) ** 2:.1f}")
    ac = np.mean(acs, axis=0)
    print("  zu - u autocorrelation, lags 0..10 periods:", " ".join(f"{v:.2f}" for v in ac / ac[0]))


def _decompose_job(args):
    path, overrides, seed, row = args
    scn = load_scenario(path).with_overrides(**overrides)
    s = generate_stream(scn, seed)
    tr = run_estimator(make_estimator(row, scn), s)
    e = np.column_stack([s.r, s.u, s.a]) - tr.x
    var = np.stack([tr.P[:, i, i] for i in range(3)], axis=1)
    return nees(tr, s), e * e / var, s.maneuver, s.T


def decompose(scen: str, variants: list[str], seeds: list[int], row: str, workers: int) -> dict:
    """Where the mean NEES leaves the band: per phase, the share of steps in / below / above it and the
    mean e^2/sigma^2 of r, u, a (over runs and the phase's steps).

    Phases: start-up (t < 2 s), transitions (the 1.5 s after the leader's maneuver flag changes: a ramp
    starts or ends), maneuvering (the rest of a maneuver and MANEUVER_TAIL after), steady (the rest).
    """
    out = {}
    for v in variants:
        jobs = [(SCENARIOS[scen], VARIANTS[v], sd, row) for sd in seeds]
        if workers > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                res = list(pool.map(_decompose_job, jobs, chunksize=max(1, len(jobs) // (4 * workers))))
        else:
            res = [_decompose_job(j) for j in jobs]
        ne = np.vstack([r[0] for r in res])
        ratio = np.stack([r[1] for r in res])
        flag, T = res[0][2], res[0][3]  # the leader's maneuvers are the same in every run
        m = ne.shape[0]
        lo, hi = stats.chi2.ppf(0.025, 3 * m) / m, stats.chi2.ppf(0.975, 3 * m) / m
        mean = np.nanmean(ne, axis=0)
        n = len(flag)
        k = np.arange(n)
        start = k * T < WARMUP
        trans = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(np.diff(flag) != 0) + 1:
            trans[i : i + int(round(1.5 / T))] = True
        tail = int(round(3.0 / T))
        man = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(flag != 0):
            man[i : i + tail + 1] = True
        phases = {"start-up": start, "transitions": trans & ~start, "maneuvering": man & ~trans & ~start,
                  "steady": ~man & ~trans & ~start}
        d = {"all": {"steps": n, "pass": float(np.mean((mean >= lo) & (mean <= hi))),
                     "below": float(np.mean(mean < lo)), "above": float(np.mean(mean > hi))}}
        print(f"[{scen} / {v} / {row}, seeds {seeds[0]}-{seeds[-1]}] band [{lo:.2f}, {hi:.2f}]: pass "
              f"{100 * d['all']['pass']:.1f}% (below {100 * d['all']['below']:.1f}%, above {100 * d['all']['above']:.1f}%)")
        for name, msk in phases.items():
            mm = mean[msk]
            rr = [float(np.nanmean(ratio[:, msk, j])) for j in range(3)]
            d[name] = {"steps": int(msk.sum()), "pass": float(np.mean((mm >= lo) & (mm <= hi))),
                       "below": float(np.mean(mm < lo)), "above": float(np.mean(mm > hi)), "ratio": rr}
            print(f"  {name:12s} {int(msk.sum()):5d} steps: pass {100 * d[name]['pass']:5.1f}% below "
                  f"{100 * d[name]['below']:5.1f}% above {100 * d[name]['above']:5.1f}% | e2/s2 r/u/a "
                  f"{rr[0]:.2f}/{rr[1]:.2f}/{rr[2]:.2f}", flush=True)
        out[v] = d
    return out


def grid(args) -> int:
    """Every GRIDS[row] setting on the training seeds; ranked by ANEES pass among those within 5% RMSE."""
    if args.grid_base not in VARIANTS:
        print(f"--grid-base: unknown {args.grid_base!r}; expected one of {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    row, seeds = args.grid.removesuffix("-own"), _seeds(args.train)  # akf-radio-own: another grid of akf-radio
    print(f"machine: {cpu_model()}; python {sys.version.split()[0]}; grid {row} on {args.grid_base}, seeds {args.train}")
    grid_search(evaluate, fmt, row, seeds, GRIDS[args.grid], VARIANTS[args.grid_base], args.workers,
                "reference (base)", args.json)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", default="1000-1019", help="training seeds N-M (default 1000-1019)")
    ap.add_argument("--score", default="0-99", help="held-out scoring seeds N-M (default 0-99); 'none' to skip")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variant names")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated scenario names")
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--grid", choices=sorted(GRIDS), help="grid search this row's GRIDS on the training seeds of paper")
    ap.add_argument("--grid-base", default="base", help="variant the grid starts from (default base)")
    ap.add_argument("--diagnose", action="store_true", help="decompose c's and zu's errors on the training seeds")
    ap.add_argument("--decompose", metavar="ROW", help="per-phase NEES pass and e^2/sigma^2 of ROW on the --score "
                    "seeds of each --scenarios for each --variants")
    args = ap.parse_args(argv)
    if args.diagnose:
        diagnose(_seeds(args.train))
        return 0
    if args.grid:
        return grid(args)
    names = args.variants.split(",")
    bad = [n for n in names if n not in VARIANTS]
    if bad:
        print(f"--variants: unknown {', '.join(bad)}; expected some of {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    scens = args.scenarios.split(",")
    bad = [n for n in scens if n not in SCENARIOS]
    if bad:
        print(f"--scenarios: unknown {', '.join(bad)}; expected some of {', '.join(SCENARIOS)}", file=sys.stderr)
        return 2
    rows = tuple(args.rows.split(","))
    print(f"machine: {cpu_model()}; python {sys.version.split()[0]}")
    if args.decompose:
        doc = {scen: decompose(scen, names, _seeds(args.score), args.decompose, args.workers) for scen in scens}
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1))
            print(f"wrote {args.json}")
        return 0
    return run_study("calibration_study", evaluate, fmt, _seeds, SCENARIOS, VARIANTS, names, scens, rows, args.train, args.score,
                     args.workers, args.json)


if __name__ == "__main__":
    raise SystemExit(main())
