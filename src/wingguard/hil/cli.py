"""``wingguard hil`` (the plant side) and ``wingguard firmware`` (the firmware side)."""

from __future__ import annotations

import argparse
import sys

from ..argtypes import SEED, check_duration, int_range, nonneg_float, positive_float, refuse_chain
from ..config import load_scenario
from ..errors import UsageError
from ..report.tables import run_summary_rows

__all__ = ["add_commands"]

BAUD = int_range(300, 4_000_000)


def _link_args(p: argparse.ArgumentParser, tcp_help: str, required: bool = False) -> None:
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--port", metavar="DEVICE", help="serial device (e.g. /dev/ttyUSB0, or a pty slave)")
    g.add_argument("--tcp", metavar="HOST:PORT", help=tcp_help)
    p.add_argument("--baud", type=BAUD, default=115200, help="link baud rate, 8N1 (default 115200)")


def add_commands(sub) -> None:
    """Register ``hil`` and ``firmware``."""
    h = sub.add_parser("hil", help="hardware-in-the-loop run: the plant here, the firmware over a byte stream",
                       description="Run a scenario with the plant in this process and the wingman firmware on "
                                   "the other end of a byte stream. Without --port/--tcp the firmware starts as "
                                   "a child process over a pseudo-terminal pair. Writes the same run directory "
                                   "as 'wingguard run', plus link statistics under \"link\" in summary.json (the "
                                   "round trips and pacing, measured on this host, in host_timing.json).")
    h.add_argument("scenario", nargs="?", default="paper", help="shipped name or TOML path (default: paper)")
    h.add_argument("--seed", type=SEED, default=0, help="run seed, >= 0 (default 0)")
    h.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>-<seed>-hil/)")
    h.add_argument("--realtime", action="store_true", help="pace the plant to the wall clock (T per cycle)")
    _link_args(h, "connect to a firmware listening on HOST:PORT ('wingguard firmware --tcp', ser2net, ...)")
    h.add_argument("--filter", metavar="NAME", help="estimator in the loop (default: the scenario's)")
    h.add_argument("--no-guard", action="store_true", help="formation keeping only (the unmitigated twin)")
    h.add_argument("--duration", type=positive_float, help="override the scenario duration, s")
    h.add_argument("--wingmen", type=int_range(1, 16), metavar="N",
                   help="only 1: a chain runs in process ('wingguard run')")
    h.add_argument("--timeout", type=positive_float,
                   help="s to wait for each answer before resending (default: one period)")
    h.add_argument("--max-missed", type=int_range(1, 10_000), default=5,
                   help="unanswered attempts in a row before the run ends (default 5)")
    h.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    h.set_defaults(func=_cmd_hil)

    f = sub.add_parser("firmware", help="the wingman firmware alone, serving a HIL plant over a port",
                       description="Run the wingman firmware against a plant on the other end of a serial "
                                   "device or TCP connection. The scenario arrives in the plant's hello.")
    _link_args(f, "listen on HOST:PORT for the plant ('wingguard hil --tcp' connects)", required=True)
    f.add_argument("--timeout", type=positive_float, default=1.0,
                   help="s without a sensor message before the link-loss failsafe, duty 0 (default 1)")
    f.add_argument("--give-up", type=nonneg_float, default=10.0,
                   help="s of plant silence before exiting (default 10; 0 = wait for ever)")
    f.add_argument("--quiet", action="store_true", help="no closing report (failsafe notices still print)")
    f.set_defaults(func=_cmd_firmware)


def _hostport(text: str):
    from .transport import parse_hostport

    try:
        return parse_hostport(text)
    except ValueError as exc:
        raise UsageError(f"--tcp {exc}") from None


def _positive(name: str, value, minimum: float = 0.0) -> None:
    if value is not None and not value > minimum:
        raise UsageError(f"{name} must be above {minimum:g}, got {value:g}")


def _err(text: str) -> None:
    print(f"wingguard: {text}", file=sys.stderr, flush=True)


def _cmd_firmware(args) -> int:
    from .firmware_client import serve_firmware
    from .transport import LinkClosed, listen_tcp, open_serial

    if not args.port and not args.tcp:
        raise UsageError("firmware needs --port DEVICE or --tcp HOST:PORT")
    _positive("--timeout", args.timeout)
    _positive("--baud", args.baud)
    try:
        if args.port:
            link = open_serial(args.port, args.baud)
        else:
            host, port = _hostport(args.tcp)
            link = listen_tcp(host, port, ready=lambda hp: _err(f"firmware listening on {hp[0]}:{hp[1]}"))
    except LinkClosed as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        return 130

    def notice(line: str) -> None:
        if not args.quiet or "FAILSAFE" in line:  # a safety action is always reported
            print(line, file=sys.stderr, flush=True)

    with link:
        rep = serve_firmware(link, timeout=args.timeout, give_up=args.give_up or None, log=notice)
    if not args.quiet or rep.exit_code:
        print(rep.line(), file=sys.stderr, flush=True)
    return rep.exit_code


