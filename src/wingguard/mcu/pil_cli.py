"""``wingguard pil``: the flight firmware image on s51 in the shared closed loop."""

from __future__ import annotations

import json
import sys

from ..argtypes import SEED, check_duration, int_range, positive_float, refuse_chain
from ..config import load_scenario
from ..errors import UsageError

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register ``pil``."""
    p = sub.add_parser(
        "pil", help="processor in the loop: the C8051F015 image on s51 against the plant",
        description="Run a scenario with the plant in this process and the flight firmware image on s51 "
                    "(ucsim), in lockstep on simulated time: the chip pings the ranger, the plant drives the "
                    "echo pin for the time of flight, writes the XBee's API frames into UART0 at the baud's "
                    "timing, feeds the nav/encoder mailbox and reads the PWM duties and direction pins. Writes "
                    "the same run directory as 'wingguard run' (summary.json \"backend\": \"pil\", with the "
                    "chip's counters and the executed-trace timing under \"pil\"), plus pil.json (wall-clock "
                    "speed).")
    p.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    p.add_argument("--seed", type=SEED, default=0, help="run seed, >= 0 (default 0)")
    p.add_argument("--duration", type=positive_float, help="override the scenario duration, s")
    p.add_argument("--wingmen", type=int_range(1, 16), metavar="N",
                   help="only 1: the image flies one wingman; a chain runs in process ('wingguard run')")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>-<seed>-pil/)")
    p.add_argument("--filter", metavar="NAME", help="estimator row the image is built for (default: the scenario's)")
    p.add_argument("--no-guard", action="store_true", help="formation keeping only (the unmitigated twin image)")
    p.add_argument("--clock", default=None, help="SYSCLK the image is built for: 22.1184M (crystal, default) or 16M")
    p.add_argument("--profile-every", type=int, default=100, metavar="N",
                   help="CIP-51 trace of every N-th cycle and of the first 3 no-echo cycles; each costs s51 "
                        "dumps of its code counters at every mark (0 = none; default 100)")
    p.add_argument("--uart-flow-control", action="store_true",
                   help="s51's UART flow control (no overrun, but +15%% per byte); default off: the baud's timing")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.set_defaults(func=_cmd_pil)


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _cmd_pil(args) -> int:
    from ..report.tables import format_table, run_summary_rows
    from ..sim.loop import run_loop
    from ..sim.output import run_out_dir, write_run
    from ..sim.summary import summarize
    from .pil import PilBackend, flight_image
    from .pil_s51 import s51_path

    scn = load_scenario(args.scenario)
    refuse_chain(scn, args.wingmen, "pil flies the 8051 image as one wingman behind the leader")  # before s51
    if args.duration is not None and not args.duration >= scn.period:
        raise UsageError(f"--duration must be at least one period ({scn.period:g} s), got {args.duration:g}")
    if args.profile_every < 0:
        raise UsageError(f"--profile-every must be 0 or more, got {args.profile_every}")
    if s51_path() is None:
        raise UsageError("pil: s51 not found: install the SDCC simulator (Debian/Ubuntu: apt-get install sdcc-ucsim)")
    if args.clock is not None:
        from .params import parse_clock

        parse_clock(args.clock)  # a bad value is a one-line usage error
    check_duration(scn, args.duration)
    out = run_out_dir(args.out, scn.name, args.seed, not args.no_guard, "-pil")  # refused before minutes of s51
    backend = PilBackend(lambda s, f, g: flight_image(s, f, g, clock=args.clock), profile_every=args.profile_every,
                         flow_control=args.uart_flow_control)
    n = int(round((args.duration or scn.duration) / scn.period))

    def progress(k: int) -> None:
        sp = backend.progress_line()
        _err(f"pil: cycle {k}/{n}{sp}")

    rec = run_loop(scn, args.seed, backend, filter_name=args.filter, guard_enabled=not args.no_guard,
                   duration=args.duration, progress=progress)
    if len(rec.data["t"]) == 0:
        _err(f"pil: {rec.outcome}: {rec.message}; no cycle completed, no run directory written")
        return 1
    summary = summarize(rec)
    write_run(rec, summary, out, plots=not args.no_plots)
    (out / "pil.json").write_text(json.dumps({"speed": backend.speed}, indent=2) + "\n")
    rows = run_summary_rows(summary, scn, rec)
    sp = backend.speed
    rows.append(["s51", f"{sp.get('simulated_s', 0):.1f} s simulated in {sp.get('wall_s', 0):.0f} s wall "
                        f"({sp.get('sim_s_per_wall_s') or 0:.3f} sim s per wall s)"])
    print(format_table(["pil run", "result"], rows))
    print(f"wrote {out}/ (timeseries.csv, summary.json, events.log, pil.json"
          f"{'' if args.no_plots else ', separation.png, estimates.png, paths.png'})")
    if not rec.complete:
        _err(f"pil: run incomplete ({rec.outcome}): {rec.message}; partial run directory {out}/")
        return 130 if rec.outcome == "interrupted" else 1
    return 0
