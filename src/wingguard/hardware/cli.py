"""``wingguard fly`` (the wingman on a board) and ``wingguard lead`` (the leader on a board)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..argtypes import SEED, refuse_chain
from ..config import load_scenario
from ..errors import UsageError
from ..types import Mode

__all__ = ["add_commands", "open_wingman", "real_factory"]


def _err(text: str) -> None:
    print(f"wingguard: {text}", file=sys.stderr, flush=True)


def real_factory():
    """(lgpio pin factory, "") on a board with GPIO, else (None, why not)."""
    if not any(Path("/dev").glob("gpiochip*")):
        return None, "no /dev/gpiochip*"
    try:
        from gpiozero.pins.lgpio import LGPIOFactory  # imports lgpio, which needs a real board
    except ImportError as exc:
        return None, f"lgpio not importable ({exc}); pip install 'wingguard[board]'"
    try:
        return LGPIOFactory(), ""
    except Exception as exc:  # noqa: BLE001 - whatever lgpio says about this machine
        return None, f"lgpio cannot open the GPIO chip ({exc})"


def open_wingman(scn, board, factory, *, dry: bool, rig=None):
    """Build the board's ports on ``factory``; with ``rig``, its XBee and navigation."""
    from gpiozero import DigitalOutputDevice

    from ..radio.xbee import LEADER_ADDR64
    from .fly import BoardPorts
    from .ports import HcSr04, L298N, MonotonicClock, Odometry, QuadratureEncoders, XBeeRadio

    made = []
    try:
        ranger = HcSr04(factory, board.ranger, scn.sensor.timer_tick, scn.sensor.echo_timeout)
        made.append(ranger)
        motors = L298N(factory, board.motors, dry=dry)
        made.append(motors)
        enc = QuadratureEncoders(factory, board.encoders)
        made.append(enc)
        if rig is not None:
            from .rig import RigNav

            nav = RigNav(rig)
            radio = XBeeRadio(rig.xbee.slave_path, board.radio.baud, LEADER_ADDR64, time_sync="shared")
        else:
            p = board.pose
            nav = Odometry(board.encoders.wheel_base, p.x, p.y, p.heading)
            radio = XBeeRadio(board.radio.port, board.radio.baud, board.radio.leader_addr,
                              time_sync=board.radio.time_sync, window=board.radio.sync_window)
        made.append(radio)
    except Exception:
        for dev in reversed(made):
            dev.close()
        raise
    ports = BoardPorts(ranger, radio, motors, enc, nav, MonotonicClock())
    ports.heartbeat = (DigitalOutputDevice(board.safety.heartbeat, pin_factory=factory)
                       if board.safety.heartbeat is not None else None)
    if rig is not None:
        rig.attach(radio)
    return ports


def close_ports(ports) -> None:
    for dev in (ports.motors, ports.ranger, ports.enc, ports.radio, getattr(ports, "heartbeat", None)):
        if dev is not None:
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - closing on the way out; the motors are already off
                pass


def _setup(args, role: str):
    from .board import check_serial_port, load_board

    board = load_board(args.board)
    if board.role != role:
        raise UsageError(f"{args.board}: role = {board.role!r}, but 'wingguard {'fly' if role == 'wingman' else 'lead'}' "
                         f"needs a {role} board")
    scn = load_scenario(args.scenario).with_overrides(**{"robot.wheel_base": board.encoders.wheel_base})
    if role == "wingman":  # in a chain it would broadcast for its follower: the board's XBee port only receives
        refuse_chain(scn, None, "'wingguard fly' flies the board as the one wingman behind the leader")
    if args.duration is not None and not args.duration >= scn.period:
        raise UsageError(f"--duration must be at least one period ({scn.period:g} s), got {args.duration:g}")
    factory, why = real_factory()
    if factory is None and not args.dry_run:
        raise UsageError(f"no GPIO on this machine ({why}); --dry-run runs on gpiozero's mock pin factory")
    if factory is not None:
        check_serial_port(board, str(args.board))
    return board, scn, factory, why


