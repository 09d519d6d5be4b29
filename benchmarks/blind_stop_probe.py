"""Probe (not in the firmware): a protective stop in FAILSAFE when the track and the radio are lost together.

    nice -n 10 python benchmarks/blind_stop_probe.py [--variant stop|closing] [--seeds 100] [--workers 2]

The default's second boundary (docs/campaign.md, *A second boundary, open*):
with the radio silent the wingman loses the stopped leader from its
ranger's cone, and FAILSAFE coasts on at ``failsafe_speed`` into it (run
seed 11002993 over ``paper``'s envelope). This script patches the Python
guard and autopilot, for this process and the workers it forks only, so
that FAILSAFE brakes to a stop at ``control.evade_decel`` while "blind":

* ``stop``: the track lost (no range for ``range_timeout`` or its variance
  above ``var_bound``) and the radio silent for ``radio_timeout``;
* ``closing``: the same, and the estimate closing (u_hat < 0);
* ``limit``: no stop, a speed limit while blind: the speed the wingman can
  still shed at ``evade_decel * stop_share`` within the room a stopped
  leader at the estimate of the cycle it went blind leaves, r_hat - r_safe
  - 0.5 m less the distance driven blind since: v <= sqrt(2 a room);
* ``steer``: no stop and no limit; with the broadcast stale, every mode
  steers onto the bearing from the own fix to the leader's last position
  extrapolated along its heading at its last speed and commanded
  acceleration until it would stop (instead of the last line of sight).

The table in docs/campaign.md was measured on 88b4fb9, when FAILSAFE still held the last fresh line of
sight; on today's code (a stale broadcast extrapolated over the aid timeout, which closed that boundary)
the variants sit on top of that steering, and ``steer`` replaces it. It prints that run's minimum
separation with and without the variant, then
runs ``benchmarks/outage_recovery.py paper --rows outage`` with it: the
stop's price is the recovery from a 10 s outage (issue 12's "formation back
within 15 s of the radio's return" in >= 95% of seeds). Nothing here
changes the shipped firmware or the 8051 image.
"""

from __future__ import annotations

import argparse
import math
import runpy
import sys
from pathlib import Path

BREACH_POINT = {"leader.decel": 1.9599750046911963, "radio.loss_good": 0.25303410753203875,
                "radio.outage_start": 22.359141752624605, "radio.outage_length": 7.369903292298153}
BREACH_SEED = 11002993


def _install(variant: str) -> None:
    import wingguard.control.autopilot as ap
    import wingguard.guard.logic as gl

    blind = [False]
    room = {"r0": math.nan, "driven": 0.0, "r_safe": 10.0, "share": 1.0}
    update, failsafe = gl.Guard.update, ap.Autopilot.failsafe

    def guard_update(self, t, r, u, a, var_r, range_age, radio_age, *args, **kw):
        c = self.cfg
        lost = range_age > c.range_timeout + gl.TIME_EPS or var_r > c.var_bound
        now = lost and radio_age > c.radio_timeout + gl.TIME_EPS and (variant != "closing" or u < 0.0)
        if now and not blind[0]:  # gone blind this cycle: the room a stopped leader at r_hat leaves
            room.update(r0=r if r == r else c.r_warn, driven=0.0, r_safe=c.r_safe, share=c.stop_share)
        blind[0] = now
        return update(self, t, r, u, a, var_r, range_age, radio_age, *args, **kw)

    def autopilot_failsafe(self, leader, age, x, y, heading):
        c = self.cfg
        if not blind[0]:
            return failsafe(self, leader, age, x, y, heading)
        w = self._steer(leader, age, x, y, heading, c.formation_max_yaw_rate)
        if variant != "limit":
            return self._ramp(0.0, 0.0, c.evade_decel), w
        room["driven"] += self.v_ref * self.T
        left = room["r0"] - room["r_safe"] - 0.5 - room["driven"]
        v_lim = math.sqrt(2.0 * c.evade_decel * room["share"] * left) if left > 0.0 else 0.0
        target = min(self.v_ref, c.failsafe_speed, v_lim)
        down = c.evade_decel if v_lim < self.v_ref else c.formation_max_decel
        return self._ramp(target, c.formation_max_accel, down), w

    if variant == "steer":
        bearing = ap.Autopilot.bearing

        def autopilot_bearing(self, leader, age, x, y, heading):
            if leader is None or age <= self.fresh:
                return bearing(self, leader, age, x, y, heading)
            v, acc = leader.speed, leader.accel_cmd
            t = age if acc >= 0.0 or v + acc * age >= 0.0 else v / -acc  # it stops at v / -a
            d = v * t + 0.5 * acc * t * t
            dx, dy = leader.x + d * math.cos(leader.heading) - x, leader.y + d * math.sin(leader.heading) - y
            self._bearing_now = ap.wrap(math.atan2(dy, dx) - heading) if dx * dx + dy * dy > 1.0 else 0.0

        ap.Autopilot.bearing = autopilot_bearing
        return
    gl.Guard.update, ap.Autopilot.failsafe = guard_update, autopilot_failsafe


def _breach_run_min() -> float:
    from wingguard.config import apply_search_point, load_scenario
    from wingguard.sim.runner import run_closed_loop

    scn = apply_search_point(load_scenario("paper"), BREACH_POINT)
    return float(run_closed_loop(scn, BREACH_SEED).data["r_true"].min())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", choices=("stop", "closing", "limit", "steer"), default="stop")
    ap.add_argument("--seeds", type=int, default=100, help="seeds of the outage acceptance (default 100)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    before = _breach_run_min()
    _install(args.variant)
    after = _breach_run_min()
    print(f"run {BREACH_SEED} at {BREACH_POINT}: min separation {before:.3f} m shipped, {after:.3f} m with the "
          f"'{args.variant}' protective stop")
    sys.argv = ["outage_recovery.py", "paper", "--seeds", str(args.seeds), "--rows", "outage",
                "--workers", str(args.workers)]
    try:
        runpy.run_path(str(Path(__file__).with_name("outage_recovery.py")), run_name="__main__")
    except SystemExit as exc:  # its exit code says whether the acceptance held; the probe reports, not judges
        if exc.code not in (0, 1, None):
            raise


if __name__ == "__main__":
    main()
