"""The cycle's compute on an 8051: SDCC build, s51 runs, agreement with Python, budget.

The tests that need the toolchain skip without it (Debian: apt-get install
sdcc sdcc-ucsim); the SDCC float emulation, the CIP-51 tables, the
parameter header and the CLI's missing-tool message are checked anyway.
"""

from __future__ import annotations

import math
import shutil
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from wingguard.cli import main
from wingguard.config import load_scenario
from wingguard.errors import UsageError
from wingguard.mcu import build as mcu_build
from wingguard.mcu.cip51 import CIP51_CLK, CLASSIC_MC, LENGTH, cip51_clocks, decode
from wingguard.mcu.params import _ms_ge, _ms_gt, firmware_params
from wingguard.mcu.sdccfloat import fsadd, fsdiv, fsmul, fssub

HAVE_TOOLS = shutil.which("sdcc") is not None and shutil.which("s51") is not None
needs_tools = pytest.mark.skipif(not HAVE_TOOLS, reason="SDCC / s51 not installed (apt-get install sdcc sdcc-ucsim)")

# three scenario streams: both shipped scenarios, both firmware filters
# plus paper's own filter, akf-radio-tobit (the censored update of an echo timeout)
# and paper with the calibrated inputs of docs/akf.md section 10.4 (LeaderZOH, the turn, the split c/c_out, the
# bearing's speed variance, the own period mean, input_jump) on, through the 38 s turn (420 cycles)
CALIBRATED = str(Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "paper_calibrated.toml")
STREAMS = [("paper", "akf-radio", 0), ("paper", "akf", 1), ("bench", "akf-radio", 2), ("paper", "akf-radio-tobit", 3),
           (CALIBRATED, "akf-radio-tobit", 4)]
CYCLES = 300
STREAM_CYCLES = {CALIBRATED: 420}


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("mcu-build")


@pytest.fixture(scope="session")
def runs(cache):
    """Each stream built, vectored and run on s51 once for the whole session."""
    from wingguard.mcu.sim import run_on_s51
    from wingguard.mcu.vectors import make_vectors

    out = {}
    for name, filt, seed in STREAMS:
        scn = load_scenario(name)
        img = mcu_build.build_image(firmware_params(scn, filt), cache=cache)
        vec = make_vectors(scn, seed, STREAM_CYCLES.get(name, CYCLES))
        out[(name, filt, seed)] = (scn, img, vec, run_on_s51(img, vec))
    return out


# -- without the toolchain -------------------------------------------------------

def _f32(x: float) -> np.float32:
    return np.float32(x)


def _ulps(a: np.float32, b: np.float32) -> int:
    ia, ib = (struct.unpack("<i", struct.pack("<f", float(v)))[0] for v in (a, b))
    return abs(ia - ib)


def test_sdcc_float_emulation_is_ieee_within_one_ulp():
    rng = np.random.default_rng(3)
    a = (rng.uniform(-1, 1, 4000) * 10.0 ** rng.integers(-6, 4, 4000)).astype(np.float32)
    b = (rng.uniform(-1, 1, 4000) * 10.0 ** rng.integers(-6, 4, 4000)).astype(np.float32)
    for emu, ieee in ((fsmul, np.multiply), (fsadd, np.add), (fssub, np.subtract), (fsdiv, np.divide)):
        ulps = np.array([_ulps(emu(x, y), ieee(x, y)) for x, y in zip(a, b)])
        assert ulps.max() <= 1, emu.__name__
        assert (ulps == 0).mean() > 0.98, emu.__name__


def test_sdcc_float_emulation_known_cases():
    # measured on s51: SDCC's __fsmul/__fsadd differ from IEEE by one ulp here
    assert fsmul(_f32(5.7295275), _f32(-5.6956253)) == _f32(-32.63324)
    assert _f32(5.7295275) * _f32(-5.6956253) == _f32(-32.633244)
    assert fsadd(_f32(1.0), _f32(-0.0006568731)) == _f32(0.99934316)
    assert fssub(_f32(1.0), _f32(0.0014449658)) == _f32(0.99855506)
    assert fsmul(_f32(2.0), _f32(0.3)) == _f32(0.6) and fsadd(_f32(0.5), _f32(-0.5)) == 0.0
    assert fsdiv(_f32(1.0), _f32(3.0)) == np.float32(1.0) / np.float32(3.0)


def test_cip51_tables():
    assert LENGTH.min() == 1 and LENGTH.max() == 3
    assert CLASSIC_MC[0xA4] == 4 and CIP51_CLK[0xA4] == 4       # MUL AB
    assert CLASSIC_MC[0x84] == 4 and CIP51_CLK[0x84] == 8       # DIV AB
    assert CIP51_CLK[0x12] == 4 and CIP51_CLK[0x22] == 5        # LCALL, RET
    assert CIP51_CLK[0xE0] == 3 and CLASSIC_MC[0xE0] == 2       # MOVX A,@DPTR
    assert CIP51_CLK[0xE9] == 1 and CIP51_CLK[0x31] == 3        # MOV A,R1; ACALL page 1
    # most instructions: as many CIP-51 clocks as bytes
    assert np.mean(CIP51_CLK == LENGTH) > 0.7


def test_cip51_decode_of_a_loop():
    # 0: MOV R7,#3 ; 2: DJNZ R7,2 (taken twice) ; 4: SJMP 4 (executed once here)
    code = bytes([0x7F, 0x03, 0xDF, 0xFE, 0x80, 0xFE])
    counts = np.array([1, 1, 3, 3, 1, 1])
    tr = decode(code, counts)
    assert tr.addr.tolist() == [0, 2, 4] and tr.count.tolist() == [1, 3, 1]
    assert tr.instructions == 5 and tr.classic_machine_cycles == 1 + 3 * 2 + 2
    lo, hi = cip51_clocks(tr)
    assert (lo, hi) == (2 + 3 * 2 + 2 + 3, 2 + 3 * 2 + 3 + 3)  # DJNZ taken at least twice, at most 3 times
    with pytest.raises(ValueError):
        decode(code, np.array([1, 2, 3, 3, 1, 1]))


def test_params_header_times_are_exact():
    assert _ms_ge(1.0) == 1000 and _ms_gt(3.0) == 3000 and _ms_gt(1.5) == 1500
    assert _ms_ge(0.1) == 101 and _ms_gt(0.1) == 100  # 0.1 is 0.1000000000000000055...
    p = firmware_params(load_scenario("paper"), "akf-radio")
    assert p.defines["WG_DWELL_MS"] == "1000UL" and p.defines["WG_T_MS"] == "100"
    assert p.defines["WG_USE_INPUT"] == "1" and firmware_params(load_scenario("paper"), "akf").defines["WG_USE_INPUT"] == "0"
    with pytest.raises(UsageError, match="implements the filters"):
        firmware_params(load_scenario("paper"), "imm")


