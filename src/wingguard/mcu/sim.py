"""Run the firmware image on s51 (ucsim's 8051 simulator), cycle by cycle.

How vectors go in and results come out: the harness (``firmware/c/sim_main.c``)
writes a phase id to port P2 at every phase boundary. The driver sets an
event breakpoint on writes to P2 (``break sfr w 0xa0``), so s51 stops at
each mark; at the ``WAIT`` mark it pokes the next cycle's ``wg_in_t`` into
XRAM (``set mem xram``) and dumps the previous cycle's ``wg_out_t``
(``dump /h xram``); at every stop it reads the simulator's own counters
(``state``: instructions executed and clock ticks since reset). The whole
session is one command script, generated up front (the inputs do not
depend on the outputs) and run with s51's ``exec``, and one pass over its
output.

The counts are the simulator's, for a classic 12-clock 8051 (one machine
cycle = 12 clocks): exact and deterministic. For the CIP-51 estimate the
session can also dump, at the stops of chosen cycles, s51's per-address
read counters of the code memory (``statistic rom``), whose differences
are the executed instruction trace of each phase (see :mod:`.cip51`).
"""

from __future__ import annotations

import re
import struct
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UsageError
from .build import PHASE_PORT, Image, require_tools
from .vectors import IN_SIZE, CycleVectors, pack_input

__all__ = ["PHASES", "SEGMENTS", "OUT_FIELDS", "SimRun", "run_on_s51"]

# phase marks of firmware/c/wg.h, in the order one cycle writes them; the code
# between a mark and the next one is that mark's segment
SEGMENTS = ("wait", "aids", "bearing", "update", "guard", "autopilot", "mix", "output", "layer", "predict")
MARKS = {0x10 + i: name for i, name in enumerate(SEGMENTS)}
PHASES = ("aids", "bearing", "predict", "update", "layer", "guard", "autopilot", "mix")  # the firmware's compute
OVERHEAD = ("wait", "output")  # harness loop and bookkeeping

OUT_FIELDS = ("r", "u", "a", "var_r", "v", "w", "vl", "vr", "dl", "dr", "aid_c", "aid_zu", "q_scale",
              "valid", "mode", "event", "rejected", "aid_fresh", "rejected_u", "k", "aid_c_out", "aid_ru")
OUT_FORMAT = "<13f6BI2f"  # wg_out_t
OUT_SIZE = struct.calcsize(OUT_FORMAT)

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_STOP = re.compile(rf"Event `write' at sfr\[{PHASE_PORT:#x}\]:(?:(?!\nF 0x).)*?<P2>,#0x([0-9a-fA-F]{{2}})", re.S)
_INST = re.compile(r"Inst= (\d+) Fetch= (\d+)")
_CLKS = re.compile(r"Total time since last reset= \S+ sec \((\d+) clks\)")
_MAXSP = re.compile(r"Max value of stack pointer= 0x([0-9a-fA-F]+)")
_STAT = re.compile(r"^rom\[0x([0-9a-f]+)\] writes=\s*\d+ \(\s*[\d.]+%\) reads=\s*(\d+)", re.M)
_HEXROW = re.compile(r"^0x([0-9a-f]{4,})((?: [0-9a-f]{2}){1,8})", re.M)  # 8 bytes a row, then the text column


