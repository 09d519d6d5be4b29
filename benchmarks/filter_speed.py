"""Microseconds per predict+update step: our KF and AKF against FilterPy's KalmanFilter.

Run: python benchmarks/filter_speed.py [--steps N]

All filters see the same 3-state model and the same measurement stream
(10% missing echoes). The reference is FilterPy's KalmanFilter measured in
this same run; the ratios are what matters, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np

from wingguard.config import load_scenario
from wingguard.estimation.registry import make_estimator
from _machine import cpu_model  # benchmarks/ is on the path when a benchmark runs as a script

TARGET = 5.0  # our AKF step must be at least this many times faster than FilterPy's KF step


def _machine() -> str:
    cpu = cpu_model()
    return f"{cpu}, Python {platform.python_version()}, numpy {np.__version__}"


def time_ours(est, zs, cs, us, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        est.reset()
        step = est.step
        t0 = time.perf_counter()
        for z, c, u in zip(zs, cs, us):
            step(z, c, u)
        best = min(best, time.perf_counter() - t0)
    return best / len(zs) * 1e6


def time_filterpy(zs, scn, repeat: int) -> float:
    from filterpy.kalman import KalmanFilter

    from wingguard.estimation.models import H, q_paper, transition

    best = math.inf
    for _ in range(repeat):
        f = KalmanFilter(dim_x=3, dim_z=1)
        f.F, f.H, f.Q, f.R = transition(scn.period), H.copy(), q_paper(), np.array([[scn.filter_r]])
        f.x = np.array([[15.0], [0.0], [0.0]])
        t0 = time.perf_counter()
        for z in zs:
            f.predict()
            if z is not None:
                f.update(z)
        best = min(best, time.perf_counter() - t0)
    return best / len(zs) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    scn = load_scenario("paper")
    rng = np.random.default_rng(0)
    n = args.steps
    zs = [None if rng.random() < 0.1 else float(15 + rng.normal()) for _ in range(n)]
    cs = [float(c) for c in rng.normal(0, 0.3, n)]
    us = [None if rng.random() < 0.05 else float(u) for u in rng.normal(0, 0.1, n)]
    none = [None] * n
    ref = time_filterpy(zs, scn, args.repeat)
    print(f"machine: {_machine()}")
    print(f"steps: {n}, best of {args.repeat}\n")
    print(f"{'filter':24s} {'us/step':>9s} {'FilterPy/ours':>14s}")
    print(f"{'filterpy KalmanFilter':24s} {ref:9.2f} {1.0:14.2f}")
    results = {}
    for name, c, u in (("kf-paper", none, none), ("akf", none, none), ("akf-radio", cs, us), ("imm", none, none)):
        us_step = time_ours(make_estimator(name, scn), zs, c, u, args.repeat if name != "imm" else 1)
        results[name] = us_step
        print(f"{name:24s} {us_step:9.2f} {ref / us_step:14.2f}")
    ratio = ref / results["akf"]
    verdict = "met" if ratio >= TARGET else "NOT met"
    print(f"\ntarget: akf step >= {TARGET:.0f}x faster than FilterPy's KF step: {ratio:.1f}x ({verdict})")


if __name__ == "__main__":
    main()