def test_shipped_default_header_is_the_paper_one():
    text = (mcu_build.firmware_dir() / "default" / "wg_params.h").read_text()
    scn = load_scenario("paper")
    assert text == firmware_params(scn, scn.filter.name).header()  # the filter paper flies (akf-radio-tobit)


def test_vectors_are_the_stream_generators_own_inputs():
    from wingguard.mcu.reference import reference_run
    from wingguard.mcu.vectors import IN_SIZE, make_vectors, pack_input
    from wingguard.sim.streams import generate_stream

    scn = load_scenario("paper")
    vec = make_vectors(scn, 4, 80)
    full = generate_stream(scn, 4)
    assert np.array_equal(vec.stream.z, full.z[:80], equal_nan=True)
    # the recorded radio_aids arguments reproduce the stream's c and zu exactly
    ref = reference_run(scn, vec, "akf-radio")
    assert np.array_equal(ref["aid_c"], vec.stream.c)
    assert np.array_equal(ref["aid_zu"], vec.stream.zu, equal_nan=True)
    x, y, heading = vec.nav[:, 0], vec.nav[:, 1], vec.nav[:, 2]
    assert np.all(np.abs(heading) < 1.0) and x[-1] - x[0] > 10.0  # driving along +x at ~2 m/s
    assert len(pack_input(vec, 0)) == IN_SIZE == 69


def test_cli_without_toolchain(monkeypatch, capsys):
    monkeypatch.setattr(mcu_build.shutil, "which", lambda name: None)
    assert main(["mcu-budget", "paper", "--cycles", "10"]) == 2
    err = capsys.readouterr().err
    assert "sdcc-ucsim" in err and len(err.strip().splitlines()) == 1


# -- with the toolchain -------------------------------------------------------------

@needs_tools
@pytest.mark.parametrize("stream", STREAMS, ids=[f"{Path(n).stem}-{f}-{s}" for n, f, s in STREAMS])
def test_8051_agrees_with_python(runs, stream):
    from wingguard.mcu.agreement import MAX_OF_RMSE, RMS_OF_RMSE, compare

    scn, _, vec, run = runs[stream]
    ag = compare(scn, stream[1], vec, run)
    # 1. the AKF port is bit for bit the C's arithmetic with SDCC's float routines
    assert not any(ag.port_mismatch.values()), ag.summary()
    # 2. identical decisions to the float64 reference, and there were some to make
    assert not any(ag.decision_mismatch.values()), ag.summary()
    assert {code for _, code in ag.events} >= {1, 3}, ag.summary()  # evasions and releases
    # 3. the float32 drift is small against the estimation error itself
    for k, d in ag.drift.items():
        assert d["rms_ratio"] <= RMS_OF_RMSE and d["max_ratio"] <= MAX_OF_RMSE, (k, ag.summary())
        assert abs(d["rmse_8051"] / d["rmse_ref"] - 1.0) < 0.01, (k, ag.summary())
    # 4. guard, autopilot, mixing and aids on the 8051's estimates
    assert all(v <= 1.0 for v in ag.command_err.values()), ag.summary()
    assert not any(ag.command_decisions.values()), ag.summary()
    assert ag.ok


@needs_tools
def test_8051_flies_the_calibrated_inputs(runs):
    """The calibrated stream's checks are not vacuous: the chip's aids computed a c_out and a bearing variance
    that differ from c and speed_var (so check 4 compared something), its filter took the stream's c_out and
    R_u and the input jump (check 1 bit for bit, check 3 against the float64 filter fed the same), and with
    them its a-hat is the calibrated one: against the truth, nearer than the shipped paper filter's on the same
    kind of stream (docs/akf.md 10.5: 0.129 against 0.297 m/s^2 over 100 runs)."""
    from wingguard.mcu.agreement import compare

    scn, img, vec, run = runs[(CALIBRATED, "akf-radio-tobit", 4)]
    d = img.params.defines
    assert all(d[k] == "1" for k in ("WG_CALIB", "WG_ZOH", "WG_SPLIT", "WG_BEARING", "WG_OWN_MEAN", "WG_C_OUT",
                                     "WG_JUMP", "WG_CENSOR", "WG_STALE_VAR"))
    o = run.outputs
    fresh = o["aid_fresh"].astype(bool)
    assert np.max(np.abs(o["aid_c_out"] - o["aid_c"])[fresh]) > 0.1  # the leader's a now against its period mean
    assert np.max(o["aid_ru"][fresh]) > 1.2 * scn.filter.speed_var   # the bearing's share in the turn
    assert np.max(np.abs(vec.stream.c_out - vec.stream.c)) > 0.1      # and the filter's a-hat took c_out
    ag = compare(scn, "akf-radio-tobit", vec, run)
    assert {"aid_c_out", "aid_ru"} <= set(ag.command_err) and ag.ok, ag.summary()
    # the chip's aids against the stream generator's own (which observed every leader frame, not the newest
    # of a cycle): the same to float32 on all but at most a few cycles
    diff = np.abs(o["aid_c"][fresh] - vec.stream.c[fresh])
    assert np.sum(diff > 1e-5 + 1e-5 * np.abs(vec.stream.c[fresh])) <= 2 and diff.max() < 1e-3
    v = o["valid"].astype(bool)
    rmse_a = float(np.sqrt(np.mean((o["a"][v] - vec.stream.a[v]) ** 2)))
    shipped = runs[("paper", "akf-radio-tobit", 3)]
    sv = shipped[3].outputs["valid"].astype(bool)
    rmse_shipped = float(np.sqrt(np.mean((shipped[3].outputs["a"][sv] - shipped[2].stream.a[sv]) ** 2)))
    assert rmse_a < 0.7 * rmse_shipped, (rmse_a, rmse_shipped)


@needs_tools
def test_8051_leader_model_off_the_period_grid(cache):
    """A leader clock 37 ms behind the wingman's: every age and gap off the 100 ms grid, so LeaderZOH's
    lag_decay takes its Pade path (on the grid it is the constant e^-T/tau), and the chip's c, c_out and R_u
    still agree with the Python LeaderZOH / radio_aids / speed_variance (check 4), the filter with the rest."""
    from wingguard.mcu.agreement import compare
    from wingguard.mcu.sim import run_on_s51
    from wingguard.mcu.vectors import make_vectors

    scn = load_scenario(CALIBRATED)
    vec = make_vectors(scn, 5, 300)
    vec = replace(vec, leader=tuple(None if L is None else replace(L, t=L.t - 0.037) for L in vec.leader))
    assert {vec.age_ms(k) % 100 for k in range(300) if vec.leader[k] is not None} == {37}
    img = mcu_build.build_image(firmware_params(scn, "akf-radio-tobit"), cache=cache)
    ag = compare(scn, "akf-radio-tobit", vec, run_on_s51(img, vec))
    assert {"aid_c_out", "aid_ru"} <= set(ag.command_err) and ag.ok, ag.summary()