def _cmd_fly(args) -> int:
    from ..report.tables import format_table, run_summary_rows
    from ..sim.output import out_dir, safe_name, write_run
    from ..sim.summary import summarize
    from gpiozero.exc import GPIOZeroError

    from .fly import fly
    from .ports import RadioOpenError

    board, scn, factory, why = _setup(args, "wingman")
    rig = None
    if factory is None:
        from .rig import Rig

        rig = Rig(scn, args.seed, board, realtime=not args.lockstep)
        factory = rig.factory
        _err(f"no GPIO here ({why}): dry run on gpiozero's MockFactory pins and a pty XBee, wired to the "
             f"simulated plant ({scn.name}, seed {args.seed}, {'lockstep' if args.lockstep else 'real time'})")
    elif args.dry_run:
        _err(f"dry run on {type(factory).__name__}: sensors and XBee read, motor pins held off")
    elif args.lockstep:
        raise UsageError("--lockstep needs the mock rig (--dry-run on a machine without GPIO)")
    cycles = int(round((args.duration or scn.duration) / scn.period))
    try:  # named and checked before the drive: a drive's data must have somewhere to go
        out = out_dir(args.out, f"{safe_name(scn.name)}-{'rig-' + str(args.seed) if rig else 'board'}-fly")
    except UsageError:
        if rig is not None:
            rig.close()
        raise
    try:
        # on the rig the motor pins are mock pins that drive the simulated plant: the loop stays closed
        ports = open_wingman(scn, board, factory, dry=args.dry_run and rig is None, rig=rig)
    except (RadioOpenError, GPIOZeroError) as exc:
        if rig is not None:
            rig.close()
        what = "radio" if isinstance(exc, RadioOpenError) else "GPIO"
        raise UsageError(f"{args.board}: {what}: {exc}") from None

    def show(log) -> None:
        if not args.quiet:
            print(f"t={log.t:7.2f} s  {Mode(log.mode).name:9s}  z {log.z:6.2f} m  "
                  f"r_hat {log.r_hat:6.2f} m  duty L {log.duty_left:+.3f} R {log.duty_right:+.3f}"
                  + ("  (mock pins)" if rig is not None else "  (not driven)" if args.dry_run else ""), flush=True)

    try:
        res = fly(scn, board, ports, cycles, seed=args.seed if rig is not None else -1, realtime=not args.lockstep,
                  rig=rig, filter_name=args.filter, guard_enabled=not args.no_guard,
                  say=lambda s: print(s, file=sys.stderr, flush=True), echo_duty=show,
                  watchdog=30.0 if args.lockstep else None)  # lockstep: wall time is not the clock
    finally:
        close_ports(ports)
        if rig is not None:
            rig.close()
    rec = res.record
    if len(rec.data["t"]) == 0:
        _err(f"fly: {res.outcome}: {res.message}; no cycle completed, no run directory written")
        return res.exit_code or 1
    summary = summarize(rec)
    write_run(rec, summary, out, plots=rig is not None and not args.no_plots)  # the truth plots need the rig's truth
    if not args.no_plots:
        from .plots import plot_drive

        plot_drive(rec, out)
    b = res.board
    rows = run_summary_rows(summary, scn, rec) if rig is not None else []
    rows += [["board", f"{board.name} ({'dry run, ' if args.dry_run else ''}{'mock rig' if rig else type(factory).__name__})"],
             ["outcome", f"{res.outcome}" + (f": {res.message}" if res.message else "")],
             ["cycles / overruns", f"{b['cycles']} / {b['wall_overruns']}"],
             ["cycle start lateness p50 / p99 / max",
              " / ".join("N/A" if b["start_late_ms"][k] is None else f"{b['start_late_ms'][k]:.3f}"
                         for k in ("p50", "p99", "max")) + " ms"],
             ["echoes / pings", f"{b['ranger']['echoes']} / {b['ranger']['pings']}"],
             ["xbee frames (from leader)", f"{b['xbee']['frames']} ({b['xbee']['from_leader']})"]]
    print(format_table(["fly", "result"], rows))
    print(f"wrote {out}/ (timeseries.csv, summary.json, events.log"
          f"{'' if args.no_plots else ', drive.png' + (', separation.png, estimates.png, paths.png' if rig else '')})")
    return res.exit_code


