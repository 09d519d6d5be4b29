"""``wingguard mcu-budget`` and ``wingguard mcu-check``: the cycle on a simulated 8051."""

from __future__ import annotations

from pathlib import Path

from ..argtypes import SEED
from ..config import load_scenario
from ..errors import UsageError

__all__ = ["add_commands"]


def _common(p) -> None:
    p.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    p.add_argument("--filter", default=None, metavar="NAME",
                   help="akf-radio, akf or their -tobit rows (default: the scenario's filter)")
    p.add_argument("--seed", type=SEED, default=0, help="stream seed, >= 0 (default 0)")
    p.add_argument("--cycles", type=int, default=300, help="cycles to simulate (default 300)")
    p.add_argument("--model", default=None, metavar="MODEL",
                   help="SDCC memory model: large-stack-auto (default) or small-stack-auto")


def add_commands(sub) -> None:
    """Register ``mcu-budget``, ``mcu-check`` and ``mcu-image``."""
    i = sub.add_parser("mcu-image", help="the flashable C8051F015 firmware image (Intel HEX) for a scenario",
                       description="Build the flight firmware (firmware/c: drivers, cyclic executive, XBee "
                                   "parser, AKF, guard, autopilot) with SDCC for the scenario's parameters and "
                                   "write the Intel HEX. The linker enforces the part's 32 KB flash, 256 B "
                                   "internal RAM and 2 KB XRAM; the command refuses an image with less than "
                                   "1 KB of flash free, or a UART baud the clock cannot make within 2 %.")
    i.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    i.add_argument("--out", required=True, metavar="FILE.hex", help="Intel HEX file to write")
    i.add_argument("--filter", default=None, metavar="NAME", help="akf-radio, akf or their -tobit rows (default: the scenario's)")
    i.add_argument("--clock", default="22.1184M", metavar="CLOCK",
                   help="SYSCLK: 22.1184M (external crystal, default) or 16M (internal oscillator)")
    i.set_defaults(func=_cmd_image)
    b = sub.add_parser("mcu-budget", help="timing and memory of the cycle's compute on an 8051 (SDCC + s51)",
                       description="Build the firmware C (firmware/c) with SDCC for the C8051F015, run a scenario "
                                   "stream through it on the s51 simulator and print, per phase of the cycle, "
                                   "instructions, machine cycles and time at 22.1184 MHz on a classic 12-clock 8051 "
                                   "and estimated on the CIP-51, against the 100 ms period and the time the echo "
                                   "wait leaves; then flash, XRAM and internal RAM against the part. "
                                   "Needs the Debian packages sdcc and sdcc-ucsim.")
    _common(b)
    b.add_argument("--sample", type=int, default=8,
                   help="evenly spaced cycles profiled for the CIP-51 ratio, besides the worst ones (default 8)")
    b.add_argument("--json", metavar="FILE", help="also write the budget as JSON")
    b.add_argument("--flight-cycles", type=int, default=60, metavar="N",
                   help="cycles of the flashable image run for its own paths (default 60; 0 skips)")
    b.add_argument("--uart", choices=("saturated", "period"), default="saturated",
                   help="the flashable image's UART: leader frames back to back (the worst interrupt load, "
                        "a new frame every ~4 ms; default), or one a period stamped on the grid, as the "
                        "simulation and the PIL send them")
    b.add_argument("--functions", type=int, default=0, metavar="N",
                   help="also list the N functions with the most CIP-51 clocks in each flight path's worst cycle")
    b.set_defaults(func=_cmd_budget)

    c = sub.add_parser("mcu-check", help="the 8051 firmware against the Python reference on a scenario stream",
                       description="Run a scenario stream through the firmware on s51 and compare: bit for bit "
                                   "with the float32 re-run that uses SDCC's float arithmetic, decisions with the "
                                   "float64 Python reference, commands with the Python blocks on the 8051's "
                                   "estimates. Exit status 1 if anything disagrees.")
    _common(c)
    c.set_defaults(func=_cmd_check)


