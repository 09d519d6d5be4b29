"""Ultrasonic cross-talk in a chain: how often it masks the true echo, and what the firmware's answer buys.

Run: python benchmarks/convoy_crosstalk.py [--seeds 20] [--wingmen 4]

Geometry first (closed form): wingman i's ranger hears the echo of its
predecessor's ping off the agent ahead of that one, path ~3D, so it arrives
(phi_{i-1} - phi_i) + 3D/c after wingman i's trigger (mod T); it masks the
true echo (2D/c) when it lands in (0, 2D/c). Over a uniform phase
difference that is a share 2D/(cT) of all phase pairs. Then the closed loop
on `convoy` (guard on), three firmware variants side by side on the same
seeds:

* ``none``: no defence (echoes taken as they come);
* ``refuse``: echoes that disagree with the radio range are refused;
* ``refuse+lock``: and the executive phase-locks after its
  predecessor so that echo lands after its own true echo;
* ``refuse+lock+predict`` (shipped): and it predicts that echo's arrival from
  the predecessor's broadcast stamp and refuses the echoes it explains; a
  track starts only on a fresh stamp and on echoes within 3 sigma of the
  radio range (docs/convoy.md).

Prints per variant: runs where a link lost the formation (peak spacing error
> 10 m), cross-talk echoes per wingman-minute, worst separation, runs with a
breach, runs with a nuisance evasion on any link, echoes refused as masked
per wingman-minute. (The scenario's trigger: `convoy` ships the probabilistic
one.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from filter_speed import _machine  # noqa: E402

from wingguard.acoustics import speed_of_sound  # noqa: E402
from wingguard.config import load_scenario  # noqa: E402
from wingguard.firmware import wingman as fw_mod  # noqa: E402
from wingguard.sim.runner import run_closed_loop  # noqa: E402
from wingguard.sim.summary import summarize  # noqa: E402

_INIT = fw_mod.WingmanFirmware.__init__


def _variant(name: str):
    def init(self, *a, **k):
        _INIT(self, *a, **k)
        if name == "none":
            self.check_crosstalk = self.predict_crosstalk = False
        elif name == "refuse":
            self._phase_tol = 1.0  # never re-phase
            self.predict_crosstalk = False
        elif name == "refuse+lock":
            self.predict_crosstalk = False
    return init


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--wingmen", type=int, default=4)
    args = ap.parse_args()
    scn = load_scenario("convoy").with_overrides(**{"formation.wingmen": args.wingmen})
    c = speed_of_sound(scn.sensor.air_temperature)
    D, T = scn.desired_separation, scn.period
    print(f"machine: {_machine()}")
    print(f"geometry: D = {D:g} m, c = {c:.1f} m/s, T = {T:g} s: the predecessor's echo arrives 3D/c = "
          f"{3 * D / c * 1e3:.1f} ms after its ping; it masks the true echo (2D/c = {2 * D / c * 1e3:.1f} ms) "
          f"for {2 * D / (c * T):.0%} of uniformly random phase pairs\n")
    print(f"convoy, {args.wingmen} wingmen, guard on, seeds 0..{args.seeds - 1}\n")
    print(f"{'firmware':20s} {'runs w/ a lost link':>20s} {'x-talk echoes/wingman-min':>26s} "
          f"{'worst sep (m)':>14s} {'breaches':>9s} {'runs w/ a nuisance evasion':>27s} {'masked/wingman-min':>19s}")
    for name in ("none", "refuse", "refuse+lock", "refuse+lock+predict"):
        fw_mod.WingmanFirmware.__init__ = _variant(name)
        lost = xt = breaches = nuis = masked = 0
        worst = np.inf
        for seed in range(args.seeds):
            s = summarize(run_closed_loop(scn, seed))
            pairs = s["pairs"]
            lost += any(p["peak_spacing_error"] is not None and p["peak_spacing_error"] > 10.0 for p in pairs)
            xt += sum(p["crosstalk_echoes"] for p in pairs)
            worst = min(worst, s["min_separation"])
            breaches += s["breaches"] > 0
            nuis += any(p["nuisance_evasions"] > 0 for p in pairs)
            masked += sum(a["stats"].get("echoes_masked", 0) for a in s["agents"])
        fw_mod.WingmanFirmware.__init__ = _INIT
        minutes = args.seeds * args.wingmen * scn.duration / 60.0
        print(f"{name:20s} {lost:>14d} of {args.seeds:<3d} {xt / minutes:26.1f} {worst:14.2f} {breaches:9d} {nuis:>20d} of {args.seeds:<3d} {masked / minutes:19.1f}")


if __name__ == "__main__":
    main()