def _cmd_lead(args) -> int:
    import time

    from .fly import lead
    from .ports import L298N, Odometry, QuadratureEncoders, RadioOpenError, XBeeRadio

    board, scn, factory, why = _setup(args, "leader")
    xbee = None
    if factory is None:
        from .rig import FakeXBee, RigFactory

        factory = RigFactory()
        xbee = FakeXBee()
        port = xbee.slave_path
        _err(f"no GPIO here ({why}): dry run on gpiozero's MockFactory (wheels read 0 m/s), "
             f"broadcasting into a pty XBee")
    else:
        port = board.radio.port
        if args.dry_run:
            _err(f"dry run on {type(factory).__name__}: encoders and XBee live, motor pins held off")
    from gpiozero import DigitalOutputDevice

    motors = L298N(factory, board.motors, dry=args.dry_run)
    enc = QuadratureEncoders(factory, board.encoders)
    hb = DigitalOutputDevice(board.safety.heartbeat, pin_factory=factory) if board.safety.heartbeat is not None else None
    p = board.pose
    nav = Odometry(board.encoders.wheel_base, p.x, p.y, p.heading)
    try:
        radio = XBeeRadio(port, board.radio.baud, board.radio.leader_addr)
    except RadioOpenError as exc:
        motors.close()
        raise UsageError(f"{args.board}: radio: {exc}") from None
    cycles = int(round((args.duration or scn.duration) / scn.period))
    shown = [0.0]

    def on_send(st, payload) -> None:
        if not args.quiet and st.t >= shown[0]:
            shown[0] = st.t + 1.0
            print(f"t={st.t:7.2f} s  seq {st.seq:5d}  v {st.speed:5.2f} m/s  a_cmd {st.accel_cmd:+.2f} m/s^2  "
                  f"maneuver {st.maneuver}  ({len(payload)} B)", flush=True)

    try:
        rep = lead(scn, board, motors, enc, nav, radio, cycles, say=lambda s: print(s, file=sys.stderr, flush=True),
                   on_send=on_send, heartbeat=hb)
    finally:
        time.sleep(0.05)
        radio.close()
        motors.close()
        enc.close()
        if xbee is not None:
            print(f"lead: the pty XBee received {xbee.transmits} Transmit Requests", file=sys.stderr)
            xbee.close()
    print(f"lead: {rep['outcome']}: {rep['broadcasts']} broadcasts in {rep['cycles']} cycles")
    return 0 if rep["outcome"] == "complete" else (130 if rep["outcome"] == "interrupted" else 1)


def add_commands(sub) -> None:
    """Register ``fly`` and ``lead``."""
    for name, role, func, helptext in (
            ("fly", "wingman", _cmd_fly, "the wingman firmware on a board's GPIO and XBee, in real time"),
            ("lead", "leader", _cmd_lead, "a leader on a board: its scenario script, broadcasting state and intent")):
        p = sub.add_parser(name, help=helptext, description=helptext + ". Wiring and BOARD.toml: docs/hardware.md.")
        p.add_argument("scenario", nargs="?", default="paper",
                       help="shipped name or TOML path: the firmware's configuration (default: paper)")
        p.add_argument("--board", required=True, metavar="BOARD.toml", help="pins, serial port, wheels (examples/board.toml)")
        p.add_argument("--dry-run", action="store_true",
                       help="run the cycle and print the duties without driving a motor pin "
                            "(no GPIO: gpiozero's mock pins, driven by the simulated plant)")
        p.add_argument("--duration", type=float, help="override the scenario duration, s")
        p.add_argument("--quiet", action="store_true", help="no line per cycle")
        if name == "fly":
            p.add_argument("--seed", type=SEED, default=0, help="seed of the simulated plant, >= 0 (mock rig only)")
            p.add_argument("--lockstep", action="store_true",
                           help="mock rig only: step the plant cycle by cycle instead of in real time")
            p.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>-board-fly/)")
            p.add_argument("--filter", metavar="NAME", help="estimator in the loop (default: the scenario's)")
            p.add_argument("--no-guard", action="store_true", help="formation keeping only")
            p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
        p.set_defaults(func=func)
