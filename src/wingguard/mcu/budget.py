"""The cycle's timing and memory budget on the C8051F015, from s51's counts.

Two passes over the same vectors: the first counts every cycle's phases
(instructions and classic clocks), the second repeats the run with
per-address execution profiles of chosen cycles (the worst cycle of each
phase and of each design path, plus an even sample) for the CIP-51
estimate of :mod:`.cip51`. s51 is deterministic, so the second pass must
reproduce the first pass's counts exactly; that is checked, and it is the
reproducibility test of the figures.

Time: classic 8051 = clocks / f (s51 counts 12 clocks per machine cycle);
CIP-51 = per-opcode clocks of the executed trace / f, f = 22.1184 MHz (the crystal). The
CIP-51 maximum of a row is that of its classic-worst cycle, decoded
exactly (conditional branches all taken: the upper bound); the CIP-51 mean
is the classic mean divided by the row's classic/CIP-51 clock ratio over
the profiled cycles.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..config import Scenario
from .build import DEFAULT_MODEL, Image, build_image
from .cip51 import CIP51_CLK, CONDITIONAL, cip51_clocks, decode
from .params import firmware_params
from .sim import SEGMENTS, SimRun, run_on_s51
from .vectors import CycleVectors, make_vectors

__all__ = ["PHASE_ROWS", "DESIGN_ROWS", "Row", "Budget", "measure_budget", "format_budget",
           "FirmwareBudget", "measure_firmware_budget", "format_firmware_budget"]

PHASE_ROWS = ("aids", "bearing", "predict", "update", "layer", "guard", "autopilot", "mix")
# the cyclic executive's paths: which phases each one runs
DESIGN_ROWS = {
    "echo -> duties: update+guard+autopilot+mix": ("update", "guard", "autopilot", "mix"),
    "before the echo: aids+bearing": ("aids", "bearing"),
    "after the duties: layer+predict": ("layer", "predict"),
    "whole cycle: all eight phases": PHASE_ROWS,
}
PERIOD_BUDGET_MS = 100.0


@dataclass
class Row:
    """One row of the budget: a phase or a sum of phases, over all cycles."""

    name: str
    phases: tuple[str, ...]
    inst_mean: float
    inst_max: int
    mc_mean: float              # classic machine cycles (12 clocks)
    mc_max: int
    classic_ms_mean: float
    classic_ms_max: float
    cip_ms_mean: float
    cip_ms_max: float           # upper bound (branches taken) at the classic-worst cycle
    cip_ms_max_low: float       # lower bound at the same cycle
    worst_cycle: int
    ratio: float                # classic clocks / CIP-51 clocks (upper bound), profiled cycles


@dataclass
class Budget:
    """Everything ``wingguard mcu-budget`` prints."""

    scenario: str
    filter_name: str
    seed: int
    cycles: int
    model: str
    clock_hz: float
    rows: list[Row]
    design_rows: list[Row]
    echo_range: float           # m
    echo_ms: float              # echo time at echo_range
    echo_timeout_ms: float
    critical_no_echo_ms_max: float  # CIP-51 critical path on cycles without a range measurement
    critical_no_echo_classic_ms_max: float
    memory: dict[str, int]
    limits: dict[str, int]
    profiled: list[int]
    reproducible: bool
    boot_classic_ms: float
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> str:
        """The budget as JSON."""
        return json.dumps(asdict(self), indent=2)


def _ms(clocks: float, f: float) -> float:
    return 1e3 * clocks / f


CRITICAL = DESIGN_ROWS[next(iter(DESIGN_ROWS))]


def _worst_without_echo(run: SimRun, vec: CycleVectors) -> int | None:
    """The cycle without a range measurement whose critical path is longest."""
    no_z = np.flatnonzero(np.isnan(vec.stream.z))
    if not len(no_z):
        return None
    idx = [SEGMENTS.index(p) for p in CRITICAL]
    return int(no_z[np.argmax(run.clks[no_z][:, idx].sum(axis=1))])


def _profile_set(run: SimRun, vec: CycleVectors, sample: int) -> list[int]:
    n = len(run)
    picks = set(np.linspace(0, n - 1, num=min(sample, n), dtype=int).tolist()) if sample > 0 else set()
    for phases in [(p,) for p in PHASE_ROWS] + list(DESIGN_ROWS.values()):
        idx = [SEGMENTS.index(p) for p in phases]
        picks.add(int(np.argmax(run.clks[:, idx].sum(axis=1))))
    k = _worst_without_echo(run, vec)
    if k is not None:
        picks.add(k)
    return sorted(picks)


def measure_budget(scn: Scenario, filter_name: str = "akf-radio", seed: int = 0, cycles: int = 300,
                   sample: int = 8, model: str = DEFAULT_MODEL, image: Image | None = None,
                   vec: CycleVectors | None = None) -> Budget:
    """Run the firmware on s51 over ``cycles`` cycles of the scenario stream and budget it.

    Parameters
    ----------
    scn : Scenario
        Scenario (its stream is the input; its echo geometry the budget).
    filter_name : str
        ``akf-radio`` or ``akf``.
    seed : int
        Stream seed.
    cycles : int
        Cycles to simulate.
    sample : int
        Evenly spaced cycles to profile for the CIP-51 ratio, besides the worst ones.
    model : str
        SDCC memory model.
    """
    params = firmware_params(scn, filter_name)
    img = image or build_image(params, model=model)
    vec = vec or make_vectors(scn, seed, cycles)
    f = img.memory.limits.clock_hz
    first = run_on_s51(img, vec)
    picks = _profile_set(first, vec, sample)
    second = run_on_s51(img, vec, profile=set(picks))
    reproducible = bool(np.array_equal(first.inst, second.inst) and np.array_equal(first.clks, second.clks))
    # exact CIP-51 clocks of every profiled segment (upper, lower), checked against s51's counters
    cip_hi = np.full(first.clks.shape, -1, dtype=np.int64)
    cip_lo = np.full(first.clks.shape, -1, dtype=np.int64)
    for (k, seg), counts in second.profiles.items():
        tr = decode(img.code_bytes, counts, img.code_data)
        j = SEGMENTS.index(seg)
        if tr.instructions != second.inst[k, j] or 12 * tr.classic_machine_cycles != second.clks[k, j]:
            raise RuntimeError(f"trace of cycle {k} {seg} does not match s51's counters "
                               f"({tr.instructions} vs {second.inst[k, j]} instructions)")
        cip_lo[k, j], cip_hi[k, j] = cip51_clocks(tr)

    def row(name: str, phases: tuple[str, ...]) -> Row:
        idx = [SEGMENTS.index(p) for p in phases]
        inst = first.inst[:, idx].sum(axis=1)
        clk = first.clks[:, idx].sum(axis=1)
        worst = int(np.argmax(clk))
        hi, lo = cip_hi[:, idx], cip_lo[:, idx]
        prof = np.all(hi >= 0, axis=1)
        ratio = float(clk[prof].sum() / hi[prof].sum(axis=1).sum())
        return Row(name, phases, float(inst.mean()), int(inst.max()), float(clk.mean() / 12), int(clk.max() // 12),
                   _ms(clk.mean(), f), _ms(clk.max(), f), _ms(clk.mean() / ratio, f),
                   _ms(hi[worst].sum(), f), _ms(lo[worst].sum(), f), worst, ratio)

    rows = [row(p, (p,)) for p in PHASE_ROWS]
    design = [row(name, phases) for name, phases in DESIGN_ROWS.items()]
    # the critical path when the ranger timed out (no echo: only the speed update runs)
    idx = [SEGMENTS.index(p) for p in CRITICAL]
    k_ne = _worst_without_echo(first, vec)
    no_echo_classic = float(first.clks[k_ne, idx].sum()) if k_ne is not None else math.nan
    no_echo_cip = float(cip_hi[k_ne, idx].sum()) if k_ne is not None else math.nan
    c_air = 331.3 + 0.606 * scn.sensor.air_temperature
    D = scn.desired_separation
    mem = img.memory
    lim = mem.limits
    notes = []
    if not reproducible:
        notes.append("WARNING: the profiled re-run did not reproduce the first run's counts")
    return Budget(
        scenario=scn.name, filter_name=filter_name, seed=seed, cycles=len(vec), model=img.model, clock_hz=f,
        rows=rows, design_rows=design, echo_range=D, echo_ms=1e3 * 2 * D / c_air,
        echo_timeout_ms=1e3 * scn.sensor.echo_timeout,
        critical_no_echo_ms_max=_ms(no_echo_cip, f), critical_no_echo_classic_ms_max=_ms(no_echo_classic, f),
        memory={"code": mem.code, "xram": mem.xram, "iram_static": mem.iram_static,
                "iram_peak": mem.iram_peak(first.max_sp), "max_sp": first.max_sp},
        limits={"code": lim.code, "xram": lim.xram, "iram": lim.iram},
        profiled=picks, reproducible=reproducible, boot_classic_ms=_ms(first.boot_clks, f), notes=notes,
    )


def _fits(ms: float, budget: float) -> str:
    if not math.isfinite(ms):
        return "n/a"
    return f"fits ({budget - ms:.1f} ms spare)" if ms <= budget else f"OVER by {ms - budget:.1f} ms"


def format_budget(b: Budget) -> str:
    """The budget as the table ``wingguard mcu-budget`` prints."""
    mhz = b.clock_hz / 1e6
    out = [f"8051 budget: scenario {b.scenario}, filter {b.filter_name}, seed {b.seed}, {b.cycles} cycles on s51, "
           f"SDCC {b.model}, {mhz:g} MHz",
           "classic = 12-clock 8051 as s51 simulates it; CIP-51 = per-opcode clocks of the executed trace "
           "(conditional branches taken; mean via the classic/CIP-51 ratio of the profiled cycles)",
           ""]
    hdr = ["phase", "instructions mean / max", "machine cycles mean / max", "classic ms mean / max",
           "CIP-51 ms mean / max"]

    def line(r: Row) -> list[str]:
        return [r.name, f"{r.inst_mean:,.0f} / {r.inst_max:,}", f"{r.mc_mean:,.0f} / {r.mc_max:,}",
                f"{r.classic_ms_mean:.2f} / {r.classic_ms_max:.2f}", f"{r.cip_ms_mean:.3f} / {r.cip_ms_max:.3f}"]

    body = [line(r) for r in b.rows]
    body.append(["-" * 10] + [""] * 4)
    body += [line(r) for r in b.design_rows]
    widths = [max(len(h), *(len(row[i]) for row in body)) for i, h in enumerate(hdr)]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    out += [fmt(hdr), fmt(["-" * w for w in widths])] + [fmt(r) if r[0] != "-" * 10 else "" for r in body]
    crit, pre, post, seq = b.design_rows
    left = PERIOD_BUDGET_MS - b.echo_ms
    left_to = PERIOD_BUDGET_MS - b.echo_timeout_ms

    def path(label: str, classic: float, cip: float, budget: float) -> str:
        return (f"  {label:44s} classic {classic:6.2f} ms {_fits(classic, budget):22s} "
                f"CIP-51 {cip:5.2f} ms {_fits(cip, budget)}")

    out += ["",
            f"Budget: period T = {PERIOD_BUDGET_MS:g} ms; the duties must be out before it ends. Echo at the "
            f"desired separation {b.echo_range:g} m: {b.echo_ms:.1f} ms, leaving {left:.1f} ms.",
            path("whole cycle's CPU time within T", seq.classic_ms_max, seq.cip_ms_max, PERIOD_BUDGET_MS),
            path("paper's order, all of it after the echo", seq.classic_ms_max, seq.cip_ms_max, left),
            path("split: echo -> duties", crit.classic_ms_max, crit.cip_ms_max, left),
            path("split: aids+bearing inside the echo wait", pre.classic_ms_max, pre.cip_ms_max, b.echo_ms),
            f"  {'split: layer+predict after the duties':44s} classic {post.classic_ms_max:6.2f} ms "
            f"{_fits(post.classic_ms_max, left - crit.classic_ms_max):22s} CIP-51 {post.cip_ms_max:5.2f} ms "
            f"{_fits(post.cip_ms_max, left - crit.cip_ms_max)} (else it runs on into the next echo wait)",
            f"  no echo: the {b.echo_timeout_ms:.0f} ms timeout leaves {left_to:.1f} ms; echo -> duties with the speed "
            f"update only: classic {b.critical_no_echo_classic_ms_max:.2f} ms {_fits(b.critical_no_echo_classic_ms_max, left_to)}; "
            f"CIP-51 {b.critical_no_echo_ms_max:.2f} ms {_fits(b.critical_no_echo_ms_max, left_to)}",
            ""]
    m, lim = b.memory, b.limits
    pct = lambda a, c: f"{100.0 * a / c:.0f}%"
    out += [f"Memory (C8051F015): flash {m['code']:,} / {lim['code']:,} B ({pct(m['code'], lim['code'])}); "
            f"XRAM {m['xram']:,} / {lim['xram']:,} B ({pct(m['xram'], lim['xram'])}); "
            f"internal RAM {m['iram_peak']} / {lim['iram']} B at the deepest stack "
            f"(SP max {m['max_sp']:#04x}; {m['iram_static']} B static)",
            f"CIP-51 profiled cycles: {', '.join(map(str, b.profiled))}; counts reproduced exactly by the second run: "
            f"{'yes' if b.reproducible else 'NO'}; start-up (C runtime + init) {b.boot_classic_ms:.2f} ms classic"]
    out += b.notes
    return "\n".join(out)


# ---------------------------------------------------------------------------
# The flight image's budget: its own paths, interrupts included, at both clocks
# ---------------------------------------------------------------------------

FW_PATHS = {  # name -> (from mark, to mark, cycles: the firmware's path)
    "echo -> duties (aids .. mix, log)": ("ECHO", "OUTPUT", "echo"),
    "no echo: timeout -> duties": ("ECHO", "OUTPUT", "ahead"),
    "no echo: branch computed ahead": ("AHEAD", "WAIT2", "ahead"),
    "background in the echo wait (layer + predict)": ("LAYER", "WAIT", "any"),
}


@dataclass
class FirmwareBudget:
    """CIP-51 estimates of the flight image's paths from s51 traces (interrupts included)."""

    scenario: str
    baud: int
    cycles: int
    echo_cycles: int
    noecho_cycles: int
    rows: dict            # path -> {"classic_mc_max", "cip_clk_max", "cip_clk_mean", "worst_cycle"}
    memory: dict          # flash/xram/iram use and per-module flash
    uart_bytes: int
    frames_ok: int
    status: dict
    ahead_ms: dict        # clock -> WG_AHEAD_MS of that build

    def ms(self, clk: float, sysclk: float) -> float:
        return 1e3 * clk / sysclk