@dataclass
class SimRun:
    """What one s51 session measured.

    Attributes
    ----------
    outputs : dict of str to ndarray
        ``wg_out_t`` fields per cycle.
    inst, clks : ndarray, shape (cycles, len(SEGMENTS))
        Instructions and clock ticks (12 per machine cycle) of each segment.
    max_sp : int
        Deepest stack pointer over the session.
    boot_inst, boot_clks : int
        Start-up (C runtime + ``wg_init``) to the first mark.
    profiles : dict of (cycle, segment) to ndarray
        Per-address code-read counts of each profiled segment.
    """

    outputs: dict[str, np.ndarray]
    inst: np.ndarray
    clks: np.ndarray
    max_sp: int
    boot_inst: int
    boot_clks: int
    profiles: dict[tuple[int, str], np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.inst.shape[0]

    def segment(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(instructions, clocks) per cycle of one segment."""
        i = SEGMENTS.index(name)
        return self.inst[:, i], self.clks[:, i]


def _script(image: Image, vec: CycleVectors, profile: set[int], code_end: int) -> str:
    in_addr, out_addr = image.symbol("wg_in"), image.symbol("wg_out")
    lines = [f"break sfr w {PHASE_PORT:#x}", "run", "state"]
    stat = f"statistic rom 0 {code_end - 1:#x}"
    for k in range(len(vec)):
        data = pack_input(vec, k)
        assert len(data) == IN_SIZE
        lines.append(f"set mem xram {in_addr:#x} " + " ".join(f"{b:#04x}" for b in data))
        if k in profile:
            lines.append(stat)
        for _ in SEGMENTS:
            lines += ["run", "state"]
            if k in profile:
                lines.append(stat)
        lines.append(f"dump /h xram {out_addr:#x} {out_addr + OUT_SIZE - 1:#x} 8")
    return "\n".join(lines) + "\n"


def run_on_s51(image: Image, vec: CycleVectors, *, profile: set[int] | None = None,
               timeout: float = 600.0) -> SimRun:
    """Run ``vec`` through the firmware on s51.

    Parameters
    ----------
    image : Image
        The linked firmware (see :func:`~wingguard.mcu.build.build_image`).
    vec : CycleVectors
        One record per cycle.
    profile : set of int, optional
        Cycles whose segments get a per-address execution profile.
    timeout : float
        Wall-clock limit of the session, s.
    """
    _, s51 = require_tools()
    profile = set(profile or ())
    code_end = len(image.code_bytes)
    cmd = [s51, "-t", "8052", "-X", f"{image.memory.limits.clock_hz:.0f}", "-b", str(image.ihx)]
    with tempfile.TemporaryDirectory(prefix="wingguard-s51-") as tmp:
        # run the script through 'exec': commands read from stdin are echoed as s51 reads
        # them (in blocks, out of step with its answers); exec'd ones right before their answer
        path = Path(tmp) / "session.cmd"
        path.write_text(_script(image, vec, profile, code_end))
        try:
            proc = subprocess.run(cmd, input=f'exec "{path}"\nquit\n', capture_output=True, text=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired:
            raise UsageError(f"s51 did not finish {len(vec)} cycles within {timeout:.0f} s") from None
    text = _ANSI.sub("", proc.stdout)
    return _parse(text, len(vec), profile, code_end, image.symbol("wg_out"))


def _parse(text: str, n: int, profile: set[int], code_end: int, out_addr: int) -> SimRun:
    stops = [(m.start(), int(m.group(1), 16)) for m in _STOP.finditer(text)]
    expected = 1 + n * len(SEGMENTS)
    if len(stops) != expected:
        tail = text.strip().splitlines()[-5:]
        raise UsageError(f"s51 stopped {len(stops)} times at phase marks, expected {expected}; "
                         f"last output: {' | '.join(tail)}")
    bounds = [s for s, _ in stops] + [len(text)]
    inst_cum = np.zeros(expected, dtype=np.int64)
    clk_cum = np.zeros(expected, dtype=np.int64)
    max_sp = 0
    out_chunks: list[str] = []
    stat_chunks: dict[int, str] = {}
    for j, (start, mark) in enumerate(stops):
        want = MARKS.get(mark)
        seg = SEGMENTS[j % len(SEGMENTS)]
        if want != seg:
            raise UsageError(f"phase mark {mark:#x} at stop {j}, expected the {seg!r} mark")
        chunk = text[start:bounds[j + 1]]
        mi, mc = _INST.search(chunk), _CLKS.search(chunk)
        if not (mi and mc):
            raise UsageError(f"no simulator state after stop {j}")
        inst_cum[j], clk_cum[j] = int(mi.group(1)), int(mc.group(1))
        msp = _MAXSP.search(chunk)
        if msp:
            max_sp = max(max_sp, int(msp.group(1), 16))
        if j % len(SEGMENTS) == 0 and j > 0:
            out_chunks.append(chunk)
        if "rom[0x" in chunk:
            stat_chunks[j] = chunk
    # stop j closes the segment that the mark of stop j - 1 opened; cycle k's row holds the
    # segments opened by stops S k ... S k + S - 1 (its WAIT mark first)
    d_inst = np.diff(inst_cum).reshape(n, len(SEGMENTS))
    d_clks = np.diff(clk_cum).reshape(n, len(SEGMENTS))
    outputs = _parse_outputs(out_chunks, n, out_addr)
    profiles: dict[tuple[int, str], np.ndarray] = {}
    if profile:
        counts = {j: _parse_stat(c, code_end) for j, c in stat_chunks.items()}
        for k in sorted(profile):
            for s, name in enumerate(SEGMENTS):
                j0, j1 = k * len(SEGMENTS) + s, k * len(SEGMENTS) + s + 1
                if j0 in counts and j1 in counts:
                    profiles[(k, name)] = counts[j1] - counts[j0]
    return SimRun(outputs, d_inst, d_clks, max_sp, int(inst_cum[0]), int(clk_cum[0]), profiles)


def _parse_outputs(chunks: list[str], n: int, out_addr: int) -> dict[str, np.ndarray]:
    rows = []
    for chunk in chunks:
        data: dict[int, int] = {}
        for m in _HEXROW.finditer(chunk):
            a = int(m.group(1), 16)
            for i, b in enumerate(bytes.fromhex(m.group(2).replace(" ", ""))):
                if out_addr <= a + i < out_addr + OUT_SIZE:
                    data.setdefault(a + i, b)
        if len(data) < OUT_SIZE:
            raise UsageError(f"short wg_out dump ({len(data)} of {OUT_SIZE} bytes)")
        rows.append(struct.unpack(OUT_FORMAT, bytes(data[out_addr + i] for i in range(OUT_SIZE))))
    if len(rows) != n:
        raise UsageError(f"read {len(rows)} output records for {n} cycles")
    cols = list(zip(*rows))
    return {name: np.array(col, dtype=np.float32 if (i < 13 or name in ("aid_c_out", "aid_ru")) else np.int64)
            for i, (name, col) in enumerate(zip(OUT_FIELDS, cols))}


def _parse_stat(chunk: str, code_end: int) -> np.ndarray:
    counts = np.zeros(code_end, dtype=np.int64)
    for m in _STAT.finditer(chunk):
        a = int(m.group(1), 16)
        if a < code_end:
            counts[a] = int(m.group(2))
    return counts


# ---------------------------------------------------------------------------
# The flight firmware image (wg_main.c) on s51, open loop: scripted echoes,
# UART bytes and mailbox values in, the log of every cycle and the status out.
# ---------------------------------------------------------------------------

FW_MARKS = ("CYCLE", "TRIGGER", "LAYER", "PREDICT", "WAIT", "ECHO", "AIDS", "BEARING", "UPDATE", "GUARD",
            "AUTOPILOT", "MIX", "OUTPUT", "IDLE")
_COMPUTE = ("AIDS", "BEARING", "UPDATE", "GUARD", "AUTOPILOT", "MIX")
# no echo by WG_AHEAD_MS: the no-echo branch is computed ahead, the timeout writes its duties
FW_MARKS_AHEAD = ("CYCLE", "TRIGGER", "LAYER", "PREDICT", "WAIT", "AHEAD", *_COMPUTE, "WAIT2", "ECHO",
                  "OUTPUT", "IDLE")
# an echo after WG_AHEAD_MS: computed ahead, then restored and computed on the echo
FW_MARKS_LATE = FW_MARKS_AHEAD[:-2] + _COMPUTE + ("OUTPUT", "IDLE")
# columns of FirmwareRun.marks (the last occurrence of each mark in a cycle; -1 if absent)
FW_COLUMNS = ("CYCLE", "TRIGGER", "LAYER", "PREDICT", "WAIT", "AHEAD", *_COMPUTE, "WAIT2", "ECHO", "OUTPUT", "IDLE")
STUCK = "stuck"  # an echo line held high from before the trigger past the timeout


@dataclass
class FirmwareRun:
    """What one scripted session of the flight firmware measured.

    Attributes
    ----------
    logs : list of dict
        The LOG record (``pinmap.LOG_FIELDS``) read at each cycle's IDLE mark.
    status : dict
        The STATUS record at the end.
    marks : ndarray, shape (cycles, len(FW_COLUMNS))
        s51 clock ticks (12 per machine cycle = per SYSCLK) at each mark of
        :data:`FW_COLUMNS` (its last occurrence in the cycle), absolute; -1 where absent.
    paths : list of str
        "echo", "ahead" (no echo: computed ahead) or "late" (an echo after the ahead point).
    inst : ndarray, shape (cycles, len(FW_COLUMNS))
        Instructions executed since reset at each mark.
    wdt_writes : list of int
        Writes to WDTCN since reset, at each IDLE mark (if asked for).
    profiles : dict of (cycle, mark) to ndarray
        Per-address code-read counts at the marks of profiled cycles.
    text : str
        s51's output (for diagnostics).
    """

    logs: list
    status: dict
    marks: np.ndarray
    paths: list
    inst: np.ndarray
    wdt_writes: list
    profiles: dict
    text: str


def _vcd(path: Path, rise_ps: int, fall_ps: int | None) -> None:
    body = f"#{rise_ps}\n1!\n" + (f"#{fall_ps}\n0!\n" if fall_ps is not None else "")
    path.write_text("$timescale 1ps $end\n$scope module wg $end\n$var wire 1 ! pin3.2 $end\n"
                    "$upscope $end\n$enddefinitions $end\n" + body)


def run_firmware(image: Image, echoes: list, *, mbox: list | None = None, uart: bytes = b"",
                 sysclk_hz: float = 22_118_400.0, wdt: bool = False, profile: set[int] | None = None,
                 hang_at: int | None = None, after_hang: str = "", stall_at: int | None = None,
                 timeout: float = 600.0) -> FirmwareRun:
    """Run the flight firmware for ``len(echoes)`` cycles on s51, scripted.

    Parameters
    ----------
    echoes : list
        Per cycle: the echo width in SYSCLK cycles (raised half a cycle after the
        TRIGGER mark; the background runs while it is high), None for no echo, or
        :data:`STUCK`.
    mbox : list of tuple, optional
        Per cycle: (seq, x, y, heading, enc_left, enc_right), written into the
        mailbox where the firmware reads it: at the ECHO stop, or at the AHEAD
        stop when it computes the no-echo branch ahead (and at ECHO again if an
        echo comes after that).
    uart : bytes
        Bytes the XBee sends from boot on, back to back at the baud (s51 reads
        them from a file as fast as the UART takes them).
    wdt : bool
        Record the number of WDTCN writes at every IDLE mark.
    hang_at : int, optional
        Set the test hook (``-DWG_TEST_HOOKS`` images) at this cycle's IDLE
        stop: the next cycle hangs after its CYCLE mark. The session then runs
        ``after_hang`` (s51 commands) and stops.
    stall_at : int, optional
        Set the stall hook at this cycle's IDLE stop: the next cycle spends
        40 ms after its echo without reading the UART ring.
    """
    from .pinmap import LOG_ADDR, LOG_FORMAT, LOG_FIELDS, MBOX_ADDR, MBOX_FORMAT, STATUS_ADDR, \
        STATUS_FORMAT, STATUS_FIELDS, s51_clock_hz

    _, s51 = require_tools()
    profile = set(profile or ())
    clock = s51_clock_hz(sysclk_hz)
    mc_ps = 1e12 / sysclk_hz
    code_end = len(image.code_bytes)
    log_size, status_size = struct.calcsize(LOG_FORMAT), struct.calcsize(STATUS_FORMAT)
    stat = f"statistic rom 0 {code_end - 1:#x}"
    with tempfile.TemporaryDirectory(prefix="wingguard-fw-") as tmp:
        tmp = Path(tmp)
        (tmp / "uart.bin").write_bytes(uart)
        # the script runs as s51's start-up file (-C), stdin closed: with a serial file (-S) a
        # script piped into stdin is not executed. -C runs before the image is loaded: `file` first.
        lines = [f'file "{image.ihx}"'] + (["set mem uart_0_cfg 1 1"] if uart else []) + ["set hw port[3] 0xfb", f"break {image.symbol('main'):#x}", "run",
                 "delete", f"break sfr w {PHASE_PORT:#x}"]
        stuck = False
        ahead_s = int(image.params.defines["WG_AHEAD_MS"]) / 1000.0
        timeout_counts = int(image.params.defines["WG_ECHO_MAX_COUNTS"].rstrip("UL"))
        paths = []
        for echo in echoes:
            if not isinstance(echo, int) or echo > timeout_counts:
                paths.append("ahead")
                continue
            w = echo / sysclk_hz
            if w > ahead_s - 3e-4:
                raise UsageError(f"echo of {w * 1e3:.3f} ms ends after the compute-ahead point less 0.3 ms "
                                 f"({ahead_s * 1e3:.0f} ms): whether the branch computed ahead is abandoned "
                                 "or finished first depends on timing; not scripted")
            paths.append("echo")
        seqs = {"echo": FW_MARKS, "ahead": FW_MARKS_AHEAD, "late": FW_MARKS_LATE}
        for k, echo in enumerate(echoes):
            if (echo == STUCK) != stuck:
                stuck = echo == STUCK
                lines.append(f"set hw port[3] {0xff if stuck else 0xfb:#04x}")
            for m, name in enumerate(seqs[paths[k]]):
                lines += ["run", "state"]
                if k in profile and name in ("LAYER", "WAIT", "AHEAD", "WAIT2", "ECHO", "OUTPUT"):
                    lines.append(stat)
                if name == "TRIGGER" and isinstance(echo, int):
                    path = tmp / f"e{k}.vcd"
                    _vcd(path, round(0.5 * mc_ps), round((0.5 + echo) * mc_ps))
                    lines += [f'set hw vcd[0] input "{path}"', "set hw vcd[0] start"]
                if name == "ECHO" and isinstance(echo, int):
                    lines.append("set hw vcd[0] stop")
                if name == "AHEAD" or (name == "ECHO" and paths[k] != "ahead"):  # where the firmware reads it
                    if mbox is not None:
                        data = struct.pack(MBOX_FORMAT, *mbox[k])
                        lines.append(f"set mem xram {MBOX_ADDR:#x} " + " ".join(f"{b:#04x}" for b in data))
            lines.append(f"dump /h xram {LOG_ADDR:#x} {LOG_ADDR + log_size - 1:#x} 8")
            if wdt:
                lines.append("statistic sfr 0xff 0xff")
            if stall_at == k:
                lines.append("set mem xram 0x7f0 2")
            if hang_at == k:
                lines += ["set mem xram 0x7f0 1", "run", "state"]
                lines += [ln for ln in after_hang.splitlines() if ln.strip()]
                break
        lines.append(f"dump /h xram {STATUS_ADDR:#x} {STATUS_ADDR + status_size - 1:#x} 8")
        lines.append("quit")
        script = tmp / "fw.cmd"
        script.write_text("\n".join(lines) + "\n")
        cmd = [s51, "-t", "8052", "-X", f"{clock:.0f}", "-C", str(script),
               "-S", f"in={tmp / 'uart.bin'},out={tmp / 'tx.bin'}"]
        try:
            proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired:
            raise UsageError(f"s51 did not finish {len(echoes)} firmware cycles within {timeout:.0f} s") from None
    text = _ANSI.sub("", proc.stdout)
    n = len(echoes) if hang_at is None else hang_at + 1
    return _parse_fw(text, [seqs[p] for p in paths[:n]], paths[:n], profile, code_end,
                     (LOG_ADDR, LOG_FORMAT, LOG_FIELDS), (STATUS_ADDR, STATUS_FORMAT, STATUS_FIELDS), wdt)


_FW_STOP = re.compile(rf"Event `write' at sfr\[{PHASE_PORT:#x}\]:(?:(?!\nF 0x).)*?<P2>,#0x([0-9a-fA-F]{{2}})", re.S)
_WDT = re.compile(r"sfr\[0x0000ff\] writes=\s*(\d+)")


def _dump_bytes(chunk: str, addr: int, size: int) -> bytes:
    data: dict[int, int] = {}
    for m in _HEXROW.finditer(chunk):
        a = int(m.group(1), 16)
        for i, b in enumerate(bytes.fromhex(m.group(2).replace(" ", ""))):
            if addr <= a + i < addr + size:
                data.setdefault(a + i, b)
    if len(data) < size:
        raise UsageError(f"short XRAM dump at {addr:#x} ({len(data)} of {size} bytes)")
    return bytes(data[addr + i] for i in range(size))


def _parse_fw(text: str, seqs: list, paths: list, profile: set[int], code_end: int, log_rec, status_rec,
              wdt: bool) -> FirmwareRun:
    from .pinmap import MARK

    ids = dict(MARK, WAIT2=MARK["WAIT"])
    stops = [(m.start(), int(m.group(1), 16)) for m in _FW_STOP.finditer(text)]
    flat = [(k, name) for k, seq in enumerate(seqs) for name in seq]
    n_full = 0
    j = 0
    for k, seq in enumerate(seqs):
        if j + len(seq) > len(stops):
            break
        j += len(seq)
        n_full = k + 1
    col = {name: i for i, name in enumerate(FW_COLUMNS)}
    marks = np.full((n_full, len(FW_COLUMNS)), -1, dtype=np.int64)
    inst = np.full((n_full, len(FW_COLUMNS)), -1, dtype=np.int64)
    bounds = [s for s, _ in stops] + [len(text)]
    logs, wdt_writes, profiles = [], [], {}
    la, lf, lfields = log_rec
    for j, (k, name) in enumerate(flat):
        if k >= n_full:
            break
        if stops[j][1] != ids[name]:
            raise UsageError(f"firmware mark {stops[j][1]:#x} at stop {j} (cycle {k}), expected {name} "
                             f"({ids[name]:#x})")
        chunk = text[bounds[j]:bounds[j + 1]]
        mi, mc = _INST.search(chunk), _CLKS.search(chunk)
        if not (mi and mc):
            raise UsageError(f"no simulator state after firmware stop {j}")
        inst[k, col[name]], marks[k, col[name]] = int(mi.group(1)), int(mc.group(1))
        if k in profile and "rom[0x" in chunk:
            profiles[(k, name)] = _parse_stat(chunk, code_end)
        if name == "IDLE":
            logs.append(dict(zip(lfields, struct.unpack(lf, _dump_bytes(chunk, la, struct.calcsize(lf))))))
            if wdt:
                mw = _WDT.search(chunk)
                wdt_writes.append(int(mw.group(1)) if mw else -1)
    sa, sf, sfields = status_rec
    status = dict(zip(sfields, struct.unpack(sf, _dump_bytes(text[bounds[-2] if len(bounds) > 1 else 0:], sa,
                                                              struct.calcsize(sf)))))
    return FirmwareRun(logs, status, marks, paths, inst, wdt_writes, profiles, text)