def _rows(summary: dict, scn, rec, link: dict) -> list[list[str]]:
    rt = link.get("realtime")
    fmt = lambda d, k: "N/A" if d.get(k) is None else f"{d[k]:.3f}"
    rows = run_summary_rows(summary, scn, rec) + [
        ["link", f"{link['transport']}, {link['mode']}, {link['baud']} baud"
                 + (f", {link['realtime_factor']:g}x real time" if link.get("realtime_factor") else "")],
        ["link bytes out / in, frames out / in",
         f"{link['bytes_sent']} / {link['bytes_received']}, {link['frames_sent']} / {link['frames_received']}"],
        ["link CRC failures / dropped (fw side) / retries",
         f"{link['crc_failures']} / {link['firmware_rx']['dropped']} / {link['retries']}"],
        ["round trip p50 / p99 / max", f"{fmt(link['rtt_ms'], 'p50')} / {fmt(link['rtt_ms'], 'p99')} / "
                                       f"{fmt(link['rtt_ms'], 'max')} ms"],
        ["serial time per cycle (model)", f"{fmt(link['serial_ms_per_cycle'], 'p50')} ms at {link['baud']} baud"],
    ]
    if rt:
        j = rt["start_jitter_ms"]
        rows += [["cycle start jitter p50 / p99 / max", f"{fmt(j, 'p50')} / {fmt(j, 'p99')} / {fmt(j, 'max')} ms"],
                 ["link deadline overruns", f"{rt['deadline_overruns']} of {link['cycles']} cycles"]]
    return rows


def _cmd_hil(args) -> int:
    from ..report.tables import format_table
    from ..sim.output import run_out_dir, write_run
    from ..sim.summary import host_timing, summarize
    from .child import FirmwareChild
    from .plant_server import FirmwareRefused, PlantOptions, run_plant
    from .transport import LinkClosed, connect_tcp, open_pty_pair, open_serial

    scn = load_scenario(args.scenario)
    refuse_chain(scn, args.wingmen, "hil reaches one firmware over one link")
    _positive("--duration", args.duration)
    _positive("--timeout", args.timeout)
    _positive("--baud", args.baud)
    if args.max_missed < 1:
        raise UsageError(f"--max-missed must be at least 1, got {args.max_missed}")
    if args.duration is not None and args.duration < scn.period:
        raise UsageError(f"--duration {args.duration:g} s is shorter than one period ({scn.period:g} s)")
    check_duration(scn, args.duration)
    out = run_out_dir(args.out, scn.name, args.seed, not args.no_guard, "-hil")
    opts = PlantOptions(realtime=args.realtime, baud=args.baud, timeout=args.timeout, max_missed=args.max_missed)
    pair = child = None
    try:
        if args.port:
            link = open_serial(args.port, args.baud)
        elif args.tcp:
            link = connect_tcp(*_hostport(args.tcp))
        else:
            pair = open_pty_pair()
            link = pair.master
            child = FirmwareChild(pair.slave_path, timeout=max(1.0, 5 * (args.timeout or scn.period)))
            _err(f"hil: firmware child pid {child.pid} on {pair.slave_path}")
    except LinkClosed as exc:
        raise UsageError(str(exc)) from None
    cycles = int(round((args.duration or scn.duration) / scn.period))

    def on_ready(ready) -> None:
        if pair is not None:
            pair.release_slave()  # from now on the firmware's exit shows as EIO on the master
        _err(f"hil: firmware ready on {link.name} (filter {ready.filter_name}): {cycles} cycles, "
             f"{'real time' if args.realtime else 'lockstep'}")

    res = None
    try:
        res = run_plant(link, scn, args.seed, filter_name=args.filter, guard_enabled=not args.no_guard,
                        duration=args.duration, options=opts, peer_alive=child.dead if child else None,
                        on_ready=on_ready)
    except FirmwareRefused as exc:
        raise UsageError(str(exc)) from None
    finally:
        if child is not None:  # after a Bye the child leaves by itself; closing the pty first would flush it
            child.stop(graceful=res is not None and res.outcome in ("complete", "interrupted"))
        link.close()
        if pair is not None:
            pair.close()
    rec = res.record
    if rec is None or len(rec.data["t"]) == 0:
        _err(f"hil: {res.outcome}: {res.message}; no cycle completed, no run directory written")
        return res.exit_code or 1
    summary = summarize(rec)
    write_run(rec, summary, out, plots=not args.no_plots, timing=host_timing(rec))
    print(format_table(["hil run", "result"], _rows(summary, scn, rec, res.link)))
    print(f"wrote {out}/ (timeseries.csv, summary.json, host_timing.json, events.log"
          f"{'' if args.no_plots else ', separation.png, estimates.png, paths.png'})")
    if not res.complete:
        _err(f"hil: run incomplete ({res.outcome}): {res.message}; partial run directory {out}/ "
             f"(summary.json complete=false)")
    return res.exit_code