def _uart_load(vec: CycleVectors, baud: int, cycles: int) -> bytes:
    """Leader frames back to back (the saturated line: the worst interrupt load), each stamped
    5 ms before it completes on the wire, with the stream's leader states."""
    from ..radio.xbee import receive_packet_frame
    import binascii
    import struct as _st

    byte_s = 10.0 / baud
    out, t_wire, seq = bytearray(), -0.0049, 0  # the firmware's t = 0 is ~4.9 ms after reset
    end = cycles * vec.period_ms / 1000.0
    while t_wire < end:
        k = min(len(vec) - 1, max(0, int(t_wire * 1000 // vec.period_ms)))
        L = next((vec.leader[j] for j in range(k, -1, -1) if vec.leader[j] is not None), None)
        x, y, h, v, a = (L.x, L.y, L.heading, L.speed, L.accel_cmd) if L else (15.0, 0.0, 0.0, 2.0, 0.0)
        body = _st.pack("<IfffffBH", 0, x, y, h, v, a, 0, seq & 0xFFFF)
        n = len(receive_packet_frame(body + b"\0\0"))
        stamp = max(0, int((t_wire + n * byte_s - 0.005) * 1000))
        body = _st.pack("<IfffffBH", stamp, x, y, h, v, a, 0, seq & 0xFFFF)
        frame = receive_packet_frame(body + _st.pack("<H", binascii.crc_hqx(body, 0xFFFF)))
        out += frame
        t_wire += len(frame) * byte_s
        seq += 1
    return bytes(out)


def _uart_period(vec: CycleVectors, baud: int, cycles: int, offset_s: float = 0.0005) -> bytes:
    """The leader's frames as the simulation (and the PIL) sends them: one per period, stamped on the period
    grid (k T ms), its first byte ``offset_s`` after the chip's cycle start; zero bytes between (garbage to the
    parser: the UART interrupt load of the saturated line, one frame a period)."""
    from ..radio.xbee import receive_packet_frame
    import binascii
    import struct as _st

    byte_s, out, t_wire = 10.0 / baud, bytearray(), -0.0049  # the firmware's t = 0 is ~4.9 ms after reset
    for k in range(cycles):
        L = vec.leader[min(k, len(vec) - 1)]
        x, y, h, v, a = (L.x, L.y, L.heading, L.speed, L.accel_cmd) if L else (15.0, 0.0, 0.0, 2.0, 0.0)
        body = _st.pack("<IfffffBH", k * vec.period_ms, x, y, h, v, a, 0, k & 0xFFFF)
        frame = receive_packet_frame(body + _st.pack("<H", binascii.crc_hqx(body, 0xFFFF)))
        while t_wire + byte_s <= k * vec.period_ms / 1000.0 + offset_s:
            out.append(0)
            t_wire += byte_s
        out += frame
        t_wire += len(frame) * byte_s
    return bytes(out)


def function_clocks(img: Image, counts: np.ndarray) -> list[tuple[str, int, int]]:
    """(function, CIP-51 clocks, entries) of a segment's per-address fetch counts, largest first: each
    executed instruction's clocks (conditional branches taken) charged to the code label at or before it
    (the C functions, static ones included, from the modules' listings; library routines from the map)."""
    import bisect
    import re

    labels = set()
    for rst in img.map.parent.glob("*.rst"):  # SDCC's listing: "; function NAME", then the entry label _NAME:
        for m in re.finditer(r";\s+function\s+(\w+)\s*\n(?:.*\n){0,2}?\s+([0-9A-F]{6})\s+\d+\s+_\1::?\s*$",
                             rst.read_text(), re.M):
            labels.add((int(m.group(2), 16), m.group(1)))
    for m in re.finditer(r"^C:\s+([0-9A-F]{8})\s+(\S+)\s+\S+", img.map.read_text(), re.M):
        if not m.group(2).startswith(("l_", "s_")):
            labels.add((int(m.group(1), 16), m.group(2).lstrip("_")))
    labels = sorted(labels)
    addrs = [a for a, _ in labels]
    tr = decode(img.code_bytes, counts, img.code_data)
    clk = tr.count * CIP51_CLK[tr.opcode] + np.where(CONDITIONAL[tr.opcode], tr.count, 0)
    entry = dict(labels)
    per: dict[str, list[int]] = {}
    for a, c, n in zip(tr.addr.tolist(), clk.tolist(), tr.count.tolist()):
        i = bisect.bisect_right(addrs, a) - 1
        name = labels[i][1] if i >= 0 else "?"
        row = per.setdefault(name, [0, 0])
        row[0] += c
        if a in entry:
            row[1] = n
    return sorted(((k, v[0], v[1]) for k, v in per.items()), key=lambda r: -r[1])


def measure_firmware_budget(scn: Scenario, filter_name: str = "akf-radio", seed: int = 0, cycles: int = 60,
                            baud: int | None = None, model: str = DEFAULT_MODEL, progress=None,
                            uart: str = "saturated", functions: int = 0) -> FirmwareBudget:
    """Run the flashable image (22.1184 MHz build) open loop on s51 with the stream's echoes
    (NaN = no echo), its nav and odometry in the mailbox and the UART ``uart``: "saturated", leader frames
    back to back, or "period", one a period on the grid (:func:`_uart_period`); profile the worst cycles of
    each path and decode them on the CIP-51 table (and, with ``functions``, the largest functions of each)."""
    from .pinmap import ENC_M_PER_COUNT
    from .sim import FW_COLUMNS, run_firmware
    from ..acoustics import speed_of_sound

    baud = baud or scn.radio.baud
    scn_b = scn.with_overrides(**{"radio.baud": baud}) if baud != scn.radio.baud else scn
    img = build_image(firmware_params(scn_b, filter_name), model=model, target="firmware")
    vec = make_vectors(scn, seed, cycles)
    c = speed_of_sound(scn.sensor.air_temperature)
    sysclk = 22_118_400
    echoes, mbox = [], []
    cl = cr = 0.0
    for k in range(len(vec)):
        z = vec.stream.z[k]
        echoes.append(None if z != z else round(2.0 * float(z) / c * sysclk))
        x, y, hd, sp, _, _ = (float(v) for v in vec.nav[k])
        cl += sp * scn.period / ENC_M_PER_COUNT
        cr += sp * scn.period / ENC_M_PER_COUNT
        mbox.append((k & 0xFF, x, y, hd, _wrap16(round(cl)),
                     _wrap16(round(cr))))
    ahead_s = int(img.params.defines["WG_AHEAD_MS"]) / 1000.0
    clipped = 0
    # echoes after the compute-ahead point are not scripted: clip them to 1.5 ms before it (a cycle can start up
    # to ~1 ms after its tick, when the idle loop's last parse completes a frame, CRC included, across the tick;
    # the point is then that much nearer the trigger: with 0.4 ms the calibrated image's cycle 1 raced it)
    for k, e in enumerate(echoes):
        if e is not None and e / sysclk > ahead_s - 1.5e-3:
            echoes[k] = round((ahead_s - 1.5e-3) * sysclk)
            clipped += 1
    if uart not in ("saturated", "period"):
        raise ValueError(f"uart must be 'saturated' or 'period', got {uart!r}")
    uart_mode = uart
    uart = _uart_load(vec, baud, len(vec)) if uart_mode == "saturated" else _uart_period(vec, baud, len(vec))
    first = run_firmware(img, echoes, mbox=mbox, uart=uart)
    col = {m: i for i, m in enumerate(FW_COLUMNS)}
    pools = {"echo": [k for k in range(4, len(vec)) if first.paths[k] == "echo"],
             "ahead": [k for k in range(4, len(vec)) if first.paths[k] == "ahead"],
             "any": list(range(4, len(vec)))}
    picks: dict[str, list[int]] = {}
    for name, (a, b, pool) in FW_PATHS.items():
        d = first.marks[:, col[b]] - first.marks[:, col[a]]
        if pools[pool]:
            picks[name] = sorted(pools[pool], key=lambda k: -d[k])[:2]
    sample = set(range(4, len(vec), max(1, len(vec) // 6)))
    profile = set(k for ks in picks.values() for k in ks) | sample
    second = run_firmware(img, echoes, mbox=mbox, uart=uart, profile=profile)
    if not np.array_equal(first.marks, second.marks):
        raise RuntimeError("s51 did not reproduce the firmware run exactly with profiling on")
    rows = {}
    for name, ks in picks.items():
        a, b, pool = FW_PATHS[name]
        best, ratios = None, []
        for k in profile:
            if (k, a) in second.profiles and (k, b) in second.profiles:
                counts = second.profiles[(k, b)] - second.profiles[(k, a)]
                lo, hi = cip51_clocks(decode(img.code_bytes, counts, img.code_data))
                mc = (second.marks[k, col[b]] - second.marks[k, col[a]]) / 12
                if hi > 0:
                    ratios.append(mc / hi)
                if k in ks and (best is None or hi > best[1]):
                    best = (k, hi, mc)
        d = (first.marks[:, col[b]] - first.marks[:, col[a]]) / 12
        ratio = float(np.mean(ratios)) if ratios else float("nan")
        rows[name] = {"worst_cycle": best[0], "classic_mc_max": float(best[2]), "cip_clk_max": float(best[1]),
                      "cip_clk_mean": float(np.mean(d[pools[pool]]) / ratio), "ratio": ratio,
                      "cycles": len(pools[pool])}
        if functions:
            k = best[0]
            rows[name]["functions"] = function_clocks(img, second.profiles[(k, b)] - second.profiles[(k, a)])[:functions]
    # the echo's fall (scripted: half a machine cycle after the TRIGGER stop, then its width) to the ECHO mark:
    # the wait loop's latency (one parse, or one step of what it computes ahead), s51 time
    late = [(first.marks[k, col["ECHO"]] - first.marks[k, col["TRIGGER"]]) / 12 - (0.5 + echoes[k])
            for k in pools["echo"]]
    with_echo, no_echo = pools["echo"], pools["ahead"]
    m = img.memory
    memory = {"flash": m.code, "flash_limit": m.limits.code, "xram": m.xram, "xram_records": 0x800 - 0x600,
              "iram_static": m.iram_static, "modules": _module_flash(img)}
    ahead = {clk: firmware_params(scn_b, filter_name, clock=clk).defines["WG_AHEAD_MS"] for clk in ("22.1184M", "16M")}
    memory["clipped_echoes"] = clipped
    memory["uart"] = uart_mode
    memory["echo_mark_latency_mc_max"] = float(max(late)) if late else float("nan")
    return FirmwareBudget(scn.name, baud, len(vec), len(with_echo), len(no_echo), rows, memory, len(uart),
                          second.status["frames_ok"], second.status, ahead)


def _wrap16(v: int) -> int:
    v &= 0xFFFF
    return v - 0x10000 if v & 0x8000 else v


def _module_flash(img: Image) -> dict[str, int]:
    """Flash bytes per module: the sizes of each object's CSEG/CONST in the linker map."""
    import re

    text = img.map.read_text()
    sizes: dict[str, int] = {}
    syms = sorted({(int(a, 16), mod) for a, mod in re.findall(r"^C:\s+([0-9A-F]{8})\s+\w+\s+(\S+)", text, re.M)})
    for (a, mod), (b, _) in zip(syms, syms[1:]):
        sizes[mod] = sizes.get(mod, 0) + (b - a)
    if syms:
        last_a, last_mod = syms[-1]
        sizes[last_mod] = sizes.get(last_mod, 0) + max(0, img.memory.code - last_a)
    return dict(sorted(sizes.items(), key=lambda kv: -kv[1]))


def format_firmware_budget(fb: FirmwareBudget) -> str:
    """The flight image's paths at 22.1184 MHz (crystal) and 16 MHz (internal), and its memory."""
    T = 100.0
    echo15 = 2 * 15.0 / 343.4 * 1e3
    lead = {f: 98.0 - int(fb.ahead_ms[f]) for f in fb.ahead_ms}
    out = [f"flight image, {fb.scenario}: {fb.cycles} cycles on s51 ({fb.echo_cycles} with an echo, "
           f"{fb.noecho_cycles} without), UART saturated at {fb.baud} Bd ({fb.uart_bytes} bytes, "
           f"{fb.frames_ok} frames received), interrupts included; CIP-51 clocks from the executed trace "
           "(branches taken: upper bound), worst cycle of each path; "
           f"{fb.memory.get('clipped_echoes', 0)} echoes longer than the compute-ahead point "
           f"({fb.ahead_ms['22.1184M']} ms) clipped to it (not scripted)"
           + ("; leader frames one a period on the grid (zero bytes between)" if fb.memory.get("uart") == "period"
              else ""),
           f"{'path':48s} {'CIP-51 clocks max (mean)':>26s} {'22.1184 MHz':>12s} {'16 MHz':>9s}  must fit in"]
    for name, r in fb.rows.items():
        a, b = fb.ms(r["cip_clk_max"], 22_118_400), fb.ms(r["cip_clk_max"], 16e6)
        if name.startswith("echo"):
            lims = (("the time after an echo at 15 m", T - echo15),) * 2
        elif name.startswith("no echo: timeout"):
            lims = (("the 2 ms after the 98 ms timeout", T - 98.0),) * 2
        elif name.startswith("no echo: branch"):
            lims = (("its lead before the timeout", lead["22.1184M"]), ("its lead before the timeout", lead["16M"]))
        else:
            lims = (("the echo wait at 15 m", echo15),) * 2
        verdict = lambda v, lim: "fits" if v <= lim else f"OVER by {v - lim:.2f} ms"
        out.append(f"{name:48s} {r['cip_clk_max']:>12,.0f} ({r['cip_clk_mean']:>9,.0f}) {a:>9.3f} ms {b:>6.3f} ms  "
                   f"{lims[0][0]} ({lims[0][1]:.1f} / {lims[1][1]:.1f} ms): {verdict(a, lims[0][1])} / "
                   f"{verdict(b, lims[1][1])}")
        for fn, clk, n in r.get("functions", ()):
            out.append(f"    {fn:40s} {clk:>9,} clocks ({100.0 * clk / r['cip_clk_max']:4.1f} %), {n} entries")
    mem = fb.memory
    if math.isfinite(mem.get("echo_mark_latency_mc_max", math.nan)):
        out.append(f"the echo's fall to the ECHO mark (the wait loop's latency), s51 time: at most "
                   f"{mem['echo_mark_latency_mc_max']:,.0f} SYSCLK cycles "
                   f"({1e3 * mem['echo_mark_latency_mc_max'] / 22_118_400:.3f} ms)")
    out.append(f"flash {mem['flash']:,} B of {mem['flash_limit']:,} B ({mem['flash_limit'] - mem['flash']:,} B free); "
               f"XRAM {mem['xram']} B linked + 512 B fixed records (ring, mailbox, status, log) of 2,048 B; "
               f"internal RAM {mem['iram_static']} B static + stack")
    out.append("flash per module: " + ", ".join(f"{k} {v:,}" for k, v in mem["modules"].items()))
    return "\n".join(out)