def _setup(args):
    from .build import DEFAULT_MODEL, MODELS

    if args.cycles < 4:
        raise UsageError(f"--cycles must be at least 4, got {args.cycles}")
    model = args.model or DEFAULT_MODEL
    if model not in MODELS:
        raise UsageError(f"--model must be one of {', '.join(MODELS)}, got {model!r}")
    scn = load_scenario(args.scenario)
    return scn, args.filter or scn.filter.name, model


def _cmd_budget(args) -> int:
    from .budget import format_budget, measure_budget

    scn, filt, model = _setup(args)
    if args.sample < 0:
        raise UsageError(f"--sample must not be negative, got {args.sample}")
    if args.json:  # checked before minutes of s51: the directory exists, no user file is replaced
        from ..sim.output import check_out_file

        check_out_file(args.json, "--json", "json", frozenset({"scenario", "filter_name", "rows", "clock_hz"}))
    from .budget import format_firmware_budget, measure_firmware_budget

    if args.flight_cycles != 0 and args.flight_cycles < 8:
        raise UsageError(f"--flight-cycles must be 0 or at least 8, got {args.flight_cycles}")
    if args.functions < 0:
        raise UsageError(f"--functions must be >= 0, got {args.functions}")
    b = measure_budget(scn, filt, args.seed, args.cycles, sample=args.sample, model=model)
    print(format_budget(b))
    if args.flight_cycles:
        for baud in dict.fromkeys((scn.radio.baud, 9600)):
            print()
            print(format_firmware_budget(measure_firmware_budget(scn, filt, args.seed, args.flight_cycles,
                                                                 baud=baud, model=model, uart=args.uart,
                                                                 functions=args.functions)))
    if args.json:
        path = Path(args.json)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(b.to_json())
        tmp.replace(path)
        print(f"wrote {path}")
    return 0


def _cmd_image(args) -> int:
    import os

    from .build import build_image
    from .params import BAUD_TOLERANCE, baud_setting, firmware_params, parse_clock

    sysclk, xtal = parse_clock(args.clock)
    scn = load_scenario(args.scenario)
    from ..sim.output import check_out_file

    out = Path(args.out)
    if out.suffix.lower() not in (".hex", ".ihx"):
        raise UsageError(f"--out {args.out}: expected a .hex (Intel HEX) file name")
    check_out_file(args.out, "--out", "hex")  # the directory exists and is writable; no user file replaced
    _, _, err = baud_setting(sysclk, scn.radio.baud)
    if abs(err) > BAUD_TOLERANCE:
        raise UsageError(f"radio.baud {scn.radio.baud} at --clock {args.clock}: the nearest UART rate is "
                         f"{err:+.1%} off, beyond the {BAUD_TOLERANCE:.0%} a UART tolerates; use the 22.1184M "
                         "crystal or a lower baud")
    img = build_image(firmware_params(scn, args.filter or scn.filter.name, clock=args.clock), target="firmware")
    m = img.memory
    free = m.limits.code - m.code
    if free < 1024:
        raise UsageError(f"the image leaves {free} B of flash free, less than the 1 KB margin")
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(img.ihx.read_text())
    os.replace(tmp, out)
    print(f"wrote {out}: {m.code:,} B flash ({free:,} B free of {m.limits.code:,}), XRAM {m.xram} B linked + "
          f"512 B records at 0x0600, internal RAM {m.iram_static} B static + stack; SYSCLK {sysclk / 1e6:g} MHz "
          f"({'external crystal' if xtal else 'internal oscillator'}), UART {scn.radio.baud} Bd ({err:+.2%})")
    return 0


def _cmd_check(args) -> int:
    from .agreement import check_agreement

    scn, filt, model = _setup(args)
    report = check_agreement(scn, filt, args.seed, args.cycles, model=model)
    print(report.summary())
    return 0 if report.ok else 1