def test_params_of_the_calibrated_keys():
    """mcu/params.py switches the C port on from the scenario's keys, and off for paper (its image unchanged)."""
    from wingguard.firmware.aids import lag_decay

    on = firmware_params(load_scenario(CALIBRATED), "akf-radio-tobit").defines
    off = firmware_params(load_scenario("paper"), "akf-radio-tobit").defines
    keys = ("WG_CALIB", "WG_ZOH", "WG_SPLIT", "WG_BEARING", "WG_OWN_MEAN", "WG_C_OUT", "WG_JUMP")
    assert [on[k] for k in keys] == ["1"] * 7 and [off[k] for k in keys] == ["0"] * 7
    assert on["WG_JUMP_K"] == "2.0f" and on["WG_SV"] == "4.0f" and on["WG_R_U"] == "0.001f"
    assert on["WG_POS_VAR"] == "0.5f"  # the two 0.5 m position fixes
    assert float(on["WG_ZOH_DT"][:-1]) == pytest.approx(math.exp(-0.1 / 0.15), rel=2e-4)
    assert np.float32(on["WG_ZOH_DT"][:-1]) == np.float32(lag_decay(0.1, 0.15))
    assert (on["WG_DECAY_MS"], on["WG_TURN_GAP_MS"]) == ("600", "500")  # 4 tau, LeaderZOH.turn_gap
    # the range-only row: no input, so no jump (kf ignores input_jump without use_input)
    assert firmware_params(load_scenario(CALIBRATED), "akf-tobit").defines["WG_JUMP"] == "0"


@pytest.mark.parametrize("key,value", [("filter.input_var", 0.01), ("filter.range_walk", 3e-5),
                                       ("filter.leader_accel", "lagged"), ("filter.leader_accel", "lagged-turn")])
