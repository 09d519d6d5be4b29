"""Two builds of the flashable image on the same scripted s51 session, their logs compared bit for bit.

For a firmware change that must not change any result (docs/mcu.md F.4): the image built from another copy of
``firmware/c`` (``--old``, e.g. ``git archive <commit> firmware/c | tar -x -C /tmp/old``) and the current one
run the same cycles: the scenario stream's echoes (clipped 1.5 ms before the compute-ahead point; a fraction
dropped, or all after the start-up), its nav and odometry in the mailbox, and the UART saturated with leader
frames or carrying one a period on the grid (``--uart``). Both images get the same ``WG_AHEAD_MS``
(``--ahead-ms``), so that both sample the no-echo branch's inputs at the same time. Prints every log field
that differs (the compute time and the overrun flag excluded: they are the point of a faster image) and the
overrun counts.

Caveat: s51 samples the echo pin between instructions, so an echo can measure one SYSCLK count longer in one
image than in the other (different code runs at its fall); the first such cycle then differs in every float
downstream. With echo dropouts only after the start-up (``--blind-after``) the session has no such race.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import struct
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from wingguard.acoustics import speed_of_sound  # noqa: E402
from wingguard.config import load_scenario  # noqa: E402
from wingguard.mcu.budget import _uart_load, _uart_period, _wrap16  # noqa: E402
from wingguard.mcu.build import build_image  # noqa: E402
from wingguard.mcu.params import firmware_params  # noqa: E402
from wingguard.mcu.pinmap import ENC_M_PER_COUNT, LOG_FLAGS  # noqa: E402
from wingguard.mcu.sim import run_firmware  # noqa: E402
from wingguard.mcu.vectors import make_vectors  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="directory of the other firmware C (with wg.h)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cycles", type=int, default=60)
    ap.add_argument("--uart", choices=("saturated", "period"), default="period")
    ap.add_argument("--drop", type=float, default=0.0, help="fraction of echoes dropped after cycle 3")
    ap.add_argument("--blind-after", type=int, default=None, help="no echo from this cycle on")
    ap.add_argument("--ahead-ms", type=int, default=90)
    a = ap.parse_args(argv)
    if not (Path(a.old) / "wg.h").is_file():
        print(f"pil_flight_diff: --old {a.old}: no wg.h there", file=sys.stderr)
        return 2
    scn = load_scenario(a.scenario)
    params = firmware_params(scn, scn.filter.name)
    params = dataclasses.replace(params, defines={**params.defines, "WG_AHEAD_MS": str(a.ahead_ms)})
    vec = make_vectors(scn, a.seed, a.cycles)
    c, sysclk = speed_of_sound(scn.sensor.air_temperature), 22_118_400
    last = (a.ahead_ms - 1.5) * 1e-3
    rng = np.random.default_rng(a.seed)
    echoes, mbox, enc = [], [], 0.0
    for k in range(len(vec)):
        z = float(vec.stream.z[k])
        drop = (k > 3 and rng.random() < a.drop) or (a.blind_after is not None and k >= a.blind_after)
        echoes.append(None if z != z or drop else round(min(2.0 * z / c, last) * sysclk))
        x, y, hd, sp, _, _ = (float(v) for v in vec.nav[k])
        enc += sp * scn.period / ENC_M_PER_COUNT
        mbox.append((k & 0xFF, x, y, hd, _wrap16(round(enc)), _wrap16(round(enc))))
    uart = (_uart_load if a.uart == "saturated" else _uart_period)(vec, scn.radio.baud, len(vec))
    runs = {}
    for tag, d in (("old", a.old), ("new", None)):
        if d:
            os.environ["WINGGUARD_FIRMWARE_DIR"] = d
        else:
            os.environ.pop("WINGGUARD_FIRMWARE_DIR", None)
        img = build_image(params, target="firmware")
        runs[tag] = run_firmware(img, echoes, mbox=mbox, uart=uart)
        print(f"{tag}: {img.memory.code:,} B flash; {runs[tag].paths.count('ahead')} cycles without an echo",
              flush=True)
    over = LOG_FLAGS["overrun"]
    diff = 0
    for k, (x, y) in enumerate(zip(runs["old"].logs, runs["new"].logs)):
        for f in x:
            if f == "compute_clocks":
                continue
            vx, vy = (x[f] & ~over, y[f] & ~over) if f == "flags" else (x[f], y[f])
            same = struct.pack("<f", vx) == struct.pack("<f", vy) if isinstance(vx, float) else vx == vy
            if not same:
                diff += 1
                if diff <= 10:
                    print(f"  cycle {k}: {f} old {vx!r} new {vy!r}")
    n = len(runs["old"].logs)
    valid = sum(1 for L in runs["new"].logs if L["flags"] & LOG_FLAGS["valid"])
    zu = sum(1 for L in runs["new"].logs if L["flags"] & LOG_FLAGS["zu"])
    ov = [sum(1 for L in runs[t].logs if L["flags"] & over) for t in ("old", "new")]
    print(f"{a.scenario}, seed {a.seed}, {n} cycles, UART {a.uart}: {diff} log fields differ (compute time and "
          f"overrun flag excluded); {valid} cycles with an estimate, {zu} with the radio speed; deadline overruns "
          f"old {ov[0]}, new {ov[1]}")
    return 0 if diff == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