def test_image_refuses_the_keys_not_in_c(tmp_path, capsys, key, value):
    """What is not ported is refused on one line naming the key, exit 2, nothing written."""
    scn = load_scenario(CALIBRATED).with_overrides(**{key: value})
    with pytest.raises(UsageError, match=key):
        firmware_params(scn, "akf-radio-tobit")
    toml = tmp_path / "s.toml"
    text = Path(CALIBRATED).read_text()
    line = f"{key.split('.')[1]} = {value!r}".replace("'", '"')
    toml.write_text(text.replace("[filter]\n", f"[filter]\n{line}\n", 1) if "leader_accel" not in key
                    else text.replace('leader_accel = "zoh-turn"', line))
    out = tmp_path / "wg.hex"
    assert main(["mcu-image", str(toml), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and not out.exists()


@needs_tools
def test_image_fits_the_c8051f015(runs):
    limits = mcu_build.C8051F015
    assert (limits.code, limits.iram, limits.xram) == (32256, 256, 2048)
    for scn, img, vec, run in runs.values():
        m = img.memory
        assert 0 < m.code <= limits.code
        assert 0 < m.xram <= limits.xram
        assert m.iram_peak(run.max_sp) <= limits.iram, f"stack reaches {run.max_sp:#x}"


@needs_tools
def test_a_part_too_small_is_refused(cache):
    p = firmware_params(load_scenario("paper"), "akf-radio")
    with pytest.raises(mcu_build.ImageTooLarge, match="FLASH"):
        mcu_build.build_image(p, cache=cache, limits=replace(mcu_build.C8051F015, code=16 * 1024))
    with pytest.raises(mcu_build.ImageTooLarge, match="EXTERNAL RAM"):
        mcu_build.build_image(p, cache=cache, limits=replace(mcu_build.C8051F015, xram=128))


@needs_tools
def test_counts_are_deterministic(runs):
    from wingguard.mcu.sim import run_on_s51

    scn, img, vec, run = runs[STREAMS[0]]
    again = run_on_s51(img, vec.head(40))
    assert np.array_equal(again.inst, run.inst[:40]) and np.array_equal(again.clks, run.clks[:40])
    assert again.max_sp <= run.max_sp


@needs_tools
def test_budget(runs):
    from wingguard.mcu.budget import format_budget, measure_budget

    scn, img, vec, _ = runs[STREAMS[0]]
    b = measure_budget(scn, "akf-radio", cycles=60, sample=2, image=img, vec=vec.head(60))
    assert b.reproducible
    rows = {r.name: r for r in b.rows}
    assert set(rows) == {"aids", "bearing", "predict", "update", "layer", "guard", "autopilot", "mix"}
    for r in b.rows + b.design_rows:
        assert 0 < r.inst_mean <= r.inst_max and 0 < r.mc_mean <= r.mc_max
        assert 7.0 < r.ratio < 11.0                      # the CIP-51 runs these ~9x the clock rate of a classic 8051
        assert r.cip_ms_max_low <= r.cip_ms_max < r.classic_ms_max
    crit, pre, post, whole = b.design_rows
    assert crit.inst_max <= sum(rows[p].inst_max for p in crit.phases)
    assert math.isclose(whole.mc_mean, sum(r.mc_mean for r in b.rows), rel_tol=1e-9)
    assert 87.0 < b.echo_ms < 87.8                       # 2 x 15 m at 343.4 m/s
    text = format_budget(b)
    assert "echo -> duties" in text and "Memory (C8051F015)" in text


@needs_tools
def test_cli_budget_and_check(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    out = tmp_path / "budget.json"
    assert main(["mcu-budget", "bench", "--cycles", "30", "--sample", "1", "--flight-cycles", "0", "--json", str(out)]) == 0
    assert "whole cycle" in capsys.readouterr().out and '"rows"' in out.read_text()
    assert main(["mcu-check", "bench", "--filter", "akf", "--cycles", "40", "--seed", "3"]) == 0
    assert "PASS" in capsys.readouterr().out
    assert main(["mcu-budget", "paper", "--cycles", "2"]) == 2


@needs_tools
def test_the_flight_budget_of_paper_runs_past_its_old_harness_race(tmp_path, monkeypatch):
    """'wingguard mcu-budget paper' (its flight budget: 60 cycles, UART saturated) stopped at cycle 50 with
    "firmware mark 0x23 ... expected ECHO": a scripted echo ended 0.4 ms before the compute-ahead point while
    the cycle had started ~1 ms late. The echoes are clipped 1.5 ms before it now; 52 cycles (~1 min of s51)."""
    from wingguard.mcu.budget import measure_firmware_budget

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    scn = load_scenario("paper")
    b = measure_firmware_budget(scn, scn.filter.name, 0, 52, baud=scn.radio.baud, model="large-stack-auto")
    assert b.cycles == 52 and b.echo_cycles + b.noecho_cycles <= 52 and b.echo_cycles > 40
    assert b.frames_ok > 1000  # the saturated line: ~25 leader frames a cycle were parsed
    assert b.rows and all(r["cip_clk_max"] > 0 for r in b.rows.values())


# -- the flight firmware: I/O contract, parser, drivers and faults ---------------------------------

import binascii
import ctypes
import re
import subprocess

from wingguard.mcu import pinmap
from wingguard.radio.xbee import LEADER_ADDR64, FrameReader, receive_packet_frame

PAYLOAD_V2 = struct.Struct("<IfffffBH")


def v2_payload(t_ms, x=1.0, y=2.0, heading=0.5, speed=2.0, accel=0.0, maneuver=0, seq=0, crc=None):
    """Payload v2: the 27-byte struct and its CRC-16/CCITT-FALSE (binascii.crc_hqx, init 0xFFFF), LE."""
    body = PAYLOAD_V2.pack(t_ms, x, y, heading, speed, accel, maneuver, seq)
    return body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF) if crc is None else crc)


def reference_counts(stream: bytes) -> dict:
    """Frame-level counts of the Python reader (digi-xbee parses the Receive Packets) and the
    payloads it returns, on the same bytes."""
    reader = FrameReader(source64=LEADER_ADDR64)
    payloads = reader.feed(stream)
    return {"frames_ok": reader.frames_ok, "checksum_errors": reader.checksum_errors,
            "malformed": reader.malformed, "other_frames": reader.other_frames,
            "foreign_frames": reader.foreign_frames, "payloads": payloads}


def fault_stream() -> tuple[bytes, dict]:
    """Garbage, a broken escape, a bad payload CRC, a wrong length, a foreign source, an old and a
    future stamp, and a burst of 60 good frames (2.7 kB, ten times the 256-byte ring)."""
    good = [receive_packet_frame(v2_payload(1 + i, seq=i)) for i in range(60)]
    parts = [b"\x01\x02\x03garbage", good[0]]
    broken = bytearray(receive_packet_frame(v2_payload(70, seq=200)))
    broken.insert(20, 0x7D)  # an escape before an ordinary byte: digi XORs it, the checksum fails
    parts.append(bytes(broken))
    parts.append(receive_packet_frame(v2_payload(71, seq=201, crc=0x1234)))            # payload CRC
    parts.append(receive_packet_frame(v2_payload(72, seq=202)[:-3]))                    # 26 bytes
    parts.append(receive_packet_frame(v2_payload(73, seq=203), source64=0x0013A20012345678))
    parts.append(receive_packet_frame(v2_payload(0, seq=204)))                          # older: refused
    parts.append(receive_packet_frame(v2_payload(100_000, seq=205)))                    # future: refused
    parts += good[1:]
    stream = b"".join(parts)
    expect = reference_counts(stream)
    # payload level (v2) on what the Python reader returned, then the acceptance rule
    crc_bad = [p for p in expect["payloads"] if len(p) == 29 and
               binascii.crc_hqx(p[:27], 0xFFFF) != struct.unpack("<H", p[27:])[0]]
    expect["crc_errors"] = len(crc_bad)
    expect["payload_errors"] = sum(len(p) != 29 for p in expect["payloads"])
    return stream, expect


def test_pinmap_matches_the_c_header():
    """wg_board.h repeats pinmap.py's numbers: addresses, sizes, marks, crossbar."""
    h = (mcu_build.firmware_dir() / "wg_board.h").read_text()
    define = lambda name: int(re.search(rf"#define {name} (0x[0-9A-Fa-f]+|\d+)", h).group(1), 0)
    assert define("WG_INTERFACE_VERSION") == pinmap.INTERFACE_VERSION
    assert (define("WG_RING_ADDR"), define("WG_RING_SIZE")) == (pinmap.RING_ADDR, pinmap.RING_SIZE)
    assert define("WG_MBOX_ADDR") == pinmap.MBOX_ADDR
    assert define("WG_STATUS_ADDR") == pinmap.STATUS_ADDR
    assert define("WG_LOG_ADDR") == pinmap.LOG_ADDR
    for name in ("CYCLE", "TRIGGER", "ECHO", "IDLE"):
        assert define(f"WG_MARK_{name}") == pinmap.MARK[name]
    for flag, value in pinmap.LOG_FLAGS.items():
        assert define(f"WG_LOG_{flag.upper()}") == value
    # the records' fields in the header, in pinmap's order
    status = re.search(r"typedef struct \{([^}]*)\} wg_status_t;", h).group(1)
    assert re.findall(r"(\w+);", status) == list(pinmap.STATUS_FIELDS)
    log = re.search(r"typedef struct \{([^}]*)\} wg_log_t;", h).group(1)
    names = [n for decl in re.findall(r"(?:float|u?int\d+_t) ([^;]+);", log) for n in re.findall(r"\w+", decl)]
    assert names == list(pinmap.LOG_FIELDS)
    assert pinmap.wheel_duty(0x42, 128, 1, 0) == 0.5 and pinmap.wheel_duty(0x42, 0, 0, 1) == -1.0
    assert pinmap.wheel_duty(0x00, 0, 1, 0) == 0.0


@pytest.fixture(scope="module")
def host_parser(tmp_path_factory):
    """wg_xbee.c compiled for the host (cc): the same C, run on many inputs fast."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no host C compiler (cc) for the parser test")
    d = tmp_path_factory.mktemp("xbee")
    scn = load_scenario("paper")
    (d / "wg_params.h").write_text(firmware_params(scn).header())
    (d / "host.c").write_text('#include "wg_fw.h"\nwg_status_t wg_status;\nwg_log_t wg_log;\n')
    src = mcu_build.firmware_dir()
    lib = d / "libxbee.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O1", f"-I{d}", f"-I{src}", str(src / "wg_xbee.c"), str(d / "host.c"),
                    "-o", str(lib)], check=True)
    return ctypes.CDLL(str(lib))


def _host_feed(lib, stream: bytes, t_ms: int) -> dict:
    lib.wg_radio_init()
    status = (ctypes.c_uint8 * 46).in_dll(lib, "wg_status")  # host layout: naturally aligned
    ctypes.memset(status, 0, len(status))
    for b in stream:
        lib.wg_radio_byte(ctypes.c_uint8(b), ctypes.c_uint32(t_ms))
    # host struct layout: natural alignment (2-byte counters after a 4-byte k at offset 4)
    raw = bytes(status)
    k = struct.unpack_from("<I", raw, 4)[0]
    counters = struct.unpack_from("<19H", raw, 8)
    return dict(zip(pinmap.STATUS_FIELDS, (raw[0], raw[1], k, *counters)))


def test_c_parser_against_digi_frames(host_parser):
    """The C parser's counts on digi-xbee frames equal the Python reader's; payload v2 CRC and
    the acceptance rule (newest only, never from the future) on top."""
    stream, expect = fault_stream()
    got = _host_feed(host_parser, stream, t_ms=0)
    for key in ("frames_ok", "checksum_errors", "malformed", "other_frames", "foreign_frames"):
        assert got[key] == expect[key], key
    assert got["crc_errors"] == expect["crc_errors"] == 1
    assert got["payload_errors"] == expect["payload_errors"] == 1
    assert got["checksum_errors"] >= 1 and got["malformed"] >= 1  # the garbage run, the broken escape
    # acceptance at t = 0: stamps <= 100 ms pass; 0 ms is older than the first (1 ms), 100 s is future
    assert got["radio_refused"] == 2
    assert got["radio_received"] == 60 + 2  # the good ones, the old and the future one (refused later)
    # any chunking, byte for byte: the C is a byte-at-a-time machine; and random corruption
    rng = np.random.default_rng(5)
    for _ in range(20):
        data = bytearray(stream)
        for i in rng.choice(len(data), 12, replace=False):
            data[i] = int(rng.integers(256))
        ref = reference_counts(bytes(data))
        got = _host_feed(host_parser, bytes(data), t_ms=0)
        for key in ("frames_ok", "checksum_errors", "other_frames", "foreign_frames"):
            assert got[key] == ref[key], key


def test_crc16_ccitt_false_known_value(host_parser):
    """CRC-16/CCITT-FALSE of "123456789" is 0x29B1 (the catalogue check value), as crc_hqx says."""
    buf = ctypes.create_string_buffer(b"123456789")
    host_parser.wg_crc16.restype = ctypes.c_uint16
    assert host_parser.wg_crc16(buf, 9) == 0x29B1 == binascii.crc_hqx(b"123456789", 0xFFFF)


@pytest.fixture(scope="module")
def fw_image(cache):
    return mcu_build.build_image(firmware_params(load_scenario("paper")), cache=cache, target="firmware",
                                 test_hooks=True)


def _echo_counts(r: float, scn) -> int:
    """SYSCLK cycles of the echo of a target at r m (the part's Timer0 counts)."""
    from wingguard.acoustics import speed_of_sound
    return round(2.0 * r / speed_of_sound(scn.sensor.air_temperature) * 22_118_400)


@needs_tools
def test_flashable_image_fits_with_1k_free(cache):
    scn = load_scenario("paper")
    img = mcu_build.build_image(firmware_params(scn), cache=cache, target="firmware")
    m = img.memory
    assert m.code + 1024 <= m.limits.code, f"{m.code} B of flash, {m.limits.code - m.code} B free"
    assert m.xram <= pinmap.RING_ADDR  # the linker's XRAM ends below the fixed records
    text = img.ihx.read_text().splitlines()
    assert text[-1] == ":00000001FF" and all(ln.startswith(":") for ln in text)


@needs_tools
def test_firmware_ranges_boots_on_two_echoes_and_counts_echo_faults(fw_image):
    """Echo widths by Timer0 gated by /INT0: the range equals c(T) n / (2 SYSCLK); the filter
    starts on the second of two agreeing echoes; a missing echo and a line stuck high are counted
    and give no range; the encoders give the wheel speed; the watchdog is serviced each ms."""
    scn = load_scenario("paper")
    from wingguard.mcu.sim import STUCK, run_firmware

    ranges = [15.0, 15.1, 14.0, None, STUCK, 14.9]
    echoes = [r if r in (None, STUCK) else _echo_counts(r, scn) for r in ranges]
    mbox = [(k, 0.0, 0.0, 0.0, 2000 * k, 2000 * k) for k in range(len(ranges))]
    run = run_firmware(fw_image, echoes, mbox=mbox, wdt=True)
    logs, st = run.logs, run.status
    assert [L["k"] for L in logs] == list(range(len(ranges)))
    assert logs[0]["echo_ticks"] == echoes[0] and math.isnan(logs[0]["z"])  # held for the start-up check
    # no estimate yet: the Python guard does not fail safe before the range timeout, nor does the chip
    from wingguard.guard import Guard
    assert Guard(scn.guard).update(0.0, math.nan, math.nan, math.nan, math.inf, 0.0, 0.0) is None
    assert logs[0]["mode"] == 0 and logs[0]["event"] == 0
    assert logs[1]["z"] == pytest.approx(15.1, abs=1e-4) and logs[1]["flags"] & pinmap.LOG_FLAGS["valid"]
    # later echoes are referred back to the trigger with the estimate (u ~ 0 here): ~ the range
    assert logs[2]["z"] == pytest.approx(14.0, abs=0.01)
    assert math.isnan(logs[3]["z"]) and logs[3]["flags"] & pinmap.LOG_FLAGS["echo_timeout"]
    assert math.isnan(logs[4]["z"]) and logs[4]["flags"] & pinmap.LOG_FLAGS["echo_stuck"]
    assert (st["echo_timeouts"], st["echo_stuck"], st["deadline_overruns"]) == (1, 1, 0)
    # 2000 counts per cycle = 2000 * 1e-4 m / 0.1 s = 2 m/s; no leader: c = -own_accel, the previous
    # wheel targets (v_cmd, straight) through the 0.15 s wheel lag, the reading referred back from
    # the end of the echo wait (echo time, or the 98 ms timeout) to the trigger: by hand,
    # v(t) = cmd + (v_read - cmd) e^(tof/tau), a = (cmd - v(t)) / tau (math.exp: the chip's
    # Pade approximant is within 2e-4 of it here)
    for prev, cur in zip(logs, logs[1:]):
        assert prev["omega_cmd"] == 0.0
        tof = cur["echo_ticks"] / 22_118_400 if cur["echo_ticks"] else 0.098
        assert 0.0 < tof <= 0.0981
        want = (2.0 - prev["v_cmd"]) * math.exp(tof / 0.15) / 0.15
        assert cur["c"] == pytest.approx(want, rel=3e-4, abs=1e-6)
    # the timebase serviced the watchdog once a ms: writes between IDLE marks = ms between them
    feeds = np.diff(run.wdt_writes)
    ms = np.diff(run.marks[:, -1]) / 12 / 22_118_400 * 1000
    assert np.all(np.abs(feeds - ms) <= 1.0), (feeds, ms)
    # no echo: the branch was computed ahead of the timeout, the timeout only wrote the duties
    from wingguard.mcu.sim import FW_COLUMNS
    col = {name: i for i, name in enumerate(FW_COLUMNS)}
    assert run.paths == ["echo", "echo", "echo", "ahead", "ahead", "echo"]
    for k in (3, 4):
        after_timeout = (run.marks[k, col["OUTPUT"]] - run.marks[k, col["ECHO"]]) / 12 / 22_118_400
        ahead = (run.marks[k, col["ECHO"]] - run.marks[k, col["AHEAD"]]) / 12 / 22_118_400
        lead = 98e-3 - int(fw_image.params.defines["WG_AHEAD_MS"]) * 1e-3
        assert after_timeout < 0.2e-3 and abs(ahead - lead) < 0.1e-3, (after_timeout, ahead, lead)
    # a cycle is 100 ms of the part's time: CYCLE marks 100 ms apart (12 s51 clocks per SYSCLK)
    cyc = np.diff(run.marks[:, 0]) / 12 / 22_118_400
    assert np.allclose(cyc, 0.1, atol=2e-5), cyc


@needs_tools
def test_flight_image_takes_a_timeout_as_censored(cache):
    """The Tobit update in the flashable image: on a cycle without an echo, akf-tobit moves r-hat and
    var_r from the prediction by ell = (1-p) phi(a) / (p + (1-p) Q(a)) (scipy.stats.norm), the
    prediction read off the same run of the akf image (identical up to that cycle). The range-only
    row: there is no radio here, and a radio-aided filter censors only with the radio fresh."""
    from scipy import stats

    from wingguard.acoustics import speed_of_sound
    from wingguard.mcu.sim import run_firmware

    scn = load_scenario("paper")
    ranges = [15.0, 15.1, 15.0, None, 15.1]
    echoes = [r if r is None else _echo_counts(r, scn) for r in ranges]
    mbox = [(k, 0.0, 0.0, 0.0, 2000 * k, 2000 * k) for k in range(len(ranges))]
    logs = {}
    for on, row in ((False, "akf"), (True, "akf-tobit")):
        img = mcu_build.build_image(firmware_params(scn, row), cache=cache, target="firmware")
        assert img.params.defines["WG_CENSOR"] == str(int(on))
        assert img.memory.code + 1024 <= img.memory.limits.code
        logs[on] = run_firmware(img, echoes, mbox=mbox).logs
    plain, cens = logs[False], logs[True]
    for k in (1, 2):  # echoes (cycle 0 is held for the start-up check): the same cycles bit for bit
        assert (plain[k]["r"], plain[k]["var_r"]) == (cens[k]["r"], cens[k]["var_r"])
    # cycle 3 timed out: the plain image only predicted (no leader, no radio speed)
    m, P, u = plain[3]["r"], plain[3]["var_r"], plain[3]["u"]
    R, p = scn.filter_r, scn.filter.censor_dropout
    reach = 0.5 * speed_of_sound(scn.sensor.air_temperature) * scn.sensor.echo_timeout
    S = P + R
    a = (reach - u * 0.5 * scn.sensor.echo_timeout - m) / math.sqrt(S)
    ell = (1 - p) * stats.norm.pdf(a) / (p + (1 - p) * stats.norm.sf(a))
    assert 0.5 < a < 3 and ell > 0.1  # a timeout 1.8 m inside the reach: evidence of a longer range
    assert cens[3]["r"] == pytest.approx(m + P * ell / math.sqrt(S), abs=2e-5)
    assert cens[3]["var_r"] == pytest.approx(P - P * P * ell * (ell - a) / S, rel=1e-4)
    assert cens[3]["r"] > m + 0.01
    # paper's akf-radio-tobit without a radio: no Tobit update (the timeout may be the cone), as akf-radio
    radio = [run_firmware(mcu_build.build_image(firmware_params(scn, row), cache=cache, target="firmware"),
                          echoes, mbox=mbox).logs[3] for row in ("akf-radio", "akf-radio-tobit")]
    assert (radio[0]["r"], radio[0]["var_r"]) == (radio[1]["r"], radio[1]["var_r"])


@needs_tools
def test_flight_image_holds_the_own_period_mean_and_the_input_jump(cache):
    """own_accel = "period-mean" and input_jump in the flashable image of the calibrated scenario, by hand.

    No radio (c is the own term only, -a_W), encoders at 1.8 m/s under 2 m/s targets. The filter starts at
    cycle 1; after its command the chip replaces the held c by minus the own mean acceleration over the coming
    period, a = ((v_read - v_t) + (cmd - v_read)(1 - e^-(T - tof)/tau)) / T, v_t = cmd' + (v_read - cmd')
    e^(tof/tau) (math.exp; cmd' the targets before, cmd those just set). Cycle 2 times out and, without radio,
    only predicts from x = (z, 0, 0): u = T c_held, r = z + T^2/2 c_held, and its P11 has the jump
    kappa (c_2 - c_held)^2 T^2 on top of the same prediction, so against the image without own_accel both
    differ by exactly what the held c's change predicts. Also: >= 1 KB of flash free with the port."""
    from wingguard.mcu.sim import run_firmware

    scn = load_scenario(CALIBRATED)
    T, tau, kappa = scn.period, scn.robot.wheel_tau, scn.filter.input_jump
    ranges = [15.0, 14.9, None, 15.0]  # echoes before the calibrated image's 88 ms compute-ahead point
    echoes = [r if r is None else _echo_counts(r, scn) for r in ranges]
    mbox = [(k, 0.0, 0.0, 0.0, 1800 * k, 1800 * k) for k in range(len(ranges))]
    logs = {}
    for own in ("period-mean", "trigger"):
        img = mcu_build.build_image(firmware_params(scn.with_overrides(**{"filter.own_accel": own})), cache=cache,
                                    target="firmware")
        assert img.params.defines["WG_OWN_MEAN"] == str(int(own == "period-mean"))
        assert img.memory.code + 1024 <= img.memory.limits.code, img.memory.code
        logs[own] = run_firmware(img, echoes, mbox=mbox).logs
    on, off = logs["period-mean"], logs["trigger"]
    assert all(L["omega_cmd"] == 0.0 for L in on[:2])  # straight: the mean wheel target is v_cmd
    for k in (0, 1):  # identical up to the filter's first command
        assert np.array_equal([on[k][f] for f in ("r", "u", "var_u", "c", "v_cmd")],
                              [off[k][f] for f in ("r", "u", "var_u", "c", "v_cmd")], equal_nan=True)
    tof = on[1]["echo_ticks"] / 22_118_400
    v_read, cmd_before, cmd = 1.8, on[0]["v_cmd"], on[1]["v_cmd"]
    v_t = cmd_before + (v_read - cmd_before) * math.exp(tof / tau)
    a_w = (cmd_before - v_t) / tau
    a_mean = ((v_read - v_t) + (cmd - v_read) * (1.0 - math.exp(-(T - tof) / tau))) / T
    assert on[1]["c"] == pytest.approx(-a_w, abs=2e-3)  # the c of the step: the own term at the trigger
    assert abs(a_mean - a_w) > 0.3  # the two differ (a ramp's sawtooth: the trigger sees its bottom)
    c_held = {"period-mean": -a_mean, "trigger": -a_w}
    for own, L in logs.items():
        assert math.isnan(L[2]["z"]) and math.isnan(L[2]["zu"])
        assert L[2]["u"] == pytest.approx(T * c_held[own], abs=3e-4), own
        assert L[2]["r"] == pytest.approx(L[1]["r"] + 0.5 * T * T * c_held[own], abs=2e-5), own
        assert L[2]["c"] == on[2]["c"]  # this cycle's own term: the same targets in both
    c2 = on[2]["c"]
    # the jump on the c the chip held (u = T c_held, checked against the formula above): the formula's c_held is
    # within ~3e-4 of it, which the squared differences would carry into the jump at ~0.2%
    held = {own: L[2]["u"] / T for own, L in logs.items()}
    jump = kappa * T * T * ((c2 - held["period-mean"]) ** 2 - (c2 - held["trigger"]) ** 2)
    assert abs(jump) > 1e-3
    assert on[2]["var_u"] - off[2]["var_u"] == pytest.approx(jump, rel=5e-4, abs=2e-6)


@needs_tools
def test_firmware_uart_faults_on_s51(fw_image):
    """Garbage, a broken escape, a bad CRC, wrong length, a foreign node, old and future stamps and a
    2.7 kB burst through UART0 at 115200 Bd: counted as the Python reader counts them, nothing lost
    (the parser keeps up with the ring); then a 40 ms stall overflows the ring: bytes counted lost,
    the deadline overrun counted, the parser resynchronizes and later frames are received."""
    scn = load_scenario("paper")
    from wingguard.mcu.sim import run_firmware

    stream, expect = fault_stream()
    late = b"".join(receive_packet_frame(v2_payload(300 + i, seq=300 + i)) for i in range(30))
    echoes = [_echo_counts(15.0, scn)] * 6
    run = run_firmware(fw_image, echoes, uart=stream + late, stall_at=1)
    st = run.status
    assert st["uart_overflow"] > 0
    assert st["deadline_overruns"] >= 1
    assert st["crc_errors"] >= 1 and st["checksum_errors"] >= expect["checksum_errors"]
    assert st["radio_refused"] >= 2
    assert st["frames_ok"] < expect["frames_ok"] + 30  # some frames were lost in the overflow
    assert [L["k"] for L in run.logs] == list(range(6))  # every cycle ran
    # the newest leader state was accepted after the stall: its age in the last cycle is small
    assert 0 <= run.logs[-1]["radio_age_ms"] < 400


@needs_tools
def test_watchdog_resets_a_hung_cycle(fw_image):
    """A cycle that hangs stops the watchdog service (the timebase feeds it only within 30 ms of a
    check-in): no WDTCN write for far longer than the 47 ms interval, so the part resets. After
    that reset (s51: `reset` with RSTSRC.WDTRSF set) the firmware boots, counts it and flies."""
    scn = load_scenario("paper")
    from wingguard.mcu.sim import run_firmware

    after = "\n".join(["statistic sfr 0xff 0xff", "step 1500000", "statistic sfr 0xff 0xff",
                       "step 1500000", "statistic sfr 0xff 0xff",
                       "reset", "set mem sfr 0xef 0x08", "set mem xram 0x7f0 0",
                       "set hw port[3] 0xfb", "run", "state"])
    run = run_firmware(fw_image, [_echo_counts(15.0, scn)] * 3, hang_at=1, after_hang=after)
    tail = run.text[run.text.rfind("set mem xram 0x7f0 1"):]
    w = [int(x) for x in re.findall(r"sfr\[0x0000ff\] writes=\s*(\d+)", tail)]
    assert len(w) == 3 and w[1] - w[0] <= 31 and w[2] - w[1] == 0, w  # service stopped for good
    assert run.status["wdt_resets"] == 1 and run.status["reset_source"] & 0x08


@needs_tools
def test_mcu_image_cli(tmp_path, capsys):
    """`wingguard mcu-image` writes an Intel HEX with >= 1 KB flash free; a baud the clock cannot make,
    or a wrong file name, is a one-line exit 2 and writes nothing."""
    out = tmp_path / "paper.hex"
    assert main(["mcu-image", "paper", "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[-1] == ":00000001FF"
    # every record's checksum: the two's complement of the byte sum (Intel HEX)
    for ln in lines:
        data = bytes.fromhex(ln[1:])
        assert sum(data) & 0xFF == 0
    bad = tmp_path / "p16.hex"
    assert main(["mcu-image", "paper", "--out", str(bad), "--clock", "16M"]) == 2
    assert not bad.exists()
    assert main(["mcu-image", "paper", "--out", str(tmp_path / "x.bin")]) == 2
    assert main(["mcu-image", "paper", "--out", str(out), "--clock", "8M"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and all(line.startswith("wingguard: error:") for line in err)


def test_image_refuses_a_trigger_the_c_guard_does_not_have(tmp_path, capsys):
    # paper_alert flies the probabilistic trigger, which the C guard lacks: an image of it would
    # silently fly another rule; refused on one line, before any build, nothing written
    scn = Path(__file__).resolve().parent.parent / "benchmarks" / "scenarios" / "paper_alert.toml"
    out = tmp_path / "wg.hex"
    assert main(["mcu-image", str(scn), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "guard.trigger" in err and "probabilistic" in err
    assert not out.exists()


@needs_tools
def test_calibrated_aids_computed_ahead_are_the_same_bits(cache):
    """The calibrated image computes the leader's part of its aids (LeaderZOH's observe and at(age), the
    extrapolated position, cos/sin of the leader's heading) in the echo wait, ahead of the echo (docs/mcu.md
    F.4). A vector-harness build that does the same before each cycle's aids must give every output of every
    cycle bit for bit as the build that computes them in one go, over 420 cycles of paper_calibrated (the 38 s
    turn, where the leader's heading and yaw rate are not zero). Not vacuous: the aids phase is shorter by the
    part moved ahead on every cycle with a leader frame."""
    from wingguard.mcu.sim import run_on_s51
    from wingguard.mcu.vectors import make_vectors

    scn = load_scenario(CALIBRATED)
    params = firmware_params(scn, "akf-radio-tobit")
    assert params.defines["WG_PRE"] == "1"
    ahead = replace(params, defines={**params.defines, "WG_HARNESS_PRE": "1"})
    vec = make_vectors(scn, 5, 420)
    one = run_on_s51(mcu_build.build_image(params, cache=cache), vec)
    pre = run_on_s51(mcu_build.build_image(ahead, cache=cache), vec)
    for name, a in one.outputs.items():
        b = pre.outputs[name]
        assert a.dtype == b.dtype and np.array_equal(a.view(np.uint32) if a.dtype == np.float32 else a,
                                                     b.view(np.uint32) if b.dtype == np.float32 else b), name
    assert np.nanmax(np.abs(one.outputs["aid_c"])) > 0.5  # the aids did something
    heading = np.array([L.heading if L is not None else 0.0 for L in vec.leader])
    assert np.abs(heading).max() > 0.1  # the turn is in
    aids_one, aids_pre = one.segment("aids")[1], pre.segment("aids")[1]
    fresh = one.outputs["aid_fresh"] == 1
    assert fresh.sum() > 400
    assert np.all(aids_pre[fresh] < aids_one[fresh] - 12 * 6_000), (aids_one - aids_pre)[fresh].min() / 12


def _grid_uart(vec, baud: int, offset_s: float = 0.0005) -> bytes:
    """The leader's frames as the simulation sends them: one per period, stamped k T (ms), its first byte
    ``offset_s`` after the chip's cycle start (the firmware's t = 0 is ~4.9 ms after reset), zero bytes between
    (counted as garbage, skipped by the parser)."""
    byte_s, out, t_wire = 10.0 / baud, bytearray(), -0.0049
    for k in range(len(vec)):
        L = vec.leader[k]
        x, y, h, v, a = (15.0, 0.0, 0.0, 2.0, 0.0) if L is None else (L.x, L.y, L.heading, L.speed, L.accel_cmd)
        frame = receive_packet_frame(v2_payload(k * 100, x, y, h, v, a, seq=k & 0xFFFF))
        while t_wire + byte_s <= k * 0.1 + offset_s:
            out.append(0)
            t_wire += byte_s
        out += frame
        t_wire += len(frame) * byte_s
    return bytes(out)


@needs_tools
def test_calibrated_flight_image_computed_ahead_logs_the_same_bits(cache):
    """The flashable calibrated image with the aids' leader part computed in the echo wait (shipped, WG_PRE)
    and without (computed on the echo path): the same scripted session (the stream's echoes with a quarter
    dropped, its nav in the mailbox, the leader's frames a period apart) logs the same bits in every field
    but the compute time, every cycle; and the echo path is shorter on every cycle with a fresh frame."""
    from wingguard.acoustics import speed_of_sound
    from wingguard.mcu.sim import run_firmware
    from wingguard.mcu.vectors import make_vectors

    scn = load_scenario(CALIBRATED)
    vec = make_vectors(scn, 6, 30)
    on = firmware_params(scn, "akf-radio-tobit")
    off = replace(on, defines={**on.defines, "WG_PRE": "0"})
    sysclk, c = 22_118_400, speed_of_sound(scn.sensor.air_temperature)
    last = (int(on.defines["WG_AHEAD_MS"]) - 1.5) * 1e-3
    rng = np.random.default_rng(6)
    echoes, mbox, enc = [], [], 0.0
    for k in range(len(vec)):
        z = float(vec.stream.z[k])
        echoes.append(None if z != z or (k > 3 and rng.random() < 0.25) else round(min(2.0 * z / c, last) * sysclk))
        x, y, hd, sp, _, _ = (float(v) for v in vec.nav[k])
        enc += sp * scn.period / pinmap.ENC_M_PER_COUNT
        n = round(enc) & 0xFFFF
        mbox.append((k & 0xFF, x, y, hd, n - 0x10000 if n & 0x8000 else n, n - 0x10000 if n & 0x8000 else n))
    uart = _grid_uart(vec, scn.radio.baud)
    runs = [run_firmware(mcu_build.build_image(p, cache=cache, target="firmware"), echoes, mbox=mbox, uart=uart)
            for p in (on, off)]
    assert runs[0].paths == runs[1].paths and 3 <= runs[0].paths.count("ahead") <= 12
    overrun = pinmap.LOG_FLAGS["overrun"]
    for k, (a, b) in enumerate(zip(runs[0].logs, runs[1].logs)):
        for f in a:
            if f == "compute_clocks":
                continue
            va, vb = (a[f] & ~overrun, b[f] & ~overrun) if f == "flags" else (a[f], b[f])
            same = struct.pack("<f", va) == struct.pack("<f", vb) if isinstance(va, float) else va == vb
            assert same, (k, f, va, vb)
    assert sum(L["flags"] & pinmap.LOG_FLAGS["zu"] != 0 for L in runs[0].logs) >= 28  # the radio was fresh
    echo = [k for k in range(4, len(vec)) if runs[0].paths[k] == "echo"]
    saved = [runs[1].logs[k]["compute_clocks"] - runs[0].logs[k]["compute_clocks"] for k in echo]
    assert min(saved) > 5_000, saved  # SYSCLK cycles of s51 from ECHO to OUTPUT


@needs_tools
def test_8051_range_only_lost_track_gives_the_guard_the_radio_speed(cache):
    """The range-only akf on paper_blind (95% of the echoes dropped): the track is lost again and again and the
    guard decides on the radio range. There a range-only u-hat is a coast; wg_guard.c takes the radio's
    relative speed instead (as the Python Guard does with radio_u). The 8051's decisions equal the float64
    reference's, and they were taken where u-hat and the radio speed differ (with the reference handing the guard
    u-hat instead, mcu-check of this stream fails from cycle 114 on: mode and event)."""
    from wingguard.mcu.agreement import compare
    from wingguard.mcu.sim import run_on_s51
    from wingguard.mcu.vectors import make_vectors

    scn = load_scenario(str(Path(CALIBRATED).with_name("paper_blind.toml")))
    img = mcu_build.build_image(firmware_params(scn, "akf"), cache=cache)
    vec = make_vectors(scn, 0, 300)
    run = run_on_s51(img, vec)
    ag = compare(scn, "akf", vec, run)
    assert not any(ag.decision_mismatch.values()) and ag.ok, ag.summary()
    o = run.outputs
    # radio-range evasions (code 11) or releases (3) taken while the radio was fresh and u-hat was off the radio
    # speed by more than 0.2 m/s
    decided = [k for k, code in ag.events if code in (3, 11) and o["aid_fresh"][k]
               and abs(o["u"][k] - o["aid_zu"][k]) > 0.2]
    assert decided, ag.summary()
